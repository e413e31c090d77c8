"""The package's architecture, read from its imports (ast): layers, no circles, no private names across modules."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest
from conftest import ROOT

PACKAGE = ROOT / "jdt_pin"
#: The pipeline, bottom to top: a module may import only from its own layer or those below.
LAYERS = [
    {"errors", "version", "interrupts", "files", "progress", "robots", "jit"},
    {"model"},
    {"task"},
    {"redundancy"},
    {"problem"},
    {"results"},
    {"schemes"},
    {"dp"},
    {"analysis"},
    {"viz"},
    {"sweep"},
    {"app"},
]
#: The package's entry points sit above every layer.
TOP = {"__init__", "__main__"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """(imported jdt_pin module, names imported from it, line) for every import in the module, nested ones too."""
    is_package = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name.split(".")[0] == "jdt_pin"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base if is_package else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "jdt_pin":
                continue
            names = [a.name for a in node.names]
            known = modules()
            # "from .pkg import module" imports a module, not a name
            submodules = [n for n in names if f"{target}.{n}" in known]
            for n in submodules:
                out.append((f"{target}.{n}", [], node.lineno))
            rest = [n for n in names if n not in submodules]
            if rest or not submodules:
                out.append((target, rest, node.lineno))
    return out


def layer_of(name: str) -> int:
    parts = name.split(".")
    if len(parts) == 1 or parts[1] in TOP:
        return len(LAYERS)
    for index, layer in enumerate(LAYERS):
        if parts[1] in layer:
            return index
    raise AssertionError(f"{name} belongs to no layer: add its folder to LAYERS in tests/test_layout.py")


def graph() -> dict[str, set[str]]:
    known = modules()
    edges = {}
    for name, path in known.items():
        edges[name] = {target for target, _, _ in imports(name, path) if target in known and target != name}
    return edges


def test_every_module_is_in_a_layer():
    for name in modules():
        layer_of(name)


def test_imports_only_go_down_the_layers():
    wrong = []
    for name, path in modules().items():
        for target, _, line in imports(name, path):
            if layer_of(target) > layer_of(name):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {target} (a higher layer)")
    assert not wrong, "\n".join(wrong)


def test_no_import_of_another_modules_private_names():
    wrong = []
    for name, path in modules().items():
        for target, names, line in imports(name, path):
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if any(part.startswith("_") and not part.startswith("__") for part in target.split(".")):
                private.append(target)
            if private and target != name:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {private} from {target}")
    assert not wrong, "\n".join(wrong)


def find_cycles(edges: dict[str, set[str]]) -> list[str]:
    """Import circles of the module graph ``edges`` (a package importing its own modules is not one)."""
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            # a package imports its own modules to re-export them: that is not a circle
            if nxt.startswith(node + "."):
                continue
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [])
    return cycles


def test_no_import_circles():
    cycles = find_cycles(graph())
    assert not cycles, "\n".join(cycles)


def test_the_checks_would_catch_a_violation(tmp_path):
    """The checks above are not vacuous: a planted upward import, private import and circle are found."""
    edges = graph()
    assert "jdt_pin.dp.driver" in edges["jdt_pin"] and edges["jdt_pin.dp.driver"], "the import graph is empty"
    assert layer_of("jdt_pin.viz.plots") > layer_of("jdt_pin.model.robot")
    fake = tmp_path / "jdt_pin" / "model" / "bad.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("from ..viz.plots import _pyplot\nfrom . import bad\n")
    found = imports("jdt_pin.model.bad", fake)
    assert ("jdt_pin.viz.plots", ["_pyplot"], 1) in found
    assert layer_of(found[0][0]) > layer_of("jdt_pin.model.bad")
    planted = {"jdt_pin.a": {"jdt_pin.b"}, "jdt_pin.b": {"jdt_pin.c"}, "jdt_pin.c": {"jdt_pin.a"}}
    assert find_cycles(planted) == ["jdt_pin.a -> jdt_pin.b -> jdt_pin.c -> jdt_pin.a"]
    assert find_cycles({"jdt_pin.p": {"jdt_pin.p.m"}, "jdt_pin.p.m": set()}) == []


def test_pyproject_lists_every_subpackage():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(config["tool"]["setuptools"]["packages"])
    on_disk = {module_name(p.parent / "__init__.py") for p in PACKAGE.rglob("__init__.py")}
    assert on_disk | {"jdt_pin.robots"} == listed


@pytest.mark.parametrize("name", ["solve", "load_problem", "build_problem", "load_robot", "load_result", "Result",
                                  "Status", "Problem", "JdtPinError", "ProblemError", "CriterionError",
                                  "ResultFileError"])
def test_public_api(name):
    import jdt_pin

    assert name in jdt_pin.__all__ and getattr(jdt_pin, name) is not None


def test_the_lazy_public_api_matches_all():
    import jdt_pin

    assert sorted(jdt_pin.__all__) == sorted(jdt_pin._EXPORTS)
    for name in jdt_pin.__all__:
        assert getattr(jdt_pin, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        jdt_pin.nonexistent  # noqa: B018
