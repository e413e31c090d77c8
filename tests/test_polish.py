"""The local polish, the no-erosion rule at a moving joint stop, and the kernel cache."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT, coarse_problem_from, fold_start_arm, planar_arm_problem, stop_bound_arm

from jdt_pin import ArgumentError, load_problem, solve
from jdt_pin.analysis.check import boundary_speed, check_problem
from jdt_pin.analysis.refine import refine
from jdt_pin.dp import polish as polish_module
from jdt_pin.dp.discretisation import table_bounds
from jdt_pin.dp.seeds import seed_motion
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.problem.file import problem_from_dict
from jdt_pin.results.evaluate import evaluate_motion, problem_meta

sys.path.insert(0, str(ROOT / "scripts"))
from make_planar_arm_urdf import planar_arm_urdf  # noqa: E402

#: The polish's first-order residual bound (relative to the gradient's norm).
KKT = 1e-4


def _model(problem, result, preset, objective="samples"):
    grid = problem.grid(preset)
    g = grid.joints["joint3"]
    x_range = np.array([[g.position.lower, g.position.upper]])
    table = DynamicsTable(problem.redundancy, problem.q0, x_range.tolist(), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    model = polish_module._Model(problem, table, result.t, result.q[0, [2]], x_range,
                                 np.array([[g.control.lower, g.control.upper]]), objective)
    return model, np.array(result.qdd[:-1][:, [2]])


def test_polish_derivatives_match_finite_differences_of_its_model(coarse_results, coarse_problem):
    for criterion, result in coarse_results.items():
        problem = coarse_problem.with_criterion(criterion)
        model, a = _model(problem, result, "test")
        rng = np.random.default_rng(3)
        a = a + rng.normal(0.0, 0.5, a.shape)
        J, G, dJ, dG, _, _ = model.evaluate(a)
        for _ in range(4):
            direction = rng.normal(size=a.shape)
            h = 1e-4
            Jp, Gp, *_ = model.evaluate(a + h * direction, derivatives=False)
            Jm, Gm, *_ = model.evaluate(a - h * direction, derivatives=False)
            assert np.sum(dJ * direction) == pytest.approx((Jp - Jm) / (2 * h), rel=1e-5)
            slope = np.einsum("kmjr,jr->km", dG, direction)
            finite = np.abs(G) < 1e5  # rows of infinite limits are constant
            np.testing.assert_allclose(slope[finite], ((Gp - Gm) / (2 * h))[finite], rtol=1e-4, atol=1e-6)


def test_the_continuous_objective_is_the_integral_along_the_motion(coarse_results, coarse_problem):
    """The model's Gauss-Legendre objective against the evaluator's continuous integral (Pinocchio)."""
    from jdt_pin.analysis.motion import continuous_integrals

    for criterion, result in coarse_results.items():
        problem = coarse_problem.with_criterion(criterion)
        model, a = _model(problem, result, "test", "continuous")
        J, *_ = model.evaluate(a, derivatives=False)
        assert J == pytest.approx(continuous_integrals(problem, result).objective, rel=1e-4)
        samples, *_ = _model(problem, result, "test")[0].evaluate(a, derivatives=False)
        assert samples == pytest.approx(result.objective, rel=1e-4)
        assert abs(J - samples) > 1e-3 * samples  # the two objectives differ: the test can tell them apart
    # 3 Gauss-Legendre nodes per interval integrate a quintic in time exactly
    c = 0.5 + 0.5 * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
    weights = np.array([5.0, 8.0, 5.0]) / 18.0
    assert weights @ (c**5 - 2 * c**2) == pytest.approx(1 / 6 - 2 / 3, rel=1e-12)


def test_the_continuous_polish_lowers_the_continuous_integral(coarse_problem):
    from jdt_pin.analysis.motion import continuous_integrals

    dp = solve(coarse_problem, "test", polish=False)
    on_samples = solve(coarse_problem, "test")
    continuous = solve(coarse_problem, "test", polish="continuous")
    assert continuous.meta.polish.accepted, continuous.meta.polish.reason
    assert continuous.meta.polish.optimizer["kkt_residual"] < KKT
    integral = {name: continuous_integrals(coarse_problem, r).objective
                for name, r in (("dp", dp), ("samples", on_samples), ("continuous", continuous))}
    # each wins on its own objective (the DP's motion is within 0.01 % of the samples' optimum on this grid, so
    # the samples polish need not lower the continuous integral)
    assert integral["continuous"] < min(integral["samples"], integral["dp"])
    assert on_samples.objective < continuous.objective
    with pytest.raises(ArgumentError, match="polish"):
        solve(coarse_problem, "test", polish="trapezoid")


def test_polish_never_ends_above_its_start_and_meets_the_first_order_conditions(coarse_problem):
    """From the DP's motion (within 0.01 % of the optimum on this grid) and from the held joint (far from it)."""
    grid = coarse_problem.grid("test")
    N, dt = grid.stages(coarse_problem.task.duration)
    times = dt * np.arange(N + 1)
    table = DynamicsTable(coarse_problem.redundancy, coarse_problem.q0, table_bounds(coarse_problem, grid),
                          coarse_problem.task.duration, grid.knot_position_step, grid.knot_dt)
    for criterion in ("disturbance", "torque"):
        problem = coarse_problem.with_criterion(criterion)
        held = evaluate_motion(problem, times, *seed_motion(problem, times, "held"), problem_meta(problem, "held"))
        from_held = polish_module.polish(problem, held, grid, table)
        assert from_held.meta.polish.accepted and from_held.objective < 0.99 * held.objective
        assert from_held.meta.polish.optimizer["kkt_residual"] < KKT
        dp = solve(problem, "test", polish=False)
        polished = solve(problem, "test")
        po = polished.meta.polish
        assert po.accepted, po.reason
        assert po.objective_before == pytest.approx(dp.objective, rel=1e-12)
        assert polished.objective <= dp.objective
        assert from_held.objective == pytest.approx(polished.objective, rel=1e-5)  # the same optimum
        assert po.optimizer["kkt_residual"] < KKT
        assert po.optimizer["success"], po.optimizer["message"]
        # the model (knot table) and the evaluator (Pinocchio) agree on the polished motion
        assert po.optimizer["objective_model"] == pytest.approx(polished.objective, rel=1e-4)


