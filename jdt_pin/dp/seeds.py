r"""Local seeds: motions that need no global search, polished beside the DP's own.

The DP is global on its lattice, and the lattice is coarse where r >= 2
(20 stages, a few accelerations per joint). Its motion can then sit in a
worse basin of the discretised problem than a motion the lattice represents
poorly: measured on random 4R arms, an optimum that whips the wrist at
9.5 rad/s along the edge of the inverse kinematics' fold (the DP's grid
spans ±3.6 rad/s and ±9.5 rad/s², the motion needs 75 rad/s²), which a
local optimiser started from the held wrist finds and the DP does not, on
any grid measured. So the solve also polishes a few *seeds* — the
motions a user without a global method would start a local optimiser from —
and keeps the best (:func:`jdt_pin.dp.driver.solve`; ``meta.candidates``
says which won, so a seed's win is never mistaken for the DP's). For r = 1
the default is two seeds (:data:`SEEDS_R1`), polished after the DP's motion
has been checked against its prediction and its end against the cost-to-come
(so that a seed's win never stands in for those checks), where those checks
found that the lattice does not resolve the problem:

* ``"held"``: the independent joints held at their start values;
* ``"min_velocity"``, ``"local_disturbance"``, ``"local_torque"``: the
  independent joints' velocity of that local scheme
  (:func:`jdt_pin.schemes.local.run_baseline`) at the DP's samples,
  brought to rest on the last step, with constant acceleration per step
  (the DP's discretisation), so that the start is a motion of the same
  discretised problem. A scheme that diverges gives no seed.

A seed is polished only where its motion is valid as it stands (status ok,
which includes the grid's control range: :func:`jdt_pin.dp.polish.control_violation`):
repairing a start that breaks a constraint can take the polish tens of
seconds (the price of a start in the wrong place), and a seed is meant to
cost little. Except where no DP motion turns out valid while no constraint
empties a stage (:func:`fallback_seeds`): the lattice holds no motion (the
grid's velocity range, a discretisation and not a bound, may exclude every
motion within the bounds), or its motions and their polishes all break a
constraint. The seeds (for r = 1 the held joints and the local schemes' motions, :data:`FALLBACK`) are then
the only starts left, polished from wherever they stand.
"""

from __future__ import annotations

import numpy as np

from ..errors import ArgumentError, format_choices
from ..problem.problem import Problem

#: Every seed :func:`seed_motion` builds.
SEEDS = ("held", "min_velocity", "local_disturbance", "local_torque")
#: The seeds a solve polishes when it does not say, for r >= 2 (measured on random 4R arms: two of 24 rows won
#: by a seed, docs/benchmarks.md).
SEEDS_ND = ("held", "min_velocity", "local_disturbance")
#: The same for r = 1: the motions of local disturbance minimisation and of minimum-norm velocity, polished after
#: the checks of the DP's own motion, and only where they found that the lattice does not resolve the problem
#: (:func:`jdt_pin.dp.driver.flagged`: a missed prediction, a large polish gain, a lower valley of the
#: cost-to-come). Measured on random 3R arms with the shoulder independent (``scripts/bench_local.py
#: --independent 1``): seed 21 case 3 P2 121.85 -> 87.23 (local disturbance), seed 43 case 0 P2 218.30 ->
#: 199.20 (minimum velocity) and case 4 180.0 / 1372.5 (both the best local start's); the same objectives
#: elsewhere (24 rows with the elbow independent or in a vertical plane, with the first seed). Run on every solve
#: the first would cost planar3 0.14 s and the Panda 0.65 s (its polish stops in the DP's basin there).
SEEDS_R1 = ("local_disturbance", "min_velocity")
#: The seeds a solve polishes, from any complete motion, where no DP motion is valid and it does not say
#: (:func:`fallback_seeds`): the held joints, then :data:`SEEDS_R1`. Measured on random 3R arms with elbow stops
#: and the planar3 preset scaled to their duration (``scripts/bench_local.py --family stops --seed 12`` and
#: ``--seed 13``, ``--preset scaled``): the held seed won each of the eight rows where no DP motion was valid; in
#: a vertical plane (``--gravity --seed 53 --preset scaled``, case 3) the DP's motion crosses a fold, the held
#: seed breaks the limits and the minimum-velocity seed polishes to the best local start's 26385.1. A start that
#: cannot be repaired costs its polish 1.5-4 s: each seed is a few seconds more before a problem without a
#: motion is reported infeasible (most such problems empty a stage, and then no seed runs).
FALLBACK = ("held", *SEEDS_R1)
#: Largest integration step of a local scheme's seed [s]: an eightieth of a second (one step per sample on
#: planar3's 10 ms samples). The seed is only a start; on planar3, planar4 and the Panda its velocities agree
#: with 1 ms steps to 5.6e-5 rad/s (5 ms steps: 1.4e-6), at 0.4 to 0.5 of the time of 5 ms steps (feedback
#: gains 400 / 40: RK4 is stable to steps of about 0.1 s).
SEED_STEP = 0.0125
#: The same for ``"local_torque"`` [s], whose null-space velocities grow (the scheme is unstable on long
#: paths): its integration error grows with them (2.1e-4 rad/s on planar4 with 12.5 ms steps, 1.4e-6 with 5 ms).
UNSTABLE_SEED_STEP = 5e-3


