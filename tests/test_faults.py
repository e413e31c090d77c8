"""Fault injection: SIGKILL and SIGINT at random moments of writes and solves never lose or half-write a file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from conftest import ROOT, base_toml, write_toml

from jdt_pin.files import atomic_write, stale_temporaries
from jdt_pin.results import load_result

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _temporaries(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_a_killed_writer_leaves_the_old_file_and_its_temporary_is_removed_by_the_next_write(tmp_path):
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")
    # a slow writer, killed outright in the middle of its write
    script = textwrap.dedent(f"""
        import sys, time
        from jdt_pin.files import atomic_write
        with atomic_write({str(target)!r}) as fh:
            fh.write(b"new-partial")
            fh.flush()
            print("writing", flush=True)
            time.sleep(60)
            fh.write(b"-rest")
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=ENV)
    assert proc.stdout.readline().strip() == b"writing"
    proc.kill()
    proc.wait(timeout=10)
    assert target.read_bytes() == b"old"  # never the half-written content
    left = _temporaries(tmp_path)
    assert len(left) == 1 and left[0].startswith(".data.bin.") and not left[0].endswith(".bin")
    assert [p.name for p in stale_temporaries(target)] == left
    with atomic_write(target) as fh:  # the next write replaces the file and clears the stale temporary
        fh.write(b"new")
    assert target.read_bytes() == b"new" and _temporaries(tmp_path) == []


def test_a_running_writers_temporary_is_not_stale(tmp_path):
    target = tmp_path / "x.npz"
    mine = tmp_path / f".x.npz.{os.getpid()}.abcd.tmp"
    mine.write_bytes(b"")
    assert stale_temporaries(target) == []


def test_results_killed_at_random_moments_of_saving_are_old_or_new_and_complete(tmp_path, coarse_results):
    result = coarse_results["disturbance"]
    npz, csv = tmp_path / "r.npz", tmp_path / "r.csv"
    result.save(npz)
    result.to_csv(csv)
    rows = csv.read_text().count("\n")
    script = textwrap.dedent(f"""
        from jdt_pin.results import load_result
        r = load_result({str(npz)!r})
        print("ready", flush=True)
        while True:
            r.save({str(npz)!r})
            r.to_csv({str(csv)!r})
    """)
    rng = np.random.default_rng(11)
    for delay in rng.uniform(0.0, 0.4, 5):
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=ENV)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        again = load_result(npz)  # complete, whichever write it came from
        np.testing.assert_array_equal(again.q, result.q)
        assert csv.read_text().count("\n") == rows
    result.save(npz)  # the next write of each file clears what the killed writers left
    result.to_csv(csv)
    assert _temporaries(tmp_path) == []


def _default_signals():
    """In the child: SIGINT and SIGTERM at their default dispositions.

    A suite started in the background (``make test &``) hands its children SIGINT ignored, and Python then
    keeps ignoring it, as a program started with ``nohup`` should; the test is about a delivered signal.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_at_random_moments_of_a_solve_exits_130_and_keeps_the_previous_output(tmp_path, signum):
    problem = write_toml(tmp_path, base_toml())
    out = tmp_path / "out.npz"
    command = [sys.executable, "-m", "jdt_pin", "solve", str(problem), "--preset", "tiny", "--quiet", "-o", str(out)]
    first = subprocess.run(command, capture_output=True, text=True, env=ENV, timeout=300)
    assert first.returncode == 0, first.stderr
    before = out.read_bytes()
    rng = np.random.default_rng(5)
    codes = []
    # 0.15 s: inside the imports (the interpreter start-up before them, ~0.03 s, is Python's own)
    for delay in (0.15, *rng.uniform(0.2, 3.0, 3)):  # imports, problem building and the solve itself
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                                preexec_fn=_default_signals)
        time.sleep(delay)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=300)
        codes.append(proc.returncode)
        assert proc.returncode in (0, 130), err
        assert "Traceback" not in err
        if proc.returncode == 130:
            assert "interrupted" in err
            assert out.read_bytes() == before  # the previous output, untouched
        else:  # the solve finished before the signal: its output is the one the next interrupted run keeps
            before = out.read_bytes()
        assert load_result(out).ok
        assert _temporaries(tmp_path) == []
    assert 130 in codes, codes


def test_a_signal_inside_code_that_catches_everything_is_not_lost(tmp_path):
    # trimesh and networkx wrap their optional imports in `except BaseException`: a handler that raised where
    # the signal landed lost the Ctrl-C there (the solve ran on and replaced its output). The jdt handler
    # records it; jdt_pin raises it at its next safe point, and a file being written keeps its old version.
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")
    script = textwrap.dedent(f"""
        import os, signal, sys
        from jdt_pin import interrupts
        from jdt_pin.files import atomic_write
        interrupts.install()
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            sum(range(10**6))  # a library at work when the signal lands
        except BaseException:
            print("swallowed")  # what trimesh would do
        print("recorded", interrupts.requested() == signal.SIGTERM)
        try:
            with atomic_write({str(target)!r}) as fh:
                fh.write(b"new")
        except KeyboardInterrupt:
            print("raised at the write")
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=ENV, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["recorded True", "raised at the write"]
    assert target.read_bytes() == b"old" and _temporaries(tmp_path) == []


def test_a_recorded_stop_is_raised_at_the_next_progress_step():
    from jdt_pin import interrupts
    from jdt_pin.progress import progress_bar

    for enabled in (False, True):
        bar = progress_bar(enabled, 3, "work")
        bar.update(1)  # nothing recorded: nothing raised
        interrupts._requested.append(signal.SIGINT)
        try:
            with pytest.raises(KeyboardInterrupt):
                bar.update(1)
        finally:
            interrupts._requested.clear()
            bar.close()
