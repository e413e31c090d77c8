"""The meshcat server process: bound to one address, ended with the process that started it.

meshcat's own server (``python -m meshcat.servers.zmqserver``) binds its web
port on every interface (0.0.0.0 and [::]) and runs in a session of its own,
so it outlives a parent that is killed outright. :func:`start` runs this
module instead: the same bridge (meshcat's ``ZMQWebSocketBridge``), with its
web server listening on ``host`` only (127.0.0.1 unless the user asks for
another), and a watchdog that ends it as soon as its parent is gone (also on
SIGKILL of the parent: on Linux through ``PR_SET_PDEATHSIG``, everywhere by
polling the parent pid).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from typing import NamedTuple

from ..errors import ArgumentError

#: How often the server checks that its parent is alive [s].
PARENT_POLL = 0.5
#: How long :func:`start` waits for the server to report its URLs [s].
START_TIMEOUT = 30.0


class Server(NamedTuple):
    """A running server: its process, ZeroMQ URL (for ``meshcat.Visualizer(zmq_url=...)``) and web URL."""

    process: subprocess.Popen
    zmq_url: str
    web_url: str


def start(host: str = "127.0.0.1") -> Server:
    """Start the server on ``host`` (an IP address or name of this machine) and wait for its URLs.

    Raises:
        ArgumentError: ``host`` cannot be bound (the server's own message is quoted).
    """
    args = [sys.executable, "-u", "-m", __name__, "--host", host, "--parent", str(os.getpid())]
    log = tempfile.TemporaryFile("w+")  # not a pipe: a long session's log lines must never block the server
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=log, text=True)
    urls: dict[str, str] = {}
    deadline = time.monotonic() + START_TIMEOUT
    while len(urls) < 2 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        key, _, value = line.strip().partition("=")
        if key in ("zmq_url", "web_url"):
            urls[key] = value
    if len(urls) < 2:
        proc.kill()
        proc.wait()
        log.seek(0)
        last = log.read().strip().splitlines()[-1:] or ["no output"]
        raise ArgumentError(f"the meshcat server could not start on host {host!r}: {last[0]}")
    log.close()  # the server keeps its own handle
    return Server(proc, urls["zmq_url"], urls["web_url"])


def _die_with_parent(parent: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch():
        while True:
            if os.getppid() != parent:  # re-parented: the parent is gone
                os._exit(0)
            time.sleep(PARENT_POLL)

    if os.getppid() != parent:
        os._exit(0)
    threading.Thread(target=watch, daemon=True).start()


def main(argv=None) -> None:
    """Run the server (``python -m jdt_pin.viz.server --host HOST --parent PID``) until interrupted."""
    parser = argparse.ArgumentParser(description="meshcat server bound to one address, ended with its parent")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--parent", type=int, required=True)
    args = parser.parse_args(argv)
    _die_with_parent(args.parent)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pyzmq's, on import
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen
            app.listen = lambda port, **kwargs: listen(port, address=self.host, **kwargs)
            return app

    bridge = Bridge(host=args.host)
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
