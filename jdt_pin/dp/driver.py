r"""Global dynamic programming over the independent joints (paper section III, generalised).

:func:`solve` takes a :class:`~jdt_pin.problem.Problem` and a grid preset and
returns a :class:`~jdt_pin.results.Result`. Four phases, the same for every
number r of independent joints:

1. **precompute** — inverse kinematics and the exact node dynamics on knots
   (:class:`~jdt_pin.dp.table.DynamicsTable`), interpolated to each stage's
   position nodes (:func:`~jdt_pin.dp.stage.build_stage`);
2. **backward** — for stages N-1 … 0 the cost-to-go of every node: the
   minimum over the controls of the stage cost P dt plus the interpolated
   cost-to-go of the landing state, and its viability margin (a level set
   of the feasible set that decides where a landing next to infeasible
   nodes is admitted: :func:`~jdt_pin.dp.backend_r1.node_margin`). Only two
   stages of values are needed; per node the policy is one ``uint16``
   control code (the paper keeps 2 bytes per node too);
3. **forward** — from the initial state, at each stage the acceleration is
   the multilinear interpolation of the optimal accelerations of the
   surrounding nodes (an acceleration carries over between neighbouring
   states; a torque does not), moved into the bounds at the actual state.
   Where that acceleration would land where no solve may stand — outside the
   DP's feasible set, or past a node rule checked exactly at the landing
   state (the interpolated corners lag behind a fast-moving constraint
   boundary, e.g. an obstacle's, and the DP's rule admits half a cell past
   one) — the step takes the best admissible acceleration by the DP's own
   stage cost plus cost-to-go (from the stage values, kept when they fit:
   :class:`Values`; :func:`_guarded`). The last step brings the
   independent velocity exactly to zero;
4. **evaluate** — the reconstructed motion is re-solved with Pinocchio
   (IK, RNEA, :func:`~jdt_pin.results.evaluate_motion`): τ, τd, P1, P2 and the
   objective Σ P dt are *not* read off the grid. The DP's own prediction is
   reported beside it;
5. **polish** (optional, on by default) — a local SQP on the same
   discretised problem, started from the DP's motion
   (:mod:`jdt_pin.dp.polish`).

For r = 1 the returned motion's end is checked against the DP's
cost-to-come at rest (a pass forward in time): where another valley of it is
lower, the DP is solved again to that end (:func:`_other_end`).

With other ends (``candidates``, by default 3 for r >= 2), a pass forward
in time first finds where the DP's cost-to-come has local minima at rest
(:mod:`jdt_pin.dp.candidates`); the backward pass then also solves the DP
with its end restricted to each of them (the stages' node data are built
once for all), phases 3–5 run for each, and the lowest ok objective wins.

Rest at T is reached exactly: the last step's acceleration is a = -w/dt,
checked against every bound, instead of a terminal penalty interpolated
between grid nodes (which would make almost every path look infeasible).

The minimisation over the controls is a *backend*'s job
(:class:`~jdt_pin.dp.backend_r1.R1Backend` for r = 1: exact and fast;
:class:`~jdt_pin.dp.backend_nd.NDBackend` for r >= 2: enumeration with
multilinear interpolation). A backend has, among others: ``prepare(stage)``
(kernel arrays of a stage), ``backward_ends(nodes, V_next, last, lands,
edges, margins) -> (values, policies, transitions, margins)`` (one stage
for every end), ``acceleration(nodes, code, i, j)`` (the
acceleration a policy code stands for at a local node) and ``clip(nodes, a,
w)`` (into the bounds at the actual state).
"""

from __future__ import annotations

import itertools
import math
import resource
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from ..errors import ArgumentError, InternalError, ResourceError, format_choices
from ..model.dynamics import serial_blas
from ..problem.auto import auto_grid
from ..problem.grid import Grid
from ..problem.problem import Problem
from ..progress import progress_bar
from ..results.evaluate import empty_result, evaluate_motion, problem_meta
from ..results.meta import Discretisation, Status
from ..results.result import Result
from .backend_nd import NDBackend
from .backend_r1 import R1Backend
from .candidates import candidate_count, candidate_ends, cost_to_come, near, other_valley
from .diagnose import NO_JOIN, infeasibility_reason
from .discretisation import StateGrid, discretise, table_bounds
from .lattice import STOP
from .polish import OBJECTIVES, REPAIRABLE, control_violation
from .polish import polish as polish_result
from .resources import estimate, keeps_values, require_memory
from .seeds import fallback_seeds, seed_motion, seeds_to_polish
from .stage import build_stage, position_edges, position_ok, weighted_torques
from .table import DynamicsTable

#: Policies larger than this [bytes] are kept compressed, stage by stage (:class:`Policy`).
COMPRESS_ABOVE = 256 * 2**20
#: Position rows per compressed block of a stage's policy codes.
BLOCK_ROWS = 256


