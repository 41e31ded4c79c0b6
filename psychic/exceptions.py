"""Exception hierarchy.

Every error Psychic raises on purpose derives from :class:`PsychicError`. Errors about the
caller's input also derive from :class:`ValueError` (so ``except ValueError`` keeps working),
solver and runtime faults from :class:`RuntimeError`. Messages name the argument, what it got
and what it needs.
"""

from __future__ import annotations

__all__ = [
    "InsufficientDataError",
    "ModelFileError",
    "NotFittedError",
    "PsychicError",
    "RecordingError",
    "SimulationError",
    "SolverError",
    "ValidationError",
]


class PsychicError(Exception):
    """Root of every error raised by Psychic."""


class ValidationError(PsychicError, ValueError):
    """An argument has the wrong shape, type, range or content."""


class InsufficientDataError(ValidationError):
    """The input is valid but too short for the requested estimate."""


class NotFittedError(PsychicError, ValueError):
    """An estimator was used before ``fit``."""


class ModelFileError(PsychicError, ValueError):
    """A saved model is truncated, not JSON, or of another schema or version."""


class SolverError(PsychicError, RuntimeError):
    """A numerical solver failed, timed out or returned garbage."""


class SimulationError(PsychicError, RuntimeError):
    """The physics simulation became invalid: a MuJoCo warning, a non-finite or runaway state."""


class RecordingError(PsychicError, RuntimeError):
    """A recording could not be written or read back (missing, empty, not an ``.rrd``)."""
