r"""The optimal-control problem the DP solves, built before anything is solved.

State: the independent joints' coordinates and velocities z = (q_ind, q̇_ind);
control: either their accelerations q̈_ind (``"acceleration"``) or their torques
τ_ind (``"torque"``, as in the paper: the dependent joints' torques then follow
from the task). Minimise J = ∫₀ᵀ P dt with P a :mod:`criterion <jdt_pin.criteria>`,
from the initial configuration at rest to rest at T.

A :class:`Grid` discretises it: per independent joint a :class:`JointGrid`
(lower, upper, step) for position, velocity and control, and a time step.
:func:`build_problem` validates everything — before any long computation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .criteria import Criterion, get_criterion
from .exceptions import JdtPinError, format_choices
from .redundancy import RedundancyMap
from .task import EndEffectorTask

#: Control types.
CONTROL_TYPES = ("torque", "acceleration")


class ProblemError(JdtPinError, ValueError):
    """The problem (or its file) is inconsistent."""


@dataclass(frozen=True)
class Range:
    """A grid axis: ``lower`` to ``upper`` in steps of ``step`` (same units as the quantity)."""

    lower: float
    upper: float
    step: float

    @classmethod
    def parse(cls, value, what: str) -> "Range":
        """From a (lower, upper, step) triple; ``what`` names it in errors."""
        if isinstance(value, Range):
            return value
        try:
            lower, upper, step = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ProblemError(f"{what} must be [lower, upper, step], got {value!r}") from None
        if not all(math.isfinite(v) for v in (lower, upper, step)):
            raise ProblemError(f"{what} must be finite numbers, got {value!r}")
        if not upper > lower:
            raise ProblemError(f"{what}: lower ({lower:g}) must be below upper ({upper:g})")
        if not step > 0.0:
            raise ProblemError(f"{what}: step must be positive, got {step:g}")
        if step > upper - lower:
            raise ProblemError(f"{what}: step {step:g} is larger than the range [{lower:g}, {upper:g}]")
        return cls(lower, upper, step)

    def aligned(self, anchor: float = 0.0) -> np.ndarray:
        """Grid points ``anchor + k step`` inside [lower, upper] (``anchor`` is a point when inside)."""
        lo = math.ceil((self.lower - anchor) / self.step - 1e-9)
        hi = math.floor((self.upper - anchor) / self.step + 1e-9)
        return anchor + self.step * np.arange(lo, hi + 1)

    def points(self) -> np.ndarray:
        """``lower, lower + step, ...`` up to ``upper`` (control grids)."""
        n = int(math.floor((self.upper - self.lower) / self.step + 1e-9))
        return self.lower + self.step * np.arange(n + 1)


@dataclass(frozen=True)
class JointGrid:
    """Discretisation of one independent joint.

    Attributes:
        position: Range of the joint coordinate [rad or m].
        velocity: Range of its velocity [rad/s or m/s].
        control: Range of its control: acceleration [rad/s^2] or torque [N·m].
    """

    position: Range
    velocity: Range
    control: Range


@dataclass(frozen=True)
class Grid:
    """A full discretisation: one :class:`JointGrid` per independent joint and a time step.

    Attributes:
        joints: Grids per independent joint name.
        dt: Requested time step [s]; the solver uses T / round(T / dt).
        knot_position_step: Spacing [rad or m] of the inverse-kinematics /
            dynamics knots in each independent coordinate (dynamics between
            knots by local cubic interpolation).
        knot_dt: Spacing [s] of those knots in time.
    """

    joints: Mapping[str, JointGrid]
    dt: float
    knot_position_step: float = 0.04
    knot_dt: float = 0.02

    def stages(self, duration: float) -> tuple[int, float]:
        """Number of steps N and the adjusted step T / N [s]."""
        n = max(1, int(round(duration / self.dt)))
        return n, duration / n

    def to_dict(self) -> dict:
        """Plain-data form (for result metadata)."""
        return {
            "dt": self.dt,
            "knot_position_step": self.knot_position_step,
            "knot_dt": self.knot_dt,
            "joints": {
                name: {k: [getattr(g, k).lower, getattr(g, k).upper, getattr(g, k).step] for k in ("position", "velocity", "control")}
                for name, g in self.joints.items()
            },
        }


def parse_grid(spec: Mapping, independent: Sequence[str], where: str = "grid") -> Grid:
    """A :class:`Grid` from plain data: ``{"dt": .., joint: {"position": [..], ...}}``."""
    if not isinstance(spec, Mapping):
        raise ProblemError(f"{where} must be a table, got {spec!r}")
    if "dt" not in spec:
        raise ProblemError(f"{where}: missing key 'dt' (time step [s])")
    try:
        dt = float(spec["dt"])
    except (TypeError, ValueError):
        raise ProblemError(f"{where}.dt must be a number [s], got {spec['dt']!r}") from None
    if not dt > 0.0:
        raise ProblemError(f"{where}.dt must be positive, got {dt:g}")
    known = {"dt", "knot_position_step", "knot_dt", *independent}
    unknown = sorted(set(spec) - known)
    if unknown:
        raise ProblemError(f"{where}: unknown key(s) {unknown}; valid keys: {format_choices(sorted(known))}")
    joints = {}
    for name in independent:
        if name not in spec:
            raise ProblemError(f"{where}: missing the grid of independent joint {name!r}")
        table = spec[name]
        missing = [k for k in ("position", "velocity", "control") if k not in table]
        if missing:
            raise ProblemError(f"{where}.{name}: missing key(s) {missing} ([lower, upper, step] each)")
        joints[name] = JointGrid(
            *(Range.parse(table[k], f"{where}.{name}.{k}") for k in ("position", "velocity", "control"))
        )
    extra = {}
    for key in ("knot_position_step", "knot_dt"):
        if key in spec:
            value = float(spec[key])
            if not value > 0.0:
                raise ProblemError(f"{where}.{key} must be positive, got {value:g}")
            extra[key] = value
    return Grid(joints, dt, **extra)


@dataclass
class Problem:
    """A redundancy-resolution problem, ready for :func:`jdt_pin.solver.solve`.

    Build it with :func:`build_problem` (or :func:`jdt_pin.problem_file.load_problem`).

    Attributes:
        redundancy: Task + independent joints.
        q0: Initial configuration (nq,), on the task path at t = 0, at rest.
        criterion: What P is.
        control_type: ``"torque"`` or ``"acceleration"``.
        grids: Named grid presets (e.g. ``"default"``, ``"paper"``).
        terminal_position: Independent coordinates (r,) required at T, or None (free).
        terminal_tolerance: Allowed distance [rad or m] from ``terminal_position``.
        effort_limits: Enforce the URDF effort limits on every joint torque.
        name: Problem name; source: the file it came from, if any.
    """

    redundancy: RedundancyMap
    q0: np.ndarray
    criterion: Criterion
    control_type: str = "torque"
    grids: dict[str, Grid] = field(default_factory=dict)
    terminal_position: np.ndarray | None = None
    terminal_tolerance: float | None = None
    effort_limits: bool = False
    name: str = "problem"
    source: str = ""

    @property
    def task(self) -> EndEffectorTask:
        """The end-effector task."""
        return self.redundancy.task

    @property
    def robot(self):
        """The robot."""
        return self.redundancy.robot

    def grid(self, preset: str | Grid) -> Grid:
        """The grid called ``preset`` (or ``preset`` itself)."""
        if isinstance(preset, Grid):
            return preset
        if preset not in self.grids:
            raise ProblemError(f"unknown grid preset {preset!r}; this problem has: {format_choices(self.grids)}")
        return self.grids[preset]

    def with_criterion(self, criterion) -> "Problem":
        """A copy of the problem with another criterion."""
        from dataclasses import replace

        return replace(self, criterion=get_criterion(criterion, self.robot.nv))


def build_problem(
    task: EndEffectorTask,
    independent_joints: Sequence[str],
    q0: np.ndarray,
    criterion="disturbance",
    control_type: str = "torque",
    grids: Mapping[str, Grid | Mapping] | None = None,
    terminal_position=None,
    terminal_tolerance: float | None = None,
    effort_limits: bool = False,
    name: str = "problem",
    source: str = "",
    start_tolerance: float = 1e-6,
) -> Problem:
    """Validate and assemble a :class:`Problem`.

    Raises:
        ProblemError: Unknown control type, an initial configuration off the
            task path (by more than ``start_tolerance`` [m; rad]) or outside
            the joint limits, a grid that does not contain the initial state.
    """
    robot = task.robot
    rmap = RedundancyMap(task, independent_joints)
    if control_type not in CONTROL_TYPES:
        raise ProblemError(f"unknown control type {control_type!r}; valid choices: {format_choices(CONTROL_TYPES)}")
    crit = get_criterion(criterion, robot.nv)
    q0 = np.asarray(q0, dtype=float)
    if q0.shape != (robot.nq,):
        raise ProblemError(f"initial configuration must have {robot.nq} entries, got {q0.shape}")
    err, _ = task.residual(q0, 0.0)
    if np.linalg.norm(err) > start_tolerance:
        raise ProblemError(
            f"the initial configuration is off the task path at t = 0 by {np.linalg.norm(err):.3g} "
            f"(m; rad): its {task.frame!r} frame is at {task.measure(q0).round(6).tolist()}, the path "
            f"starts at {task.desired(0.0).round(6).tolist()}; move the path's start or the configuration"
        )
    lower, upper = robot.position_limits()
    coords = robot.coordinates(q0)
    outside = [n for n, c, lo, hi in zip(robot.joint_names, coords, lower, upper) if not lo <= c <= hi]
    if outside:
        raise ProblemError(f"the initial configuration is outside the joint limits of {outside}")
    parsed = {}
    for key, spec in (grids or {}).items():
        grid = spec if isinstance(spec, Grid) else parse_grid(spec, rmap.independent_joints, f"grid.{key}")
        for name_j, x in zip(rmap.independent_joints, rmap.independent_coordinates(q0)):
            g = grid.joints[name_j]
            if not g.position.lower <= x <= g.position.upper:
                raise ProblemError(
                    f"grid.{key}.{name_j}.position [{g.position.lower:g}, {g.position.upper:g}] does not "
                    f"contain the initial coordinate {x:g}"
                )
            if not g.velocity.lower <= 0.0 <= g.velocity.upper:
                raise ProblemError(f"grid.{key}.{name_j}.velocity must contain 0 (the arm starts and ends at rest)")
        parsed[key] = grid
    term = None
    if terminal_position is not None:
        term = np.atleast_1d(np.asarray(terminal_position, dtype=float))
        if term.shape != (rmap.r,):
            raise ProblemError(f"terminal_position needs {rmap.r} value(s), got {terminal_position!r}")
    return Problem(
        rmap, q0, crit, control_type, parsed, term, terminal_tolerance, bool(effort_limits), name, source
    )
