"""Scores of correspondence: which blobs each point groups, against every blob's true markers."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from opticap.evaluate.records import GroupingScore

__all__ = ["evaluate_grouping"]


def evaluate_grouping(
    frame: ArrayLike,
    blob_rows: ArrayLike,
    markers_of_blob: ArrayLike,
    n_views: ArrayLike,
    frames: ArrayLike | None = None,
) -> GroupingScore:
    """Score which blobs the points group, against each blob's true markers.

    Parameters
    ----------
    frame : (N,) int
        Frame of each point (``Points.frame``).
    blob_rows : (N, C) int
        Blob rows of each point, -1 where a camera is unused (``Points.blob_rows``).
    markers_of_blob : (B, K) int
        Per blob row its true markers, -1 padded (a false blob has none), as in
        :class:`opticap.synth.observe.Observation`.
    n_views : (F, M) int
        Cameras in which each marker produced a blob.
    frames : (S,) int, optional
        Frames to score; default all of ``n_views``.

    Returns
    -------
    GroupingScore
    """
    frame_a = np.asarray(frame, dtype=np.int64).reshape(-1)
    rows_a = np.asarray(blob_rows, dtype=np.int64)
    mob = np.asarray(markers_of_blob, dtype=np.int64)
    views = np.asarray(n_views)
    scored = np.arange(views.shape[0]) if frames is None else np.asarray(frames, dtype=np.int64)
    keep = np.isin(frame_a, scored)
    good = np.zeros(views.shape, dtype=bool)
    mixed = false = duplicate = 0
    for f, rows_all in zip(frame_a[keep].tolist(), rows_a[keep], strict=True):
        rows = rows_all[rows_all >= 0]
        sets = [set(mob[r][mob[r] >= 0].tolist()) for r in rows]
        common = set.intersection(*sets) if sets else set()
        if not common:
            if any(not s for s in sets):
                false += 1
            else:
                mixed += 1
            continue
        if good[f, list(common)].all():
            duplicate += 1
        good[f, list(common)] = True
    need = views[scored] >= 2
    n_expected = int(need.sum())
    n_grouped = int((good[scored] & need).sum())
    return GroupingScore(
        share=n_grouped / n_expected if n_expected else float("nan"),
        n_expected=n_expected,
        n_grouped=n_grouped,
        n_points=int(keep.sum()),
        n_mixed=mixed,
        n_false=false,
        n_duplicate=duplicate,
    )
