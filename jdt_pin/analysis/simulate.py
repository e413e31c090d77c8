r"""Independent-joint-control simulation of a planned motion (paper Fig. 1b).

Plant: the full rigid-body dynamics, q̈ = ABA(q, q̇, τ) (Pinocchio), integrated
with the classical 4th-order Runge–Kutta scheme at a fixed step (default
1 ms, 1 kHz), the torque held constant over each step (zero-order hold, as a
digital servo does), gravity as in the problem.

Controller, per joint i, knowing only its constant inertia D̂_ii (paper eq. 2):

    τ_i = D̂_ii (q̈_ref,i + K_d,i ė_i + K_p,i e_i + K_i,i ∫e_i),   e = q_ref − q,

plus g_i(q) when the servos feed gravity forward (the robot's
``gravity_feedforward``, or ``feedforward="gravity"``),

with K_p = ω_n², K_d = 2 ζ ω_n (and optional integral gain), optionally
saturated at the URDF effort limits. Everything D̂ does not model — the
disturbance torque τd — is rejected by feedback only, so a motion with a
smaller τd is tracked better.

The reference between the result's samples is the cubic Hermite
interpolation of its joint positions and velocities (so q̇_ref and q̈_ref are
its exact derivatives).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicHermiteSpline

from ..errors import ArgumentError, ResultFileError, SimulationError
from ..files import atomic_write
from ..results.result import Result
from ..schemes.integrate import rk4_step
from ..task.path import CartesianPath

#: Default servo bandwidth [rad/s] and damping ratio.
DEFAULT_WN = 20.0
DEFAULT_ZETA = 1.0


#: A joint error [rad or m] beyond which the simulation has diverged.
DIVERGED = 1e3
#: Largest |pole| x step of the servo for which the fixed-step simulation is trusted (RK4 is stable to 2.78).
MAX_POLE_STEP = 2.0


@dataclass
class ServoGains:
    """Per-joint independent-joint servo gains.

    Attributes:
        wn: Natural frequency ω_n per joint [rad/s] (scalar or (nv,)).
        zeta: Damping ratio ζ per joint (scalar or (nv,)).
        ki: Integral gain per joint [1/s^3] (0: none).
        saturate: Clip the torque at the URDF effort limits.
    """

    wn: float | np.ndarray = DEFAULT_WN
    zeta: float | np.ndarray = DEFAULT_ZETA
    ki: float | np.ndarray = 0.0
    saturate: bool = False

    def arrays(self, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K_p, K_d, K_i), each (nv,)."""
        wn = np.broadcast_to(np.asarray(self.wn, dtype=float), (nv,))
        zeta = np.broadcast_to(np.asarray(self.zeta, dtype=float), (nv,))
        ki = np.broadcast_to(np.asarray(self.ki, dtype=float), (nv,))
        with np.errstate(over="ignore"):  # absurd bandwidths give inf, which simulate() refuses
            return wn**2, 2.0 * zeta * wn, ki.copy()


@dataclass
class Simulation:
    """A simulated run: time series and the tracking-error figures.

    Attributes:
        t: Times (K,) [s]; q: coordinates (K, nv); q_ref: reference (K, nv);
        tau: applied torques (K, nv); ee_error: end-effector distance from the
        desired path (K,) [m]; metrics: RMS/max per joint and of ee_error.
    """

    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    tau: np.ndarray
    ee_error: np.ndarray
    metrics: dict = field(default_factory=dict)

    def save(self, path) -> Path:
        """Write an ``.npz`` (keys t, q, q_ref, tau, ee_error, and metrics as a JSON string), atomically."""
        path = Path(path)
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, t=self.t, q=self.q, q_ref=self.q_ref, tau=self.tau, ee_error=self.ee_error,
                                metrics=np.array(json.dumps(self.metrics)))
        return path

    def summary(self) -> str:
        """Per-joint RMS and max tracking error, and the end-effector deviation from the path."""
        m = self.metrics
        lines = [f"independent joint control, omega_n = {m['wn']} rad/s, zeta = {m['zeta']}, "
                 f"step {m['dt'] * 1e3:.3g} ms (RK4)"]
        for name, rms, mx in zip(m["joint_names"], m["rms_error"], m["max_error"]):
            lines.append(f"  {name:<20} tracking error RMS {rms:.4g}  max {mx:.4g} (rad or m)")
        lines.append(f"  end effector off the path: RMS {m['ee_rms']:.4g} m, max {m['ee_max']:.4g} m "
                     f"({m['ee_rms'] * 1e3:.3g} mm, {m['ee_max'] * 1e3:.3g} mm)")
        return "\n".join(lines)

