"""The ``jdt`` command line: in-process and as a process; every exit code."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import PLANAR3_TOML, PLANAR3_URDF, TINY_GRID, base_toml, write_toml

from jdt_pin.app.cli import main
from jdt_pin.errors import (
    EXIT_BAD_INPUT,
    EXIT_INFEASIBLE,
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    EXIT_OK,
    InternalError,
)


def test_robot_command_lists_joints_and_constant_inertia(capsys):
    assert main(["robot", str(PLANAR3_URDF), "--ee", "tool", "--no-gravity"]) == 0
    out = capsys.readouterr().out
    assert "joint1" in out and "joint3" in out
    assert "21.6567" in out and "5.32333" in out and "0.416667" in out
    assert "frames (10)" in out


def test_robot_command_reports_bad_frame(capsys):
    assert main(["robot", str(PLANAR3_URDF), "--ee", "hand"]) == 2
    err = capsys.readouterr().err
    assert "unknown frame 'hand'" in err and "'tool'" in err


def test_robot_command_lock_value_must_be_a_number(capsys):
    assert main(["robot", str(PLANAR3_URDF), "--ee", "tool", "--lock", "joint2=abc"]) == 2
    assert "must be a number" in capsys.readouterr().err


# ------------------------------------------------------------- exit codes
def _jdt(*args, cwd=None):
    """Run ``python -m jdt_pin ARGS`` in a subprocess: (exit code, stdout, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "jdt_pin", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)
    return proc.returncode, proc.stdout, proc.stderr


def test_exit_0_done_and_1_infeasible(tmp_path):
    ok = write_toml(tmp_path, base_toml(), "ok.toml")
    code, out, _ = _jdt("solve", ok, "--preset", "tiny", "-o", tmp_path / "ok.npz", "--quiet")
    assert code == EXIT_OK and "status: ok" in out
    line = "joint3 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-0.05, 0.05, 0.01] }"
    bad = write_toml(tmp_path, base_toml(line), "infeasible.toml")
    code, _, err = _jdt("solve", bad, "--preset", "tiny", "-o", tmp_path / "x.npz", "--quiet")
    assert code == EXIT_INFEASIBLE
    assert "infeasible: no motion within the bounds: every stage has feasible nodes" in err and "Traceback" not in err
    # the solve's fallback seeds, as in the API (fallback_seeds)
    assert "no seed (held, local_disturbance, min_velocity) gave a valid motion" in err


@pytest.mark.parametrize("gravity", ["[0.0, 0.0]", '"down"', "[0.0, 0.0, 1e400]"])
def test_exit_2_bad_input_is_one_line_before_any_work(tmp_path, gravity):
    path = write_toml(tmp_path, base_toml().replace("gravity = false", f"gravity = {gravity}"))
    code, out, err = _jdt("solve", path, "--preset", "tiny", "-o", tmp_path / "never.npz")
    assert code == EXIT_BAD_INPUT
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "[robot].gravity must be true, false or [gx, gy, gz]" in err or "gravity must be" in err
    assert "solving" not in err and not (tmp_path / "never.npz").exists()


@pytest.mark.parametrize("old, new, message", [
    ("effort_limits = false", 'effort_limits = "false"', "effort_limits must be true or false"),
    ("control = [-10.0, 10.0, 0.5] }", "control = [-10.0, 10.0, 0.5], ctrl = 1 }", "unknown key(s) ['ctrl']"),
    ('name = "t"', 'name = "../elsewhere/x"', "name must be letters"),
    ("duration = 1.01", "duration = 1e-9", "at least 3 are needed"),
    ("joint1 = 0.0,", "joint1 = nan,", "[initial].joints.joint1 must be a finite number"),
    ('independent_joints = ["joint3"]', "independent_joints = 3", "independent_joints must be a joint name"),
    ("[1.36, 1.32]", "[nan, 1.32]", "[task].waypoints[1] must be a list of 2 or 3 finite numbers [m], got [nan"),
    ("[1.36, 1.32]", '["a", 1.32]', "[task].waypoints[1] must be"),
    ("[task]", '[task]\nkind = "orientation"', "[task].kind must be one of"),
    ("[task]", "[task]\nkind = []", "[task].kind must be one of"),
    ("duration = 1.01", 'duration = 1.01\nscaling = ["quintic"]', "[task].scaling must be one of 'quintic'"),
    ("dt = 0.0505", "dt = 0.0505\nknot_dt = inf", "knot_dt must be a positive finite number"),
    ("dt = 0.0505", "dt = 0.5", "grid.tiny.dt = 0.5 s gives 2 step(s)"),
    ("duration = 1.01", "duration = 1e308", "steps over the 1e+308 s task"),
    ("effort_limits = false", 'terminal_position = ["a"]', "terminal_position must be 'free', 1 number(s)"),
])
def test_values_of_the_wrong_kind_are_refused_in_one_line(tmp_path, old, new, message):
    text = base_toml(extra="[optimisation]\neffort_limits = false")
    assert old in text
    path = write_toml(tmp_path, text.replace(old, new))
    code, _, err = _jdt("check", path, "--preset", "tiny")
    assert code == EXIT_BAD_INPUT, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and message in err, err


