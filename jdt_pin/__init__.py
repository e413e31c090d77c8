"""jdt_pin: redundancy resolution by global minimisation of joint disturbance torque.

Load any fixed-base URDF into Pinocchio, split its dynamics into what an
independent joint servo expects (a constant inertia) and the disturbance
torque it must reject, describe an end-effector task, and parameterise the
redundant arm's motion by a few independent joints.
"""

from .dynamics import DisturbanceTerms, constant_inertia
from .exceptions import (
    FrameNotFoundError,
    InertiaError,
    JdtPinError,
    JointNotFoundError,
    RedundancyError,
    RobotFileError,
    TaskError,
    UnsupportedJointError,
)
from .result import Result, load_result
from .robot import Robot, load_robot

__version__ = "0.1.0"

__all__ = [
    "DisturbanceTerms",
    "FrameNotFoundError",
    "InertiaError",
    "JdtPinError",
    "JointNotFoundError",
    "RedundancyError",
    "Result",
    "Robot",
    "RobotFileError",
    "TaskError",
    "UnsupportedJointError",
    "__version__",
    "constant_inertia",
    "load_result",
    "load_robot",
]
