r"""The continuous motion a result stands for, and what happens between its samples.

A :class:`~jdt_pin.results.Result` stores samples t_k. Between them the
independent joints move

* by default, with the constant acceleration ``qdd[k]`` on [t_k, t_k+1)
  (the result format's convention, and exactly how the DP's forward pass
  integrates its controls);
* for a smoothly refined result, along the cubic B-spline stored in
  ``meta.motion`` (a :class:`~jdt_pin.results.SplineMotion`: knots [s],
  coefficients [rad or m]).

Everything else (the dependent joints, the torques) follows from the task
and the redundancy map. Two things are measured along that motion with
Pinocchio, for any result:

* :func:`continuous_integrals` — ∫P dt of the criterion, P1 and P2 by
  Gauss-Legendre quadrature on each sample interval (the stored
  ``objective`` is the left-rectangle sum at the samples, which a motion
  can game between samples; this cannot be gamed);
* :func:`torque_jumps` — the discontinuities of τ: at interior sample
  instants (one-sided limits), and the steps at t = 0 and T from the torque
  that holds the arm at rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from scipy.interpolate import BSpline

from ..errors import ResultError
from ..problem.problem import Problem
from ..results.evaluate import clearance_report
from ..results.meta import ContinuousIntegrals, SplineMotion, TorqueJumps
from ..results.result import Result

#: t (n,) -> (x, w, u), each (n, r): independent coordinates, velocities, accelerations.
#: ``side="left"`` gives the acceleration's limit from the left at a sample instant.
IndependentMotion = Callable[..., tuple]


def spline_motion(knots: np.ndarray, coefficients: np.ndarray) -> SplineMotion:
    """``meta.motion`` of a motion along a cubic B-spline (one independent joint)."""
    return SplineMotion(np.asarray(knots, float).tolist(), np.asarray(coefficients, float).tolist())


def independent_motion(problem: Problem, result: Result) -> IndependentMotion:
    """The independent joints' continuous motion of ``result`` (see the module docstring)."""
    if len(result.t) < 2:
        raise ResultError(f"result has no motion (status {result.status})")
    spec = result.meta.motion
    if spec is not None:
        if spec.kind != "cubic_bspline":
            raise ResultError(f"unknown motion kind {spec.kind!r} in the result (valid: 'cubic_bspline')")
        spline = BSpline(np.asarray(spec.knots), np.asarray(spec.coefficients), 3)

        def along_spline(t, side="right"):
            t = np.atleast_1d(np.asarray(t, float))
            return spline(t)[:, None], spline(t, 1)[:, None], spline(t, 2)[:, None]

        return along_spline

    ind = problem.redundancy.independent_index
    times = result.t
    x = problem.robot.coordinates(result.q)[:, ind]
    w, a = result.qd[:, ind], result.qdd[:, ind]
    last = len(times) - 2

    def piecewise(t, side="right"):
        t = np.atleast_1d(np.asarray(t, float))
        k = np.searchsorted(times, t, side="left" if side == "left" else "right") - 1
        k = np.clip(k, 0, last)
        s = (t - times[k])[:, None]
        return x[k] + w[k] * s + 0.5 * a[k] * s * s, w[k] + a[k] * s, a[k]

    return piecewise


def _whole_arm(problem: Problem, times, motion: IndependentMotion, sides=("right",)):
    """Joint positions and velocities along ``motion`` at ``times``, and the accelerations for each side."""
    rmap, robot = problem.redundancy, problem.robot
    xs, ws, _ = motion(times)
    sols = rmap.trace(times, xs, problem.q0, max_jump=0.5)
    bad = [s for s in sols if not s.ok]
    if bad:
        raise ResultError(f"inverse kinematics failed along the motion: {bad[0].reason}")
    Q = np.array([s.q for s in sols])
    V = np.zeros((len(times), robot.nv))
    accelerations = []
    for side in sides:
        us = motion(times, side=side)[2]
        A = np.zeros_like(V)
        for k, (q, t) in enumerate(zip(Q, times)):
            V[k], A[k] = rmap.joint_motion(q, float(t), ws[k], us[k])
        accelerations.append(A)
    return Q, V, *accelerations


