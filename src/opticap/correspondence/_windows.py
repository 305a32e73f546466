"""Searches within a radius in x, for the per-frame loop's neighbour searches.

A search for the candidates within ``r`` of a query (in an image, px, or in
space, metres) sorts the candidates by x once (:func:`by_x`) and then looks only
at those whose x lies within ``r`` of the query's (:func:`window`). The exact
distance test follows, so that the candidates found are those of the all-pairs
loop, while the work grows with the pairs near each other instead of with all
pairs.
"""

from __future__ import annotations

import numba
import numpy as np

from opticap.model.arrays import F8, I8

__all__ = ["by_x", "close_pairs", "window"]


@numba.njit(cache=True, nogil=True)
def by_x(x: F8, rows: I8) -> tuple[I8, F8]:  # pragma: no cover - compiled
    """``rows`` in ascending order of their ``x`` (stable; NaN last), and those x."""
    order = rows[np.argsort(x[rows], kind="mergesort")]
    return order, x[order]


@numba.njit(cache=True, nogil=True, inline="always")
def window(xs: F8, x: float, r: float) -> tuple[int, int]:  # pragma: no cover
    """The positions ``lo:hi`` of sorted ``xs`` within ``r`` of ``x``, widened a little
    so that every candidate within ``r`` by the exact test that follows is in."""
    reach = r * (1.0 + 1e-9) + 1e-9
    lo = np.searchsorted(xs, x - reach)
    return int(lo), int(np.searchsorted(xs, x + reach, side="right"))


@numba.njit(cache=True, nogil=True)
def close_pairs(points: F8, rows: I8, within_m: float) -> tuple[I8, I8, F8]:  # pragma: no cover
    """Pairs ``i < j`` of ``rows`` (ascending) whose ``points`` (N, 3) lie closer than
    ``within_m``, ordered by ``i`` then ``j``, and their distances."""
    n = len(points)
    order, xs = by_x(points[:, 0], rows)
    size = 2 * len(rows) + 1
    a_s, b_s, d_s = np.empty(size, np.int64), np.empty(size, np.int64), np.empty(size)
    m = 0
    for i in rows:
        lo, hi = window(xs, points[i, 0], within_m)
        for j in order[lo:hi]:
            if j <= i:
                continue
            dx = points[i, 0] - points[j, 0]
            dy = points[i, 1] - points[j, 1]
            dz = points[i, 2] - points[j, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d < within_m:
                if m == size:
                    size *= 2
                    a_s = np.concatenate((a_s, np.empty(size - m, np.int64)))
                    b_s = np.concatenate((b_s, np.empty(size - m, np.int64)))
                    d_s = np.concatenate((d_s, np.empty(size - m)))
                a_s[m], b_s[m], d_s[m] = i, j, d
                m += 1
    by_pair = np.argsort(a_s[:m] * n + b_s[:m], kind="mergesort")
    return a_s[:m][by_pair], b_s[:m][by_pair], d_s[:m][by_pair]
