"""The built wheel, installed in a fresh virtual environment outside the repository, solves a shipped problem."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
import venv
import zipfile

import pytest
from conftest import ROOT


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel, built from a copy of the sources (so no build/ folder is left in the repository)."""
    source = tmp_path_factory.mktemp("source")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.egg-info")
    for name in ("jdt_pin", "robots"):
        shutil.copytree(ROOT / name, source / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(source)],
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0 and "Could not find a version" in proc.stderr + proc.stdout:
        pytest.skip(f"the build backend cannot be installed here: {proc.stderr.strip()[-300:]}")
    assert proc.returncode == 0, proc.stderr
    (path,) = out.glob("jdt_pin-*.whl")
    return path


def test_wheel_carries_the_shipped_problems(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("planar3.toml", "planar4.toml", "panda.toml", "xarm7.toml", "planar3/planar3.urdf"):
        assert f"jdt_pin/robots/{name}" in names
    assert not any(n.startswith(("tests/", "scripts/", "robots/")) for n in names)
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    scripts = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "jdt = jdt_pin.app.launcher:main" in scripts


def test_installed_wheel_solves_a_shipped_problem_by_name(wheel, tmp_path):
    """``pip install`` of the wheel into a fresh venv; its ``jdt`` command, run outside the repository."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    target = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                            capture_output=True, text=True, check=True).stdout.strip()
    # The dependencies come from this test run's environment (no network needed), added after the fresh
    # environment's own site-packages (their .pth files processed: pinocchio's need it); jdt_pin from the wheel.
    deps = sorted(p for p in {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"],
                              *site.getsitepackages()} if os.path.isdir(p))
    with open(os.path.join(target, "_jdt_pin_test_deps.pth"), "w") as fh:
        fh.write("".join(f"import site; site.addsitedir({p!r})\n" for p in deps))
    # pip installs the wheel alone into the fresh environment (--no-deps: they are there already)
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                              "--no-index", "--quiet", str(wheel)], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR")}
    where = subprocess.run([str(python), "-c", "import jdt_pin; print(jdt_pin.__file__)"], capture_output=True,
                           text=True, cwd=work, env=env, check=True).stdout.strip()
    assert where.startswith(target), f"jdt_pin was imported from {where}, not from the installed wheel"
    proc = subprocess.run([str(env_dir / "bin" / "jdt"), "solve", "planar3", "--quiet", "-o", "p1.npz"],
                          capture_output=True, text=True, cwd=work, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr
    assert "status: ok" in proc.stdout and (work / "p1.npz").exists()
