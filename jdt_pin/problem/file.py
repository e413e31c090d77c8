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

    [initial]
    unit = "deg"                         # "rad" (default) or "deg" (revolute joints)
    joints = { joint1 = 0.0, joint2 = 30.0, joint3 = 30.0 }   # unnamed joints: 0

    [task]
    kind = "planar"                      # "planar", "position" or "pose"
    waypoints = ["initial", [1.36, 1.32]]   # "initial": the initial end-effector point/pose
    duration = 1.01                      # [s]
    scaling = "quintic"                  # "quintic", "cubic" or "trapezoidal"

    [redundancy]
    independent_joints = ["joint3"]

    [optimisation]
    criterion = "disturbance"            # or "torque"
    weights = [1.0, 1.0, 1.0]            # optional diagonal weights
    control = "torque"                   # or "acceleration"
    effort_limits = false                # enforce URDF effort limits on all joints
    terminal_position = "free"           # or the independent coordinate(s) at T
    terminal_tolerance = 0.01            # optional [rad or m]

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
import re
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import JdtPinError, ProblemError, format_choices
from ..model.robot import load_robot
from ..task.end_effector import TASK_KINDS, EndEffectorTask
from ..task.path import CartesianPath
from .criteria import get_criterion
from .problem import Problem, build_problem
from .shipped import problem_path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_SECTIONS = {
    "name": None,
    "robot": {"urdf", "example_robot_data", "ee_frame", "gravity", "locked_joints", "package_dirs"},
    "initial": {"unit", "joints"},
    "task": {"kind", "waypoints", "duration", "scaling", "frame"},
    "redundancy": {"independent_joints"},
    "optimisation": {"criterion", "weights", "control", "effort_limits", "terminal_position", "terminal_tolerance"},
    "grid": None,
}


def _check_keys(table: Mapping, allowed, where: str) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ProblemError(f"{where}: unknown key(s) {unknown}; valid keys: {format_choices(sorted(allowed))}")


