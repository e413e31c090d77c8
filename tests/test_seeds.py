"""Local seeds polished beside the DP's motion: their motions, their names, and a solve one of them wins."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import fold_start_arm, planar_arm_problem, start_on_fold_arm

import jdt_pin.dp.driver as driver
import jdt_pin.dp.table as table_module
from jdt_pin import ArgumentError, load_problem, solve
from jdt_pin.dp.polish import control_violation
from jdt_pin.dp.seeds import FALLBACK, SEEDS, SEEDS_ND, SEEDS_R1, fallback_seeds, seed_motion, seed_names
from jdt_pin.problem.grid import JointGrid, Range
from jdt_pin.results.result import load_result
from jdt_pin.schemes.local import run_baseline


def test_seed_names_default_per_r_and_reject_unknown_names():
    planar3, planar4 = load_problem("planar3"), load_problem("planar4")
    assert seed_names(planar3, None) == SEEDS_R1 == ("local_disturbance", "min_velocity")
    assert seed_names(planar4, None) == SEEDS_ND
    assert seed_names(planar4, "none") == () and seed_names(planar4, ()) == ()
    assert seed_names(planar3, "held, min_velocity,held") == ("held", "min_velocity")
    with pytest.raises(ArgumentError, match="unknown seed.*'hold'.*valid choices"):
        seed_names(planar4, ["held", "hold"])
    with pytest.raises(ArgumentError, match="seeds must be a sequence"):
        seed_names(planar4, 3)
    with pytest.raises(ArgumentError, match="seeds are polished"):  # before any work
        solve(planar4, polish=False, seeds=("held",))


@pytest.mark.parametrize("name", SEEDS)
def test_a_seed_is_a_motion_of_the_dps_discretisation(name):
    """At rest at both ends, constant acceleration per step; a local scheme's seed keeps its velocities."""
    problem = load_problem("planar4")
    N, dt = problem.grid("default").stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    x, w, a = seed_motion(problem, times, name)
    rmap = problem.redundancy
    assert x.shape == w.shape == a.shape == (N + 1, rmap.r)
    np.testing.assert_allclose(x[0], rmap.independent_coordinates(problem.q0), atol=1e-12)
    assert np.all(w[[0, -1]] == 0.0) and np.all(a[-1] == 0.0)
    np.testing.assert_allclose(x[1:], x[:-1] + w[:-1] * dt + 0.5 * a[:-1] * dt**2, atol=1e-12)
    np.testing.assert_allclose(w[1:], w[:-1] + a[:-1] * dt, atol=1e-9)
    if name == "held":
        assert np.all(w == 0.0)
    else:
        baseline = run_baseline(problem, name, n_samples=N + 1)  # its own 1 ms steps: the seed's are coarser
        np.testing.assert_allclose(w[:-1], baseline.qd[:-1, rmap.independent_index], atol=1e-4)
        assert np.abs(w).max() > 1e-3  # the scheme moves the independent joints


def test_a_seed_wins_where_the_dps_lattice_misses_the_basin(tmp_path):
    """A random 4R arm (``scripts/bench_local.py --family r2`` seed 1, case 7, P2) whose optimum whips the wrist.

    The local optimum reaches 9.5 rad/s and 75 rad/s² along the edge of the inverse kinematics' fold; the
    DP's lattice spans ±3.6 rad/s and ±9.5 rad/s², and its own end polishes to 2762.6. The seed of local
    disturbance minimisation polishes to 469.4: the solve returns it and says so.
    """
    lengths = [0.8671482208767473, 0.566709047217165, 0.9476099738314662, 0.7090931821537538]
    masses = [5.036840529445848, 3.743839025083002, 6.8520396241603025, 5.762973001513523]
    q0 = [0.7734210972690865, 0.4665274564012542, 0.9326653526638942, -1.2553129704656911]
    end, duration = [1.9579871331542322, 0.8730413417613074], 1.4966015617272992
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque")
    result = solve(problem, "auto", candidates=0, seeds=("local_disturbance",))
    assert result.ok
    info = result.meta.candidates
    own, (seed,) = info["own"], info["seeds"]
    assert info["chosen_seed"] == "local_disturbance" and info["chosen"] is None
    assert seed["status"] == "ok" and result.objective == pytest.approx(seed["objective"], rel=1e-12)
    assert result.objective < 0.5 * own["objective"]
    assert result.meta.objective_dp is None  # not a DP motion: no DP prediction
    summary = result.summary()
    assert "returned: the seed 'local_disturbance'" in summary and "seed motion (local_disturbance)" in summary
    assert load_result(result.save(tmp_path / "r.npz")).meta.candidates == info  # the file keeps it


