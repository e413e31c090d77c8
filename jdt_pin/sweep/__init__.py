"""Sweeps: thousands of problems on Dask, one row of metrics each, and the report over them.

* :mod:`~jdt_pin.sweep.spec` — sweep files: the base problem, what varies, the jobs they expand to;
* :mod:`~jdt_pin.sweep.jobs` — one job on a worker: problem data in, a row of metrics out;
* :mod:`~jdt_pin.sweep.engine` — the Dask cluster, the table on disk, resume and retry;
* :mod:`~jdt_pin.sweep.report` — figures and the summary table of a finished sweep.

``jdt sweep SWEEP.toml`` and ``jdt sweep-report DIR`` are the command-line front ends.
"""

from .engine import SweepRun, read_rows, run_sweep, write_table
from .jobs import run_job
from .spec import Sweep, load_sweep, sweep_from_dict

__all__ = ["Sweep", "SweepRun", "load_sweep", "read_rows", "run_job", "run_sweep", "sweep_from_dict", "write_table"]
