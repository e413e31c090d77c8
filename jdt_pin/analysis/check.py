"""``jdt check``: look a problem over before anything long runs.

Loads the robot and the problem (every validation of :mod:`jdt_pin.problem.file`),
lists joints and frames, confirms the initial configuration lies on the task
path at t = 0, probes the reachability of the path over a coarse sample of
the independent joints' grid, and prints the grid size, the policy's memory
and an estimated solve time.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from ..dp.discretisation import discretise
from ..problem.problem import Problem

#: Backward-pass cost used for the estimate (measured on a 2-core machine, docs/benchmarks.md):
#: r = 1 spends 2.1e-7 s (paper grid) to 5.1e-7 s (planar3 default) per node on its real-valued control.
SECONDS_PER_NODE_R1 = 3e-7
INTERPOLATIONS_PER_SECOND_ND = 4e7


def grid_size(problem: Problem, preset: str) -> dict:
    """Nodes, controls per node, knots and policy bytes of a preset."""
    grid = problem.grid(preset)
    lattice = discretise(problem, grid)
    n_pos, n_vel = lattice.shape
    knots_space = 1
    for name in problem.redundancy.independent_joints:
        g = grid.joints[name]
        knots_space *= math.ceil((g.position.upper - g.position.lower) / grid.knot_position_step) + 3
    knots = knots_space * (max(3, math.ceil(problem.task.duration / grid.knot_dt)) + 1)
    return {
        "stages": lattice.n_steps + 1, "dt": lattice.dt, "positions": n_pos, "velocities": n_vel,
        "controls": lattice.n_controls, "nodes": (lattice.n_steps + 1) * n_pos * n_vel, "knots": knots,
        "policy_bytes": 2 * lattice.n_steps * n_pos * n_vel,
    }


def probe_reachability(problem: Problem, preset: str, samples: int = 9, times: int = 9) -> tuple[np.ndarray, float]:
    """Fraction of (q_ind, t) samples where IK succeeds on the initial branch, and the seconds per IK solve.

    Returns a boolean array (samples^r, times) and the mean IK time [s].
    """
    grid = problem.grid(preset)
    rmap = problem.redundancy
    axes = [np.linspace(grid.joints[n].position.lower, grid.joints[n].position.upper, samples)
            for n in rmap.independent_joints]
    ts = np.linspace(0.0, problem.task.duration, times)
    ok = []
    start = time.perf_counter()
    count = 0
    for point in itertools.product(*axes):
        sols = rmap.trace(ts, np.tile(point, (times, 1)), problem.q0)
        count += times
        ok.append([s.ok for s in sols])
    return np.array(ok), (time.perf_counter() - start) / max(count, 1)


def boundary_speed(problem: Problem, preset: str) -> tuple[float, float, float]:
    """How fast the joint-position-limit boundary moves in (q_ind, t), against what the grid resolves (r = 1).

    The margin of the nearest joint to its position limit (from the knot
    table's interpolated coordinates, where inverse kinematics succeeds on
    the initial branch) is evaluated at every position node and stage time;
    its zero crossings are the boundary. Between two stages with the same
    number of crossings (no region appearing or vanishing, where the speed is
    unbounded) each crossing's movement gives a speed; the 90th percentile
    of these is returned. Boundaries of the inverse kinematics itself are not
    included. Returns (speed [rad/s or m/s], the latest time it occurs [s],
    position step / time step).
    """
    from ..dp.table import DynamicsTable

    grid = problem.grid(preset)
    lattice = discretise(problem, grid)
    (x,) = lattice.position_axes
    table = DynamicsTable(problem.redundancy, problem.q0, [[x[0], x[-1]]], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    lower, upper = problem.robot.position_limits()
    previous, speeds, times = None, [], []
    for t in lattice.times:
        nodes = table.nodes(t, x[:, None])
        margin = np.min(np.minimum(nodes.coords - lower, upper - nodes.coords), axis=1)
        margin = np.where(nodes.ok, margin, np.nan)
        cross = np.flatnonzero((np.sign(margin[:-1]) != np.sign(margin[1:])) & np.isfinite(margin[:-1])
                               & np.isfinite(margin[1:]))
        edges = x[cross] + margin[cross] / (margin[cross] - margin[cross + 1]) * (x[cross + 1] - x[cross])
        if previous is not None and len(edges) and len(edges) == len(previous):
            speeds += list(np.abs(edges - previous) / lattice.dt)
            times += [t] * len(edges)
        previous = edges
    dx = float(x[1] - x[0])
    if not speeds:
        return 0.0, 0.0, dx / lattice.dt
    speed = float(np.percentile(speeds, 90))
    when = max(t for t, v in zip(times, speeds) if v >= speed)
    return speed, float(when), dx / lattice.dt


def check_problem(problem: Problem, preset: str = "default") -> tuple[list[str], bool]:
    """Report lines, and whether the problem looks solvable (every check passed)."""
    robot, task, rmap = problem.robot, problem.task, problem.redundancy
    lines = [f"problem {problem.name!r} ({problem.source or 'in memory'})",
             f"robot {robot.model.name!r} from {robot.source}: {robot.nv} joints, "
             f"gravity {robot.gravity.tolist()} m/s^2"]
    lower, upper = robot.position_limits()
    for i, (name, kind) in enumerate(zip(robot.joint_names, robot.joint_kinds)):
        role = "independent" if name in rmap.independent_joints else "dependent"
        lines.append(f"  {name:<24} {kind:<10} [{lower[i]:+.4g}, {upper[i]:+.4g}]  {role}")
    frames = [f.name for f in robot.model.frames]
    lines.append(f"  frames ({len(frames)}): {', '.join(frames)}")
    err = float(np.linalg.norm(task.residual(problem.q0, 0.0)[0]))
    lines.append(f"task: {task.kind} (m = {task.dim}) with frame {task.frame!r}, {task.duration:g} s; "
                 f"initial configuration on the path at t = 0 (error {err:.2g})")
    good = True
    for preset_name in [preset] if preset else problem.presets:
        size = grid_size(problem, preset_name)
        reach, ik_time = probe_reachability(problem, preset_name)
        frac = float(reach.mean())
        per_time = reach.mean(axis=0)
        lines.append(f"grid {preset_name!r}: {size['stages']} stages (dt {size['dt']:.4g} s) x {size['positions']} "
                     f"positions x {size['velocities']} velocities = {size['nodes']:.4g} nodes, "
                     + (f"{size['controls']} controls per node" if size["controls"] else "real-valued control"))
        lines.append(f"  reachability probe: {frac:.0%} of {reach.size} (q_ind, t) samples solve on the initial "
                     f"branch; per time: " + " ".join(f"{p:.0%}" for p in per_time))
        if frac == 0.0 or np.any(per_time == 0.0):
            lines.append("  PROBLEM: at some time no sampled independent position reaches the path: the task "
                         "leaves the workspace or the grid bounds exclude every solution")
            good = False
        lines.append(f"  policy memory: {size['policy_bytes'] / 2**20:.1f} MiB; knots: {size['knots']}")
        if rmap.r == 1:
            speed, when, resolved = boundary_speed(problem, preset_name)
            if speed > resolved:
                lines.append(f"  WARNING: a joint position limit's boundary in (q_ind, t) "
                             f"moves at up to {speed:.3g} rad/s (t = {when:.3g} s), faster than the grid's position "
                             f"step per time step ({resolved:.3g} rad/s): a corridor along it may be found only "
                             "coarsely or lost; use a smaller time step or a larger position step")
        if rmap.r == 1:
            backward = size["nodes"] * SECONDS_PER_NODE_R1
        else:
            backward = size["nodes"] * size["controls"] * 4**rmap.r / INTERPOLATIONS_PER_SECOND_ND
        precompute = size["knots"] * 2.0 * ik_time
        lines.append(f"  estimated solve time: about {precompute + backward:.3g} s "
                     f"(precompute {precompute:.2g} s, backward pass {backward:.2g} s, on a 2-core machine)")
    lines.append("check: OK" if good else "check: problems found (see above)")
    return lines, good
