"""Does it help the controller? The paper's problem solved six ways, simulated, compared.

    python scripts/planar3_compare.py [--out results/planar3_compare] [--wn 20] [--docs docs]

DP minimising P1 and P2 (default grid, then polished as `jdt solve` does), the three local baselines
(minimum-norm velocity, local torque and local disturbance minimisation) and
the smoothly refined DP-P1 and DP-P2 solutions; each is simulated under independent
joint control (ABA plant, RK4 at >= 1 kHz, D-hat feedforward + PD servo) and
all are compared in one table (criteria, peaks, excursions, tracking errors).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jdt_pin import load_problem, solve
from jdt_pin.analysis import (
    METHODS,
    ServoGains,
    annotate,
    comparison_table,
    refine,
    run_baseline,
    simulate,
    simulation_path,
)
from jdt_pin.viz.plots import p1_overlay_figure


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/planar3_compare")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--wn", type=float, default=20.0, help="servo bandwidth [rad/s]")
    parser.add_argument("--docs", default=None, help="also write the table to DIR/planar3_compare_table.md")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_problem("planar3")
    results = {}
    for criterion in ("disturbance", "torque"):
        print(f"DP, minimise {criterion} ...", flush=True)
        label = f"DP-{'P1' if criterion == 'disturbance' else 'P2'}"
        results[label] = solve(base.with_criterion(criterion), args.preset)
    for label, criterion in (("DP-P1", "disturbance"), ("DP-P2", "torque")):
        print(f"refining {label} ...", flush=True)
        problem = base.with_criterion(criterion)
        results[label] = annotate(problem, results[label])  # integrals and torque jumps along its motion
        results[f"{label} refined"] = refine(problem, results[label], args.preset)
    for method in METHODS:
        print(f"local baseline {method} ...", flush=True)
        results[method] = run_baseline(base, method)  # sampled RK4 motions: no continuous form to annotate
    paths = {}
    for label, res in results.items():
        path = res.save(out / f"{label.replace(' ', '_')}.npz")
        paths[label] = str(path)
        if len(res.t) > 1:
            simulate(res, ServoGains(wn=args.wn)).save(simulation_path(path))
    table = comparison_table(results, simulations=paths)
    print(table)
    note = " ".join(_refinement_note(label, results[f"{label} refined"].meta.refinement)
                    for label in ("DP-P1", "DP-P2"))
    print(note)
    print(f"wrote {p1_overlay_figure({k: v for k, v in results.items() if len(v.t) > 1}, out / 'P1_overlay.png')}")
    if args.docs:
        Path(args.docs).mkdir(parents=True, exist_ok=True)
        (Path(args.docs) / "planar3_compare_table.md").write_text(
            table + f"\n\nServo: omega_n = {args.wn:g} rad/s, zeta = 1 on every joint. {note}\n")
    return 0


def _refinement_note(label: str, r) -> str:
    before, after = r.jumps_before, r.jumps_after
    return (f"Refinement of {label} (ends {r.ends}): objective {r.objective_before:.5g} -> "
            f"{r.objective_after:.5g} (left rectangles at the samples), {r.continuous_before:.5g} -> "
            f"{r.continuous_after:.5g} ({100 * (r.continuous_after / r.continuous_before - 1):+.2f} %, "
            f"along the continuous motion); largest torque jump inside (0, T) {before.interior:.3g} -> "
            f"{after.interior:.3g} N m; steps at t = 0 / T {before.start:.3g} / {before.end:.3g} -> "
            f"{after.start:.3g} / {after.end:.3g} N m.")


if __name__ == "__main__":
    raise SystemExit(main())
