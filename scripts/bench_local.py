"""The DP (+ polish) against a multi-start local optimiser on planar 3R problems it was not tuned on.

    python scripts/bench_local.py [--cases 12] [--seed 1] [--preset auto]

Each case draws a planar 3R arm (link lengths 0.5-1.2 m, masses 2-12 kg,
horizontal plane), a start configuration, an end point 0.2-0.7 of the arm's
reach away (the straight line between them well inside the workspace) and a
duration of 0.5-2 s; the wrist (joint3) is independent, its torque the
control (``--gravity``: a vertical plane instead; ``--independent 1`` or ``2``: the shoulder or the
elbow independent instead; ``--control acceleration``). Both criteria are solved:

* ``dp``: the DP alone, on the grid ``--preset`` (``auto``: derived from the
  problem, :mod:`jdt_pin.problem.auto`; ``scaled``: the shipped planar3
  ``default`` preset with its time step and knots scaled to the duration
  and its velocity range scaled by 1.01 s / T);
* ``dp+polish``: the result of ``jdt_pin.solve`` (the DP, then the local polish; for r = 2 also its
  other ends and its seeds, :mod:`jdt_pin.dp.seeds`, each polished), and ``returned``: which of them
  the solve returned (``own``, ``end k``, ``other end`` (r = 1: the end its cost-to-come ranks lower,
  ``own (other tried)`` where that one lost) or ``seed NAME``). The seeds are three of the local starts
  below (the held start and the two schemes' motions), so a row a seed wins ties with them by
  construction: the summary also counts the rows a DP motion (own or end) wins alone;
* ``local``: the same local SQP (:func:`jdt_pin.dp.polish.polish`) started
  from motions that need no global search — the wrist held (zero
  acceleration), quintic wrist moves of -1, -0.5, +0.5 and +1 rad, and
  from the wrist motions of two local schemes (minimum-norm velocity and
  local disturbance minimisation, :mod:`jdt_pin.schemes.local`), and the
  best of these seven.

All three are evaluated by the same evaluator on the same samples (the
grid's stages): the objective is the left-rectangle ∫P dt of the Pinocchio
re-evaluation, or with ``--objective continuous`` the integral along the
continuous motion (3-node Gauss-Legendre per interval, Pinocchio), which
the polish and the local optimiser then minimise. Prints one row per case and criterion, then the share of rows
where the DP + polish is within 0.5 % of (or below) the best local optimum (a row the solve leaves without a
valid motion while a local start has one is a loss, +inf %; one that no method solves is left out).
``--solve-only`` leaves out the local starts and IPOPT (the rows then hold the solve's figures alone): for
comparing two versions of the solver on the same cases.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from ipopt_reference import ipopt_reference  # noqa: E402
from make_planar_arm_urdf import planar_arm_urdf  # noqa: E402

from jdt_pin import load_problem, solve  # noqa: E402
from jdt_pin.analysis.local import start_motion  # noqa: E402
from jdt_pin.analysis.motion import continuous_integrals  # noqa: E402
from jdt_pin.dp.polish import polish  # noqa: E402
from jdt_pin.dp.seeds import seed_motion  # noqa: E402
from jdt_pin.dp.table import DynamicsTable  # noqa: E402
from jdt_pin.problem.file import problem_from_dict  # noqa: E402
from jdt_pin.problem.grid import JointGrid, Range  # noqa: E402
from jdt_pin.results.evaluate import evaluate_motion, problem_meta  # noqa: E402
from jdt_pin.version import library_versions  # noqa: E402

MOVES = (0.0, -1.0, -0.5, 0.5, 1.0)  # [rad] wrist travel of the local starts (0: held)
BASELINES = ("min_velocity", "local_disturbance")  # local schemes whose wrist motion is a start too


def fk(lengths, q):
    """Planar forward kinematics of the tip [m]."""
    angles = np.cumsum(q)
    return np.array([np.dot(lengths, np.cos(angles)), np.dot(lengths, np.sin(angles))])


#: Problem families: "arms" (3R, wrist independent), "stops" (the same with an elbow stop near the
#: start, which splits the wrist's motions into corridors), "r2" (4R, the last two joints independent),
#: "r2-stops" (the same 4R arms with an elbow stop).
FAMILIES = ("arms", "stops", "r2", "r2-stops")


def draw_case(rng, family="arms"):
    """(lengths, masses, q0, end point, duration, joint limits or None, independent joints) of one random case."""
    n = 4 if family.startswith("r2") else 3
    while True:
        lengths = rng.uniform(0.4, 1.0, n) if n == 4 else rng.uniform(0.5, 1.2, n)
        masses = rng.uniform(2.0, 12.0, n)
        q0 = np.concatenate([[rng.uniform(-math.pi, math.pi), rng.choice([-1, 1]) * rng.uniform(0.4, 2.2)],
                             rng.uniform(-1.4, 1.4, n - 2)])
        start = fk(lengths, q0)
        reach = lengths.sum()
        direction = rng.normal(size=2)
        end = start + direction / np.linalg.norm(direction) * rng.uniform(0.2, 0.7) * reach
        line = start + np.linspace(0.0, 1.0, 50)[:, None] * (end - start)
        radius = np.linalg.norm(line, axis=1)
        inner = max(0.0, lengths.max() - (lengths.sum() - lengths.max()))
        if np.all((radius > inner + 0.15 * reach) & (radius < 0.85 * reach)):  # the whole line well inside
            limits = None
            if family.endswith("stops"):  # the elbow may not move more than 0.05-0.4 rad to one side of its start
                gap = rng.uniform(0.05, 0.4)
                limits = [None, (q0[1] - gap, math.pi) if rng.random() < 0.5 else (-math.pi, q0[1] + gap)]
                limits += [None] * (n - 2)
            independent = [f"joint{i}" for i in range(3, n + 1)] if n == 4 else ["joint3"]
            return lengths, masses, q0, end, float(rng.uniform(0.5, 2.0)), limits, independent


def build(folder: Path, case, index: int, gravity=False, control="torque", independent_joint=None):
    """The case's problem.

    ``gravity``: the arm moves in a vertical plane (g = 9.81 m/s² along -y); ``control``: the independent
    joints' control; ``independent_joint``: the 3R arm's independent joint (1, 2 or 3) instead of the wrist.
    """
    lengths, masses, q0, end, duration, limits, independent = case
    if independent_joint is not None:
        if len(independent) != 1:
            raise SystemExit("--independent is for the 3R families (arms, stops)")
        independent = [f"joint{independent_joint}"]
    (folder / f"arm{index}.urdf").write_text(planar_arm_urdf(f"arm{index}", lengths.tolist(), masses.tolist(),
                                                             limits=limits))
    spec = {
        "name": f"case{index}", "robot": {"urdf": f"arm{index}.urdf", "ee_frame": "tool",
                  "gravity": [0.0, -9.81, 0.0] if gravity else False},
        "initial": {"unit": "rad", "joints": {f"joint{i + 1}": float(v) for i, v in enumerate(q0)}},
        "task": {"kind": "planar", "waypoints": ["initial", end.tolist()], "duration": duration,
                 "scaling": "quintic"},
        "redundancy": {"independent_joints": independent},
        "optimisation": {"criterion": "disturbance", "control": control, "effort_limits": False,
                         "terminal_position": "free"},
    }
    return problem_from_dict(spec, base_dir=folder)


def scaled_default(problem):
    """The shipped planar3 default preset scaled to this problem's duration."""
    base = load_problem("planar3").grid("default")
    factor = 1.01 / problem.task.duration
    g = base.joints["joint3"]
    joint = JointGrid(g.position, Range(g.velocity.lower * factor, g.velocity.upper * factor, g.velocity.step * factor),
                      g.control)
    name = problem.redundancy.independent_joints[0]
    return replace(base, joints={name: joint}, dt=base.dt / factor, knot_dt=base.knot_dt / factor)


