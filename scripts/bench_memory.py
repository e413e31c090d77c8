"""The memory estimate of a solve against its measured peak, in a fresh process per case.

Usage: ``python scripts/bench_memory.py [PROBLEM PRESET [POSITION_STEP VELOCITY_STEP]]``;
without arguments it runs the cases of docs/benchmarks.md. Each case solves
once to load the kernels, notes the resident memory, solves again and
compares the peak increase with :func:`jdt_pin.dp.resources.estimate` (which
must be an upper estimate), and the solve time with both time estimates: the
constants of ``resources`` and the sample solves of ``jdt check``
(:func:`jdt_pin.analysis.check.measured_solve_time`).
"""

from __future__ import annotations

import dataclasses
import os
import resource
import subprocess
import sys

CASES = [("planar3", "default"), ("planar3", "default", "0.005", "0.02"), ("panda", "default"),
         ("planar4", "default"), ("planar4", "auto"), ("xarm7", "default")]


def measure(name: str, preset: str, steps: list[str]) -> str:
    from jdt_pin.dp import driver, resources
    from jdt_pin.problem import load_problem

    problem = load_problem(name)
    grid = problem.grid(preset)
    if steps:
        dx, dw = (float(s) for s in steps)
        grid = dataclasses.replace(grid, joints={
            k: dataclasses.replace(g, position=dataclasses.replace(g.position, step=dx),
                                   velocity=dataclasses.replace(g.velocity, step=dw))
            for k, g in grid.joints.items()})
    from jdt_pin.analysis.check import measured_solve_time

    driver.solve(problem, preset, polish=False)  # kernels and imports loaded: the baseline
    needs = resources.estimate(problem, grid)
    measured = measured_solve_time(problem, grid, needs)
    base = int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    result = driver.solve(problem, grid, polish=False)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    label = f"{name} {preset}" + (f" (steps {steps[0]}, {steps[1]})" if steps else "")
    check = "—" if measured is None else f"{measured[0]:.2f} s"
    return (f"| {label} | {needs.nodes:.3g} | {needs.total_memory / 2**20:.1f} MiB | {(peak - base) / 2**20:.1f} MiB | "
            f"{needs.total_seconds:.2f} s | {check} | {sum(result.meta.timings.values()):.2f} s |")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        print(measure(sys.argv[1], sys.argv[2], sys.argv[3:5]))
    else:
        print("| case | nodes | estimated memory | measured peak increase | estimated time (constants) | "
              "estimated time (`jdt check`: sample solves) | measured time |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for case in CASES:
            out = subprocess.run([sys.executable, __file__, *case], capture_output=True, text=True)
            print(out.stdout.strip() or f"| {' '.join(case)} | failed: {out.stderr.strip().splitlines()[-1:]} |")
