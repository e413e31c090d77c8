r"""The report of a finished sweep: paired ratios, figures and a summary table.

Rows of the same *case* (the same varied parameters but the criterion) are
paired: the torque-optimal motion (criterion ``torque``, minimising ∫P2) and
the disturbance-optimal one (``disturbance``, ∫P1). For each pair with both
solves ok:

* ``peak_P1_ratio`` = peak P1 (torque-optimal) / peak P1 (disturbance-optimal):
  above 1 where minimising the disturbance lowers its peak;
* ``integral_P1_ratio`` = ∫P1 (torque-optimal) / ∫P1 (disturbance-optimal) (≥ 1
  up to the discretisation, by optimality);
* ``tracking_ratio`` = joint tracking error RMS (torque-optimal) /
  (disturbance-optimal), the RMS over joints of each joint's RMS error
  (simulated sweeps): above 1 where the disturbance-optimal motion is tracked better;
* ``ee_ratio``: the same for the end effector's distance from the path;
* ``peak_P2_cost`` = peak P2 (disturbance-optimal) / peak P2 (torque-optimal):
  the price in peak torque;
* ``local_gap`` = the local baseline's objective / the DP's (sweeps with
  ``[job].local``): above 1 where the global DP beats the local optimiser.

Figures (PNG): ``workspace_map.png`` (a sweep over end points: each end
point coloured by the peak-P1 and tracking ratios, failed cases marked),
``ratios_ecdf.png`` and ``ratios_hist.png``; ``summary.md``: the table.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ProblemError
from ..files import atomic_write
from .engine import MANIFEST, read_rows

RATIOS = {
    "peak_P1_ratio": "peak P1, torque-opt / disturbance-opt",
    "integral_P1_ratio": "∫P1, torque-opt / disturbance-opt",
    "tracking_ratio": "joint tracking RMS, torque-opt / disturbance-opt",
    "ee_ratio": "end-effector path error RMS, torque-opt / disturbance-opt",
    "peak_P2_cost": "peak P2, disturbance-opt / torque-opt",
    "local_gap": "local baseline objective / DP objective",
}


@dataclass
class Report:
    """A sweep's report.

    Attributes:
        rows: The table's rows.
        manifest: ``sweep.json`` (empty when absent).
        pairs: One dict per case: its parameters, both statuses and the ratios.
        summary: The summary table (Markdown).
        figures: The figures written.
    """

    rows: list[dict]
    manifest: dict
    pairs: list[dict]
    summary: str
    figures: list[Path]


def pair_rows(rows: list[dict]) -> list[dict]:
    """Pair the torque- and disturbance-optimal rows of each case and compute the ratios (NaN where missing)."""
    cases = defaultdict(dict)
    for r in rows:
        cases[r.get("case")][r.get("criterion")] = r
    pairs = []
    for case, by in cases.items():
        d, t = by.get("disturbance"), by.get("torque")
        anyrow = d or t or next(iter(by.values()))
        params = {k: v for k, v in anyrow.items() if k.startswith(("end_", "start_")) or k in ("duration",
                                                                                                 "independent_joints")}
        pair = {"case": case, **params, "status_disturbance": d["status"] if d else "", "status_torque":
                t["status"] if t else ""}
        both = d is not None and t is not None and d["status"] == "ok" and t["status"] == "ok"
        pair["ok"] = both
        pair["peak_P1_ratio"] = _ratio(t, d, "peak_P1") if both else math.nan
        pair["integral_P1_ratio"] = _ratio(t, d, "integral_P1") if both else math.nan
        pair["tracking_ratio"] = _ratio(t, d, "track_rms") if both else math.nan
        pair["ee_ratio"] = _ratio(t, d, "ee_rms") if both else math.nan
        pair["peak_P2_cost"] = _ratio(d, t, "peak_P2") if both else math.nan
        gaps = [_value(r, "local_objective") / _value(r, "objective") for r in (d, t)
                if r is not None and r.get("status") == "ok" and _value(r, "objective") > 0]
        pair["local_gap"] = float(np.nanmedian(gaps)) if gaps and not all(math.isnan(g) for g in gaps) else math.nan
        pairs.append(pair)
    return pairs


def summary_table(rows: list[dict], pairs: list[dict]) -> str:
    """Markdown: jobs per status, then per ratio n, median, 10th/90th percentiles and the share above 1."""
    counts = Counter(r.get("status", "") for r in rows)
    lines = [f"{len(rows)} jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) + "; "
             f"{len(pairs)} cases, {sum(p['ok'] for p in pairs)} with both criteria solved", "",
             "| ratio | n | median | p10 | p90 | share > 1 |", "|---|---:|---:|---:|---:|---:|"]
    for name, label in RATIOS.items():
        values = np.array([p[name] for p in pairs], dtype=float)
        values = values[np.isfinite(values)]
        if not len(values):
            continue
        p10, med, p90 = np.percentile(values, [10, 50, 90])
        lines.append(f"| {label} | {len(values)} | {med:.3g} | {p10:.3g} | {p90:.3g} | "
                     f"{np.mean(values > 1.0) * 100:.0f} % |")
    track = np.array([p["tracking_ratio"] for p in pairs], dtype=float)
    track = track[np.isfinite(track)]
    if len(track):
        lines += ["", f"The disturbance-optimal motion lowers the joint tracking error in {np.sum(track > 1)} of "
                      f"{len(track)} cases ({np.mean(track > 1) * 100:.0f} %)."]
    return "\n".join(lines) + "\n"


def make_report(out_dir: str | Path, figures_dir: str | Path | None = None) -> Report:
    """Read the sweep table in ``out_dir``; write the figures and ``summary.md`` into ``figures_dir`` (or ``out_dir``).

    Raises:
        ProblemError: ``out_dir`` holds no sweep table.
    """
    out_dir = Path(out_dir)
    rows = read_rows(out_dir)
    if not rows:
        raise ProblemError(f"{out_dir} holds no sweep table (rows.jsonl or table.parquet): run `jdt sweep` first")
    manifest = json.loads((out_dir / MANIFEST).read_text()) if (out_dir / MANIFEST).exists() else {}
    figures_dir = Path(figures_dir) if figures_dir else out_dir
    figures_dir.mkdir(parents=True, exist_ok=True)
    pairs = pair_rows(rows)
    summary = summary_table(rows, pairs)
    title = f"# Sweep {manifest.get('name', out_dir.name)}\n\n" if manifest else ""
    with atomic_write(figures_dir / "summary.md", "w", encoding="utf-8") as fh:
        fh.write(title + summary)
    figures = []
    plt = _pyplot()
    if any(np.isfinite(p[n]) for p in pairs for n in RATIOS):
        figures += [_ecdf_figure(plt, pairs, figures_dir / "ratios_ecdf.png"),
                    _hist_figure(plt, pairs, figures_dir / "ratios_hist.png")]
    axes = _map_axes(rows)
    if axes:
        figures.append(_map_figure(plt, pairs, axes, manifest, figures_dir / "workspace_map.png"))
    return Report(rows, manifest, pairs, summary, figures)


# ------------------------------------------------------------------ figures
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, dpi=110, format="png")
    plt.close(fig)
    return path


def _finite(pairs, name) -> np.ndarray:
    values = np.array([p[name] for p in pairs], dtype=float)
    return values[np.isfinite(values) & (values > 0)]


def _ecdf_figure(plt, pairs, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, label in RATIOS.items():
        values = np.sort(_finite(pairs, name))
        if len(values):
            ax.step(values, np.arange(1, len(values) + 1) / len(values), where="post",
                    label=f"{label} (n={len(values)})")
    ax.axvline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_xlabel("ratio (log scale; > 1: the disturbance-optimal motion is better, or costs more for P2)")
    ax.set_ylabel("share of cases ≤ ratio")
    ax.set_title("Empirical CDFs of the paired ratios")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(True, which="both", alpha=0.3)
    return _save(plt, fig, path)


def _hist_figure(plt, pairs, path: Path) -> Path:
    names = [n for n in RATIOS if len(_finite(pairs, n))]
    fig, axs = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axs[0], names):
        values = np.log2(_finite(pairs, name))
        ax.hist(values, bins=min(30, max(5, len(values) // 3)), color="tab:blue", alpha=0.8)
        ax.axvline(0.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel("log2 ratio")
        ax.set_title(RATIOS[name], fontsize=8)
    return _save(plt, fig, path)


def _map_axes(rows) -> tuple[str, str] | None:
    for x, y in (("end_x", "end_y"), ("end_dx", "end_dy")):
        if any(x in r and y in r for r in rows):
            return x, y
    return None


def _map_figure(plt, pairs, axes, manifest, path: Path) -> Path:
    from matplotlib.colors import TwoSlopeNorm

    x, y = axes
    names = [n for n in ("peak_P1_ratio", "tracking_ratio") if len(_finite(pairs, n))] or ["peak_P1_ratio"]
    fig, axs = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4.8), squeeze=False)
    px = np.array([p.get(x, np.nan) for p in pairs], dtype=float)
    py = np.array([p.get(y, np.nan) for p in pairs], dtype=float)
    ok = np.array([p["ok"] for p in pairs], dtype=bool)
    for ax, name in zip(axs[0], names):
        values = np.array([p[name] for p in pairs], dtype=float)
        good = ok & np.isfinite(values) & (values > 0)
        if np.any(good):
            logs = np.log2(values[good])
            span = max(float(np.max(np.abs(logs))), 1e-3)
            sc = ax.scatter(px[good], py[good], c=logs, cmap="RdBu", norm=TwoSlopeNorm(0.0, -span, span), s=60,
                            marker="s", edgecolors="none")
            fig.colorbar(sc, ax=ax, label=f"log2 {name} (> 0: disturbance-optimal better)")
        if np.any(~ok):
            ax.scatter(px[~ok], py[~ok], marker="x", color="k", s=30, label="not solved (either criterion)")
        if x == "end_x" and manifest.get("initial_point"):
            sx, sy = manifest["initial_point"][:2]
            ax.plot([sx], [sy], marker="*", color="gold", markersize=14, markeredgecolor="k", label="start")
            ax.plot([0.0], [0.0], marker="o", color="k", markersize=6, label="base")
        elif x == "end_dx":
            ax.plot([0.0], [0.0], marker="*", color="gold", markersize=14, markeredgecolor="k", label="start")
        ax.set_xlabel(f"{x} [m]")
        ax.set_ylabel(f"{y} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(RATIOS[name], fontsize=9)
        ax.legend(fontsize=7, loc="best")
    return _save(plt, fig, path)


def _value(row, key) -> float:
    value = row.get(key) if row else None
    return math.nan if value is None else float(value)


def _ratio(a, b, key) -> float:
    num, den = _value(a, key), _value(b, key)
    return num / den if den > 0 and math.isfinite(num) else math.nan
