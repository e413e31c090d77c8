r"""Inverse kinematics and exact node dynamics, tabulated on knots and interpolated.

The DP needs, at every node (q_ind, t), the polynomial dynamics of
:meth:`jdt_pin.redundancy.RedundancyMap.dynamics_polynomials`: exact in the
independent velocity and acceleration. Their dependence on (q_ind, t) is
smooth, so they are computed with Pinocchio on a tensor grid of *knots*
(spacing ``Grid.knot_position_step`` in each independent coordinate and
``Grid.knot_dt`` in time) and interpolated to the DP's nodes by local cubic
(4-point Lagrange) interpolation in each axis; the error is O(h^4) (measured
in ``tests/test_tabulation.py``). A node is feasible only when every knot of
its stencil is: inverse kinematics converged on the initial branch (same sign
of det J_dep as the initial configuration), with a regular dependent Jacobian.

Knots are solved in order of distance from the initial configuration, each
warm-started from a solved neighbour, so the IK branch is the initial one.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..redundancy.map import RedundancyMap
from ..redundancy.polynomial import NodePolynomial

#: Inverse-kinematics tolerance at the knots [m; rad]: far below the O(h^4)
#: interpolation error between knots, and one Newton iteration fewer than 1e-12.
KNOT_TOLERANCE = 1e-9

#: Points interpolated at once by :meth:`DynamicsTable.points` (its memory grows as 4^(r+1) per point).
POINTS_CHUNK = 4096


class NodeData(NamedTuple):
    """Interpolated data at n nodes (r independent joints, nv joints).

    Attributes:
        ok: (n,) node feasible (IK on the initial branch, regular Jacobian).
        coords: (n, nv) joint coordinates [rad or m].
        poly: The nodes' :class:`~jdt_pin.redundancy.NodePolynomial` (leading axis n).
    """

    ok: np.ndarray
    coords: np.ndarray
    poly: NodePolynomial


def _lagrange4(z: np.ndarray) -> np.ndarray:
    """Weights (..., 4) of the cubic through nodes 0, 1, 2, 3 evaluated at z."""
    z = np.asarray(z, dtype=float)[..., None]
    return np.concatenate(
        [
            -(z - 1) * (z - 2) * (z - 3) / 6.0,
            z * (z - 2) * (z - 3) / 2.0,
            -z * (z - 1) * (z - 3) / 2.0,
            z * (z - 1) * (z - 2) / 6.0,
        ],
        axis=-1,
    )


class _Axis:
    """Equally spaced knots and 4-point stencils on them.

    With ``ghost`` the knots are ``lower + (m - 1) h``, m = 0 .. M + 2: one
    beyond each end, so every point of [lower, upper] gets a centred stencil
    (used for the independent coordinates, where the data is smooth past the
    bounds). Without, the knots span [lower, upper] exactly and the stencils
    are one-sided at the ends (used for time: the path is at rest outside
    [0, T], which is not smooth across the ends).
    """

    def __init__(self, lower: float, upper: float, step: float, ghost: bool = True):
        count = self.cells(lower, upper, step)
        self.ghost = ghost
        self.h = step if ghost else (upper - lower) / count
        self.start = lower
        self.count = count
        offset = 1.0 if ghost else 0.0
        n = count + 3 if ghost else count + 1
        self.knots = lower + self.h * (np.arange(n) - offset)
        self.lower, self.upper = (self.knots[1], self.knots[-2]) if ghost else (self.knots[0], self.knots[-1])

    @staticmethod
    def cells(lower: float, upper: float, step: float) -> int:
        """Number of knot intervals between ``lower`` and ``upper`` (at least 3)."""
        return max(3, math.ceil((upper - lower) / step - 1e-9))

    @classmethod
    def knot_count(cls, lower: float, upper: float, step: float, ghost: bool = True) -> int:
        """Number of knots of the axis, without building it."""
        return cls.cells(lower, upper, step) + (3 if ghost else 1)

    def locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of each stencil's first knot, and the 4 cubic weights."""
        u = (np.asarray(x, dtype=float) - self.start) / self.h
        cell = np.clip(np.floor(u), 0, self.count - 1).astype(int)
        if self.ghost:
            first = cell  # knots[cell] is node -1 of the cell
            return first, _lagrange4(u - cell + 1.0)
        first = np.clip(cell - 1, 0, self.count - 3)
        return first, _lagrange4(u - first)

    def nearest(self, x: float) -> int:
        offset = 1 if self.ghost else 0
        return int(np.clip(np.rint((x - self.start) / self.h) + offset, 0, len(self.knots) - 1))


