"""Solution results: a documented ``.npz`` file a user can reload.

File format (``numpy.savez_compressed``; every array in SI units):

==================== ============ ==============================================
key                  shape        content
==================== ============ ==============================================
``t``                (N,)         time [s]
``q``                (N, nq)      Pinocchio configuration
``qd``, ``qdd``      (N, nv)      joint velocity [rad/s, m/s], acceleration
``tau``              (N, nv)      joint torque τ [N·m, N] (RNEA)
``tau_d``            (N, nv)      disturbance torque τd = τ − D̂ ⊙ q̈
``tau_g``            (N, nv)      its gravity part g(q) (optional: absent in
                                  files without it; zero without gravity)
``P1``, ``P2``       (N,)         ‖τd‖², ‖τ‖² [N²·m²]
``x_des``, ``x``     (N, m)       desired and achieved task coordinates [m; rad]
``joint_names``      (nv,)        joint names, velocity order
``independent_joints`` (r,)       independent joint names
``meta``             ()           JSON string: the metadata, every key documented
                                  in :mod:`jdt_pin.results.meta`
``urdf_xml``         ()           the robot's URDF text (optional: absent in
                                  files written before version 0.2.0)
==================== ============ ==============================================

Row k holds the state at t_k and the acceleration applied on [t_k, t_k+1)
(the last row: the arm at rest at T). A smoothly refined result moves along
the cubic B-spline in ``meta.motion`` instead (:mod:`jdt_pin.analysis.motion`).
The objective is the left-rectangle sum of P over the rows but the last,
evaluated with Pinocchio along the stored motion. An infeasible result has
N = 0 rows and its status and reason in the metadata.

Results are immutable: operations (refinement, annotation) return new ones.
Files are written atomically (:func:`jdt_pin.files.atomic_write`), so an
interrupted run never leaves a truncated file under the name.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import JdtPinError, ResultFileError
from ..files import atomic_write
from .meta import ResultMeta, Status

ARRAY_KEYS = ("t", "q", "qd", "qdd", "tau", "tau_d", "P1", "P2", "x_des", "x")


def returned_motion(candidates: dict) -> str:
    """Which motion a solve returned, from its ``meta.candidates``: the DP's own end, another end or a seed."""
    chosen, seed = candidates.get("chosen"), candidates.get("chosen_seed")
    if seed is not None:
        return f"the seed {seed!r}"
    return "the DP's own end" if chosen is None else f"the end at {candidates['ends'][chosen]['end']}"