def test_a_solve_with_several_motions_shows_their_progress(capsys):
    """One bar over the DP's ends and the seeds (their polishes are most of an r = 2 solve's time)."""
    result = solve(load_problem("planar4"), "coarse", progress=True, candidates=1, seeds=("held",))
    assert result.ok
    err = capsys.readouterr().err
    assert "motions: forward, evaluate, polish (2 DP ends, 1 seed)" in err


def test_seeds_still_run_where_the_dps_lattice_holds_no_motion(tmp_path, monkeypatch):
    """A random 4R arm with an elbow stop (``bench_local.py --family r2-stops`` seed 1, case 1, P1).

    Its start lies next to the inverse kinematics' fold in (q3, q4): the knots around it fail, so without
    the knot table's edge band (switched off here) the DP has no motion at all. The seeds do not need
    the lattice: the solve returns the best valid one, and says what the DP found.
    """
    monkeypatch.setattr(table_module, "EDGE_KNOTS", -1)
    problem = fold_start_arm(tmp_path, "disturbance")
    alone = solve(problem, "auto", candidates=0, seeds=())
    assert alone.status == "infeasible" and "at t = 0 s (the start)" in alone.meta.reason
    result = solve(problem, "auto", candidates=0)
    assert result.ok
    info = result.meta.candidates
    assert info["own"]["status"] == "infeasible" and info["own"]["reason"] == alone.meta.reason
    assert info["own"]["objective"] is None and info["own"]["objective_dp"] is None
    valid = [row for row in info["seeds"] if row["status"] == "ok"]
    assert valid and result.objective == pytest.approx(min(row["objective"] for row in valid), rel=1e-12)
    assert info["chosen_seed"] == min(valid, key=lambda row: row["objective"])["seed"]
    summary = result.summary()
    assert "the DP: no motion within the bounds" in summary and f"returned: the seed '{info['chosen_seed']}'" in summary
    assert load_result(result.save(tmp_path / "r.npz")).meta.candidates == info


def fast_wrist_arm(folder):
    """A 3R arm with an elbow stop on a short task (``bench_local.py --family stops --seed 12``, case 3, P2).

    Its grid is the planar3 ``default`` preset scaled to the task's 0.61 s (wrist speeds ±5.2 rad/s,
    torques ±10 N·m). Within ±10 N·m the wrist must swing at up to 8.4 rad/s: no motion of the
    lattice joins the start to rest, though a motion within every bound exists (IPOPT: 6697.49).
    """
    lengths = [0.5633716848750745, 0.6376673971882125, 0.539171490963197]
    masses = [2.1023416820437397, 3.2400543214387296, 11.213472356634988]
    q0 = [1.2285491139859577, 1.129051472455574, -1.381569779032071]
    end, duration = [-0.9226971943631417, 0.913688218512941], 0.6106219974979152
    problem = planar_arm_problem(folder, lengths, masses, q0, end, duration, "torque",
                                 [None, (0.9025817414476904, 3.141592653589793), None], independent=("joint3",))
    return problem, scaled_preset(problem)


def scaled_preset(problem):
    """The planar3 ``default`` preset scaled to ``problem``'s duration (``bench_local.py --preset scaled``)."""
    base = load_problem("planar3").grid("default")
    factor = 1.01 / problem.task.duration
    g = base.joints["joint3"]
    joint = JointGrid(g.position, Range(g.velocity.lower * factor, g.velocity.upper * factor,
                                        g.velocity.step * factor), g.control)
    return replace(base, joints={"joint3": joint}, dt=base.dt / factor, knot_dt=base.knot_dt / factor)


