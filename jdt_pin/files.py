"""Atomic file writing: a reader never sees a half-written file under the final name.

A file is written as ``.NAME.<pid>.XXXX.tmp`` beside its final ``NAME`` and
renamed over it when complete. The temporary file is removed on every exit
path Python sees (an exception, Ctrl-C, SIGTERM through the CLI's handler);
one left behind by a process that was killed outright (SIGKILL, power loss)
is recognised by its pid no longer running and removed by the next write to
the same ``NAME``. Its name never ends in the final suffix, so it is never
mistaken for a result.
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from . import interrupts


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # another user's process, or no way to tell: leave its file alone
        return True
    return True


def stale_temporaries(path: str | Path) -> list[Path]:
    """Temporary files of writes to ``path`` whose writing process no longer runs."""
    path = Path(path)
    pattern = re.compile(re.escape(f".{path.name}.") + r"(\d+)\.[^.]+\.tmp\Z")
    try:
        candidates = list(path.parent.iterdir())
    except OSError:
        return []
    stale = []
    for candidate in candidates:
        match = pattern.match(candidate.name)
        if match and int(match.group(1)) != os.getpid() and not _running(int(match.group(1))):
            stale.append(candidate)
    return stale


@contextmanager
def atomic_write(path: str | Path, mode: str = "wb", encoding: str | None = None) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; rename it to ``path`` on success.

    The temporary file is removed on every exit path Python sees — an
    exception, Ctrl-C included — and the previous file under ``path``, if
    any, is left intact (also when the ``jdt`` command recorded a Ctrl-C
    while the file was written: :mod:`jdt_pin.interrupts`); stale temporary files of killed writers are removed
    first (see the module docstring). The folder must exist. New files get
    the permissions the user's umask gives (not the 0600 of
    :func:`tempfile.mkstemp`).
    """
    path = Path(path)
    for stale in stale_temporaries(path):
        try:
            stale.unlink()
        except OSError:
            pass
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, mode, encoding=encoding) as handle:
            yield handle
        interrupts.check()  # a stop requested while writing: the previous file stays
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
