"""The ``jdt`` executable: Ctrl-C stops it quietly in every phase, start-up included.

The command line (:mod:`jdt_pin.app.cli`) imports Pinocchio, numba and scipy,
which takes about a second; a Ctrl-C or SIGTERM in that second would
otherwise end in a traceback. This module imports only the standard library
before it catches them. (The interpreter's own start-up, the first few
hundredths of a second before any of jdt_pin runs, is Python's.)
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Sequence

from ..errors import EXIT_INTERRUPTED, caused_by_interrupt


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``jdt`` command line; returns its exit status."""
    signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM stops like Ctrl-C: temporary files are removed
    code = None
    try:
        from .cli import main as cli_main

        code = cli_main(argv)  # handles Ctrl-C itself once running; this catches the rest
    except KeyboardInterrupt:
        if code is not None:  # the command had finished (its outputs written) when the signal came
            _ignore_signals()
            return code
        return _interrupted()
    except ImportError as exc:  # an import cut short by Ctrl-C (numpy reports it as an ImportError)
        if caused_by_interrupt(exc):
            return _interrupted()
        raise
    if code == EXIT_INTERRUPTED:  # a second (or a still pending) signal must not end the exit in a traceback
        _ignore_signals()
    return code


def _ignore_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _interrupted() -> int:
    _ignore_signals()
    print("jdt: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