def local_best(problem, grid, objective="samples"):
    """Best polish over the starts of :data:`MOVES` (objective, index of the start); inf when none converged."""
    rmap = problem.redundancy
    N, dt = grid.stages(problem.task.duration)
    times = dt * np.arange(N + 1)
    x0 = rmap.independent_coordinates(problem.q0)
    ranges = [[grid.joints[n].position.lower, grid.joints[n].position.upper] for n in rmap.independent_joints]
    table = DynamicsTable(rmap, problem.q0, ranges, problem.task.duration, grid.knot_position_step,
                          grid.knot_dt, clearance=problem.clearance)  # shared by the starts
    best = (math.inf, "-")
    motions = [(f"{move:+g} rad", start_motion(times, x0, np.full(rmap.r, move))) for move in MOVES]  # every joint
    for method in BASELINES:  # the independent velocity of a local scheme, brought to rest in the last step
        motion = seed_motion(problem, times, method)
        if motion is not None:
            motions.append((method, motion))
    for name, (x, w, a) in motions:
        start = evaluate_motion(problem, times, x, w, a, problem_meta(problem, "local-start"))
        try:
            result = polish(problem, start, grid, table, objective=objective)
        except Exception as exc:  # a start the polish cannot take (e.g. infeasible): skip it
            print(f"    start {name}: {exc}", file=sys.stderr)
            continue
        if result.ok and result.meta.polish.accepted and measure(problem, result, objective) < best[0]:
            best = (measure(problem, result, objective), name)
    return best


