r"""Global dynamic programming over the independent joints (paper section III, generalised).

:func:`solve` takes a :class:`~jdt_pin.problem.Problem` and a grid preset and
returns a :class:`~jdt_pin.result.Result`. Four phases:

1. **precompute** — inverse kinematics and the exact node dynamics on knots
   (:class:`~jdt_pin.tabulation.DynamicsTable`), interpolated to each stage's
   position nodes;
2. **backward** — for stages N-1 … 0 the cost-to-go of every node
   (:mod:`jdt_pin.dp_kernels`): the minimum over the control grid of the
   stage cost P dt plus the bilinearly interpolated cost-to-go of the landing
   state. Only two stages of values are kept; per node the policy is one
   ``uint16`` control index (the paper keeps 2 bytes per node too);
3. **forward** — from the initial state, at each stage the acceleration is
   the bilinear interpolation of the optimal accelerations of the four
   surrounding nodes (so an off-grid state applies a control consistent with
   its neighbours'), clipped to the bounds at the actual state; the last step
   brings the independent velocity exactly to zero;
4. **evaluate** — the reconstructed motion is re-solved with Pinocchio
   (IK, RNEA): τ, τd, P1, P2 and the objective Σ P dt are *not* read off the
   grid. The DP's own prediction is reported beside it.

Rest at T is reached exactly: the last step's acceleration is a = -w/dt,
checked against every bound, instead of a terminal penalty interpolated
between grid nodes (which would make almost every path look infeasible).
"""

from __future__ import annotations

import itertools
import logging
import resource
import time
from dataclasses import dataclass

import numpy as np

from . import __version__
from . import dp_kernels as K
from .exceptions import JdtPinError
from .problem import Grid, Problem, ProblemError
from .result import Result
from .tabulation import DynamicsTable, NodeDynamics

logger = logging.getLogger(__name__)


@dataclass
class _Discretisation:
    x: np.ndarray  # (n_x,) independent positions
    w: np.ndarray  # (n_w,) independent velocities
    u: np.ndarray  # (n_u,) controls
    n_steps: int
    dt: float
    i0: int
    j0: int

    @property
    def times(self) -> np.ndarray:
        return self.dt * np.arange(self.n_steps + 1)


def _discretise(problem: Problem, grid: Grid) -> _Discretisation:
    rmap = problem.redundancy
    if rmap.r != 1:
        raise ProblemError(
            f"this solver handles one independent joint; the problem has {rmap.r} ({', '.join(rmap.independent_joints)})"
        )
    name = rmap.independent_joints[0]
    g = grid.joints[name]
    x0 = float(rmap.independent_coordinates(problem.q0)[0])
    x = g.position.aligned(anchor=x0)
    w = g.velocity.aligned(anchor=0.0)
    u = g.control.points()
    if len(u) > K.MAX_CONTROLS:
        raise ProblemError(f"{len(u)} controls per node: at most {K.MAX_CONTROLS} are supported; use a larger control step")
    if len(x) < 2 or len(w) < 2:
        raise ProblemError("the position and velocity grids need at least 2 points each")
    n_steps, dt = grid.stages(problem.task.duration)
    i0 = int(np.argmin(np.abs(x - x0)))
    j0 = int(np.argmin(np.abs(w)))
    return _Discretisation(x, w, u, n_steps, dt, i0, j0)


