r"""Local polish of a DP solution on the same discretised problem (any number r of independent joints).

The DP is global but its value function lives on a grid; :func:`polish`
finishes the job locally, on *exactly* the problem the result reports:

* variables: the independent accelerations a_k (r each), constant on the
  DP's sample intervals [t_k, t_k+1), k = 0 … N-1; the independent state
  follows by exact double integration from the initial state at rest,
  x_k+1 = x_k + w_k dt + a_k dt²/2, w_k+1 = w_k + a_k dt;
* objective: the evaluator's Σ_{k<N} P(x_k, w_k, a_k, t_k) dt (left
  rectangles, :func:`~jdt_pin.results.evaluate_motion`);
* constraints, at every sample: rest at T (w_N = 0), the terminal position
  if the problem fixes one (within its tolerance), every joint's position
  limits and speed limits, the control bounds (the independent torque or
  acceleration, k < N), the effort limits when enforced (also the holding
  torque at rest), and the independent coordinates within the grid's
  position range (the extent of the knot table); each with a small margin
  inside the evaluator's tolerance.

P and the constraint functions come from the DP's knot table (exact node
polynomials, cubic interpolation in x and t): exact in w and a, their
x-derivatives by central differences of the interpolant. The problem is
solved by SciPy's SLSQP (an SQP method) with these exact first derivatives;
only constraint rows that come near their bounds are passed to it (a working
set, grown and re-solved when a row outside it is violated). The end point's
first-order (KKT) residual — the gradient minus its best combination of
active constraint gradients with multipliers of the right sign, relative to
the gradient — is reported. The polished motion is re-evaluated with
Pinocchio like every result; if it is not better than the DP's motion, or
breaks a constraint, the DP's result is returned unchanged with the reason in
its metadata.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import lsq_linear, minimize

from ..errors import ArgumentError, ResultError
from ..problem.problem import Problem
from ..results.evaluate import evaluate_motion
from ..results.meta import Polish, Status
from ..results.result import Result
from .table import DynamicsTable

#: Central-difference steps in the independent position [rad or m] and velocity [rad/s or m/s].
STEP_X, STEP_W = 1e-6, 1e-6
#: Constraint rows whose scaled slack is below this enter the working set.
NEAR = 0.3
#: Margin kept inside every bound, as a fraction of the row's scale (the evaluator allows ~1e-9..1e-6).
MARGIN = 1e-7
#: Slack (scaled) below which a row counts as active in the KKT check.
ACTIVE = 1e-5


class _Model:
    """The discretised problem of :mod:`jdt_pin.dp.polish`: objective, constraints and their derivatives."""

    def __init__(self, problem: Problem, table: DynamicsTable, times: np.ndarray, x0: np.ndarray,
                 x_range: np.ndarray, control_range: np.ndarray):
        robot = problem.robot
        self.problem, self.table = problem, table
        self.times = times
        self.N = len(times) - 1
        self.dt = float(times[1] - times[0])
        self.r = table.r
        self.x0 = x0
        self.ind = np.asarray(problem.redundancy.independent_index)
        N, dt = self.N, self.dt
        k = np.arange(N + 1)[:, None]
        j = np.arange(N)[None, :]
        # x_k = x_0 + sum_j Lx[k, j] a_j, w_k = sum_j Lw[k, j] a_j (per independent joint)
        self.Lx = np.where(j < k, dt * dt * (k - j - 0.5), 0.0)
        self.Lw = np.where(j < k, dt, 0.0)
        lower, upper = robot.position_limits()
        self.q_lower, self.q_upper = lower, upper
        self.q_finite = np.isfinite(lower) & np.isfinite(upper)
        self.vlim = robot.velocity_limits()
        self.v_finite = np.isfinite(self.vlim)
        self.effort = robot.effort_limits() if problem.effort_limits else None
        self.x_range = x_range  # (r, 2)
        self.control_range = control_range  # (r, 2)
        self.torque_control = problem.control_type == "torque"
        self.terminal = problem.terminal_position
        self.terminal_tol = None
        span = np.where(self.q_finite, upper - lower, 1.0)
        self.row_scale = self._rows(span, np.where(self.v_finite, self.vlim, 1.0))

    # ------------------------------------------------------------ states
    def states(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x, w (N + 1, r) of accelerations ``a`` (N, r)."""
        return self.x0 + self.Lx @ a, self.Lw @ a

    # -------------------------------------------------- per-sample values
    def _rows(self, q_scale, v_scale):
        """Scale of every per-sample constraint row (its natural unit), in the order of :meth:`_values`."""
        parts = [np.tile(q_scale, 2), np.tile(v_scale, 2)]
        parts.append(np.repeat(self.control_range[:, 1] - self.control_range[:, 0], 2))
        if self.effort is not None:
            parts.append(np.tile(self.effort, 2))
        parts.append(np.repeat(self.x_range[:, 1] - self.x_range[:, 0], 2))
        return np.concatenate(parts)

    def _values(self, nodes, x, w, a):
        """P (n,) and the constraint rows G (n, m) (>= 0 when met) at samples with data ``nodes``."""
        poly = nodes.poly
        tau = poly.torque(w, a)
        taud = poly.disturbance(w, a)
        P = self.problem.criterion.evaluate(tau, taud)
        q = nodes.coords
        v = poly.velocity(w)
        rows = [q - self.q_lower, self.q_upper - q, self.vlim - v, self.vlim + v]
        u = tau[:, self.ind] if self.torque_control else a
        lo, hi = self.control_range[:, 0], self.control_range[:, 1]
        rows.append(np.stack([u - lo, hi - u], axis=-1).reshape(len(x), -1))
        if self.effort is not None:
            rows += [self.effort - tau, self.effort + tau]
        xl, xh = self.x_range[:, 0], self.x_range[:, 1]
        rows.append(np.stack([x - xl, xh - x], axis=-1).reshape(len(x), -1))
        G = np.concatenate(rows, axis=1)
        return P, np.where(np.isfinite(G), G, 1e6) / self.row_scale

    def evaluate(self, a: np.ndarray, derivatives: bool = True):
        """Objective, constraint rows (N + 1, m) and, with ``derivatives``, their gradients in a.

        Returns (J, G, dJ (N, r), dG (N + 1, m, N, r), ok) with ``ok`` (N + 1,) the
        knot table's IK feasibility.
        """
        r, N, dt = self.r, self.N, self.dt
        x, w = self.states(a)
        a_full = np.vstack([a, np.zeros((1, r))])  # the last row is at rest (its torque is the holding torque)
        nodes = self.table.points(self.times, x)
        P, G = self._values(nodes, x, w, a_full)
        control = slice(4 * len(self.vlim), 4 * len(self.vlim) + 2 * r)
        G[N, control] = 1e6  # no control bound at rest (the row after the last step)
        J = float(np.sum(P[:N]) * dt)
        if not derivatives:
            return J, G, None, None, nodes.ok
        dP = np.zeros((N + 1, 3, r))  # d/dx, d/dw, d/da per sample
        dG = np.zeros((N + 1, G.shape[1], 3, r))
        for d in range(r):
            e = np.zeros(r)
            e[d] = 1.0
            for kind, h in ((0, STEP_X), (1, STEP_W), (2, 1.0)):
                shifted = []
                for sign in (1.0, -1.0):
                    xs, ws, us = x, w, a_full
                    if kind == 0:
                        xs = x + sign * h * e
                        nd = self.table.points(self.times, xs)
                    else:
                        nd = nodes
                        if kind == 1:
                            ws = w + sign * h * e
                        else:
                            us = a_full + sign * h * e
                    shifted.append(self._values(nd, xs, ws, us))
                (Pp, Gp), (Pm, Gm) = shifted
                Gp[N, control] = Gm[N, control] = 1e6
                dP[:, kind, d] = (Pp - Pm) / (2 * h)
                dG[:, :, kind, d] = (Gp - Gm) / (2 * h)
        dP[N, 2] = 0.0  # the rest row's acceleration is not a variable
        dG[N, :, 2] = 0.0
        # chain rule: x_k and w_k depend on a_j (j < k) through Lx, Lw; a_k is variable k
        dJ = dt * (self.Lx[:N].T @ dP[:N, 0] + self.Lw[:N].T @ dP[:N, 1] + dP[:N, 2])  # P_N is not summed
        dGa = (dG[..., 0, :][:, :, None, :] * self.Lx[:, None, :, None]
               + dG[..., 1, :][:, :, None, :] * self.Lw[:, None, :, None])
        diag = np.arange(N)
        dGa[diag, :, diag, :] += dG[:N, :, 2, :]
        return J, G, dJ, dGa, nodes.ok