@pytest.mark.parametrize("command", [
    ["simulate", "{r}", "--wn", "nan"], ["simulate", "{r}", "--zeta", "inf"], ["simulate", "{r}", "--dt", "inf"],
    ["simulate", "{r}", "--dt", "1e-9"], ["animate", "{r}", "--speed", "0", "--html", "{d}/a.html"],
    ["animate", "{r}", "--loops", "-1", "--html", "{d}/a.html"],
    ["simulate", "{r}", "--wn", "1e308"], ["simulate", "{r}", "--wn", "3000"], ["simulate", "{r}", "--wn", "x"],
    ["animate", "{r}", "--bogus"], ["frobnicate"],
])
def test_numeric_options_are_range_checked_and_usage_errors_are_one_line(coarse_results, tmp_path, command):
    path = coarse_results["disturbance"].save(tmp_path / "r.npz")
    code, _, err = _jdt(*(c.format(r=path, d=tmp_path) for c in command))
    assert code == EXIT_BAD_INPUT, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "a.html").exists()


def test_a_simulation_that_diverges_is_refused_not_saved_as_nan(coarse_results, tmp_path):
    path = coarse_results["disturbance"].save(tmp_path / "r.npz")
    code, _, err = _jdt("simulate", path, "--wn", "600", "-o", tmp_path / "s.npz")  # passes the pole pre-check
    assert code == EXIT_BAD_INPUT, err
    assert "the simulation diverged at t = " in err and "use a smaller dt or a lower wn" in err
    assert not (tmp_path / "s.npz").exists()


def test_solve_output_suffix(tmp_path):
    path = write_toml(tmp_path, base_toml())
    code, _, err = _jdt("solve", path, "--preset", "tiny", "--quiet", "-o", tmp_path / "a.txt")
    assert code == EXIT_BAD_INPUT and "must end in .npz" in err
    code, out, err = _jdt("solve", path, "--preset", "tiny", "--quiet", "-o", tmp_path / "plain")
    assert code == EXIT_OK and (tmp_path / "plain.npz").is_file(), err