@serial_blas
def solve(problem: Problem, preset: str | Grid = "default", progress: bool = False, polish: bool | str = True,
          max_memory: float | None = None, candidates: int | None = None, seeds=None) -> Result:
    """Solve ``problem`` on the grid ``preset`` (a preset name or a :class:`~jdt_pin.problem.Grid`).

    With ``polish`` (the default; ``True`` or ``"samples"``: the reported
    left-rectangle objective, ``"continuous"``: the integral along the
    motion) the DP's motion is then polished locally on the same discretised
    problem (:func:`~jdt_pin.dp.polish.polish`; its report
    is ``meta.polish``, and the result keeps the DP's motion when the polish
    does not improve it). Never raises for an infeasible problem: the
    result's status says why.

    With ``candidates`` K > 0 (None: :data:`~jdt_pin.dp.candidates.CANDIDATES_ND`
    for r >= 2; for r = 1 the check below) the DP is also solved with its end restricted
    to each of K other rest positions — the local minima of its cost-to-come
    (:mod:`jdt_pin.dp.candidates`) — in the same backward pass, and each
    motion is evaluated and polished like the DP's own. The result is the
    lowest ok objective among them (the DP's own end unless a candidate is
    strictly lower); ``meta.candidates`` lists each end, its cost-to-come,
    prediction, status and objective, and which one was chosen (None: the
    DP's own).

    With ``seeds`` (names from :data:`~jdt_pin.dp.seeds.SEEDS`, or a
    comma-separated string; None: :data:`~jdt_pin.dp.seeds.SEEDS_ND` for
    r >= 2, :data:`~jdt_pin.dp.seeds.SEEDS_R1` (the local schemes' motions) for r = 1, where the checks
    below flag the lattice (:func:`flagged`); ``()``: none) the motions a local optimiser would start from
    (the held joints, local schemes) are polished too, after the DP's (for r = 1 once, after the checks below,
    each polish stopping in the returned motion's basin), and compete the same way (:mod:`jdt_pin.dp.seeds`):
    ``meta.candidates["seeds"]`` lists each one's status and objective, and
    ``chosen_seed`` names the seed returned (None: a DP motion). Seeds need
    the polish; without it (or for a peak criterion) the default is none.
    Where no DP motion turns out valid although every stage has feasible nodes
    (the grid's velocity range, a discretisation, may exclude every motion
    within the bounds), the seeds — by default for r = 1 the held joints,
    :func:`~jdt_pin.dp.seeds.fallback_seeds` — are polished from wherever they
    stand, a motion that breaks a constraint included.

    For r = 1 the grid's position range is a discretisation, not a bound: where the DP meets an end of it
    that lies inside the independent joint's reach (its motion comes within a step of it, or no valid motion
    while feasible knots lie there), the DP is solved again with that end at the reach, and the lower valid
    objective is returned; the checks below run on its grid (:func:`_widened`; ``meta.widened``).

    For r = 1 the DP's motion is held against the DP's own prediction. Where it
    costs more than :data:`RETRY` times the prediction — the sign of a landing
    next to a fold of the inverse kinematics, where the dynamics grow faster
    than the lattice can tell — the solve is repeated with those landings
    closed (``close_folds`` of :func:`~jdt_pin.dp.stage.position_edges`), and
    where that DP's motion is no better, with the grid's position step halved
    (a joint limit at the end of the range: a random 3R arm whose shoulder
    rides its limit, 1209.80 -> 1167.45, the best local start's);
    where it costs less than the prediction / :data:`RETRY` — values that curve
    within a cell, which the interpolation overestimates — with the grid's
    position step halved; so it is where the polish lowers the DP's motion's
    objective by more than :data:`POLISH_GAIN` (the lattice does not resolve
    the optimum; the finer DP's motion is then polished whatever its DP
    objective). After a miss of the prediction the second DP's motion is
    polished only where it is below the first's; the lower valid objective of the two is returned
    (``meta.retry`` reports both; the result's ``meta.grid`` is the grid of the
    one returned, ``meta.timings["retry"]`` the time of the solves not returned).

    For r = 1 with ``candidates`` None the returned motion's end is then held
    against the DP's cost-to-come at rest (the lattice run forward in time, an
    independent ranking of the ends): where its lowest valley is another than
    the one the motion ends in, the DP is solved again with its end there
    (checked against its prediction the same way) and polished, and the lower
    ok objective is returned (``meta.other_end``; ``meta.timings["other_end"]``:
    the check and the solve not returned). A coarse lattice can rank the basins
    of the discretised problem wrongly next to a constraint boundary
    (docs/benchmarks.md); the two passes rarely agree on a wrong one.

    Before anything is allocated, the memory the solve needs is estimated
    from the grid's sizes (:mod:`jdt_pin.dp.resources`) and compared with
    ``max_memory`` [bytes] or, when None, the memory available on the machine.

    Raises:
        ProblemError: Unknown preset or a malformed grid (checked before any long work).
        ResourceError: The solve would need more memory than allowed (the message gives the estimate).
        ArgumentError: An unknown ``polish`` objective, a ``max_memory`` that is not a positive number,
            ``candidates`` that is not a non-negative integer, an unknown seed, or seeds asked for without
            the polish.
    """
    tables: dict = {}
    r1 = problem.redundancy.r == 1
    result = _solve_once(problem, preset, progress, polish, max_memory, candidates, seeds, tables=tables,
                         defer_seeds=r1)
    if not r1:
        return result
    result, preset = _widened(problem, preset, progress, polish, max_memory, candidates, seeds, result, tables)
    result = _retried(problem, preset, progress, polish, max_memory, candidates, seeds, result, tables)
    if candidates is None:
        result = _other_end(problem, preset, progress, polish, max_memory, result, tables)
    return _seeded(problem, preset, progress, polish, seeds, result, tables)


#: The reports of the r = 1 checks of :func:`solve`'s chain, carried to whichever result a later check returns.
CHECK_REPORTS = ("widened", "retry", "other_end")


def _carried(result: Result, *leave: str) -> dict:
    """The :data:`CHECK_REPORTS` of ``result``'s meta but ``leave`` (those the caller sets), for ``with_meta``."""
    return {name: getattr(result.meta, name) for name in CHECK_REPORTS if name not in leave}


def _row(result: Result) -> dict:
    """A solve's figures in the reports of :func:`_retried` and :func:`_widened`."""
    return {"status": result.status.value, "objective": float(result.objective),
            "objective_dp": result.meta.objective_dp, "objective_before": _dp_motion_objective(result)}


def _widened(problem: Problem, preset, progress: bool, polish, max_memory, candidates, seeds, result: Result,
             tables: dict) -> tuple[Result, object]:
    """``result`` and ``preset`` (r = 1), or the DP solved on a wider position range where its range held it back.

    The grid's position range is a discretisation, not a bound: the joint's own limits are. Where an end of it
    lies more than a position step inside the independent joint's reach (the ``auto`` grid's range: its limits,
    within a turn around the start, :mod:`jdt_pin.problem.auto`) and the DP met that end — its motion comes
    within a position step of it, or the solve has no valid motion while the knot table has feasible knots
    within a step of it (a path whose reachable positions drift out of the range), or the start lies past it or
    within a step of it (a range that leaves out the start) — that end is moved to the
    reach, the steps kept, and the DP solved again. The lower valid objective is returned with the grid it came
    from (the later checks run on it); ``meta.widened`` reports the ranges and both solves (``skipped``: the
    wider grid does not fit in memory), ``meta.timings["widen"]`` the time of the solve not returned.
    """
    grid = problem.grid(preset)
    (name,), (index,) = problem.redundancy.independent_joints, problem.redundancy.independent_index
    joint = grid.joints[name]
    position, step = joint.position, joint.position.step
    start = problem.redundancy.independent_coordinates(problem.q0)
    reach = auto_grid(problem.robot, (name,), start, problem.task.duration, problem.control_type).joints[name].position
    room = (position.lower > reach.lower + step, position.upper < reach.upper - step)
    if not any(room):
        return result, preset
    valid = bool(len(result.t)) and result.ok
    if valid:
        x = problem.robot.coordinates(result.q)[:, index]
        met = (x.min() < position.lower + step, x.max() > position.upper - step)
    else:
        lattice = discretise(problem, grid)
        table = _knot_table(problem, grid, lattice, False, tables)
        knots = table.axes[0].knots[np.any(table.ok.reshape(table.ok.shape[0], -1), axis=0)]
        met = (bool(len(knots)) and knots.min() < position.lower + step,
               bool(len(knots)) and knots.max() > position.upper - step)
    # a range that leaves out the start holds every motion back (its table has no knot on the start's branch)
    met = (met[0] or start[0] < position.lower + step, met[1] or start[0] > position.upper - step)
    sides = [bool(m and r) for m, r in zip(met, room)]
    if not any(sides):
        return result, preset
    wider_range = replace(position, lower=reach.lower if sides[0] else position.lower,
                          upper=reach.upper if sides[1] else position.upper)
    wider = replace(grid, joints={**grid.joints, name: replace(joint, position=wider_range)})
    report = {"cause": "motion" if valid else "no_motion",
              "range": [float(position.lower), float(position.upper)],
              "widened": [float(wider_range.lower), float(wider_range.upper)], "first": _row(result)}
    try:
        second = _solve_once(problem, wider, progress, polish, max_memory, candidates, seeds, tables=tables,
                             defer_seeds=True)
    except ResourceError as exc:  # the wider grid does not fit: the first solve stands, and says why
        return result.with_meta(widened={**report, "chosen": "first", "skipped": str(exc)}), preset
    chosen = _best([result, second]) == 1
    report.update(second=_row(second), chosen="second" if chosen else "first")
    returned, other = (second, result) if chosen else (result, second)
    timings = {**returned.meta.timings, "widen": float(sum(other.meta.timings.values()))}
    returned = returned.with_meta(widened=report, timings=timings, preset=result.meta.preset)
    return returned, (wider if chosen else preset)


