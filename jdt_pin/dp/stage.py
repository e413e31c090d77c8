"""One stage's node arrays, built from the problem, the tabulated node polynomials and the stage time.

At stage k the DP needs, at every node (position × velocity): whether the
node is feasible (inverse kinematics on the initial branch, every joint's
position and speed limits), the stage cost P as a quadratic in the
independent acceleration (supplied by the criterion) and the torque
polynomials (for torque control and effort limits). :class:`StageArrays`
holds them; each backend derives the arrays its kernel takes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..problem.problem import Problem
from ..redundancy.polynomial import NodePolynomial
from .table import DynamicsTable, NodeData


class StageArrays(NamedTuple):
    """Node arrays of one stage: n_pos position nodes × n_vel velocity nodes (r independent joints).

    Attributes:
        velocities: The velocity nodes (n_vel, r) [rad/s or m/s].
        ok: (n_pos, n_vel) node feasible: IK, joint position limits, clearance, joint speed limits.
        p0, p1, p2: Stage cost P(a) = p0 + p1·a + aᵀ p2 a at each node, shapes
            (n_pos, n_vel), (n_pos, n_vel, r), (n_pos, n_vel, r, r).
        poly: The position nodes' :class:`~jdt_pin.redundancy.NodePolynomial` (leading axis n_pos).
    """

    velocities: np.ndarray
    ok: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    poly: NodePolynomial


def build_stage(problem: Problem, nodes: NodeData, velocities: np.ndarray, cost: bool = True) -> StageArrays:
    """The :class:`StageArrays` at the position nodes of ``nodes`` and every velocity of ``velocities`` (n_vel, r).

    ``cost=False`` leaves the stage cost out (zero coefficients): for the
    forward pass, which needs only feasibility and the control maps (unless the
    problem bounds P, ``peak_bound``: the backends need P for that bound).
    """
    robot = problem.robot
    x_ok = position_ok(problem, nodes)
    W = np.ascontiguousarray(velocities, dtype=float)
    poly = nodes.poly
    ok = _speed_ok(W, x_ok, np.ascontiguousarray(poly.v0), np.ascontiguousarray(poly.v1), robot.velocity_limits())
    if cost or problem.peak_bound is not None:  # a bound on P needs P
        p0, p1, p2 = problem.criterion.quadratic(poly, W)
    else:
        n_pos, (n_vel, r) = ok.shape[0], W.shape
        p0, p1, p2 = np.zeros((n_pos, n_vel)), np.zeros((n_pos, n_vel, r)), np.zeros((n_pos, n_vel, r, r))
    return StageArrays(W, ok, p0, p1, p2, poly)


def weighted_torques(problem: Problem, velocity_bound, duration: float):
    """The quantities whose interpolation the DP relies on, for :meth:`DynamicsTable.mark_rough`.

    Returns ``values(rows)``: knot data rows (n, F) to the criterion's weighted torques (n, S, nv) — √w·τd
    for ``"disturbance"``, √w·τ for ``"torque"``, both (unit weights) for a user criterion — at S samples
    of the independent velocity and acceleration: 0 and ± ``velocity_bound`` (r,) [rad/s or m/s] along
    each axis, times 0 and ± the acceleration that reaches that speed in a quarter of ``duration`` [s].
    """
    robot, r = problem.robot, problem.redundancy.r
    nv = robot.nv
    criterion = problem.criterion
    bound = np.asarray(velocity_bound, dtype=float).reshape(r)
    directions = np.vstack([np.zeros(r), np.eye(r), -np.eye(r)])  # (1 + 2r, r)
    W = directions * bound
    A = directions * bound * 4.0 / duration
    w_samples = np.repeat(W, len(A), axis=0)  # every velocity with every acceleration
    a_samples = np.tile(A, (len(W), 1))
    if criterion.builtin:
        targets, scale = (criterion.target,), np.sqrt(np.asarray(criterion.weights, dtype=float))
    else:
        targets, scale = ("tau_d", "tau"), np.ones(nv)
    width = NodePolynomial.width(nv, r)

    def values(rows: np.ndarray) -> np.ndarray:
        poly = NodePolynomial.unpack(np.ascontiguousarray(rows[:, nv:nv + width]), nv, r)
        n = rows.shape[0]
        out = []
        for target in targets:
            evaluate = poly.disturbance if target == "tau_d" else poly.torque
            for w, a in zip(w_samples, a_samples):
                out.append(evaluate(np.broadcast_to(w, (n, r)), np.broadcast_to(a, (n, r))) * scale)
        return np.stack(out, axis=1)

    return values


def position_ok(problem: Problem, nodes: NodeData) -> np.ndarray:
    """Position nodes (n,) the DP may use: IK solved, every joint within its position limits, the clearance kept."""
    lower, upper = problem.robot.position_limits()
    ok = nodes.ok & np.all((nodes.coords >= lower - 1e-12) & (nodes.coords <= upper + 1e-12), axis=1)
    if nodes.slack is not None:  # the clearance margins
        ok &= np.all(nodes.slack >= 0.0, axis=1)
    return ok


#: Bisection steps of :func:`position_edges`: the boundary is placed within 2^-3 of a cell (at most 10: the
#: driver keeps the edges in float16, exact for multiples of 2^-10). Each step more is a knot-table query per
#: stage at points the table may have to solve exactly: 5 steps cost 0.15-0.25 s more than 3 on planar3's
#: backward pass (0.6 s); on 24 random-arm rows two objectives moved, by 0.1-0.4 % (docs/benchmarks.md).
EDGE_BISECTIONS = 3


def position_edges(problem: Problem, table: DynamicsTable, t: float, positions: np.ndarray,
                   x_ok: np.ndarray | None = None, close_folds: bool = False) -> np.ndarray:
    """Where the position rules hold in each cell of a line of positions (r = 1): fractions (n_pos, 2) [lo, hi].

    Row i is the cell from ``positions[i]`` to ``positions[i + 1]`` (n_pos, 1),
    regularly spaced, at time ``t`` [s]: [0, 1] where both nodes meet the rules
    of :func:`position_ok` (IK on the initial branch, joint position limits,
    clearance), [0, f] or [f, 1] where one does, f the boundary between them
    located by :data:`EDGE_BISECTIONS` bisections of the same rules on the
    knot table; [1, 0] (empty) where neither does, and on the last row. The
    r = 1 DP lands in a cell with infeasible corners only inside [lo, hi]: the
    boundary of a joint stop or of the inverse kinematics' reach is then met
    as it is, not half a cell past it (:mod:`jdt_pin.dp.backend_r1`).
    ``x_ok``: :func:`position_ok` at ``positions`` when already known.
    With ``close_folds`` a cell whose boundary is a fold of the inverse kinematics (past it the table has
    no solution, rather than a rule failing) is closed past its feasible node: towards a fold the dynamics
    grow without bound, which that node's value cannot tell, and a DP landing there may cost far more
    than the DP predicts (the driver's retry, :data:`~jdt_pin.dp.driver.RETRY`).
    """
    x = np.asarray(positions, dtype=float).reshape(-1)
    at_time = table.at_time(t)
    if x_ok is None:
        x_ok = position_ok(problem, table.nodes(t, x[:, None], at_time, dynamics=False))
    edges = np.tile([1.0, 0.0], (len(x), 1))
    a, b = x_ok[:-1], x_ok[1:]
    edges[:-1][a & b] = (0.0, 1.0)
    rows = np.flatnonzero(a != b)
    if len(rows):
        good = np.where(a[rows], 0.0, 1.0)  # the feasible node's fraction, and a point known to fail
        bad = 1.0 - good
        span = x[rows + 1] - x[rows]
        # whether the point known to fail is past the reach of the inverse kinematics (a fold), not a rule
        fold = (~table.nodes(t, (x[rows] + bad * span)[:, None], at_time, dynamics=False).ok if close_folds
                else np.zeros(len(rows), dtype=bool))
        for _ in range(EDGE_BISECTIONS):
            mid = 0.5 * (good + bad)
            # the feasible ends ride along: where the knot table solves them exactly, they warm-start the midpoints
            points = np.concatenate([x[rows] + good * span, x[rows] + mid * span])[:, None]
            data = table.nodes(t, points, at_time, dynamics=False)
            ok = position_ok(problem, data)[len(rows):]
            good, bad = np.where(ok, mid, good), np.where(ok, bad, mid)
            if close_folds:
                fold = np.where(ok, fold, ~data.ok[len(rows):])
        good = np.where(fold, np.where(a[rows], 0.0, 1.0), good)  # a fold's cell: closed past the node
        edges[rows] = np.where(a[rows, None], np.column_stack([np.zeros(len(rows)), good]),
                               np.column_stack([good, np.ones(len(rows))]))
    return edges


def _speed_ok(W, x_ok, v0, v1, v_limit):
    """Nodes (n_pos, n_vel) whose every joint speed |v0 + v1 w| is within its limit (and x_ok).

    A position row whose speeds are within the limits at the largest |w| of
    every axis (|v0| + |v1| max|w|, a bound that rounding respects too) is
    feasible at every velocity without evaluating each node.
    """
    n_x, n_w = v0.shape[0], W.shape[0]
    ok = np.zeros((n_x, n_w), dtype=bool)
    w_max = np.max(np.abs(W), axis=0)
    bound = np.abs(v0) + np.abs(v1) @ w_max  # (n_x, nv)
    everywhere = x_ok & np.all(bound <= v_limit, axis=1)
    ok[everywhere] = True
    rows = np.flatnonzero(x_ok & ~everywhere)
    if len(rows):
        v = v0[rows, None, :] + np.einsum("ikd,jd->ijk", v1[rows], W)  # (rows, n_w, nv)
        ok[rows] = np.all(np.abs(v) <= v_limit, axis=2)
    return ok
