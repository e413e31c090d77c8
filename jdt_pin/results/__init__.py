"""What a solve produces: results (immutable, saved as documented ``.npz`` files), their status and metadata."""

from .evaluate import empty_result, evaluate_motion, motion_result, problem_meta
from .meta import (
    ClearanceReport,
    ContinuousIntegrals,
    CriterionInfo,
    Discretisation,
    Polish,
    Refinement,
    ResultMeta,
    RobotInfo,
    SplineMotion,
    Status,
    TaskInfo,
    TorqueJumps,
)
from .result import Result, load_result

__all__ = [
    "ClearanceReport",
    "ContinuousIntegrals",
    "CriterionInfo",
    "Discretisation",
    "Polish",
    "Refinement",
    "Result",
    "ResultMeta",
    "RobotInfo",
    "SplineMotion",
    "Status",
    "TaskInfo",
    "TorqueJumps",
    "empty_result",
    "evaluate_motion",
    "load_result",
    "motion_result",
    "problem_meta",
]