def test_where_the_lattice_holds_no_motion_the_held_joint_is_polished_from_where_it_stands(tmp_path):
    """The lattice's velocity range is a discretisation, not a bound: a motion beyond it is found by the polish.

    The held wrist needs 45 N·m (outside the grid's ±10 N·m), so as a seed it would not be polished; where
    the DP has no motion and no constraint empties a stage, it is the start left, repaired by the polish.
    """
    problem, grid = fast_wrist_arm(tmp_path)
    assert fallback_seeds(problem, None, True) == FALLBACK == ("held", *SEEDS_R1)
    assert fallback_seeds(problem, "none", True) == () and fallback_seeds(problem, None, False) == ()
    alone = solve(problem, grid, seeds="none")
    assert alone.status == "infeasible" and "no motion joins the start to rest" in alone.meta.reason
    result = solve(problem, grid)
    assert result.ok and result.meta.candidates["chosen_seed"] == "held"
    assert result.meta.candidates["own"]["reason"] == alone.meta.reason
    assert control_violation(problem, grid, result) == ""
    assert np.abs(result.qd[:, 2]).max() > grid.joints["joint3"].velocity.upper  # off the lattice
    assert result.meta.polish.accepted and result.objective < 1.01 * 6697.49  # IPOPT, same discretisation


def test_a_dp_motion_past_a_joint_stop_is_repaired_by_its_own_polish(tmp_path):
    """``bench_local.py --family stops --seed 13 --preset scaled``, case 7, P2 (T = 1.91 s).

    The DP's motion breaks the elbow's limit. Its polish used to break it too, and the held joint (the
    fallback seed) was the start left (2349.97). Since the viability margins decide the DP's landings,
    the polish of the DP's own motion keeps the limit and reaches the bench's best local start (2349.93)
    with no seed.
    """
    lengths = [0.9641776190943381, 0.5728385341410183, 1.11530028078736]
    masses = [8.965005366202053, 4.540211633818247, 11.035125676381213]
    q0 = [2.375524394549415, -1.2317185755498508, -0.6198884763242184]
    end, duration = [-1.282703299840191, 1.670845545156104], 1.9143516926953017
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque",
                                 [None, (-1.6187470578810241, 3.141592653589793), None], independent=("joint3",))
    grid = scaled_preset(problem)
    dp = solve(problem, grid, seeds="none", polish=False)
    assert dp.status == "constraint_violation" and "joint position limits" in dp.meta.reason
    result = solve(problem, grid)
    info = result.meta.candidates or {}  # the DP's own end (no seed, or one that did not beat it)
    assert result.ok and info.get("chosen_seed") is None and info.get("chosen") is None
    assert result.objective < 1.001 * 2349.93


def test_a_start_next_to_the_fold_is_a_node_of_the_dps_lattice(tmp_path):
    """The same arm (P2) with the knot table's edge band: the start's node is solved exactly.

    The knots around the start fail; without the band (the test above) the lattice holds no motion.
    """
    problem = fold_start_arm(tmp_path, "torque")
    result = solve(problem, "auto", candidates=0, seeds=())
    assert result.ok and result.meta.polish is not None
    assert result.meta.polish.objective_before > result.objective  # the DP's motion, polished


def test_for_r1_a_seed_competes_after_the_checks_of_the_dps_motion(tmp_path, monkeypatch):
    """A 3R arm with its shoulder independent (``bench_local.py --independent 1 --seed 21``, case 3, P2).

    The DP's own motion, once checked against its prediction (it missed it: the solve was repeated on finer
    positions) and its end's cost-to-come, polishes to 121.85; the motion of local disturbance minimisation
    polishes to 87.23. The seed is polished once, after those checks (a seed's win used to stand in for the
    end's check, and a retried solve polished it twice).
    """
    lengths = [0.7871621375758501, 0.518987998707087, 0.5082145912829485]
    masses = [2.104070601717452, 10.80124132286718, 6.1485767337244965]
    q0 = [2.616976015608085, -1.2635882153745421, 0.16546079791063573]
    end, duration = [0.11171990007704724, 1.2475217720203156], 1.7116496321676735
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque", independent=("joint1",))
    calls = []
    monkeypatch.setattr(driver, "seed_motion", lambda *args: calls.append(args[2]) or seed_motion(*args))
    result = solve(problem, "auto")  # the default seeds: the checks flagged the lattice (a retry ran)
    assert calls == list(SEEDS_R1) and driver.flagged(result) and result.meta.retry
    info = result.meta.candidates
    assert result.ok and info["chosen_seed"] == "local_disturbance" and info["chosen"] is None
    seed = info["seeds"][0]
    assert seed["status"] == "ok" and result.objective == pytest.approx(seed["objective"], rel=1e-12)
    own = info["own"]  # the DP's motion after its checks: the end's check ran on it, not on the seed's
    assert own["status"] == "ok" and own["objective"] == pytest.approx(result.meta.other_end["objective"], rel=1e-12)
    assert result.objective < 0.8 * own["objective"]
    assert result.objective < 1.001 * 87.30
    assert result.meta.timings["seeds"] > 0.0 and result.meta.objective_dp is None
    assert load_result(result.save(tmp_path / "r.npz")).meta.candidates == info


