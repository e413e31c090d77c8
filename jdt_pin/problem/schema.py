"""The problem file's schema: every key, its type and its shape, checked in one place.

:func:`validate` takes a problem file's plain data (what TOML gives) and
returns it checked and normalised — numbers as floats, one-or-many fields as
lists, waypoints in one tagged form, defaults filled in — or raises
:class:`~jdt_pin.errors.ProblemError` with one line that names the key, the
value and what is allowed. Numbers are never read from strings, switches never
from numbers or strings, and no key is ignored.

What needs the robot (joint and frame names, joint limits, the initial pose)
is checked afterwards by :func:`~jdt_pin.problem.file.problem_from_dict` and
:func:`~jdt_pin.problem.build_problem`. The Python API checks its arguments
with the same fields (:data:`RANGE`, :func:`grid_preset`,
:func:`terminal_position_field`), so a value means the same wherever it is given.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import ProblemError, format_choices
from ..task.end_effector import TASK_KINDS
from ..task.path import PASSING
from ..task.timing import TIME_SCALINGS
from .criteria import BUILTIN_CRITERIA

#: Control types: the independent joints' torques (as in the paper) or their accelerations.
CONTROL_TYPES = ("torque", "acceleration")


class Field:
    """One value's type and shape: :meth:`check` returns it normalised or raises :class:`ProblemError`."""

    description = "a value"

    def check(self, value, where: str):
        """``value`` normalised; ``where`` names it in the error (e.g. ``"[task].duration"``)."""
        return self._check(value, where)

    def refuse(self, value, where: str):
        """Raise the error saying what ``where`` must be."""
        raise ProblemError(f"{where} must be {self._describe()}, got {value!r}")

    def _describe(self) -> str:
        return self.description

    def _check(self, value, where: str):
        raise NotImplementedError


def key_path(where: str, name) -> str:
    """``where.name``; a name that is not plain text (e.g. control characters) is quoted: messages stay one line."""
    plain = isinstance(name, str) and name.isprintable() and name.strip() == name and name != ""
    return f"{where}.{name}" if plain else f"{where}[{name!r}]"


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.number)) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True)
class Number(Field):
    """A finite number, never a string or a boolean; ``positive`` or ``nonnegative`` if asked; ``unit`` in messages."""

    positive: bool = False
    nonnegative: bool = False
    unit: str = ""

    def _describe(self) -> str:
        sign = "positive " if self.positive else "non-negative " if self.nonnegative else ""
        return f"a {sign}finite number" + (f" [{self.unit}]" if self.unit else "")

    def _check(self, value, where: str) -> float:
        if not _is_number(value) or not math.isfinite(value) or (self.positive and not value > 0) or (
                self.nonnegative and not value >= 0):
            self.refuse(value, where)
        return float(value)


@dataclass(frozen=True)
class Numbers(Field):
    """A list of ``lengths`` finite numbers (one allowed length or several)."""

    lengths: tuple[int, ...]
    unit: str = ""

    def _describe(self) -> str:
        count = " or ".join(str(n) for n in self.lengths)
        return f"a list of {count} finite numbers" + (f" [{self.unit}]" if self.unit else "")

    def _check(self, value, where: str) -> list[float]:
        if not isinstance(value, (list, tuple, np.ndarray)) or len(value) not in self.lengths or not all(
                _is_number(v) and math.isfinite(v) for v in value):
            self.refuse(value, where)
        return [float(v) for v in value]


class Flag(Field):
    """``true`` or ``false``."""

    description = "true or false (without quotes)"

    def _check(self, value, where: str) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            self.refuse(value, where)
        return bool(value)


@dataclass(frozen=True)
class Text(Field):
    """A string, optionally matching ``pattern`` (``description`` then says what is allowed)."""

    pattern: str | None = None
    description: str = "a string"

    def _check(self, value, where: str) -> str:
        if not isinstance(value, str) or (self.pattern is not None and not re.fullmatch(self.pattern, value)):
            self.refuse(value, where)
        return value


