"""The robot model: a URDF in, a validated Pinocchio model and its disturbance-torque split out."""

from .dynamics import DisturbanceModel, DisturbanceTerms, constant_inertia
from .robot import Robot, frame_id, load_robot, load_robot_from_urdf_string, lock_configuration

__all__ = [
    "DisturbanceModel",
    "DisturbanceTerms",
    "Robot",
    "constant_inertia",
    "frame_id",
    "load_robot",
    "load_robot_from_urdf_string",
    "lock_configuration",
]
