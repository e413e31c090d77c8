"""The DP's lattice: independent positions and velocities, controls and stages of one grid preset.

State nodes are the C-ordered combinations of the r position axes and of
the r velocity axes (flat index ``position * n_velocities + velocity``);
every position axis is aligned so that the initial coordinate is a node,
every velocity axis so that zero is one (the arm starts and ends at rest).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import ProblemError
from ..problem.grid import MIN_STEPS, Grid
from ..problem.problem import Problem
from .lattice import MAX_CONTROLS, cell

#: Torque control, r >= 2: the accelerations enumerated span +-ACCELERATION_SPAN w_max / T per joint (w_max: the
#: grid's largest speed; a quintic move peaks at 3.1 w / T when its speed peaks at w).
ACCELERATION_SPAN = 4.0
#: Peak criterion, r = 1, torque control: accelerations enumerated (odd: zero is one).
PEAK_ACCELERATIONS = 41


def enumerated_counts(problem: Problem, grid: Grid) -> tuple[int, ...]:
    """Accelerations the enumerating DP enumerates per independent joint; () for r = 1 (real-valued control).

    The control grid's point count; under torque control one more where that
    count is even, so that zero acceleration is one (:func:`discretise`). A
    peak criterion enumerates for r = 1 too (the max-plus recursion of
    :mod:`jdt_pin.dp.backend_nd`): the control grid's points under
    acceleration control, :data:`PEAK_ACCELERATIONS` under torque control.
    """
    joints = [grid.joints[name] for name in problem.redundancy.independent_joints]
    if len(joints) == 1:
        if not problem.criterion.peak:
            return ()
        if problem.control_type == "torque":  # the torque range is a bound: accelerations are enumerated
            return (PEAK_ACCELERATIONS,)
    odd = 1 if problem.control_type == "torque" else 0
    return tuple(g.control.count() | odd for g in joints)


def table_bounds(problem: Problem, grid: Grid) -> list[list[float]]:
    """The range [lower, upper] per independent joint [rad or m] the solve's knot table covers.

    The grid's position range (:meth:`~jdt_pin.problem.grid.Grid.position_bounds`: the polish may
    use all of it, while the outermost position nodes can lie up to a step inside), with its lower
    end moved down onto the lattice of knots through the first position node: the knots sit where
    they would for the nodes alone, so the nodes' data do not depend on how far the range extends.
    """
    rmap, h = problem.redundancy, grid.knot_position_step
    x0 = rmap.independent_coordinates(problem.q0)
    bounds = []
    for name, x in zip(rmap.independent_joints, x0):
        position = grid.joints[name].position
        first, _ = position.aligned_ends(anchor=float(x))
        lower = first - math.ceil((first - position.lower) / h - 1e-9) * h
        bounds.append([float(lower), float(position.upper)])
    return bounds


def product_points(axes) -> np.ndarray:
    """All combinations (C order) of the points of ``axes``: shape (prod len, len(axes))."""
    return np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(axes))


@dataclass(frozen=True)
class StateGrid:
    """The lattice of one problem and grid preset (see the module docstring).

    Attributes:
        position_axes, velocity_axes, control_axes: One array per independent
            joint [rad or m; rad/s or m/s; rad/s^2 or N·m]. For r = 1 the
            control is real-valued and its axis holds the range's two ends.
        acceleration_axes: r >= 2: the accelerations the DP enumerates per
            joint [rad/s^2 or m/s^2] — the control axes under acceleration
            control; under torque control ± ``ACCELERATION_SPAN`` w_max / T
            with :func:`enumerated_counts` points, the torque axes being the
            bounds (:mod:`jdt_pin.dp.backend_nd`). r = 1: the control axes.
        n_steps: Number of stages N (T / dt rounded); dt: the step T / N [s].
        start: Flat index of the initial position node.
        rest: Flat index of the zero-velocity node.
        enumerated: The DP enumerates ``acceleration_axes`` (r >= 2, or a peak
            criterion); False: r = 1's real-valued control.
    """

    position_axes: tuple
    velocity_axes: tuple
    control_axes: tuple
    acceleration_axes: tuple
    n_steps: int
    dt: float
    start: int
    rest: int
    enumerated: bool = True

    @property
    def r(self) -> int:
        """Number of independent joints."""
        return len(self.position_axes)

    @property
    def times(self) -> np.ndarray:
        """Stage times (N + 1,) [s]."""
        return self.dt * np.arange(self.n_steps + 1)

    @cached_property
    def positions(self) -> np.ndarray:
        """Position nodes (n_positions, r)."""
        return product_points(self.position_axes)

    @cached_property
    def velocities(self) -> np.ndarray:
        """Velocity nodes (n_velocities, r)."""
        return product_points(self.velocity_axes)

    @cached_property
    def controls(self) -> np.ndarray:
        """The enumerated accelerations' combinations (n_controls, r), in policy-code order (r >= 2)."""
        return product_points(self.acceleration_axes)

    @property
    def shape(self) -> tuple[int, int]:
        """(n_positions, n_velocities): nodes per stage."""
        return math.prod(len(a) for a in self.position_axes), math.prod(len(a) for a in self.velocity_axes)

    @property
    def continuous_control(self) -> bool:
        """True for r = 1 and an integral criterion: the control is real-valued (``control_axes``: its range's ends)."""
        return not self.enumerated

    @property
    def n_controls(self) -> int:
        """Control combinations per node (0: real-valued control)."""
        if self.continuous_control:
            return 0
        return math.prod(len(a) for a in self.acceleration_axes)

    @property
    def axes(self) -> tuple:
        """The 2r state axes: positions, then velocities."""
        return (*self.position_axes, *self.velocity_axes)

    def locate(self, x: np.ndarray, w: np.ndarray) -> list[tuple[int, float]]:
        """(index, fraction) of the state (x, w) on each of the 2r axes; index -1 when outside."""
        return [tuple(cell.py_func(float(s), a[0], a[1] - a[0], len(a))) for s, a in zip((*x, *w), self.axes)]

    def flat(self, indices, axes) -> int:
        """Flat node index of per-axis ``indices`` on ``axes`` (C order)."""
        index = 0
        for i, a in zip(indices, axes):
            index = index * len(a) + int(i)
        return index


