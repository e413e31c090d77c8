"""Problem files (bad input -> clear errors), results files (round trip, atomic) and the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import PLANAR3_URDF, ROOT, base_toml, write_toml

import jdt_pin.results.result as result_module
from jdt_pin import (
    CriterionError,
    JointNotFoundError,
    ProblemError,
    ResultFileError,
    Status,
    load_problem,
    load_result,
    solve,
)
from jdt_pin.analysis.metrics import comparison_table
from jdt_pin.app.cli import main

DATA = ROOT / "tests" / "data"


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
    with pytest.raises(ProblemError, match=r"criterion must be one of 'disturbance', 'torque', 'peak_disturbance', "
                                          r"'peak_torque', got 'jerk'"):
        load_problem(write_toml(tmp_path, base_toml(extra='[optimisation]\ncriterion = "jerk"')))
    with pytest.raises(CriterionError, match="unknown criterion 'jerk'.*'disturbance', 'torque'"):
        load_problem(write_toml(tmp_path, base_toml())).with_criterion("jerk")
    with pytest.raises(ProblemError, match="control must be one of 'torque', 'acceleration', got 'velocity'"):
        load_problem(write_toml(tmp_path, base_toml(extra='[optimisation]\ncontrol = "velocity"')))
    with pytest.raises(JointNotFoundError, match="unknown joint 'joint9'"):
        text = base_toml().replace('independent_joints = ["joint3"]', 'independent_joints = ["joint9"]')
        load_problem(write_toml(tmp_path, text))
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
    assert header[:4] == ["t", "q_joint1", "q_joint2", "q_joint3"]  # columns named by joints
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
    args = ["solve", str(problem_path), "--preset", "tiny", "--criterion", "torque", "-o", str(out), "--quiet"]
    assert main(args) == 0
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


# ------------------------------------------------- files of earlier versions
LEGACY = {kind: DATA / f"legacy_0.1.0_{kind}.npz" for kind in ("dp", "refined", "baseline")}


def test_result_files_written_by_version_0_1_0_still_load(capsys):
    """Files saved by the previous version (untyped metadata, no URDF text) load with every section typed."""
    dp, refined, baseline = (load_result(LEGACY[k]) for k in ("dp", "refined", "baseline"))
    for result in (dp, refined, baseline):
        assert result.status == Status.OK and result.ok
        assert result.meta.robot.source.endswith("planar3.urdf") and result.meta.robot.urdf_xml is None
        assert result.meta.integral_P1 == pytest.approx(float(np.sum(result.P1[:-1]) * (result.t[1] - result.t[0])))
    assert dp.meta.version == refined.meta.version == "0.1.0"  # the baselines recorded none
    assert dp.meta.discretisation.n_steps == len(dp.t) - 1 and dp.meta.objective_dp > 0
    assert dp.meta.torque_jumps.interior > 0  # the old refine annotated the DP result in place
    assert refined.meta.motion.kind == "cubic_bspline" and len(refined.meta.motion.coefficients) > 4
    assert refined.meta.refinement.jumps_after.interior < 1e-9
    assert baseline.meta.method == "min_velocity" and baseline.meta.discretisation is None
    table = comparison_table({"dp": dp, "refined": refined, "baseline": baseline})
    assert "∫P1 dt along the continuous motion" in table
    assert main(["info", str(LEGACY["dp"])]) == 0
    assert "objective (Pinocchio re-evaluation)" in capsys.readouterr().out


def test_unknown_metadata_keys_survive_a_round_trip(tmp_path, coarse_results):
    res = coarse_results["torque"]
    newer = res.with_meta(extra={"written_by_a_newer_version": {"x": 1}})
    back = load_result(newer.save(tmp_path / "n.npz"))
    assert back.meta.extra == {"written_by_a_newer_version": {"x": 1}}
    assert back.meta.to_dict()["written_by_a_newer_version"] == {"x": 1}


def test_a_result_file_is_self_contained(tmp_path, monkeypatch):
    """Solved with a URDF that is then deleted, the copied result still plots, simulates and animates."""
    folder = tmp_path / "arm"
    folder.mkdir()
    shutil.copy(PLANAR3_URDF, folder / "arm.urdf")
    problem_file = write_toml(folder, base_toml().replace(str(PLANAR3_URDF), "arm.urdf"))
    result = solve(load_problem(problem_file), "tiny")
    assert result.meta.robot.urdf_xml == PLANAR3_URDF.read_text()
    saved = result.save(tmp_path / "r.npz")
    shutil.rmtree(folder)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    copy = Path(shutil.copy(saved, elsewhere / "copied.npz"))
    back = load_result(copy)
    robot = back.robot
    assert robot.joint_names == ("joint1", "joint2", "joint3") and not Path(back.meta.robot.urdf).exists()
    np.testing.assert_allclose(robot.constant_inertia(), result.robot.constant_inertia(), rtol=1e-12)
    monkeypatch.chdir(elsewhere)
    assert main(["plot", str(copy), "--out", "figures"]) == 0
    assert (elsewhere / "figures" / "disturbance_motion.png").exists()
    assert main(["simulate", str(copy)]) == 0
    assert main(["animate", str(copy), "--html", "a.html"]) == 0


def test_atomic_write_cleans_up_and_follows_the_umask(tmp_path):
    import os

    from jdt_pin.files import atomic_write

    target = tmp_path / "keep.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target, "w") as fh:
        fh.write("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["keep.csv"]
    umask = os.umask(0o022)
    try:
        with atomic_write(tmp_path / "new.csv", "w") as fh:
            fh.write("x")
    finally:
        os.umask(umask)
    assert (tmp_path / "new.csv").stat().st_mode & 0o777 == 0o644


def test_segment_durations_from_the_problem_file_time_the_path_and_travel_with_the_result(tmp_path):
    """[task].segment_durations: each waypoint is reached at its time, stored in the result, used by simulate."""
    from jdt_pin.analysis.simulate import _path_error

    def with_task(lines):
        text = base_toml().replace('waypoints = ["initial", [1.36, 1.32]]\nduration = 1.01', lines)
        return write_toml(tmp_path, text)

    waypoints = 'waypoints = ["initial", [1.5, 1.2], [1.36, 1.32]]\nduration = 1.01'
    problem = load_problem(with_task(waypoints + "\nsegment_durations = [0.3, 0.71]"))
    path = problem.task.path
    np.testing.assert_allclose(path.segment_durations, [0.3, 0.71])
    np.testing.assert_allclose(path.reference(0.3).position, [1.5, 1.2], atol=1e-12)
    default_split = load_problem(with_task(waypoints)).task.path  # by length: the first segment is the longer
    assert default_split.segment_durations[0] > 0.7
    with pytest.raises(ProblemError, match=r"\[task\]: segment_durations sum to 0.9 s but the duration is 1.01 s"):
        load_problem(with_task(waypoints + "\nsegment_durations = [0.6, 0.3]"))
    with pytest.raises(ProblemError, match=r"\[task\]: segment_durations must be 2 positive numbers"):
        load_problem(with_task(waypoints + "\nsegment_durations = [1.01]"))
    with pytest.raises(ProblemError, match=r"\[task\].segment_durations\[1\] must be a positive finite number"):
        load_problem(with_task(waypoints + "\nsegment_durations = [1.01, 0]"))
    result = solve(problem, "auto", polish=False)
    assert result.ok, result.reason
    again = load_result(result.save(tmp_path / "r.npz"))
    assert again.meta.task.segment_durations == pytest.approx([0.3, 0.71])
    # the simulation's path error is measured against the same timing: zero along the DP's own motion
    coords = again.robot.coordinates(again.q)
    assert np.max(_path_error(again.robot, again, again.t, coords)) < 1e-6


def test_joint_limits_in_the_problem_file_bound_the_motion_and_travel_with_the_result(tmp_path):
    """[robot].joint_limits: an elbow stop the free optimum crosses is honoured, and a reloaded result keeps it."""
    free = solve(load_problem(write_toml(tmp_path, base_toml(), "free.toml")), "auto", polish=False)
    assert free.ok
    elbow = free.robot.coordinates(free.q)[:, 1]
    stop = float(elbow.max() - 0.05)  # [rad] below the free motion's largest elbow angle
    text = base_toml().replace('gravity = false', 'gravity = false\n'
                               f'joint_limits = {{ joint2 = {{ position = [-3.0, {stop!r}] }}, '
                               'joint3 = { velocity = 2.5 } }')
    problem = load_problem(write_toml(tmp_path, text, "stop.toml"))
    lower, upper = problem.robot.position_limits()
    assert upper[1] == stop and problem.robot.velocity_limits()[2] == 2.5
    assert problem.grid("auto").joints["joint3"].velocity.upper <= 2.5  # the derived grid follows the limit
    result = solve(problem, "auto")
    assert result.ok, result.reason
    assert result.robot.coordinates(result.q)[:, 1].max() <= stop + 1e-9
    again = load_result(result.save(tmp_path / "stop.npz"))
    assert again.meta.robot.joint_limits == {"joint2": {"position": [-3.0, stop]}, "joint3": {"velocity": 2.5}}
    assert again.robot.position_limits()[1][1] == stop
    with pytest.raises(ProblemError, match=r"\[robot\].joint_limits.joint2.position must be a list of 2 finite"):
        load_problem(write_toml(tmp_path, base_toml().replace(
            'gravity = false', 'gravity = false\njoint_limits = { joint2 = { position = 1.0 } }'), "bad.toml"))


@pytest.mark.parametrize("limits", [(-3.0, 1.2), (-0.2, 1.5)])
def test_the_auto_grid_passes_a_joint_limit_that_ends_its_range_by_one_node(tmp_path, limits):
    """One independent joint: past a position limit that ends the range lies one node (infeasible), no more.

    The nodes are anchored at the start (30°); without a node past it, the last one could lie up to a step
    short of the limit, and a motion that rides the stop would be held off it. The solve's position edges
    place the stop inside the cell to that node.
    """
    from jdt_pin.dp.discretisation import discretise, table_bounds
    from jdt_pin.dp.stage import EDGE_BISECTIONS, position_edges, position_ok
    from jdt_pin.dp.table import DynamicsTable

    text = base_toml().replace('gravity = false', 'gravity = false\n'
                               f'joint_limits = {{ joint3 = {{ position = [{limits[0]!r}, {limits[1]!r}] }} }}')
    problem = load_problem(write_toml(tmp_path, text, "limits.toml"))
    grid = problem.grid("auto")
    step = grid.joints["joint3"].position.step
    x = discretise(problem, grid).positions[:, 0]
    start = np.radians(30.0)
    assert np.min(np.abs(x - start)) < 1e-12  # the start is a node
    lower, upper = limits
    ends = [(upper, x.max()), (lower, x.min())] if lower > start - np.pi else [(upper, x.max())]
    for limit, last in ends:
        assert 0.0 < abs(last - limit) <= step + 1e-12  # one node past the limit
    if lower < start - np.pi:
        assert x.min() >= start - np.pi - 1e-12  # a turn around the start ends the range there, not a limit
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    t = problem.task.duration  # the arm reaches both limits' neighbourhoods at T
    order = np.argsort(x)
    ok = position_ok(problem, table.nodes(t, x[order, None]))
    edges = position_edges(problem, table, t, x[order, None], ok)
    for limit, _ in ends:
        inside = -2 if limit == upper else 1  # the last feasible node, and the cell to the node past the limit
        assert ok[inside] and not ok[-1 if limit == upper else 0]
        cell = inside if limit == upper else 0
        boundary = x[order][cell] + step * (edges[cell, 1] if limit == upper else edges[cell, 0])
        inward = step * 0.5**EDGE_BISECTIONS  # the edge lies on the feasible side, within the bisections' precision
        assert (limit - inward - 1e-12 <= boundary <= limit + 1e-12) if limit == upper else (
            limit - 1e-12 <= boundary <= limit + inward + 1e-12)


def test_a_terminal_range_is_reached_anywhere_inside_it(tmp_path):
    """terminal_position = { joint3 = [lower, upper] }: the motion ends in the range (the free optimum ends outside)."""
    free = solve(load_problem(write_toml(tmp_path, base_toml(), "free.toml")), "auto")
    assert free.ok
    end = float(free.robot.coordinates(free.q)[-1, 2])
    lower, upper = end + 0.1, end + 0.3  # [rad] beyond the free end
    extra = f"[optimisation]\nterminal_position = {{ joint3 = [{lower!r}, {upper!r}] }}"
    problem = load_problem(write_toml(tmp_path, base_toml(extra=extra), "range.toml"))
    np.testing.assert_allclose(problem.terminal_position, [0.5 * (lower + upper)])
    np.testing.assert_allclose(problem.terminal_window(problem.grid("auto")), [0.1])
    for polish in (False, True):
        result = solve(problem, "auto", polish=polish)
        assert result.ok, result.reason
        x_end = float(result.robot.coordinates(result.q)[-1, 2])
        assert lower - 1e-6 <= x_end <= upper + 1e-6, (polish, x_end)
    assert result.meta.terminal_halfwidth == pytest.approx([0.1])
    assert result.objective > free.objective  # the range binds
    for bad, message in (("{ joint3 = [0.5, 0.2] }", r"terminal_position.joint3: lower \(0.5\) must be below upper"),
                         ("{ joint2 = [0.1, 0.2] }", r"terminal_position: name every independent joint \('joint3'\)")):
        with pytest.raises(ProblemError, match=message):
            load_problem(write_toml(tmp_path, base_toml(extra=f"[optimisation]\nterminal_position = {bad}"), "b.toml"))


def test_a_spline_task_from_the_problem_file_is_solved_without_stops(tmp_path):
    """[task].passing = "spline": the DP's motion follows the path through its waypoint without stopping."""
    from jdt_pin.analysis.simulate import _path_error

    text = base_toml().replace('waypoints = ["initial", [1.36, 1.32]]\nduration = 1.01',
                               'waypoints = ["initial", [1.6, 1.15], [1.36, 1.32]]\nduration = 1.01\n'
                               'passing = "spline"')
    problem = load_problem(write_toml(tmp_path, text))
    assert problem.task.path.passing == "spline"
    result = solve(problem, "auto")
    assert result.ok, result.reason
    np.testing.assert_allclose(result.x, result.x_des, atol=1e-6)
    k = int(np.argmin(np.abs(result.t - problem.task.path.segment_durations[0])))
    assert np.linalg.norm(problem.task.reference(result.t[k]).velocity) > 0.1  # moving at the waypoint
    again = load_result(result.save(tmp_path / "s.npz"))
    assert again.meta.task.passing == "spline"
    assert np.max(_path_error(again.robot, again, again.t, again.robot.coordinates(again.q))) < 1e-6
    with pytest.raises(ProblemError, match=r"\[task\].passing must be one of 'stop', 'spline'"):
        load_problem(write_toml(tmp_path, text.replace('"spline"', '"smooth"'), "bad.toml"))
