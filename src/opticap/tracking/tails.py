"""A track's end that the tracker could not confirm: cut.

A track that loses its marker coasts, then follows a single camera's ray, and
may catch a two-camera point or two before it is lost: a merged blob's midpoint,
another marker's point. No new track starts with fewer than SHORT_END_FRAMES
two-camera frames in a row; a return at a track's very end with fewer is not
more trustworthy. :func:`cut_short_ends` removes such a last run, and the
single-camera and predicted samples that led to it, back to the end of the
track's previous run.

The bed's 28 observation takes (``benchmarks/generalise.py --no-pixels``):
unflagged swaps 256 -> 236, fragments 640 -> 599, found at most 0.7 points
lower; BTS (250 Hz) found 99.20 -> 99.15 %. With the tracker's own
``confirm_frames`` (10 frames at 250 Hz) BTS lost 0.3 points for the same
swaps elsewhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from opticap.model.trajectories import Status
from opticap.tracking.gapfill import true_runs

#: A last run of two-camera frames shorter than this is cut.
SHORT_END_FRAMES = 3


def cut_short_ends(table: list[NDArray[Any]], min_frames: int = SHORT_END_FRAMES) -> int:
    """Blank, in place, every column's samples after its last run of two-camera
    frames that is at least ``min_frames`` long, where what follows holds a
    shorter run (a return no new track could start from). ``table`` is the
    tracker's (pos, status, residual_px, residual_mm, n_cameras). Returns the
    samples removed."""
    pos, st, res, res_mm, ncam = table
    good = (st == Status.MEASURED) & (ncam >= 2)
    removed = 0
    for c in range(good.shape[1]):
        starts, stops = true_runs(good[:, c])
        long_runs = np.flatnonzero(stops - starts >= min_frames)
        if not len(long_runs) or long_runs[-1] == len(starts) - 1:
            continue  # no long run, or the last run is long
        cut = int(stops[long_runs[-1]])
        present = st[cut:, c] != Status.MISSING
        removed += int(present.sum())
        pos[cut:, c], st[cut:, c], ncam[cut:, c] = np.nan, Status.MISSING, 0
        res[cut:, c], res_mm[cut:, c] = np.nan, np.nan
    return removed
