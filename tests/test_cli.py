"""The ``jdt`` command line, called in-process."""

from __future__ import annotations

from conftest import PLANAR3_URDF

from jdt_pin.app.cli import main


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
