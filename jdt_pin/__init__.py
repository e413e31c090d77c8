"""jdt_pin: redundancy resolution by global minimisation of joint disturbance torque.

Load any fixed-base URDF into Pinocchio, split its dynamics into what an
independent joint servo expects (a constant inertia) and the disturbance
torque it must reject, describe an end-effector task, parameterise the
redundant arm's motion by a few independent joints, and find the motion that
minimises a criterion by global dynamic programming.

The pipeline, one subpackage a step (imports only go down this list)::

    model -> task -> redundancy -> problem -> results -> dp -> analysis -> viz -> app

The names below are the public API; everything else is reached through its
subpackage (``jdt_pin.analysis.refine``, ``jdt_pin.viz.viewer``, ...).
"""

from .dp.driver import solve
from .errors import (
    ArgumentError,
    CriterionError,
    FrameNotFoundError,
    InertiaError,
    InternalError,
    JdtPinError,
    JointNotFoundError,
    ProblemError,
    RedundancyError,
    ResultError,
    ResultFileError,
    RobotFileError,
    RobotOptionError,
    TaskError,
    UnsupportedJointError,
)
from .model.dynamics import DisturbanceTerms, constant_inertia
from .model.robot import Robot, load_robot, load_robot_from_urdf_string
from .problem.file import load_problem
from .problem.grid import Grid
from .problem.problem import Problem, build_problem
from .redundancy.map import RedundancyMap
from .results.meta import ResultMeta, Status
from .results.result import Result, load_result
from .task.end_effector import EndEffectorTask
from .task.path import CartesianPath
from .version import __version__

__all__ = [
    "ArgumentError",
    "CartesianPath",
    "CriterionError",
    "DisturbanceTerms",
    "EndEffectorTask",
    "FrameNotFoundError",
    "Grid",
    "InertiaError",
    "InternalError",
    "JdtPinError",
    "JointNotFoundError",
    "Problem",
    "ProblemError",
    "RedundancyError",
    "RedundancyMap",
    "Result",
    "ResultError",
    "ResultFileError",
    "ResultMeta",
    "Robot",
    "RobotFileError",
    "RobotOptionError",
    "Status",
    "TaskError",
    "UnsupportedJointError",
    "__version__",
    "build_problem",
    "constant_inertia",
    "load_problem",
    "load_result",
    "load_robot",
    "load_robot_from_urdf_string",
    "solve",
]
