r"""Robot model: a URDF (or an example-robot-data name) loaded into Pinocchio.

:func:`load_robot` validates the description, builds a fixed-base Pinocchio
model (optionally with joints locked), and returns a :class:`Robot` that
carries the model, its data, the end-effector frame and the dynamics split of
:mod:`jdt_pin.model.dynamics`. :func:`load_robot_from_urdf_string` does the
same from the URDF's text (how a saved result rebuilds its robot anywhere).

Conventions
-----------
* ``q`` is Pinocchio's configuration vector (length ``nq``); ``v`` and ``a``
  are joint velocities and accelerations (length ``nv``). Every supported
  joint has one degree of freedom, so ``nv`` is the number of joints.
  A continuous joint has ``nq = 2`` (its cosine and sine); revolute and
  prismatic joints have ``nq = 1``.
* *Joint coordinates* (length ``nv``) are the joint angles [rad] and
  displacements [m]; :meth:`Robot.configuration` and :meth:`Robot.coordinates`
  convert. A continuous joint's coordinate is wrapped to (-pi, pi].
* Units are SI: m, rad, kg, s, N, N·m.
"""

from __future__ import annotations

import io
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import NamedTuple
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from ..errors import (
    ArgumentError,
    FrameNotFoundError,
    InertiaError,
    JointNotFoundError,
    RobotFileError,
    RobotOptionError,
    UnsupportedJointError,
    format_choices,
)
from . import dynamics
from .joints import SUPPORTED_JOINTS, joint_kind

logger = logging.getLogger(__name__)

GravityLike = bool | Sequence[float] | np.ndarray

#: Standard gravity [m/s^2], along -z of the world frame.
STANDARD_GRAVITY = np.array([0.0, 0.0, -9.81])


