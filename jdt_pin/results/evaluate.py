"""Turn a motion into a :class:`~jdt_pin.results.Result`: everything re-evaluated with Pinocchio.

Whatever produced the motion — the DP's forward pass, a refinement, a local
baseline — the result's torques, criteria, objective and limit checks come
from here, so every result is measured by the same evaluator.
"""

from __future__ import annotations

import numpy as np

from ..problem.problem import Problem
from ..version import __version__
from .meta import ClearanceReport, CriterionInfo, ResultMeta, RobotInfo, Status, TaskInfo
from .result import Result

#: A motion closer than a pair's margin by more than this [m] breaks the clearance (the knot table's
#: interpolation of distances, which the DP and the polish use, is this accurate on the shipped problems).
CLEARANCE_TOLERANCE = 1e-4
#: A sample's P above the problem's ``peak_bound`` by more than this share of it breaks the bound (the DP and the
#: polish bound the knot table's interpolated P; Pinocchio's differs by its interpolation error).
PEAK_TOLERANCE = 1e-3


def problem_meta(problem: Problem, preset: str, **fields) -> ResultMeta:
    """Metadata naming the problem, its robot (enough to rebuild it), its task and criterion, plus ``fields``."""
    robot, task = problem.robot, problem.task
    crit = problem.criterion
    return ResultMeta(
        problem=problem.name,
        problem_file=problem.source,
        preset=preset,
        robot=RobotInfo(
            source=robot.source, urdf=None if robot.urdf_path is None else str(robot.urdf_path),
            ee_frame=task.frame, locked_joints=dict(robot.locked_joints), gravity=robot.gravity.tolist(),
            package_dirs=list(robot.package_dirs), urdf_xml=robot.urdf_xml, joint_limits=dict(robot.joint_limits),
            gravity_feedforward=robot.gravity_feedforward, payload=dict(robot.payload),
        ),
        task=TaskInfo(task.kind, task.frame, task.duration, task.path.positions.tolist(), task.path.scaling.name,
                      task.path.segment_durations.tolist(), task.path.passing),
        criterion=CriterionInfo(
            crit.name, None if crit.weights is None else crit.weights.tolist(),
            None if crit.function is None else getattr(crit.function, "__qualname__", repr(crit.function)),
        ),
        control_type=problem.control_type,
        effort_limits=problem.effort_limits,
        terminal_position=None if problem.terminal_position is None else problem.terminal_position.tolist(),
        terminal_halfwidth=None if problem.terminal_halfwidth is None else [
            None if np.isnan(h) else float(h) for h in problem.terminal_halfwidth],
        obstacles=None if problem.clearance is None else problem.clearance.spec.to_dict(),
        peak_bound=problem.peak_bound,
        version=__version__,
        **fields,
    )


def evaluate_motion(problem: Problem, times, xs, ws, accels, meta: ResultMeta) -> Result:
    """The result of the independent joints' motion (x, w, a at ``times``; each (N, r)).

    The dependent joints come from inverse kinematics along the motion (one
    IK branch, warm-started sample to sample), their velocities and
    accelerations from the redundancy map; then :func:`motion_result`. An IK
    failure gives status ``ik_failed`` with the time and the reason.
    """
    rmap, robot = problem.redundancy, problem.robot
    sols = rmap.trace(times, xs, problem.q0, max_jump=0.5)
    bad = [(k, s) for k, s in enumerate(sols) if not s.ok]
    n = len(times)
    Q = np.array([s.q for s in sols])
    V = np.zeros((n, robot.nv))
    A = np.zeros((n, robot.nv))
    for k, (q, t) in enumerate(zip(Q, times)):
        V[k], A[k] = rmap.joint_motion(q, t, ws[k], accels[k])
    status = None
    if bad:
        status = (Status.IK_FAILED, f"inverse kinematics failed along the solution at t = {times[bad[0][0]]:.4g} s: "
                                    f"{bad[0][1].reason}")
    return motion_result(problem, times, Q, V, A, meta, status)


