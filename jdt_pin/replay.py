"""Rebuild what a saved result needs for display: its robot, and joint positions along the motion."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .result import Result
from .robot import Robot, load_robot


def robot_of(result: Result) -> Robot:
    """The robot a result was computed for (from its metadata)."""
    info = result.meta.get("robot", {})
    source = info.get("source") or info.get("urdf")
    return load_robot(source, info.get("ee_frame"), locked_joints=info.get("locked_joints", {}),
                      gravity=info.get("gravity", True), package_dirs=info.get("package_dirs"))


def joint_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """World positions (N, nv + 2, 3) of the base, every joint and the end-effector frame, per sample."""
    q = np.atleast_2d(q)
    model, data = robot.model, robot.data
    out = np.empty((len(q), model.njoints + 1, 3))
    for k, qk in enumerate(q):
        pin.framesForwardKinematics(model, data, qk)
        out[k, 0] = 0.0
        for j in range(1, model.njoints):
            out[k, j] = data.oMi[j].translation
        out[k, -1] = data.oMf[robot.ee_frame_id].translation
    return out