class _Stage:
    """Node arrays of one stage, for the kernels."""

    def __init__(self, problem: Problem, nd: NodeDynamics, w_grid: np.ndarray):
        robot = problem.robot
        ind = int(problem.redundancy.independent_index[0])
        lower, upper = robot.position_limits()
        x_ok = nd.ok & np.all((nd.coords >= lower - 1e-12) & (nd.coords <= upper + 1e-12), axis=1)
        v_limit = robot.velocity_limits()
        v_limit = np.where(v_limit > 0, v_limit, np.inf)
        tau1, tau2, tau_u = nd.tau1[..., 0], nd.tau2[..., 0, 0], nd.tau_u[..., 0]
        self.ok, self.a_lo, self.a_hi = K.node_bounds(
            w_grid, x_ok, nd.v0, nd.v1[..., 0], v_limit, nd.tau0, tau1, tau2, tau_u,
            robot.effort_limits(), bool(problem.effort_limits),
        )
        self.c_ind = K.node_polynomial(
            w_grid, np.ascontiguousarray(nd.tau0[:, ind]), np.ascontiguousarray(tau1[:, ind]), np.ascontiguousarray(tau2[:, ind])
        )
        self.b_ind = np.ascontiguousarray(tau_u[:, ind])
        crit = problem.criterion
        if crit.builtin:
            if crit.target == "tau_d":
                y = (nd.taud0, nd.taud1[..., 0], nd.taud2[..., 0, 0], nd.taud_u[..., 0])
            else:
                y = (nd.tau0, tau1, tau2, tau_u)
            self.p0, self.p1, self.p2 = K.node_quadratics(w_grid, *(np.ascontiguousarray(a) for a in y), crit.weights)
        else:
            self.p0, self.p1, self.p2 = _sampled_quadratics(crit, nd, w_grid)


def _sampled_quadratics(crit, nd: NodeDynamics, w_grid):
    """P(a) of a callable criterion, fitted by a quadratic through a = -1, 0, 1 at each node."""
    W = w_grid[None, :, None]

    def torques(a):
        tau = nd.tau0[:, None] + nd.tau1[:, None, :, 0] * W + nd.tau2[:, None, :, 0, 0] * W**2 + nd.tau_u[:, None, :, 0] * a
        taud = nd.taud0[:, None] + nd.taud1[:, None, :, 0] * W + nd.taud2[:, None, :, 0, 0] * W**2 + nd.taud_u[:, None, :, 0] * a
        return crit.evaluate(tau, taud)

    pm, p0, pp = torques(-1.0), torques(0.0), torques(1.0)
    return p0, 0.5 * (pp - pm), 0.5 * (pp + pm) - p0


def _progress_bar(enabled: bool, total: int, desc: str):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="it", leave=False)


