"""Loading robots, and the clear errors for every bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import INERTIAL, PLANAR3_URDF, write_urdf

import jdt_pin
from jdt_pin import (
    FrameNotFoundError,
    InertiaError,
    JointNotFoundError,
    RobotFileError,
    UnsupportedJointError,
)

FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


def test_planar3_loads_with_expected_structure(planar3):
    assert planar3.joint_names == ("joint1", "joint2", "joint3")
    assert planar3.joint_kinds == ("revolute",) * 3
    assert planar3.nq == planar3.nv == 3
    np.testing.assert_allclose(planar3.gravity, 0.0)
    q = planar3.configuration(np.deg2rad([0.0, 30.0, 30.0]))
    np.testing.assert_allclose(planar3.frame_placement(q).translation, [1.9428203230, 0.8330127019, 0.0], atol=1e-9)
    lo, hi = planar3.position_limits()
    assert np.all(lo < -np.pi / 2) and np.all(hi > np.pi / 2)


def test_gravity_options():
    np.testing.assert_allclose(jdt_pin.load_robot(PLANAR3_URDF, "tool").gravity, [0, 0, -9.81])
    np.testing.assert_allclose(jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=False).gravity, 0.0)
    np.testing.assert_allclose(jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=[0, -9.8, 0]).gravity, [0, -9.8, 0])
    with pytest.raises(ValueError, match="3-vector"):
        jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=[1.0, 2.0])


def test_example_robot_data_panda_with_locked_fingers():
    robot = jdt_pin.load_robot("panda", "panda_hand", locked_joints=FINGERS)
    assert robot.nv == 7 and robot.nq == 7
    assert "panda_finger_joint1" not in robot.joint_names
    assert robot.locked_joints == {name: 0.0 for name in FINGERS}
    with pytest.raises(JointNotFoundError, match="it is locked"):
        robot.joint_index("panda_finger_joint1")
    # the second finger mimics the first: free fingers would break the coupling
    with pytest.raises(UnsupportedJointError, match="'panda_finger_joint2' mimics joint 'panda_finger_joint1'"):
        jdt_pin.load_robot("panda", "panda_hand")


def test_lock_values_are_applied():
    robot = jdt_pin.load_robot(PLANAR3_URDF, "tool", locked_joints={"joint2": np.pi / 2})
    assert robot.joint_names == ("joint1", "joint3")
    # joint2 locked at 90 deg: the tool of a folded arm at joint1 = joint3 = 0
    np.testing.assert_allclose(robot.frame_placement(np.zeros(2)).translation, [1.0, 1.3, 0.0], atol=1e-12)


def test_continuous_and_prismatic_joints(tmp_path):
    urdf = write_urdf(tmp_path / "c.urdf", [("continuous", "0 0 1", "0 0 0"), ("prismatic", "1 0 0", "0.5 0 0")])
    robot = jdt_pin.load_robot(urdf, "tip", gravity=False)
    assert robot.joint_kinds == ("continuous", "prismatic")
    assert (robot.nq, robot.nv) == (3, 2)
    coords = np.array([2.5, 0.3])
    q = robot.configuration(coords)
    np.testing.assert_allclose(q, [np.cos(2.5), np.sin(2.5), 0.3])
    np.testing.assert_allclose(robot.coordinates(q), coords)
    lo, hi = robot.position_limits()
    assert lo[0] == -np.inf and hi[0] == np.inf and (lo[1], hi[1]) == (-0.4, 0.6)
    expected = [(0.5 + 0.3 + 0.2) * np.cos(2.5), (1.0) * np.sin(2.5), 0]
    np.testing.assert_allclose(robot.frame_placement(q).translation, expected, atol=1e-12)


@pytest.mark.parametrize(
    "source, match",
    [
        ("/no/such/robot.urdf", "does not exist"),
        ("not_a_robot_name", "neither an existing URDF file nor an example-robot-data robot.*'a1'.*jdt robots"),
    ],
)
def test_missing_source(source, match):
    with pytest.raises(RobotFileError, match=match):
        jdt_pin.load_robot(source, "tool")


def test_file_that_is_not_urdf(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("this is { not xml")
    with pytest.raises(RobotFileError, match="not valid XML"):
        jdt_pin.load_robot(bad, "tool")
    sdf = tmp_path / "model.urdf"
    sdf.write_text('<?xml version="1.0"?><sdf version="1.6"><model name="m"/></sdf>')
    with pytest.raises(RobotFileError, match="root element is <sdf>"):
        jdt_pin.load_robot(sdf, "tool")


def test_unknown_frame_lists_frames():
    with pytest.raises(FrameNotFoundError, match="unknown frame 'hand'.*'tool'"):
        jdt_pin.load_robot(PLANAR3_URDF, "hand")


def test_unknown_locked_joint_lists_joints():
    with pytest.raises(JointNotFoundError, match="cannot lock unknown joint 'joint9'.*'joint1', 'joint2', 'joint3'"):
        jdt_pin.load_robot(PLANAR3_URDF, "tool", locked_joints=["joint9"])


def test_unknown_joint_lists_joints(planar3):
    with pytest.raises(JointNotFoundError, match="unknown joint 'elbow'.*'joint1'"):
        planar3.joint_index("elbow")


@pytest.mark.parametrize("root, kind", [("floating", "floating"), ("planar", "planar")])
def test_floating_and_planar_roots_are_refused(tmp_path, root, kind):
    urdf = write_urdf(tmp_path / "f.urdf", [("revolute", "0 0 1", "0 0 0")], root_joint=root)
    with pytest.raises(UnsupportedJointError, match=f"joint 'root' is a {kind} root joint.*fixed-base arms only"):
        jdt_pin.load_robot(urdf, "tip")


def test_zero_mass_link_is_refused(tmp_path):
    urdf = write_urdf(tmp_path / "z.urdf", [("revolute", "0 0 1", "0 0 0"), ("revolute", "0 0 1", "1 0 0")],
                      inertials=[INERTIAL.format(mass=1.0, i=0.01), INERTIAL.format(mass=0.0, i=0.01)])
    with pytest.raises(InertiaError, match="joint 'j1'.*link1.*mass 0 kg"):
        jdt_pin.load_robot(urdf, "tip")


def test_missing_inertial_is_refused(tmp_path):
    urdf = write_urdf(tmp_path / "m.urdf", [("revolute", "0 0 1", "0 0 0"), ("revolute", "0 0 1", "1 0 0")],
                      inertials=[INERTIAL.format(mass=1.0, i=0.01), ""])
    with pytest.raises(InertiaError, match="joint 'j1'.*without an <inertial> element: link1"):
        jdt_pin.load_robot(urdf, "tip")


def test_zero_inertia_tensor_is_refused(tmp_path):
    urdf = write_urdf(tmp_path / "i.urdf", [("revolute", "0 0 1", "0 0 0")], inertia=0.0)
    with pytest.raises(InertiaError, match="zero rotational inertia tensor"):
        jdt_pin.load_robot(urdf, "tip")


def test_massless_fixed_tool_link_is_fine(planar3):
    # 'tool' has no <inertial>, but it is welded to link3, which has mass.
    assert planar3.ee_frame == "tool"


def test_base_exception_catches_everything():
    for exc in (RobotFileError, FrameNotFoundError, JointNotFoundError, UnsupportedJointError, InertiaError):
        assert issubclass(exc, jdt_pin.JdtPinError)


def test_mimic_joints_are_refused_unless_locked_consistently(tmp_path):
    xml = PLANAR3_URDF.read_text().replace(
        '<joint name="joint3" type="revolute">',
        '<joint name="joint3" type="revolute">\n    <mimic joint="joint2" multiplier="0.5" offset="0.1"/>', 1)
    path = tmp_path / "mimic.urdf"
    path.write_text(xml)
    for locks in ((), ["joint3"], {"joint2": 0.2}):  # the follower, its leader, or both free
        with pytest.raises(UnsupportedJointError, match=r"'joint3' mimics joint 'joint2'.*lock both"):
            jdt_pin.load_robot(path, "tool", locked_joints=locks)
    with pytest.raises(UnsupportedJointError, match=r"must be 0.5 \* 0.2 \+ 0.1 = 0.2"):
        jdt_pin.load_robot(path, "tool", locked_joints={"joint2": 0.2, "joint3": 0.0})
    robot = jdt_pin.load_robot(path, "tool", locked_joints={"joint2": 0.2, "joint3": 0.2})
    assert list(robot.joint_names) == ["joint1"]


def test_a_folder_named_like_a_robot_does_not_shadow_it_and_prefixes_decide(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "panda").mkdir()
    robot = jdt_pin.load_robot("panda", "panda_hand", locked_joints=FINGERS)
    assert robot.nv == 7
    assert jdt_pin.load_robot("erd:panda", "panda_hand", locked_joints=FINGERS).nv == 7
    with pytest.raises(RobotFileError, match="robot file 'panda' is a folder, not a robot file"):
        jdt_pin.load_robot("file:panda", "panda_hand")
    with pytest.raises(RobotFileError, match="`jdt robots` lists them all"):
        jdt_pin.load_robot("pandaa", "panda_hand")


def test_leaf_frames_suggest_end_effectors():
    from jdt_pin.model.robot import leaf_frames

    robot = jdt_pin.load_robot("panda", "panda_hand", locked_joints=FINGERS)
    leaves = leaf_frames(robot.model)
    assert "panda_hand" in leaves and "panda_hand_tcp" in leaves and "panda_link3" not in leaves
    planar = jdt_pin.load_robot(PLANAR3_URDF, "tool")
    assert leaf_frames(planar.model)[-1] == "tool"


def test_joint_limits_replace_the_urdfs_and_are_checked(tmp_path):
    urdf = write_urdf(tmp_path / "c.urdf", [("continuous", "0 0 1", "0 0 0"), ("prismatic", "1 0 0", "0.5 0 0"),
                                            ("revolute", "0 0 1", "0.5 0 0")])
    robot = jdt_pin.load_robot(urdf, "tip", joint_limits={"j1": {"position": [-0.1, 0.2], "velocity": 0.3},
                                                          "j2": {"effort": 7.0}})
    lower, upper = robot.position_limits()
    assert (lower[1], upper[1]) == (-0.1, 0.2) and robot.velocity_limits()[1] == 0.3  # m, m/s
    assert robot.effort_limits()[2] == 7.0 and robot.effort_limits()[1] == 10.0  # the URDF's elsewhere
    assert robot.joint_limits == {"j1": {"position": [-0.1, 0.2], "velocity": 0.3}, "j2": {"effort": 7.0}}
    with pytest.raises(jdt_pin.JointNotFoundError, match=r"joint_limits.jx: 'jx' is not a moving joint"):
        jdt_pin.load_robot(urdf, "tip", joint_limits={"jx": {"effort": 1.0}})
    with pytest.raises(jdt_pin.JointNotFoundError, match=r"joint_limits.j2: 'j2' is locked"):
        jdt_pin.load_robot(urdf, "tip", locked_joints={"j2": 0.0}, joint_limits={"j2": {"effort": 1.0}})
    with pytest.raises(jdt_pin.RobotOptionError, match=r"'j0' is a continuous joint, which has no position limits"):
        jdt_pin.load_robot(urdf, "tip", joint_limits={"j0": {"position": [-1.0, 1.0]}})
    with pytest.raises(jdt_pin.RobotOptionError, match=r"j2.position must be \[lower, upper\] \[rad\] with lower < "):
        jdt_pin.load_robot(urdf, "tip", joint_limits={"j2": {"position": [1.0, -1.0]}})
    with pytest.raises(jdt_pin.RobotOptionError, match=r"j1.velocity must be a positive number \[m/s\]"):
        jdt_pin.load_robot(urdf, "tip", joint_limits={"j1": {"velocity": 0.0}})
    with pytest.raises(jdt_pin.RobotOptionError, match=r"j1 must be a table with some of 'position', 'velocity'"):
        jdt_pin.load_robot(urdf, "tip", joint_limits={"j1": {"speed": 1.0}})


def test_a_payload_adds_its_mass_at_the_end_effector(tmp_path):
    """2 kg at the tool, 0.1 m along its x: total mass +2 kg, holding torques +2 g times the lever arm, reloaded."""
    from conftest import base_toml, write_toml

    g = [0.0, -9.81, 0.0]  # in the arm's plane
    bare = jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=g)
    loaded = jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=g, payload={"mass": 2.0, "com": [0.1, 0.0, 0.0]})
    assert loaded.payload == {"mass": 2.0, "com": [0.1, 0.0, 0.0]}
    assert sum(i.mass for i in loaded.model.inertias) == pytest.approx(sum(i.mass for i in bare.model.inertias) + 2)
    q = loaded.configuration(np.array([0.3, 0.5, -0.4]))
    zero = np.zeros(3)
    extra = loaded.inverse_dynamics(q, zero, zero) - bare.inverse_dynamics(q, zero, zero)
    tool = loaded.frame_placement(q)
    point = tool.translation + tool.rotation @ np.array([0.1, 0.0, 0.0])  # where the payload sits
    joints = loaded.joint_points(q)[0, 1:4, :2]  # the three joint axes' positions in the plane
    expected = [2.0 * 9.81 * (point[0] - joint[0]) for joint in joints]  # τ_i = m g · (x_payload − x_joint)
    assert extra == pytest.approx(expected, abs=1e-9)
    with pytest.raises(jdt_pin.RobotOptionError, match="payload mass must be a non-negative"):
        jdt_pin.load_robot(PLANAR3_URDF, "tool", payload={"mass": -1.0})
    problem = jdt_pin.load_problem(write_toml(tmp_path, base_toml().replace(
        "gravity = false", "gravity = false\npayload = { mass = 1.5 }")))
    assert problem.robot.payload == {"mass": 1.5, "com": [0.0, 0.0, 0.0]}
    result = jdt_pin.solve(problem, "tiny", polish=False)
    back = jdt_pin.load_result(result.save(tmp_path / "r.npz"))
    assert back.meta.robot.payload == problem.robot.payload and back.robot.payload == problem.robot.payload
