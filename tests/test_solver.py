"""The DP solver: brute force on a tiny lattice, kernel equivalence, tracking, infeasibility."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import PLANAR3_TOML, ROBOTS, coarse_grid, coarse_problem_from, planar3_spec

from jdt_pin import Status, build_problem, load_problem, solve
from jdt_pin.analysis.refine import refine
from jdt_pin.dp import backend_r1 as K
from jdt_pin.dp.discretisation import discretise
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.problem.file import problem_from_dict


# ------------------------------------------------------------------ brute force
def _lattice_problem(paper):
    """Acceleration control on a lattice: every transition lands exactly on a node."""
    task, rmap, q0 = paper
    n_steps = 4
    dt = task.duration / n_steps
    dw = 0.5
    da = dw / dt
    dx = dw * dt / 2.0
    x0 = q0[2]
    grid = {"dt": dt, "joint3": {"position": [x0 - 10 * dx, x0 + 10 * dx, dx], "velocity": [-2.0, 2.0, dw],
                                 "control": [-3 * da, 3 * da, da]}}
    return build_problem(task, ["joint3"], q0, criterion="disturbance", control_type="acceleration",
                         grids={"lattice": grid})


def _brute_force(problem):
    grid = problem.grid("lattice")
    lattice = discretise(problem, grid)
    (xs,), (ws,) = lattice.position_axes, lattice.velocity_axes
    us = grid.joints["joint3"].control.points()  # the brute force enumerates the control lattice
    table = DynamicsTable(problem.redundancy, problem.q0, [[xs[0], xs[-1]]], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    robot = problem.robot
    lower, upper = robot.position_limits()
    vlim = robot.velocity_limits()
    times = lattice.times
    dt = lattice.dt

    def node_cost(k, x, w, a):
        nd = table.nodes(times[k], np.array([[x]]))
        poly = nd.poly
        if not nd.ok[0] or np.any(nd.coords[0] < lower) or np.any(nd.coords[0] > upper):
            return None
        if np.any(np.abs(poly.v0[0] + poly.v1[0, :, 0] * w) > vlim):
            return None
        taud = poly.taud0[0] + poly.taud1[0, :, 0] * w + poly.taud2[0, :, 0, 0] * w * w + poly.taud_u[0, :, 0] * a
        return float(np.sum(taud**2)) * dt

    def on_grid(v, g):
        return g[0] - 1e-9 <= v <= g[-1] + 1e-9

    best, best_seq = np.inf, None
    for seq in itertools.product(us, repeat=lattice.n_steps - 1):
        x, w, total = xs[lattice.start], 0.0, 0.0
        for k in range(lattice.n_steps):
            a = seq[k] if k < lattice.n_steps - 1 else -w / dt
            if not us[0] - 1e-9 <= a <= us[-1] + 1e-9:
                total = np.inf
                break
            cost = node_cost(k, x, w, a)
            if cost is None:
                total = np.inf
                break
            total += cost
            x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
            if not (on_grid(x, xs) and on_grid(w, ws)):
                total = np.inf
                break
        if total < np.inf:
            end = table.nodes(times[-1], np.array([[x]]))
            if not end.ok[0]:
                total = np.inf
        if total < best:
            best, best_seq = total, seq
    return best, best_seq


def test_dp_is_never_above_brute_force_on_a_lattice(paper):
    """Every control sequence of the lattice lands on nodes, so the real-valued-control DP can only do better."""
    problem = _lattice_problem(paper)
    brute, _ = _brute_force(problem)
    assert np.isfinite(brute)
    result = solve(problem, "lattice", polish=False)
    assert result.ok, result.reason
    assert result.meta.objective_dp <= brute * (1 + 1e-12)
    assert result.meta.objective_dp < 0.99 * brute  # and the continuous control does use its freedom here
    polished = solve(problem, "lattice")
    assert polished.meta.polish.accepted, polished.meta.polish.reason
    assert polished.objective <= result.objective + 1e-9


def _random_stage(rng, n_x, n_w, infeasible):
    x = np.linspace(-1.0, 1.0, n_x)
    w = np.linspace(-2.0, 2.0, n_w)
    V_next = rng.uniform(0, 50, (n_x, n_w)) + 30 * (x[:, None] - 0.2) ** 2
    if infeasible:
        V_next[rng.random((n_x, n_w)) < 0.08] = np.inf
    ok = rng.random((n_x, n_w)) > 0.05
    a_lo = np.where(rng.random((n_x, n_w)) < 0.3, rng.uniform(-40, 0, (n_x, n_w)), -np.inf)
    a_hi = np.where(rng.random((n_x, n_w)) < 0.3, rng.uniform(0, 40, (n_x, n_w)), np.inf)
    p0, p1, p2 = rng.uniform(0, 10, (n_x, n_w)), rng.uniform(-5, 5, (n_x, n_w)), rng.uniform(0, 0.2, (n_x, n_w))
    c_ind = rng.uniform(-3, 3, (n_x, n_w))
    b_ind = rng.choice([-1, 1], n_x) * rng.uniform(0.02, 1.0, n_x)
    return x, w, V_next, K.Nodes(ok, a_lo, a_hi, p0, p1, p2, c_ind, b_ind)


def _random_edges(rng, n_x, partial):
    """Position edges (n_x, 2): every cell open, or (``partial``) a fifth of them cut at one end."""
    E = np.tile([0.0, 1.0], (n_x, 1))
    if partial:
        cut = rng.random(n_x) < 0.2
        f = rng.uniform(0.05, 0.95, n_x)
        low = rng.random(n_x) < 0.5
        E[cut & low, 1] = f[cut & low]
        E[cut & ~low, 0] = f[cut & ~low]
    return E


def test_row_minima_give_the_least_value_of_any_range_of_rows():
    rng = np.random.default_rng(3)
    V = rng.uniform(0, 100, (37, 5))
    V[rng.random(V.shape) < 0.5] = np.inf
    table = K.row_minima(V)
    for first in range(37):
        for last in range(first, 37):
            assert K._rows_low(table, first, last) == V[first:last + 1].min()


@pytest.mark.parametrize("infeasible, smooth", [(False, False), (True, False), (False, True)])
def test_the_branch_and_bound_finds_the_minimum_of_the_full_sweep(infeasible, smooth):
    """best_control with the rows' minima as bound against the same search with no bound (every piece evaluated).

    On a rough V_next (noise of 50 between nodes) and a smooth one (a quadratic bowl, as a cost-to-go is), where
    the curvature corrections' dips (:func:`cell_lows`) are small and the bound tighter.
    """
    rng = np.random.default_rng(11)
    x, w, V_next, nodes = _random_stage(rng, 37, 23, infeasible)
    if smooth:
        V_next = 30 * (x[:, None] - 0.2) ** 2 + 8 * (w[None, :] + 0.5) ** 2 + rng.uniform(0, 0.5, V_next.shape)
    C, E = K.curvatures(V_next), _random_edges(rng, len(x), infeasible)
    table, unbounded = K.row_minima(K.cell_lows(V_next, C)), np.full((6, len(x)), -np.inf)
    dt, (u_lo, u_hi) = 0.05, (-10.0, 10.0)
    dx, dw = x[1] - x[0], w[1] - w[0]
    fewer = evaluated = 0
    for i in range(len(x)):
        for j in range(len(w)):
            b = nodes.b_ind[i]
            args = (x[i], w[j], dt, nodes.a_lo[i, j], nodes.a_hi[i, j], -nodes.c_ind[i, j] / b, 1.0 / b, u_lo, u_hi,
                    x[0], dx, len(x), w[0], dw, len(w), V_next, K.binary_margins(V_next), C, E)
            cost = (nodes.p0[i, j], nodes.p1[i, j], nodes.p2[i, j])
            value, u, pieces = K.best_control(*args, table, *cost)
            full, u_full, all_pieces = K.best_control(*args, unbounded, *cost)
            assert np.isfinite(value) == np.isfinite(full)
            if np.isfinite(full):
                assert value == pytest.approx(full, rel=1e-12, abs=1e-12)
                evaluated += 1
                fewer += pieces < all_pieces
    assert evaluated > 100
    assert fewer > (0.2 if smooth else 0.05) * evaluated  # and the bound does cut pieces off (measured: 28 %, 7 %)


def _soft_margins(rng, V_next):
    """Random viability margins that agree with ``V_next``: in [0, 1] where it is finite, in [-1, 0) where not."""
    M = rng.uniform(0.0, 1.0, V_next.shape)
    return np.where(V_next < np.inf, M, -M - 1e-3)


@pytest.mark.parametrize("infeasible, soft", [(False, False), (True, False), (True, True)])
def test_real_valued_control_is_never_above_a_fine_enumeration(infeasible, soft):
    """On random stages: the exact kernel against every control of a grid 20x finer than the old 0.2 N m step.

    ``soft``: the landing rule of random viability margins instead of the half-weight rule.
    """
    rng = np.random.default_rng(7)
    for torque in (True, False):
        for trial in range(3):
            x, w, V_next, nodes = _random_stage(rng, 37, 23, infeasible)
            E = _random_edges(rng, len(x), infeasible)
            M = _soft_margins(rng, V_next) if soft else K.binary_margins(V_next)
            lower, upper = (-10.0, 10.0) if torque else (-60.0, 60.0)
            axes = K.Axes(x, w, 0.02 + 0.01 * trial)
            fine = K.Controls(lower, (upper - lower) / 2000, 2001, torque)
            exact = K.Controls(lower, (upper - lower) / (K.CODES - 1), K.CODES, torque)
            V_fast, code, pieces, _ = K.backward_stage(axes, exact, nodes, V_next, E, False, np.ones(len(x), bool),
                                                       margins=M if soft else None)
            V_ref, _ = K.backward_stage_reference(axes, fine, nodes, V_next, M, E, False, np.ones(len(x), bool))
            assert pieces > 0
            ref = np.isfinite(V_ref)
            assert np.all(np.isfinite(V_fast[ref]))  # whatever the enumeration reaches, the exact kernel does
            excess = V_fast[ref] - V_ref[ref]
            if not infeasible:
                assert np.all(excess <= 1e-9 * (1 + np.abs(V_ref[ref])))
                assert np.median(-excess) > 0.0  # strictly better where the fine grid misses the minimiser
            else:  # cells with infeasible corners are sampled, not solved exactly
                assert np.mean(excess <= 1e-9 * (1 + np.abs(V_ref[ref]))) > 0.97
            # the stored control (16-bit fixed point) respects every bound at its landing point
            n_x, n_w = V_fast.shape
            for i, j in zip(*np.nonzero(np.isfinite(V_fast))):
                u = exact.lower + code[i, j] * exact.step
                a = (u - nodes.c_ind[i, j]) / nodes.b_ind[i] if torque else u
                tol = abs(exact.step / nodes.b_ind[i]) if torque else exact.step
                assert nodes.a_lo[i, j] - tol <= a <= nodes.a_hi[i, j] + tol
                assert w[0] - tol * axes.dt <= w[j] + a * axes.dt <= w[-1] + tol * axes.dt
                landing = x[i] + w[j] * axes.dt + 0.5 * a * axes.dt**2
                assert x[0] - tol * axes.dt**2 <= landing <= x[-1] + tol * axes.dt**2
                assert lower - 1e-9 <= u <= upper + 1e-9


def test_the_curvature_corrections_interpolate_a_quadratic_exactly(rng):
    """A cost-to-go quadratic in position and velocity (cross term included) is interpolated exactly off the nodes.

    In every cell — inside the lattice from four nodes in line, in the first and last cells from the one
    second difference there (the bowl's minimum lies outside the lattice: no limiter acts) — exact to the
    curvatures' float32 rounding; on the nodes it is the nodes' value. Next to an infeasible node the
    one-sided difference is used too.
    """
    x, w = np.linspace(-1.0, 1.0, 9), np.linspace(-2.0, 2.0, 11)

    def bowl(xv, wv):
        return 3 * (xv - 4) ** 2 + (xv - 4) * (wv - 6) + 5 * (wv - 6) ** 2 + 7

    V = bowl(x[:, None], w[None, :])
    C, E = K.curvatures(V), np.tile([0.0, 1.0], (len(x), 1))
    dx, dw = x[1] - x[0], w[1] - w[0]
    for _ in range(300):
        i, j = int(rng.integers(0, len(x) - 1)), int(rng.integers(0, len(w) - 1))
        fx, fw = rng.random(2)
        value = K._landing_value(V, K.binary_margins(V), C, E, i, fx, j, fw, 0.5)
        # the curvatures are stored in float32: the correction (at most C / 4) is exact to 2^-24 of it
        assert value == pytest.approx(bowl(x[i] + fx * dx, w[j] + fw * dw), rel=0, abs=1e-7 * float(np.abs(C).max()))
        assert K._landing_value(V, K.binary_margins(V), C, E, i, 0.0, j, 0.0, 0.5) == V[i, j]
    holed = V.copy()
    holed[5, :] = np.inf  # an infeasible row: the cells of rows 3-4 take the difference of rows 2, 3, 4
    assert K.curvatures(holed)[3, 4, 0] == pytest.approx(K.curvatures(V)[3, 4, 0], rel=1e-6)
    assert np.all(K.curvatures(holed)[4, :, 0] == 0.0)  # the cell from row 4 to the infeasible row 5
    # second differences of opposite signs at a cell's nodes (an inflection inside it): no correction, bilinear
    inflected = (w[None, :] - 0.2) ** 3 + 0 * x[:, None]
    assert np.all(K.curvatures(inflected)[:, 5, 1] == 0.0)
    assert np.all(K.curvatures(inflected)[:, 6, 1] > 0.0) and np.all(K.curvatures(inflected)[:, 4, 1] < 0.0)


def test_the_curvature_correction_never_dips_below_a_cells_nodes(rng):
    """The limiter: along each axis the interpolated value stays between the two nodes of its cell.

    A valley whose floor lies between two nodes (and a rough cost-to-go) would otherwise be interpolated below
    both, a dip a minimiser exploits stage after stage.
    """
    x, w = np.linspace(-1.0, 1.0, 9), np.linspace(-2.0, 2.0, 11)
    E = np.tile([0.0, 1.0], (len(x), 1))
    valley = 40 * (w[None, :] - 0.2) ** 2 + 0 * x[:, None]  # its floor inside the cell of nodes 5 and 6 (0, 0.4)
    rough = rng.uniform(0, 100, (len(x), len(w)))
    for V in (valley, rough):
        C = K.curvatures(V)
        for _ in range(500):  # on a position node's row: the correction along velocity alone
            row, j, fw = int(rng.integers(0, len(x))), int(rng.integers(0, len(w) - 1)), rng.random()
            cell, fx = (row, 0.0) if row < len(x) - 1 else (row - 1, 1.0)
            value = K._landing_value(V, K.binary_margins(V), C, E, cell, fx, j, fw, 0.5)
            assert min(V[row, j], V[row, j + 1]) - 1e-9 <= value <= max(V[row, j], V[row, j + 1]) + 1e-9
    floor = K._landing_value(valley, K.binary_margins(valley), K.curvatures(valley), E, 3, 0.0, 5, 0.5, 0.5)
    assert floor >= valley[3, 5:7].min()


def _plain_landing(V, i, fx, j, fw, min_weight=0.5):
    """_landing_value on a 2 x 2 ``V`` without curvature corrections and with its one cell open."""
    return K._landing_value(V, K.binary_margins(V), np.zeros((2, 2, 2), dtype=np.float32),
                            np.array([[0.0, 1.0], [1.0, 0.0]]), i, fx, j, fw, min_weight)


def test_the_partial_cell_rule_is_the_same_in_both_kernels():
    """A landing point whose cell has infeasible corners: feasible iff the feasible corners weigh >= 1/2."""
    V = np.array([[1.0, np.inf], [3.0, 5.0]])
    assert _plain_landing(V, 0, 0.5, 0, 0.4) == pytest.approx((0.5 * 0.6 * 1 + 0.5 * 0.6 * 3 + 0.5 * 0.4 * 5) / 0.8)
    assert _plain_landing(V, 0, 0.0, 0, 0.6) == np.inf  # the infeasible corner weighs 0.6
    assert _plain_landing(V, 0, 0.0, 0, 0.0) == 1.0  # on a feasible node
    gx, gw = 0.3, 0.45
    assert K._partial_cell(V, K.binary_margins(V), 0, 0, gx, 0.0, gw, 0.0, 0.0) == pytest.approx(
        _plain_landing(V, 0, gx, 0, gw))


@pytest.mark.parametrize("torque", [True, False])
def test_a_nodes_margin_is_the_largest_of_a_fine_enumeration(torque):
    """node_margin against the interpolated margins of every control of a fine grid, on random stages.

    Never below the enumeration (the exact maximum over the real-valued control), and above it by no more
    than the fine grid's resolution can miss; with a hint, the same maximum.
    """
    rng = np.random.default_rng(5)
    x, w, V_next, nodes = _random_stage(rng, 37, 23, True)
    E, M = _random_edges(rng, len(x), True), _soft_margins(rng, V_next)
    spans = K.margin_spans(M)
    dt, (u_lo, u_hi) = 0.03, ((-10.0, 10.0) if torque else (-60.0, 60.0))
    dx, dw = x[1] - x[0], w[1] - w[0]
    fine = np.linspace(u_lo, u_hi, 4001)
    gaps = []
    for i in range(0, len(x), 3):
        for j in range(len(w)):
            b = nodes.b_ind[i]
            alpha, beta = (-nodes.c_ind[i, j] / b, 1.0 / b) if torque else (0.0, 1.0)
            args = (x[i], w[j], dt, nodes.a_lo[i, j], nodes.a_hi[i, j], alpha, beta, u_lo, u_hi, x[0], dx, len(x),
                    w[0], dw, len(w), V_next, M, E, spans)
            margin = K.node_margin(*args, np.nan)
            brute = -1.0
            for u in fine:
                a = alpha + beta * u
                if not nodes.a_lo[i, j] <= a <= nodes.a_hi[i, j]:
                    continue
                ci, fx = K.cell(x[i] + w[j] * dt + 0.5 * a * dt * dt, x[0], dx, len(x))
                cj, fw = K.cell(w[j] + a * dt, w[0], dw, len(w))
                if ci < 0 or cj < 0:
                    continue
                if not np.all(np.isfinite(V_next[ci:ci + 2, cj:cj + 2])) and not E[ci, 0] <= fx <= E[ci, 1]:
                    continue
                brute = max(brute, K._margin_at(M, ci, fx, cj, fw))
            assert margin >= brute - 1e-12
            gaps.append(margin - brute)
            assert K.node_margin(*args, 0.5 * (u_lo + u_hi)) == pytest.approx(margin, abs=1e-12)
    assert max(gaps) < 0.05 and np.median(gaps) < 1e-3


def test_the_margins_agree_with_the_values():
    """A node of backward_stage is feasible exactly where its margin is at least 0."""
    rng = np.random.default_rng(9)
    x, w, V_next, nodes = _random_stage(rng, 37, 23, True)
    axes, controls = K.Axes(x, w, 0.03), K.Controls(-10.0, 20.0 / (K.CODES - 1), K.CODES, True)
    V, _, _, M = K.backward_stage(axes, controls, nodes, V_next, _random_edges(rng, len(x), True), False,
                                  np.ones(len(x), bool), margins=_soft_margins(rng, V_next))
    assert np.isfinite(V).any() and not np.isfinite(V).all()
    assert np.array_equal(np.isfinite(V), M >= 0.0)
    assert np.all((M >= -1.0) & (M <= 1.0))


def test_a_step_without_margins_gives_the_same_values_and_policy():
    """``with_margins=False`` (the cost-to-come's step) skips the margins' search, and changes nothing else."""
    rng = np.random.default_rng(11)
    x, w, V_next, nodes = _random_stage(rng, 37, 23, True)
    axes, controls = K.Axes(x, w, 0.03), K.Controls(-10.0, 20.0 / (K.CODES - 1), K.CODES, True)
    args = (axes, controls, nodes, V_next, _random_edges(rng, len(x), True), False, np.ones(len(x), bool))
    margins = _soft_margins(rng, V_next)
    V, policy, pieces, M = K.backward_stage(*args, margins=margins)
    V_fast, policy_fast, pieces_fast, flags = K.backward_stage(*args, margins=margins, with_margins=False)
    assert np.isfinite(V).any() and not np.isfinite(V).all()
    assert np.array_equal(V, V_fast) and np.array_equal(policy, policy_fast) and pieces == pieces_fast
    assert np.array_equal(flags, np.where(np.isfinite(V), 1.0, -1.0))
    assert not np.array_equal(M, flags)  # the margins' search does run otherwise

def test_a_slowly_moving_feasible_boundary_is_carried_through_the_cells():
    """The viability margins move the feasible boundary at the speed of the motion, not a cell or nothing.

    Feasible at the end: x <= 0.5 (position cells of 0.1). At a speed of at most 0.8 the joint moves less than
    half a cell per step of 0.05 s; at 0.5 (a quarter of a cell per step) it reaches the boundary (half-way,
    0.55) from x = 0.6 in 2 steps. With a feasible/infeasible flag per node every landing from x = 0.6 stays in
    the infeasible half of its cell for ever; with the margins the node becomes feasible within a few steps. A
    node that cannot get there (x = 1 at rest, at most 1 of acceleration) stays infeasible.
    """
    x, w = np.linspace(0.0, 1.0, 11), np.linspace(-0.8, 0.8, 17)
    shape = (len(x), len(w))
    zeros = np.zeros(shape)
    nodes = K.Nodes(np.ones(shape, bool), np.full(shape, -np.inf), np.full(shape, np.inf), zeros, zeros, zeros,
                    zeros, np.ones(len(x)))
    axes, controls = K.Axes(x, w, 0.05), K.Controls(-1.0, 2.0 / (K.CODES - 1), K.CODES, False)
    edges, land = np.tile([0.0, 1.0], (len(x), 1)), np.ones(len(x), bool)
    end = np.where(x[:, None] <= 0.5 + 1e-9, 0.0, np.inf) + zeros
    flagged, margined, margins = end, end, None
    reached = None
    for k in range(8):
        flagged = K.backward_stage(axes, controls, nodes, flagged, edges, False, land)[0]
        margined, _, _, margins = K.backward_stage(axes, controls, nodes, margined, edges, False, land,
                                                   margins=margins)
        if reached is None and np.isfinite(margined[6, 3]):
            reached = k + 1
        if k == 2:
            assert not np.isfinite(margined[10, 8])  # x = 1, w = 0: 3 steps move it by at most 0.011
    assert not np.isfinite(flagged[6, :]).any()  # x = 0.6: the flags never let it in
    assert reached is not None and reached <= 4


def test_the_guards_relaxed_rule_takes_any_feasible_corner_in_both_backends(rng):
    """The forward guard's last resort (``min_weight``): a landing whose feasible corners weigh less than half.

    Infeasible by the DP's rule, the feasible corners' weighted mean by the relaxed one, inf with none; the
    r = 2 backend against a brute-force loop over the 16 corners of random landings.
    """
    from jdt_pin.dp.backend_nd import NDBackend
    from jdt_pin.dp.driver import RELAXED_WEIGHT

    V = np.array([[1.0, np.inf], [3.0, 5.0]])
    assert _plain_landing(V, 0, 0.0, 0, 0.6, RELAXED_WEIGHT) == pytest.approx(1.0)  # only corner (0, 0) is left
    assert _plain_landing(V, 0, 0.5, 0, 0.8, RELAXED_WEIGHT) == pytest.approx((0.5 * 0.2 * 1 + 0.5 * 0.2 * 3
                                                                                 + 0.5 * 0.8 * 5) / 0.6)
    assert _plain_landing(np.full((2, 2), np.inf), 0, 0.3, 0, 0.3, RELAXED_WEIGHT) == np.inf
    lattice, _, _ = _random_nd_stage(rng)
    backend = NDBackend.__new__(NDBackend)
    backend.lattice = lattice
    n_pos, n_vel = len(lattice.positions), len(lattice.velocities)
    V_next = rng.random((n_pos, n_vel)) * 10
    V_next[rng.random((n_pos, n_vel)) < 0.6] = np.inf
    lo, hi = lattice.origins, lattice.origins + lattice.steps * (lattice.counts - 1)
    states = rng.uniform(lo, hi, (400, 4))
    dp_rule = backend._landing_values(V_next, states[:, :2], states[:, 2:])
    relaxed = backend._landing_values(V_next, states[:, :2], states[:, 2:], RELAXED_WEIGHT)
    values = V_next.reshape(-1)
    below_half = 0
    for state, by_rule, by_relaxed in zip(states, dp_rule, relaxed):
        f = (state - lattice.origins) / lattice.steps
        index = np.minimum(np.floor(f).astype(int), lattice.counts - 2)
        frac = f - index
        total = weight = 0.0
        for bits in itertools.product((0, 1), repeat=4):
            corner = index + np.array(bits)
            w = np.prod(np.where(bits, frac, 1.0 - frac))
            v = values[corner @ lattice.strides]
            if np.isfinite(v) and w > 0.0:
                total, weight = total + w * v, weight + w
        expected = total / weight if weight > 0.0 else np.inf
        assert by_relaxed == pytest.approx(expected, rel=1e-12)
        assert by_rule == (pytest.approx(expected, rel=1e-12) if weight >= 0.5 else np.inf)
        below_half += 0.0 < weight < 0.5
    assert below_half > 0  # landings the relaxed rule alone admits


# --------------------------------------------------------------- full solves
@pytest.fixture(scope="module")
def coarse_result(coarse_results):
    return coarse_results["disturbance"]


def test_solution_tracks_the_task_and_rests_at_both_ends(coarse_result, coarse_problem):
    r = coarse_result
    assert r.ok, r.reason
    np.testing.assert_allclose(r.x, r.x_des, atol=1e-6)
    np.testing.assert_allclose(r.q[0], coarse_problem.q0, atol=1e-9)
    np.testing.assert_allclose(r.qd[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(r.qd[-1], 0.0, atol=1e-9)
    # the control stayed within its bounds (torque of the independent joint, last row excluded)
    assert np.all(np.abs(r.tau[:-1, 2]) <= 10.0 + 1e-6)
    # the reported objective is the Pinocchio re-evaluation; the DP's prediction is close
    assert r.objective == pytest.approx(np.sum(r.P1[:-1]) * (r.t[1] - r.t[0]))
    assert abs(r.objective - r.meta.objective_dp) / r.objective < 0.1


def test_disturbance_optimum_beats_holding_joint3_still(coarse_result, paper):
    """A feasible alternative (joint 3 fixed) must not have a lower P1 integral than the optimum."""
    task, rmap, q0 = paper
    times = coarse_result.t
    sols = rmap.trace(times, np.full(len(times), q0[2]), q0)
    motion = [rmap.joint_motion(s.q, t, 0.0, 0.0) for s, t in zip(sols, times)]
    Q = np.array([s.q for s in sols])
    taud = rmap.robot.disturbance_torque(Q, np.array([m[0] for m in motion]), np.array([m[1] for m in motion]))
    fixed = np.sum(np.sum(taud**2, axis=1)[:-1]) * (times[1] - times[0])
    assert coarse_result.objective < fixed


def test_callable_criterion_matches_builtin(coarse_problem, coarse_result):
    custom = coarse_problem.with_criterion(lambda tau, tau_d: np.sum(tau_d**2, axis=-1))
    result = solve(custom, "test")
    assert result.ok
    assert result.objective == pytest.approx(coarse_result.objective, rel=1e-9)


def test_infeasible_problem_is_a_status():
    result = solve(coarse_problem_from(control=(-0.05, 0.05), du=0.01), "test")
    assert result.status == Status.INFEASIBLE == "infeasible"
    assert "no motion joins the start to rest" in result.reason and "control [-0.05, 0.05]" in result.reason
    assert len(result.t) == 0
    # the held joint and the local schemes' motions, the starts left where the lattice holds no motion, were
    # polished and found nothing either
    assert result.reason.endswith("and no seed (held, local_disturbance, min_velocity) gave a valid motion")
    assert [row["seed"] for row in result.meta.candidates["seeds"]] == ["held", "local_disturbance", "min_velocity"]


def test_fixed_terminal_position(coarse_problem, coarse_result):
    free_end = coarse_result.q[-1, 2]
    target = free_end + 0.3
    spec = planar3_spec(**coarse_grid())
    spec["optimisation"]["terminal_position"] = target
    spec["optimisation"]["terminal_tolerance"] = 0.03
    problem = problem_from_dict(spec, base_dir=ROBOTS)
    result = solve(problem, "test")
    assert result.ok
    assert abs(result.q[-1, 2] - target) <= 0.03 + 1e-6
    assert result.objective >= coarse_result.objective - 1e-9 * coarse_result.objective
    refined = refine(problem, result, "test")
    assert refined.ok and abs(refined.q[-1, 2] - target) <= 0.03 + 1e-6


def test_torque_criterion_differs(coarse_results, coarse_result):
    result = coarse_results["torque"]
    assert result.ok
    dt = result.t[1] - result.t[0]
    # each solution is best at its own criterion (up to the grid's resolution)
    assert np.sum(result.P2[:-1]) * dt < np.sum(coarse_result.P2[:-1]) * dt
    assert np.sum(coarse_result.P1[:-1]) * dt < np.sum(result.P1[:-1]) * dt


def test_paper_problem_file_loads():
    problem = load_problem(PLANAR3_TOML)
    assert set(problem.grids) == {"default", "paper"}
    assert problem.grids["paper"].joints["joint3"].position.step == 0.00021
    assert problem.redundancy.independent_joints == ("joint3",)
    np.testing.assert_allclose(problem.task.desired(0.0), [1.9428203230, 0.8330127019], atol=1e-9)


# ------------------------------------------------------------------- r = 2
def _planar4_lattice(torque_limit=None):
    """planar4 on a 3-step lattice where every control lands on a node; with ``torque_limit`` [N·m] torque control."""
    problem = load_problem(ROBOTS / "planar4.toml")
    n_steps, dw = 3, 0.5
    dt = problem.task.duration / n_steps
    da, dx = dw / dt, dw * dt / 2.0
    x0 = problem.redundancy.independent_coordinates(problem.q0)
    control = [-da, da, da] if torque_limit is None else [-torque_limit, torque_limit, torque_limit]
    joints = {
        name: {"position": [x - 4 * dx, x + 4 * dx, dx], "velocity": [-1.0, 1.0, dw], "control": control}
        for name, x in zip(problem.redundancy.independent_joints, x0)
    }
    grid = {"dt": dt, "knot_position_step": 0.1, "knot_dt": 0.05, **joints}
    return build_problem(problem.task, problem.redundancy.independent_joints, problem.q0,
                         control_type="acceleration" if torque_limit is None else "torque", grids={"lattice": grid})


def _inside(v, axes):
    """Every coordinate of ``v`` within its axis' range."""
    return all(a[0] - 1e-9 <= c <= a[-1] + 1e-9 for c, a in zip(v, axes))


def _r2_node_cost(problem, table, times, dt, torque_limit=None, excluded=None):
    """node_cost(k, x, w, a): P1 dt at state (x, w) of time t_k with acceleration a, None where a limit is broken.

    With ``torque_limit`` [N·m] the independent joints' torques are bounded too (``excluded[0]`` counts refusals).
    """
    robot, rmap = problem.robot, problem.redundancy
    lower, upper = robot.position_limits()

    def node_cost(k, x, w, a):
        nd = table.nodes(times[k], x[None])
        poly = nd.poly
        if not nd.ok[0] or np.any(nd.coords[0] < lower) or np.any(nd.coords[0] > upper):
            return None
        if np.any(np.abs(poly.v0[0] + poly.v1[0] @ w) > robot.velocity_limits()):
            return None
        if torque_limit is not None:
            tau = poly.tau0[0] + poly.tau1[0] @ w + np.einsum("nrs,r,s->n", poly.tau2[0], w, w) + poly.tau_u[0] @ a
            if np.any(np.abs(tau[rmap.independent_index]) > torque_limit + 1e-9):
                excluded[0] += 1
                return None
        taud = poly.taud0[0] + poly.taud1[0] @ w + np.einsum("nrs,r,s->n", poly.taud2[0], w, w) + poly.taud_u[0] @ a
        return float(np.sum(taud**2)) * dt

    return node_cost


@pytest.mark.parametrize("torque_limit", [None, 5.0])
def test_r2_dp_equals_brute_force_on_a_lattice(torque_limit, monkeypatch):
    """Every control sequence enumerated; with torque control the enumerated accelerations are bounded by torque."""
    from jdt_pin.dp import discretisation

    problem = _planar4_lattice(torque_limit)
    grid = problem.grid("lattice")
    rmap = problem.redundancy
    names = rmap.independent_joints
    x0 = rmap.independent_coordinates(problem.q0)
    axes_x = [grid.joints[n].position.aligned(anchor=x) for n, x in zip(names, x0)]
    axes_w = [grid.joints[n].velocity.aligned(anchor=0.0) for n in names]
    if torque_limit is None:
        controls = list(itertools.product(*[grid.joints[n].control.points() for n in names]))
    else:  # accelerations +-dw/dt (every one lands on a node), each bounded by |independent torque| <= limit
        da = 0.5 / grid.dt
        monkeypatch.setattr(discretisation, "ACCELERATION_SPAN", da * problem.task.duration / 1.0)
        controls = list(itertools.product([-da, 0.0, da], repeat=2))
        np.testing.assert_allclose(discretise(problem, grid).controls, controls)
    excluded = [0]
    n_steps, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(n_steps + 1)
    table = DynamicsTable(rmap, problem.q0, [[a[0], a[-1]] for a in axes_x], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    node_cost = _r2_node_cost(problem, table, times, dt, torque_limit, excluded)

    x_start = np.array([a[int(np.argmin(np.abs(a - x)))] for a, x in zip(axes_x, x0)])
    best = np.inf
    for seq in itertools.product(controls, repeat=n_steps - 1):
        x, w, total = x_start.copy(), np.zeros(2), 0.0
        for k in range(n_steps):
            a = np.array(seq[k]) if k < n_steps - 1 else -w / dt
            cost = node_cost(k, x, w, a)
            stop_beyond = torque_limit is None and np.any(np.abs(a) > controls[-1][0] + 1e-9)
            if cost is None or (k == n_steps - 1 and stop_beyond):
                total = np.inf
                break
            total += cost
            x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
            if not (_inside(x, axes_x) and _inside(w, axes_w)):
                total = np.inf
                break
        if total < np.inf and not table.nodes(times[-1], x[None]).ok[0]:
            total = np.inf
        best = min(best, total)
    assert np.isfinite(best)
    assert (excluded[0] > 0) == (torque_limit is not None)  # the torque bound decided some sequences
    result = solve(problem, "lattice", polish=False)
    assert result.ok, result.reason
    assert result.meta.objective_dp == pytest.approx(best, rel=1e-9)
    np.testing.assert_allclose(result.x, result.x_des, atol=1e-6)
    np.testing.assert_allclose(result.qd[-1], 0.0, atol=1e-9)
    assert result.objective == pytest.approx(best, rel=1e-3)


def _nd_reference(lattice, controls, nodes, V_next, last):
    """The r >= 2 stage by its definition, node by node and control by control (pure Python)."""
    from jdt_pin.dp.backend_nd import FEASIBLE_WEIGHT
    from jdt_pin.dp.lattice import cell

    positions, velocities, dt, origins, steps, counts, strides, _ = lattice
    n_pos, r = positions.shape
    n_vel = len(velocities)
    V = np.full(n_pos * n_vel, np.inf)
    for p, v in itertools.product(range(n_pos), range(n_vel)):
        node = p * n_vel + v
        if not nodes.ok[node]:
            continue
        for c in range(1 if last else len(controls.points)):
            w = velocities[v]
            a = -w / dt if last else controls.points[c]
            u = nodes.c_ind[node] + nodes.B[p] @ a
            if np.any(u < controls.lower - 1e-9) or np.any(u > controls.upper + 1e-9):
                continue
            state = np.concatenate([positions[p] + w * dt + 0.5 * a * dt * dt, 0 * w if last else w + a * dt])
            located = [cell(s, o, h, n) for s, o, h, n in zip(state, origins, steps, counts)]
            if any(i < 0 for i, _ in located):
                continue
            total = weight = 0.0
            for bits in itertools.product((0, 1), repeat=2 * r):
                wt = np.prod([f if b else 1.0 - f for (_, f), b in zip(located, bits)])
                if wt == 0:
                    continue
                value = V_next[sum((i + b) * s for (i, _), b, s in zip(located, bits, strides))]
                if value < np.inf:
                    total, weight = total + wt * value, weight + wt
            if weight < FEASIBLE_WEIGHT:
                continue
            cost = (nodes.p0[node] + nodes.p1[node] @ a + a @ nodes.p2[node] @ a) * dt
            V[node] = min(V[node], total / weight + cost)
    return V


def _random_nd_stage(rng):
    """A random r = 2 stage of the enumerating kernel: lattice, controls (torque bounds) and nodes (10 % infeasible).

    ``dt`` is chosen so that no landing weight lies exactly at the feasible-weight threshold.
    """
    from jdt_pin.dp.backend_nd import Controls, Lattice, Nodes
    from jdt_pin.dp.discretisation import product_points

    r, dt = 2, 0.0937
    pos_axes = [np.linspace(-0.3, 0.3, 5), np.linspace(0.0, 0.4, 4)]
    vel_axes = [np.linspace(-1.0, 1.0, 5)] * 2
    axes = pos_axes + vel_axes
    counts = np.array([len(a) for a in axes])
    strides = np.array([int(np.prod(counts[d + 1:])) for d in range(4)])
    positions, velocities = product_points(pos_axes), product_points(vel_axes)
    n_pos, n_vel = len(positions), len(velocities)
    lattice = Lattice(positions, velocities, dt, np.array([a[0] for a in axes]), np.array([a[1] - a[0] for a in axes]),
                      counts, strides, np.stack(np.unravel_index(np.arange(n_pos), counts[:2]), axis=1))
    controls = Controls(product_points([np.linspace(-7.1, 7.1, 5)] * 2), np.array([-3.0, -4.0]), np.array([3.0, 4.0]),
                        True)
    n = n_pos * n_vel
    p2 = rng.normal(size=(n, r, r))
    nodes = Nodes(rng.random(n) > 0.1, rng.random(n) * 5, rng.normal(size=(n, r)), p2 @ p2.transpose(0, 2, 1),
                  rng.normal(size=(n, r)), rng.normal(size=(n_pos, r, r)) * 0.3, np.zeros((n, 3)),
                  np.zeros((n_pos, 3, r)))
    return lattice, controls, nodes


@pytest.mark.parametrize("last", [False, True])
def test_r2_kernel_equals_its_definition_off_the_lattice(rng, last):
    """Landings between nodes, infeasible corners (the feasible ones' mean above half the weight), torque bounds."""
    from jdt_pin.dp.backend_nd import Effort, backward_stage_nd

    lattice, controls, nodes = _random_nd_stage(rng)
    n = len(nodes.ok)
    V_next = rng.random((3, n)) * 10  # three value functions in one call (the DP's ends), each its own DP
    V_next[rng.random((3, n)) < 0.25] = np.inf
    V, policy, _ = backward_stage_nd(lattice, controls, nodes, Effort(np.ones(3), False), V_next, last, False, np.inf)
    assert V.shape == policy.shape == (3, n)
    for end in range(3):
        expected = _nd_reference(lattice, controls, nodes, V_next[end], last)
        assert np.isfinite(expected).sum() > n // 10  # the bounds and missing corners decided, but not everything
        assert np.array_equal(np.isfinite(V[end]), np.isfinite(expected))
        np.testing.assert_allclose(V[end][np.isfinite(V[end])], expected[np.isfinite(expected)], rtol=1e-12)


def test_r2_forward_step_values_equal_the_kernel_at_the_nodes(rng):
    """The forward pass's guard weighs an off-grid state as the backward pass does (r = 2, numpy against numba).

    At every node of a random stage (infeasible corners, torque bounds) the least of
    :meth:`NDBackend.step_values` over the enumerated controls is the kernel's value there, inf where the
    kernel has none, and :meth:`NDBackend.best_acceleration` is a control that reaches it.
    """
    from jdt_pin.dp.backend_nd import Effort, NDBackend, Nodes, backward_stage_nd

    lattice, controls, nodes = _random_nd_stage(rng)
    positions, velocities = lattice.positions, lattice.velocities
    n_pos, n_vel = len(positions), len(velocities)
    n = n_pos * n_vel
    V_next = rng.random((1, n)) * 10
    V_next[rng.random((1, n)) < 0.25] = np.inf
    V, _, _ = backward_stage_nd(lattice, controls, nodes, Effort(np.ones(3), False), V_next, False, False, np.inf)
    backend = NDBackend.__new__(NDBackend)  # the kernel's structs, without a problem
    backend.lattice, backend.controls, backend.effort = lattice, controls, Effort(np.ones(3), False)
    backend.peak, backend.bound = False, np.inf
    backend.w_bounds = (velocities.min(axis=0), velocities.max(axis=0))
    found = 0
    for p, v in itertools.product(range(n_pos), range(n_vel)):
        node = p * n_vel + v
        one = Nodes(nodes.ok[[node]], nodes.p0[[node]], nodes.p1[[node]], nodes.p2[[node]], nodes.c_ind[[node]],
                    nodes.B[[p]], nodes.tc[[node]], nodes.tu[[p]])  # local node 0: the state itself
        values = backend.step_values(one, V_next[0].reshape(n_pos, n_vel), positions[p], velocities[v],
                                     controls.points)
        best = backend.best_acceleration(one, V_next[0].reshape(n_pos, n_vel), positions[p], velocities[v])
        if np.isfinite(V[0, node]):
            found += 1
            assert values.min() == pytest.approx(V[0, node], rel=1e-12)
            assert any(np.array_equal(best, c) for c in controls.points[values == values.min()])
        else:
            assert not np.isfinite(values).any() and best is None
    assert n // 10 < found < n  # the bounds and missing corners decided, but not everything


def test_r2_coarse_solve_of_planar4():
    problem = load_problem(ROBOTS / "planar4.toml")
    result = solve(problem, "coarse")
    assert result.ok
    np.testing.assert_allclose(result.x, result.x_des, atol=1e-6)
    assert result.independent_joints == ("joint3", "joint4")


def test_callable_criterion_fit_is_exact_for_any_r(rng):
    """The sampled quadratic of a callable equals the built-in's exact coefficients (r = 1 and r = 2)."""
    from jdt_pin.problem.criteria import get_criterion
    from jdt_pin.redundancy.polynomial import NodePolynomial

    for r in (1, 2):
        nv, n, n_vel = 4, 5, 3
        fields = {name: rng.normal(size=(n, *shape)) for name, shape in NodePolynomial.layout(nv, r)}
        for name in ("tau2", "taud2", "a2"):
            fields[name] = 0.5 * (fields[name] + np.swapaxes(fields[name], -1, -2))
        poly = NodePolynomial(**fields)
        W = rng.normal(size=(n_vel, r))
        weights = rng.uniform(0.5, 2.0, nv)
        builtin = get_criterion("disturbance", nv, weights)
        sampled = get_criterion(lambda tau, tau_d, wts=weights: np.sum(wts * tau_d**2, axis=-1), nv)
        for exact, fitted in zip(builtin.quadratic(poly, W), sampled.quadratic(poly, W)):
            np.testing.assert_allclose(fitted, exact, rtol=1e-9, atol=1e-9, err_msg=f"r = {r}")
        # and the coefficients are P itself: compare with P at an arbitrary acceleration
        u = rng.normal(size=r)
        p0, p1, p2 = builtin.quadratic(poly, W)
        direct = np.sum(weights * poly.on_velocity_grid("tau_d", W, u) ** 2, axis=-1)
        np.testing.assert_allclose(p0 + p1 @ u + np.einsum("pvde,d,e->pv", p2, u, u), direct, rtol=1e-10)


def test_r2_callable_criterion_matches_builtin():
    problem = _planar4_lattice()
    builtin = solve(problem, "lattice", seeds=())  # the DP's motions: their predictions are compared
    custom = solve(problem.with_criterion(lambda tau, tau_d: np.sum(tau_d**2, axis=-1)), "lattice", seeds=())
    assert builtin.ok and custom.ok
    assert custom.meta.objective_dp == pytest.approx(builtin.meta.objective_dp, rel=1e-9)


def test_r2_forward_pass_projects_onto_effort_and_torque_bounds():
    """Where the interpolated acceleration breaks an effort limit, the r >= 2 backend projects it.

    It moves to the nearest acceleration that meets every bound (checked against a fine search), as the
    r = 1 backend clips it to its interval.
    """
    from jdt_pin.dp.backend_nd import Effort, NDBackend, Nodes

    problem = _planar4_lattice()
    backend = NDBackend(problem, discretise(problem, problem.grid("lattice")))
    nv, r = 4, 2
    limit = 1.0
    backend.effort = Effort(np.full(nv, limit), True)
    tu = np.array([[[1.0, 0.5], [0.2, -1.0], [0.0, 0.3], [0.4, 0.4]]])  # (n_pos = 1, nv, r)
    tc = np.array([[0.5, -0.2, 0.1, 0.0]])
    nodes = Nodes(np.ones(1, bool), np.zeros(1), np.zeros((1, r)), np.zeros((1, r, r)), np.zeros((1, r)),
                  np.eye(r)[None], tc, tu)
    w = np.zeros(r)
    a0 = np.array([4.0, -3.5])
    box = np.clip(a0, backend.controls.lower, backend.controls.upper)  # what clipping to the boxes alone gives
    assert np.any(np.abs(tc[0] + tu[0] @ box) > limit)
    a = backend.clip(nodes, a0, w)
    assert np.all(np.abs(tc[0] + tu[0] @ a) <= limit + 1e-7)
    assert np.all(a >= backend.controls.lower - 1e-9) and np.all(a <= backend.controls.upper + 1e-9)
    axis = np.linspace(backend.controls.lower[0], backend.controls.upper[0], 1201)
    grid = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)
    feasible = grid[np.all(np.abs(tc[0] + grid @ tu[0].T) <= limit, axis=1)]
    assert len(feasible) > 100
    assert np.linalg.norm(a - a0) <= np.min(np.linalg.norm(feasible - a0, axis=1)) + 1e-6
    inside = np.array([0.1, 0.1])  # a feasible acceleration is left alone
    assert np.all(np.abs(tc[0] + tu[0] @ inside) <= limit)
    np.testing.assert_array_equal(backend.clip(nodes, inside, w), inside)


def test_a_compressed_policy_gives_the_same_motion(coarse_problem, monkeypatch):
    from jdt_pin.dp import driver

    monkeypatch.setattr(driver, "COMPRESS_ABOVE", 0)
    monkeypatch.setattr(driver, "BLOCK_ROWS", 7)  # several blocks a stage, the last one short
    result = solve(coarse_problem, "test", polish=False)
    assert result.meta.policy_compressed
    monkeypatch.setattr(driver, "COMPRESS_ABOVE", 2**62)
    reference = solve(coarse_problem, "test", polish=False)
    assert not reference.meta.policy_compressed
    np.testing.assert_array_equal(result.qdd, reference.qdd)
    assert result.meta.policy_bytes < reference.meta.policy_bytes
    codes = np.arange(30 * 11, dtype=np.uint16).reshape(30, 11) * 3  # a whole stage back, block by block
    policy = driver.Policy(2, codes.shape, compress_above=0)
    policy.store(1, codes)
    np.testing.assert_array_equal(policy.stage(1), codes)
    assert policy.code(1, 29, 10) == codes[29, 10] and policy.code(1, 8, 3) == codes[8, 3]
