"""Bad inputs by class through the ``jdt`` command line: how each case ends.

Runs every case in-process and counts the exit codes (0 ok, 1 infeasible or
problems found, 2 bad input, 3 a bug) and tracebacks per class:

* ``value``: every key of robots/planar3.toml set to each of a list of hostile
  values (other types, shapes, NaN, inf, huge, tiny, quoted booleans);
* ``delete`` / ``add``: every key deleted; an unknown key added to every table;
* ``text``: the file's text with one character deleted, inserted or replaced;
* ``result``: a results file truncated, with each array dropped, reshaped or
  retyped, and with broken metadata, through info, export, plot, animate
  --html, simulate and compare;
* ``option``: hostile numbers for every numeric option;
* ``output``: outputs that are an input, have the wrong suffix or cannot be
  created.

Usage: ``python scripts/fuzz_inputs.py [--text-cases 300]``. A bad input must
end with exit 2 and one line; exit 3 or a traceback is a bug.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_properties as props  # noqa: E402  (the TOML writer and the mutation helpers)

from jdt_pin.app.cli import main  # noqa: E402

HOSTILE = [True, False, 0, -1, 1e308, -1e308, float("nan"), float("inf"), -float("inf"), 2**63, 1e-9, 1e9, "",
           "x", "false", "free", "1.01", [], [1], [[1]], [1.0, 2.0], [True], ["a"], {}, {"a": 1},
           {"position": [1, 2]}]


def run(args) -> tuple[int, bool, int]:
    """(exit code, traceback printed, lines on stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(args)
        except SystemExit as exc:  # argparse's own refusals (exit 2)
            code = exc.code if isinstance(exc.code, int) else 2
    text = err.getvalue()
    return code, "Traceback" in text, len(text.strip().splitlines())


def problem_cases(folder: Path):
    for i in range(len(props.PATHS)):
        for value in HOSTILE:
            tree, _, _ = props._mutated(i, "replace", value)
            yield "value", tree
        yield "delete", props._mutated(i, "delete", None)[0]
        yield "add", props._mutated(i, "add", 1)[0]


def text_cases(count: int, rng):
    text = (ROOT / "robots" / "planar3.toml").read_text().replace(
        'urdf = "planar3/planar3.urdf"', f'urdf = "{ROOT / "robots" / "planar3" / "planar3.urdf"}"')
    chars = list("=[]{}\"'#\n\\,.0x-") + ["\x00", "é", "\ufeff"]
    for _ in range(count):
        i = int(rng.integers(len(text)))
        c = chars[int(rng.integers(len(chars)))]
        yield [text[:i] + text[i + 1:], text[:i] + c + text[i:], text[:i] + c + text[i + 1:]][int(rng.integers(3))]


def result_cases(folder: Path, good: Path):
    raw = good.read_bytes()
    with np.load(good, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    files = []
    for j, frac in enumerate(np.linspace(0.0, 0.99, 12)):
        path = folder / f"trunc{j}.npz"
        path.write_bytes(raw[: int(frac * len(raw))])
        files.append(path)
    for key in sorted(arrays):
        for kind in ("drop", "reshape", "retype"):
            changed = dict(arrays)
            if kind == "drop":
                del changed[key]
            elif kind == "reshape":
                changed[key] = np.resize(arrays[key], (2, 3)) if arrays[key].size else np.zeros(2)
            else:
                changed[key] = np.array(["x"] * 3) if arrays[key].dtype.kind != "U" else np.ones(3)
            path = folder / f"{kind}_{key}.npz"
            np.savez(path, **changed)
            files.append(path)
    for j, meta in enumerate(["", "[1,2]", "{", '{"status": 5}', '{"robot": "x"}', "null"]):
        path = folder / f"meta{j}.npz"
        np.savez(path, **{**arrays, "meta": np.array(meta)})
        files.append(path)
    for path in files:
        out = folder / "out"
        yield ["info", str(path)]
        yield ["export", str(path), "--csv", str(out.with_suffix(".csv"))]
        yield ["plot", str(path), "--out", str(out)]
        yield ["animate", str(path), "--html", str(out.with_suffix(".html"))]
        yield ["simulate", str(path), "-o", str(folder / "sim.npz")]
        yield ["compare", str(path), str(good)]


def option_cases(good: Path, folder: Path):
    for value in ["nan", "inf", "-inf", "0", "-1", "1e-9", "1e308", "x", ""]:
        for option in ("--wn", "--zeta", "--dt"):
            yield ["simulate", str(good), option, value, "-o", str(folder / "s.npz")]
        yield ["animate", str(good), "--speed", value, "--loops", "0"]
        yield ["animate", str(good), "--loops", value]
        yield ["solve", "planar3", "--quiet", "--max-memory", value, "-o", str(folder / "m.npz")]


def output_cases(good: Path, folder: Path):
    read_only = folder / "ro"
    read_only.mkdir(exist_ok=True)
    os.chmod(read_only, 0o500)
    link = folder / "link.npz"
    if not link.exists():
        link.symlink_to(good)
    for target in (str(good), str(link), str(folder / "x.txt"), "/proc/x.npz", str(good / "x.npz"),
                   str(read_only / "x.npz"), str(folder / "a\x00b.npz")):
        yield ["export", str(good), "--csv", target]
        yield ["simulate", str(good), "-o", target]
        yield ["animate", str(good), "--html", target]
        yield ["solve", "planar3", "--quiet", "-o", target]


def main_cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--text-cases", type=int, default=300)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    table: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        problem_file = folder / "p.toml"
        for kind, tree in problem_cases(folder):
            problem_file.write_text(props._dump(tree))
            tally(table[kind], run(["check", str(problem_file), "--preset", "default"]))
        for text in text_cases(args.text_cases, rng):
            problem_file.write_text(text, encoding="utf-8")
            tally(table["text"], run(["check", str(problem_file), "--preset", "default"]))
        good = folder / "good.npz"
        assert run(["solve", "planar3", "--quiet", "--no-polish", "-o", str(good)])[0] == 0
        for case in result_cases(folder, good):
            tally(table["result"], run(case))
        for case in option_cases(good, folder):
            tally(table["option"], run(case))
        for case in output_cases(good, folder):
            tally(table["output"], run(case))
        os.chmod(folder / "ro", 0o700)
    print("| class | cases | exit 0 | exit 1 | exit 2 (one line) | exit 2 (more lines) | exit 3 / traceback |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for kind, c in table.items():
        print(f"| {kind} | {sum(c.values())} | {c['0']} | {c['1']} | {c['2 one line']} | {c['2 more']} | "
              f"{c['bug']} |")


def tally(counter: collections.Counter, outcome: tuple[int, bool, int]) -> None:
    code, traceback, lines = outcome
    if traceback or code not in (0, 1, 2, 130):
        counter["bug"] += 1
    elif code == 2:
        counter["2 one line" if lines <= 1 else "2 more"] += 1
    else:
        counter[str(code)] += 1


if __name__ == "__main__":
    main_cli()
