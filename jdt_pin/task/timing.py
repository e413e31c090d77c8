r"""Time scalings: how a path parameter :math:`s \in [0, 1]` advances in time.

A time scaling maps time ``t`` in [0, T] [s] to ``s(t)`` with ``s(0) = 0``,
``s(T) = 1``, and gives :math:`\dot s` [1/s] and :math:`\ddot s` [1/s^2]
analytically. Outside [0, T] the motion is at rest at its end points.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..errors import TaskError, format_choices


class TimeScaling(ABC):
    """Rest-to-rest scaling of a path parameter over a duration."""

    name: str = ""

    def __call__(self, t, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(s, sd, sdd)`` at time(s) ``t`` [s] for a motion lasting ``duration`` [s]."""
        if not duration > 0.0:
            raise TaskError(f"duration must be positive, got {duration!r} s")
        if isinstance(t, (float, int)):  # scalar fast path: no numpy overhead
            if t <= 0.0 or t >= duration:
                return (0.0 if t <= 0.0 else 1.0), 0.0, 0.0
            s, ds, dds = self.normalized(t / duration)
            return float(s), float(ds) / duration, float(dds) / duration**2
        t = np.asarray(t, dtype=float)
        tau = np.clip(t / duration, 0.0, 1.0)
        inside = (t >= 0.0) & (t <= duration)
        s, ds, dds = self.normalized(tau)
        return s, np.where(inside, ds / duration, 0.0), np.where(inside, dds / duration**2, 0.0)

    @abstractmethod
    def normalized(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``s``, ``ds/dtau``, ``d2s/dtau2`` for normalised time ``tau`` in [0, 1]."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class QuinticScaling(TimeScaling):
    r""":math:`s = 10\tau^3 - 15\tau^4 + 6\tau^5`: zero velocity and acceleration at both ends."""

    name = "quintic"

    def normalized(self, tau):
        """``s``, ``ds/dtau``, ``d2s/dtau2`` of the quintic."""
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        ds = 30.0 * tau**2 * (1.0 - tau) ** 2
        dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
        return s, ds, dds


class CubicScaling(TimeScaling):
    r""":math:`s = 3\tau^2 - 2\tau^3`: zero velocity at both ends (acceleration jumps there)."""

    name = "cubic"

    def normalized(self, tau):
        """``s``, ``ds/dtau``, ``d2s/dtau2`` of the cubic."""
        return tau**2 * (3.0 - 2.0 * tau), 6.0 * tau * (1.0 - tau), 6.0 - 12.0 * tau


class TrapezoidalScaling(TimeScaling):
    """Trapezoidal velocity: constant acceleration, cruise, constant deceleration.

    Args:
        accel_fraction: Fraction of the duration spent accelerating (the same
            is spent decelerating), in (0, 0.5]; 0.5 gives a triangular profile.
    """

    name = "trapezoidal"

    def __init__(self, accel_fraction: float = 0.25) -> None:
        if not 0.0 < accel_fraction <= 0.5:
            raise TaskError(f"accel_fraction must be in (0, 0.5], got {accel_fraction!r}")
        self.accel_fraction = float(accel_fraction)

    def normalized(self, tau):
        """``s``, ``ds/dtau``, ``d2s/dtau2`` of the trapezoidal velocity profile."""
        f = self.accel_fraction
        vmax = 1.0 / (1.0 - f)  # peak ds/dtau
        acc = vmax / f
        if isinstance(tau, float):
            if tau < f:
                return 0.5 * acc * tau**2, acc * tau, acc
            if tau <= 1.0 - f:
                return 0.5 * acc * f**2 + vmax * (tau - f), vmax, 0.0
            return 1.0 - 0.5 * acc * (1.0 - tau) ** 2, acc * (1.0 - tau), -acc
        s = np.where(
            tau < f,
            0.5 * acc * tau**2,
            np.where(tau <= 1.0 - f, 0.5 * acc * f**2 + vmax * (tau - f), 1.0 - 0.5 * acc * (1.0 - tau) ** 2),
        )
        ds = np.where(tau < f, acc * tau, np.where(tau <= 1.0 - f, vmax, acc * (1.0 - tau)))
        dds = np.where(tau < f, acc, np.where(tau <= 1.0 - f, 0.0, -acc))
        return s, ds, dds

    def __repr__(self) -> str:
        return f"TrapezoidalScaling(accel_fraction={self.accel_fraction})"


TIME_SCALINGS: dict[str, type[TimeScaling]] = {
    cls.name: cls for cls in (QuinticScaling, CubicScaling, TrapezoidalScaling)
}


def time_scaling(spec: str | TimeScaling) -> TimeScaling:
    """A :class:`TimeScaling` from its name (``"quintic"``, ``"cubic"``, ``"trapezoidal"``) or itself."""
    if isinstance(spec, TimeScaling):
        return spec
    if not isinstance(spec, str) or spec not in TIME_SCALINGS:
        raise TaskError(
            f"unknown time scaling {spec!r}; valid choices: {format_choices(TIME_SCALINGS)}"
        )
    return TIME_SCALINGS[spec]()
