"""Node data computed exactly at any points: inverse kinematics and node polynomials, no interpolation.

:class:`ExactNodes` answers :meth:`~jdt_pin.dp.table.DynamicsTable.points`
like the knot table, but each point is solved with Pinocchio (inverse
kinematics warm-started from the motion being polished, then the exact node
polynomials), which is what the evaluator computes. The polish uses it last,
where the knot table's interpolation error would otherwise decide where its
optimum lies (near a singularity or a fast-changing corner of the task).
"""

from __future__ import annotations

import math

import numpy as np

from ..redundancy.map import RedundancyMap
from ..redundancy.polynomial import NodePolynomial
from .table import NodeData

#: Inverse-kinematics tolerance [m; rad]: the polish differentiates node data by central differences
#: of 1e-6 in the independent coordinates, so the solutions must be far more accurate than that.
TOLERANCE = 1e-12
#: A point whose solve from its warm start fails is approached from the warm start's independent
#: coordinates in steps of at most this [rad or m] (continuation; at most CONTINUATION_STEPS of them).
CONTINUATION_STEP, CONTINUATION_STEPS = 0.1, 32


class ExactNodes:
    """Exact :class:`~jdt_pin.dp.table.NodeData` at points (t, x) near a motion.

    Args:
        rmap: The redundancy map.
        times: The motion's sample times (n,) [s].
        q: Its configurations (n, nq): the warm starts (a point takes the first sample at or after its time).
        max_jump: A solution whose dependent joints moved further than this from
            the warm start is not feasible [rad or m] (another IK branch).
    """

    def __init__(self, rmap: RedundancyMap, times: np.ndarray, q: np.ndarray, max_jump: float = 0.5):
        self.rmap = rmap
        self.r = rmap.r
        self.times = np.asarray(times, dtype=float)
        self.warm = np.array(q, dtype=float)
        self.branch = rmap.branch(self.warm[0])
        self.max_jump = float(max_jump)

    def points(self, ts: np.ndarray, x: np.ndarray, shift: bool = True) -> NodeData:
        """Node data at n points, each with its own time: ``ts`` (n,) [s], ``x`` (n, r) [rad or m].

        ``shift`` is accepted for the knot table's interface and has no effect (nothing is interpolated).

        Repeated points are solved once. A point whose inverse kinematics fails
        (or leaves the initial branch) is not ``ok``; its data are those of the
        last Newton iterate, finite but meaningless.
        """
        ts = np.asarray(ts, dtype=float)
        x = np.atleast_2d(np.asarray(x, dtype=float)).reshape(len(ts), self.r)
        unique, inverse = np.unique(np.column_stack([ts, x]), axis=0, return_inverse=True)
        inverse = inverse.ravel()
        n, rmap = len(unique), self.rmap
        sample = np.clip(np.searchsorted(self.times, unique[:, 0] - 1e-12), 0, len(self.times) - 1)
        qs = np.empty((n, self.warm.shape[1]))
        ok = np.zeros(n, dtype=bool)
        for i, (row, k) in enumerate(zip(unique, sample)):
            # rows are sorted by time, then x: a neighbour at the same time is the closer warm start
            same_time = i > 0 and ok[i - 1] and unique[i - 1, 0] == row[0]
            warm = qs[i - 1] if same_time else self.warm[k]
            sol = self._solve(row[1:], row[0], warm)
            qs[i], ok[i] = sol.q, sol.ok
            if sol.ok and row[0] == self.times[k]:
                self.warm[k] = sol.q  # the next call starts from the latest solution at this sample
        coords = rmap.robot.coordinates(qs)
        poly = rmap.dynamics_polynomials(qs, unique[:, 0])
        fields = [f[inverse] for f in poly]
        return NodeData(ok[inverse], coords[inverse], NodePolynomial(*fields))

    def _solve(self, x: np.ndarray, t: float, warm: np.ndarray):
        """IK at ``x`` (r,), time ``t`` from ``warm``; failing that, by continuation from the warm start's x.

        The polish moves the independent joints far from the DP's motion (whose
        configurations are the first warm starts); a single solve from there
        would see the dependent joints move more than ``max_jump`` and call the
        point another branch.
        """
        rmap = self.rmap
        sol = rmap.solve(x, t, warm, max_jump=self.max_jump, branch=self.branch, tolerance=TOLERANCE)
        start = rmap.independent_coordinates(warm)
        distance = float(np.max(np.abs(x - start)))
        steps = math.ceil(distance / CONTINUATION_STEP)
        if sol.ok or steps < 2 or steps > CONTINUATION_STEPS:
            return sol
        q = warm
        for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
            sol = rmap.solve(start + s * (x - start), t, q, max_jump=self.max_jump, branch=self.branch,
                             tolerance=TOLERANCE)
            if not sol.ok:
                return sol
            q = sol.q
        return sol
