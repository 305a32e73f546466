"""Scores of labelling: found names against true names, and where a reference's own labels break."""

from __future__ import annotations

import math
import warnings

import numpy as np

from opticap.evaluate.records import LabelScore
from opticap.model.arrays import B1, F8, IP
from opticap.model.markerset import MarkerSet
from opticap.model.trajectories import Status, Trajectories

__all__ = ["evaluate_labels", "label_breaks"]


def evaluate_labels(
    found: Trajectories,
    truth: Trajectories,
    *,
    gate_mm: float = 15.0,
    statuses: tuple[Status, ...] = (Status.MEASURED,),
) -> LabelScore:
    """Score the names of labelled trajectories against the truth, name by name.

    Only found samples whose status is in ``statuses`` count (by default the
    measured ones: the labels, not the gap filling, are judged). Rows are
    aligned by take frame; names absent from the truth are ignored.
    """
    if not (math.isfinite(gate_mm) and gate_mm > 0):
        raise ValueError(f"gate_mm: expected > 0, got {gate_mm}")
    lo = max(found.first_frame, truth.first_frame)
    hi = min(found.first_frame + found.n_frames, truth.first_frame + truth.n_frames)
    gate = gate_mm / 1000.0
    empty = LabelScore(math.nan, 0, 0, 0, 0, 0, {}, 0)
    if hi <= lo:
        return empty
    fr = slice(lo - found.first_frame, hi - found.first_frame)
    tr = slice(lo - truth.first_frame, hi - truth.first_frame)
    use = np.isin(found.status[fr], [int(s) for s in statuses])
    fpos = np.where(use[..., None], found.positions[fr], np.nan)
    tpos = truth.positions[tr]
    tindex = {m: j for j, m in enumerate(truth.marker_ids)}
    n_both = n_agree = n_named = n_wrong = n_unmatched = n_loose = 0
    wrong: dict[str, int] = {}
    for c, name in enumerate(found.marker_ids):
        present = np.isfinite(fpos[:, c, 0])
        if not present.any():
            continue
        # Distance of each found sample to every true marker of its frame.
        d = np.linalg.norm(fpos[present, c][:, None, :] - tpos[present], axis=-1)
        near = np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=1) < gate
        if not found.labelled[c] or name not in tindex:
            n_loose += int(near.sum())
            continue
        j = tindex[name]
        own = d[:, j]
        both = np.isfinite(own)
        n_both += int(both.sum())
        n_agree += int((own[both] < gate).sum())
        n_named += int(present.sum())
        nearest = np.argmin(np.where(np.isfinite(d), d, np.inf), axis=1)
        bad = near & (nearest != j) & ~(own < gate)
        n_wrong += int(bad.sum())
        n_unmatched += int((~near).sum())
        if bad.any():
            wrong[name] = int(bad.sum())
    return LabelScore(
        agreement=n_agree / n_both if n_both else math.nan,
        n_both=n_both,
        n_agree=n_agree,
        n_named=n_named,
        n_wrong=n_wrong,
        n_unmatched=n_unmatched,
        wrong_by_marker=wrong,
        n_unlabelled=n_loose,
    )


def _pieces(track: F8, step_m: float) -> IP:
    """Piece index per frame of one (F, 3) track, -1 where missing.

    A piece ends at a gap and where the track steps more than ``step_m`` off
    its constant-velocity prediction (a jump from one marker to another).
    """
    piece = np.full(len(track), -1, dtype=np.intp)
    k = -1
    prev: list[F8] = []
    for f, p in enumerate(track):
        if not np.isfinite(p[0]):
            prev = []
            continue
        if len(prev) >= 2:
            cut = bool(np.linalg.norm(p - (2 * prev[-1] - prev[-2])) > step_m)
        elif len(prev) == 1:
            cut = bool(np.linalg.norm(p - prev[-1]) > 2 * step_m)
        else:
            cut = True
        if cut:
            k += 1
            prev = []
        piece[f] = k
        prev = [*prev, p][-2:]
    return piece


def label_breaks(
    truth: Trajectories, markerset: MarkerSet, *, tol_m: float = 0.015, step_m: float = 0.02
) -> B1:
    """Where a reference's own labels break its own geometry (another system's labels, say).

    Each named track of ``truth`` is cut into pieces at gaps and where it
    steps more than ``step_m`` off its constant-velocity prediction; a piece
    is flagged when, for most of the marker's segment partners in
    ``markerset`` seen with it (at least three frames each), the median
    distance over the piece is more than ``tol_m`` off the median of that
    pair over the whole of ``truth``: the name has moved to another marker
    there (two names trading places). Only ``truth`` is read, never the
    labels being judged, so leaving the flagged samples out of a score
    favours no one.

    Returns
    -------
    (F, K) bool
        True on the flagged samples of ``truth``'s columns (names absent from
        the marker set are never flagged).
    """
    if not (math.isfinite(tol_m) and tol_m > 0 and math.isfinite(step_m) and step_m > 0):
        raise ValueError(f"tol_m, step_m: expected > 0, got {tol_m}, {step_m}")
    names = list(truth.marker_ids)
    index = {m: j for j, m in enumerate(names)}
    partners: dict[str, set[str]] = {m: set() for m in names}
    for seg in markerset.segments:
        for a in seg.markers:
            if a in index:
                partners[a].update(b for b in seg.markers if b != a and b in index)
    pos = truth.positions
    flagged = np.zeros(pos.shape[:2], dtype=bool)
    for name, j in index.items():
        if not partners[name]:
            continue
        others = [index[b] for b in sorted(partners[name])]
        d = np.linalg.norm(pos[:, others] - pos[:, j : j + 1], axis=-1)  # (F, P)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a pair never seen together
            whole = np.nanmedian(d, axis=0)
        piece = _pieces(pos[:, j], step_m)
        for k in range(int(piece.max()) + 1):
            rows = piece == k
            votes = []
            for c in range(len(others)):
                dd = d[rows, c]
                dd = dd[np.isfinite(dd)]
                if len(dd) >= 3:
                    votes.append(bool(abs(float(np.median(dd)) - whole[c]) > tol_m))
            if votes and 2 * sum(votes) > len(votes):
                flagged[rows, j] = True
    return flagged
