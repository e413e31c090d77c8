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
They are imported on first use, so that ``import jdt_pin`` (and the ``jdt``
command's start-up) does not load Pinocchio, numba and scipy before it needs
them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "ArgumentError": ".errors",
    "CartesianPath": ".task.path",
    "ClearanceSpec": ".model.clearance",
    "CriterionError": ".errors",
    "DisturbanceTerms": ".model.dynamics",
    "EndEffectorTask": ".task.end_effector",
    "FrameNotFoundError": ".errors",
    "Grid": ".problem.grid",
    "InertiaError": ".errors",
    "InternalError": ".errors",
    "JdtPinError": ".errors",
    "JointNotFoundError": ".errors",
    "Obstacle": ".model.clearance",
    "Problem": ".problem.problem",
    "ProblemError": ".errors",
    "RedundancyError": ".errors",
    "RedundancyMap": ".redundancy.map",
    "ResourceError": ".errors",
    "Result": ".results.result",
    "ResultError": ".errors",
    "ResultFileError": ".errors",
    "ResultMeta": ".results.meta",
    "Robot": ".model.robot",
    "RobotFileError": ".errors",
    "RobotOptionError": ".errors",
    "SimulationError": ".errors",
    "Status": ".results.meta",
    "TaskError": ".errors",
    "UnsupportedJointError": ".errors",
    "__version__": ".version",
    "build_problem": ".problem.problem",
    "constant_inertia": ".model.dynamics",
    "load_problem": ".problem.file",
    "load_result": ".results.result",
    "load_robot": ".model.robot",
    "load_robot_from_urdf_string": ".model.robot",
    "solve": ".dp.driver",
}

__all__ = [
    "ArgumentError",
    "CartesianPath",
    "ClearanceSpec",
    "CriterionError",
    "DisturbanceTerms",
    "EndEffectorTask",
    "FrameNotFoundError",
    "Grid",
    "InertiaError",
    "InternalError",
    "JdtPinError",
    "JointNotFoundError",
    "Obstacle",
    "Problem",
    "ProblemError",
    "RedundancyError",
    "RedundancyMap",
    "ResourceError",
    "Result",
    "ResultError",
    "ResultFileError",
    "ResultMeta",
    "Robot",
    "RobotFileError",
    "RobotOptionError",
    "SimulationError",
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


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'jdt_pin' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # static analysers see the eager imports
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
        ResourceError,
        ResultError,
        ResultFileError,
        RobotFileError,
        RobotOptionError,
        SimulationError,
        TaskError,
        UnsupportedJointError,
    )
    from .model.clearance import ClearanceSpec, Obstacle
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