def motion_result(problem: Problem, times, Q, V, A, meta: ResultMeta,
                  status: tuple[Status, str] | None = None) -> Result:
    """The :class:`~jdt_pin.results.Result` of a whole-arm motion (q, v, a at ``times``), evaluated with Pinocchio.

    τ, τd and its gravity part come from RNEA; P1, P2 and the problem's
    criterion integrate them (left rectangles, the last row excluded); the
    joint limits are checked (status ``constraint_violation``). ``status``
    (status, reason) overrides ``ok``.
    """
    robot, task = problem.robot, problem.task
    terms = robot.disturbance_terms(Q, V, A)
    P1 = np.sum(terms.disturbance**2, axis=1)
    P2 = np.sum(terms.torque**2, axis=1)
    P = problem.criterion.evaluate(terms.torque, terms.disturbance)
    dt = float(times[1] - times[0])
    x_des = np.array([task.desired(t) for t in times])
    x = np.array([task.measure(q) for q in Q])
    task_error = max(float(np.linalg.norm(task.residual(q, t)[0])) for q, t in zip(Q, times))
    violations = limit_violations(problem, Q, V, terms.torque)
    report = clearance_report(problem, times, Q)
    if report is not None and report.min_slack < -CLEARANCE_TOLERANCE:
        violations.append(f"clearance below the margin: {report.pair} at t = {report.time:.4g} s is "
                          f"{report.min_distance:.4g} m apart ({-report.min_slack:.3g} m inside the margin)")
    if problem.peak_bound is not None and len(P) > 1 and P[:-1].max() > problem.peak_bound * (1 + PEAK_TOLERANCE):
        k = int(np.argmax(P[:-1]))
        violations.append(f"P = {P[k]:.6g} at t = {times[k]:.4g} s is above the peak bound {problem.peak_bound:g}")
    name, reason = status or (Status.OK, "")
    if name == Status.OK and violations:
        name, reason = Status.CONSTRAINT_VIOLATION, "; ".join(violations)
    meta = meta.updated(
        status=name,
        reason=reason,
        objective=problem.criterion.objective(P, dt),
        integral_P1=float(np.sum(P1[:-1]) * dt),
        integral_P2=float(np.sum(P2[:-1]) * dt),
        max_task_error=task_error,
        gravity_share=None if robot.gravity_feedforward else float(
            np.sum(terms.gravity[:-1] ** 2) / max(np.sum(terms.disturbance[:-1] ** 2), 1e-300)),
        clearance=report,
    )
    return Result(times, Q, V, A, terms.torque, terms.disturbance, P1, P2, x_des, x,
                  robot.joint_names, problem.redundancy.independent_joints, meta, tau_g=terms.gravity)


def clearance_report(problem: Problem, times, Q) -> ClearanceReport | None:
    """The smallest clearance slack over the configurations ``Q`` at ``times`` (None without clearance)."""
    clearance = problem.clearance
    if clearance is None or len(Q) == 0:
        return None
    slack = clearance.slack(Q)
    k, p = np.unravel_index(int(np.argmin(slack)), slack.shape)
    return ClearanceReport(float(slack[k, p]), float(slack[k, p] + clearance.margins[p]), clearance.pairs[p],
                           float(times[k]), points=clearance.nearest_points(Q[k], int(p)).tolist())


def limit_violations(problem: Problem, Q, V, tau) -> list[str]:
    """Which joint limits (position, speed, and effort when the problem enforces it) the motion breaks."""
    robot = problem.robot
    out = []
    lower, upper = robot.position_limits()
    coords = robot.coordinates(Q)
    if np.any(coords < lower - 1e-9) or np.any(coords > upper + 1e-9):
        out.append("joint position limits exceeded")
    if np.any(np.abs(V) > robot.velocity_limits() * (1 + 1e-6) + 1e-9):
        out.append("joint velocity limits exceeded")
    if problem.effort_limits and np.any(np.abs(tau) > robot.effort_limits() * (1 + 1e-6) + 1e-9):
        out.append("joint effort limits exceeded")
    return out


def empty_result(problem: Problem, meta: ResultMeta) -> Result:
    """A result without motion (infeasible): no rows, ``meta`` says why."""
    robot, m = problem.robot, problem.task.dim
    z = np.zeros((0, robot.nv))
    return Result(np.zeros(0), np.zeros((0, robot.nq)), z, z, z, z, np.zeros(0), np.zeros(0),
                  np.zeros((0, m)), np.zeros((0, m)), robot.joint_names, problem.redundancy.independent_joints, meta)