def solve(problem: Problem, preset: str | Grid = "default", progress: bool = False) -> Result:
    """Solve ``problem`` on the grid ``preset``; see the module docstring.

    Never raises for an infeasible problem: the result's status says why.

    Raises:
        ProblemError: Malformed grid (checked before any long work).
    """
    grid = problem.grid(preset)
    preset_name = preset if isinstance(preset, str) else "custom"
    if problem.redundancy.r > 1:
        return _solve_nd(problem, grid, preset_name, progress)
    disc = _discretise(problem, grid)
    timings: dict[str, float] = {}
    rmap, task = problem.redundancy, problem.task

    # 1. precompute -------------------------------------------------------
    start = time.perf_counter()
    bounds = [[disc.x[0], disc.x[-1]]]
    bar = _progress_bar(progress, 1, "IK/dynamics knots")
    last_done = [0]

    def report(done, total):
        if bar is not None:
            bar.total = total
            bar.update(done - last_done[0])
            last_done[0] = done

    table = DynamicsTable(rmap, problem.q0, bounds, task.duration, grid.knot_position_step, grid.knot_dt, report)
    if bar is not None:
        bar.close()
    X = disc.x[:, None]
    timings["precompute"] = time.perf_counter() - start

    # 2. backward ----------------------------------------------------------
    start = time.perf_counter()
    N, dt = disc.n_steps, disc.dt
    times = disc.times
    policy = np.empty((N, len(disc.x), len(disc.w)), dtype=np.uint16)
    torque_control = problem.control_type == "torque"
    u_lo = float(disc.u[0])
    u_step = float(disc.u[1] - disc.u[0]) if len(disc.u) > 1 else 1.0
    final = _Stage(problem, table.nodes(times[N], X), disc.w)
    land_ok = final.ok[:, disc.j0].copy()
    if problem.terminal_position is not None:
        tol = problem.terminal_tolerance or grid.joints[rmap.independent_joints[0]].position.step
        land_ok &= np.abs(disc.x - problem.terminal_position[0]) <= tol + 1e-12
    V_next = np.zeros((len(disc.x), len(disc.w)))
    bar = _progress_bar(progress, N, "backward pass")
    infeasible_stage = None
    transitions = 0
    for k in range(N - 1, -1, -1):
        stage = _Stage(problem, table.nodes(times[k], X), disc.w)
        V_next, policy[k], covered = K.backward_stage(
            disc.x, disc.w, dt, stage.ok, stage.a_lo, stage.a_hi, stage.p0, stage.p1, stage.p2,
            torque_control, stage.c_ind, stage.b_ind, u_lo, u_step, len(disc.u),
            V_next, k == N - 1, land_ok,
        )
        transitions += int(covered)
        if infeasible_stage is None and not np.isfinite(V_next).any():
            infeasible_stage = k
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    timings["backward"] = time.perf_counter() - start
    objective_dp = float(V_next[disc.i0, disc.j0])

    meta = _meta(problem, grid, preset_name, table, objective_dp, policy.nbytes, {
        "n_steps": N, "dt": dt, "n_positions": len(disc.x), "n_velocities": len(disc.w),
        "n_controls": len(disc.u), "nodes": int(N + 1) * len(disc.x) * len(disc.w), "transitions": transitions,
    })
    if not np.isfinite(objective_dp):
        where = (f"no feasible node at stage {infeasible_stage} (t = {times[infeasible_stage]:.4g} s)"
                 if infeasible_stage is not None else "the initial state has no feasible path")
        reason = (f"no motion reaches rest at T = {task.duration:g} s within the bounds: {where}; "
                  "widen the grid bounds or the control range, or check the joint limits")
        meta.update(status="infeasible", reason=reason, objective=float("nan"))
        return _finish(_empty_result(problem), meta, timings)

    # 3. forward -------------------------------------------------------------
    start = time.perf_counter()
    xs, ws, accels = _forward(problem, table, disc, policy, torque_control, u_lo, u_step)
    del policy
    timings["forward"] = time.perf_counter() - start

    # 4. evaluate ------------------------------------------------------------
    start = time.perf_counter()
    result = _evaluate(problem, times, xs, ws, accels, meta)
    timings["evaluate"] = time.perf_counter() - start
    return _finish(result, meta, timings)


def describe(problem: Problem, preset_name: str) -> dict:
    """Metadata naming the problem, its robot (enough to reload it) and its task."""
    robot, task = problem.robot, problem.task
    return {
        "problem": problem.name,
        "problem_file": problem.source,
        "preset": preset_name,
        "robot": {"source": robot.source, "urdf": str(robot.urdf_path), "ee_frame": task.frame,
                  "locked_joints": robot.locked_joints, "gravity": robot.gravity.tolist(),
                  "package_dirs": list(robot.package_dirs)},
        "task": {"kind": task.kind, "frame": task.frame, "duration": task.duration,
                 "waypoints": task.path.positions.tolist(), "scaling": task.path.scaling.name},
    }


def _meta(problem: Problem, grid: Grid, preset_name: str, table: DynamicsTable, objective_dp: float,
          policy_bytes: int, discretisation: dict) -> dict:
    """The result metadata common to every solver path."""
    return {
        **describe(problem, preset_name),
        "grid": grid.to_dict(),
        "discretisation": {**discretisation, "knots": table.knot_count, "feasible_knots": int(table.ok.sum())},
        "criterion": problem.criterion.to_dict(),
        "control_type": problem.control_type,
        "effort_limits": problem.effort_limits,
        "terminal_position": None if problem.terminal_position is None else problem.terminal_position.tolist(),
        "objective_dp": objective_dp,
        "policy_bytes": int(policy_bytes),
        "version": __version__,
    }


