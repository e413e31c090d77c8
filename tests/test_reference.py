"""Against an independent reference: CasADi + IPOPT on the same discretised problem (scripts/ipopt_reference.py).

The reference derives the planar arm's dynamics from its Lagrangian and
imposes the task as equality constraints, with nothing of jdt_pin but the
path's samples; its motion is re-evaluated by jdt_pin's evaluator. So these
tests check the DP + polish against a local optimum found independently, and
the exact node data the polish finishes on against the evaluator.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from jdt_pin import solve
from jdt_pin.dp.exact import ExactNodes

casadi = pytest.importorskip("casadi")
sys.path.insert(0, str(ROOT / "scripts"))
import bench_local  # noqa: E402
from ipopt_reference import ChainDynamics, ipopt_reference, planar_chain  # noqa: E402


def test_the_references_dynamics_agree_with_pinocchio(coarse_problem, rng):
    robot = coarse_problem.robot
    dyn = ChainDynamics(planar_chain(robot.urdf_xml, "tool"))
    assert np.allclose(dyn.constant_inertia, robot.constant_inertia(), rtol=1e-12, atol=1e-12)
    for _ in range(5):
        q, v, a = rng.uniform(-3, 3, (3, robot.nv))
        assert np.allclose(np.array(dyn.torque(q, v, a)).ravel(), robot.inverse_dynamics(q, v, a), atol=1e-9)


def test_dp_and_polish_reach_the_ipopt_optimum_on_the_papers_problem(coarse_problem, coarse_results):
    dp = coarse_results["disturbance"]
    ref = ipopt_reference(coarse_problem, "test")
    assert ref.status == "solved" and ref.result.ok
    # IPOPT's own objective (its dynamics) and the evaluator's (Pinocchio) agree
    assert ref.result.objective == pytest.approx(ref.objective, rel=1e-8)
    assert dp.objective <= ref.result.objective * (1 + 1e-5)


@pytest.fixture(scope="module")
def corner_case():
    """bench_local's first arm (seed 1), torque criterion: its optimum runs along a fold of the elbow."""
    case = bench_local.draw_case(np.random.default_rng(1), "arms")
    folder = Path(tempfile.mkdtemp())
    return bench_local.build(folder, case, 0).with_criterion("torque")


def test_dp_and_polish_reach_the_optimum_next_to_an_infeasible_region(corner_case):
    """Before the knot table was flooded past its seed and its stencils shifted, DP + polish ended 20 % above."""
    grid = corner_case.grid("auto")
    result = solve(corner_case, grid)
    ref = ipopt_reference(corner_case, grid, start=result)
    assert result.ok and ref.result.ok
    assert result.objective <= ref.result.objective * (1 + 1e-4), (result.objective, ref.result.objective)


def test_exact_nodes_match_inverse_kinematics_and_node_polynomials(corner_case):
    grid = corner_case.grid("auto")
    result = solve(corner_case, grid, polish=False)
    rmap = corner_case.redundancy
    nodes = ExactNodes(rmap, result.t, result.q)
    x = result.q[:, rmap.independent_index]
    data = nodes.points(np.concatenate([result.t, result.t]), np.concatenate([x, x]))  # repeats solved once
    assert data.ok.all()
    assert np.allclose(data.coords[: len(result.t)], corner_case.robot.coordinates(result.q), atol=1e-9)
    k = len(result.t) // 2
    direct = rmap.dynamics_polynomials(result.q[k:k + 1], result.t[k])
    w, a = result.qd[k, rmap.independent_index], result.qdd[k, rmap.independent_index]
    tau = data.poly.torque(w[None, :], a[None, :])  # every point at this motion's (w, a)
    assert np.allclose(tau[k], direct.torque(w[None, :], a[None, :])[0], rtol=1e-8, atol=1e-8)
    assert np.allclose(tau[k], result.tau[k], rtol=1e-6, atol=1e-6)



def test_exact_difference_stencils_follow_the_tangent_as_accurately_as_solving_each_point(corner_case, monkeypatch):
    """A point and its +-h shifts: the centre solved, the shifts along dq/dx; derivatives as from solving each."""
    from jdt_pin.dp import exact

    grid = corner_case.grid("auto")
    result = solve(corner_case, grid, polish=False)
    rmap, n, h = corner_case.redundancy, len(result.t), 1e-6
    x = result.q[:, rmap.independent_index]
    ts, xs = np.tile(result.t, 3), np.concatenate([x, x + h, x - h])
    stepped = ExactNodes(rmap, result.t, result.q).points(ts, xs)
    monkeypatch.setattr(exact, "TANGENT_RADIUS", 0.0)  # every point solved by inverse kinematics
    solved = ExactNodes(rmap, result.t, result.q).points(ts, xs)
    assert stepped.ok.all() and solved.ok.all()
    w, a = result.qd[:, rmap.independent_index], result.qdd[:, rmap.independent_index]
    ta, tb = (p.disturbance(np.tile(w, (3, 1)), np.tile(a, (3, 1))) for p in (stepped.poly, solved.poly))
    np.testing.assert_allclose(ta, tb, rtol=0, atol=1e-8 * np.abs(tb).max())
    slope_a, slope_b = ((t[n:2 * n] - t[2 * n:]) / (2 * h) for t in (ta, tb))
    np.testing.assert_allclose(slope_a, slope_b, rtol=0, atol=1e-6 * np.abs(slope_b).max())

def test_a_dp_motion_outside_the_tables_centred_region_is_polished_on_exact_data():
    """bench_local's first r = 2 arm (seed 1), P1: the DP's motion runs where only shifted stencils reach.

    The table phase's smooth model is not defined there (it called the DP's 1016 a 3222); the polish runs
    on exact node data from the start and ends at a local optimum IPOPT started from it does not improve.
    """
    case = bench_local.draw_case(np.random.default_rng(1), "r2")
    problem = bench_local.build(Path(tempfile.mkdtemp()), case, 0)
    grid = problem.grid("auto")
    result = solve(problem, grid)
    polish = result.meta.polish
    assert result.ok and polish.accepted, polish.reason
    assert polish.optimizer["model_error"] is None and polish.optimizer["exact_rounds"] >= 1
    assert polish.optimizer["objective_model_before"] == pytest.approx(polish.objective_before, rel=1e-6)
    assert result.objective < 0.5 * polish.objective_before
    ref = ipopt_reference(problem, grid, start=result)
    assert ref.result.ok
    assert result.objective <= ref.result.objective * (1 + 1e-3), (result.objective, ref.result.objective)
