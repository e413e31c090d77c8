"""One sweep job: a problem file's data in, one row of metrics out.

:func:`run_job` is what a Dask worker runs. It receives plain data only (the
job of :func:`jdt_pin.sweep.spec.make_job`), builds the Pinocchio model
itself, solves, optionally simulates the servo tracking and runs the local
baseline, and returns a flat dict of plain numbers and strings. It never
raises for a job's own failure: an infeasible problem is a row with the
solver's status and reason, an exception is a row with status ``"error"`` and
the exception's text.

Row columns (``J`` runs over the robot's joints):

=============================  =====================================================================
key, index, case               the job's hash, its place in the sweep, and its case (params but criterion)
the varied parameters          criterion, duration, end_x/end_y[/end_z] (or end_dx ...), start_J, ...
status, reason, error          the solver's status and reason; an exception's text (status "error")
objective                      the criterion's value of the result
integral_P1, integral_P2       ∫P1 dt [N²·m²·s], ∫P2 dt
peak_P1, peak_P2               max over the samples [N²·m²]
peak_tau_d_J, excursion_J      max |τd| [N·m or N]; max - min of the joint coordinate [rad or m]
track_rms_J, track_max_J       servo tracking error RMS and max [rad or m] (simulated jobs)
track_rms                      RMS over joints of track_rms_J
ee_rms, ee_max                 end effector off the desired path [m] (simulated jobs)
sim_error                      why a simulation failed (it diverged)
local_status, local_objective  the local baseline (when asked): status, objective,
local_integral_P1/P2, ...      its ∫P1, ∫P2, peak P1 and time [s]
refine_status, refine_...      the smooth refinement (when asked): status, objective, ∫P1, ∫P2, time [s]
solve_time, job_time           the solve's phases summed [s]; the whole job on the worker [s]
peak_rss_bytes                 the worker process's peak resident memory so far [bytes]
worker                         host:pid of the process that ran it
=============================  =====================================================================
"""

from __future__ import annotations

import os
import resource
import socket
import sys
import time
import traceback
from pathlib import Path

#: Statuses the engine gives a job that produced no solver status; ``--resume`` runs these again.
ERROR = "error"
KILLED = "killed"


def run_job(job: dict) -> dict:
    """Run one job (plain data, see :func:`jdt_pin.sweep.spec.make_job`) and return its row (plain data)."""
    if "numba" not in sys.modules:  # one thread per worker process: the workers share the cores
        os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    begin = time.perf_counter()
    row = base_row(job)
    try:
        _fault(job["options"].get("inject_fault"))
        row.update(_solve_job(job))
    except Exception as exc:  # a failed job is a row, never the end of the sweep
        row.update(status=ERROR, reason=f"{type(exc).__name__}: {exc}",
                   error="".join(traceback.format_exception(exc))[-4000:])
    row["job_time"] = time.perf_counter() - begin
    row["peak_rss_bytes"] = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
    return row


def base_row(job: dict) -> dict:
    """The columns every row has, whatever happened: key, index, case, the varied parameters, status placeholders."""
    return {"key": job["key"], "index": job["index"], "case": job["case"], **job["params"], "status": "",
            "reason": "", "error": "", "worker": f"{socket.gethostname()}:{os.getpid()}"}


def failed_row(job: dict, status: str, message: str) -> dict:
    """The row of a job that returned nothing (its worker died, the scheduler lost it)."""
    row = base_row(job)
    row.update(status=status, reason=message, error=message, worker="")
    return row