@dataclass(frozen=True)
class Result:
    """A solved (or infeasible) problem; see the module docstring for the fields."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    tau_d: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    x_des: np.ndarray
    x: np.ndarray
    joint_names: tuple[str, ...]
    independent_joints: tuple[str, ...]
    meta: ResultMeta = field(default_factory=ResultMeta)
    tau_g: np.ndarray | None = None

    @property
    def status(self) -> Status:
        """:attr:`Status.OK <jdt_pin.results.meta.Status.OK>` or why not."""
        return self.meta.status

    @property
    def ok(self) -> bool:
        """True when the solve succeeded."""
        return self.status == Status.OK

    @property
    def reason(self) -> str:
        """Why the status is not ok ("" when it is)."""
        return self.meta.reason

    @property
    def objective(self) -> float:
        """Criterion integral re-evaluated with Pinocchio along the motion."""
        return float(self.meta.objective)

    def with_meta(self, **changes) -> Result:
        """A copy of the result with metadata fields changed."""
        return replace(self, meta=self.meta.updated(**changes))

    # ------------------------------------------------------------ the robot
    @cached_property
    def robot(self):
        """The :class:`~jdt_pin.model.Robot` the result was computed for, rebuilt from its metadata.

        See :class:`~jdt_pin.results.meta.RobotInfo` for where it comes from.
        """
        from .robot import robot_of

        return robot_of(self.meta)

    def joint_coordinates(self) -> np.ndarray:
        """Joint angles/displacements (N, nv) [rad or m] along the result; continuous joints unwrapped."""
        if self.q.shape[1] == self.qd.shape[1]:
            return self.q
        return np.unwrap(self.robot.coordinates(self.q), axis=0)

    def summary(self) -> str:
        """A few lines for the terminal."""
        m = self.meta
        criterion = m.criterion.name if m.criterion else "?"
        lines = [
            f"status: {self.status}" + (f" ({m.reason})" if m.reason else ""),
            f"problem: {m.problem or '?'}  criterion: {criterion}  "
            f"control: {m.control_type or '?'}  preset: {m.preset or '?'}",
        ]
        if self.ok and len(self.t):
            dp = (f"{m.objective_dp:.6g}" if m.objective_dp is not None else
                  "none (a seed's motion, not the DP's)" if (m.candidates or {}).get("chosen_seed") else "nan")
            task_error = m.max_task_error if m.max_task_error is not None else float("nan")
            lines += [
                f"objective (Pinocchio re-evaluation): {m.objective:.6g}   DP prediction: {dp}",
                f"integral P1 = {_figure(m.integral_P1)} N^2 m^2 s, integral P2 = {_figure(m.integral_P2)} N^2 m^2 s",
                f"peak P1 = {self.P1.max():.6g}, peak P2 = {self.P2.max():.6g} N^2 m^2",
                f"max task error: {task_error:.3g} (m; rad)",
            ]
            if m.guarded_steps:
                lines.append(f"forward pass: {m.guarded_steps} steps guarded (the interpolated policy would have "
                             "landed past a constraint boundary; the DP's motion can pay for that in peaks)")
            if m.retry and "skipped" in m.retry:
                lines.append(f"retry: not run ({m.retry['skipped']})")
            elif m.retry:
                first, second = m.retry["first"], m.retry["second"]
                hows = {"close_folds": "the cells past a fold closed", "finer_positions": "the position step halved"}
                how = "".join(f"{hows[row['kind']]} ({row['objective']:.6g}), then with "
                              for row in m.retry.get("earlier", ())) + hows[m.retry["kind"]]
                why = (f"the polish took the DP's motion from {first['objective_before']:.6g} to "
                       f"{first['objective']:.6g}" if m.retry.get("cause") == "polish" else
                       f"the DP's motion {first['objective_before']:.6g} against its prediction "
                       f"{first['objective_dp']:.6g}")
                lines.append(f"retry: {why}; solved again with {how}: {second['objective']:.6g} "
                             f"against {first['objective']:.6g}, the {m.retry['chosen']} returned")
            other = (m.other_end or {}).get("other")
            if other:
                lines.append(f"other end: the cost-to-come is lower at {other['end']:.4g} "
                             f"({other['cost_to_come']:.6g} against {m.other_end['valley']['cost_to_come']:.6g} "
                             f"in the valley of the end {m.other_end['end']:.4g}); the DP solved to it: "
                             f"{other['objective'] if other['objective'] is not None else other['status']}, "
                             f"the {m.other_end['chosen']} end returned")
            if m.polish is not None:
                po = m.polish
                seed = (m.candidates or {}).get("chosen_seed")
                origin = (f"start motion ({m.local['best']})" if m.local and m.local.get("best") else
                          f"seed motion ({seed})" if seed else "DP motion")
                lines.append(f"polish: {origin} {po.objective_before:.6g} -> " + (
                    f"{po.objective_after:.6g} ({po.optimizer.get('iterations', '?')} SQP iterations, first-order "
                    f"residual {po.optimizer.get('kkt_residual', float('nan')):.2g}, {po.time:.3g} s)"
                    if po.accepted else f"not taken: {po.reason}"))
            if m.candidates:
                ends, seeds = m.candidates.get("ends", []), m.candidates.get("seeds", [])

                def outcome(row):
                    if row.get("objective") is None:
                        return row["status"]
                    return f"{row['objective']:.6g}" + (" (stopped in an earlier optimum's basin)"
                                                        if row.get("joined") is not None else "")

                if ends or m.candidates.get("count"):
                    lines.append(f"other ends: {len(ends)} polished ("
                                 + ("; ".join(outcome(row) for row in ends) or "none found") + ")")
                if seeds:
                    lines.append(f"seeds: {len(seeds)} polished ("
                                 + "; ".join(f"{row['seed']} {outcome(row)}" for row in seeds) + ")")
                if m.candidates.get("own", {}).get("reason"):
                    lines.append(f"the DP: {m.candidates['own']['reason']}")
                lines.append(f"returned: {returned_motion(m.candidates)}")
            if m.gravity_share:
                lines.append(f"gravity share of the disturbance: sum |g|^2 / sum |tau_d|^2 = {m.gravity_share:.3g}")
            if m.robot is not None and m.robot.gravity_feedforward:
                lines.append("the servos feed gravity forward: tau_d and P1 exclude g(q)")
        if m.widened:
            w = m.widened
            after = (f"not run ({w['skipped']})" if "skipped" in w else
                     f"{_outcome(w['second'])} against {_outcome(w['first'])}, the {w['chosen']} returned")
            lines.append(f"position range: {w['range'][0]:.4g} .. {w['range'][1]:.4g} held the DP back ("
                         + ("its motion reached an end" if w["cause"] == "motion" else
                            "no valid motion, feasible knots at an end")
                         + f"); solved again on {w['widened'][0]:.4g} .. {w['widened'][1]:.4g}: {after}")
        if m.timings:
            lines.append("wall time: " + ", ".join(f"{k} {v:.3g} s" for k, v in m.timings.items()))
        if m.peak_rss_bytes is not None:
            lines.append(f"peak memory: {m.peak_rss_bytes / 2**20:.0f} MiB, policy {(m.policy_bytes or 0) / 2**20:.1f} MiB")
        return "\n".join(lines)

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | Path) -> Path:
        """Write the ``.npz`` atomically (``.npz`` is appended if missing); returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.asarray(getattr(self, k)) for k in ARRAY_KEYS}
        arrays["joint_names"] = np.array(self.joint_names, dtype=str)
        arrays["independent_joints"] = np.array(self.independent_joints, dtype=str)
        arrays["meta"] = np.array(json.dumps(self.meta.to_dict(), default=_json_default))
        if self.meta.robot is not None and self.meta.robot.urdf_xml:
            arrays["urdf_xml"] = np.array(self.meta.robot.urdf_xml)
        if self.tau_g is not None:
            arrays["tau_g"] = np.asarray(self.tau_g)
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    def _coordinate_labels(self) -> list[str]:
        """``q_<joint>`` per coordinate; a continuous joint's two are ``q_<joint>_cos`` and ``q_<joint>_sin``."""
        nq = self.q.shape[1]
        if nq == len(self.joint_names):
            return [f"q_{n}" for n in self.joint_names]
        try:
            model = self.robot.model
            labels = []
            for j in range(1, model.njoints):
                name = model.names[j]
                labels += [f"q_{name}"] if model.joints[j].nq == 1 else [f"q_{name}_cos", f"q_{name}_sin"]
            if len(labels) == nq:
                return labels
        except (JdtPinError, OSError, RuntimeError, ValueError):  # no robot here: positional labels still do
            pass
        return [f"q[{i}]" for i in range(nq)]

    def to_csv(self, path: str | Path) -> Path:
        """Write the time series as CSV (one row per sample, one column per scalar), atomically."""
        path = Path(path)
        cols, names = [self.t[:, None]], ["t"]
        for key, labels in (
            ("q", self._coordinate_labels()),
            ("qd", [f"qd_{n}" for n in self.joint_names]),
            ("qdd", [f"qdd_{n}" for n in self.joint_names]),
            ("tau", [f"tau_{n}" for n in self.joint_names]),
            ("tau_d", [f"tau_d_{n}" for n in self.joint_names]),
            *([("tau_g", [f"tau_g_{n}" for n in self.joint_names])] if self.tau_g is not None else []),
            ("P1", ["P1"]),
            ("P2", ["P2"]),
            ("x_des", [f"x_des[{i}]" for i in range(self.x_des.shape[1])]),
            ("x", [f"x[{i}]" for i in range(self.x.shape[1])]),
        ):
            arr = np.asarray(getattr(self, key)).reshape(len(self.t), -1)
            cols.append(arr)
            names += labels
        table = np.hstack(cols) if len(self.t) else np.zeros((0, len(names)))
        with atomic_write(path, "w") as fh:
            np.savetxt(fh, table, delimiter=",", header=",".join(names), comments="", fmt="%.12g")
        return path