@dataclass(frozen=True)
class Choice(Field):
    """One of a few names."""

    choices: tuple[str, ...]

    def _describe(self) -> str:
        return f"one of {format_choices(self.choices)}"

    def _check(self, value, where: str) -> str:
        if not isinstance(value, str) or value not in self.choices:
            self.refuse(value, where)
        return value


@dataclass(frozen=True)
class OneOf(Field):
    """The first of ``fields`` that accepts the value."""

    fields: tuple[Field, ...]
    description: str

    def _check(self, value, where: str):
        for option in self.fields:
            try:
                return option.check(value, where)
            except ProblemError:
                pass
        self.refuse(value, where)


@dataclass(frozen=True)
class Literal(Field):
    """Exactly ``value`` (e.g. ``"free"``), read as ``means``."""

    value: str
    means: object = None

    def _describe(self) -> str:
        return repr(self.value)

    def _check(self, value, where: str):
        if value != self.value or not isinstance(value, str):
            self.refuse(value, where)
        return self.means


@dataclass(frozen=True)
class ListOf(Field):
    """A list of at least ``min_length`` items; ``single`` accepts one item alone as a list of one."""

    item: Field
    description: str
    min_length: int = 0
    single: bool = False

    def _check(self, value, where: str) -> list:
        if self.single and not isinstance(value, list):
            value = [value]
        if not isinstance(value, list) or len(value) < self.min_length:
            self.refuse(value, where)
        if self.single:  # items of a one-or-many field are refused as the whole field
            try:
                return [self.item.check(v, where) for v in value]
            except ProblemError:
                self.refuse(value[0] if len(value) == 1 else value, where)
        return [self.item.check(v, f"{where}[{k}]") for k, v in enumerate(value)]


@dataclass(frozen=True)
class NameTable(Field):
    """A table ``{name = value}`` whose names are chosen by the user (joints, presets)."""

    item: Field
    description: str

    def _check(self, value, where: str) -> dict:
        if not isinstance(value, Mapping):
            self.refuse(value, where)
        return {name: self.item.check(v, key_path(where, name)) for name, v in value.items()}


@dataclass(frozen=True)
class Table(Field):
    """A table of known keys: unknown keys and missing ``required`` ones are refused; ``defaults`` fill the rest."""

    fields: Mapping[str, Field]
    required: tuple[str, ...] = ()
    defaults: Mapping[str, object] = field(default_factory=dict)
    hint: str = ""  # added to a missing-key message
    description: str = "a table"

    def _check(self, value, where: str) -> dict:
        if not isinstance(value, Mapping):
            self.refuse(value, where)
        unknown = sorted(set(value) - set(self.fields), key=str)
        if unknown:
            raise ProblemError(f"{where}: unknown key(s) {unknown}; valid keys: {format_choices(sorted(self.fields))}")
        missing = [k for k in self.required if k not in value]
        if missing:
            raise ProblemError(f"{where}: missing key(s) {missing}" + (f" ({self.hint})" if self.hint else ""))
        checked = dict(self.defaults)
        checked.update({key: self.fields[key].check(v, key_path(where, key)) for key, v in value.items()})
        return checked


class Deferred(Field):
    """A table whose keys are checked later, by a schema that depends on other fields (:func:`grid_preset`)."""

    description = "a table"

    def _check(self, value, where: str) -> dict:
        if not isinstance(value, Mapping):
            self.refuse(value, where)
        return dict(value)