class DynamicsTable:
    """Knot table of one problem and grid: see the module docstring.

    Args:
        rmap: The redundancy map.
        q0: Initial configuration (nq,) on the desired IK branch.
        bounds: (r, 2) lower/upper independent coordinates to cover [rad or m].
        duration: Task duration T [s].
        position_step: Knot spacing in each independent coordinate [rad or m].
        dt: Knot spacing in time [s] (adjusted to divide T).
        progress: Optional callable ``progress(n_done, n_total)``.
    """

    def __init__(self, rmap: RedundancyMap, q0, bounds, duration, position_step, dt, progress=None):
        self.rmap = rmap
        robot = rmap.robot
        self.nv, self.r = robot.nv, rmap.r
        bounds = np.asarray(bounds, dtype=float).reshape(self.r, 2)
        self.axes = [_Axis(lo, hi, position_step) for lo, hi in bounds]
        self.time_axis = _Axis(0.0, duration, dt, ghost=False)
        shape = (len(self.time_axis.knots), *(len(a.knots) for a in self.axes))
        # per knot: the joint coordinates (nv), then the packed NodePolynomial
        self.data = np.zeros((*shape, self.nv + NodePolynomial.width(self.nv, self.r)))
        self.ok = np.zeros(shape, dtype=bool)
        self._offsets = np.array(list(np.ndindex(*([4] * (self.r + 1)))))  # (4^(r+1), r + 1): time, then space
        self.iterations = 0
        self._fill(np.asarray(q0, dtype=float), progress)

    @property
    def knot_count(self) -> int:
        """Number of knots."""
        return self.ok.size

    @staticmethod
    def count_knots(bounds, duration: float, position_step: float, dt: float) -> int:
        """The :attr:`knot_count` of a table of these arguments (see the class), without building anything."""
        spatial = math.prod(_Axis.knot_count(lo, hi, position_step) for lo, hi in np.reshape(bounds, (-1, 2)))
        return spatial * _Axis.knot_count(0.0, duration, dt, ghost=False)

    # ----------------------------------------------------------- building
    def _fill(self, q0, progress) -> None:
        rmap = self.rmap
        x0 = rmap.independent_coordinates(q0)
        seed = tuple(a.nearest(x) for a, x in zip(self.axes, x0))
        space_shape = self.ok.shape[1:]
        # Spatial knots in order of L1 distance from the seed: each has a solved parent.
        order = sorted(np.ndindex(*space_shape), key=lambda idx: sum(abs(i - s) for i, s in zip(idx, seed)))
        t_order = range(len(self.time_axis.knots))
        total = len(t_order) * len(order)
        done = 0
        seed_q = q0
        max_jump = max(0.3, 10 * max(a.h for a in self.axes))
        branch = rmap.branch(q0)
        model = rmap.robot.model
        previous: dict[tuple, np.ndarray] = {}  # the solutions at the previous time knot
        for tk in t_order:
            t = self.time_axis.knots[tk]
            guess = seed_q
            solutions: dict[tuple, np.ndarray] = {}
            for idx in order:
                parent = self._parent(idx, seed)
                warm = solutions.get(parent) if parent is not None else guess
                done += 1
                if warm is None:  # parent infeasible: this branch of the sweep is cut
                    continue
                warm = self._predict(model, idx, parent, warm, solutions, previous, seed)
                x = np.array([a.knots[i] for a, i in zip(self.axes, idx)])
                sol = rmap.solve(x, t, warm, max_jump=max_jump, branch=branch, tolerance=KNOT_TOLERANCE)
                self.iterations += sol.iterations
                if sol.ok:
                    solutions[idx] = sol.q
            if solutions:
                keys = list(solutions)
                qs = np.array([solutions[k] for k in keys])
                features = self._features(qs, t)
                for k, f in zip(keys, features):
                    self.ok[(tk, *k)] = True
                    self.data[(tk, *k)] = f
            if seed in solutions:
                seed_q = solutions[seed]
            previous = solutions
            if progress is not None:
                progress(done, total)

    def _predict(self, model, idx, parent, warm, solutions, previous, seed) -> np.ndarray:
        """Warm start for knot ``idx`` from its solved ``parent`` (``warm``).

        Where the previous time knot solved both ``idx`` and ``parent``, the
        parallelogram q(t, x_p) + [q(t-, x) - q(t-, x_p)]: its error is of the
        order of the mixed derivative times both steps. Otherwise the secant
        along the sweep, q(x_p) + [q(x_p) - q(x_gp)].
        """
        if parent is None:
            return warm
        if idx in previous and parent in previous:
            return pin.integrate(model, warm, pin.difference(model, previous[parent], previous[idx]))
        grandparent = self._parent(parent, seed)
        if grandparent is not None and grandparent in solutions:
            return pin.integrate(model, warm, pin.difference(model, solutions[grandparent], warm))
        return warm

    @staticmethod
    def _parent(idx: tuple, seed: tuple) -> tuple | None:
        for d in range(len(idx) - 1, -1, -1):
            if idx[d] != seed[d]:
                step = 1 if idx[d] < seed[d] else -1
                return idx[:d] + (idx[d] + step,) + idx[d + 1 :]
        return None

    def _features(self, qs: np.ndarray, t: float) -> np.ndarray:
        """Flattened knot data (n, F) of configurations ``qs`` (n, nq) at time ``t``: coordinates, polynomial."""
        poly = self.rmap.dynamics_polynomials(qs, t)
        return np.concatenate([self.rmap.robot.coordinates(qs), poly.pack()], axis=1)

    # ------------------------------------------------------- evaluation
    def at_time(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Knot data and feasibility interpolated to time ``t`` [s]: (spatial..., F), (spatial...)."""
        cell, weights = self.time_axis.locate(np.array(t))
        cell = int(cell)
        block = self.data[cell : cell + 4]
        data = np.tensordot(weights, block, axes=(0, 0))
        ok = np.all(self.ok[cell : cell + 4], axis=0)
        return data, ok

    def nodes(self, t: float, x: np.ndarray, at_time=None) -> NodeData:
        """Interpolated :class:`NodeData` at independent coordinates ``x`` (n, r), time ``t``.

        ``at_time`` may pass a precomputed :meth:`at_time` result for ``t``.
        """
        data, ok = at_time if at_time is not None else self.at_time(t)
        x = np.atleast_2d(np.asarray(x, dtype=float))
        n = x.shape[0]
        out = np.zeros((n, data.shape[-1]))
        good = np.ones(n, dtype=bool)
        cells, weights = zip(*(a.locate(x[:, d]) for d, a in enumerate(self.axes)))
        for offsets in np.ndindex(*([4] * self.r)):
            index = tuple(c + o for c, o in zip(cells, offsets))
            w = np.ones(n)
            for d, o in enumerate(offsets):
                w = w * weights[d][:, o]
            out += w[:, None] * data[index]
            good &= ok[index]
        inside = np.ones(n, dtype=bool)
        for d, a in enumerate(self.axes):
            inside &= (x[:, d] >= a.lower - 1e-12) & (x[:, d] <= a.upper + 1e-12)
        return self._unpack(out, good & inside)

    def points(self, ts: np.ndarray, x: np.ndarray) -> NodeData:
        """Interpolated :class:`NodeData` at n points, each with its own time: ``ts`` (n,), ``x`` (n, r)."""
        ts = np.asarray(ts, dtype=float)
        x = np.atleast_2d(np.asarray(x, dtype=float)).reshape(len(ts), self.r)
        if len(ts) > POINTS_CHUNK:  # bounded memory: the gather below holds 4^(r+1) rows per point
            parts = [self.points(ts[i:i + POINTS_CHUNK], x[i:i + POINTS_CHUNK])
                     for i in range(0, len(ts), POINTS_CHUNK)]
            return NodeData(np.concatenate([p.ok for p in parts]), np.concatenate([p.coords for p in parts]),
                            NodePolynomial(*(np.concatenate(f) for f in zip(*(p.poly for p in parts)))))
        index, (t_weights, weights) = self._stencils(ts, x)
        w = t_weights.T[self._offsets[:, 0]]
        for d in range(self.r):
            w = w * weights[d].T[self._offsets[:, 1 + d]]
        out = np.einsum("sn,snf->nf", w, self.data[index])
        return self._unpack(out, self._feasible(index, x))

    def feasible(self, ts: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Whether :meth:`points` would call each point feasible (n,), without interpolating any data."""
        ts = np.asarray(ts, dtype=float)
        x = np.atleast_2d(np.asarray(x, dtype=float)).reshape(len(ts), self.r)
        return np.concatenate([self._feasible(self._stencils(ts[i:i + POINTS_CHUNK], x[i:i + POINTS_CHUNK])[0],
                                              x[i:i + POINTS_CHUNK])
                               for i in range(0, len(ts), POINTS_CHUNK)] or [np.zeros(0, dtype=bool)])

    def _stencils(self, ts: np.ndarray, x: np.ndarray):
        """Every stencil knot of every point in one gather: (4^(r+1), n) indices, and the axes' weights."""
        t_cell, t_weights = self.time_axis.locate(ts)
        cells, weights = zip(*(a.locate(x[:, d]) for d, a in enumerate(self.axes)))
        offsets = self._offsets
        index = (t_cell[None, :] + offsets[:, :1],) + tuple(c[None, :] + offsets[:, 1 + d:2 + d]
                                                            for d, c in enumerate(cells))
        return index, (t_weights, weights)

    def _feasible(self, index, x: np.ndarray) -> np.ndarray:
        good = np.all(self.ok[index], axis=0)
        for d, a in enumerate(self.axes):
            good &= (x[:, d] >= a.lower - 1e-12) & (x[:, d] <= a.upper + 1e-12)
        return good

    def _unpack(self, flat: np.ndarray, ok: np.ndarray) -> NodeData:
        return NodeData(ok, flat[:, : self.nv], NodePolynomial.unpack(flat[:, self.nv :], self.nv, self.r))
