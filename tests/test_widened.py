"""The grid's position range is a discretisation, not a bound: where the DP meets an end of it, it is widened."""

from __future__ import annotations

import math
from dataclasses import replace

from conftest import drawn_arm

from jdt_pin import load_problem, solve
from jdt_pin.dp.discretisation import discretise
from jdt_pin.dp.driver import _knot_table
from jdt_pin.dp.polish import polish
from jdt_pin.dp.seeds import seed_motion
from jdt_pin.results.evaluate import evaluate_motion, problem_meta


def narrow(grid, name, lower, upper):
    """``grid`` with the position range of joint ``name`` set to [lower, upper] (its step kept)."""
    joint = grid.joints[name]
    return replace(grid, joints={**grid.joints, name: replace(joint, position=replace(joint.position, lower=lower,
                                                                                        upper=upper))})


def test_a_range_that_the_reachable_positions_leave_is_widened_to_the_joints_reach(tmp_path):
    """On planar3's range ±π/2 no configuration reaches the path after t = 0.85 s; the wrist's reach goes on."""
    problem = drawn_arm(tmp_path, "drifting", "disturbance")
    auto = problem.grid("auto")
    grid = narrow(auto, "joint3", -math.pi / 2, math.pi / 2)
    result = solve(problem, grid)
    widened = result.meta.widened
    assert widened["cause"] == "no_motion" and widened["chosen"] == "second"
    assert widened["first"]["status"] == "infeasible"
    reach = auto.joints["joint3"].position
    assert widened["range"] == [-math.pi / 2, math.pi / 2]
    assert widened["widened"] == [-math.pi / 2, reach.upper]  # only the end the knots met, to the reach
    assert result.ok and result.objective == widened["second"]["objective"]
    assert "held the DP back" in result.summary()
    # an independent local optimum on the joint's reach: the SQP polish from the local scheme's motion
    lattice = discretise(problem, auto)
    table = _knot_table(problem, auto, lattice, False, None)
    start = evaluate_motion(problem, lattice.times, *seed_motion(problem, lattice.times, "local_disturbance"),
                            problem_meta(problem, "local-start"))
    local = polish(problem, start, auto, table)
    assert local.ok and result.objective <= local.objective * 1.005



def test_a_range_that_leaves_out_the_start_is_widened_to_the_joints_reach(tmp_path):
    """The shoulder starts at 2.79 rad, outside a range of ±π/2: no knot of that range is on the start's branch."""
    problem = drawn_arm(tmp_path, "shoulder_outside_range", "torque")
    grid = narrow(problem.grid("auto"), "joint1", -math.pi / 2, math.pi / 2)
    result = solve(problem, grid)
    report = result.meta.widened
    assert result.ok and report["cause"] == "no_motion" and report["chosen"] == "second"
    assert report["first"]["status"] == "infeasible" and report["widened"][1] > problem.q0[0] > math.pi / 2
    assert result.objective < 103.437 * (1 + 1e-3)  # the best local start of the bench (the same discretisation)

def test_a_range_that_holds_the_motion_is_kept():
    result = solve(load_problem("planar3"), polish=False)
    assert result.meta.widened is None


def test_a_range_that_reaches_the_joints_limits_is_kept(tmp_path):
    """A range already at the joint's reach has no room: nothing is solved again, whatever the DP met."""
    problem = drawn_arm(tmp_path, "drifting", "disturbance")
    result = solve(problem, "auto", polish=False, seeds=())
    assert result.meta.widened is None


def test_a_motion_that_rides_an_end_of_the_range_is_solved_again_on_a_wider_one():
    """planar3's P1 optimum swings the wrist from 0.52 to 1.04 rad: a range ending at 0.9 rad holds it back."""
    problem = load_problem("planar3")
    grid = problem.grid("default")
    result = solve(problem, narrow(grid, "joint3", grid.joints["joint3"].position.lower, 0.9))
    widened = result.meta.widened
    assert widened["cause"] == "motion" and widened["chosen"] == "second"
    assert widened["widened"][1] == problem.grid("auto").joints["joint3"].position.upper
    assert result.ok and result.objective < widened["first"]["objective"]
    assert result.objective <= solve(problem).objective * (1 + 1e-6)  # as low as on the shipped range


def test_the_widened_report_stays_through_the_checks_after_it_and_in_the_results_file(tmp_path):
    """xarm7's ``coarse`` range ±0.6 rad holds its motion; on the wider one the polish gains, and it is retried."""
    from conftest import ROBOTS

    from jdt_pin.results.result import load_result

    result = solve(load_problem(ROBOTS / "xarm7.toml"), "coarse")
    widened = result.meta.widened
    assert widened["cause"] == "motion" and widened["chosen"] == "second"
    assert result.meta.retry is not None  # the finer retry ran on the widened grid, and kept the report
    assert result.meta.grid["joints"]["joint3"]["position"][1] == widened["widened"][1]
    assert result.ok and result.objective <= widened["second"]["objective"] < widened["first"]["objective"]
    assert load_result(result.save(tmp_path / "widened.npz")).meta.widened == widened