def _finish(result: Result, meta: dict, timings: dict) -> Result:
    meta["timings"] = {k: float(v) for k, v in timings.items()}
    meta["peak_rss_bytes"] = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
    result.meta = meta
    return result


def _forward(problem, table, disc, policy, torque_control, u_lo, u_step):
    """Reconstruct (x_k, w_k, a_k) from the initial state with the stored policy."""
    N, dt = disc.n_steps, disc.dt
    times = disc.times
    x_grid, w_grid = disc.x, disc.w
    dx, dw = x_grid[1] - x_grid[0], w_grid[1] - w_grid[0]
    xs = np.empty(N + 1)
    ws = np.empty(N + 1)
    accels = np.zeros(N + 1)
    x, w = float(x_grid[disc.i0]), 0.0
    u_hi = u_lo + (len(disc.u) - 1) * u_step
    for k in range(N):
        xs[k], ws[k] = x, w
        i, fx = _cell(x, x_grid[0], dx, len(x_grid))
        j, fw = _cell(w, w_grid[0], dw, len(w_grid))
        if i < 0 or j < 0:
            raise JdtPinError(f"internal error: forward pass left the grid at stage {k}")
        xq = np.array([[x], [x_grid[i]], [x_grid[min(i + 1, len(x_grid) - 1)]]])
        stage = _Stage(problem, table.nodes(times[k], xq), np.array([w, w_grid[j], w_grid[min(j + 1, len(w_grid) - 1)]]))
        if k == N - 1:
            a = -w / dt
        else:
            total, weight = 0.0, 0.0
            for di, wx in ((0, 1.0 - fx), (1, fx)):
                for dj, wv in ((0, 1.0 - fw), (1, fw)):
                    if wx * wv == 0.0:
                        continue
                    code = policy[k, i + di, j + dj]
                    if code >= K.STOP:
                        continue
                    a_c = K.control_to_accel(int(code), u_lo, u_step, torque_control,
                                             stage.c_ind[1 + di, 1 + dj], stage.b_ind[1 + di])
                    total += wx * wv * a_c
                    weight += wx * wv
            if weight == 0.0:
                raise JdtPinError(f"internal error: no feasible neighbour in the forward pass at stage {k}")
            a = total / weight
            # clip to the bounds at the actual state
            lo = max(stage.a_lo[0, 0], (w_grid[0] - w) / dt)
            hi = min(stage.a_hi[0, 0], (w_grid[-1] - w) / dt)
            if torque_control:
                b, c = stage.b_ind[0], stage.c_ind[0, 0]
                bound = sorted(((u_lo - c) / b, (u_hi - c) / b))
                lo, hi = max(lo, bound[0]), min(hi, bound[1])
            else:
                lo, hi = max(lo, u_lo), min(hi, u_hi)
            if lo <= hi:
                a = min(max(a, lo), hi)
        accels[k] = a
        x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
    xs[N], ws[N] = x, 0.0 if abs(w) < 1e-9 else w
    return xs, ws, accels


def _cell(value, origin, step, n):
    i, f = K._cell.py_func(value, origin, step, n)
    return int(i), float(f)


def _evaluate(problem: Problem, times, xs, ws, accels, meta) -> Result:
    """Pinocchio along the reconstructed motion: IK, velocities, accelerations, torques."""
    rmap, robot = problem.redundancy, problem.robot
    sols = rmap.trace(times, xs, problem.q0, max_jump=0.5)
    bad = [(k, s) for k, s in enumerate(sols) if not s.ok]
    n = len(times)
    Q = np.array([s.q for s in sols])
    V = np.zeros((n, robot.nv))
    A = np.zeros((n, robot.nv))
    for k, (q, t) in enumerate(zip(Q, times)):
        V[k], A[k] = rmap.joint_motion(q, t, ws[k], accels[k])
    status = None
    if bad:
        status = ("ik_failed", f"inverse kinematics failed along the solution at t = {times[bad[0][0]]:.4g} s: "
                               f"{bad[0][1].reason}")
    return motion_result(problem, times, Q, V, A, meta, status)


