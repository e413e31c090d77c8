"""Knot tabulation: interpolated node dynamics against direct Pinocchio evaluation."""

from __future__ import annotations

import numpy as np
import pytest

import jdt_pin.dp.table as table_module
from jdt_pin.dp.table import EDGE_KNOTS, DynamicsTable

FIELDS = ("v0", "v1", "a0", "a1", "a2", "a_u", "tau0", "tau1", "tau2", "tau_u", "taud0", "taud1", "taud2", "taud_u")


def _max_relative_error(paper, position_step, dt, points):
    task, rmap, q0 = paper
    table = DynamicsTable(rmap, q0, [[-1.2, 1.2]], task.duration, position_step, dt)
    worst = 0.0
    for t, x in points:
        nd = table.nodes(t, [[x]])
        assert nd.ok[0]
        sol = rmap.solve([x], t, rmap.robot.configuration(nd.coords[0]))
        assert sol.ok
        exact = rmap.dynamics_polynomial(sol.q, t)
        for name in ("coords", *FIELDS):
            approx = nd.coords[0] if name == "coords" else getattr(nd.poly, name)[0]
            ref = rmap.robot.coordinates(sol.q) if name == "coords" else getattr(exact, name)
            scale = max(1.0, float(np.max(np.abs(ref))))
            worst = max(worst, float(np.max(np.abs(approx - ref))) / scale)
    return worst


@pytest.fixture(scope="module")
def points():
    rng = np.random.default_rng(3)
    times = np.concatenate([[0.0, 0.003, 1.0, 1.01], rng.uniform(0.0, 1.01, 21)])
    return [(float(t), float(x)) for t, x in zip(times, rng.uniform(-0.8, 0.8, 25))]


def test_interpolated_dynamics_are_accurate_and_converge(paper, points):
    # measured: ~2e-5 inside the time range, up to ~8e-4 within one knot of t = 0 (one-sided stencils)
    assert _max_relative_error(paper, 0.04, 0.02, points) < 1e-3
    interior = [(t, x) for t, x in points if 0.1 < t < 0.9]
    coarse = _max_relative_error(paper, 0.08, 0.04, interior)
    default = _max_relative_error(paper, 0.04, 0.02, interior)
    assert default < 1e-4
    assert coarse / default > 8.0  # fourth-order interpolation: ~16x per halving


def test_knots_on_the_initial_branch(paper):
    task, rmap, q0 = paper
    table = DynamicsTable(rmap, q0, [[-1.5, 1.5]], task.duration, 0.05, 0.05)
    branch = rmap.branch(q0)
    for idx in np.argwhere(table.ok)[::7]:  # every solved knot is on the initial IK branch
        q = rmap.robot.configuration(table.data[tuple(idx)][: rmap.robot.nv])
        assert rmap.branch(q) == branch
    nd = table.nodes(0.0, [[q0[2]]])
    np.testing.assert_allclose(nd.coords[0], q0, atol=1e-5)  # q0's joint 3 lies between knots
    rng = np.random.default_rng(5)
    ts, xs = rng.uniform(0.0, task.duration, 5000), rng.uniform(-2.0, 2.0, (5000, 1))  # > POINTS_CHUNK; some outside
    feasible = table.feasible(ts, xs)
    assert 0 < feasible.sum() < len(ts)
    np.testing.assert_array_equal(feasible, table.points(ts, xs).ok)