def ipopt_best(problem, grid):
    """The CasADi + IPOPT transcription from the held start (:mod:`ipopt_reference`), evaluated; inf if it fails."""
    try:
        ref = ipopt_reference(problem, grid)
    except Exception as exc:  # no valid motion from that start
        print(f"    IPOPT: {exc}", file=sys.stderr)
        return math.inf
    return ref.result.objective if ref.result.ok and ref.status == "solved" else math.inf


def returned(result):
    """Which motion the solve returned: the DP's own end, another end ("end k") or a seed ("seed NAME").

    r = 1: "other end" where the cost-to-come check's end was returned, "own (other tried)" where it was
    solved and lost (``meta.other_end``).
    """
    info = result.meta.candidates or {}
    if info.get("chosen_seed"):
        return f"seed {info['chosen_seed']}"
    check = result.meta.other_end or {}
    if check.get("other"):
        return "other end" if check["chosen"] == "other" else "own (other tried)"
    return "own" if info.get("chosen") is None else f"end {info['chosen'] + 1}"


def best_dp_motion(result):
    """The lowest ok objective among the solve's DP motions (own end and other ends, polished), seeds left out."""
    info = result.meta.candidates
    if not info:
        return result.objective if result.ok else math.inf
    rows = [info["own"]] + info["ends"]
    return min((row["objective"] for row in rows if row["status"] == "ok"), default=math.inf)


