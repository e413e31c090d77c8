"""Time scalings and Cartesian paths: boundary conditions and analytic derivatives."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from jdt_pin import CartesianPath, TaskError
from jdt_pin.task.timing import CubicScaling, QuinticScaling, TrapezoidalScaling, time_scaling

SCALINGS = [QuinticScaling(), CubicScaling(), TrapezoidalScaling(), TrapezoidalScaling(0.5)]


@pytest.mark.parametrize("scaling", SCALINGS, ids=repr)
def test_scaling_boundaries_and_derivatives(scaling):
    T = 1.7
    s, sd, _ = scaling(np.array([0.0, T]), T)
    np.testing.assert_allclose(s, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(sd, [0.0, 0.0], atol=1e-15)
    t = np.linspace(0.01, T - 0.01, 57)
    h = 1e-6
    s, sd, sdd = scaling(t, T)
    sp_, sdp, _ = scaling(t + h, T)
    sm, sdm, _ = scaling(t - h, T)
    kinks = np.zeros_like(t, dtype=bool)
    if isinstance(scaling, TrapezoidalScaling):  # acceleration jumps at the phase switches
        f = scaling.accel_fraction
        kinks = (np.abs(t / T - f) < 1e-5) | (np.abs(t / T - (1 - f)) < 1e-5)
    np.testing.assert_allclose(sd[~kinks], ((sp_ - sm) / (2 * h))[~kinks], atol=1e-7)
    np.testing.assert_allclose(sdd[~kinks], ((sdp - sdm) / (2 * h))[~kinks], atol=1e-6)
    assert np.all(np.diff(s) > 0)


def test_quintic_rests_with_zero_acceleration():
    _, _, sdd = QuinticScaling()(np.array([0.0, 2.0]), 2.0)
    np.testing.assert_allclose(sdd, 0.0, atol=1e-15)


def test_scaling_outside_interval_is_at_rest():
    s, sd, sdd = QuinticScaling()(np.array([-1.0, 5.0]), 2.0)
    np.testing.assert_allclose(s, [0, 1])
    np.testing.assert_allclose(sd, 0)
    np.testing.assert_allclose(sdd, 0)


def test_unknown_scaling_lists_choices():
    with pytest.raises(TaskError, match="unknown time scaling 'sine'.*'quintic', 'cubic', 'trapezoidal'"):
        time_scaling("sine")


def test_line_paper_task_geometry(paper):
    task, _, q0 = paper
    ref0, ref1 = task.reference(0.0), task.reference(task.duration)
    np.testing.assert_allclose(ref0.position, [1.9428203, 0.8330127], atol=1e-7)
    np.testing.assert_allclose(ref1.position, [1.36, 1.32], atol=1e-15)
    for ref in (ref0, ref1):
        np.testing.assert_allclose(ref.velocity, 0, atol=1e-15)
        np.testing.assert_allclose(ref.acceleration, 0, atol=1e-15)
    assert task.path.length == pytest.approx(0.7595, abs=1e-4)
    # every point lies on the segment
    direction = (ref1.position - ref0.position) / np.linalg.norm(ref1.position - ref0.position)
    for t in np.linspace(0, task.duration, 11):
        offset = task.reference(t).position - ref0.position
        assert abs(direction[0] * offset[1] - direction[1] * offset[0]) < 1e-12


def _fd_check(path, t, h=1e-6):
    ref = path.reference(t)
    rp, rm = path.reference(t + h), path.reference(t - h)
    np.testing.assert_allclose(ref.velocity[: path.position_dim], (rp.position - rm.position) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(ref.acceleration, (rp.velocity - rm.velocity) / (2 * h), atol=1e-6)
    if path.has_orientation:
        omega = pin.log3(rp.rotation @ rm.rotation.T) / (2 * h)  # world-frame angular velocity
        np.testing.assert_allclose(ref.velocity[3:], omega, atol=1e-7)


def test_pose_line_geodesic_and_derivatives():
    R0 = pin.utils.rpyToMatrix(0.1, -0.2, 0.3)
    R1 = pin.utils.rpyToMatrix(0.9, 0.4, -1.1)
    path = CartesianPath.line(pin.SE3(R0, np.array([0.4, 0.0, 0.5])), pin.SE3(R1, np.array([0.4, 0.3, 0.2])), 2.0)
    assert path.task_dim == 6
    np.testing.assert_allclose(path.reference(0).rotation, R0, atol=1e-14)
    np.testing.assert_allclose(path.reference(2.0).rotation, R1, atol=1e-12)
    mid = path.reference(1.0).rotation  # quintic: s(T/2) = 1/2, the geodesic midpoint
    np.testing.assert_allclose(pin.log3(R0.T @ mid), 0.5 * pin.log3(R0.T @ R1), atol=1e-12)
    for t in (0.3, 1.0, 1.61):
        _fd_check(path, t)


def test_waypoints_stop_at_each_corner_and_split_time_by_length():
    pts = [[0, 0, 0], [0.3, 0, 0], [0.3, 0.1, 0]]
    path = CartesianPath(pts, 4.0, scaling="cubic")
    np.testing.assert_allclose(path.segment_durations, [3.0, 1.0])
    np.testing.assert_allclose(path.reference(3.0).position, pts[1], atol=1e-15)
    np.testing.assert_allclose(path.reference(3.0).velocity, 0, atol=1e-15)
    for t in (1.1, 3.5):
        _fd_check(path, t)
    x, xd, xdd = path.sample([0.0, 3.0, 4.0])
    np.testing.assert_allclose(x, pts, atol=1e-15)
    assert xd.shape == xdd.shape == (3, 3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(waypoints=[[0, 0]], duration=1.0), "at least 2 waypoints"),
        (dict(waypoints=[[0, 0], [1, 0, 0]], duration=1.0), "all be 2-D or all 3-D"),
        (dict(waypoints=[[0, 0], [1, 0]], duration=0.0), "positive number of seconds"),
        (dict(waypoints=[[0, 0], [0, 0], [1, 0]], duration=1.0), "coincide"),
        (dict(waypoints=[[0, 0], [1, 0]], duration=1.0, segment_durations=[0.5]), "sum to"),
        (dict(waypoints=[(np.zeros(3), np.eye(3)), np.ones(3)], duration=1.0), "every waypoint is a pose"),
        (dict(waypoints=[(np.zeros(3), 2 * np.eye(3)), (np.ones(3), np.eye(3))], duration=1.0), "not a rotation"),
    ],
)
def test_bad_paths(kwargs, match):
    with pytest.raises(TaskError, match=match):
        CartesianPath(**kwargs)


def test_a_spline_path_passes_its_waypoints_without_stopping():
    points = [[1.9, 0.8], [1.5, 1.2], [1.36, 1.32], [1.0, 1.4]]
    path = CartesianPath(points, 2.0, segment_durations=[0.8, 0.4, 0.8], passing="spline")
    knots = [0.0, 0.8, 1.2, 2.0]
    for t, p in zip(knots, points):
        np.testing.assert_allclose(path.reference(t).position, p, atol=1e-12)  # at its time
    for t in (0.0, 2.0, -0.5, 2.5):
        np.testing.assert_allclose(path.reference(t).velocity, 0.0, atol=1e-12)  # at rest at both ends
    inner = path.reference(0.8).velocity
    assert np.linalg.norm(inner) > 0.1  # through the waypoint without stopping
    stop = CartesianPath(points, 2.0, segment_durations=[0.8, 0.4, 0.8])
    np.testing.assert_allclose(stop.reference(0.8).velocity, 0.0, atol=1e-12)  # the default stops there
    h = 1e-6
    for t in (0.3, 0.8, 1.1, 1.7):  # velocity and acceleration are the position's derivatives, continuous
        ref, up, down = path.reference(t), path.reference(t + h), path.reference(t - h)
        np.testing.assert_allclose(ref.velocity, (up.position - down.position) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(ref.acceleration, (up.velocity - down.velocity) / (2 * h), atol=1e-5)
    with pytest.raises(TaskError, match="passing = 'spline' takes point waypoints"):
        CartesianPath([pin.SE3.Identity(), pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0]))], 1.0, passing="spline")
    with pytest.raises(TaskError, match="unknown passing 'smooth'; valid choices: 'stop', 'spline'"):
        CartesianPath(points, 2.0, passing="smooth")
