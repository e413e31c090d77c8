"""Grid convergence of the DP (and of DP + polish) on the paper's problem: a table grid -> objective.

    python scripts/convergence_planar3.py [--criterion disturbance]

Scales the state steps and the knot spacing of the ``default`` preset of
``robots/planar3.toml`` (the control is real-valued for r = 1: its step
plays no part) and prints a Markdown table per grid: the DP's prediction,
the objective of the DP's motion (re-evaluated with Pinocchio, left
rectangles on the samples), that of the polished motion and its integral
along the continuous motion, and the solve time without and with the polish
(each the median of 3). Rows that halve the time step solve another
discretisation (twice the samples): compare their continuous integral.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

from jdt_pin import load_problem, solve
from jdt_pin.analysis.motion import continuous_integrals
from jdt_pin.problem.grid import JointGrid


def variant(grid, dx=1.0, dw=1.0, du=1.0, dt=1.0):
    """The grid with its steps scaled by the given factors."""
    joints = {}
    for name, g in grid.joints.items():
        joints[name] = JointGrid(
            replace(g.position, step=g.position.step * dx),
            replace(g.velocity, step=g.velocity.step * dw),
            replace(g.control, step=g.control.step * du),
        )
    return replace(grid, joints=joints, dt=grid.dt * dt)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--criterion", default="disturbance", choices=("disturbance", "torque"))
    args = parser.parse_args(argv)
    problem = load_problem("planar3").with_criterion(args.criterion)
    base = problem.grid("default")
    rows = [
        ("default", {}, {}),
        ("state steps / 2", {"dx": 0.5, "dw": 0.5}, {}),
        ("state steps / 4", {"dx": 0.25, "dw": 0.25}, {}),
        ("state steps x 2", {"dx": 2.0, "dw": 2.0}, {}),
        ("position step / 2", {"dx": 0.5}, {}),
        ("velocity step / 2", {"dw": 0.5}, {}),
        ("knots / 2", {}, {"knot_position_step": base.knot_position_step / 2, "knot_dt": base.knot_dt / 2}),
        ("knots x 2", {}, {"knot_position_step": base.knot_position_step * 2, "knot_dt": base.knot_dt * 2}),
        ("0.2.0 default (0.02 rad, 0.03 rad/s, knots 0.04 rad x 0.02 s)", {"dx": 0.4, "dw": 0.375},
         {"knot_position_step": 0.04, "knot_dt": 0.02}),
        ("time step / 2", {"dt": 0.5}, {}),
    ]
    solve(problem, variant(base, 4, 4, 4, 4))  # compile / load the kernels
    print(f"criterion: {args.criterion}")
    print("| grid | dx [rad] | dw [rad/s] | knots [rad, s] | dt [s] | DP prediction | DP motion | DP + polish | "
          "continuous (polished) | solve, DP [s] | solve, DP + polish [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, factors, knots in rows:
        grid = replace(variant(base, **factors), **knots)
        g = grid.joints["joint3"]
        times = {}
        for polish in (False, True):
            runs = []
            for _ in range(3):
                start = time.perf_counter()
                result = solve(problem, grid, polish=polish)
                runs.append(time.perf_counter() - start)
            times[polish] = statistics.median(runs)
            if not polish:
                dp = result
        print(f"| {label} | {g.position.step:.4g} | {g.velocity.step:.4g} | {grid.knot_position_step:.3g}, "
              f"{grid.knot_dt:.3g} | {grid.dt:.4g} | {dp.meta.objective_dp:.2f} | {dp.objective:.2f} | "
              f"{result.objective:.3f} | {continuous_integrals(problem, result).objective:.2f} | "
              f"{times[False]:.2f} | {times[True]:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
