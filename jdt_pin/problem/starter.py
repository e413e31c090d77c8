"""A starter problem file for a robot: what ``jdt init`` writes, every choice explained in a comment.

From a robot, an end-effector frame, a task kind and a target point it
chooses what a new user would otherwise find by trial:

* **locked joints**: mimic joints (follower and leader, at values that keep
  the coupling); then, while more than one joint would be independent
  (r = n - m > 1), the joints that do not move the frame (another arm, a
  head), then the most distal joint of the chain to the frame (a wrist
  joint), until r = 1 — the DP's work grows with the r-th power of the grid;
* **initial configuration**: the best conditioned (largest smallest
  singular value of the task Jacobian) of :data:`START_SAMPLES` random
  configurations within the limits (a fixed seed: the same file every time);
* **independent joint**: the one whose removal leaves the dependent
  Jacobian best conditioned at the start (the largest smallest singular
  value), so inverse kinematics stays regular near the start;
* **grid**: none — the preset ``auto`` is derived from the problem (see
  :mod:`jdt_pin.problem.auto`).

The file is plain TOML (:mod:`jdt_pin.problem.file` documents every key).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import ProblemError, format_choices
from ..model.robot import Robot, load_robot
from ..task.end_effector import TASK_KINDS


def starter_problem(source: str, ee_frame: str, kind: str, target, duration: float = 2.0,
                    control: str = "acceleration", relative: bool = False) -> str:
    """The text of a starter problem file (see the module docstring).

    Args:
        source: URDF path or example-robot-data name (``erd:`` / ``file:`` prefixes allowed).
        ee_frame: The end-effector frame.
        kind: ``"planar"``, ``"position"`` or ``"pose"``.
        target: The point the frame moves to [m] (2 numbers for planar, 3 otherwise), or with
            ``relative`` its displacement from the start; a pose task keeps the start orientation.
        duration: Task duration [s].
        control: ``"acceleration"`` or ``"torque"``.
        relative: ``target`` is a displacement from the start, not a point.

    Raises:
        ProblemError: A bad kind, target or duration, or a robot with too few joints for the task.
    """
    if kind not in TASK_KINDS:
        raise ProblemError(f"task kind must be one of {format_choices(TASK_KINDS)}, got {kind!r}")
    dim = 2 if kind == "planar" else 3
    target = np.asarray(target, dtype=float).ravel()
    if target.shape != (dim,) or not np.all(np.isfinite(target)):
        raise ProblemError(f"a {kind} task needs a target of {dim} finite numbers [m], got {target.tolist()}")
    if not (math.isfinite(duration) and duration > 0):
        raise ProblemError(f"duration must be a positive number of seconds, got {duration!r}")
    inspect = load_robot(source, ee_frame, refuse_mimic=False)
    notes: list[str] = []
    locks = _mimic_locks(inspect, notes)
    m = TASK_KINDS[kind]
    while True:
        robot = load_robot(source, ee_frame, locked_joints=locks)
        q0 = robot.configuration(_initial(robot, kind))
        r = robot.nv - m
        if r < 1:
            raise ProblemError(f"with {robot.nv} moving joint(s) the {kind!r} task (m = {m}) leaves no redundancy; "
                               "choose a smaller task (position or planar) or unlock joints")
        if r == 1:
            break
        chain = robot.frame_chain()
        if len(chain) < m:
            raise ProblemError(f"only {len(chain)} moving joint(s) carry the frame {ee_frame!r} "
                               f"({', '.join(robot.joint_names[i] for i in chain) or 'none'}): a {kind!r} task needs "
                               f"at least {m}; choose a smaller task or another frame")
        first = robot.lock_order()[0]
        joint = robot.joint_names[first]
        locks[joint] = float(robot.coordinates(q0)[robot.joint_index(joint)])
        why = ("it does not move the frame (another branch of the tree)" if first not in chain else
               "the most distal joint (a wrist joint) matters least to the frame's position")
        notes.append(f"{joint} locked at {locks[joint]:.6g}: r = n - m = {r} independent joints would be too many; "
                     + why)
    independent, sigma = _best_independent(robot, q0, kind)
    start = robot.frame_placement(q0)
    coords = robot.coordinates(q0)
    if relative:
        target = start.translation[:dim] + target
    lines = [
        "# Starter problem written by `jdt init`; every key is documented in jdt_pin/problem/file.py.",
        f'name = "{_name(robot.model.name)}_{kind}"',
        "",
        "[robot]",
        _source_line(source),
        f'ee_frame = "{ee_frame}"',
        "gravity = true",
    ]
    for note in notes:
        lines.append(f"# {note}")
    lines.append("locked_joints = { " + ", ".join(f"{k} = {v:.6g}" for k, v in locks.items()) + " }")
    lines += ["", "[initial]", 'unit = "rad"',
              f"# the best conditioned of {START_SAMPLES} random configurations within the limits (change it at will)",
              "joints = { " + ", ".join(f"{n} = {c:.6g}" for n, c in zip(robot.joint_names, coords)) + " }",
              "", "[task]", f'kind = "{kind}"',
              f"# from the start point {np.round(start.translation[:dim], 4).tolist()} m to the target [m]"
              + ("; the orientation stays the start's" if kind == "pose" else ""),
              f"waypoints = {_waypoints(kind, start, target)}",
              f"duration = {duration:g}                      # [s], for the whole path",
              'scaling = "quintic"', "", "[redundancy]",
              f"# n - m = {robot.nv} - {m} = 1; {independent} leaves the other joints' Jacobian best conditioned "
              f"at the start (smallest singular value {sigma:.3g})",
              f'independent_joints = ["{independent}"]', "", "[optimisation]",
              'criterion = "disturbance"              # or "torque"',
              f'control = "{control}"',
              "effort_limits = true", "",
              "# No [grid]: the preset `auto` is derived from the problem (joint range, speeds, T/100 steps).",
              "# `jdt check` shows its size, memory and time; copy it into [grid.default] to tune it.", ""]
    return "\n".join(lines)


def _mimic_locks(robot: Robot, notes: list[str]) -> dict[str, float]:
    locks: dict[str, float] = {}
    for follower, (leader, multiplier, offset) in robot.mimic_joints.items():
        locks.setdefault(leader, 0.0)
        locks[follower] = multiplier * locks[leader] + offset
        notes.append(f"{follower} mimics {leader}: both locked, keeping {follower} = {multiplier:g} * {leader} + "
                     f"{offset:g}")
    return locks


#: Random configurations tried for the start (fixed seed: the same file every time).
START_SAMPLES = 200


def _initial(robot: Robot, kind: str) -> np.ndarray:
    """The best conditioned of :data:`START_SAMPLES` configurations within the limits (and within ±π)."""
    lower, upper = robot.position_limits()
    lo, hi = np.maximum(lower, -math.pi), np.minimum(upper, math.pi)
    rng = np.random.default_rng(0)
    best, best_sigma = 0.5 * (lo + hi), -1.0
    for _ in range(START_SAMPLES):
        coords = lo + (hi - lo) * (0.15 + 0.7 * rng.random(robot.nv))  # away from the limits
        J = _task_rows(robot, robot.configuration(coords), kind)
        sigma = float(np.linalg.svd(J, compute_uv=False)[-1])
        if sigma > best_sigma:
            best, best_sigma = coords, sigma
    return best


def _task_rows(robot: Robot, q0, kind: str) -> np.ndarray:
    import pinocchio as pin

    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED  # the frame origin's velocity, world axes
    J = pin.computeFrameJacobian(robot.model, robot.data, q0, robot.ee_frame_id, frame)
    return J[{"planar": [0, 1], "position": [0, 1, 2], "pose": list(range(6))}[kind]]


def _best_independent(robot: Robot, q0, kind: str) -> tuple[str, float]:
    J = _task_rows(robot, q0, kind)
    best, best_sigma = None, -1.0
    for i in range(robot.nv):
        sigma = float(np.linalg.svd(np.delete(J, i, axis=1), compute_uv=False)[-1])
        if sigma > best_sigma:
            best, best_sigma = robot.joint_names[i], sigma
    return best, best_sigma


def _waypoints(kind: str, start, target) -> str:
    offset = target - start.translation[: len(target)]
    return '["initial", { offset = [' + ", ".join(f"{v:.6g}" for v in offset) + "] }]" if kind != "planar" else \
        '["initial", [' + ", ".join(f"{v:.6g}" for v in target) + "]]"


def _source_line(source: str) -> str:
    text = str(source)
    if text.startswith("erd:"):
        return f'example_robot_data = "{text[4:]}"'
    if text.startswith("file:"):
        text = text[5:]
    path = Path(text).expanduser()
    if path.is_file():
        return f'urdf = "{path.resolve()}"               # absolute: move it beside the file and make it relative'
    return f'example_robot_data = "{text}"'


def _name(text: str) -> str:
    cleaned = "".join(c if c.isalnum() or c in "_.+-" else "_" for c in text).lstrip(".") or "robot"
    return cleaned
