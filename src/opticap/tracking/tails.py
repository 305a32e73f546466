"""A track's ends that are another marker's: cut.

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

A track that starts on a fast limb starts at rest, and where the limb moves
farther in a frame than its markers are apart, its first point or two may be
a neighbour's (the track at the toe takes the ankle's next point, then its
own); a track about to lose its marker may take a neighbour's for its last
frame or two. Inside a run the rejoin pass finds such a change by the
partners' distances on both sides (:func:`~opticap.tracking.rejoin.find_breaks`);
at a run's edge one side is all there is. :func:`cut_wrong_edges` judges each
of a run's first and last frames by the partners (the tracks whose distance
to it is steady) of the frames next to them inside the run, and cuts the
edge frames whose distances do not fit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from opticap.model.arrays import B1, F8, I8
from opticap.model.trajectories import Status
from opticap.tracking.gapfill import true_runs
from opticap.tracking.rejoin import (
    BREAK_FRAMES,
    BREAK_PARTNERS,
    BREAK_S,
    MIN_PARTNERS,
    NOISE_M,
    RIGID_SHARE,
    partners,
)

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


#: An edge frame is another marker's when its distances to the partners are, in
#: median, more than this many of their tolerances from theirs inside the run,
#: and as far from the frame next to it on the inside's side: a step, not the
#: slow drift of skin and joints (as a break's samples that fit neither side:
#: :func:`opticap.tracking.rejoin.find_breaks`).
EDGE_MISFIT = 3.0


#: Runs' edges judged at a time (their distances to every column are held).
EDGE_BLOCK = 256


def _edge_misfits(pos: F8, good: B1, cols: I8, edge: I8, inside: I8) -> tuple[F8, F8]:
    """Per run (``cols`` its column, ``edge`` (R, w) its edge frames, the last
    next to its ``inside`` ones (R, w)) and edge frame, the median over the
    column's partners in the frames ``inside`` (steady there, within
    ``PARTNER_MAX_M``, the nearest ``BREAK_PARTNERS``) of how far its distance
    to them is from theirs inside, and from the next frame's towards the
    inside, in units of the tolerance (noise, skin, spread); NaN where fewer
    than ``MIN_PARTNERS`` are measured."""
    R, w = edge.shape
    me = cols[:, None]
    d_in = np.linalg.norm(pos[inside] - pos[inside, me][:, :, None, :], axis=-1)  # (R, w, M)
    d_in[~good[inside]] = np.nan
    d_in[np.arange(R), :, cols] = np.nan
    seen = np.isfinite(d_in).all(axis=1)
    with np.errstate(invalid="ignore"):
        mean = d_in.mean(axis=1)
        spread = d_in.std(axis=1, ddof=1)
        steady = seen & partners(mean, spread)
    k = min(BREAK_PARTNERS, steady.shape[1])
    near = np.argsort(np.where(steady, mean, np.inf), axis=1, kind="stable")[:, :k]  # (R, k)
    take = np.take_along_axis(steady, near, axis=1)
    m = np.take_along_axis(mean, near, axis=1)
    sd = np.take_along_axis(spread, near, axis=1)
    rows = np.concatenate([edge, inside[:, :1]], axis=1)  # (R, w + 1)
    p = pos[rows[:, :, None], near[:, None, :]]  # (R, w + 1, k, 3)
    d = np.linalg.norm(p - pos[rows, me][:, :, None, :], axis=-1)
    d[~(good[rows[:, :, None], near[:, None, :]] & take[:, None, :])] = np.nan
    tol = (NOISE_M + RIGID_SHARE * m + sd)[:, None, :]
    off, step = np.abs(d[:, :-1] - m[:, None, :]) / tol, np.abs(d[:, :-1] - d[:, 1:]) / tol
    out = np.full((R, w), np.nan), np.full((R, w), np.nan)
    for e, into in ((off, out[0]), (step, out[1])):
        told = np.isfinite(e).sum(axis=2) >= MIN_PARTNERS
        if told.any():
            into[told] = np.nanmedian(e[told], axis=1)
    return out


def _wrong(misfits: tuple[F8, F8]) -> I8:
    """Per run, the index of the edge frame deepest inside that is another marker's
    (:data:`EDGE_MISFIT`), -1 where none."""
    off, step = misfits
    with np.errstate(invalid="ignore"):
        bad = (off >= EDGE_MISFIT) & (step >= EDGE_MISFIT)
    deepest = bad.shape[1] - 1 - np.argmax(bad[:, ::-1], axis=1)
    return np.where(bad.any(axis=1), deepest, -1)


def cut_wrong_edges(table: list[NDArray[Any]], frame_rate: float) -> int:
    """Blank, in place, the first and last frames of each run of two-camera
    samples that its partners say are another marker's (see the module).

    Each run of ``2 w`` frames or more (``w`` as a break's window,
    ``BREAK_S`` of the rate, 3 to 12 frames) has its first ``w`` frames judged
    by the partners of the ``w`` after them (:func:`_edge_misfits`), and
    its last ``w`` by those of the ``w`` before; from the run's first frame
    to the last that does not fit and steps away from the next
    (:data:`EDGE_MISFIT`), and from the first such to the run's last, the
    samples are removed; not at the take's first and last frames (a track
    there was neither started at rest nor lost: the take began or ended).
    ``table`` is the tracker's (pos, status,
    residual_px, residual_mm, n_cameras). Returns the samples removed.
    """
    pos, st, res, res_mm, ncam = table
    good = (st == Status.MEASURED) & (ncam >= 2)
    w = int(np.clip(round(BREAK_S * frame_rate), *BREAK_FRAMES))
    runs = [
        (c, a, b)
        for c in range(good.shape[1])
        for a, b in zip(*true_runs(good[:, c]), strict=True)
        if b - a >= 2 * w
    ]
    cut = np.zeros(good.shape, bool)
    steps = np.arange(w)
    for lo in range(0, len(runs), EDGE_BLOCK):
        c, a, b = (np.array(x, np.int64) for x in zip(*runs[lo : lo + EDGE_BLOCK], strict=True))
        head = a[:, None] + steps  # the first w frames, the last next to the inside
        tail = (b - 1)[:, None] - steps  # the last w frames, from the run's last inwards
        # The take's first and last frames are no track's start or loss.
        for edge, inside, ours in ((head, head + w, a > 0), (tail, tail - w, b < len(good))):
            deepest = _wrong(_edge_misfits(pos, good, c, edge, inside))
            for q in np.flatnonzero((deepest >= 0) & ours).tolist():
                ends = sorted((int(edge[q, 0]), int(edge[q, deepest[q]])))
                cut[ends[0] : ends[1] + 1, c[q]] = True
    pos[cut], st[cut], ncam[cut], res[cut], res_mm[cut] = np.nan, Status.MISSING, 0, np.nan, np.nan
    return int(cut.sum())
