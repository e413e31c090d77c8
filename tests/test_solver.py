"""The DP solver: brute force on a tiny lattice, kernel equivalence, tracking, infeasibility."""

from __future__ import annotations

import itertools
import numpy as np
import pytest
from conftest import ROOT

from jdt_pin import dp_kernels as K
from jdt_pin.problem import build_problem
from jdt_pin.problem_file import load_problem, problem_from_dict, tomllib
from jdt_pin.solver import _discretise, solve
from jdt_pin.tabulation import DynamicsTable

PLANAR3_TOML = ROOT / "robots" / "planar3.toml"


def planar3_spec(**grid):
    spec = tomllib.loads(PLANAR3_TOML.read_text())
    spec["grid"] = {"test": grid} if grid else spec["grid"]
    return spec


def coarse_grid(dt=0.0505, dx=0.02, dw=0.1, du=0.5, control=(-10.0, 10.0)):
    return {"dt": dt, "joint3": {"position": [-1.5707963, 1.5707963, dx], "velocity": [-3.14159, 3.14159, dw],
                                 "control": [control[0], control[1], du]}}


@pytest.fixture(scope="module")
def coarse_problem():
    return problem_from_dict(planar3_spec(**coarse_grid()), base_dir=ROOT / "robots")


# ------------------------------------------------------------------ brute force
def _lattice_problem(paper):
    """Acceleration control on a lattice: every transition lands exactly on a node."""
    task, rmap, q0 = paper
    n_steps = 4
    dt = task.duration / n_steps
    dw = 0.5
    da = dw / dt
    dx = dw * dt / 2.0
    x0 = q0[2]
    grid = {"dt": dt, "joint3": {"position": [x0 - 10 * dx, x0 + 10 * dx, dx], "velocity": [-2.0, 2.0, dw],
                                 "control": [-3 * da, 3 * da, da]}}
    return build_problem(task, ["joint3"], q0, criterion="disturbance", control_type="acceleration",
                         grids={"lattice": grid})


