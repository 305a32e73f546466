"""The one matching rule of every score: a gated one-to-one assignment per frame."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment

from opticap.model.arrays import B1, F8, I8
from opticap.model.trajectories import Trajectories

__all__ = ["check_expected", "match_frame"]


def match_frame(
    found_world: ArrayLike, truth_world: ArrayLike, gate_mm: float
) -> tuple[I8, I8, F8]:
    """Gated one-to-one assignment of found to true positions in one frame.

    Parameters
    ----------
    found_world : (n, 3) float, metres
    truth_world : (m, 3) float, metres; rows with NaN are never matched.
    gate_mm : float
        Pairs farther apart than this are never matched.

    Returns
    -------
    i_found, i_truth : (K,) int64
        Matched rows, sorted by ``i_found``.
    distance_mm : (K,) float64
        Their distances, mm, each ``<= gate_mm``.

    Notes
    -----
    Distances above the gate get a cost larger than any sum of gated
    distances, so the assignment first maximises the number of matches within
    the gate and then minimises their total distance.

    Examples
    --------
    >>> i, j, d = match_frame([[0, 0, 0], [1, 0, 0]], [[1.005, 0, 0], [0, 0, 0.002]], 15.0)
    >>> i.tolist(), j.tolist(), np.round(d, 6).tolist()
    ([0, 1], [1, 0], [2.0, 5.0])
    """
    f = np.asarray(found_world, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(truth_world, dtype=np.float64).reshape(-1, 3)
    empty = np.zeros(0, dtype=np.int64)
    if not len(f) or not len(t):
        return empty, empty.copy(), np.zeros(0)
    d = np.sqrt(((f[:, None, :] - t[None, :, :]) ** 2).sum(axis=2)) * 1000.0
    allowed = d <= gate_mm  # False for NaN
    if not allowed.any():
        return empty, empty.copy(), np.zeros(0)
    forbidden = (gate_mm + 1.0) * (min(d.shape) + 1)
    cost = np.where(allowed, d, forbidden)
    rows, cols = linear_sum_assignment(cost)
    keep = allowed[rows, cols]
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64), d[rows[keep], cols[keep]]


def check_expected(expected: ArrayLike | None, truth: Trajectories) -> B1:
    """The true marker-frames to find, ``(F, M) bool``: finite, and ``expected`` where given."""
    finite = ~np.isnan(truth.positions[:, :, 0])
    if expected is None:
        return finite
    exp = np.asarray(expected)
    shape = (truth.n_frames, truth.n_markers)
    if exp.shape != shape:
        raise ValueError(
            f"expected: must have the truth's shape {shape} (frames, markers), got {exp.shape}"
        )
    if exp.dtype != np.bool_:
        raise ValueError(f"expected: must be boolean, got dtype {exp.dtype}")
    return finite & exp