def _require(table: Mapping, key: str, where: str):
    if key not in table:
        raise ProblemError(f"{where}: missing key '{key}'")
    return table[key]


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ProblemError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _flag(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise ProblemError(f"{where} must be true or false (without quotes), got {value!r}")
    return value


#: A problem's name becomes part of output file names: no folders, no leading dot.
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")


def _problem_name(value) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ProblemError(f"name must be letters, digits, '_', '.', '+' or '-' (it names output files; no "
                           f"folders), got {value!r}")
    return value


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
    """Build a :class:`~jdt_pin.problem.Problem` from the problem file's plain data."""
    _check_keys(spec, _SECTIONS, "problem file")
    for section in ("robot", "initial", "task", "redundancy"):
        if section not in spec:
            raise ProblemError(f"problem file: missing section [{section}]")
    for section, keys in _SECTIONS.items():
        if keys is not None and section in spec:
            if not isinstance(spec[section], Mapping):
                raise ProblemError(f"[{section}] must be a table")
            _check_keys(spec[section], keys, f"[{section}]")

    # robot
    rs = spec["robot"]
    if ("urdf" in rs) == ("example_robot_data" in rs):
        raise ProblemError("[robot]: give exactly one of 'urdf' (a path) or 'example_robot_data' (a name)")
    for key in ("urdf", "example_robot_data", "ee_frame"):
        if key in rs and not isinstance(rs[key], str):
            raise ProblemError(f"[robot].{key} must be a string, got {rs[key]!r}")
    source_robot = ("file:" + str((base_dir / rs["urdf"]).resolve())) if "urdf" in rs else (
        "erd:" + rs["example_robot_data"])
    gravity = rs.get("gravity", True)
    if not (isinstance(gravity, bool) or (isinstance(gravity, list) and len(gravity) == 3 and all(
            isinstance(g, (int, float)) and not isinstance(g, bool) for g in gravity))):
        raise ProblemError(f"[robot].gravity must be true, false or [gx, gy, gz] (m/s^2), got {gravity!r}")
    dirs = rs.get("package_dirs", [])
    if not isinstance(dirs, list) or not all(isinstance(d, str) for d in dirs):
        raise ProblemError(f"[robot].package_dirs must be a list of folder names, got {dirs!r}")
    package_dirs = [str((base_dir / d).resolve()) for d in dirs] or None
    locked = rs.get("locked_joints", {})
    if not isinstance(locked, Mapping):
        raise ProblemError("[robot].locked_joints must be a table {joint = value}")
    robot = load_robot(
        source_robot,
        str(_require(rs, "ee_frame", "[robot]")),
        locked_joints={k: _number(v, f"[robot].locked_joints.{k}") for k, v in locked.items()},
        gravity=gravity,
        package_dirs=package_dirs,
    )

    # initial configuration
    init = spec["initial"]
    unit = init.get("unit", "rad")
    if unit not in ("rad", "deg"):
        raise ProblemError(f"[initial].unit must be 'rad' or 'deg', got {unit!r}")
    joints = _require(init, "joints", "[initial]")
    if not isinstance(joints, Mapping):
        raise ProblemError("[initial].joints must be a table {joint = value}")
    coords = np.zeros(robot.nv)
    for name, value in joints.items():
        i = robot.joint_index(name)
        value = _number(value, f"[initial].joints.{name}")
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
    kind = ts.get("kind")
    if kind is not None and (not isinstance(kind, str) or kind not in TASK_KINDS):
        raise ProblemError(f"[task].kind must be one of {format_choices(TASK_KINDS)}, got {kind!r}")
    frame = ts.get("frame", robot.ee_frame)
    duration = _number(_require(ts, "duration", "[task]"), "[task].duration")
    raw = _require(ts, "waypoints", "[task]")
    if not isinstance(raw, list) or len(raw) < 2:
        raise ProblemError("[task].waypoints must be a list of at least 2 waypoints")
    start = robot.frame_placement(q0, frame)
    if kind is None:
        if any(isinstance(w, Mapping) and ("rpy" in w or "quaternion" in w) for w in raw):
            kind = "pose"
        elif any(isinstance(w, list) and len(w) == 2 for w in raw):
            kind = "planar"
        else:
            kind = "position"
    waypoints = [_waypoint(w, k, start, kind) for k, w in enumerate(raw)]
    try:
        path = CartesianPath(waypoints, duration, ts.get("scaling", "quintic"))
        task = EndEffectorTask(robot, path, kind=kind, frame=frame)
    except JdtPinError as exc:
        raise ProblemError(f"[task]: {exc}") from exc

    # optimisation
    opt = spec.get("optimisation", {})
    independent = _require(spec["redundancy"], "independent_joints", "[redundancy]")
    if isinstance(independent, str):
        independent = [independent]
    if not isinstance(independent, list) or not independent or not all(isinstance(j, str) for j in independent):
        raise ProblemError(f"[redundancy].independent_joints must be a joint name or a list of joint names, "
                           f"got {independent!r}")
    criterion = opt.get("criterion", "disturbance")
    crit = get_criterion(criterion, robot.nv, opt.get("weights"))
    terminal = opt.get("terminal_position", "free")
    if terminal == "free":
        terminal = None
    elif not isinstance(terminal, (int, float, list)) or isinstance(terminal, bool):
        raise ProblemError(f"[optimisation].terminal_position must be 'free' or number(s), got {terminal!r}")
    grids = spec.get("grid", {})  # none: the derived grid `auto` is also `default`
    if not isinstance(grids, Mapping):
        raise ProblemError("[grid] must hold preset tables, e.g. [grid.default]")
    tol = opt.get("terminal_tolerance")
    return build_problem(
        task,
        independent,
        q0,
        criterion=crit,
        control_type=opt.get("control", "torque"),
        grids=dict(grids),
        terminal_position=terminal,
        terminal_tolerance=None if tol is None else _number(tol, "[optimisation].terminal_tolerance"),
        effort_limits=_flag(opt.get("effort_limits", False), "[optimisation].effort_limits"),
        name=_problem_name(spec.get("name", Path(source).stem if source else "problem")),
        source=source,
    )


def _waypoint(w, k: int, start: pin.SE3, kind: str):
    """Waypoint ``k`` (a position array or an SE3), refused unless it is made of finite numbers."""
    where = f"[task].waypoints[{k}]"
    try:
        point = _parse_waypoint(w, where, start, kind)
    except (TypeError, ValueError):
        raise ProblemError(f"{where} must be made of numbers, got {w!r}") from None
    values = np.concatenate([point.translation, point.rotation.ravel()]) if isinstance(point, pin.SE3) else point
    if not np.all(np.isfinite(values)):
        raise ProblemError(f"{where} must be finite numbers, got {w!r}")
    return point


def _parse_waypoint(w, where: str, start: pin.SE3, kind: str):
    if w == "initial":
        if kind == "pose":
            return start
        return np.array(start.translation[: 2 if kind == "planar" else 3])
    if isinstance(w, list):
        try:
            return np.array([float(v) for v in w])
        except (TypeError, ValueError):
            raise ProblemError(f"{where} must be numbers, got {w!r}") from None
    if isinstance(w, Mapping) and "offset" in w:
        _check_keys(w, {"offset"}, where)
        offset = np.array([float(v) for v in w["offset"]])
        dim = 2 if kind == "planar" else 3
        if offset.shape != (dim,):
            raise ProblemError(f"{where}.offset must have {dim} numbers [m], got {w['offset']!r}")
        if kind == "pose":
            return pin.SE3(start.rotation, start.translation + offset)
        return start.translation[:dim] + offset
    if isinstance(w, Mapping):
        _check_keys(w, {"position", "rpy", "quaternion"}, where)
        pos = np.array([float(v) for v in _require(w, "position", where)])
        if "rpy" in w and "quaternion" in w:
            raise ProblemError(f"{where}: give 'rpy' or 'quaternion', not both")
        if "rpy" in w:
            rot = pin.rpy.rpyToMatrix(*[float(v) for v in w["rpy"]])
        elif "quaternion" in w:
            x, y, z, qw = (float(v) for v in w["quaternion"])
            rot = pin.Quaternion(qw, x, y, z).normalized().toRotationMatrix()
        else:
            return pos
        return pin.SE3(rot, pos)
    raise ProblemError(f"{where} must be 'initial', a list of coordinates, an offset or a pose table, got {w!r}")