def polish(problem: Problem, result: Result, preset: str = "default", table: DynamicsTable | None = None,
           maxiter: int = 300) -> Result:
    """Polish ``result`` (a DP solution of ``problem`` on grid ``preset``) locally; see the module docstring.

    Args:
        problem: The problem ``result`` solves.
        result: A DP result with status ok (its samples are the polish's).
        preset: The grid preset whose position range and knot table are used.
        table: The DP's knot table of that preset (built here when None).
        maxiter: SLSQP iterations per working-set round.

    Returns:
        The polished result (re-evaluated with Pinocchio; ``meta.polish`` holds
        the before/after objectives, the optimiser's report, the KKT residual
        and the time [s]), or ``result`` itself with ``meta.polish`` saying why
        the polish was not taken.
    """
    if not result.ok:
        raise ResultError(f"cannot polish a result with status {result.status}")
    if len(result.t) < 3:
        raise ArgumentError(f"a result with {len(result.t)} samples is too short to polish")
    start = time.perf_counter()
    rmap, task = problem.redundancy, problem.task
    grid = problem.grid(preset)
    joints = [grid.joints[n] for n in rmap.independent_joints]
    x_range = np.array([[g.position.lower, g.position.upper] for g in joints])
    control_range = np.array([[g.control.lower, g.control.upper] for g in joints])
    if table is None:
        table = DynamicsTable(rmap, problem.q0, x_range.tolist(), task.duration, grid.knot_position_step,
                              grid.knot_dt)
    ind = np.asarray(rmap.independent_index)
    times = result.t
    model = _Model(problem, table, times, problem.robot.coordinates(result.q)[0, ind], x_range, control_range)
    N, r, dt = model.N, model.r, model.dt
    a0 = np.array(result.qdd[:N][:, ind], dtype=float)
    # equality rows: rest at T; inequality rows: terminal position, then the per-sample rows of the working set
    eq_A = np.kron(model.Lw[N][None, :], np.eye(r)).reshape(r, N, r)
    terminal = problem.terminal_position
    tol = problem.terminal_tolerance or min(g.position.step for g in joints)
    J0, G0, *_ = model.evaluate(a0, derivatives=False)
    scale = max(abs(J0), 1e-12)
    working = np.zeros(G0.shape, dtype=bool)
    cache: dict = {}

    def full(v):
        key = v.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = model.evaluate(v.reshape(N, r))
        return cache[key]

    def objective(v):
        J, _, dJ, _, _ = full(v)
        return J / scale, dJ.ravel() / scale

    def ineq(v):
        _, G, _, _, _ = full(v)
        rows = [G[working] - MARGIN]
        if terminal is not None:
            xN = model.states(v.reshape(N, r))[0][N]
            rows.append(np.concatenate([tol - (xN - terminal), tol + (xN - terminal)]))
        return np.concatenate(rows)

    def ineq_jac(v):
        _, _, _, dG, _ = full(v)
        rows = [dG[working].reshape(-1, N * r)]
        if terminal is not None:
            Jx = np.kron(model.Lx[N][None, :], np.eye(r))  # (r, N r)
            rows.append(np.vstack([-Jx, Jx]))
        return np.vstack(rows)

    constraints = [{"type": "eq", "fun": lambda v: eq_A.reshape(r, -1) @ v,
                    "jac": lambda v: eq_A.reshape(r, -1)},
                   {"type": "ineq", "fun": ineq, "jac": ineq_jac}]
    v = a0.ravel().copy()
    rounds, iterations, message, success = 0, 0, "", False
    for rounds in range(1, 6):  # noqa: B007 (rounds is reported)
        _, G, *_ = model.evaluate(v.reshape(N, r), derivatives=False)
        working |= G < NEAR
        res = minimize(objective, v, jac=True, method="SLSQP", constraints=constraints,
                       options={"maxiter": maxiter, "ftol": 1e-12})
        iterations += int(res.nit)
        message, success = str(res.message), bool(res.success)
        v = res.x
        _, G, *_ = model.evaluate(v.reshape(N, r), derivatives=False)
        if not np.any(G[~working] < 0.0):
            break
    a = v.reshape(N, r)
    J, G, dJ, dG, ok = model.evaluate(a)
    kkt = _kkt_residual(dJ.ravel(), dG, G, eq_A.reshape(r, -1), model, terminal, tol, a)
    x, w = model.states(a)
    w[N] = 0.0
    accels = np.vstack([a, np.zeros((1, r))])
    optimizer = {"success": success, "message": message, "iterations": iterations, "rounds": rounds,
                 "working_rows": int(working.sum()), "kkt_residual": kkt, "objective_model": J,
                 "objective_model_before": J0}
    polished = None
    reason = ""
    if not ok.all():
        reason = "the polished motion leaves the knot table's feasible region (inverse kinematics)"
    else:
        meta = result.meta.updated(preset=f"{result.meta.preset}+polished", continuous=None, torque_jumps=None)
        polished = evaluate_motion(problem, times, x, w, accels, meta)
        if not polished.ok:
            reason = f"the polished motion is not valid ({polished.status}: {polished.reason})"
        elif polished.objective > result.objective:
            reason = (f"the polished objective {polished.objective:.6g} is above the DP's {result.objective:.6g}")
    elapsed = time.perf_counter() - start
    info = Polish(objective_before=result.objective,
                  objective_after=polished.objective if polished is not None else float("nan"),
                  accepted=not reason, reason=reason, optimizer=optimizer, time=elapsed)
    timings = dict(result.meta.timings or {})
    timings["polish"] = elapsed
    if reason:
        return result.with_meta(polish=info, timings=timings)
    return polished.with_meta(polish=info, timings=timings, status=Status.OK)