class RangeTriple(Field):
    """``[lower, upper, step]`` with lower < upper and 0 < step <= upper - lower."""

    description = "[lower, upper, step]"

    def _check(self, value, where: str) -> tuple[float, float, float]:
        if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 3 or not all(_is_number(v) for v in value):
            self.refuse(value, where)
        lower, upper, step = (float(v) for v in value)
        if not all(math.isfinite(v) for v in (lower, upper, step)):
            raise ProblemError(f"{where} must be finite numbers, got {value!r}")
        if not upper > lower:
            raise ProblemError(f"{where}: lower ({lower:g}) must be below upper ({upper:g})")
        if not step > 0.0:
            raise ProblemError(f"{where}: step must be positive, got {step:g}")
        if step > upper - lower:
            raise ProblemError(f"{where}: step {step:g} is larger than the range [{lower:g}, {upper:g}]")
        return lower, upper, step


class Waypoint(Field):
    """A task waypoint in one tagged form.

    One of ``{"initial": True}``, ``{"point": [..]}``, ``{"offset": [..]}`` or
    ``{"position": [..], "rpy": [..] | "quaternion": [..]}`` (a pose; rotation optional).
    """

    description = "'initial', a list of 2 or 3 coordinates [m], {offset = [..]} or a pose table"
    _point = Numbers((2, 3), "m")
    _offset = Table({"offset": Numbers((2, 3), "m")}, required=("offset",))
    _pose = Table({"position": Numbers((3,), "m"), "rpy": Numbers((3,), "rad"), "quaternion": Numbers((4,))},
                  required=("position",))

    def _check(self, value, where: str) -> dict:
        if value == "initial":
            return {"initial": True}
        if isinstance(value, list):
            if not all(_is_number(v) for v in value):
                raise ProblemError(f"{where} must be made of numbers, got {value!r}")
            return {"point": self._point.check(value, where)}
        if isinstance(value, Mapping):
            if "offset" in value:
                return self._offset.check(value, where)
            pose = self._pose.check(value, where)
            if "rpy" in pose and "quaternion" in pose:
                raise ProblemError(f"{where}: give 'rpy' or 'quaternion', not both")
            if "quaternion" in pose and not np.linalg.norm(pose["quaternion"]) > 1e-9:
                raise ProblemError(f"{where}.quaternion must not be zero, got {value['quaternion']!r}")
            return pose
        self.refuse(value, where)


RANGE = RangeTriple()
JOINT_GRID = Table({k: RANGE for k in ("position", "velocity", "control")},
                   required=("position", "velocity", "control"), hint="[lower, upper, step] each",
                   description="a table {position = [..], velocity = [..], control = [..]}")


def grid_preset(independent: Sequence[str]) -> Table:
    """The schema of one grid preset (``[grid.NAME]``) for these independent joints."""
    return Table(
        {"dt": Number(positive=True, unit="s"), "knot_position_step": Number(positive=True, unit="rad or m"),
         "knot_dt": Number(positive=True, unit="s"), **{name: JOINT_GRID for name in independent}},
        required=("dt", *independent), hint="'dt', the time step [s], and a table per independent joint",
    )


def terminal_position_field(r: int) -> Field:
    """The terminal position's field: ``"free"`` (None), r coordinates [rad or m] at T, or a per-joint table.

    One number alone when r = 1. The table ``{joint = value or [lower, upper]}``
    names every independent joint; a range means anywhere in it.
    """
    numbers = Numbers((r,), "rad or m")
    per_joint = NameTable(OneOf((Number(), Numbers((2,), "rad or m")), "a number or [lower, upper] [rad or m]"),
                          "a table {joint = value or [lower, upper]}")
    fields = (Literal("free"), numbers) + ((Number(),) if r == 1 else ()) + (per_joint,)
    return OneOf(fields, f"'free', {r} number(s) [rad or m] or a table {{joint = value or [lower, upper]}}")


#: A problem's name becomes part of output file names: no folders, no leading dot.
NAME = Text(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*",
            "letters, digits, '_', '.', '+' or '-' (it names output files; no folders)")