def seed_names(problem: Problem, seeds) -> tuple[str, ...]:
    """The seeds a solve of ``problem`` polishes: ``seeds`` (names, or a comma-separated string), or the default.

    None: :data:`SEEDS_ND` for r >= 2, :data:`SEEDS_R1` for r = 1; ``()`` or ``"none"``: none.

    Raises:
        ArgumentError: An unknown seed name, or ``seeds`` that is not a sequence of names.
    """
    if seeds is None:
        return SEEDS_ND if problem.redundancy.r >= 2 else SEEDS_R1
    if isinstance(seeds, str):
        seeds = () if seeds.strip() in ("", "none") else tuple(s.strip() for s in seeds.split(","))
    try:
        names = tuple(seeds)
    except TypeError:
        raise ArgumentError(f"seeds must be a sequence of names from {format_choices(SEEDS)}, got {seeds!r}") from None
    unknown = [s for s in names if s not in SEEDS]
    if unknown:
        raise ArgumentError(f"unknown seed(s) {', '.join(map(repr, unknown))}; valid choices: "
                            f"{format_choices(SEEDS)} (or 'none')")
    return tuple(dict.fromkeys(names))  # each once, in the order given


def seeds_to_polish(problem: Problem, seeds, polish) -> tuple[str, ...]:
    """The seeds a solve with ``polish`` (its ``polish`` argument) polishes: :func:`seed_names`, or none.

    Seeds are polished: without the polish, or for a peak criterion (which is not polished), there are
    none; asking for some there is an error. With the continuous polish the default for r = 1 is none: the
    motions compete on the reported objective (the samples' left-rectangle sum), not on the integral that
    polish lowers.

    Raises:
        ArgumentError: As :func:`seed_names`, or seeds asked for (``seeds`` not None) that would not be polished.
    """
    names = seed_names(problem, seeds)
    if not polish or problem.criterion.peak:
        if names and seeds is not None:
            raise ArgumentError("seeds are polished: they need the polish on and an integral criterion "
                                f"(got polish={polish!r}, criterion {problem.criterion.name!r})")
        return ()
    if seeds is None and polish == "continuous" and problem.redundancy.r == 1:
        return ()  # motions compete on the reported objective (the samples' sum), which this polish does not lower
    return names


def fallback_seeds(problem: Problem, seeds, polish) -> tuple[str, ...]:
    """The seeds a solve polishes where no DP motion is valid while no constraint empties a stage.

    The DP's grid bounds its velocities to a range that a motion within the grid's control range may
    need to leave (a fast wrist on a short task), and the lattice may then hold no motion where one
    exists, or only motions whose polishes still break a constraint; the seeds are then the only
    starts left, and are polished even where they break a constraint (:func:`jdt_pin.dp.driver.solve`).
    They are :func:`seeds_to_polish`'s, or :data:`FALLBACK` where those are the default of r = 1;
    asked-for seeds (``seeds`` not None) are kept as they are, ``()`` or ``"none"`` included. Without
    the polish, or for a peak criterion: none.
    """
    names = seeds_to_polish(problem, seeds, polish)
    if seeds is not None or not polish or problem.criterion.peak or problem.redundancy.r >= 2:
        return names
    return FALLBACK


def motion_from_velocities(x0: np.ndarray, w: np.ndarray, dt: float):
    """(x, w, a), each (N + 1, r), of the velocities ``w`` on the DP's discretisation from ``x0``.

    The velocity is brought to rest at the last sample (as every DP motion), the acceleration is constant
    on each step of ``dt`` [s] and the positions follow from it.
    """
    w = np.array(w, dtype=float)
    w[-1] = 0.0
    a = np.vstack([np.diff(w, axis=0) / dt, np.zeros((1, w.shape[1]))])
    x = np.empty_like(w)
    x[0] = x0
    for k in range(len(w) - 1):
        x[k + 1] = x[k] + w[k] * dt + 0.5 * a[k] * dt * dt
    return x, w, a


def seed_motion(problem: Problem, times: np.ndarray, name: str):
    """The seed ``name``'s motion (x, w, a), each (N + 1, r), on the samples ``times``; None if its scheme diverged.

    Units: rad or m, rad/s or m/s, rad/s² or m/s² (module docstring for each seed).
    """
    rmap = problem.redundancy
    n, r = len(times), rmap.r
    x0 = rmap.independent_coordinates(problem.q0)
    if name == "held":
        return np.tile(x0, (n, 1)), np.zeros((n, r)), np.zeros((n, r))
    from ..schemes.local import run_baseline

    baseline = run_baseline(problem, name, n_samples=n, dt=UNSTABLE_SEED_STEP if name == "local_torque" else SEED_STEP)
    if len(baseline.t) != n or not np.allclose(baseline.t, times, rtol=0.0, atol=1e-9 * times[-1]):
        return None
    return motion_from_velocities(x0, baseline.qd[:, rmap.independent_index], float(times[1] - times[0]))
