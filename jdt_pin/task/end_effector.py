r"""End-effector tasks: a robot frame that must follow a :class:`~jdt_pin.path.CartesianPath`.

Three kinds, by task dimension m:

* ``"planar"`` (m = 2): the frame origin's world x and y [m] (the paper's task);
* ``"position"`` (m = 3): the frame origin's world position [m];
* ``"pose"`` (m = 6): position and orientation; the orientation error is
  ``log3(R R_d^T)`` [rad], a rotation vector in the world frame.

Task velocities are ``J(q) v`` with Pinocchio's frame Jacobian in the
``LOCAL_WORLD_ALIGNED`` frame (rows: linear, then angular), and task
accelerations are ``J(q) a + Jdot(q, v) v`` where ``Jdot v`` is Pinocchio's
*classical* frame acceleration at zero joint acceleration (:meth:`EndEffectorTask.drift`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..errors import TaskError, format_choices
from ..model.robot import Robot, frame_id
from .path import CartesianPath, TaskReference, task_coordinates

#: Task kinds and their dimension m.
TASK_KINDS: dict[str, int] = {"planar": 2, "position": 3, "pose": 6}

_WORLD = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: Task references kept by :meth:`EndEffectorTask.reference` (a few hundred bytes each).
REFERENCE_CACHE = 4096


class EndEffectorTask:
    """A frame of ``robot`` following ``path``.

    Args:
        robot: The robot.
        path: The desired motion.
        kind: ``"planar"``, ``"position"`` or ``"pose"``; default from the
            path (2-D points: planar, 3-D points: position, poses: pose).
            A ``"position"`` task may follow a pose path (orientation ignored).
        frame: Frame that tracks the path; default the robot's end-effector frame.
    """

    def __init__(self, robot: Robot, path: CartesianPath, kind: str | None = None, frame: str | None = None):
        if kind is None:
            kind = "pose" if path.has_orientation else ("planar" if path.position_dim == 2 else "position")
        if kind not in TASK_KINDS:
            raise TaskError(f"unknown task kind {kind!r}; valid choices: {format_choices(TASK_KINDS)}")
        expected_dim = 2 if kind == "planar" else 3
        if path.position_dim != expected_dim:
            raise TaskError(
                f"a {kind!r} task needs {expected_dim}-D waypoints, but the path's are {path.position_dim}-D"
            )
        if kind == "pose" and not path.has_orientation:
            raise TaskError("a 'pose' task needs pose waypoints (with orientation)")
        self.robot = robot
        self.path = path
        self.kind = kind
        self.frame = frame or robot.ee_frame
        self.frame_id = frame_id(robot.model, self.frame)
        if robot.model.frames[self.frame_id].parentJoint == 0:
            moved = [f.name for f in robot.model.frames if f.parentJoint == robot.model.njoints - 1]
            raise TaskError(
                f"frame {self.frame!r} is fixed to the base: no joint moves it; choose a frame on the "
                f"arm downstream of the moving joints, e.g. one of {', '.join(repr(m) for m in moved[-3:])}"
            )
        self.dim = TASK_KINDS[kind]
        # Rows of Pinocchio's 6-D (linear, angular) quantities the task uses.
        self._rows = {"planar": [0, 1], "position": [0, 1, 2], "pose": list(range(6))}[kind]
        self._reference_cache: dict[float, TaskReference] = {}

    def __repr__(self) -> str:
        return f"EndEffectorTask(kind={self.kind!r}, frame={self.frame!r}, m={self.dim}, path={self.path!r})"

    @property
    def duration(self) -> float:
        """Duration T of the task [s]."""
        return self.path.duration

    def reference(self, t: float) -> TaskReference:
        """Desired task state at ``t`` [s], restricted to this task's coordinates.

        Up to :data:`REFERENCE_CACHE` results are cached (callers evaluate many
        nodes at one time, and the polish the same sample times again and again).
        """
        t = float(t)
        cached = self._reference_cache.get(t)
        if cached is not None:
            return cached
        ref = self.path.reference(t)
        if self.kind != "pose":
            ref = TaskReference(ref.position, None, ref.velocity[: self.dim], ref.acceleration[: self.dim])
        if len(self._reference_cache) >= REFERENCE_CACHE:
            self._reference_cache.clear()
        self._reference_cache[t] = ref
        return ref

    def desired(self, t: float) -> np.ndarray:
        """Desired task coordinates x_d(t) (m,): see :meth:`measure`."""
        ref = self.reference(t)
        return task_coordinates(ref.position, ref.rotation)

    def measure(self, q: np.ndarray) -> np.ndarray:
        """Task coordinates of configuration ``q``: position [m] (+ rotation vector log3(R) [rad])."""
        oMf = self.robot.frame_placement(q, self.frame)
        if self.kind == "pose":
            return task_coordinates(oMf.translation, oMf.rotation)
        return np.array(oMf.translation[: self.dim])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Task Jacobian (m, nv): task velocity = J(q) v."""
        J = pin.computeFrameJacobian(self.robot.model, self.robot.data, q, self.frame_id, _WORLD)
        return J[self._rows]

    def drift(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        r"""Velocity-product acceleration :math:`\dot J(q, v)\,v` (m,) [m/s^2; rad/s^2]."""
        model, data = self.robot.model, self.robot.data
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        acc = pin.getFrameClassicalAcceleration(model, data, self.frame_id, _WORLD)
        return acc.vector[self._rows]

    def residual(self, q: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Task error e(q, t) (m,) and its Jacobian de/dq (m, nv), for inverse kinematics.

        Position rows: frame position minus desired position [m]. Orientation
        rows: ``log3(R R_d^T)`` [rad] with its exact derivative.
        """
        model, data = self.robot.model, self.robot.data
        ref = self.reference(t)
        J = pin.computeFrameJacobian(model, data, q, self.frame_id, _WORLD)  # a fresh (6, nv) array
        oMf = data.oMf[self.frame_id]
        if self.kind != "pose":
            n_pos = self.dim
            return oMf.translation[:n_pos] - ref.position[:n_pos], J[:n_pos]
        E = oMf.rotation @ ref.rotation.T
        err = np.empty(6)
        err[:3] = oMf.translation - ref.position
        err[3:] = pin.log3(E)
        J[3:] = pin.Jlog3(E) @ (E.T @ J[3:])  # in place: this call's rows only
        return err, J
