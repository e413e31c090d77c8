r"""A grid derived from the problem itself: its joint limits, its initial configuration, its duration.

The preset ``auto`` of every problem (and ``default`` when a problem file
defines no grid) is built here, so that a new robot or task can be solved
without tuning a grid, and a shipped preset never has to be copied to a
problem it was not made for. Per independent joint (coordinate x, start x0,
duration T):

* position: the joint's limits, within one turn around the start for a
  revolute joint ([x0 - π, x0 + π]); a prismatic joint without limits gets
  x0 ± 1 m. Step: the range / ``POSITION_NODES`` (r = 1). With one
  independent joint, a limit that ends the range is passed by one step: the
  nodes are anchored at x0, so the last node inside could lie up to a step
  short of the limit, and a motion that rides the joint's stop would be held
  that far from it; with a node beyond, the DP's position edges
  (:func:`jdt_pin.dp.stage.position_edges`) place the stop inside that cell
  (docs/benchmarks.md);
* velocity: ± w_max, w_max = min(speed limit, ``SPEED_FACTOR`` × half the
  position range / T) — a quintic move across half the range peaks at
  1.875 × its mean speed; step: 2 w_max / ``VELOCITY_NODES``;
* control: torque control ± the joint's effort limit (the control is
  real-valued for r = 1, so the range costs nothing but a bound; without a
  finite limit, 1e4 N·m or N); acceleration control ± 4 w_max / T; for r ≥ 2
  in ``CONTROL_NODES`` steps;
* time: T / ``STAGES``; knots every range / 60 in x and T / 20 in t.

r ≥ 2 gets fewer nodes per axis (the lattice grows as their product):
``ND_NODES`` positions and controls, and ``ND_STAGES`` stages. Its
velocity step is what the largest acceleration adds in one step,
a_max · dt = 4 w_max / ``ND_STAGES`` (so ``ND_STAGES`` / 2 steps across
±w_max): the r ≥ 2 DP interpolates its landing states, a landing is
feasible only where every corner is, and the last step must stop from a
velocity node within the control bounds — with a coarser velocity step no
node but w = 0 could ever stop, and the DP could only hold the joints still.
"""

from __future__ import annotations

import math

import numpy as np

from .grid import Grid, JointGrid, Range

STAGES = 100
POSITION_NODES = 120
VELOCITY_NODES = 80
SPEED_FACTOR = 2.0
#: r >= 2: stages, and (position, velocity, control) steps per axis (velocity: see the module docstring).
ND_STAGES = 20
ND_NODES = (32, ND_STAGES // 2, 8)
#: Torque range [N·m or N] for a joint without a finite effort limit.
UNBOUNDED_EFFORT = 1e4


def auto_grid(robot, independent_joints, x0, duration: float, control_type: str) -> Grid:
    """The ``auto`` grid of a problem (module docstring); ``x0``: the independent joints' initial coordinates."""
    lower, upper = robot.position_limits()
    vlim = robot.velocity_limits()
    effort = robot.effort_limits()
    r = len(independent_joints)
    n_x, n_w, n_u = (POSITION_NODES, VELOCITY_NODES, 1) if r == 1 else ND_NODES
    joints = {}
    ranges = []
    for name, x in zip(independent_joints, np.atleast_1d(x0)):
        i = robot.joint_index(name)
        revolute = robot.joint_kinds[i] != "prismatic"
        reach = math.pi if revolute else 1.0
        lo = max(float(lower[i]), x - reach) if np.isfinite(lower[i]) else x - reach
        hi = min(float(upper[i]), x + reach) if np.isfinite(upper[i]) else x + reach
        step = (hi - lo) / n_x
        w_max = SPEED_FACTOR * 0.5 * (hi - lo) / duration
        if np.isfinite(vlim[i]) and vlim[i] > 0:
            w_max = min(w_max, float(vlim[i]))
        if control_type == "torque":
            u_max = float(effort[i]) if np.isfinite(effort[i]) and effort[i] > 0 else UNBOUNDED_EFFORT
        else:
            u_max = 4.0 * w_max / duration
        ranges.append(hi - lo)
        if r == 1:  # a node past each limit that ends the range (module docstring)
            lo, hi = lo - (step if lo > x - reach else 0.0), hi + (step if hi < x + reach else 0.0)
        joints[name] = JointGrid(Range(lo, hi, step), Range(-w_max, w_max, 2 * w_max / n_w),
                                 Range(-u_max, u_max, 2 * u_max / max(n_u, 1)))
    stages = STAGES if r == 1 else ND_STAGES
    return Grid(joints, duration / stages, knot_position_step=min(ranges) / 60, knot_dt=duration / 20)

