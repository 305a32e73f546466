"""Small helpers of the per-frame loop, which calls them tens of times a frame.

``np.flatnonzero`` and ``np.nan_to_num`` go through Python-level wrappers that cost
more than the work on a frame's few dozen values; these give the same arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from opticap.model.arrays import F8, IP

_MAX = float(np.finfo(np.float64).max)


def flat_nonzero(a: Any) -> IP:
    """``np.flatnonzero(a)``: indices of the non-zero entries of ``a`` flattened."""
    arr = a if isinstance(a, np.ndarray) else np.asarray(a)
    return arr.ravel().nonzero()[0]


def nan_to_num(
    a: Any, nan: float = 0.0, posinf: float | None = None, neginf: float | None = None
) -> F8:
    """``np.nan_to_num(a, nan=..., posinf=..., neginf=...)`` of a float64 array: a copy
    with NaN, +inf and -inf replaced (infinities by the largest finite float by default)."""
    out = np.array(a, dtype=np.float64)
    inf = np.isinf(out)
    if inf.any():
        out[inf & (out > 0)] = _MAX if posinf is None else posinf
        out[inf & (out < 0)] = -_MAX if neginf is None else neginf
    out[np.isnan(out)] = nan
    return out