def _retried(problem: Problem, preset, progress: bool, polish, max_memory, candidates, seeds, result: Result,
             tables: dict, end: np.ndarray | None = None) -> Result:
    """``result`` (r = 1), or the solve repeated where its DP motion and its prediction disagree (:func:`solve`).

    ``end``: the end the solve of ``result`` was restricted to (:func:`_solve_once`), kept in the repeat.
    """
    before, predicted = _dp_motion_objective(result), result.meta.objective_dp
    if before is None or predicted is None:
        return result
    polished = result.meta.polish is not None and result.ok and result.objective < (1.0 - POLISH_GAIN) * before
    if before > RETRY * max(predicted, 0.0):
        # a landing next to a fold: those landings closed; where that DP motion is no better, the position step
        # halved (a lattice that cannot resolve a limit at the end of its range also overestimates its motions)
        cause, kinds = "prediction", ("close_folds", "finer_positions")
    elif RETRY * before < predicted or polished:
        cause, kinds = "prediction" if RETRY * before < predicted else "polish", ("finer_positions",)
    else:
        return result
    grid = problem.grid(preset)
    finer = replace(grid, joints={name: replace(joint, position=replace(joint.position, step=joint.position.step / 2))
                                  for name, joint in grid.joints.items()})
    attempts = [(kind, preset, True) if kind == "close_folds" else (kind, finer, False) for kind in kinds]
    # the DP again (on the same knot table where its range is the same); after a prediction's miss polished only
    # where its motion is valid and beats the first DP motion, after a polish's gain always (the basin may differ)
    below = before if cause == "prediction" else math.inf
    runs, skipped = [], None  # (kind, result) of each attempt run, in order; why the next one was not
    for kind, again, close in attempts:
        try:
            retry = _solve_once(problem, again, progress, polish, max_memory, candidates, seeds, close_folds=close,
                                polish_below=below, tables=tables, end=end, defer_seeds=True)
        except ResourceError as exc:  # the finer grid does not fit: the solves before stand, and say why
            skipped = str(exc)
            break
        runs.append((kind, retry))
        second = _dp_motion_objective(retry)
        if second is not None and second < below:
            break
    if not runs:
        return result.with_meta(retry={"kind": attempts[0][0], "cause": cause, "chosen": "first", "skipped": skipped})
    (kind, retry), earlier = runs[-1], runs[:-1]
    second = _dp_motion_objective(retry)
    better = second is not None and second < below
    chosen = "second" if better and _best([result, retry]) == 1 else "first"
    returned = retry if chosen == "second" else result

    report = {"kind": kind, "cause": cause, "chosen": chosen, "first": _row(result), "second": _row(retry)}
    if earlier:
        report["earlier"] = [{"kind": earlier_kind, **_row(r)} for earlier_kind, r in earlier]
    if skipped:  # an attempt after the last one run did not fit
        report["then_skipped"] = skipped
    timings = dict(returned.meta.timings)
    timings["retry"] = float(sum(sum(r.meta.timings.values()) for r in [result, retry, *(r for _, r in earlier)]
                                 if r is not returned))
    return returned.with_meta(retry=report, timings=timings, preset=result.meta.preset, **_carried(result, "retry"))


def _other_end(problem: Problem, preset, progress: bool, polish, max_memory, result: Result,
               tables: dict) -> Result:
    """``result`` (r = 1), or the DP's motion to another end where its cost-to-come says that end is lower.

    The DP's cost-to-come at rest (:func:`~jdt_pin.dp.candidates.cost_to_come`: the same lattice run forward
    in time) ranks the ends independently of the backward pass's values. Where the lowest valley of it is not
    the one the returned motion ends in (:func:`~jdt_pin.dp.candidates.other_valley`), the DP is solved again
    with its end there, polished, and the lower ok objective is returned. ``meta.other_end`` reports the check.
    """
    if not len(result.t) or result.meta.objective_dp is None:  # no DP motion to hold against
        return result
    begin = time.perf_counter()
    grid = problem.grid(preset)
    lattice = discretise(problem, grid)
    backend = (R1Backend if lattice.continuous_control else NDBackend)(problem, lattice)
    table = _knot_table(problem, grid, lattice, progress, tables)
    land = _landing_positions(problem, grid, lattice, backend, table)
    kept = _kept_nodes(tables, table, lattice) or {}  # stages not kept (too large, another lattice) are computed
    come = np.where(land, cost_to_come(problem, lattice, backend, table, progress, kept.get), np.inf)
    x_end = float(problem.robot.coordinates(result.q[-1])[problem.redundancy.independent_index][0])
    own, other = other_valley(come, lattice.positions[:, 0], x_end)
    report = {"end": x_end, "objective": float(result.objective),
              "valley": None if own is None else {"end": float(lattice.positions[own, 0]),
                                                  "cost_to_come": float(come[own])},
              "other": None, "chosen": "own"}
    check = time.perf_counter() - begin
    if other is None:
        return result.with_meta(other_end=report, timings={**result.meta.timings, "other_end": check})
    end = lattice.positions[other]
    second = _solve_once(problem, preset, progress, polish, max_memory, 0, (), tables=tables, end=end)
    second = _retried(problem, preset, progress, polish, max_memory, 0, (), second, tables, end)
    report["other"] = {"end": float(end[0]), "cost_to_come": float(come[other]), "status": second.status.value,
                       "objective": float(second.objective) if len(second.t) else None,
                       "objective_dp": second.meta.objective_dp, "objective_before": _dp_motion_objective(second)}
    chosen = bool(len(second.t)) and _best([result, second]) == 1
    report["chosen"] = "other" if chosen else "own"
    returned, other_solve = (second, result) if chosen else (result, second)
    timings = {**returned.meta.timings, "other_end": check + float(sum(other_solve.meta.timings.values()))}
    if chosen:
        return second.with_meta(other_end=report, timings=timings, preset=result.meta.preset,
                                **_carried(result, "other_end"))
    return result.with_meta(other_end=report, timings=timings)


def _record_polished(problem: Problem, result: Result, row: dict | None, basins: list, basin_ends: list) -> bool:
    """A motion's ``row`` (status, objective, the end of the basin its polish joined) and its optimum.

    Where the polish converged, the optimum (independent positions, objective) is added to ``basins`` (later
    polishes stop in its basin) and its end to ``basin_ends``; returns whether it was.
    """
    polished = result.meta.polish
    report = polished.optimizer if polished is not None else {}
    joined = report.get("joined")
    if row is not None:
        row.update(status=result.status.value, objective=float(result.objective),
                   joined=None if joined is None else basin_ends[joined])
    if not (result.ok and polished is not None and polished.accepted and report.get("success")):
        return False
    x = problem.robot.coordinates(result.q)[:, problem.redundancy.independent_index]
    basins.append((x, float(result.objective)))
    basin_ends.append(x[-1].tolist())
    return True


