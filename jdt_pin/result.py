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
``meta``             ()           JSON string: robot, problem, task, grid,
                                  criterion, control type, status, reason,
                                  objective, objective_dp, timings, memory, version
==================== ============ ==============================================

Row k holds the state at t_k and the acceleration applied on [t_k, t_k+1)
(the last row: the arm at rest at T). A smoothly refined result moves along
the cubic B-spline in ``meta["motion"]`` instead; ``meta["continuous"]`` and
``meta["torque_jumps"]``, where present, are the integrals and torque jumps
along the continuous motion (:mod:`jdt_pin.motion`). The objective is the left-rectangle sum
of P over the rows but the last, evaluated with Pinocchio along the stored
motion. An infeasible result has N = 0 rows and its status and reason in meta.

Files are written atomically: to a temporary file in the same folder, then
renamed, so an interrupted run never leaves a truncated file under the name.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .exceptions import JdtPinError

ARRAY_KEYS = ("t", "q", "qd", "qdd", "tau", "tau_d", "P1", "P2", "x_des", "x")


class ResultFileError(JdtPinError, ValueError):
    """A results file is missing keys or cannot be read."""


@dataclass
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
    meta: dict = field(default_factory=dict)
    tau_g: np.ndarray | None = None

    @property
    def status(self) -> str:
        """``"ok"`` or why not (``"infeasible"``, ...)."""
        return self.meta.get("status", "unknown")

    @property
    def ok(self) -> bool:
        """True when the solve succeeded."""
        return self.status == "ok"

    @property
    def objective(self) -> float:
        """Criterion integral re-evaluated with Pinocchio along the motion."""
        return float(self.meta.get("objective", np.nan))

    def summary(self) -> str:
        """A few lines for the terminal."""
        m = self.meta
        lines = [
            f"status: {self.status}" + (f" ({m.get('reason')})" if m.get("reason") else ""),
            f"problem: {m.get('problem', '?')}  criterion: {m.get('criterion', {}).get('name', '?')}  "
            f"control: {m.get('control_type', '?')}  preset: {m.get('preset', '?')}",
        ]
        if self.ok and len(self.t):
            lines += [
                f"objective (Pinocchio re-evaluation): {m['objective']:.6g}   DP prediction: {m.get('objective_dp', float('nan')):.6g}",
                f"integral P1 = {m['integral_P1']:.6g} N^2 m^2 s, integral P2 = {m['integral_P2']:.6g} N^2 m^2 s",
                f"peak P1 = {self.P1.max():.6g}, peak P2 = {self.P2.max():.6g} N^2 m^2",
                f"max task error: {m.get('max_task_error', float('nan')):.3g} (m; rad)",
            ]
            if m.get("gravity_share"):
                lines.append(f"gravity share of the disturbance: sum |g|^2 / sum |tau_d|^2 = {m['gravity_share']:.3g}")
        timings = m.get("timings", {})
        if timings:
            lines.append("wall time: " + ", ".join(f"{k} {v:.3g} s" for k, v in timings.items()))
        if "peak_rss_bytes" in m:
            lines.append(f"peak memory: {m['peak_rss_bytes'] / 2**20:.0f} MiB, policy {m.get('policy_bytes', 0) / 2**20:.1f} MiB")
        return "\n".join(lines)

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | Path) -> Path:
        """Write the ``.npz`` atomically; returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.asarray(getattr(self, k)) for k in ARRAY_KEYS}
        arrays["joint_names"] = np.array(self.joint_names, dtype=str)
        arrays["independent_joints"] = np.array(self.independent_joints, dtype=str)
        arrays["meta"] = np.array(json.dumps(self.meta, default=_json_default))
        if self.tau_g is not None:
            arrays["tau_g"] = np.asarray(self.tau_g)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    def to_csv(self, path: str | Path) -> Path:
        """Write the time series as CSV (one row per sample, one column per scalar)."""
        path = Path(path)
        cols, names = [self.t[:, None]], ["t"]
        for key, labels in (
            ("q", [f"q[{i}]" for i in range(self.q.shape[1])]),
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
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
        with os.fdopen(fd, "w") as fh:
            np.savetxt(fh, table, delimiter=",", header=",".join(names), comments="", fmt="%.12g")
        os.replace(tmp, path)
        return path


def load_result(path: str | Path) -> Result:
    """Read a results ``.npz`` written by :meth:`Result.save`."""
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"results file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in (*ARRAY_KEYS, "joint_names", "independent_joints", "meta") if k not in data]
            if missing:
                raise ResultFileError(f"{path} is not a jdt_pin results file: missing {missing}")
            arrays = {k: data[k] for k in ARRAY_KEYS}
            names = tuple(str(n) for n in data["joint_names"])
            independent = tuple(str(n) for n in data["independent_joints"])
            meta = json.loads(str(data["meta"]))
            tau_g = data["tau_g"] if "tau_g" in data else None
    except (OSError, ValueError) as exc:
        if isinstance(exc, ResultFileError):
            raise
        raise ResultFileError(f"cannot read results file {path}: {exc}") from exc
    return Result(**arrays, joint_names=names, independent_joints=independent, meta=meta, tau_g=tau_g)


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
