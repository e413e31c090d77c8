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
import pinocchio as pin

from ..redundancy.map import RedundancyMap
from ..redundancy.polynomial import NodePolynomial
from .table import NodeData

#: Inverse-kinematics tolerance [m; rad]: the polish differentiates node data by central differences
#: of 1e-6 in the independent coordinates, so the solutions must be far more accurate than that.
TOLERANCE = 1e-12
#: A point whose solve from its warm start fails is approached from the warm start's independent
#: coordinates in steps of at most this [rad or m] (continuation; at most CONTINUATION_STEPS of them).
CONTINUATION_STEP, CONTINUATION_STEPS = 0.1, 32
#: Points of one time closer than this [rad or m] to one another are a difference stencil: only its
#: centre is solved, the others follow along the tangent (:meth:`ExactNodes.points`).
TANGENT_RADIUS = 1e-5


class ExactNodes:
    """Exact :class:`~jdt_pin.dp.table.NodeData` at points (t, x) near a motion.

    Args:
        rmap: The redundancy map.
        times: The motion's sample times (n,) [s].
        q: Its configurations (n, nq): the warm starts (a point takes the first sample at or after its time).
        max_jump: A solution whose dependent joints moved further than this from
            the warm start is not feasible [rad or m] (another IK branch).
        clearance: The problem's :class:`~jdt_pin.model.clearance.Clearance`, or None: the
            slack of every point is measured with coal.
    """

    def __init__(self, rmap: RedundancyMap, times: np.ndarray, q: np.ndarray, max_jump: float = 0.5,
                 clearance=None):
        self.rmap = rmap
        self.clearance = clearance
        self.r = rmap.r
        self.times = np.asarray(times, dtype=float)
        self.warm = np.array(q, dtype=float)
        self.branch = rmap.branch(self.warm[0])
        self.max_jump = float(max_jump)
        self._memo: dict = {}  # the last call's points: (t, x) bytes -> (q, ok, packed polynomial)

    def points(self, ts: np.ndarray, x: np.ndarray, shift: bool = True, dynamics: bool = True) -> NodeData:
        """Node data at n points, each with its own time: ``ts`` (n,) [s], ``x`` (n, r) [rad or m].

        ``shift`` is accepted for the knot table's interface and has no effect (nothing is interpolated).

        Repeated points are solved once, and so are the points of the previous
        call (an optimiser evaluates a point, then its derivatives there). A point whose inverse kinematics fails
        (or leaves the initial branch) is not ``ok``; its data are those of the
        last Newton iterate, finite but meaningless. Without ``dynamics`` (feasibility probes) only ``ok`` and
        the coordinates are computed (``poly`` and ``slack`` are None), and no point is kept for the next call.
        """
        ts = np.asarray(ts, dtype=float)
        x = np.atleast_2d(np.asarray(x, dtype=float)).reshape(len(ts), self.r)
        unique, inverse = np.unique(np.column_stack([ts, x]), axis=0, return_inverse=True)
        inverse = inverse.ravel()
        n, rmap = len(unique), self.rmap
        sample = np.clip(np.searchsorted(self.times, unique[:, 0] - 1e-12), 0, len(self.times) - 1)
        qs = np.empty((n, self.warm.shape[1]))
        ok = np.zeros(n, dtype=bool)
        keys = [row.tobytes() for row in unique]
        known = np.array([key in self._memo for key in keys], dtype=bool)
        for i in np.flatnonzero(known):
            qs[i], ok[i] = self._memo[keys[i]][:2]
        tangent = self._tangent_groups(unique)
        tangent[known] = -1
        for i, (row, k) in enumerate(zip(unique, sample)):
            if tangent[i] >= 0 or known[i]:
                continue  # a difference step around a solved centre (set below), or solved by the last call
            # rows are sorted by time, then x: a neighbour at the same time is the closer warm start
            same_time = i > 0 and ok[i - 1] and unique[i - 1, 0] == row[0]
            warm = qs[i - 1] if same_time else self.warm[k]
            sol = self._solve(row[1:], row[0], warm)
            qs[i], ok[i] = sol.q, sol.ok
            if sol.ok and row[0] == self.times[k]:
                self.warm[k] = sol.q  # the next call starts from the latest solution at this sample
        self._step_along_tangents(unique, tangent, qs, ok)
        coords = rmap.robot.coordinates(qs)
        if not dynamics:
            self._memo = {}
            return NodeData(ok[inverse], coords[inverse], None, None)
        nv = rmap.robot.nv
        packed = np.empty((n, NodePolynomial.width(nv, self.r)))
        for i in np.flatnonzero(known):
            packed[i] = self._memo[keys[i]][2]
        todo = np.flatnonzero(~known)
        if len(todo):
            packed[todo] = rmap.dynamics_polynomials(qs[todo], unique[todo, 0]).pack()
        self._memo = {key: (qs[i], ok[i], packed[i]) for i, key in enumerate(keys)}
        slack = None if self.clearance is None else self.clearance.slack(qs)[inverse]
        return NodeData(ok[inverse], coords[inverse], NodePolynomial.unpack(packed[inverse], nv, self.r), slack)

    @staticmethod
    def _tangent_groups(unique: np.ndarray) -> np.ndarray:
        """Per row of ``unique`` (sorted (t, x) rows), the row of its centre, or -1 for a row solved itself.

        A time whose points all lie within :data:`TANGENT_RADIUS` of one
        another is a difference stencil (a point and its ±h shifts): its
        centre, the point nearest to all others, is solved; the others follow
        it along the tangent of the solution manifold.
        """
        n = len(unique)
        out = np.full(n, -1)
        if n < 2:
            return out
        starts = np.flatnonzero(np.r_[True, unique[1:, 0] != unique[:-1, 0]])
        group = np.cumsum(np.r_[True, unique[1:, 0] != unique[:-1, 0]]) - 1
        x = unique[:, 1:]
        lo, hi = np.minimum.reduceat(x, starts, axis=0), np.maximum.reduceat(x, starts, axis=0)
        stencil = (np.max(hi - lo, axis=1) <= TANGENT_RADIUS) & (np.diff(np.r_[starts, n]) >= 2)
        # per row, its max-norm distance to the farthest row of its time; the nearest-to-all is the centre
        reach = np.max(np.maximum(x - lo[group], hi[group] - x), axis=1)
        order = np.lexsort((reach, group))  # by time, then by reach: each group's first row is its centre
        centre = order[np.r_[0, np.flatnonzero(np.diff(group[order])) + 1]]
        rows = stencil[group]
        out[rows] = centre[group[rows]]
        out[centre[stencil]] = -1
        return out

    def _step_along_tangents(self, unique, tangent, qs, ok) -> None:
        """Rows with a centre: its solution moved along dq/dx_ind = [-J_dep^-1 J_ind; I] (error O(h²) = 1e-12).

        The error is the same at +h and -h (the manifold's curvature), so a
        central difference across the centre keeps its O(h²) accuracy.
        """
        rmap = self.rmap
        model = rmap.robot.model
        dep, ind = rmap.dependent_index, rmap.independent_index
        for centre in np.unique(tangent[tangent >= 0]):
            rows = np.flatnonzero(tangent == centre)
            ok[rows] = ok[centre]
            J = rmap.task.jacobian(qs[centre])
            V1 = np.zeros((model.nv, self.r))
            V1[ind] = np.eye(self.r)
            V1[dep] = -np.linalg.solve(J[:, dep], J[:, ind])
            for i in rows:
                qs[i] = pin.integrate(model, qs[centre], V1 @ (unique[i, 1:] - unique[centre, 1:]))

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
        return rmap.walk((t, start), (t, x), warm, steps, max_jump=self.max_jump, branch=self.branch,
                         tolerance=TOLERANCE)
