"""The reference problem: M. H. Choi's 3-link planar arm and straight-line task.

Link lengths l = (1.0, 0.8, 0.5) m, masses m = (10, 8, 5) kg (uniform rods),
motion in the horizontal plane. The end effector moves in a straight line from
FK(theta = (0, 30, 30) deg) ~ (1.9428, 0.8330) m to (1.36, 1.32) m in 1.01 s,
at rest at both ends; joint 3 is the independent joint.
"""

from __future__ import annotations

import numpy as np

from ..model.robot import Robot, load_robot
from ..task.end_effector import EndEffectorTask
from ..task.path import CartesianPath
from .shipped import robots_dir

#: The URDF of the paper's arm, shipped with the package (``robots/planar3/``).
PLANAR3_URDF = robots_dir() / "planar3" / "planar3.urdf"
LINK_LENGTHS = (1.0, 0.8, 0.5)  # [m]
LINK_MASSES = (10.0, 8.0, 5.0)  # [kg]
INITIAL_JOINTS_DEG = (0.0, 30.0, 30.0)  # [deg]
END_POSITION = (1.36, 1.32)  # [m]
DURATION = 1.01  # [s]
INDEPENDENT_JOINTS = ("joint3",)


def paper_robot() -> Robot:
    """The paper's arm (no gravity torque: it moves in a horizontal plane)."""
    return load_robot(PLANAR3_URDF, "tool", gravity=False)


def paper_task(robot: Robot, scaling: str = "quintic") -> tuple[EndEffectorTask, np.ndarray]:
    """The paper's straight-line planar task for ``robot`` and its initial configuration ``q0``."""
    q0 = robot.configuration(np.deg2rad(INITIAL_JOINTS_DEG))
    start = robot.frame_placement(q0).translation[:2]
    path = CartesianPath.line(start, END_POSITION, DURATION, scaling)
    return EndEffectorTask(robot, path, kind="planar"), q0
