"""Sweep throughput: one job's single-process rate, a local cluster's rate, and the scheduler's overhead per job.

Measures, on the shipped sweeps' jobs (robots/sweeps/planar3_workspace.toml: the paper's arm, `default`
grid, simulated; robots/sweeps/panda_workspace.toml: the Panda's pose task, `coarse` grid, simulated):

1. --jobs planar3 jobs (spread over the workspace, both criteria) one after another in this process
   (one numba thread, as a worker), after a warm-up job: the single-process rate is 1 / their mean time;
2. the same jobs on a LocalCluster of --workers single-threaded worker processes (after one warm-up
   job per worker): the throughput, and its ratio to workers x the single-process rate;
3. the engine's overhead per job: (wall x workers - the jobs' own time on the workers) / jobs, and
   Dask's own round trip for a no-op task;
4. one Panda job's time in this process;

then the arithmetic of a 1000-job sweep of each on N workers. Usage::

    python scripts/bench_sweep.py [--workers 2] [--jobs 12] [--panda 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the single-process baseline runs as one worker does: one numba thread (set before numba is imported)
os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def _noop(x):
    return x


def time_jobs(jobs, run_job):
    times = []
    for job in jobs:
        t0 = time.perf_counter()
        row = run_job(job)
        times.append(time.perf_counter() - t0)
        assert row["status"] != "error", row["reason"]
    return times


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the local cluster [2]")
    parser.add_argument("--jobs", type=int, default=12, help="planar3 jobs timed on the cluster [12]")
    parser.add_argument("--panda", type=int, default=3, help="Panda jobs timed in this process [3]")
    args = parser.parse_args(argv)

    import distributed

    from jdt_pin.sweep import load_sweep, read_rows, run_job, run_sweep
    from jdt_pin.sweep.engine import local_cluster

    planar = load_sweep(ROOT / "robots" / "sweeps" / "planar3_workspace.toml")
    panda = load_sweep(ROOT / "robots" / "sweeps" / "panda_workspace.toml")
    # the timed jobs spread over the workspace, both criteria; warm-up jobs beside them
    timed = planar.jobs[:: max(1, len(planar.jobs) // args.jobs)][: args.jobs]
    warm = [j for j in planar.jobs if j not in timed][: 1 + args.workers]

    # 1. single process, the same jobs as the cluster's
    time_jobs(warm[:1], run_job)  # warm-up: imports, numba caches
    single = time_jobs(timed, run_job)
    t_single = statistics.mean(single)
    print(f"planar3 jobs, one process: {len(single)} jobs, mean {t_single:.3f} s, median "
          f"{statistics.median(single):.3f} s (min {min(single):.2f}, max {max(single):.2f}); "
          f"rate {1 / t_single:.3f} jobs/s")

    # 2. the local cluster
    with local_cluster(args.workers) as cluster, distributed.Client(cluster) as client:
        with tempfile.TemporaryDirectory() as tmp:
            run_sweep(planar, Path(tmp) / "warm", jobs=warm[1:], client=client)  # one job per worker first
            run = run_sweep(planar, Path(tmp) / "timed", jobs=timed, client=client)
            rows = read_rows(Path(tmp) / "timed")
        busy = sum(r["job_time"] for r in rows)
        rate = len(rows) / run.wall_time
        ideal = args.workers / t_single
        overhead = (run.wall_time * args.workers - busy) / len(rows)
        print(f"local cluster, {args.workers} workers, {len(rows)} jobs: {run.wall_time:.2f} s, {rate:.3f} jobs/s = "
              f"{rate / ideal * 100:.1f} % of {args.workers} x the single-process rate ({ideal:.3f} jobs/s); "
              f"median job time on a worker {statistics.median(r['job_time'] for r in rows):.3f} s")
        print(f"engine overhead per job (wall x workers - job time) / jobs: {overhead * 1e3:.0f} ms")
        # Dask's own round trip: a no-op task, submitted one at a time
        trips = []
        for k in range(50):
            t0 = time.perf_counter()
            client.submit(_noop, k, pure=False).result()
            trips.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        futures = [client.submit(_noop, k, pure=False) for k in range(500)]
        for _ in distributed.as_completed(futures):
            pass
        batch = (time.perf_counter() - t0) / 500
        print(f"no-op task: round trip median {statistics.median(trips) * 1e3:.1f} ms; 500 at once "
              f"{batch * 1e3:.2f} ms per task")

    # 4. Panda
    time_jobs(panda.jobs[:1], run_job)
    panda_times = time_jobs(panda.jobs[1:1 + args.panda], run_job)
    t_panda = statistics.median(panda_times)
    print(f"Panda job, one process: median {t_panda:.3f} s ({', '.join(f'{t:.2f}' for t in panda_times)})")

    efficiency = min(1.0, rate / ideal)
    print(f"\n1000-job sweeps at the measured efficiency {efficiency * 100:.0f} % (the overhead per job included), "
          "1000 x mean job time / (N x efficiency):")
    for n in (2, 8, 32, 128):
        print(f"  N = {n:>3} workers: planar3 {1000 * t_single / (n * efficiency) / 60:6.1f} min, "
              f"Panda {1000 * t_panda / (n * efficiency) / 60:6.1f} min")
    print(f"(cores on this machine: {os.cpu_count()})")


if __name__ == "__main__":
    main()