def load_simulation(path) -> Simulation:
    """Read a file written by :meth:`Simulation.save`.

    Raises:
        ResultFileError: The file is missing or not a simulation file.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            return Simulation(data["t"], data["q"], data["q_ref"], data["tau"], data["ee_error"],
                              json.loads(str(data["metrics"])))
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise ResultFileError(f"cannot read simulation file {path}: {exc}") from exc


def simulation_path(result_path) -> Path:
    """Where ``jdt simulate`` stores the simulation of a results file: ``NAME.sim.npz`` beside it."""
    p = Path(result_path)
    return p.with_name(p.stem + ".sim.npz")


def reference(result: Result):
    """Callable t -> (q_ref, qd_ref, qdd_ref) coordinates (nv,) from a result's samples."""
    coords = result.joint_coordinates()
    spline = CubicHermiteSpline(result.t, coords, result.qd, axis=0)
    d1, d2 = spline.derivative(1), spline.derivative(2)
    t_end = float(result.t[-1])

    def at(t: float):
        tc = min(max(t, 0.0), t_end)
        return spline(tc), d1(tc), d2(tc)

    return at


FEEDFORWARDS = ("constant", "gravity", "model")


def simulate(result: Result, gains: ServoGains | None = None, dt: float = 1e-3, feedforward: str | None = None,
             hold: bool = True, robot=None) -> Simulation:
    """Simulate independent joint control of ``result``'s motion.

    Args:
        result: A solved result (any robot).
        gains: Servo gains; default ω_n = 20 rad/s, ζ = 1 on every joint.
        dt: Largest integration step [s] (default 1 ms: >= 1 kHz); the step used
            divides the result's sample interval, so the reference's
            acceleration changes only at step boundaries.
        feedforward: ``"constant"`` (τ_ff = D̂ ⊙ q̈_ref: the independent-joint
            controller), ``"gravity"`` (that plus g(q) at the measured position,
            from the model the servo knows: a servo that feeds gravity forward) or
            ``"model"`` (τ_ff = RNEA(q_ref, q̇_ref, q̈_ref): a perfect model, for
            consistency checks). Default: ``"gravity"`` when the result's robot
            feeds gravity forward (``gravity_feedforward``), else ``"constant"``.
        hold: Hold the torque over each step (a digital servo); False
            re-evaluates the control law at every Runge–Kutta stage.
        robot: The robot (default: rebuilt from the result's metadata).
    """
    robot = robot or result.robot
    if feedforward is None:
        feedforward = "gravity" if robot.gravity_feedforward else "constant"
    if feedforward not in FEEDFORWARDS:
        raise ArgumentError(f"unknown feedforward {feedforward!r}; valid choices: "
                            + ", ".join(repr(f) for f in FEEDFORWARDS))
    gains = gains or ServoGains()
    model, data = robot.model, robot.model.createData()
    nv = robot.nv
    kp, kd, ki = gains.arrays(nv)
    d_hat = robot.constant_inertia()
    effort = robot.effort_limits()
    ref = reference(result)
    sample_dt = float(result.t[1] - result.t[0])
    dt = sample_dt / max(1, int(np.ceil(sample_dt / dt - 1e-9)))
    # fastest closed-loop pole of the servo s^2 + kd s + kp (per unit inertia): explicit steps need |lambda| dt small
    with np.errstate(over="ignore", invalid="ignore"):
        disc = 0.25 * kd**2 - kp
        pole = float(np.max(np.where(disc >= 0.0, 0.5 * kd + np.sqrt(np.maximum(disc, 0.0)), np.sqrt(kp))))
    if not np.isfinite(pole):
        raise ArgumentError(f"the servo gains are not finite numbers (wn = {gains.wn}, zeta = {gains.zeta})")
    if pole * dt > MAX_POLE_STEP:
        raise ArgumentError(f"the servo's fastest pole ({pole:.3g} rad/s) is too fast for the integration step "
                            f"{dt:.3g} s: the simulation would diverge; use a step below {MAX_POLE_STEP / pole:.3g} s "
                            "(dt) or a lower bandwidth wn")
    n_steps = int(round(float(result.t[-1]) / dt))
    times = dt * np.arange(n_steps + 1)
    coords = np.empty((n_steps + 1, nv))
    refs = np.empty((n_steps + 1, nv))
    torques = np.zeros((n_steps + 1, nv))
    x, v = ref(0.0)[0].copy(), ref(0.0)[1].copy()
    integral = np.zeros(nv)

    def control(t, xc, vc, integral):
        q_r, v_r, a_r = ref(t)
        e, de = q_r - xc, v_r - vc
        if feedforward == "model":
            tau = pin.rnea(model, data, robot.configuration(q_r), v_r, a_r) + d_hat * (kd * de + kp * e)
        else:
            tau = d_hat * (a_r + kd * de + kp * e + ki * integral)
            if feedforward == "gravity":
                tau = tau + pin.computeGeneralizedGravity(model, data, robot.configuration(xc))
        if gains.saturate:
            tau = np.clip(tau, -effort, effort)
        return tau, q_r, e

    def accel(t, xc, vc, tau):
        if not hold:
            tau = control(t, xc, vc, integral)[0]
        return pin.aba(model, data, robot.configuration(xc), vc, tau)

    for k, t in enumerate(times):
        tau, q_r, e = control(t + (1e-9 * dt if k < n_steps else 0.0), x, v, integral)
        coords[k], refs[k], torques[k] = x, q_r, tau
        if k == n_steps:
            break
        # RK4 on (x, v); with ``hold`` the torque is held over the step; the stage times are
        # nudged inside the step, as the reference's acceleration jumps at sample times
        state = rk4_step(lambda ts, y, tau=tau: np.concatenate([y[nv:], accel(ts, y[:nv], y[nv:], tau)]), t,
                         np.concatenate([x, v]), dt, nudge=1e-9)
        integral += e * dt
        x, v = state[:nv], state[nv:]
        if not (np.all(np.isfinite(state)) and np.max(np.abs(x - q_r)) < DIVERGED):
            raise SimulationError(
                f"the simulation diverged at t = {t + dt:.4g} s (joint error beyond {DIVERGED:g} rad or m): the "
                f"servo (wn up to {float(np.max(gains.wn)):g} rad/s) is too stiff for the step {dt:.3g} s against "
                "the arm's actual inertia; use a smaller dt or a lower wn")
    ee_error = _path_error(robot, result, times, coords)
    err = refs - coords
    metrics = {
        "dt": dt,
        "feedforward": feedforward,
        "wn": np.broadcast_to(gains.wn, (nv,)).tolist(),
        "zeta": np.broadcast_to(gains.zeta, (nv,)).tolist(),
        "rms_error": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "max_error": np.max(np.abs(err), axis=0).tolist(),
        "ee_rms": float(np.sqrt(np.mean(ee_error**2))),
        "ee_max": float(np.max(ee_error)),
        "joint_names": list(robot.joint_names),
    }
    return Simulation(times, coords, refs, torques, ee_error, metrics)


def _path_error(robot, result: Result, times, coords) -> np.ndarray:
    """Distance [m] of the end effector from the desired position at each time."""
    task = result.meta.task
    m = 2 if task.kind == "planar" else 3
    path = CartesianPath(np.asarray(task.waypoints)[:, :m], task.duration, task.scaling,
                         segment_durations=task.segment_durations, passing=task.passing)
    frame = task.frame
    out = np.empty(len(times))
    for k, (t, c) in enumerate(zip(times, coords)):
        actual = robot.frame_placement(robot.configuration(c), frame).translation[:m]
        out[k] = np.linalg.norm(actual - path.reference(t).position[:m])
    return out
