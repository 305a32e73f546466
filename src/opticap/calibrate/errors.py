"""The calibration stage's error type."""

from __future__ import annotations

from opticap.errors import OpticapError

__all__ = ["CalibrationError"]


class CalibrationError(OpticapError):
    """A calibration that cannot be done with the input given (one line: what and why)."""
