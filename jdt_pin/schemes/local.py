r"""Local (instantaneous) redundancy resolution, integrated along the same task path.

What users would otherwise use, in the results format of the DP:

* ``"min_velocity"`` — minimum-norm joint velocity (resolved rate):
  q̇ = J⁺ (ẋ_d + K_p e), integrated at the velocity level;
* ``"local_torque"`` — Hollerbach & Suh's local torque minimisation: at each
  instant, q̈ minimises ‖τ‖² = ‖D q̈ + h‖² subject to J q̈ = ẍ_c − J̇q̇;
* ``"local_disturbance"`` — the same with ‖τd‖² = ‖(D − diag D̂) q̈ + h‖².

The acceleration-level schemes command ẍ_c = ẍ_d + K_d (ẋ_d − ẋ) + K_p e,
where e is the task error, so integration error cannot drift off the path.
All start from the problem's initial configuration at rest and are
integrated with RK4 at a fixed step (<= 1 ms). Local torque minimisation is
known to go unstable on long paths (joint velocities grow in the null
space); a run that diverges or leaves the joint limits is reported with that
status and the time it happened, not hidden.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from ..errors import ArgumentError, format_choices
from ..model.dynamics import inertia_matrix
from ..problem.problem import Problem
from ..results.evaluate import motion_result, problem_meta
from ..results.meta import CriterionInfo, Status
from ..results.result import Result
from .integrate import rk4_step

METHODS = ("min_velocity", "local_torque", "local_disturbance")
#: Task-error feedback of the local schemes [1/s^2, 1/s].
KP, KD = 400.0, 40.0
#: Singular values of the task Jacobian below this fraction of the largest are dropped (numpy's ``pinv``).
PINV_RCOND = 1e-15


def _task_state(task, q, v, t):
    """Task error e, Jacobian J, velocity error, and drift J̇v at (q, v, t)."""
    err, _ = task.residual(q, t)
    J = task.jacobian(q)
    ref = task.reference(t)
    return -err, J, ref.velocity - J @ v, task.drift(q, v), ref


def local_acceleration(problem: Problem, weight: str):
    """q̈(q, v, t) minimising ‖E q̈ + h‖² subject to J q̈ = b (E = D or D − diag D̂)."""
    robot, task = problem.robot, problem.task
    model, data = robot.model, robot.model.createData()
    d_hat = robot.constant_inertia()

    def accel(coords, v, t):
        q = robot.configuration(coords)
        e, J, de, drift, ref = _task_state(task, q, v, t)
        b = ref.acceleration + KD * de + KP * e - drift
        M = inertia_matrix(model, data, q)
        h = pin.nonLinearEffects(model, data, q, v)
        if weight == "disturbance" and robot.gravity_feedforward:  # g(q) is fed forward: no disturbance
            h = h - pin.computeGeneralizedGravity(model, data, q)
        E = M - np.diag(d_hat) if weight == "disturbance" else M
        # one SVD gives both the minimum-norm solution (J⁺ b, singular values below numpy's pinv cut-off
        # dropped) and the null-space basis N (n, r)
        U, S, vt = np.linalg.svd(J)
        m = J.shape[0]
        S_inv = np.divide(1.0, S, out=np.zeros_like(S), where=S > PINV_RCOND * S.max(initial=0.0))
        particular = vt[:m].T @ (S_inv * (U.T @ b))
        N = vt[m:].T
        z = -np.linalg.lstsq(E @ N, E @ particular + h, rcond=None)[0]
        return particular + N @ z

    return accel


def _velocity_min_norm(problem: Problem):
    """q̇(q, t) = J⁺ (ẋ_d + K_p e)."""
    robot, task = problem.robot, problem.task
    kp = np.sqrt(KP)

    def velocity(coords, t):
        q = robot.configuration(coords)
        err, _ = task.residual(q, t)
        return np.linalg.pinv(task.jacobian(q)) @ (task.reference(t).velocity - kp * err)

    return velocity


def run_baseline(problem: Problem, method: str, n_samples: int | None = None, dt: float = 1e-3) -> Result:
    """Integrate a local scheme along the problem's task; returns a :class:`~jdt_pin.results.Result`.

    Args:
        problem: The problem (its criterion only sets the reported objective).
        method: One of ``"min_velocity"``, ``"local_torque"``, ``"local_disturbance"``.
        n_samples: Rows of the result (default: as the ``default`` grid's stages, else 101).
        dt: Largest integration step [s]; the step used divides the sample interval.
    """
    if method not in METHODS:
        raise ArgumentError(f"unknown baseline {method!r}; valid choices: {format_choices(METHODS)}")
    robot, task = problem.robot, problem.task
    start = time.perf_counter()
    T = task.duration
    if n_samples is None:
        n_samples = problem.grid("default").stages(T)[0] + 1 if "default" in problem.presets else 101
    times = np.linspace(0.0, T, n_samples)
    sub = max(1, int(np.ceil((times[1] - times[0]) / dt - 1e-9)))
    h = (times[1] - times[0]) / sub
    vlim = robot.velocity_limits()
    nv = robot.nv
    x = robot.coordinates(problem.q0)
    v = np.zeros(nv)
    Q, V, A = [], [], []
    status = None
    if method == "min_velocity":
        f = _velocity_min_norm(problem)

        def deriv(xc, vc, t):  # velocity level: v is f(x, t); its derivative by a central difference
            vel = f(xc, t)
            eps = 1e-6
            acc = (f(xc + eps * vel, t + eps) - f(xc - eps * vel, t - eps)) / (2 * eps)
            return vel, acc
    else:
        g = local_acceleration(problem, "disturbance" if method == "local_disturbance" else "torque")

        def deriv(xc, vc, t):
            return vc, g(xc, vc, t)

    for k, t in enumerate(times):
        vel, acc = deriv(x, v, t)
        if method == "min_velocity":
            v = vel
        Q.append(robot.configuration(x))
        V.append(v.copy())
        A.append(acc)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v)) and np.all(np.isfinite(acc))):
            status = (Status.DIVERGED, f"the state became non-finite at t = {t:.4g} s")
            break
        if np.any(np.abs(v) > 10 * vlim):
            status = (Status.DIVERGED, f"joint speeds exceeded 10x their limits at t = {t:.4g} s")
            break
        if k == len(times) - 1:
            break
        try:
            for s in range(sub):
                if method == "min_velocity":
                    x = rk4_step(lambda ts, y: f(y, ts), t + s * h, x, h)
                else:
                    state = rk4_step(lambda ts, y: np.concatenate([y[nv:], g(y[:nv], y[nv:], ts)]),
                                     t + s * h, np.concatenate([x, v]), h)
                    x, v = state[:nv], state[nv:]
        except np.linalg.LinAlgError:  # the state went non-finite inside a step (a singular or NaN Jacobian)
            status = (Status.DIVERGED, f"the integration broke down after t = {t:.4g} s (singular or "
                                       "non-finite Jacobian)")
            break
    n = len(Q)
    meta = problem_meta(problem, f"baseline:{method}", method=method, integration_step=h).updated(
        criterion=CriterionInfo(method), control_type=None, effort_limits=None, terminal_position=None)
    if n < 2:
        raise ArgumentError(f"{method}: the run failed at the first sample: {status[1] if status else ''}")
    result = motion_result(problem, times[:n], np.array(Q), np.array(V), np.array(A), meta, status)
    # the task ends at rest; a local scheme need not (its null-space motion goes on)
    return result.with_meta(timings={"integrate": time.perf_counter() - start},
                            final_joint_speed=float(np.max(np.abs(result.qd[-1]))))