JOINT_VALUES = NameTable(Number(), "a table {joint = value}")
JOINT_LIMITS = NameTable(
    Table({"position": Numbers((2,), "rad or m"), "velocity": Number(positive=True, unit="rad/s or m/s"),
           "effort": Number(positive=True, unit="N·m or N")},
          hint="some of position = [lower, upper], velocity, effort",
          description="a table {position = [lower, upper], velocity = v, effort = e} (each optional)"),
    "a table {joint = {position = [lower, upper], velocity = v, effort = e}}")

SECTIONS: dict[str, Table] = {
    "robot": Table(
        {"urdf": Text(), "example_robot_data": Text(), "ee_frame": Text(),
         "gravity": OneOf((Flag(), Numbers((3,))), "true, false or [gx, gy, gz] (m/s^2)"),
         "locked_joints": JOINT_VALUES, "package_dirs": ListOf(Text(), "a list of folder names"),
         "joint_limits": JOINT_LIMITS, "gravity_feedforward": Flag(),
         "payload": Table({"mass": Number(nonnegative=True, unit="kg"), "com": Numbers((3,), "m")},
                          required=("mass",), hint="mass = kg and optionally com = [x, y, z] m",
                          description="a table {mass = kg, com = [x, y, z] m}")},
        required=("ee_frame",), defaults={"gravity": True, "locked_joints": {}, "package_dirs": [],
                                          "joint_limits": {}, "gravity_feedforward": False, "payload": {}}),
    "initial": Table({"unit": Choice(("rad", "deg")), "joints": JOINT_VALUES},
                     required=("joints",), defaults={"unit": "rad"}),
    "task": Table(
        {"kind": Choice(tuple(TASK_KINDS)), "waypoints": ListOf(Waypoint(), "a list of at least 2 waypoints", 2),
         "duration": Number(positive=True, unit="s"), "scaling": Choice(tuple(TIME_SCALINGS)), "frame": Text(),
         "segment_durations": ListOf(Number(positive=True, unit="s"),
                                     "a list of positive durations [s], one per segment", 1),
         "passing": Choice(PASSING)},
        required=("waypoints", "duration"),
        defaults={"scaling": "quintic", "kind": None, "frame": None, "segment_durations": None,
                  "passing": "stop"}),
    "redundancy": Table(
        {"independent_joints": ListOf(Text(), "a joint name or a list of joint names", 1, single=True)},
        required=("independent_joints",)),
}


def optimisation_section(r: int) -> Table:
    """The schema of ``[optimisation]`` for ``r`` independent joints (the terminal position has r values)."""
    return Table(
        {"criterion": Choice(tuple(BUILTIN_CRITERIA)), "weights": ListOf(Number(nonnegative=True),
                                                                           "a list of non-negative numbers"),
         "control": Choice(CONTROL_TYPES), "effort_limits": Flag(), "terminal_position": terminal_position_field(r),
         "terminal_tolerance": Number(positive=True, unit="rad or m"),
         "peak_bound": Number(positive=True, unit="the criterion's unit, N²·m²")},
        defaults={"criterion": "disturbance", "weights": None, "control": "torque", "effort_limits": False,
                  "terminal_position": None, "terminal_tolerance": None, "peak_bound": None})


#: ``[[obstacles]]``: static obstacles (:class:`~jdt_pin.model.clearance.Obstacle`).
OBSTACLE = Table(
    {"name": NAME, "shape": Choice(("sphere", "box", "capsule", "cylinder", "mesh", "urdf")), "urdf": Text(),
     "position": Numbers((3,), "m"), "rpy": Numbers((3,), "rad"), "radius": Number(positive=True, unit="m"),
     "size": Numbers((3,), "m"), "length": Number(positive=True, unit="m"), "mesh": Text(),
     "scale": Numbers((3,)), "margin": Number(nonnegative=True, unit="m")},
    required=("shape",), hint="shape = 'sphere', 'box', 'capsule', 'cylinder', 'mesh' or 'urdf', and its dimensions",
    description="a table {shape = .., position = [x, y, z], ...}")
