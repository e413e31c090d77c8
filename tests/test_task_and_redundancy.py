"""Task Jacobians, inverse kinematics along paths, rate maps and the exact polynomial structure."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import ROOT

import jdt_pin
from jdt_pin import CartesianPath, EndEffectorTask, JointNotFoundError, RedundancyError, RedundancyMap, TaskError

FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]
PANDA_Q = np.array([0.1, -0.4, 0.2, -2.0, 0.1, 1.7, 0.6])


@pytest.fixture(scope="module")
def panda():
    return jdt_pin.load_robot("panda", "panda_hand", locked_joints=FINGERS)


@pytest.fixture(scope="module")
def panda_pose_map(panda):
    start = panda.frame_placement(PANDA_Q)
    end = pin.SE3(start.rotation, start.translation + np.array([0.0, 0.3, -0.1]))
    task = EndEffectorTask(panda, CartesianPath.line(start, end, 2.0))
    return RedundancyMap(task, ["panda_joint3"])


@pytest.fixture(scope="module")
def planar4_map():
    robot = jdt_pin.load_robot(ROOT / "robots" / "planar4" / "planar4.urdf", "tool", gravity=False)
    q0 = robot.configuration(np.array([0.2, 0.5, 0.6, 0.4]))
    start = robot.frame_placement(q0).translation[:2]
    task = EndEffectorTask(robot, CartesianPath.line(start, start + [-0.4, 0.3], 1.5))
    return RedundancyMap(task, ["joint3", "joint4"]), q0


def _tangent_fd(robot, fun, q, h=1e-6):
    cols = []
    for i in range(robot.nv):
        dq = np.zeros(robot.nv)
        dq[i] = h
        cols.append((fun(pin.integrate(robot.model, q, dq)) - fun(pin.integrate(robot.model, q, -dq))) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("kind", ["position", "pose"])
def test_task_jacobian_drift_and_residual_vs_finite_differences(panda, panda_pose_map, kind, rng):
    task = EndEffectorTask(panda, panda_pose_map.task.path, kind=kind)
    q = panda.configuration(PANDA_Q + rng.uniform(-0.2, 0.2, 7))
    v = rng.uniform(-1, 1, 7)
    J = task.jacobian(q)
    assert J.shape == (task.dim, 7)
    # velocity of the frame: position derivative and world angular velocity
    h = 1e-6

    def placement(x):
        return panda.frame_placement(x, task.frame)

    Mp, Mm = placement(pin.integrate(panda.model, q, h * v)), placement(pin.integrate(panda.model, q, -h * v))
    lin = (Mp.translation - Mm.translation) / (2 * h)
    ang = pin.log3(Mp.rotation @ Mm.rotation.T) / (2 * h)
    np.testing.assert_allclose(J @ v, np.concatenate([lin, ang])[: task.dim], atol=1e-7)
    # drift = d/dt (J(q + t v) v) at t = 0
    Jv = lambda x: task.jacobian(x) @ v  # noqa: E731
    fd = (Jv(pin.integrate(panda.model, q, h * v)) - Jv(pin.integrate(panda.model, q, -h * v))) / (2 * h)
    np.testing.assert_allclose(task.drift(q, v), fd, atol=1e-6)
    # IK residual Jacobian
    t = 0.7
    _, Je = task.residual(q, t)
    np.testing.assert_allclose(Je, _tangent_fd(panda, lambda x: task.residual(x, t)[0], q), atol=1e-6)


def test_ik_tracks_the_paper_path_on_one_branch(paper, planar3):
    task, rmap, q0 = paper
    times = np.linspace(0.0, task.duration, 203)
    theta3 = np.deg2rad(30.0) + 0.4 * np.sin(3.0 * times)
    sols = rmap.trace(times, theta3, q0, max_jump=0.1)
    assert all(s.ok for s in sols), {s.status for s in sols}
    Q = np.array([s.q for s in sols])
    np.testing.assert_allclose(Q[0], q0, atol=1e-9)
    for t, q, th in zip(times, Q, theta3):
        np.testing.assert_allclose(planar3.frame_placement(q).translation[:2], task.reference(t).position, atol=1e-9)
        assert q[2] == pytest.approx(th, abs=1e-15)
    # continuous branch: bounded joint steps, elbow (joint 2) keeps its sign
    assert np.max(np.abs(np.diff(Q, axis=0))) < 0.05
    assert np.all(Q[:, 1] > 0)


def test_ik_pose_task_panda(panda, panda_pose_map):
    rmap = panda_pose_map
    times = np.linspace(0, rmap.task.duration, 41)
    sols = rmap.trace(times, np.full(41, PANDA_Q[2]), panda.configuration(PANDA_Q), max_jump=0.2)
    assert all(s.ok for s in sols)
    for t, s in zip(times, sols):
        ref = rmap.task.reference(t)
        M = panda.frame_placement(s.q)
        np.testing.assert_allclose(M.translation, ref.position, atol=1e-9)
        assert np.linalg.norm(pin.log3(M.rotation @ ref.rotation.T)) < 1e-9


def test_velocity_and_acceleration_maps_vs_finite_differences(paper):
    task, rmap, q0 = paper

    def theta3(t):
        return 0.5 + 0.3 * np.sin(4 * t), 1.2 * np.cos(4 * t), -4.8 * np.sin(4 * t)

    h = 1e-5
    for t in (0.2, 0.5, 0.81):
        times = np.array([t - h, t, t + h])
        sols = rmap.trace(times, [theta3(s)[0] for s in times], q0)
        qm, q, qp = (s.q for s in sols)
        motions = [rmap.joint_motion(s.q, tt, theta3(tt)[1], theta3(tt)[2]) for s, tt in zip(sols, times)]
        v, a = motions[1]
        np.testing.assert_allclose(v, (qp - qm) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(a, (motions[2][0] - motions[0][0]) / (2 * h), atol=1e-5)
        # the task is tracked at the velocity and acceleration level
        np.testing.assert_allclose(task.jacobian(q) @ v, task.reference(t).velocity, atol=1e-12)
        np.testing.assert_allclose(
            task.jacobian(q) @ a + task.drift(q, v), task.reference(t).acceleration, atol=1e-10
        )


def _check_polynomial(rmap, q, t, rng, n=20):
    robot = rmap.robot
    poly = rmap.dynamics_polynomial(q, t)
    for _ in range(n):
        w = rng.uniform(-3, 3, rmap.r)
        u = rng.uniform(-50, 50, rmap.r)
        v, a = rmap.joint_motion(q, t, w, u)
        np.testing.assert_allclose(poly.velocity(w), v, atol=1e-10)
        np.testing.assert_allclose(poly.acceleration(w, u), a, atol=1e-8)
        np.testing.assert_allclose(poly.torque(w, u), robot.inverse_dynamics(q, v, a), atol=1e-8)
        np.testing.assert_allclose(poly.disturbance(w, u), robot.disturbance_torque(q, v, a), atol=1e-8)
    # batched evaluation
    W = rng.uniform(-3, 3, (7, rmap.r))
    U = rng.uniform(-5, 5, (7, rmap.r))
    np.testing.assert_allclose(poly.torque(W, U)[3], poly.torque(W[3], U[3]), atol=1e-12)
    assert np.allclose(poly.tau2, np.swapaxes(poly.tau2, 1, 2))


def test_polynomial_structure_is_exact_r1(paper, rng):
    task, rmap, q0 = paper
    for t, th in ((0.0, 0.52), (0.4, 0.1), (0.77, -0.6)):
        sol = rmap.solve([th], t, q0)
        assert sol.ok
        _check_polynomial(rmap, sol.q, t, rng)


def test_polynomial_structure_is_exact_r2(planar4_map, rng):
    rmap, q0 = planar4_map
    sol = rmap.solve([0.9, 0.1], 0.6, q0)
    assert sol.ok
    _check_polynomial(rmap, sol.q, 0.6, rng)


def test_polynomial_structure_is_exact_with_gravity_pose_task(panda_pose_map, panda, rng):
    sol = panda_pose_map.solve([0.35], 1.1, panda.configuration(PANDA_Q))
    assert sol.ok
    _check_polynomial(panda_pose_map, sol.q, 1.1, rng, n=8)


def test_unreachable_node_is_a_status_not_nans(planar3):
    far = CartesianPath.line([1.9, 0.8], [3.0, 0.0], 1.0)  # 3 m > l1 + l2 + l3 = 2.3 m
    rmap = RedundancyMap(EndEffectorTask(planar3, far), ["joint3"])
    sol = rmap.solve([0.0], 1.0, planar3.configuration(np.deg2rad([0, 30, 30])))
    assert sol.status == "unreachable" and "did not converge" in sol.reason
    assert np.all(np.isfinite(sol.q))
    assert sol.iterations < rmap.max_iterations  # a stagnating error ends Newton early


def test_sigma_min_is_a_lower_bound_certifying_regular_nodes(paper, panda_pose_map, panda):
    _, planar_map, q0 = paper
    for m, q in ((planar_map, q0), (panda_pose_map, panda.configuration(PANDA_Q))):
        sol = m.solve(m.independent_coordinates(q), 0.0, q)
        assert sol.ok
        exact = np.linalg.svd(m.task.jacobian(sol.q)[:, m.dependent_index], compute_uv=False)[-1]
        assert m.singular_threshold <= sol.sigma_min <= exact * (1 + 1e-12)


def test_singular_dependent_jacobian_is_reported(planar3):
    # With joint3 = 0 the tip at 2.3 m means joints 1-2 stretched out: J_dep is singular.
    path = CartesianPath.line([2.3, 0.0], [2.0, 0.5], 1.0)
    rmap = RedundancyMap(EndEffectorTask(planar3, path), ["joint3"])
    sol = rmap.solve([0.0], 0.0, planar3.configuration(np.zeros(3)))
    assert sol.status == "singular" and "singular" in sol.reason


def test_branch_jump_is_flagged(paper):
    task, rmap, q0 = paper
    flipped = q0.copy()
    flipped[1] = -0.3  # start Newton near the other elbow branch
    sol = rmap.solve([q0[2]], 0.0, flipped, max_jump=0.2)
    assert sol.status == "branch_jump"


def test_bad_independent_joints(paper, planar3):
    task = paper[0]
    with pytest.raises(RedundancyError, match="n - m = 3 - 2 = 1: name exactly 1"):
        RedundancyMap(task, ["joint2", "joint3"])
    with pytest.raises(RedundancyError, match="name exactly 1"):
        RedundancyMap(task, [])
    with pytest.raises(JointNotFoundError, match="unknown joint 'joint7'"):
        RedundancyMap(task, ["joint7"])
    line3 = CartesianPath.line([1.9, 0.8, 0.0], [1.4, 1.3, 0.0], 1.0)
    with pytest.raises(RedundancyError, match="not redundant"):
        RedundancyMap(EndEffectorTask(planar3, line3), [])
    assert RedundancyMap(task, "joint3").independent_joints == ("joint3",)


def test_bad_task_kinds(planar3):
    line2 = CartesianPath.line([1.9, 0.8], [1.4, 1.3], 1.0)
    with pytest.raises(TaskError, match="unknown task kind 'orientation'.*'planar', 'position', 'pose'"):
        EndEffectorTask(planar3, line2, kind="orientation")
    with pytest.raises(TaskError, match="needs 3-D waypoints"):
        EndEffectorTask(planar3, line2, kind="position")


def test_newton_update_matches_numpy(rng):
    """The compiled update: the damped step, det and norm of the selected block, and |s|^2, against numpy."""
    from jdt_pin.redundancy.newton import damped_newton_update

    for n in (1, 2, 3, 6):
        J = rng.normal(size=(n, n + 2))
        columns = np.sort(rng.choice(n + 2, n, replace=False))
        e = rng.normal(size=n) * 1e-2
        dq, norm, step_sq, det, fro = damped_newton_update(J, columns, e, 10.0, 1e-12)
        B = J[:, columns]
        mu = (1e-3 * np.linalg.norm(e)) ** 2
        step = -np.linalg.solve(B.T @ B + mu * np.eye(n), B.T @ e)
        assert det == pytest.approx(np.linalg.det(B), rel=1e-10) and fro == pytest.approx(np.linalg.norm(B))
        assert np.allclose(dq[columns], step, rtol=1e-9, atol=1e-14) and norm == pytest.approx(np.linalg.norm(e))
        assert np.all(np.delete(dq, columns) == 0.0) and step_sq == pytest.approx(step @ step)
        capped, *_ = damped_newton_update(J, columns, e, 0.5 * np.abs(step).max(), 1e-12)
        assert np.allclose(capped[columns], 0.5 * step)
        zero, *_ = damped_newton_update(J, columns, e, 10.0, 1.0)  # |e| below the tolerance: no step
        assert np.all(zero == 0.0)


@pytest.mark.parametrize("name", ["planar4", "panda"])
def test_a_solve_ended_by_the_newton_bound_meets_its_tolerance(name, rng):
    """The last step is not re-evaluated when NEWTON_CURVATURE |s|^2 is below the tolerance: the real error is."""
    from jdt_pin import load_problem

    problem = load_problem(name)
    rmap = problem.redundancy
    x0 = rmap.independent_coordinates(problem.q0)
    solved = 0
    for _ in range(20):
        t = float(rng.uniform(0.0, problem.task.duration))
        for tolerance in (1e-9, 1e-12):
            sol = rmap.solve(x0 + rng.normal(scale=0.05, size=rmap.r), t, problem.q0, tolerance=tolerance)
            if sol.ok:
                solved += 1
                assert np.linalg.norm(problem.task.residual(sol.q, t)[0]) < tolerance
    assert solved >= 20


def test_trace_reaches_a_far_node_on_the_same_branch_by_substeps():
    """A fast motion between two coarse samples is not a branch jump: the trace continues through substeps."""
    from jdt_pin import load_problem

    problem = load_problem("planar4")
    rmap = problem.redundancy
    x0 = rmap.independent_coordinates(problem.q0)
    far = x0 + np.array([0.8, -0.6])
    direct = rmap.solve(far, 0.0, problem.q0, max_jump=0.5, branch=rmap.branch(problem.q0))
    assert direct.status == "branch_jump"  # one step: the dependent joints move more than max_jump
    first, second = rmap.trace([0.0, 0.0], [x0, far], problem.q0, max_jump=0.5)
    assert first.ok and second.ok, second.reason
    assert rmap.branch(second.q) == rmap.branch(problem.q0)
    np.testing.assert_allclose(problem.task.residual(second.q, 0.0)[0], 0.0, atol=1e-9)
