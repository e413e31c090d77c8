"""numba compilation for jdt_pin's kernels, with a cache that cannot go stale.

numba's on-disk cache checks only the source file of the function it
compiles, not the files of the compiled functions that function calls
(``backend_r1`` calls ``lattice.cell``, for example): editing one kernel
file could leave a caller's cached machine code out of date. So every
kernel module takes :func:`njit` from here, and the cache lives in a folder
named after a hash of the source of *all* kernel modules (and the numba
version): any change to any of them starts a fresh folder.

The folder is ``$NUMBA_CACHE_DIR/jdt_pin-<hash>`` when ``NUMBA_CACHE_DIR``
is set, else ``$XDG_CACHE_HOME/jdt_pin/numba-<hash>`` (``~/.cache`` by
default); an unwritable location falls back to numba's default behaviour.
A first solve in a fresh cache compiles the kernels (seconds, measured in
docs/benchmarks.md); later processes load them.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
from numba.core import config

_PACKAGE = Path(__file__).resolve().parent


def kernel_source_hash() -> str:
    """Hash of the source of every module of the package that compiles kernels, and of the numba version."""
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(_PACKAGE.rglob("*.py")):
        text = path.read_bytes()
        if b"@njit" in text:
            digest.update(path.relative_to(_PACKAGE).as_posix().encode())
            digest.update(text)
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """The folder of the compiled kernels (see the module docstring)."""
    key = kernel_source_hash()
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return Path(user) / f"jdt_pin-{key}"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "jdt_pin" / f"numba-{key}"


def _configure() -> None:
    try:
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError, KeyError):  # no home folder, unreadable sources, read-only disk
        return  # numba then caches beside the sources, or in its own user-wide folder
    config.CACHE_DIR = str(folder)


_configure()

#: numba's ``njit``; import it from here so that the cache folder is set first.
njit = numba.njit