def test_for_r1_the_default_seed_is_left_out_where_the_checks_find_the_lattice_resolves_the_problem(monkeypatch):
    """planar3: the DP's motion keeps its prediction and ends in the lowest valley of its cost-to-come."""
    calls = []
    monkeypatch.setattr(driver, "seed_motion", lambda *args: calls.append(args[2]) or seed_motion(*args))
    problem = load_problem("planar3")
    result = solve(problem)
    assert result.ok and not driver.flagged(result) and result.meta.candidates is None and calls == []
    asked = solve(problem, seeds="local_disturbance")  # asked for, it runs: and stops in the DP's basin
    (seed,) = asked.meta.candidates["seeds"]
    assert calls == ["local_disturbance"] and seed["joined"] is not None
    assert asked.meta.candidates["chosen_seed"] is None and asked.objective == result.objective


def test_for_r1_the_minimum_velocity_seed_wins_where_the_lattice_misses_its_basin(tmp_path):
    """A shoulder starting on a fold (``bench_local.py --independent 1 --seed 43``, case 0, P2).

    The DP's motion costs 5895.7 against its prediction 263.5 (flagged); its retried, polished motion 218.30,
    the local-disturbance seed's polish stops in its basin; the minimum-velocity seed's reaches 199.20, the
    best local start's.
    """
    result = solve(start_on_fold_arm(tmp_path, "torque"), "auto")
    info = result.meta.candidates
    assert result.ok and info["chosen_seed"] == "min_velocity" and result.meta.retry
    assert result.objective < 0.95 * info["own"]["objective"]
    assert result.objective < 1.001 * 199.203


def test_where_the_dps_motion_crosses_a_fold_the_schemes_motions_are_polished_from_where_they_stand(tmp_path):
    """No DP motion is valid (it changes IK branch), and the held wrist breaks the limits: the schemes' seeds run."""
    from conftest import drawn_arm

    from jdt_pin.analysis.local import start_motion
    from jdt_pin.dp.discretisation import discretise
    from jdt_pin.dp.driver import _knot_table
    from jdt_pin.dp.polish import polish
    from jdt_pin.results.evaluate import evaluate_motion, problem_meta

    problem = drawn_arm(tmp_path, "fold_crossing", "disturbance")
    grid = scaled_preset(problem)
    result = solve(problem, grid)
    info = result.meta.candidates
    assert info["own"]["status"] == "ik_failed"  # the DP's own motion
    assert [row["seed"] for row in info["seeds"]] == list(FALLBACK)
    assert result.ok and info["chosen_seed"] in SEEDS_R1
    # an independent local optimum on the same samples: the SQP polish from a quintic wrist move of +0.5 rad
    lattice = discretise(problem, grid)
    table = _knot_table(problem, grid, lattice, False, None)
    x0 = problem.redundancy.independent_coordinates(problem.q0)
    start = evaluate_motion(problem, lattice.times, *start_motion(lattice.times, x0, np.array([0.5])),
                            problem_meta(problem, "local-start"))
    local = polish(problem, start, grid, table)
    assert local.ok and result.objective <= local.objective * (1 + 1e-6)


def _seed_start(problem):
    """``problem``'s scaled preset, its knot table and the local-disturbance seed evaluated as a solve does."""
    from jdt_pin.dp.discretisation import discretise
    from jdt_pin.results.evaluate import problem_meta

    grid = scaled_preset(problem)
    lattice = discretise(problem, grid)
    table = driver._knot_table(problem, grid, lattice, False, None)
    times = lattice.times
    start = driver._evaluated(problem, table, grid, times, seed_motion(problem, times, "local_disturbance"),
                              problem_meta(problem, "seed"), False, {}, (), ())
    return grid, table, start

