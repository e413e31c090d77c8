r"""The r = 1 backend of the DP: one independent joint, exact minimisation over the control grid.

Discretisation (see :mod:`jdt_pin.dp.driver`): state (x, w) = (q_ind, q̇_ind) on a
regular grid; on each step of length dt the independent acceleration a is
constant, so

    w' = w + a dt,    x' = x + w dt + a dt^2 / 2,

and the stage cost is P(x, w, a, t_k) dt with P quadratic in a:
P = p0 + p1 a + p2 a^2 (exact for the built-in criteria). The cost-to-go at
the off-grid landing state is the bilinear interpolation of the next stage's
node values; a landing cell with an infeasible corner (of non-zero weight) is
infeasible. The last step's acceleration is the one that brings w exactly to
zero, a = -w / dt, checked against every bound.

The kernels take three small structs: :class:`Axes` (the state grid),
:class:`Controls` (the control grid) and :class:`Nodes` (one stage's node
arrays, from :meth:`R1Backend.prepare`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ..problem.problem import Problem
from .discretisation import StateGrid
from .lattice import NONE, SNAP, STOP, cell
from .stage import StageArrays


class Axes(NamedTuple):
    """The state grid: positions ``x`` (n_x,) [rad or m], velocities ``w`` (n_w,) [rad/s or m/s], step ``dt`` [s]."""

    x: np.ndarray
    w: np.ndarray
    dt: float


class Controls(NamedTuple):
    """The control grid ``lower + c step``, c = 0 .. count - 1: torques [N·m or N] or accelerations."""

    lower: float
    step: float
    count: int
    torque: bool


class Nodes(NamedTuple):
    """One stage's node arrays (n_x, n_w) for the kernels.

    ``ok``: feasible (limits, and some acceleration within the effort limits);
    ``a_lo``, ``a_hi``: the acceleration interval the effort limits allow;
    ``p0``, ``p1``, ``p2``: P(a) = p0 + p1 a + p2 a^2; ``c_ind`` (n_x, n_w),
    ``b_ind`` (n_x,): the independent joint's torque is c_ind + b_ind a.
    """

    ok: np.ndarray
    a_lo: np.ndarray
    a_hi: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    c_ind: np.ndarray
    b_ind: np.ndarray


@njit(cache=True, inline="always")
def _bilinear(V, i, fx, j, fw):
    """Bilinear value; inf if a corner of non-zero weight is infeasible (inf)."""
    total = 0.0
    for di in range(2):
        wx = (1.0 - fx) if di == 0 else fx
        if wx == 0.0:
            continue
        for dj in range(2):
            ww = (1.0 - fw) if dj == 0 else fw
            if ww == 0.0:
                continue
            v = V[i + di, j + dj]
            if v == np.inf:
                return np.inf
            total += wx * ww * v
    return total


@njit(cache=True, parallel=True)
def effort_bounds(w_grid, ok, tau0, tau1, tau2, tau_u, effort, use_effort):
    """Node feasibility and the acceleration interval allowed by the joints' effort limits.

    ``ok`` (n_x, n_w): the nodes feasible otherwise. Returns ``ok`` (also
    false where no acceleration meets every effort limit), ``a_lo``, ``a_hi``
    (n_x, n_w) [rad/s^2 or m/s^2]; the torque is tau0 + tau1 w + tau2 w^2 + tau_u a.
    """
    n_x, nv = tau0.shape
    n_w = w_grid.shape[0]
    good_nodes = np.zeros((n_x, n_w), dtype=np.bool_)
    a_lo = np.full((n_x, n_w), -np.inf)
    a_hi = np.full((n_x, n_w), np.inf)
    for i in prange(n_x):
        for j in range(n_w):
            if not ok[i, j]:
                continue
            w = w_grid[j]
            good = True
            lo = -np.inf
            hi = np.inf
            if use_effort:
                for k in range(nv):
                    c = tau0[i, k] + tau1[i, k] * w + tau2[i, k] * w * w
                    u = tau_u[i, k]
                    if u > 0.0:
                        lo = max(lo, (-effort[k] - c) / u)
                        hi = min(hi, (effort[k] - c) / u)
                    elif u < 0.0:
                        lo = max(lo, (effort[k] - c) / u)
                        hi = min(hi, (-effort[k] - c) / u)
                    elif abs(c) > effort[k]:
                        good = False
                if lo > hi:
                    good = False
            good_nodes[i, j] = good
            a_lo[i, j] = lo
            a_hi[i, j] = hi
    return good_nodes, a_lo, a_hi


@njit(cache=True, parallel=True)
def node_polynomial(w_grid, c0, c1, c2):
    """c0 + c1 w + c2 w^2 at every node (n_x, n_w), from per-position coefficients (n_x,)."""
    n_x = c0.shape[0]
    n_w = w_grid.shape[0]
    out = np.empty((n_x, n_w))
    for i in prange(n_x):
        for j in range(n_w):
            w = w_grid[j]
            out[i, j] = c0[i] + (c1[i] + c2[i] * w) * w
    return out


@njit(cache=True, inline="always")
def control_to_accel(c, u_lo, u_step, torque_control, c_ind, b_ind):
    """Acceleration of control index c (torque control: a = (u - c_ind) / b_ind)."""
    u = u_lo + c * u_step
    if torque_control:
        return (u - c_ind) / b_ind
    return u


@njit(cache=True, inline="always")
def control_index_range(a_lo, a_hi, u_lo, u_step, n_u, torque_control, c_ind, b_ind):
    """Control indices whose acceleration lies in [a_lo, a_hi]: (first, last), first > last if none."""
    if torque_control:
        if abs(b_ind) < 1e-12:
            return 0, -1
        if b_ind > 0.0:
            u_min, u_max = c_ind + b_ind * a_lo, c_ind + b_ind * a_hi
        else:
            u_min, u_max = c_ind + b_ind * a_hi, c_ind + b_ind * a_lo
    else:
        u_min, u_max = a_lo, a_hi
    first = max(0, math.ceil((u_min - u_lo) / u_step - 1e-9))
    last = min(n_u - 1, math.floor((u_max - u_lo) / u_step + 1e-9))
    return first, last


@njit(cache=True, inline="always")
def _transition_value(c, alpha, beta, x, w, dt, x_min, dx, n_x, w_min, dw, n_w, V_next, p0, p1, p2):
    """Stage cost plus interpolated cost-to-go of control index c (inf if infeasible)."""
    a = alpha + beta * c
    xi, fx = cell(x + w * dt + 0.5 * a * dt * dt, x_min, dx, n_x)
    if xi < 0:
        return np.inf
    wj, fw = cell(w + a * dt, w_min, dw, n_w)
    if wj < 0:
        return np.inf
    value = _bilinear(V_next, xi, fx, wj, fw)
    if value == np.inf:
        return value
    return value + (p0 + p1 * a + p2 * a * a) * dt


@njit(cache=True, inline="always")
def _stop_value(x, w, dt, a_lo, a_hi, torque_control, c_ind, b_ind, u_lo, u_hi, x_min, dx, n_x, land_ok, p0, p1, p2):
    """Cost of the last step, whose acceleration -w/dt stops the joint exactly (inf if out of bounds)."""
    a = -w / dt
    if a < a_lo - 1e-9 or a > a_hi + 1e-9:
        return np.inf
    u = c_ind + b_ind * a if torque_control else a
    if u < u_lo - 1e-9 or u > u_hi + 1e-9:
        return np.inf
    li, lf = cell(x + 0.5 * w * dt, x_min, dx, n_x)
    if li < 0 or not land_ok[li] or (lf > 0.0 and not land_ok[li + 1]):
        return np.inf
    return (p0 + p1 * a + p2 * a * a) * dt


@njit(cache=True, inline="always")
def _last_in_cell(f0, slope, c, inv_slope):
    """The end of the piece of controls on which the interpolation cell is fixed.

    That is the largest c' >= c with floor(f0 + slope c'') equal to
    floor(f0 + slope c) and a non-zero fraction for every c'' in (c, c'].
    ``inv_slope`` is 1 / slope (0 when slope is 0).
    """
    f = f0 + slope * c
    i = math.floor(f)
    if slope > 0.0:
        crossing = (i + 1 - f0) * inv_slope
    elif slope < 0.0:
        if f - i < SNAP:  # on a grid line, moving down: the next value is in another cell
            return c
        crossing = (i - f0) * inv_slope
    else:
        return 1 << 30
    return max(c, math.ceil(crossing - 1e-9) - 1)


@njit(cache=True, inline="always")
def _lattice_constants(axes, controls):
    """Sizes, steps and bounds of the state and control grids."""
    n_x = axes.x.shape[0]
    n_w = axes.w.shape[0]
    dx = axes.x[1] - axes.x[0] if n_x > 1 else 1.0
    dw = axes.w[1] - axes.w[0] if n_w > 1 else 1.0
    u_hi = controls.lower + (controls.count - 1) * controls.step
    return n_x, n_w, dx, dw, axes.x[0], axes.w[0], axes.w[n_w - 1], u_hi


@njit(cache=True, parallel=True)
def backward_stage(axes, controls, nodes, V_next, last, land_ok):
    """One backward step: values, policy codes (n_x, n_w) of stage k, and the transitions covered.

    "Transitions covered" counts the (node, control) pairs in range.

    Same result as :func:`backward_stage_reference` (every control evaluated),
    found faster: the landing states of consecutive controls move along a line,
    and on each stretch where they stay in one interpolation cell the total
    cost is a quadratic in the control index, so only its integer minimiser
    and the stretch's end points are evaluated.

    ``axes``, ``controls``, ``nodes``: :class:`Axes`, :class:`Controls`,
    :class:`Nodes`. ``V_next``: values of stage k+1 (ignored when ``last``).
    ``land_ok`` (n_x): for the last step, the stage-N positions where the arm
    may come to rest.
    """
    x_grid, w_grid, dt = axes.x, axes.w, axes.dt
    ok, a_lo, a_hi, p0, p1, p2, c_ind, b_ind = nodes
    u_lo, u_step, n_u, torque_control = controls
    n_x, n_w, dx, dw, x_min, w_min, w_max, u_hi = _lattice_constants(axes, controls)
    V = np.full((n_x, n_w), np.inf)
    policy = np.full((n_x, n_w), NONE, dtype=np.uint16)
    counts = np.zeros(n_x, dtype=np.int64)
    half = (n_x + 1) // 2
    for ii in prange(n_x):
        # interleave rows so both threads get a share of every region of the grid
        i = 2 * ii if ii < half else 2 * (ii - half) + 1
        x = x_grid[i]
        for j in range(n_w):
            if not ok[i, j]:
                continue
            w = w_grid[j]
            if last:
                value = _stop_value(x, w, dt, a_lo[i, j], a_hi[i, j], torque_control, c_ind[i, j], b_ind[i],
                                    u_lo, u_hi, x_min, dx, n_x, land_ok, p0[i, j], p1[i, j], p2[i, j])
                if value < np.inf:
                    V[i, j] = value
                    policy[i, j] = STOP
                    counts[i] += 1
                continue
            lo = max(a_lo[i, j], (w_min - w) / dt)
            hi = min(a_hi[i, j], (w_max - w) / dt)
            first, final = control_index_range(lo, hi, u_lo, u_step, n_u, torque_control, c_ind[i, j], b_ind[i])
            if first > final:
                continue
            counts[i] += final - first + 1
            if torque_control:
                alpha = (u_lo - c_ind[i, j]) / b_ind[i]
                beta = u_step / b_ind[i]
            else:
                alpha = u_lo
                beta = u_step
            P0, P1, P2 = p0[i, j], p1[i, j], p2[i, j]
            # landing coordinates in cell units: fx = fx0 + fx1 c, fw = fw0 + fw1 c
            fx0 = (x + w * dt + 0.5 * alpha * dt * dt - x_min) / dx
            fx1 = 0.5 * beta * dt * dt / dx
            fw0 = (w + alpha * dt - w_min) / dw
            fw1 = beta * dt / dw
            inv_fx1 = 1.0 / fx1 if fx1 != 0.0 else 0.0
            inv_fw1 = 1.0 / fw1 if fw1 != 0.0 else 0.0
            best = np.inf
            best_c = -1
            c = first
            while c <= final:
                end = min(final, _last_in_cell(fx0, fx1, c, inv_fx1), _last_in_cell(fw0, fw1, c, inv_fw1))
                # Is control c itself strictly inside the stretch's cell? Then the
                # quadratic covers [c, end]; otherwise c is evaluated on its own.
                fxc = fx0 + fx1 * c
                fwc = fw0 + fw1 * c
                xi = math.floor(fxc)
                wj = math.floor(fwc)
                gx = fxc - xi
                gw = fwc - wj
                start = c
                if not (end > c and gx > SNAP and gx < 1.0 - SNAP and gw > SNAP and gw < 1.0 - SNAP):
                    value = _transition_value(c, alpha, beta, x, w, dt, x_min, dx, n_x, w_min, dw, n_w, V_next,
                                              P0, P1, P2)
                    if value < best:
                        best = value
                        best_c = c
                    if end <= c + 1:
                        if end == c + 1:
                            value = _transition_value(end, alpha, beta, x, w, dt, x_min, dx, n_x, w_min, dw, n_w,
                                                      V_next, P0, P1, P2)
                            if value < best:
                                best = value
                                best_c = end
                        c = end + 1
                        continue
                    start = c + 1
                    fx_mid = fx0 + fx1 * start
                    fw_mid = fw0 + fw1 * start
                    xi = math.floor(fx_mid)
                    wj = math.floor(fw_mid)
                # [start, end]: one cell, all fractions non-zero -> total cost quadratic in c
                if xi < 0 or wj < 0 or xi + 1 > n_x - 1 or wj + 1 > n_w - 1:
                    for cc in range(start, end + 1):  # partly outside the grid: plain evaluation
                        value = _transition_value(cc, alpha, beta, x, w, dt, x_min, dx, n_x, w_min, dw, n_w, V_next,
                                                  P0, P1, P2)
                        if value < best:
                            best = value
                            best_c = cc
                    c = end + 1
                    continue
                v00 = V_next[xi, wj]
                v10 = V_next[xi + 1, wj]
                v01 = V_next[xi, wj + 1]
                v11 = V_next[xi + 1, wj + 1]
                if v00 == np.inf or v10 == np.inf or v01 == np.inf or v11 == np.inf:
                    c = end + 1  # every control of the stretch lands in a cell with an infeasible corner
                    continue
                gx0 = fx0 - xi
                gw0 = fw0 - wj
                cross = v00 - v10 - v01 + v11
                # total(cc) = q0 + q1 cc + q2 cc^2 on the stretch
                q2 = cross * fx1 * fw1 + P2 * beta * beta * dt
                q1 = ((v10 - v00) * fx1 + (v01 - v00) * fw1 + cross * (gx0 * fw1 + fx1 * gw0)
                      + (P1 * beta + 2.0 * P2 * alpha * beta) * dt)
                q0 = (v00 + (v10 - v00) * gx0 + (v01 - v00) * gw0 + cross * gx0 * gw0
                      + (P0 + P1 * alpha + P2 * alpha * alpha) * dt)
                lo_c = start
                hi_c = end
                if q2 > 0.0:
                    star = -q1 / (2.0 * q2)
                    cand = min(max(math.floor(star), lo_c), hi_c)
                    value = q0 + (q1 + q2 * cand) * cand
                    if cand + 1 <= hi_c:
                        v2 = q0 + (q1 + q2 * (cand + 1)) * (cand + 1)
                        if v2 < value:
                            value = v2
                            cand = cand + 1
                else:
                    cand = lo_c
                    value = q0 + (q1 + q2 * lo_c) * lo_c
                    v2 = q0 + (q1 + q2 * hi_c) * hi_c
                    if v2 < value:
                        value = v2
                        cand = hi_c
                if value < best:
                    best = value
                    best_c = cand
                c = end + 1
            if best_c >= 0:
                V[i, j] = best
                policy[i, j] = best_c
    return V, policy, counts.sum()


@njit(cache=True, parallel=True)
def backward_stage_reference(axes, controls, nodes, V_next, last, land_ok):
    """:func:`backward_stage` by plain enumeration of every control (the reference for tests)."""
    x_grid, w_grid, dt = axes.x, axes.w, axes.dt
    ok, a_lo, a_hi, p0, p1, p2, c_ind, b_ind = nodes
    u_lo, u_step, n_u, torque_control = controls
    n_x, n_w, dx, dw, x_min, w_min, w_max, u_hi = _lattice_constants(axes, controls)
    V = np.full((n_x, n_w), np.inf)
    policy = np.full((n_x, n_w), NONE, dtype=np.uint16)
    for i in prange(n_x):
        x = x_grid[i]
        for j in range(n_w):
            if not ok[i, j]:
                continue
            w = w_grid[j]
            lo = max(a_lo[i, j], (w_min - w) / dt)
            hi = min(a_hi[i, j], (w_max - w) / dt)
            if last:
                value = _stop_value(x, w, dt, a_lo[i, j], a_hi[i, j], torque_control, c_ind[i, j], b_ind[i],
                                    u_lo, u_hi, x_min, dx, n_x, land_ok, p0[i, j], p1[i, j], p2[i, j])
                if value < np.inf:
                    V[i, j] = value
                    policy[i, j] = STOP
                continue
            first, final = control_index_range(lo, hi, u_lo, u_step, n_u, torque_control, c_ind[i, j], b_ind[i])
            best = np.inf
            best_c = -1
            for c in range(first, final + 1):
                a = control_to_accel(c, u_lo, u_step, torque_control, c_ind[i, j], b_ind[i])
                xi, fx = cell(x + w * dt + 0.5 * a * dt * dt, x_min, dx, n_x)
                if xi < 0:
                    continue
                wj, fw = cell(w + a * dt, w_min, dw, n_w)
                if wj < 0:
                    continue
                value = _bilinear(V_next, xi, fx, wj, fw)
                if value == np.inf:
                    continue
                value += (p0[i, j] + p1[i, j] * a + p2[i, j] * a * a) * dt
                if value < best:
                    best = value
                    best_c = c
            if best_c >= 0:
                V[i, j] = best
                policy[i, j] = best_c
    return V, policy


class R1Backend:
    """The DP backend for one independent joint (kernels above); see :mod:`jdt_pin.dp.driver`."""

    def __init__(self, problem: Problem, grid: StateGrid):
        (x,), (w,), (u,) = grid.position_axes, grid.velocity_axes, grid.control_axes
        self.axes = Axes(x, w, float(grid.dt))
        self.controls = Controls(float(u[0]), float(u[1] - u[0]) if len(u) > 1 else 1.0, len(u),
                                 problem.control_type == "torque")
        self.effort = problem.robot.effort_limits()
        self.use_effort = bool(problem.effort_limits)
        self.independent = int(problem.redundancy.independent_index[0])
        self._unbounded_arrays: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def _unbounded(self, shape: tuple) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration bounds -inf, inf of ``shape``, allocated once (the kernels only read them).

        (Not flagged read-only: numba would compile the kernels again for read-only arrays.)
        """
        if shape not in self._unbounded_arrays:
            self._unbounded_arrays[shape] = (np.full(shape, -np.inf), np.full(shape, np.inf))
        return self._unbounded_arrays[shape]

    def prepare(self, stage: StageArrays) -> Nodes:
        """The kernels' :class:`Nodes` of a stage."""
        w = np.ascontiguousarray(stage.velocities[:, 0])
        poly, ind = stage.poly, self.independent
        tau1, tau2, tau_u = poly.tau1[..., 0], poly.tau2[..., 0, 0], poly.tau_u[..., 0]
        if self.use_effort:
            ok, a_lo, a_hi = effort_bounds(w, stage.ok, *(np.ascontiguousarray(c) for c in (poly.tau0, tau1, tau2,
                                                                                           tau_u)), self.effort, True)
        else:  # no effort limits: the acceleration is unbounded by them (one pair of arrays per shape)
            ok, (a_lo, a_hi) = stage.ok, self._unbounded(stage.ok.shape)
        c_ind = node_polynomial(w, *(np.ascontiguousarray(c[:, ind]) for c in (poly.tau0, tau1, tau2)))
        return Nodes(ok, a_lo, a_hi, np.ascontiguousarray(stage.p0), np.ascontiguousarray(stage.p1[..., 0]),
                     np.ascontiguousarray(stage.p2[..., 0, 0]), c_ind, np.ascontiguousarray(tau_u[:, ind]))

    def backward(self, nodes: Nodes, V_next: np.ndarray, last: bool, land: np.ndarray):
        """Values (n_x, n_w), policy codes (n_x, n_w) and transitions covered of one stage."""
        return backward_stage(self.axes, self.controls, nodes, V_next, last, land)

    def acceleration(self, nodes: Nodes, code: int, i: int, j: int) -> np.ndarray:
        """The acceleration (1,) of control ``code`` at local node (i, j) of ``nodes``."""
        u = self.controls
        return np.array([control_to_accel(code, u.lower, u.step, u.torque, nodes.c_ind[i, j], nodes.b_ind[i])])

    def clip(self, nodes: Nodes, a: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``a`` clipped to the bounds at local node (0, 0) (the actual state, velocity ``w``)."""
        axes, u = self.axes, self.controls
        u_hi = u.lower + (u.count - 1) * u.step
        lo = max(nodes.a_lo[0, 0], (axes.w[0] - w[0]) / axes.dt)
        hi = min(nodes.a_hi[0, 0], (axes.w[-1] - w[0]) / axes.dt)
        if u.torque:
            b, c = nodes.b_ind[0], nodes.c_ind[0, 0]
            bound = sorted(((u.lower - c) / b, (u_hi - c) / b))
            lo, hi = max(lo, bound[0]), min(hi, bound[1])
        else:
            lo, hi = max(lo, u.lower), min(hi, u_hi)
        if lo <= hi:
            return np.array([min(max(a[0], lo), hi)])
        return a
