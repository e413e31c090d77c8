"""Problem files (bad input -> clear errors), results files (round trip, atomic) and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import base_toml, write_toml

import jdt_pin.results.result as result_module
from jdt_pin import CriterionError, JointNotFoundError, ProblemError, ResultFileError, load_problem, load_result
from jdt_pin.app.cli import main


def test_malformed_toml_names_the_problem(tmp_path):
    path = write_toml(tmp_path, "name = 'x'\n[robot\nurdf = 1\n")
    with pytest.raises(ProblemError, match="malformed TOML"):
        load_problem(path)


@pytest.mark.parametrize(
    "grid_line, match",
    [
        ("joint3 = { position = [1.5, -1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-10.0, 10.0, 0.5] }",
         r"grid.tiny.joint3.position: lower \(1.5\) must be below upper"),
        ("joint3 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, -0.1], control = [-10.0, 10.0, 0.5] }",
         "grid.tiny.joint3.velocity: step must be positive"),
        ("joint3 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1] }", r"missing key\(s\) \['control'\]"),
        ("joint3 = { position = [-1.5, 1.5], velocity = [-3.0, 3.0, 0.1], control = [-10.0, 10.0, 0.5] }",
         r"position must be \[lower, upper, step\]"),
        ("joint2 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-10.0, 10.0, 0.5] }",
         r"unknown key\(s\) \['joint2'\]"),
        ("joint3 = { position = [0.6, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-10.0, 10.0, 0.5] }",
         "does not contain the initial coordinate"),
    ],
)
def test_bad_grids(tmp_path, grid_line, match):
    with pytest.raises(ProblemError, match=match):
        load_problem(write_toml(tmp_path, base_toml(grid_line)))


def test_initial_configuration_off_the_path(tmp_path):
    text = base_toml().replace('waypoints = ["initial", [1.36, 1.32]]', "waypoints = [[1.8, 0.9], [1.36, 1.32]]")
    with pytest.raises(ProblemError, match="off the task path at t = 0"):
        load_problem(write_toml(tmp_path, text))


def test_unknown_choices_are_listed(tmp_path):
    with pytest.raises(CriterionError, match="unknown criterion 'jerk'.*'disturbance', 'torque'"):
        load_problem(write_toml(tmp_path, base_toml(extra='[optimisation]\ncriterion = "jerk"')))
    with pytest.raises(ProblemError, match="unknown control type 'velocity'.*'torque', 'acceleration'"):
        load_problem(write_toml(tmp_path, base_toml(extra='[optimisation]\ncontrol = "velocity"')))
    with pytest.raises(JointNotFoundError, match="unknown joint 'joint9'"):
        load_problem(write_toml(tmp_path, base_toml().replace('independent_joints = ["joint3"]', 'independent_joints = ["joint9"]')))
    with pytest.raises(ProblemError, match=r"\[task\]: unknown key\(s\) \['speed'\]"):
        load_problem(write_toml(tmp_path, base_toml().replace("duration = 1.01", "duration = 1.01\nspeed = 2")))
    problem = load_problem(write_toml(tmp_path, base_toml()))
    with pytest.raises(ProblemError, match="unknown grid preset 'paper'.*'tiny'"):
        problem.grid("paper")


def test_result_round_trip_and_csv(tmp_path, coarse_results):
    res = coarse_results["disturbance"]
    path = res.save(tmp_path / "out.npz")
    back = load_result(path)
    for key in result_module.ARRAY_KEYS:
        np.testing.assert_array_equal(getattr(back, key), getattr(res, key), err_msg=key)
    assert back.joint_names == res.joint_names and back.independent_joints == ("joint3",)
    assert back.meta.to_dict() == json.loads(json.dumps(res.meta.to_dict()))
    assert back.meta == res.meta and back.meta.robot.urdf_xml == res.meta.robot.urdf_xml
    assert back.meta.status == "ok" and back.meta.version
    csv = back.to_csv(tmp_path / "out.csv")
    header = csv.read_text().splitlines()[0].split(",")
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (len(res.t), len(header))
    np.testing.assert_allclose(data[:, header.index("P1")], res.P1, rtol=1e-11)


def test_interrupted_save_leaves_no_file(tmp_path, monkeypatch, coarse_results):
    res = coarse_results["disturbance"]
    target = tmp_path / "keep.npz"

    def explode(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(result_module.np, "savez_compressed", explode)
    with pytest.raises(KeyboardInterrupt):
        res.save(target)
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_load_result_errors(tmp_path):
    with pytest.raises(ResultFileError, match="does not exist"):
        load_result(tmp_path / "nothing.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=np.zeros(2))
    with pytest.raises(ResultFileError, match="missing"):
        load_result(bad)


def test_cli_solve_info_export(tmp_path, capsys):
    problem_path = write_toml(tmp_path, base_toml())
    out = tmp_path / "res.npz"
    assert main(["solve", str(problem_path), "--preset", "tiny", "--criterion", "torque", "-o", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "status: ok" in text and "criterion: torque" in text and str(out) in text
    assert main(["info", str(out)]) == 0
    assert "objective (Pinocchio re-evaluation)" in capsys.readouterr().out
    assert main(["export", str(out), "--csv"]) == 0
    assert (tmp_path / "res.csv").exists()


def test_cli_solve_infeasible_exits_nonzero(tmp_path, capsys):
    line = "joint3 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-0.05, 0.05, 0.01] }"
    path = write_toml(tmp_path, base_toml(line))
    assert main(["solve", str(path), "--preset", "tiny", "-o", str(tmp_path / "x.npz"), "--quiet"]) == 1
    assert "infeasible" in capsys.readouterr().err
    assert load_result(tmp_path / "x.npz").status == "infeasible"


def test_cli_bad_preset_is_reported_before_work(tmp_path, capsys):
    path = write_toml(tmp_path, base_toml())
    assert main(["solve", str(path), "--preset", "huge", "--quiet"]) == 2
    assert "unknown grid preset 'huge'" in capsys.readouterr().err
