"""Benchmark the DP solver on a problem file and grid preset.

    python scripts/bench_dp.py planar3 --preset default --criterion disturbance

Prints the grid size (nodes, controls per node), transitions covered per
second by the backward pass, the wall time of each phase (IK/dynamics
precompute, backward, forward, Pinocchio re-evaluation), the peak resident
memory of the process, the policy's bytes, the objective (re-evaluated with
Pinocchio) and the DP's prediction. The numba kernels are compiled (or loaded
from the cache) by a tiny warm-up solve first, which is not timed.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

from jdt_pin import Grid, load_problem, solve
from jdt_pin.problem.grid import JointGrid, Range


def warm_up(problem) -> None:
    """Compile/load the kernels on a tiny grid."""
    grid = next(iter(problem.grids.values()))
    tiny = Grid(
        {n: JointGrid(Range(g.position.lower, g.position.upper, (g.position.upper - g.position.lower) / 4),
                      Range(g.velocity.lower, g.velocity.upper, (g.velocity.upper - g.velocity.lower) / 4),
                      Range(g.control.lower, g.control.upper, (g.control.upper - g.control.lower) / 4))
         for n, g in grid.joints.items()},
        dt=problem.task.duration / 3, knot_position_step=0.5, knot_dt=problem.task.duration / 2,
    )
    solve(problem, tiny)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", help="problem file or shipped problem name")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--criterion", default=None, choices=("disturbance", "torque"))
    args = parser.parse_args(argv)
    problem = load_problem(args.problem)
    if args.criterion:
        problem = problem.with_criterion(args.criterion)
    warm_up(problem)
    start = time.perf_counter()
    result = solve(problem, args.preset)
    wall = time.perf_counter() - start
    m = result.meta
    d = m.discretisation
    t = m.timings
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"problem {m.problem}  preset {args.preset}  criterion {problem.criterion.name}  control {m.control_type}")
    print(f"status: {result.status} {m.reason}")
    print(f"nodes: {d.nodes:.4g} ({d.n_steps + 1} stages x {d.n_positions} positions x {d.n_velocities} velocities)")
    print(f"controls per node: {d.n_controls}")
    print(f"transitions covered: {d.transitions:.4g}  ({d.transitions / t['backward']:.3g} /s in the backward pass)")
    print("wall time [s]: " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()) + f", total {wall:.2f}")
    print(f"peak RSS: {rss / 2**20:.0f} MiB   policy: {m.policy_bytes / 2**20:.1f} MiB")
    print(f"objective: {m.objective:.6g}   DP prediction: {m.objective_dp:.6g}   "
          f"(relative difference {abs(m.objective - m.objective_dp) / abs(m.objective):.2%})")
    return 0 if result.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
