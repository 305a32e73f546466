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

__all__ = ["by_x", "window"]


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