def _kkt_residual(grad, dG, G, eq, model, terminal, tol, a) -> float:
    """‖∇J − Aᵀλ − Eᵀμ‖ / ‖∇J‖ over the active rows A (λ >= 0) and the equalities E (μ free)."""
    N, r = a.shape
    active = G < ACTIVE
    rows = [dG[active].reshape(-1, N * r)]
    if terminal is not None:
        xN = model.states(a)[0][N]
        Jx = np.kron(model.Lx[N][None, :], np.eye(r))
        for sign, slack in ((-1.0, tol - (xN - terminal)), (1.0, tol + (xN - terminal))):
            rows.append((sign * Jx)[slack < ACTIVE * max(tol, 1e-12) * 10])
    A = np.vstack(rows)
    M = np.vstack([A, eq]).T  # (n, m_active + r)
    n_ineq = A.shape[0]
    if M.shape[1] == 0:
        return float(np.linalg.norm(grad) / max(np.linalg.norm(grad), 1e-300))
    lower = np.concatenate([np.zeros(n_ineq), np.full(eq.shape[0], -np.inf)])
    fit = lsq_linear(M, grad, bounds=(lower, np.full(M.shape[1], np.inf)))
    return float(np.linalg.norm(M @ fit.x - grad) / max(np.linalg.norm(grad), 1e-300))
