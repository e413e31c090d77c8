"""A robot's study, end to end: both criteria solved, one comparison table, figures, an animation.

:func:`run_study` serves ``jdt study PROBLEM`` for any problem file (or
shipped problem); ``jdt paper`` is the study of the paper's problem
(``planar3``) with the verdict on its two claims (:func:`paper_verdict
<jdt_pin.analysis.metrics.paper_verdict>`).
"""

from __future__ import annotations

import dataclasses
import shutil
import time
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


#: Columns of :func:`against_local`'s table.
AGAINST_LOCAL_HEADER = ("| method | objective | peak P | smallest clearance − margin: samples / 10× finer [mm] "
                        "| time [s] | |\n| --- | --- | --- | --- | --- | --- |")


def against_local(problem, preset: str = "default", starts: int = 6, seed: int = 0, figure: str | Path | None = None,
                  out=print) -> dict[str, Result]:
    """The global method against local optimisation on one discretised problem: a Markdown table, one row each.

    Rows: the DP without the problem's obstacles (when it has some), the DP,
    DP + polish, the local optimiser from the held start and the best of the
    held and ``starts`` seeded random starts
    (:func:`~jdt_pin.analysis.local.local_optimum`; with how many starts
    reach its objective within 0.1 %). Columns: objective, peak P (P1 or P2),
    the smallest clearance minus margin at the samples and on a 10× finer
    time grid [mm], wall time [s]. Each row goes to ``out`` as it is done.
    With ``figure`` (r = 1), the results over the (t, q_ind) plane
    (:func:`jdt_pin.viz.plots.corridor_figure`). Returns the results by row name.

    A peak criterion (max_k P) has no polish and no local baseline (a smooth
    local optimiser cannot take a max; their rows say so): its table sets the
    DP's motion against the integral's optimum (DP + polish minimising ∫P),
    both measured by max_k P, the ∫P of each in the last column.
    """
    from ..analysis.local import local_optimum

    if problem.criterion.peak:
        return _peak_against_integral(problem, preset, figure, out)

    def row(name, target, result, seconds, extra=""):
        if not result.ok:
            notes = "; ".join(filter(None, (extra, result.reason)))
            return f"| {name} | {result.status} | | | {seconds:.2f} | {notes} |"
        peak = (result.P1 if target.criterion.target == "tau_d" else result.P2)[:-1].max()
        return (f"| {name} | {result.objective:.6g} | {peak:.4g} | {_clearance_cell(target, result)} | "
                f"{seconds:.2f} | {extra} |")

    out(AGAINST_LOCAL_HEADER)
    results: dict[str, Result] = {}
    runs = [("DP", problem, {"polish": False}), ("DP + polish", problem, {})]
    if problem.clearance is not None:
        runs.insert(0, ("DP, without the obstacles", dataclasses.replace(problem, clearance=None), {}))
    for name, target, options in runs:
        start = time.perf_counter()
        result = solve(target, preset, progress=False, **options)
        out(row(name, target, result, time.perf_counter() - start))
        if target is problem:
            results[name] = result
    for name, k in (("local, from the held start", 0),
                    (f"local, best of the held and {starts} seeded random starts", starts)):
        start = time.perf_counter()
        result = local_optimum(problem, preset, starts=k, seed=seed)
        seconds = time.perf_counter() - start
        extra = ""
        if k and result.ok:
            reached = sum(1 for o in result.meta.local["starts"] if o["objective"] is not None
                          and o["objective"] <= result.objective * 1.001)
            extra = f"{reached} of {k + 1} starts"
        out(row(name, problem, result, seconds, extra))
        results[name] = result
    if figure is not None:
        from ..viz.plots import corridor_figure

        out(f"\nwrote {corridor_figure(problem, {k: r for k, r in results.items() if r.ok}, figure, preset)}")
    return results


#: The integral criterion whose peak each peak criterion minimises.
INTEGRAL_OF_PEAK = {"peak_disturbance": "disturbance", "peak_torque": "torque"}


def _peak_against_integral(problem, preset: str, figure, out) -> dict[str, Result]:
    """:func:`against_local`'s table for a peak criterion: the DP's max_k P against the integral's optimum's."""
    from ..dp.polish import require_smooth
    from ..errors import ArgumentError

    integral = problem.with_criterion(INTEGRAL_OF_PEAK[problem.criterion.name])
    P = "P1" if problem.criterion.target == "tau_d" else "P2"

    def row(name, result, seconds):
        if not result.ok:
            return f"| {name} | {result.status} | | | {seconds:.2f} | {result.reason} |"
        values = getattr(result, P)[:-1]
        return (f"| {name} | {values.max():.6g} | {values.max():.4g} | {_clearance_cell(problem, result)} | "
                f"{seconds:.2f} | ∫{P} = {values.sum() * (result.t[1] - result.t[0]):.6g} |")

    out(AGAINST_LOCAL_HEADER)
    results: dict[str, Result] = {}
    for name, target in ((f"DP, max_k {P} (max-plus)", problem),
                         (f"DP + polish minimising ∫{P} (the integral's optimum)", integral)):
        start = time.perf_counter()
        result = solve(target, preset, progress=False)
        out(row(name, result, time.perf_counter() - start))
        results[name] = result
    try:
        require_smooth(problem)
    except ArgumentError as exc:
        out(f"| DP + polish, local from the held start, best of K local starts | refused | | | | {exc} |")
    if figure is not None:
        from ..viz.plots import corridor_figure

        out(f"\nwrote {corridor_figure(problem, {k: r for k, r in results.items() if r.ok}, figure, preset)}")
    return results


def _clearance_cell(problem, result: Result) -> str:
    """The smallest clearance minus margin of ``result`` [mm]: at the samples / on a 10x finer grid ("—": none)."""
    if problem.clearance is None:
        return "—"
    from ..analysis.motion import annotate

    c = annotate(problem, result).meta.clearance
    return f"{c.min_slack * 1e3:+.3g} / {c.between_min_slack * 1e3:+.3g}"
