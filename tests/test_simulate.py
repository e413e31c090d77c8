"""Independent-joint-control simulation and `jdt compare`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import PLANAR3_TOML, ROBOTS, base_toml, write_toml

from jdt_pin import JdtPinError, load_problem, load_result
from jdt_pin.analysis.refine import refine
from jdt_pin.analysis.simulate import ServoGains, simulate
from jdt_pin.app.cli import main
from jdt_pin.schemes.local import local_acceleration, run_baseline


def test_perfect_model_and_zero_gains_reproduce_the_reference(coarse_results):
    for result in coarse_results.values():
        sim = simulate(result, ServoGains(wn=0.0), feedforward="model", hold=False)
        assert max(sim.metrics["max_error"]) < 1e-8
        assert sim.metrics["dt"] <= 1e-3


def test_pd_at_rest_stays_at_rest(coarse_results):
    result = coarse_results["disturbance"]
    n = len(result.t)
    rest = replace(result, q=np.repeat(result.q[:1], n, axis=0), qd=np.zeros_like(result.qd),
                   qdd=np.zeros_like(result.qdd))
    sim = simulate(rest, ServoGains(wn=15.0, zeta=0.8))
    assert np.max(np.abs(sim.q - result.q[0])) < 1e-12
    assert np.max(np.abs(sim.tau)) < 1e-9


def test_feedback_rejects_the_disturbance(coarse_results):
    result = coarse_results["torque"]
    soft = simulate(result, ServoGains(wn=10.0))
    stiff = simulate(result, ServoGains(wn=40.0))
    assert 0.0 < stiff.metrics["ee_rms"] < soft.metrics["ee_rms"]
    assert np.all(np.array(stiff.metrics["rms_error"]) < np.array(soft.metrics["rms_error"]))


def test_compare_prints_every_result_and_tracking_rows(coarse_results, tmp_path, capsys):
    paths = [str(r.save(tmp_path / f"{c}.npz")) for c, r in coarse_results.items()]
    assert main(["simulate", paths[0]]) == 0
    assert "end effector off the path" in capsys.readouterr().out
    assert main(["compare", *paths]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    assert "disturbance" in header and "torque" in header
    assert "tracking error RMS joint1" in out and "—" in out  # only the first was simulated
    assert (tmp_path / "compare_P1.png").exists()
    assert main(["simulate", paths[0], "--wn", "1", "2"]) == 2
    assert "one value or 3" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["min_velocity", "local_torque", "local_disturbance"])
def test_local_baselines_track_the_task(method, paper):
    problem = load_problem(PLANAR3_TOML)
    result = run_baseline(problem, method, n_samples=41)
    assert result.status == "ok", result.reason
    assert result.meta.max_task_error < 1e-6
    np.testing.assert_allclose(result.x, result.x_des, atol=1e-6)
    np.testing.assert_allclose(result.q[0], problem.q0, atol=1e-12)


def test_local_minimisers_are_locally_optimal(paper):
    """At each instant, the local scheme's acceleration beats any other one that satisfies the task."""
    problem = load_problem(PLANAR3_TOML)
    robot, rmap = problem.robot, problem.redundancy
    accel = local_acceleration(problem, "disturbance")
    q = robot.configuration(np.array([0.1, 0.7, 0.4]))
    sol = rmap.solve([0.4], 0.5, q)
    v = rmap.velocity_map(sol.q, 0.5)[0] + rmap.velocity_map(sol.q, 0.5)[1] @ [0.3]
    a = accel(robot.coordinates(sol.q), v, 0.5)
    _, A1 = rmap.acceleration_map(sol.q, v, 0.5)
    best = np.sum(robot.disturbance_torque(sol.q, v, a) ** 2)
    for du in np.linspace(-5, 5, 11):
        other = a + A1[:, 0] * du
        assert np.sum(robot.disturbance_torque(sol.q, v, other) ** 2) >= best - 1e-9