def test_a_closed_stdout_ends_quietly():
    """`jdt robot ... | head -1`: the reader goes away; no BrokenPipeError traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "jdt_pin.app.cli", "robot", str(PLANAR3_URDF), "--ee", "tool"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # before it writes anything
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


def test_exit_3_internal_error_shows_the_traceback(monkeypatch, capsys, tmp_path):
    import jdt_pin.dp.driver as driver

    def broken(*args, **kwargs):
        raise IndexError("planted bug")

    monkeypatch.setattr(driver, "discretise", broken)
    path = write_toml(tmp_path, base_toml())
    args = ["solve", str(path), "--preset", "tiny", "--quiet", "-o", str(tmp_path / "x.npz")]
    assert main(args) == EXIT_INTERNAL_ERROR
    err = capsys.readouterr().err
    assert "Traceback" in err and "planted bug" in err and "internal error" in err
    monkeypatch.setattr(driver, "discretise", lambda *a, **k: (_ for _ in ()).throw(InternalError("inconsistent")))
    assert main(args) == EXIT_INTERNAL_ERROR


def test_exit_130_when_interrupted(monkeypatch, capsys, tmp_path):
    import jdt_pin.dp.driver as driver

    def interrupted(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:  # as numba reports Ctrl-C inside a kernel
            raise SystemError("CPUDispatcher returned a result with an exception set") from exc

    monkeypatch.setattr(driver, "discretise", interrupted)
    path = write_toml(tmp_path, base_toml())
    assert main(["solve", str(path), "--preset", "tiny", "--quiet", "-o", str(tmp_path / "x.npz")]) == EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err


# ---------------------------------------------------- shipped problems, study
def test_shipped_problem_by_name(capsys):
    from jdt_pin import load_problem
    from jdt_pin.problem import shipped_problems

    assert set(shipped_problems()) == {"planar3", "planar3_pillar", "planar3_post", "planar3_stop", "planar4", "panda",
                                       "panda_ball", "xarm7"}
    problem = load_problem("planar3")
    assert problem.name == "planar3" and problem.source.endswith("planar3.toml")
    assert main(["check", "nonesuch", "--preset", "default"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "not a shipped problem" in err and "'planar3'" in err


def test_study_command_writes_table_figures_and_results(tmp_path, capsys):
    path = write_toml(tmp_path, base_toml())
    out = tmp_path / "study"
    assert main(["study", str(path), "--preset", "tiny", "--out", str(out), "--quiet", "--no-html",
                 "--docs", str(tmp_path / "docs")]) == EXIT_OK
    text = capsys.readouterr().out
    assert "| ∫P1 dt [N²m²s] |" in text and "min P2 (torque)" in text
    written = {p.name for p in out.iterdir()}
    assert {"disturbance_tiny.npz", "torque_tiny.npz", "P1_overlay.png", "joints.png"} <= written
    assert (tmp_path / "docs" / "t_table.md").read_text().startswith("| |")


def test_study_of_an_infeasible_problem_exits_1(tmp_path, capsys):
    line = "joint3 = { position = [-1.5, 1.5, 0.02], velocity = [-3.0, 3.0, 0.1], control = [-0.05, 0.05, 0.01] }"
    path = write_toml(tmp_path, base_toml(line))
    assert main(["study", str(path), "--preset", "tiny", "--out", str(tmp_path / "s"), "--quiet"]) == EXIT_INFEASIBLE
    assert "disturbance: infeasible" in capsys.readouterr().err
    assert (tmp_path / "s" / "disturbance_tiny.npz").exists()  # the result is saved with its status


def test_the_installed_jdt_command_runs():
    from pathlib import Path

    script = Path(sys.executable).parent / "jdt"
    if not script.exists():
        pytest.skip("no jdt console script beside this Python (jdt_pin not pip-installed)")
    proc = subprocess.run([str(script), "robot", str(PLANAR3_URDF), "--ee", "tool"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == EXIT_OK, proc.stderr
    assert "joint3" in proc.stdout


def test_every_reader_refuses_a_malformed_results_file_in_one_line(coarse_results, tmp_path, capsys):
    import numpy as np

    good = coarse_results["disturbance"].save(tmp_path / "good.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "truncated.npz").write_bytes(good.read_bytes()[:3000])
    (tmp_path / "text.npz").write_text(base_toml())
    data = dict(np.load(good))
    data["meta"] = np.array("[1, 2]")
    np.savez(tmp_path / "badmeta.npz", **data)
    readers = [["info"], ["export", "--csv", str(tmp_path / "x.csv")], ["plot"], ["simulate"], ["compare"],
               ["animate", "--html", str(tmp_path / "x.html")]]
    for name in ("empty", "truncated", "text", "badmeta"):
        path = str(tmp_path / f"{name}.npz")
        for reader in readers:
            assert main([reader[0], path, *reader[1:]]) == EXIT_BAD_INPUT, (name, reader)
            err = capsys.readouterr().err
            assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
            assert f"{name}.npz" in err and ("not a jdt_pin results file" in err or "metadata" in err), err
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.html").exists()


def test_an_output_never_destroys_an_input_and_is_checked_before_work(coarse_results, tmp_path, capsys):
    good = coarse_results["disturbance"].save(tmp_path / "b.npz")
    before = good.read_bytes()
    (tmp_path / "link.npz").symlink_to(good)
    refused = [
        ["export", str(good), "--csv", str(good)],  # a CSV named .npz
        ["simulate", str(good), "-o", str(good)],  # the input itself
        ["simulate", str(tmp_path / "link.npz"), "-o", str(good)],  # the input through a link
        ["animate", str(good), "--html", str(good)],
        ["export", str(good), "--csv", str(good / "x.csv")],  # a file on the way
        ["export", str(good), "--csv", "/proc/x.csv"],  # a folder where nothing can be created
        ["export", str(good), "--csv", str(tmp_path / "a\x00b.csv")],
        ["solve", PLANAR3_TOML.as_posix(), "--preset", "default", "-o", PLANAR3_TOML.as_posix(), "--quiet"],
    ]
    for args in refused:
        assert main(args) == EXIT_BAD_INPUT, args
        err = capsys.readouterr().err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert good.read_bytes() == before
    assert main(["export", str(good), "--csv", str(tmp_path / "ok.csv")]) == 0
    assert (tmp_path / "ok.csv").exists()


def test_readers_of_an_infeasible_result_say_so(tmp_path, capsys):
    infeasible = write_toml(tmp_path, base_toml(TINY_GRID.replace("control = [-10.0, 10.0, 0.5]",
                                                                  "control = [-0.01, 0.01, 0.005]")))
    out = tmp_path / "inf.npz"
    assert main(["solve", str(infeasible), "--preset", "tiny", "-o", str(out), "--quiet"]) == EXIT_INFEASIBLE
    capsys.readouterr()
    for args in (["export", str(out), "--csv", str(tmp_path / "x.csv")], ["plot", str(out)],
                 ["animate", str(out), "--html", str(tmp_path / "x.html")]):
        assert main(args) == EXIT_INFEASIBLE, args
        err = capsys.readouterr().err
        assert "is an infeasible result" in err and "Traceback" not in err, err
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.html").exists()
    assert main(["compare", str(out), str(out)]) == EXIT_BAD_INPUT  # the same file twice
    assert "same file" in capsys.readouterr().err


def test_compare_keeps_one_column_per_file(coarse_results, tmp_path, capsys):
    for run in ("run1", "run2"):
        (tmp_path / run).mkdir()
        coarse_results["disturbance"].save(tmp_path / run / "res.npz")
    assert main(["compare", str(tmp_path / "run1" / "res.npz"), str(tmp_path / "run2" / "res.npz"),
                 "--figure", str(tmp_path / "c.png")]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "run1/res" in header and "run2/res" in header


@pytest.mark.parametrize("encode, message", [
    (lambda text: text.encode("utf-16"), "is UTF-16 text: problem files are UTF-8"),
    (lambda text: text.replace('name = "t"', 'name = ' + "[" * 100_000 + "]" * 100_000).encode(), "nested too deeply"),
    (lambda text: text.encode("latin-1").replace(b'"t"', b'"\xe9"'), "is not UTF-8 text"),
])
def test_unreadable_problem_text_is_refused_in_one_line(tmp_path, encode, message):
    path = tmp_path / "p.toml"
    path.write_bytes(encode(base_toml()))
    code, _, err = _jdt("check", path, "--preset", "tiny")
    assert code == EXIT_BAD_INPUT and message in err and len(err.strip().splitlines()) == 1, err


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "p.toml"
    path.write_bytes(b"\xef\xbb\xbf" + base_toml().encode())
    code, out, err = _jdt("check", path, "--preset", "tiny")
    assert code == EXIT_OK, err


def test_robots_lists_example_robot_data_with_joints(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    panda = next(line for line in out.splitlines() if line.split()[:1] == ["panda"])
    assert panda.split()[1] == "9" and "2 prismatic, 7 revolute" in panda and "1 mimic joint(s)" in panda


def test_robot_without_ee_suggests_frames_and_shows_mimic_couplings(capsys):
    assert main(["robot", "erd:panda"]) == 0
    out = capsys.readouterr().out
    assert "likely end effectors (frames on the last links): panda_leftfinger, panda_rightfinger" in out
    assert "mimic: panda_finger_joint2 = 1 * panda_finger_joint1 + 0" in out


KINOVA = """
name = "k"
[robot]
example_robot_data = "kinova"
ee_frame = "j2s6s200_end_effector"
[initial]
joints = {{ j2s6s200_joint_1 = {start}, j2s6s200_joint_2 = 3.0, j2s6s200_joint_3 = 1.0, j2s6s200_joint_5 = 2.0 }}
[task]
kind = "position"
waypoints = ["initial", {{ offset = [0.0, 0.1, 0.0] }}]
duration = 1.0
[redundancy]
independent_joints = ["j2s6s200_joint_1", "j2s6s200_joint_4", "j2s6s200_joint_6"]
{grid}
"""


def test_continuous_joints_are_explained_where_their_wrap_matters(tmp_path):
    path = write_toml(tmp_path, KINOVA.format(start=4.2, grid=""))
    code, _, err = _jdt("check", path)
    assert code == EXIT_BAD_INPUT and "write -2.08319 rad, the same configuration" in err, err
    grid = """[grid.g]
