"""Infeasible problems: the reason names the constraint that removed the nodes, and `jdt check` sees it first."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import PLANAR3_URDF, base_toml, write_toml

import jdt_pin
from jdt_pin.app.cli import main

WITH_OPTIMISATION = 'independent_joints = ["joint3"]\n[optimisation]\n'


def _problem(tmp_path, edit=lambda t: t, urdf=None):
    text = edit(base_toml())
    if urdf is not None:
        path = tmp_path / "arm.urdf"
        path.write_text(urdf(PLANAR3_URDF.read_text()))
        text = text.replace(str(PLANAR3_URDF), str(path))
    return write_toml(tmp_path, text)


def _reason(path) -> str:
    result = jdt_pin.solve(jdt_pin.load_problem(path), "tiny", polish=False)
    assert result.status == "infeasible"
    return result.reason


def test_an_unreachable_waypoint_is_an_inverse_kinematics_failure_with_its_time(tmp_path):
    reason = _reason(_problem(tmp_path, lambda t: t.replace("[1.36, 1.32]", "[2.5, 0.5]")))  # 2.55 m > 2.3 m
    assert reason.startswith("no motion within the bounds: inverse kinematics: at t = 0.")
    assert "unreachable waypoint" in reason


def test_a_terminal_position_outside_the_grid_is_named_and_check_refuses_it(tmp_path, capsys):
    path = _problem(tmp_path, lambda t: t.replace('independent_joints = ["joint3"]',
                                                  WITH_OPTIMISATION + "terminal_position = 2.5"))
    assert "terminal position is outside the grid (joint3 = 2.5 outside [-1.496, 1.484])" in _reason(path)
    assert main(["check", str(path), "--preset", "tiny"]) == 1
    assert "PROBLEM: the terminal position joint3 = 2.5 is outside" in capsys.readouterr().out


def test_gravity_beyond_an_effort_limit_at_the_start_is_named_and_check_refuses_it(tmp_path, capsys):
    path = _problem(
        tmp_path,
        lambda t: t.replace("gravity = false", "gravity = [0.0, -9.81, 0.0]").replace(
            'independent_joints = ["joint3"]', WITH_OPTIMISATION + "effort_limits = true"),
        urdf=lambda u: u.replace('velocity="10.0" effort="500.0"', 'velocity="10.0" effort="5.0"', 1))
    reason = _reason(path)
    assert "effort limit of joint 'joint1' (5): at t = 0 s (the start)" in reason
    # the least holding torque over the start's nodes: above the limit, at most the initial configuration's
    needed = float(re.search(r"at rest it needs at least ([0-9.]+) > 5 there", reason).group(1))
    problem = jdt_pin.load_problem(path)
    held = abs(problem.robot.inverse_dynamics(problem.q0, np.zeros(3), np.zeros(3))[0])
    assert 5 < needed <= held + 0.05, (needed, held)
    assert main(["check", str(path), "--preset", "tiny"]) == 1
    out = capsys.readouterr().out
    assert "PROBLEM: at the start (rest, t = 0)" in out and "'joint1'" in out
    assert "note: with the independent joint(s) held at their initial value(s), joint 'joint1' needs" in out


def test_a_position_limit_that_every_configuration_violates_is_named(tmp_path):
    # joint 1 starts at 0, but every configuration reaching the end point has joint 1 >= 0.07 rad
    limit = '<limit lower="-3.14159265" upper="3.14159265" velocity="10.0" effort="500.0"/>'
    tight = '<limit lower="-3.14159265" upper="0.05" velocity="10.0" effort="500.0"/>'
    reason = _reason(_problem(tmp_path, urdf=lambda text: text.replace(limit, tight, 1)))
    assert "position limit of joint 'joint1' [-3.142, 0.05]: at t = " in reason
    assert "every configuration that reaches the path violates it" in reason


def test_a_control_range_too_narrow_to_stop_says_so(tmp_path):
    reason = _reason(_problem(tmp_path, lambda t: t.replace("control = [-10.0, 10.0, 0.5]",
                                                            "control = [-0.01, 0.01, 0.005]")))
    assert "every stage has feasible nodes, but no motion joins the start to rest at T = 1.01 s" in reason
    assert "control [-0.01, 0.01]" in reason


@pytest.mark.parametrize("value", ["-0.01", "0.0"])
def test_a_non_positive_terminal_tolerance_is_refused(tmp_path, value):
    path = _problem(tmp_path, lambda t: t.replace('independent_joints = ["joint3"]', WITH_OPTIMISATION
                                                  + f"terminal_position = 0.5\nterminal_tolerance = {value}"))
    with pytest.raises(jdt_pin.ProblemError, match="terminal_tolerance"):
        jdt_pin.load_problem(path)


def test_check_notes_where_the_held_start_stops_reaching_the_path(tmp_path, capsys):
    path = _problem(tmp_path, lambda t: t.replace("[1.36, 1.32]", "[2.5, 0.5]"))
    main(["check", str(path), "--preset", "tiny"])
    out = capsys.readouterr().out
    assert "note: with the independent joint(s) held at their initial value(s), inverse kinematics fails from t = 0." \
        in out


def test_check_warns_above_two_independent_joints(tmp_path, capsys):
    text = """
