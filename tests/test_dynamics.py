"""The constant-inertia split and the disturbance torque against an independent derivation."""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
from conftest import LENGTHS, MASSES, PLANAR3_URDF, write_urdf
from lagrangian import planar_rod_arm

import jdt_pin


def paper_constant_inertia():
    """Paper eqs (6)-(8)."""
    (l1, l2, l3), (m1, m2, m3) = LENGTHS, MASSES
    return np.array(
        [
            l1**2 * m1 / 3 + l1**2 * m2 + l2**2 * m2 / 3 + l1**2 * m3 + l2**2 * m3 + l3**2 * m3 / 3,
            l2**2 * m2 / 3 + l2**2 * m3 + l3**2 * m3 / 3,
            l3**2 * m3 / 3,
        ]
    )


def test_constant_inertia_equals_paper_eqs_6_to_8(planar3):
    np.testing.assert_allclose(planar3.constant_inertia(), paper_constant_inertia(), rtol=0, atol=1e-12)


def test_constant_inertia_equals_symbolic_constant_term(planar3):
    _, _, diag_const = planar_rod_arm(LENGTHS, MASSES, (0.0, 0.0))
    np.testing.assert_allclose(planar3.constant_inertia(), diag_const, rtol=0, atol=1e-12)


def _fine_grid_mean(robot, nodes_per_angle=5):
    """Mean of diag(D) over a finer grid than the implementation's (exact to frequency 4)."""
    model = robot.model
    data = model.createData()
    angles = 2 * np.pi * np.arange(nodes_per_angle) / nodes_per_angle
    total = np.zeros(model.nv)
    # joint 1 never influences D: keep it at 0
    grids = [angles] * (model.nv - 1)
    count = 0
    for values in itertools.product(*grids):
        q = robot.configuration(np.concatenate([[0.0], values]))
        total += np.diag(pin.crba(model, data, q))
        count += 1
    return total / count


def test_constant_inertia_of_panda_matches_a_finer_grid():
    robot = jdt_pin.load_robot("panda", "panda_hand", locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    np.testing.assert_allclose(robot.constant_inertia(), _fine_grid_mean(robot, 4), rtol=1e-12, atol=1e-12)


def test_inertia_and_torques_match_lagrangian_at_random_states(planar3, rng):
    mass_fn, tau_fn, _ = planar_rod_arm(LENGTHS, MASSES, (0.0, 0.0))
    d_hat = planar3.constant_inertia()
    for _ in range(120):
        q = rng.uniform(-np.pi, np.pi, 3)
        v = rng.uniform(-4, 4, 3)
        a = rng.uniform(-30, 30, 3)
        np.testing.assert_allclose(planar3.inertia(q), mass_fn(q), rtol=0, atol=1e-9)
        tau = tau_fn(q, v, a)
        np.testing.assert_allclose(planar3.inverse_dynamics(q, v, a), tau, rtol=0, atol=1e-9)
        np.testing.assert_allclose(planar3.disturbance_torque(q, v, a), tau - d_hat * a, rtol=0, atol=1e-9)


def test_gravity_term_matches_lagrangian_in_a_vertical_plane(rng):
    gravity = (0.0, -9.81)
    robot = jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=[gravity[0], gravity[1], 0.0])
    _, tau_fn, _ = planar_rod_arm(LENGTHS, MASSES, gravity)
    q = rng.uniform(-np.pi, np.pi, (100, 3))
    v = rng.uniform(-4, 4, (100, 3))
    a = rng.uniform(-30, 30, (100, 3))
    terms = robot.disturbance_terms(q, v, a)
    expected = np.array([tau_fn(*s) for s in zip(q, v, a)])
    np.testing.assert_allclose(terms.torque, expected, rtol=0, atol=1e-9)
    expected_gravity = np.array([tau_fn(x, np.zeros(3), np.zeros(3)) for x in q])
    np.testing.assert_allclose(terms.gravity, expected_gravity, rtol=0, atol=1e-9)


