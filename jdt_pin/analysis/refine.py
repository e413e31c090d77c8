r"""Smooth refinement of a DP solution (one independent joint).

The DP's torques jump where its discrete control changes (paper section IV).
:func:`refine` takes the DP motion as the initial guess of a continuous
optimisation: q_ind(t) is a clamped cubic B-spline (so q̈_ind, hence every
joint torque, is continuous inside (0, T)), at rest at t = 0 and T by
construction (the first two and the last two coefficients are equal) and
starting at the initial configuration. Its free coefficients minimise the
criterion's integral under the DP's constraints (grid bounds on the
independent state, control bounds, joint position and speed limits, optional effort
limits, IK feasibility, the terminal position if the problem fixes one) with
SciPy's SLSQP. The knots lie on sample instants, every two samples by default.
Every joint's position limits and speed limits are kept with a small margin
(:data:`POSITION_MARGIN`, :data:`SPEED_MARGIN`) so that the re-evaluated
motion does not fail the evaluator's limit check by a rounding error.

The integral is taken by Gauss-Legendre quadrature on every sample interval
(3 nodes), not by the DP's left rectangles: a smooth motion could otherwise
hide a large acceleration between samples (e.g. in the last interval). The
dynamics come from the same interpolated knot table as the DP; the refined
motion is then re-evaluated with Pinocchio like any result, and the spline is
stored in the result (:mod:`jdt_pin.analysis.motion`).

``ends="free"`` leaves the independent acceleration free at t = 0 and T, as
the DP does: the torques step there from the holding torque, as the DP's do.
``ends="rest"`` also makes it zero at both ends (no step at all, at some
cost in the objective).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline
from scipy.optimize import minimize

from ..dp.table import DynamicsTable
from ..errors import ArgumentError, ResultError, format_choices
from ..problem.problem import Problem
from ..progress import progress_bar
from ..results.evaluate import evaluate_motion
from ..results.meta import Refinement, Status
from ..results.result import Result
from .motion import annotate, gauss_nodes, spline_motion

ENDS = ("free", "rest")
#: Margins inside the joint limits [rad or m; fraction of the speed limit], beyond the evaluator's tolerances.
POSITION_MARGIN, SPEED_MARGIN = 1e-6, 1e-5


def refine(problem: Problem, result: Result, preset: str = "default", samples_per_knot: int | None = None,
           maxiter: int = 200, ends: str = "free", progress: bool = False) -> Result:
    """Refine ``result`` (a DP solution of ``problem``) into a smooth motion; see the module docstring.

    Args:
        problem: The problem ``result`` solves (one independent joint).
        result: Its DP solution (status ok).
        preset: Grid preset whose bounds and knot table are used.
        samples_per_knot: Sample intervals between the spline's knots, which lie on
            sample instants (default: 2, more where that would exceed 60 coefficients).
        maxiter: SLSQP iterations.
        ends: ``"free"`` or ``"rest"`` (zero independent acceleration at 0 and T).
        progress: Show a tqdm bar over the optimiser's iterations.

    If the optimiser stops at a point that violates the constraints (by more
    than 1e-6 in their units), the refined result has status
    ``"refinement_infeasible"`` and says which; an iteration limit reached
    at a feasible point keeps status ``"ok"`` (the optimiser's message is in
    the metadata).

    The returned result is annotated (:func:`~jdt_pin.analysis.motion.annotate`:
    continuous integrals and torque jumps in its metadata); ``result`` is not
    changed. Its ``meta.refinement`` (:class:`~jdt_pin.results.Refinement`)
    holds, before and after: the sampled objective (left rectangles, as
    every result reports), the criterion's integral along the continuous
    motion (Gauss-Legendre) and the torque jumps, plus the optimiser's
    status and the time taken [s]. The DP result's figures are those of
    ``result`` under ``problem``'s criterion (``annotate(problem, result)``).
    """
    rmap, task = problem.redundancy, problem.task
    if rmap.r != 1:
        raise ArgumentError(f"refinement handles one independent joint; the problem has {rmap.r} "
                            f"({', '.join(rmap.independent_joints)})")
    if ends not in ENDS:
        raise ArgumentError(f"ends must be one of {format_choices(ENDS)}, got {ends!r}")
    if not result.ok:
        raise ResultError(f"cannot refine a result with status {result.status}")
    start = time.perf_counter()
    grid = problem.grid(preset)
    g = grid.joints[rmap.independent_joints[0]]
    ind = int(rmap.independent_index[0])
    times = result.t
    x_dp = problem.robot.coordinates(result.q)[:, ind]
    n_intervals = len(times) - 1
    step = samples_per_knot or max(2, -(-n_intervals // 57))
    if step < 1:
        raise ArgumentError(f"samples_per_knot must be a positive integer, got {samples_per_knot!r}")
    breaks = times[::step] if n_intervals % step == 0 else np.append(times[::step], times[-1])
    if len(breaks) < 4:
        raise ArgumentError(f"{len(times)} samples are too few to refine with samples_per_knot = {step}")
    knots = np.concatenate([[breaks[0]] * 3, breaks, [breaks[-1]] * 3])
    K = len(knots) - 4
    fit = make_lsq_spline(times, x_dp, knots, k=3)
    x0 = float(x_dp[0])
    # equal leading / trailing coefficients: rest (2) or rest with zero acceleration (3)
    lead = tail = 3 if ends == "rest" else 2
    n_free = K - lead - tail

    def coefficients(p):
        return np.concatenate([[x0] * lead, p[:n_free], [p[-1]] * tail])

    p_start = np.concatenate([fit.c[lead:K - tail], [np.mean(fit.c[K - tail:])]])
    table = DynamicsTable(rmap, problem.q0, [[g.position.lower, g.position.upper]], task.duration,
                          grid.knot_position_step, grid.knot_dt)
    effort = problem.robot.effort_limits()
    vlim = problem.robot.velocity_limits()
    q_lower, q_upper = problem.robot.position_limits()
    finite = np.isfinite(q_lower) & np.isfinite(q_upper)
    terminal_tol = float(problem.terminal_window(grid)[0])  # r = 1
    tq, wq = gauss_nodes(times)
    n_q = len(tq)
    t_all = np.concatenate([tq, times])  # quadrature nodes, then the samples (for the constraints)
    cache = {}

    def evaluate(p):
        key = p.tobytes()
        if key not in cache:
            spline = BSpline(knots, coefficients(p), 3)
            x, w, u = spline(t_all), spline(t_all, 1), spline(t_all, 2)
            nd = table.points(t_all, x[:, None])
            W, U = w[:, None], u[:, None]
            velocities, tau, taud = nd.poly.velocity(W), nd.poly.torque(W, U), nd.poly.disturbance(W, U)
            objective = float(wq @ problem.criterion.evaluate(tau[:n_q], taud[:n_q]))
            control = tau[:, ind] if problem.control_type == "torque" else u
            cons = [
                control - g.control.lower, g.control.upper - control,
                x - g.position.lower, g.position.upper - x,
                w - g.velocity.lower, g.velocity.upper - w,
                (vlim * (1 - SPEED_MARGIN) - np.abs(velocities)).ravel(),
                (nd.coords[:, finite] - q_lower[finite] - POSITION_MARGIN).ravel(),
                (q_upper[finite] - nd.coords[:, finite] - POSITION_MARGIN).ravel(),
                np.where(nd.ok, 1.0, -1.0),
            ]
            if problem.effort_limits:
                cons.append((effort - np.abs(tau)).ravel())
            if problem.terminal_position is not None:  # x(T) = p[-1] within the DP's tolerance
                offset = p[-1] - problem.terminal_position[0]
                cons.append(np.array([terminal_tol - offset, terminal_tol + offset]))
            cache.clear()
            cache[key] = (objective, np.concatenate(cons))
        return cache[key]

    scale = max(evaluate(p_start)[0], 1e-9)
    bar = progress_bar(progress, maxiter, "refine (SLSQP iterations)")
    try:
        res = minimize(
            lambda p: evaluate(p)[0] / scale,
            p_start,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda p: evaluate(p)[1]}],
            options={"maxiter": maxiter, "ftol": 1e-10},
            callback=lambda *_: bar.update(),
        )
    finally:
        bar.close()
    violation = max(0.0, -float(np.min(evaluate(res.x)[1])))
    c = coefficients(res.x)
    spline = BSpline(knots, c, 3)
    xs, ws, us = spline(times), spline(times, 1), spline(times, 2)
    ws[-1] = us[-1] = 0.0  # the last row: at rest at T (the result format's convention)
    criterion = result.meta.criterion
    meta = result.meta.updated(
        preset=f"{result.meta.preset or preset}+refined",
        criterion=None if criterion is None else replace(criterion, name=f"{problem.criterion.name}_refined"),
        motion=spline_motion(knots, c), continuous=None, torque_jumps=None,
    )
    refined = annotate(problem, evaluate_motion(problem, times, xs[:, None], ws[:, None], us[:, None], meta))
    before = result
    if result.meta.continuous is None or result.meta.criterion is None or \
            result.meta.criterion.name != problem.criterion.name:
        before = annotate(problem, result)  # its integral under this problem's criterion
    elapsed = time.perf_counter() - start
    refinement = Refinement(
        ends=ends,
        objective_before=before.objective,
        objective_after=refined.objective,
        continuous_before=before.meta.continuous.objective,
        continuous_after=refined.meta.continuous.objective,
        jumps_before=before.meta.torque_jumps,
        jumps_after=refined.meta.torque_jumps,
        optimizer={"success": bool(res.success), "message": str(res.message), "iterations": int(res.nit),
                   "constraint_violation": violation},
        coefficients=K,
        time=elapsed,
    )
    changes = {"refinement": refinement, "timings": {"refine": elapsed}}
    if violation > 1e-6 and refined.ok:
        changes.update(status=Status.REFINEMENT_INFEASIBLE,
                       reason=f"the optimiser stopped ({res.message}) at a point violating the constraints "
                              f"by {violation:.3g} (grid bounds, control bounds, joint position, speed or effort "
                              "limits)")
    return refined.with_meta(**changes)
