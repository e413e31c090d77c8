r"""The optimal-control problem the DP solves, built before anything is solved.

State: the independent joints' coordinates and velocities z = (q_ind, q̇_ind);
control: either their accelerations q̈_ind (``"acceleration"``) or their torques
τ_ind (``"torque"``, as in the paper: the dependent joints' torques then follow
from the task). Minimise J = ∫₀ᵀ P dt with P a :mod:`criterion <jdt_pin.problem.criteria>`,
from the initial configuration at rest to rest at T.

A :class:`~jdt_pin.problem.grid.Grid` discretises it: per independent joint
a range (lower, upper, step) for position, velocity and control, and a time step.
:func:`build_problem` validates everything — before any long computation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ProblemError, format_choices
from ..model.clearance import Clearance, ClearanceSpec, build_clearance
from ..redundancy.map import RedundancyMap
from ..task.end_effector import EndEffectorTask
from .auto import auto_grid
from .criteria import Criterion, get_criterion
from .grid import MIN_STEPS, Grid, parse_grid
from .schema import CONTROL_TYPES, Choice, Number, key_path, terminal_position_field


@dataclass(frozen=True)
class Problem:
    """A redundancy-resolution problem, ready for :func:`jdt_pin.solve`.

    Build it with :func:`build_problem` (or :func:`jdt_pin.load_problem`).

    Attributes:
        redundancy: Task + independent joints.
        q0: Initial configuration (nq,), on the task path at t = 0, at rest.
        criterion: What P is.
        control_type: ``"torque"`` or ``"acceleration"``.
        grids: Named grid presets (e.g. ``"default"``, ``"paper"``).
        terminal_position: Independent coordinates (r,) required at T, or None (free);
            the middle of the range for a joint given a range.
        terminal_tolerance: Allowed distance [rad or m] from ``terminal_position``.
        terminal_halfwidth: (r,) half the width [rad or m] of each joint's terminal
            range, NaN for a joint given one value; None when no range was given.
        effort_limits: Enforce the URDF effort limits on every joint torque.
        name: Problem name; source: the file it came from, if any.
        clearance: Distances to keep from obstacles (and between link pairs), or None
            (:mod:`jdt_pin.model.clearance`): a configuration closer than a pair's margin is infeasible.
        peak_bound: Upper bound on the criterion's P at every sample (k < N) [its unit, N²·m² for
            the built-ins], or None: minimise ∫P dt subject to max_k P(t_k) <= peak_bound.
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
    terminal_halfwidth: np.ndarray | None = None
    clearance: Clearance | None = None
    peak_bound: float | None = None

    @property
    def task(self) -> EndEffectorTask:
        """The end-effector task."""
        return self.redundancy.task

    @property
    def robot(self):
        """The robot."""
        return self.redundancy.robot

    @property
    def presets(self) -> list[str]:
        """The grid presets this problem offers: its own, ``auto`` and (without grids of its own) ``default``."""
        own = list(self.grids)
        return own + [name for name in ("auto", "default") if name not in own and (name == "auto" or not own)]

    def grid(self, preset: str | Grid) -> Grid:
        """The grid called ``preset`` (or ``preset`` itself).

        ``auto`` (unless the problem defines a preset of that name) is derived
        from the problem (:mod:`jdt_pin.problem.auto`); so is ``default`` when
        the problem defines no grid at all.
        """
        if isinstance(preset, Grid):
            return preset
        if preset in self.grids:
            return self.grids[preset]
        if preset in self.presets:
            rmap = self.redundancy
            return auto_grid(self.robot, rmap.independent_joints, rmap.independent_coordinates(self.q0),
                             self.task.duration, self.control_type)
        raise ProblemError(f"unknown grid preset {preset!r}; this problem has: {format_choices(self.presets)}")

    def terminal_window(self, grid: Grid) -> np.ndarray:
        """Allowed distance (r,) [rad or m] of each independent joint from ``terminal_position`` at T on ``grid``.

        Half the range for a joint given a range; otherwise ``terminal_tolerance``
        when given, else the grid's smallest position step.
        """
        joints = self.redundancy.independent_joints
        default = float(self.terminal_tolerance) if self.terminal_tolerance else min(
            grid.joints[n].position.step for n in joints)
        window = np.full(len(joints), default)
        if self.terminal_halfwidth is not None:
            ranged = np.isfinite(self.terminal_halfwidth)
            window[ranged] = self.terminal_halfwidth[ranged]
        return window

    def with_criterion(self, criterion) -> Problem:
        """A copy of the problem with another criterion (a peak criterion drops ``peak_bound``)."""
        crit = get_criterion(criterion, self.robot.nv)
        return replace(self, criterion=crit, peak_bound=None if crit.peak else self.peak_bound)

    def with_peak_bound(self, bound: float | None) -> Problem:
        """A copy that minimises ∫P dt subject to P <= ``bound`` at every sample (None: no bound).

        Raises:
            ProblemError: A bound that is not a positive number, or a peak criterion.
        """
        if bound is not None:
            bound = Number(positive=True, unit="the criterion's unit, N²·m²").check(bound, "peak_bound")
            if self.criterion.peak:
                raise ProblemError(f"peak_bound bounds an integral criterion's P; the {self.criterion.name} "
                                   "criterion minimises the peak itself: give one or the other")
        return replace(self, peak_bound=bound)

    def with_gravity_feedforward(self, on: bool = True) -> Problem:
        """A copy whose servos feed gravity forward (``on``) or not: the disturbance torque excludes g(q).

        The robot is rebuilt from its URDF text with the same options (see
        :func:`jdt_pin.load_robot`'s ``gravity_feedforward``).
        """
        robot, task, rmap = self.robot, self.task, self.redundancy
        if robot.gravity_feedforward == bool(on):
            return self
        from ..model.robot import load_robot_from_urdf_string

        rebuilt = load_robot_from_urdf_string(
            robot.urdf_xml, robot.ee_frame, locked_joints=robot.locked_joints, gravity=robot.gravity.tolist(),
            package_dirs=robot.package_dirs, urdf_path=robot.urdf_path, source=robot.source,
            joint_limits=robot.joint_limits, gravity_feedforward=bool(on), payload=robot.payload)
        task = EndEffectorTask(rebuilt, task.path, kind=task.kind, frame=task.frame)
        mapped = RedundancyMap(task, rmap.independent_joints, tolerance=rmap.tolerance,
                               max_iterations=rmap.max_iterations, singular_threshold=rmap.singular_threshold,
                               max_newton_step=rmap.max_newton_step)
        return replace(self, redundancy=mapped)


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
    clearance: ClearanceSpec | None = None,
    peak_bound: float | None = None,
) -> Problem:
    """Validate and assemble a :class:`Problem`.

    ``clearance`` (obstacles, margins [m], self-collision pairs) makes every
    configuration closer than a margin infeasible; the initial configuration
    must keep it. ``peak_bound`` bounds the criterion's P at every sample
    (the bounded form of the integral criteria; not with a peak criterion).

    Raises:
        ProblemError: Unknown control type, an initial configuration off the
            task path (by more than ``start_tolerance`` [m; rad]) or outside
            the joint limits, a grid that does not contain the initial state.
    """
    robot = task.robot
    rmap = RedundancyMap(task, independent_joints)
    Choice(CONTROL_TYPES).check(control_type, "control_type")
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
        where = key_path("grid", key)
        grid = spec if isinstance(spec, Grid) else parse_grid(spec, rmap.independent_joints, where)
        for name_j, x in zip(rmap.independent_joints, rmap.independent_coordinates(q0)):
            g = grid.joints[name_j]
            if not g.position.lower <= x <= g.position.upper:
                kind = rmap.robot.joint_kinds[rmap.robot.joint_index(name_j)]
                wrapped = (f" ({name_j} is a continuous joint: its coordinate is read modulo 2π, in (-π, π], so "
                           "give the grid and the initial value in that interval)") if kind == "continuous" else ""
                raise ProblemError(
                    f"{where}.{name_j}.position [{g.position.lower:g}, {g.position.upper:g}] does not "
                    f"contain the initial coordinate {x:g}{wrapped}"
                )
            if not g.velocity.lower <= 0.0 <= g.velocity.upper:
                raise ProblemError(f"{where}.{name_j}.velocity must contain 0 (the arm starts and ends at rest)")
        n_steps, _ = grid.stages(task.duration)
        if n_steps < MIN_STEPS:
            raise ProblemError(f"{where}.dt = {grid.dt:g} s gives {n_steps} step(s) over the {task.duration:g} s "
                               f"task; at least {MIN_STEPS} are needed (dt <= {task.duration / MIN_STEPS:g} s)")
        parsed[key] = grid
    term = terminal_position_field(rmap.r).check(terminal_position if terminal_position is not None else "free",
                                                 "terminal_position")
    halfwidth = None
    if isinstance(term, Mapping):
        term, halfwidth = _terminal_ranges(term, rmap.independent_joints)
    if terminal_tolerance is not None:
        terminal_tolerance = Number(positive=True, unit="rad or m").check(terminal_tolerance, "terminal_tolerance")
        if term is None:
            raise ProblemError("terminal_tolerance is given but terminal_position is 'free': give a terminal position")
    term = None if term is None else np.atleast_1d(np.asarray(term, dtype=float))
    keep = None
    if clearance is not None:
        keep = build_clearance(robot, clearance)
    if keep is not None:
        slack = keep.slack(q0)
        if np.any(slack < 0):
            k = int(np.argmin(slack))
            raise ProblemError(
                f"the initial configuration does not keep its clearance: {keep.pairs[k]} is "
                f"{slack[k] + keep.margins[k]:.4g} m apart, the margin is {keep.margins[k]:g} m; move the "
                "obstacle or the initial configuration, or lower the margin")
    return Problem(
        rmap, q0, crit, control_type, parsed, term, terminal_tolerance, bool(effort_limits), name, source, halfwidth,
        keep,
    ).with_peak_bound(peak_bound)


def _terminal_ranges(table: Mapping, joints: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Centres (r,) and half-widths (r,) (NaN: one value) of a ``{joint = value or [lower, upper]}`` table."""
    if set(table) != set(joints):
        raise ProblemError(f"terminal_position: name every independent joint ({format_choices(joints)}) with a "
                           f"value or a [lower, upper] range, got {format_choices(list(table))}")
    centres, halfwidths = np.empty(len(joints)), np.full(len(joints), np.nan)
    for k, name in enumerate(joints):
        value = table[name]
        if isinstance(value, list):
            lower, upper = value
            if not lower < upper:
                raise ProblemError(f"terminal_position.{name}: lower ({lower:g}) must be below upper ({upper:g})")
            centres[k], halfwidths[k] = 0.5 * (lower + upper), 0.5 * (upper - lower)
        else:
            centres[k] = value
    return centres, halfwidths
