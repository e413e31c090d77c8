r"""Other ends of the motion: where else the DP could stop, from its cost-to-come.

A coarse grid (r >= 2 above all) ranks nearby corridors unreliably: the
DP's own motion may sit in a worse basin of the discretised problem than a
motion that ends elsewhere, and the polish only finds the optimum of the
basin it starts in. The solve therefore also polishes a few other DP
motions, each one the DP's optimum *with its end restricted* to one
candidate rest position (:func:`near`), and keeps the best by the
evaluator's objective (:func:`jdt_pin.dp.driver.solve`).

The candidates come from the **cost-to-come** C_k(x, w): the least cost of
a motion from the start to the state (x, w) at t_k. The backward kernel
computes it unchanged, run forward in time on the negated velocity w̃ = -w:
the state (x, w) at t_{k+1} reached with acceleration a came from
(x - w dt + a dt²/2, w - a dt), i.e. from (x + w̃ dt + a dt²/2, w̃ + a dt) in
w̃, the kernel's own landing rule. Its node data (limits, torques, P) are
those of the physical state (x, w) at t_{k+1}, so the stage cost is taken
at the later node (a right rectangle): the figure only ranks ends, and each
end's motion is then solved by the DP proper.

The candidate ends are the rest positions where C_N has a local minimum over
the position grid (no lower neighbour among the 3^r - 1), lowest first.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter

from ..errors import ArgumentError
from ..problem.problem import Problem
from ..progress import progress_bar
from .discretisation import StateGrid
from .stage import build_stage
from .table import DynamicsTable

#: Other ends polished besides the DP's own for r >= 2 when a solve does not say (r = 1: none in the same
#: backward pass; the returned motion's end is checked against the cost-to-come afterwards, and the DP solved
#: to another end only where a lower valley calls for it: :func:`other_valley`, ``jdt_pin.dp.driver``).
CANDIDATES_ND = 3


def candidate_count(problem: Problem, candidates: int | None) -> int:
    """How many other ends a solve of ``problem`` polishes: ``candidates``, or the default for its r when None.

    Raises:
        ArgumentError: ``candidates`` is not a non-negative integer.
    """
    if candidates is None:
        return CANDIDATES_ND if problem.redundancy.r >= 2 else 0
    if isinstance(candidates, bool) or not isinstance(candidates, (int, np.integer)) or candidates < 0:
        raise ArgumentError(f"candidates must be a non-negative integer (0: the DP's own motion only), "
                            f"got {candidates!r}")
    return int(candidates)


def cost_to_come(problem: Problem, lattice: StateGrid, backend, table: DynamicsTable,
                 progress: bool = False, kept=None) -> np.ndarray:
    """C_N at rest (n_pos,): the DP's least cost from the start to rest at each position node at T (inf: none).

    The backward kernel run forward in time on the negated velocities (module docstring); ``progress``: a bar;
    ``kept(k)``: the position nodes' data at ``lattice.times[k]`` where a backward pass kept it (else None).
    """
    N, times = lattice.n_steps, lattice.times
    bar = progress_bar(progress, N, "cost-to-come (other ends)")
    C = np.full(lattice.shape, np.inf)
    C[lattice.start, lattice.rest] = 0.0
    unused = np.zeros(lattice.shape[0], dtype=bool)
    for k in range(N):
        data = kept(k + 1) if kept is not None else None
        data = table.nodes(times[k + 1], lattice.positions) if data is None else data
        nodes = backend.prepare(build_stage(problem, data, -lattice.velocities))
        C, _, _ = backend.backward(nodes, C, False, unused)
        bar.update(1)
    bar.close()
    return C[:, lattice.rest].copy()


def candidate_ends(problem: Problem, lattice: StateGrid, backend, table: DynamicsTable, land: np.ndarray,
                   count: int, progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``count`` rest positions (M, r) where the cost-to-come has a local minimum, and its values (M,).

    ``land`` (n_pos,): where the arm may come to rest at T; ``progress``: a bar for the cost-to-come.
    """
    if count == 0:
        return np.zeros((0, lattice.r)), np.zeros(0)
    J = np.where(land, cost_to_come(problem, lattice, backend, table, progress), np.inf)
    counts = tuple(len(a) for a in lattice.position_axes)
    lowest = minimum_filter(J.reshape(counts), size=3, mode="nearest").reshape(-1)
    minima = np.flatnonzero(np.isfinite(J) & (J <= lowest))
    order = minima[np.argsort(J[minima], kind="stable")][:count]
    return lattice.positions[order].copy(), J[order]


def near(lattice: StateGrid, end: np.ndarray) -> np.ndarray:
    """The position nodes (n_pos,) within one grid step of ``end`` (r,) along every axis."""
    steps = np.array([a[1] - a[0] if len(a) > 1 else np.inf for a in lattice.position_axes])
    return np.all(np.abs(lattice.positions - end) <= steps * (1 + 1e-9), axis=1)


def other_valley(come: np.ndarray, positions: np.ndarray, end: float) -> tuple[int | None, int | None]:
    """The valley of the cost-to-come at rest (r = 1) that a motion's end lies in, and the lowest one below it.

    ``come`` (n_pos,): C_N at rest (inf: unreachable or no rest); ``positions`` (n_pos,): the position nodes
    [rad or m], ascending; ``end``: the motion's end position. A node's valley is the local minimum that a
    descent from it reaches (to the lower neighbour while one is lower). Returns the index of the end's valley
    (the nearest finite node's; None: no node is reachable) and of the lowest local minimum strictly below it
    (None: there is none, the end's valley is the lowest).
    """
    finite = np.isfinite(come)
    if not finite.any():
        return None, None
    i = int(np.argmin(np.where(finite, np.abs(positions - end), np.inf)))
    while True:
        lower = [j for j in (i - 1, i + 1) if 0 <= j < len(come) and come[j] < come[i]]
        if not lower:
            break
        i = min(lower, key=lambda j: come[j])
    padded = np.concatenate([[np.inf], come, [np.inf]])
    minima = np.flatnonzero(finite & (come <= padded[:-2]) & (come <= padded[2:]))
    below = minima[come[minima] < come[i]]
    return i, (int(below[np.argmin(come[below])]) if len(below) else None)
