"""What the settings records share: their value checks, worded one way.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Gate:
...     gate_px: float = 2.0
...     def __post_init__(self) -> None:
...         require_positive(self, ("gate_px",), "a positive number of pixels")
>>> Gate(-1.0)
Traceback (most recent call last):
...
ValueError: gate_px: expected a positive number of pixels, got -1.0
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["require_positive"]


def require_positive(
    settings: object, names: Iterable[str], expected: str = "a positive number"
) -> None:
    """Raise :class:`ValueError` naming the first of ``names`` (attributes of
    ``settings``) whose value is not a finite number above zero."""
    for name in names:
        value = getattr(settings, name)
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name}: expected {expected}, got {value!r}")
