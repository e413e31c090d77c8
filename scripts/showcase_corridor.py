"""Where global matters: DP, DP + polish and local optimisation on a problem with two corridors.

    python scripts/showcase_corridor.py [PROBLEM] [--starts 6] [--seed 0] [--figure docs/corridor.png]

Default problem: ``planar3_stop`` (the paper's arm with an elbow stop; the
wrist must swing down or up around it). For each criterion it prints one
table row per method, all on the same discretised problem (the ``default``
preset's samples and constraints, one evaluator): the DP alone, DP + polish,
the local optimiser (the same polish) from the held start, and the best of
the held start and ``--starts`` seeded smooth random starts
(:func:`jdt_pin.analysis.local.local_optimum`); objective (left rectangles on
the samples), peak P, the largest elbow angle, wall time and, for the
multi-start row, how many starts reached that objective (within 0.1 %).
With ``--figure``, the P1 results drawn over the (t, q_ind) plane with its
infeasible region shaded (:func:`jdt_pin.viz.plots.corridor_figure`).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from jdt_pin import load_problem, solve
from jdt_pin.analysis.local import local_optimum
from jdt_pin.viz.plots import corridor_figure


def row(name, result, seconds, problem, extra=""):
    if not result.ok:
        return f"| {name} | {result.status} | | | {seconds:.2f} | {extra} |"
    criterion = problem.criterion.name
    peak = (result.P1 if criterion == "disturbance" else result.P2).max()
    elbow = result.robot.coordinates(result.q)[:, 1].max()
    return f"| {name} | {result.objective:.6g} | {peak:.4g} | {elbow:.4f} | {seconds:.2f} | {extra} |"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", nargs="?", default="planar3_stop")
    parser.add_argument("--starts", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figure", default=None, help="write the P1 (t, q_ind) figure here (PNG)")
    args = parser.parse_args(argv)
    base = load_problem(args.problem)
    solve(base, "default", polish=False)  # kernels compiled or loaded: not timed below
    for criterion in ("disturbance", "torque"):
        problem = base.with_criterion(criterion)
        print(f"\n{problem.name}, {criterion}:\n")
        print("| method | objective | peak P | largest elbow angle [rad] | time [s] | notes |")
        print("| --- | --- | --- | --- | --- | --- |")
        start = time.perf_counter()
        dp = solve(problem, "default", polish=False)
        t_dp = time.perf_counter() - start
        print(row("DP", dp, t_dp, problem, f"status {dp.status}" + (f": {dp.reason}" if dp.reason else "")))
        start = time.perf_counter()
        polished = solve(problem, "default")
        print(row("DP + polish", polished, time.perf_counter() - start, problem))
        start = time.perf_counter()
        held = local_optimum(problem, "default", starts=0)
        print(row("local, held start", held, time.perf_counter() - start, problem))
        start = time.perf_counter()
        multi = local_optimum(problem, "default", starts=args.starts, seed=args.seed)
        seconds = time.perf_counter() - start
        values = [o["objective"] for o in multi.meta.local["starts"]]
        best = min((v for v in values if v is not None), default=np.inf)
        hits = sum(v is not None and v <= best * 1.001 for v in values)
        times = ", ".join(f"{o['time']:.1f}" for o in multi.meta.local["starts"])
        print(row(f"local, best of {len(values)} starts", multi, seconds, problem,
                  f"{hits} of {len(values)} starts reach it; seconds per start: {times}"))
        if args.figure and criterion == "disturbance":
            drawn = {"DP": dp, "DP + polish": polished, "local, held start": held}
            print(f"\nwrote {corridor_figure(problem, drawn, args.figure)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
