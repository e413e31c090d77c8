"""The local-optimiser baseline: the polish from the held start and seeded random starts, in the results format."""

from __future__ import annotations

import numpy as np
import pytest

import jdt_pin.analysis.local as local_module
from jdt_pin import ArgumentError, ProblemError, load_result
from jdt_pin.analysis.local import local_optimum, start_motion, start_moves
from jdt_pin.app.cli import main


def test_start_motions_are_smooth_rest_to_rest_moves_on_the_dps_discretisation(coarse_problem):
    grid = coarse_problem.grid("test")
    moves = start_moves(coarse_problem, grid, 4, seed=3)
    assert moves[0][0] == "held" and not moves[0][1].any() and len(moves) == 5
    assert [m for _, m in start_moves(coarse_problem, grid, 4, seed=3)][1][0] == moves[1][1][0]  # seeded
    x0 = coarse_problem.redundancy.independent_coordinates(coarse_problem.q0)
    joint = grid.joints["joint3"].position
    times = np.linspace(0.0, coarse_problem.task.duration, 41)
    dt = times[1] - times[0]
    for _, move in moves:
        assert joint.lower <= x0[0] + move[0] <= joint.upper and abs(move[0]) <= local_module.MAX_MOVE
        x, w, a = start_motion(times, x0, move)
        assert w[0, 0] == 0.0 and w[-1, 0] == 0.0  # at rest at both ends
        np.testing.assert_allclose(x[1:], x[:-1] + w[:-1] * dt + 0.5 * a[:-1] * dt**2)  # the DP's step
        np.testing.assert_allclose(w[1:], w[:-1] + a[:-1] * dt, atol=1e-12)
        assert abs(x[-1, 0] - x0[0] - move[0]) < 0.05 * max(abs(move[0]), 1e-9) + 1e-12  # the move, to O(dt)


def test_local_optimum_equals_dp_and_polish_on_the_papers_problem(coarse_problem, coarse_results, tmp_path):
    """One basin: every start ends at the DP + polish's objective; the best start is reported; the file reloads."""
    dp = coarse_results["disturbance"]
    result = local_optimum(coarse_problem, "test", starts=2, seed=1)
    assert result.ok and result.meta.preset == "test+local"
    starts = result.meta.local["starts"]
    assert [s["start"] for s in starts][0] == "held" and len(starts) == 3
    values = [s["objective"] for s in starts if s["objective"] is not None]
    assert result.objective == pytest.approx(min(values), rel=1e-12)
    assert result.objective == pytest.approx(dp.objective, rel=1e-5)
    again = load_result(result.save(tmp_path / "local.npz"))
    assert again.meta.local["best"] == result.meta.local["best"] and again.meta.timings["local"] > 0
    with pytest.raises(ArgumentError, match="starts must be a non-negative whole number"):
        local_optimum(coarse_problem, "test", starts=-1)


def test_when_no_start_converges_the_result_is_infeasible_with_every_reason(coarse_problem, monkeypatch):
    def fail(*args, **kwargs):
        raise ProblemError("planted failure")

    monkeypatch.setattr(local_module, "polish", fail)
    result = local_optimum(coarse_problem, "test", starts=1)
    assert not result.ok and result.status == "infeasible"
    assert "held: the polish cannot start there: planted failure" in result.reason
    assert "random 1 (" in result.reason


def test_cli_local_writes_a_result_that_compare_reads(tmp_path, capsys):
    out = tmp_path / "l.npz"
    assert main(["local", "planar3", "--starts", "1", "-o", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "start held: " in text and "start random 1 (" in text and out.exists()
    assert main(["solve", "planar3", "-o", str(tmp_path / "d.npz"), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "d.npz"), str(out)]) == 0
    assert "| ∫P1 dt [N²m²s] |" in capsys.readouterr().out
    assert main(["local", "planar3", "--starts", "-2"]) == 2
    assert "--starts must be a non-negative number" in capsys.readouterr().err


def test_on_the_corridor_problem_the_dp_finds_the_corridor_the_held_start_misses():
    """planar3_stop: the wrist swings down or up around the elbow stop; DP + polish takes the cheap corridor."""
    from jdt_pin import load_problem, solve

    problem = load_problem("planar3_stop")
    assert problem.robot.position_limits()[1][1] == 1.75  # the stop comes from the problem file
    dp = solve(problem, "default")
    held = local_optimum(problem, "default")
    assert dp.ok and held.ok
    assert dp.objective < 0.6 * held.objective, (dp.objective, held.objective)  # ~1150 against ~2579
    assert dp.robot.coordinates(dp.q)[:, 1].max() <= 1.75 + 1e-9


def test_the_dps_own_torque_optimal_motion_keeps_the_elbow_stop():
    """planar3_stop, P2, no polish: the forward pass keeps the elbow (a dependent joint) at or below its stop.

    The DP's rule admits a landing up to half a cell past a limit; the forward
    pass's guard (:func:`jdt_pin.dp.driver._guarded`) checks every landing
    against the node rules exactly. Without it this motion broke the stop.
    """
    from jdt_pin import load_problem, solve

    dp = solve(load_problem("planar3_stop").with_criterion("torque"), "default", polish=False)
    assert dp.ok, dp.reason
    assert dp.robot.coordinates(dp.q)[:, 1].max() <= 1.75 + 1e-9


def test_the_corridor_map_shades_the_elbow_stop_and_draws_the_paths(tmp_path):
    """feasible_map: the elbow stop is an island of infeasible (t, q_ind) points; the figure is written."""
    from jdt_pin import load_problem, solve
    from jdt_pin.analysis.check import feasible_map
    from jdt_pin.viz.plots import corridor_figure

    problem = load_problem("planar3_stop")
    ts, xs, mask = feasible_map(problem, positions=80, times=41)
    assert mask.shape == (41, 80) and mask[0].any() and not mask.all()
    middle = mask[20]  # t = 0.5 s: feasible below and above the island, infeasible inside it
    inside = (xs > -1.2) & (xs < -0.8)
    assert not middle[inside].any()
    assert middle[(xs > -2.0) & (xs < -1.7)].all() and middle[(xs > -0.3) & (xs < 0.0)].all()
    # the DP's motion stays in feasible points
    dp = solve(problem, "default")
    k = np.clip(np.searchsorted(ts, dp.t), 0, len(ts) - 1)
    x = dp.robot.coordinates(dp.q)[:, 2]
    j = np.clip(np.searchsorted(xs, x), 0, len(xs) - 1)
    assert mask[k, j].mean() > 0.95
    png = corridor_figure(problem, {"DP + polish": dp}, tmp_path / "corridor.png")
    assert png.stat().st_size > 10_000
    with pytest.raises(ProblemError, match="drawn for one independent joint; planar4 has 2"):
        feasible_map(load_problem("planar4"))
