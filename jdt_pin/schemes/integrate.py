"""Fixed-step time integration shared by the simulation and the local baselines."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def rk4_step(deriv: Callable[[float, np.ndarray], np.ndarray], t: float, y: np.ndarray, h: float,
             nudge: float = 0.0) -> np.ndarray:
    """One classical Runge–Kutta step of y' = deriv(t, y) from ``t`` to ``t + h`` [s].

    ``nudge`` moves the first and last stage times inside the step, to
    t + nudge h and t + (1 - nudge) h: a right-hand side that jumps at step
    boundaries (a sampled reference) is then evaluated on the step's own side.
    """
    k1 = deriv(t + nudge * h, y)
    k2 = deriv(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = deriv(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = deriv(t + h * (1.0 - nudge), y + h * k3)
    return y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
