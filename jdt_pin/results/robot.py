"""Rebuild the robot a result was computed for, from the result's metadata alone.

The rule (:class:`~jdt_pin.results.meta.RobotInfo`): the URDF text stored in
the result wins — the robot is exactly the one that was solved for, wherever
the file was copied. Meshes, which only the viewer needs, are looked for in
the stored ``package_dirs``, beside the original URDF path and, for an
example-robot-data robot, in that package on this machine. Results written
before version 0.2.0 store no URDF text and are rebuilt from their ``source``
(a URDF path, which must still exist, or an example-robot-data name).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ResultError
from ..model.robot import Robot, default_package_dirs, load_robot, load_robot_from_urdf_string
from .meta import ResultMeta


def robot_of(meta: ResultMeta) -> Robot:
    """The :class:`~jdt_pin.model.Robot` described by ``meta.robot``.

    Raises:
        ResultError: The metadata describes no robot.
        JdtPinError: The robot cannot be rebuilt (for a pre-0.2.0 file: its URDF is gone).
    """
    info = meta.robot
    if info is None:
        raise ResultError("the result's metadata describes no robot")
    options = {"locked_joints": dict(info.locked_joints), "gravity": list(info.gravity),
               "joint_limits": dict(info.joint_limits), "gravity_feedforward": bool(info.gravity_feedforward),
               "payload": dict(info.payload)}
    if not info.urdf_xml:
        return load_robot(info.source or info.urdf, info.ee_frame, package_dirs=info.package_dirs or None, **options)
    dirs = [d for d in info.package_dirs if Path(d).is_dir()]
    dirs += [d for d in default_package_dirs(info.source) if d not in dirs]
    return load_robot_from_urdf_string(info.urdf_xml, info.ee_frame, package_dirs=dirs, urdf_path=info.urdf,
                                       source=info.source, **options)
