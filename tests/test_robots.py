"""Beyond the paper's arm: the robot problem files, real arms with gravity, and bring-your-own-robot checks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import ROBOTS, write_urdf

import jdt_pin
from jdt_pin import CartesianPath, EndEffectorTask, ProblemError, TaskError, build_problem, load_problem, solve
from jdt_pin.analysis.check import check_problem
from jdt_pin.app.cli import main
from jdt_pin.problem.file import problem_from_dict, tomllib


@pytest.mark.parametrize("name", ["planar3", "planar3_stop", "planar4", "panda", "xarm7"])
def test_robot_problem_loads_and_checks(name, capsys):
    problem = load_problem(ROBOTS / f"{name}.toml")
    assert problem.redundancy.r == problem.robot.nv - problem.task.dim
    preset = "coarse" if "coarse" in problem.grids else "default"
    lines, good = check_problem(problem, preset)
    assert good, "\n".join(lines)
    assert any(line.strip().startswith("needs about") and "MiB beyond the running process" in line for line in lines)
    assert any(line.strip().startswith("measured on this machine: a solve") for line in lines)


@pytest.mark.parametrize("name", ["panda", "xarm7"])
def test_arm_with_gravity_tracks_the_pose_task_on_one_branch(name):
    problem = load_problem(ROBOTS / f"{name}.toml")
    result = solve(problem, "coarse")
    assert result.ok, result.reason
    robot, task = problem.robot, problem.task
    for t, q in zip(result.t, result.q):
        ref = task.reference(t)
        M = robot.frame_placement(q)
        assert np.linalg.norm(M.translation - ref.position) < 1e-6
        assert np.linalg.norm(pin.log3(M.rotation @ ref.rotation.T)) < 1e-6
    # one continuous IK branch: no joint steps further in a stage than its speed limit allows (a jump to another
    # branch moves joints by a large part of a turn)
    steps = np.abs(np.diff(robot.coordinates(result.q), axis=0))
    assert np.all(steps <= robot.velocity_limits() * np.diff(result.t)[:, None] * (1 + 1e-6)), steps.max(axis=0)
    np.testing.assert_allclose(result.qd[-1], 0.0, atol=1e-9)
    # gravity acts: it is most of the disturbance torque of these slow motions
    assert result.meta.gravity_share > 0.5
    assert result.tau_g is not None and np.abs(result.tau_g).max() > 1.0


def _panda_spec():
    return tomllib.loads((ROBOTS / "panda.toml").read_text())


def test_check_reports_a_path_out_of_reach(tmp_path, capsys):
    text = (ROBOTS / "panda.toml").read_text().replace("offset = [0.0, 0.4, 0.0]", "offset = [0.0, 2.5, 0.0]")
    path = tmp_path / "far.toml"
    path.write_text(text)
    assert main(["check", str(path), "--preset", "coarse"]) == 1
    out = capsys.readouterr().out
    assert "PROBLEM" in out and "check: problems found" in out


def test_initial_configuration_beyond_joint_limits(tmp_path):
    spec = _panda_spec()
    spec["initial"]["joints"]["panda_joint4"] = 0.5  # limits [-3.07, -0.07]
    with pytest.raises(ProblemError, match="outside the joint limits of \\['panda_joint4'\\]"):
        problem_from_dict(spec, base_dir=ROBOTS)


def test_wrong_number_of_independent_joints_names_the_fix():
    spec = _panda_spec()
    spec["redundancy"]["independent_joints"] = ["panda_joint3", "panda_joint5"]
    with pytest.raises(jdt_pin.RedundancyError, match="n - m = 7 - 6 = 1: name exactly 1"):
        problem_from_dict(spec, base_dir=ROBOTS)


def test_frame_fixed_to_the_base_is_refused():
    robot = jdt_pin.load_robot("panda", "panda_link0", locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    start = robot.frame_placement(robot.configuration(np.zeros(7)))
    path = CartesianPath.line(start.translation, start.translation + 0.1, 1.0)
    with pytest.raises(TaskError, match="'panda_link0' is fixed to the base"):
        EndEffectorTask(robot, path)


def test_missing_meshes_do_not_stop_a_solve_and_the_viewer_warns(tmp_path):
    visual = '<visual><geometry><mesh filename="package://nowhere/meshes/link.stl"/></geometry></visual>'
    inertial = ('<inertial><origin xyz="0.1 0 0"/><mass value="1.0"/>'
                '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>')
    urdf = write_urdf(tmp_path / "meshy.urdf", [("revolute", "0 0 1", "0 0 0"), ("revolute", "0 0 1", "0.5 0 0"),
                                                ("revolute", "0 0 1", "0.4 0 0")],
                      inertials=[inertial + visual] * 3)
    robot = jdt_pin.load_robot(urdf, "tip", gravity=False)
    q0 = robot.configuration(np.array([0.0, 0.6, 0.6]))
    start = robot.frame_placement(q0).translation[:2]
    task = EndEffectorTask(robot, CartesianPath.line(start, start + [-0.1, 0.1], 1.0))
    grid = {"dt": 0.1, "knot_position_step": 0.1, "knot_dt": 0.1,
            "j2": {"position": [-0.4, 1.6, 0.05], "velocity": [-2.0, 2.0, 0.2], "control": [-20.0, 20.0, 2.0]}}
    problem = build_problem(task, ["j2"], q0, control_type="acceleration", grids={"g": grid})
    result = solve(problem, "g")
    assert result.ok
    from jdt_pin.analysis.check import check_problem

    lines, good = check_problem(problem, "g")
    assert good and any(line.startswith("WARNING (viewer only; a solve needs no meshes)") for line in lines)
    from jdt_pin.viz.viewer import visual_model, write_html

    with pytest.warns(UserWarning, match="visual meshes of .* cannot be loaded .*package:// URIs are looked up"):
        assert visual_model(robot) is None
    with pytest.warns(UserWarning, match="drawing a sphere at every joint instead"):
        html = write_html([result], tmp_path / "anim.html")
    assert "MeshCat.Viewer" in html.read_text()


def test_check_warns_when_an_r2_grid_cannot_change_speed_by_a_velocity_step():
    """planar4: a_max dt = 20 rad/s^2 x 0.05 s = 1 rad/s; a 2 rad/s velocity step is warned about, 0.5 is not."""
    from dataclasses import replace

    problem = load_problem(ROBOTS / "planar4.toml")
    base = problem.grids["coarse"]

    def with_velocity_step(step):
        joints = {name: replace(g, velocity=replace(g.velocity, lower=-2 * step, upper=2 * step, step=step))
                  for name, g in base.joints.items()}
        return replace(problem, grids={"g": replace(base, dt=0.05, joints=joints)})

    lines, _ = check_problem(with_velocity_step(2.0), "g")
    warned = [line for line in lines if "less than the velocity step" in line]
    assert len(warned) == 2 and "joint3: the largest acceleration changes its speed by 1 per time step" in warned[0]
    lines, _ = check_problem(with_velocity_step(0.5), "g")
    assert not any("less than the velocity step" in line for line in lines)
