"""Run a sweep's jobs on Dask and keep the table of their rows on disk.

By default a :class:`distributed.LocalCluster` on this machine: one
single-threaded worker *process* per core (``NUMBA_NUM_THREADS=1``,
``OMP_NUM_THREADS=1``), so the numba kernels do not fight over cores; with
``scheduler`` an existing cluster (``tcp://HOST:PORT``, e.g. one started by
``dask scheduler`` / ``dask worker`` or ``dask-jobqueue`` on Slurm or PBS)
and nothing else changes. Workers get plain data (each job's problem data
and options) and build their robot models themselves.

The output folder holds:

* ``rows.jsonl`` — the journal: one JSON line per finished job, appended and
  synced as it finishes, so a crash or Ctrl-C loses at most the running jobs;
* ``table.parquet`` and ``table.csv`` — the table of all rows, rewritten
  (atomically) every few seconds and at the end;
* ``sweep.json`` — what the report needs to know about the sweep;
* ``results/`` — each job's result file, when the sweep asks for them.

A job's worker dying (killed, out of memory) is detected by the scheduler,
the worker is replaced by its nanny, and the job is run once more
(``allowed_failures = 1`` on the local cluster's scheduler); a second death
makes it a row with status ``"killed"``. ``resume`` skips the jobs whose
key has a row with a solver status and runs the rest (rows with status
``"error"`` or ``"killed"`` are replaced).
"""

from __future__ import annotations

import csv
import json
import logging
import os
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from .. import interrupts
from ..errors import ArgumentError, ProblemError
from ..files import atomic_write
from ..progress import progress_bar
from .jobs import ERROR, KILLED, failed_row, run_job
from .spec import Sweep

logger = logging.getLogger(__name__)

JOURNAL = "rows.jsonl"
PARQUET = "table.parquet"
CSV = "table.csv"
MANIFEST = "sweep.json"
#: Row statuses that ``resume`` runs again.
RETRY = (ERROR, KILLED)
#: Columns first in the table, in this order (the rest follow sorted).
FIRST_COLUMNS = ("key", "index", "case", "criterion", "duration")
#: Columns last in the table.
LAST_COLUMNS = ("worker", "error")
#: Environment of the local cluster's worker processes: one thread each.
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class SweepRun:
    """What :func:`run_sweep` did.

    Attributes:
        out_dir: The output folder.
        n_jobs: Jobs in the sweep.
        skipped: Jobs skipped because the table already had their rows (``resume``).
        ran: Jobs run now (their keys).
        statuses: Row count per status, over the whole table.
        wall_time: Seconds from the cluster's start to the last row written.
    """

    out_dir: Path
    n_jobs: int
    skipped: int
    ran: list[str] = field(default_factory=list)
    statuses: dict[str, int] = field(default_factory=dict)
    wall_time: float = 0.0

    def summary(self) -> str:
        """One line: jobs run and skipped, rows per status, where the table is."""
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.statuses.items()))
        return (f"{self.n_jobs} jobs ({len(self.ran)} run, {self.skipped} already in the table) in "
                f"{self.wall_time:.1f} s; rows: {counts}; table: {self.out_dir / PARQUET}")


def read_rows(out_dir: str | Path) -> list[dict]:
    """The rows in an output folder: the journal, or (without one) the Parquet table; [] for neither."""
    out_dir = Path(out_dir)
    journal = out_dir / JOURNAL
    if journal.exists():
        rows = []
        for line in journal.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut short by a crash: its job runs again
                logger.warning("%s: skipped a damaged line", journal)
        return rows
    if (out_dir / PARQUET).exists():
        import pyarrow.parquet as pq

        return [_clean(r) for r in pq.read_table(out_dir / PARQUET).to_pylist()]
    return []