def flagged(result: Result) -> bool:
    """Whether the checks of an r = 1 solve found that its lattice does not resolve the problem.

    The DP's motion missed its prediction by more than :data:`RETRY`, or its polish gained more than
    :data:`POLISH_GAIN` (``meta.retry``: the solve was repeated, or would have been), or its end's cost-to-come
    ranks another valley lower (``meta.other_end["other"]``). Where none of these holds, the lattice's values agree
    with its own motion and its ranking of the ends; the default seed is left out (:func:`_seeded`).
    """
    return bool(result.meta.retry) or bool((result.meta.other_end or {}).get("other"))


def _seeded(problem: Problem, preset, progress: bool, polish, seeds, result: Result, tables: dict) -> Result:
    """``result`` (r = 1, after the checks of its DP motion), or the best seed's polish where one is lower.

    The seeds (:func:`~jdt_pin.dp.seeds.seeds_to_polish`) are polished once, after the prediction's and the
    end's checks, so that a seed's win cannot stand in for those checks (it would end where the DP's own
    motion, checked, ends lower), and a retried solve does not polish them twice. Each seed's polish stops in
    the returned motion's basin (:func:`~jdt_pin.dp.polish.polish`'s ``basins``). Where no DP motion was valid
    the seeds already ran as the fallback (:func:`_solve_once`): ``result`` is returned as it is.

    The default seeds (``seeds`` None) run only where those checks found that the lattice does not resolve the
    problem (:func:`flagged`); asked-for seeds always run.
    """
    names = seeds_to_polish(problem, seeds, polish)
    info = dict(result.meta.candidates or {})
    if not names or not result.ok or info.get("seeds") or (seeds is None and not flagged(result)):
        return result
    begin = time.perf_counter()
    grid = problem.grid(preset)
    lattice = discretise(problem, grid)
    table = _knot_table(problem, grid, lattice, progress, tables)
    times = result.t
    ind = problem.redundancy.independent_index
    x = problem.robot.coordinates(result.q)[:, ind]
    basins, basin_ends = [(x, float(result.objective))], [x[-1].tolist()]
    # a seed whose table optimum is not below the returned motion on exact data is not refined there (the polish's
    # ``above``; the continuous objective is another quantity than the result's)
    above = float(result.objective) if polish in (True, "samples") else math.inf
    meta = result.meta.updated(objective_dp=None, polish=None, retry=None, other_end=None, candidates=None,
                               guarded_steps=None, continuous=None, torque_jumps=None, status=Status.UNKNOWN,
                               reason="", timings={}, grid=grid.to_dict())
    seed_results, rows, timings = [result], [], {}
    bar = progress_bar(progress, len(names), f"seeds: evaluate, polish ({len(names)})")
    for name in names:
        motion = seed_motion(problem, times, name)
        row = {"seed": name, "status": Status.DIVERGED.value, "objective": None, "joined": None}
        rows.append(row)
        if motion is not None:
            seeded = _evaluated(problem, table, grid, times, motion, meta, polish, timings, (Status.OK,), basins,
                                above=above)
            seed_results.append(seeded)
            # a new optimum: the next seed stops in its basin too, and is bound below it
            if _record_polished(problem, seeded, row, basins, basin_ends) and polish in (True, "samples"):
                above = min(above, float(seeded.objective))
        else:
            seed_results.append(empty_result(problem, meta.updated(status=Status.DIVERGED,
                                                                   reason=f"the {name} scheme diverged")))
        bar.update(1)
    bar.close()
    best = _best(seed_results)
    elapsed = time.perf_counter() - begin
    own = {"status": result.status.value, "objective": float(result.objective),
           "objective_dp": result.meta.objective_dp, "objective_before": _dp_motion_objective(result),
           "reason": info.get("own", {}).get("reason")}
    info.update(count=info.get("count", 0), ends=info.get("ends", []), seeds=rows, own=info.get("own", own),
                chosen=info.get("chosen") if best == 0 else None,
                chosen_seed=rows[best - 1]["seed"] if best else None)
    # the solve's phases, and the seeds' time (their evaluations and polishes)
    timings = {**result.meta.timings, "seeds": result.meta.timings.get("seeds", 0.0) + elapsed}
    # the returned seed keeps the reports of the DP's checks (what the solve did before the seeds)
    return _finish(seed_results[best].with_meta(candidates=info, **_carried(result)), timings)


#: r = 1: where the DP's motion costs more than RETRY times the DP's prediction, the solve is repeated with the
#: landings towards a fold closed; where it costs less than the prediction / RETRY, with the position step halved
#: (:func:`solve`). The two agree within a few per cent wherever the lattice resolves the dynamics; measured on
#: random arms: 1.5 to 50 times apart next to a fold, 0.3 to 0.7 where the values curve within a cell
#: (docs/benchmarks.md).
RETRY = 1.25
#: r = 1: where the polish lowers the DP's motion's objective by more than this fraction, the lattice does not
#: resolve the problem's optimum: the solve is repeated with the position step halved (:func:`solve`), and the
#: lower objective returned. On planar3's ``default`` grid the polish gains 0.06 %; on random arms' ``auto``
#: grids a third of the rows gain more than 5 %, and there a finer DP can find another basin (docs/benchmarks.md).
POLISH_GAIN = 0.05


def _dp_motion_objective(result: Result) -> float | None:
    """The objective of the DP's own motion before any polish, or None where the DP held no motion."""
    own = (result.meta.candidates or {}).get("own")
    if own is not None:
        return own.get("objective_before")
    if result.meta.objective_dp is None or not len(result.t):
        return None
    return float(result.meta.polish.objective_before if result.meta.polish else result.objective)


