"""The ``jdt`` executable: Ctrl-C stops it quietly in every phase, start-up included.

The command line (:mod:`jdt_pin.app.cli`) imports Pinocchio, numba and scipy,
which takes about a second. This module imports only the standard library
before it installs the handler of :mod:`jdt_pin.interrupts`: a Ctrl-C or
SIGTERM is recorded and raised at jdt_pin's next safe point (the start of
the command, a progress step, a file about to replace its previous version),
never inside a library, so it is neither lost nor turned into a traceback.
A second signal stops at once. (The interpreter's own start-up, the first
few hundredths of a second before any of jdt_pin runs, is Python's.)
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from .. import interrupts
from ..errors import EXIT_INTERRUPTED, caused_by_interrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``jdt`` command line; returns its exit status."""
    interrupts.install()  # SIGTERM stops like Ctrl-C: temporary files are removed
    try:
        from .cli import main as cli_main

        code = cli_main(argv)  # handles Ctrl-C itself once running; this catches the rest
    except KeyboardInterrupt:  # a second Ctrl-C during the imports
        return _interrupted()
    except ImportError as exc:  # an import cut short by a second Ctrl-C (numpy reports it as an ImportError)
        if caused_by_interrupt(exc) or interrupts.requested() is not None:
            return _interrupted()
        raise
    # The command has ended, its outputs written: a signal from here on must neither end the exit in a
    # traceback nor kill it (Python restores the default handlers while it shuts down, which takes a while
    # with numba's threads loaded), so that the status stays the command's own.
    interrupts.ignore()
    return code


def _interrupted() -> int:
    interrupts.ignore()
    print("jdt: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
