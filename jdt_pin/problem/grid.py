"""Discretisation of a problem: per independent joint, ranges of position, velocity and control; a time step.

A :class:`Grid` is what a preset of a problem file (``[grid.NAME]``) holds:
per independent joint a :class:`JointGrid` of three :class:`Range` axes, the
time step and the spacing of the knots on which the dynamics are tabulated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ProblemError
from .schema import grid_preset


@dataclass(frozen=True)
class Range:
    """A grid axis: ``lower`` to ``upper`` in steps of ``step`` (same units as the quantity)."""

    lower: float
    upper: float
    step: float

    def _aligned_span(self, anchor: float) -> tuple[int, int]:
        return (math.ceil((self.lower - anchor) / self.step - 1e-9),
                math.floor((self.upper - anchor) / self.step + 1e-9))

    def aligned(self, anchor: float = 0.0) -> np.ndarray:
        """Grid points ``anchor + k step`` inside [lower, upper] (``anchor`` is a point when inside)."""
        lo, hi = self._aligned_span(anchor)
        return anchor + self.step * np.arange(lo, hi + 1)

    def points(self) -> np.ndarray:
        """``lower, lower + step, ...`` up to ``upper`` (control grids)."""
        return self.lower + self.step * np.arange(self.count())

    def aligned_ends(self, anchor: float = 0.0) -> tuple[float, float]:
        """First and last point of :meth:`aligned`, without building it."""
        lo, hi = self._aligned_span(anchor)
        return anchor + self.step * lo, anchor + self.step * hi

    def count(self, anchor: float | None = None) -> int:
        """Number of points of :meth:`aligned` (``anchor`` given) or :meth:`points`, without building them."""
        if anchor is None:
            return int(math.floor((self.upper - self.lower) / self.step + 1e-9)) + 1
        lo, hi = self._aligned_span(anchor)
        return max(0, hi - lo + 1)


#: Fewest time steps a grid may have (the first and last steps are special: start and exact stop).
MIN_STEPS = 3
#: Most time steps a grid may have (far beyond any memory: each step holds a policy stage).
MAX_STEPS = 1e9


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
        ratio = duration / self.dt
        if not math.isfinite(ratio) or ratio > MAX_STEPS:
            raise ProblemError(f"the time step {self.dt:g} s gives {ratio:.3g} steps over the {duration:g} s task; "
                               f"at most {MAX_STEPS:.0e} are supported")
        n = max(1, int(round(ratio)))
        return n, duration / n

    def position_bounds(self, independent_joints: Sequence[str]) -> list[list[float]]:
        """[lower, upper] of each independent joint's position range [rad or m], in ``independent_joints`` order.

        The range the knot table covers, and the polish's bounds: the DP's position nodes lie on
        a grid aligned with the start, so the outermost ones can lie up to a step inside it.
        """
        return [[float(self.joints[n].position.lower), float(self.joints[n].position.upper)]
                for n in independent_joints]

    def to_dict(self) -> dict:
        """Plain-data form (for result metadata)."""
        return {
            "dt": self.dt,
            "knot_position_step": self.knot_position_step,
            "knot_dt": self.knot_dt,
            "joints": {
                name: {k: [getattr(g, k).lower, getattr(g, k).upper, getattr(g, k).step]
                       for k in ("position", "velocity", "control")}
                for name, g in self.joints.items()
            },
        }


def parse_grid(spec: Mapping, independent: Sequence[str], where: str = "grid") -> Grid:
    """A :class:`Grid` from plain data: ``{"dt": .., joint: {"position": [..], ...}}`` (checked by the schema)."""
    checked = grid_preset(independent).check(spec, where)
    joints = {name: JointGrid(*(Range(*checked[name][k]) for k in ("position", "velocity", "control")))
              for name in independent}
    extra = {key: checked[key] for key in ("knot_position_step", "knot_dt") if key in checked}
    return Grid(joints, checked["dt"], **extra)
