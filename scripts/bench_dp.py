"""Benchmark the DP solver (and its polish) on a problem file and grid preset.

    python scripts/bench_dp.py planar3 --preset default --criterion disturbance [--repeat 3]

Prints the grid size (nodes, controls per node: 0 for the real-valued control
of r = 1), the pieces (r = 1) or transitions (r >= 2) the backward pass
evaluates per second, the wall time of each phase (IK/dynamics precompute,
backward, forward, Pinocchio re-evaluation, polish), the peak resident memory
of the process, the policy's bytes and three figures of the objective: the
DP's own prediction, the Pinocchio re-evaluation of the DP's motion (left
rectangles on the samples) and of the polished motion, and the integral along
the continuous polished motion (Gauss-Legendre). With ``--repeat N`` the
times are medians of N solves (objectives are identical between runs). The
numba kernels are compiled (or loaded from the cache) by a tiny warm-up solve
first, which is not timed; ``--cold`` instead times one first solve in a new
process with an empty numba cache (compilation included).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numba

from jdt_pin import Grid, load_problem, solve
from jdt_pin.analysis.motion import continuous_integrals
from jdt_pin.problem.grid import JointGrid, Range
from jdt_pin.results.result import returned_motion
from jdt_pin.version import library_versions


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


COLD = "import time; t = time.perf_counter(); import jdt_pin, sys; p = jdt_pin.load_problem(sys.argv[1]); " \
       "p = p.with_criterion(sys.argv[3]) if sys.argv[3] != '-' else p; r = jdt_pin.solve(p, sys.argv[2]); " \
       "print(time.perf_counter() - t, r.status)"


def cold(args) -> int:
    """Time first solves, each in a new process with an empty numba cache (imports and compilation included)."""
    times = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            start = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", COLD, args.problem, args.preset, args.criterion or "-"],
                                 env=env, capture_output=True, text=True, check=True)
            times.append(time.perf_counter() - start)
            print(f"cold solve: {times[-1]:.2f} s wall (process), in-process {float(out.stdout.split()[0]):.2f} s, "
                  f"status {out.stdout.split()[1]}")
    print(f"cold solve, median of {len(times)}: {statistics.median(times):.2f} s")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", help="problem file or shipped problem name")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--criterion", default=None, choices=("disturbance", "torque"))
    parser.add_argument("--repeat", type=int, default=1, help="solves to take the median of")
    parser.add_argument("--no-polish", action="store_true", help="the DP alone")
    parser.add_argument("--cold", action="store_true", help="time first solves with an empty numba cache")
    parser.add_argument("--knot-step", type=float, default=None,
                        help="override the preset's knot_position_step [rad or m] (knot convergence studies)")
    parser.add_argument("--knot-dt", type=float, default=None, help="override the preset's knot_dt [s]")
    args = parser.parse_args(argv)
    if args.cold:
        return cold(args)
    problem = load_problem(args.problem)
    if args.criterion:
        problem = problem.with_criterion(args.criterion)
    warm_up(problem)
    grid = problem.grid(args.preset)
    if args.knot_step is not None or args.knot_dt is not None:
        grid = replace(grid, knot_position_step=args.knot_step or grid.knot_position_step,
                       knot_dt=args.knot_dt or grid.knot_dt)
        print(f"knots: {grid.knot_position_step:g} apart, every {grid.knot_dt:g} s")
    runs = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        result = solve(problem, grid, polish=not args.no_polish)
        runs.append((time.perf_counter() - start, result.meta.timings))
    wall = statistics.median(w for w, _ in runs)
    t = {k: statistics.median(r[k] for _, r in runs) for k in runs[0][1]}
    m = result.meta
    d = m.discretisation
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{numba.get_num_threads()} numba threads; {library_versions()}")
    print(f"problem {m.problem}  preset {args.preset}  criterion {problem.criterion.name}  control {m.control_type}")
    print(f"status: {result.status} {m.reason}")
    print(f"nodes: {d.nodes:.4g} ({d.n_steps + 1} stages x {d.n_positions} positions x {d.n_velocities} velocities)")
    print(f"controls per node: {d.n_controls or 'real-valued'}")
    print(f"pieces/transitions evaluated: {d.transitions:.4g}  ({d.transitions / t['backward']:.3g} /s in the "
          "backward pass)")
    print(f"wall time [s], median of {len(runs)}: " + ", ".join(f"{k} {v:.3f}" for k, v in t.items())
          + f", total {wall:.3f}")
    print(f"peak RSS: {rss / 2**20:.0f} MiB   policy: {m.policy_bytes / 2**20:.1f} MiB")
    own = (m.candidates or {}).get("own")  # the DP's own end (the result may be another end's or a seed's)
    dp_motion = own["objective_before"] if own else m.polish.objective_before if m.polish is not None else m.objective
    prediction = own["objective_dp"] if own else m.objective_dp
    print(f"objective: DP prediction {prediction:.6g}, DP motion {dp_motion:.6g} (the DP's own end)")
    if m.candidates:
        print(f"returned: {returned_motion(m.candidates)}")
    if m.polish is not None:
        po = m.polish
        print(f"polish: {'accepted' if po.accepted else 'not taken: ' + po.reason}; objective {m.objective:.6g} "
              f"({po.optimizer['iterations']} iterations, first-order residual {po.optimizer['kkt_residual']:.2g})")
    if result.ok:
        print(f"continuous integral of the result's motion: {continuous_integrals(problem, result).objective:.6g}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
