"""Obstacles and clearance: DP, DP + polish and local optimisation on a problem with an obstacle.

    python scripts/showcase_clearance.py [PROBLEM] [--starts 6] [--seed 0] [--figure docs/pillar.png]

Default problem: ``planar3_pillar`` (the paper's arm passing a pillar;
``planar3_post``: the paper's problem with a post beside link 1). One
Markdown row per method, all on the same discretised problem (the
``default`` preset's samples and constraints, one evaluator): the DP on
the problem without its obstacles, the DP, DP + polish, the local optimiser
(the same polish) from the held start and the best of the held start and
``--starts`` seeded random starts (:func:`jdt_pin.analysis.local.local_optimum`):
objective, peak P [N²m²], the smallest clearance minus margin at the samples
and on a 10× finer time grid along the continuous motion [mm], wall time [s]
and, for the multi-start row, how many starts reached its objective (within
0.1 %). With ``--figure`` (r = 1), the results over the (t, q_ind) plane with
its infeasible region — the obstacle's included — shaded
(:func:`jdt_pin.viz.plots.corridor_figure`).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from jdt_pin import load_problem, solve
from jdt_pin.analysis.local import local_optimum
from jdt_pin.analysis.motion import annotate
from jdt_pin.viz.plots import corridor_figure


def row(name, problem, result, seconds, extra="") -> str:
    if not result.ok:
        return f"| {name} | {result.status} | | | {seconds:.2f} | {extra} |"
    peak = (result.P1 if problem.criterion.target == "tau_d" else result.P2)[:-1].max()
    if problem.clearance is None:
        return f"| {name} | {result.objective:.6g} | {peak:.4g} | — | {seconds:.2f} | {extra} |"
    c = annotate(problem, result).meta.clearance
    return (f"| {name} | {result.objective:.6g} | {peak:.4g} | {c.min_slack * 1e3:+.3g} / "
            f"{c.between_min_slack * 1e3:+.3g} | {seconds:.2f} | {extra} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", nargs="?", default="planar3_pillar")
    parser.add_argument("--starts", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figure", default=None, help="write the (t, q_ind) figure here (PNG; r = 1)")
    args = parser.parse_args(argv)
    problem = load_problem(args.problem)
    print("| method | objective | peak P | smallest clearance − margin: samples / 10× finer [mm] | time [s] | |")
    print("| --- | --- | --- | --- | --- | --- |")
    drawn = {}
    free = dataclasses.replace(problem, clearance=None)
    for name, target, options in (("DP, without the obstacles", free, {}), ("DP", problem, {"polish": False}),
                                  ("DP + polish", problem, {})):
        start = time.perf_counter()
        result = solve(target, "default", progress=False, **options)
        print(row(name, target, result, time.perf_counter() - start), flush=True)
        if target is problem and result.ok:
            drawn[name] = result
    for name, starts in (("local, from the held start", 0),
                         (f"local, best of the held and {args.starts} seeded random starts", args.starts)):
        start = time.perf_counter()
        result = local_optimum(problem, "default", starts=starts, seed=args.seed)
        seconds = time.perf_counter() - start
        extra = ""
        if starts and result.ok:
            reached = sum(1 for s in result.meta.local["starts"] if s["objective"] is not None
                          and s["objective"] <= result.objective * 1.001)
            extra = f"{reached} of {starts + 1} starts"
        print(row(name, problem, result, seconds, extra), flush=True)
        if result.ok:
            drawn[name] = result
    if args.figure:
        print(f"\nwrote {corridor_figure(problem, drawn, args.figure)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
