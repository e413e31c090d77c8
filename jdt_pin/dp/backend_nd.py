r"""The enumerating DP backend (r >= 2; r = 1 for a peak criterion): multilinear interpolation, all controls.

For a peak criterion (:data:`~jdt_pin.problem.criteria.PEAK_CRITERIA`) the
recursion is max-plus, V_k(z) = min_u max(P(z, u), V_k+1(z')): the value is
the smallest worst instant from z on (exact on the lattice where every
landing is a node, as ``tests/test_peak.py`` checks by brute force).

Same discretisation as :mod:`jdt_pin.dp.backend_r1` (constant acceleration per
step, stage cost P dt, rest reached exactly on the last step), in 2r state
dimensions: the cost-to-go at a landing state is the multilinear
interpolation of the next stage's values over the 2^(2r) surrounding nodes,
and every combination of the r control grids is enumerated. A landing cell
with infeasible corners takes its feasible corners' weighted mean, and is
infeasible only when they carry less than half the weight (the r = 1 rule:
the feasible boundary lies half-way between a feasible and an infeasible
node, so it does not move by a cell per stage). The work grows as
(nodes × controls × 2^(2r)), so this is meant for coarse grids; the landing
cell of one velocity node and one control is the same at every position
node, so its weights are computed once per (velocity, control) pair.

The enumerated controls are always accelerations (the lattice's
``acceleration_axes``, :mod:`jdt_pin.dp.discretisation`): with acceleration
control the grid's control points; with torque control ±4 w_max / T, and the grid's torque range is a bound,
checked at every node on the torques c_ind + B a each acceleration demands
(as the r = 1 backend's real-valued control does). A torque grid itself would
be centred on zero while the torque that keeps a node's speed is c_ind, and an
effort-wide one steps by hundreds of N·m: no control would land on the lattice.

State nodes are flattened as ``pos_index * n_vel + vel_index`` with
C-ordered multi-indices over the r position axes and the r velocity axes.
The kernel takes four small structs: :class:`Lattice`, :class:`Controls`,
:class:`Nodes` (from :meth:`NDBackend.prepare`) and :class:`Effort`.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np
from numba import prange
from scipy.optimize import minimize

from ..jit import njit
from ..problem.problem import Problem
from .discretisation import StateGrid
from .lattice import NONE, SNAP, STOP, cell
from .stage import StageArrays


class Lattice(NamedTuple):
    """The state grid: position nodes, velocity nodes, time step and the 2r axes.

    ``positions`` (n_pos, r), ``velocities`` (n_vel, r), ``dt`` [s], and the
    2r axes' ``origins``, ``steps``, ``counts`` and flat ``strides``, and each
    position node's multi-index ``position_index`` (n_pos, r).
    """

    positions: np.ndarray
    velocities: np.ndarray
    dt: float
    origins: np.ndarray
    steps: np.ndarray
    counts: np.ndarray
    strides: np.ndarray
    position_index: np.ndarray


class Controls(NamedTuple):
    """Accelerations enumerated ``points`` (n_c, r) [rad/s^2 or m/s^2] and the grid's control bounds (r,).

    ``lower``/``upper``: accelerations, or with ``torque`` the independent
    joints' torques [N·m or N].
    """

    points: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    torque: bool


class Nodes(NamedTuple):
    """One stage's node arrays, n = n_pos × n_vel nodes flattened.

    ``ok`` (n,); P(a) = ``p0`` (n,) + ``p1`` (n, r)·a + aᵀ ``p2`` (n, r, r) a;
    the independent torques are ``c_ind`` (n, r) + ``B`` (n_pos, r, r) a;
    every joint's torque is ``tc`` (n, nv) + ``tu`` (n_pos, nv, r) a.
    """

    ok: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    c_ind: np.ndarray
    B: np.ndarray
    tc: np.ndarray
    tu: np.ndarray


class Effort(NamedTuple):
    """Effort ``limits`` (nv,) [N·m or N], checked when ``enabled``."""

    limits: np.ndarray
    enabled: bool


#: A landing cell whose feasible corners carry less than this share of the weight is infeasible
#: (the feasible boundary lies half-way between a feasible and an infeasible node, as in r = 1).
FEASIBLE_WEIGHT = 0.5


@njit(cache=True)
def _landing_corners(shift_steps, w_land, origins, steps, counts, strides, r, frac, lo, hi, weights, offsets):
    """The landing cell's corners of non-zero weight, common to every position node; their count (0: outside).

    The landing position lies ``shift_steps`` (r,) position steps from the
    node's own (a node's position is a grid point, so the cell's offset and
    fractions do not depend on it); the landing velocity is ``w_land`` (r,).
    Fills ``lo``/``hi`` (r,): the position indices for which the cell lies in
    the grid, and ``weights``/``offsets`` (2^(2r),): each corner's
    multilinear weight and its flat offset from the node's own position
    (velocity index 0).
    """
    base = 0
    for d in range(r):  # position: a cell offset and fraction, the same for every node
        o = math.floor(shift_steps[d])
        f = shift_steps[d] - o
        if f < SNAP:
            f = 0.0
        elif f > 1.0 - SNAP:
            o += 1
            f = 0.0
        frac[d] = f
        lo[d] = -o
        hi[d] = counts[d] - 1 - o - (1 if f > 0.0 else 0)
        if lo[d] > hi[d]:
            return 0
        base += o * strides[d]
    for d in range(r):  # velocity: an absolute cell
        j, g = cell(w_land[d], origins[r + d], steps[r + d], counts[r + d])
        if j < 0:
            return 0
        frac[r + d] = g
        base += j * strides[r + d]
    m = 0
    for corner in range(1 << (2 * r)):
        weight = 1.0
        offset = base
        for d in range(2 * r):
            bit = (corner >> d) & 1
            wd = frac[d] if bit else 1.0 - frac[d]
            if wd == 0.0:
                weight = 0.0
                break
            weight *= wd
            offset += bit * strides[d]
        if weight > 0.0:
            weights[m] = weight
            offsets[m] = offset
            m += 1
    return m


@njit(cache=True, parallel=True)
def backward_stage_nd(lattice, controls_grid, nodes, effort_limits, V_next, last, peak, bound):
    """Values (E, n), policy codes (E, n) and (node, control) pairs evaluated of one stage, for E value functions.

    ``V_next`` (E, n): the next stage's values of E DPs that differ only in
    their ends (the DP's own and its other ends, :mod:`jdt_pin.dp.candidates`):
    the checks and the stage cost of a (node, control) pair are shared, only
    the landing value is interpolated E times. When ``last``, ``V_next``
    holds the terminal values (0 where the arm may rest at T, inf elsewhere).
    With ``peak`` the recursion is max-plus: a node's value is min over the
    controls of max(P, value at the landing state), the smallest achievable
    worst P from there on (P >= 0). A control whose P exceeds ``bound`` (inf:
    none) is infeasible. The parallel loop runs over the velocity
    nodes: for one velocity node and one control the landing cell's offset
    and weights are the same at every position node (the positions are grid
    points), so they are computed once and every position node reuses them.
    """
    positions, velocities, dt, origins, steps, counts, strides, position_index = lattice
    controls, u_lo, u_hi, torque_control = controls_grid
    ok, p0, p1, p2, c_ind, B, tc, tu = nodes
    effort, use_effort = effort_limits
    n_pos, r = positions.shape
    n_vel = velocities.shape[0]
    n = n_pos * n_vel
    n_c = 1 if last else controls.shape[0]
    nv = tc.shape[1]
    n_corners = 1 << (2 * r)
    n_ends = V_next.shape[0]
    V = np.full((n_ends, n), np.inf)
    policy = np.full((n_ends, n), NONE, dtype=np.uint16)
    evaluated = np.zeros(n_vel, dtype=np.int64)
    for v in prange(n_vel):
        a = np.empty(r)
        shift = np.empty(r)
        w_land = np.empty(r)
        frac = np.empty(2 * r)
        lo = np.empty(r, dtype=np.int64)
        hi = np.empty(r, dtype=np.int64)
        weights = np.empty(n_corners)
        offsets = np.empty(n_corners, dtype=np.int64)
        best = np.full((n_ends, n_pos), np.inf)
        best_c = np.full((n_ends, n_pos), -1, dtype=np.int64)
        for p in range(n_pos):
            if ok[p * n_vel + v]:
                evaluated[v] += n_c
        for c in range(n_c):
            for d in range(r):  # the acceleration: the stop on the last step, else the control's
                w = velocities[v, d]
                a[d] = -w / dt if last else controls[c, d]
                shift[d] = (w * dt + 0.5 * a[d] * dt * dt) / steps[d]
                w_land[d] = 0.0 if last else w + a[d] * dt  # at rest exactly on the last step
            m = _landing_corners(shift, w_land, origins, steps, counts, strides, r, frac, lo, hi, weights, offsets)
            if m == 0:
                continue
            for p in range(n_pos):
                node = p * n_vel + v
                if not ok[node]:
                    continue
                inside = True
                for d in range(r):
                    i = position_index[p, d]
                    if i < lo[d] or i > hi[d]:
                        inside = False
                        break
                if not inside:
                    continue
                feasible = True
                if last or torque_control:  # within the control bounds (grid accelerations are, by construction)
                    for d in range(r):
                        u = a[d]
                        if torque_control:
                            u = c_ind[node, d]
                            for e in range(r):
                                u += B[p, d, e] * a[e]
                        if u < u_lo[d] - 1e-9 or u > u_hi[d] + 1e-9:
                            feasible = False
                            break
                if feasible and use_effort:
                    for joint in range(nv):
                        tau = tc[node, joint]
                        for d in range(r):
                            tau += tu[p, joint, d] * a[d]
                        if abs(tau) > effort[joint]:
                            feasible = False
                            break
                if not feasible:
                    continue
                cost = p0[node]
                for d in range(r):
                    cost += p1[node, d] * a[d]
                    for e in range(r):
                        cost += p2[node, d, e] * a[d] * a[e]
                if cost > bound:
                    continue
                anchor = p * n_vel
                for end in range(n_ends):
                    # the landing value: multilinear over the feasible corners, infeasible below FEASIBLE_WEIGHT
                    total = 0.0
                    weight = 0.0
                    for k in range(m):
                        value = V_next[end, anchor + offsets[k]]
                        if value < np.inf:
                            total += weights[k] * value
                            weight += weights[k]
                    if weight < FEASIBLE_WEIGHT:
                        continue
                    if weight < 1.0 - 1e-12:
                        total /= weight
                    if peak:
                        total = max(total, cost)
                    else:
                        total += cost * dt
                    if total < best[end, p]:
                        best[end, p] = total
                        best_c[end, p] = c
        for end in range(n_ends):
            for p in range(n_pos):
                if best_c[end, p] >= 0:
                    V[end, p * n_vel + v] = best[end, p]
                    policy[end, p * n_vel + v] = STOP if last else best_c[end, p]
    return V, policy, evaluated.sum()


class NDBackend:
    """The DP backend for r >= 2 independent joints (kernel above); see :mod:`jdt_pin.dp.driver`."""

    def __init__(self, problem: Problem, grid: StateGrid):
        axes = grid.axes
        counts = np.array([len(a) for a in axes], dtype=np.int64)
        strides = np.ones(len(axes), dtype=np.int64)
        for d in range(len(axes) - 2, -1, -1):
            strides[d] = strides[d + 1] * counts[d + 1]
        position_index = np.stack(np.unravel_index(np.arange(len(grid.positions)), counts[:len(axes) // 2]), axis=1)
        self.lattice = Lattice(grid.positions, grid.velocities, float(grid.dt), np.array([a[0] for a in axes]),
                               np.array([a[1] - a[0] for a in axes]), counts, strides,
                               np.ascontiguousarray(position_index, dtype=np.int64))
        self.controls = Controls(grid.controls, np.array([a[0] for a in grid.control_axes]),
                                 np.array([a[-1] for a in grid.control_axes]), problem.control_type == "torque")
        self.effort = Effort(problem.robot.effort_limits(), bool(problem.effort_limits))
        self.independent = problem.redundancy.independent_index
        self.rest = grid.rest
        self.w_bounds = (np.array([a[0] for a in grid.velocity_axes]), np.array([a[-1] for a in grid.velocity_axes]))
        self.peak = bool(problem.criterion.peak)
        self.bound = np.inf if problem.peak_bound is None else float(problem.peak_bound)

    def prepare(self, stage: StageArrays) -> Nodes:
        """The kernel's :class:`Nodes` of a stage."""
        poly, ind, W = stage.poly, self.independent, stage.velocities
        n_pos, n_vel = stage.ok.shape
        r = W.shape[1]
        tc = stage.poly.on_velocity_grid("tau", W)
        B = np.ascontiguousarray(poly.tau_u[:, ind, :])
        n = n_pos * n_vel
        return Nodes(stage.ok.reshape(n), stage.p0.reshape(n), stage.p1.reshape(n, r), stage.p2.reshape(n, r, r),
                     np.ascontiguousarray(tc[..., ind]).reshape(n, r), B, tc.reshape(n, -1),
                     np.ascontiguousarray(poly.tau_u))

    #: The kernels take no :func:`~jdt_pin.dp.stage.position_edges` (the landing rule is the weights' alone);
    #: ``edges`` arguments are accepted and left unused.
    uses_edges = False

    def backward(self, nodes: Nodes, V_next: np.ndarray, last: bool, land: np.ndarray, edges=None, margins=None):
        """Values (n_pos, n_vel), policy codes (n_pos, n_vel) and (node, control) pairs evaluated of one stage.

        (``edges``, ``margins``: the r = 1 backend's; unused here.)
        """
        (V,), (policy,), evaluated, _ = self.backward_ends(nodes, [V_next], last, [land])
        return V, policy, evaluated

    def backward_ends(self, nodes: Nodes, V_next: list, last: bool, lands: list, edges=None, margins=None):
        """:meth:`backward` for E DPs that differ only in their ends, in one kernel call.

        ``V_next``: E next-stage values (n_pos, n_vel); ``lands``: each one's rest positions (n_pos,) at T.
        Returns E values, E policies, the (node, control) pairs evaluated, counted once per end, and E margins
        (None: this backend's landing rule is the feasible corners' weight, :data:`FEASIBLE_WEIGHT`).
        """
        shape = V_next[0].shape
        stacked = np.empty((len(V_next), shape[0] * shape[1]))
        for e, (values, land) in enumerate(zip(V_next, lands)):
            if last:
                terminal = np.full(shape, np.inf)
                terminal[land, self.rest] = 0.0
                values = terminal
            stacked[e] = values.reshape(-1)
        V, policy, evaluated = backward_stage_nd(self.lattice, self.controls, nodes, self.effort, stacked, last,
                                                 self.peak, self.bound)
        return ([v.reshape(shape) for v in V], [c.reshape(shape) for c in policy],
                evaluated * len(V_next), [None] * len(V_next))

    def start_backward_ends(self, nodes: Nodes, V_next: list, last: bool, lands: list, edges=None, margins=None):
        """:meth:`backward_ends`, run now (its kernel is numba-parallel): a function that returns its outputs."""
        outputs = self.backward_ends(nodes, V_next, last, lands, edges, margins)
        return lambda: outputs

    def best_acceleration(self, nodes: Nodes, V_next: np.ndarray, x: np.ndarray, w: np.ndarray, edges=None,
                          margins=None):
        """The DP's own minimiser at local node 0 of ``nodes``, the actual state (x, w): its acceleration (r,).

        The backward pass's minimisation (every enumerated control, stage cost
        plus the multilinear cost-to-go of ``V_next`` with its landing rule) at
        a state off the grid; None where no control is feasible there.
        """
        values = self.step_values(nodes, V_next, x, w, self.controls.points)
        best = int(np.argmin(values))
        return self.controls.points[best].copy() if np.isfinite(values[best]) else None

    def step_values(self, nodes: Nodes, V_next: np.ndarray, x: np.ndarray, w: np.ndarray,
                    accelerations: np.ndarray, min_weight: float = FEASIBLE_WEIGHT, edges=None,
                    margins=None) -> np.ndarray:
        """Stage cost P dt (peak: max with) plus the cost-to-go of each acceleration (M, r) from the state (x, w).

        The state is local node 0 of ``nodes`` (built with the stage cost); the
        cost-to-go is the backward pass's: multilinear over the landing cell's
        feasible corners of ``V_next`` (n_pos, n_vel), infeasible below
        :data:`FEASIBLE_WEIGHT` (``min_weight``: a relaxed rule). inf where the node is infeasible, a
        bound at the state is broken (control, effort, ``peak_bound``) or the landing is
        off the grid or infeasible.
        """
        dt, r = self.lattice.dt, len(w)
        A = np.asarray(accelerations, dtype=float).reshape(-1, r)
        out = np.full(len(A), np.inf)
        if not nodes.ok[0]:
            return out
        keep = self._within_bounds(nodes, A, 0, 0)
        cost = nodes.p0[0] + A @ nodes.p1[0] + np.einsum("md,de,me->m", A, nodes.p2[0], A)
        keep &= cost <= self.bound
        value = self._landing_values(V_next, x + w * dt + 0.5 * A * dt * dt, w + A * dt, min_weight)
        total = np.maximum(value, cost) if self.peak else value + cost * dt
        out[keep] = total[keep]
        return out

    def accelerations(self, nodes: Nodes, w: np.ndarray, count: int) -> np.ndarray:
        """About ``count`` accelerations (M, r): a product grid over the enumerated range and the velocity grid.

        Each axis spans the enumerated controls' range intersected with the
        accelerations that keep the velocity on the grid (torque and effort
        bounds are left to :meth:`step_values`); (0, r) when that box is empty.
        """
        dt, r = self.lattice.dt, len(w)
        points = self.controls.points
        lo = np.maximum(points.min(axis=0), (self.w_bounds[0] - w) / dt)
        hi = np.minimum(points.max(axis=0), (self.w_bounds[1] - w) / dt)
        if np.any(lo > hi):
            return np.zeros((0, r))
        per_axis = max(2, int(round(count ** (1.0 / r))))
        axes = [np.linspace(a, b, per_axis) for a, b in zip(lo, hi)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, r)

    def admits(self, nodes: Nodes, w: np.ndarray, last: bool) -> np.ndarray:
        """Which states (M,) — position node m with velocity ``w[m]`` of ``nodes`` — a solve may stand at.

        ``nodes`` is built on M positions and the M velocities ``w`` (M, r);
        its diagonal is each state: feasible (every node rule, exactly at that
        state) and, when ``last``, able to take the stopping step a = -w / dt
        within the control and effort bounds there.
        """
        M = len(w)
        ok = np.asarray(nodes.ok).reshape(M, M)[np.arange(M), np.arange(M)].copy()
        if last:
            for m in np.flatnonzero(ok):
                ok[m] = self._within_bounds(nodes, (-w[m] / self.lattice.dt)[None, :], m, m)[0]
        return ok

    def _within_bounds(self, nodes: Nodes, A: np.ndarray, p: int, v: int) -> np.ndarray:
        """Which accelerations (M, r) keep the control and effort bounds at local node (p, v), as the kernel checks."""
        n_vel = len(nodes.ok) // nodes.B.shape[0]
        node = p * n_vel + v
        u = self.controls
        ok = np.ones(len(A), dtype=bool)
        U = nodes.c_ind[node] + A @ nodes.B[p].T if u.torque else A
        ok &= np.all((U >= u.lower - 1e-9) & (U <= u.upper + 1e-9), axis=1)
        if self.effort.enabled:
            tau = nodes.tc[node] + A @ nodes.tu[p].T
            ok &= np.all(np.abs(tau) <= self.effort.limits, axis=1)
        return ok

    def _landing_values(self, V_next: np.ndarray, X: np.ndarray, W: np.ndarray,
                        min_weight: float = FEASIBLE_WEIGHT) -> np.ndarray:
        """The backward pass's cost-to-go (M,) at landing states (X, W), each (M, r); inf off the grid or infeasible.

        Infeasible where the feasible corners carry less than ``min_weight`` of the weight (or none).
        """
        lat = self.lattice
        f = (np.hstack([X, W]) - lat.origins) / lat.steps
        index = np.floor(f)
        frac = f - index
        index = index.astype(np.int64)
        up = frac > 1.0 - SNAP  # the kernel's snapping (:func:`~jdt_pin.dp.lattice.cell`)
        index[up] += 1
        frac[up | (frac < SNAP)] = 0.0
        top = lat.counts - 1
        on_grid = np.all((index >= 0) & (index <= top) & ~((frac > 0.0) & (index + 1 > top)), axis=1)
        flat_values = V_next.reshape(-1)
        total, weight = np.zeros(len(f)), np.zeros(len(f))
        for bits in itertools.product((0, 1), repeat=f.shape[1]):
            b = np.array(bits)
            corner_weight = np.prod(np.where(b, frac, 1.0 - frac), axis=1)
            flat = np.minimum(index + b, top).clip(0) @ lat.strides
            value = flat_values[flat]
            use = on_grid & (corner_weight > 0.0) & np.isfinite(value)
            total[use] += corner_weight[use] * value[use]
            weight[use] += corner_weight[use]
        out = np.full(len(f), np.inf)
        good = on_grid & (weight >= min_weight) & (weight > 0.0)
        out[good] = total[good] / np.where(weight[good] < 1.0 - 1e-12, weight[good], 1.0)
        return out

    def acceleration(self, nodes: Nodes, code: int, i: int, j: int) -> np.ndarray:
        """The acceleration (r,) of control ``code`` (the same at every node (i, j) of ``nodes``)."""
        return self.controls.points[code]

    def clip(self, nodes: Nodes, a: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``a`` moved into the bounds at local node (0, 0) (the actual state, velocity ``w``).

        Box bounds (the velocity grid; acceleration control's bounds) are
        clipped; where torque control's bounds or the effort limits are then
        broken, ``a`` is projected onto that polytope (nearest point).
        """
        dt = self.lattice.dt
        a = np.clip(a, (self.w_bounds[0] - w) / dt, (self.w_bounds[1] - w) / dt)
        if not self.controls.torque:
            a = np.clip(a, self.controls.lower, self.controls.upper)
        G, h = self._polytope(nodes, w)
        if G is None or np.all(G @ a <= h + 1e-12):
            return a
        solution = minimize(lambda z: 0.5 * np.sum((z - a) ** 2), a, jac=lambda z: z - a, method="SLSQP",
                            constraints=[{"type": "ineq", "fun": lambda z: h - G @ z, "jac": lambda z: -G}])
        return solution.x if solution.success and np.all(G @ solution.x <= h + 1e-9) else a

    def _polytope(self, nodes: Nodes, w: np.ndarray):
        """Rows G a <= h of the bounds at local node (0, 0) that are not boxes in a: torque control, effort."""
        dt, (w_lo, w_hi) = self.lattice.dt, self.w_bounds
        r = len(w)
        rows, rhs = [np.eye(r), -np.eye(r)], [(w_hi - w) / dt, (w - w_lo) / dt]
        polytope = False
        if self.controls.torque:  # lower <= c + B a <= upper
            B, c = nodes.B[0], nodes.c_ind[0]
            rows += [B, -B]
            rhs += [self.controls.upper - c, c - self.controls.lower]
            polytope = True
        if self.effort.enabled:  # |tc + tu a| <= effort
            tu, tc = nodes.tu[0], nodes.tc[0]
            rows += [tu, -tu]
            rhs += [self.effort.limits - tc, self.effort.limits + tc]
            polytope = True
        if not polytope:
            return None, None
        return np.vstack(rows), np.concatenate(rhs)
