"""The problem schema: every field's type and shape is checked in one place, with one-line messages.

The shipped problem files validate; each kind of field refuses values of other
types (numbers never from strings, switches never from numbers), names the key,
the value and what is allowed; and the Python API (``parse_grid``,
``build_problem``) refuses the same values with the same rules.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import planar3_spec

import jdt_pin
from jdt_pin.errors import ProblemError
from jdt_pin.problem import schema
from jdt_pin.problem.file import tomllib
from jdt_pin.problem.grid import parse_grid
from jdt_pin.problem.shipped import problem_path, shipped_problems
from jdt_pin.task import TASK_KINDS


@pytest.mark.parametrize("name", sorted(shipped_problems()))
def test_shipped_problem_files_validate_and_keep_their_values(name):
    raw = tomllib.loads(problem_path(name).read_text())
    checked = schema.validate(raw)
    assert checked["task"]["duration"] == float(raw["task"]["duration"])
    assert checked["redundancy"]["independent_joints"] == list(np.atleast_1d(raw["redundancy"]["independent_joints"]))
    assert set(checked["grid"]) == set(raw.get("grid", {}))
    for preset, table in checked["grid"].items():
        parsed = parse_grid(table, checked["redundancy"]["independent_joints"], f"grid.{preset}")
        assert parsed.dt == float(raw["grid"][preset]["dt"])
    assert checked["task"]["kind"] in TASK_KINDS  # inferred when not given


def test_defaults_are_filled_in():
    spec = planar3_spec()
    del spec["optimisation"]
    del spec["robot"]["gravity"]
    checked = schema.validate(spec, default_name="from_file")
    assert checked["optimisation"] == {"criterion": "disturbance", "weights": None, "control": "torque",
                                       "effort_limits": False, "terminal_position": None,
                                       "terminal_tolerance": None, "peak_bound": None}
    assert checked["obstacles"] == [] and checked["clearance"]["margin"] == 0.0
    assert checked["robot"]["gravity"] is True and checked["robot"]["package_dirs"] == []
    assert checked["name"] == planar3_spec()["name"]
    del spec["name"]
    assert schema.validate(spec, default_name="from_file")["name"] == "from_file"


def _with(section, key, value):
    spec = planar3_spec()
    spec.setdefault(section, {})[key] = value
    return spec


@pytest.mark.parametrize("section, key, value, message", [
    ("task", "duration", "1.01", "[task].duration must be a positive finite number [s], got '1.01'"),
    ("task", "duration", True, "[task].duration must be a positive finite number [s], got True"),
    ("task", "duration", -1.0, "[task].duration must be a positive finite number [s], got -1.0"),
    ("optimisation", "effort_limits", 0, "[optimisation].effort_limits must be true or false (without quotes), got 0"),
    ("optimisation", "effort_limits", "false", "must be true or false (without quotes), got 'false'"),
    ("robot", "package_dirs", "meshes", "[robot].package_dirs must be a list of folder names, got 'meshes'"),
    ("robot", "gravity", [0.0, 0.0], "[robot].gravity must be true, false or [gx, gy, gz] (m/s^2), got [0.0, 0.0]"),
    ("robot", "gravity", [0.0, 0.0, float("nan")], "[robot].gravity must be true, false or [gx, gy, gz]"),
    ("robot", "urdf", 5, "[robot].urdf must be a string, got 5"),
    ("robot", "locked_joints", {"joint2": "0.1"}, "[robot].locked_joints.joint2 must be a finite number, got '0.1'"),
    ("initial", "unit", "grad", "[initial].unit must be one of 'rad', 'deg', got 'grad'"),
    ("initial", "joints", [0.0, 0.5], "[initial].joints must be a table {joint = value}, got [0.0, 0.5]"),
    ("task", "waypoints", ["initial"], "[task].waypoints must be a list of at least 2 waypoints"),
    ("task", "waypoints", ["initial", [1.0, 1.0, 1.0, 1.0]], "[task].waypoints[1] must be a list of 2 or 3 finite"),
    ("task", "waypoints", ["initial", {"offset": [0.1]}], "[task].waypoints[1].offset must be a list of 2 or 3"),
    ("task", "waypoints", ["initial", {"offset": [0.1, 0.0, 0.0]}], "offset must have 2 numbers [m] for a planar"),
    ("task", "waypoints", ["initial", {"position": [1, 1, 1], "quaternion": [0, 0, 0, 0]}], "must not be zero"),
    ("task", "waypoints", ["initial", {"position": [1, 1, 1], "rpy": [0, 0, 0], "quaternion": [0, 0, 0, 1]}],
     "give 'rpy' or 'quaternion', not both"),
    ("task", "waypoints", ["initial", {"spot": [1, 1]}], "[task].waypoints[1]: unknown key(s) ['spot']"),
    ("task", "kind", "orientation", "[task].kind must be one of 'planar', 'position', 'pose', got 'orientation'"),
    ("redundancy", "independent_joints", 3, "[redundancy].independent_joints must be a joint name or a list of joint"),
    ("redundancy", "independent_joints", [], "[redundancy].independent_joints must be a joint name or a list"),
    ("optimisation", "criterion", ["disturbance"], "[optimisation].criterion must be one of 'disturbance', 'torque'"),
    ("optimisation", "weights", [1.0, -1.0, 1.0], "[optimisation].weights[1] must be a non-negative finite number"),
    ("optimisation", "terminal_position", [0.1, 0.2], "terminal_position must be 'free', 1 number(s) [rad or m] or a"),
    ("optimisation", "terminal_position", "fixed", "terminal_position must be 'free', 1 number(s)"),
    ("optimisation", "terminal_tolerance", 0.0, "terminal_tolerance must be a positive finite number [rad or m]"),
    ("optimisation", "speed", 1.0, "[optimisation]: unknown key(s) ['speed']; valid keys: 'control', 'criterion'"),
])
def test_each_field_refuses_other_types_naming_key_value_and_choices(section, key, value, message):
    with pytest.raises(ProblemError) as info:
        schema.validate(_with(section, key, value))
    text = str(info.value)
    assert message in text and "\n" not in text, text


@pytest.mark.parametrize("change, message", [
    (lambda s: s.pop("robot"), "problem file: missing section [robot]"),
    (lambda s: s.update(robots={}), "problem file: unknown key(s) ['robots']"),
    (lambda s: s.update(robot=[1]), "[robot] must be a table, got [1]"),
    (lambda s: s["robot"].update(example_robot_data="panda"), "give exactly one of 'urdf'"),
    (lambda s: s["robot"].pop("ee_frame"), "[robot]: missing key(s) ['ee_frame']"),
    (lambda s: s.update(name="../x"), "name must be letters, digits"),
    (lambda s: s.update(grid=3), "grid must be a table of presets, e.g. [grid.default], got 3"),
    (lambda s: s["grid"].update(bad=[1]), "grid.bad must be a table, got [1]"),
])
def test_sections_and_cross_field_rules(change, message):
    spec = copy.deepcopy(planar3_spec())
    change(spec)
    with pytest.raises(ProblemError, match=None) as info:
        schema.validate(spec)
    assert message in str(info.value), str(info.value)


@pytest.mark.parametrize("table, message", [
    ({"dt": "0.0101"}, "grid.x.dt must be a positive finite number [s], got '0.0101'"),
    ({"knot_dt": float("inf")}, "grid.x.knot_dt must be a positive finite number [s], got inf"),
    ({"joint3": {"position": ["-1", 1, 0.1], "velocity": [-1, 1, 0.1], "control": [-1, 1, 0.1]}},
     "grid.x.joint3.position must be [lower, upper, step], got ['-1', 1, 0.1]"),
    ({"joint3": {"position": [True, 1, 0.1], "velocity": [-1, 1, 0.1], "control": [-1, 1, 0.1]}},
     "grid.x.joint3.position must be [lower, upper, step]"),
    ({"joint3": {"position": [-1, 1, 0.1], "velocity": [-1, 1, 0.1], "control": [-1, 1, 0.1], "ctrl": 1}},
     "grid.x.joint3: unknown key(s) ['ctrl']; valid keys: 'control', 'position', 'velocity'"),
    ({"joint3": {"position": [-1, 1, 0.1], "velocity": [-1, 1, 0.1]}},
     "grid.x.joint3: missing key(s) ['control'] ([lower, upper, step] each)"),
    ({"joint2": {"position": [-1, 1, 0.1], "velocity": [-1, 1, 0.1], "control": [-1, 1, 0.1]}},
     "grid.x: unknown key(s) ['joint2']"),
])
def test_grid_presets_through_the_python_api_follow_the_same_schema(table, message):
    base = {"dt": 0.05, "joint3": {"position": [-1, 1, 0.1], "velocity": [-1, 1, 0.1], "control": [-1, 1, 0.1]}}
    base.update(table)
    with pytest.raises(ProblemError) as info:
        parse_grid(base, ["joint3"], "grid.x")
    assert message in str(info.value), str(info.value)


def test_build_problem_uses_the_schemas_fields(coarse_problem):
    p = coarse_problem
    args = (p.task, ["joint3"], p.q0)
    with pytest.raises(ProblemError, match="terminal_position must be 'free', 1 number"):
        jdt_pin.build_problem(*args, terminal_position="0.1")
    with pytest.raises(ProblemError, match="terminal_tolerance must be a positive finite number"):
        jdt_pin.build_problem(*args, terminal_position=0.1, terminal_tolerance=float("nan"))
    with pytest.raises(ProblemError, match="control_type must be one of 'torque', 'acceleration', got 'velocity'"):
        jdt_pin.build_problem(*args, control_type="velocity")
    ok = jdt_pin.build_problem(*args, terminal_position=np.array([0.1]), terminal_tolerance=np.float64(0.02))
    assert ok.terminal_position.tolist() == [0.1] and ok.terminal_tolerance == 0.02
