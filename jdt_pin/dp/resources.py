"""What a solve will need, from the grid's sizes alone, before anything is allocated.

Every count comes from the grid's ranges without building an axis, so an
absurd grid (a step of 1e-9, a range of ±1e6 rad, dt = 1e-7 s) is measured
in microseconds and refused with its numbers, instead of failing with
numpy's ``Unable to allocate`` after minutes of work.

The memory figure adds what the solve allocates beyond the running process:
the knot table, the policy (2 bytes per node, uncompressed: the codes exist
so before compression), and two stages' node arrays with their temporaries.
It is an upper estimate: measured peaks (``scripts/bench_dp.py``) stay below
it (docs/benchmarks.md). The time figure uses per-node and per-knot costs
measured on a 2-core machine.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

from ..errors import ResourceError
from ..problem.grid import Grid
from ..problem.problem import Problem
from ..redundancy.polynomial import NodePolynomial
from .discretisation import enumerated_counts, table_bounds
from .table import DynamicsTable

#: The stage values are kept for the forward pass when they take at most this [bytes]
#: (:class:`~jdt_pin.dp.driver.Values`); above it the forward pass interpolates the policy alone.
VALUES_AT_MOST = 256 * 2**20


def keeps_values(n_stages: int, nodes_per_stage: int, bytes_per_node: int = 4) -> bool:
    """Whether a solve keeps its stage values for the forward pass: at most :data:`VALUES_AT_MOST`.

    ``bytes_per_node``: 4 (float32 values), 8 for r = 1 (and its float32 viability margins).
    """
    return bytes_per_node * n_stages * nodes_per_stage <= VALUES_AT_MOST


#: Backward-pass seconds per node, r = 1 (2.1e-7 on the paper grid, 5.1e-7 on planar3 default).
SECONDS_PER_NODE_R1 = 3e-7
#: Backward-pass seconds per (node, control) pair for r = 2 (planar4 default: 0.92 s for 6.7e7 pairs on
#: 2 threads); each further independent joint multiplies the interpolation corners by 4.
SECONDS_PER_TRANSITION_R2 = 1.4e-8
#: Knot-table seconds per knot (inverse kinematics and node polynomials: 0.16 ms on planar4, 0.18 ms on
#: the Panda, 0.11 ms where most knots are unreachable).
SECONDS_PER_KNOT = 1.8e-4
#: Node arrays alive at once: the stage being solved and the one being built.
STAGES_ALIVE = 2


class Needs(NamedTuple):
    """Sizes, memory [bytes] and time [s] of a solve (see the module docstring).

    Attributes:
        stages: N + 1 stage times.
        positions, velocities: Nodes per stage along position and velocity (products over the r axes).
        controls: Control combinations per node (0: real-valued, r = 1).
        knots: Knots of the dynamics table.
        memory: Bytes per part: ``knot_table``, ``policy``, ``stage_arrays`` and, where they are kept, ``values``.
        seconds: Estimated seconds per part: ``precompute``, ``backward``.
    """

    stages: int
    positions: int
    velocities: int
    controls: int
    knots: int
    memory: dict
    seconds: dict

    @property
    def nodes(self) -> int:
        """Nodes in all stages."""
        return self.stages * self.positions * self.velocities

    @property
    def total_memory(self) -> int:
        """Bytes the solve allocates, all parts."""
        return sum(self.memory.values())

    @property
    def total_seconds(self) -> float:
        """Estimated seconds of the precompute and the backward pass (the rest is small)."""
        return sum(self.seconds.values())

    def describe(self) -> str:
        """One line: the memory per part and the time."""
        parts = ", ".join(f"{name.replace('_', ' ')} {format_bytes(b)}" for name, b in self.memory.items())
        return (f"about {format_bytes(self.total_memory)} beyond the running process ({parts}); "
                f"about {self.total_seconds:.3g} s (precompute {self.seconds['precompute']:.2g} s, "
                f"backward pass {self.seconds['backward']:.2g} s, on a 2-core machine)")


def format_bytes(n: float) -> str:
    """``n`` bytes in MiB or GiB."""
    return f"{n / 2**30:.3g} GiB" if n >= 2**30 else f"{n / 2**20:.3g} MiB"


def estimate(problem: Problem, grid: Grid, candidates: int = 0) -> Needs:
    """The :class:`Needs` of solving ``problem`` on ``grid``, from counts alone.

    ``candidates``: the other ends the solve polishes (:mod:`jdt_pin.dp.candidates`): each one's policy
    (and stage values) is kept beside the DP's own, and costs a backward pass, plus one for the cost-to-come.
    """
    rmap = problem.redundancy
    r, nv = rmap.r, problem.robot.nv
    x0 = rmap.independent_coordinates(problem.q0)
    joints = [grid.joints[name] for name in rmap.independent_joints]
    positions = math.prod(g.position.count(anchor=float(x)) for g, x in zip(joints, x0))
    velocities = math.prod(g.velocity.count(anchor=0.0) for g in joints)
    counts = enumerated_counts(problem, grid)
    controls = math.prod(counts) if counts else 0
    n_steps, _ = grid.stages(problem.task.duration)
    per_stage = positions * velocities
    bounds = table_bounds(problem, grid)  # what the solve tabulates
    knots = DynamicsTable.count_knots(bounds, problem.task.duration, grid.knot_position_step, grid.knot_dt)
    width = nv + NodePolynomial.width(nv, r)
    if not counts:  # StageArrays (ok, p0..p2) and the kernel's Nodes (bounds, cost copies, c_ind), values, codes
        node_bytes = 1 + 3 * 8 + 1 + 2 * 8 + 3 * 8 + 8 + 8 + 2
        backward = per_stage * (n_steps + 1) * SECONDS_PER_NODE_R1
    else:  # ... and the torques on the velocity grid, the controls' landing scratch
        node_bytes = 1 + 8 * (1 + r + r * r) + 8 * (r + 2 * nv) + 8 + 8 + 2
        backward = per_stage * (n_steps + 1) * controls * SECONDS_PER_TRANSITION_R2 * 4.0 ** (r - 2)
    passes = 1 + candidates
    backward *= passes + (1 if candidates else 0)
    memory = {
        "knot_table": knots * (8 * width + 1),
        "policy": 2 * n_steps * per_stage * passes,
        "stage_arrays": STAGES_ALIVE * per_stage * node_bytes + positions * 8 * width * 4,
    }
    value_bytes = 8 if not counts else 4  # r = 1 keeps each stage's viability margins beside its values
    if keeps_values(n_steps, per_stage, value_bytes):  # the stage values, kept for the forward pass's guard
        memory["values"] = value_bytes * n_steps * per_stage * passes
    return Needs(n_steps + 1, positions, velocities, controls, knots, memory,
                 {"precompute": knots * SECONDS_PER_KNOT, "backward": backward})


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation on this machine (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def require_memory(needs: Needs, max_memory: float | None = None) -> None:
    """Refuse a solve whose :class:`Needs` exceed ``max_memory`` [bytes] or the available memory.

    Raises:
        ResourceError: With the estimate per part, the limit and what to change.
    """
    limit, what = (float(max_memory), "the limit you set (max_memory)") if max_memory is not None else (
        available_memory(), "the memory available on this machine")
    if limit is None or needs.total_memory <= limit:
        return
    biggest = max(needs.memory, key=needs.memory.get)
    fewer = "use fewer stages (a larger dt) or fewer position or velocity nodes (larger steps, narrower ranges)"
    advice = {
        "policy": fewer,
        "stage_arrays": "use fewer position or velocity nodes (larger steps, narrower ranges)",
        "values": fewer,
        "knot_table": "use a larger knot_position_step or knot_dt, or a narrower position range",
    }[biggest]
    raise ResourceError(
        f"the solve needs {needs.describe()}: more than {what}, {format_bytes(limit)}. "
        f"Grid: {needs.stages} stages x {needs.positions} positions x {needs.velocities} velocities = "
        f"{needs.nodes:.3g} nodes, {needs.knots:.3g} knots; the largest part is the "
        f"{biggest.replace('_', ' ')}: {advice}"
    )
