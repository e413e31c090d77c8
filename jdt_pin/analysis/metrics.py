"""Compare results: scalar figures, one table of criteria, peaks and joint excursions, and the paper's claims."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..results.result import Result
from .simulate import load_simulation, simulation_path


def metrics(result: Result) -> dict:
    """Scalar figures of one result (SI units); NaN throughout for a result without motion (infeasible)."""
    dt = float(result.t[1] - result.t[0]) if len(result.t) > 1 else 0.0
    timings = result.meta.timings
    if len(result.t) == 0:
        nan = float("nan")
        none = np.full(len(result.joint_names), nan)
        return {"integral_P1": nan, "integral_P2": nan, "peak_P1": nan, "peak_P2": nan, "peak_abs_tau_d": none,
                "peak_abs_tau": none, "excursion": none, "solve_time": float(sum(timings.values())),
                "gravity_share": nan, "final_speed": nan}
    return {
        "integral_P1": float(np.sum(result.P1[:-1]) * dt),
        "integral_P2": float(np.sum(result.P2[:-1]) * dt),
        "peak_P1": float(result.P1.max()),
        "peak_P2": float(result.P2.max()),
        "peak_abs_tau_d": np.max(np.abs(result.tau_d), axis=0),
        "peak_abs_tau": np.max(np.abs(result.tau), axis=0),
        "excursion": np.ptp(result.joint_coordinates(), axis=0),
        "solve_time": float(sum(timings.values())),
        "gravity_share": float(np.sum(result.tau_g[:-1] ** 2) / max(np.sum(result.tau_d[:-1] ** 2), 1e-300))
        if result.tau_g is not None and not (result.meta.robot and result.meta.robot.gravity_feedforward)
        else float("nan"),
        "final_speed": float(np.max(np.abs(result.qd[-1]))),
    }


def comparison_table(results: Mapping[str, Result], simulations: Mapping[str, str] | None = None) -> str:
    """A Markdown table with one column per labelled result.

    Results annotated by :func:`jdt_pin.analysis.motion.annotate` add rows for the
    integrals along the continuous motion and the torque jumps.

    ``simulations`` maps labels to results-file paths: where a simulation
    (``jdt simulate``, ``NAME.sim.npz``) lies beside the file, its tracking
    errors are added.
    """
    labels = list(results)
    stats = {k: metrics(r) for k, r in results.items()}
    names = next(iter(results.values())).joint_names
    rows = [
        ("∫P1 dt [N²m²s]", [f"{stats[k]['integral_P1']:.4g}" for k in labels]),
        ("∫P2 dt [N²m²s]", [f"{stats[k]['integral_P2']:.4g}" for k in labels]),
    ]
    rows += _annotation_rows(results)
    rows += [
        ("peak P1 [N²m²]", [f"{stats[k]['peak_P1']:.4g}" for k in labels]),
        ("peak P2 [N²m²]", [f"{stats[k]['peak_P2']:.4g}" for k in labels]),
    ]
    for i, n in enumerate(names):
        rows.append((f"peak abs τd {n} [N·m]", [f"{stats[k]['peak_abs_tau_d'][i]:.4g}" for k in labels]))
    for i, n in enumerate(names):
        rows.append((f"peak abs τ {n} [N·m]", [f"{stats[k]['peak_abs_tau'][i]:.4g}" for k in labels]))
    for i, n in enumerate(names):
        rows.append((f"excursion {n} (max − min) [rad]", [f"{stats[k]['excursion'][i]:.4g}" for k in labels]))
    if any(np.isfinite(stats[k]["gravity_share"]) and stats[k]["gravity_share"] > 0 for k in labels):
        rows.append(("gravity share of τd: Σ‖g‖² / Σ‖τd‖²", [f"{stats[k]['gravity_share']:.3g}" for k in labels]))
    if any(results[k].meta.clearance is not None for k in labels):
        def clearance(r, between=False):
            c = r.meta.clearance
            value = None if c is None else (c.between_min_slack if between else c.min_slack)
            return "" if value is None else f"{value * 1e3:.3g}"

        rows.append(("smallest clearance − margin, samples [mm]", [clearance(results[k]) for k in labels]))
        if any(r.meta.clearance is not None and r.meta.clearance.between_min_slack is not None
               for r in results.values()):
            rows.append(("smallest clearance − margin, 10× finer [mm]",
                         [clearance(results[k], True) for k in labels]))
    rows.append(("solve time [s]", [f"{stats[k]['solve_time']:.3g}" for k in labels]))
    rows.append(("largest joint speed at T [rad/s]", [f"{stats[k]['final_speed']:.3g}" for k in labels]))
    rows.append(("status", [results[k].status for k in labels]))
    if simulations:
        sims = {k: simulation_path(p) for k, p in simulations.items()}
        sims = {k: load_simulation(p).metrics for k, p in sims.items() if p.exists()}
        if sims:
            def row(value):
                return [value(sims[k]) if k in sims else "—" for k in labels]

            for i, n in enumerate(names):
                rows.append((f"tracking error RMS {n} [rad]", row(lambda s, i=i: f"{s['rms_error'][i]:.3g}")))
            rows.append(("end effector off path RMS [mm]", row(lambda s: f"{s['ee_rms'] * 1e3:.3g}")))
            rows.append(("end effector off path max [mm]", row(lambda s: f"{s['ee_max'] * 1e3:.3g}")))
    lines = ["| | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels)]
    lines += [f"| {name} | " + " | ".join("—" if v == "nan" else v for v in values) + " |" for name, values in rows]
    return "\n".join(lines)


def _annotation_rows(results: Mapping[str, Result]) -> list[tuple[str, list[str]]]:
    """Rows of :func:`jdt_pin.analysis.motion.annotate`'s figures, where any result carries them ("—" elsewhere)."""
    def cell(result, group, key):
        section = getattr(result.meta, group)
        return "—" if section is None else format(getattr(section, key), ".4g")

    rows = []
    for group, key, name in (
        ("continuous", "P1", "∫P1 dt along the continuous motion [N²m²s]"),
        ("continuous", "P2", "∫P2 dt along the continuous motion [N²m²s]"),
        ("torque_jumps", "interior", "largest torque jump inside (0, T) [N·m]"),
        ("torque_jumps", "start", "torque step at t = 0 [N·m]"),
        ("torque_jumps", "end", "torque step at T [N·m]"),
    ):
        if any(getattr(r.meta, group) is not None for r in results.values()):
            rows.append((name, [cell(r, group, key) for r in results.values()]))
    return rows


