"""Why the DP found no motion: the constraint that emptied the feasible set, and when.

Run only after an infeasible backward pass. The stages are examined forward
in time, each constraint applied in turn to every node the way the backward
pass applies it: inverse kinematics on the initial branch (and the grid's
position range), each joint's position limits, each joint's speed limits,
the effort limits; then the terminal condition. The first constraint that
leaves a stage (or the start node) without a node is the reason, with the
joint it concerns and the time. When every stage keeps feasible nodes, the
nodes exist but no motion joins them within the velocity and control ranges.
"""

from __future__ import annotations

import numpy as np

from ..problem.grid import Grid
from ..problem.problem import Problem
from .discretisation import StateGrid
from .stage import build_stage
from .table import DynamicsTable

#: How the reason opens when every stage keeps feasible nodes: then the velocity and control ranges (or the
#: lattice's resolution), not a constraint, left the DP without a motion, and a motion off the lattice may exist.
NO_JOIN = "every stage has feasible nodes, but no motion joins the start to rest"


def infeasibility_reason(problem: Problem, grid: Grid, lattice: StateGrid, table: DynamicsTable, backend,
                         land: np.ndarray, emptied_stage: int | None) -> str:
    """A sentence naming the constraint that makes the problem infeasible (see the module docstring).

    Args:
        problem: The problem solved.
        grid: Its grid preset.
        lattice: The grid's lattice.
        table: The solve's knot table.
        backend: The solve's DP backend (its ``prepare`` applies the effort limits).
        land: (n_pos,) position nodes where the motion may end (terminal condition, feasible at rest at T).
        emptied_stage: The latest stage the backward pass left without a finite value (None if none did).
    """
    robot, rmap = problem.robot, problem.redundancy
    names = robot.joint_names
    lower, upper = robot.position_limits()
    v_limit = robot.velocity_limits()
    effort = robot.effort_limits()
    start = lattice.start
    T = problem.task.duration
    for k, t in enumerate(lattice.times):
        nodes = table.nodes(t, lattice.positions)
        at = f"t = {t:.4g} s" + (" (the start)" if k == 0 else "")
        ik = nodes.ok if k > 0 else nodes.ok[start:start + 1]
        if not ik.any():
            where = ("the initial position of the independent joint(s)" if k == 0 else
                     "any position of the independent joint(s) within the grid's range "
                     + ", ".join(f"[{a[0]:.4g}, {a[-1]:.4g}]" for a in lattice.position_axes))
            return (f"inverse kinematics: at {at} no configuration on the initial branch reaches the path from "
                    f"{where} (an unreachable waypoint, a singularity, or grid bounds that exclude every solution)")
        coords = nodes.coords if k > 0 else nodes.coords[start:start + 1]
        within = (coords >= lower - 1e-12) & (coords <= upper + 1e-12)
        if not np.all(within[ik], axis=1).any():
            joint = int(np.argmax(np.sum(~within[ik], axis=0)))
            return (f"position limit of joint {names[joint]!r} [{lower[joint]:.4g}, {upper[joint]:.4g}]: at {at} "
                    f"every configuration that reaches the path violates it")
        stage = build_stage(problem, nodes, lattice.velocities, cost=False)
        ok = stage.ok if k > 0 else stage.ok[start:start + 1, lattice.rest:lattice.rest + 1]
        if not ok.any():
            rows = np.flatnonzero(np.all(within, axis=1) & nodes.ok)
            w = lattice.velocities if k > 0 else lattice.velocities[lattice.rest:lattice.rest + 1]
            v = nodes.poly.v0[rows, None, :] + np.einsum("ikd,jd->ijk", nodes.poly.v1[rows], w)
            joint = int(np.argmax(np.sum(np.abs(v) > v_limit, axis=(0, 1))))
            return (f"speed limit of joint {names[joint]!r} ({v_limit[joint]:.4g}): at {at} every node that "
                    "reaches the path within the position limits moves it faster")
        if problem.effort_limits:
            prepared = np.asarray(backend.prepare(stage).ok).reshape(stage.ok.shape)
            ok = prepared if k > 0 else prepared[start:start + 1, lattice.rest:lattice.rest + 1]
            if not ok.any():
                rows = np.flatnonzero(stage.ok.any(axis=1))
                held = np.abs(nodes.poly.tau0[rows])  # the torque at rest with no independent acceleration
                joint = int(np.argmax(np.min(held / effort, axis=0)))
                need = float(np.min(held[:, joint]))
                detail = (f"; at rest it needs at least {need:.4g} > {effort[joint]:.4g} there"
                          if need > effort[joint] else "")
                return (f"effort limit of joint {names[joint]!r} ({effort[joint]:.4g}): at {at} no independent "
                        f"acceleration keeps every joint's torque within its limit{detail}")
        if t == T and not land.any():
            if problem.terminal_position is not None:
                term = np.atleast_1d(problem.terminal_position)
                tol = problem.terminal_window(grid)
                outside = [f"{n} = {x:.4g} outside [{a[0]:.4g}, {a[-1]:.4g}]"
                           for n, x, a, d in zip(rmap.independent_joints, term, lattice.position_axes, tol)
                           if not a[0] - d <= x <= a[-1] + d]
                if outside:
                    return (f"terminal condition: the terminal position is outside the grid ({'; '.join(outside)}): "
                            "widen the position range or change terminal_position")
                window = ", ".join(f"{n} in [{x - d:.4g}, {x + d:.4g}]"
                                   for n, x, d in zip(rmap.independent_joints, term, tol))
                return f"terminal condition: no node with {window} is feasible at rest at T = {T:g} s"
            return f"terminal condition: no position node is feasible at rest at T = {T:g} s"
    when = "" if emptied_stage is None else (f" (the backward pass found no motion from t = "
                                              f"{lattice.times[emptied_stage]:.4g} s on)")
    ranges = "; ".join(
        f"{n}: velocity [{grid.joints[n].velocity.lower:g}, {grid.joints[n].velocity.upper:g}], control "
        f"[{grid.joints[n].control.lower:g}, {grid.joints[n].control.upper:g}]" for n in rmap.independent_joints)
    return (f"{NO_JOIN} at T = {T:g} s within the "
            f"velocity and control ranges ({ranges}){when}: widen them, lengthen the task, or relax the limits")
