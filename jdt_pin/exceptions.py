"""Exceptions raised by jdt_pin.

Every error jdt_pin raises for bad input derives from :class:`JdtPinError`, so
``except jdt_pin.JdtPinError`` catches them all. Messages name the offending
value and, where there is a finite set of valid choices, list them.

An *infeasible problem* (an unreachable task point, a singular Jacobian, no
motion within the bounds) is not an exception: it is reported as a result
with a status and a reason.
"""

from __future__ import annotations

from collections.abc import Iterable


class JdtPinError(Exception):
    """Base class of every exception raised by jdt_pin."""


class RobotFileError(JdtPinError, ValueError):
    """The robot description is missing, unreadable, or not a URDF."""


class FrameNotFoundError(JdtPinError, ValueError):
    """A frame name is not in the robot model."""


class JointNotFoundError(JdtPinError, ValueError):
    """A joint name is not in the robot model."""


class UnsupportedJointError(JdtPinError, ValueError):
    """The model contains a joint type jdt_pin does not handle."""


class InertiaError(JdtPinError, ValueError):
    """A moving body has zero or missing mass or rotational inertia."""


class TaskError(JdtPinError, ValueError):
    """A task or path specification is inconsistent."""


class RedundancyError(JdtPinError, ValueError):
    """The choice of independent joints does not fit the robot and task."""


def format_choices(choices: Iterable[str], limit: int = 60) -> str:
    """Return ``choices`` as a comma-separated list, shortened past ``limit``."""
    names = list(choices)
    shown = ", ".join(repr(n) for n in names[:limit])
    if len(names) > limit:
        shown += f", ... ({len(names) - limit} more)"
    return shown