def _brute_force(problem):
    grid = problem.grid("lattice")
    disc = _discretise(problem, grid)
    table = DynamicsTable(problem.redundancy, problem.q0, [[disc.x[0], disc.x[-1]]], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    robot = problem.robot
    lower, upper = robot.position_limits()
    vlim = robot.velocity_limits()
    times = disc.times
    dt = disc.dt

    def node_cost(k, x, w, a):
        nd = table.nodes(times[k], np.array([[x]]))
        if not nd.ok[0] or np.any(nd.coords[0] < lower) or np.any(nd.coords[0] > upper):
            return None
        if np.any(np.abs(nd.v0[0] + nd.v1[0, :, 0] * w) > vlim):
            return None
        taud = nd.taud0[0] + nd.taud1[0, :, 0] * w + nd.taud2[0, :, 0, 0] * w * w + nd.taud_u[0, :, 0] * a
        return float(np.sum(taud**2)) * dt

    def on_grid(v, g):
        return g[0] - 1e-9 <= v <= g[-1] + 1e-9

    best, best_seq = np.inf, None
    for seq in itertools.product(disc.u, repeat=disc.n_steps - 1):
        x, w, total = disc.x[disc.i0], 0.0, 0.0
        for k in range(disc.n_steps):
            a = seq[k] if k < disc.n_steps - 1 else -w / dt
            if not disc.u[0] - 1e-9 <= a <= disc.u[-1] + 1e-9:
                total = np.inf
                break
            cost = node_cost(k, x, w, a)
            if cost is None:
                total = np.inf
                break
            total += cost
            x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
            if not (on_grid(x, disc.x) and on_grid(w, disc.w)):
                total = np.inf
                break
        if total < np.inf:
            end = table.nodes(times[-1], np.array([[x]]))
            if not end.ok[0]:
                total = np.inf
        if total < best:
            best, best_seq = total, seq
    return best, best_seq


def test_dp_equals_brute_force_on_a_lattice(paper):
    problem = _lattice_problem(paper)
    brute, seq = _brute_force(problem)
    assert np.isfinite(brute)
    result = solve(problem, "lattice")
    assert result.ok, result.meta["reason"]
    assert result.meta["objective_dp"] == pytest.approx(brute, rel=1e-9)
    # the forward pass follows the optimal sequence exactly (every state is a node)
    np.testing.assert_allclose(result.qdd[:-2, 2], seq, atol=1e-9)
    # Pinocchio re-evaluation agrees with the (interpolated-dynamics) prediction
    assert result.objective == pytest.approx(result.meta["objective_dp"], rel=1e-4)


def test_fast_kernel_equals_enumeration_on_random_stages():
    rng = np.random.default_rng(7)
    n_x, n_w = 37, 23
    x = np.linspace(-1.0, 1.0, n_x)
    w = np.linspace(-2.0, 2.0, n_w)
    for torque in (True, False):
        for trial in range(4):
            V_next = rng.uniform(0, 50, (n_x, n_w)) + 30 * (x[:, None] - 0.2) ** 2
            V_next[rng.random((n_x, n_w)) < 0.08] = np.inf
            ok = rng.random((n_x, n_w)) > 0.05
            a_lo = np.where(rng.random((n_x, n_w)) < 0.3, rng.uniform(-40, 0, (n_x, n_w)), -np.inf)
            a_hi = np.where(rng.random((n_x, n_w)) < 0.3, rng.uniform(0, 40, (n_x, n_w)), np.inf)
            p0, p1, p2 = rng.uniform(0, 10, (n_x, n_w)), rng.uniform(-5, 5, (n_x, n_w)), rng.uniform(0, 0.2, (n_x, n_w))
            c_ind = rng.uniform(-3, 3, (n_x, n_w))
            b_ind = rng.choice([-1, 1], n_x) * rng.uniform(0.02, 1.0, n_x)
            args = (x, w, 0.02 + 0.01 * trial, ok, a_lo, a_hi, p0, p1, p2, torque, c_ind, b_ind,
                    -10.0 if torque else -60.0, 0.2 if torque else 1.3, 101, V_next, False, np.ones(n_x, bool))
            V_fast, pol_fast, _ = K.backward_stage(*args)
            V_ref, pol_ref = K.backward_stage_reference(*args)
            np.testing.assert_array_equal(np.isfinite(V_fast), np.isfinite(V_ref))
            fin = np.isfinite(V_ref)
            np.testing.assert_allclose(V_fast[fin], V_ref[fin], rtol=1e-10, atol=1e-9)
            assert np.mean(pol_fast[fin] == pol_ref[fin]) > 0.99  # ties may pick another index


# --------------------------------------------------------------- full solves
@pytest.fixture(scope="module")
def coarse_result(coarse_problem):
    return solve(coarse_problem, "test")


def test_solution_tracks_the_task_and_rests_at_both_ends(coarse_result, coarse_problem):
    r = coarse_result
    assert r.ok, r.meta["reason"]
    np.testing.assert_allclose(r.x, r.x_des, atol=1e-6)
    np.testing.assert_allclose(r.q[0], coarse_problem.q0, atol=1e-9)
    np.testing.assert_allclose(r.qd[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(r.qd[-1], 0.0, atol=1e-9)
    # the control stayed within its bounds (torque of the independent joint, last row excluded)
    assert np.all(np.abs(r.tau[:-1, 2]) <= 10.0 + 1e-6)
    # the reported objective is the Pinocchio re-evaluation; the DP's prediction is close
    assert r.objective == pytest.approx(np.sum(r.P1[:-1]) * (r.t[1] - r.t[0]))
    assert abs(r.objective - r.meta["objective_dp"]) / r.objective < 0.1


def test_disturbance_optimum_beats_holding_joint3_still(coarse_result, paper):
    """A feasible alternative (joint 3 fixed) must not have a lower P1 integral than the optimum."""
    task, rmap, q0 = paper
    times = coarse_result.t
    sols = rmap.trace(times, np.full(len(times), q0[2]), q0)
    motion = [rmap.joint_motion(s.q, t, 0.0, 0.0) for s, t in zip(sols, times)]
    Q = np.array([s.q for s in sols])
    taud = rmap.robot.disturbance_torque(Q, np.array([m[0] for m in motion]), np.array([m[1] for m in motion]))
    fixed = np.sum(np.sum(taud**2, axis=1)[:-1]) * (times[1] - times[0])
    assert coarse_result.objective < fixed


def test_callable_criterion_matches_builtin(coarse_problem, coarse_result):
    custom = coarse_problem.with_criterion(lambda tau, tau_d: np.sum(tau_d**2, axis=-1))
    result = solve(custom, "test")
    assert result.ok
    assert result.objective == pytest.approx(coarse_result.objective, rel=1e-9)


def test_infeasible_problem_is_a_status(coarse_problem):
    spec = planar3_spec(**coarse_grid(control=(-0.05, 0.05), du=0.01))
    problem = problem_from_dict(spec, base_dir=ROOT / "robots")
    result = solve(problem, "test")
    assert result.status == "infeasible"
    assert "no motion reaches rest" in result.meta["reason"]
    assert len(result.t) == 0


def test_fixed_terminal_position(coarse_problem, coarse_result):
    free_end = coarse_result.q[-1, 2]
    target = free_end + 0.3
    spec = planar3_spec(**coarse_grid())
    spec["optimisation"]["terminal_position"] = target
    spec["optimisation"]["terminal_tolerance"] = 0.03
    result = solve(problem_from_dict(spec, base_dir=ROOT / "robots"), "test")
    assert result.ok
    assert abs(result.q[-1, 2] - target) <= 0.03 + 1e-6
    assert result.objective >= coarse_result.objective - 1e-9 * coarse_result.objective
    from jdt_pin.refine import refine

    refined = refine(problem_from_dict(spec, base_dir=ROOT / "robots"), result, "test")
    assert refined.ok and abs(refined.q[-1, 2] - target) <= 0.03 + 1e-6


def test_torque_criterion_differs(coarse_problem, coarse_result):
    result = solve(coarse_problem.with_criterion("torque"), "test")
    assert result.ok
    dt = result.t[1] - result.t[0]
    # each solution is best at its own criterion (up to the grid's resolution)
    assert np.sum(result.P2[:-1]) * dt < np.sum(coarse_result.P2[:-1]) * dt
    assert np.sum(coarse_result.P1[:-1]) * dt < np.sum(result.P1[:-1]) * dt


def test_paper_problem_file_loads():
    problem = load_problem(PLANAR3_TOML)
    assert set(problem.grids) == {"default", "paper"}
    assert problem.grids["paper"].joints["joint3"].position.step == 0.00021
    assert problem.redundancy.independent_joints == ("joint3",)
    np.testing.assert_allclose(problem.task.desired(0.0), [1.9428203230, 0.8330127019], atol=1e-9)


# ------------------------------------------------------------------- r = 2
def _planar4_lattice():
    problem = load_problem(ROOT / "robots" / "planar4.toml")
    n_steps, dw = 3, 0.5
    dt = problem.task.duration / n_steps
    da, dx = dw / dt, dw * dt / 2.0
    x0 = problem.redundancy.independent_coordinates(problem.q0)
    joints = {
        name: {"position": [x - 4 * dx, x + 4 * dx, dx], "velocity": [-1.0, 1.0, dw], "control": [-da, da, da]}
        for name, x in zip(problem.redundancy.independent_joints, x0)
    }
    grid = {"dt": dt, "knot_position_step": 0.1, "knot_dt": 0.05, **joints}
    return build_problem(problem.task, problem.redundancy.independent_joints, problem.q0,
                         control_type="acceleration", grids={"lattice": grid})


def test_r2_dp_equals_brute_force_on_a_lattice():
    problem = _planar4_lattice()
    grid = problem.grid("lattice")
    rmap = problem.redundancy
    names = rmap.independent_joints
    axes_x = [grid.joints[n].position.aligned(anchor=x) for n, x in zip(names, rmap.independent_coordinates(problem.q0))]
    axes_w = [grid.joints[n].velocity.aligned(anchor=0.0) for n in names]
    controls = list(itertools.product(*[grid.joints[n].control.points() for n in names]))
    n_steps, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(n_steps + 1)
    table = DynamicsTable(rmap, problem.q0, [[a[0], a[-1]] for a in axes_x], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    robot = problem.robot
    lower, upper = robot.position_limits()

    def inside(v, axes):
        return all(a[0] - 1e-9 <= c <= a[-1] + 1e-9 for c, a in zip(v, axes))

    def node_cost(k, x, w, a):
        nd = table.nodes(times[k], x[None])
        if not nd.ok[0] or np.any(nd.coords[0] < lower) or np.any(nd.coords[0] > upper):
            return None
        if np.any(np.abs(nd.v0[0] + nd.v1[0] @ w) > robot.velocity_limits()):
            return None
        taud = nd.taud0[0] + nd.taud1[0] @ w + np.einsum("nrs,r,s->n", nd.taud2[0], w, w) + nd.taud_u[0] @ a
        return float(np.sum(taud**2)) * dt

    x_start = np.array([a[int(np.argmin(np.abs(a - x)))] for a, x in zip(axes_x, rmap.independent_coordinates(problem.q0))])
    best = np.inf
    for seq in itertools.product(controls, repeat=n_steps - 1):
        x, w, total = x_start.copy(), np.zeros(2), 0.0
        for k in range(n_steps):
            a = np.array(seq[k]) if k < n_steps - 1 else -w / dt
            cost = node_cost(k, x, w, a)
            if cost is None or (k == n_steps - 1 and np.any(np.abs(a) > controls[-1][0] + 1e-9)):
                total = np.inf
                break
            total += cost
            x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
            if not (inside(x, axes_x) and inside(w, axes_w)):
                total = np.inf
                break
        if total < np.inf and not table.nodes(times[-1], x[None]).ok[0]:
            total = np.inf
        best = min(best, total)
    assert np.isfinite(best)
    result = solve(problem, "lattice")
    assert result.ok, result.meta.get("reason")
    assert result.meta["objective_dp"] == pytest.approx(best, rel=1e-9)
    np.testing.assert_allclose(result.x, result.x_des, atol=1e-6)
    np.testing.assert_allclose(result.qd[-1], 0.0, atol=1e-9)
    assert result.objective == pytest.approx(best, rel=1e-3)


def test_r2_coarse_solve_of_planar4():
    problem = load_problem(ROOT / "robots" / "planar4.toml")
    result = solve(problem, "coarse")
    assert result.ok
    np.testing.assert_allclose(result.x, result.x_des, atol=1e-6)
    assert result.independent_joints == ("joint3", "joint4")