class Robot:
    """A fixed-base arm: Pinocchio model and data plus an end-effector frame.

    Build one with :func:`load_robot`. Attributes:

    Attributes:
        model: Pinocchio model (gravity as requested, locked joints removed).
        data: Pinocchio data of ``model``, reused by the methods (not thread safe).
        ee_frame: Name of the end-effector frame.
        ee_frame_id: Index of that frame in ``model.frames``.
        joint_names: Names of the moving joints, in velocity order.
        joint_kinds: ``"revolute"``, ``"continuous"`` or ``"prismatic"`` per joint.
        urdf_path: Path of the URDF the model was built from (None when built from text alone).
        urdf_xml: The URDF's text, exactly as the model was built from it.
        package_dirs: Directories used to resolve ``package://`` URIs (meshes).
        locked_joints: Locked joint names and the coordinate they are locked at.
        source: What the user passed to :func:`load_robot`: a URDF path or an
            example-robot-data name.
        mimic_joints: Mimic couplings of moving joints ``{follower: (leader,
            multiplier, offset)}``: empty unless loaded with ``refuse_mimic=False``.
        joint_limits: The limits that replace the URDF's, as given to
            :func:`load_robot` (``{joint: {"position": [lower, upper],
            "velocity": v, "effort": e}}``, each key optional); the model's
            limit arrays already hold them.
        gravity_feedforward: The joint servos feed g(q) forward: the disturbance
            torque then excludes gravity (:class:`~jdt_pin.model.dynamics.DisturbanceModel`).
        payload: The payload added to the end-effector frame's body, as given to
            :func:`load_robot` (``{"mass": m, "com": [x, y, z]}``; empty: none).
    """

    def __init__(
        self,
        model: pin.Model,
        ee_frame: str,
        urdf_path: Path | None,
        urdf_xml: str,
        package_dirs: tuple[str, ...] = (),
        locked_joints: Mapping[str, float] | None = None,
        source: str = "",
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.urdf_path = None if urdf_path is None else Path(urdf_path)
        self.urdf_xml = urdf_xml
        self.package_dirs = tuple(package_dirs)
        self.locked_joints = dict(locked_joints or {})
        self.source = source or str(urdf_path)
        self.mimic_joints: dict[str, tuple[str, float, float]] = {}
        self.joint_limits: dict[str, dict] = {}
        self.gravity_feedforward = False
        self.payload: dict = {}
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.joint_kinds: tuple[str, ...] = tuple(joint_kind(model, j) for j in range(1, model.njoints))
        self.ee_frame = ee_frame
        self.ee_frame_id = frame_id(model, ee_frame)

    # ------------------------------------------------------------------ sizes
    @property
    def nq(self) -> int:
        """Size of the configuration vector ``q``."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Number of degrees of freedom (= number of joints)."""
        return self.model.nv

    @property
    def gravity(self) -> np.ndarray:
        """Gravity acceleration in the world frame [m/s^2], shape (3,)."""
        return np.array(self.model.gravity.linear)

    def __repr__(self) -> str:
        return (
            f"Robot({self.model.name!r}, nv={self.nv}, ee_frame={self.ee_frame!r}, "
            f"gravity={self.gravity.tolist()})"
        )

    # ----------------------------------------------------------- joint access
    def joint_index(self, name: str) -> int:
        """Velocity index (0-based, in ``v``) of the joint called ``name``."""
        if name not in self.joint_names:
            hint = ""
            if name in self.locked_joints:
                hint = " (it is locked)"
            raise JointNotFoundError(
                f"unknown joint {name!r}{hint}; the moving joints are: "
                f"{format_choices(self.joint_names)}"
            )
        return self.model.joints[self.model.getJointId(name)].idx_v

    def configuration(self, coordinates: np.ndarray) -> np.ndarray:
        """Configuration ``q`` (nq,) from joint coordinates (nv,) [rad or m].

        Also accepts a batch of shape (N, nv) and returns (N, nq).
        """
        coords = np.asarray(coordinates, dtype=float)
        if coords.shape[-1] != self.nv:
            raise ArgumentError(f"expected {self.nv} joint coordinates, got shape {coords.shape}")
        if coords.ndim == 2:
            return np.array([self.configuration(c) for c in coords])
        return pin.integrate(self.model, self._neutral, coords)

    def coordinates(self, q: np.ndarray) -> np.ndarray:
        """Joint coordinates (nv,) [rad or m] of a configuration ``q`` (nq,).

        Also accepts a batch of shape (N, nq). Continuous joints are wrapped to
        (-pi, pi].
        """
        q = np.asarray(q, dtype=float)
        if q.ndim == 2:
            return np.array([self.coordinates(x) for x in q])
        return pin.difference(self.model, self._neutral, q)

    @cached_property
    def _neutral(self) -> np.ndarray:
        """The model's neutral configuration (nq,): coordinates are measured from it."""
        return pin.neutral(self.model)

    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper joint coordinate limits (nv,) [rad or m]; ±inf if unlimited."""
        lower, upper = self._position_limits
        return lower.copy(), upper.copy()

    @cached_property
    def _position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        lower = np.full(self.nv, -np.inf)
        upper = np.full(self.nv, np.inf)
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            if joint_kind(self.model, j) == "continuous":
                continue
            lower[jm.idx_v] = self.model.lowerPositionLimit[jm.idx_q]
            upper[jm.idx_v] = self.model.upperPositionLimit[jm.idx_q]
        return lower, upper

    def velocity_limits(self) -> np.ndarray:
        """Joint speed limits (nv,) [rad/s or m/s] from the URDF; inf where the URDF gives none (0)."""
        limits = np.array(self.model.velocityLimit, dtype=float)
        return np.where(limits > 0.0, limits, np.inf)

    def effort_limits(self) -> np.ndarray:
        """Joint effort limits (nv,) [N·m or N] from the URDF."""
        return np.array(self.model.effortLimit, dtype=float)

    # ------------------------------------------------------------- kinematics
    def frame_chain(self, frame: str | None = None) -> list[int]:
        """Velocity indices of the moving joints that carry ``frame`` (default: the end effector), root to tip.

        The other joints (another arm, a head) do not move the frame: a task
        on it cannot use them.
        """
        fid = self.ee_frame_id if frame is None else frame_id(self.model, frame)
        model = self.model
        parent = model.frames[fid].parentJoint
        return [model.joints[j].idx_v for j in model.supports[parent] if j > 0 and model.joints[j].nv > 0]

    def lock_order(self, frame: str | None = None) -> list[int]:
        """Velocity indices of the joints in the order to lock them to lower r (``jdt init``'s rule).

        First the joints that do not move ``frame`` (another arm, a head; the
        last in velocity order first), then the chain's joints from the most
        distal (a wrist joint matters least to the frame's position) to the root.
        """
        chain = self.frame_chain(frame)
        return [i for i in reversed(range(self.nv)) if i not in chain] + chain[::-1]

    def frame_placement(self, q: np.ndarray, frame: str | None = None) -> pin.SE3:
        """World placement of ``frame`` (default: the end-effector frame) at ``q``."""
        fid = self.ee_frame_id if frame is None else frame_id(self.model, frame)
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.SE3(self.data.oMf[fid])

    def visual_geometry(self) -> pin.GeometryModel:
        """The visual geometry (locked joints removed), for the viewer.

        Read from the robot's URDF file when it is still there and unchanged
        (meshes given relative to it resolve), else from the URDF text the
        robot was built from, with meshes looked for in :attr:`package_dirs`.

        Raises:
            RobotFileError: A mesh cannot be found or read; the message names
                the folders that were searched.
        """
        return self._geometry(pin.GeometryType.VISUAL)

    def collision_geometry(self) -> pin.GeometryModel:
        """The collision geometry (URDF ``<collision>``; ``<visual>`` where the URDF has none), locked joints removed.

        Read like :meth:`visual_geometry`; used for clearance
        (:mod:`jdt_pin.model.clearance`).
        """
        geom = self._geometry(pin.GeometryType.COLLISION)
        return geom if geom.ngeoms else self._geometry(pin.GeometryType.VISUAL)

    def _geometry(self, kind) -> pin.GeometryModel:
        path = self.urdf_path
        try:
            full = pin.buildModelFromXML(self.urdf_xml)
            if path is not None and path.is_file() and path.read_text() == self.urdf_xml:
                geom = pin.buildGeomFromUrdf(full, str(path), kind, package_dirs=list(self.package_dirs))
            else:
                geom = pin.buildGeomFromUrdfString(full, self.urdf_xml, kind, package_dirs=list(self.package_dirs))
        except (RuntimeError, ValueError, OSError) as exc:  # Pinocchio: a missing mesh, an unresolvable package://
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            what = "visual" if kind == pin.GeometryType.VISUAL else "collision"
            raise RobotFileError(
                f"the {what} meshes of {self.source} cannot be loaded ({first}); package:// URIs are looked up in "
                f"the folders {list(self.package_dirs) or 'none'} — each must contain the package named in the "
                "URI (package_dirs in the problem file, --package-dir on the command line)") from exc
        if self.locked_joints:
            ids, q_ref = lock_configuration(full, self.locked_joints)
            _, geom = pin.buildReducedModel(full, geom, ids, q_ref)
        return geom

    def joint_points(self, q: np.ndarray) -> np.ndarray:
        """World positions (N, njoints + 1, 3) [m] of the base, every joint and the end-effector frame.

        ``q`` is one configuration (nq,) or a batch (N, nq).
        """
        q = np.atleast_2d(q)
        model, data = self.model, self.data
        out = np.empty((len(q), model.njoints + 1, 3))
        for k, qk in enumerate(q):
            pin.framesForwardKinematics(model, data, qk)
            out[k, 0] = 0.0
            for j in range(1, model.njoints):
                out[k, j] = data.oMi[j].translation
            out[k, -1] = data.oMf[self.ee_frame_id].translation
        return out

    # --------------------------------------------------------------- dynamics
    def inertia(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix D(q) (nv, nv) [kg·m^2, kg·m, kg] from CRBA."""
        return dynamics.inertia_matrix(self.model, self.data, q)

    @cached_property
    def disturbance_model(self) -> dynamics.DisturbanceModel:
        """The :class:`~jdt_pin.model.dynamics.DisturbanceModel` of this robot (built on first use)."""
        return dynamics.DisturbanceModel(self.model, gravity_fed_forward=self.gravity_feedforward)

    def constant_inertia(self) -> np.ndarray:
        r"""Constant diagonal inertia :math:`\hat D` (nv,), paper eq. (3).

        See :func:`jdt_pin.model.dynamics.constant_inertia` for its exact definition.
        """
        return self.disturbance_model.constant_inertia.copy()

    def inverse_dynamics(self, q, v, a) -> np.ndarray:
        r"""Joint torques :math:`\tau = D(q)a + C(q,v)v + g(q)` from RNEA.

        Arguments are single states (q: (nq,), v, a: (nv,)) or batches of
        shape (N, nq), (N, nv), (N, nv); the result is (nv,) or (N, nv) [N·m or N].
        """
        return self.disturbance_model.terms(q, v, a).torque

    def disturbance_torque(self, q, v, a) -> np.ndarray:
        r"""Joint disturbance torque :math:`\tau_d = \tau - \hat D \odot a` (paper eq. 4).

        Same shapes as :meth:`inverse_dynamics`; gravity is included when the
        model has gravity, unless the servos feed it forward (``gravity_feedforward``).
        """
        return self.disturbance_model.terms(q, v, a).disturbance

    def disturbance_terms(self, q, v, a) -> dynamics.DisturbanceTerms:
        """All pieces of the torque split, for plotting: see :class:`~jdt_pin.model.dynamics.DisturbanceTerms`."""
        return self.disturbance_model.terms(q, v, a)


# ---------------------------------------------------------------------------
def frame_id(model: pin.Model, name: str) -> int:
    """Index of the frame called ``name`` in ``model``; a clear error if absent."""
    names = [f.name for f in model.frames]
    if name not in names:
        raise FrameNotFoundError(
            f"unknown frame {name!r} in model {model.name!r}; its frames are: "
            f"{format_choices(names)}"
        )
    return names.index(name)


def load_robot(
    source: str | Path,
    ee_frame: str,
    locked_joints: Iterable[str] | Mapping[str, float] = (),
    gravity: GravityLike = True,
    package_dirs: Sequence[str | Path] | str | Path | None = None,
    refuse_mimic: bool = True,
    joint_limits: Mapping[str, Mapping] | None = None,
    gravity_feedforward: bool = False,
    payload: Mapping | None = None,
) -> Robot:
    r"""Load a fixed-base arm from a URDF file or an example-robot-data name.

    Args:
        source: Path to a ``.urdf`` file, or the name of an example-robot-data
            robot (e.g. ``"panda"``, ``"ur5"``, ``"xarm7"``).
        ee_frame: Name of the end-effector frame (a URDF link or joint name).
        locked_joints: Joints to remove from the model, each frozen at a
            coordinate [rad or m]: a mapping ``{name: value}``, or a sequence of
            names locked at 0. Uses Pinocchio's ``buildReducedModel``.
        gravity: ``True`` for standard gravity (0, 0, -9.81) m/s^2 in the world
            frame, ``False`` for none, or a 3-vector [m/s^2].
        package_dirs: Directories that resolve ``package://`` URIs. Needed only
            for meshes (the viewer); dynamics use inertials alone. Defaults to
            the URDF's folder and its parents (example-robot-data: its model dir).
        refuse_mimic: Refuse mimic joints that are not locked consistently
            (see :func:`_check_mimic_joints`); False only to inspect a robot
            (``jdt robot``): the couplings are then listed in ``mimic_joints``
            but not enforced.
        joint_limits: Limits that replace the URDF's for some moving joints:
            ``{joint: {"position": [lower, upper], "velocity": v, "effort": e}}``
            (each key optional) in rad, rad/s, N·m — m, m/s, N for a prismatic
            joint. A joint stop or a slower drive without editing the URDF.
        gravity_feedforward: The joint servos feed the gravity torque g(q)
            forward (as real drives do): the disturbance torque excludes it.
            Default False, the paper's definition (gravity is a disturbance).
        payload: A point mass carried at the end effector: ``{"mass": m [kg],
            "com": [x, y, z] [m]}`` (its centre in the end-effector frame,
            default the frame's origin), added to the body the frame is on.

    Returns:
        The validated :class:`Robot`.

    Raises:
        RobotFileError: The file does not exist, is not XML or not a URDF, or
            the example-robot-data name is unknown.
        UnsupportedJointError: A floating or planar root joint, or any joint
            that is not revolute, continuous or prismatic.
        InertiaError: A moving body with zero or missing mass or inertia.
        JointNotFoundError: A locked joint that the model does not have.
        FrameNotFoundError: ``ee_frame`` is not a frame of the model.
    """
    urdf_path, default_dirs = _resolve_source(source)
    try:
        xml = urdf_path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotFileError(f"cannot read robot file {str(urdf_path)!r}: {exc}") from exc
    return _build(xml, str(urdf_path), ee_frame, locked_joints, gravity,
                  _package_dirs(package_dirs, default_dirs), urdf_path, str(source), refuse_mimic, joint_limits,
                  gravity_feedforward, payload)


def load_robot_from_urdf_string(
    urdf_xml: str,
    ee_frame: str,
    locked_joints: Iterable[str] | Mapping[str, float] = (),
    gravity: GravityLike = True,
    package_dirs: Sequence[str | Path] = (),
    urdf_path: str | Path | None = None,
    source: str = "",
    joint_limits: Mapping[str, Mapping] | None = None,
    gravity_feedforward: bool = False,
    payload: Mapping | None = None,
) -> Robot:
    """:func:`load_robot` from the URDF's text; the same validation and the same errors.

    ``urdf_path`` (where the text came from, if known) and ``package_dirs``
    only serve to find meshes for the viewer; ``source`` labels the robot.
    """
    return _build(urdf_xml, "the URDF text" if urdf_path is None else str(urdf_path), ee_frame, locked_joints,
                  gravity, _package_dirs(package_dirs, ()), None if urdf_path is None else Path(urdf_path), source,
                  joint_limits=joint_limits, gravity_feedforward=gravity_feedforward, payload=payload)


def _build(xml: str, where: str, ee_frame, locked_joints, gravity, dirs, urdf_path, source,
           refuse_mimic: bool = True, joint_limits=None, gravity_feedforward: bool = False,
           payload=None) -> Robot:
    links_without_inertial, mimics = _check_urdf_text(xml, where)
    try:
        full = pin.buildModelFromXML(xml)
    except Exception as exc:  # Pinocchio raises plain RuntimeError / ValueError
        raise RobotFileError(f"Pinocchio could not build a model from {where}: {exc}") from exc
    _check_joint_types(full)
    gravity_vector = _gravity_vector(gravity)
    locks = _locked_joint_values(locked_joints)
    model = _lock_joints(full, locks)
    if refuse_mimic:
        _check_mimic_joints(mimics, locks)
    model.gravity = pin.Motion(gravity_vector, np.zeros(3))
    _check_inertias(model, links_without_inertial)
    overrides = _override_limits(model, joint_limits or {}, locks)
    frame_id(model, ee_frame)  # clear error before anything else uses it
    carried = _add_payload(model, ee_frame, payload)
    robot = Robot(model, ee_frame, urdf_path, xml, dirs, locks, source=source or where)
    robot.payload = carried
    robot.mimic_joints = {k: v for k, v in mimics.items() if k not in locks}
    robot.joint_limits = overrides
    if not isinstance(gravity_feedforward, (bool, np.bool_)):
        raise RobotOptionError(f"gravity_feedforward must be True or False, got {gravity_feedforward!r}")
    robot.gravity_feedforward = bool(gravity_feedforward)
    logger.debug("loaded %r", robot)
    return robot


# ---------------------------------------------------------------- internals
def _add_payload(model: pin.Model, ee_frame: str, payload: Mapping | None) -> dict:
    """Add ``payload`` (see :func:`load_robot`) to the body of ``ee_frame``; returns it normalised ({} for none)."""
    if not payload:
        return {}
    if not isinstance(payload, Mapping) or set(payload) - {"mass", "com"} or "mass" not in payload:
        raise RobotOptionError(f"payload must be a table {{mass = kg, com = [x, y, z] m}}, got {payload!r}")
    mass = payload["mass"]
    com = payload.get("com", [0.0, 0.0, 0.0])
    if not _finite_number(mass) or mass < 0:
        raise RobotOptionError(f"payload mass must be a non-negative number [kg], got {mass!r}")
    if not (isinstance(com, (list, tuple, np.ndarray)) and len(com) == 3 and all(_finite_number(c) for c in com)):
        raise RobotOptionError(f"payload com must be 3 numbers [m] in the {ee_frame!r} frame, got {com!r}")
    frame = model.frames[frame_id(model, ee_frame)]
    if frame.parentJoint == 0:
        raise RobotOptionError(f"the frame {ee_frame!r} is fixed to the world: a payload there moves nothing")
    inertia = pin.Inertia(float(mass), np.asarray(com, dtype=float), np.zeros((3, 3)))
    model.appendBodyToJoint(frame.parentJoint, inertia, frame.placement)
    return {"mass": float(mass), "com": [float(c) for c in com]}



def _resolve_source(source: str | Path) -> tuple[Path, tuple[str, ...]]:
    """URDF path and default package dirs for a path or an example-robot-data name.

    ``erd:NAME`` is always an example-robot-data name and ``file:PATH`` always
    a file. Without a prefix, a source is a file when it names an existing
    file, ends in ``.urdf``/``.xml`` or contains a ``/``; otherwise a name (a
    folder called ``panda`` in the working directory does not shadow the
    robot ``panda``).
    """
    text = str(source)
    if text.startswith("erd:"):
        return _example_robot_data_urdf(text[4:])
    forced_file = text.startswith("file:")
    path = Path(text[5:] if forced_file else text).expanduser()
    if forced_file or path.suffix.lower() in (".urdf", ".xml") or path.is_file() or "/" in text:
        if not path.is_file():
            what = "is a folder, not a robot file" if path.is_dir() else "does not exist"
            raise RobotFileError(f"robot file {str(path)!r} {what}")
        path = path.resolve()
        return path, tuple(str(p) for p in [path.parent, *path.parents][:6])
    return _example_robot_data_urdf(text)


def example_robot_data_names() -> list[str]:
    """The names example-robot-data can load (``jdt robots`` lists them with their joints)."""
    from example_robot_data.robots_loader import ROBOTS

    return sorted(ROBOTS)


class RobotSummary(NamedTuple):
    """What ``jdt robots`` shows of a robot without loading it fully: its moving joints and inertias."""

    joints: int
    kinds: dict
    inertias: bool
    mimic: int
    problem: str = ""

    def __str__(self) -> str:
        if self.problem:
            return f"{'-':>6}  cannot be loaded: {self.problem}"
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(self.kinds.items()))
        note = "yes" if self.inertias else "no (some moving link lacks mass or inertia)"
        return f"{self.joints:>6}  {kinds:<34} {note}" + (f"; {self.mimic} mimic joint(s)" if self.mimic else "")


def robot_summary(source: str) -> RobotSummary:
    """A :class:`RobotSummary` of a URDF path or example-robot-data name (never raises)."""
    try:
        path, _ = _resolve_source(source)
        xml = path.read_text()
        model = pin.buildModelFromXML(xml)
        _, mimics = _check_urdf_text(xml, str(path))
    except Exception as exc:  # a listing must go on past a robot it cannot read
        return RobotSummary(0, {}, False, 0, str(exc).splitlines()[0][:80] if str(exc) else type(exc).__name__)
    kinds: dict[str, int] = {}
    for j in range(1, model.njoints):
        short = model.joints[j].shortname()
        kind = joint_kind(model, j) if short in SUPPORTED_JOINTS else short.removeprefix("JointModel").lower()
        kinds[kind] = kinds.get(kind, 0) + 1
    inertias = all(model.inertias[j].mass > 0.0 and np.any(model.inertias[j].inertia > 0.0)
                   for j in range(1, model.njoints))
    return RobotSummary(model.nv, kinds, bool(inertias), len(mimics))


def leaf_frames(model: pin.Model) -> list[str]:
    """Frames on the links at the ends of the kinematic tree (likely end effectors), most distal last."""
    parents = {model.parents[j] for j in range(1, model.njoints)}
    leaves = {j for j in range(1, model.njoints) if j not in parents}
    kinds = (pin.FrameType.BODY, pin.FrameType.OP_FRAME)
    return [f.name for f in model.frames if f.parentJoint in leaves and f.type in kinds]


def _example_robot_data_urdf(name: str) -> tuple[Path, tuple[str, ...]]:
    from example_robot_data.robots_loader import ROBOTS

    if name not in ROBOTS:
        raise RobotFileError(
            f"{name!r} is neither an existing URDF file nor an example-robot-data robot "
            f"({len(ROBOTS)} names, e.g. {format_choices(sorted(ROBOTS), limit=8)}; `jdt robots` lists them "
            "all); write erd:NAME or file:PATH to say which you mean"
        )
    loader_cls = ROBOTS[name]
    from example_robot_data.utils import getModelPath

    subpath = Path(loader_cls.path) / loader_cls.urdf_subpath / loader_cls.urdf_filename
    model_dir = Path(getModelPath(str(subpath)))
    return (model_dir / subpath).resolve(), (str(model_dir), str(model_dir.parent), str(model_dir.parent.parent))


def default_package_dirs(source: str | Path) -> tuple[str, ...]:
    """Folders that resolve ``package://`` URIs for ``source`` on this machine (empty if none exist).

    For an example-robot-data name: that package's model folders; for a URDF
    path: its folder and parents, if the file still exists.
    """
    try:
        return _resolve_source(source)[1]
    except RobotFileError:
        return ()


def _package_dirs(given, default: tuple[str, ...]) -> tuple[str, ...]:
    if given is None:
        return default
    if isinstance(given, (str, Path)):
        given = [given]
    return tuple(str(Path(p).expanduser()) for p in given)


def _check_urdf_text(xml: str, where: str) -> tuple[set[str], dict[str, tuple[str, float, float]]]:
    """Reject text that is not URDF (yourdfpy parses the structure).

    Returns the names of the links that have no ``<inertial>`` element, and
    the mimic couplings ``{follower: (leader, multiplier, offset)}``.
    """
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise RobotFileError(f"{where} is not a URDF file: it is not valid XML ({exc})") from exc
    if root.tag != "robot":
        raise RobotFileError(
            f"{where} is not a URDF file: its root element is <{root.tag}>, expected <robot>"
        )
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(io.BytesIO(xml.encode()), build_scene_graph=False, load_meshes=False)
    except Exception as exc:
        raise RobotFileError(f"{where} is not a valid URDF: {exc}") from exc
    mimics = {
        joint.name: (joint.mimic.joint, float(joint.mimic.multiplier or 1.0), float(joint.mimic.offset or 0.0))
        for joint in urdf.robot.joints if joint.mimic is not None
    }
    return {link.name for link in urdf.robot.links if link.inertial is None}, mimics


def _check_mimic_joints(mimics: Mapping[str, tuple[str, float, float]], locks: Mapping[str, float]) -> None:
    """Refuse a mimic coupling (URDF ``<mimic>``) that the model would not honour.

    jdt_pin treats every moving joint as an independent coordinate, so a
    follower and its leader must both be locked, at values that satisfy
    follower = multiplier * leader + offset.
    """
    for follower, (leader, multiplier, offset) in mimics.items():
        free = [name for name in (follower, leader) if name not in locks]
        if free:
            raise UnsupportedJointError(
                f"joint {follower!r} mimics joint {leader!r} (URDF <mimic>, {follower} = {multiplier:g} * "
                f"{leader} + {offset:g}); jdt_pin models every joint as independent, so the coupling would be "
                f"violated: lock both (locked_joints = {{ {leader} = VALUE, {follower} = {multiplier:g} * VALUE + "
                f"{offset:g} }}), or remove the <mimic> element and list the joint as an ordinary one"
            )
        expected = multiplier * locks[leader] + offset
        if abs(locks[follower] - expected) > 1e-9 * max(1.0, abs(expected)):
            raise UnsupportedJointError(
                f"locked joint {follower!r} = {locks[follower]:g} breaks its mimic coupling with {leader!r} "
                f"= {locks[leader]:g}: it must be {multiplier:g} * {locks[leader]:g} + {offset:g} = {expected:g}"
            )


def _check_joint_types(model: pin.Model) -> None:
    for j in range(1, model.njoints):
        shortname = model.joints[j].shortname()
        if shortname in SUPPORTED_JOINTS:
            continue
        name = model.names[j]
        if model.parents[j] == 0 and shortname in ("JointModelFreeFlyer", "JointModelPlanar"):
            kind = "floating" if shortname == "JointModelFreeFlyer" else "planar"
            raise UnsupportedJointError(
                f"joint {name!r} is a {kind} root joint: jdt_pin handles fixed-base arms "
                "only; make it a fixed joint in the URDF"
            )
        raise UnsupportedJointError(
            f"joint {name!r} has Pinocchio type {shortname}, which jdt_pin does not "
            "support; supported joint types: revolute, continuous, prismatic (and fixed)"
        )


def _locked_joint_values(locked) -> dict[str, float]:
    if isinstance(locked, Mapping):
        values = {}
        for name, value in locked.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise RobotOptionError(f"locked joint {name!r}: the value must be a number [rad or m], got {value!r}")
            values[str(name)] = float(value)
        return values
    if isinstance(locked, str):
        return {locked: 0.0}
    return {str(name): 0.0 for name in locked}


def lock_configuration(model: pin.Model, locks: Mapping[str, float]) -> tuple[list[int], np.ndarray]:
    """Joint ids to lock and the reference configuration holding them at their values."""
    moving = list(model.names[1:])
    q_ref = pin.neutral(model)
    ids = []
    for name, value in locks.items():
        if name not in moving:
            raise JointNotFoundError(
                f"cannot lock unknown joint {name!r}; the model's joints are: "
                f"{format_choices(moving)}"
            )
        jid = model.getJointId(name)
        joint = model.joints[jid]
        if joint_kind(model, jid) == "continuous":
            q_ref[joint.idx_q : joint.idx_q + 2] = (np.cos(value), np.sin(value))
        else:
            q_ref[joint.idx_q] = value
        ids.append(jid)
    return sorted(ids), q_ref


LIMIT_KEYS = ("position", "velocity", "effort")


def _override_limits(model: pin.Model, limits: Mapping[str, Mapping], locks: Mapping[str, float]) -> dict:
    """Write ``limits`` (see :func:`load_robot`) into ``model``'s limit arrays; the normalised overrides."""
    moving = list(model.names[1:])
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    velocity, effort = model.velocityLimit.copy(), model.effortLimit.copy()
    out = {}
    for name, spec in limits.items():
        where = f"joint_limits.{name}"
        if name not in moving:
            state = "is locked" if name in locks else "is not a moving joint of the model"
            raise JointNotFoundError(f"{where}: {name!r} {state}; moving joints: {format_choices(moving)}")
        if not isinstance(spec, Mapping) or not spec or set(spec) - set(LIMIT_KEYS):
            raise RobotOptionError(f"{where} must be a table with some of {format_choices(LIMIT_KEYS)}, "
                                   f"got {spec!r}")
        j = model.getJointId(name)
        iq, iv = model.joints[j].idx_q, model.joints[j].idx_v
        kind = joint_kind(model, j)
        units = ("m", "m/s", "N") if kind == "prismatic" else ("rad", "rad/s", "N·m")
        entry = {}
        if "position" in spec:
            value = spec["position"]
            if kind == "continuous":
                raise RobotOptionError(f"{where}.position: {name!r} is a continuous joint, which has no position "
                                       "limits (its coordinate wraps); make it revolute in the URDF to stop it")
            if (not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2
                    or not all(_finite_number(v) for v in value) or not float(value[0]) < float(value[1])):
                raise RobotOptionError(f"{where}.position must be [lower, upper] [{units[0]}] with lower < upper, "
                                       f"got {value!r}")
            lower[iq], upper[iq] = float(value[0]), float(value[1])
            entry["position"] = [float(value[0]), float(value[1])]
        for key, array, unit in (("velocity", velocity, units[1]), ("effort", effort, units[2])):
            if key in spec:
                value = spec[key]
                if not _finite_number(value) or not float(value) > 0:
                    raise RobotOptionError(f"{where}.{key} must be a positive number [{unit}], got {value!r}")
                array[iv] = float(value)
                entry[key] = float(value)
        out[name] = entry
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper
    model.velocityLimit, model.effortLimit = velocity, effort
    return out


def _finite_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and \
        math.isfinite(float(value))


def _lock_joints(model: pin.Model, locks: Mapping[str, float]) -> pin.Model:
    if not locks:
        return model
    ids, q_ref = lock_configuration(model, locks)
    reduced = pin.buildReducedModel(model, ids, q_ref)
    if reduced.nv == 0:
        raise JointNotFoundError("every joint is locked: nothing is left to move")
    return reduced


def _gravity_vector(gravity: GravityLike) -> np.ndarray:
    if gravity is True:
        return STANDARD_GRAVITY.copy()
    if gravity is False or gravity is None:
        return np.zeros(3)
    try:
        vec = np.asarray(gravity, dtype=float)
    except (TypeError, ValueError):
        vec = None
    if isinstance(gravity, str) or vec is None or vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise RobotOptionError(f"gravity must be True, False or a finite 3-vector [m/s^2], got {gravity!r}")
    return vec


def _body_links(model: pin.Model, joint: int) -> list[str]:
    return [f.name for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint == joint]


def _check_inertias(model: pin.Model, links_without_inertial: set[str]) -> None:
    """Every body a joint moves must have a positive mass and a non-zero inertia tensor."""
    for j in range(1, model.njoints):
        body = model.inertias[j]
        links = _body_links(model, j)
        where = f"the body moved by joint {model.names[j]!r} (links: {', '.join(links) or '?'})"
        absent = sorted(set(links) & links_without_inertial)
        note = f"; links without an <inertial> element: {', '.join(absent)}" if absent else ""
        if not body.mass > 0.0:
            raise InertiaError(
                f"{where} has mass {body.mass:g} kg: every moving link needs an <inertial> "
                f"with positive <mass>, or its dynamics would silently be wrong{note}"
            )
        if not np.any(np.abs(body.inertia) > 0.0):
            raise InertiaError(
                f"{where} has a zero rotational inertia tensor: give its <inertial> a "
                f"physical <inertia> (ixx, iyy, izz > 0){note}"
            )
    D = dynamics.inertia_matrix(model, model.createData(), pin.neutral(model))
    if np.linalg.eigvalsh(D)[0] <= 0.0:
        raise InertiaError(
            "the joint-space inertia matrix is singular at the neutral configuration: "
            "some joint moves no mass; check the links' <inertial> elements"
        )
