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
  torque at rest), the clearance of every pair the problem names (distance
  minus margin >= 0, also at every interval's midpoint), P <= the problem's ``peak_bound`` (k < N) when it has
  one, and the independent coordinates within the grid's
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
the gradient — is reported. Where the knot table's objective at its optimum
differs from the exact one by more than :data:`EXACT_MODEL_ERROR`, or the
exact model's first-order residual there exceeds :data:`EXACT_KKT` (its
interpolation error moves the optimum, e.g. next to a singularity, or makes
a stationary point of its own), the polish goes on from there on exact node data
(:class:`~jdt_pin.dp.exact.ExactNodes`: inverse kinematics and node
polynomials solved at the points themselves); so it does from the start
where the DP's motion lies outside the region the table's centred stencils
cover (the table phase's model is not defined there). From a start the
evaluator rejects (a fallback seed, a motion past a bound), a table phase
whose SQP broke down (SLSQP failed, or a round diverged) ends the polish
(``exact_left_out`` in the report). The motion is kept
where the table is feasible by per-axis corridors (:func:`_corridor`; on
exact node data widened as far as exact inverse kinematics solves); for
r >= 2 the box they span can hold infeasible corners, so a run that ends
outside the feasible region is backtracked along its segment from its start
(:func:`_backtrack`) and polished again from there (``restored`` in the
report counts these). The polished motion is re-evaluated with
Pinocchio like every result — the evaluator, which traces inverse kinematics
along the motion itself, decides even where the run's last evaluation flagged
points its node data did not solve (``points_outside`` in the report: e.g.
difference stencils past the feasible region's edge); if it is not better than
the DP's motion, or breaks a constraint, the DP's result is returned unchanged
with the reason in its metadata. Given the optima of earlier polishes of the
same problem (``basins``: the DP's other ends, the seeds), a run stops once it
comes within the corridors' resolution of one of them, unless its objective is
already below that optimum's: it would end there.
"""

from __future__ import annotations

import copy
import math
import time
from typing import NamedTuple

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from scipy.optimize import lsq_linear, minimize

from .. import interrupts
from ..errors import ArgumentError, ResultError, format_choices
from ..model.dynamics import serial_blas
from ..problem.grid import Grid
from ..problem.problem import Problem
from ..results.evaluate import evaluate_motion
from ..results.meta import Polish, Status
from ..results.result import Result
from .exact import ExactNodes
from .table import DynamicsTable

#: Statuses of a DP result the polish starts from: its independent motion is complete, and a
#: small constraint violation or an IK failure along it (the motion strayed where the knot table
#: is not feasible) is repaired by the polish's constraints.
REPAIRABLE = (Status.OK, Status.CONSTRAINT_VIOLATION, Status.IK_FAILED)

#: What the polish minimises (see :func:`polish`).
OBJECTIVES = ("samples", "continuous")

#: Central-difference steps in the independent position [rad or m] and velocity [rad/s or m/s].
STEP_X, STEP_W = 1e-6, 1e-6
#: Constraint rows whose scaled slack is below this enter the working set.
NEAR = 0.5
#: SQP iterations per round (a round re-linearises the Gauss-Newton frame), and rounds at most.
ROUND_ITERATIONS, MAX_ROUNDS = 40, 12
#: Margin kept inside every bound, as a fraction of the row's scale (covers the knot table's interpolation error).
MARGIN = 2e-5
#: How far a motion's control may lie outside the grid's control range, as a fraction of the range's width
#: (:func:`control_violation`): the knot table's torque model, which the polish's rows and the DP's bounds use,
#: differs from Pinocchio's by about 0.1 % of the torque.
CONTROL_TOLERANCE = 1e-3
#: Scale [m] of a clearance row (distance minus margin of one pair).
CLEARANCE_SCALE = 0.1
#: Slack (scaled) below which a row counts as active in the KKT check.
ACTIVE = 1e-4
#: A round that ends at a feasible point with a first-order residual below this ends the polish.
CONVERGED = 1e-6
#: A round that lowers the objective by less than this (relative) at a point that meets every row ends the
#: run: the next round would start from the same point with a fresh frame only. (A safeguard: on the shipped
#: problems and 108 random-arm rows it changed no objective; planar3_pillar P1's 85 s were ended by DIVERGED.)
#: So does a round that started outside the rows and lowered neither the objective nor the largest violation
#: by this much: every violated row is then in the working set (from fallback seeds' starts such rounds
#: repeated to the round limit, 2-9 s).
STALLED = 1e-9
#: A round that ends outside the rows with an objective above this many times its start's has diverged (SLSQP's
#: linearisation failed there: on planar3_pillar P1's exact node data the objective went from 1278 to 1.6e5,
#: then to 5e19 over 8 more rounds, 85 s): the run ends at that round's start.
DIVERGED = 10.0
#: SLSQP's exit statuses of a round that ended normally: converged (0), or out of its iterations (9).
SLSQP_FINISHED = (0, 9)
#: Re-centrings of the corridors at most, while one of their bounds holds the polished motion back.
CORRIDOR_ROUNDS = 4
#: On exact node data a corridor is widened by up to this many of its steps (a quarter knot step each: two
#: knot steps, the width of a cubic stencil that one failed knot makes unusable) where exact IK solves.
WIDEN_STEPS = 8
#: A run that ends outside the knot table's feasible region is backtracked towards its start (halvings of
#: the segment) and polished again from there, this many times at most.
BACKTRACK_STEPS, RESTORE_ROUNDS = 10, 3
#: Relative difference between the knot-table model's objective and the exact one at the table's optimum
#: above which the polish goes on with exact node data (:class:`~jdt_pin.dp.exact.ExactNodes`). Below it
#: the interpolation error is well inside the accuracy the presets aim at (0.3 %): on the shipped problems
#: it is 3e-6 to 2e-4; next to a fold of the elbow (scripts/bench_local.py, case 0) 2e-3 to 5e-3.
EXACT_MODEL_ERROR = 1e-3
#: The exact model's first-order residual at the knot table's optimum above which the polish goes on with exact
#: node data too: the table's interpolation error in the gradient can make a stationary point of its own (on a
#: random r = 2 arm, 0.34 at a table optimum 3.6 % above the exact one nearby). On the shipped problems it is
#: 5e-4 to 8e-3 (the Panda's P2: 0.19).
EXACT_KKT = 0.1
#: A polish in an earlier optimum's basin goes on where its objective is below that optimum's by more than this
#: (relative; above the knot table's model error, 0.1 %): two optima that close in positions can differ (planar4
#: P2: a seed stopped at 3.944 in the basin of one at 3.957, first-order residual 0.13).
BELOW_BASIN = 2e-3


def require_smooth(problem: Problem) -> None:
    """Refuse a peak criterion (max_k P is not smooth: this local optimiser cannot take it; the DP does)."""
    if problem.criterion.peak:
        raise ArgumentError(f"the {problem.criterion.name} criterion (max_k P) is not smooth: a smooth local "
                            "optimiser cannot take it; `jdt solve` minimises it with the DP")


class _Model:
    """The discretised problem of :mod:`jdt_pin.dp.polish`: objective, constraints and their derivatives."""

    def __init__(self, problem: Problem, table: DynamicsTable, times: np.ndarray, x0: np.ndarray,
                 x_range: np.ndarray, control_range: np.ndarray, objective: str = "samples"):
        robot = problem.robot
        self.problem, self.table = problem, table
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
        # evaluation points: the samples (constraints; the objective's left rectangles), then for the
        # continuous objective 3 Gauss-Legendre nodes per interval, where x, w follow the constant
        # acceleration a_k; per point its maps from a, its acceleration's index (-1: at rest), its weight
        lx, lw, index, weight, at = [self.Lx], [self.Lw], [np.append(np.arange(N), -1)], [], [times]
        sample = [np.arange(N + 1)]
        def inside(interval, offset):  # points ``offset`` [s] into intervals ``interval``: a_k acts from t_k
            rows = np.arange(len(interval))
            gx = self.Lx[interval] + offset[:, None] * self.Lw[interval]
            gx[rows, interval] += 0.5 * offset**2
            gw = self.Lw[interval].copy()
            gw[rows, interval] += offset
            lx.append(gx)
            lw.append(gw)
            index.append(interval)
            at.append(times[interval] + offset)
            sample.append(interval)

        if objective == "continuous":
            c = 0.5 + 0.5 * np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
            inside(np.repeat(np.arange(N), 3), np.tile(c, N) * dt)
            weight = [np.zeros(N + 1), np.tile(dt * np.array([5.0, 8.0, 5.0]) / 18.0, N)]
        else:
            weight = [np.append(np.full(N, dt), 0.0)]
        # with clearance, the interval midpoints too (weight 0): their slack is kept >= 0 as well, so that the
        # motion keeps its margin between the samples (the extra columns of G, :meth:`evaluate`)
        self.midpoints = None
        if problem.clearance is not None:
            start = sum(len(t) for t in at)
            self.midpoints = slice(start, start + N)
            inside(np.arange(N), np.full(N, 0.5 * dt))
            weight.append(np.zeros(N))
        self.point_Lx, self.point_Lw = np.vstack(lx), np.vstack(lw)
        self.point_index, self.point_weight = np.concatenate(index), np.concatenate(weight)
        self.point_times, self.point_sample = np.concatenate(at), np.concatenate(sample)
        lower, upper = robot.position_limits()
        self.q_lower, self.q_upper = lower, upper
        self.q_finite = np.isfinite(lower) & np.isfinite(upper)
        self.vlim = robot.velocity_limits()
        self.v_finite = np.isfinite(self.vlim)
        self.effort = robot.effort_limits() if problem.effort_limits else None
        self.x_range = x_range  # (r, 2)
        self.corridor = np.broadcast_to(x_range, (len(times), *x_range.shape))  # (N + 1, r, 2), see _corridor
        self.control_range = control_range  # (r, 2)
        self.torque_control = problem.control_type == "torque"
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
        if self.problem.clearance is not None:
            start = sum(len(p) for p in parts)
            self.slack_cols = slice(start, start + self.problem.clearance.count)
            parts.append(np.full(self.problem.clearance.count, CLEARANCE_SCALE))
        if self.problem.peak_bound is not None:
            self.peak_col = sum(len(p) for p in parts)
            parts.append(np.array([self.problem.peak_bound]))
        start = sum(len(p) for p in parts)
        self.corridor_cols = slice(start, start + 2 * self.r)  # then, in G, the midpoints' slack columns
        parts.append(np.repeat(self.x_range[:, 1] - self.x_range[:, 0], 2))
        return np.concatenate(parts)

    def _values(self, nodes, x, w, a):
        """P (n,) and the constraint rows G (n, m) (>= 0 when met) at samples with data ``nodes``."""
        poly = nodes.poly
        tau = poly.torque(w, a)
        taud = poly.disturbance(w, a)
        crit = self.problem.criterion
        P = crit.evaluate(tau, taud)
        # Gauss-Newton residual (P = |Y|^2 for the built-ins; the torque for a callable, as a preconditioner only)
        Y = np.sqrt(crit.weights) * (taud if crit.target == "tau_d" else tau) if crit.builtin else tau
        q = nodes.coords
        v = poly.velocity(w)
        rows = [q - self.q_lower, self.q_upper - q, self.vlim - v, self.vlim + v]
        u = tau[:, self.ind] if self.torque_control else a
        lo, hi = self.control_range[:, 0], self.control_range[:, 1]
        rows.append(np.stack([u - lo, hi - u], axis=-1).reshape(len(x), -1))
        if self.effort is not None:
            rows += [self.effort - tau, self.effort + tau]
        if nodes.slack is not None:
            rows.append(nodes.slack)
        if self.problem.peak_bound is not None:
            rows.append((self.problem.peak_bound - P)[:, None])
        reps = len(x) // len(self.point_sample)  # a batch of shifted copies of the points
        corridor = self.corridor[self.point_sample]
        xl, xh = np.tile(corridor[..., 0], (reps, 1)), np.tile(corridor[..., 1], (reps, 1))
        rows.append(np.stack([x - xl, xh - x], axis=-1).reshape(len(x), -1))
        G = np.concatenate(rows, axis=1)
        return P, np.where(np.isfinite(G), G, 1e6) / self.row_scale, Y

    def evaluate(self, a: np.ndarray, derivatives: bool = True):
        """Objective, constraint rows (N + 1, m) and, with ``derivatives``, their derivatives in a.

        With clearance, row k ends with the slack at the midpoint of [t_k, t_k+1)
        (row N: none). Returns (J, G, dJ (N, r), dG (N + 1, m, N, r), dY (points, nv, N, r), ok):
        dY is the Jacobian of the Gauss-Newton residuals, weighted by the
        square root of each point's quadrature weight, and ``ok`` (N + 1,)
        the knot table's IK feasibility at the samples. A stop the ``jdt``
        command recorded is raised here (:func:`jdt_pin.interrupts.check`).
        """
        interrupts.check()
        r, N = self.r, self.N
        n_points = len(self.point_index)
        x = self.x0 + self.point_Lx @ a
        w = self.point_Lw @ a
        acc = np.where(self.point_index[:, None] >= 0, a[np.maximum(self.point_index, 0)], 0.0)
        control = slice(4 * len(self.vlim), 4 * len(self.vlim) + 2 * r)
        # the points, then (with derivatives) each shifted by +-h in one x, w or a coordinate: one batch
        steps = [(kind, d, sign * h) for kind, h in ((0, STEP_X), (1, STEP_W), (2, 1.0))
                 for d in range(r) for sign in (1.0, -1.0)] if derivatives else []
        blocks = [(x, w, acc)]
        for kind, d, h in steps:
            shifted = [x, w, acc]
            shifted[kind] = shifted[kind].copy()
            shifted[kind][:, d] += h
            blocks.append(tuple(shifted))
        X, W, A = (np.concatenate(z) for z in zip(*blocks))
        nodes = self.table.points(np.tile(self.point_times, len(blocks)), X, shift=False)
        P, G, Y = self._values(nodes, X, W, A)
        P, G, Y = (z.reshape(len(blocks), n_points, *z.shape[1:]) for z in (P, G, Y))
        mid = None if self.midpoints is None else G[:, self.midpoints, self.slack_cols]  # (blocks, N, pairs)
        G = G[:, :N + 1]  # constraints at the samples
        G[:, N, control] = 1e6  # no control bound at rest (the row after the last step)
        if self.problem.peak_bound is not None:
            G[:, N, self.peak_col] = 1e6  # nor the bound on P: the rest row is not in the objective
        ok = nodes.ok[:N + 1]
        J = float(self.point_weight @ P[0])

        def with_midpoints(G0, dG0=None):  # row k also holds the slack at the midpoint of [t_k, t_k+1)
            if mid is None:
                return G0, dG0
            rest = np.full((1, mid.shape[2]), 1e6)
            G1 = np.concatenate([G0, np.concatenate([mid[0], rest])], axis=1)
            if dG0 is None:
                return G1, None
            local = np.zeros((*mid.shape[1:], 3, r))
            for b in range(0, len(steps), 2):
                kind, d, h = steps[b]
                local[..., kind, d] = (mid[1 + b] - mid[2 + b]) / (2 * h)
            dmid = self._chain(local, np.arange(self.midpoints.start, self.midpoints.stop))
            dmid = np.concatenate([dmid, np.zeros((1, *dmid.shape[1:]))])
            return G1, np.concatenate([dG0, dmid], axis=1)

        if not derivatives:
            return J, with_midpoints(G[0])[0], None, None, None, ok
        local = [np.zeros((len(z[0]), *z.shape[2:], 3, r)) for z in (P, G, Y)]  # d/dx, d/dw, d/da per point
        for b in range(0, len(steps), 2):
            kind, d, h = steps[b]
            for z, values in zip(local, (P, G, Y)):
                z[..., kind, d] = (values[1 + b] - values[2 + b]) / (2 * h)
        dP, dG, dY = (self._chain(z) for z in local)
        dJ = np.tensordot(self.point_weight, dP, axes=1)
        dY *= np.sqrt(self.point_weight)[:, None, None, None]
        G0, dG = with_midpoints(G[0], dG)
        return J, G0, dJ, dG, dY, ok

    def _chain(self, z: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """Derivatives z (n, ..., 3, r) in (x, w, a) at points -> derivatives (n, ..., N, r) in a.

        ``points``: the n points' indices (default: the first n).
        """
        n = len(z)
        points = np.arange(n) if points is None else np.asarray(points)
        extra = (None,) * (z.ndim - 3)
        Lx = self.point_Lx[(points, *extra, slice(None), None)]
        Lw = self.point_Lw[(points, *extra, slice(None), None)]
        out = z[..., 0, :][..., None, :] * Lx + z[..., 1, :][..., None, :] * Lw
        index = self.point_index[points]
        rows = np.flatnonzero(index >= 0)
        out[rows, ..., index[rows], :] += z[rows, ..., 2, :]
        return out


class _Run(NamedTuple):
    """Where one SQP run ended: accelerations, model objective (and at its start), feasibility, and its report."""

    a: np.ndarray
    J: float
    J_start: float
    ok: np.ndarray
    success: bool
    message: str
    iterations: int
    rounds: int
    working_rows: int
    kkt: float
    joined: int | None = None
    broke_down: bool = False


def _sqp(model: _Model, a0: np.ndarray, terminal, tol: np.ndarray, maxiter: int, basins=(), radius: float = 0.0
         ) -> _Run:
    """SLSQP on ``model`` from accelerations ``a0`` (N, r), in rounds (module docstring).

    ``basins``: (independent positions (N + 1, r), objective) of optima found before; the run stops at the
    first iterate whose positions lie within ``radius`` of one of them at every sample (``joined``: its
    index), unless the model's objective there is below that optimum's by more than :data:`BELOW_BASIN`.
    """
    # equality rows: rest at T (w_N = E v); inequality rows: terminal position, then the working set's rows
    N, r = model.N, model.r
    E, Jx = _terminal_maps(model)
    J0, G0, *_ = model.evaluate(a0, derivatives=False)
    scale = max(abs(J0), 1e-12)
    working = np.zeros(G0.shape, dtype=bool)
    cache: dict = {}
    slopes: dict = {}
    # v = origin + T z: z is scaled so that the Gauss-Newton Hessian is the identity (SLSQP's BFGS starts there)
    frame = {}

    def point(z):
        return frame["origin"] + frame["T"] @ z

    def values(z):  # objective and rows, cached per point
        key = z.tobytes()
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[key] = model.evaluate(point(z).reshape(N, r), derivatives=False)
        return cache[key]

    def derivatives(z):
        key = z.tobytes()
        if key not in slopes:
            slopes.clear()
            slopes[key] = model.evaluate(point(z).reshape(N, r))
            cache[key] = slopes[key]
        return slopes[key]

    def scaled_objective(z):
        return values(z)[0] / scale

    def gradient(z):
        return frame["T"].T @ derivatives(z)[2].ravel() / scale

    def ineq(z):
        G = values(z)[1]
        rows = [G[working] - MARGIN]
        if terminal is not None:
            offset = Jx @ point(z) + model.x0 - terminal
            rows.append(np.concatenate([tol - offset, tol + offset]))
        return np.concatenate(rows)

    def ineq_jac(z):
        dG = derivatives(z)[3]
        rows = [dG[working].reshape(-1, N * r)]
        if terminal is not None:
            rows.append(np.vstack([-Jx, Jx]))
        return np.vstack(rows) @ frame["T"]

    constraints = [{"type": "eq", "fun": lambda z: E @ point(z), "jac": lambda z: E @ frame["T"]},
                   {"type": "ineq", "fun": ineq, "jac": ineq_jac}]
    joined = [None]

    def reached_basin(intermediate_result):  # SLSQP's per-iteration callback: stop in a basin found before
        x = model.states(point(intermediate_result.x).reshape(N, r))[0]
        J = intermediate_result.fun * scale
        for i, (basin, optimum) in enumerate(basins):
            if np.max(np.abs(x - basin)) < radius and J >= optimum * (1.0 - BELOW_BASIN):
                joined[0] = i
                raise StopIteration
    v = a0.ravel().copy()
    rounds, iterations, message, success, kkt, broke_down = 0, 0, "", False, None, False
    J_round = J0  # the objective at the start of the round, and its rows' largest violation
    violation_round = float(np.max(-G0, initial=0.0))
    while rounds < MAX_ROUNDS:
        rounds += 1
        _, G, _, _, dY, _ = model.evaluate(v.reshape(N, r))
        working |= G < NEAR
        # a fresh Gauss-Newton frame each round: SLSQP's quasi-Newton matrix restarts from the identity there
        frame["origin"], frame["T"] = v, _preconditioner(dY, scale)
        cache.clear()
        slopes.clear()
        res = minimize(scaled_objective, np.zeros(N * r), jac=gradient, method="SLSQP", constraints=constraints,
                       options={"maxiter": ROUND_ITERATIONS, "ftol": 1e-12},
                       callback=reached_basin if len(basins) else None)
        iterations += int(res.nit)
        message, success = str(res.message), bool(res.success)
        broke_down = res.status not in SLSQP_FINISHED
        if joined[0] is not None:
            message, success = f"reached the basin of optimum {joined[0]} found before", False
        moved = bool(np.any(res.x != 0.0))
        v = frame["origin"] + frame["T"] @ res.x
        a = v.reshape(N, r)
        J, G, dJ, dG, _, ok = model.evaluate(a)
        if np.any(G < -MARGIN) and J > DIVERGED * max(abs(J_round), 1e-300):
            v = frame["origin"]
            a = v.reshape(N, r)
            J, G, dJ, dG, _, ok = model.evaluate(a)
            message, success = f"diverged: a round ended outside the rows at {DIVERGED:g}x its start's objective", False
            broke_down = True
            kkt = _kkt_residual(dJ.ravel(), dG, G, E, model, Jx, terminal, tol, a)
            break
        kkt = None
        if moved and joined[0] is None and np.any(G[~working] < 0.0):
            continue  # rows outside the working set were violated: add them and go on
        kkt = _kkt_residual(dJ.ravel(), dG, G, E, model, Jx, terminal, tol, a)
        if kkt < CONVERGED and np.all(G > -MARGIN):
            success, message = True, f"first-order conditions met (residual {kkt:.2g} < {CONVERGED:g})"
        if success or iterations >= maxiter or not moved or joined[0] is not None:
            break  # a round that did not move would be repeated exactly: same point, frame and working set
        lowered = J_round - J >= STALLED * max(abs(J_round), 1e-300)
        if np.all(G > -MARGIN) and not lowered:
            message = f"stalled: a round lowered the objective by less than {STALLED:g} (relative)"
            break
        violation = float(np.max(-G, initial=0.0))
        if violation_round > 0.0 and not lowered and violation >= violation_round * (1.0 - STALLED):
            # from outside the rows, no progress in either: every violated row is in the working set, so the next
            # round would start from about the same point, frame and working set
            message = "stalled outside the rows: a round lowered neither the objective nor the largest violation"
            break
        J_round, violation_round = J, violation
    if kkt is None:  # the last round ended outside its working set: measure the point it reached
        kkt = _kkt_residual(dJ.ravel(), dG, G, E, model, Jx, terminal, tol, a)
    return _Run(a, J, J0, ok, success, message, iterations, rounds, int(working.sum()), kkt, joined[0],
                broke_down and joined[0] is None and not success)


@serial_blas
def polish(problem: Problem, result: Result, preset: str | Grid = "default", table: DynamicsTable | None = None,
           maxiter: int = 160, objective: str = "samples", basins=(), above: float = math.inf) -> Result:
    """Polish ``result`` (a DP solution of ``problem`` on grid ``preset``) locally; see the module docstring.

    Args:
        problem: The problem ``result`` solves.
        result: A DP result with status ok (its samples are the polish's).
        preset: The grid (preset name or :class:`~jdt_pin.problem.Grid`) whose position range and
            knot table are used.
        table: The DP's knot table of that preset (built here when None).
        objective: ``"samples"`` — the evaluator's left-rectangle sum over the samples (what the DP
            minimises and every result reports as ``objective``) — or ``"continuous"``: the integral
            along the motion (constant acceleration on each interval, 3-node Gauss-Legendre per
            interval, as :func:`jdt_pin.analysis.motion.continuous_integrals`).
        maxiter: SLSQP iterations in all (rounds of :data:`ROUND_ITERATIONS`, each from a fresh
            Gauss-Newton frame, until one converges).
        basins: Pairs (independent positions (N + 1, r) [rad or m] at ``result``'s samples, objective)
            of optima found before on the same problem (the other ends and seeds of
            :func:`jdt_pin.dp.driver.solve`). The polish stops at the first iterate within a quarter of
            the knot table's position step (the corridors' resolution) of one of them at every sample:
            it has reached that optimum's basin, and would end there. An iterate already lower than
            that optimum (by more than :data:`BELOW_BASIN`) goes on: it is not bound for it.
            ``optimizer["joined"]`` is that basin's index (None: it ran to its end).
        above: The objective of a motion found before (a seed's: the solve's returned motion). Where the
            knot table's optimum is not below it on exact node data and the table's model error there is
            within :data:`EXACT_MODEL_ERROR`, the exact phase is left out (``optimizer["exact_skipped"]``):
            it would refine a start bound for a higher (or the same) optimum. The Panda's default seed:
            the exact phase took its objective 0.24 % lower (2156.12 -> 2151.04, the DP's own optimum),
            at 0.3-0.4 s.

    Returns:
        The polished result (re-evaluated with Pinocchio; ``meta.polish`` holds
        the before/after objectives, the optimiser's report, the KKT residual
        and the time [s]), or ``result`` itself with ``meta.polish`` saying why
        the polish was not taken.
    """
    if objective not in OBJECTIVES:
        raise ArgumentError(f"unknown polish objective {objective!r}; valid choices: {format_choices(OBJECTIVES)}")
    require_smooth(problem)
    if result.status not in REPAIRABLE or len(result.t) == 0:
        raise ResultError(f"cannot polish a result with status {result.status}")
    if len(result.t) < 3:
        raise ArgumentError(f"a result with {len(result.t)} samples is too short to polish")
    start = time.perf_counter()
    rmap, task = problem.redundancy, problem.task
    grid = problem.grid(preset)
    joints = [grid.joints[n] for n in rmap.independent_joints]
    x_range = np.array(grid.position_bounds(rmap.independent_joints))
    control_range = np.array([[g.control.lower, g.control.upper] for g in joints])
    if table is None:
        table = DynamicsTable(rmap, problem.q0, x_range.tolist(), task.duration, grid.knot_position_step,
                              grid.knot_dt, clearance=problem.clearance)
    ind = np.asarray(rmap.independent_index)
    times = result.t
    model = _Model(problem, table, times, problem.robot.coordinates(result.q)[0, ind], x_range, control_range,
                   objective)
    N, r = model.N, model.r
    a0 = np.array(result.qdd[:N][:, ind], dtype=float)
    step = grid.knot_position_step / 4  # the corridors' resolution
    partial = not table.ok.all()  # some knots failed: keep the motion where the table is feasible
    terminal, tol = problem.terminal_position, problem.terminal_window(grid)

    def corridor(m, x, shift):  # the table's corridors around x; on exact data, widened where exact IK solves
        found = _corridor(table, times, x, x_range, step, shift)
        if not isinstance(m.table, ExactNodes):
            return found
        return _widened(m.table, times, x, _containing(m.table, times, x, found), x_range, step)

    def exact_model(a, warm, widen=True):  # the model on exact node data, warm-started from configurations ``warm``
        exact = copy.copy(model)
        exact.table = ExactNodes(rmap, times, warm, clearance=problem.clearance)
        if partial:  # exact data are smooth up to the table's last feasible knots: the wider corridor (or the range)
            exact.corridor = corridor(exact, model.states(a)[0], True) if widen else \
                np.broadcast_to(x_range, (len(times), *x_range.shape))
        return exact

    def in_corridors(m, a, shift):  # _sqp on m; where a corridor bound holds the motion, re-centred there
        run = _sqp(m, a, terminal, tol, maxiter, basins, step)
        for _ in range(CORRIDOR_ROUNDS if partial else 0):
            if run.joined is not None:
                break
            G = m.evaluate(run.a, derivatives=False)[1]
            if not run.ok.all() or not (G[:, m.corridor_cols] < ACTIVE).any():
                break
            m.corridor = corridor(m, m.states(run.a)[0], shift)
            again = _sqp(m, run.a, terminal, tol, maxiter, basins, step)
            if not (again.ok.all() and again.J < run.J * (1 - 1e-9)):
                break
            run = _chained(run, again)
        return run

    def restored(m, a_from, run, shift):  # a run that left the feasible region: backtracked, then polished again
        safe = None
        for attempt in range(RESTORE_ROUNDS):
            if run.joined is not None or _within(m, run.a):
                break
            a_safe = _backtrack(m, a_from, run.a)
            if a_safe is None:
                if safe is not None:  # no way back from this run: the last point backtracked into the region
                    run = safe
                break
            safe = run._replace(a=a_safe, J=m.evaluate(a_safe, derivatives=False)[0], ok=np.ones_like(run.ok),
                                success=False, message="backtracked into the feasible region")
            m.corridor = corridor(m, m.states(a_safe)[0], shift)
            again = _chained(run, in_corridors(m, a_safe, shift))
            restores[0] += 1
            if _within(m, again.a):
                run = again if again.J <= safe.J else safe
            elif attempt == RESTORE_ROUNDS - 1:
                run = safe
            else:
                run, a_from = again, a_safe
        return run

    meta = result.meta.updated(preset=f"{result.meta.preset}+polished", continuous=None, torque_jumps=None)
    evaluated = {}  # the last motion evaluated: accelerations' bytes -> result

    def motion(a):  # the evaluator's result for accelerations a (the last step's velocity set to 0)
        key = a.tobytes()
        if key not in evaluated:
            x, w = model.states(a)
            w[N] = 0.0
            evaluated.clear()
            evaluated[key] = evaluate_motion(problem, times, x, w, np.vstack([a, np.zeros((1, r))]), meta)
        return evaluated[key]

    exact_rounds, model_error, exact_kkt, restores, skipped, left_out = None, None, None, [0], False, ""
    if table.feasible(times, model.states(a0)[0], shift=False).all():
        if partial:
            model.corridor = _corridor(table, times, model.states(a0)[0], x_range, step, False)
        run = restored(model, a0, in_corridors(model, a0, False), False)
        J0 = run.J_start
        broken = False  # a constraint the table's model meets that the evaluator finds broken
        # from a start the evaluator rejects (a fallback seed, a DP motion past a bound), a table phase whose SQP
        # broke down is not refined on exact node data: on 7 slow rows of random arms, none of 12 such
        # exact phases found a valid motion (0.9-13 s each; docs/benchmarks.md)
        if not result.ok and run.broke_down:
            left_out = "the start is not valid and the knot table's SQP broke down"
        elif run.joined is None:  # a run that joined an optimum found before stops there
            # the exact model's objective does not depend on its corridor; its first-order residual within the
            # grid's range alone is at least the one within the (narrower) widened corridor, which is built (exact
            # inverse kinematics at many points) only where the range's residual fails or the exact phase runs
            exact = exact_model(run.a, _configurations(problem, model, run.a), widen=False)
            J_exact = exact.evaluate(run.a, derivatives=False)[0]
            broken = motion(run.a).status == Status.CONSTRAINT_VIOLATION
            model_error = abs(run.J - J_exact) / max(abs(J_exact), 1e-300)  # the table's, at its optimum
            exact_kkt = _first_order_residual(exact, run.a, terminal, tol)  # is it the exact model's optimum too?
            # a start bound for a higher optimum than one found before is not refined on exact data, where the
            # table's model is accurate there (its first-order residual, not its value, calls for the exact phase)
            skipped = not broken and J_exact >= above and model_error <= EXACT_MODEL_ERROR
            if partial and not skipped and (exact_kkt > EXACT_KKT or model_error > EXACT_MODEL_ERROR or broken):
                exact.corridor = corridor(exact, model.states(run.a)[0], True)
                exact_kkt = _first_order_residual(exact, run.a, terminal, tol)
        if run.joined is None and run.ok.all() and not skipped and not left_out and (
                model_error > EXACT_MODEL_ERROR or exact_kkt > EXACT_KKT or broken):
            # the knot table's interpolation error moves the optimum (or puts it past a bound): finish on
            # exact node data
            finish = in_corridors(exact, run.a, True)
            exact_rounds = finish.rounds
            if finish.ok.all() and (finish.J < J_exact or broken and _within(exact, finish.a)):
                run = _chained(run, finish)
    else:
        # the DP's motion runs where only the table's shifted stencils reach (next to the edge of its feasible
        # region), where the table phase's smooth model is not defined: exact node data from the start, in widened
        # corridors (widened only once a bound held the polish, they led a random arm into another basin: +2.8 %)
        exact = exact_model(a0, result.q)
        run = restored(exact, a0, in_corridors(exact, a0, True), True)
        J0, exact_rounds = run.J_start, run.rounds
    a, J, ok = run.a, run.J, run.ok
    optimizer = {"objective": objective, "success": run.success, "message": run.message,
                 "iterations": run.iterations, "rounds": run.rounds, "working_rows": run.working_rows,
                 "kkt_residual": run.kkt, "objective_model": J, "objective_model_before": J0,
                 "model_error": model_error, "exact_kkt_residual": exact_kkt, "exact_rounds": exact_rounds,
                 "restored": restores[0], "joined": run.joined}
    if skipped:
        optimizer["exact_skipped"] = True
    if left_out:
        optimizer["exact_left_out"] = left_out
    reason = ""
    # the evaluator, which traces inverse kinematics along the motion itself, decides: the run's last
    # evaluation can flag points the node data do not solve that are not the motion's own (the exact
    # phase's difference stencils at +-h reach past the edge of the feasible region)
    polished = motion(a)  # evaluated once: the check above may have done it
    violation = control_violation(problem, grid, polished) if polished.ok else ""  # a bound the evaluator lacks
    if not ok.all():
        optimizer["points_outside"] = int((~ok).sum())
    if not polished.ok:
        if polished.status == Status.IK_FAILED and not ok.all():
            reason = "the polished motion leaves the knot table's feasible region (inverse kinematics)"
        else:
            reason = f"the polished motion is not valid ({polished.status}: {polished.reason})"
    elif violation:
        reason = f"the polished motion breaks a bound: {violation}"
    elif result.ok and objective == "samples" and polished.objective > result.objective:
        reason = f"the polished objective {polished.objective:.6g} is above the DP's {result.objective:.6g}"
    elif result.ok and objective == "continuous" and J > J0:
        reason = f"the polished continuous integral {J:.6g} is above the DP's {J0:.6g} (knot-table model)"
    elapsed = time.perf_counter() - start
    info = Polish(objective_before=result.objective if result.status != Status.IK_FAILED else float("nan"),
                  objective_after=polished.objective,
                  accepted=not reason, reason=reason, optimizer=optimizer, time=elapsed)
    timings = dict(result.meta.timings or {})
    timings["polish"] = elapsed
    if reason:
        return result.with_meta(polish=info, timings=timings)
    return polished.with_meta(polish=info, timings=timings, status=Status.OK)


def control_violation(problem: Problem, grid: Grid, result: Result) -> str:
    """Why ``result`` breaks the grid's control range (k < N), or "" when it keeps it.

    The control is the independent joints' torque (torque control, evaluated with Pinocchio) or their
    acceleration, bounded by the grid's control range of each independent joint, as the DP and the polish
    bound it (and a CasADi + IPOPT transcription would); up to :data:`CONTROL_TOLERANCE` of the range's width
    outside counts as inside. The evaluator does not know the grid, so a motion from elsewhere (a seed, a
    local start) can be valid there and still leave the range.
    """
    if len(result.t) < 2:
        return ""
    rmap = problem.redundancy
    ind = np.asarray(rmap.independent_index)
    u = result.tau[:-1, ind] if problem.control_type == "torque" else result.qdd[:-1, ind]
    for d, name in enumerate(rmap.independent_joints):
        bounds = grid.joints[name].control
        slack = CONTROL_TOLERANCE * (bounds.upper - bounds.lower)
        outside = np.maximum(bounds.lower - u[:, d], u[:, d] - bounds.upper)
        k = int(np.argmax(outside))
        if outside[k] > slack:
            linear = problem.robot.joint_kinds[problem.robot.joint_index(name)] == "prismatic"
            unit = ("N" if linear else "N·m") if problem.control_type == "torque" else ("m/s²" if linear else "rad/s²")
            return (f"the {problem.control_type} of {name!r} at t = {result.t[k]:.4g} s is {u[k, d]:.4g} {unit}, "
                    f"outside the grid's control range [{bounds.lower:g}, {bounds.upper:g}]")
    return ""


def _chained(first: _Run, then: _Run) -> _Run:
    """``then``, a run started where ``first`` ended, reported as one: ``first``'s start, both runs' counts."""
    return then._replace(J_start=first.J_start, iterations=first.iterations + then.iterations,
                         rounds=first.rounds + then.rounds)


def _within(model: _Model, a: np.ndarray) -> bool:
    """Whether the knot table solves every sample of ``a`` and every constraint row holds (model terms)."""
    _, G, *_, ok = model.evaluate(a, derivatives=False)
    return bool(ok.all() and np.all(G >= 0.0))


def _backtrack(model: _Model, a_from: np.ndarray, a_to: np.ndarray) -> np.ndarray | None:
    """The point of the segment a_from -> a_to farthest towards a_to that is :func:`_within` the problem.

    Bisection (:data:`BACKTRACK_STEPS` halvings) on the fraction of the
    segment; None when no fraction above 0 is. The corridors are per-axis
    runs of feasible points: for r >= 2 the box they span can hold
    infeasible corners, which an SQP step may reach; and a run stopped by
    its line search can end with a bound broken.
    """
    lo, hi = 0.0, 1.0
    for _ in range(BACKTRACK_STEPS):
        mid = 0.5 * (lo + hi)
        if _within(model, a_from + mid * (a_to - a_from)):
            lo = mid
        else:
            hi = mid
    return a_from + lo * (a_to - a_from) if lo > 0.0 else None


def _configurations(problem: Problem, model: _Model, a: np.ndarray) -> np.ndarray:
    """The configurations (N + 1, nq) of accelerations ``a`` at the samples, from the knot table (warm starts)."""
    x, _ = model.states(a)
    coords = model.table.points(model.point_times[:model.N + 1], x).coords
    return np.array([problem.robot.configuration(c) for c in coords])


def _corridor(table: DynamicsTable, times: np.ndarray, x: np.ndarray, x_range: np.ndarray, step: float,
              shift: bool):
    """Per sample and independent axis, the interval (N + 1, r, 2) around ``x`` where the knot table is feasible.

    Along each axis through the sample (the other coordinates fixed), the
    run of feasible points of a grid of spacing ``step`` that contains the
    sample (or, when the sample itself is not feasible, the nearest run).
    The polish keeps every sample inside it (linear bounds), so its motion
    stays where inverse kinematics is tabulated on the initial branch; where
    a bound holds the polished motion back, the corridor is re-centred on it
    (up to :data:`CORRIDOR_ROUNDS` times): the feasible region is not a box.
    ``shift``: with the table's shifted stencils (the exact phase), or its
    centred ones only (the table phase, whose model must be smooth).
    """
    n, r = x.shape
    out = np.empty((n, r, 2))
    for d in range(r):
        axis = np.arange(x_range[d, 0], x_range[d, 1] + 0.5 * step, step)
        axis = np.clip(axis, x_range[d, 0], x_range[d, 1])
        m = len(axis)
        points = np.repeat(x, m, axis=0)
        points[:, d] = np.tile(axis, n)
        ok = table.feasible(np.repeat(times, m), points, shift).reshape(n, m)
        for k in range(n):
            good = np.flatnonzero(ok[k])
            if len(good) == 0:
                out[k, d] = x[k, d]
                continue
            i = int(good[np.argmin(np.abs(axis[good] - x[k, d]))])  # the sample's run, or the nearest one
            lo = hi = i
            while lo > 0 and ok[k, lo - 1]:
                lo -= 1
            while hi < m - 1 and ok[k, hi + 1]:
                hi += 1
            out[k, d] = axis[lo], axis[hi]
    return out


def _containing(exact: ExactNodes, times: np.ndarray, x: np.ndarray, corridor: np.ndarray) -> np.ndarray:
    """``corridor`` (N + 1, r, 2) stretched to hold each sample of ``x`` that exact inverse kinematics solves.

    A sample the knot table calls infeasible (within a stencil's width of a fold, where a polish on
    exact data may go) gets the table's nearest run as its corridor, which does not hold it: a
    corridor re-centred on a motion there would move it, and one built at a start there would hold it
    away from where it stands. Measured on a random 4R arm whose start lies next to the fold
    (``bench_local.py --family r2-stops`` seed 1, case 1, P1): the seeds' polishes ended at 1102 and
    1698 against the bound of such a corridor, and at 796 and 741 with it stretched.
    """
    solved = exact.points(times, x, dynamics=False).ok
    out = corridor.copy()
    out[solved, :, 0] = np.minimum(out[solved, :, 0], x[solved])
    out[solved, :, 1] = np.maximum(out[solved, :, 1], x[solved])
    return out


def _widened(exact: ExactNodes, times: np.ndarray, x: np.ndarray, corridor: np.ndarray, x_range: np.ndarray,
             step: float) -> np.ndarray:
    """``corridor`` (N + 1, r, 2) moved outwards, in steps of ``step``, while exact inverse kinematics solves.

    The knot table's feasible region ends up to a stencil's width (:data:`WIDEN_STEPS` steps) short of
    where inverse kinematics does: a stencil is usable only where all its knots are. On exact node data
    the polish may go as far as the solutions reach (on the initial branch), within ``x_range``. The
    probes leave the exact data's warm starts as they were.
    """
    out = corridor.copy()
    n, r = x.shape
    warm = exact.warm.copy()
    for d in range(r):
        for side, sign in ((0, -1.0), (1, 1.0)):
            going = np.ones(n, dtype=bool)
            for _ in range(WIDEN_STEPS):
                edge = np.clip(out[:, d, side] + sign * step, x_range[d, 0], x_range[d, 1])
                going &= edge != out[:, d, side]
                rows = np.flatnonzero(going)
                if len(rows) == 0:
                    break
                points = x[rows].copy()
                points[:, d] = edge[rows]
                ok = exact.points(times[rows], points, dynamics=False).ok
                out[rows[ok], d, side] = edge[rows[ok]]
                going[rows[~ok]] = False
    exact.warm[:] = warm
    return out


def _preconditioner(dY: np.ndarray, scale: float) -> np.ndarray:
    """T = L^-T with L L^T the Gauss-Newton Hessian 2 dYᵀdY / scale (regularised): v = origin + T z.

    ``dY``: the residuals' Jacobian, rows weighted by the square root of their quadrature weight.
    """
    n = dY.shape[-2] * dY.shape[-1]
    Jy = dY.reshape(-1, n)
    H = 2.0 * (Jy.T @ Jy) / scale
    H[np.diag_indices(n)] += 1e-9 * max(np.trace(H) / n, 1e-300)
    try:
        L = cholesky(H, lower=True)
    except np.linalg.LinAlgError:
        return np.eye(n)
    return solve_triangular(L.T, np.eye(n), lower=False)


def _terminal_maps(model: _Model) -> tuple[np.ndarray, np.ndarray]:
    """The linear maps from the accelerations (N r,) to w_N (the rest condition) and to x_N - x_0."""
    N, r = model.N, model.r
    return np.kron(model.Lw[N][None, :], np.eye(r)), np.kron(model.Lx[N][None, :], np.eye(r))


def _first_order_residual(model: _Model, a: np.ndarray, terminal, tol: np.ndarray) -> float:
    """The KKT residual (:func:`_kkt_residual`) of ``model`` at accelerations ``a`` (N, r)."""
    _, G, dJ, dG, _, _ = model.evaluate(a)
    E, Jx = _terminal_maps(model)
    return _kkt_residual(dJ.ravel(), dG, G, E, model, Jx, terminal, tol, a)


def _kkt_residual(grad, dG, G, eq, model, Jx, terminal, tol, a) -> float:
    """‖∇J − Aᵀλ − Eᵀμ‖ / ‖∇J‖ over the active rows A (λ >= 0) and the equalities E (μ free).

    ``Jx``: the map from the accelerations to x_N - x_0 (rows of the terminal condition).
    """
    N, r = a.shape
    active = G < ACTIVE
    rows = [dG[active].reshape(-1, N * r)]
    if terminal is not None:
        xN = model.states(a)[0][N]
        for sign, slack in ((-1.0, tol - (xN - terminal)), (1.0, tol + (xN - terminal))):
            rows.append((sign * Jx)[slack < ACTIVE * np.maximum(tol, 1e-12) * 10])
    A = np.vstack(rows)
    M = np.vstack([A, eq]).T  # (n, m_active + r)
    n_ineq = A.shape[0]
    if M.shape[1] == 0:
        return float(np.linalg.norm(grad) / max(np.linalg.norm(grad), 1e-300))
    lower = np.concatenate([np.zeros(n_ineq), np.full(eq.shape[0], -np.inf)])
    with np.errstate(all="ignore"):  # far from an optimum (a start repaired from a wild motion) the fit can overflow
        fit = lsq_linear(M, grad, bounds=(lower, np.full(M.shape[1], np.inf)))
        residual = float(np.linalg.norm(M @ fit.x - grad) / max(np.linalg.norm(grad), 1e-300))
    return residual if math.isfinite(residual) else math.inf
