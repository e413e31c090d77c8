"""Every exception jdt_pin raises, and the exit codes of the ``jdt`` command.

Two kinds of error, told apart by class:

* **bad input** — every subclass of :class:`JdtPinError` except
  :class:`InternalError`: a file, name, value or option the user gave is
  wrong. The message names the offending value and, where there is a finite
  set of valid choices, lists them. Raised before any long computation.
  ``jdt`` prints it on one line and exits with :data:`EXIT_BAD_INPUT` (2).
* **a bug** — :class:`InternalError` (and any exception that is not a
  :class:`JdtPinError`): something jdt_pin should never do. ``jdt`` prints
  the traceback and exits with :data:`EXIT_INTERNAL_ERROR` (3).

An *infeasible problem* (an unreachable task point, a singular Jacobian, no
motion within the bounds) is neither: it is a result with a
:class:`~jdt_pin.results.Status` and a reason, and ``jdt`` exits with
:data:`EXIT_INFEASIBLE` (1).
"""

from __future__ import annotations

from collections.abc import Iterable

#: ``jdt`` exit codes.
EXIT_OK = 0
EXIT_INFEASIBLE = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL_ERROR = 3
EXIT_INTERRUPTED = 130


class JdtPinError(Exception):
    """Base class of every exception raised by jdt_pin."""


class ArgumentError(JdtPinError, ValueError):
    """An argument of a function has the wrong shape, type or value."""


# ------------------------------------------------------------------ robot model
class RobotFileError(JdtPinError, ValueError):
    """The robot description is missing, unreadable, or not a URDF."""


class RobotOptionError(JdtPinError, ValueError):
    """An option of the robot model (gravity, a locked joint's value) is malformed."""


class FrameNotFoundError(JdtPinError, ValueError):
    """A frame name is not in the robot model."""


class JointNotFoundError(JdtPinError, ValueError):
    """A joint name is not in the robot model."""


class UnsupportedJointError(JdtPinError, ValueError):
    """The model contains a joint type jdt_pin does not handle."""


class InertiaError(JdtPinError, ValueError):
    """A moving body has zero or missing mass or rotational inertia."""


# ------------------------------------------------------------ task, redundancy
class TaskError(JdtPinError, ValueError):
    """A task or path specification is inconsistent."""


class RedundancyError(JdtPinError, ValueError):
    """The choice of independent joints does not fit the robot and task."""


# ---------------------------------------------------------------- the problem
class CriterionError(JdtPinError, ValueError):
    """An unknown criterion or bad weights."""


class ProblemError(JdtPinError, ValueError):
    """The problem (or its file) is inconsistent."""


class ResourceError(ProblemError):
    """A solve would need more memory than is available (or than the user allows)."""


class SimulationError(JdtPinError, ValueError):
    """A servo simulation's settings make it diverge (gains too stiff for the step)."""


# -------------------------------------------------------------------- results
class ResultFileError(JdtPinError, ValueError):
    """A results file is missing keys or cannot be read."""


class ResultError(JdtPinError, ValueError):
    """An operation does not apply to this result (no motion, wrong kind of result)."""


# ----------------------------------------------------------------------- bugs
class InternalError(JdtPinError, RuntimeError):
    """A bug in jdt_pin, not a fault of the input: please report it with the traceback."""


def format_choices(choices: Iterable[str], limit: int = 60) -> str:
    """Return ``choices`` as a comma-separated list, shortened past ``limit``."""
    names = list(choices)
    shown = ", ".join(repr(n) for n in names[:limit])
    if len(names) > limit:
        shown += f", ... ({len(names) - limit} more)"
    return shown


def caused_by_interrupt(exc: BaseException) -> bool:
    """True when ``exc`` is or wraps a KeyboardInterrupt (through its cause or context chain)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False