def write_table(rows: list[dict], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``rows`` as ``table.parquet`` and ``table.csv`` (atomically); a column per key of any row."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out_dir = Path(out_dir)
    columns = table_columns(rows)
    data = {c: [r.get(c) for r in rows] for c in columns}
    table = pa.table({c: pa.array(v, type=_arrow_type(v)) for c, v in data.items()}) if rows else pa.table({})
    parquet = out_dir / PARQUET
    with atomic_write(parquet, "wb") as fh:
        pq.write_table(table, fh)
    path = out_dir / CSV
    with atomic_write(path, "w", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for r in rows:
            writer.writerow(["" if r.get(c) is None else r.get(c) for c in columns])
    return parquet, path


def table_columns(rows: list[dict]) -> list[str]:
    """The table's columns: key, index, case, the varied parameters, status, reason, the rest sorted, error."""
    seen = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    first = [c for c in FIRST_COLUMNS if c in seen]
    first += [c for c in seen if (c.startswith(("end_", "start_")) or c == "independent_joints") and c not in first]
    first += [c for c in ("status", "reason") if c in seen]
    last = [c for c in LAST_COLUMNS if c in seen]
    return first + sorted(c for c in seen if c not in first and c not in last) + last


def start_client(scheduler: str | None = None, workers: int | None = None):
    """A :class:`distributed.Client` and the cluster it started (None when connected to ``scheduler``)."""
    import distributed

    for name in ("distributed", "bokeh", "tornado"):  # the cluster's start-up chatter: warnings and errors only
        logging.getLogger(name).setLevel(logging.WARNING)
    if scheduler is not None:
        return distributed.Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    cluster = local_cluster(n)
    return distributed.Client(cluster), cluster


def local_cluster(n_workers: int):
    """The local cluster of :func:`run_sweep`: ``n_workers`` single-threaded worker processes.

    Its scheduler gives each worker one job at a time (worker saturation 1: a job on a worker that
    dies is the only one counted against) and runs a job again once after its worker died
    (``allowed_failures = 1``).
    """
    import dask
    import distributed

    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        return distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                        env=dict(WORKER_ENV), scheduler_kwargs={"allowed_failures": 1},
                                        dashboard_address=":0", silence_logs=logging.ERROR)


def run_sweep(sweep: Sweep, out_dir: str | Path, *, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, quiet: bool = True, flush_seconds: float = 5.0, jobs: list[dict] | None = None,
              client=None) -> SweepRun:
    """Run ``sweep``'s jobs (or ``jobs``) on Dask and write their rows into ``out_dir`` as they finish.

    Args:
        sweep: A checked sweep (:func:`jdt_pin.sweep.spec.load_sweep`).
        out_dir: The output folder (created).
        scheduler: Address of an existing scheduler (``tcp://HOST:PORT``); None: a local cluster.
        workers: Worker processes of the local cluster (default: one per core).
        resume: Keep the rows already in ``out_dir`` and run only the jobs without one.
        quiet: No progress bar.
        flush_seconds: Rewrite the Parquet/CSV table at most this often [s] (the journal is written per row).
        jobs: The jobs to run instead of ``sweep.jobs`` (plain dicts of the same form).
        client: A :class:`distributed.Client` to use (then ``scheduler`` and ``workers`` do not apply).

    Raises:
        ArgumentError: ``out_dir`` already holds rows and ``resume`` is not set, or ``workers`` is not positive.
    """
    jobs = sweep.jobs if jobs is None else jobs
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ArgumentError(f"workers must be a positive whole number, got {workers!r}")
    if workers is not None and scheduler is not None:
        raise ArgumentError("workers applies to the local cluster; the cluster at the scheduler has its own workers")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = read_rows(out_dir)
    if rows and not resume:
        raise ArgumentError(f"{out_dir} already holds a sweep table ({len(rows)} rows): resume it (--resume) or "
                            "choose another output folder")
    keys = {job["key"] for job in jobs}
    if len(keys) != len(jobs):
        raise ProblemError("the sweep has jobs with the same key (the same problem twice): remove the duplicates")
    done = {r["key"] for r in rows if r.get("status") not in RETRY}
    rows = [r for r in rows if r["key"] in done]  # error/killed rows are replaced by the new run's
    foreign = len([r for r in rows if r["key"] not in keys])
    if foreign:
        logger.warning("%s: %d rows of jobs that are not in this sweep are kept", out_dir, foreign)
    todo = [job for job in jobs if job["key"] not in done]
    with atomic_write(out_dir / MANIFEST, "w", encoding="utf-8") as fh:
        json.dump(sweep.manifest(), fh, indent=1)
    journal_path = out_dir / JOURNAL
    with atomic_write(journal_path, "w", encoding="utf-8") as fh:  # the kept rows, without damaged lines
        fh.writelines(json.dumps(r) + "\n" for r in rows)
    write_table(rows, out_dir)
    run = SweepRun(out_dir, len(jobs), len(jobs) - len(todo))
    begin = time.perf_counter()
    if todo:
        if sweep.options.get("save_results"):
            todo = [{**job, "results_dir": str((out_dir / "results").resolve())} for job in todo]
        _run(todo, rows, out_dir, journal_path, scheduler, workers, quiet, flush_seconds, client, run)
    run.wall_time = time.perf_counter() - begin
    run.statuses = dict(Counter(r["status"] for r in rows))
    return run


def _run(todo, rows, out_dir, journal_path, scheduler, workers, quiet, flush_seconds, client, run) -> None:
    import distributed

    own = client is None
    cluster = None
    bar = None
    last_flush = time.monotonic()
    try:
        if own:
            client, cluster = start_client(scheduler, workers)
        token = uuid.uuid4().hex[:8]  # task keys unique on a shared cluster
        by_future = {}
        for job in todo:
            future = client.submit(run_job, job, key=f"jdt-sweep-{job['key'][:24]}-{token}", pure=False, retries=1)
            by_future[future] = job
        bar = progress_bar(not quiet, len(todo), "sweep jobs", unit="job")
        pending = distributed.as_completed(list(by_future))
        with open(journal_path, "a", encoding="utf-8") as journal:
            while not pending.is_empty():
                batch = pending.next_batch(block=False)
                if not batch:
                    interrupts.check()
                    time.sleep(0.05)
                    continue
                for future in batch:
                    job = by_future.pop(future)
                    row = _row_of(future, job)
                    future.release()
                    rows.append(row)
                    run.ran.append(job["key"])
                    journal.write(json.dumps(row) + "\n")
                    journal.flush()
                    os.fsync(journal.fileno())
                    bar.update(1)
                if time.monotonic() - last_flush > flush_seconds:
                    write_table(rows, out_dir)
                    last_flush = time.monotonic()
    finally:
        write_table(rows, out_dir)
        if bar is not None:
            bar.close()
        if own and client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _row_of(future, job: dict) -> dict:
    """The row a finished future gives: its result, or a failed row for a killed worker or a lost task."""
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as exc:
        return failed_row(job, KILLED, f"the worker died twice while running this job: {exc}")
    except Exception as exc:  # the job function raised past its own handler, or the scheduler lost the task
        return failed_row(job, ERROR, f"{type(exc).__name__}: {exc}")


def _arrow_type(values):
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if kinds and kinds <= {int, float} and float in kinds:
        return pa.float64()
    if kinds == {str}:
        return pa.string()
    return None


def _clean(row: dict) -> dict:
    """A row read back from Parquet, without the nulls of columns the row did not have."""
    return {k: v for k, v in row.items() if v is not None}