def test_nodes_next_to_the_fold_are_solved_exactly(paper, monkeypatch):
    """The edge band: nodes no stencil interpolates, within EDGE_KNOTS knot steps of a feasible knot.

    Each is solved exactly (inverse kinematics on the initial branch, then the node polynomials), every
    interpolated node is left as it was, and the band ends where a direct solve from its last node fails.
    """
    task, rmap, q0 = paper
    args = (rmap, q0, [[-1.5, 1.5]], task.duration, 0.1, 0.05)
    banded, plain = DynamicsTable(*args), DynamicsTable(*args)
    x = np.linspace(-1.5, 1.5, 151)[:, None]
    times = (0.0, 0.37, 0.8, task.duration)
    nodes = [banded.nodes(t, x) for t in times]
    monkeypatch.setattr(table_module, "EDGE_KNOTS", -1)  # no band: interpolation alone
    branch, h, filled = rmap.branch(q0), banded.axes[0].h, 0
    for t, with_band in zip(times, nodes):
        without = plain.nodes(t, x)
        assert np.all(with_band.ok >= without.ok)
        np.testing.assert_array_equal(with_band.coords[without.ok], without.coords[without.ok])
        band = np.flatnonzero(with_band.ok & ~without.ok)
        filled += len(band)
        for i in band:
            sol = rmap.solve(x[i], t, rmap.robot.configuration(with_band.coords[i]), tolerance=1e-12)
            assert sol.ok and rmap.branch(sol.q) == branch
            np.testing.assert_allclose(with_band.coords[i], rmap.robot.coordinates(sol.q), atol=1e-8)
            exact = rmap.dynamics_polynomial(sol.q, t)
            for name in FIELDS:
                ref = getattr(exact, name)
                np.testing.assert_allclose(getattr(with_band.poly, name)[i], ref, rtol=1e-7,
                                           atol=1e-7 * max(1.0, float(np.max(np.abs(ref)))))
        knots = banded.axes[0].knots[np.argwhere(banded.at_time(t)[1])[:, 0]]
        for i in np.flatnonzero(np.diff(with_band.ok.astype(int)) != 0):  # each edge of the feasible runs
            inner, outer = (i, i + 1) if with_band.ok[i] else (i + 1, i)
            if np.min(np.abs(knots - x[outer, 0])) > EDGE_KNOTS * h or not 0 < outer < len(x) - 1:
                continue  # beyond the band's reach, or the range's end
            sol = rmap.solve(x[outer], t, rmap.robot.configuration(with_band.coords[inner]), branch=branch,
                             max_jump=banded.max_jump, tolerance=1e-9)
            assert not sol.ok
    assert filled > 0  # the band holds nodes the stencils lose


@pytest.mark.parametrize("r", [1, 2])
def test_speed_feasibility_of_the_nodes_equals_direct_evaluation(r):
    """The stage's joint-speed check (with its whole-row shortcut) against evaluating every node."""
    from jdt_pin.dp.stage import _speed_ok

    rng = np.random.default_rng(r)
    n_x, n_w, nv = 200, 31, 4
    v0 = rng.normal(0.0, 1.0, (n_x, nv))
    v1 = rng.normal(0.0, 1.0, (n_x, nv, r)) * rng.choice([0.01, 1.0], (n_x, 1, 1))  # some rows far from the limits
    W = rng.uniform(-2.0, 2.0, (n_w, r))
    v_limit = np.array([2.5, 3.0, np.inf, 2.0])
    x_ok = rng.random(n_x) > 0.1
    speeds = np.repeat(v0[:, None, :], n_w, axis=1)
    for d in range(r):  # the kernel's order of operations
        speeds = speeds + v1[:, None, :, d] * W[None, :, None, d]
    expected = x_ok[:, None] & np.all(np.abs(speeds) <= v_limit, axis=2)
    ok = _speed_ok(W, x_ok, v0, np.ascontiguousarray(v1), v_limit)
    np.testing.assert_array_equal(ok, expected)
    assert 0.1 < expected.mean() < 0.95  # both kinds of rows and nodes occur