def motion_result(problem: Problem, times, Q, V, A, meta: dict, status: tuple[str, str] | None = None) -> Result:
    """A :class:`~jdt_pin.result.Result` of a whole-arm motion (q, v, a at ``times``), evaluated with Pinocchio.

    τ, τd and its gravity part come from RNEA; P1, P2 and the problem's
    criterion integrate them (left rectangles, the last row excluded); the
    joint limits are checked. ``status`` (name, reason) overrides ``"ok"``.
    """
    robot, task = problem.robot, problem.task
    terms = robot.disturbance_terms(Q, V, A)
    P1 = np.sum(terms.disturbance**2, axis=1)
    P2 = np.sum(terms.torque**2, axis=1)
    P = problem.criterion.evaluate(terms.torque, terms.disturbance)
    dt = float(times[1] - times[0])
    x_des = np.array([task.desired(t) for t in times])
    x = np.array([task.measure(q) for q in Q])
    task_error = max(float(np.linalg.norm(task.residual(q, t)[0])) for q, t in zip(Q, times))
    violations = _violations(problem, Q, V, terms.torque)
    name, reason = status or ("ok", "")
    if name == "ok" and violations:
        name, reason = "constraint_violation", "; ".join(violations)
    meta.update(
        status=name,
        reason=reason,
        objective=float(np.sum(P[:-1]) * dt),
        integral_P1=float(np.sum(P1[:-1]) * dt),
        integral_P2=float(np.sum(P2[:-1]) * dt),
        max_task_error=task_error,
        gravity_share=float(np.sum(terms.gravity[:-1] ** 2) / max(np.sum(terms.disturbance[:-1] ** 2), 1e-300)),
    )
    return Result(times, Q, V, A, terms.torque, terms.disturbance, P1, P2, x_des, x,
                  robot.joint_names, problem.redundancy.independent_joints, meta, tau_g=terms.gravity)


def _violations(problem, Q, V, tau) -> list[str]:
    robot = problem.robot
    out = []
    lower, upper = robot.position_limits()
    coords = robot.coordinates(Q)
    if np.any(coords < lower - 1e-9) or np.any(coords > upper + 1e-9):
        out.append("joint position limits exceeded")
    vlim = robot.velocity_limits()
    vlim = np.where(vlim > 0, vlim, np.inf)
    if np.any(np.abs(V) > vlim * (1 + 1e-6) + 1e-9):
        out.append("joint velocity limits exceeded")
    if problem.effort_limits and np.any(np.abs(tau) > robot.effort_limits() * (1 + 1e-6) + 1e-9):
        out.append("joint effort limits exceeded")
    return out


def _empty_result(problem: Problem) -> Result:
    robot, m = problem.robot, problem.task.dim
    z = np.zeros((0, robot.nv))
    return Result(np.zeros(0), np.zeros((0, robot.nq)), z, z, z, z, np.zeros(0), np.zeros(0),
                  np.zeros((0, m)), np.zeros((0, m)), robot.joint_names, problem.redundancy.independent_joints, {})


