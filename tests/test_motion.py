"""The continuous motion behind a result: integrals and torque jumps, checked independently."""

from __future__ import annotations

import numpy as np
import pytest

from jdt_pin import load_result
from jdt_pin.analysis.motion import annotate, continuous_integrals, independent_motion, torque_jumps
from jdt_pin.analysis.refine import refine
from jdt_pin.results import empty_result


@pytest.fixture(scope="module")
def solved(coarse_problem, coarse_results):
    problem = coarse_problem.with_criterion("torque")
    dp = coarse_results["torque"]
    return problem, dp, refine(problem, dp, "test")


def _torques(problem, motion, times, q_start):
    """τ along ``motion`` at ``times``, solved from scratch with Pinocchio (no code shared with motion.py)."""
    rmap = problem.redundancy
    x, w, u = motion(times)
    out = []
    q = q_start
    for t, xk, wk, uk in zip(times, x, w, u):
        sol = rmap.solve(xk, float(t), q)
        assert sol.ok
        q = sol.q
        v, a = rmap.joint_motion(q, float(t), wk, uk)
        out.append(problem.robot.disturbance_terms(q[None], v[None], a[None]).torque[0])
    return np.array(out)


def _midpoint_integral(problem, result, n_sub=24):
    """∫P2 dt by the composite midpoint rule, a different quadrature from the Gauss-Legendre one."""
    times = result.t
    h = np.diff(times)[:, None] * (np.arange(n_sub) + 0.5) / n_sub
    tq = (times[:-1, None] + h).ravel()
    tau = _torques(problem, independent_motion(problem, result), tq, problem.q0)
    return float(np.sum(tau**2) * (times[1] - times[0]) / n_sub)


@pytest.mark.parametrize("which", ["dp", "refined"])
def test_continuous_integral_agrees_with_a_fine_midpoint_rule(solved, which):
    problem, dp, refined = solved
    result = dp if which == "dp" else refined
    gauss = continuous_integrals(problem, result).P2
    assert gauss == pytest.approx(_midpoint_integral(problem, result), rel=2e-3)
    assert gauss == pytest.approx(continuous_integrals(problem, result, order=5).P2, rel=1e-4)


def test_dp_motion_is_the_forward_pass_between_samples(solved):
    problem, dp, _ = solved
    ind = problem.redundancy.independent_index
    x, w, _ = independent_motion(problem, dp)(dp.t)
    np.testing.assert_allclose(x, problem.robot.coordinates(dp.q)[:, ind], atol=1e-9)
    np.testing.assert_allclose(w[:-1], dp.qd[:-1, ind], atol=1e-9)


def test_torque_jumps_match_one_sided_evaluation(solved):
    """A jump is what τ does across t_k: evaluated at t_k ± 1e-6 s, the DP's jumps stay, the refined motion's vanish."""
    problem, dp, refined = solved
    eps = 1e-6
    inner = dp.t[1:-1]
    for result, expected in ((dp, torque_jumps(problem, dp).interior), (refined, 0.0)):
        motion = independent_motion(problem, result)
        after = _torques(problem, motion, inner + eps, problem.q0)
        before = _torques(problem, motion, inner - eps, problem.q0)
        measured = float(np.max(np.abs(after - before)))
        assert measured == pytest.approx(expected, abs=0.02)
    assert torque_jumps(problem, dp).interior > 1.0


def test_step_at_the_start_is_the_first_torque(solved):
    problem, dp, _ = solved
    rest = problem.robot.disturbance_terms(dp.q[:1], 0 * dp.qd[:1], 0 * dp.qd[:1]).torque[0]
    assert torque_jumps(problem, dp).start == pytest.approx(np.max(np.abs(dp.tau[0] - rest)), rel=1e-9)


def test_spline_motion_survives_the_results_file(solved, tmp_path):
    problem, _, refined = solved
    loaded = load_result(refined.save(tmp_path / "refined.npz"))
    ind = problem.redundancy.independent_index
    x, _, u = independent_motion(problem, loaded)(loaded.t)
    np.testing.assert_allclose(x, problem.robot.coordinates(loaded.q)[:, ind], atol=1e-9)
    np.testing.assert_allclose(u[:-1], loaded.qdd[:-1, ind], atol=1e-9)
    assert loaded.meta.continuous == refined.meta.continuous


def test_annotate_returns_a_new_result_and_leaves_an_infeasible_one_alone(solved):
    problem, dp, _ = solved
    annotated = annotate(problem, dp)
    assert annotated.meta.continuous is not None and annotated.meta.torque_jumps is not None
    assert dp.meta.continuous is None  # unchanged
    empty = empty_result(problem, dp.meta.updated(status="infeasible"))
    assert annotate(problem, empty) is empty
