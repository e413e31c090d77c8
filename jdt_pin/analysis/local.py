"""A local optimiser on the DP's own discretised problem: the baseline a global method must not lose to.

:func:`local_optimum` runs the polish of :mod:`jdt_pin.dp.polish` — the same
samples, constraints and evaluator as DP + polish — from starts that need no
DP:

* ``"held"``: the independent joints held at their start values (what a user
  without a global method would try first);
* ``K`` further **seeded smooth random starts**: each independent joint moves
  by a random amount, uniform in ±``MAX_MOVE`` and within its grid range,
  along a quintic profile (at rest at both ends, as every motion must be).

It returns the best accepted polish in the results format (``meta.preset`` is
``local``, ``meta.local`` lists every start: its move, whether the start
motion itself is valid, its objective or why it failed, its time), so
``jdt compare`` puts it beside DP + polish. A start that runs into an
infeasible region is repaired by the polish where it can be (exact node data,
backtracking), which can take tens of seconds: the price of a start in the
wrong place. What it shows is honest either way: on a problem whose feasible motions form one
basin the local optimum is the DP's; where corridors split them, a start in
the wrong one ends in the wrong local optimum.
"""

from __future__ import annotations

import time

import numpy as np

from ..dp.polish import polish, require_smooth
from ..dp.seeds import motion_from_velocities
from ..dp.table import DynamicsTable
from ..errors import ArgumentError, JdtPinError
from ..problem.grid import Grid
from ..problem.problem import Problem
from ..progress import progress_bar
from ..results.evaluate import empty_result, evaluate_motion, problem_meta
from ..results.meta import Status
from ..results.result import Result

#: Largest random move of an independent joint over the task [rad or m] (a quarter turn).
MAX_MOVE = 0.5 * np.pi


def start_moves(problem: Problem, grid: Grid, starts: int, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """Each start's name and total move (r,) of the independent joints [rad or m]: held (zero) first.

    Then ``starts`` seeded random moves, uniform in ±``MAX_MOVE`` and within the grid's position ranges.
    """
    rmap = problem.redundancy
    x0 = rmap.independent_coordinates(problem.q0)
    joints = [grid.joints[n] for n in rmap.independent_joints]
    low = np.array([g.position.lower for g in joints]) - x0
    high = np.array([g.position.upper for g in joints]) - x0
    rng = np.random.default_rng(seed)
    out = [("held", np.zeros(rmap.r))]
    for k in range(starts):
        move = rng.uniform(np.maximum(-MAX_MOVE, low), np.minimum(MAX_MOVE, high))
        out.append((f"random {k + 1} (" + ", ".join(f"{m:+.3g}" for m in move) + ")", move))
    return out


def start_motion(times: np.ndarray, x0: np.ndarray, move: np.ndarray):
    """(x, w, a), each (N + 1, r): a quintic move by ``move`` on the DP's discretisation, at rest at both ends.

    The speed follows the quintic's derivative at the samples (zero at the last);
    the acceleration is constant on each step and the positions follow from it.
    """
    T = times[-1]
    s = times / T
    return motion_from_velocities(x0, np.outer(30.0 * s**2 * (1.0 - s) ** 2 / T, move), times[1] - times[0])


def local_optimum(problem: Problem, preset: str | Grid = "default", starts: int = 0, seed: int = 0,
                  objective: str = "samples", progress: bool = False) -> Result:
    """The best local optimum of ``problem`` on grid ``preset`` from the held start and ``starts`` random ones.

    Args:
        problem: The problem.
        preset: The grid (preset name or :class:`~jdt_pin.problem.Grid`): its
            samples (time step) and position ranges are the polish's, as for DP + polish.
        starts: Seeded smooth random starts besides the held one (``>= 0``).
        seed: Seed of the random starts.
        objective: What the polish minimises (``"samples"`` or ``"continuous"``).
        progress: A progress bar over the starts.

    Returns:
        The best result (status ok), or an infeasible result whose reason lists
        why each start failed. ``meta.local`` holds every start's outcome and
        ``meta.timings["local"]`` the seconds in all (knot table included).
    """
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 0:
        raise ArgumentError(f"starts must be a non-negative whole number of random starts, got {starts!r}")
    require_smooth(problem)  # before any table is built
    begin = time.perf_counter()
    grid = problem.grid(preset)
    rmap, task = problem.redundancy, problem.task
    N, dt = grid.stages(task.duration)
    times = dt * np.arange(N + 1)
    table = DynamicsTable(rmap, problem.q0, grid.position_bounds(rmap.independent_joints), task.duration,
                          grid.knot_position_step, grid.knot_dt, clearance=problem.clearance)
    x0 = rmap.independent_coordinates(problem.q0)
    preset_name = preset if isinstance(preset, str) else "custom"
    outcomes, best, best_start = [], None, None
    motions = start_moves(problem, grid, int(starts), seed)
    bar = progress_bar(progress, len(motions), "local starts")
    for name, move in motions:
        t0 = time.perf_counter()
        x, w, a = start_motion(times, x0, move)
        start = evaluate_motion(problem, times, x, w, a, problem_meta(problem, f"{preset_name}+local-start"))
        start_status = getattr(start.status, "value", str(start.status))
        outcome = {"start": name, "start_status": start_status, "objective": None, "status": start_status,
                   "reason": start.reason}
        try:
            polished = polish(problem, start, grid, table, objective=objective)
        except JdtPinError as exc:
            outcome["reason"] = f"the polish cannot start there: {exc}"
        else:
            info = polished.meta.polish
            if polished.ok and info.accepted:
                outcome.update(objective=float(polished.objective), status="ok", reason="")
                if best is None or polished.objective < best.objective:
                    best, best_start = polished, name
            else:
                outcome.update(status="not converged", reason=info.reason or polished.reason)
        outcome["time"] = time.perf_counter() - t0
        outcomes.append(outcome)
        bar.update(1)
    bar.close()
    elapsed = time.perf_counter() - begin
    summary = {"starts": outcomes, "seed": int(seed), "random_starts": int(starts), "objective": objective}
    if best is None:
        reasons = "; ".join(f"{o['start']}: {o['reason'] or o['status']}" for o in outcomes)
        meta = problem_meta(problem, f"{preset_name}+local").updated(
            status=Status.INFEASIBLE, reason=f"no start reached a valid local optimum ({reasons})", local=summary,
            timings={"local": elapsed})
        return empty_result(problem, meta)
    summary["best"] = best_start
    return best.with_meta(preset=f"{preset_name}+local", local=summary, timings={"local": elapsed})
