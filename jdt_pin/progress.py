"""Progress bars for long work (tqdm), silenceable; each step is a point where a requested stop is raised."""

from __future__ import annotations

from functools import cache

from . import interrupts


class _NoBar:
    """Stands in for a tqdm bar when progress is off."""

    total = 0

    def update(self, n: int = 1) -> None:
        """Raise a requested stop (:func:`jdt_pin.interrupts.check`); nothing is shown."""
        interrupts.check()

    def close(self) -> None:
        """Do nothing."""


def progress_bar(enabled: bool, total: int, desc: str, unit: str = "it"):
    """A tqdm bar with ``total`` steps, or a silent stand-in when not ``enabled``.

    Every ``update`` first calls :func:`jdt_pin.interrupts.check`, so that a
    Ctrl-C the ``jdt`` command recorded stops the work at its next step.
    """
    if not enabled:
        return _NoBar()
    return _tqdm_class()(total=total, desc=desc, unit=unit, leave=False)


@cache
def _tqdm_class():
    from tqdm.auto import tqdm

    class Bar(tqdm):
        def update(self, n=1):
            interrupts.check()
            return super().update(n)

    return Bar