def paper_verdict(disturbance: Result, torque: Result) -> list[str]:
    """The paper's two claims, checked on the numbers of two solutions.

    1. Peak P1 along the disturbance-optimal motion is an order of magnitude
       (at least 10x) below the peak P1 along the torque-optimal motion
       (paper Fig. 3c vs Fig. 5c).
    2. The disturbance-optimal motion moves the joints less (Fig. 7): smaller
       total joint excursion.
    """
    md, mt = metrics(disturbance), metrics(torque)
    ratio = mt["peak_P1"] / md["peak_P1"] if md["peak_P1"] > 0 else np.inf
    holds1 = ratio >= 10.0
    ex_d, ex_t = float(np.sum(md["excursion"])), float(np.sum(mt["excursion"]))
    smaller = [n for n, a, b in zip(disturbance.joint_names, md["excursion"], mt["excursion"]) if a < b]
    holds2 = ex_d < ex_t
    return [
        f"Claim 1 (peak P1 an order of magnitude lower when minimising P1): "
        f"{'HOLDS' if holds1 else 'DOES NOT HOLD'} — peak P1 {md['peak_P1']:.4g} vs {mt['peak_P1']:.4g} N²m², "
        f"ratio {ratio:.3g}.",
        f"Claim 2 (minimising P1 moves the joints less): {'HOLDS' if holds2 else 'DOES NOT HOLD'} — total "
        f"excursion {ex_d:.4g} vs {ex_t:.4g} rad; smaller for {', '.join(smaller) or 'no joint'}.",
    ]
