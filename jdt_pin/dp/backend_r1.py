r"""The r = 1 backend of the DP: one independent joint, exact minimisation over the control grid.

Discretisation (see :mod:`jdt_pin.dp.driver`): state (x, w) = (q_ind, q̇_ind) on a
regular grid; on each step of length dt the independent acceleration a is
constant, so

    w' = w + a dt,    x' = x + w dt + a dt^2 / 2,

and the stage cost is P(x, w, a, t_k) dt with P quadratic in a:
P = p0 + p1 a + p2 a^2 (exact for the built-in criteria). The cost-to-go at
the off-grid landing state is the bilinear interpolation of the next stage's
node values less a curvature correction per axis (:func:`_landing_value`,
:func:`curvatures`), so that on each piece of the control the value stays a
quadratic; a landing cell with infeasible corners takes the feasible corners'
weighted mean, feasible where they weigh at least half and the landing lies
where the position rules hold (:func:`~jdt_pin.dp.stage.position_edges`). The
last step's acceleration is the one that brings w exactly to zero,
a = -w / dt, checked against every bound.

The kernels take three small structs: :class:`Axes` (the state grid),
:class:`Controls` (the control grid) and :class:`Nodes` (one stage's node
arrays, from :meth:`R1Backend.prepare`).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba
import numpy as np

from ..jit import njit
from ..problem.problem import Problem
from .discretisation import StateGrid
from .lattice import MAX_CONTROLS, NONE, SNAP, STOP, cell
from .stage import StageArrays

#: Fixed-point levels of the real-valued control in a policy code (every code below STOP).
CODES = MAX_CONTROLS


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


@njit(cache=True)
def _limited(v0, v1, v2, v3):
    """The curvature of the cell between v1 and v2 of four values in a row, limited (0 where v1 or v2 is inf).

    The minmod of the second differences at v1 and v2 (0 where their signs
    differ), and at most 2 |v2 - v1| in size: the quadratic through v1 and v2
    then has no extremum inside the cell, so the interpolated value stays
    between them (a minimiser cannot exploit a dip that a non-smooth cost-to-go
    does not have; a quadratic one is still interpolated exactly where its
    extremum lies outside the cell). Where v0 or v3 is inf (the end of a line,
    an infeasible node) the one second difference left, with the same bound:
    next to a joint stop or the inverse kinematics' fold, where optima ride and
    the cost-to-go is most curved, the cell is not left to bilinear
    interpolation (on a random 3R arm whose start lies 0.017 rad from the fold,
    the DP's prediction went from 87.4 to 71.6, its motion from 47.7 to 45.5).
    """
    if not (v1 < np.inf and v2 < np.inf):
        return 0.0
    bound = 2.0 * abs(v2 - v1)
    if v0 < np.inf and v3 < np.inf:
        d1 = v2 - 2.0 * v1 + v0
        d2 = v3 - 2.0 * v2 + v1
        if d1 > 0.0 and d2 > 0.0:
            return min(min(d1, d2), bound)
        if d1 < 0.0 and d2 < 0.0:
            return max(max(d1, d2), -bound)
        return 0.0
    if v0 < np.inf or v3 < np.inf:  # at the end of a line or next to an infeasible node: the one difference there
        d = v2 - 2.0 * v1 + v0 if v0 < np.inf else v3 - 2.0 * v2 + v1
        return min(d, bound) if d > 0.0 else max(d, -bound)
    return 0.0


@njit(cache=True)
def _minmod(a, b):
    """The one of ``a``, ``b`` smaller in size when they share a sign, else 0."""
    if a > 0.0 and b > 0.0:
        return min(a, b)
    if a < 0.0 and b < 0.0:
        return max(a, b)
    return 0.0


@njit(cache=True)
def curvatures(V):
    """The cost-to-go's curvature in each cell along each axis (n_x, n_w, 2), in value units per cell² (float32).

    ``[i, j, 0]`` along the position axis, ``[i, j, 1]`` along the velocity
    axis, for the cell of nodes (i, j) to (i + 1, j + 1): both in one cache
    line, and in single precision (a correction; the kernel reads them once
    per piece). On each line of
    nodes the curvature of a cell is the limited second difference of ``V``
    at its two nodes (:func:`_limited`: 0 where they differ in sign or where
    a node of the cell is infeasible; one-sided at the end of a line or next
    to an infeasible node); the cell's is the minmod of its two lines' (the two velocity
    columns for position, the two position rows for velocity), so that it is
    one constant per cell and axis. The last row and column repeat the last
    cells'. See :func:`_landing_value`.
    """
    n_x, n_w = V.shape
    lines = np.zeros((2, n_x, n_w))  # each line's cell curvature: [0] column j, cell i; [1] row i, cell j
    for i in range(n_x):
        for j in range(n_w - 1):
            lines[1, i, j] = _limited(V[i, j - 1] if j > 0 else np.inf, V[i, j], V[i, j + 1],
                                      V[i, j + 2] if j + 2 < n_w else np.inf)
    for i in range(n_x - 1):
        for j in range(n_w):
            lines[0, i, j] = _limited(V[i - 1, j] if i > 0 else np.inf, V[i, j], V[i + 1, j],
                                      V[i + 2, j] if i + 2 < n_x else np.inf)
    C = np.zeros((n_x, n_w, 2), dtype=np.float32)
    for i in range(n_x):
        for j in range(n_w):
            # a landing on the last node line belongs to the last cell
            ci, cj = min(i, max(n_x - 2, 0)), min(j, max(n_w - 2, 0))
            if ci + 1 < n_x and cj + 1 < n_w:
                C[i, j, 0] = _minmod(lines[0, ci, cj], lines[0, ci, cj + 1])
                C[i, j, 1] = _minmod(lines[1, ci, cj], lines[1, ci + 1, cj])
    return C


@njit(cache=True)
def cell_lows(V, C):
    """A lower bound of the cost-to-go in each cell (n_x, n_w) (entry [i, j]: the cell of nodes i, j to i+1, j+1).

    The least corner value less the largest dips of the curvature
    corrections (:func:`_landing_value`: at most C / 8 along an axis of
    curvature C > 0); inf where every corner is infeasible, and on the last
    row and column. Its :func:`row_minima` bound the branch and bound of
    :func:`best_control`.
    """
    n_x, n_w = V.shape
    L = np.full((n_x, n_w), np.inf)
    for i in range(n_x - 1):
        for j in range(n_w - 1):
            low = min(min(V[i, j], V[i + 1, j]), min(V[i, j + 1], V[i + 1, j + 1]))
            if low < np.inf:
                L[i, j] = low - 0.125 * (max(C[i, j, 0], 0.0) + max(C[i, j, 1], 0.0))
    return L


@njit(cache=True)
def _margin_at(Phi, i, fx, j, fw):
    """The bilinear interpolation of the margins ``Phi`` at a landing point (cell (i, j), fractions fx, fw)."""
    return ((1.0 - fx) * ((1.0 - fw) * Phi[i, j] + fw * Phi[i, j + 1])
            + fx * ((1.0 - fw) * Phi[i + 1, j] + fw * Phi[i + 1, j + 1]))


@njit(cache=True)
def _landing_value(V, Phi, C, E, i, fx, j, fw, min_weight):
    """Cost-to-go at a landing point (cell (i, j), fractions fx, fw) by the rule of :func:`best_control`.

    With every corner of non-zero weight feasible: bilinear, less the
    curvature corrections ½ Cx fx (1 - fx) and ½ Cw fw (1 - fw), with the
    cell's curvatures ``C`` (:func:`curvatures`; on a grid line, the larger
    of the two cells' that meet there) — a quadratic through the nodes along
    each axis, exact for a cost-to-go quadratic in position and velocity
    (near the end of the motion the curvature in velocity grows like
    1 / (T - t), and bilinear interpolation would overestimate by up to C / 8
    per step). Otherwise the feasible corners' weighted mean (no correction),
    finite only where the interpolated margin ``Phi`` (:func:`node_margin`) is
    at least 0 (the DP's rule, :func:`_partial_cell`; with ``min_weight``
    below 1/2, a relaxed rule instead: where the feasible corners carry at
    least ``min_weight`` of the weight) and fx lies where the position rules
    hold in the cell's row, ``E[i]`` = [lo, hi]
    (:func:`jdt_pin.dp.stage.position_edges`). ``min_weight`` is always passed
    (0.5: the DP's rule), so that the kernel compiles once, not once per call form.
    """
    total = 0.0
    weight = 0.0
    missing = False
    for di in range(2):
        wx = (1.0 - fx) if di == 0 else fx
        if wx == 0.0:
            continue
        for dj in range(2):
            ww = wx * ((1.0 - fw) if dj == 0 else fw)
            if ww == 0.0:
                continue
            v = V[i + di, j + dj]
            if v == np.inf:
                missing = True
            else:
                total += ww * v
                weight += ww
    if not missing:
        cx, cw = C[i, j, 0], C[i, j, 1]
        # on a grid line the cells on either side meet: the lesser value, as the pieces of best_control give
        if fw == 0.0 and j > 0:
            cx = max(cx, C[i, j - 1, 0])
        if fx == 0.0 and i > 0:
            cw = max(cw, C[i - 1, j, 1])
        return total - 0.5 * (cx * fx * (1.0 - fx) + cw * fw * (1.0 - fw))
    if weight == 0.0 or fx < E[i, 0] - SNAP or fx > E[i, 1] + SNAP:
        return np.inf
    if min_weight < 0.5:
        if weight < min_weight:
            return np.inf
    elif _margin_at(Phi, i, fx, j, fw) < 0.0:
        return np.inf
    return total / weight


def binary_margins(V: np.ndarray) -> np.ndarray:
    """Margins (n_x, n_w) that only tell feasible (1) from infeasible (-1) nodes of ``V``.

    With them the landing rule is the half-weight rule: a landing in a cell
    with infeasible corners is admitted where its feasible corners carry at
    least half the interpolation weight.
    """
    return np.where(V < np.inf, 1.0, -1.0)


@njit(cache=True)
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
    for i in range(n_x):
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


@njit(cache=True)
def node_polynomial(w_grid, c0, c1, c2):
    """c0 + c1 w + c2 w^2 at every node (n_x, n_w), from per-position coefficients (n_x,)."""
    n_x, n_w = c0.shape[0], w_grid.shape[0]
    out = np.empty((n_x, n_w))
    for i in range(n_x):
        for j in range(n_w):
            w = w_grid[j]
            out[i, j] = c0[i] + (c1[i] + c2[i] * w) * w
    return out


@njit(cache=True)
def control_to_accel(c, u_lo, u_step, torque_control, c_ind, b_ind):
    """Acceleration of control index c (torque control: a = (u - c_ind) / b_ind)."""
    u = u_lo + c * u_step
    if torque_control:
        return (u - c_ind) / b_ind
    return u


@njit(cache=True)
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


@njit(cache=True)
def _stop_value(x, w, dt, a_lo, a_hi, torque_control, c_ind, b_ind, u_lo, u_hi, x_min, dx, n_x, land_ok, p0, p1, p2):
    """Cost of the last step, whose acceleration -w/dt stops the joint exactly (inf if out of bounds).

    The rest position x + w dt / 2 must lie where the rest positions ``land_ok``
    carry at least half the interpolation weight (the rule of :func:`_partial_cell`).
    """
    a = -w / dt
    if a < a_lo - 1e-9 or a > a_hi + 1e-9:
        return np.inf
    u = c_ind + b_ind * a if torque_control else a
    if u < u_lo - 1e-9 or u > u_hi + 1e-9:
        return np.inf
    li, lf = cell(x + 0.5 * w * dt, x_min, dx, n_x)
    if li < 0:
        return np.inf
    weight = (1.0 - lf if land_ok[li] else 0.0) + (lf if lf > 0.0 and land_ok[li + 1] else 0.0)
    if weight < 0.5:
        return np.inf
    return (p0 + p1 * a + p2 * a * a) * dt


@njit(cache=True)
def _quadratic_minimum(q0, q1, q2, t0, t1):
    """Minimum (value, argument) of q0 + q1 u + q2 u^2 on [t0, t1]."""
    if q2 > 0.0:
        u = min(max(-q1 / (2.0 * q2), t0), t1)
        return q0 + (q1 + q2 * u) * u, u
    v0 = q0 + (q1 + q2 * t0) * t0
    v1 = q0 + (q1 + q2 * t1) * t1
    if v0 <= v1:
        return v0, t0
    return v1, t1


@njit(cache=True)
def _interval(lo, hi, f0, f1):
    """The u with lo <= f0 + f1 u <= hi, as (first, last) (f1 != 0)."""
    if f1 > 0.0:
        return (lo - f0) / f1, (hi - f0) / f1
    return (hi - f0) / f1, (lo - f0) / f1


@njit(cache=True)
def _crossings(f0, f1, t0, t1):
    """Grid lines that f0 + f1 u crosses strictly inside (t0, t1): first line, direction, count."""
    fa = f0 + f1 * t0
    fb = f0 + f1 * t1
    if f1 > 0.0:
        first = math.floor(fa + SNAP) + 1
        return first, 1, max(0, math.ceil(fb - SNAP) - first)
    if f1 < 0.0:
        first = math.ceil(fa - SNAP) - 1
        return first, -1, max(0, first - math.floor(fb + SNAP))
    return 0, 1, 0


@njit(cache=True)
def _partial_cell(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, u):
    """Cost-to-go at control u in a cell with infeasible corners: the feasible corners' weighted mean.

    Feasible (finite) only where the bilinear interpolation of the margins
    ``Phi`` (:func:`node_margin`) is at least 0: the feasible boundary lies
    inside the cell where the margins say, so it moves through the cells as
    fast as the motion does, and no faster (with :func:`binary_margins`: half
    way between a feasible and an infeasible node).
    """
    gx = fx0 + fx1 * u - xi
    gw = fw0 + fw1 * u - wj
    if _margin_at(Phi, xi, gx, wj, gw) < 0.0:
        return np.inf
    total = 0.0
    weight = 0.0
    for di in range(2):
        wx = (1.0 - gx) if di == 0 else gx
        for dj in range(2):
            v = V_next[xi + di, wj + dj]
            if v < np.inf:
                ww = wx * ((1.0 - gw) if dj == 0 else gw)
                total += ww * v
                weight += ww
    if not weight > 0.0:
        return np.inf
    return total / weight


#: Points evaluated on a piece whose cell has infeasible corners (its value is not quadratic there),
#: before a golden-section search around the best of them.
PARTIAL_SAMPLES = 8
GOLDEN_STEPS = 24


@njit(cache=True)
def _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, u, s0, s1, s2):
    value = _partial_cell(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, u)
    return value + s0 + (s1 + s2 * u) * u


@njit(cache=True)
def _partial_piece(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, a, b, s0, s1, s2):
    """Minimum (value, u) on [a, b] in a cell with infeasible corners (see :func:`_partial_cell`).

    Evaluated at equally spaced points and where the interpolated margin
    crosses 0 (a quadratic in u: the feasible set's ends), then refined by a
    golden-section search around the best point.
    """
    best = np.inf
    best_u = np.nan
    for m in range(PARTIAL_SAMPLES + 1):
        u = a + (b - a) * m / PARTIAL_SAMPLES
        value = _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, u, s0, s1, s2)
        if value < best:
            best, best_u = value, u
    # the interpolated margin M(u) = c0 + c1 u + c2 u^2, fitted through a, mid, b (exact)
    margin = np.empty(3)
    for m in range(3):
        u = a + 0.5 * (b - a) * m
        margin[m] = _margin_at(Phi, xi, fx0 + fx1 * u - xi, wj, fw0 + fw1 * u - wj)
    h = 0.5 * (b - a)
    if h > 0.0:
        c2 = (margin[0] - 2.0 * margin[1] + margin[2]) / (2.0 * h * h)
        c1 = (margin[2] - margin[0]) / (2.0 * h)
        c0 = margin[1]
        for m in range(4):  # roots in s = u - mid of c2 s^2 + c1 s + c0 = 0, each nudged to both sides
            sign = 1.0 if m < 2 else -1.0
            if abs(c2) > 1e-300:
                disc = c1 * c1 - 4.0 * c2 * c0
                if disc < 0.0:
                    break
                s = (-c1 + sign * math.sqrt(disc)) / (2.0 * c2)
            elif c1 != 0.0 and m < 2:
                s = -c0 / c1
            else:
                break
            u = a + h + s + (1e-12 if m % 2 == 0 else -1e-12) * (b - a)
            if a <= u <= b:
                value = _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, u, s0, s1, s2)
                if value < best:
                    best, best_u = value, u
    if best < np.inf and b > a:
        step = (b - a) / PARTIAL_SAMPLES
        lo = max(a, best_u - step)
        hi = min(b, best_u + step)
        ratio = 0.6180339887498949
        c = hi - ratio * (hi - lo)
        d = lo + ratio * (hi - lo)
        fc = _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, c, s0, s1, s2)
        fd = _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, d, s0, s1, s2)
        for _ in range(GOLDEN_STEPS):
            if fc < fd:
                hi, d, fd = d, c, fc
                c = hi - ratio * (hi - lo)
                fc = _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, c, s0, s1, s2)
            else:
                lo, c, fc = c, d, fd
                d = lo + ratio * (hi - lo)
                fd = _partial_total(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, d, s0, s1, s2)
        if fc < best:
            best, best_u = fc, c
        if fd < best:
            best, best_u = fd, d
    return best, best_u


@njit(cache=True)
def _reach(excess, s2):
    """How far from its minimiser a stage cost of curvature s2 > 0 stays within ``excess`` of its minimum.

    Widened by a rounding margin (the branch and bound must never cut off
    the minimiser).
    """
    return math.sqrt(max(excess, 0.0) / s2) * (1.0 + 1e-9) + 1e-12


@njit(cache=True)
def row_minima(V):
    """Range minima of the rows of ``V`` (n_x, n_w): a table (L, n_x), table[l, i] the least of rows i ... i + 2^l - 1.

    inf where those rows hold no finite value; :func:`_rows_low` reads the
    least value of any range of rows from two entries.
    """
    n_x, n_w = V.shape
    levels = 1
    while (1 << levels) <= n_x:
        levels += 1
    table = np.full((levels, n_x), np.inf)
    for i in range(n_x):
        m = np.inf
        for j in range(n_w):
            if V[i, j] < m:
                m = V[i, j]
        table[0, i] = m
    for level in range(1, levels):
        half = 1 << (level - 1)
        for i in range(n_x - (1 << level) + 1):
            table[level, i] = min(table[level - 1, i], table[level - 1, i + half])
    return table


@njit(cache=True)
def _rows_low(table, first, last):
    """The least value of rows first ... last (first <= last) from a :func:`row_minima` table."""
    level = 0
    while (2 << level) <= last - first + 1:
        level += 1
    return min(table[level, first], table[level, last - (1 << level) + 1])


@njit(cache=True)
def _landing_line(x, w, dt, a_lo, a_hi, alpha, beta, u_lo, u_hi, x_min, dx, n_x, w_min, dw, n_w):
    """The controls [t0, t1] a node may take (acceleration, control and grid bounds) and its landing line.

    The landing lies at grid fractions fx0 + fx1 u (position) and fw0 + fw1 u (velocity) for the
    acceleration a = alpha + beta u; returns (t0, t1, fx0, fx1, fw0, fw1), t0 > t1 where none is left.
    """
    t0, t1 = _interval(a_lo, a_hi, alpha, beta)
    t0, t1 = max(t0, u_lo), min(t1, u_hi)
    fx0 = (x + w * dt + 0.5 * alpha * dt * dt - x_min) / dx
    fx1 = 0.5 * beta * dt * dt / dx
    fw0 = (w + alpha * dt - w_min) / dw
    fw1 = beta * dt / dw
    s0, s1 = _interval(0.0, n_x - 1.0, fx0, fx1)
    t0, t1 = max(t0, s0), min(t1, s1)
    s0, s1 = _interval(0.0, n_w - 1.0, fw0, fw1)
    return max(t0, s0), min(t1, s1), fx0, fx1, fw0, fw1


@njit(cache=True)
def _next_cell(b, kx, sx, nx, xi, ux, kw, sw, nw, wj, uw, fx0, fx1, fw0, fw1, n_x, n_w):
    """The walk along a landing line past control ``b``: the next crossings and the new cell (see :func:`best_control`).

    ``kx``, ``sx``, ``nx``: the next position grid line, its direction and the lines left (:func:`_crossings`);
    ``xi``: the cell's position index; ``ux``: the control where the line crosses ``kx`` (the same for velocity).
    """
    if ux <= b:
        kx += sx
        nx -= 1
        xi = min(max(xi + sx, 0), n_x - 2)
        ux = (kx - fx0) / fx1 if nx > 0 else np.inf
    if uw <= b:
        kw += sw
        nw -= 1
        wj = min(max(wj + sw, 0), n_w - 2)
        uw = (kw - fw0) / fw1 if nw > 0 else np.inf
    return kx, nx, xi, ux, kw, nw, wj, uw


@njit(cache=True)
def best_control(x, w, dt, a_lo, a_hi, alpha, beta, u_lo, u_hi, x_min, dx, n_x, w_min, dw, n_w, V_next, Phi, C,
                 E, row_low, P0, P1, P2):
    """Exact minimum over the real-valued control u in [u_lo, u_hi] of one node: (value, u, pieces).

    The acceleration is a = alpha + beta u (beta != 0), bounded to
    [a_lo, a_hi]; the landing state moves along a line in u, cut into pieces
    at every position and velocity grid line it crosses. On a piece the
    landing cell is fixed, so stage cost plus the interpolated cost-to-go
    (:func:`_landing_value`: bilinear, less the curvature corrections of
    ``C``, :func:`curvatures`) is a quadratic in u, minimised exactly.
    Landing outside the grid is excluded; a cell with infeasible corners is
    handled by :func:`_partial_cell` (sampled; admitted where the next
    stage's margins ``Phi`` say, :func:`node_margin`), on the part of the
    piece where the position rules hold (``E``,
    :func:`~jdt_pin.dp.stage.position_edges`).
    Value inf (u nan) when no control is feasible.

    ``row_low``: a :func:`row_minima` table of :func:`cell_lows` of
    ``V_next``. It makes the search a branch and bound: the value at the stage cost's own minimiser
    is a first upper bound; the control interval is cut to where the stage
    cost alone, plus the least cost-to-go of the rows the landing can
    reach, is below it; and right of the stage cost's minimiser the sweep
    stops at the first piece whose stage cost alone, plus that least
    cost-to-go, reaches the best value found. The minimum is the same as
    without it (a table of -inf turns it off).
    """
    t0, t1, fx0, fx1, fw0, fw1 = _landing_line(x, w, dt, a_lo, a_hi, alpha, beta, u_lo, u_hi, x_min, dx, n_x, w_min,
                                               dw, n_w)
    if not t0 <= t1:
        return np.inf, np.nan, 0
    # stage cost (P0 + P1 a + P2 a^2) dt as a quadratic in u
    s2 = P2 * beta * beta * dt
    s1_ = (P1 * beta + 2.0 * P2 * alpha * beta) * dt
    s0_ = (P0 + P1 * alpha + P2 * alpha * alpha) * dt
    # branch and bound: no landing has a cost-to-go below `low`, so a control whose stage cost exceeds
    # best - low is never better than the best value found
    ra, rb = fx0 + fx1 * t0, fx0 + fx1 * t1
    low = _rows_low(row_low, max(math.floor(min(ra, rb)), 0), min(math.floor(max(ra, rb)) + 1, n_x - 1))
    if low == np.inf:
        return np.inf, np.nan, 0
    # the stage cost is s_free + s2 (u - u_free)^2; its minimiser on [t0, t1] gives the first best value
    curved = s2 > 0.0
    u_free = -0.5 * s1_ / s2 if curved else t0
    s_free = s0_ + 0.5 * s1_ * u_free
    best_u = min(max(u_free, t0), t1) if curved else (t0 if s1_ >= 0.0 else t1)
    fx, fw = fx0 + fx1 * best_u, fw0 + fw1 * best_u
    xi = min(max(math.floor(fx), 0), n_x - 2)
    wj = min(max(math.floor(fw), 0), n_w - 2)
    best = _landing_value(V_next, Phi, C, E, xi, fx - xi, wj, fw - wj, 0.5) + s0_ + (s1_ + s2 * best_u) * best_u
    if curved and best < np.inf:
        reach = _reach(best - low - s_free, s2)
        t0, t1 = max(t0, u_free - reach), min(t1, u_free + reach)
    pieces = 1
    if not t0 <= t1:
        return best, best_u, pieces
    kx, sx, nx = _crossings(fx0, fx1, t0, t1)
    kw, sw, nw = _crossings(fw0, fw1, t0, t1)
    a = t0
    xi = wj = -1
    ux = (kx - fx0) / fx1 if nx > 0 else np.inf  # the next crossings; each recomputed only once passed
    uw = (kw - fw0) / fw1 if nw > 0 else np.inf
    while True:
        b = max(a, min(ux, uw, t1))
        if curved and a >= u_free and s0_ + (s1_ + s2 * a) * a + low >= best:
            break  # the stage cost only grows from here: no later piece is better
        pieces += 1
        if xi < 0:  # the first piece's cell; later ones follow from the lines crossed
            mid = 0.5 * (a + b)
            xi = min(max(math.floor(fx0 + fx1 * mid), 0), n_x - 2)
            wj = min(max(math.floor(fw0 + fw1 * mid), 0), n_w - 2)
        v00 = V_next[xi, wj]
        v10 = V_next[xi + 1, wj]
        v01 = V_next[xi, wj + 1]
        v11 = V_next[xi + 1, wj + 1]
        if v00 < np.inf and v10 < np.inf and v01 < np.inf and v11 < np.inf:
            gx0 = fx0 - xi
            gw0 = fw0 - wj
            cross = v00 - v10 - v01 + v11
            q2 = cross * fx1 * fw1 + s2
            q1 = (v10 - v00) * fx1 + (v01 - v00) * fw1 + cross * (gx0 * fw1 + fx1 * gw0) + s1_
            q0 = v00 + (v10 - v00) * gx0 + (v01 - v00) * gw0 + cross * gx0 * gw0 + s0_
            # less the curvature corrections ½ c g (1 - g) per axis, g = g0 + f1 u the cell's fraction
            cx, cw = C[xi, wj, 0], C[xi, wj, 1]
            q2 += 0.5 * (cx * fx1 * fx1 + cw * fw1 * fw1)
            q1 -= 0.5 * (cx * fx1 * (1.0 - 2.0 * gx0) + cw * fw1 * (1.0 - 2.0 * gw0))
            q0 -= 0.5 * (cx * gx0 * (1.0 - gx0) + cw * gw0 * (1.0 - gw0))
            value, u = _quadratic_minimum(q0, q1, q2, a, b)
            if value < best:
                best = value
                best_u = u
        elif v00 < np.inf or v10 < np.inf or v01 < np.inf or v11 < np.inf:
            lo, hi = _interval(xi + E[xi, 0], xi + E[xi, 1], fx0, fx1)  # where the position rules hold
            value, u = _partial_piece(V_next, Phi, xi, wj, fx0, fx1, fw0, fw1, max(a, lo), min(b, hi), s0_, s1_,
                                      s2) \
                if max(a, lo) <= min(b, hi) else (np.inf, np.nan)
            if value < best:
                best = value
                best_u = u
        if b >= t1:
            break
        kx, nx, xi, ux, kw, nw, wj, uw = _next_cell(b, kx, sx, nx, xi, ux, kw, sw, nw, wj, uw, fx0, fx1, fw0, fw1,
                                                    n_x, n_w)
        a = b
    return best, best_u, pieces


@njit(cache=True)
def margin_spans(Phi):
    """Per position row of the margins ``Phi`` (n_x, n_w): its first and last velocity node above -1 (n_w, -1: none)."""
    n_x, n_w = Phi.shape
    spans = np.empty((n_x, 2), dtype=np.int64)
    for i in range(n_x):
        first, last = n_w, -1
        for j in range(n_w):
            if Phi[i, j] > -1.0:
                if first == n_w:
                    first = j
                last = j
        spans[i, 0], spans[i, 1] = first, last
    return spans


#: Margins at or above this count as the largest (1): the search for a node's margin stops there.
FULL_MARGIN = 1.0 - 1e-12


@njit(cache=True)
def node_margin(x, w, dt, a_lo, a_hi, alpha, beta, u_lo, u_hi, x_min, dx, n_x, w_min, dw, n_w, V_next, Phi, E,
                spans, hint):
    """A node's viability margin in [-1, 1]: the largest interpolated margin of the next stage it can land on.

    The margins are a level set of the feasible set (a node is feasible where
    its margin is at least 0): at the last step ±1, then at each earlier one
    the maximum, over the real-valued control (with the bounds of
    :func:`best_control`), of the bilinear interpolation of the next stage's
    margins ``Phi`` at the landing point (on the part of a cell with
    infeasible corners where the position rules ``E`` hold). Interpolated
    margins carry the feasible boundary through the cells at the speed of the
    motion, where a feasible/infeasible flag per node would hold it at a node
    whenever the motion moves less than half a cell per step (erosion).
    ``spans``: :func:`margin_spans` of ``Phi`` (rows the landing line cannot
    raise above -1 are skipped); ``hint``: a control to try first (nan: none).
    """
    t0, t1, fx0, fx1, fw0, fw1 = _landing_line(x, w, dt, a_lo, a_hi, alpha, beta, u_lo, u_hi, x_min, dx, n_x, w_min,
                                               dw, n_w)
    best = -1.0
    if not t0 <= t1:
        return best
    if hint == hint and t0 <= hint <= t1:
        fx, fw = fx0 + fx1 * hint, fw0 + fw1 * hint
        xi = min(max(math.floor(fx), 0), n_x - 2)
        wj = min(max(math.floor(fw), 0), n_w - 2)
        gx, gw = fx - xi, fw - wj
        full = (V_next[xi, wj] < np.inf and V_next[xi + 1, wj] < np.inf and V_next[xi, wj + 1] < np.inf
                and V_next[xi + 1, wj + 1] < np.inf)
        if full or E[xi, 0] <= gx <= E[xi, 1]:  # an admissible landing (where the position rules hold)
            best = max(best, _margin_at(Phi, xi, gx, wj, gw))
            if best >= FULL_MARGIN:
                return 1.0
    # only the velocity rows that some reachable position row holds above -1
    ra, rb = fx0 + fx1 * t0, fx0 + fx1 * t1
    first, last = n_w, -1
    for r in range(max(math.floor(min(ra, rb)), 0), min(math.floor(max(ra, rb)) + 1, n_x - 1) + 1):
        first, last = min(first, spans[r, 0]), max(last, spans[r, 1])
    if last < first:
        return best
    s0, s1 = _interval(first - 1.0, last + 1.0, fw0, fw1)
    t0, t1 = max(t0, s0), min(t1, s1)
    if not t0 <= t1:
        return best
    kx, sx, nx = _crossings(fx0, fx1, t0, t1)
    kw, sw, nw = _crossings(fw0, fw1, t0, t1)
    a = t0
    xi = wj = -1
    ux = (kx - fx0) / fx1 if nx > 0 else np.inf
    uw = (kw - fw0) / fw1 if nw > 0 else np.inf
    while True:
        b = max(a, min(ux, uw, t1))
        if xi < 0:
            mid = 0.5 * (a + b)
            xi = min(max(math.floor(fx0 + fx1 * mid), 0), n_x - 2)
            wj = min(max(math.floor(fw0 + fw1 * mid), 0), n_w - 2)
        m00, m10, m01, m11 = Phi[xi, wj], Phi[xi + 1, wj], Phi[xi, wj + 1], Phi[xi + 1, wj + 1]
        if max(max(m00, m10), max(m01, m11)) > best:
            lo, hi = a, b
            if not (V_next[xi, wj] < np.inf and V_next[xi + 1, wj] < np.inf and V_next[xi, wj + 1] < np.inf
                    and V_next[xi + 1, wj + 1] < np.inf):
                e0, e1 = _interval(xi + E[xi, 0], xi + E[xi, 1], fx0, fx1)  # where the position rules hold
                lo, hi = max(lo, e0), min(hi, e1)
            if lo <= hi:
                gx0 = fx0 - xi
                gw0 = fw0 - wj
                cross = m00 - m10 - m01 + m11
                q2 = cross * fx1 * fw1
                q1 = (m10 - m00) * fx1 + (m01 - m00) * fw1 + cross * (gx0 * fw1 + fx1 * gw0)
                q0 = m00 + (m10 - m00) * gx0 + (m01 - m00) * gw0 + cross * gx0 * gw0
                value, _ = _quadratic_minimum(-q0, -q1, -q2, lo, hi)
                if -value > best:
                    best = -value
                    if best >= FULL_MARGIN:
                        return 1.0
        if b >= t1:
            break
        kx, nx, xi, ux, kw, nw, wj, uw = _next_cell(b, kx, sx, nx, xi, ux, kw, sw, nw, wj, uw, fx0, fx1, fw0, fw1,
                                                    n_x, n_w)
        a = b
    return min(best, 1.0)


@njit(cache=True)
def _lattice_constants(axes, controls):
    """Sizes, steps and bounds of the state and control grids."""
    n_x = axes.x.shape[0]
    n_w = axes.w.shape[0]
    dx = axes.x[1] - axes.x[0] if n_x > 1 else 1.0
    dw = axes.w[1] - axes.w[0] if n_w > 1 else 1.0
    u_hi = controls.lower + (controls.count - 1) * controls.step
    return n_x, n_w, dx, dw, axes.x[0], axes.w[0], axes.w[n_w - 1], u_hi


@njit(cache=True, nogil=True)
def _backward_rows(axes, controls, nodes, V_next, Phi_next, C, E, row_low, spans, last, land_ok, with_margins, first,
                   stride, V, Phi, policy, counts):
    """:func:`backward_stage` on the position rows first, first + stride, ... (writes V, Phi, policy, counts).

    Without ``with_margins`` Phi holds 1 at feasible nodes and -1 elsewhere (no :func:`node_margin` search).
    """
    x_grid, w_grid, dt = axes.x, axes.w, axes.dt
    ok, a_lo, a_hi, p0, p1, p2, c_ind, b_ind = nodes
    u_lo, u_step, n_u, torque_control = controls
    n_x, n_w, dx, dw, x_min, w_min, w_max, u_hi = _lattice_constants(axes, controls)
    for i in range(first, n_x, stride):
        x = x_grid[i]
        b = b_ind[i]
        for j in range(n_w):
            if not ok[i, j]:
                continue
            w = w_grid[j]
            if last:
                value = _stop_value(x, w, dt, a_lo[i, j], a_hi[i, j], torque_control, c_ind[i, j], b,
                                    u_lo, u_hi, x_min, dx, n_x, land_ok, p0[i, j], p1[i, j], p2[i, j])
                if value < np.inf:
                    V[i, j] = value
                    Phi[i, j] = 1.0
                    policy[i, j] = STOP
                    counts[i] += 1
                continue
            if torque_control:
                if abs(b) < 1e-12:
                    continue
                alpha, beta = -c_ind[i, j] / b, 1.0 / b
            else:
                alpha, beta = 0.0, 1.0
            value, u, pieces = best_control(x, w, dt, a_lo[i, j], a_hi[i, j], alpha, beta, u_lo, u_hi,
                                            x_min, dx, n_x, w_min, dw, n_w, V_next, Phi_next, C, E, row_low, p0[i, j],
                                            p1[i, j], p2[i, j])
            counts[i] += pieces
            if with_margins:
                margin = node_margin(x, w, dt, a_lo[i, j], a_hi[i, j], alpha, beta, u_lo, u_hi, x_min, dx, n_x,
                                     w_min, dw, n_w, V_next, Phi_next, E, spans, u)
            else:
                margin = 1.0 if value < np.inf else -1.0
            # a node is feasible exactly where its margin is at least 0 (the two searches agree up to rounding)
            if value < np.inf:
                V[i, j] = value
                Phi[i, j] = max(margin, 0.0)
                policy[i, j] = min(max(round((u - u_lo) / u_step), 0), n_u - 1)
            else:
                Phi[i, j] = min(margin, -1e-9)


_POOL: list = []


def _threads() -> int:
    """Threads of the backward pass: numba's thread count (``NUMBA_NUM_THREADS``), at most 2 by default."""
    return max(1, numba.get_num_threads())


def backward_stage(axes, controls, nodes, V_next, edges, last, land_ok, threads: int | None = None,
                   margins: np.ndarray | None = None, with_margins: bool = True):
    """One backward step: values, policy codes (n_x, n_w) of stage k, the pieces evaluated, and the margins.

    The control is real-valued in [lower, lower + (count - 1) step] of
    ``controls``; its minimiser (:func:`best_control`, exact) is stored as the
    nearest code of that fixed-point grid (``step`` is its resolution).

    ``axes``, ``controls``, ``nodes``: :class:`Axes`, :class:`Controls`,
    :class:`Nodes`. ``V_next``: values of stage k+1 (ignored when ``last``);
    ``margins``: its viability margins (:func:`node_margin`; None:
    :func:`binary_margins` of ``V_next``, the half-weight rule). The margins
    returned are stage k's (n_x, n_w), for the step before; without ``with_margins`` they only tell
    feasible (1) from infeasible (-1) nodes, and the values and policy are the same (the margins' search,
    :func:`node_margin`, is a second sweep of every node's landing line).
    ``land_ok`` (n_x): for the last step, the stage-N positions where the arm
    may come to rest. The rows are shared, interleaved, among ``threads``
    threads (default :func:`_threads`): the compiled kernel releases the GIL,
    and a serial kernel compiles in a fraction of the time of numba's
    ``parallel=True`` (measured in docs/benchmarks.md).
    """
    threads = min(threads or _threads(), axes.x.shape[0])
    if threads > 1:
        return start_backward_stage(axes, controls, nodes, V_next, edges, last, land_ok, threads, margins,
                                    with_margins)()
    args, outputs = _stage_arguments(axes, controls, nodes, V_next, edges, last, land_ok, margins, with_margins)
    _backward_rows(*args, 0, 1, *outputs)
    V, Phi, policy, counts = outputs
    return V, policy, int(counts.sum()), Phi


def _stage_arguments(axes, controls, nodes, V_next, edges, last, land_ok, margins, with_margins):
    """:func:`_backward_rows`' inputs (but its rows) and its outputs (V, Phi, policy, counts), unfilled."""
    n_x, n_w = axes.x.shape[0], axes.w.shape[0]
    outputs = (np.full((n_x, n_w), np.inf), np.full((n_x, n_w), -1.0), np.full((n_x, n_w), NONE, dtype=np.uint16),
               np.zeros(n_x, dtype=np.int64))
    Phi_next = binary_margins(V_next) if margins is None else np.ascontiguousarray(margins, dtype=float)
    C = curvatures(V_next)
    row_low = row_minima(cell_lows(V_next, C))
    spans = margin_spans(Phi_next)
    return (axes, controls, nodes, V_next, Phi_next, C, edges, row_low, spans, last, land_ok, bool(with_margins)), \
        outputs


def start_backward_stage(axes, controls, nodes, V_next, edges, last, land_ok, threads: int | None = None,
                         margins: np.ndarray | None = None, with_margins: bool = True):
    """:func:`backward_stage` started on the pool's threads: a function that waits for it and returns its outputs.

    The kernel releases the GIL, so the caller can build the next stage's node data meanwhile (the driver's
    backward pass does). ``threads``: the kernel's threads (default :func:`_threads`), even 1.
    """
    threads = min(threads or _threads(), axes.x.shape[0])
    args, outputs = _stage_arguments(axes, controls, nodes, V_next, edges, last, land_ok, margins, with_margins)
    if not _POOL:
        # as many workers as the kernel's threads (numba's count, fixed per process): a thread limit holds
        _POOL.append(ThreadPoolExecutor(max_workers=threads, thread_name_prefix="jdt_pin-dp"))
    try:
        jobs = [_POOL[0].submit(_backward_rows, *args, t, threads, *outputs) for t in range(threads)]
    except BaseException:
        _shut_down_pool()
        raise

    def finish():
        try:
            for job in jobs:
                job.result()
        except BaseException:
            _shut_down_pool()
            raise
        V, Phi, policy, counts = outputs
        return V, policy, int(counts.sum()), Phi

    return finish


def _shut_down_pool() -> None:
    """The pool shut down after an interrupt (a fresh one is started next time).

    The interrupt may have landed inside Thread.start() of a worker the pool has not yet registered, which would
    then never be told to exit (Python's exit would wait on it for ever); the shutdown tells every worker.
    """
    if _POOL:
        _POOL.pop().shutdown(wait=False, cancel_futures=True)


@njit(cache=True)
def backward_stage_reference(axes, controls, nodes, V_next, margins, edges, last, land_ok):
    """:func:`backward_stage` by plain enumeration of every control (the reference for tests; ``margins`` given)."""
    x_grid, w_grid, dt = axes.x, axes.w, axes.dt
    ok, a_lo, a_hi, p0, p1, p2, c_ind, b_ind = nodes
    u_lo, u_step, n_u, torque_control = controls
    n_x, n_w, dx, dw, x_min, w_min, w_max, u_hi = _lattice_constants(axes, controls)
    C = curvatures(V_next)
    V = np.full((n_x, n_w), np.inf)
    policy = np.full((n_x, n_w), NONE, dtype=np.uint16)
    for i in range(n_x):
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
                value = _landing_value(V_next, margins, C, edges, xi, fx, wj, fw, 0.5)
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


def _below_bound(stage: StageArrays, ok, a_lo, a_hi, bound: float):
    """Feasibility and acceleration bounds (n_x, n_w) with P(a) = p0 + p1 a + p2 a² <= ``bound`` added.

    P is a convex quadratic in a (p2 >= 0): its sublevel set is an interval,
    intersected with [a_lo, a_hi]; a node whose interval is empty is infeasible.
    """
    p0, p1, p2 = stage.p0, stage.p1[..., 0], stage.p2[..., 0, 0]
    lo, hi = np.full(p0.shape, -np.inf), np.full(p0.shape, np.inf)
    curved = p2 > 1e-300
    disc = p1 * p1 - 4.0 * p2 * (p0 - bound)
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(curved, (-p1 - root) / (2.0 * p2), lo)
        hi = np.where(curved, (-p1 + root) / (2.0 * p2), hi)
        slope = ~curved & (np.abs(p1) > 0.0)  # linear: a half-line
        edge = (bound - p0) / np.where(slope, p1, 1.0)
    lo = np.where(slope & (p1 < 0), edge, lo)
    hi = np.where(slope & (p1 > 0), edge, hi)
    empty = (curved & (disc < 0.0)) | (~curved & ~slope & (p0 > bound))
    lo, hi = np.maximum(lo, a_lo), np.minimum(hi, a_hi)
    return ok & ~empty & (lo <= hi), np.ascontiguousarray(lo), np.ascontiguousarray(hi)


class R1Backend:
    """The DP backend for one independent joint (kernels above); see :mod:`jdt_pin.dp.driver`."""

    def __init__(self, problem: Problem, grid: StateGrid):
        (x,), (w,), (u,) = grid.position_axes, grid.velocity_axes, grid.control_axes
        self.axes = Axes(x, w, float(grid.dt))
        # the control is real-valued in [u[0], u[-1]]; the policy stores it in fixed point
        # on CODES levels (the grid's control step plays no part)
        lower, upper = float(u[0]), float(u[-1])
        self.controls = Controls(lower, (upper - lower) / (CODES - 1), CODES, problem.control_type == "torque")
        # the kernels' grid constants, for the forward pass's calls at single states
        n_x, n_w = len(x), len(w)
        self._sizes = (n_x, n_w, float(x[1] - x[0]) if n_x > 1 else 1.0, float(w[1] - w[0]) if n_w > 1 else 1.0,
                       float(x[0]), float(w[0]))
        self._u_hi = lower + (CODES - 1) * self.controls.step
        self.effort = problem.robot.effort_limits()
        self.use_effort = bool(problem.effort_limits)
        self.independent = int(problem.redundancy.independent_index[0])
        self.peak_bound = problem.peak_bound
        self._unbounded_arrays: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._open: np.ndarray | None = None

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
        if self.peak_bound is not None:
            ok, a_lo, a_hi = _below_bound(stage, ok, a_lo, a_hi, self.peak_bound)
        c_ind = node_polynomial(w, *(np.ascontiguousarray(c[:, ind]) for c in (poly.tau0, tau1, tau2)))
        return Nodes(ok, a_lo, a_hi, np.ascontiguousarray(stage.p0), np.ascontiguousarray(stage.p1[..., 0]),
                     np.ascontiguousarray(stage.p2[..., 0, 0]), c_ind, np.ascontiguousarray(tau_u[:, ind]))

    #: The kernels take each stage's :func:`~jdt_pin.dp.stage.position_edges` (the ``edges`` arguments).
    uses_edges = True

    def _edges(self, edges: np.ndarray | None) -> np.ndarray:
        """``edges``, or every cell open ([0, 1]) when None."""
        if edges is None:
            if self._open is None:
                self._open = np.tile([0.0, 1.0], (len(self.axes.x), 1))
            return self._open
        return edges

    def backward(self, nodes: Nodes, V_next: np.ndarray, last: bool, land: np.ndarray,
                 edges: np.ndarray | None = None, margins: np.ndarray | None = None):
        """Values (n_x, n_w), policy codes (n_x, n_w) and transitions covered of one stage.

        ``edges``: the next stage's :func:`~jdt_pin.dp.stage.position_edges` (None: every cell open);
        ``margins``: its viability margins (:func:`node_margin`; None: the half-weight rule).
        """
        return backward_stage(self.axes, self.controls, nodes, V_next, self._edges(edges), last, land,
                              margins=margins, with_margins=False)[:3]

    def backward_ends(self, nodes: Nodes, V_next: list, last: bool, lands: list, edges: np.ndarray | None = None,
                      margins: list | None = None):
        """:meth:`backward` for E DPs that differ only in their ends: E values, E policies, the pieces, E margins.

        ``margins``: each end's next-stage margins (None entries, or None: the
        half-weight rule); the margins returned are this stage's, for the
        next call. (One kernel call per end: the real-valued control's branch
        and bound is per value function.)
        """
        return self.start_backward_ends(nodes, V_next, last, lands, edges, margins)()

    def start_backward_ends(self, nodes: Nodes, V_next: list, last: bool, lands: list,
                            edges: np.ndarray | None = None, margins: list | None = None):
        """:meth:`backward_ends` started (:func:`start_backward_stage`): a function that waits, returns its outputs."""
        margins = margins or [None] * len(V_next)
        started = [start_backward_stage(self.axes, self.controls, nodes, values, self._edges(edges), last, land,
                                        margins=phi) for values, land, phi in zip(V_next, lands, margins)]

        def finish():
            steps = [step() for step in started]
            return [s[0] for s in steps], [s[1] for s in steps], sum(s[2] for s in steps), [s[3] for s in steps]

        return finish

    def best_acceleration(self, nodes: Nodes, V_next: np.ndarray, x: np.ndarray, w: np.ndarray,
                          edges: np.ndarray | None = None, margins: np.ndarray | None = None):
        """The DP's own minimiser at local node (0, 0) of ``nodes``, the actual state (x, w): its acceleration (1,).

        The same exact minimisation as the backward pass (:func:`best_control`:
        stage cost plus the interpolated cost-to-go ``V_next`` of the next
        stage, with its landing rule, ``edges`` and ``margins``), at a state
        off the grid; None where no control is feasible there.
        """
        axes, u = self.axes, self.controls
        b = nodes.b_ind[0]
        if u.torque:
            if abs(b) < 1e-12:
                return None
            alpha, beta = -nodes.c_ind[0, 0] / b, 1.0 / b
        else:
            alpha, beta = 0.0, 1.0
        n_x, n_w, dx, dw, x_min, w_min = self._sizes
        C = curvatures(V_next)
        value, best, _ = best_control(float(x[0]), float(w[0]), axes.dt, nodes.a_lo[0, 0], nodes.a_hi[0, 0], alpha,
                                      beta, u.lower, self._u_hi, x_min, dx, n_x, w_min, dw, n_w, V_next,
                                      self._margins(V_next, margins), C, self._edges(edges),
                                      row_minima(cell_lows(V_next, C)), nodes.p0[0, 0], nodes.p1[0, 0],
                                      nodes.p2[0, 0])
        if not value < np.inf:
            return None
        return np.array([alpha + beta * best])

    @staticmethod
    def _margins(V_next: np.ndarray, margins: np.ndarray | None) -> np.ndarray:
        """``margins`` as the kernels take them (float64), or :func:`binary_margins` of ``V_next`` when None."""
        return binary_margins(V_next) if margins is None else np.ascontiguousarray(margins, dtype=float)

    def step_values(self, nodes: Nodes, V_next: np.ndarray, x: np.ndarray, w: np.ndarray,
                    accelerations: np.ndarray, min_weight: float = 0.5, edges: np.ndarray | None = None,
                    margins: np.ndarray | None = None) -> np.ndarray:
        """Stage cost P dt plus the interpolated cost-to-go of each acceleration (M,) or (M, 1) from the state (x, w).

        The state is local node (0, 0) of ``nodes`` (built with the stage
        cost); inf where the landing is off the grid or infeasible by the DP's
        rule (:func:`_landing_value` with the next stage's ``edges`` and
        ``margins``; ``min_weight`` below 1/2: a relaxed rule).
        """
        dt = self.axes.dt
        out = np.full(len(accelerations), np.inf)
        p0, p1, p2 = nodes.p0[0, 0], nodes.p1[0, 0], nodes.p2[0, 0]
        C, E, Phi = curvatures(V_next), self._edges(edges), self._margins(V_next, margins)
        for m, a, (i, fx, j, fw) in self._landings(x, w, accelerations):
            out[m] = _landing_value(V_next, Phi, C, E, i, fx, j, fw, min_weight) + (p0 + p1 * a + p2 * a * a) * dt
        return out

    def _landings(self, x: np.ndarray, w: np.ndarray, accelerations: np.ndarray):
        """(index, acceleration, (i, fx, j, fw)) of each acceleration from (x, w) whose landing cell is on the grid."""
        n_x, n_w, dx, dw, x_min, w_min = self._sizes
        dt = self.axes.dt
        for m, a in enumerate(np.asarray(accelerations, dtype=float).reshape(-1)):
            i, fx = cell(float(x[0] + w[0] * dt + 0.5 * a * dt * dt), x_min, dx, n_x)
            j, fw = cell(float(w[0] + a * dt), w_min, dw, n_w)
            if i >= 0 and j >= 0:
                yield m, a, (i, fx, j, fw)

    def landing_margins(self, x: np.ndarray, w: np.ndarray, accelerations: np.ndarray,
                        margins: np.ndarray) -> np.ndarray:
        """The next stage's interpolated viability ``margins`` at the landing of each acceleration (M,) from (x, w).

        -inf where the landing is off the grid (:func:`node_margin`'s level set: at least 0 where feasible).
        """
        out = np.full(len(accelerations), -np.inf)
        for m, _, (i, fx, j, fw) in self._landings(x, w, accelerations):
            out[m] = _margin_at(margins, i, fx, j, fw)
        return out

    def accelerations(self, nodes: Nodes, w: np.ndarray, count: int) -> np.ndarray:
        """``count`` accelerations (count,) spread over the interval the bounds allow at local node (0, 0)."""
        lo, hi = self._bounds(nodes, w)
        return np.linspace(lo, hi, count) if lo <= hi else np.zeros(0)

    def admits(self, nodes: Nodes, w: np.ndarray, last: bool) -> np.ndarray:
        """Which states (M,) — position node m with velocity ``w[m]`` of ``nodes`` — a solve may stand at.

        ``nodes`` is built on M positions and the M velocities ``w`` (M, 1);
        its diagonal is each state: feasible (every node rule, exactly at
        that state) and, when ``last``, able to take the stopping step
        a = -w / dt within the bounds there.
        """
        m = np.arange(len(w))
        ok = np.asarray(nodes.ok)[m, m].copy()
        if last:
            for k in np.flatnonzero(ok):
                lo, hi = self._bounds(nodes, w[k], (k, k))
                a = -float(w[k, 0]) / self.axes.dt
                ok[k] = lo - 1e-9 <= a <= hi + 1e-9
        return ok

    def _bounds(self, nodes: Nodes, w, at=(0, 0)) -> tuple[float, float]:
        """The acceleration interval at local node ``at`` (velocity ``w``): effort, control and grid bounds."""
        axes, u, u_hi = self.axes, self.controls, self._u_hi
        i, j = at
        lo = max(nodes.a_lo[i, j], (axes.w[0] - w[0]) / axes.dt)
        hi = min(nodes.a_hi[i, j], (axes.w[-1] - w[0]) / axes.dt)
        if u.torque:
            b, c = nodes.b_ind[i], nodes.c_ind[i, j]
            if abs(b) < 1e-12:
                return 1.0, -1.0
            bound = sorted(((u.lower - c) / b, (u_hi - c) / b))
            lo, hi = max(lo, bound[0]), min(hi, bound[1])
        else:
            lo, hi = max(lo, u.lower), min(hi, u_hi)
        return float(lo), float(hi)

    def acceleration(self, nodes: Nodes, code: int, i: int, j: int) -> np.ndarray:
        """The acceleration (1,) of control ``code`` at local node (i, j) of ``nodes``."""
        u = self.controls
        return np.array([control_to_accel(code, u.lower, u.step, u.torque, nodes.c_ind[i, j], nodes.b_ind[i])])

    def clip(self, nodes: Nodes, a: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``a`` clipped to the bounds at local node (0, 0) (the actual state, velocity ``w``)."""
        lo, hi = self._bounds(nodes, w)
        if lo <= hi:
            return np.array([min(max(a[0], lo), hi)])
        return a
