"""Memory and time estimates before allocation: exact counts, and absurd grids refused in moments."""

from __future__ import annotations

import dataclasses
import time

import pytest
from conftest import base_toml, write_toml

import jdt_pin
from jdt_pin.app.cli import main
from jdt_pin.dp.discretisation import discretise, table_bounds
from jdt_pin.dp.resources import estimate
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.errors import ProblemError, ResourceError


def _with(grid, **steps):
    """``grid`` with its (only or every) joint's position/velocity/control ranges changed: name=(lo, hi, step)."""
    joints = {}
    for name, g in grid.joints.items():
        changes = {k: dataclasses.replace(getattr(g, k), lower=v[0], upper=v[1], step=v[2]) for k, v in steps.items()
                   if k in ("position", "velocity", "control")}
        joints[name] = dataclasses.replace(g, **changes)
    extra = {k: v for k, v in steps.items() if k not in ("position", "velocity", "control")}
    return dataclasses.replace(grid, joints=joints, **extra)


@pytest.mark.parametrize("name", ["planar3", "planar4", "panda"])
def test_counts_equal_the_lattice_and_the_knot_table(name):
    problem = jdt_pin.load_problem(name)
    for preset in problem.presets:
        grid = problem.grid(preset)
        needs = estimate(problem, grid)
        lattice = discretise(problem, grid)
        assert (needs.positions, needs.velocities) == lattice.shape
        assert needs.stages == lattice.n_steps + 1 and needs.controls == lattice.n_controls
        assert needs.memory["policy"] == 2 * lattice.n_steps * lattice.shape[0] * lattice.shape[1]
        # the stage values (float32; r = 1 with its float32 viability margins) are kept for the forward pass's
        # guard where they fit, as the solve does
        from jdt_pin.dp.driver import Values

        value_bytes = 8 if lattice.continuous_control else 4
        kept = Values(lattice.n_steps, lattice.shape, value_bytes).kept
        assert needs.memory.get("values", 0) == (value_bytes * lattice.n_steps * lattice.shape[0] * lattice.shape[1]
                                                 if kept else 0)
    if name == "planar3":  # one knot table, built (the others take seconds)
        grid = problem.grid("default")
        lattice = discretise(problem, grid)
        table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                              grid.knot_position_step, grid.knot_dt)
        assert estimate(problem, grid).knots == table.knot_count
        assert estimate(problem, grid).memory["knot_table"] >= table.data.nbytes + table.ok.nbytes


@pytest.mark.parametrize("change, part", [
    ({"dt": 1e-7}, "policy"),                                           # 1e7 stages
    ({"position": (-1e6, 1e6, 0.02)}, "policy"),                        # 1e8 positions
    ({"knot_position_step": 1e-7}, "knot table"),                       # 3e7 knots per time
])
def test_memory_bombs_are_refused_before_any_allocation(change, part):
    problem = jdt_pin.load_problem("planar3")
    grid = _with(problem.grid("default"), **change)
    start = time.perf_counter()
    expected = f"needs about .* GiB beyond the running process.*largest part is the {part}"
    with pytest.raises(ResourceError, match=expected):
        jdt_pin.solve(problem, grid)
    assert time.perf_counter() - start < 2.0


def test_a_user_limit_is_honoured_and_named():
    problem = jdt_pin.load_problem("planar3")
    with pytest.raises(ResourceError, match=r"more than the limit you set \(max_memory\), 0.1 MiB"):
        jdt_pin.solve(problem, "default", max_memory=0.1 * 2**20)
    with pytest.raises(jdt_pin.ArgumentError, match="max_memory must be a positive number"):
        jdt_pin.solve(problem, "default", max_memory=-1.0)


def test_too_many_control_combinations_are_refused_before_the_grid_is_built():
    problem = jdt_pin.load_problem("planar4")
    grid = _with(problem.grid("default"), control=(-5.0, 5.0, 1e-9))
    start = time.perf_counter()
    with pytest.raises(ProblemError, match="control combinations per node: at most 65533"):
        discretise(problem, grid)
    assert time.perf_counter() - start < 1.0


def test_cli_check_and_solve_report_the_estimate(tmp_path, capsys):
    bomb = write_toml(tmp_path, base_toml().replace("dt = 0.0505", "dt = 1e-7"))
    start = time.perf_counter()
    assert main(["check", str(bomb), "--preset", "tiny"]) == 1
    out = capsys.readouterr().out
    assert "PROBLEM: that is more than the" in out and "jdt solve` will refuse it" in out
    assert main(["solve", str(bomb), "--preset", "tiny", "--quiet", "-o", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert "needs about" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert time.perf_counter() - start < 20.0
    good = write_toml(tmp_path, base_toml(), name="good.toml")
    assert main(["solve", str(good), "--preset", "tiny", "--quiet", "--max-memory", "1e-6",
                 "-o", str(tmp_path / "y.npz")]) == 2
    assert "the limit you set" in capsys.readouterr().err
    assert main(["solve", str(good), "--preset", "tiny", "--quiet", "--max-memory", "nan",
                 "-o", str(tmp_path / "y.npz")]) == 2
    assert not (tmp_path / "y.npz").exists()
