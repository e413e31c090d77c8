"""Other ends of the motion: the DP's cost-to-come against brute force, and a solve that polishes several ends."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import planar_arm_problem
from test_solver import _inside, _planar4_lattice, _r2_node_cost

from jdt_pin import ArgumentError, load_problem, solve
from jdt_pin.dp.backend_nd import NDBackend
from jdt_pin.dp.candidates import candidate_count, candidate_ends, cost_to_come, near
from jdt_pin.dp.discretisation import discretise
from jdt_pin.dp.driver import SAME_OBJECTIVE
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.results.result import load_result


def test_cost_to_come_equals_brute_force_on_a_lattice():
    """Every control sequence of a lattice where each landing is a node; the stage cost at the later node."""
    problem = _planar4_lattice()
    grid = problem.grid("lattice")
    lattice = discretise(problem, grid)
    rmap = problem.redundancy
    table = DynamicsTable(rmap, problem.q0, [[a[0], a[-1]] for a in lattice.position_axes], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    N, dt, times = lattice.n_steps, lattice.dt, lattice.times
    controls = [np.array(c) for c in lattice.controls]
    node_cost = _r2_node_cost(problem, table, times, dt)  # P dt at the state (x, w) of time t_k, acceleration a

    brute = {}
    for seq in itertools.product(controls, repeat=N - 1):
        x, w, total = lattice.positions[lattice.start].copy(), np.zeros(2), 0.0
        for k in range(N):
            a = seq[k] if k < N - 1 else -w / dt
            if k == N - 1 and np.any(np.abs(a) > controls[-1][0] + 1e-9):  # the stop beyond the control bound
                total = np.inf
                break
            x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
            cost = node_cost(k + 1, x, w, a) if _inside(x, lattice.position_axes) and _inside(
                w, lattice.velocity_axes) else None
            if cost is None:
                total = np.inf
                break
            total += cost
        if np.isfinite(total):
            end = int(np.argmin(np.abs(lattice.positions - x).sum(axis=1)))
            brute[end] = min(brute.get(end, np.inf), total)
    assert len(brute) > 3
    C = cost_to_come(problem, lattice, NDBackend(problem, lattice), table)
    for end, value in brute.items():
        assert C[end] == pytest.approx(value, rel=1e-9)
    assert np.all(np.isinf(np.delete(C, list(brute))))  # and nothing else is reached


def test_candidate_ends_are_the_local_minima_of_the_cost_to_come(monkeypatch):
    from jdt_pin.dp import candidates

    problem = _planar4_lattice()
    lattice = discretise(problem, problem.grid("lattice"))
    counts = [len(a) for a in lattice.position_axes]
    J = np.full(counts, 9.0)
    J[1, 1], J[6, 2], J[7, 7], J[8, 0] = 3.0, 1.0, 2.0, np.inf  # three minima, the lowest first
    J[0, 8] = 0.5  # lowest of all, but not where the arm may rest
    land = np.ones(len(lattice.positions), dtype=bool)
    land[np.ravel_multi_index((0, 8), counts)] = False
    monkeypatch.setattr(candidates, "cost_to_come", lambda *args: J.reshape(-1).copy())
    ends, values = candidate_ends(problem, lattice, None, None, land, 2)
    np.testing.assert_array_equal(values, [1.0, 2.0])
    np.testing.assert_allclose(ends, lattice.positions[[np.ravel_multi_index(ij, counts) for ij in ((6, 2), (7, 7))]])
    assert near(lattice, ends[0]).sum() == 9  # a 3 x 3 block of position nodes around the end


def test_a_solve_polishes_other_ends_and_returns_the_best(tmp_path):
    problem = load_problem("planar4")
    own = solve(problem, candidates=0, seeds=())
    more = solve(problem, candidates=2, seeds=())
    assert own.ok and more.ok
    assert own.meta.candidates is None
    rows = more.meta.candidates["ends"]
    assert more.meta.candidates["count"] == 2 and 1 <= len(rows) <= 2
    assert more.objective <= own.objective * (1 + 1e-12)
    chosen = more.meta.candidates["chosen"]
    objectives = [row["objective"] for row in rows if row["status"] == "ok"]
    for row in rows:  # a polish that reached an optimum found before names that optimum's end
        assert row["joined"] is None or len(row["joined"]) == problem.redundancy.r
    if chosen is None:  # the DP's own end, not beaten by any candidate
        assert more.objective == pytest.approx(own.objective, rel=1e-12)
        assert all(o >= own.objective * (1 - SAME_OBJECTIVE) for o in objectives)
    else:
        assert more.objective == pytest.approx(rows[chosen]["objective"], rel=1e-12)
        assert more.objective == min(objectives) < own.objective * (1 - SAME_OBJECTIVE)
    assert "other ends: " in more.summary()
    assert load_result(more.save(tmp_path / "r.npz")).meta.candidates == more.meta.candidates  # the file keeps it
    assert candidate_count(problem, None) == 3 and candidate_count(load_problem("planar3"), None) == 0
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ArgumentError, match="candidates must be a non-negative integer"):
            solve(problem, candidates=bad)


def test_another_end_beats_the_dps_own_on_a_random_planar_arm_problem(tmp_path):
    """On a random 4R arm the DP's own end polishes into a worse basin than another end.

    The arm is ``scripts/bench_local.py --family r2`` seed 1, case 1, P1: the end restricted to the
    cost-to-come's second-lowest minimum polishes 4.3 % lower (24132 against 25220).
    """
    lengths = [0.6527132885373732, 0.46355274202439467, 0.7798959676219347, 0.6282545619319194]
    masses = [9.252939380762388, 8.538660110683944, 6.312267487774061, 10.673205056421992]
    q0 = [0.8302294288394978, -1.0152305030922035, 0.12227401107167579, -0.8503687216786904]
    end, duration = [1.5165207039860336, 0.47787901832681434], 0.609785108586449
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "disturbance")
    own = solve(problem, "auto", candidates=0, seeds=())
    more = solve(problem, "auto", candidates=2, seeds=())
    assert own.ok and more.ok
    assert more.meta.candidates["chosen"] == 1
    assert more.objective < 0.99 * own.objective


def test_the_polish_reaches_the_grids_position_bound_beyond_the_last_node(tmp_path):
    """The knot table spans the grid's position range, not just the DP's nodes.

    The nodes are aligned with the start, so the last one can lie up to a step inside the range. On
    this random 4R arm (``scripts/bench_local.py --family r2`` seed 1, case 8, P2) the optimum holds
    joint4 at its bound π; with the table ending at the last node (3.079 rad) the polish stopped
    there, 4 % above it (24.228 against 23.259).
    """
    lengths = [0.49637418046321036, 0.6651576468724227, 0.6636595961022824, 0.7793997918891489]
    masses = [5.811375324040435, 8.756780879691183, 4.039073800978377, 5.533507781465587]
    q0 = [0.27214618940453184, -1.1697718921860085, -1.0569281778467992, 1.304318738135012]
    end, duration = [0.896557429179166, -0.5586717724561209], 1.917343865253631
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque")
    grid = problem.grid("auto")
    last_node = discretise(problem, grid).position_axes[1][-1]
    upper = grid.position_bounds(["joint4"])[0][1]
    assert upper - last_node > 0.05  # the case: the range ends well past the last node
    result = solve(problem, grid, candidates=0, seeds=())
    assert result.ok and result.meta.polish.accepted, result.meta.polish.reason
    joint4 = problem.robot.coordinates(result.q)[:, 3]
    assert joint4.max() > last_node + 0.9 * (upper - last_node)
    assert joint4.max() <= upper + 1e-9
