"""The joint types jdt_pin supports: one-degree-of-freedom joints only."""

from __future__ import annotations

import pinocchio as pin

#: Pinocchio joint model short names jdt_pin handles, and their kind.
SUPPORTED_JOINTS: dict[str, str] = {
    "JointModelRX": "revolute",
    "JointModelRY": "revolute",
    "JointModelRZ": "revolute",
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelRUBX": "continuous",
    "JointModelRUBY": "continuous",
    "JointModelRUBZ": "continuous",
    "JointModelRevoluteUnboundedUnaligned": "continuous",
    "JointModelPX": "prismatic",
    "JointModelPY": "prismatic",
    "JointModelPZ": "prismatic",
    "JointModelPrismaticUnaligned": "prismatic",
}


def joint_kind(model: pin.Model, joint_id: int) -> str:
    """``"revolute"``, ``"continuous"`` or ``"prismatic"`` for joint ``joint_id`` of ``model``."""
    return SUPPORTED_JOINTS[model.joints[joint_id].shortname()]
