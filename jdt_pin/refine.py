r"""Smooth refinement of a DP solution (one independent joint).

The DP's torques jump where its discrete control changes (paper section IV).
:func:`refine` takes the DP motion as the initial guess of a continuous
optimisation: q_ind(t) is a clamped cubic B-spline (so q̈_ind, hence every
joint torque, is continuous), at rest at t = 0 and T by construction
(the first two and the last two coefficients are equal), starting at the
initial configuration, and with zero acceleration at T (the task ends at rest
with zero acceleration too); its free coefficients minimise the same discretised
objective Σ P(t_k) dt as the DP under the same constraints (grid bounds on
the independent state, control bounds, joint speed limits, optional effort
limits, IK feasibility), with SciPy's SLSQP. The dynamics come from the
same interpolated knot table as the DP; the refined motion is then
re-evaluated with Pinocchio like any result.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline
from scipy.optimize import minimize

from .exceptions import JdtPinError
from .problem import Problem
from .result import Result
from .tabulation import DynamicsTable


def max_torque_jump(problem: Problem, result: Result) -> float:
    """Largest change [N·m] of any joint torque caused by the change of the independent acceleration
    between consecutive samples, ``|D(q_k) A_1(q_k) (u_k − u_k−1)|``.

    For the DP (u piecewise constant) that is exactly the torque's jump at
    t_k; for a smooth motion it is the change over one sample interval.
    """
    rmap = problem.redundancy
    ind = rmap.independent_index
    u = result.qdd[:-1, ind]
    worst = 0.0
    for k in range(1, len(u)):
        q, t = result.q[k], float(result.t[k])
        _, A1 = rmap.velocity_map(q, t)  # the acceleration map's A_1 equals V_1
        worst = max(worst, float(np.max(np.abs(problem.robot.inertia(q) @ A1 @ (u[k] - u[k - 1])))))
    return worst


def refine(problem: Problem, result: Result, preset: str = "default", n_coefficients: int | None = None,
           maxiter: int = 150, rest_acceleration: bool = True) -> Result:
    """Refine ``result`` (a DP solution of ``problem``) into a smooth motion; see the module docstring.

    ``rest_acceleration``: also require zero independent acceleration at T
    (smoother torques at the end; False leaves it free).

    The returned result's metadata holds ``refinement``: objective and
    largest torque jump before and after, the optimiser's status and time.
    """
    from .solver import _evaluate

    rmap, task = problem.redundancy, problem.task
    if rmap.r != 1:
        raise JdtPinError("refinement handles one independent joint")
    if not result.ok:
        raise JdtPinError(f"cannot refine a result with status {result.status!r}")
    start = time.perf_counter()
    grid = problem.grid(preset)
    g = grid.joints[rmap.independent_joints[0]]
    ind = int(rmap.independent_index[0])
    times = result.t
    T = float(times[-1])
    dt = float(times[1] - times[0])
    x_dp = problem.robot.coordinates(result.q)[:, ind]
    K = n_coefficients or int(np.clip(len(times) // 2, 8, 60))
    knots = np.concatenate([[0.0] * 4, np.linspace(0.0, T, K - 2)[1:-1], [T] * 4])
    fit = make_lsq_spline(times, x_dp, knots, k=3)
    c0 = fit.c.copy()
    x0 = float(x_dp[0])

    tail = 3 if rest_acceleration else 2  # equal trailing coefficients

    def coefficients(p):
        # c0 = c1: rest at 0; equal trailing coefficients: rest at T (and zero acceleration with 3)
        c = np.empty(K)
        c[0] = c[1] = x0
        c[2:K - tail] = p[:-1]
        c[K - tail:] = p[-1]
        return c

    p_start = np.concatenate([c0[2:K - tail], [np.mean(c0[K - tail:])]])
    table = DynamicsTable(rmap, problem.q0, [[g.position.lower, g.position.upper]], task.duration,
                          grid.knot_position_step, grid.knot_dt)
    effort = problem.robot.effort_limits()
    vlim = problem.robot.velocity_limits()
    vlim = np.where(vlim > 0, vlim, np.inf)
    rows = slice(0, len(times) - 1)
    cache = {}

    def evaluate(p):
        key = p.tobytes()
        if key in cache:
            return cache[key]
        spline = BSpline(knots, coefficients(p), 3)
        x, w, u = spline(times), spline(times, 1), spline(times, 2)
        nd = table.points(times, x[:, None])
        W = w[:, None]
        tau = nd.tau0 + nd.tau1[..., 0] * W + nd.tau2[..., 0, 0] * W**2 + nd.tau_u[..., 0] * u[:, None]
        taud = nd.taud0 + nd.taud1[..., 0] * W + nd.taud2[..., 0, 0] * W**2 + nd.taud_u[..., 0] * u[:, None]
        P = problem.criterion.evaluate(tau, taud)
        objective = float(np.sum(P[rows]) * dt)
        control = tau[:, ind] if problem.control_type == "torque" else u
        velocities = nd.v0 + nd.v1[..., 0] * W
        cons = [
            (control[rows] - g.control.lower), (g.control.upper - control[rows]),
            (x - g.position.lower), (g.position.upper - x),
            (w - g.velocity.lower), (g.velocity.upper - w),
            (vlim - np.abs(velocities)).ravel(),
            np.where(nd.ok, 1.0, -1.0),
        ]
        if problem.effort_limits:
            cons.append((effort - np.abs(tau)).ravel())
        out = (objective, np.concatenate(cons))
        cache.clear()
        cache[key] = out
        return out

    scale = max(evaluate(p_start)[0], 1e-9)
    res = minimize(
        lambda p: evaluate(p)[0] / scale,
        p_start,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda p: evaluate(p)[1]}],
        options={"maxiter": maxiter, "ftol": 1e-10},
    )
    spline = BSpline(knots, coefficients(res.x), 3)
    xs, ws, us = spline(times), spline(times, 1), spline(times, 2)
    ws[-1] = 0.0
    meta = dict(result.meta)
    meta["preset"] = f"{meta.get('preset', preset)}+refined"
    meta["criterion"] = dict(meta.get("criterion", {}), name=f"{problem.criterion.name}_refined")
    refined = _evaluate(problem, times, xs[:, None], ws[:, None], us[:, None], meta)
    refined.meta["refinement"] = {
        "objective_before": result.objective,
        "objective_after": refined.objective,
        "max_torque_jump_before": max_torque_jump(problem, result),
        "max_torque_jump_after": max_torque_jump(problem, refined),
        "optimizer": {"success": bool(res.success), "message": str(res.message), "iterations": int(res.nit)},
        "coefficients": K,
        "time": time.perf_counter() - start,
    }
    refined.meta["timings"] = {"refine": time.perf_counter() - start}
    return refined