def test_position_edges_place_each_boundary_within_a_bisection_step():
    """position_edges places each boundary between a feasible and an infeasible position node to a bisection step.

    Where a cell's two nodes differ in feasibility (an elbow stop, the reach of the inverse kinematics) the rules
    hold at the boundary and fail 2^-EDGE_BISECTIONS of a cell further out; cells with both nodes feasible are
    open, with neither empty. The configuration-only nodes it queries agree with the full ones. With
    ``close_folds`` a cell whose boundary is the inverse kinematics' reach is closed past its feasible node.
    """
    from jdt_pin import load_problem
    from jdt_pin.dp.discretisation import discretise, table_bounds
    from jdt_pin.dp.stage import EDGE_BISECTIONS, position_edges, position_ok

    problem = load_problem("planar3_stop")
    grid = problem.grid("default")
    lattice = discretise(problem, grid)
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt, clearance=problem.clearance)
    x = lattice.positions[:, 0]
    dx, step = x[1] - x[0], 0.5 ** EDGE_BISECTIONS
    cut = stops = folds = 0
    for t in lattice.times[::10]:
        full, bare = table.nodes(t, x[:, None]), table.nodes(t, x[:, None], dynamics=False)
        assert bare.poly is None
        np.testing.assert_array_equal(full.ok, bare.ok)
        np.testing.assert_allclose(bare.coords[full.ok], full.coords[full.ok], atol=1e-12)
        ok = position_ok(problem, full)
        edges = position_edges(problem, table, t, lattice.positions)
        closed = position_edges(problem, table, t, lattice.positions, close_folds=True)
        for i in range(len(x) - 1):
            lo, hi = edges[i]
            if ok[i] and ok[i + 1]:
                assert (lo, hi) == (0.0, 1.0)
            elif not ok[i] and not ok[i + 1]:
                assert lo > hi
            else:
                cut += 1
                f, outside = (hi, hi + step) if ok[i] else (lo, lo - step)
                assert 0.0 <= f <= 1.0 and (lo == 0.0 if ok[i] else hi == 1.0)
                at = table.nodes(t, np.array([[x[i] + f * dx], [x[i] + outside * dx]]), dynamics=False)
                assert position_ok(problem, at).tolist() == [True, False]
                if at.ok[1]:  # a rule fails past the boundary (the elbow stop): the same with folds closed
                    np.testing.assert_array_equal(closed[i], edges[i])
                    stops += 1
                else:  # past it the inverse kinematics has no solution: closed at the feasible node
                    np.testing.assert_array_equal(closed[i], (0.0, 0.0) if ok[i] else (1.0, 1.0))
                    folds += 1
            if ok[i] == ok[i + 1]:
                np.testing.assert_array_equal(closed[i], edges[i])
        assert edges[-1, 0] > edges[-1, 1]  # the last row is no cell
    assert cut >= 10  # boundaries at most of these stages
    assert stops > 0 and folds > 0


def test_leave_one_out_misses_nothing_on_a_cubic_and_finds_a_pole():
    from jdt_pin.dp.table import _leave_one_out

    x = np.arange(12.0)
    ok = np.ones((12, 3), dtype=bool)
    ok[:, 2] = x < 9  # a feasible run that ends early: its last knots take one-sided stencils
    cubic = (0.3 * x**3 - x**2 + 2.0 * x - 1.0)[:, None, None, None] * np.ones((12, 3, 1, 2))
    np.testing.assert_allclose(_leave_one_out(cubic, ok, 0), 0.0, atol=1e-9)  # cubics interpolate exactly
    # f = 1 / (12.5 - x): a pole half a knot past the last knot; the miss is largest next to it
    pole = (1.0 / (12.5 - x))[:, None, None, None] * np.ones((12, 3, 1, 1))
    miss = _leave_one_out(pole, ok, 0)[:, 0, 0]
    assert np.all(np.diff(miss[2:10]) > 0) and miss.argmax() >= 9  # centred stencils inside, one-sided at the ends
    size = np.abs(pole[:, 0, 0, 0])
    assert miss[-1] > 300 * miss[2] and miss[2] < 1e-4 * size[2]  # orders of magnitude apart
    # a quartic: the centred stencil's miss, scaled, is the centred cubic's error in mid-cell (x^4 - P3)
    quartic = (x**4)[:, None, None, None] * np.ones((12, 3, 1, 1))
    mid = 0.5**2 * 1.5**2  # |(z+1) z (z-1) (z-2)| at z = 1/2, for f'''' / 24 = 1
    np.testing.assert_allclose(_leave_one_out(quartic, ok, 0)[2:10, 0, 0], mid)


