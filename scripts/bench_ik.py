"""Benchmark one inverse-kinematics solve (the knot table's and the polish's unit of work).

    python scripts/bench_ik.py [PROBLEM ...] [--repeat 2000]

For each shipped problem (default: planar3, planar4, panda, xarm7): a node
at 30 % of the task, independent joints 0.05 rad from their start, solved
once; then solved again ``--repeat`` times from that solution with its
dependent joints moved by 1e-4 rad (a warm start as close as the knot
table's), at the knot table's tolerance, with its jump and branch checks.
Prints the median wall time per solve [µs] of 5 batches and the Newton
iterations (task-error evaluations) each solve takes.
"""

from __future__ import annotations

import argparse
import statistics
import time

from jdt_pin import load_problem
from jdt_pin.dp.table import KNOT_TOLERANCE


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problems", nargs="*", default=["planar3", "planar4", "panda", "xarm7"])
    parser.add_argument("--repeat", type=int, default=2000, help="solves per batch")
    args = parser.parse_args(argv)
    for name in args.problems:
        problem = load_problem(name)
        rmap = problem.redundancy
        t = 0.3 * problem.task.duration
        x = rmap.independent_coordinates(problem.q0) + 0.05
        solution = rmap.solve(x, t, problem.q0, tolerance=KNOT_TOLERANCE)
        if not solution.ok:
            print(f"{name}: the node does not solve ({solution.reason})")
            continue
        guess = solution.q.copy()
        guess[rmap.dependent_index] += 1e-4  # a joint coordinate per velocity index: revolute arms only
        branch = rmap.branch(solution.q)
        sol = rmap.solve(x, t, guess, max_jump=0.5, branch=branch, tolerance=KNOT_TOLERANCE)
        batches = []
        for _ in range(5):
            start = time.perf_counter()
            for _ in range(args.repeat):
                rmap.solve(x, t, guess, max_jump=0.5, branch=branch, tolerance=KNOT_TOLERANCE)
            batches.append((time.perf_counter() - start) / args.repeat)
        print(f"{name}: {statistics.median(batches) * 1e6:.1f} µs per solve (median of 5 x {args.repeat}), "
              f"{sol.iterations} iterations, status {sol.status}, {rmap.robot.nv} joints, task m = {problem.task.dim}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
