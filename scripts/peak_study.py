"""The peak criteria on a problem: the worst instant against the integral's optimum.

    python scripts/peak_study.py [PROBLEM] [--preset default] [--bounds 1300 1150] [--figure docs/peak.png]

For P1 (``disturbance`` / ``peak_disturbance``) and P2 (``torque`` /
``peak_torque``), and ∫P1 subject to P1 <= each ``--bounds`` value at every
sample (``peak_bound``), one Markdown row per criterion: the largest P at the samples
[N²m²] (k < N), the integral [N²m²s], the DP's own prediction of its
objective, and the wall time [s] of ``jdt_pin.solve`` (the integral criteria
polished, the peak ones not: max P is not smooth; a bounded one polished with
the bound as a constraint at every sample). With ``--figure`` (r = 1), the
P1 motions drawn over the (t, q_ind) plane (:func:`jdt_pin.viz.plots.corridor_figure`).
"""

from __future__ import annotations

import argparse
import time

from jdt_pin import load_problem, solve
from jdt_pin.viz.plots import corridor_figure


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", nargs="?", default="planar3")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--bounds", type=float, nargs="*", default=[1300.0, 1150.0],
                        help="also minimise ∫P1 subject to P1 <= each bound at every sample [N²m²]")
    parser.add_argument("--figure", default=None, help="write the P1 motions' (t, q_ind) figure here (PNG; r = 1)")
    args = parser.parse_args(argv)
    problem = load_problem(args.problem)
    print("| criterion | max P1 [N²m²] | ∫P1 [N²m²s] | max P2 [N²m²] | ∫P2 [N²m²s] | DP prediction | time [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    cases = [(c, problem.with_criterion(c)) for c in ("disturbance", "peak_disturbance", "torque", "peak_torque")]
    cases += [(f"disturbance, P1 <= {b:g}", problem.with_criterion("disturbance").with_peak_bound(b))
              for b in args.bounds]
    drawn = {}
    for criterion, target in cases:
        start = time.perf_counter()
        r = solve(target, args.preset)
        if r.ok and target.criterion.target == "tau_d":
            drawn[criterion] = r
        seconds = time.perf_counter() - start
        if not r.ok:
            print(f"| {criterion} | {r.status}: {r.reason} | | | | | {seconds:.2f} |")
            continue
        print(f"| {criterion} | {r.P1[:-1].max():.6g} | {r.meta.integral_P1:.6g} | {r.P2[:-1].max():.6g} | "
              f"{r.meta.integral_P2:.6g} | {r.meta.objective_dp:.6g} | {seconds:.2f} |", flush=True)
    if args.figure:
        print(f"\nwrote {corridor_figure(problem, drawn, args.figure, args.preset)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