# ---------------------------------------------------------------- r >= 2
def _stage_nd(problem: Problem, nd: NodeDynamics, W: np.ndarray):
    """Flattened node arrays of one stage for :func:`jdt_pin.dp_generic.backward_stage_nd`."""
    robot = problem.robot
    ind = problem.redundancy.independent_index
    n_pos, n_vel, r = nd.ok.shape[0], W.shape[0], W.shape[1]
    lower, upper = robot.position_limits()
    x_ok = nd.ok & np.all((nd.coords >= lower - 1e-12) & (nd.coords <= upper + 1e-12), axis=1)
    vlim = robot.velocity_limits()
    vlim = np.where(vlim > 0, vlim, np.inf)
    vel = nd.v0[:, None] + np.einsum("pnr,vr->pvn", nd.v1, W)
    ok = x_ok[:, None] & np.all(np.abs(vel) <= vlim, axis=2)

    def poly(c0, c1, c2):
        return c0[:, None] + np.einsum("pnr,vr->pvn", c1, W) + np.einsum("pnrs,vr,vs->pvn", c2, W, W)

    tc = poly(nd.tau0, nd.tau1, nd.tau2)
    crit = problem.criterion
    if not crit.builtin:
        raise ProblemError("callable criteria are supported with one independent joint; use a built-in criterion for r >= 2")
    if crit.target == "tau_d":
        c, yu = poly(nd.taud0, nd.taud1, nd.taud2), nd.taud_u
    else:
        c, yu = tc, nd.tau_u
    wts = crit.weights
    p0 = np.sum(wts * c * c, axis=2)
    p1 = 2.0 * np.einsum("pvn,pnr->pvr", wts * c, yu)
    p2 = np.einsum("pnr,pns->prs", wts[None, :, None] * yu, yu)
    p2 = np.broadcast_to(p2[:, None], (n_pos, n_vel, r, r))
    B = nd.tau_u[:, ind, :]
    det = np.linalg.det(B)
    regular = np.abs(det) > 1e-12
    B_inv = np.zeros_like(B)
    B_inv[regular] = np.linalg.inv(B[regular])
    if problem.control_type == "torque":
        ok &= regular[:, None]
    n = n_pos * n_vel
    return dict(
        ok=ok.reshape(n), p0=p0.reshape(n), p1=p1.reshape(n, r), p2=np.ascontiguousarray(p2).reshape(n, r, r),
        c_ind=np.ascontiguousarray(tc[..., ind]).reshape(n, r), B_inv=B_inv, B=np.ascontiguousarray(B),
        tc=tc.reshape(n, -1), tu=np.ascontiguousarray(nd.tau_u), x_ok=x_ok,
    )


