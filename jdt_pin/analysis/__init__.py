"""After a solve: the continuous motion, smooth refinement, simulation, metrics, checks (and the local baselines)."""

from ..schemes import METHODS, run_baseline
from .check import check_problem
from .metrics import comparison_table, metrics, paper_verdict
from .motion import annotate, continuous_integrals, independent_motion, torque_jumps
from .refine import refine
from .simulate import ServoGains, Simulation, load_simulation, simulate, simulation_path

__all__ = [
    "METHODS",
    "ServoGains",
    "Simulation",
    "annotate",
    "check_problem",
    "comparison_table",
    "continuous_integrals",
    "independent_motion",
    "load_simulation",
    "metrics",
    "paper_verdict",
    "refine",
    "run_baseline",
    "simulate",
    "simulation_path",
    "torque_jumps",
]
