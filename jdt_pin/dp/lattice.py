"""The regular state lattice both DP backends share: cell lookup and the policy's codes.

A policy stores one ``uint16`` per node: a control index (into the
C-ordered combinations of the control grids), :data:`STOP` (the last step's
exact stop) or :data:`NONE` (no feasible control).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit

NONE = np.uint16(65535)
STOP = np.uint16(65534)
MAX_CONTROLS = 65533
#: Fractions of a cell closer than this to a grid line snap onto it.
SNAP = 1e-9


@njit(cache=True)
def cell(value, origin, step, n):
    """Grid cell of ``value``: (index, fraction), index -1 when outside [origin, origin + (n-1) step]."""
    f = (value - origin) / step
    i = math.floor(f)
    frac = f - i
    if frac < SNAP:
        frac = 0.0
    elif frac > 1.0 - SNAP:
        i += 1
        frac = 0.0
    if i < 0 or i > n - 1 or (frac > 0.0 and i + 1 > n - 1):
        return -1, 0.0
    return i, frac
