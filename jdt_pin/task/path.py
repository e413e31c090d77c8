r"""Desired end-effector motion: piecewise-linear paths with a time scaling.

A :class:`CartesianPath` goes through waypoints — 2-D points (planar task),
3-D points (position task) or poses (full pose task) — in straight lines; the
orientation moves along the SO(3) geodesic between consecutive poses. Each
segment is traversed rest to rest with the chosen :mod:`time scaling
<jdt_pin.timing>`: a non-stop pass through a corner would need an infinite
acceleration, so the motion stops briefly at every interior waypoint.

:meth:`CartesianPath.reference` returns the desired position, orientation,
velocity and acceleration at a time, analytically. For a pose the velocity is
``[p_dot, omega]`` and the acceleration ``[p_ddot, omega_dot]`` (6,), the
angular parts expressed in the world frame [rad/s, rad/s^2].
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..errors import TaskError
from .timing import TimeScaling, time_scaling


class TaskReference(NamedTuple):
    """Desired end-effector state at one instant.

    Attributes:
        position: Desired position (d,) [m], d = 2 (planar) or 3.
        rotation: Desired orientation (3, 3) in the world frame, or None.
        velocity: Desired task velocity (m,) [m/s; rad/s].
        acceleration: Desired task acceleration (m,) [m/s^2; rad/s^2].
    """

    position: np.ndarray
    rotation: np.ndarray | None
    velocity: np.ndarray
    acceleration: np.ndarray


def _as_pose(p) -> tuple[np.ndarray, np.ndarray | None]:
    """(position, rotation or None) from a point, an SE3, a 4x4 matrix or a (position, rotation) pair."""
    if isinstance(p, pin.SE3):
        return np.array(p.translation, dtype=float), np.array(p.rotation, dtype=float)
    if isinstance(p, (tuple, list)) and len(p) == 2 and np.shape(p[1]) in ((3, 3), (4,)):
        pos = np.asarray(p[0], dtype=float)
        rot = np.asarray(p[1], dtype=float)
        if rot.shape == (4,):  # quaternion x, y, z, w
            rot = pin.Quaternion(rot[3], rot[0], rot[1], rot[2]).normalized().toRotationMatrix()
        return pos, rot
    arr = np.asarray(p, dtype=float)
    if arr.shape == (4, 4):
        return arr[:3, 3].copy(), arr[:3, :3].copy()
    return arr, None


#: How a path passes its interior waypoints: at rest (straight segments), or through them without stopping.
PASSING = ("stop", "spline")


class CartesianPath:
    """A path through waypoints: straight segments traversed rest to rest, or one spline through them.

    Args:
        waypoints: At least two points (each (2,) or (3,) [m]) or poses
            (``pinocchio.SE3``, 4x4 homogeneous matrices, or ``(position,
            rotation)`` pairs with a 3x3 rotation or an xyzw quaternion).
        duration: Total duration T [s].
        scaling: Time scaling of every segment: ``"quintic"`` (default),
            ``"cubic"``, ``"trapezoidal"`` or a :class:`~jdt_pin.timing.TimeScaling`.
        segment_durations: Duration of each segment [s], summing to
            ``duration``. Default: proportional to segment length (to the
            rotation angle where no segment translates).
        passing: ``"stop"`` (default): each segment a straight line traversed
            rest to rest with ``scaling``. ``"spline"``: the interior
            waypoints are passed without stopping — the position is the cubic
            spline in time through the waypoints at their times (the segment
            durations), at rest at 0 and T (clamped), with continuous velocity
            and acceleration; ``scaling`` plays no part. Point waypoints only.
    """

    def __init__(
        self,
        waypoints: Sequence,
        duration: float,
        scaling: str | TimeScaling = "quintic",
        segment_durations: Sequence[float] | None = None,
        passing: str = "stop",
    ) -> None:
        if passing not in PASSING:
            raise TaskError(f"unknown passing {passing!r}; valid choices: " + ", ".join(repr(p) for p in PASSING))
        if len(waypoints) < 2:
            raise TaskError(f"a path needs at least 2 waypoints, got {len(waypoints)}")
        poses = [_as_pose(w) for w in waypoints]
        dims = {p.shape for p, _ in poses}
        if len(dims) != 1 or next(iter(dims)) not in ((2,), (3,)):
            raise TaskError(f"waypoint positions must all be 2-D or all 3-D, got shapes {sorted(dims)}")
        has_rot = [r is not None for _, r in poses]
        if any(has_rot) and not all(has_rot):
            raise TaskError("either every waypoint is a pose (with orientation) or none is")
        if all(has_rot) and poses[0][0].shape != (3,):
            raise TaskError("pose waypoints need 3-D positions")
        if not (np.isfinite(duration) and duration > 0.0):
            raise TaskError(f"duration must be a positive number of seconds, got {duration!r}")
        self.positions = np.array([p for p, _ in poses])
        self.rotations = np.array([r for _, r in poses]) if all(has_rot) else None
        if self.rotations is not None:
            for k, rot in enumerate(self.rotations):
                if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) or np.linalg.det(rot) < 0:
                    raise TaskError(f"waypoint {k}'s orientation is not a rotation matrix")
        self.duration = float(duration)
        self.scaling = time_scaling(scaling)
        # Per segment: translation (d,) and rotation vector in the start frame (3,).
        self._deltas = np.diff(self.positions, axis=0)
        self._rotvecs = (
            np.array([pin.log3(r0.T @ r1) for r0, r1 in zip(self.rotations[:-1], self.rotations[1:])])
            if self.rotations is not None
            else None
        )
        self.segment_durations = self._segment_durations(segment_durations)
        self._starts = np.concatenate([[0.0], np.cumsum(self.segment_durations)[:-1]])
        self._start_list = [float(x) for x in self._starts]
        self._duration_list = [float(x) for x in self.segment_durations]
        self.passing = passing
        self._spline = None
        if passing == "spline":
            if self.rotations is not None:
                raise TaskError("passing = 'spline' takes point waypoints (planar or position tasks); a pose path "
                                "stops at each waypoint")
            from scipy.interpolate import CubicSpline

            knots = np.concatenate([self._starts, [self.duration]])
            self._spline = CubicSpline(knots, self.positions, bc_type="clamped")

    @classmethod
    def line(cls, start, end, duration: float, scaling: str | TimeScaling = "quintic") -> CartesianPath:
        """Straight line from ``start`` to ``end`` (points or poses) in ``duration`` [s]."""
        return cls([start, end], duration, scaling)

    # ----------------------------------------------------------------- facts
    @property
    def position_dim(self) -> int:
        """2 for planar points, 3 for spatial points and poses."""
        return self.positions.shape[1]

    @property
    def has_orientation(self) -> bool:
        """True when the waypoints are poses."""
        return self.rotations is not None

    @property
    def task_dim(self) -> int:
        """Dimension m of the task the path describes: 2, 3 or 6."""
        return 6 if self.has_orientation else self.position_dim

    @property
    def length(self) -> float:
        """Total translation length [m]."""
        return float(np.linalg.norm(self._deltas, axis=1).sum())

    def __repr__(self) -> str:
        return (
            f"CartesianPath({len(self.positions)} waypoints, task_dim={self.task_dim}, "
            f"length={self.length:.4g} m, duration={self.duration:g} s, scaling={self.scaling!r})"
        )

    # ------------------------------------------------------------- evaluate
    def reference(self, t: float) -> TaskReference:
        """Desired position, orientation, velocity and acceleration at time ``t`` [s].

        Before 0 the path rests at its start, after T at its end.
        """
        t = float(t)
        if self._spline is not None:
            if not 0.0 <= t <= self.duration:
                end = self.positions[0] if t < 0.0 else self.positions[-1]
                zero = np.zeros_like(end)
                return TaskReference(end.copy(), None, zero, zero.copy())
            return TaskReference(self._spline(t), None, self._spline(t, 1), self._spline(t, 2))
        k = min(max(bisect.bisect_right(self._start_list, t) - 1, 0), len(self._start_list) - 1)
        s, sd, sdd = self.scaling(t - self._start_list[k], self._duration_list[k])
        delta = self._deltas[k]
        position = self.positions[k] + s * delta
        if self.rotations is None:
            return TaskReference(position, None, sd * delta, sdd * delta)
        w = self._rotvecs[k]
        r0 = self.rotations[k]
        rotation = r0 @ pin.exp3(s * w)
        w_world = r0 @ w  # geodesic: constant angular-velocity direction in the world frame
        velocity = np.concatenate([sd * delta, sd * w_world])
        acceleration = np.concatenate([sdd * delta, sdd * w_world])
        return TaskReference(position, rotation, velocity, acceleration)

    def sample(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Task coordinates, velocities and accelerations at ``times``: three (N, m) arrays.

        Task coordinates are positions, followed for poses by the world-frame
        rotation vector ``log3(R)`` [rad].
        """
        refs = [self.reference(t) for t in np.asarray(times, dtype=float)]
        x = np.array([task_coordinates(r.position, r.rotation) for r in refs])
        return x, np.array([r.velocity for r in refs]), np.array([r.acceleration for r in refs])

    # ------------------------------------------------------------- internal
    def _segment_durations(self, given) -> np.ndarray:
        n_seg = len(self._deltas)
        if given is not None:
            durations = np.asarray(given, dtype=float)
            if durations.shape != (n_seg,) or np.any(durations <= 0.0):
                raise TaskError(f"segment_durations must be {n_seg} positive numbers [s], got {given!r}")
            if not np.isclose(durations.sum(), self.duration, rtol=1e-12, atol=1e-12):
                raise TaskError(
                    f"segment_durations sum to {durations.sum():g} s but the duration is {self.duration:g} s"
                )
            return durations
        weights = np.linalg.norm(self._deltas, axis=1)
        if weights.sum() == 0.0 and self._rotvecs is not None:
            weights = np.linalg.norm(self._rotvecs, axis=1)
        if np.any(weights == 0.0):
            raise TaskError("consecutive waypoints coincide: remove the repeated waypoint")
        return self.duration * weights / weights.sum()


def task_coordinates(position: np.ndarray, rotation: np.ndarray | None) -> np.ndarray:
    """Position, followed for a pose by the rotation vector log3(R) [rad]."""
    if rotation is None:
        return np.array(position, dtype=float)
    return np.concatenate([position, pin.log3(rotation)])