def test_no_motion_that_leaves_the_grids_control_range_is_taken(coarse_problem):
    """The grid's control range bounds the DP, the polish and the seeds, though the evaluator does not know it.

    Cut to ±0.3 N·m, the range leaves the DP no motion; holding the wrist needs about 4.5 N·m. The held
    seed is valid for the evaluator, but the solve flags it and returns no motion, and a polish from it
    takes no motion outside the range (before: the held seed came back as the solve's result).
    """
    narrow = coarse_problem_from(control=(-0.3, 0.3), du=0.01)
    grid = narrow.grid("test")
    N, dt = grid.stages(narrow.task.duration)
    times = dt * np.arange(N + 1)
    held = evaluate_motion(narrow, times, *seed_motion(narrow, times, "held"), problem_meta(narrow, "held"))
    assert held.ok  # for the evaluator
    why = polish_module.control_violation(narrow, grid, held)
    assert "'joint3'" in why and "N·m, outside the grid's control range [-0.3, 0.3]" in why
    assert polish_module.control_violation(coarse_problem, coarse_problem.grid("test"), held) == ""  # ±10 N·m
    table = DynamicsTable(narrow.redundancy, narrow.q0, table_bounds(narrow, grid), narrow.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    polished = polish_module.polish(narrow, held, grid, table)
    assert not polished.meta.polish.accepted or polish_module.control_violation(narrow, grid, polished) == ""
    result = solve(narrow, "test", seeds=("held",))
    assert result.status == "infeasible" and "no seed (held) gave a valid motion" in result.meta.reason
    (seed,) = result.meta.candidates["seeds"]
    assert seed["status"] == "constraint_violation"


def test_the_evaluator_decides_when_the_runs_data_flag_points_outside(coarse_problem, monkeypatch):
    """A run whose last evaluation flags a point the node data did not solve is judged by the evaluator.

    (The exact phase's difference stencils reach past the edge of the feasible region; the motion's
    own samples can be fine.) Before, any such run was rejected as leaving the feasible region.
    """
    real = polish_module._sqp

    def flagged(*args, **kwargs):
        run = real(*args, **kwargs)
        ok = run.ok.copy()
        ok[len(ok) // 2] = False
        return run._replace(ok=ok)

    monkeypatch.setattr(polish_module, "_sqp", flagged)
    polished = solve(coarse_problem, "test")
    po = polished.meta.polish
    assert po.accepted and polished.ok, po.reason  # the evaluator traces the motion itself: it is valid
    assert po.optimizer["points_outside"] >= 1
    assert polished.objective == pytest.approx(po.objective_after)


def test_polish_handles_two_independent_joints():
    problem = load_problem("planar4")
    dp = solve(problem, "coarse", polish=False)
    polished = solve(problem, "coarse")
    assert polished.ok and polished.meta.polish.accepted, polished.meta.polish.reason
    assert polished.objective < dp.objective
    assert polished.meta.polish.optimizer["kkt_residual"] < KKT


def test_a_polish_stops_once_it_reaches_an_optimum_found_before():
    """Given the optimum it converges to as a basin, a polish stops early in it; a basin far away changes nothing."""
    problem = load_problem("planar4")
    dp = solve(problem, "coarse", polish=False)
    full = polish_module.polish(problem, dp, "coarse")
    assert full.meta.polish.accepted and full.meta.polish.optimizer["joined"] is None
    optimum = problem.robot.coordinates(full.q)[:, problem.redundancy.independent_index]
    joined = polish_module.polish(problem, dp, "coarse", basins=[(optimum + 10.0, 0.0), (optimum, full.objective)])
    report = joined.meta.polish.optimizer
    assert report["joined"] == 1 and not report["success"]
    assert report["iterations"] < full.meta.polish.optimizer["iterations"]
    assert full.objective <= joined.objective <= dp.objective
    far = polish_module.polish(problem, dp, "coarse", basins=[(optimum + 10.0, 0.0)])
    assert far.meta.polish.optimizer["joined"] is None
    assert far.objective == full.objective
    # an optimum there said to be far higher: the run is below it already, so it is not bound for it
    higher = polish_module.polish(problem, dp, "coarse", basins=[(optimum, 10.0 * dp.objective)])
    assert higher.meta.polish.optimizer["joined"] is None
    assert higher.objective == full.objective


def _arm_dp(problem):
    """``problem``, its DP motion on ``auto`` (no polish, the DP's own end) and the solve's own knot table."""
    dp = solve(problem, "auto", polish=False, candidates=0)
    grid = problem.grid("auto")
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    return problem, dp, table


def _polished_held(problem):
    """The held seed on ``problem``'s ``auto`` grid, evaluated, and its polish on the solve's own knot table."""
    grid = problem.grid("auto")
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    N, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    start = evaluate_motion(problem, times, *seed_motion(problem, times, "held"), problem_meta(problem, "held"))
    return start, polish_module.polish(problem, start, grid, table)


def test_a_run_with_no_way_back_into_the_feasible_region_ends_at_the_last_point_it_backtracked_to(tmp_path):
    """The held start of a random 4R arm (``scripts/bench_local.py --family r2`` seed 1, case 7, P2).

    Its table phase leaves the feasible region, is backtracked into it once, polished again, and
    then leaves it where no backtrack finds a way in. That run used to be returned as it was, and
    the evaluator rejected it (inverse kinematics fails at t = 1.35 s): the start came back
    unpolished (9767.7). Now the last backtracked point goes on to the exact phase: 525.05.
    """
    lengths = [0.8671482208767473, 0.566709047217165, 0.9476099738314662, 0.7090931821537538]
    masses = [5.036840529445848, 3.743839025083002, 6.8520396241603025, 5.762973001513523]
    q0 = [0.7734210972690865, 0.4665274564012542, 0.9326653526638942, -1.2553129704656911]
    end, duration = [1.9579871331542322, 0.8730413417613074], 1.4966015617272992
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque")
    start, polished = _polished_held(problem)
    assert start.ok
    info = polished.meta.polish
    assert info.accepted, info.reason
    assert info.optimizer["restored"] >= 1 and polished.ok
    assert polished.objective < 0.1 * start.objective


def test_an_optimum_that_breaks_a_stop_on_exact_data_is_finished_on_exact_data(tmp_path):
    """A 3R arm whose optimum presses against an elbow stop (``bench_local.py --family stops`` seed 8, case 0, P1).

    The table phase's optimum meets the stop on the knot table's interpolated coordinates and breaks it
    on exact node data (the evaluator's), by less than the interpolation error. Without the exact phase
    the polish of the DP's motion was rejected and the DP's 919.88 returned; the best local start reaches
    120.118. The solve now gets there from its DP motion on table data alone; from the held start the
    table's optimum still breaks the stop, and the exact phase finishes it.
    """
    problem = stop_bound_arm(tmp_path, "disturbance")
    result = solve(problem, "auto")
    assert result.ok and result.meta.polish.accepted
    assert result.objective < 120.2
    _, polished = _polished_held(problem)
    assert polished.ok and polished.meta.polish.accepted
    assert polished.meta.polish.optimizer["exact_rounds"] >= 1
    assert polished.objective < 120.2


def test_corridors_on_exact_data_hold_the_samples_that_stand_next_to_the_fold(tmp_path):
    """A random 4R arm with an elbow stop whose start lies next to the inverse kinematics' fold in (q3, q4).

    (``scripts/bench_local.py --family r2-stops`` seed 1, case 1, P1.) The minimum-norm velocity seed's
    samples there are solved exactly but lie outside the knot table's feasible region, whose nearest run
    was their corridor: the polish ended against its bound at 1101.7. With each corridor stretched to
    hold its (exactly solved) sample, the polish ends below the objective CasADi + IPOPT reaches from the
    held start on the same samples, 874.557 (``scripts/ipopt_reference.py``, through the bench).
    """
    from jdt_pin.dp.exact import ExactNodes

    problem = fold_start_arm(tmp_path, "disturbance")
    grid = problem.grid("auto")
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    N, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    x, w, a = seed_motion(problem, times, "min_velocity")
    start = evaluate_motion(problem, times, x, w, a, problem_meta(problem, "min_velocity"))
    assert start.ok and not table.feasible(times, x).all()  # it starts where the table has no stencil
    exact = ExactNodes(problem.redundancy, times, start.q)
    x_range = np.array(grid.position_bounds(problem.redundancy.independent_joints))
    step = grid.knot_position_step / 4
    found = polish_module._corridor(table, times, x, x_range, step, True)
    outside = np.any((x < found[:, :, 0] - 1e-12) | (x > found[:, :, 1] + 1e-12), axis=1)
    assert outside.any()  # the table's nearest run does not hold those samples
    held = polish_module._containing(exact, times, x, found)
    assert np.all((held[:, :, 0] <= x) & (x <= held[:, :, 1]))
    np.testing.assert_array_equal(held[~outside], found[~outside])  # the others' corridors are the table's
    polished = polish_module.polish(problem, start, grid, table)
    assert polished.ok and polished.meta.polish.accepted, polished.meta.polish.reason
    assert polished.objective < 874.557


def test_a_table_optimum_the_exact_model_rejects_is_finished_on_exact_data(tmp_path, monkeypatch):
    """The knot table's interpolation error can make a stationary point of its own.

    A random 4R arm (``scripts/bench_local.py --family r2`` seed 1, case 3, P1): at the table
    phase's optimum the exact model's first-order residual is far above the table's own, and the
    exact phase goes on to a lower optimum nearby. Without that rule (only the objective's model
    error decides) the polish stops 3.6 % higher.
    """
    lengths = [0.5702838933664787, 0.5884803373613814, 0.5878287152919626, 0.7460198297517713]
    masses = [11.716899756197547, 9.74664134923732, 9.911339481728053, 9.5926850053958]
    q0 = [0.6093918834035592, -1.641334279804746, 0.0009980060632386323, -1.1841653361984914]
    end, duration = [0.2252815639274564, -0.7482689890830023], 1.2590973837940593
    problem, dp, table = _arm_dp(planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "disturbance"))
    finished = polish_module.polish(problem, dp, "auto", table)
    report = finished.meta.polish.optimizer
    assert finished.ok and finished.meta.polish.accepted, finished.meta.polish.reason
    assert report["model_error"] < polish_module.EXACT_MODEL_ERROR  # the objective's error alone would not decide
    assert report["exact_kkt_residual"] > polish_module.EXACT_KKT and report["exact_rounds"] is not None
    assert report["kkt_residual"] < KKT
    monkeypatch.setattr(polish_module, "EXACT_KKT", np.inf)
    table_only = polish_module.polish(problem, dp, "auto", table)
    assert table_only.meta.polish.optimizer["exact_rounds"] is None
    assert finished.objective < 0.99 * table_only.objective


def test_on_exact_data_a_corridor_widens_where_inverse_kinematics_solves(coarse_results, coarse_problem):
    """A corridor shrunk to the motion itself widens by WIDEN_STEPS steps (IK solves there), within the range."""
    from jdt_pin.dp.exact import ExactNodes

    result, rmap = coarse_results["disturbance"], coarse_problem.redundancy
    exact = ExactNodes(rmap, result.t, result.q)
    x = coarse_problem.robot.coordinates(result.q)[:, rmap.independent_index]
    g = coarse_problem.grid("test").joints["joint3"].position
    x_range, step = np.array([[g.lower, g.upper]]), 0.01
    warm = exact.warm.copy()
    out = polish_module._widened(exact, result.t, x, np.stack([x, x], axis=-1), x_range, step)
    np.testing.assert_array_equal(exact.warm, warm)  # the probes leave the warm starts alone
    reach = polish_module.WIDEN_STEPS * step
    np.testing.assert_allclose(out[:, 0, 0], np.maximum(x[:, 0] - reach, g.lower), atol=1e-12)
    np.testing.assert_allclose(out[:, 0, 1], np.minimum(x[:, 0] + reach, g.upper), atol=1e-12)
    assert exact.points(result.t, out[:, :, 1]).ok.all()



def test_exact_feasibility_probes_solve_the_same_configurations_without_dynamics(coarse_results, coarse_problem):
    """``points(..., dynamics=False)``: the same ok flags and coordinates, no polynomials, nothing kept."""
    from jdt_pin.dp.exact import ExactNodes

    result, rmap = coarse_results["disturbance"], coarse_problem.redundancy
    x = coarse_problem.robot.coordinates(result.q)[:, rmap.independent_index]
    probes = x + np.linspace(-3.0, 3.0, len(x))[:, None]  # some past the reach of the inverse kinematics
    full = ExactNodes(rmap, result.t, result.q).points(result.t, probes)
    exact = ExactNodes(rmap, result.t, result.q)
    exact.points(result.t, x)
    fast = ExactNodes(rmap, result.t, result.q).points(result.t, probes, dynamics=False)
    assert full.ok.any() and not full.ok.all()
    np.testing.assert_array_equal(fast.ok, full.ok)
    np.testing.assert_array_equal(fast.coords, full.coords)
    assert fast.poly is None and fast.slack is None
    exact.points(result.t, probes, dynamics=False)
    assert exact._memo == {}  # a probe keeps no point for the next call

def test_the_exact_phase_is_not_held_back_by_the_tables_corridors(tmp_path, monkeypatch):
    """On exact data the corridors widen where exact inverse kinematics solves.

    A random 4R arm (``scripts/bench_local.py --family r2`` seed 1, case 11, P2) whose optimum lies next to
    the edge of the feasible region: with the knot table's corridors alone the exact phase stops at one of
    their bounds (11.74); widened, it reaches IPOPT's optimum (11.52).
    """
    lengths = [0.7813929832651587, 0.6136917146492192, 0.5284978517983858, 0.5053652582696869]
    masses = [2.709503107444076, 2.7443855639465857, 2.6909021073258215, 2.8991876663737166]
    q0 = [2.0987679208127856, -1.3320549859294226, -1.0399647585614857, 0.06998501687186742]
    end, duration = [0.5856708081667903, 1.4261088234667498], 1.1515968308367956
    problem, dp, table = _arm_dp(planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque"))
    widenings = []
    real_widened = polish_module._widened
    monkeypatch.setattr(polish_module, "_widened", lambda *args: widenings.append(1) or real_widened(*args))
    widened = polish_module.polish(problem, dp, "auto", table)
    assert widened.ok and widened.meta.polish.accepted, widened.meta.polish.reason
    assert widened.meta.polish.optimizer["exact_rounds"] is not None
    assert widenings  # built once a bound of the stretched corridors held the exact phase
    monkeypatch.setattr(polish_module, "WIDEN_STEPS", 0)
    held = polish_module.polish(problem, dp, "auto", table)
    assert widened.objective < 0.99 * held.objective


def test_a_round_that_does_not_move_is_not_repeated(coarse_problem, monkeypatch):
    """SLSQP stuck at its start (its first line search fails) ends the run: the next round would be identical."""
    from scipy.optimize import OptimizeResult

    rounds, runs = [], []
    real_sqp = polish_module._sqp

    def stuck(fun, x0, **kwargs):
        rounds.append(1)
        return OptimizeResult(x=np.zeros_like(x0), nit=0, success=False, status=8,
                              message="Positive directional derivative for linesearch")

    def counted(*args, **kwargs):
        runs.append(1)
        return real_sqp(*args, **kwargs)

    dp = solve(coarse_problem, "test", polish=False)
    monkeypatch.setattr(polish_module, "minimize", stuck)
    monkeypatch.setattr(polish_module, "_sqp", counted)
    polished = polish_module.polish(coarse_problem, dp, "test")
    assert len(rounds) == len(runs) >= 1  # one round per run, not MAX_ROUNDS
    assert polished.objective == pytest.approx(dp.objective, rel=1e-12)  # it did not move


# ------------------------------------------------------------- a moving joint stop
ELBOW_STOP = 1.75  # [rad]


@pytest.fixture(scope="module")
def elbow_stop(tmp_path_factory):
    """The paper's arm with an elbow stop that the wrist must swing past (its boundary moves in (θ3, t)).

    The hand goes from (1.6, -0.9) to (1.6, 0.9) m in 1 s, wrist starting at
    -0.9 rad; the stop forces the wrist to swing down (∫P1 ≈ 1150) or up (≈ 2300).
    The grid (0.08 rad, 0.15 rad/s, 10 ms) is coarse against the stop's motion: the
    rule "a landing cell with an infeasible corner is infeasible" reported this
    problem infeasible.
    """
    folder = tmp_path_factory.mktemp("elbow")
    text = planar_arm_urdf("elbow_stop", (1.0, 0.8, 0.5), (10, 8, 5))
    text = re.sub(r'(<joint name="joint2".*?<limit lower=")[^"]*(" upper=")[^"]*',
                  rf"\g<1>-3.14159265\g<2>{ELBOW_STOP}", text, count=1, flags=re.S)
    (folder / "arm.urdf").write_text(text)
    spec = {
        "name": "elbow_stop", "robot": {"urdf": "arm.urdf", "ee_frame": "tool", "gravity": False},
        "initial": {"unit": "rad", "joints": {"joint1": -1.13494081, "joint2": 1.47945134, "joint3": -0.9}},
        "task": {"kind": "planar", "waypoints": ["initial", [1.6, 0.9]], "duration": 1.0, "scaling": "quintic"},
        "redundancy": {"independent_joints": ["joint3"]},
        "optimisation": {"criterion": "disturbance", "control": "torque", "effort_limits": False,
                         "terminal_position": "free"},
        "grid": {"g": {"dt": 0.01, "joint3": {"position": [-3.1, 3.1, 0.08], "velocity": [-8.0, 8.0, 0.15],
                                              "control": [-40.0, 40.0, 0.5]}},
                 "slow": {"dt": 0.01, "joint3": {"position": [-3.1, 3.1, 0.02], "velocity": [-8.0, 8.0, 0.15],
                                                 "control": [-40.0, 40.0, 0.5]}}},
    }
    return problem_from_dict(spec, base_dir=folder)



def test_backtracking_finds_the_feasible_end_of_a_segment():
    """A run that left the feasible region or broke a bound is cut back to the farthest valid point of its segment."""

    class Disc:  # the table is feasible where every sample's |a| <= 1 (a disc in a-space per sample)
        N = 3

        def evaluate(self, a, derivatives=False):
            ok = np.append(np.hypot(a[:, 0], a[:, 1]) <= 1.0, True)
            return float(np.sum(a**2)), np.zeros((4, 1)), None, None, None, ok

    class Bound(Disc):  # and a constraint row a[2, 1] >= -0.09 (scaled rows are >= 0 when met)
        def evaluate(self, a, derivatives=False):
            J, _, *rest, ok = super().evaluate(a)
            return J, np.full((4, 1), a[2, 1] + 0.09), *rest, ok

    start, end = np.zeros((3, 2)), np.array([[0.2, 0.1], [1.5, 1.5], [0.0, -0.3]])
    a = polish_module._backtrack(Disc(), start, end)
    reach = 1.0 / np.hypot(1.5, 1.5)  # the fraction where sample 1 leaves the disc
    fraction = a[1, 0] / 1.5
    assert reach - 2.0**-polish_module.BACKTRACK_STEPS <= fraction <= reach
    np.testing.assert_allclose(a, fraction * end)
    assert polish_module._backtrack(Disc(), np.full((3, 2), 2.0), end) is None  # nothing feasible on the way
    bounded = polish_module._backtrack(Bound(), start, end)  # the row breaks at 0.3 of the way, before the disc
    assert 0.3 - 2.0**-polish_module.BACKTRACK_STEPS <= bounded[2, 1] / end[2, 1] <= 0.3 + 1e-12

def test_a_moving_joint_stop_does_not_make_the_dp_infeasible(elbow_stop):
    problem = elbow_stop
    np.testing.assert_allclose(problem.task.desired(0.0), [1.6, -0.9], atol=1e-6)
    dp = solve(problem, "g", polish=False)
    assert dp.ok, dp.reason
    assert dp.objective < 1300  # the lower corridor (the upper one costs about 2300)
    polished = solve(problem, "g")
    assert polished.ok and polished.meta.polish.accepted, polished.meta.polish.reason
    assert polished.objective < 1152
    # the polish honours the stop (it is active) and ends at a first-order point
    assert np.max(polished.q[:, 1]) <= ELBOW_STOP + 1e-9
    assert np.max(polished.q[:, 1]) > ELBOW_STOP - 0.05
    assert polished.meta.polish.optimizer["kkt_residual"] < KKT


def test_check_warns_when_the_grid_is_slower_than_the_stop_moves(elbow_stop):
    speed, when, resolved = boundary_speed(elbow_stop, "g")
    assert 0.4 < when < 0.7  # the stop's region lives from about 0.36 s to 0.64 s
    assert 2.0 < speed < resolved  # 0.08 rad per 0.01 s resolves it ...
    lines, _ = check_problem(elbow_stop, "slow")
    assert any("WARNING: a joint position limit" in line for line in lines)  # ... 0.02 rad per 0.01 s does not
    lines, _ = check_problem(elbow_stop, "g")
    assert not any("WARNING: a joint position limit" in line for line in lines)


def test_refine_honours_joint_position_limits(elbow_stop):
    dp = solve(elbow_stop, "g", polish=False)
    refined = refine(elbow_stop, dp, "g")
    assert np.max(refined.q[:, 1]) <= ELBOW_STOP + 1e-9, refined.reason


# ------------------------------------------------------------------ kernel cache
def test_the_kernel_cache_folder_changes_with_any_kernel_source(tmp_path, monkeypatch):
    from jdt_pin import jit

    package = tmp_path / "pkg"
    (package / "dp").mkdir(parents=True)
    (package / "dp" / "lattice.py").write_text("@njit\ndef cell(x):\n    return x\n")
    (package / "dp" / "backend.py").write_text("@njit\ndef kernel(x):\n    return cell(x)\n")
    (package / "other.py").write_text("x = 1\n")
    monkeypatch.setattr(jit, "_PACKAGE", package)
    first = jit.kernel_source_hash()
    (package / "other.py").write_text("x = 2\n")  # not a kernel module
    assert jit.kernel_source_hash() == first
    (package / "dp" / "lattice.py").write_text("@njit\ndef cell(x):\n    return x + 1\n")  # a callee only
    assert jit.kernel_source_hash() != first
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    assert jit.cache_dir().parent == tmp_path / "cache"


COLD = """
import time
start = time.perf_counter()
from jdt_pin import ArgumentError, load_problem, solve
from jdt_pin.dp import backend_r1
result = solve(load_problem("planar3"), "default")
assert result.ok, result.reason
stats = backend_r1._backward_rows.stats
print(time.perf_counter() - start, sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


@pytest.mark.skipif(os.environ.get("JDT_PIN_SKIP_COLD") == "1", reason="JDT_PIN_SKIP_COLD=1")
def test_a_first_solve_with_an_empty_cache_compiles_and_a_second_loads(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    runs = []
    for _ in range(2):
        start = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", COLD], env=env, capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append((time.perf_counter() - start, out.stdout.split()))
    (_, (_, hits1, misses1)), (_, (_, hits2, misses2)) = runs
    assert int(misses1) >= 1 and int(hits2) >= 1 and int(misses2) == 0
    assert any((tmp_path / "numba").glob("jdt_pin-*/**/*.nbi"))
    assert runs[1][0] < runs[0][0]  # loading is faster than compiling


def test_a_round_that_diverges_on_exact_node_data_ends_the_run_at_its_start():
    # planar3_pillar P1: the table's optimum is not the exact model's (first-order residual 0.68), and SLSQP
    # on exact data diverged (1278 -> 1.6e5 -> 5e19 over 9 rounds, 85 s) before the guard
    problem = load_problem("planar3_pillar").with_criterion("disturbance")
    dp = solve(problem, polish=False, candidates=0)
    grid = problem.grid("default")
    table = DynamicsTable(problem.redundancy, problem.q0, table_bounds(problem, grid), problem.task.duration,
                          grid.knot_position_step, grid.knot_dt, clearance=problem.clearance)
    polished = polish_module.polish(problem, dp, grid, table)
    report = polished.meta.polish.optimizer
    assert report["exact_kkt_residual"] > polish_module.EXACT_KKT  # the exact phase ran
    assert report["exact_rounds"] == 1  # and ended after the round that diverged
    assert polished.ok and polished.meta.polish.accepted and polished.objective < 0.99 * dp.objective
    assert report["success"]  # the table phase's converged optimum is returned


def test_the_exact_corridors_are_not_widened_where_the_table_phase_suffices(monkeypatch):
    """planar3: the table's optimum passes the exact model's checks, so no corridor is widened on exact data.

    Widening probes exact inverse kinematics at many points (0.15-0.4 s of planar3's polish); the exact
    first-order check is taken within the grid's range first, whose residual is at least the widened corridor's.
    """
    widenings = []
    real_widened = polish_module._widened
    monkeypatch.setattr(polish_module, "_widened", lambda *args: widenings.append(1) or real_widened(*args))
    for criterion in ("disturbance", "torque"):
        result = solve(load_problem("planar3").with_criterion(criterion), "default")
        assert result.ok and result.meta.polish.accepted, result.meta.polish.reason
        assert result.meta.polish.optimizer["exact_kkt_residual"] < polish_module.EXACT_KKT
    assert widenings == []


def test_a_start_bound_for_a_higher_optimum_than_one_found_before_is_not_refined_on_exact_data():
    """A seed bound for a higher optimum than one found before is not refined on exact node data.

    The Panda's default seed (local disturbance minimisation): its knot-table optimum fails the first-order
    conditions on exact node data, so its polish goes on there — unless ``above`` (the objective of a motion
    found before) is at or below the exact objective at that optimum, where the table's model is accurate
    (1e-4 here): the exact phase would refine a start bound for a higher optimum, and is left out.
    """
    from jdt_pin.dp import driver
    from jdt_pin.dp.discretisation import discretise

    problem = load_problem("panda")
    grid = problem.grid("default")
    lattice = discretise(problem, grid)
    table = driver._knot_table(problem, grid, lattice, False, None)
    times = lattice.times
    seed = evaluate_motion(problem, times, *seed_motion(problem, times, "local_disturbance"),
                           problem_meta(problem, "seed"))
    full = polish_module.polish(problem, seed, grid, table)
    report = full.meta.polish.optimizer
    assert full.meta.polish.accepted and report["exact_rounds"] and "exact_skipped" not in report
    cut = polish_module.polish(problem, seed, grid, table, above=full.objective)
    cut_report = cut.meta.polish.optimizer
    assert cut.meta.polish.accepted and cut_report["exact_skipped"] and cut_report["exact_rounds"] is None
    assert cut_report["kkt_residual"] < KKT  # the table phase itself converged
    assert cut_report["model_error"] <= polish_module.EXACT_MODEL_ERROR
    assert full.objective <= cut.objective
    higher = polish_module.polish(problem, seed, grid, table, above=2.0 * cut.objective)  # not bound higher
    assert "exact_skipped" not in higher.meta.polish.optimizer
    assert higher.objective == pytest.approx(full.objective, rel=1e-12)
