"""Grid convergence of the DP on the paper's problem: a table grid -> objective.

    python scripts/convergence_planar3.py [--criterion disturbance]

Refines one grid step at a time from the ``default`` preset of
``robots/planar3.toml`` and prints a Markdown table of the objective
(re-evaluated with Pinocchio), the DP's prediction and the solve time.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from jdt_pin import load_problem, solve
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
        ("default", {}),
        ("position step / 2", {"dx": 0.5}),
        ("velocity step / 2", {"dw": 0.5}),
        ("control step / 2", {"du": 0.5}),
        ("time step / 2", {"dt": 0.5}),
        ("control step x 2", {"du": 2.0}),
        ("velocity step x 2", {"dw": 2.0}),
        ("all steps / 2", {"dx": 0.5, "dw": 0.5, "du": 0.5, "dt": 0.5}),
    ]
    solve(problem, variant(base, 4, 4, 4, 4))  # compile / load the kernels
    print(f"criterion: {args.criterion}")
    print("| grid | dx [rad] | dw [rad/s] | du [N m] | dt [s] | objective | DP prediction | solve [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, factors in rows:
        grid = variant(base, **factors)
        g = grid.joints["joint3"]
        start = time.perf_counter()
        result = solve(problem, grid)
        elapsed = time.perf_counter() - start
        print(f"| {label} | {g.position.step:.4g} | {g.velocity.step:.4g} | {g.control.step:.4g} | "
              f"{grid.dt:.4g} | {result.objective:.2f} | {result.meta.objective_dp:.2f} | {elapsed:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
