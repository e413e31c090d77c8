"""``jdt check``: look a problem over before anything long runs.

Loads the robot and the problem (every validation of :mod:`jdt_pin.problem.file`),
lists joints and frames, confirms the initial configuration lies on the task
path at t = 0, probes the reachability of the path over a coarse sample of
the independent joints' grid, and prints the grid size with the memory and
time a solve will need (:mod:`jdt_pin.dp.resources`, computed before
anything is allocated: a grid that does not fit is a problem found).
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from ..dp.candidates import candidate_count
from ..dp.discretisation import discretise, table_bounds
from ..dp.resources import available_memory, estimate, format_bytes
from ..dp.seeds import seed_names
from ..errors import ProblemError, RobotFileError
from ..problem.problem import Problem
from ..redundancy import RedundancyMap

#: Estimated solve time above which ``jdt check`` warns [s].
TIME_BUDGET = 600.0


def probe_reachability(problem: Problem, preset: str, samples: int = 9, times: int = 9) -> tuple[np.ndarray, float]:
    """Fraction of (q_ind, t) samples where IK succeeds on the initial branch, and the seconds per IK solve.

    Returns a boolean array (samples^r, times) and the mean IK time [s].
    """
    grid = problem.grid(preset)
    rmap = problem.redundancy
    if rmap.r > 2:  # about 81 points in all, as for r = 2
        samples = max(2, round(81 ** (1.0 / rmap.r)))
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


def feasible_map(problem: Problem, preset: str = "default", positions: int = 160,
                 times: int = 101) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the independent joint may be (r = 1): the (t, q_ind) plane the DP searches, node by node.

    A point is feasible when the knot table solves it on the initial IK branch
    and every joint is within its position limits and keeps the problem's
    clearance (the DP's node rule, before speeds and torques). Returns the times (times,) [s], the positions
    (positions,) [rad or m] over the grid's range and the mask (times, positions).
    """
    from ..dp.stage import position_ok
    from ..dp.table import DynamicsTable

    rmap, task = problem.redundancy, problem.task
    if rmap.r != 1:
        raise ProblemError(f"the (t, q_ind) map is drawn for one independent joint; {problem.name} has {rmap.r}")
    grid = problem.grid(preset)
    g = grid.joints[rmap.independent_joints[0]].position
    xs = np.linspace(g.lower, g.upper, positions)
    ts = np.linspace(0.0, task.duration, times)
    table = DynamicsTable(rmap, problem.q0, [[g.lower, g.upper]], task.duration, grid.knot_position_step,
                          grid.knot_dt, clearance=problem.clearance)
    mask = np.zeros((times, positions), dtype=bool)
    for k, t in enumerate(ts):
        mask[k] = position_ok(problem, table.nodes(float(t), xs[:, None]))
    return ts, xs, mask