def test_nodes_next_to_rough_knots_are_interpolated_linearly(paper):
    task, rmap, q0 = paper
    table = DynamicsTable(rmap, q0, [[-1.5, 1.5]], task.duration, 0.1, 0.1)
    x = np.linspace(-1.45, 1.45, 59)[:, None]
    t = 0.37
    cubic = table.nodes(t, x)
    rng = np.random.default_rng(2)
    table.rough = table.ok & (rng.random(table.ok.shape) < 0.05)  # a few knots marked by hand
    nodes = table.nodes(t, x)
    np.testing.assert_array_equal(nodes.ok, cubic.ok)
    # the time knots around t, the position knots around each x (one ghost knot before the first)
    k = int(np.floor(t / table.time_axis.h))
    axis = table.axes[0]
    lower = np.floor((x[:, 0] - axis.start) / axis.h).astype(int) + 1
    changed = 0
    for i in np.flatnonzero(nodes.ok):
        corners = table.data[k:k + 2, lower[i]:lower[i] + 2].reshape(4, -1)
        inside = np.all((nodes.coords[i] >= corners[:, :table.nv].min(0) - 1e-12)
                        & (nodes.coords[i] <= corners[:, :table.nv].max(0) + 1e-12))
        if np.allclose(nodes.coords[i], cubic.coords[i], rtol=0, atol=1e-14):
            continue
        changed += 1
        assert inside  # linear: within its four knots (a cubic may overshoot them)
        assert table.rough[max(0, k - 2):k + 4, max(0, lower[i] - 2):lower[i] + 4].any()  # a stencil's rough knot
    assert changed > 0


def test_time_slices_are_kept_read_only_within_their_memory_and_follow_the_roughness(paper, monkeypatch):
    """at_time keeps the slices of the times asked, read-only, and recomputes them for a new roughness.

    Beyond SLICE_MEMO bytes the oldest slice is dropped.
    """
    from jdt_pin.dp import table as tables

    task, rmap, q0 = paper
    table = DynamicsTable(rmap, q0, [[-1.5, 1.5]], task.duration, 0.1, 0.1)
    first = table.at_time(0.37)
    second = table.at_time(0.41)
    assert second is not first and table.at_time(0.37) is first and table.at_time(0.41) is second
    assert all(not a.flags.writeable for a in first)
    for kept, computed in zip(first, table._at_time(0.37)):
        np.testing.assert_array_equal(kept, computed)
    size = sum(a.nbytes for a in first)
    monkeypatch.setattr(tables, "SLICE_MEMO", 2 * size)  # room for two slices: a third drops the oldest
    table.at_time(0.45)
    assert table.at_time(0.41) is second and table.at_time(0.37) is not first
    assert len(table._slices) == 2
    table.rough = table.ok.copy()
    assert table.at_time(0.37).rough.sum() > first.rough.sum()


