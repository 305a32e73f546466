"""opticap.tracking._fast: the per-frame loop's lean NumPy helpers give NumPy's arrays."""

from __future__ import annotations

import numpy as np

from opticap.tracking._fast import flat_nonzero, nan_to_num


def test_lean_helpers_match_numpy() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.normal(size=(5, 3))
        a[rng.random((5, 3)) < 0.2] = np.nan
        a[rng.random((5, 3)) < 0.1] = np.inf
        a[rng.random((5, 3)) < 0.1] = -np.inf
        for kw in ({}, {"nan": np.inf}, {"nan": 0.0, "posinf": 0.0}, {"nan": 1e9}):
            assert np.array_equal(nan_to_num(a, **kw), np.nan_to_num(a, **kw), equal_nan=True)
        assert np.array_equal(flat_nonzero(a > 0), np.flatnonzero(a > 0))
        assert np.array_equal(flat_nonzero(a[0] > 0), np.flatnonzero(a[0] > 0))
    x = np.array([1.0, np.nan])
    out = nan_to_num(x, nan=2.0)
    assert out.tolist() == [1.0, 2.0] and np.isnan(x[1])  # a copy
