"""Problem files: a TOML description of a robot, a task and the DP's grids.

:func:`load_problem` reads one (or a shipped problem by name, e.g. ``"planar3"``).
Layout (``robots/planar3.toml`` is the paper's problem)::

    name = "planar3_paper"

    [robot]
    urdf = "planar3/planar3.urdf"        # relative to this file
    # example_robot_data = "panda"       # instead of urdf
    ee_frame = "tool"
    gravity = false                      # true, false or [gx, gy, gz] m/s^2
    locked_joints = {}                   # {joint = value [rad or m]}
    package_dirs = []                    # folders resolving package:// (meshes)
    joint_limits = {}                    # replace the URDF's: {joint = {position = [lo, hi],
                                         #   velocity = v, effort = e}} (each optional; SI units)
    gravity_feedforward = false          # true: the servos feed g(q) forward, so the
                                         #   disturbance torque (and P1) excludes gravity
    # payload = { mass = 1.0, com = [0.0, 0.0, 0.05] }   # [kg], [m] in the ee_frame: carried
                                         #   at the end effector, added to its body

    [initial]
    unit = "deg"                         # "rad" (default) or "deg" (revolute joints)
    joints = { joint1 = 0.0, joint2 = 30.0, joint3 = 30.0 }   # unnamed joints: 0

    [task]
    kind = "planar"                      # "planar", "position" or "pose"
    waypoints = ["initial", [1.36, 1.32]]   # "initial": the initial end-effector point/pose
    duration = 1.01                      # [s], the whole path
    # segment_durations = [0.4, 0.61]    # optional [s], one per segment (summing to duration);
    #                                    # default: the duration split by segment length
    scaling = "quintic"                  # "quintic", "cubic" or "trapezoidal"
    # passing = "spline"                 # pass interior waypoints without stopping (a C2 cubic
    #                                    # spline in time, at rest at 0 and T; point waypoints only);
    #                                    # default "stop": rest at every waypoint

    [redundancy]
    independent_joints = ["joint3"]

    [optimisation]
    criterion = "disturbance"            # or "torque"
    weights = [1.0, 1.0, 1.0]            # optional diagonal weights
    control = "torque"                   # or "acceleration"
    effort_limits = false                # enforce URDF effort limits on all joints
    terminal_position = "free"           # or the independent coordinate(s) at T, or a table
                                         # { joint3 = [lower, upper] } (anywhere in the range;
                                         # a number for a joint: that value)
    terminal_tolerance = 0.01            # optional [rad or m]
    # peak_bound = 1200.0                # optional: P <= this at every sample [N²·m²]
    #                                    # (criterion "peak_disturbance"/"peak_torque" minimises max P)

    [[obstacles]]                        # optional, one table per static obstacle
    shape = "cylinder"                   # "sphere", "box", "capsule", "cylinder", "mesh" or "urdf"
    position = [1.2, 0.3, 0.0]           # [m], world frame; rpy = [r, p, y] [rad] (axis: local z)
    radius = 0.1                         # [m]; a box: size = [sx, sy, sz]; capsule/cylinder: length
                                         # a mesh: mesh = "part.stl" (relative to this file), scale;
                                         # a cell: urdf = "cell.urdf" (its links' shapes at zero)
    # margin = 0.05                      # [m], this obstacle's own margin

    [clearance]                          # optional
    margin = 0.02                        # [m], kept between every moving link and every obstacle
    # links = ["link2", "link3"]         # only these links (default: every moving link with geometry)
    # self_pairs = [["link1", "link3"]]  # link pairs kept self_margin [m] apart
    # self_margin = 0.01

    [grid.default]                       # one table per preset
    dt = 0.0101                          # [s], adjusted to divide the duration
    joint3 = { position = [-1.5708, 1.5708, 0.01], velocity = [-3.1416, 3.1416, 0.05], control = [-10.0, 10.0, 0.2] }

Pose waypoints are tables ``{ position = [x, y, z], rpy = [r, p, y] }`` (rad)
or ``{ position = [...], quaternion = [x, y, z, w] }``. ``{ offset = [dx, dy, dz] }``
is the initial point or pose moved by that world-frame offset [m], orientation
unchanged.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import JdtPinError, ProblemError
from ..model.clearance import ClearanceSpec, obstacles_from_tables
from ..model.robot import load_robot
from ..task.end_effector import EndEffectorTask
from ..task.path import CartesianPath
from .criteria import get_criterion
from .problem import Problem, build_problem
from .schema import validate
from .shipped import problem_path


def load_problem(path: str | Path) -> Problem:
    """Read and validate a problem file, or a shipped problem by name; every error names the offending key.

    Raises:
        ProblemError: No such file or shipped problem, malformed TOML or an inconsistent problem.
        JdtPinError: Robot, frame or joint errors from loading the robot.
    """
    path = problem_path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProblemError(f"cannot read problem file {str(path)!r}: {exc}") from exc
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise ProblemError(f"{path} is UTF-16 text: problem files are UTF-8 (TOML); save it as UTF-8")
    try:
        text = raw.decode("utf-8-sig")  # a UTF-8 byte-order mark is tolerated
    except UnicodeDecodeError as exc:
        raise ProblemError(f"{path} is not UTF-8 text (TOML files are): {exc}") from exc
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{path}: malformed TOML: {exc}") from exc
    except RecursionError:
        raise ProblemError(f"{path}: values nested too deeply to read") from None
    return problem_from_dict(spec, base_dir=path.parent, source=str(path))


def problem_from_dict(spec: Mapping, base_dir: Path = Path("."), source: str = "") -> Problem:
    """Build a :class:`~jdt_pin.problem.Problem` from the problem file's plain data.

    Types and shapes are checked first, all in :func:`jdt_pin.problem.schema.validate`;
    what needs the robot (joint and frame names, limits) is checked here and in
    :func:`~jdt_pin.problem.build_problem`.
    """
    spec = validate(spec, default_name=Path(source).stem if source else "problem")

    # robot
    rs = spec["robot"]
    source_robot = ("file:" + str((base_dir / rs["urdf"]).resolve())) if "urdf" in rs else (
        "erd:" + rs["example_robot_data"])
    robot = load_robot(
        source_robot,
        rs["ee_frame"],
        locked_joints=rs["locked_joints"],
        gravity=rs["gravity"],
        package_dirs=[str((base_dir / d).resolve()) for d in rs["package_dirs"]] or None,
        joint_limits=rs["joint_limits"],
        gravity_feedforward=rs["gravity_feedforward"],
        payload=rs["payload"],
    )

    # initial configuration
    unit = spec["initial"]["unit"]
    coords = np.zeros(robot.nv)
    for name, value in spec["initial"]["joints"].items():
        i = robot.joint_index(name)
        coords[i] = np.deg2rad(value) if unit == "deg" and robot.joint_kinds[i] != "prismatic" else value
        if robot.joint_kinds[i] == "continuous" and not -math.pi < coords[i] <= math.pi:
            same = math.atan2(math.sin(coords[i]), math.cos(coords[i]))
            raise ProblemError(
                f"[initial].joints.{name} = {value:g} {unit}: {name} is a continuous joint, whose coordinate is "
                f"read modulo 2π in (-π, π]; write {same if unit == 'rad' else math.degrees(same):.6g} {unit}, "
                "the same configuration (grid ranges are in that interval too)")
    q0 = robot.configuration(coords)

    # task
    ts = spec["task"]
    frame = ts["frame"] or robot.ee_frame
    start = robot.frame_placement(q0, frame)
    waypoints = [_waypoint(w, start, ts["kind"]) for w in ts["waypoints"]]
    try:
        path = CartesianPath(waypoints, ts["duration"], ts["scaling"], segment_durations=ts["segment_durations"],
                             passing=ts["passing"])
        task = EndEffectorTask(robot, path, kind=ts["kind"], frame=frame)
    except JdtPinError as exc:
        raise ProblemError(f"[task]: {exc}") from exc

    # clearance
    cs = spec["clearance"]
    clearance = ClearanceSpec(obstacles_from_tables(spec["obstacles"], base_dir), cs["margin"], tuple(cs["links"]),
                              tuple(tuple(p) for p in cs["self_pairs"]), cs["self_margin"])

    # optimisation
    opt = spec["optimisation"]
    return build_problem(
        task,
        spec["redundancy"]["independent_joints"],
        q0,
        criterion=get_criterion(opt["criterion"], robot.nv, opt["weights"]),
        control_type=opt["control"],
        grids=spec["grid"],
        terminal_position=opt["terminal_position"],
        terminal_tolerance=opt["terminal_tolerance"],
        peak_bound=opt["peak_bound"],
        effort_limits=opt["effort_limits"],
        name=spec["name"],
        source=source,
        clearance=clearance,
    )


def _waypoint(w: dict, start: pin.SE3, kind: str):
    """A waypoint in the schema's tagged form as a position array or an SE3 (``start``: the initial pose)."""
    dim = 2 if kind == "planar" else 3
    if "initial" in w:
        return start if kind == "pose" else np.array(start.translation[:dim])
    if "point" in w:
        return np.array(w["point"])
    if "offset" in w:
        if kind == "pose":
            return pin.SE3(start.rotation, start.translation + np.array(w["offset"]))
        return start.translation[:dim] + np.array(w["offset"])
    position = np.array(w["position"])
    if "rpy" in w:
        return pin.SE3(pin.rpy.rpyToMatrix(*w["rpy"]), position)
    if "quaternion" in w:
        x, y, z, qw = w["quaternion"]
        return pin.SE3(pin.Quaternion(qw, x, y, z).normalized().toRotationMatrix(), position)
    return position
