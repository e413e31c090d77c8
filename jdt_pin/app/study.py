"""A robot's study, end to end: both criteria solved, one comparison table, figures, an animation.

:func:`run_study` serves ``jdt study PROBLEM`` for any problem file (or
shipped problem); ``jdt paper`` is the study of the paper's problem
(``planar3``) with the verdict on its two claims (:func:`paper_verdict
<jdt_pin.analysis.metrics.paper_verdict>`).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

from ..analysis.metrics import comparison_table, paper_verdict
from ..dp.driver import solve
from ..problem.file import load_problem
from ..results.result import Result

CRITERIA = {"disturbance": "P1 = |tau_d|^2", "torque": "P2 = |tau|^2"}
#: Figures a study copies into a documentation folder (``--docs``).
DOC_FIGURES = ("P1_overlay.png", "disturbance_motion.png", "torque_motion.png")


@dataclass
class Study:
    """What :func:`run_study` produced.

    Attributes:
        name: The problem's name.
        results: The result of each criterion (``"disturbance"``, ``"torque"``), solved or not.
        files: Every file written.
        table: The comparison table (Markdown), when both criteria were solved.
        verdict: Lines of the verdict on the paper's claims (with ``verdict=True``).
    """

    name: str
    results: dict[str, Result]
    files: list[Path] = field(default_factory=list)
    table: str = ""
    verdict: list[str] = field(default_factory=list)

    @property
    def failures(self) -> list[str]:
        """One line per criterion that was not solved: status and reason."""
        return [f"{criterion}: {r.status}: {r.reason}" for criterion, r in self.results.items() if not r.ok]


def run_study(problem_file: str | Path, preset: str = "default", out_dir: str | Path | None = None,
              quiet: bool = False, html: bool = True, verdict: bool = False) -> Study:
    """Solve a problem for P1 and P2; print the table; write results, figures and the HTML animation.

    The results are saved as ``OUT/<criterion>_<preset>.npz`` whatever their
    status; the table, figures and animation need both criteria solved.
    ``verdict`` adds the check of the paper's two claims.

    Raises:
        JdtPinError: Bad input (the problem file, the preset), before any solve.
    """
    base = load_problem(problem_file)
    base.grid(preset)  # an unknown preset is refused before any work
    out = Path(out_dir or Path("results") / base.name)
    out.mkdir(parents=True, exist_ok=True)
    study = Study(base.name, {})
    for criterion, formula in CRITERIA.items():
        problem = base.with_criterion(criterion)
        if not quiet:
            print(f"solving {problem.name}: minimise {formula} on the {preset!r} grid ...", flush=True)
        result = solve(problem, preset, progress=not quiet)
        study.files.append(result.save(out / f"{criterion}_{preset}.npz"))
        study.results[criterion] = result
    if study.failures:
        return study
    results = study.results
    study.table = comparison_table({"min P1 (disturbance)": results["disturbance"],
                                    "min P2 (torque)": results["torque"]})
    print(study.table)
    from ..viz.plots import write_figures

    study.files += write_figures(results, out)
    if html:
        from ..viz.viewer import write_html

        study.files.append(write_html([results["disturbance"], results["torque"]], out / "animation.html"))
    if verdict:
        study.verdict = paper_verdict(results["disturbance"], results["torque"])
        print()
        for line in study.verdict:
            print(line)
    if not quiet:
        print("\nwrote: " + ", ".join(str(f) for f in study.files))
    return study


def write_docs(study: Study, out_dir: str | Path, docs: str | Path) -> list[Path]:
    """Copy a study's README figures and its table (with the verdict) into ``docs`` as ``<name>_*``."""
    docs = Path(docs)
    docs.mkdir(parents=True, exist_ok=True)
    written = []
    for figure in DOC_FIGURES:
        source = Path(out_dir) / figure
        if source.exists():
            written.append(Path(shutil.copyfile(source, docs / f"{study.name}_{figure}")))
    table = docs / f"{study.name}_table.md"
    table.write_text(study.table + "\n\n" + "".join(f"* {v}\n" for v in study.verdict))
    return [*written, table]