@pytest.mark.parametrize("criterion", ["disturbance", "torque"])
def test_refinement_smooths_without_raising_the_objective_beyond_its_bound(coarse_problem, coarse_results, criterion):
    """Stated bound: the refined motion's ∫P is at most 1 % above the DP motion's; no torque jump inside (0, T).

    Both integrals are taken along the continuous motion, on the paper's problem, for P1 and P2.
    """
    problem = coarse_problem.with_criterion(criterion)
    dp = coarse_results[criterion]
    refined = refine(problem, dp, "test")
    r = refined.meta.refinement
    assert refined.ok and r.optimizer["success"]
    assert r.continuous_after <= 1.01 * r.continuous_before
    assert r.jumps_before.interior > 0.1
    assert r.jumps_after.interior < 1e-9
    assert dp.meta.refinement is None and dp.meta.continuous is None  # the DP result is left as it was
    np.testing.assert_allclose(refined.x, refined.x_des, atol=1e-6)
    np.testing.assert_allclose(refined.qd[[0, -1]], 0.0, atol=1e-9)
    assert np.all(np.abs(refined.tau[:-1, 2]) <= 10.0 + 1e-3)  # the control bound


def test_refinement_with_rest_ends_has_no_torque_step(coarse_problem, coarse_results):
    problem = coarse_problem.with_criterion("torque")
    refined = refine(problem, coarse_results["torque"], "test", ends="rest")
    jumps = refined.meta.torque_jumps
    assert refined.ok
    assert refined.meta.refinement.jumps_before.start > 1.0  # the DP's step, for contrast
    assert jumps.start < 1e-6 and jumps.end < 1e-6
    with pytest.raises(JdtPinError, match="'free', 'rest'"):
        refine(problem, coarse_results["torque"], "test", ends="smooth")


def test_cli_solve_refine(tmp_path, capsys):
    path = write_toml(tmp_path, base_toml())
    out = tmp_path / "r.npz"
    assert main(["solve", str(path), "--preset", "tiny", "-o", str(out), "--quiet", "--refine"]) == 0
    out_text = capsys.readouterr().out
    assert "refined (ok): objective" in out_text and "largest torque jump inside (0, T)" in out_text
    refined = load_result(tmp_path / "r_refined.npz")
    assert refined.meta.motion.kind == "cubic_bspline"
    assert load_result(out).meta.torque_jumps is not None  # the DP file, re-saved with its annotations


def test_cli_refine_refuses_two_independent_joints_before_solving(tmp_path, capsys):
    out = tmp_path / "never.npz"
    assert main(["solve", str(ROBOTS / "planar4.toml"), "--refine", "-o", str(out), "--quiet"]) == 2
    assert "one independent joint" in capsys.readouterr().err
    assert not out.exists()


def test_a_local_baseline_that_breaks_down_is_a_diverged_result(tmp_path):
    """A run whose Jacobian goes non-finite inside an integration step ends as ``diverged``, not a traceback."""
    import sys

    from conftest import ROOT

    sys.path.insert(0, str(ROOT / "scripts"))
    from make_planar_arm_urdf import planar_arm_urdf

    from jdt_pin.problem.file import problem_from_dict

    (tmp_path / "arm.urdf").write_text(planar_arm_urdf("arm", [1.0519, 0.71224, 0.81745], [3.3404, 6.0311, 4.0346]))
    spec = {
        "name": "breaks", "robot": {"urdf": "arm.urdf", "ee_frame": "tool", "gravity": False},
        "initial": {"unit": "rad", "joints": {"joint1": -1.49342933, "joint2": -1.75065641, "joint3": -0.61485548}},
        "task": {"kind": "planar", "waypoints": ["initial", [0.14407219, 0.64072589]], "duration": 1.58718491},
        "redundancy": {"independent_joints": ["joint3"]},
    }
    result = run_baseline(problem_from_dict(spec, base_dir=tmp_path), "local_disturbance", n_samples=101)
    assert result.status == "diverged", result.reason
    assert 1 < len(result.t) < 101 and "t = " in result.reason


