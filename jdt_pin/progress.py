"""Progress bars for long work (tqdm), silenceable."""

from __future__ import annotations


class _NoBar:
    """Stands in for a tqdm bar when progress is off."""

    total = 0

    def update(self, n: int = 1) -> None:
        """Do nothing."""

    def close(self) -> None:
        """Do nothing."""


def progress_bar(enabled: bool, total: int, desc: str, unit: str = "it"):
    """A tqdm bar with ``total`` steps, or a silent stand-in when not ``enabled``."""
    if not enabled:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False)