def _solve_once(problem: Problem, preset, progress: bool, polish, max_memory, candidates, seeds,
                close_folds: bool = False, polish_below: float = math.inf, tables: dict | None = None,
                end: np.ndarray | None = None, defer_seeds: bool = False) -> Result:
    """:func:`solve` once; ``close_folds``: :func:`~jdt_pin.dp.stage.position_edges`'s.

    With ``defer_seeds`` (r = 1) the seeds are left to :func:`_seeded`, after the checks of the DP's motion;
    the fallback seeds (where no DP motion is valid) still run here.
    With a finite ``polish_below`` nothing is polished unless the DP's own motion is valid and its objective
    below it. ``tables``: knot tables of earlier solves of the problem, by range and speeds (read and filled).
    With ``end`` (r,) the DP's own end is restricted to the position nodes within a grid step of it
    (:func:`~jdt_pin.dp.candidates.near`).
    """
    if polish not in (True, False, *OBJECTIVES):
        raise ArgumentError(f"polish must be True, False or one of {format_choices(OBJECTIVES)}, got {polish!r}")
    if max_memory is not None and (isinstance(max_memory, bool) or not isinstance(max_memory, (int, float))
                                   or not math.isfinite(max_memory) or max_memory <= 0):
        raise ArgumentError(f"max_memory must be a positive number of bytes, got {max_memory!r}")
    n_candidates = candidate_count(problem, candidates)
    seed_list = () if defer_seeds else seeds_to_polish(problem, seeds, polish)
    fallback = fallback_seeds(problem, seeds, polish)  # where no DP motion turns out valid (below)
    grid = problem.grid(preset)
    require_memory(estimate(problem, grid, n_candidates), max_memory)
    preset_name = preset if isinstance(preset, str) else "custom"
    lattice = discretise(problem, grid)
    backend = (R1Backend if lattice.continuous_control else NDBackend)(problem, lattice)
    timings: dict[str, float] = {}
    N, dt, times = lattice.n_steps, lattice.dt, lattice.times

    # 1. precompute -------------------------------------------------------
    start = time.perf_counter()
    table = _knot_table(problem, grid, lattice, progress, tables)
    timings["precompute"] = time.perf_counter() - start

    # 2. backward (the DP's own end, and each candidate end) -------------
    start = time.perf_counter()
    positions, velocities = lattice.positions, lattice.velocities
    land = _landing_positions(problem, grid, lattice, backend, table)
    if end is not None:
        land &= near(lattice, end)
    if n_candidates:
        begin = time.perf_counter()
        ends, come = candidate_ends(problem, lattice, backend, table, land, n_candidates, progress)
        timings["candidates"] = time.perf_counter() - begin
        start += timings["candidates"]  # the backward pass's time leaves the cost-to-come out
    else:
        ends, come = np.zeros((0, lattice.r)), np.zeros(0)
    lands = [land] + [land & near(lattice, end) for end in ends]
    policies = [Policy(N, lattice.shape) for _ in lands]
    keep_values = hasattr(backend, "best_acceleration")
    values = [Values(N, lattice.shape, 8 if lattice.continuous_control else 4) if keep_values else None
              for _ in lands]
    V_next = [np.zeros(lattice.shape) for _ in lands]
    margins = [None] * len(lands)  # the next stage's viability margins (r = 1), one per end
    # each stage's position edges (r = 1: where the position rules hold in each cell), for the landings on it;
    # kept for the forward pass in float16 (multiples of 2^-EDGE_BISECTIONS: exact), as float64 for the kernel
    edges: list = [None] * (N + 1)
    bar = progress_bar(progress, N, "backward pass" if len(lands) == 1 else f"backward pass ({len(lands)} ends)")
    infeasible_stage = None
    transitions = 0
    kept = _kept_nodes(tables, table, lattice)  # the stages' node data for the end's check, where it is small

    def stage_nodes(k):  # stage k's kernel arrays, and its position edges (for the landings from stage k - 1)
        data = kept.get(k) if kept is not None else None  # kept by an earlier solve on this lattice
        if data is None:
            data = table.nodes(times[k], positions)
            if kept is not None and _size(data) * N <= KEEP_NODES:
                kept[k] = _read_only(data)
        if backend.uses_edges:
            edges[k] = position_edges(problem, table, times[k], positions, position_ok(problem, data),
                                      close_folds).astype(np.float16)
        return backend.prepare(build_stage(problem, data, velocities))

    nodes = stage_nodes(N - 1)
    for k in range(N - 1, -1, -1):
        # stage k's kernel (GIL-free, r = 1) runs while this thread builds stage k - 1's node data; two stages'
        # node arrays are alive at a time, none beyond
        finish = backend.start_backward_ends(nodes, V_next, k == N - 1, lands, _edges_at(edges, k + 1), margins)
        try:
            nodes = stage_nodes(k - 1) if k > 0 else None
        finally:
            V_next, codes, covered, margins = finish()
        for c in range(len(lands)):
            policies[c].store(k, codes[c])
            if values[c] is not None:
                values[c].store(k, V_next[c], margins[c])
        del codes
        transitions += int(covered)
        if infeasible_stage is None and not np.isfinite(V_next[0]).any():
            infeasible_stage = k
        bar.update(1)
    bar.close()
    timings["backward"] = time.perf_counter() - start
    predictions = [float(V[lattice.start, lattice.rest]) for V in V_next]
    del V_next, margins
    n_pos, n_vel = lattice.shape
    meta = problem_meta(
        problem, preset_name,
        grid=grid.to_dict(),
        discretisation=Discretisation(
            n_steps=N, dt=dt, n_positions=n_pos, n_velocities=n_vel, n_controls=lattice.n_controls,
            nodes=int(N + 1) * n_pos * n_vel, transitions=transitions, knots=table.knot_count,
            feasible_knots=int(table.ok.sum()),
        ),
        objective_dp=predictions[0],
        policy_bytes=int(policies[0].nbytes),
        policy_compressed=policies[0].compressed,
    )
    dp_reason = None
    # Where no DP motion turns out valid while no constraint empties a stage, the seeds are the only starts left
    # and are polished from any complete motion (fallback_seeds); otherwise only from a valid one (a seed is a
    # cheap start). Where a constraint empties a stage, no motion exists within the bounds.
    if not np.isfinite(predictions[0]):
        cause = infeasibility_reason(problem, grid, lattice, table, backend, land, infeasible_stage)
        dp_reason = "no motion within the bounds: " + cause
        if not cause.startswith(NO_JOIN):
            fallback = ()
        if not seed_list and not fallback:
            return _finish(empty_result(problem, meta.updated(status=Status.INFEASIBLE, reason=dp_reason)), timings)

    # 3.-5. forward, evaluate, polish: each end's motion, then each seed's ---
    results, rows, seed_rows = [], [], []
    owners = []  # each result's origin: None (the DP's own end), ("end", row) or ("seed", row)
    basins, basin_ends = [], []  # the converged polishes' (independent positions, objective), and each one's end

    def record(result: Result, row: dict | None):
        _record_polished(problem, result, row, basins, basin_ends)
        results.append(result)

    n_motions = int(np.isfinite(predictions).sum()) + len(seed_list)
    counts = [(n_motions - len(seed_list), "DP end"), (len(seed_list), "seed")]
    bar = progress_bar(progress and n_motions > 1, n_motions, "motions: forward, evaluate" + (
        ", polish" if polish else "") + " (" + ", ".join(f"{n} {w}{'s' * (n != 1)}" for n, w in counts if n) + ")")
    for c, prediction in enumerate(predictions):
        row = None if c == 0 else {"end": ends[c - 1].tolist(), "cost_to_come": float(come[c - 1]),
                                   "objective_dp": prediction if np.isfinite(prediction) else None,
                                   "status": Status.INFEASIBLE.value, "objective": None}
        if row is not None:
            rows.append(row)
        if row is None and dp_reason is not None:  # the lattice holds no motion; the seeds may still find one
            results.append(empty_result(problem, meta.updated(status=Status.INFEASIBLE, reason=dp_reason)))
            owners.append(None)
        elif np.isfinite(prediction):
            record(_motion(problem, table, lattice, backend, grid, policies[c], values[c], edges,
                           meta.updated(objective_dp=prediction), polish, timings,
                           REPAIRABLE if c == 0 else CANDIDATE_REPAIRABLE, basins, polish_below), row)
            owners.append(None if row is None else ("end", len(rows) - 1))
            bar.update(1)
        policies[c] = values[c] = None  # each end's policy is freed once its motion is built
        if c == 0 and math.isfinite(polish_below) and results[0].meta.polish is None:
            polish, seed_list, fallback = False, (), ()  # the own motion is not below polish_below: none
    seed_statuses = (Status.OK,)
    if fallback and not any(result.status == Status.OK for result in results):
        seed_list, seed_statuses = fallback, CANDIDATE_REPAIRABLE
        bar.total = counts[0][0] + len(seed_list)
    for name in seed_list:
        begin = time.perf_counter()
        motion = seed_motion(problem, times, name)
        timings["seeds"] = timings.get("seeds", 0.0) + time.perf_counter() - begin
        row = {"seed": name, "status": Status.DIVERGED.value, "objective": None, "joined": None}
        seed_rows.append(row)
        if motion is not None:  # not a DP motion: no DP prediction
            record(_evaluated(problem, table, grid, times, motion, meta.updated(objective_dp=None), polish, timings,
                              seed_statuses, basins), row)
            owners.append(("seed", len(seed_rows) - 1))
        bar.update(1)
    bar.close()
    best = _best(results)
    if n_candidates or seed_list:
        kind, index = owners[best] or (None, None)
        own = results[0]
        changes = {"candidates": {
            "count": n_candidates, "ends": rows, "seeds": seed_rows,
            "own": {"status": own.status.value, "objective": float(own.objective) if len(own.t) else None,
                    "objective_dp": predictions[0] if np.isfinite(predictions[0]) else None,
                    "objective_before": float(own.meta.polish.objective_before if own.meta.polish
                                              else own.objective) if len(own.t) else None,
                    "reason": dp_reason},
            "chosen": index if kind == "end" else None,
            "chosen_seed": seed_rows[index]["seed"] if kind == "seed" else None}}
        if dp_reason is not None and best == 0:  # neither the DP nor a seed has a valid motion
            changes["reason"] = f"{dp_reason}; and no seed ({', '.join(seed_list)}) gave a valid motion"
        results[best] = results[best].with_meta(**changes)
    return _finish(results[best], timings)


