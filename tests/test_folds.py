"""The driver's retries: the DP's motion against its prediction (folds closed, positions refined), the polish's gain."""

from __future__ import annotations

import numpy as np
from conftest import coarse_basin_arm, curved_values_arm, fold_landing_arm, limit_riding_arm

from jdt_pin import solve
from jdt_pin.dp.driver import POLISH_GAIN, RETRY
from jdt_pin.dp.polish import polish
from jdt_pin.dp.seeds import seed_motion
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.results.evaluate import evaluate_motion, problem_meta


def test_a_motion_that_misses_its_prediction_at_a_fold_is_solved_again_with_the_fold_closed(tmp_path):
    problem = fold_landing_arm(tmp_path, "torque")
    grid = problem.grid("auto")
    result = solve(problem, grid, polish=False)
    retry = result.meta.retry
    assert retry is not None and retry["kind"] == "close_folds" and retry["chosen"] == "second"
    # the open solve's motion cost far more than its prediction; the closed one's agrees with its own
    assert retry["first"]["objective"] > RETRY * retry["first"]["objective_dp"]
    assert abs(result.objective / result.meta.objective_dp - 1.0) < 0.01
    assert result.ok and result.objective < retry["first"]["objective"]
    # an independent local optimum of the same discretised problem: the SQP polish from a local scheme's motion
    rmap = problem.redundancy
    N, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    ranges = [[grid.joints[n].position.lower, grid.joints[n].position.upper] for n in rmap.independent_joints]
    table = DynamicsTable(rmap, problem.q0, ranges, problem.task.duration, grid.knot_position_step, grid.knot_dt)
    x, w, a = seed_motion(problem, times, "local_disturbance")
    start = evaluate_motion(problem, times, x, w, a, problem_meta(problem, "local-start"))
    local = polish(problem, start, grid, table)
    assert local.ok
    assert result.objective < 1.005 * local.objective  # the DP alone, within 0.5 % of it
    polished = solve(problem, grid)
    assert polished.ok and polished.objective <= local.objective * (1 + 1e-6)


def test_a_motion_far_below_its_prediction_is_solved_again_on_finer_positions(tmp_path):
    problem = curved_values_arm(tmp_path, "disturbance")
    grid = problem.grid("auto")
    result = solve(problem, "auto")
    retry = result.meta.retry
    assert retry is not None and retry["kind"] == "finer_positions"
    first, second = retry["first"], retry["second"]
    assert RETRY * first["objective_before"] < first["objective_dp"]
    # on the finer lattice the prediction comes closer to the motion, and the polish ends lower
    assert second["objective_dp"] / second["objective_before"] < first["objective_dp"] / first["objective_before"]
    assert retry["chosen"] == "second" and result.objective == second["objective"] < first["objective"]
    step = grid.joints["joint3"].position.step
    assert result.meta.grid["joints"]["joint3"]["position"][2] == step / 2  # the grid of the motion returned
    assert result.meta.preset.startswith("auto") and result.ok  # the preset asked for
    assert "retry: the DP's motion" in result.summary() and "position step halved" in result.summary()
    from jdt_pin.results.result import load_result

    assert load_result(result.save(tmp_path / "retried.npz")).meta.retry == retry  # kept in the results file


