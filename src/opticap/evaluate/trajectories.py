"""Scores of found trajectories (tracks or labelled markers) against ground truth.

:func:`evaluate_trajectories` runs in stages: the frames both cover; the gated
matching of the scored samples, frame by frame
(:func:`~opticap.evaluate.matching.match_frame`); hits, extras and false
samples; the rigid alignment and the errors; the figures per status; and the
identity scores (:mod:`opticap.evaluate.identity`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from opticap.errors import OpticapError
from opticap.evaluate.alignment import errors_after, rigid_align
from opticap.evaluate.identity import fragments_per_marker, label_checks, swaps, track_identities
from opticap.evaluate.matching import check_expected, match_frame
from opticap.evaluate.records import ErrorStats, EvalSettings, FrameCounts, StatusScore, TrackScore
from opticap.model.arrays import B1, F8, I8, IP, U1
from opticap.model.trajectories import Status, Trajectories

__all__ = ["evaluate_trajectories"]

_FILLED = (Status.FILLED_SPLINE, Status.FILLED_RIGID)
_SCORED_STATUSES = (Status.MEASURED, Status.PREDICTED, Status.FILLED_SPLINE, Status.FILLED_RIGID)


def _common_frames(found: Trajectories, truth: Trajectories) -> tuple[int, int]:
    """The take frames ``lo .. hi - 1`` that both cover; an error when there are none."""
    lo = max(found.first_frame, truth.first_frame)
    hi = min(found.first_frame + found.n_frames, truth.first_frame + truth.n_frames)
    if hi <= lo:
        raise OpticapError(
            f"found frames {found.first_frame}..{found.first_frame + found.n_frames - 1} and "
            f"truth frames {truth.first_frame}..{truth.first_frame + truth.n_frames - 1} "
            "have no frame in common"
        )
    return lo, hi


def _match_samples(f_pos: F8, t_pos: F8, scored: B1, gate_mm: float) -> tuple[I8, F8]:
    """Match the scored found samples to the true markers, frame by frame.

    Returns ``truth_of_found`` ``(R, K) int64`` (the matched true marker, -1
    none) and ``dist`` ``(R, K) float64`` (mm, NaN where unmatched).
    """
    n_rows, m_found = scored.shape
    truth_of_found = np.full((n_rows, m_found), -1, dtype=np.int64)
    dist = np.full((n_rows, m_found), np.nan)
    t_valid = ~np.isnan(t_pos[:, :, 0])
    for r in range(n_rows):
        cand_f = np.flatnonzero(scored[r])
        cand_t = np.flatnonzero(t_valid[r])
        if not len(cand_f) or not len(cand_t):
            continue
        i, j, d = match_frame(f_pos[r, cand_f], t_pos[r, cand_t], gate_mm)
        truth_of_found[r, cand_f[i]] = cand_t[j]
        dist[r, cand_f[i]] = d
    return truth_of_found, dist


@dataclass(frozen=True, eq=False)
class _Matches:
    """What each scored found sample is, as ``(R, K)`` grids, and the matches' indices."""

    scored: B1
    matched: B1
    hit: B1  # matched to an expected true marker
    extra: B1  # matched to a true marker that is not expected
    false: B1  # scored and matched to nothing
    dist: F8  # mm, NaN where unmatched
    rr: IP  # row of each match
    kk: IP  # found column of each match
    jj: I8  # true marker of each match


def _classify(truth_of_found: I8, dist: F8, scored: B1, exp: B1) -> _Matches:
    """Hits, extras and false samples of a matching; ``exp``: the expected true marker-frames."""
    matched = truth_of_found >= 0
    rr, kk = np.nonzero(matched)
    jj = truth_of_found[rr, kk]
    hit = np.zeros_like(matched)
    hit[rr, kk] = exp[rr, jj]
    return _Matches(
        scored=scored,
        matched=matched,
        hit=hit,
        extra=matched & ~hit,
        false=scored & ~matched,
        dist=dist,
        rr=rr,
        kk=kk,
        jj=jj,
    )


def _by_status(
    f_status: U1, m: _Matches, aligned_grid: F8, n_expected: int
) -> dict[str, StatusScore]:
    """The figures of each scored status, and of FILLED (both fills together)."""

    def status_score(mask: B1) -> StatusScore:
        sel = mask & m.matched
        n_hit = int(np.count_nonzero(m.hit & mask))
        return StatusScore(
            n_found=int(np.count_nonzero(m.scored & mask)),
            n_matched=n_hit,
            n_extra=int(np.count_nonzero(m.extra & mask)),
            n_false=int(np.count_nonzero(m.false & mask)),
            completeness=n_hit / n_expected if n_expected else math.nan,
            error_world=ErrorStats.from_errors(m.dist[sel]),
            error_aligned=ErrorStats.from_errors(aligned_grid[sel]),
        )

    by_status: dict[str, StatusScore] = {
        s.name: status_score(f_status == s) for s in _SCORED_STATUSES
    }
    by_status["FILLED"] = status_score(np.isin(f_status, np.array(_FILLED, dtype=np.uint8)))
    return by_status