def measure(problem, result, objective):
    """The figure compared: the result's objective (samples) or its integral along the continuous motion."""
    return result.objective if objective == "samples" else continuous_integrals(problem, result).objective


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=12)
    parser.add_argument("--skip", type=int, default=0, help="draw but do not run the first SKIP cases")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--preset", default="auto", choices=("auto", "scaled"))
    parser.add_argument("--objective", default="samples", choices=("samples", "continuous"),
                        help="what the polish and the local optimiser minimise (and the table compares)")
    parser.add_argument("--family", default="arms", choices=FAMILIES,
                        help="arms: 3R, wrist independent; stops: the same with an elbow stop; r2: 4R, r = 2; "
                             "r2-stops: 4R with an elbow stop")
    parser.add_argument("--gravity", action="store_true", help="the arms move in a vertical plane (g along -y)")
    parser.add_argument("--control", default="torque", choices=("torque", "acceleration"),
                        help="the independent joints' control")
    parser.add_argument("--independent", type=int, choices=(1, 2, 3), default=None,
                        help="the 3R arm's independent joint (default: the wrist, 3)")
    parser.add_argument("--no-ipopt", action="store_true", help="leave out the CasADi + IPOPT reference")
    parser.add_argument("--solve-only", action="store_true",
                        help="only the DP + polish (no local starts, no IPOPT): to compare two versions of the solver")
    parser.add_argument("--candidates", type=int, default=None,
                        help="other ends the solve polishes (default: the solve's own, 3 for r >= 2, 0 for r = 1)")
    parser.add_argument("--seeds", default=None,
                        help="local seeds the solve polishes beside the DP's motion (comma-separated names, or "
                             "'none'; default: the solve's own)")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    use_ipopt = not args.no_ipopt and not args.solve_only and args.objective == "samples"
    rows, dp_rows = [], []  # dp_rows: the same ratio for the best DP motion (own or other end) alone
    print(f"{library_versions()}\n")
    print("| case | T [s] | criterion | DP | DP + polish | returned | best local (start) | IPOPT (held start) | "
          "(DP + polish) / best - 1 | solve [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for index in range(args.cases):
            case = draw_case(rng, args.family)
            if index < args.skip:
                continue
            base = build(Path(tmp), case, index, gravity=args.gravity, control=args.control,
                         independent_joint=args.independent)
            for criterion in ("disturbance", "torque"):
                problem = base.with_criterion(criterion)
                grid = problem.grid("auto") if args.preset == "auto" else scaled_default(problem)
                start = time.perf_counter()
                result = solve(problem, grid, polish=args.objective, candidates=args.candidates, seeds=args.seeds)
                elapsed = time.perf_counter() - start
                dp = (solve(problem, grid, polish=False, candidates=args.candidates, seeds=args.seeds)
                      if args.objective == "continuous" else None)
                own = (result.meta.candidates or {}).get("own")
                dp = measure(problem, dp, "continuous") if dp is not None and dp.ok else (
                    own["objective_before"] if own else
                    result.meta.polish.objective_before if result.meta.polish else result.objective)
                dp = math.nan if dp is None else dp  # the DP's lattice held no motion (a seed may be returned)
                local, which = (math.inf, "-") if args.solve_only else local_best(problem, grid, args.objective)
                ipopt = ipopt_best(problem, grid) if use_ipopt else math.inf
                best = min(local, ipopt)
                value = measure(problem, result, args.objective) if result.ok else math.nan
                # a solve without a valid motion where a local start has one is a loss (inf), not a row left out
                ratio = (value / best - 1 if result.ok else math.inf) if math.isfinite(best) else math.nan
                rows.append(ratio)
                dp_rows.append(best_dp_motion(result) / best - 1 if math.isfinite(best) else math.nan)
                print(f"| {index} | {case[4]:.2f} | {criterion} | {dp:.6g} | "
                      f"{f'{value:.6g}' if result.ok else result.status} | {returned(result)} | "
                      f"{local:.6g} ({which}) | "
                      f"{f'{ipopt:.6g}' if use_ipopt else '-'} | {ratio:+.3%} | {elapsed:.2f} |", flush=True)
    valid = [r for r in rows if not math.isnan(r)]
    if not valid:
        return 0
    within = sum(r <= 0.005 for r in valid)
    print(f"\nDP + polish within 0.5 % of the best local optimum (or below it): {within} of {len(valid)} "
          f"({len(rows) - len(valid)} rows without a comparison: no local start solved them either; "
          f"{sum(math.isinf(r) for r in valid)} where only a local start has a valid motion); "
          f"median ratio {statistics.median(valid):+.3%}, "
          f"worst {max(valid):+.3%}, best {min(valid):+.3%}")
    alone = [r for r in dp_rows if not math.isnan(r)]
    if alone != valid:
        print(f"the best DP motion alone (own or other end, polished; the seeds left out): "
              f"{sum(r <= 0.005 for r in alone)} of {len(alone)} within 0.5 %, worst {max(alone):+.3%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
