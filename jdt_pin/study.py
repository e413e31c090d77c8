"""The paper's study, end to end: both criteria, one comparison table, the claims, figures, animation.

Used by ``scripts/planar3_paper.py`` and ``jdt paper``.
"""

from __future__ import annotations

from pathlib import Path

from .compare import comparison_table, paper_verdict
from .paper import PLANAR3_URDF
from .problem_file import load_problem
from .solver import solve

PLANAR3_PROBLEM = PLANAR3_URDF.parents[1] / "planar3.toml"


def run_paper_study(preset: str = "default", out_dir: str | Path = "results/planar3", quiet: bool = False,
                    html: bool = True, problem_file: str | Path = PLANAR3_PROBLEM) -> dict:
    """Solve the paper's problem for P1 and P2, print the comparison, write figures and the HTML.

    Returns ``{"results": {...}, "table": str, "verdict": [str], "files": [Path]}``.
    """
    from .plots import write_figures

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = load_problem(problem_file)
    results = {}
    files = []
    for criterion in ("disturbance", "torque"):
        problem = base.with_criterion(criterion)
        if not quiet:
            print(f"solving {problem.name}: minimise {'P1 = |tau_d|^2' if criterion == 'disturbance' else 'P2 = |tau|^2'}"
                  f" on the {preset!r} grid ...", flush=True)
        result = solve(problem, preset, progress=not quiet)
        files.append(result.save(out / f"{criterion}_{preset}.npz"))
        if not result.ok:
            raise SystemExit(f"{criterion}: {result.status}: {result.meta.get('reason')}")
        results[criterion] = result
    table = comparison_table({"min P1 (disturbance)": results["disturbance"], "min P2 (torque)": results["torque"]})
    verdict = paper_verdict(results["disturbance"], results["torque"])
    print(table)
    print()
    for line in verdict:
        print(line)
    files += write_figures(results, out)
    if html:
        from .viewer import write_html

        files.append(write_html([results["disturbance"], results["torque"]], out / "animation.html"))
    if not quiet:
        print("\nwrote: " + ", ".join(str(f) for f in files))
    return {"results": results, "table": table, "verdict": verdict, "files": files}
