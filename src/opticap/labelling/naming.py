"""Naming pieces: unlabelled pieces given names, surest first, until none can be.

:func:`name_pieces` judges every open piece by segment shape
(:func:`opticap.labelling.shapes.reidentify_frame`) and, failing that, by its
distances to the named neighbours seen with it against the subject model;
a name is given only when it fits and clearly beats every other free name,
never to a piece that duplicates a marker another piece holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from opticap.labelling.pieces import PieceState, distance_z
from opticap.labelling.settings import LabelSettings
from opticap.labelling.shapes import SegmentShape, reidentify_frame
from opticap.model.arrays import F8, IP

__all__ = ["name_pieces"]


def _evidence(state: PieceState, idx: int, mean: F8, std: F8, settings: LabelSettings) -> F8:
    """Per candidate name, its mean squared normalised error; inf where the name is not
    free or has too little evidence."""
    p = state.pieces[idx]
    rows = state.piece_rows(p)[: settings.relabel_frames]
    points = state.x[rows, p.column]
    named = state.named[rows]
    z = distance_z(points, named, mean, std, settings.z_cap)  # (n, M, M)
    ok = np.isfinite(z)
    count = ok.sum(axis=(0, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.where(ok, z**2, 0.0).sum(axis=(0, 2)) / count
    # A name is free when no other piece holds it in any of this piece's frames.
    all_rows = state.piece_rows(p)
    held = (state.owner[all_rows] >= 0) & (state.owner[all_rows] != idx)
    # Free: held in none of its frames, or in a few only (the tracker's
    # duplicate of a marker for a moment; those frames stay the holder's).
    free = held.sum(axis=0) <= max(2, 0.05 * len(all_rows))
    free[list(p.refused)] = False
    score = np.where(free & (count >= settings.min_evidence), score, np.inf)
    return score


def name_pieces(
    state: PieceState,
    mean: F8,
    std: F8,
    shapes: Sequence[SegmentShape],
    settings: LabelSettings,
    names: Sequence[str],
    n_looks: int = 5,
    before_row: int | None = None,
) -> None:
    """Name unlabelled pieces, surest first, until none can be.

    Two judges, the first preferred. **Segment shape**: in ``n_looks``
    frames spread over the piece's first ``relabel_frames`` measured frames,
    the segments with free names are fitted to the unlabelled points around
    their named ones (:func:`~opticap.labelling.shapes.reidentify_frame`); a name the piece gets in
    most looks and never another is given. **Neighbours**: the piece's
    distances to the named markers seen with it, against the model
    (:func:`_evidence`); a name that fits clearly better than the second best
    free name is given, the largest margin first, one at a time. After each
    naming the pieces seen at the same time are judged again (the new name is
    evidence for them, and no longer free): a whole arm that comes back at
    once is named from the shoulder outwards. With ``before_row``, only the
    pieces that start before that row are named.
    """
    open_pieces = [
        i
        for i, p in enumerate(state.pieces)
        if p.name < 0 and (before_row is None or p.start < before_row)
    ]
    naming = _Naming(state, open_pieces, shapes, settings, n_looks)
    while naming.open_pieces:
        if naming.name_by_shape():
            continue
        if not naming.name_by_distance(mean, std, names):
            break


class _Naming:
    """One :func:`name_pieces` run: the open pieces and each judge's verdict on them.

    A verdict is kept until a piece seen at the same time is named (the new
    name is evidence for it, and no longer free); so are the segment-shape
    proposals of each looked-at frame, which depend only on that frame's
    names and open pieces.
    """

    def __init__(
        self,
        state: PieceState,
        open_pieces: list[int],
        shapes: Sequence[SegmentShape],
        settings: LabelSettings,
        n_looks: int,
    ) -> None:
        self.state = state
        self.open_pieces = open_pieces
        self.shapes = shapes
        self.settings = settings
        self.n_looks = n_looks
        self.spans = {i: (state.pieces[i].start, state.pieces[i].stop) for i in self.open_pieces}
        self.by_shape: dict[int, int] = {}
        self.by_distance: dict[int, tuple[float, int]] = {}
        self.proposals: dict[int, dict[int, int]] = {}

    def looks(self, idx: int) -> IP:
        """The rows a piece is looked at in: ``n_looks`` spread over its first measured rows."""
        measured = self.state.piece_rows(self.state.pieces[idx])[: self.settings.relabel_frames]
        if not measured.size:
            return measured
        pick = np.linspace(0, measured.size - 1, min(self.n_looks, measured.size)).round()
        return np.unique(measured[pick.astype(np.intp)])

    def proposed(self, row: int) -> dict[int, int]:
        """Piece -> marker the segment shapes propose in one row (cached)."""
        if row not in self.proposals:
            self.proposals[row] = reidentify_frame(self.state, row, self.open_pieces, self.shapes)
        return self.proposals[row]

    def shape_judge(self, idx: int) -> int:
        """The marker the segment shapes give a piece in most looks and never another, or -1."""
        rows = self.looks(idx)
        votes = [m for r in rows.tolist() if (m := self.proposed(r).get(idx)) is not None]
        if not votes or len(set(votes)) != 1 or len(votes) < min(3, len(rows)):
            return -1
        marker = votes[0]
        if marker in self.state.pieces[idx].refused or not _is_free(self.state, idx, marker):
            return -1
        if _duplicated(self.state, idx) >= 0:
            return -1
        return marker

    def named(self, idx: int, marker: int, how: str) -> None:
        """Give piece ``idx`` the name ``marker``; forget the verdicts it changes."""
        self.state.give(idx, marker)
        p = self.state.pieces[idx]
        p.how = how
        p.reason = ""
        self.open_pieces.remove(idx)
        self.by_shape.pop(idx, None)
        self.by_distance.pop(idx, None)
        start, stop = self.spans[idx]
        for row in [r for r in self.proposals if start <= r < stop]:
            del self.proposals[row]
        for other in self.open_pieces:
            a, b = self.spans[other]
            if a < stop and start < b:
                self.by_shape.pop(other, None)
                self.by_distance.pop(other, None)

    def name_by_shape(self) -> bool:
        """Name one piece by segment shape, the longest first; False when none has a name."""
        for idx in self.open_pieces:
            if idx not in self.by_shape:
                self.by_shape[idx] = self.shape_judge(idx) if self.shapes else -1
        shaped = [i for i in self.open_pieces if self.by_shape[i] >= 0]
        if not shaped:
            return False
        # Longest first; each only if its name is still free.
        idx = max(shaped, key=lambda i: len(self.state.piece_rows(self.state.pieces[i])))
        if _is_free(self.state, idx, self.by_shape[idx]):
            self.named(idx, self.by_shape[idx], "segment shape")
        else:
            self.by_shape[idx] = -1
        return True

    def name_by_distance(self, mean: F8, std: F8, names: Sequence[str]) -> bool:
        """Name the piece with the largest margin by its neighbours; False when none can be.

        ``mean``, ``std`` (M, M): the model; ``names`` the marker names (for the reasons).
        """
        for idx in self.open_pieces:
            if idx not in self.by_distance:
                self.by_distance[idx] = _distance_judge(
                    self.state, idx, mean, std, self.settings, names
                )
        pick = max(self.open_pieces, key=lambda i: self.by_distance[i][0])
        margin, best = self.by_distance[pick]
        if margin == -math.inf:
            return False
        self.named(pick, best, "neighbours")
        return True


def _distance_judge(
    state: PieceState, idx: int, mean: F8, std: F8, settings: LabelSettings, names: Sequence[str]
) -> tuple[float, int]:
    """(margin, best name) of a piece by its neighbours, margin -inf when it cannot be named now.

    The piece's ``reason``, ``cost`` and ``margin`` are updated.
    """
    accept = settings.accept_z**2
    p = state.pieces[idx]
    if (twin := _duplicated(state, idx)) >= 0:
        p.reason = f"duplicates {names[twin]} (a second track on it)"
        return -math.inf, -1
    score = _evidence(state, idx, mean, std, settings)
    if not np.isfinite(score).any():
        p.reason = "no free name with neighbours seen"
        return -math.inf, -1
    ranked = np.argsort(score)
    best = int(ranked[0])
    # No second free name with evidence: the margin is to a name that does not fit.
    second = float(score[ranked[1]]) if len(ranked) > 1 else math.inf
    second = min(second, 4 * accept)
    margin = second - float(score[best])
    p.cost = float(math.sqrt(score[best]))
    p.margin = margin
    clear = margin >= 3 * settings.margin + 3 * float(score[best])
    if score[best] > accept and not (score[best] <= 4 * accept and clear):
        p.reason = f"fits no free name (best {names[best]}, z {p.cost:.1f})"
        return -math.inf, best
    if margin < settings.margin:
        p.reason = "ambiguous"
        return -math.inf, best
    p.reason = ""
    return margin, best


def _duplicated(state: PieceState, idx: int, gate_m: float = 0.015) -> int:
    """The named marker a piece sits on, or -1.

    A piece within ``gate_m`` of a marker another piece holds, in four fifths
    or more of the (at least three) frames both are measured, is a second
    track on that marker (the tracker's duplicate) and must not take another
    name.
    """
    p = state.pieces[idx]
    rows = state.piece_rows(p)
    if not rows.size:
        return -1
    d = np.linalg.norm(state.named[rows] - state.x[rows, p.column][:, None, :], axis=-1)
    both = np.isfinite(d) & (state.owner[rows] != idx)
    near = np.where(both, d, np.inf) < gate_m
    n_both = both.sum(axis=0)
    share = np.where(n_both >= 3, near.sum(axis=0) / np.maximum(n_both, 1), 0.0)
    best = int(np.argmax(share))
    return best if share[best] >= 0.8 else -1


def _is_free(state: PieceState, idx: int, marker: int) -> bool:
    """Whether no other piece holds ``marker`` in (more than a few of) the piece's frames."""
    rows = state.piece_rows(state.pieces[idx])
    holders = state.owner[rows, marker]
    return bool(((holders >= 0) & (holders != idx)).sum() <= max(2, 0.05 * len(rows)))