def _solve_job(job: dict) -> dict:
    from ..analysis.local import local_optimum
    from ..analysis.metrics import metrics
    from ..analysis.simulate import ServoGains, simulate
    from ..dp.driver import solve
    from ..errors import JdtPinError
    from ..problem.file import problem_from_dict

    options = job["options"]
    problem = problem_from_dict(job["problem"], base_dir=Path(job["base_dir"]), source=job.get("source", ""))
    robot = problem.robot
    robot.disturbance_model.num_threads = 1  # batched RNEA: one thread, as the worker
    names = list(robot.joint_names)
    result = solve(problem, job["preset"], progress=False, polish=options["polish"])
    row = {"status": str(result.status), "reason": result.reason or ""}
    m = metrics(result)
    row["objective"] = _float(result.meta.objective) if result.ok else float("nan")
    for key in ("integral_P1", "integral_P2", "peak_P1", "peak_P2", "solve_time"):
        row[key] = _float(m[key])
    for column, values in (("peak_tau_d", m["peak_abs_tau_d"]), ("excursion", m["excursion"])):
        for name, value in zip(names, values):
            row[f"{column}_{name}"] = _float(value)
    if options["save_results"]:
        if job.get("results_dir"):  # set by the engine: not part of the job's key
            out = Path(job["results_dir"])
            out.mkdir(parents=True, exist_ok=True)
            result.save(out / f"{job['key'][:16]}.npz")
    if options["simulate"] and result.ok:
        servo = options["servo"]
        try:
            sim = simulate(result, ServoGains(servo["wn"], servo["zeta"], servo["ki"]), dt=servo["dt"])
        except JdtPinError as exc:
            row["sim_error"] = str(exc)
        else:
            s = sim.metrics
            for name, rms, mx in zip(names, s["rms_error"], s["max_error"]):
                row[f"track_rms_{name}"] = float(rms)
                row[f"track_max_{name}"] = float(mx)
            row["track_rms"] = float(sum(v * v for v in s["rms_error"]) / len(names)) ** 0.5
            row["ee_rms"], row["ee_max"] = float(s["ee_rms"]), float(s["ee_max"])
    if options.get("refine") and result.ok:
        row.update(_refined(problem, result, job["preset"]))
    local = options.get("local")
    if local:
        t0 = time.perf_counter()
        try:
            base = local_optimum(problem, job["preset"], starts=local["starts"], seed=local["seed"])
        except JdtPinError as exc:
            row.update(local_status=ERROR, local_reason=str(exc))
        else:
            lm = metrics(base)
            row.update(local_status=str(base.status), local_reason=base.reason or "",
                       local_objective=_float(base.meta.objective) if base.ok else float("nan"),
                       local_integral_P1=_float(lm["integral_P1"]), local_integral_P2=_float(lm["integral_P2"]),
                       local_peak_P1=_float(lm["peak_P1"]))
        row["local_time"] = time.perf_counter() - t0
    return row


def _refined(problem, result, preset) -> dict:
    """The refinement's columns (:func:`jdt_pin.analysis.refine.refine`, from the annotated result)."""
    from ..analysis.motion import annotate
    from ..analysis.refine import refine
    from ..errors import JdtPinError

    t0 = time.perf_counter()
    try:
        refined = refine(problem, annotate(problem, result), preset)
    except JdtPinError as exc:
        return {"refine_status": ERROR, "refine_reason": str(exc), "refine_time": time.perf_counter() - t0}
    return {"refine_status": str(refined.status), "refine_reason": refined.reason or "",
            "refine_objective": _float(refined.meta.objective) if refined.ok else float("nan"),
            "refine_integral_P1": _float(refined.meta.integral_P1),
            "refine_integral_P2": _float(refined.meta.integral_P2), "refine_time": time.perf_counter() - t0}


def _float(value) -> float:
    return float("nan") if value is None else float(value)


def _fault(fault) -> None:
    """Faults for testing the engine (not in sweep files): ``("raise", msg)``, ``("exit", path)``, ``("exit", None)``.

    ``("exit", path)`` kills this worker process the first time (it creates ``path``),
    ``("exit", None)`` every time.
    """
    if not fault:
        return
    what, arg = fault
    if what == "raise":
        raise RuntimeError(arg)
    if what == "exit" and (arg is None or not Path(arg).exists()):
        if arg is not None:
            Path(arg).touch()
        os._exit(17)