#: The statuses of a candidate end's DP motion that the polish starts from (the DP's own end: REPAIRABLE). A
#: candidate's motion that leaves the inverse kinematics' branch is dropped: its polish costs seconds and, measured
#: on random r = 2 arms, never ended ok.
CANDIDATE_REPAIRABLE = (Status.OK, Status.CONSTRAINT_VIOLATION)


def _motion(problem: Problem, table: DynamicsTable, lattice: StateGrid, backend, grid: Grid, policy: Policy,
            values: Values | None, edges: list, meta, polish, timings: dict, repairable=REPAIRABLE,
            basins=(), polish_below: float = math.inf) -> Result:
    """One end's result: its forward pass, then :func:`_evaluated` (evaluation, and polish when asked).

    ``edges``: each stage's position edges (r = 1; None entries otherwise), as in the backward pass.
    """
    start = time.perf_counter()
    xs, ws, accels, guarded = _forward(problem, table, lattice, policy, backend, values, edges)
    timings["forward"] = timings.get("forward", 0.0) + time.perf_counter() - start
    meta = meta.updated(guarded_steps=guarded if values is not None and values.kept else None)
    return _evaluated(problem, table, grid, lattice.times, (xs, ws, accels), meta, polish, timings, repairable,
                      basins, polish_below)


def _evaluated(problem: Problem, table: DynamicsTable, grid: Grid, times, motion, meta, polish, timings: dict,
               repairable, basins, polish_below: float = math.inf, above: float = math.inf) -> Result:
    """The result of an independent motion (x, w, a) at ``times``: evaluated, then polished (when asked).

    The polish runs when ``polish`` is on and the evaluated status is one of ``repairable``. A motion that
    leaves the grid's control range (:func:`~jdt_pin.dp.polish.control_violation`) has status
    ``constraint_violation``.

    ``basins``: the (independent positions, objective) of the optima earlier polishes converged to (the polish
    stops once it reaches one: :func:`~jdt_pin.dp.polish.polish`). With a finite ``polish_below`` only a valid
    motion whose objective is below it is polished; ``above``: the polish's (an objective found before). Adds
    each phase's time to ``timings``.
    """
    start = time.perf_counter()
    result = evaluate_motion(problem, times, *motion, meta)
    violation = control_violation(problem, grid, result) if result.ok else ""
    if violation:  # the grid's control range, which the evaluator does not know (a seed can leave it)
        result = result.with_meta(status=Status.CONSTRAINT_VIOLATION, reason=violation)
    timings["evaluate"] = timings.get("evaluate", 0.0) + time.perf_counter() - start
    below = result.ok and result.objective < polish_below if math.isfinite(polish_below) else True
    if polish and below and result.status in repairable and not problem.criterion.peak:  # max_k P is not smooth
        start = time.perf_counter()
        result = polish_result(problem, result, grid, table, objective="samples" if polish is True else polish,
                               basins=basins, above=above)
        timings["polish"] = timings.get("polish", 0.0) + time.perf_counter() - start
    return result


def _best(results: list[Result]) -> int:
    """Index of the result a solve returns: the lowest objective among the ok ones, else the DP's own (0).

    A candidate replaces the one kept so far only when it is ok and lower by more than :data:`SAME_OBJECTIVE`
    (relative): two polishes that end at the same optimum keep the DP's own end.
    """
    best = 0
    for i, result in enumerate(results[1:], start=1):
        if result.status == Status.OK and (results[best].status != Status.OK or result.objective
                                           < results[best].objective * (1.0 - SAME_OBJECTIVE)):
            best = i
    return best


#: Objectives closer than this (relative) are the same optimum (:func:`_best`).
SAME_OBJECTIVE = 1e-9


def _knot_table(problem: Problem, grid: Grid, lattice: StateGrid, progress: bool,
                tables: dict | None) -> DynamicsTable:
    """The knot table of a solve on ``grid``: from ``tables`` (by range and speeds) where an earlier solve built it."""
    bounds = table_bounds(problem, grid)
    speeds = np.max(np.abs(lattice.velocities), axis=0)  # (r,)
    key = (tuple(map(tuple, bounds)), tuple(speeds.tolist()))
    table = (tables or {}).get(key)
    if table is None:
        bar = progress_bar(progress, 1, "IK/dynamics knots")
        done = [0]

        def report(n_done, total):
            bar.total = total
            bar.update(n_done - done[0])
            done[0] = n_done

        table = DynamicsTable(problem.redundancy, problem.q0, bounds, problem.task.duration,
                              grid.knot_position_step, grid.knot_dt, report, clearance=problem.clearance)
        table.mark_rough(weighted_torques(problem, speeds, problem.task.duration))
        bar.close()
        if tables is not None:
            tables[key] = table
    return table


#: The backward pass keeps its stages' node data (r = 1) for the check of the end (:func:`_other_end`, whose
#: cost-to-come pass asks the same positions at the same times) and for the later solves on the same lattice
#: (a retry that closes folds, the DP to another end) while they take at most this many bytes.
KEEP_NODES = 32 * 2**20


def _kept_nodes(tables: dict | None, table: DynamicsTable, lattice: StateGrid) -> dict | None:
    """The dict of kept node data (stage index -> NodeData) of ``lattice`` on ``table`` in ``tables``, or None."""
    if tables is None or lattice.r != 1:
        return None
    key = ("nodes", id(table), lattice.positions.tobytes(), lattice.times.tobytes())
    return tables.setdefault(key, {})


def _arrays(data) -> list:
    """The arrays of a NodeData (its slack may be None)."""
    return [a for a in (data.ok, data.coords, data.slack, *data.poly) if isinstance(a, np.ndarray)]


def _read_only(data):
    """``data`` (a NodeData) with its arrays read-only: kept data cannot be changed by a later user."""
    for array in _arrays(data):
        array.flags.writeable = False
    return data