def evaluate_trajectories(
    found: Trajectories,
    truth: Trajectories,
    settings: EvalSettings | None = None,
    expected: ArrayLike | None = None,
) -> TrackScore:
    """Score found trajectories (tracks or labelled markers) against ground truth.

    Parameters
    ----------
    found : Trajectories
        Aligned with ``truth`` by take frame number; only the frames both cover
        are scored. Samples that are MISSING (or, with
        ``settings.measured_only``, not MEASURED) are not scored.
    truth : Trajectories
        True positions; NaN where a marker is not expected.
    settings : EvalSettings, optional
        Default ``EvalSettings()``.
    expected : (F, M) bool, optional
        Truth-shaped mask of the true marker-frames that should be found.

    Returns
    -------
    TrackScore

    Raises
    ------
    OpticapError
        If the two cover no common frame.
    """
    settings = EvalSettings() if settings is None else settings
    for name, obj in (("found", found), ("truth", truth)):
        if not isinstance(obj, Trajectories):
            raise TypeError(f"{name}: expected Trajectories, got {type(obj).__name__}")
    exp_all = check_expected(expected, truth)
    lo, hi = _common_frames(found, truth)
    fs = slice(lo - found.first_frame, hi - found.first_frame)
    ts = slice(lo - truth.first_frame, hi - truth.first_frame)
    f_pos = found.positions[fs]
    f_status = found.status[fs]
    t_pos = truth.positions[ts]
    exp = exp_all[ts]
    if settings.measured_only:
        scored = f_status == Status.MEASURED
    else:
        scored = f_status != Status.MISSING
    truth_of_found, dist = _match_samples(f_pos, t_pos, scored, settings.gate_mm)
    m = _classify(truth_of_found, dist, scored, exp)

    found_xyz = f_pos[m.rr, m.kk]
    true_xyz = t_pos[m.rr, m.jj]
    alignment = rigid_align(found_xyz, true_xyz)
    err_aligned = errors_after(alignment, found_xyz, true_xyz)
    aligned_grid = np.full(truth_of_found.shape, np.nan)
    aligned_grid[m.rr, m.kk] = err_aligned
    n_expected = int(exp.sum())
    swaps_per_track, events = swaps(truth_of_found, found, truth, lo)
    fragments = fragments_per_marker(truth_of_found, truth)
    n_checked, n_wrong, n_unnamed = label_checks(found, truth, m.kk, m.jj)

    pf_expected = exp.sum(axis=1).astype(np.int64)
    pf_matched = m.hit.sum(axis=1).astype(np.int64)
    n_found = int(np.count_nonzero(scored))
    n_matched = int(pf_matched.sum())
    n_false = int(np.count_nonzero(m.false))
    return TrackScore(
        settings=settings,
        first_frame=lo,
        n_frames=int(truth_of_found.shape[0]),
        **TrackScore.fields_from(
            n_found, n_expected, n_matched, int(np.count_nonzero(m.extra)), n_false
        ),
        by_status=_by_status(f_status, m, aligned_grid, n_expected),
        n_swaps=sum(swaps_per_track.values()),
        swaps_per_track=swaps_per_track,
        swap_events=tuple(events),
        n_fragments=sum(fragments.values()),
        fragments_per_marker=fragments,
        error_world=ErrorStats.from_errors(dist[m.rr, m.kk]),
        error_aligned=ErrorStats.from_errors(err_aligned),
        alignment=alignment,
        label_accuracy=(n_checked - n_wrong) / n_checked if n_checked else math.nan,
        n_label_checked=n_checked,
        n_label_wrong=n_wrong,
        n_label_unnamed=n_unnamed,
        identities=track_identities(truth_of_found, found, truth),
        per_frame=FrameCounts(
            frames=np.arange(lo, hi, dtype=np.int64),
            n_expected=pf_expected,
            n_matched=pf_matched,
            n_missed=pf_expected - pf_matched,
            n_extra=m.extra.sum(axis=1).astype(np.int64),
            n_false=m.false.sum(axis=1).astype(np.int64),
            n_found=scored.sum(axis=1).astype(np.int64),
        ),
    )
