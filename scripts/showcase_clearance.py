"""Obstacles and clearance: DP, DP + polish and local optimisation on a problem with an obstacle.

    python scripts/showcase_clearance.py [PROBLEM] [--starts 6] [--seed 0]

Default problem: ``planar3_post`` (the paper's problem with a post beside
link 1). One Markdown row per method, all on the same discretised problem
(the ``default`` preset's samples and constraints, one evaluator): the DP on
the problem without its obstacles, the DP, DP + polish, the local optimiser
(the same polish) from the held start and the best of the held start and
``--starts`` seeded random starts (:func:`jdt_pin.analysis.local.local_optimum`):
objective, the smallest clearance minus margin at the samples and on a 10×
finer time grid along the continuous motion [mm], wall time [s].
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from jdt_pin import load_problem, solve
from jdt_pin.analysis.local import local_optimum
from jdt_pin.analysis.motion import annotate


def row(name, problem, result, seconds) -> str:
    if not result.ok:
        return f"| {name} | {result.status} | | {seconds:.2f} |"
    if problem.clearance is None:
        return f"| {name} | {result.objective:.6g} | — | {seconds:.2f} |"
    c = annotate(problem, result).meta.clearance
    return (f"| {name} | {result.objective:.6g} | {c.min_slack * 1e3:+.3g} / {c.between_min_slack * 1e3:+.3g} | "
            f"{seconds:.2f} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", nargs="?", default="planar3_post")
    parser.add_argument("--starts", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    problem = load_problem(args.problem)
    print("| method | objective | smallest clearance − margin: samples / 10× finer [mm] | time [s] |")
    print("| --- | --- | --- | --- |")
    free = dataclasses.replace(problem, clearance=None)
    for name, target, options in (("DP, without the obstacles", free, {}), ("DP", problem, {"polish": False}),
                                  ("DP + polish", problem, {})):
        start = time.perf_counter()
        result = solve(target, "default", progress=False, **options)
        print(row(name, target, result, time.perf_counter() - start), flush=True)
    for name, starts in (("local, from the held start", 0),
                         (f"local, best of the held and {args.starts} seeded random starts", args.starts)):
        start = time.perf_counter()
        result = local_optimum(problem, "default", starts=starts, seed=args.seed)
        print(row(name, problem, result, time.perf_counter() - start), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