def test_where_closing_the_folds_does_not_help_a_missed_prediction_the_positions_are_refined(tmp_path):
    """A shoulder riding its limit: the lattice's prediction is 40 % below its own motion, not for a fold."""
    from jdt_pin.analysis.local import start_motion
    from jdt_pin.dp import driver
    from jdt_pin.dp.discretisation import discretise

    problem = limit_riding_arm(tmp_path, "torque")
    grid = problem.grid("auto")
    result = solve(problem, grid, seeds=())
    retry = result.meta.retry
    assert retry["kind"] == "finer_positions" and retry["cause"] == "prediction" and retry["chosen"] == "second"
    first, second, (earlier,) = retry["first"], retry["second"], retry["earlier"]
    assert first["objective_before"] > RETRY * first["objective_dp"]  # the miss that asks for the closed folds
    assert earlier["kind"] == "close_folds" and earlier["objective_before"] >= first["objective_before"]
    assert second["objective_before"] < first["objective_before"]  # the finer lattice's own motion is better
    assert result.ok and result.objective == second["objective"] < first["objective"]
    assert "cells past a fold closed (" in result.summary() and "then with the position step halved" in result.summary()
    assert abs(result.q[-1, 0]) < np.pi - 0.1  # it ends off the limit
    # an independent local optimum on the same samples: the SQP polish from a quintic shoulder move of -0.5 rad
    lattice = discretise(problem, grid)
    table = driver._knot_table(problem, grid, lattice, False, None)
    x0 = problem.redundancy.independent_coordinates(problem.q0)
    start = evaluate_motion(problem, lattice.times, *start_motion(lattice.times, x0, np.array([-0.5])),
                            problem_meta(problem, "local-start"))
    local = polish(problem, start, grid, table)
    assert local.ok and result.objective <= local.objective * (1 + 1e-6)


def test_a_motion_that_keeps_its_prediction_is_not_solved_again():
    from jdt_pin import load_problem

    result = solve(load_problem("planar3"), polish=False)
    assert result.meta.retry is None
    assert abs(result.objective / result.meta.objective_dp - 1.0) < 0.01


def test_a_retry_that_would_not_fit_in_memory_is_skipped_and_the_first_solve_stands(tmp_path):
    from dataclasses import replace

    from jdt_pin.dp.resources import estimate

    problem = curved_values_arm(tmp_path, "disturbance")
    grid = problem.grid("auto")
    joint = grid.joints["joint3"]
    finer = replace(grid, joints={"joint3": replace(joint, position=replace(joint.position,
                                                                            step=joint.position.step / 2))})
    first, second = estimate(problem, grid).total_memory, estimate(problem, finer).total_memory
    assert first < second
    result = solve(problem, grid, polish=False, max_memory=0.5 * (first + second))
    assert result.ok and result.meta.retry["kind"] == "finer_positions" and result.meta.retry["chosen"] == "first"
    assert "max_memory" in result.meta.retry["skipped"] and "retry: not run" in result.summary()


def test_a_motion_the_polish_lowers_much_is_solved_again_on_finer_positions_and_may_change_basin(tmp_path):
    problem = coarse_basin_arm(tmp_path, "torque")
    grid = problem.grid("auto")
    result = solve(problem, grid)
    retry = result.meta.retry
    assert retry is not None and retry["kind"] == "finer_positions" and retry["cause"] == "polish"
    first, second = retry["first"], retry["second"]
    # the prediction alone would not have asked for it; the polish's gain did
    assert first["objective_before"] * RETRY > first["objective_dp"] > first["objective_before"] / RETRY
    assert first["objective"] < (1 - POLISH_GAIN) * first["objective_before"]
    assert retry["chosen"] == "second" and result.ok and result.objective == second["objective"]
    assert result.objective < 0.9 * first["objective"]  # another basin, not the same optimum polished again
    # an independent local optimum: the SQP polish from the minimum-velocity scheme's motion
    rmap = problem.redundancy
    N, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    ranges = [[grid.joints[n].position.lower, grid.joints[n].position.upper] for n in rmap.independent_joints]
    table = DynamicsTable(rmap, problem.q0, ranges, problem.task.duration, grid.knot_position_step, grid.knot_dt)
    start = evaluate_motion(problem, times, *seed_motion(problem, times, "min_velocity"),
                            problem_meta(problem, "local-start"))
    local = polish(problem, start, grid, table)
    assert local.ok and result.objective <= local.objective * 1.005
    assert "the polish took the DP's motion from" in result.summary()