def boundary_speed(problem: Problem, preset: str) -> tuple[float, float, float]:
    """How fast the joint-limit (and clearance) boundary moves in (q_ind, t), against what the grid resolves (r = 1).

    The margin of the nearest joint to its position limit (from the knot
    table's interpolated coordinates, where inverse kinematics succeeds on
    the initial branch) — or, where it is smaller, the smallest clearance
    slack [m] — is evaluated at every position node and stage time; its zero
    crossings are the boundary. Between two stages with the same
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
                          grid.knot_position_step, grid.knot_dt, clearance=problem.clearance)
    lower, upper = problem.robot.position_limits()
    previous, speeds, times = None, [], []
    for t in lattice.times:
        nodes = table.nodes(t, x[:, None])
        margin = np.min(np.minimum(nodes.coords - lower, upper - nodes.coords), axis=1)
        if nodes.slack is not None:  # the clearance's boundaries too (its sign is what counts)
            margin = np.minimum(margin, np.min(nodes.slack, axis=1))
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


#: The measured sample solve of ``jdt check`` may take about this long [s].
SAMPLE_SOLVE_SECONDS = 1.5


def measured_solve_time(problem: Problem, grid, needs) -> tuple[float, float, float] | None:
    """Time two smaller solves of the same problem on this machine and scale them up (None if none fits).

    A sample grid has every knot step, the time step and the velocity step
    ``f`` times larger and the position step ``f^2`` larger: the landing line of
    a node then crosses as many grid lines as on the real grid (the same work
    per node), with about ``f^(3r+1)`` fewer nodes. The knot table scales with
    the knots; the forward pass and the evaluation with the stages; the
    backward pass as ``a * stages + b * nodes`` (a per-stage overhead and a
    per-node cost), fitted to the two samples. For r >= 2 the samples are
    too small for that fit (fixed costs decide their times): the knot table's
    seconds per knot and one real backward stage are measured instead
    (:func:`_measured_stages`). Returns (estimated seconds, how many times
    smaller the larger sample was, its seconds). The samples solve the DP's
    own end only (``candidates=0``): the figure is one backward pass.
    """
    from ..dp.driver import solve

    samples = []
    for f in (2, 3, 4, 6, 8):
        small = coarsened_grid(grid, f)
        try:
            small_needs = estimate(problem, small)
            discretise(problem, small)
        except ProblemError:  # too coarse to be a grid (fewer than 3 steps, a step beyond its range)
            break
        if small_needs.total_seconds <= SAMPLE_SOLVE_SECONDS:
            samples.append((small, small_needs))
        if len(samples) == 2:
            break
    if not samples:
        return None
    solve(problem, samples[0][0], polish=False, candidates=0)  # loads the compiled kernels, warms the caches
    if problem.redundancy.r >= 2:
        # the samples are thousands of times smaller (nodes fall as f^(3r+1)): fixed costs decide their
        # times, and neither a fit nor a ratio to them extrapolates (2-30x too high on planar4). Measure
        # the real grid's own work instead: IK per knot, and one whole stage of the backward pass.
        small, small_needs = samples[0]
        start = time.perf_counter()
        solve(problem, small, polish=False, candidates=0)
        mini = time.perf_counter() - start
        return _measured_stages(problem, grid, small, needs), needs.nodes / max(small_needs.nodes, 1), mini
    measured = []
    for small, small_needs in samples:
        start = time.perf_counter()
        timings = solve(problem, small, polish=False, candidates=0).meta.timings or {}
        measured.append((time.perf_counter() - start, timings, small_needs))
    (mini, t1, n1) = measured[0]
    seconds = t1.get("precompute", 0.0) * needs.knots / max(n1.knots, 1)
    seconds += (t1.get("forward", 0.0) + t1.get("evaluate", 0.0)) * needs.stages / max(n1.stages, 1)
    if len(measured) == 2:
        (_, t2, n2) = measured[1]
        A = np.array([[n1.stages, n1.nodes], [n2.stages, n2.nodes]], dtype=float)
        b = np.array([t1.get("backward", 0.0), t2.get("backward", 0.0)])
        try:
            per_stage, per_node = np.maximum(np.linalg.solve(A, b), 0.0)
        except np.linalg.LinAlgError:
            per_stage, per_node = 0.0, b[0] / max(n1.nodes, 1)
        if per_stage == 0.0 and per_node == 0.0:
            per_node = b[0] / max(n1.nodes, 1)
        seconds += per_stage * needs.stages + per_node * needs.nodes
    else:
        seconds += t1.get("backward", 0.0) * needs.nodes / max(n1.nodes, 1)
    return seconds, needs.nodes / max(n1.nodes, 1), mini


def _measured_stages(problem: Problem, grid, small, needs) -> float:
    """Seconds of an r >= 2 solve on ``grid`` without the polish, from two measurements on this machine.

    The knot table over the real position range with ``small``'s (coarser)
    knots gives the seconds per knot; one real stage of the backward pass
    (its node data interpolated from that table, the backend's kernel on
    every node, all feasible: an upper bound) gives the seconds per stage.
    """
    from ..dp.backend_nd import NDBackend
    from ..dp.stage import build_stage
    from ..dp.table import DynamicsTable

    rmap, task = problem.redundancy, problem.task
    lattice = discretise(problem, grid)
    start = time.perf_counter()
    table = DynamicsTable(rmap, problem.q0, table_bounds(problem, grid), task.duration,
                          small.knot_position_step, small.knot_dt)
    per_knot = (time.perf_counter() - start) / max(table.knot_count, 1)
    backend = NDBackend(problem, lattice)
    start = time.perf_counter()
    nodes = backend.prepare(build_stage(problem, table.nodes(lattice.times[lattice.n_steps // 2], lattice.positions),
                                        lattice.velocities))
    nodes = nodes._replace(ok=np.ones_like(nodes.ok))
    backend.backward(nodes, np.zeros(lattice.shape), False, None)
    per_stage = time.perf_counter() - start
    return per_knot * needs.knots + per_stage * lattice.n_steps


def coarsened_grid(grid, f: float):
    """``grid`` with knots, time and velocity steps x f and position steps x f^2 (see measured_solve_time)."""
    import dataclasses

    joints = {n: dataclasses.replace(g, position=dataclasses.replace(g.position, step=g.position.step * f * f),
                                     velocity=dataclasses.replace(g.velocity, step=g.velocity.step * f))
              for n, g in grid.joints.items()}
    return dataclasses.replace(grid, joints=joints, dt=grid.dt * f, knot_dt=grid.knot_dt * f,
                               knot_position_step=grid.knot_position_step * f)


def held_start_failure(problem: Problem, samples: int = 41) -> str:
    """Where the path fails with the independent joints held at their start ("" if it never does).

    Inverse kinematics along the path, and (with effort limits) every joint's
    torque with the independent joints held still. Not a problem by itself
    (the motion moves the independent joints), but it says when and where the
    start's redundancy choice stops working: what a solve must find around.
    """
    rmap, task = problem.redundancy, problem.task
    times = np.linspace(0.0, task.duration, samples)
    x0 = rmap.independent_coordinates(problem.q0)
    effort, names = problem.robot.effort_limits(), problem.robot.joint_names
    held = "with the independent joint(s) held at their initial value(s)"
    for t, sol in zip(times, rmap.trace(times, np.tile(x0, (samples, 1)), problem.q0)):
        if not sol.ok:
            return (f"{held}, inverse kinematics fails from t = {t:.3g} s ({sol.status}: {sol.reason}); the motion "
                    "must move them there")
        if problem.effort_limits:
            try:
                tau = rmap.dynamics_polynomial(sol.q, t).tau0  # the torques at zero independent rate and acceleration
            except np.linalg.LinAlgError:
                continue
            over = np.flatnonzero(np.abs(tau) > effort)
            if len(over):
                k = int(over[np.argmax(np.abs(tau[over]) / effort[over])])
                return (f"{held}, joint {names[k]!r} needs {tau[k]:.4g} N·m at t = {t:.3g} s, beyond its effort "
                        f"limit {effort[k]:.4g}; the motion must move them to relieve it")
    return ""


def start_effort_problem(problem: Problem) -> str:
    """Why the start state breaks an effort limit whatever the independent acceleration ("" if it does not).

    At t = 0 the arm is at rest at ``q0``; with effort limits each joint's
    torque tau0 + tau_u u must stay within its limit. For r = 1 the allowed
    accelerations u form one interval per joint; when their intersection is
    empty no solve can start (the DP would report the same at once).
    """
    if not problem.effort_limits or problem.redundancy.r != 1:
        return ""
    try:
        poly = problem.redundancy.dynamics_polynomial(problem.q0, 0.0)
    except np.linalg.LinAlgError:
        return ("the dependent joints' Jacobian is singular at the start: no independent motion is defined there; "
                "choose another initial configuration or other independent joints")
    tau0, tau_u = poly.tau0, poly.tau_u[:, 0]
    effort, names = problem.robot.effort_limits(), problem.robot.joint_names
    bounds = []
    for k in range(len(effort)):
        if abs(tau_u[k]) < 1e-12:
            if abs(tau0[k]) > effort[k]:
                return (f"at the start (rest, t = 0) joint {names[k]!r} needs {tau0[k]:.4g} N·m, beyond its effort "
                        f"limit {effort[k]:.4g}, whatever the independent acceleration")
            continue
        bounds.append((k, *sorted(((-effort[k] - tau0[k]) / tau_u[k], (effort[k] - tau0[k]) / tau_u[k]))))
    if not bounds:
        return ""
    low = max(bounds, key=lambda b: b[1])  # the joint that sets the smallest allowed acceleration
    high = min(bounds, key=lambda b: b[2])  # ... and the largest
    if low[1] <= high[2]:
        return ""
    k = int(np.argmax(np.abs(tau0) / effort))
    return (f"at the start (rest, t = 0) no independent acceleration keeps every torque within the effort limits: "
            f"joint {names[low[0]]!r} needs an independent acceleration of at least {low[1]:.4g} and joint "
            f"{names[high[0]]!r} at most {high[2]:.4g} (rad/s^2 or m/s^2); at zero acceleration joint "
            f"{names[k]!r} needs {tau0[k]:.4g} N·m (limit {effort[k]:.4g})")


def lock_suggestion(problem: Problem, samples: int = 21) -> str:
    """For r >= 2: which joints to lock, and which to keep independent, to bring r to 1 ("" for r = 1).

    The locks follow ``jdt init``'s rule: joints that do not move the task
    frame first, then the most distal joints of its chain (they matter least
    to the frame's position). Among the other joints, the independent one is
    the joint whose dependent Jacobian (the m joints left) stays best
    conditioned along the path with the locked and independent joints held
    at their start values: the smallest singular value over ``samples``
    times, by inverse kinematics along the path.
    """
    rmap, task, robot = problem.redundancy, problem.task, problem.robot
    if rmap.r < 2:
        return ""
    locks = robot.lock_order(task.frame)[: rmap.r - 1]
    x0 = robot.coordinates(problem.q0)
    names = robot.joint_names
    times = np.linspace(0.0, task.duration, samples)
    best, best_sigma = None, -np.inf
    for i in range(robot.nv):
        if i in locks:
            continue
        held = [names[k] for k in locks] + [names[i]]
        probe = RedundancyMap(task, held, tolerance=rmap.tolerance, singular_threshold=rmap.singular_threshold)
        values = np.tile(x0[probe.independent_index], (samples, 1))
        sigma = min((s.sigma_min if s.ok else -np.inf for s in probe.trace(times, values, problem.q0)), default=-np.inf)
        if sigma > best_sigma:
            best, best_sigma = i, sigma
    units = ["m" if robot.joint_kinds[k] == "prismatic" else "rad" for k in locks]
    lock_text = ", ".join(f"{names[k]} = {x0[k]:.4g}" for k in locks)
    snippet = f"[robot] locked_joints = {{ {lock_text} }} ({', '.join(sorted(set(units)))})"
    if best is None or not np.isfinite(best_sigma):
        return (f"to bring r to 1, lock {', '.join(names[k] for k in locks)} at their start values ({snippet}); "
                "with those locked, no remaining joint held at its start keeps the path solvable on the initial "
                "branch: choose another start or unlock other joints")
    return (f"to bring r to 1: lock the most distal joints at their start values ({snippet}) and make "
            f"{names[best]!r} independent: with it held, the dependent Jacobian's smallest singular value stays "
            f">= {best_sigma:.3g} along the path, the best of the joints left")


def slow_velocity_steps(lattice, joints) -> list[str]:
    """Warnings for the joints of an r >= 2 lattice whose largest acceleration changes the speed by < a velocity step.

    The r >= 2 DP enumerates accelerations and interpolates its landing
    states: when a_max dt < dw, no control reaches a neighbouring velocity
    node, every landing is a blend of the node's own speed, and the last step
    (which must stop the joint) is feasible only from the slowest nodes.
    """
    if lattice.r < 2:
        return []
    out = []
    for name, accelerations, velocities in zip(joints, lattice.acceleration_axes, lattice.velocity_axes):
        if len(velocities) < 2:
            continue
        reach = max(abs(accelerations[0]), abs(accelerations[-1])) * lattice.dt
        dw = velocities[1] - velocities[0]
        if reach < dw * (1.0 - 1e-9):
            out.append(f"{name}: the largest acceleration changes its speed by {reach:.3g} per time step "
                       f"(a_max dt), less than the velocity step {dw:.3g}: no control reaches a neighbouring "
                       "velocity node, and only the slowest nodes can stop on the last step; use a velocity step "
                       f"<= {reach:.3g}, a larger control range or a longer time step")
    return out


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
    suggestion = lock_suggestion(problem)
    if rmap.r > 2:
        lines.append(f"WARNING: r = {rmap.r} independent joints ({', '.join(rmap.independent_joints)}): the DP's work "
                     "grows with the r-th power of the nodes and controls per joint, and r > 2 is rarely solvable in "
                     f"minutes; lock {rmap.r - 1} of them (locked_joints) or use a larger task (pose instead of "
                     "position) to bring r to 1")
        lines.append(f"  suggestion: {suggestion}")
    try:
        robot.visual_geometry()
    except RobotFileError as exc:
        lines.append(f"WARNING (viewer only; a solve needs no meshes): {exc}")
    held = held_start_failure(problem)
    if held:
        lines.append(f"note: {held}")
    start_problem = start_effort_problem(problem)
    if start_problem:
        lines.append(f"PROBLEM: {start_problem}")
        good = False
    for preset_name in [preset] if preset else problem.presets:
        grid = problem.grid(preset_name)
        needs = estimate(problem, grid, candidate_count(problem, None))
        n_steps, dt = grid.stages(task.duration)
        lines.append(f"grid {preset_name!r}: {needs.stages} stages (dt {dt:.4g} s) x {needs.positions} "
                     f"positions x {needs.velocities} velocities = {needs.nodes:.4g} nodes, "
                     + (f"{needs.controls} controls per node" if needs.controls else "real-valued control")
                     + f"; knots: {needs.knots:.4g}")
        lines.append(f"  needs {needs.describe()}")
        available = available_memory()
        if available is not None and needs.total_memory > available:
            lines.append(f"  PROBLEM: that is more than the {format_bytes(available)} available: `jdt solve` will "
                         "refuse it; use larger steps or narrower ranges")
            good = False
            continue  # nothing below may allocate what this grid would need
        lattice = discretise(problem, grid)  # the grid's own checks (control combinations, steps): ProblemError
        lines += [f"  WARNING: {text}" for text in slow_velocity_steps(lattice, rmap.independent_joints)]
        if problem.terminal_position is not None:
            tol = problem.terminal_window(grid)
            for name, x, axis, d in zip(rmap.independent_joints, np.atleast_1d(problem.terminal_position),
                                        lattice.position_axes, tol):
                if not axis[0] - d <= x <= axis[-1] + d:
                    lines.append(f"  PROBLEM: the terminal position {name} = {x:.4g} is outside the grid's position "
                                 f"range [{axis[0]:.4g}, {axis[-1]:.4g}]: no motion can end there")
                    good = False
        measured = measured_solve_time(problem, grid, needs)
        if measured is not None:
            seconds, factor, mini = measured
            others, seeds = candidate_count(problem, None), len(seed_names(problem, None))
            ends = (f" for the DP's own end (its {others} other ends add about {others + 1} backward passes and "
                    f"{others} polishes, its {seeds} seeds {seeds} polishes; jdt solve --candidates 0 --seeds none "
                    "leaves them out)") if others or seeds else ""
            lines.append(f"  measured on this machine: a solve {factor:.3g}x smaller (same steps per cell) took "
                         f"{mini:.2g} s, so this one takes about {seconds:.3g} s without the polish{ends}")
        else:
            seconds = needs.total_seconds
        if seconds > TIME_BUDGET:
            lines.append(f"  WARNING: the estimated solve time is above {TIME_BUDGET:g} s: use larger steps, "
                         "narrower ranges or fewer independent joints")
            if suggestion and rmap.r == 2:
                lines.append(f"  suggestion: {suggestion}")
        reach, _ = probe_reachability(problem, preset_name)
        frac = float(reach.mean())
        per_time = reach.mean(axis=0)
        lines.append(f"  reachability probe: {frac:.0%} of {reach.size} (q_ind, t) samples solve on the initial "
                     f"branch; per time: " + " ".join(f"{p:.0%}" for p in per_time))
        if frac == 0.0 or np.any(per_time == 0.0):
            lines.append("  PROBLEM: at some time no sampled independent position reaches the path: the task "
                         "leaves the workspace or the grid bounds exclude every solution")
            good = False
        if rmap.r == 1:
            speed, when, resolved = boundary_speed(problem, preset_name)
            if speed > resolved:
                what = "a joint position limit's or the clearance's" if problem.clearance is not None else (
                    "a joint position limit's")
                lines.append(f"  WARNING: {what} boundary in (q_ind, t) "
                             f"moves at up to {speed:.3g} rad/s (t = {when:.3g} s), faster than the grid's position "
                             f"step per time step ({resolved:.3g} rad/s): a corridor along it may be found only "
                             "coarsely or lost, and the DP's own motion may need hard catch-up steps to keep to it "
                             "(meta.guarded_steps); use a smaller time step or a larger position step")
    lines.append("check: OK" if good else "check: problems found (see above)")
    return lines, good
