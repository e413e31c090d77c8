"""r = 1: the returned motion's end held against the DP's cost-to-come; the DP solved again to a lower valley."""

from __future__ import annotations

import numpy as np
from conftest import other_basin_arm

from jdt_pin import load_problem, solve
from jdt_pin.dp.candidates import other_valley
from jdt_pin.dp.polish import polish
from jdt_pin.dp.seeds import SEEDS, seed_motion
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.results.evaluate import evaluate_motion, problem_meta
from jdt_pin.results.result import load_result

INF = np.inf


def test_an_end_descends_to_its_valley_and_only_a_strictly_lower_valley_is_another():
    x = np.arange(9.0)
    come = np.array([5.0, 4.0, 3.0, 4.0, 6.0, 2.0, 1.0, 2.0, 7.0])
    assert other_valley(come, x, 0.2) == (2, 6)  # from node 0 down to 2; the valley at 6 is lower
    assert other_valley(come, x, 3.6) == (6, None)  # node 4 descends to the lowest valley itself
    assert other_valley(come, x, 7.9) == (6, None)
    # unreachable nodes separate valleys; an end on one is taken to the nearest reachable node
    come = np.array([1.0, 2.0, INF, INF, 3.0, 2.5, 2.7])
    assert other_valley(come, x[:7], 2.9) == (5, 0)
    assert other_valley(come, x[:7], 1.2) == (0, None)
    assert other_valley(np.full(4, INF), x[:4], 1.0) == (None, None)
    # a plateau is one valley: a node level with the end's valley is not lower
    assert other_valley(np.array([2.0, 1.0, 3.0, 1.0, 2.0]), x[:5], 0.0) == (1, None)


def _local_best(problem, grid) -> float:
    """An independent local optimum: the SQP polish from every local start (not from a DP motion), the lowest."""
    rmap = problem.redundancy
    N, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    ranges = [[grid.joints[n].position.lower, grid.joints[n].position.upper] for n in rmap.independent_joints]
    table = DynamicsTable(rmap, problem.q0, ranges, problem.task.duration, grid.knot_position_step, grid.knot_dt)
    objectives = []
    for name in SEEDS:
        start = evaluate_motion(problem, times, *seed_motion(problem, times, name), problem_meta(problem, "start"))
        local = polish(problem, start, grid, table)
        if local.ok:
            objectives.append(local.objective)
    return min(objectives)


def test_a_motion_in_a_worse_basin_than_its_cost_to_come_ranks_lowest_is_solved_again_to_the_other_end(tmp_path):
    problem = other_basin_arm(tmp_path, "disturbance")
    grid = problem.grid("auto")
    own = solve(problem, grid, candidates=0, seeds=())  # the DP's own end only: no check, no seed
    assert own.ok and own.meta.other_end is None
    result = solve(problem, grid, seeds=())  # the check alone (the default seed comes after it: test_seeds.py)
    report = result.meta.other_end
    assert report["chosen"] == "other" and result.ok
    other = report["other"]
    # the cost-to-come ranks the other valley lower than the one the DP's own motion ends in
    assert other["cost_to_come"] < report["valley"]["cost_to_come"]
    assert abs(report["end"] - float(own.q[-1, 2])) < 1e-9 and report["objective"] == own.objective
    assert abs(float(result.q[-1, 2]) - other["end"]) < 0.1 < abs(report["end"] - other["end"])
    assert result.objective == other["objective"] < 0.7 * own.objective
    local = _local_best(problem, grid)
    assert result.objective <= 1.005 * local < 0.7 * own.objective  # the DP and polish: the local optimum's
    assert "other end: the cost-to-come is lower" in result.summary()
    assert load_result(result.save(tmp_path / "other.npz")).meta.other_end == report  # kept in the results file


def test_a_motion_in_the_lowest_valley_of_its_cost_to_come_is_not_solved_again():
    problem = load_problem("planar3")
    result = solve(problem, polish=False)
    report = result.meta.other_end
    assert report is not None and report["other"] is None and report["chosen"] == "own"
    assert abs(report["valley"]["end"] - report["end"]) < 1.0  # the end's own valley, the lowest one
    assert "other_end" in result.meta.timings and "other end" not in result.summary()