OBSTACLES = ListOf(OBSTACLE, "a list of obstacle tables ([[obstacles]])")
#: ``[clearance]``: margins [m], the links kept clear, self-collision pairs.
CLEARANCE = Table(
    {"margin": Number(nonnegative=True, unit="m"), "links": ListOf(Text(), "a list of link names"),
     "self_pairs": ListOf(ListOf(Text(), "a pair of link names [a, b]", 2), "a list of link pairs [[a, b], ...]"),
     "self_margin": Number(nonnegative=True, unit="m")},
    defaults={"margin": 0.0, "links": [], "self_pairs": [], "self_margin": 0.0})

#: ``[grid.NAME]`` tables; each is checked by :func:`grid_preset` when the problem is built, once the
#: robot has said whether the independent joints exist (an unknown joint is the clearer error).
GRIDS = NameTable(Deferred(), "a table of presets, e.g. [grid.default]")
TOP_LEVEL = ("name", *SECTIONS, "optimisation", "grid", "obstacles", "clearance")


def validate(spec: Mapping, default_name: str = "problem") -> dict:
    """A problem file's data checked against the schema and normalised (module docstring).

    Returns:
        ``{"name": str, "robot": {...}, "initial": {...}, "task": {...}, "redundancy": {...},
        "optimisation": {...}, "grid": {preset: {...}}, "obstacles": [...], "clearance": {...}}`` with
        every optional key present.

    Raises:
        ProblemError: The first key whose value has the wrong type or shape, an
            unknown key, or a missing one.
    """
    if not isinstance(spec, Mapping):
        raise ProblemError(f"a problem must be a table of sections, got {spec!r}")
    unknown = sorted(set(spec) - set(TOP_LEVEL), key=str)
    if unknown:
        raise ProblemError(f"problem file: unknown key(s) {unknown}; valid keys: {format_choices(TOP_LEVEL)}")
    missing = [s for s in SECTIONS if s not in spec]
    if missing:
        raise ProblemError(f"problem file: missing section [{missing[0]}]")
    checked = {"name": NAME.check(spec.get("name", default_name), "name")}
    checked.update({s: table.check(spec[s], f"[{s}]") for s, table in SECTIONS.items()})
    robot = checked["robot"]
    if ("urdf" in robot) == ("example_robot_data" in robot):
        raise ProblemError("[robot]: give exactly one of 'urdf' (a path) or 'example_robot_data' (a name)")
    independent = checked["redundancy"]["independent_joints"]
    checked["optimisation"] = optimisation_section(len(independent)).check(spec.get("optimisation", {}),
                                                                           "[optimisation]")
    checked["grid"] = GRIDS.check(spec.get("grid", {}), "grid")
    checked["obstacles"] = OBSTACLES.check(spec.get("obstacles", []), "[[obstacles]]")
    checked["clearance"] = CLEARANCE.check(spec.get("clearance", {}), "[clearance]")
    for k, pair in enumerate(checked["clearance"]["self_pairs"]):
        if len(pair) != 2:
            raise ProblemError(f"[clearance].self_pairs[{k}] must be a pair of link names [a, b], got {pair!r}")
    _check_task(checked["task"])
    return checked


def _check_task(task: dict) -> None:
    """The task kind, inferred from the waypoints when not given, and the offsets' length for that kind."""
    waypoints = task["waypoints"]
    if task["kind"] is None:
        if any("rpy" in w or "quaternion" in w for w in waypoints):
            task["kind"] = "pose"
        elif any(len(w.get("point", ())) == 2 for w in waypoints):
            task["kind"] = "planar"
        else:
            task["kind"] = "position"
    dim = 2 if task["kind"] == "planar" else 3
    for k, w in enumerate(waypoints):
        if "offset" in w and len(w["offset"]) != dim:
            raise ProblemError(f"[task].waypoints[{k}].offset must have {dim} numbers [m] for a "
                               f"{task['kind']} task, got {w['offset']!r}")