def _size(data) -> int:
    """Bytes of a NodeData's arrays."""
    return sum(a.nbytes for a in _arrays(data))


def _landing_positions(problem: Problem, grid: Grid, lattice: StateGrid, backend, table: DynamicsTable):
    """Position nodes (n_pos,) where the arm may come to rest at T: feasible at rest, near a fixed end."""
    T = lattice.times[-1]
    final = backend.prepare(build_stage(problem, table.nodes(T, lattice.positions), lattice.velocities))
    land = np.asarray(final.ok).reshape(lattice.shape)[:, lattice.rest].copy()
    if problem.terminal_position is not None:
        tol = problem.terminal_window(grid)
        land &= np.all(np.abs(lattice.positions - problem.terminal_position) <= tol + 1e-12, axis=1)
    return land


def _finish(result: Result, timings: dict) -> Result:
    return result.with_meta(timings={k: float(v) for k, v in timings.items()},
                            peak_rss_bytes=int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024)


_COMPRESSOR: list = []


def _submit(fn, *args):
    """``fn(*args)`` on the policy's compression thread (started on first use): its future."""
    if not _COMPRESSOR:
        _COMPRESSOR.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="jdt_pin-policy"))
    try:
        return _COMPRESSOR[0].submit(fn, *args)
    except BaseException:
        # an interrupt, possibly inside Thread.start() of a worker the executor has not yet registered (Python's
        # exit would then wait on it for ever): shut the executor down, which tells every worker; a fresh one next
        _COMPRESSOR.pop().shutdown(wait=False, cancel_futures=True)
        raise


