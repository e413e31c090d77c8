"""The ``jdt`` command line.

Subcommands:

* ``jdt init SOURCE --ee FRAME --task KIND --to X Y [Z]``: write a starter problem file,
  every choice (locked joints, the independent joint, the start) explained in a comment.
* ``jdt robots``: the example-robot-data robots, with their joints, inertias and mimic joints.
* ``jdt robot SOURCE [--ee FRAME]``: load a URDF or example-robot-data robot
  (``erd:NAME`` or ``file:PATH`` to say which), list its joints and frames
  (without ``--ee``: the frames on the last links, likely end effectors), and
  print its constant inertia D-hat.
* ``jdt solve PROBLEM [--criterion C] [--preset P] [-o OUT.npz] [--quiet]``:
  solve a problem file (or a shipped problem by name, e.g. ``planar3``) with
  the global DP and save the result; C is a criterion's name or the bounded
  form ``NAME<=B`` (minimise ∫P dt subject to P <= B at every sample).
* ``jdt info OUT.npz``: print a saved result's summary.
* ``jdt export OUT.npz --csv [FILE.csv]``: write a result's time series as CSV.
* ``jdt plot OUT.npz [OTHER.npz ...] [--out DIR]``: the paper's figures for saved results.
* ``jdt animate OUT.npz [OTHER.npz] [--html FILE.html]``: play results in the browser
  (MeshCat, live), or write a standalone offline HTML animation.
* ``jdt study PROBLEM [--preset P] [--out DIR] [--docs DIR]``: a robot's study:
  both criteria, one table, figures, an offline animation.
* ``jdt paper [--preset default|paper]``: the paper's study end to end (with
  the verdict on its claims).
* ``jdt check PROBLEM [--preset P]``: look a problem over before solving it.
* ``jdt simulate OUT.npz [--wn W] [--zeta Z]``: independent-joint-control simulation.
* ``jdt compare A.npz B.npz ...``: one table of several results, and an overlay figure.
* ``jdt study PROBLEM --against-local K [--criterion C] [--peak-bound B] [--figure F]``: DP, DP + polish and
  local optimisation (held start, best of K) on one table; for a peak criterion, the DP against the integral's
  optimum.
* ``jdt sweep SWEEP.toml [-o DIR] [--scheduler ADDRESS] [--workers N] [--resume]``: solve a sweep's
  jobs on Dask (:mod:`jdt_pin.sweep`), a table of one row per job; ``jdt sweep-report DIR``: its figures
  and summary.

``main(argv=None)`` returns the exit status, so tests call it in-process:
0 done; 1 the problem is infeasible (the reason is printed; a result file
is still written) or ``jdt check`` found problems; 2 bad input, reported on
one line before any long work; 3 an internal error (a bug: the traceback is
printed); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import tempfile
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import interrupts
from ..errors import (
    EXIT_BAD_INPUT,
    EXIT_INFEASIBLE,
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    EXIT_OK,
    ArgumentError,
    InternalError,
    JdtPinError,
    ResultError,
    caused_by_interrupt,
)

#: Smallest integration step `jdt simulate` accepts [s] (a 1 s motion is then 1e5 steps).
MIN_SIM_STEP = 1e-5
#: ``jdt solve --criterion``: jdt_pin.problem.criteria.BUILTIN_CRITERIA (not imported here: a fast start).
SOLVE_CRITERIA = ("disturbance", "torque", "peak_disturbance", "peak_torque")
PRESET_HELP = "grid preset of the problem file, or auto (derived from the problem) [default: default]"
#: ``--criterion``'s help: a name, or the bounded form NAME<=B of an integral criterion.
CRITERION_HELP = ("override the file's criterion: " + ", ".join(SOLVE_CRITERIA) + " (peak_*: minimise the worst "
                  "instant max_t P, not ∫P dt), or the bounded form NAME<=B of an integral one, e.g. "
                  "'disturbance<=1300': minimise ∫P dt subject to P <= B at every sample (as --peak-bound B)")


def criterion_argument(text: str) -> tuple[str, float | None]:
    """``--criterion``'s value: (name, bound), from ``NAME`` or the bounded form ``NAME<=B``.

    Raises:
        argparse.ArgumentTypeError: An unknown name, a peak criterion with a bound, or a bound that is not a number.
    """
    name, sep, bound = (part.strip() for part in text.partition("<="))
    integral = [c for c in SOLVE_CRITERIA if not c.startswith("peak_")]
    if name not in SOLVE_CRITERIA or (sep and name not in integral):
        raise argparse.ArgumentTypeError(
            f"{text!r}: choose one of {', '.join(SOLVE_CRITERIA)}, or NAME<=B with NAME one of {', '.join(integral)}")
    if not sep:
        return name, None
    try:
        value = float(bound)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the bound after '<=' must be a number, got {bound!r}") from None
    return name, value


def _with_criterion(problem, args):
    """``problem`` with ``--criterion`` (and its bound) and ``--peak-bound`` applied; one bound at most."""
    name, bound = args.criterion or (None, None)
    if bound is not None and args.peak_bound is not None:
        raise ArgumentError(f"two peak bounds: --criterion {name}<={bound:g} and --peak-bound {args.peak_bound:g}; "
                            "give one")
    if name is not None:
        problem = problem.with_criterion(name)
    bound = bound if bound is not None else args.peak_bound
    return problem if bound is None else problem.with_peak_bound(bound)


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error on one line (``jdt solve: error: ...; see jdt solve --help``), exit 2."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def get_argument_parser() -> argparse.ArgumentParser:
    """The ``jdt`` argument parser."""
    parser = _Parser(
        prog="jdt",
        description="Redundancy resolution by global minimisation of joint disturbance torque.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    init = sub.add_parser("init", help="write a starter problem file for a robot, every choice explained")
    init.add_argument("source", help="URDF path or example-robot-data name (erd:NAME or file:PATH to say which)")
    init.add_argument("--ee", required=True, help="end-effector frame (`jdt robot SOURCE` suggests some)")
    init.add_argument("--task", choices=("planar", "position", "pose"), default="position", help="task kind")
    target = init.add_mutually_exclusive_group(required=True)
    target.add_argument("--to", type=float, nargs="+", metavar="X",
                        help="the point the frame moves to [m]: X Y for planar, X Y Z otherwise")
    target.add_argument("--by", type=float, nargs="+", metavar="DX",
                        help="the frame's displacement from the start [m] (instead of --to)")
    init.add_argument("--duration", type=float, default=2.0, help="task duration [s] (default 2)")
    init.add_argument("-o", "--output", default=None, help="problem file to write (default NAME_TASK.toml)")
    init.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                      help="write the derived grid into the file, coarsened until a solve takes about this long "
                           "on this machine (measured, as jdt check does)")
    init.add_argument("--force", action="store_true", help="replace an existing file")
    init.set_defaults(handler=_cmd_init)

    robots = sub.add_parser("robots", help="list the example-robot-data robots with their joints")
    robots.set_defaults(handler=_cmd_robots)

    robot = sub.add_parser("robot", help="load a robot and print its joints, frames and constant inertia")
    robot.add_argument("source", help="URDF path or example-robot-data name (e.g. panda); erd:NAME or file:PATH "
                                      "to say which")
    robot.add_argument("--ee", default=None,
                       help="end-effector frame (default: none; the frames on the last links are suggested)")
    robot.add_argument("--lock", nargs="*", default=[], metavar="JOINT[=VALUE]", help="joints to lock [rad or m]")
    robot.add_argument("--no-gravity", action="store_true", help="disable gravity")
    robot.add_argument("--package-dir", action="append", default=None, help="directory resolving package:// URIs")
    robot.set_defaults(handler=_cmd_robot)

    solve = sub.add_parser("solve", help="solve a problem file with the global DP")
    solve.add_argument("problem",
                       help="problem file (TOML) or a shipped problem's name (planar3, planar4, panda, xarm7)")
    solve.add_argument("--criterion", type=criterion_argument, default=None, metavar="C", help=CRITERION_HELP)
    solve.add_argument("--preset", default="default", help=PRESET_HELP)
    solve.add_argument("--peak-bound", type=float, default=None, metavar="P",
                       help="minimise ∫P dt subject to P <= this at every sample [N²·m²] (the problem file's "
                            "[optimisation].peak_bound)")
    solve.add_argument("--gravity-feedforward", action="store_true",
                       help="the servos feed g(q) forward: the disturbance torque (and P1) excludes gravity "
                            "(the problem file's [robot].gravity_feedforward)")
    solve.add_argument("-o", "--output", default=None,
                       help="results file (.npz); default results/<problem>_<criterion>_<preset>.npz")
    solve.add_argument("--quiet", action="store_true", help="no progress bars")
    solve.add_argument("--no-polish", action="store_true",
                       help="keep the DP's motion as it is (by default it is polished locally on the same "
                            "discretised problem)")
    solve.add_argument("--polish-objective", choices=("samples", "continuous"), default="samples",
                       help="what the polish minimises: the reported sum over the samples, or the integral along "
                            "the continuous motion [default: samples]")
    solve.add_argument("--max-memory", type=float, default=None, metavar="GIB",
                       help="refuse (before any work) a solve whose memory estimate exceeds this many GiB "
                            "[default: the memory available on this machine]")
    solve.add_argument("--candidates", type=int, default=None, metavar="K",
                       help="also solve the DP with its end restricted to K other rest positions (the local "
                            "minima of its cost-to-come) and keep the best polished motion [default: 3 for two or "
                            "more independent joints; for one, the returned motion's end is checked against the "
                            "cost-to-come and the DP solved again only to a lower valley; 0: neither]")
    solve.add_argument("--seeds", default=None, metavar="NAMES",
                       help="also polish these motions that need no global search and keep the best: a "
                            "comma-separated list of held, min_velocity, local_disturbance, local_torque, or none "
                            "[default: held,min_velocity,local_disturbance for two or more independent joints, "
                            "local_disturbance,min_velocity for one where the DP's checks flag its lattice (none with "
                            "--polish-objective continuous); where no DP "
                            "motion is valid though every stage has feasible nodes, held,local_disturbance,"
                            "min_velocity for one, polished even from a motion that breaks a constraint]")
    solve.add_argument("--refine", action="store_true",
                       help="also refine the DP solution into a smooth motion (saved as OUT_refined.npz)")
    solve.add_argument("--refine-ends", choices=("free", "rest"), default="free",
                       help="refinement: independent acceleration at t = 0 and T free (as the DP) or zero "
                            "(no torque step at the ends) [default: free]")
    solve.set_defaults(handler=_cmd_solve)

    local = sub.add_parser("local", help="the local optimiser on the same discretised problem, from the held "
                                         "start and seeded random ones (the baseline to compare the DP with)")
    local.add_argument("problem", help="problem file (TOML) or a shipped problem's name")
    local.add_argument("--criterion", choices=("disturbance", "torque"), default=None,
                       help="override the file's criterion")
    local.add_argument("--preset", default="default", help=PRESET_HELP)
    local.add_argument("--starts", type=int, default=0,
                       help="seeded smooth random starts besides the held one [default: 0]")
    local.add_argument("--seed", type=int, default=0, help="seed of the random starts [default: 0]")
    local.add_argument("--objective", choices=("samples", "continuous"), default="samples",
                       help="what the optimiser minimises [default: samples, as the DP]")
    local.add_argument("-o", "--output", default=None,
                       help="results file (.npz); default results/<problem>_<criterion>_<preset>_local.npz")
    local.add_argument("--quiet", action="store_true", help="no progress bar")
    local.set_defaults(handler=_cmd_local)

    info = sub.add_parser("info", help="print a saved result's summary")
    info.add_argument("result", help="results file (.npz)")
    info.set_defaults(handler=_cmd_info)

    export = sub.add_parser("export", help="export a saved result")
    export.add_argument("result", help="results file (.npz)")
    export.add_argument("--csv", nargs="?", const="", default=None, metavar="FILE",
                        help="write CSV (default: the result's name with .csv)")
    export.set_defaults(handler=_cmd_export)

    plot = sub.add_parser("plot", help="write the paper's figures for saved results")
    plot.add_argument("results", nargs="+", help="results files (.npz)")
    plot.add_argument("--out", default=None, help="output folder (default: next to the first result)")
    plot.set_defaults(handler=_cmd_plot)

    animate = sub.add_parser("animate", help="play results in the browser with MeshCat")
    animate.add_argument("results", nargs="+", help="one or two results files (.npz)")
    animate.add_argument("--html", default=None, metavar="FILE", help="write a standalone offline HTML file instead")
    animate.add_argument("--loops", type=int, default=None, help="stop after this many loops (default: until Ctrl-C)")
    animate.add_argument("--speed", type=float, default=1.0, help="playback speed factor (default 1: real time)")
    animate.add_argument("--host", default="127.0.0.1",
                         help="address the meshcat server listens on (default 127.0.0.1: this machine only)")
    animate.set_defaults(handler=_cmd_animate)

    study = sub.add_parser("study", help="a robot's study: both criteria, table, figures, animation")
    study.add_argument("problem", help="problem file (TOML) or a shipped problem's name")
    _study_options(study, out_help="output folder (default: results/<problem name>)")
    study.add_argument("--against-local", type=int, default=None, metavar="K",
                       help="instead: the file's criterion by DP, DP + polish, the local optimiser from the held "
                            "start and the best of K seeded random starts, one table (and --figure)")
    study.add_argument("--seed", type=int, default=0, help="seed of --against-local's random starts")
    study.add_argument("--criterion", type=criterion_argument, default=None, metavar="C",
                       help="with --against-local: " + CRITERION_HELP + "; a peak_* criterion is set against the "
                            "integral's optimum (no local optimiser takes max_t P)")
    study.add_argument("--peak-bound", type=float, default=None, metavar="B",
                       help="with --against-local: every method keeps P <= B at every sample (as jdt solve)")
    study.add_argument("--figure", default=None, help="with --against-local: the (t, q_ind) figure (PNG; r = 1)")
    study.set_defaults(handler=_cmd_study, paper=False)

    paper = sub.add_parser("paper", help="the paper's study: both criteria, table, claims, figures, animation")
    _study_options(paper, out_help="output folder (default: results/planar3)")
    paper.set_defaults(handler=_cmd_study, paper=True, problem="planar3")

    check = sub.add_parser("check", help="look a problem file over before solving it")
    check.add_argument("problem", help="problem file (TOML) or a shipped problem's name")
    check.add_argument("--preset", default=None, help="grid preset to size (default: every preset)")
    check.set_defaults(handler=_cmd_check)

    sim = sub.add_parser("simulate", help="simulate independent joint control of a saved motion")
    sim.add_argument("result", help="results file (.npz)")
    sim.add_argument("--wn", type=float, nargs="+", default=[20.0], help="servo bandwidth [rad/s], one or per joint")
    sim.add_argument("--zeta", type=float, nargs="+", default=[1.0], help="damping ratio, one or per joint")
    sim.add_argument("--ki", type=float, default=0.0, help="integral gain [1/s^3] (default 0)")
    sim.add_argument("--saturate", action="store_true", help="clip torques at the URDF effort limits")
    sim.add_argument("--dt", type=float, default=1e-3, help="largest integration step [s] (default 1 ms)")
    sim.add_argument("--feedforward", choices=("constant", "gravity", "model"), default=None,
                     help="servo feedforward: D̂ q̈_ref (constant), plus g(q) (gravity), or full RNEA (model) "
                          "[default: gravity when the result's robot feeds gravity forward, else constant]")
    sim.add_argument("-o", "--output", default=None, help="simulation file (default NAME.sim.npz beside the result)")
    sim.set_defaults(handler=_cmd_simulate)

    comp = sub.add_parser("compare", help="compare saved results in one table")
    comp.add_argument("results", nargs="+", help="results files (.npz)")
    comp.add_argument("--figure", default=None, help="overlay figure path (default: compare_P1.png beside the first)")
    comp.set_defaults(handler=_cmd_compare)

    sweep = sub.add_parser("sweep", help="solve a sweep file's jobs on Dask, one row of metrics each")
    sweep.add_argument("sweep", help="sweep file (TOML), e.g. robots/planar3_workspace.toml")
    sweep.add_argument("-o", "--output", default=None, help="output folder (default results/sweeps/<sweep name>)")
    sweep.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="an existing Dask scheduler, tcp://HOST:PORT (default: a local cluster)")
    sweep.add_argument("--workers", type=int, default=None,
                       help="worker processes of the local cluster [default: one per core]")
    sweep.add_argument("--resume", action="store_true", help="keep the rows in the output folder, run the rest")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(handler=_cmd_sweep)

    sweep_report = sub.add_parser("sweep-report", help="figures and the summary table of a finished sweep")
    sweep_report.add_argument("folder", help="a sweep's output folder")
    sweep_report.add_argument("--out", default=None, help="folder of the figures and summary.md (default: FOLDER)")
    sweep_report.set_defaults(handler=_cmd_sweep_report)
    return parser


def _study_options(parser: argparse.ArgumentParser, out_help: str) -> None:
    parser.add_argument("--preset", default="default", help=PRESET_HELP)
    parser.add_argument("--out", default=None, help=out_help)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-html", action="store_true", help="skip the HTML animation")
    parser.add_argument("--docs", default=None, metavar="DIR",
                        help="also copy the README's figures and the table into DIR (e.g. docs)")


def _parse_locks(items: Sequence[str]) -> dict[str, float]:
    locks = {}
    for item in items:
        name, _, value = item.partition("=")
        try:
            locks[name] = float(value) if value else 0.0
        except ValueError:
            raise ArgumentError(f"--lock {item!r}: the value after '=' must be a number [rad or m]") from None
    return locks


def _cmd_init(args) -> int:
    from ..files import atomic_write
    from ..problem.file import load_problem
    from ..problem.starter import starter_problem

    if args.budget is not None and not (math.isfinite(args.budget) and args.budget > 0):
        raise ArgumentError(f"--budget must be a positive number of seconds, got {args.budget:g}")
    text = starter_problem(args.source, args.ee, args.task, args.to or args.by, args.duration,
                           relative=args.to is None)
    name = next(line.split('"')[1] for line in text.splitlines() if line.startswith("name = "))
    output = check_output(args.output or f"{name}.toml", suffixes=(".toml",), what="problem file")
    if output.exists() and not args.force:
        raise ArgumentError(f"{output} exists; give another -o or --force to replace it")
    with atomic_write(output, "w", encoding="utf-8") as fh:
        fh.write(text)
    problem = load_problem(output)  # what was written loads: every key valid, the start on the path
    if args.budget is not None:
        text = "\n".join(line for line in text.splitlines() if not line.startswith(("# No [grid]", "# `jdt check`")))
        text += "\n" + _budget_grid(problem, args.budget)
        with atomic_write(output, "w", encoding="utf-8") as fh:
            fh.write(text)
        load_problem(output)
    print(f"wrote {output}; next: jdt check {output}, then jdt solve {output}")
    return EXIT_OK


def _budget_grid(problem, budget: float) -> str:
    """A ``[grid.default]`` table: the derived grid, coarsened until a solve takes about ``budget`` seconds."""
    from ..analysis.check import coarsened_grid, measured_solve_time
    from ..dp.resources import estimate

    grid, factor, seconds = problem.grid("auto"), 1.0, None
    for _ in range(12):
        measured = measured_solve_time(problem, grid, estimate(problem, grid))
        seconds = None if measured is None else measured[0]
        if seconds is None or seconds <= budget:
            break
        step = min(2.0, max(1.1, (seconds / budget) ** (1.0 / 4.0)))  # the work falls about as the 4th power
        grid, factor = coarsened_grid(grid, step), factor * step
    spec = grid.to_dict()
    about = "not measured" if seconds is None else f"about {seconds:.3g} s on this machine, without the polish"
    lines = ["", f"# The derived grid (preset `auto`), coarsened x{factor:.3g} for --budget {budget:g} s: {about}.",
             "[grid.default]", f"dt = {float(spec['dt'])!r}",
             f"knot_position_step = {float(spec['knot_position_step'])!r}", f"knot_dt = {float(spec['knot_dt'])!r}"]
    for name, ranges in spec["joints"].items():  # full precision: a range and its step must read back exactly
        lines.append(f"{name} = {{ " + ", ".join(f"{k} = [{', '.join(repr(float(v)) for v in r)}]"
                                                 for k, r in ranges.items()) + " }")
    return "\n".join(lines) + "\n"


def _cmd_robots(args) -> int:
    from ..model.robot import example_robot_data_names, robot_summary

    names = example_robot_data_names()
    print(f"{len(names)} example-robot-data robots (use the name as the source, or erd:NAME):")
    print(f"  {'name':<24} {'joints':>6}  {'kinds':<34} inertias")
    for name in progress_names(names):
        summary = robot_summary(name)
        print(f"  {name:<24} {summary}")
    return 0


def progress_names(names):
    """``names``, with a progress bar on stderr when it is a terminal."""
    from ..progress import progress_bar

    bar = progress_bar(sys.stderr.isatty(), len(names), "loading")
    for name in names:
        yield name
        bar.update(1)
    bar.close()


def _cmd_robot(args) -> int:
    from ..model.robot import leaf_frames, load_robot

    robot = load_robot(
        args.source,
        args.ee or "universe",
        locked_joints=_parse_locks(args.lock),
        gravity=not args.no_gravity,
        package_dirs=args.package_dir,
        refuse_mimic=False,
    )
    print(f"robot {robot.model.name!r} from {robot.urdf_path or robot.source}")
    print(f"  nq = {robot.nq}, nv = {robot.nv}, gravity = {robot.gravity.tolist()} m/s^2")
    if robot.locked_joints:
        print(f"  locked: {robot.locked_joints}")
    lower, upper = robot.position_limits()
    d_hat = robot.constant_inertia()
    print(f"  {'joint':<24} {'kind':<11} {'lower':>9} {'upper':>9} {'vel.lim':>8} {'effort':>8} {'D-hat':>12}")
    for i, (name, kind) in enumerate(zip(robot.joint_names, robot.joint_kinds)):
        print(
            f"  {name:<24} {kind:<11} {lower[i]:>9.4g} {upper[i]:>9.4g} {robot.velocity_limits()[i]:>8.4g} "
            f"{robot.effort_limits()[i]:>8.4g} {d_hat[i]:>12.6g}"
        )
    print("  units: rad, rad/s, N·m, kg·m^2 (prismatic joints: m, m/s, N, kg)")
    for follower, (leader, multiplier, offset) in robot.mimic_joints.items():
        print(f"  mimic: {follower} = {multiplier:g} * {leader} + {offset:g} (URDF <mimic>); a problem must lock "
              f"both (--lock {leader}=V {follower}={multiplier:g}*V+{offset:g})")
    if any(kind == "continuous" for kind in robot.joint_kinds):
        print("  continuous joints have no limits; their positions are read modulo 2π (wrapped to (-π, π]): give "
              "initial values and grid ranges in that interval")
    frames = [f.name for f in robot.model.frames]
    print(f"  frames ({len(frames)}): {', '.join(frames)}")
    if args.ee:
        print(f"  end-effector frame: {robot.ee_frame!r}")
    else:
        print(f"  likely end effectors (frames on the last links): {', '.join(leaf_frames(robot.model)) or 'none'}; "
              "choose one with --ee (or ee_frame in a problem file)")
    return 0


def check_output(path, inputs=(), suffixes=(), what: str = "output") -> Path:
    """``path`` as an output file, checked before any long work; returns it as a Path.

    Refused (:class:`~jdt_pin.errors.ArgumentError`, naming the file): a NUL
    byte in the name; a suffix other than ``suffixes`` (when given); one of
    the ``inputs`` (the same file, also through links); an existing folder;
    a place where no file can be created (a file on the way, a read-only or
    virtual folder: probed by creating and removing a temporary file).
    """
    text = str(path)
    if "\x00" in text:
        raise ArgumentError(f"{what} {text!r}: a file name cannot contain a NUL byte")
    out = Path(text)
    if suffixes and out.suffix.lower() not in suffixes:
        raise ArgumentError(f"{what} {out} must end in {' or '.join(suffixes)}")
    for source in inputs:
        source = Path(source)
        same = out.exists() and source.exists() and os.path.samefile(out, source)
        if same or out.resolve() == source.resolve():
            raise ArgumentError(f"{what} {out} is the input {source}: writing it would destroy the input; "
                                "choose another name")
    if out.is_dir():
        raise ArgumentError(f"{what} {out} is a folder; give a file name")
    existing = out.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ArgumentError(f"{what} {out}: {existing} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise ArgumentError(f"{what} {out}: cannot create files in {existing} ({exc.strerror or exc})") from None
    return out


def _results_output(args, problem, tag: str = "") -> Path:
    """The checked results file of a solving command: ``-o``, or results/<problem>_<criterion>_<preset><tag>.npz."""
    requested = Path(args.output or Path("results") / f"{problem.name}_{problem.criterion.name}_{args.preset}{tag}.npz")
    if not requested.suffix:  # `-o results/a` writes results/a.npz, as Result.save does
        requested = requested.with_name(requested.name + ".npz")
    return check_output(requested, inputs=[args.problem] if Path(args.problem).exists() else [],
                        suffixes=(".npz",), what="results file")


def _cmd_solve(args) -> int:
    from ..dp.candidates import candidate_count
    from ..dp.driver import solve
    from ..dp.resources import estimate, require_memory
    from ..dp.seeds import seed_names, seeds_to_polish
    from ..problem.file import load_problem

    problem = _with_criterion(load_problem(args.problem), args)
    if args.gravity_feedforward:
        problem = problem.with_gravity_feedforward(True)
    problem.grid(args.preset)  # unknown preset: clear error before any work
    max_memory = None
    if args.max_memory is not None:
        if not (math.isfinite(args.max_memory) and args.max_memory > 0):
            raise ArgumentError(f"--max-memory must be a positive number of GiB, got {args.max_memory:g}")
        max_memory = args.max_memory * 2**30
    candidates = candidate_count(problem, args.candidates)
    polish = False if args.no_polish else args.polish_objective
    if args.no_polish and args.seeds is not None and seed_names(problem, args.seeds):  # named by its flag
        raise ArgumentError("--seeds are polished: they cannot be combined with --no-polish")
    # named seeds are checked before any work; None keeps the solve's defaults (and its fallback: fallback_seeds)
    seeds = None if args.seeds is None else seeds_to_polish(problem, args.seeds, polish)
    require_memory(estimate(problem, problem.grid(args.preset), candidates), max_memory)  # before the output probe
    if args.refine and problem.redundancy.r != 1:
        raise ArgumentError(f"--refine handles one independent joint; {problem.name} has "
                            f"{problem.redundancy.r} ({', '.join(problem.redundancy.independent_joints)})")
    output = _results_output(args, problem)
    if not args.quiet:
        print(f"solving {problem.name} ({problem.criterion.name}, preset {args.preset!r}) ...", file=sys.stderr)
    result = solve(problem, args.preset, progress=not args.quiet, polish=polish, max_memory=max_memory,
                   candidates=args.candidates, seeds=seeds)  # None: the defaults (r = 1: the end's check)
    path = result.save(output)
    if not args.refine:  # every output is written: a Ctrl-C from here on does not undo the command
        args.completed = EXIT_OK if result.ok else EXIT_INFEASIBLE
    print(result.summary())
    print(f"saved: {path}")
    if not result.ok:
        print(f"jdt solve: {result.status}: {result.reason}", file=sys.stderr)
        return EXIT_INFEASIBLE
    if args.refine:
        from ..analysis.motion import annotate
        from ..analysis.refine import refine

        result = annotate(problem, result)
        result.save(path)  # now with its continuous integral and torque jumps
        refined = refine(problem, result, args.preset, ends=args.refine_ends, progress=not args.quiet)
        r = refined.meta.refinement
        refined_path = refined.save(path.with_name(path.stem + "_refined.npz"))
        before, after = r.jumps_before, r.jumps_after
        print(f"refined ({refined.status}): objective {r.objective_before:.6g} -> {r.objective_after:.6g} "
              f"(left rectangles), {r.continuous_before:.6g} -> {r.continuous_after:.6g} (along the "
              f"continuous motion); largest torque jump inside (0, T) {before.interior:.4g} -> "
              f"{after.interior:.4g} N m, steps at start/end {before.start:.4g}/{before.end:.4g} -> "
              f"{after.start:.4g}/{after.end:.4g} N m; saved: {refined_path}")
        if not r.optimizer["success"]:
            print(f"refine: the optimiser stopped early: {r.optimizer['message']} "
                  f"(after {r.optimizer['iterations']} iterations)", file=sys.stderr)
        if not refined.ok:
            print(f"jdt solve --refine: {refined.status}: {refined.reason}", file=sys.stderr)
            return EXIT_INFEASIBLE
    return EXIT_OK


def _cmd_local(args) -> int:
    from ..analysis.local import local_optimum
    from ..problem.file import load_problem

    problem = load_problem(args.problem)
    if args.criterion is not None:
        problem = problem.with_criterion(args.criterion)
    problem.grid(args.preset)  # unknown preset: clear error before any work
    if args.starts < 0:
        raise ArgumentError(f"--starts must be a non-negative number of random starts, got {args.starts}")
    output = _results_output(args, problem, "_local")
    result = local_optimum(problem, args.preset, starts=args.starts, seed=args.seed, objective=args.objective,
                           progress=not args.quiet)
    path = result.save(output)
    args.completed = EXIT_OK if result.ok else EXIT_INFEASIBLE
    for o in result.meta.local["starts"]:
        value = f"{o['objective']:.6g}" if o["objective"] is not None else f"{o['status']}: {o['reason']}"
        print(f"  start {o['start']}: {value} ({o['time']:.2f} s)")
    print(result.summary())
    print(f"saved: {path}")
    if not result.ok:
        print(f"jdt local: {result.status}: {result.reason}", file=sys.stderr)
        return EXIT_INFEASIBLE
    return EXIT_OK


def _cmd_info(args) -> int:
    from ..results.result import load_result

    result = load_result(args.result)
    print(f"{args.result}: {len(result.t)} samples, joints {', '.join(result.joint_names)}, "
          f"independent {', '.join(result.independent_joints)}")
    print(result.summary())
    return 0


def _cmd_export(args) -> int:
    from ..results.result import load_result

    if args.csv is None:
        raise ArgumentError("choose an export format: --csv [FILE]")
    target = check_output(args.csv or Path(args.result).with_suffix(".csv"), inputs=[args.result],
                          suffixes=(".csv",), what="CSV file")
    result = load_result(args.result)
    if _without_motion("export", [(args.result, result)]):
        return EXIT_INFEASIBLE
    print(f"wrote {result.to_csv(target)}")
    return 0


def _without_motion(command: str, results) -> bool:
    """Say so (stderr) when a result holds no motion (an infeasible solve); True if one does not."""
    empty = [(path, r) for path, r in results if len(r.t) == 0]
    for path, r in empty:
        print(f"jdt {command}: {path} is an infeasible result ({r.status}): {r.reason or 'no motion'}",
              file=sys.stderr)
    return bool(empty)


def _load_results(paths):
    from ..results.result import load_result

    return [load_result(p) for p in paths]


def _cmd_plot(args) -> int:
    from ..viz.plots import write_figures

    results = _load_results(args.results)
    if _without_motion("plot", list(zip(args.results, results))):
        return EXIT_INFEASIBLE
    out = Path(args.out) if args.out else Path(args.results[0]).parent / (Path(args.results[0]).stem + "_figures")
    for path in write_figures(results, out):
        print(f"wrote {path}")
    return 0


def _result_labels(paths, results) -> list[str]:
    """One legend label per result file: its name and its criterion (``P1.npz (disturbance)``)."""
    labels = []
    for path, result in zip(paths, results):
        criterion = result.meta.criterion.name if result.meta.criterion else "no criterion"
        label = f"{Path(path).name} ({criterion})"
        if label in labels:
            label = f"{path} ({criterion})"
        labels.append(label)
    return labels


def _cmd_animate(args) -> int:
    from ..viz import viewer

    if len(args.results) > 2:
        raise ArgumentError(f"give one or two results to animate, got {len(args.results)}")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ArgumentError(f"--speed must be a positive playback factor, got {args.speed:g}")
    if args.loops is not None and args.loops < 0:
        raise ArgumentError(f"--loops must be a non-negative number of repetitions, got {args.loops}")
    html = check_output(args.html, inputs=args.results, suffixes=(".html", ".htm"), what="HTML file") \
        if args.html else None
    results = _load_results(args.results)
    if _without_motion("animate", list(zip(args.results, results))):
        return EXIT_INFEASIBLE
    labels = _result_labels(args.results, results)
    if html:
        print(f"wrote {viewer.write_html(results, html, labels=labels)}")
        return 0

    def ready(url, pid, legend, notes=()):
        print(f"MeshCat viewer: {url}  (meshcat server pid {pid}; Ctrl-C to stop)", flush=True)
        order = "robots side by side along +y: " if len(legend) > 1 else "robot: "
        print(order + "; ".join(f"{label} (path {colour})" for label, colour in legend), flush=True)
        for text, colour in notes:
            print(f"marked ({colour}): {text}", flush=True)

    import signal

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    # Ctrl-C (even where the parent ignored SIGINT) and SIGTERM stop playback and the server.
    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)

    viewer.play(results, labels=labels, loops=args.loops, speed=args.speed, on_ready=ready, host=args.host)
    print("viewer stopped; meshcat server ended", flush=True)
    return 0


def _cmd_check(args) -> int:
    from ..analysis.check import check_problem
    from ..problem.file import load_problem

    problem = load_problem(args.problem)
    if args.preset:
        problem.grid(args.preset)
    lines, good = check_problem(problem, args.preset)
    print("\n".join(lines))
    return EXIT_OK if good else EXIT_INFEASIBLE


def _cmd_simulate(args) -> int:
    from ..analysis.simulate import ServoGains, simulate, simulation_path
    from ..results.result import load_result
    from ..viz.plots import tracking_figure

    out = check_output(args.output or simulation_path(args.result), inputs=[args.result], suffixes=(".npz",),
                       what="simulation file")
    result = load_result(args.result)
    if not result.ok:
        raise ResultError(f"{args.result} holds no motion to simulate (status {result.status})")
    nv = len(result.joint_names)
    for name, values in (("--wn", args.wn), ("--zeta", args.zeta)):
        if len(values) not in (1, nv):
            raise ArgumentError(f"{name} takes one value or {nv} (one per joint: {', '.join(result.joint_names)})")
    values = [*args.wn, *args.zeta]
    if not all(math.isfinite(v) and v >= 0 for v in values) or not (MIN_SIM_STEP <= args.dt <= 1.0):
        raise ArgumentError(f"--wn and --zeta must be finite and non-negative, --dt between {MIN_SIM_STEP:g} "
                            f"and 1 s; got --wn {args.wn}, --zeta {args.zeta}, --dt {args.dt:g}")
    gains = ServoGains(np.array(args.wn), np.array(args.zeta), args.ki, args.saturate)
    sim = simulate(result, gains, dt=args.dt, feedforward=args.feedforward)
    print(sim.summary())
    print(f"saved: {sim.save(out)}")
    label = result.meta.criterion.name if result.meta.criterion else ""
    print(f"wrote {tracking_figure(sim, out.with_name(out.name.replace('.npz', '') + '_tracking.png'), label)}")
    return EXIT_OK


def _cmd_compare(args) -> int:
    from ..analysis.metrics import comparison_table
    from ..viz.plots import p1_overlay_figure

    paths = [Path(p) for p in args.results]
    for i, a in enumerate(paths):
        for b in paths[:i]:
            if a.exists() and b.exists() and os.path.samefile(a, b):
                raise ArgumentError(f"{a} and {b} are the same file: give each result once")
    stems = [p.stem for p in paths]
    # a column per file: its name, or with its folder where names repeat (run1/res, run2/res)
    labels = [p.stem if stems.count(p.stem) == 1 else f"{p.parent.name or '.'}/{p.stem}" for p in paths]
    if len(set(labels)) < len(labels):
        labels = [str(p) for p in paths]
    results = {}
    for label, path in zip(labels, args.results):
        (res,) = _load_results([path])
        results[label] = res
    print(comparison_table(results, simulations={k: p for k, p in zip(results, args.results)}))
    figure = Path(args.figure) if args.figure else Path(args.results[0]).with_name("compare_P1.png")
    print(f"wrote {p1_overlay_figure({k: r for k, r in results.items() if len(r.t)}, figure)}")
    return 0


def _cmd_study(args) -> int:
    from .study import against_local, run_study, write_docs

    if getattr(args, "against_local", None) is not None:
        if args.against_local < 0:
            raise ArgumentError(f"--against-local must be a non-negative number of random starts, got "
                                f"{args.against_local}")
        from ..problem.file import load_problem

        problem = _with_criterion(load_problem(args.problem), args)
        problem.grid(args.preset)  # an unknown preset is refused before any work
        results = against_local(problem, args.preset, args.against_local, args.seed, args.figure,
                                out=lambda line: print(line, flush=True))
        main = results.get("DP + polish") or next(iter(results.values()))  # a peak criterion's: its DP
        return EXIT_OK if main.ok else EXIT_INFEASIBLE
    for option in ("criterion", "peak_bound", "figure"):
        if getattr(args, option, None) is not None:
            raise ArgumentError(f"--{option.replace('_', '-')} needs --against-local K (a study otherwise solves "
                                "both integral criteria)")
    study = run_study(args.problem, args.preset, args.out, args.quiet, html=not args.no_html, verdict=args.paper)
    for line in study.failures:
        print(f"jdt {args.command}: {line}", file=sys.stderr)
    if study.failures:
        return EXIT_INFEASIBLE
    if args.docs:
        written = write_docs(study, args.out or Path("results") / study.name, args.docs)
        print("copied into the docs: " + ", ".join(str(p) for p in written))
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from ..sweep import load_sweep, run_sweep

    sweep = load_sweep(args.sweep)  # every check before any cluster starts
    if args.workers is not None and args.workers < 1:
        raise ArgumentError(f"--workers must be a positive number of worker processes, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise ArgumentError("--workers sizes the local cluster; the cluster at --scheduler has its own workers")
    out = Path(args.output) if args.output else Path("results") / "sweeps" / sweep.name
    if not args.quiet:
        where = args.scheduler or f"a local cluster of {args.workers or os.cpu_count()} workers"
        print(f"sweep {sweep.name}: {len(sweep.jobs)} jobs on {where} -> {out}", file=sys.stderr)
    run = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                    quiet=args.quiet)
    print(run.summary())
    failed = sum(n for s, n in run.statuses.items() if s in ("error", "killed"))
    if failed:
        print(f"jdt sweep: {failed} jobs failed (status error or killed; their rows say why); --resume runs them "
              "again", file=sys.stderr)
        return EXIT_INFEASIBLE
    return EXIT_OK


def _cmd_sweep_report(args) -> int:
    from ..sweep.report import make_report

    report = make_report(args.folder, args.out)
    print(report.summary)
    for path in report.figures:
        print(f"wrote {path}")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``jdt`` command line; returns the exit status (see the module docstring)."""
    parser = get_argument_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING)
    warnings.formatwarning = _one_line_warning
    np.set_printoptions(precision=6, suppress=True)
    try:
        interrupts.check()  # a Ctrl-C during the imports and the parsing
        return int(args.handler(args) or EXIT_OK)
    except BrokenPipeError:  # the reader of stdout went away (e.g. `jdt robot ... | head`): stop quietly
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return EXIT_OK
    except KeyboardInterrupt:
        if getattr(args, "completed", None) is not None:  # it came after the last output was written
            return args.completed
        return _interrupted(args)
    except InternalError:
        return _interrupted(args) if interrupts.requested() is not None else _internal_error(args)
    except JdtPinError as exc:
        print(f"jdt {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # a bug: show where (unless a Ctrl-C surfaced as another error)
        # numba reports a Ctrl-C inside a kernel as a SystemError; a library that caught a second
        # (immediate) Ctrl-C may fail in its own way
        if caused_by_interrupt(exc) or interrupts.requested() is not None:
            return _interrupted(args)
        return _internal_error(args)


def _interrupted(args) -> int:
    """Stop after Ctrl-C or SIGTERM (the launcher then ignores further signals; this process may be a test's)."""
    print(f"jdt {args.command}: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """Warnings on the command line: ``jdt: warning: ...`` without the source line (debug logging shows it)."""
    if logging.getLogger().isEnabledFor(logging.DEBUG):
        return f"jdt: warning: {message} ({category.__name__} at {filename}:{lineno})\n"
    return f"jdt: warning: {message}\n"


def _internal_error(args) -> int:
    traceback.print_exc()
    print(f"jdt {args.command}: internal error (a bug in jdt_pin, not in your input); please report it with the "
          "traceback above", file=sys.stderr)
    return EXIT_INTERNAL_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
