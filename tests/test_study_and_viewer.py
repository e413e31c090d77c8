"""The study's table and verdict, figures, and the MeshCat views tested in a real (headless) browser."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from browser import chromium, colour_pixels, screenshot

from jdt_pin.analysis.metrics import comparison_table, metrics, paper_verdict
from jdt_pin.app.cli import main

LINK1_ORANGE = (217, 84, 26)  # robots/planar3/planar3.urdf link colours
LINK2_BLUE = (33, 140, 204)

needs_chromium = pytest.mark.skipif(
    chromium() is None, reason="Debian's chromium is not installed (apt-get install chromium); .ci/run installs it"
)


@pytest.fixture(scope="module")
def two_results(tmp_path_factory, coarse_results):
    folder = tmp_path_factory.mktemp("results")
    return {criterion: (res, res.save(folder / f"{criterion}.npz")) for criterion, res in coarse_results.items()}


def test_comparison_table_and_verdict(two_results):
    dist, torq = two_results["disturbance"][0], two_results["torque"][0]
    table = comparison_table({"P1": dist, "P2": torq})
    assert "| peak P1 [N²m²] |" in table and "excursion joint3" in table
    m = metrics(dist)
    assert m["integral_P1"] == pytest.approx(dist.meta.integral_P1)
    np.testing.assert_allclose(m["excursion"], np.ptp(dist.q, axis=0), rtol=1e-9, atol=1e-9)
    verdict = paper_verdict(dist, torq)
    ratio = metrics(torq)["peak_P1"] / m["peak_P1"]
    assert ("HOLDS" in verdict[0] and "DOES NOT" not in verdict[0]) == (ratio >= 10)
    # swapping the roles must not claim the same
    assert paper_verdict(torq, dist)[0].split("—")[0].endswith("DOES NOT HOLD ")


def test_plot_command_writes_every_figure(two_results, tmp_path, capsys):
    paths = [str(p) for _, p in two_results.values()]
    assert main(["plot", *paths, "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"disturbance_torques.png", "torque_torques.png", "disturbance_motion.png", "torque_motion.png",
            "joints.png", "end_effector.png", "P1_overlay.png"} <= names
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "P1_overlay.png").convert("RGB"))
    assert img.shape[0] > 200 and img.std() > 10  # a drawn figure, not a blank canvas


@needs_chromium
def test_offline_html_renders_the_robot_and_animates(two_results, tmp_path):
    paths = [str(p) for _, p in two_results.values()]
    html = tmp_path / "anim.html"
    assert main(["animate", *paths, "--html", str(html)]) == 0
    text = html.read_text()
    assert "MeshCat.Viewer" in text and "http://" not in text.split("<script>")[0]
    legend = text[text.index('id="jdt-legend"'):]
    # which robot is which: the file and its criterion
    assert "</span>disturbance.npz (disturbance)</div>" in legend and "</span>torque.npz (torque)</div>" in legend
    early = screenshot(f"file://{html}#t=0.05", tmp_path / "early.png", tmp_path)
    late = screenshot(f"file://{html}#t=0.9", tmp_path / "late.png", tmp_path)
    for image in (early, late):
        assert colour_pixels(image, LINK1_ORANGE) > 200, "link 1 (orange) is not drawn"
        assert colour_pixels(image, LINK2_BLUE) > 200, "link 2 (blue) is not drawn"
    changed = np.mean(np.any(np.abs(early.astype(int) - late.astype(int)) > 30, axis=2))
    assert changed > 0.002, "the two animation times look the same"


@needs_chromium
def test_live_viewer_renders_and_its_server_stops_on_ctrl_c(two_results, tmp_path):
    path = str(two_results["disturbance"][1])
    proc = subprocess.Popen(
        [sys.executable, "-m", "jdt_pin", "animate", path],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
    )
    try:
        line = ""
        deadline = time.time() + 120
        while "MeshCat viewer" not in line and time.time() < deadline:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        match = re.search(r"(http://127\.0\.0\.1:\d+/static/)\s+\(meshcat server pid (\d+)", line)
        assert match, f"no viewer URL printed: {line!r}"
        url, server_pid = match.group(1), int(match.group(2))
        os.kill(server_pid, 0)  # the server runs
        drawn = 0
        for attempt in range(3):  # the scene reaches the page over a websocket, asynchronously
            image = screenshot(url, tmp_path / f"live{attempt}.png", tmp_path, budget_ms=4000, timeout=60)
            drawn = colour_pixels(image, LINK1_ORANGE)
            if drawn > 200:
                break
        assert drawn > 200, "the live scene does not show the robot"
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    with pytest.raises(ProcessLookupError):
        os.kill(server_pid, 0)


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of the TCP sockets process ``pid`` listens on (Linux /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd)
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for row in Path(table).read_text().splitlines()[1:]:
            fields = row.split()
            if fields[3] == "0A" and fields[9] in inodes:  # LISTEN
                address, port = fields[1].split(":")
                out.append((address, int(port, 16)))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_meshcat_server_listens_on_loopback_only_and_dies_with_its_parent(tmp_path):
    script = (
        "from jdt_pin.viz import server\n"
        "s = server.start()\n"
        "print(s.process.pid, s.web_url, flush=True)\n"
        "import time; time.sleep(120)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        pid, url = parent.stdout.readline().split()
        pid = int(pid)
        assert url.startswith("http://127.0.0.1:")
        sockets = _listening(pid)
        assert len(sockets) == 2, sockets  # the web port and the ZeroMQ port
        assert all(address == "0100007F" for address, _ in sockets), sockets  # 127.0.0.1, no 0.0.0.0 or [::]
    finally:
        parent.kill()  # SIGKILL: no cleanup code of the parent runs
        parent.wait()
    deadline = time.time() + 10
    while _alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not _alive(pid), "the meshcat server outlived its parent"


def _alive(pid: int) -> bool:
    """Running, not a zombie waiting for a reaper (a container's init may not reap)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


@needs_chromium
def test_live_viewer_honours_loops_with_a_browser_connected(two_results, tmp_path):
    path = str(two_results["disturbance"][1])
    proc = subprocess.Popen([sys.executable, "-m", "jdt_pin", "animate", path, "--loops", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        line = proc.stdout.readline()
        match = re.search(r"(http://127\.0\.0\.1:\d+/static/)", line)
        assert match, f"no viewer URL printed: {line!r}"
        screenshot(match.group(1), tmp_path / "loops.png", tmp_path, budget_ms=2000, timeout=60)  # a browser connects
        proc.wait(timeout=60)  # two loops of a ~1 s motion, then it ends by itself
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0


def test_the_legend_names_each_result_file_and_its_criterion(two_results, tmp_path):
    """The label is the file's name and the result's own criterion, whatever the file is called; any text is safe."""
    import shutil

    from jdt_pin.viz import viewer

    (dist, dist_path), (torq, torq_path) = two_results["disturbance"], two_results["torque"]
    a, b = tmp_path / "run a.npz", tmp_path / "sub"
    b.mkdir()
    shutil.copy(torq_path, a)  # a torque result under a neutral name
    shutil.copy(dist_path, b / "run a.npz")  # a disturbance result of the same name
    html = tmp_path / "legend.html"
    assert main(["animate", str(a), str(b / "run a.npz"), "--html", str(html)]) == 0
    legend = html.read_text()
    legend = legend[legend.index('id="jdt-legend"'):]
    assert "</span>run a.npz (torque)</div>" in legend and "</span>run a.npz (disturbance)</div>" in legend
    shutil.copy(torq_path, b / "run a.npz")  # the same name and criterion: told apart by the path
    assert main(["animate", str(a), str(b / "run a.npz"), "--html", str(html)]) == 0
    legend = html.read_text()
    legend = legend[legend.index('id="jdt-legend"'):]
    assert "</span>run a.npz (torque)</div>" in legend and f"</span>{b / 'run a.npz'} (torque)</div>" in legend
    # without labels: the problem and the criterion; labels that are no scene path ("/", spaces) still draw
    assert viewer._labels([dist, torq], None) == [f"{dist.meta.problem} · disturbance",
                                                  f"{torq.meta.problem} · torque"]
    assert viewer._node_names(["a/b c", "a/b c", "?"]) == ["a_b_c", "a_b_c_2", "robot"]