class Policy:
    """The policy codes of every stage (``uint16`` per node), compressed when they would be large.

    Above :data:`COMPRESS_ABOVE` bytes in all, each stage's codes are kept
    zlib-compressed (level 1; lossless) in blocks of :data:`BLOCK_ROWS`
    position rows, as differences along the position axis — the optimal
    control varies smoothly with the state, and the position step is the
    finer one on large grids, so these are small (on the ``paper`` grid
    half the size of differences along the velocity axis). A stage is
    compressed on a worker thread (zlib releases the GIL) while the
    backward pass builds the next stage's node data, one stage at a time.
    The forward pass reads a few codes a stage (:meth:`code`), and only
    their block is decompressed.
    """

    def __init__(self, n_stages: int, shape: tuple[int, int], compress_above: int | None = None):
        self.shape = shape
        limit = COMPRESS_ABOVE if compress_above is None else compress_above
        self.compressed = n_stages * math.prod(shape) * 2 > limit
        self._stages: list = [None] * n_stages
        self._blocks: dict[tuple[int, int], np.ndarray] = {}
        self._pending = None
        self.block_rows = BLOCK_ROWS

    def store(self, k: int, codes: np.ndarray) -> None:
        """Keep stage ``k``'s codes (n_pos, n_vel)."""
        codes = np.ascontiguousarray(codes, dtype=np.uint16)
        if self.compressed:
            self._settle()  # at most one stage in flight
            self._pending = (k, _submit(self._compress, codes))
        else:
            self._stages[k] = codes

    def _compress(self, codes: np.ndarray) -> list[bytes]:
        # differences along the position axis (modulo 2^16), each block from its own first row
        rows = self.block_rows
        delta = codes.copy()
        delta[1:] -= codes[:-1]
        delta[::rows] = codes[::rows]
        return [zlib.compress(delta[i:i + rows].tobytes(), 1) for i in range(0, len(delta), rows)]

    def _settle(self) -> None:
        """Wait for the stage in flight, if any."""
        if self._pending is not None:
            k, job = self._pending
            self._pending = None
            self._stages[k] = job.result()

    def code(self, k: int, i: int, j: int) -> int:
        """Stage ``k``'s code at position row ``i`` and velocity column ``j``."""
        if not self.compressed:
            return int(self._stages[k][i, j])
        return int(self._block(k, i // self.block_rows)[i % self.block_rows, j])

    def stage(self, k: int) -> np.ndarray:
        """Stage ``k``'s codes (n_pos, n_vel)."""
        if not self.compressed:
            return self._stages[k]
        self._settle()
        return np.concatenate([self._block(k, b) for b in range(len(self._stages[k]))])

    def _block(self, k: int, b: int) -> np.ndarray:
        if (k, b) not in self._blocks:
            self._settle()
            if len(self._blocks) >= 16:  # the forward pass moves on stage by stage: keep only the latest
                self._blocks.clear()
            delta = np.frombuffer(zlib.decompress(self._stages[k][b]), dtype=np.uint16).reshape(-1, self.shape[1])
            self._blocks[k, b] = np.cumsum(delta, axis=0, dtype=np.uint16)
        return self._blocks[k, b]

    @property
    def nbytes(self) -> int:
        """Bytes held (compressed or not)."""
        self._settle()
        return sum(sum(len(b) for b in c) if isinstance(c, list) else c.nbytes for c in self._stages if c is not None)


class Values:
    """The cost-to-go of every stage (float32 per node), and its viability margins, kept when they fit.

    (:func:`~jdt_pin.dp.resources.keeps_values`.) With them the forward pass
    can weigh, at an actual (off-grid) state, the same stage cost plus
    interpolated cost-to-go, with the same landing rule, as the backward
    pass, where the interpolated policy would land where no solve may stand
    (:func:`_guarded`); without them (:attr:`kept` false) it interpolates the
    policy alone.
    """

    def __init__(self, n_stages: int, shape: tuple[int, int], bytes_per_node: int = 4):
        self.kept = keeps_values(n_stages, math.prod(shape), bytes_per_node)
        self._stages: list = [None] * n_stages
        self._margins: list = [None] * n_stages

    def store(self, k: int, V: np.ndarray, margins: np.ndarray | None = None) -> None:
        """Keep stage ``k``'s values and margins (n_pos, n_vel) (nothing when they are not kept)."""
        if self.kept:
            self._stages[k] = V.astype(np.float32)
            self._margins[k] = None if margins is None else margins.astype(np.float32)

    def stage(self, k: int) -> np.ndarray | None:
        """Stage ``k``'s values (float64), or None when they are not kept."""
        V = self._stages[k] if self.kept else None
        return None if V is None else V.astype(float)

    def margins(self, k: int) -> np.ndarray | None:
        """Stage ``k``'s viability margins (float64), or None (not kept, or the backend has none)."""
        M = self._margins[k] if self.kept else None
        return None if M is None else M.astype(float)


def _edges_at(edges: list, k: int) -> np.ndarray | None:
    """Stage ``k``'s position edges as the kernels take them (float64), or None."""
    return None if edges[k] is None else edges[k].astype(float)


def _forward(problem: Problem, table: DynamicsTable, lattice: StateGrid, policy: Policy, backend,
             values: Values | None = None, edges: list | None = None):
    """Reconstruct (x_k, w_k, a_k), each (N + 1, r), from the initial state; and how many steps were guarded.

    Each step interpolates the policy's accelerations at the cell's corners; where the stage values are
    kept (``values``), :func:`_guarded` replaces one that would land where no solve may stand (with the
    landing stage's position ``edges`` of the backward pass, r = 1).
    """
    N, dt, r = lattice.n_steps, lattice.dt, lattice.r
    times = lattice.times
    xs = np.empty((N + 1, r))
    ws = np.empty((N + 1, r))
    accels = np.zeros((N + 1, r))
    x, w = lattice.positions[lattice.start].copy(), np.zeros(r)
    guarded = 0
    # the cell's corners: position bits, then velocity bits, and their local node (i, j) (0 is the actual state)
    local = (2,) * r
    corners = [(bits, (1 + int(np.ravel_multi_index(bits[:r], local)), 1 + int(np.ravel_multi_index(bits[r:], local))))
               for bits in itertools.product((0, 1), repeat=2 * r)]
    for k in range(N):
        xs[k], ws[k] = x, w
        if k == N - 1:
            a = -w / dt
        else:
            # the policy is looked up at the nearest state of the grid's box (the state itself may lie a
            # rounding error or, after interpolation at the feasible boundary, a little outside it)
            box = [np.clip(s, [a[0] for a in axes], [a[-1] for a in axes])
                   for s, axes in ((x, lattice.position_axes), (w, lattice.velocity_axes))]
            located = lattice.locate(*box)
            if any(i < 0 for i, _ in located):
                raise InternalError(f"the forward pass left the grid at stage {k} (x = {x}, w = {w})")
            # local nodes: the actual state first, then the cell's corner positions and velocities
            index = [i for i, _ in located]
            ends = [[a[i], a[min(i + 1, len(a) - 1)]] for a, i in zip(lattice.axes, index)]
            local_x = np.array([x, *itertools.product(*ends[:r])])
            local_w = np.array([w, *itertools.product(*ends[r:])])
            V_next = None if values is None else values.stage(k + 1)
            nodes = backend.prepare(build_stage(problem, table.nodes(times[k], local_x), local_w,
                                                cost=V_next is not None))
            total, weight = np.zeros(r), 0.0
            for bits, (i, j) in corners:
                wt = math.prod(f if b else 1.0 - f for (_, f), b in zip(located, bits))
                if wt == 0.0:
                    continue
                node = [n + b for (n, _), b in zip(located, bits)]
                code = policy.code(k, lattice.flat(node[:r], lattice.position_axes),
                                   lattice.flat(node[r:], lattice.velocity_axes))
                if code >= STOP:
                    continue
                total += wt * backend.acceleration(nodes, int(code), i, j)
                weight += wt
            if weight == 0.0:  # every corner infeasible: the nearest node with a control, at the actual state
                code = _nearest_code(lattice, policy.stage(k), located)
                if code is None:
                    raise InternalError(f"no feasible node at stage {k} in the forward pass")
                total, weight = backend.acceleration(nodes, code, 0, 0), 1.0
            a = backend.clip(nodes, total / weight, w)
            if V_next is not None:
                interpolated = a
                a = _guarded(problem, table, backend, nodes, V_next, times[k + 1], dt, x, w, a, k + 1 == N - 1,
                             None if edges is None else _edges_at(edges, k + 1), values.margins(k + 1))
                guarded += a is not interpolated
        accels[k] = a
        x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
    xs[N], ws[N] = x, np.where(np.abs(w) < 1e-9, 0.0, w)
    return xs, ws, accels, guarded


#: Accelerations the forward pass's guard tries where the interpolated one lands where it may not.
GUARD_CANDIDATES = 65
#: The guard's last resort: where no candidate lands admissibly with a value by the DP's rule (the
#: feasible corners carrying half the weight), the landing value from any feasible corner of more than
#: this weight. Where the DP rides the edge of the inverse kinematics' fold, its rule admits landings
#: past the fold; measured on a random 4R arm (``bench_local.py --family r2`` seed 1, case 6, P2): two of
#: four DP motions went from failing inverse kinematics to valid (4071 and 4474).
RELAXED_WEIGHT = 1e-9


def _guarded(problem: Problem, table: DynamicsTable, backend, nodes, V_next, t_next: float, dt: float, x, w, a,
             last: bool, edges: np.ndarray | None = None, margins: np.ndarray | None = None) -> np.ndarray:
    """The forward step's acceleration ``a``, or a better one where ``a`` lands where no solve may stand.

    ``a`` is kept when its landing (x', w') at ``t_next`` is feasible by the
    DP's rule on ``V_next`` *and* meets every node rule exactly at that state
    (IK, joint position and speed limits, clearance, effort, the stopping
    step's bounds when the next step is the ``last``): the interpolated
    corners lag behind a constraint boundary that moves fast through the
    (t, q_ind) plane, and the DP's rule admits a landing up to half a cell
    past a boundary. Otherwise the step takes, of the DP's own minimiser at
    the actual state and :data:`GUARD_CANDIDATES` accelerations spread over
    the bounds there, the one of least stage cost plus interpolated
    cost-to-go among those that land admissibly; where none has a value by
    the DP's rule, by :data:`RELAXED_WEIGHT`'s; where none has one by that
    either, the one that lands deepest inside the DP's feasible set (the
    largest interpolated viability ``margins``: the strongest braking before
    a joint stop; the DP's minimiser without margins). ``edges`` and
    ``margins``: the landing stage's, as in the backward pass.
    """
    r = len(x)

    def admitted(accelerations):
        A = np.asarray(accelerations, dtype=float).reshape(-1, r)
        X, W = x + w * dt + 0.5 * A * dt * dt, w + A * dt
        landing = backend.prepare(build_stage(problem, table.nodes(t_next, X), W, cost=False))
        return backend.admits(landing, W, last)

    rule = {"edges": edges, "margins": margins}
    if np.isfinite(backend.step_values(nodes, V_next, x, w, a[None, :], **rule)[0]) and admitted(a)[0]:
        return a
    best = backend.best_acceleration(nodes, V_next, x, w, **rule)
    candidates = np.vstack([a[None, :], backend.accelerations(nodes, w, GUARD_CANDIDATES).reshape(-1, r)]
                           + ([] if best is None else [best[None, :]]))
    values = backend.step_values(nodes, V_next, x, w, candidates, **rule)
    landable = admitted(candidates)
    good = np.isfinite(values) & landable
    if not good.any():  # the DP's rule leaves no admissible landing: any feasible corner's value decides
        values = backend.step_values(nodes, V_next, x, w, candidates, min_weight=RELAXED_WEIGHT, **rule)
        good = np.isfinite(values) & landable
    if not good.any():
        if margins is None or not hasattr(backend, "landing_margins"):
            return a if best is None else best
        # the state is past the DP's feasible boundary: the candidate that lands deepest inside it (the strongest
        # braking before a joint stop), among those that meet every node rule where any does
        depth = backend.landing_margins(x, w, candidates, margins)
        depth = np.where(landable, depth, -np.inf) if landable.any() else depth
        return candidates[int(np.argmax(depth))]
    return candidates[good][int(np.argmin(values[good]))]


def _nearest_code(lattice: StateGrid, codes: np.ndarray, located) -> int | None:
    """The policy code of the feasible node of a stage nearest (in cells) to a located state; None if none."""
    grid = codes.reshape([len(a) for a in lattice.axes])
    good = np.argwhere(grid < STOP)
    if len(good) == 0:
        return None
    centre = np.array([i + f for i, f in located])
    return int(grid[tuple(good[np.argmin(np.sum((good - centre) ** 2, axis=1))])])
