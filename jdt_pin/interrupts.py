"""Stop requests (Ctrl-C, SIGTERM) that third-party code cannot lose.

A signal handler that raises :class:`KeyboardInterrupt` where the signal
lands can fire inside a library that catches ``BaseException`` — trimesh
and networkx wrap their optional imports that way, so the interrupt is lost
(the command runs on and replaces its output) or turns into an unrelated
error — and one that lands inside an ``exec`` (dataclasses build their
methods with it) makes Python end with SIGINT even when the interrupt was
handled. So the ``jdt`` command's handler (:func:`install`) only *records*
the first signal, and jdt_pin raises it at safe points of its own: every
progress step (:mod:`jdt_pin.progress`), every evaluation of the polish's model,
and before a file replaces its previous version (:func:`jdt_pin.files.atomic_write`),
all through :func:`check`. A second signal raises at once (the user insists).

In a Python session nothing is recorded unless :func:`install` was called,
so :func:`check` does nothing and Ctrl-C behaves as Python's usual
:class:`KeyboardInterrupt`. Only the standard library is imported here.
"""

from __future__ import annotations

import signal

_requested: list[int] = []  # the signals received since install(), first first


def install() -> None:
    """Record SIGTERM, and SIGINT unless the parent process ignores it, instead of raising where they land."""
    _requested.clear()
    signal.signal(signal.SIGTERM, _record)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _record)


def ignore() -> None:
    """Ignore every further SIGINT and SIGTERM (the command is ending; its cleanup must not be cut short)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def requested() -> int | None:
    """The first signal recorded since :func:`install`, or None."""
    return _requested[0] if _requested else None


def check() -> None:
    """Raise :class:`KeyboardInterrupt` if a stop was requested (call it where stopping is safe)."""
    if _requested:
        raise KeyboardInterrupt


def _record(signum, frame) -> None:
    _requested.append(signum)
    if len(_requested) > 1:  # a second Ctrl-C: stop now, wherever the program is
        raise KeyboardInterrupt
