"""Named errors of batbench.

Every error says what was wrong and what to do. They subclass ``ValueError`` (bad input) or
``RuntimeError`` (a numerical step that failed) so that generic handlers keep working.
"""

from __future__ import annotations


class BatbenchError(Exception):
    """Base class of every error batbench raises on purpose."""


class InputError(BatbenchError, ValueError):
    """Input that cannot be used: a file, a field, an array of the wrong shape or value."""


class CalibrationError(InputError):
    """A calibration (camera, DLT coefficients, profile) that is malformed or inconsistent."""


class FormatError(InputError):
    """A file whose layout is not the one expected (headers, column counts, missing fields)."""


class SequenceError(InputError):
    """A sequence folder that is incomplete or inconsistent (missing file, truncated video)."""


class ModelError(InputError):
    """An articulated-model file or a pose vector that does not fit the model."""


class NumericalError(BatbenchError, RuntimeError):
    """A numerical step that failed; never silently repaired."""
