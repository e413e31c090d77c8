r"""The dynamic programme for r >= 2 independent joints (coarse grids).

Same discretisation as :mod:`jdt_pin.dp_kernels` (constant acceleration per
step, stage cost P dt, rest reached exactly on the last step), in 2r state
dimensions: the cost-to-go at a landing state is the multilinear
interpolation of the next stage's values over the 2^(2r) surrounding nodes
(infinite if a corner of non-zero weight is infeasible), and every
combination of the r control grids is enumerated. The work grows as
(nodes × controls × 2^(2r)), so this is meant for coarse grids.

State nodes are flattened as ``pos_index * n_vel + vel_index`` with
C-ordered multi-indices over the r position axes and the r velocity axes.
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit, prange

from .dp_kernels import NONE, STOP, _cell


@njit(cache=True)
def _interpolate(V, state, origins, steps, counts, strides):
    """Multilinear value of the flattened ``V`` at ``state`` (2r,); inf if outside or a used corner is inf."""
    D = state.shape[0]
    idx = np.empty(D, dtype=np.int64)
    frac = np.empty(D)
    for d in range(D):
        i, f = _cell(state[d], origins[d], steps[d], counts[d])
        if i < 0:
            return np.inf
        idx[d] = i
        frac[d] = f
    total = 0.0
    for corner in range(1 << D):
        weight = 1.0
        flat = 0
        for d in range(D):
            bit = (corner >> d) & 1
            wd = frac[d] if bit else 1.0 - frac[d]
            if wd == 0.0:
                weight = 0.0
                break
            weight *= wd
            flat += (idx[d] + bit) * strides[d]
        if weight == 0.0:
            continue
        v = V[flat]
        if v == np.inf:
            return np.inf
        total += weight * v
    return total


@njit(cache=True, parallel=True)
def backward_stage_nd(
    positions, velocities, dt, ok, p0, p1, p2, torque_control, c_ind, B_inv, B,
    controls, u_lo, u_hi, tc, tu, effort, use_effort,
    origins, steps, counts, strides, V_next, last,
):
    """Values (n,) and policy codes (n,) of one stage; see the module docstring.

    positions (n_pos, r), velocities (n_vel, r), ok (n,), p0 (n,), p1 (n, r),
    p2 (n, r, r), c_ind (n, r), B_inv/B (n_pos, r, r), controls (n_c, r),
    tc (n, nv) torque at zero acceleration, tu (n_pos, nv, r).
    When ``last``, ``V_next`` holds the terminal values (0 where the arm may
    rest at T, inf elsewhere).
    """
    n_pos, r = positions.shape
    n_vel = velocities.shape[0]
    n = n_pos * n_vel
    n_c = controls.shape[0]
    nv = tc.shape[1]
    V = np.full(n, np.inf)
    policy = np.full(n, NONE, dtype=np.uint16)
    for node in prange(n):
        if not ok[node]:
            continue
        p = node // n_vel
        v = node % n_vel
        state = np.empty(2 * r)
        a = np.empty(r)
        best = np.inf
        best_c = -1
        for c in range(1 if last else n_c):
            # acceleration of this control
            if last:
                for d in range(r):
                    a[d] = -velocities[v, d] / dt
            elif torque_control:
                for d in range(r):
                    acc = 0.0
                    for e in range(r):
                        acc += B_inv[p, d, e] * (controls[c, e] - c_ind[node, e])
                    a[d] = acc
            else:
                for d in range(r):
                    a[d] = controls[c, d]
            feasible = True
            if last:  # the stop must respect the control bounds
                for d in range(r):
                    u = a[d]
                    if torque_control:
                        u = c_ind[node, d]
                        for e in range(r):
                            u += B[p, d, e] * a[e]
                    if u < u_lo[d] - 1e-9 or u > u_hi[d] + 1e-9:
                        feasible = False
            if feasible and use_effort:
                for l in range(nv):
                    tau = tc[node, l]
                    for d in range(r):
                        tau += tu[p, l, d] * a[d]
                    if abs(tau) > effort[l]:
                        feasible = False
                        break
            if not feasible:
                continue
            cost = p0[node]
            for d in range(r):
                cost += p1[node, d] * a[d]
                for e in range(r):
                    cost += p2[node, d, e] * a[d] * a[e]
            cost *= dt
            for d in range(r):
                w = velocities[v, d]
                state[d] = positions[p, d] + w * dt + 0.5 * a[d] * dt * dt
                state[r + d] = w + a[d] * dt
            if last:  # at rest exactly: only the position corners of V_next (the terminal values) matter
                for d in range(r):
                    state[r + d] = 0.0
            value = _interpolate(V_next, state, origins, steps, counts, strides)
            if value == np.inf:
                continue
            value += cost
            if value < best:
                best = value
                best_c = c
        if best_c >= 0:
            V[node] = best
            policy[node] = STOP if last else best_c
    return V, policy


def grid_strides(position_axes, velocity_axes):
    """Origins, steps, counts and flat strides of the 2r state axes."""
    axes = list(position_axes) + list(velocity_axes)
    counts = np.array([len(a) for a in axes], dtype=np.int64)
    strides = np.ones(len(axes), dtype=np.int64)
    for d in range(len(axes) - 2, -1, -1):
        strides[d] = strides[d + 1] * counts[d + 1]
    origins = np.array([a[0] for a in axes])
    steps = np.array([a[1] - a[0] for a in axes])
    return origins, steps, counts, strides


def product_points(axes) -> np.ndarray:
    """All combinations (C order) of the points of ``axes``: shape (prod len, len(axes))."""
    return np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(axes))
