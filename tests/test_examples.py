"""The worked examples in examples/ run as a new user would run them."""

from __future__ import annotations

import subprocess
import sys

from conftest import ROOT


def test_ur5_example_goes_from_a_robot_to_figures_and_an_animation(tmp_path):
    out = tmp_path / "ur5"
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "ur5_line.py"), str(out)], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "check: OK" in proc.stdout and "disturbance: ok" in proc.stdout and "torque: ok" in proc.stdout
    for name in ("ur5_line.toml", "disturbance.npz", "torque.npz", "joints.png", "animation.html"):
        assert (out / name).is_file(), name