def gauss_nodes(times: np.ndarray, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights [s] of ``order`` points on every interval of ``times``."""
    z, wz = np.polynomial.legendre.leggauss(order)
    t0, h = times[:-1, None], np.diff(times)[:, None]
    return (t0 + 0.5 * h * (z + 1.0)).ravel(), (0.5 * h * wz).ravel()


def continuous_integrals(problem: Problem, result: Result, order: int = 3) -> ContinuousIntegrals:
    """∫P dt of the problem's criterion, of P1 and of P2 [N²·m²·s] along the continuous motion.

    Gauss-Legendre quadrature with ``order`` nodes on each sample interval,
    every node evaluated with Pinocchio (inverse kinematics, RNEA).
    """
    tq, wq = gauss_nodes(result.t, order)
    Q, V, A = _whole_arm(problem, tq, independent_motion(problem, result))
    terms = problem.robot.disturbance_terms(Q, V, A)
    P = problem.criterion.evaluate(terms.torque, terms.disturbance)
    return ContinuousIntegrals(
        objective=float(np.max(P) if problem.criterion.peak else wq @ P),  # a peak criterion: its largest P there
        P1=float(wq @ np.sum(terms.disturbance**2, axis=1)),
        P2=float(wq @ np.sum(terms.torque**2, axis=1)),
        quadrature=f"Gauss-Legendre, {order} nodes per sample interval",
    )


def torque_jumps(problem: Problem, result: Result) -> TorqueJumps:
    """Discontinuities of the joint torques [N·m, N] along the continuous motion.

    Returns (:class:`~jdt_pin.results.TorqueJumps`) ``interior``: the largest jump max_i |τ_i(t_k+) − τ_i(t_k−)|
    over the interior sample instants (and ``interior_time`` [s] where);
    ``start``, ``end``: the largest step max_i |τ_i(0+) − g_i(q_0)| and
    |τ_i(T−) − g_i(q_T)| from the torque that holds the arm at rest;
    ``max_change``: the largest change of a torque between consecutive
    samples (continuous torques change too; a jump does not shrink when the
    motion is sampled more finely, a continuous change does).
    """
    times = result.t
    robot = problem.robot
    Q, V, A_right, A_left = _whole_arm(problem, times, independent_motion(problem, result), ("right", "left"))
    zero = np.zeros_like(V)
    tau_right = robot.disturbance_terms(Q, V, A_right).torque
    tau_left = robot.disturbance_terms(Q, V, A_left).torque
    rest = robot.disturbance_terms(Q, zero, zero).torque
    inner = np.max(np.abs(tau_right[1:-1] - tau_left[1:-1]), axis=1)
    k = int(np.argmax(inner)) + 1 if len(inner) else 0
    return TorqueJumps(
        interior=float(inner.max()) if len(inner) else 0.0,
        interior_time=float(times[k]),
        start=float(np.max(np.abs(tau_right[0] - rest[0]))),
        end=float(np.max(np.abs(tau_left[-1] - rest[-1]))),
        max_change=float(np.max(np.abs(np.diff(tau_right[:-1], axis=0)))) if len(times) > 2 else 0.0,
    )


#: :func:`clearance_between` samples the motion this many times more finely than the result.
BETWEEN_FACTOR = 10


def clearance_between(problem: Problem, result: Result, factor: int = BETWEEN_FACTOR):
    """The result's :class:`~jdt_pin.results.ClearanceReport` with the smallest slack [m] between samples.

    The continuous motion is evaluated on a time grid ``factor`` times finer
    than the samples (inverse kinematics at every point, distances with
    coal). None when the problem has no clearance.
    """
    report = result.meta.clearance
    if problem.clearance is None or report is None:
        return None
    fine = np.linspace(result.t[0], result.t[-1], factor * (len(result.t) - 1) + 1)
    xs, _, _ = independent_motion(problem, result)(fine)
    sols = problem.redundancy.trace(fine, xs, problem.q0, max_jump=0.5)
    if not all(s.ok for s in sols):
        raise ResultError("inverse kinematics failed between the samples")
    finest = clearance_report(problem, fine, np.array([s.q for s in sols]))
    return replace(report, between_min_slack=finest.min_slack, between_time=finest.time, between_factor=int(factor),
                   between_points=finest.points, between_pair=finest.pair, between_min_distance=finest.min_distance)


def annotate(problem: Problem, result: Result) -> Result:
    """A copy of ``result`` with :func:`continuous_integrals`, :func:`torque_jumps` and :func:`clearance_between`.

    (``meta.continuous``, ``meta.torque_jumps``, ``meta.clearance``; shown by ``jdt compare``.)
    A result without a motion (infeasible) is returned as it is.
    """
    if len(result.t) < 2:
        return result
    extra = {}
    if problem.clearance is not None and result.meta.clearance is not None:
        extra["clearance"] = clearance_between(problem, result)
    return result.with_meta(continuous=continuous_integrals(problem, result),
                            torque_jumps=torque_jumps(problem, result), **extra)
