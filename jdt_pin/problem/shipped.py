"""The problems shipped with jdt_pin (package data ``jdt_pin.robots``, the repository's ``robots/``).

A shipped problem can be named instead of a file: ``jdt solve planar3``
reads ``robots/planar3.toml`` wherever the package is installed.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from ..errors import ProblemError, format_choices


def robots_dir() -> Path:
    """The folder of the shipped URDFs and problem files."""
    return Path(str(files("jdt_pin.robots")))


def shipped_problems() -> dict[str, Path]:
    """Shipped problem names and their files."""
    return {path.stem: path for path in sorted(robots_dir().glob("*.toml"))}


def problem_path(name_or_path: str | Path) -> Path:
    """The problem file ``name_or_path`` names: an existing file, or a shipped problem's name.

    Raises:
        ProblemError: Neither an existing file nor a shipped problem (the message lists those).
    """
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    shipped = shipped_problems()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    if path.exists():
        raise ProblemError(f"problem file {str(path)!r} is not a file")
    raise ProblemError(f"problem file {str(path)!r} does not exist, and it is not a shipped problem; "
                       f"the shipped problems are: {format_choices(shipped)}")