@pytest.fixture(scope="module")
def panda_feedforward():
    """The Panda's coarse problem solved with and without servos that feed gravity forward."""
    from jdt_pin import solve

    problem = load_problem(ROBOTS / "panda.toml")
    fed = problem.with_gravity_feedforward(True)
    return problem, fed, solve(problem, "coarse"), solve(fed, "coarse")


def test_gravity_feedforward_takes_gravity_out_of_the_disturbance(panda_feedforward, tmp_path):
    problem, fed, plain, result = panda_feedforward
    assert fed.robot.gravity_feedforward and not problem.robot.gravity_feedforward
    # the node polynomials: the disturbance's constant term loses g(q), nothing else changes
    q = plain.q[len(plain.q) // 2]
    t = float(plain.t[len(plain.t) // 2])
    a, b = problem.redundancy.dynamics_polynomial(q, t), fed.redundancy.dynamics_polynomial(q, t)
    g = problem.robot.disturbance_model.gravity_torque(q[None])[0]
    np.testing.assert_allclose(b.taud0, a.taud0 - g, atol=1e-9)
    for name in ("taud1", "taud2", "taud_u", "tau0", "tau_u"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), atol=1e-12, err_msg=name)
    # the results: tau_d = tau - D̂ q̈ - g(q), P1 without the gravity that dominated it
    assert plain.ok and result.ok
    d_hat = fed.robot.constant_inertia()
    np.testing.assert_allclose(result.tau_d, result.tau - d_hat * result.qdd - result.tau_g, atol=1e-9)
    np.testing.assert_allclose(plain.tau_d, plain.tau - d_hat * plain.qdd, atol=1e-9)
    assert result.objective < 0.01 * plain.objective and plain.meta.gravity_share > 0.99
    again = load_result(result.save(tmp_path / "fed.npz"))
    assert again.robot.gravity_feedforward and again.meta.gravity_share is None
    assert "the servos feed gravity forward: tau_d and P1 exclude g(q)" in again.summary()


def test_a_servo_that_feeds_gravity_forward_does_not_sag(panda_feedforward):
    """simulate: the fed-forward result is simulated with g(q) fed forward (its default), far better tracked."""
    _, _, _, result = panda_feedforward
    fed = simulate(result)
    constant = simulate(result, feedforward="constant")
    assert fed.metrics["feedforward"] == "gravity" and constant.metrics["feedforward"] == "constant"
    assert fed.metrics["ee_max"] < 0.1 * constant.metrics["ee_max"], (fed.metrics["ee_max"],
                                                                      constant.metrics["ee_max"])
    with pytest.raises(JdtPinError, match="unknown feedforward 'gravity_too'"):
        simulate(result, feedforward="gravity_too")


def test_gravity_feedforward_in_the_problem_file_and_the_cli(tmp_path, capsys):
    text = (ROBOTS / "panda.toml").read_text().replace('urdf = "', 'urdf = "' + str(ROBOTS) + "/") \
        if 'urdf = "' in (ROBOTS / "panda.toml").read_text() else (ROBOTS / "panda.toml").read_text()
    path = write_toml(tmp_path, text.replace("[robot]", "[robot]\ngravity_feedforward = true", 1), "fed.toml")
    assert load_problem(path).robot.gravity_feedforward
    bad = write_toml(tmp_path, text.replace("[robot]", '[robot]\ngravity_feedforward = "yes"', 1), "bad.toml")
    with pytest.raises(JdtPinError, match=r"\[robot\].gravity_feedforward must be true or false"):
        load_problem(bad)
    out = tmp_path / "f.npz"
    assert main(["solve", "panda", "--preset", "coarse", "--gravity-feedforward", "-o", str(out), "--quiet"]) == 0
    assert "the servos feed gravity forward" in capsys.readouterr().out
    assert load_result(out).meta.robot.gravity_feedforward
