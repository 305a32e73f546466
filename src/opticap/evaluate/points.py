"""Scores of per-frame 3D points (:class:`~opticap.model.points.Points`) against ground truth."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike

from opticap.evaluate.alignment import errors_after, rigid_align
from opticap.evaluate.matching import check_expected, match_frame
from opticap.evaluate.records import ErrorStats, EvalSettings, FrameCounts, PointScore
from opticap.model.arrays import F8, I8
from opticap.model.points import Points
from opticap.model.trajectories import Trajectories

__all__ = ["evaluate_points"]

logger = logging.getLogger(__name__)


def evaluate_points(
    found: Points,
    truth: Trajectories,
    settings: EvalSettings | None = None,
    expected: ArrayLike | None = None,
) -> PointScore:
    """Score per-frame 3D points against ground-truth trajectories.

    Parameters
    ----------
    found : Points
        Frames are take frame numbers, aligned with ``truth`` by number.
    truth : Trajectories
        True positions; NaN where a marker is not expected.
    settings : EvalSettings, optional
        Default ``EvalSettings()`` (15 mm gate).
    expected : (F, M) bool, optional
        Truth-shaped mask of the true marker-frames that should be found.

    Returns
    -------
    PointScore
    """
    settings = EvalSettings() if settings is None else settings
    if not isinstance(found, Points):
        raise TypeError(f"found: expected Points, got {type(found).__name__}")
    if not isinstance(truth, Trajectories):
        raise TypeError(f"truth: expected Trajectories, got {type(truth).__name__}")
    exp = check_expected(expected, truth)
    n_rows = truth.n_frames
    t0 = truth.first_frame
    inside = (found.frame >= t0) & (found.frame < t0 + n_rows)
    n_outside = int(np.count_nonzero(~inside))
    if n_outside:
        logger.warning(
            "%d found points lie in frames that the truth (%d..%d) does not cover; not scored",
            n_outside,
            t0,
            t0 + n_rows - 1,
        )
    index = found.frame_index
    pf_found, pf_matched, pf_extra, pf_false = (np.zeros(n_rows, np.int64) for _ in range(4))
    pair_found: list[I8] = []
    pair_truth: list[I8] = []
    pair_row: list[I8] = []
    pair_dist: list[F8] = []
    for frame, rows in index:
        r = frame - t0
        if not 0 <= r < n_rows:
            continue
        fp = found.points_world[rows]
        valid = np.flatnonzero(~np.isnan(truth.positions[r, :, 0]))
        i, j, d = match_frame(fp, truth.positions[r, valid], settings.gate_mm)
        j = valid[j]
        hit = exp[r, j]
        pf_found[r] = len(fp)
        pf_matched[r] = int(np.count_nonzero(hit))
        pf_extra[r] = len(i) - pf_matched[r]
        pf_false[r] = len(fp) - len(i)
        pair_found.append(rows.start + i)
        pair_truth.append(j)
        pair_row.append(np.full(len(i), r, dtype=np.int64))
        pair_dist.append(d)
    fi = np.concatenate(pair_found) if pair_found else np.zeros(0, np.int64)
    tj = np.concatenate(pair_truth) if pair_truth else np.zeros(0, np.int64)
    tr = np.concatenate(pair_row) if pair_row else np.zeros(0, np.int64)
    dist = np.concatenate(pair_dist) if pair_dist else np.zeros(0)
    pf_expected = exp.sum(axis=1).astype(np.int64)
    found_xyz = found.points_world[fi]
    true_xyz = truth.positions[tr, tj]
    alignment = rigid_align(found_xyz, true_xyz)
    n_found = int(pf_found.sum())
    n_expected = int(pf_expected.sum())
    n_matched = int(pf_matched.sum())
    n_false = int(pf_false.sum())
    return PointScore(
        settings=settings,
        n_frames=n_rows,
        n_outside=n_outside,
        **PointScore.fields_from(n_found, n_expected, n_matched, int(pf_extra.sum()), n_false),
        error_world=ErrorStats.from_errors(dist),
        error_aligned=ErrorStats.from_errors(errors_after(alignment, found_xyz, true_xyz)),
        alignment=alignment,
        per_frame=FrameCounts(
            frames=truth.frames,
            n_expected=pf_expected,
            n_matched=pf_matched,
            n_missed=pf_expected - pf_matched,
            n_extra=pf_extra,
            n_false=pf_false,
            n_found=pf_found,
        ),
    )
