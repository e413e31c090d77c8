"""The task: the desired end-effector motion (time scalings, Cartesian paths, end-effector tasks)."""

from .end_effector import TASK_KINDS, EndEffectorTask
from .path import CartesianPath, TaskReference, task_coordinates
from .timing import TIME_SCALINGS, CubicScaling, QuinticScaling, TimeScaling, TrapezoidalScaling, time_scaling

__all__ = [
    "TASK_KINDS",
    "TIME_SCALINGS",
    "CartesianPath",
    "CubicScaling",
    "EndEffectorTask",
    "QuinticScaling",
    "TaskReference",
    "TimeScaling",
    "TrapezoidalScaling",
    "task_coordinates",
    "time_scaling",
]