def test_a_start_on_a_fold_seeds_the_table_from_the_knot_on_its_feasible_side(tmp_path):
    """The knot nearest the start lies past the fold; the table sweeps from the other knot of the start's cell.

    Before, no knot of the first time knot solved (the sweep's seed failed, and every other knot was reached
    through it), and the DP reported the start itself infeasible.
    """
    from conftest import start_on_fold_arm

    from jdt_pin import solve
    from jdt_pin.dp.discretisation import table_bounds

    problem = start_on_fold_arm(tmp_path, "disturbance")
    grid = problem.grid("auto")
    rmap = problem.redundancy
    table = DynamicsTable(rmap, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    axis, x0 = table.axes[0], rmap.independent_coordinates(problem.q0)[0]
    nearest = axis.nearest(x0)
    assert not table.ok[0, nearest] and table.ok[0].any()  # the nearest knot: past the fold; the others solved
    assert rmap.solve([axis.knots[nearest]], 0.0, problem.q0, branch=table.branch).status != "ok"
    assert table.nodes(0.0, np.array([[x0]])).ok[0]  # the start is a node (the edge band)
    result = solve(problem, grid)
    assert result.ok and result.objective < 1.005 * 192.077  # the best local start's (bench_local.py)


def test_a_sweep_round_an_infeasible_island_keeps_the_elbow_within_its_stops(tmp_path):
    """The knot sweeps continue the elbow past its stop (-5.15 rad beyond the island); the table winds it back.

    Every feasible knot's elbow lies within the elbow's limits, knots next to each other in time or position
    differ by less than half a turn, and the DP reaches the local optimiser's corridor (before: "position limit
    of joint2 ... every configuration that reaches the path violates it").
    """
    from conftest import drawn_arm

    from jdt_pin import solve
    from jdt_pin.analysis.local import start_motion
    from jdt_pin.dp.discretisation import discretise, table_bounds
    from jdt_pin.dp.polish import polish
    from jdt_pin.results.evaluate import evaluate_motion, problem_meta

    problem = drawn_arm(tmp_path, "wound_elbow", "torque")
    grid = problem.grid("auto")
    rmap = problem.redundancy
    table = DynamicsTable(rmap, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    assert table.wound > 100
    lower, upper = problem.robot.position_limits()
    elbow = table.data[..., 1]
    assert np.all((elbow[table.ok] >= lower[1]) & (elbow[table.ok] <= upper[1]))
    for axis in (0, 1):  # time, the shoulder
        n = elbow.shape[axis] - 1
        both = np.take(table.ok, range(n), axis) & np.take(table.ok, range(1, n + 1), axis)
        apart = np.abs(np.take(elbow, range(n), axis) - np.take(elbow, range(1, n + 1), axis))
        assert np.all(apart[both] < np.pi)
    result = solve(problem, grid)
    assert result.ok
    # an independent local optimum on the same samples: the SQP polish from a quintic shoulder move of -1 rad
    lattice = discretise(problem, grid)
    x0 = rmap.independent_coordinates(problem.q0)
    start = evaluate_motion(problem, lattice.times, *start_motion(lattice.times, x0, np.array([-1.0])),
                            problem_meta(problem, "local-start"))
    local = polish(problem, start, grid, table)
    assert local.ok and result.objective <= local.objective * (1 + 1e-6)


def test_the_line_stencils_of_one_independent_joint_are_those_of_the_general_search(tmp_path):
    """``_in_line`` (r = 1, every point's stencil at once) chooses the stencils and weights of ``_in_space``.

    On a table with holes, folds and stops, where the shifted stencils are needed.
    """
    from conftest import drawn_arm

    from jdt_pin.dp.discretisation import table_bounds

    problem = drawn_arm(tmp_path, "wound_elbow", "torque")
    grid = problem.grid("auto")
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    rng = np.random.default_rng(3)
    axis = table.axes[0]
    shifted = 0
    for t in rng.uniform(0.0, table.time_axis.knots[-1], 12):
        _, ok, _ = table.at_time(t)
        x = rng.uniform(axis.knots[0] - 0.1, axis.knots[-1] + 0.1, (40, 1))
        space, w, good = table._in_space(x, lambda index, rows, ok=ok: ok[index])
        line_space, line_w, line_good = table._in_line(x, ok)
        np.testing.assert_array_equal(line_good, good)
        np.testing.assert_array_equal(line_space[0][:, good], space[0][:, good])
        np.testing.assert_array_equal(line_w[:, good], w[:, good])
        centred = axis.locate(x[:, 0])[0]
        shifted += int(np.sum(good & (space[0][0] != centred)))
    assert shifted > 0  # the shifted stencils were compared too