def _solve_nd(problem: Problem, grid: Grid, preset_name: str, progress: bool) -> Result:
    from . import dp_generic as G

    rmap, task = problem.redundancy, problem.task
    r = rmap.r
    x0 = rmap.independent_coordinates(problem.q0)
    axes_x = [grid.joints[n].position.aligned(anchor=x) for n, x in zip(rmap.independent_joints, x0)]
    axes_w = [grid.joints[n].velocity.aligned(anchor=0.0) for n in rmap.independent_joints]
    axes_u = [grid.joints[n].control.points() for n in rmap.independent_joints]
    if any(len(a) < 2 for a in axes_x + axes_w):
        raise ProblemError("the position and velocity grids need at least 2 points per joint")
    positions = G.product_points(axes_x)
    velocities = G.product_points(axes_w)
    controls = G.product_points(axes_u)
    if len(controls) > K.MAX_CONTROLS:
        raise ProblemError(f"{len(controls)} control combinations per node: at most {K.MAX_CONTROLS}; use larger control steps")
    n_pos, n_vel = len(positions), len(velocities)
    origins, steps, counts, strides = G.grid_strides(axes_x, axes_w)
    N, dt = grid.stages(task.duration)
    times = dt * np.arange(N + 1)
    i0 = np.ravel_multi_index(tuple(int(np.argmin(np.abs(a - x))) for a, x in zip(axes_x, x0)), [len(a) for a in axes_x])
    j0 = np.ravel_multi_index(tuple(int(np.argmin(np.abs(a))) for a in axes_w), [len(a) for a in axes_w])
    timings = {}
    start = time.perf_counter()
    table = DynamicsTable(rmap, problem.q0, [[a[0], a[-1]] for a in axes_x], task.duration,
                          grid.knot_position_step, grid.knot_dt)
    timings["precompute"] = time.perf_counter() - start

    start = time.perf_counter()
    torque_control = problem.control_type == "torque"
    u_lo = np.array([a[0] for a in axes_u])
    u_hi = np.array([a[-1] for a in axes_u])
    effort = problem.robot.effort_limits()
    final = _stage_nd(problem, table.nodes(times[N], positions), velocities)
    V_next = np.full(n_pos * n_vel, np.inf)
    land = final["x_ok"].copy()
    if problem.terminal_position is not None:
        tol = problem.terminal_tolerance or min(grid.joints[n].position.step for n in rmap.independent_joints)
        land &= np.all(np.abs(positions - problem.terminal_position) <= tol + 1e-12, axis=1)
    V_next.reshape(n_pos, n_vel)[land, j0] = 0.0
    policy = np.empty((N, n_pos * n_vel), dtype=np.uint16)
    stages = {}
    bar = _progress_bar(progress, N, "backward pass")
    for k in range(N - 1, -1, -1):
        st = _stage_nd(problem, table.nodes(times[k], positions), velocities)
        V_next, policy[k] = G.backward_stage_nd(
            positions, velocities, dt, st["ok"], st["p0"], st["p1"], st["p2"], torque_control,
            st["c_ind"], st["B_inv"], st["B"], controls, u_lo, u_hi, st["tc"], st["tu"], effort,
            bool(problem.effort_limits), origins, steps, counts, strides, V_next, k == N - 1,
        )
        stages[k] = st
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    timings["backward"] = time.perf_counter() - start
    objective_dp = float(V_next[i0 * n_vel + j0])
    meta = _meta(problem, grid, preset_name, table, objective_dp, policy.nbytes, {
        "n_steps": N, "dt": dt, "n_positions": n_pos, "n_velocities": n_vel,
        "n_controls": len(controls), "nodes": int(N + 1) * n_pos * n_vel,
    })
    if not np.isfinite(objective_dp):
        meta.update(status="infeasible", objective=float("nan"),
                    reason=f"no motion reaches rest at T = {task.duration:g} s within the bounds; widen the grid "
                           "bounds or the control range, or check the joint limits")
        return _finish(_empty_result(problem), meta, timings)

    # forward: interpolate the corner nodes' optimal accelerations
    start = time.perf_counter()
    xs = np.empty((N + 1, r))
    ws = np.empty((N + 1, r))
    accels = np.zeros((N + 1, r))
    x, w = positions[i0].copy(), np.zeros(r)
    for k in range(N):
        xs[k], ws[k] = x, w
        if k == N - 1:
            a = -w / dt
        else:
            st = stages[k]
            state = np.concatenate([x, w])
            located = [_cell(s, o, h, n) for s, o, h, n in zip(state, origins, steps, counts)]
            total, weight = np.zeros(r), 0.0
            for corner in itertools.product((0, 1), repeat=2 * r):
                wt = np.prod([f if b else 1.0 - f for (i, f), b in zip(located, corner)])
                if wt == 0.0:
                    continue
                flat = sum((i + b) * s for (i, _), b, s in zip(located, corner, strides))
                code = policy[k, flat]
                if code >= K.STOP:
                    continue
                u = controls[code]
                p = flat // n_vel
                a_c = st["B_inv"][p] @ (u - st["c_ind"][flat]) if torque_control else u
                total += wt * a_c
                weight += wt
            if weight == 0.0:
                raise JdtPinError(f"internal error: no feasible neighbour in the forward pass at stage {k}")
            a = total / weight
            w_lo, w_hi = np.array([g[0] for g in axes_w]), np.array([g[-1] for g in axes_w])
            a = np.clip(a, (w_lo - w) / dt, (w_hi - w) / dt)
            if not torque_control:
                a = np.clip(a, u_lo, u_hi)
        accels[k] = a
        x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
    xs[N], ws[N] = x, np.where(np.abs(w) < 1e-9, 0.0, w)
    del policy, stages
    timings["forward"] = time.perf_counter() - start
    start = time.perf_counter()
    result = _evaluate(problem, times, xs, ws, accels, meta)
    timings["evaluate"] = time.perf_counter() - start
    return _finish(result, meta, timings)