def test_terms_add_up_and_batch_equals_single(rng):
    robot = jdt_pin.load_robot("panda", "panda_hand", locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    n = 50
    q = np.array([robot.configuration(rng.uniform(-1.5, 1.5, robot.nv)) for _ in range(n)])
    v = rng.uniform(-2, 2, (n, robot.nv))
    a = rng.uniform(-5, 5, (n, robot.nv))
    batch = robot.disturbance_terms(q, v, a)
    d_hat = robot.constant_inertia()
    np.testing.assert_allclose(
        batch.inertia_variation + batch.coriolis + batch.gravity, batch.disturbance, atol=1e-10
    )
    np.testing.assert_allclose(batch.disturbance + d_hat * a, batch.torque, atol=1e-10)
    for k in (0, 17, n - 1):
        single = robot.disturbance_terms(q[k], v[k], a[k])
        for name in single._fields:
            np.testing.assert_allclose(getattr(batch, name)[k], getattr(single, name), atol=1e-10, err_msg=name)
        rnea = pin.rnea(robot.model, robot.model.createData(), q[k], v[k], a[k])
        np.testing.assert_allclose(single.torque, rnea, atol=1e-10)
        M = robot.inertia(q[k])
        np.testing.assert_allclose(single.inertia_variation, M @ a[k] - d_hat * a[k], atol=1e-10)
        np.testing.assert_allclose(
            single.gravity, pin.computeGeneralizedGravity(robot.model, robot.model.createData(), q[k]), atol=1e-10
        )


def test_small_batches_run_serially_with_the_same_torques_as_large_ones(rng):
    """Below ``SERIAL_BATCH`` states a batch is a loop of ``pin.rnea``, above it ``rneaInParallel``: the same values."""
    from jdt_pin.model.dynamics import SERIAL_BATCH

    robot = jdt_pin.load_robot("panda", "panda_hand", locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    n, small = SERIAL_BATCH + 10, SERIAL_BATCH // 2
    q = np.array([robot.configuration(rng.uniform(-1.5, 1.5, robot.nv)) for _ in range(n)])
    v = rng.uniform(-2, 2, (n, robot.nv))
    a = rng.uniform(-5, 5, (n, robot.nv))
    split = robot.disturbance_model
    large, part = split.terms(q, v, a), split.terms(q[:small], v[:small], a[:small])
    for name in large._fields:
        np.testing.assert_allclose(getattr(part, name), getattr(large, name)[:small], rtol=0, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(split.torque(q[:small], v[:small], a[:small]), split.torque(q, v, a)[:small],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(split.gravity_torque(q[:small]), split.gravity_torque(q)[:small], rtol=0, atol=1e-12)

def test_constant_inertia_with_prismatic_and_continuous_joints(tmp_path):
    """D_ii's constant part: 3-angle mean for the continuous joint, limit-range mean for the prismatic."""
    urdf = write_urdf(
        tmp_path / "mixed.urdf",
        [("continuous", "0 0 1", "0 0 0"), ("prismatic", "1 0 0", "0.5 0 0"), ("revolute", "0 1 0", "0.3 0 0")],
    )
    robot = jdt_pin.load_robot(urdf, "tip")
    assert robot.nq == 4 and robot.nv == 3
    model = robot.model
    data = model.createData()
    lo, hi = robot.position_limits()
    # Independent numerical mean: fine uniform grids (midpoint rule is not exact; Simpson on 201 points is,
    # for a quadratic in the displacement) and 7 angles for the revolute joint.
    disp = np.linspace(lo[1], hi[1], 201)
    weights = np.ones_like(disp)
    weights[1:-1:2], weights[2:-1:2] = 4, 2
    weights /= weights.sum()
    angles = 2 * np.pi * np.arange(7) / 7
    mean = np.zeros(3)
    for d, w in zip(disp, weights):
        for th in angles:
            q = robot.configuration(np.array([0.3, d, th]))
            mean += w / len(angles) * np.diag(pin.crba(model, data, q))
    np.testing.assert_allclose(robot.constant_inertia(), mean, rtol=1e-12, atol=1e-12)


def test_batched_calls_follow_the_thread_limit_of_the_process(monkeypatch):
    from jdt_pin.model.dynamics import default_threads

    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    free = default_threads()
    assert 1 <= free <= 8
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    assert default_threads() == 1
    monkeypatch.setenv("NUMBA_NUM_THREADS", "nonsense")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert default_threads() == 1
