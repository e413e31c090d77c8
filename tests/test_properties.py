"""Property-based robustness: mutated problem files and results files never give a traceback.

Each example mutates a shipped file (a value of another type or shape, a
hostile number, a deleted or added key, corrupted text; for results files,
truncation, missing or reshaped arrays, broken metadata) and runs it through
the command line in-process. Whatever the mutation, the command either
accepts it or exits 2 with one line; never a traceback (exit 3), and a
number-valued or switch-valued field never silently accepts a value of
another type.
"""

from __future__ import annotations

import contextlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import ROBOTS

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from jdt_pin.app.cli import main  # noqa: E402
from jdt_pin.problem.file import tomllib  # noqa: E402

PROBLEM = tomllib.loads((ROBOTS / "planar3.toml").read_text())
PROBLEM["robot"]["urdf"] = str(ROBOTS / "planar3" / "planar3.urdf")
#: Fields that accept more than one type by design (e.g. gravity = true or [gx, gy, gz]).
POLYMORPHIC = {("robot", "gravity"), ("optimisation", "terminal_position"), ("task", "waypoints")}

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

hostile_numbers = st.sampled_from([0, -1, 1e308, -1e308, 1e-308, float("nan"), float("inf"), -float("inf"),
                                   2**63, -(2**63), 1e9, 1e-9])
values = st.recursive(
    st.one_of(st.booleans(), st.integers(-10, 10), hostile_numbers, st.text(max_size=6), st.just("false"),
              st.floats(allow_nan=False, allow_infinity=False, width=32)),
    lambda children: st.one_of(st.lists(children, max_size=4), st.dictionaries(st.text(max_size=4), children,
                                                                               max_size=3)),
    max_leaves=6,
)


def _paths(tree, prefix=()):
    """Every key path of a nested dict (tables and their leaves)."""
    for key, value in tree.items():
        yield (*prefix, key)
        if isinstance(value, dict):
            yield from _paths(value, (*prefix, key))


PATHS = sorted(_paths(PROBLEM))


def _kind(value):
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    return type(value).__name__


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{ " + ", ".join(f"{_string(k)} = {_toml(v)}" for k, v in value.items()) + " }"


def _string(text: str) -> str:
    """A TOML basic string: JSON's escapes, astral characters kept as they are, DEL escaped."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _dump(tree, prefix=()) -> str:
    scalars = [f"{_string(k)} = {_toml(v)}" for k, v in tree.items() if not isinstance(v, dict)]
    lines = ([f"[{'.'.join(_string(p) for p in prefix)}]"] if prefix else []) + scalars
    for k, v in tree.items():
        if isinstance(v, dict):
            lines.append(_dump(v, (*prefix, k)))
    return "\n".join(lines)


def _run(args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def _check(path: Path) -> tuple[int, str]:
    code, _, err = _run(["check", str(path), "--preset", "default"])
    assert code != 3 and "Traceback" not in err, err
    assert code in (0, 1, 2), (code, err)
    if code == 2:
        assert len(err.strip().splitlines()) == 1, err
    return code, err


def _mutated(path_index: int, action: str, value):
    import copy

    tree = copy.deepcopy(PROBLEM)
    path = PATHS[path_index % len(PATHS)]
    parent = tree
    for key in path[:-1]:
        parent = parent[key]
    original = parent[path[-1]]
    if action == "delete":
        del parent[path[-1]]
    elif action == "add":
        target = parent[path[-1]] if isinstance(original, dict) else parent
        target["unknown_key"] = value
    else:
        parent[path[-1]] = value
    return tree, path, original


@SETTINGS
@given(path_index=st.integers(0, 10_000), action=st.sampled_from(["replace", "replace", "delete", "add"]),
       value=values)
def test_mutated_problem_files_are_accepted_or_refused_in_one_line(tmp_path_factory, path_index, action, value):
    tree, path, original = _mutated(path_index, action, value)
    file = tmp_path_factory.mktemp("p") / "p.toml"
    file.write_text(_dump(tree))
    code, err = _check(file)
    if action == "add":
        assert code == 2 and "unknown_key" in err, err  # unknown keys are refused, never ignored
    if action == "replace" and code != 2 and path not in POLYMORPHIC and path[-1] != "unit":
        if _kind(original) in ("number", "bool") and _kind(value) != _kind(original):
            pytest.fail(f"{'.'.join(path)} = {value!r} (was {original!r}) was accepted")


@SETTINGS
@given(position=st.floats(0.0, 1.0), kind=st.sampled_from(["delete", "insert", "replace"]),
       char=st.sampled_from(list("=[]{}\"'#\n\\,.0x-") + ["\x00", "é", "\ufeff"]))
def test_corrupted_problem_text_is_accepted_or_refused_in_one_line(tmp_path_factory, position, kind, char):
    text = (ROBOTS / "planar3.toml").read_text().replace(
        'urdf = "planar3/planar3.urdf"', f'urdf = "{ROBOTS / "planar3" / "planar3.urdf"}"')
    i = int(position * (len(text) - 1))
    text = {"delete": text[:i] + text[i + 1:], "insert": text[:i] + char + text[i:],
            "replace": text[:i] + char + text[i + 1:]}[kind]
    file = tmp_path_factory.mktemp("t") / "p.toml"
    file.write_text(text, encoding="utf-8")
    _check(file)


@pytest.fixture(scope="module")
def saved_result(tmp_path_factory, coarse_results):
    path = tmp_path_factory.mktemp("r") / "r.npz"
    coarse_results["disturbance"].save(path)
    return path


@SETTINGS
@given(mutation=st.sampled_from(["truncate", "drop", "reshape", "retype", "meta"]), where=st.floats(0.0, 1.0),
       key_index=st.integers(0, 100))
def test_mutated_results_files_are_read_or_refused_in_one_line(tmp_path_factory, saved_result, mutation, where,
                                                               key_index):
    folder = tmp_path_factory.mktemp("m")
    path = folder / "m.npz"
    raw = saved_result.read_bytes()
    if mutation == "truncate":
        path.write_bytes(raw[: int(where * len(raw))])
    else:
        with np.load(saved_result, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        key = sorted(arrays)[key_index % len(arrays)]
        if mutation == "drop":
            del arrays[key]
        elif mutation == "reshape":
            arrays[key] = np.resize(arrays[key], (max(1, int(where * 7)), 3)) if arrays[key].size else np.zeros(2)
        elif mutation == "retype":
            arrays[key] = np.array(["x"] * max(1, arrays[key].size)) if arrays[key].dtype.kind != "U" else np.ones(3)
        else:
            meta = str(arrays["meta"])
            cut = int(where * len(meta))
            arrays["meta"] = np.array(meta[:cut] + "}" * (key_index % 2) + "[1,2]" * (key_index % 3 == 0))
        np.savez(path, **arrays)
    assert zipfile.is_zipfile(saved_result)
    for args in (["info", str(path)], ["export", str(path), "--csv", str(folder / "m.csv")]):
        code, _, err = _run(args)
        assert code in (0, 1, 2) and "Traceback" not in err, (args, err)
        if code == 2:
            assert len(err.strip().splitlines()) == 1, err
