r"""Redundancy parameterization: independent joints -> full joint motion.

A task of dimension m on an arm with n joints leaves r = n - m joints free.
The user names r *independent* joints; the m *dependent* joints follow from
the task (paper section III):

* position: for given independent coordinates and time t, inverse kinematics
  (damped Newton with Pinocchio frame Jacobians, warm-started from a
  neighbouring solution so the IK branch stays continuous) gives ``q``;
* velocity: :math:`\dot q = v_0 + V_1 \dot q_{ind}` from
  :math:`J_{dep}\dot q_{dep} + J_{ind}\dot q_{ind} = \dot x_d`;
* acceleration: :math:`\ddot q = a_0(\dot q) + A_1 \ddot q_{ind}` from
  :math:`J\ddot q + \dot J\dot q = \ddot x_d`.

For a fixed node (q_ind, t), everything is a polynomial in the independent
velocity w and acceleration u: ``q_dot`` is affine in w; ``q_ddot``, the
torque and the disturbance torque are quadratic in w and affine in u.
:meth:`RedundancyMap.dynamics_polynomial` returns those coefficients exactly
(a :class:`~jdt_pin.redundancy.polynomial.NodePolynomial`)
from a handful of Pinocchio calls, so a solver can evaluate the dynamics for
any (w, u) without calling Pinocchio again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..errors import RedundancyError, format_choices
from ..model.robot import Robot
from ..task.end_effector import EndEffectorTask
from .newton import damped_newton_update
from .polynomial import NodePolynomial


@dataclass
class IKSolution:
    """Result of solving the dependent joints at one node (q_ind, t).

    Attributes:
        q: Configuration (nq,) — the last iterate when not ``ok``.
        status: ``"ok"``, ``"unreachable"`` (Newton did not converge),
            ``"singular"`` (dependent Jacobian near singular at the solution) or
            ``"branch_jump"`` (the solution moved further than ``max_jump``
            from the warm start).
        reason: Human-readable explanation ("" when ok).
        residual: Final task error norm [m; rad].
        iterations: Newton iterations used.
        sigma_min: Smallest singular value of the dependent Jacobian J_dep at
            ``q`` when it is near ``singular_threshold`` (an SVD); elsewhere the
            lower bound |det J_dep| / |J_dep|_F^(m-1), which is cheaper and
            already certifies a regular node.
    """

    q: np.ndarray
    status: str
    reason: str = ""
    residual: float = np.nan
    iterations: int = 0
    sigma_min: float = np.nan

    @property
    def ok(self) -> bool:
        """True when the node is feasible."""
        return self.status == "ok"


#: Newton iterations without halving the best task error after which a target is unreachable.
STAGNATION_ITERATIONS = 6
#: A bound [1/m] on the task's second derivative in the joints (|e(q + s)| <= NEWTON_CURVATURE |s|^2
#: after a full Newton step s): once it puts the next error below the tolerance, the step is the last
#: one and the error is not evaluated again. The task error's curvature is the reach (about 1 m) for
#: positions and 1 for rotations, so 100 leaves two orders of magnitude.
NEWTON_CURVATURE = 100.0
#: Substeps tried, in turn, between two nodes of :meth:`RedundancyMap.trace` whose direct solve fails.
TRACE_SUBSTEPS = (4, 16)


@dataclass
class RedundancyMap:
    """Maps the independent joints' motion to the whole arm's, along a task.

    Args:
        task: The end-effector task (m = task.dim).
        independent_joints: Names of the r = nv - m independent joints.
        tolerance: Inverse-kinematics convergence threshold on the task error
            norm [m; rad].
        max_iterations: Newton iterations before a node is ``unreachable``.
        singular_threshold: Smallest singular value of the dependent Jacobian
            [m/rad, m/m or rad/rad] below which a node is ``singular``.
        max_newton_step: Largest joint step of one Newton iteration [rad or m].
    """

    task: EndEffectorTask
    independent_joints: Sequence[str]
    tolerance: float = 1e-12
    max_iterations: int = 50
    singular_threshold: float = 1e-6
    max_newton_step: float = 0.5
    independent_index: np.ndarray = field(init=False)
    dependent_index: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        robot = self.task.robot
        given = self.independent_joints
        names = [given] if isinstance(given, str) else list(given)
        for name in names:
            robot.joint_index(name)  # unknown joint -> JointNotFoundError listing the joints
        if len(set(names)) != len(names):
            raise RedundancyError(f"independent joints are repeated: {names}")
        r = robot.nv - self.task.dim
        if r < 1:
            raise RedundancyError(
                f"the robot has {robot.nv} joints and the {self.task.kind!r} task needs "
                f"{self.task.dim}: it is not redundant (n - m = {r}); use a smaller task"
            )
        if len(names) != r:
            raise RedundancyError(
                f"{len(names)} independent joint(s) given ({', '.join(names) or 'none'}), but "
                f"n - m = {robot.nv} - {self.task.dim} = {r}: name exactly {r} of "
                f"{format_choices(robot.joint_names)}"
            )
        self.independent_joints = tuple(names)
        self.independent_index = np.array([robot.joint_index(n) for n in names], dtype=int)
        self.dependent_index = np.array(
            [i for i in range(robot.nv) if i not in set(self.independent_index)], dtype=int
        )

    # --------------------------------------------------------------- facts
    @property
    def robot(self) -> Robot:
        """The task's robot."""
        return self.task.robot

    @property
    def r(self) -> int:
        """Number of independent joints (degree of redundancy)."""
        return len(self.independent_index)

    @property
    def dependent_joints(self) -> tuple[str, ...]:
        """Names of the dependent joints, in velocity order."""
        return tuple(self.robot.joint_names[i] for i in self.dependent_index)

    # ------------------------------------------------------- coordinates
    def independent_coordinates(self, q: np.ndarray) -> np.ndarray:
        """Coordinates (r,) [rad or m] of the independent joints at ``q``."""
        return self.robot.coordinates(q)[self.independent_index]

    def with_independent(self, q: np.ndarray, q_ind) -> np.ndarray:
        """``q`` with the independent joints set to coordinates ``q_ind`` (r,)."""
        q = np.asarray(q, dtype=float)
        dq = np.zeros(self.robot.nv)
        ind = self.independent_index
        dq[ind] = np.atleast_1d(np.asarray(q_ind, dtype=float)) - self.robot.coordinates(q)[ind]
        return pin.integrate(self.robot.model, q, dq)

    # -------------------------------------------------------------- IK
    def branch(self, q: np.ndarray) -> float:
        """Sign (+1 or -1) of det(J_dep) at ``q``: constant on one IK branch of the dependent joints.

        Two solutions of the same (q_ind, t) with opposite signs lie on different
        branches (e.g. elbow up / elbow down), separated by a singularity.
        """
        J = self.task.jacobian(q)
        return float(np.sign(np.linalg.det(J[:, self.dependent_index])))

    def solve(self, q_ind, t: float, q_guess: np.ndarray, max_jump: float | None = None,
              branch: float | None = None, tolerance: float | None = None) -> IKSolution:
        """Dependent joints for independent coordinates ``q_ind`` at time ``t`` [s].

        Damped Newton on the task error, started from ``q_guess`` (nq,) with
        its independent joints replaced by ``q_ind``. Never raises for an
        infeasible node: the status says why.

        Args:
            q_ind: Independent coordinates (r,) [rad or m].
            t: Time [s].
            q_guess: Warm start, typically the solution at a neighbouring node.
            max_jump: If given, a solution whose dependent joints moved more
                than this [rad or m] from the warm start is a ``branch_jump``.
            branch: If given (+1 or -1, see :meth:`branch`), a solution on the
                other side of a singularity is a ``branch_jump``.
            tolerance: Convergence threshold on the task error norm [m; rad]
                for this call (default: the map's ``tolerance``). A full
                Newton step s with ``NEWTON_CURVATURE`` |s|^2 below it ends
                the solve without another evaluation (the error is then
                that bound).
        """
        model = self.robot.model
        dep = self.dependent_index
        q = self.with_independent(q_guess, q_ind)
        q_start = q
        err_norm = np.inf
        converged = False
        it = 0
        tolerance = self.tolerance if tolerance is None else float(tolerance)
        best, since_best = np.inf, 0
        for it in range(1, self.max_iterations + 2):
            err, J = self.task.residual(q, t)
            dq, err_norm, step_sq, det, norm = damped_newton_update(J, dep, err, self.max_newton_step, tolerance)
            if err_norm < tolerance:
                converged = True
                break
            if not (math.isfinite(err_norm) and math.isfinite(step_sq)) or it > self.max_iterations:
                break
            # Newton converging (even with capped steps) halves the error within a few
            # iterations; an error that does not is an unreachable target, not a slow one.
            if err_norm < 0.5 * best:
                best, since_best = err_norm, 0
            else:
                since_best += 1
                if since_best >= STAGNATION_ITERATIONS:
                    break
            q = pin.integrate(model, q, dq)
            predicted = NEWTON_CURVATURE * step_sq
            if predicted < tolerance and predicted < err_norm:  # quadratic convergence: below the tolerance now
                err_norm, converged = predicted, True
                break
        it = min(it, self.max_iterations)
        if not converged:
            return IKSolution(
                q,
                "unreachable",
                f"inverse kinematics did not converge in {it} iterations "
                f"(task error {err_norm:.3g}) at t = {t:.6g} s, q_ind = {np.atleast_1d(q_ind).tolist()}",
                err_norm,
                it,
            )
        # det and norm: of J_dep at the last evaluated point (damped_newton_update)
        # sigma_min >= |det| / sigma_max^(m-1) >= |det| / |J_dep|_F^(m-1): an SVD only near the threshold
        sigma_min = abs(det) / max(norm, 1e-300) ** (len(dep) - 1)
        if sigma_min < self.singular_threshold:
            sigma_min = float(np.linalg.svd(J[:, dep], compute_uv=False)[-1])
        if sigma_min < self.singular_threshold:
            return IKSolution(
                q, "singular", f"dependent Jacobian is singular (sigma_min = {sigma_min:.3g}) at t = {t:.6g} s",
                err_norm, it, sigma_min,
            )
        if branch is not None and np.sign(det) != branch:
            return IKSolution(
                q, "branch_jump", f"the solution at t = {t:.6g} s is on another IK branch (det J_dep changed sign)",
                err_norm, it, sigma_min,
            )
        if max_jump is not None:
            jump = float(np.abs(pin.difference(model, q_start, q)[dep]).max())
            if jump > max_jump:
                return IKSolution(
                    q, "branch_jump",
                    f"dependent joints moved {jump:.3g} from the warm start (max_jump = {max_jump:g})",
                    err_norm, it, sigma_min,
                )
        return IKSolution(q, "ok", "", err_norm, it, sigma_min)

    def trace(self, times, q_ind, q_start: np.ndarray, max_jump: float | None = None,
              same_branch: bool = True) -> list[IKSolution]:
        """Solve along a sequence of nodes, each warm-started from the previous solution.

        Args:
            times: Times (N,) [s].
            q_ind: Independent coordinates (N, r) or (N,) for r = 1.
            q_start: Configuration on the desired branch (e.g. the initial one).
            max_jump: Passed to :meth:`solve` (flag branch jumps between nodes).
            same_branch: Flag solutions on another IK branch than ``q_start``'s.

        Returns:
            One :class:`IKSolution` per node; after an infeasible node the next
            one is still warm-started from the last feasible solution.

        A node that fails from the previous node's solution (its dependent
        joints moved more than ``max_jump``, or Newton did not converge) is
        approached from the previous node in :data:`TRACE_SUBSTEPS` equal
        steps of (t, q_ind), each checked the same way: a fast motion between
        coarse samples is then told from a jump to another branch.
        """
        times = np.asarray(times, dtype=float)
        q_ind = np.asarray(q_ind, dtype=float).reshape(len(times), -1)
        guess = np.asarray(q_start, dtype=float)
        branch = self.branch(guess) if same_branch else None
        out = []
        previous = None  # (t, q_ind) of the last solved node
        for t, qi in zip(times, q_ind):
            sol = self.solve(qi, t, guess, max_jump=max_jump, branch=branch)
            if not sol.ok and previous is not None and sol.status in ("branch_jump", "unreachable"):
                sol = self._continue(previous, (t, qi), guess, max_jump, branch) or sol
            out.append(sol)
            if sol.ok:
                guess, previous = sol.q, (t, qi)
        return out

    def _continue(self, start, end, guess, max_jump, branch) -> IKSolution | None:
        """The solution at ``end`` = (t, q_ind) reached from ``guess`` (solved at ``start``) in substeps, or None."""
        for substeps in TRACE_SUBSTEPS:
            sol = self.walk(start, end, guess, substeps, max_jump=max_jump, branch=branch)
            if sol.ok:
                return sol
        return None

    def walk(self, start, end, guess: np.ndarray, steps: int, max_jump: float | None = None,
             branch: float | None = None, tolerance: float | None = None) -> IKSolution:
        """:meth:`solve` at ``end`` = (t [s], q_ind), approached from ``guess`` (solved at ``start``) in equal steps.

        Each of the ``steps`` solves along the segment (t, q_ind) from ``start`` to ``end`` is warm-started
        from the one before, with :meth:`solve`'s checks; the first that fails is returned, else the last.
        """
        (t0, x0), (t1, x1) = start, end
        x0, x1 = np.asarray(x0, dtype=float), np.asarray(x1, dtype=float)
        q = guess
        for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
            sol = self.solve(x0 + s * (x1 - x0), t0 + s * (t1 - t0), q, max_jump=max_jump, branch=branch,
                             tolerance=tolerance)
            if not sol.ok:
                return sol
            q = sol.q
        return sol

    # ------------------------------------------------------- rate maps
    def _split_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        J = self.task.jacobian(q)
        return J[:, self.dependent_index], J[:, self.independent_index]

    def _rate_map(self, q: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(r0, R1)`` with rates r = r0 + R1 r_ind solving J_dep r_dep + J_ind r_ind = target."""
        J_dep, J_ind = self._split_jacobian(q)
        sol = np.linalg.solve(J_dep, np.column_stack([target, -J_ind]))
        r0 = np.zeros(self.robot.nv)
        R1 = np.zeros((self.robot.nv, self.r))
        r0[self.dependent_index] = sol[:, 0]
        R1[self.dependent_index] = sol[:, 1:]
        R1[self.independent_index] = np.eye(self.r)
        return r0, R1

    def velocity_map(self, q: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        r"""``(v0, V1)`` with :math:`\dot q = v_0 + V_1 \dot q_{ind}`: shapes (nv,), (nv, r)."""
        return self._rate_map(q, self.task.reference(t).velocity)

    def acceleration_map(self, q: np.ndarray, v: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        r"""``(a0, A1)`` with :math:`\ddot q = a_0 + A_1 \ddot q_{ind}` at velocity ``v`` (nv,)."""
        return self._rate_map(q, self.task.reference(t).acceleration - self.task.drift(q, v))

    def joint_motion(self, q: np.ndarray, t: float, qd_ind, qdd_ind) -> tuple[np.ndarray, np.ndarray]:
        """Joint velocity and acceleration (nv,) for independent velocity/acceleration (r,)."""
        v0, V1 = self.velocity_map(q, t)
        v = v0 + V1 @ np.atleast_1d(qd_ind)
        a0, A1 = self.acceleration_map(q, v, t)
        return v, a0 + A1 @ np.atleast_1d(qdd_ind)

    # ------------------------------------------------ polynomial structure
    def dynamics_polynomial(self, q: np.ndarray, t: float, scale: float = 1.0) -> NodePolynomial:
        """Exact coefficients of the node's motion and torques in (w, u): see :class:`NodePolynomial`.

        The velocity-dependent part is quadratic in w, so it is recovered
        exactly (to rounding) from its values at the stencil 0, ±h e_i,
        h (e_i + e_j) with h = ``scale`` [rad/s or m/s]; the u terms are
        linear: D(q) A_1 from CRBA. About 1 + 2r + r(r-1)/2 RNEA calls.
        """
        batch = self.dynamics_polynomials(np.asarray(q, dtype=float)[None], t, scale)
        return NodePolynomial(*(coefficients[0] for coefficients in batch))

    def dynamics_polynomials(self, qs: np.ndarray, t, scale: float = 1.0) -> NodePolynomial:
        """:meth:`dynamics_polynomial` for n configurations ``qs`` (n, nq) at one time ``t`` or at times ``t`` (n,).

        Every field gets a leading axis of length n. Pinocchio is called per
        configuration for Jacobians, drifts and CRBA, and once (in parallel)
        for all RNEA evaluations; the linear algebra is batched.
        """
        robot, task, r, h = self.robot, self.task, self.r, float(scale)
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        n, nv = qs.shape[0], robot.nv
        dep, ind = self.dependent_index, self.independent_index
        if np.ndim(t) == 0:
            ref = task.reference(float(t))
            ref_velocity, ref_acceleration = ref.velocity[None, :], ref.acceleration[None, :]
        else:
            refs = [task.reference(float(tk)) for tk in np.asarray(t, dtype=float)]
            ref_velocity = np.array([ref.velocity for ref in refs])
            ref_acceleration = np.array([ref.acceleration for ref in refs])
        J = np.array([task.jacobian(q) for q in qs])  # (n, m, nv)
        J_inv = np.linalg.inv(J[:, :, dep])  # (n, m, m)
        v0 = np.zeros((n, nv))
        V1 = np.zeros((n, nv, r))
        v0[:, dep] = np.einsum("nij,nj->ni", J_inv, np.broadcast_to(ref_velocity, (n, ref_velocity.shape[1])))
        V1[:, dep] = -J_inv @ J[:, :, ind]
        V1[:, ind] = np.eye(r)
        # Stencil of independent velocities: 0, +h e_i, -h e_i, h (e_i + e_j).
        eye = np.eye(r)
        stencil = [np.zeros(r)] + [h * eye[i] for i in range(r)] + [-h * eye[i] for i in range(r)]
        pairs = [(i, j) for i in range(r) for j in range(i + 1, r)]
        stencil += [h * (eye[i] + eye[j]) for i, j in pairs]
        W = np.array(stencil)  # (S, r)
        S = len(W)
        V = v0[:, None, :] + np.einsum("nvr,sr->nsv", V1, W)  # (n, S, nv)
        drift = np.array([[task.drift(q, V[k, s]) for s in range(S)] for k, q in enumerate(qs)])  # (n, S, m)
        A = np.zeros((n, S, nv))
        A[:, :, dep] = np.einsum("nij,nsj->nsi", J_inv, ref_acceleration[:, None, :] - drift)
        Q = np.repeat(qs, S, axis=0)
        split = robot.disturbance_model
        tau = split.torque(Q, V.reshape(n * S, nv), A.reshape(n * S, nv)).reshape(n, S, nv)
        taud = tau - split.constant_inertia * A
        if split.gravity_fed_forward:  # the servos feed g(q) forward: no disturbance (g does not depend on w, u)
            taud = taud - split.gravity_torque(qs)[:, None, :]
        F = np.concatenate([A, tau, taud], axis=2)  # (n, S, 3 nv)
        f0 = F[:, 0]
        fp, fm = F[:, 1 : 1 + r], F[:, 1 + r : 1 + 2 * r]
        lin = np.moveaxis((fp - fm) / (2.0 * h), 1, 2)  # (n, 3nv, r)
        quad = np.zeros((n, 3 * nv, r, r))
        for i in range(r):
            quad[:, :, i, i] = (fp[:, i] + fm[:, i] - 2.0 * f0) / (2.0 * h * h)
        for p, (i, j) in enumerate(pairs):
            fij = F[:, 1 + 2 * r + p]
            cross = (fij - f0 - h * (lin[:, :, i] + lin[:, :, j])) / (h * h) - quad[:, :, i, i] - quad[:, :, j, j]
            quad[:, :, i, j] = quad[:, :, j, i] = 0.5 * cross
        M = np.array([robot.inertia(q) for q in qs])
        tau_u = M @ V1  # the acceleration map's A_1 equals V_1
        taud_u = tau_u - split.constant_inertia[:, None] * V1
        a_u = V1.copy()
        b = [slice(0, nv), slice(nv, 2 * nv), slice(2 * nv, 3 * nv)]
        return NodePolynomial(
            v0, V1,
            f0[:, b[0]], lin[:, b[0]], quad[:, b[0]], a_u,
            f0[:, b[1]], lin[:, b[1]], quad[:, b[1]], tau_u,
            f0[:, b[2]], lin[:, b[2]], quad[:, b[2]], taud_u,
        )
