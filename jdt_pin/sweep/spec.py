"""Sweep files: a base problem, what varies, and the jobs they expand to.

A sweep file (TOML) names a base problem file and the parameters that vary;
:func:`load_sweep` checks everything — keys, values, that each varied
parameter exists in the base problem — and expands the jobs, before any
cluster starts. Layout (``robots/planar3_workspace.toml`` is a shipped one)::

    name = "planar3_workspace"          # default: the file's stem
    problem = "planar3"                 # base problem file, relative to this file, or a shipped problem's name
    preset = "default"                  # grid preset of the base problem (or "auto")
    combine = "product"                 # "product": every combination; "zip": case k takes the k-th value of
                                        #   every varied parameter (a parameter with one value goes with all)

    [vary]                              # each key optional; absent: the base problem's value
    criterion = ["disturbance", "torque"]
    duration = [1.01, 1.5]              # [s], the whole path (segment durations are scaled with it)
    payload = [0.0, 1.0, 2.0]           # [kg] carried at the end effector ([robot].payload's mass; its com kept)
    independent_joints = [["joint3"], ["joint2"]]
    start = { joint3 = [0.0, 30.0] }    # start joint values, in the base file's [initial].unit
    end_point = { lower = [0.2, -0.6], upper = [2.2, 2.0], grid = [9, 9] }   # a regular grid over a box [m]
    # end_point = { lower = [-0.2, -0.2, -0.2], upper = [0.2, 0.2, 0.2], random = 40, seed = 1, relative = true }
    # end_point = { points = [[1.36, 1.32], [1.5, 1.0]] }
    #   the end point replaces the last waypoint; relative = true: an offset from the initial point (a pose
    #   task keeps the initial orientation), false: world coordinates (a pose task: the last waypoint must
    #   be a pose table, whose orientation is kept)

    [job]                               # what each job does besides the DP solve
    polish = true                       # polish the DP's motion (as `jdt solve`)
    simulate = true                     # independent joint control simulation (tracking error)
    servo = { wn = 20.0, zeta = 1.0, ki = 0.0, dt = 0.001 }   # its gains [rad/s], [-], [1/s^3] and step [s]
    local = { starts = 2, seed = 0 }    # also the local baseline (`jdt local`); false or absent: not run
    refine = false                      # also the smooth refinement (`jdt solve --refine`; r = 1)
    save_results = false                # also write each job's result file (results/KEY.npz in the output)

Each job's key is the SHA-256 of its full problem description (the base
problem's data with the job's values, the folder its paths are relative to),
preset and options: the same job always has the same key, which is what
``jdt sweep --resume`` looks up.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import JdtPinError, ProblemError, format_choices
from ..problem.criteria import BUILTIN_CRITERIA
from ..problem.file import problem_from_dict
from ..problem.schema import validate
from ..problem.shipped import problem_path

TOP_KEYS = ("name", "problem", "preset", "combine", "vary", "job")
VARY_KEYS = ("criterion", "duration", "payload", "independent_joints", "start", "end_point")
JOB_KEYS = ("polish", "simulate", "servo", "local", "save_results", "refine")
SERVO_KEYS = ("wn", "zeta", "ki", "dt")
LOCAL_KEYS = ("starts", "seed")
END_POINT_KEYS = ("lower", "upper", "grid", "random", "seed", "points", "relative")
COMBINE = ("product", "zip")
#: Smooth criteria a sweep may vary (the peak ones have no local baseline, but the DP takes them).
CRITERIA = tuple(BUILTIN_CRITERIA)
#: Default job options (a sweep file's ``[job]`` table changes them).
DEFAULT_OPTIONS = {
    "polish": True,
    "simulate": False,
    "servo": {"wn": 20.0, "zeta": 1.0, "ki": 0.0, "dt": 1e-3},
    "local": None,
    "save_results": False,
    "refine": False,
}


@dataclass(frozen=True)
class Axis:
    """One varied parameter: its name and values (plain data), and the table columns of each value."""

    name: str
    values: tuple
    columns: tuple[dict, ...]


@dataclass
class Sweep:
    """A checked sweep file and its jobs.

    Attributes:
        name: The sweep's name.
        source: The sweep file.
        base: The base problem file.
        preset: The grid preset of every job.
        combine: ``"product"`` or ``"zip"``.
        axes: The varied parameters.
        options: The job options (``[job]`` with defaults filled in).
        kind: The task kind of the base problem (``"planar"``, ``"position"``, ``"pose"``).
        joint_names: The robot's joints (the per-joint columns of the table).
        initial_point: The base problem's initial end-effector position [m] (world).
        jobs: The expanded jobs (plain dicts; see :func:`make_job`).
    """

    name: str
    source: str
    base: str
    preset: str
    combine: str
    axes: list[Axis]
    options: dict
    kind: str
    joint_names: list[str]
    initial_point: list[float]
    jobs: list[dict] = field(default_factory=list)

    def manifest(self) -> dict:
        """What the report needs to know about the sweep, as plain data (written as ``sweep.json``)."""
        return {"name": self.name, "source": self.source, "base": self.base, "preset": self.preset,
                "combine": self.combine, "kind": self.kind, "joint_names": self.joint_names,
                "initial_point": self.initial_point, "varied": [a.name for a in self.axes],
                "options": self.options, "n_jobs": len(self.jobs)}


def job_key(problem: dict, base_dir: str, preset: str, options: dict) -> str:
    """SHA-256 (hex) of a job's full description: problem data, the folder of its paths, preset, options."""
    text = json.dumps({"problem": problem, "base_dir": base_dir, "preset": preset, "options": options},
                      sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def make_job(problem: dict, base_dir: str, preset: str, options: dict, params: dict, index: int = 0,
             source: str = "") -> dict:
    """A job as plain data (what a worker receives): key, index, params, problem, base_dir, source, preset, options."""
    key = job_key(problem, base_dir, preset, options)
    case = hashlib.sha256(json.dumps({k: v for k, v in params.items() if k != "criterion"}, sort_keys=True,
                                     default=str).encode()).hexdigest()[:16]
    return {"key": key, "index": index, "case": case, "params": params, "problem": problem, "base_dir": base_dir,
            "source": source, "preset": preset, "options": options}


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file and expand its jobs; every error names the key and the valid choices.

    Raises:
        ProblemError: No such file, malformed TOML, an unknown key, an empty product, a varied
            parameter that does not exist in the base problem, or a bad base problem.
    """
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as exc:
        raise ProblemError(f"cannot read sweep file {str(path)!r}: {exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{path}: malformed TOML: {exc}") from exc
    return sweep_from_dict(spec, base_dir=path.parent, source=str(path))


def sweep_from_dict(spec: dict, base_dir: Path = Path("."), source: str = "") -> Sweep:
    """Check a sweep file's plain data and expand its jobs (see :func:`load_sweep`)."""
    where = source or "sweep"
    _check_keys(spec, TOP_KEYS, f"{where}: top level")
    if "problem" not in spec:
        raise ProblemError(f"{where}: the key 'problem' (the base problem file, or a shipped problem's name) is "
                           "missing")
    name = spec.get("name", Path(source).stem if source else "sweep")
    if not isinstance(name, str) or not name:
        raise ProblemError(f"{where}: name must be a non-empty string, got {name!r}")
    preset = spec.get("preset", "default")
    if not isinstance(preset, str):
        raise ProblemError(f"{where}: preset must be a grid preset's name, got {preset!r}")
    combine = spec.get("combine", "product")
    if combine not in COMBINE:
        raise ProblemError(f"{where}: combine = {combine!r}; valid choices: {format_choices(COMBINE)}")

    # the base problem: its file, its data, and the problem itself (robot, task, presets)
    problem_ref = spec["problem"]
    if not isinstance(problem_ref, str):
        raise ProblemError(f"{where}: problem must be a file name or a shipped problem's name, got {problem_ref!r}")
    candidate = Path(base_dir) / problem_ref
    base_path = (candidate if candidate.is_file() else problem_path(problem_ref)).resolve()
    try:
        base_spec = tomllib.loads(base_path.read_text(encoding="utf-8-sig"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{where}: cannot read the base problem {str(base_path)!r}: {exc}") from exc
    base_problem = _build(base_spec, base_path, where, "the base problem")
    if preset != "auto":  # an unknown preset: its error lists the presets
        try:
            base_problem.grid(preset)
        except JdtPinError as exc:
            raise ProblemError(f"{where}: preset: {exc}") from exc
    robot = base_problem.robot
    joint_names = list(robot.joint_names)
    checked = validate(copy.deepcopy(base_spec), default_name=base_path.stem)
    kind = checked["task"]["kind"]
    start_pose = robot.frame_placement(base_problem.q0, checked["task"]["frame"] or robot.ee_frame)
    initial_point = [float(v) for v in start_pose.translation]

    options = _job_options(spec.get("job", {}), where)
    axes = _axes(spec.get("vary", {}), base_spec, checked, joint_names, kind, where)
    cases = _cases(axes, combine, where)

    sweep = Sweep(name, source, str(base_path), preset, combine, axes, options, kind, joint_names, initial_point)
    structural = {}
    for index, case in enumerate(cases):
        problem = copy.deepcopy(base_spec)
        params = {}
        for axis, k in zip(axes, case):
            _apply(problem, axis.name, axis.values[k])
            params.update(axis.columns[k])
        params.setdefault("criterion", checked["optimisation"]["criterion"])
        params.setdefault("duration", float(checked["task"]["duration"]))
        try:
            validate(copy.deepcopy(problem), default_name=base_path.stem)
        except JdtPinError as exc:
            raise ProblemError(f"{where}: job {index} ({_describe(params)}): {exc}") from exc
        # what only the problem can check (the preset's joints, a criterion's fit): once per distinct setting
        setting = json.dumps([problem.get("redundancy"), problem.get("optimisation", {}).get("criterion")],
                             sort_keys=True)
        if setting not in structural:
            structural[setting] = _build(problem, base_path, where, f"job {index} ({_describe(params)})")
            if preset != "auto":
                try:
                    structural[setting].grid(preset)
                except JdtPinError as exc:
                    raise ProblemError(f"{where}: job {index} ({_describe(params)}): {exc}") from exc
        sweep.jobs.append(make_job(problem, str(base_path.parent), preset, options, params, index, str(base_path)))
    return sweep


# ----------------------------------------------------------------- checking
def _check_keys(table, allowed, where: str) -> None:
    if not isinstance(table, dict):
        raise ProblemError(f"{where} must be a table, got {table!r}")
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ProblemError(f"{where}: unknown key {unknown[0]!r}; valid keys: {format_choices(allowed)}")


def _build(problem_spec: dict, base_path: Path, where: str, what: str):
    try:
        return problem_from_dict(copy.deepcopy(problem_spec), base_dir=base_path.parent, source=str(base_path))
    except JdtPinError as exc:
        raise ProblemError(f"{where}: {what}: {exc}") from exc


def _number(value, where: str, positive: bool = False, whole: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (not positive or value > 0) and (not whole or float(value).is_integer())
    if not ok:
        kind = "a positive whole number" if positive and whole else "a whole number" if whole else (
            "a positive number" if positive else "a finite number")
        raise ProblemError(f"{where} must be {kind}, got {value!r}")
    return int(value) if whole else float(value)


def _job_options(table, where: str) -> dict:
    _check_keys(table, JOB_KEYS, f"{where}: [job]")
    options = copy.deepcopy(DEFAULT_OPTIONS)
    for flag in ("polish", "simulate", "save_results", "refine"):
        if flag in table:
            if not isinstance(table[flag], bool):
                raise ProblemError(f"{where}: [job].{flag} must be true or false, got {table[flag]!r}")
            options[flag] = table[flag]
    servo = table.get("servo", {})
    _check_keys(servo, SERVO_KEYS, f"{where}: [job].servo")
    for key, value in servo.items():
        options["servo"][key] = _number(value, f"{where}: [job].servo.{key}", positive=key in ("wn", "dt"))
    local = table.get("local", False)
    if local is True:
        options["local"] = {"starts": 0, "seed": 0}
    elif isinstance(local, dict):
        _check_keys(local, LOCAL_KEYS, f"{where}: [job].local")
        options["local"] = {"starts": 0, "seed": 0}
        for key, value in local.items():
            n = _number(value, f"{where}: [job].local.{key}", whole=True)
            if key == "starts" and n < 0:
                raise ProblemError(f"{where}: [job].local.starts must be >= 0, got {value!r}")
            options["local"][key] = n
    elif local is not False:
        raise ProblemError(f"{where}: [job].local must be true, false or a table {{ starts, seed }}, got {local!r}")
    return options


def _list(value, where: str) -> list:
    if not isinstance(value, list):
        raise ProblemError(f"{where} must be a list of values, got {value!r}")
    if not value:
        raise ProblemError(f"{where} is empty: the product of the varied parameters would have no jobs")
    return value


def _axes(vary, base_spec: dict, checked: dict, joint_names: list[str], kind: str, where: str) -> list[Axis]:
    _check_keys(vary, VARY_KEYS, f"{where}: [vary]")
    axes = []
    if "criterion" in vary:
        values = _list(vary["criterion"], f"{where}: [vary].criterion")
        for v in values:
            if v not in CRITERIA:
                raise ProblemError(f"{where}: [vary].criterion: unknown criterion {v!r}; valid choices: "
                                   f"{format_choices(CRITERIA)}")
        axes.append(Axis("criterion", tuple(values), tuple({"criterion": v} for v in values)))
    if "duration" in vary:
        values = [_number(v, f"{where}: [vary].duration[{k}]", positive=True)
                  for k, v in enumerate(_list(vary["duration"], f"{where}: [vary].duration"))]
        axes.append(Axis("duration", tuple(values), tuple({"duration": v} for v in values)))
    if "payload" in vary:
        values = [_number(v, f"{where}: [vary].payload[{k}]") for k, v in
                  enumerate(_list(vary["payload"], f"{where}: [vary].payload"))]
        if any(v < 0 for v in values):
            raise ProblemError(f"{where}: [vary].payload: masses must be non-negative [kg], got {values!r}")
        axes.append(Axis("payload", tuple(values), tuple({"payload": v} for v in values)))
    if "independent_joints" in vary:
        values = _list(vary["independent_joints"], f"{where}: [vary].independent_joints")
        r = len(checked["redundancy"]["independent_joints"])
        for k, v in enumerate(values):
            if not (isinstance(v, list) and len(v) == r and all(isinstance(n, str) for n in v)):
                raise ProblemError(f"{where}: [vary].independent_joints[{k}] must be a list of {r} joint "
                                   f"name(s) (as the base problem's), got {v!r}")
            for n in v:
                if n not in joint_names:
                    raise ProblemError(f"{where}: [vary].independent_joints[{k}]: {n!r} is not a joint of the base "
                                       f"problem's robot; valid choices: {format_choices(joint_names)}")
        axes.append(Axis("independent_joints", tuple(tuple(v) for v in values),
                         tuple({"independent_joints": ",".join(v)} for v in values)))
    if "start" in vary:
        start = vary["start"]
        if not isinstance(start, dict) or not start:
            raise ProblemError(f"{where}: [vary].start must be a table {{ joint = [values] }} naming at least one "
                               f"joint; valid joints: {format_choices(joint_names)}")
        for joint, values in start.items():
            if joint not in joint_names:
                raise ProblemError(f"{where}: [vary].start.{joint}: {joint!r} is not a joint of the base problem's "
                                   f"robot; valid choices: {format_choices(joint_names)}")
            values = [_number(v, f"{where}: [vary].start.{joint}[{k}]")
                      for k, v in enumerate(_list(values, f"{where}: [vary].start.{joint}"))]
            axes.append(Axis(f"start.{joint}", tuple(values), tuple({f"start_{joint}": v} for v in values)))
    if "end_point" in vary:
        axes.append(_end_point_axis(vary["end_point"], base_spec, kind, where))
    return axes


def _end_point_axis(table, base_spec: dict, kind: str, where: str) -> Axis:
    at = f"{where}: [vary].end_point"
    _check_keys(table, END_POINT_KEYS, at)
    dim = 2 if kind == "planar" else 3
    relative = table.get("relative", kind == "pose")
    if not isinstance(relative, bool):
        raise ProblemError(f"{at}.relative must be true or false, got {relative!r}")
    if not relative and kind == "pose":
        last = base_spec["task"]["waypoints"][-1]
        if not (isinstance(last, dict) and "position" in last):
            raise ProblemError(f"{at}: relative = false needs the base problem's last waypoint to be a pose table "
                               f"{{ position = [...], rpy = [...] }} (its orientation is kept), got {last!r}; "
                               "use relative = true (an offset, the initial orientation kept)")
    modes = [m for m in ("grid", "random", "points") if m in table]
    if len(modes) != 1:
        raise ProblemError(f"{at} needs exactly one of 'grid' (counts per axis), 'random' (a count) or 'points' "
                           f"(a list), got {modes or 'none'}")
    mode = modes[0]
    if mode == "points":
        points = _list(table["points"], f"{at}.points")
        for k, p in enumerate(points):
            if not (isinstance(p, list) and len(p) == dim):
                raise ProblemError(f"{at}.points[{k}] must be {dim} coordinates [m] for a {kind} task, got {p!r}")
            [_number(c, f"{at}.points[{k}]") for c in p]
        points = np.asarray(points, dtype=float)
    else:
        bounds = []
        for key in ("lower", "upper"):
            value = table.get(key)
            if not (isinstance(value, list) and len(value) == dim):
                raise ProblemError(f"{at}.{key} must be {dim} coordinates [m] for a {kind} task, got {value!r}")
            bounds.append(np.array([_number(c, f"{at}.{key}") for c in value]))
        lower, upper = bounds
        if np.any(upper < lower):
            raise ProblemError(f"{at}: upper {upper.tolist()} must not be below lower {lower.tolist()}")
        if mode == "grid":
            counts = table["grid"]
            counts = [counts] * dim if not isinstance(counts, list) else counts
            if len(counts) != dim:
                raise ProblemError(f"{at}.grid must be one count or {dim} counts (one per axis), got {counts!r}")
            counts = [_number(c, f"{at}.grid", whole=True) for c in counts]
            if min(counts) <= 0:
                raise ProblemError(f"{at}.grid = {counts}: a count of 0 makes the product of the varied "
                                   "parameters empty (no jobs)")
            lines = [np.round(np.linspace(lo, hi, n), 12) if n > 1 else np.array([0.5 * (lo + hi)])
                     for lo, hi, n in zip(lower, upper, counts)]
            points = np.array(list(itertools.product(*lines)), dtype=float)
        else:
            count = _number(table["random"], f"{at}.random", whole=True)
            if count <= 0:
                raise ProblemError(f"{at}.random = {count}: no points makes the product of the varied parameters "
                                   "empty (no jobs)")
            seed = _number(table.get("seed", 0), f"{at}.seed", whole=True)
            points = np.random.default_rng(seed).uniform(lower, upper, size=(count, dim))
    if mode != "random" and "seed" in table:
        raise ProblemError(f"{at}.seed applies to random points only")
    names = ("dx", "dy", "dz") if relative else ("x", "y", "z")
    values = tuple((relative, tuple(float(c) for c in p)) for p in points)
    columns = tuple({f"end_{n}": float(c) for n, c in zip(names, p)} for p in points)
    return Axis("end_point", values, columns)


def _cases(axes: list[Axis], combine: str, where: str) -> list[tuple[int, ...]]:
    if not axes:
        return [()]
    if combine == "product":
        return list(itertools.product(*(range(len(a.values)) for a in axes)))
    lengths = {a.name: len(a.values) for a in axes}
    n = max(lengths.values())
    wrong = {k: v for k, v in lengths.items() if v not in (1, n)}
    if wrong:
        raise ProblemError(f"{where}: combine = 'zip' needs every varied parameter to have {n} values (or one); "
                           f"lengths: {lengths}")
    return [tuple(k if len(a.values) > 1 else 0 for a in axes) for k in range(n)]


def _apply(problem: dict, name: str, value) -> None:
    """Set one varied parameter in a problem file's data (in place)."""
    task = problem["task"]
    if name == "criterion":
        problem.setdefault("optimisation", {})["criterion"] = value
    elif name == "duration":
        old = float(task["duration"])
        task["duration"] = value
        if task.get("segment_durations"):
            task["segment_durations"] = [float(d) * value / old for d in task["segment_durations"]]
    elif name == "payload":
        robot = problem["robot"]
        robot["payload"] = {**robot.get("payload", {}), "mass": value}
    elif name == "independent_joints":
        problem["redundancy"]["independent_joints"] = list(value)
    elif name.startswith("start."):
        problem.setdefault("initial", {}).setdefault("joints", {})[name[len("start."):]] = value
    elif name == "end_point":
        relative, point = value
        last = task["waypoints"][-1]
        if relative:
            task["waypoints"][-1] = {"offset": list(point)}
        elif isinstance(last, dict) and "position" in last:
            task["waypoints"][-1] = {**last, "position": list(point)}
        else:
            task["waypoints"][-1] = list(point)
    else:  # pragma: no cover - the axes are built from VARY_KEYS
        raise ProblemError(f"unknown varied parameter {name!r}")


def _describe(params: dict) -> str:
    return ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in params.items())