dt = 0.1
j2s6s200_joint_1 = { position = [0.0, 3.0, 0.1], velocity = [-1.0, 1.0, 0.1], control = [-5.0, 5.0, 1.0] }
j2s6s200_joint_4 = { position = [-3.0, 3.0, 0.1], velocity = [-1.0, 1.0, 0.1], control = [-5.0, 5.0, 1.0] }
j2s6s200_joint_6 = { position = [-3.0, 3.0, 0.1], velocity = [-1.0, 1.0, 0.1], control = [-5.0, 5.0, 1.0] }
"""
    path = write_toml(tmp_path, KINOVA.format(start=-2.08, grid=grid), name="g.toml")
    code, _, err = _jdt("check", path, "--preset", "g")
    assert code == EXIT_BAD_INPUT and "is a continuous joint: its coordinate is read modulo 2π" in err, err


def test_init_writes_a_starter_problem_that_checks(tmp_path, capsys):
    out = tmp_path / "ur5.toml"
    assert main(["init", "ur5", "--ee", "tool0", "--task", "position", "--by", "0.0", "0.2", "0.0",
                 "-o", str(out)]) == 0
    text = out.read_text()
    assert "wrist_3_joint locked" in text and "wrist_2_joint locked" in text  # r brought from 3 to 1
    assert 'independent_joints = ["wrist_1_joint"]' in text
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    assert "check: OK" in capsys.readouterr().out
    assert main(["init", "ur5", "--ee", "tool0", "--by", "0.0", "0.2", "0.0", "-o", str(out)]) == 2  # no overwrite
    assert "exists; give another -o or --force" in capsys.readouterr().err
    assert main(["init", "erd:panda", "--ee", "panda_hand", "--task", "pose", "--by", "0.0", "0.2", "0.0",
                 "-o", str(tmp_path / "panda.toml")]) == 0
    assert "panda_finger_joint2 mimics panda_finger_joint1: both locked" in (tmp_path / "panda.toml").read_text()
    budget = tmp_path / "budget.toml"
    assert main(["init", "ur5", "--ee", "tool0", "--by", "0.0", "0.2", "0.0", "--budget", "1.0",
                 "-o", str(budget)]) == 0
    text = budget.read_text()
    assert "[grid.default]" in text and "for --budget 1 s: about" in text and "# No [grid]" not in text
    assert main(["init", "ur5", "--ee", "tool0", "--by", "0", "0.2", "0", "--budget", "-1", "-o", str(out)]) == 2


def test_init_on_a_tree_locks_the_joints_that_do_not_move_the_frame(tmp_path, capsys):
    """Baxter: a pose task on the right gripper locks the left arm and the head, never a right-arm joint.

    (Two arms and a head, 15 joints without the grippers' mimic pairs.) A frame carried by too few joints is
    refused in one line; init used to try to lock 'universe' once the chain was used up.
    """
    out = tmp_path / "baxter.toml"
    assert main(["init", "erd:baxter", "--ee", "right_gripper", "--task", "pose", "--by", "0", "0.15", "0",
                 "-o", str(out)]) == 0, capsys.readouterr().err
    text = out.read_text()
    locked = text.split("locked_joints = {")[1].split("}")[0]
    for joint in ("left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2", "head_pan"):
        assert f"{joint} = " in locked and f"# {joint} locked" in text and "does not move the frame" in text
    assert "right_" not in locked
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    assert "check: OK" in capsys.readouterr().out
    assert main(["init", "erd:baxter", "--ee", "head", "--task", "pose", "--by", "0", "0.1", "0",
                 "-o", str(tmp_path / "head.toml")]) == 2
    assert "only 1 moving joint(s) carry the frame 'head' (head_pan): a 'pose' task needs at least 6" in \
        capsys.readouterr().err


@pytest.mark.parametrize("options, message", [
    (["--seeds", "held,hold"], "unknown seed(s) 'hold'; valid choices"),
    (["--seeds", "held", "--no-polish"], "--seeds are polished"),
])
def test_solve_refuses_bad_seeds_before_any_work(tmp_path, capsys, options, message):
    out = tmp_path / "x.npz"
    assert main(["solve", "planar4", "--quiet", "-o", str(out), *options]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