def load_result(path: str | Path) -> Result:
    """Read a results ``.npz`` written by :meth:`Result.save` (this version or an earlier one).

    Raises:
        ResultFileError: The file does not exist or is not a readable jdt_pin results file.
    """
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"results file {str(path)!r} does not exist")
    if not zipfile.is_zipfile(path):  # never let numpy guess the format (a non-npz file is read as a pickle)
        size = path.stat().st_size
        raise ResultFileError(f"{path} is not a jdt_pin results file ("
                              + ("empty" if size == 0 else "not an .npz archive, or a truncated one") + ")")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in (*ARRAY_KEYS, "joint_names", "independent_joints", "meta") if k not in data]
            if missing:
                raise ResultFileError(f"{path} is not a jdt_pin results file: missing {missing}")
            arrays = {k: np.asarray(data[k], dtype=float) for k in ARRAY_KEYS}
            names = tuple(str(n) for n in data["joint_names"])
            independent = tuple(str(n) for n in data["independent_joints"])
            meta = ResultMeta.from_dict(json.loads(str(data["meta"])))
            if "urdf_xml" in data and meta.robot is not None:
                meta = meta.updated(robot=replace(meta.robot, urdf_xml=str(data["urdf_xml"])))
            tau_g = np.asarray(data["tau_g"], dtype=float) if "tau_g" in data else None
    except ResultFileError as exc:
        if str(path) in str(exc):
            raise
        raise ResultFileError(f"{path}: {exc}") from exc
    except (OSError, ValueError, TypeError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ResultFileError(f"cannot read results file {path}: {exc}") from exc
    _check_shapes(path, arrays, names, independent, tau_g)
    return Result(**arrays, joint_names=names, independent_joints=independent, meta=meta, tau_g=tau_g)


def _check_shapes(path: Path, arrays: dict, names: tuple, independent: tuple, tau_g) -> None:
    """Refuse arrays whose shapes disagree (rows, joints, task coordinates) before anything reads them."""
    t = arrays["t"]
    problems = []
    if t.ndim != 1:
        problems.append(f"t has shape {t.shape}, expected (N,)")
    n, nv = len(t) if t.ndim == 1 else -1, len(names)
    expected = {"q": None, "qd": nv, "qdd": nv, "tau": nv, "tau_d": nv, "P1": 0, "P2": 0, "x_des": None, "x": None}
    for key, columns in expected.items():
        a = arrays[key]
        if columns == 0:
            ok = a.shape == (n,)
        else:
            ok = a.ndim == 2 and a.shape[0] == n and (columns is None or a.shape[1] == columns)
        if not ok:
            problems.append(f"{key} has shape {a.shape}, expected ({n}," + ("" if columns == 0 else
                            f" {columns if columns is not None else 'k'}") + ")")
    if not problems and arrays["x"].shape != arrays["x_des"].shape:
        problems.append(f"x has shape {arrays['x'].shape} but x_des {arrays['x_des'].shape}")
    if tau_g is not None and tau_g.shape != (n, nv):
        problems.append(f"tau_g has shape {tau_g.shape}, expected ({n}, {nv})")
    if not set(independent) <= set(names):
        problems.append(f"independent joints {list(independent)} are not among the joints {list(names)}")
    if problems:
        raise ResultFileError(f"{path} is not a consistent jdt_pin results file: {'; '.join(problems)}")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _outcome(row: dict) -> str:
    """A solve's objective in a report's row (:attr:`ResultMeta.widened`), or its status where it has none."""
    return f"{row['objective']:.6g}" if row["status"] == "ok" else row["status"]


def _figure(value) -> str:
    """``value`` with 6 significant digits, or "?" where a results file leaves it out (None)."""
    return "?" if value is None else f"{value:.6g}"
