"""What a result says about itself: its :class:`Status` and its metadata, typed, in one place.

A result's metadata is a :class:`ResultMeta`; a results file stores it as
one JSON object (the ``meta`` entry of the ``.npz``) whose keys are the
field names below. Optional fields that are ``None`` are left out of the
JSON; keys this version does not know (written by a newer one) are kept in
:attr:`ResultMeta.extra` and written back unchanged.

==================== ================================================================
key                  content (SI units)
==================== ================================================================
``problem``          problem name; ``problem_file``: the file it came from ("" if none)
``preset``           grid preset (``"custom"``, ``"baseline:METHOD"``, ``"P+refined"``)
``robot``            :class:`RobotInfo`: how to rebuild the robot
``task``             :class:`TaskInfo`: the end-effector path
``criterion``        :class:`CriterionInfo`: what P is
``control_type``     ``"torque"`` or ``"acceleration"``; ``effort_limits``: enforced?
``terminal_position`` independent coordinates required at T (absent: free)
``terminal_halfwidth`` half the width of each joint's terminal range (null: one value; absent: none)
``local``            :func:`~jdt_pin.analysis.local.local_optimum`'s starts: each one's move, objective
                     (or why it failed) and time, the seed, the best start
``grid``             the grid preset as plain data (DP results)
``discretisation``   :class:`Discretisation`: sizes of the DP's grid (DP results)
``objective_dp``     the DP's own prediction of the objective (DP results)
``policy_bytes``     memory of the DP policy [bytes]; ``policy_compressed``: kept
                     zlib-compressed stage by stage (large grids)
``guarded_steps``    forward-pass steps whose interpolated acceleration would have
                     landed where no solve may stand, replaced by the guard (DP
                     results whose stage values were kept; :func:`jdt_pin.dp.driver._guarded`)
``retry``            present where (r = 1) the DP's motion and its prediction disagreed by more than
                     :data:`~jdt_pin.dp.driver.RETRY`, or the polish lowered the motion's objective by
                     more than :data:`~jdt_pin.dp.driver.POLISH_GAIN`, and the solve was repeated:
                     ``kind`` (``"close_folds"``: the motion cost more, the landings towards a fold of
                     the inverse kinematics closed; ``"finer_positions"``: it cost less or the polish
                     gained, the position step halved), ``cause`` (``"prediction"`` or ``"polish"``),
                     ``first`` and ``second``, each solve's ``status``,
                     ``objective``, ``objective_dp`` and ``objective_before`` (its DP motion's), and
                     ``chosen`` (``"first"`` or ``"second"``: the lower valid objective); where the
                     finer grid would not fit in memory, ``skipped`` (why) instead of ``second``; after a
                     ``"close_folds"`` solve whose DP motion was no better, the position step is halved
                     too: ``kind`` and ``second`` are then that solve's, ``earlier`` lists the one before
                     (its ``kind`` and figures), ``then_skipped`` says why a finer grid did not fit
``widened``          (r = 1) the grid's position range extended where the DP met an end of it inside the
                     independent joint's reach (:func:`jdt_pin.dp.driver._widened`): ``cause``
                     (``"motion"``: the motion came within a step of it; ``"no_motion"``: no valid motion,
                     feasible knots there), ``range`` and ``widened`` ([lower, upper] before and after),
                     ``first`` and ``second`` (each solve's figures, as in ``retry``), ``chosen``
                     (``"first"`` or ``"second"``); ``skipped`` (why) where the wider grid does not fit
``other_end``        (r = 1, ``candidates`` None) the check of the returned motion's end against the DP's
                     cost-to-come at rest (:func:`jdt_pin.dp.driver._other_end`): ``end`` and ``objective``
                     (the motion's end position and objective), ``valley`` (the ``end`` node and ``cost_to_come`` of the valley it
                     lies in), ``other`` (None: no lower valley; else its ``end``, ``cost_to_come``,
                     and the DP solved to it: ``status``, ``objective``, ``objective_dp``,
                     ``objective_before``), ``chosen`` (``"own"`` or ``"other"``)
``candidates``       the other ends and the seeds a DP solve polished (:mod:`jdt_pin.dp.candidates`,
                     :mod:`jdt_pin.dp.seeds`): ``count`` (other ends asked for); ``own``:
                     the DP's own end's ``status``, ``objective``, ``objective_dp`` (its
                     prediction), ``objective_before`` (its DP motion's, before the polish) and
                     ``reason`` (null, or why the DP's lattice holds no motion at all: the seeds
                     still ran, and the result is the best valid one); ``ends``, each with
                     ``end`` (independent coordinates), ``cost_to_come``, ``objective_dp``,
                     ``status``, ``objective``, ``joined`` (null, or the end of an earlier
                     optimum whose basin its polish reached, where it stopped); ``seeds``,
                     each with ``seed`` (its name), ``status``, ``objective``, ``joined``;
                     ``chosen``: the index in ``ends`` of the returned one, and
                     ``chosen_seed``: the returned seed's name (both null: the DP's own end)
``method``           local baseline's name; ``integration_step`` [s];
                     ``final_joint_speed`` [rad/s or m/s] (baselines)
``timings``          wall time per phase [s]; ``peak_rss_bytes``: peak memory [bytes]
``version``          jdt_pin version that wrote the result
``status``           a :class:`Status`; ``reason``: why not ok ("" when ok)
``objective``        ∫P dt, left rectangles over the rows but the last, re-evaluated
                     with Pinocchio [criterion units · s]
``integral_P1``,     the same for P1 = ‖τd‖² and P2 = ‖τ‖² [N²·m²·s]
``integral_P2``
``max_task_error``   largest task error along the motion [m; rad]
``gravity_share``    Σ‖g‖² / Σ‖τd‖² over the rows but the last (absent when the servos feed g forward)
``motion``           :class:`SplineMotion`: the continuous motion, when it is not
                     constant acceleration between samples (refined results)
``continuous``       :class:`ContinuousIntegrals` along the continuous motion
``torque_jumps``     :class:`TorqueJumps` along the continuous motion
``refinement``       :class:`Refinement`: before/after figures of a refinement
``polish``           :class:`Polish`: the local polish of a DP solution
``obstacles``        the problem's clearance as plain data: ``obstacles`` (shape,
                     position [m], rpy [rad], dimensions [m]), ``margin`` [m], ``links``,
                     ``self_pairs``, ``self_margin`` [m] (absent: no clearance)
``clearance``        :class:`ClearanceReport`: the smallest clearance along the motion
``peak_bound``       the bound on P at every sample, when the problem has one [criterion units]
==================== ================================================================

The robot's URDF text is stored beside the JSON (the ``urdf_xml`` entry of
the ``.npz``) and lives in :attr:`RobotInfo.urdf_xml` in memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from typing import Any, ClassVar

from ..errors import ResultFileError


class Status(str, Enum):
    """Outcome of a solve, a baseline run or a refinement (compares equal to its string value)."""

    OK = "ok"
    #: The DP found no motion that reaches rest at T within the bounds.
    INFEASIBLE = "infeasible"
    #: Inverse kinematics failed along the reconstructed motion.
    IK_FAILED = "ik_failed"
    #: The motion exists but breaks a joint position, speed or effort limit.
    CONSTRAINT_VIOLATION = "constraint_violation"
    #: A local baseline's integration diverged (non-finite state, runaway speeds).
    DIVERGED = "diverged"
    #: The refinement's optimiser stopped at a point that violates the constraints.
    REFINEMENT_INFEASIBLE = "refinement_infeasible"
    #: A file that records no status.
    UNKNOWN = "unknown"

    def __str__(self) -> str:
        """The plain value, e.g. ``ok``."""
        return self.value

    def __format__(self, spec: str) -> str:
        """Formats as the plain value."""
        return format(self.value, spec)

    @classmethod
    def parse(cls, value) -> Status:
        """The status called ``value`` (an unknown name from a newer version reads as UNKNOWN)."""
        try:
            return cls(value)
        except ValueError:
            return cls.UNKNOWN


class _Section:
    """Plain-data (JSON) conversion of a frozen dataclass; optional ``None`` fields are left out."""

    #: Fields holding nested sections, by name.
    _nested: ClassVar[dict[str, type]] = {}

    def to_dict(self) -> dict:
        """The JSON-ready dict."""
        out = {}
        for f in fields(self):
            if f.metadata.get("json") is False:
                continue
            value = getattr(self, f.name)
            if value is None:
                continue
            if isinstance(value, _Section):
                value = value.to_dict()
            elif isinstance(value, Enum):
                value = value.value
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict):
        """The section from its JSON dict (missing optional keys are ``None``)."""
        if not isinstance(data, dict):
            raise ResultFileError(f"metadata section {cls.__name__} must be a JSON object, got {data!r}")
        known = {f.name for f in fields(cls) if f.metadata.get("json") is not False}
        kwargs = {}
        for key, value in data.items():
            if key not in known:
                continue
            nested = cls._nested.get(key)
            kwargs[key] = nested.from_dict(value) if nested is not None and value is not None else value
        try:
            return cls(**kwargs)
        except TypeError as exc:
            raise ResultFileError(f"metadata section {cls.__name__} is incomplete: {exc}") from None


@dataclass(frozen=True)
class RobotInfo(_Section):
    """How to rebuild the robot a result was computed for.

    Attributes:
        source: What was passed to :func:`~jdt_pin.load_robot`: a URDF path or an example-robot-data name.
        urdf: Absolute path of the URDF when the result was computed.
        ee_frame: End-effector frame name.
        locked_joints: Locked joints and their coordinates [rad or m].
        gravity: Gravity [m/s^2] (3,).
        package_dirs: Folders that resolved ``package://`` URIs (meshes).
        joint_limits: Limits that replaced the URDF's (``load_robot``'s
            ``joint_limits``; the problem file's ``[robot].joint_limits``),
            applied again when the robot is rebuilt.
        gravity_feedforward: The servos fed g(q) forward: the result's τd, P1
            and ``tau_d`` exclude gravity (``tau_g`` still holds it).
        payload: The payload at the end effector (``load_robot``'s ``payload``), or empty.
        urdf_xml: The URDF's text (stored in the results file beside the JSON).
            When present it wins: the robot is rebuilt from it, wherever the
            file was copied; meshes are then looked for in ``package_dirs``,
            beside ``urdf`` and, for an example-robot-data robot, in that
            package on this machine. Results written before version 0.2.0
            have none and are rebuilt from ``source``.
    """

    source: str
    ee_frame: str
    urdf: str | None = None
    locked_joints: dict = field(default_factory=dict)
    gravity: list = field(default_factory=lambda: [0.0, 0.0, -9.81])
    joint_limits: dict = field(default_factory=dict)
    gravity_feedforward: bool = False
    payload: dict = field(default_factory=dict)
    package_dirs: list = field(default_factory=list)
    urdf_xml: str | None = field(default=None, metadata={"json": False}, repr=False, compare=False)


@dataclass(frozen=True)
class TaskInfo(_Section):
    """The task: ``kind`` ("planar", "position", "pose"), ``frame``, ``duration`` [s],
    ``waypoints`` (positions [m], one row each), the time ``scaling``'s name and
    ``segment_durations`` [s] (one per segment; None in files written before they were stored) and
    ``passing`` ("stop" or "spline": how the interior waypoints are passed)."""

    kind: str
    frame: str
    duration: float
    waypoints: list
    scaling: str = "quintic"
    segment_durations: list | None = None
    passing: str = "stop"


@dataclass(frozen=True)
class CriterionInfo(_Section):
    """The criterion: ``name``, diagonal ``weights`` (built-ins) or the user function's name (``callable``)."""

    name: str
    weights: list | None = None
    callable: str | None = None


@dataclass(frozen=True)
class Discretisation(_Section):
    """Sizes of the DP's grid: stages, nodes per stage, controls per node, knots of the dynamics table.

    ``transitions``: (node, control) pairs the backward pass covered.
    """

    n_steps: int
    dt: float
    n_positions: int
    n_velocities: int
    n_controls: int
    nodes: int
    transitions: int | None = None
    knots: int | None = None
    feasible_knots: int | None = None


@dataclass(frozen=True)
class SplineMotion(_Section):
    """The independent joint along a cubic B-spline: ``knots`` [s], ``coefficients`` [rad or m]."""

    knots: list
    coefficients: list
    kind: str = "cubic_bspline"


@dataclass(frozen=True)
class ContinuousIntegrals(_Section):
    """∫P dt along the continuous motion of the criterion (``objective``), of P1 and of P2, and the ``quadrature``."""

    objective: float
    P1: float
    P2: float
    quadrature: str = ""


@dataclass(frozen=True)
class TorqueJumps(_Section):
    """Torque discontinuities along the continuous motion [N·m or N] (see :func:`jdt_pin.analysis.torque_jumps`)."""

    interior: float
    interior_time: float
    start: float
    end: float
    max_change: float


@dataclass(frozen=True)
class Refinement(_Section):
    """A refinement's before/after figures, the optimiser's report and the time it took [s]."""

    ends: str
    objective_before: float
    objective_after: float
    continuous_before: float
    continuous_after: float
    jumps_before: TorqueJumps
    jumps_after: TorqueJumps
    optimizer: dict
    coefficients: int
    time: float

    _nested: ClassVar[dict[str, type]] = {"jumps_before": TorqueJumps, "jumps_after": TorqueJumps}


@dataclass(frozen=True)
class Polish(_Section):
    """A local polish of a DP solution (:func:`jdt_pin.dp.polish.polish`).

    ``objective_before`` / ``objective_after``: the re-evaluated objective of
    the DP's motion and of the polished one; ``accepted``: whether the result
    holds the polished motion (``reason`` says why not); ``optimizer``: the
    SQP's report (iterations, working-set rounds, first-order residual
    ``kkt_residual``, the model's objective before/after, the knot table's
    ``model_error`` and the exact model's ``exact_kkt_residual`` at the
    table's optimum, ``exact_rounds`` on exact node data, ``exact_skipped`` /
    ``exact_left_out`` where the exact phase was not run and why, and ``joined``: the
    index of an earlier end's optimum whose basin it reached, or None);
    ``time`` [s].
    """

    objective_before: float
    objective_after: float
    accepted: bool
    reason: str
    optimizer: dict
    time: float


@dataclass(frozen=True)
class ClearanceReport(_Section):
    """The smallest clearance along a motion (:mod:`jdt_pin.model.clearance`).

    ``min_slack`` [m]: the smallest distance minus margin over the samples
    and pairs (< 0: closer than the margin); ``min_distance`` [m]: that
    pair's distance there; ``pair`` and ``time`` [s] say where, and
    ``points`` ([[x, y, z], [x, y, z]], m, world frame) are the pair's two
    closest points then (the link's first). ``between_min_slack``,
    ``between_min_distance``, ``between_pair``, ``between_time`` and
    ``between_points``: the same on a time grid
    :data:`between_factor` times finer along the continuous motion (set by
    :func:`jdt_pin.analysis.annotate`).
    """

    min_slack: float
    min_distance: float
    pair: str
    time: float
    between_min_slack: float | None = None
    between_time: float | None = None
    between_factor: int | None = None
    points: list | None = None
    between_points: list | None = None
    between_pair: str | None = None
    between_min_distance: float | None = None

    def closest(self) -> tuple[float, float, float, str, list | None]:
        """The closest approach known: (slack [m], distance [m], time [s], pair, points), finer grid's if smaller."""
        if self.between_min_slack is not None and self.between_min_slack < self.min_slack:
            distance = self.between_min_distance
            if distance is None:  # written before the field existed: the samples' pair's margin
                distance = self.between_min_slack + self.min_distance - self.min_slack
            return (self.between_min_slack, distance, float(self.between_time), self.between_pair or self.pair,
                    self.between_points)
        return self.min_slack, self.min_distance, self.time, self.pair, self.points


@dataclass(frozen=True)
class ResultMeta(_Section):
    """A result's metadata; see the module docstring for every field."""

    problem: str = ""
    problem_file: str = ""
    preset: str = ""
    robot: RobotInfo | None = None
    task: TaskInfo | None = None
    criterion: CriterionInfo | None = None
    control_type: str | None = None
    effort_limits: bool | None = None
    terminal_position: list | None = None
    terminal_halfwidth: list | None = None
    local: dict | None = None
    grid: dict | None = None
    discretisation: Discretisation | None = None
    objective_dp: float | None = None
    policy_bytes: int | None = None
    policy_compressed: bool | None = None
    guarded_steps: int | None = None
    retry: dict | None = None
    other_end: dict | None = None
    widened: dict | None = None
    candidates: dict | None = None
    method: str | None = None
    integration_step: float | None = None
    final_joint_speed: float | None = None
    timings: dict = field(default_factory=dict)
    peak_rss_bytes: int | None = None
    version: str = ""
    status: Status = Status.UNKNOWN
    reason: str = ""
    objective: float = math.nan
    integral_P1: float | None = None
    integral_P2: float | None = None
    max_task_error: float | None = None
    gravity_share: float | None = None
    motion: SplineMotion | None = None
    continuous: ContinuousIntegrals | None = None
    torque_jumps: TorqueJumps | None = None
    refinement: Refinement | None = None
    polish: Polish | None = None
    obstacles: dict | None = None
    clearance: ClearanceReport | None = None
    peak_bound: float | None = None
    extra: dict = field(default_factory=dict, metadata={"json": False})

    _nested: ClassVar[dict[str, type]] = {
        "robot": RobotInfo, "task": TaskInfo, "criterion": CriterionInfo, "discretisation": Discretisation,
        "motion": SplineMotion, "continuous": ContinuousIntegrals, "torque_jumps": TorqueJumps,
        "refinement": Refinement,
        "polish": Polish, "clearance": ClearanceReport,
    }

    def to_dict(self) -> dict:
        """The JSON-ready dict (unknown keys read from a file come back too)."""
        return {**self.extra, **super().to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> ResultMeta:
        """The metadata from its JSON dict; keys this version does not know go to :attr:`extra`."""
        if not isinstance(data, dict):
            raise ResultFileError(f"the metadata must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        meta = super().from_dict(data)
        status = Status.parse(data.get("status", Status.UNKNOWN.value))
        objective = data.get("objective")
        return replace(meta, status=status, objective=math.nan if objective is None else float(objective),
                       extra={k: v for k, v in data.items() if k not in known})

    def updated(self, **changes: Any) -> ResultMeta:
        """A copy with ``changes``."""
        return replace(self, **changes)
