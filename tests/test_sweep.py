"""Sweeps on Dask: one row per job as if each were solved alone, resume, failures as rows, retry, bad files."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from conftest import ROBOTS, base_toml, write_toml

distributed = pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

import jdt_pin  # noqa: E402
from jdt_pin.app import cli  # noqa: E402
from jdt_pin.errors import ProblemError  # noqa: E402
from jdt_pin.sweep import load_sweep, read_rows, run_job, run_sweep  # noqa: E402
from jdt_pin.sweep.engine import CSV, JOURNAL, PARQUET, local_cluster, write_table  # noqa: E402
from jdt_pin.sweep.report import make_report  # noqa: E402
from jdt_pin.sweep.spec import job_key  # noqa: E402

#: A coarse grid of the paper's problem: about a second a job.
GRID = "joint3 = { position = [-1.5, 1.5, 0.05], velocity = [-3.0, 3.0, 0.15], control = [-10.0, 10.0, 0.5] }"
SWEEP = """
problem = "p.toml"
preset = "tiny"
[vary]
criterion = ["disturbance", "torque"]
end_point = { points = [[1.36, 1.32], [1.5, 1.2], [1.2, 1.1]] }
[job]
simulate = true
"""
COMPARED = ("integral_P1", "integral_P2", "peak_P1", "peak_P2", "objective", "peak_tau_d_joint1",
            "peak_tau_d_joint3", "excursion_joint2", "track_rms_joint1", "track_max_joint3", "ee_rms")


def tiny_sweep_file(folder, text=SWEEP):
    write_toml(folder, base_toml(grid_line=GRID), "p.toml")
    return write_toml(folder, text, "s.toml")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return load_sweep(tiny_sweep_file(tmp_path_factory.mktemp("sweep")))


@pytest.fixture(scope="module")
def cluster():
    """A shared local cluster of 2 worker processes (the engine's own settings), for the tests that connect to one."""
    with local_cluster(2) as c:
        yield c


@pytest.fixture(scope="module")
def full_run(tiny, tmp_path_factory):
    """The tiny sweep run by `jdt sweep` on its own local cluster of 2 workers: (exit status, output folder)."""
    out = tmp_path_factory.mktemp("out") / "tiny"
    status = cli.main(["sweep", tiny.source, "-o", str(out), "--workers", "2", "--quiet"])
    return status, out


def by_key(rows):
    return {r["key"]: r for r in rows}


def test_two_workers_give_one_row_per_job_with_the_numbers_of_solving_each_alone(tiny, full_run):
    status, out = full_run
    assert status == cli.EXIT_OK
    assert len(tiny.jobs) == 6
    parquet = pq.read_table(out / PARQUET).to_pylist()
    rows = by_key(read_rows(out))
    assert len(parquet) == len(rows) == 6 and {r["key"] for r in parquet} == {j["key"] for j in tiny.jobs}
    assert len((out / CSV).read_text().splitlines()) == 7
    for job in tiny.jobs:
        alone = run_job(job)
        row = rows[job["key"]]
        assert row["status"] == alone["status"] == "ok", row["reason"]
        assert row["criterion"] == job["params"]["criterion"] and row["end_x"] == job["params"]["end_x"]
        for name in COMPARED:
            np.testing.assert_allclose(row[name], alone[name], rtol=1e-7, err_msg=f"job {job['index']}: {name}")
    # the two criteria differ where they should: minimising P1 gives the smaller ∫P1
    for case in {r["case"] for r in rows.values()}:
        pair = {r["criterion"]: r for r in rows.values() if r["case"] == case}
        assert pair["disturbance"]["integral_P1"] < pair["torque"]["integral_P1"]
        assert pair["torque"]["integral_P2"] < pair["disturbance"]["integral_P2"]


def test_resume_solves_only_the_missing_jobs(tiny, full_run, cluster, tmp_path):
    _, out = full_run
    rows = read_rows(out)
    kept = rows[:3]
    write_table(kept, tmp_path)  # an interrupted run: a table with only some rows, no journal
    run = run_sweep(tiny, tmp_path, scheduler=cluster.scheduler_address, resume=True)
    missing = {r["key"] for r in rows[3:]}
    assert set(run.ran) == missing and run.skipped == 3
    after = by_key(read_rows(tmp_path))
    assert set(after) == {j["key"] for j in tiny.jobs}
    for r in kept:  # the rows already there are kept as they were
        assert after[r["key"]]["worker"] == r["worker"] and after[r["key"]]["job_time"] == r["job_time"]
    assert len(pq.read_table(tmp_path / PARQUET)) == 6 and len((tmp_path / JOURNAL).read_text().splitlines()) == 6
    # and a second resume has nothing left to do
    again = run_sweep(tiny, tmp_path, scheduler=cluster.scheduler_address, resume=True)
    assert again.ran == [] and again.skipped == 6


def with_fault(job, fault):
    job = copy.deepcopy(job)
    job["options"]["inject_fault"] = fault
    job["key"] = job_key(job["problem"], job["base_dir"], job["preset"], job["options"])
    return job


def test_a_job_that_raises_is_a_row_with_its_error_and_the_others_complete(tiny, cluster, tmp_path):
    jobs = list(tiny.jobs)
    jobs[1] = with_fault(jobs[1], ("raise", "an injected failure"))
    run = run_sweep(tiny, tmp_path, scheduler=cluster.scheduler_address, jobs=jobs)
    rows = by_key(read_rows(tmp_path))
    assert len(rows) == 6 and run.statuses == {"ok": 5, "error": 1}
    bad = rows[jobs[1]["key"]]
    assert bad["status"] == "error" and "RuntimeError: an injected failure" in bad["reason"]
    assert "Traceback" in bad["error"] and bad["criterion"] == jobs[1]["params"]["criterion"]
    # resuming runs the failed job again (and only it)
    jobs[1] = tiny.jobs[1]
    again = run_sweep(tiny, tmp_path, scheduler=cluster.scheduler_address, jobs=jobs, resume=True)
    assert again.ran == [tiny.jobs[1]["key"]] and again.statuses == {"ok": 6}


def test_a_killed_worker_loses_no_finished_row_and_its_job_is_retried(tiny, cluster, tmp_path):
    marker = tmp_path / "killed-once"
    jobs = list(tiny.jobs)
    jobs[3] = with_fault(jobs[3], ("exit", str(marker)))  # kills its worker the first time only
    jobs[5] = with_fault(jobs[5], ("exit", None))  # kills its worker every time: after the retry, a row "killed"
    out = tmp_path / "out"
    run = run_sweep(tiny, out, scheduler=cluster.scheduler_address, jobs=jobs)
    assert marker.exists()
    rows = by_key(read_rows(out))
    assert set(rows) == {j["key"] for j in jobs}
    assert rows[jobs[3]["key"]]["status"] == "ok"  # retried on a replacement worker
    assert rows[jobs[5]["key"]]["status"] == "killed" and "died" in rows[jobs[5]["key"]]["reason"]
    assert run.statuses == {"ok": 5, "killed": 1}
    assert len(pq.read_table(out / PARQUET)) == 6


BAD_SWEEPS = [
    ("unknown top-level key", "foo = 1\n" + SWEEP, ["top level: unknown key 'foo'", "'vary'"]),
    ("unknown varied parameter", SWEEP.replace("[vary]", "[vary]\nmass = [1.0]"), ["unknown key 'mass'",
                                                                                   "'end_point'"]),
    ("empty product", SWEEP.replace('criterion = ["disturbance", "torque"]', "criterion = []"),
     ["[vary].criterion is empty", "no jobs"]),
    ("empty grid", SWEEP.replace("points = [[1.36, 1.32], [1.5, 1.2], [1.2, 1.1]]",
                                 "lower = [1.0, 1.0], upper = [1.5, 1.5], grid = [3, 0]"), ["no jobs"]),
    ("a joint the robot does not have", SWEEP.replace("[vary]", "[vary]\nstart = { joint9 = [0.0, 10.0] }"),
     ["joint9", "not a joint", "'joint1', 'joint2', 'joint3'"]),
    ("an end point of the wrong size", SWEEP.replace("[1.2, 1.1]]", "[1.2, 1.1, 0.0]]"),
     ["points[2] must be 2 coordinates"]),
    ("a preset the base problem lacks", SWEEP.replace('preset = "tiny"', 'preset = "fine"'), ["fine", "tiny"]),
    ("an unknown criterion", SWEEP.replace('"torque"]', '"torq"]'), ["'torq'", "'torque'"]),
    ("an unknown job option", SWEEP + "local_starts = 3\n", ["unknown key 'local_starts'", "'local'"]),
]


@pytest.mark.parametrize("text, expected", [b[1:] for b in BAD_SWEEPS], ids=[b[0] for b in BAD_SWEEPS])
def test_a_bad_sweep_file_exits_2_with_a_clear_message_before_any_cluster(tmp_path, monkeypatch, capsys, text,
                                                                           expected):
    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(distributed, "LocalCluster", no_cluster)
    monkeypatch.setattr(distributed, "Client", no_cluster)
    path = tiny_sweep_file(tmp_path, text)
    assert cli.main(["sweep", str(path), "-o", str(tmp_path / "out"), "--quiet"]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jdt sweep: error: ") and len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err


def test_a_folder_with_rows_is_not_overwritten_without_resume(full_run, monkeypatch, capsys, tiny):
    monkeypatch.setattr(distributed, "LocalCluster", lambda *a, **k: pytest.fail("a cluster was started"))
    _, out = full_run
    assert cli.main(["sweep", tiny.source, "-o", str(out), "--quiet"]) == cli.EXIT_BAD_INPUT
    assert "--resume" in capsys.readouterr().err


def test_job_keys_hash_the_whole_job(tiny):
    keys = [j["key"] for j in tiny.jobs]
    assert len(set(keys)) == len(keys) and all(len(k) == 64 for k in keys)
    job = tiny.jobs[0]
    assert job_key(job["problem"], job["base_dir"], job["preset"], job["options"]) == job["key"]
    other = copy.deepcopy(job["options"])
    other["servo"]["wn"] = 30.0
    assert job_key(job["problem"], job["base_dir"], job["preset"], other) != job["key"]
    json.dumps(job)  # plain data: what crosses the wire


def test_the_report_writes_figures_and_the_summary(full_run, tmp_path, capsys):
    _, out = full_run
    assert cli.main(["sweep-report", str(out), "--out", str(tmp_path)]) == cli.EXIT_OK
    printed = capsys.readouterr().out
    assert "peak P1, torque-opt / disturbance-opt" in printed and "| 3 |" in printed
    for name in ("workspace_map.png", "ratios_ecdf.png", "ratios_hist.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    report = make_report(out, tmp_path)
    assert len(report.pairs) == 3 and all(p["ok"] for p in report.pairs)
    assert all(p["integral_P1_ratio"] > 1.0 for p in report.pairs)  # ∫P1 is what the disturbance-optimum minimises
    assert (tmp_path / "summary.md").read_text().count("\n|") >= 4


@pytest.mark.parametrize("name, n_jobs", [("planar3_workspace", 98), ("panda_workspace", 48)])
def test_the_shipped_sweeps_validate(name, n_jobs, tmp_path):
    sweep = load_sweep(ROBOTS / "sweeps" / f"{name}.toml")
    assert len(sweep.jobs) == n_jobs
    assert sweep.jobs and len({j["key"] for j in sweep.jobs}) == len(sweep.jobs)
    assert {j["params"]["criterion"] for j in sweep.jobs} == {"disturbance", "torque"}
    assert sweep.options["simulate"]
    # copied elsewhere, the base problem is still found (a shipped problem's name)
    text = (ROBOTS / "sweeps" / f"{name}.toml").read_text()
    copied = load_sweep(write_toml(tmp_path, text, "copy.toml"))
    assert [j["key"] for j in copied.jobs] == [j["key"] for j in sweep.jobs]


def test_a_job_may_also_refine(tmp_path):
    """[job] refine = true adds the smooth refinement's columns (run here in-process, without a cluster)."""
    text = SWEEP.replace('end_point = { points = [[1.36, 1.32], [1.5, 1.2], [1.2, 1.1]] }',
                         'end_point = { points = [[1.36, 1.32]] }').replace("simulate = true", "refine = true")
    sweep = load_sweep(tiny_sweep_file(tmp_path, text))
    row = run_job(sweep.jobs[0])
    assert row["status"] == "ok" and row["refine_status"] == "ok", row.get("refine_reason")
    assert row["refine_objective"] > 0 and row["refine_time"] > 0
    with pytest.raises(ProblemError, match="refine must be true or false"):
        load_sweep(tiny_sweep_file(tmp_path, text.replace("refine = true", "refine = 1")))


def test_a_sweep_may_vary_the_payload(tmp_path):
    """[vary] payload: each job's robot carries that mass at the end effector; a row equals solving that problem."""
    from conftest import base_toml, write_toml

    text = SWEEP.replace('end_point = { points = [[1.36, 1.32], [1.5, 1.2], [1.2, 1.1]] }', "payload = [0.0, 3.0]")
    text = text.replace('criterion = ["disturbance", "torque"]', 'criterion = ["torque"]').replace(
        "simulate = true", "simulate = false")
    sweep = load_sweep(tiny_sweep_file(tmp_path, text))
    assert [job["params"]["payload"] for job in sweep.jobs] == [0.0, 3.0]
    rows = [run_job(job) for job in sweep.jobs]
    assert all(r["status"] == "ok" for r in rows)
    assert rows[1]["integral_P2"] > rows[0]["integral_P2"]  # 3 kg more to move
    base = tmp_path / "with.toml"
    carried = base_toml(grid_line=GRID).replace("gravity = false", "gravity = false\npayload = { mass = 3.0 }")
    write_toml(tmp_path, carried, base.name)
    alone = jdt_pin.solve(jdt_pin.load_problem(base).with_criterion("torque"), "tiny")
    assert rows[1]["integral_P2"] == pytest.approx(alone.meta.integral_P2, rel=1e-7)
    with pytest.raises(ProblemError, match="masses must be non-negative"):
        load_sweep(tiny_sweep_file(tmp_path, text.replace("[0.0, 3.0]", "[-1.0]")))
