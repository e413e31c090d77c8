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
Next to an infeasible knot the stencil shifts by one knot in that axis (still
interpolating, off-centre), so the feasible region is not eroded by the
stencil's half-width: a node is lost only beyond the last feasible knot.

Knots are solved in order of distance from the initial configuration, each
warm-started from a solved neighbour, so the IK branch is the initial one;
knots that sweep cannot reach (its path crosses an infeasible knot) are then
reached from any solved neighbour or from the previous time knot.

A stencil reaches up to two knots past its node, so next to a fold of the
inverse kinematics (where knots stop having a solution) the interpolated
region ends up to a knot step short of the solutions. The DP's nodes there —
the *edge band*, within :data:`EDGE_KNOTS` knot steps of a feasible knot —
are solved exactly instead (:meth:`DynamicsTable.nodes`): inverse kinematics
walked from the nearest known solution on the initial branch, then the exact
node polynomials. A start that lies next to the fold is then a DP node.

Closer to a fold the dynamics change on a scale shorter than a knot step, and a
cubic through a knot there overshoots by orders of magnitude between knots.
:meth:`DynamicsTable.mark_rough` finds those knots (a leave-one-out estimate of
the interpolation error of the quantities the DP weighs); next to them
:meth:`DynamicsTable.nodes` interpolates linearly, which cannot overshoot.
"""

from __future__ import annotations

import math
from collections import deque
from functools import partial
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from ..redundancy.map import RedundancyMap
from ..redundancy.polynomial import NodePolynomial

#: Inverse-kinematics tolerance at the knots [m; rad]: far below the O(h^4)
#: interpolation error between knots, and one Newton iteration fewer than 1e-12.
KNOT_TOLERANCE = 1e-9

#: Points interpolated at once by :meth:`DynamicsTable.points` (its memory grows as 4^(r+1) per point).
POINTS_CHUNK = 4096

#: A node that no stencil interpolates (a knot of each failed) but that lies within this many knot steps
#: (max norm) of a feasible knot is solved exactly by :meth:`DynamicsTable.nodes` (the edge band).
EDGE_KNOTS = 2
#: The exact solve of an edge node walks from the nearest known solution in steps of at most this many knot steps.
EDGE_STEP = 0.5
#: Edge nodes :meth:`DynamicsTable.nodes` remembers (solved or not) before it forgets them all.
EDGE_MEMO = 50_000
#: Bytes of time slices :meth:`DynamicsTable.at_time` keeps (each stage's time is asked by the backward pass,
#: the forward pass and every later solve on the same lattice; the oldest slice goes first beyond this).
SLICE_MEMO = 16 * 2**20
#: :meth:`DynamicsTable.mark_rough`: a knot is rough where the estimated interpolation error of the values
#: checked exceeds ROUGH_TOLERANCE times their typical size and ROUGH_RELATIVE times their size at the knot.
ROUGH_TOLERANCE, ROUGH_RELATIVE = 1e-2, 0.1


class TimeSlice(NamedTuple):
    """The knot table interpolated to one time (:meth:`DynamicsTable.at_time`), at every spatial knot.

    Attributes:
        data: (spatial..., F) knot data.
        ok: (spatial...) feasible (every knot of the time stencil is).
        rough: (spatial...) a knot of the time stencil is rough (:meth:`DynamicsTable.mark_rough`).
    """

    data: np.ndarray
    ok: np.ndarray
    rough: np.ndarray


class NodeData(NamedTuple):
    """Interpolated data at n nodes (r independent joints, nv joints).

    Attributes:
        ok: (n,) node feasible (IK on the initial branch, regular Jacobian).
        coords: (n, nv) joint coordinates [rad or m].
        poly: The nodes' :class:`~jdt_pin.redundancy.NodePolynomial` (leading axis n).
        slack: (n, pairs) clearance slack [m] (distance minus margin of every pair of the
            problem's :class:`~jdt_pin.model.clearance.Clearance`), or None without one.
    """

    ok: np.ndarray
    coords: np.ndarray
    poly: NodePolynomial
    slack: np.ndarray | None = None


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


#: Leave-one-out stencils of :func:`_leave_one_out` (offsets from the knot, in knot steps), in order of
#: preference: centred, off-centre, one-sided.
_LEAVE_ONE_OUT = ((-2, -1, 1, 2), (-1, 1, 2, 3), (-3, -2, -1, 1), (1, 2, 3, 4), (-4, -3, -2, -1))


def _leave_one_out(V: np.ndarray, ok: np.ndarray, axis: int) -> np.ndarray:
    """Estimated interpolation error (knots..., S) near each knot of ``V`` (knots..., S, m) along ``axis``.

    The norm of the miss of the cubic through four feasible neighbours (the first stencil of
    :data:`_LEAVE_ONE_OUT` whose knots all are), times 0.5625 / |product of its offsets|: the miss and a
    centred cubic's error in the middle of a cell are both the fourth derivative / 24 times such a
    product. Zero where no stencil fits.
    """
    n = ok.shape[axis]
    V, ok = np.moveaxis(V, axis, 0), np.moveaxis(ok, axis, 0)
    miss = np.zeros(V.shape[:-1])
    done = ~ok
    for offsets in _LEAVE_ONE_OUT:
        lo, hi = max(0, -min(offsets)), n - max(0, max(offsets))
        if hi <= lo:
            continue
        fits = ~done[lo:hi] & np.all([ok[lo + o:hi + o] for o in offsets], axis=0)
        if not fits.any():
            continue
        weights = [math.prod(-b / (a - b) for b in offsets if b != a) for a in offsets]  # the cubic at 0
        predicted = sum(w * V[lo + o:hi + o] for w, o in zip(weights, offsets))
        estimate = 0.5625 / abs(math.prod(offsets)) * np.linalg.norm(V[lo:hi] - predicted, axis=-1)
        miss[lo:hi][fits] = estimate[fits]
        done[lo:hi] |= fits
    return np.moveaxis(miss, 0, axis)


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

    def candidates(self, x: np.ndarray, shift: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The stencils a point may use, in order of preference: :meth:`locate`'s, then shifted one knot left, right.

        A shifted stencil still contains the point (interpolation, not
        extrapolation), off-centre: it lets a point next to an infeasible
        knot be interpolated from feasible ones. Returns the first knots
        (3, n), the cubic weights (3, n, 4) and whether each is usable (3, n);
        without ``shift`` only the centred one is usable.
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        first, _ = self.locate(x)
        firsts = np.stack([first, first - 1, first + 1])
        position = (x - self.knots[0]) / self.h  # in knot units
        usable = (firsts >= 0) & (firsts <= len(self.knots) - 4)
        usable &= (position >= firsts - 1e-9) & (position <= firsts + 3 + 1e-9)
        if not shift:
            usable[1:] = False
        firsts = np.clip(firsts, 0, len(self.knots) - 4)
        return firsts, _lagrange4(position[None, :] - firsts), usable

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
        clearance: The problem's :class:`~jdt_pin.model.clearance.Clearance`, or None: its
            slack at every knot is tabulated (and interpolated) with the rest.
    """

    def __init__(self, rmap: RedundancyMap, q0, bounds, duration, position_step, dt, progress=None,
                 clearance=None):
        self.rmap = rmap
        robot = rmap.robot
        self.nv, self.r = robot.nv, rmap.r
        self.clearance = clearance
        self.pairs = 0 if clearance is None else clearance.count
        bounds = np.asarray(bounds, dtype=float).reshape(self.r, 2)
        self.axes = [_Axis(lo, hi, position_step) for lo, hi in bounds]
        self.time_axis = _Axis(0.0, duration, dt, ghost=False)
        shape = (len(self.time_axis.knots), *(len(a.knots) for a in self.axes))
        # per knot: the joint coordinates (nv), then the packed NodePolynomial
        self.data = np.zeros((*shape, self.nv + NodePolynomial.width(self.nv, self.r) + self.pairs))
        self.ok = np.zeros(shape, dtype=bool)
        self._space_offsets = np.array(list(np.ndindex(*([4] * self.r))))  # (4^r, r)
        # per axis 0: centred, 1: shifted left, 2: right; combinations with fewer shifts first
        self._space_combos = sorted(np.ndindex(*([3] * self.r)), key=lambda c: sum(k > 0 for k in c))
        self.iterations = 0
        self.max_jump = max(0.3, 10 * max(a.h for a in self.axes))
        self.branch = rmap.branch(np.asarray(q0, dtype=float))
        self._edges: dict = {}  # edge nodes solved before: (t, x bytes) -> configuration, or None (no solution)
        self._edge_data: dict = {}  # and their knot data rows, where asked for: (t, x bytes) -> row
        self._knots_at = None  # the feasible knots at the last time asked (_feasible_knots)
        self._slices: dict = {}  # t -> TimeSlice of the times asked (at_time; read-only arrays), oldest first
        self._fill(np.asarray(q0, dtype=float), progress)
        #: knots next to a stop of a joint whose angles were wound into its limits (:meth:`_wind_into_limits`)
        self.stops = np.zeros(shape, dtype=bool)
        self.wound = self._wind_into_limits(q0)
        self.rough = np.zeros(shape, dtype=bool)  # knots next to which nodes are linear (mark_rough)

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
        max_jump, branch = self.max_jump, self.branch
        model = rmap.robot.model
        previous: dict[tuple, np.ndarray] = {}  # the solutions at the previous time knot
        for tk in t_order:
            t = self.time_axis.knots[tk]
            guess = seed_q
            solutions: dict[tuple, np.ndarray] = {}
            attempt = partial(self._attempt, t=t, solutions=solutions, max_jump=max_jump, branch=branch)
            unreached = []
            for idx in order:
                parent = self._parent(idx, seed)
                warm = solutions.get(parent) if parent is not None else guess
                done += 1
                # parent infeasible, or this warm start failed: tried again from another side
                if warm is None or not attempt(idx, self._predict(model, idx, parent, warm, solutions, previous,
                                                                  seed)):
                    unreached.append(idx)
            if seed not in solutions:
                # the knot nearest the start lies past a fold (a start on the edge of the feasible region): the
                # other knots around the start, from the same warm start, seed the flood
                for idx in self._around(x0, seed):
                    if attempt(idx, guess):
                        unreached.remove(idx)
                        break
            self._flood(unreached, solutions, previous, attempt)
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

    def _wind_into_limits(self, q0: np.ndarray) -> int:
        """Knot angles of limited revolute joints taken by whole turns onto the motions that stay within the limits.

        The sweeps continue each joint angle from knot to knot, so where the feasible (t, x) region has a hole
        (an island the inverse kinematics cannot reach), the angle beyond it depends on the way round: one
        sweep may carry an elbow past its stop at -pi to -5.15 rad where a motion round the other side holds it
        at +1.14 rad, the same configuration (a revolute joint's repeats every turn, 2 pi; its dynamics too).
        Here the knots are walked again from the start's knot (``q0``'s; the nearest one within the limits at
        t = 0), neighbour to neighbour (in time and in every independent coordinate), each one's angles taken
        by whole turns to those nearest its neighbour's — the continuous motion — and only where they lie
        within the joints' limits [lower, upper] (spans below a turn): the knots a motion reaches from the
        start without crossing a stop, each with the angles it has there. A knot such a walk reaches with its
        angles outside the limits, or never, keeps the sweep's (past a stop, it stays infeasible for the DP,
        as before). Where two knots reached from the start side by side differ by more than half a turn (each
        reached round its own side of the hole, up to a stop), a stop lies between them: both are made
        infeasible and marked (:attr:`stops`), so that no stencil interpolates across it, and the edge band
        leaves every cell next to them alone (:meth:`nodes`). The independent joints' coordinates are the
        table's axes and stay as they are. Returns the knots moved.
        """
        robot = self.rmap.robot
        lower, upper = robot.position_limits()
        model = robot.model
        independent = set(self.rmap.independent_index.tolist())  # the table's own coordinates: never moved
        joints = [model.joints[j].idx_v for j in range(1, model.njoints) if robot.joint_kinds[j - 1] == "revolute"]
        joints = [j for j in joints if j not in independent and np.isfinite(lower[j]) and np.isfinite(upper[j])
                  and upper[j] - lower[j] < 2.0 * math.pi]
        if not joints:
            return 0
        lower, upper = lower[joints], upper[joints]
        raw = self.data[..., joints].copy()
        inside = np.all((raw >= lower) & (raw <= upper), axis=-1)
        if np.all(inside[self.ok]):  # no sweep passed a stop: nothing to wind
            return 0
        starts = np.argwhere(self.ok[0] & inside[0])
        if not len(starts):
            return 0
        # the walk starts at the knot of t = 0 nearest the start (within the limits), in knot steps
        x0 = self.rmap.independent_coordinates(np.asarray(q0, dtype=float))
        h = np.array([a.h for a in self.axes])
        knot_x = np.column_stack([a.knots[starts[:, d]] for d, a in enumerate(self.axes)])
        seed = tuple(starts[int(np.argmin(np.max(np.abs(knot_x - x0) / h, axis=1)))])
        angles = raw.copy()
        reached = np.zeros(self.ok.shape, dtype=bool)
        first = (0, *seed)
        reached[first] = True
        queue = deque([first])
        shape = self.ok.shape
        turn = 2.0 * math.pi
        while queue:
            idx = queue.popleft()
            for d in range(len(idx)):
                for step in (-1, 1):
                    j = idx[d] + step
                    if not 0 <= j < shape[d]:
                        continue
                    n = idx[:d] + (j,) + idx[d + 1:]
                    if reached[n] or not self.ok[n]:
                        continue
                    wound = raw[n] + turn * np.round((angles[idx] - raw[n]) / turn)
                    if np.all((wound >= lower) & (wound <= upper)):
                        angles[n] = wound
                        reached[n] = True
                        queue.append(n)
        for axis in range(self.ok.ndim):  # knots reached side by side, half a turn apart: a stop between them
            a = [slice(None)] * self.ok.ndim
            b = [slice(None)] * self.ok.ndim
            a[axis], b[axis] = slice(None, -1), slice(1, None)
            a, b = tuple(a), tuple(b)
            stop = reached[a] & reached[b] & np.any(np.abs(angles[a] - angles[b]) > math.pi, axis=-1)
            self.stops[a] |= stop
            self.stops[b] |= stop
        self.ok &= ~self.stops
        moved = reached & np.any(angles != raw, axis=-1)
        for k, j in enumerate(joints):
            self.data[..., j] = np.where(moved, angles[..., k], self.data[..., j])
        return int(moved.sum())

    def _next_to_stop(self, t: float, x: np.ndarray) -> np.ndarray:
        """Whether a knot of the cell around each point (n, r) at time ``t`` is one of the :attr:`stops` (n,)."""
        if not self.stops.any():
            return np.zeros(len(x), dtype=bool)
        ta = self.time_axis
        tk = int(np.clip(np.floor((t - ta.knots[0]) / ta.h + 1e-9), 0, len(ta.knots) - 2))
        lows = [np.clip(np.searchsorted(a.knots, x[:, d], side="right") - 1, 0, len(a.knots) - 2)
                for d, a in enumerate(self.axes)]
        near = np.zeros(len(x), dtype=bool)
        for corner in np.ndindex(*(2,) * (self.r + 1)):
            near |= self.stops[(tk + corner[0], *(low + c for low, c in zip(lows, corner[1:])))]
        return near

    def _around(self, x: np.ndarray, seed: tuple) -> list[tuple]:
        """The knots at the corners of the cell that holds ``x`` (r,), but ``seed``, nearest first (max norm)."""
        lows = [int(np.clip(np.searchsorted(a.knots, xi, side="right") - 1, 0, len(a.knots) - 2))
                for a, xi in zip(self.axes, x)]
        corners = [tuple(lo + c for lo, c in zip(lows, offsets)) for offsets in np.ndindex(*(2,) * len(lows))]
        corners = [idx for idx in corners if idx != seed]
        return sorted(corners, key=lambda idx: max(abs(a.knots[i] - xi) / a.h for a, i, xi in zip(self.axes, idx, x)))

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

    def _attempt(self, idx: tuple, warm: np.ndarray, t: float, solutions: dict, max_jump: float, branch) -> bool:
        """Solve knot ``idx`` at time ``t`` from ``warm``; a solution goes into ``solutions``."""
        x = np.array([a.knots[i] for a, i in zip(self.axes, idx)])
        sol = self.rmap.solve(x, t, warm, max_jump=max_jump, branch=branch, tolerance=KNOT_TOLERANCE)
        self.iterations += sol.iterations
        if sol.ok:
            solutions[idx] = sol.q
        return sol.ok

    def _flood(self, unreached, solutions, previous, attempt) -> None:
        """Solve the knots the sweep from the seed could not reach, from any other side.

        A knot whose sweep parent is infeasible (e.g. the initial independent
        position itself runs into a joint limit later in the motion), or whose
        warm start from the sweep failed, is tried once more: from a solved
        spatial neighbour, or else from its own solution at the previous time
        knot; each newly solved knot opens its neighbours. So a feasible region
        that drifts away from the seed stays in the table.
        """
        pending = set(unreached)
        shape = self.ok.shape[1:]

        def neighbours(idx):
            for d in range(len(idx)):
                for step in (-1, 1):
                    j = idx[d] + step
                    if 0 <= j < shape[d]:
                        yield idx[:d] + (j,) + idx[d + 1:]

        def warm_start(idx):
            solved = next((solutions[n] for n in neighbours(idx) if n in solutions), None)
            return solved if solved is not None else previous.get(idx)

        queue = deque(idx for idx in unreached if idx in previous or any(n in solutions for n in neighbours(idx)))
        while queue:
            idx = queue.popleft()
            if idx not in pending:
                continue
            warm = warm_start(idx)
            if warm is None:
                continue
            pending.discard(idx)
            if attempt(idx, warm):
                queue.extend(n for n in neighbours(idx) if n in pending)

    @staticmethod
    def _parent(idx: tuple, seed: tuple) -> tuple | None:
        for d in range(len(idx) - 1, -1, -1):
            if idx[d] != seed[d]:
                step = 1 if idx[d] < seed[d] else -1
                return idx[:d] + (idx[d] + step,) + idx[d + 1 :]
        return None

    def _features(self, qs: np.ndarray, t: float) -> np.ndarray:
        """Flattened knot data (n, F) of configurations ``qs`` (n, nq) at time ``t``: coordinates, polynomial, slack."""
        poly = self.rmap.dynamics_polynomials(qs, t)
        parts = [self.rmap.robot.coordinates(qs), poly.pack()]
        if self.clearance is not None:
            parts.append(self.clearance.slack(qs))
        return np.concatenate(parts, axis=1)

    def mark_rough(self, values, tolerance: float = ROUGH_TOLERANCE, relative: float = ROUGH_RELATIVE) -> int:
        """Mark the knots next to which the cubic interpolation of ``values`` is not to be trusted; their count.

        ``values(rows)`` maps knot data rows (n, F) to the quantities that matter (n, S, m): S samples of an
        m-vector (e.g. a criterion's weighted torques at S velocity/acceleration pairs). At each feasible
        knot and along each axis, the cubic through four feasible neighbours (centred where they exist,
        else off-centre or one-sided) predicts the knot's own values; its miss, scaled to the error of a
        centred cubic in the middle of a cell (the O(h^4) term), estimates the interpolation error nearby.
        A knot is rough where that estimate exceeds ``tolerance`` times the values' median size over the
        feasible knots and ``relative`` times their size at the knot: next to a fold of the inverse
        kinematics, where the dynamics change on a scale shorter than a knot step. :meth:`nodes` then
        interpolates every node whose stencil holds a rough knot (multi)linearly in space and linearly in
        time, from the knots around it: that cannot overshoot them, where a cubic through a rough knot
        overshoots by orders of magnitude (docs/benchmarks.md). :meth:`points` (the polish) is unchanged.
        """
        rough = np.zeros(self.ok.shape, dtype=bool)
        if self.ok.any():
            rows = values(self.data[self.ok])
            V = np.zeros((*self.ok.shape, *rows.shape[1:]))
            V[self.ok] = rows
            size = np.linalg.norm(V, axis=-1)  # (knots..., S)
            typical = float(np.median(size[self.ok]))
            for axis in range(self.ok.ndim):
                miss = _leave_one_out(V, self.ok, axis)
                rough |= np.any((miss > tolerance * typical) & (miss > relative * size), axis=-1)
        self.rough = rough & self.ok
        return int(self.rough.sum())

    # ------------------------------------------------------- evaluation
    # Every value is a tensor cubic: in time at each spatial knot, then in space. A stencil is
    # usable when all its knots are feasible; where the centred one is not (next to the edge of
    # the feasible region), one shifted by a knot is taken in that axis (_Axis.candidates), so
    # the feasible region is not eroded by the stencil's half-width. Time stencils are chosen
    # per spatial knot, spatial stencils per point over the time-interpolated feasibility.
    def _in_time(self, ts: np.ndarray, space: tuple, values: bool = True, shift: bool = True):
        """Time-interpolated feasibility (S, n) and, with ``values``, data (S, n, F) at spatial knots ``space``.

        ``ts`` (n,) are the points' times; ``space`` holds r index arrays (S, n).
        """
        firsts, weights, usable = self.time_axis.candidates(ts, shift)
        choice = np.full(space[0].shape, -1)
        for c in range(3):  # each candidate only where no earlier one is usable
            todo = np.nonzero(choice < 0)
            if len(todo[0]) == 0:
                break
            first = firsts[c][todo[1]]
            ok = usable[c][todo[1]] & np.all([self.ok[(first + o, *(i[todo] for i in space))] for o in range(4)],
                                             axis=0)
            choice[tuple(t[ok] for t in todo)] = c
        ok = choice >= 0
        if not values:
            return ok, None
        pick = np.maximum(choice, 0)
        n_index = np.broadcast_to(np.arange(len(ts)), pick.shape)
        first, w = firsts[pick, n_index], weights[pick, n_index]  # (S, n), (S, n, 4)
        data = sum(w[..., o, None] * self.data[(first + o, *space)] for o in range(4))
        return ok, data

    def _in_space(self, x: np.ndarray, ok_at, shift: bool = True):
        """Each point's spatial stencil: knot indices (r arrays (4^r, n)), weights (4^r, n), feasibility (n,).

        ``ok_at(space, rows)`` gives the feasibility (4^r, m) of the knots ``space`` of the points ``rows``.
        """
        n = x.shape[0]
        offsets = self._space_offsets
        # centred stencils for every point first (the common case); shifted ones only where those fail
        located = [a.locate(x[:, d]) for d, a in enumerate(self.axes)]
        firsts = np.array([f for f, _ in located]).reshape(self.r, n)
        weights = [w.reshape(n, 4) for _, w in located]
        space = tuple(firsts[d][None, :] + offsets[:, d:d + 1] for d in range(self.r))
        good = np.all(ok_at(space, np.ones(n, dtype=bool)), axis=0)
        if shift and not good.all():
            rows = np.flatnonzero(~good)
            per_axis = [a.candidates(x[rows, d]) for d, a in enumerate(self.axes)]
            found = np.zeros(len(rows), dtype=bool)
            for combo in self._space_combos[1:]:  # the centred one failed; fewest shifts first
                usable = np.all([per_axis[d][2][c] for d, c in enumerate(combo)], axis=0) & ~found
                if not usable.any():
                    continue
                mask = np.zeros(n, dtype=bool)
                mask[rows[usable]] = True
                trial = tuple(per_axis[d][0][c][None, usable] + offsets[:, d:d + 1] for d, c in enumerate(combo))
                ok = np.all(ok_at(trial, mask), axis=0)
                hit = np.flatnonzero(usable)[ok]
                for d, c in enumerate(combo):
                    firsts[d, rows[hit]] = per_axis[d][0][c][hit]
                    weights[d][rows[hit]] = per_axis[d][1][c][hit]
                found[hit] = True
                if found.all():
                    break
            good[rows[found]] = True
            space = tuple(firsts[d][None, :] + offsets[:, d:d + 1] for d in range(self.r))
        w = np.ones((len(offsets), n))
        for d in range(self.r):
            w = w * weights[d].T[offsets[:, d]]
        inside = np.ones(n, dtype=bool)
        for d, a in enumerate(self.axes):
            inside &= (x[:, d] >= a.lower - 1e-12) & (x[:, d] <= a.upper + 1e-12)
        return space, w, good & inside

    def _in_line(self, x: np.ndarray, ok: np.ndarray):
        """:meth:`_in_space` for r = 1 on a time slice's feasibility ``ok`` (knots,): the same stencils, at once.

        The centred stencil and the two shifted ones (:meth:`_Axis.candidates`) are weighed for every point
        together, and each point takes the first one of them whose knots are all feasible: the choice of
        :meth:`_in_space` (whose per-call overhead, on the few points of a bisection step, was most of
        :meth:`nodes`' time).
        """
        axis = self.axes[0]
        n = x.shape[0]
        # the centred stencil, as _Axis.locate (its weights to the bit), and the shifted ones, as candidates
        u = (x[:, 0] - axis.start) / axis.h
        cell = np.clip(np.floor(u), 0, axis.count - 1).astype(int)
        position = (x[:, 0] - axis.knots[0]) / axis.h
        firsts = np.stack([cell, cell - 1, cell + 1])
        usable = (firsts >= 0) & (firsts <= len(axis.knots) - 4)
        usable &= (position >= firsts - 1e-9) & (position <= firsts + 3 + 1e-9)
        usable[0] = True  # the centred stencil is always tried
        firsts = np.clip(firsts, 0, len(axis.knots) - 4)
        weights = np.concatenate([_lagrange4(u - cell + 1.0)[None], _lagrange4(position[None, :] - firsts[1:])])
        feasible = usable & np.all(ok[firsts[:, None, :] + np.arange(4)[None, :, None]], axis=1)  # (3, n)
        choice = np.where(feasible[0], 0, np.where(feasible[1], 1, np.where(feasible[2], 2, 0)))
        columns = np.arange(n)
        first, w = firsts[choice, columns], weights[choice, columns]  # (n,), (n, 4)
        good = feasible[choice, columns]
        good &= (x[:, 0] >= axis.lower - 1e-12) & (x[:, 0] <= axis.upper + 1e-12)
        return (first[None, :] + np.arange(4)[:, None],), w.T, good

    @property
    def rough(self) -> np.ndarray:
        """Knots (time, spatial...) next to which nodes are interpolated linearly (:meth:`mark_rough`)."""
        return self._rough

    @rough.setter
    def rough(self, rough: np.ndarray) -> None:
        self._rough = rough
        self._slices = {}  # the kept time slices' roughness is out of date

    def at_time(self, t: float) -> TimeSlice:
        """Knot data, feasibility and roughness interpolated to time ``t`` [s]: a :class:`TimeSlice`.

        Kept, read-only, for the times asked last (up to :data:`SLICE_MEMO` bytes): a stage's nodes, its
        position edges, the forward pass and later solves on the same lattice ask at the same times.
        """
        t = float(t)
        arrays = self._slices.get(t)
        if arrays is None:
            arrays = self._at_time(t)
            for a in arrays:
                a.setflags(write=False)
            size = sum(a.nbytes for a in arrays)
            while self._slices and size * (len(self._slices) + 1) > SLICE_MEMO:
                del self._slices[next(iter(self._slices))]
            self._slices[t] = arrays
        return arrays

    def _at_time(self, t: float) -> TimeSlice:
        """:meth:`at_time`, computed."""
        firsts, weights, usable = self.time_axis.candidates(np.array([float(t)]))
        ok = np.zeros(self.ok.shape[1:], dtype=bool)
        rough = np.zeros(self.ok.shape[1:], dtype=bool)
        data = np.zeros(self.data.shape[1:])
        for c in range(3):  # the same choice as _in_time, on whole time slices
            if not usable[c, 0]:
                continue
            f = int(firsts[c, 0])
            new = np.all(self.ok[f:f + 4], axis=0) & ~ok
            if c == 0:
                data = np.tensordot(weights[c, 0], self.data[f:f + 4], axes=(0, 0))
            elif new.any():
                data[new] = np.tensordot(weights[c, 0], self.data[f:f + 4][:, new], axes=(0, 0))
            rough[new] = np.any(self.rough[f:f + 4], axis=0)[new]
            ok |= new
            if ok.all():
                break
        if rough.any():  # next to a rough knot, linear in time between the two knots around t
            axis = self.time_axis
            u = (float(t) - axis.start) / axis.h
            k = int(np.clip(np.floor(u), 0, axis.count - 1))
            data[rough] = (k + 1 - u) * self.data[k][rough] + (u - k) * self.data[k + 1][rough]
        return TimeSlice(data, ok, rough)

    def _multilinear(self, x: np.ndarray, data: np.ndarray) -> np.ndarray:
        """The (multi)linear interpolation (n, F) of a time slice's ``data`` at ``x`` (n, r), inside its cells."""
        if self.r == 1:  # the same sums, without the corner loop
            a = self.axes[0]
            u = (x[:, 0] - a.start) / a.h
            cell = np.clip(np.floor(u), 0, a.count - 1).astype(int)
            f = (u - cell)[:, None]
            return (1.0 - f) * data[cell + 1] + f * data[cell + 2]
        corners = np.array(list(np.ndindex(*([2] * self.r))))  # (2^r, r)
        index, frac = [], []
        for d, a in enumerate(self.axes):
            u = (x[:, d] - a.start) / a.h
            cell = np.clip(np.floor(u), 0, a.count - 1).astype(int)
            index.append(cell + 1)  # knots[cell + 1] is the cell's lower knot (one ghost knot before)
            frac.append(u - cell)
        out = np.zeros((x.shape[0], data.shape[-1]))
        for corner in corners:
            weight = np.prod([f if c else 1.0 - f for f, c in zip(frac, corner)], axis=0)
            out += weight[:, None] * data[tuple(i + c for i, c in zip(index, corner))]
        return out

    def nodes(self, t: float, x: np.ndarray, at_time=None, dynamics: bool = True) -> NodeData:
        """Interpolated :class:`NodeData` at independent coordinates ``x`` (n, r), time ``t``.

        ``at_time`` may pass a precomputed :meth:`at_time` result for ``t``.
        Nodes of the edge band (see the module docstring) are solved exactly,
        each once per table. Without ``dynamics`` the band's nodes get their
        configuration alone (coordinates and clearance slack, no dynamics), and
        ``poly`` is None: for feasibility queries (:func:`~jdt_pin.dp.stage.position_edges`).
        """
        data, ok, rough = at_time if at_time is not None else self.at_time(t)
        x = np.atleast_2d(np.asarray(x, dtype=float))
        space, w, good = (self._in_line(x, ok) if self.r == 1 else
                          self._in_space(x, lambda index, rows: ok[index]))
        out = np.einsum("sn,snf->nf", w, data[space])
        if rough.any():  # next to a rough knot: the (multi)linear interpolation, which cannot overshoot
            coarse = np.flatnonzero(good & np.any(rough[space], axis=0))
            if len(coarse):
                out[coarse] = self._multilinear(x[coarse], data)
        if not good.all() and ok.any():
            t = float(t)
            solved = self._band(t, x, out, good, data, ok)
            if solved:
                rows = np.array([i for i, _ in solved])
                if dynamics:
                    keys = [(t, x[i].tobytes()) for i in rows]
                    missing = [m for m, key in enumerate(keys) if key not in self._edge_data]
                    if missing:
                        for m, f in zip(missing, self._features(np.array([solved[m][1] for m in missing]), t)):
                            self._edge_data[keys[m]] = f
                    out[rows] = np.array([self._edge_data[key] for key in keys])
                else:
                    qs = np.array([q for _, q in solved])
                    out[rows, :self.nv] = self.rmap.robot.coordinates(qs)
                    if self.clearance is not None:
                        out[rows, out.shape[1] - self.pairs:] = self.clearance.slack(qs)
                good[rows] = True
        return self._unpack(out, good, dynamics)

    def _band(self, t: float, x: np.ndarray, out: np.ndarray, good: np.ndarray, data: np.ndarray,
              ok: np.ndarray) -> list:
        """The edge band's nodes among ``x`` solved exactly: (row, configuration) of each one that solves.

        ``out``, ``good``: the interpolated data and feasibility of ``x`` (read only); ``data``, ``ok``:
        :meth:`at_time`'s knot data and feasibility at ``t``. Nodes are solved in order of distance from
        the feasible knots, each walked (steps of at most :data:`EDGE_STEP` knot steps) from the nearest
        configuration known: an interpolated node of this call, a band node of this call solved before (in
        this call or an earlier one), or a feasible knot. A step that fails, jumps or leaves the initial
        branch ends the walk. Each node is solved once per table (memo of :data:`EDGE_MEMO` nodes).
        """
        h = np.array([a.h for a in self.axes])
        inside = np.all([(x[:, d] >= a.lower - 1e-12) & (x[:, d] <= a.upper + 1e-12)
                         for d, a in enumerate(self.axes)], axis=0)
        if len(self._edges) > EDGE_MEMO:
            self._edges.clear()
            self._edge_data.clear()
        keys = {int(i): (t, x[i].tobytes()) for i in np.flatnonzero(~good & inside & ~self._next_to_stop(t, x))}
        pending = np.array([i for i in keys if keys[i] not in self._edges], dtype=int)
        if len(pending):
            knots, knot_x, knot_tree = self._feasible_knots(t, ok, h)
            distance, nearest = knot_tree.query(x[pending] / h, p=np.inf)
            for i in pending[distance > EDGE_KNOTS]:
                self._edges[keys[i]] = None
            near = distance <= EDGE_KNOTS
            order = np.argsort(distance[near], kind="stable")
            pending, nearest = pending[near][order], nearest[near][order]
            interpolated = np.flatnonzero(good)
            tree = cKDTree(x[interpolated] / h) if len(interpolated) else None
            # band nodes of this call solved before are warm starts too
            known = [i for i, key in keys.items() if self._edges.get(key) is not None]
            solved_x, solved_q = [x[i] for i in known], [self._edges[keys[i]] for i in known]
            for i, j in zip(pending, nearest):  # the candidates' warm starts: (x, coordinates or q)
                starts = [(knot_x[j], data[tuple(knots[j])][:self.nv], False)]
                if tree is not None:
                    k = interpolated[tree.query(x[i] / h, p=np.inf)[1]]
                    starts.append((x[k], out[k, :self.nv], False))
                if solved_x:
                    k = int(np.argmin(np.max(np.abs(np.array(solved_x) - x[i]) / h, axis=1)))
                    starts.append((solved_x[k], solved_q[k], True))
                x_from, warm, is_q = min(starts, key=lambda s: float(np.max(np.abs(s[0] - x[i]) / h)))
                q = self._walk(x_from, x[i], t, warm if is_q else self.rmap.robot.configuration(warm))
                self._edges[keys[i]] = q
                if q is not None:
                    solved_x.append(x[i])
                    solved_q.append(q)
        return [(i, self._edges[key]) for i, key in keys.items() if self._edges[key] is not None]

    def _feasible_knots(self, t: float, ok: np.ndarray, h: np.ndarray):
        """The feasible knots at ``t``: spatial indices (K, r), coordinates (K, r) and their k-d tree (in knot steps).

        Kept for the last time asked (a stage's nodes and its position edges ask at one time in turn).
        """
        if self._knots_at is None or self._knots_at[0] != t:
            knots = np.argwhere(ok)
            knot_x = np.column_stack([a.knots[knots[:, d]] for d, a in enumerate(self.axes)])
            self._knots_at = (t, knots, knot_x, cKDTree(knot_x / h))
        return self._knots_at[1:]

    def _walk(self, x_from: np.ndarray, x_to: np.ndarray, t: float, warm: np.ndarray) -> np.ndarray | None:
        """Inverse kinematics at ``x_to`` (r,), time ``t``, walked from ``warm`` (near a solution at ``x_from``).

        Returns the configuration, or None where a step fails.
        """
        h = min(a.h for a in self.axes)
        steps = max(1, math.ceil(float(np.max(np.abs(x_to - x_from))) / (EDGE_STEP * h) - 1e-9))
        sol = self.rmap.walk((t, x_from), (t, x_to), warm, steps, max_jump=self.max_jump, branch=self.branch,
                             tolerance=KNOT_TOLERANCE)
        return sol.q if sol.ok else None

    def points(self, ts: np.ndarray, x: np.ndarray, shift: bool = True) -> NodeData:
        """Interpolated :class:`NodeData` at n points, each with its own time: ``ts`` (n,), ``x`` (n, r).

        Without ``shift`` only centred stencils are used: the interpolant is then smooth in x and t
        (what a local optimiser needs), and the feasible region is that much smaller.
        """
        ts = np.asarray(ts, dtype=float)
        x = np.atleast_2d(np.asarray(x, dtype=float)).reshape(len(ts), self.r)
        if len(ts) > POINTS_CHUNK:  # bounded memory: the gathers below hold 4^(r+1) rows per point
            parts = [self.points(ts[i:i + POINTS_CHUNK], x[i:i + POINTS_CHUNK], shift)
                     for i in range(0, len(ts), POINTS_CHUNK)]
            return NodeData(np.concatenate([p.ok for p in parts]), np.concatenate([p.coords for p in parts]),
                            NodePolynomial(*(np.concatenate(f) for f in zip(*(p.poly for p in parts)))),
                            None if self.clearance is None else np.concatenate([p.slack for p in parts]))
        space, w, good = self._in_space(
            x, lambda index, rows: self._in_time(ts[rows], index, values=False, shift=shift)[0], shift)
        _, data = self._in_time(ts, space, shift=shift)
        out = np.einsum("sn,snf->nf", w, data)
        return self._unpack(out, good)

    def feasible(self, ts: np.ndarray, x: np.ndarray, shift: bool = True) -> np.ndarray:
        """Whether :meth:`points` (same ``shift``) would call each point feasible (n,), without interpolating."""
        ts = np.asarray(ts, dtype=float)
        x = np.atleast_2d(np.asarray(x, dtype=float)).reshape(len(ts), self.r)
        parts = []
        for i in range(0, len(ts), POINTS_CHUNK):
            t_part, x_part = ts[i:i + POINTS_CHUNK], x[i:i + POINTS_CHUNK]
            parts.append(self._in_space(x_part, lambda index, rows, t=t_part: self._in_time(
                t[rows], index, values=False, shift=shift)[0], shift)[2])
        return np.concatenate(parts or [np.zeros(0, dtype=bool)])

    def _unpack(self, flat: np.ndarray, ok: np.ndarray, dynamics: bool = True) -> NodeData:
        """Knot data rows (n, F) as :class:`NodeData`; without ``dynamics`` its ``poly`` is None (not unpacked)."""
        end = flat.shape[1] - self.pairs
        slack = flat[:, end:] if self.clearance is not None else None
        poly = NodePolynomial.unpack(flat[:, self.nv : end], self.nv, self.r) if dynamics else None
        return NodeData(ok, flat[:, : self.nv], poly, slack)