def test_a_fallback_seed_whose_table_phase_breaks_down_is_not_refined_on_exact_data(tmp_path):
    """``bench_local.py --gravity --preset scaled --seed 73``, case 4, P1: no method finds a valid motion.

    The local-disturbance seed leaves the grid's torque range (a start that is not valid); its polish on the
    knot table breaks down (a round diverges). The exact phase that used to follow took about 9 s and ended
    with the torque range broken all the same: from a start that is not valid, a table phase whose SQP broke
    down ends the polish.
    """
    from jdt_pin.dp.polish import polish
    from jdt_pin.results.meta import Status

    lengths = [1.0485730286672172, 1.026706779670222, 0.9948351593194268]
    masses = [5.336767550647103, 6.300873237780682, 5.4853530829729795]
    q0 = [-0.6838261497216518, -1.6427435430340434, -0.338702733797537]
    end, duration = [0.20263916173686836, -1.6513039985510134], 0.8752326362217673
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "disturbance",
                                 independent=("joint3",), gravity=True)
    grid, table, start = _seed_start(problem)
    assert start.status == Status.CONSTRAINT_VIOLATION and "torque" in start.reason
    polished = polish(problem, start, grid, table)
    report = polished.meta.polish.optimizer
    assert not polished.meta.polish.accepted and polished.status == Status.CONSTRAINT_VIOLATION
    assert report["message"].startswith("diverged") and "exact_left_out" in report
    assert report["exact_rounds"] is None and report["model_error"] is None  # no exact node data built
    # the same start taken as valid: the exact phase runs, and ends with the torque range broken all the same
    full = polish(problem, start.with_meta(status=Status.OK, reason=""), grid, table)
    full_report = full.meta.polish.optimizer
    assert full_report["exact_rounds"] and "exact_left_out" not in full_report
    assert not full.meta.polish.accepted and "breaks a bound" in full.meta.polish.reason


def test_a_polish_that_makes_no_progress_outside_the_rows_stops(tmp_path, monkeypatch):
    """``bench_local.py --family stops --preset scaled --seed 53``, case 5, P2: the local-disturbance seed.

    Its start breaks the elbow's stop, and SLSQP's rounds (each from a fresh frame) end where they began:
    the same objective, the same largest violation, every violated row in the working set. The run used to
    repeat such rounds until its round limit (6 rounds, 5.7 s); the second ends it, with the same outcome.
    """
    from jdt_pin.dp import polish as polish_module

    lengths = [0.8061760364527264, 0.5110288662913709, 1.0508626543534523]
    masses = [4.38136454735986, 6.025713930254088, 7.830051956374249]
    q0 = [0.4097035591382454, 1.6376817313663432, 0.9957231394985797]
    end, duration = [0.6666111446835247, 0.35701293957086866], 1.0258111416425848
    problem = planar_arm_problem(tmp_path, lengths, masses, q0, end, duration, "torque",
                                 [None, (-3.141592653589793, 1.7009330091276267), None], independent=("joint3",))
    grid, table, start = _seed_start(problem)
    assert not start.ok
    rounds = []
    real_minimize = polish_module.minimize

    def counted(*args, **kwargs):
        rounds.append(1)
        return real_minimize(*args, **kwargs)

    monkeypatch.setattr(polish_module, "minimize", counted)
    polished = polish_module.polish(problem, start, grid, table)
    report = polished.meta.polish.optimizer
    assert report["message"].startswith("stalled outside the rows") and report["rounds"] == 2
    stopped = len(rounds)
    # without the rule (no round counts as stalled) the rounds go on, and end no better
    rounds.clear()
    monkeypatch.setattr(polish_module, "STALLED", -np.inf)
    unstopped = polish_module.polish(problem, start, grid, table)
    assert len(rounds) > stopped and unstopped.meta.polish.optimizer["rounds"] > 2
    assert unstopped.status == polished.status and not unstopped.meta.polish.accepted
    assert unstopped.meta.polish.optimizer["objective_model"] >= report["objective_model"] * (1 - 1e-9)
