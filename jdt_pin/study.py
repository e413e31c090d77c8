"""A robot's study, end to end: both criteria, one comparison table, figures, animation.

``run_study`` serves the per-robot scripts in ``scripts/`` (``panda_line.py``,
``xarm7_line.py``, ``planar4_line.py``); ``run_paper_study`` adds the verdict
on the paper's claims for its arm (``scripts/planar3_paper.py``, ``jdt paper``).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from .compare import comparison_table, paper_verdict
from .paper import PLANAR3_URDF
from .problem_file import load_problem
from .solver import solve

ROBOTS_DIR = PLANAR3_URDF.parents[1]
PLANAR3_PROBLEM = ROBOTS_DIR / "planar3.toml"
CRITERIA = {"disturbance": "P1 = |tau_d|^2", "torque": "P2 = |tau|^2"}


def run_study(problem_file: str | Path, preset: str = "default", out_dir: str | Path | None = None,
              quiet: bool = False, html: bool = True) -> dict:
    """Solve a problem file for P1 and P2; print the table; write results, figures and the HTML.

    Returns ``{"results": {...}, "table": str, "files": [Path]}``. Raises
    SystemExit with the reason when a criterion's problem is infeasible.
    """
    from .plots import write_figures

    base = load_problem(problem_file)
    out = Path(out_dir or Path("results") / base.name)
    out.mkdir(parents=True, exist_ok=True)
    results, files = {}, []
    for criterion, formula in CRITERIA.items():
        problem = base.with_criterion(criterion)
        if not quiet:
            print(f"solving {problem.name}: minimise {formula} on the {preset!r} grid ...", flush=True)
        result = solve(problem, preset, progress=not quiet)
        files.append(result.save(out / f"{criterion}_{preset}.npz"))
        if not result.ok:
            raise SystemExit(f"{criterion}: {result.status}: {result.meta.get('reason')}")
        results[criterion] = result
    table = comparison_table({"min P1 (disturbance)": results["disturbance"], "min P2 (torque)": results["torque"]})
    print(table)
    files += write_figures(results, out)
    if html:
        from .viewer import write_html

        files.append(write_html([results["disturbance"], results["torque"]], out / "animation.html"))
    if not quiet:
        print("\nwrote: " + ", ".join(str(f) for f in files))
    return {"results": results, "table": table, "files": files}


def run_paper_study(preset: str = "default", out_dir: str | Path = "results/planar3", quiet: bool = False,
                    html: bool = True, problem_file: str | Path = PLANAR3_PROBLEM) -> dict:
    """:func:`run_study` on the paper's problem, plus the verdict on its two claims."""
    study = run_study(problem_file, preset, out_dir, quiet, html)
    study["verdict"] = paper_verdict(study["results"]["disturbance"], study["results"]["torque"])
    print()
    for line in study["verdict"]:
        print(line)
    return study


def study_main(argv, problem_file: Path, paper: bool = False) -> int:
    """Command line of the per-robot study scripts."""
    name = Path(problem_file).stem
    parser = argparse.ArgumentParser(description=f"Solve {Path(problem_file).name} for both criteria and compare.")
    parser.add_argument("--preset", default="default", help="grid preset of the problem file")
    parser.add_argument("--out", default=f"results/{name}", help="output folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-html", action="store_true", help="skip the HTML animation")
    parser.add_argument("--docs", default=None, metavar="DIR",
                        help="also copy the README's figures and the table into DIR (e.g. docs)")
    args = parser.parse_args(argv)
    if paper:
        study = run_paper_study(args.preset, args.out, args.quiet, html=not args.no_html, problem_file=problem_file)
    else:
        study = run_study(problem_file, args.preset, args.out, args.quiet, html=not args.no_html)
    if args.docs:
        docs = Path(args.docs)
        docs.mkdir(parents=True, exist_ok=True)
        for figure in ("P1_overlay.png", "disturbance_motion.png", "torque_motion.png"):
            if (Path(args.out) / figure).exists():
                shutil.copyfile(Path(args.out) / figure, docs / f"{name}_{figure}")
        verdict = "".join(f"* {v}\n" for v in study.get("verdict", []))
        (docs / f"{name}_table.md").write_text(study["table"] + "\n\n" + verdict)
        print(f"copied the figures and the table into {docs}/")
    return 0
