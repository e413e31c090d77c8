"""Figures of saved results (matplotlib, PNG): the paper's Figs. 3-8 for any robot.

:func:`write_figures` takes labelled results and writes, into a folder:

* ``<label>_torques.png`` — joint torques τ, disturbance torques τd, and P1,
  P2 vs time (paper Figs. 3 and 5);
* ``<label>_motion.png`` — stroboscopic stick figure of the arm in the plane
  with the end-effector line (Figs. 4 and 6; planar tasks only);
* ``joints.png`` — joint positions and velocities of every result (Fig. 7);
* ``end_effector.png`` — end-effector distance along the path, speed and
  acceleration (Fig. 8);
* ``P1_overlay.png`` — P1(t) of every result on a log scale;
* ``clearance.png`` — each obstacle's distance to the robot over time, with
  its margin (results of problems with obstacles only).

:func:`tracking_figure` draws a simulation's tracking errors (``jdt simulate``);
:func:`corridor_figure` the (t, q_ind) plane of a problem with its infeasible
region shaded and each result's independent-joint path.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..analysis.simulate import Simulation
from ..errors import JdtPinError
from ..results.result import Result

_UNITS = {"revolute": ("rad", "rad/s", "N·m"), "continuous": ("rad", "rad/s", "N·m"), "prismatic": ("m", "m/s", "N")}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """Lay out, write (PNG, 110 dpi) and close ``fig``; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def _label_of(result: Result) -> str:
    return result.meta.criterion.name if result.meta.criterion else "result"


def _effort_unit(result: Result) -> str:
    """The torque axis unit: N·m, N, or both when revolute and prismatic joints are mixed."""
    try:
        kinds = set(result.robot.joint_kinds)
    except JdtPinError:  # the robot cannot be rebuilt: the usual case, revolute joints
        return "N·m"
    if kinds == {"prismatic"}:
        return "N"
    return "N·m; N for prismatic joints" if "prismatic" in kinds else "N·m"


def torque_figure(result: Result, label: str, path: Path) -> Path:
    """τ, τd and P1/P2 vs time."""
    plt = _pyplot()
    unit = _effort_unit(result)
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    gravity = result.tau_g is not None and np.any(result.tau_g != 0.0)
    for i, name in enumerate(result.joint_names):
        line = axes[0].plot(result.t, result.tau[:, i], label=name)[0]
        axes[1].plot(result.t, result.tau_d[:, i], label=name, color=line.get_color())
        if gravity:
            axes[1].plot(result.t, result.tau_g[:, i], "--", color=line.get_color(), lw=1,
                         label=f"{name}: gravity part" if i == 0 else f"{name}: gravity")
    axes[0].set_ylabel(f"joint torque τ [{unit}]")
    axes[1].set_ylabel(f"disturbance torque τd [{unit}]" + ("\n(dashed: gravity part g)" if gravity else ""))
    axes[2].plot(result.t, result.P1, label="P1 = |τd|²")
    axes[2].plot(result.t, result.P2, label="P2 = |τ|²")
    axes[2].set_ylabel("P [N²·m²]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"{label}: torques and criteria")
    return save_figure(fig, path)


def motion_figure(result: Result, label: str, path: Path, strobes: int = 12) -> Path:
    """Stick figure of the arm at ``strobes`` instants, in the world x-y plane, with the desired path."""
    plt = _pyplot()
    idx = np.unique(np.linspace(0, len(result.t) - 1, strobes).round().astype(int))
    points = result.robot.joint_points(result.q[idx])
    fig, ax = plt.subplots(figsize=(6, 6))
    colours = plt.cm.viridis(np.linspace(0, 1, len(idx)))
    for pts, colour in zip(points, colours):
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=colour, lw=1.5, ms=3)
    ax.plot(result.x_des[:, 0], result.x_des[:, 1], "r--", lw=2, label="end-effector path")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(f"{label}: motion (t = 0 dark to t = {result.t[-1]:.2f} s light)")
    return save_figure(fig, path)


def joints_figure(results: Mapping[str, Result], path: Path) -> Path:
    """Joint positions and velocities of every result."""
    plt = _pyplot()
    first = next(iter(results.values()))
    robot_kinds = first.robot.joint_kinds
    n = len(first.joint_names)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 5.5), sharex=True, squeeze=False)
    for label, res in results.items():
        coords = res.joint_coordinates()
        for i in range(n):
            axes[0, i].plot(res.t, coords[:, i], label=label)
            axes[1, i].plot(res.t, res.qd[:, i], label=label)
    for i, name in enumerate(first.joint_names):
        pos_u, vel_u, _ = _UNITS[robot_kinds[i]]
        axes[0, i].set_title(name)
        axes[0, i].set_ylabel(f"position [{pos_u}]")
        axes[1, i].set_ylabel(f"velocity [{vel_u}]")
        axes[1, i].set_xlabel("time [s]")
        for ax in axes[:, i]:
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    return save_figure(fig, path)