def discretise(problem: Problem, grid: Grid) -> StateGrid:
    """The :class:`StateGrid` of ``problem`` on ``grid``.

    Raises:
        ProblemError: An axis with fewer than 2 points, fewer than :data:`MIN_STEPS`
            time steps, or more control combinations per node than a ``uint16``
            policy can code.
    """
    rmap = problem.redundancy
    x0 = rmap.independent_coordinates(problem.q0)
    joints = [grid.joints[name] for name in rmap.independent_joints]
    position_axes = tuple(g.position.aligned(anchor=x) for g, x in zip(joints, x0))
    velocity_axes = tuple(g.velocity.aligned(anchor=0.0) for g in joints)
    counts = enumerated_counts(problem, grid)  # counted before any control grid is built
    if math.prod(counts) > MAX_CONTROLS:
        raise ProblemError(f"{math.prod(counts)} control combinations per node: at most {MAX_CONTROLS} are supported; "
                           "use a larger control step")
    if not counts:  # r = 1, real-valued control: only the range's end points
        control_axes = (np.array([joints[0].control.lower, joints[0].control.upper]),)
    else:
        control_axes = tuple(g.control.points() for g in joints)
    if any(len(a) < 2 for a in position_axes + velocity_axes):
        raise ProblemError("the position and velocity grids need at least 2 points per independent joint")
    n_steps, dt = grid.stages(problem.task.duration)
    if n_steps < MIN_STEPS:
        raise ProblemError(f"the time step {grid.dt:g} s gives {n_steps} step(s) over the {problem.task.duration:g} s "
                           f"task; at least {MIN_STEPS} are needed (use dt <= {problem.task.duration / MIN_STEPS:g} s)")
    acceleration_axes = control_axes
    if counts and problem.control_type == "torque":
        spans = [ACCELERATION_SPAN * max(abs(v[0]), abs(v[-1])) / (n_steps * dt) for v in velocity_axes]
        acceleration_axes = tuple(np.linspace(-a, a, n) for a, n in zip(spans, counts))
    start = np.ravel_multi_index(tuple(int(np.argmin(np.abs(a - x))) for a, x in zip(position_axes, x0)),
                                 [len(a) for a in position_axes])
    rest = np.ravel_multi_index(tuple(int(np.argmin(np.abs(a))) for a in velocity_axes),
                                [len(a) for a in velocity_axes])
    return StateGrid(position_axes, velocity_axes, control_axes, acceleration_axes, n_steps, dt, int(start), int(rest),
                     bool(counts))