name = "panda_position"
[robot]
example_robot_data = "panda"
ee_frame = "panda_hand"
locked_joints = { panda_finger_joint1 = 0.0, panda_finger_joint2 = 0.0 }
[initial]
joints = { panda_joint2 = -0.3, panda_joint4 = -2.2, panda_joint6 = 1.9, panda_joint7 = 0.785 }
[task]
kind = "position"
waypoints = ["initial", { offset = [0.0, 0.2, 0.0] }]
duration = 2.0
[redundancy]
independent_joints = ["panda_joint1", "panda_joint3", "panda_joint5", "panda_joint7"]
"""
    path = write_toml(tmp_path, text)
    code = main(["check", str(path)])
    out = capsys.readouterr().out
    assert "WARNING: r = 4 independent joints" in out and "lock 3 of them" in out
    # which joints: the three most distal locked at their start values, and the independent joint named
    line = next(line for line in out.splitlines() if line.strip().startswith("suggestion:"))
    assert "locked_joints = { panda_joint7 = 0.785, panda_joint6 = 1.9, panda_joint5 = 0 }" in line, line
    chosen = line.split("make '")[1].split("'")[0]
    assert chosen in ("panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4"), line
    assert code in (0, 1)


def test_the_lock_suggestion_keeps_the_best_conditioned_joint_independent(tmp_path):
    """planar4 (r = 2): the suggestion locks joint4 and keeps the best-conditioned joint independent.

    That joint's held start keeps the dependent Jacobian best conditioned along the path: checked against
    every other choice.
    """
    from jdt_pin import load_problem
    from jdt_pin.analysis.check import lock_suggestion
    from jdt_pin.redundancy import RedundancyMap

    problem = load_problem("planar4")
    text = lock_suggestion(problem)
    assert "locked_joints = { joint4 = " in text, text
    chosen = text.split("make '")[1].split("'")[0]
    times = np.linspace(0.0, problem.task.duration, 21)
    x0 = problem.robot.coordinates(problem.q0)

    def worst_sigma(name):
        probe = RedundancyMap(problem.task, ["joint4", name])
        sols = probe.trace(times, np.tile(x0[probe.independent_index], (21, 1)), problem.q0)
        return min(s.sigma_min if s.ok else -np.inf for s in sols)

    sigmas = {name: worst_sigma(name) for name in ("joint1", "joint2", "joint3")}
    assert chosen == max(sigmas, key=sigmas.get), (text, sigmas)
    assert f">= {sigmas[chosen]:.3g}" in text