def end_effector_figure(result: Result, path: Path) -> Path:
    """Distance travelled along the path, speed and acceleration of the end effector."""
    plt = _pyplot()
    t = result.t
    pos = result.x[:, : 3 if result.x.shape[1] >= 3 else result.x.shape[1]]
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    v = np.gradient(s, t)
    a = np.gradient(v, t)
    fig, axes = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    for ax, y, lab in zip(axes, (s, v, a), ("position along path [m]", "velocity [m/s]", "acceleration [m/s²]")):
        ax.plot(t, y)
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("end effector along its path")
    return save_figure(fig, path)


def p1_overlay_figure(results: Mapping[str, Result], path: Path) -> Path:
    """P1(t) of every result, log scale."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, res in results.items():
        # the last row is the arm at rest after T (P1 = 0): not part of the motion
        ax.semilogy(res.t[:-1], np.maximum(res.P1[:-1], 1e-9), label=f"{label} (peak {res.P1.max():.4g})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("P1 = |τd|² [N²·m²]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("disturbance criterion P1 along each solution")
    return save_figure(fig, path)


def clearance_figure(results: Mapping[str, Result], path: Path) -> Path:
    """Distance [m] of each obstacle (and self pair group) to the robot along every result, with its margin.

    Distances are measured again with coal from the results' configurations
    and ``meta.obstacles`` (:mod:`jdt_pin.model.clearance`); per obstacle the
    smallest over the robot's links.
    """
    from ..model.clearance import ClearanceSpec, build_clearance

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, res in results.items():
        if not res.meta.obstacles:
            continue
        clearance = build_clearance(res.robot, ClearanceSpec.from_dict(res.meta.obstacles))
        distances = clearance.distances(res.q)
        groups: dict[str, list[int]] = {}
        for k, pair in enumerate(clearance.pairs):
            groups.setdefault(pair.split(" | ", 1)[1], []).append(k)
        for name, columns in groups.items():
            line, = ax.plot(res.t, distances[:, columns].min(axis=1), label=f"{label}: {name}")
            ax.axhline(clearance.margins[columns].max(), color=line.get_color(), ls="--", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("smallest distance to the robot [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("clearance along each solution (dashed: the margin)")
    return save_figure(fig, path)


def write_figures(results: Mapping[str, Result] | list[Result], out_dir: str | Path) -> list[Path]:
    """All figures for labelled results into ``out_dir``; returns the files written."""
    if not isinstance(results, Mapping):
        labelled: dict[str, Result] = {}
        for res in results:
            label = _label_of(res)
            while label in labelled:
                label += "'"
            labelled[label] = res
        results = labelled
    results = {k: v for k, v in results.items() if len(v.t)}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for label, res in results.items():
        written.append(torque_figure(res, label, out / f"{label}_torques.png"))
        if res.meta.task is not None and res.meta.task.kind == "planar":
            written.append(motion_figure(res, label, out / f"{label}_motion.png"))
    if results:
        written.append(joints_figure(results, out / "joints.png"))
        written.append(end_effector_figure(next(iter(results.values())), out / "end_effector.png"))
        written.append(p1_overlay_figure(results, out / "P1_overlay.png"))
        if any(res.meta.obstacles for res in results.values()):
            written.append(clearance_figure(results, out / "clearance.png"))
    return written


def corridor_figure(problem, results: Mapping[str, Result], path: str | Path, preset: str = "default") -> Path:
    """The (t, q_ind) plane (r = 1) with its infeasible points shaded and each result's path over it.

    Infeasibility is :func:`~jdt_pin.analysis.check.feasible_map`'s; the paths
    are the results' independent coordinates, labelled by ``results``' keys;
    a dotted line marks the independent joint held at its start value (the
    natural start of a local optimiser).
    """
    from ..analysis.check import feasible_map

    plt = _pyplot()
    ts, xs, mask = feasible_map(problem, preset)
    name = problem.redundancy.independent_joints[0]
    unit = _UNITS[problem.robot.joint_kinds[problem.robot.joint_index(name)]][0]
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    ax.pcolormesh(ts, xs, (~mask).T.astype(float), cmap="Greys", vmin=0.0, vmax=2.5, shading="nearest")
    index = problem.robot.joint_index(name)
    for label, result in results.items():
        if result.ok:
            ax.plot(result.t, result.robot.coordinates(result.q)[:, index], lw=2, label=label)
    start = problem.robot.coordinates(problem.q0)[index]
    ax.axhline(start, color="0.35", ls=":", lw=1.2, label=f"{name} held at its start value")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [{unit}]")
    causes = "IK, a joint limit or the clearance" if problem.clearance is not None else "IK or a joint limit"
    ax.set_title(f"{problem.name}: where {name} may be (grey: infeasible — {causes})", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, Path(path))


def tracking_figure(simulation: Simulation, path: Path, label: str = "") -> Path:
    """Tracking error per joint and end-effector deviation vs time, of a :class:`~jdt_pin.analysis.Simulation`."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for i, name in enumerate(simulation.metrics["joint_names"]):
        axes[0].plot(simulation.t, simulation.q_ref[:, i] - simulation.q[:, i], label=name)
    axes[0].set_ylabel("tracking error e = q_ref − q [rad; m for prismatic joints]")
    axes[1].plot(simulation.t, simulation.ee_error * 1e3)
    axes[1].set_ylabel("end effector off the path [mm]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{label} independent joint control (ω_n = {simulation.metrics['wn'][0]:g} rad/s)")
    return save_figure(fig, path)
