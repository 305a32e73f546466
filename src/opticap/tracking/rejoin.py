"""Identities after gaps, decided by the take's own geometry (after tracking).

The tracker decides identities frame by frame, from motion. After a long gap
motion says little: a marker that comes back starts a new track (a fragment)
or, where a coasting prediction happens to lie near it, the track of a
neighbour. A subject's markers keep their distances to the markers on the
same segment whatever the motion, and the take itself says which pairs those
are: this pass, over the finished take, re-decides every return by them.

**Pieces.** Every track is cut where its samples of two cameras or more stop
for a frame or more, and where, measured throughout, its distances to its
steady neighbours all change at once (a *break*, :func:`find_breaks`: the
tracker moved it onto another marker without a gap); each piece is one run
of them (the samples of one camera and the coasted ones between two runs go
with the earlier; the samples at a break that fit neither side, a merged
blob's midpoint, are left out where the identity changes there). The tracker's
identity chains the pieces of a track; here, in the order the pieces start,
each piece either continues the chain the tracker put it on, joins the chain
of a marker that is away then, or begins a chain of its own.

**Evidence.** A *partner* of a return is a chain measured in the last
``WINDOW_S`` of measured frames of the chain it may continue (its *head*, up
to ``WINDOW_FRAMES``) and in the first ones of the piece (its *tail*), whose
distance to each is steady there (median absolute deviation, as a standard
deviation, under ``RIGID_M`` plus ``RIGID_SHARE`` of the distance; the distance
under ``PARTNER_MAX_M``): a second, not a tenth of one, so that a pair across a
joint that held still for a moment is not taken for one segment. Its vote is
``z``, the median distance from the tail against that from the head, in units
of their spreads and of the change skin may make (``NOISE_M`` plus
``RIGID_SHARE`` of the distance); a link's cost is the mean of ``min(z,
Z_CAP)^2`` over the best three quarters of at least ``MIN_PARTNERS`` partners
(three distances fix a point, up to its mirror image; a partner that moved
does not decide alone).

**Decisions.** A return the tracker gave a track stays there unless its
partners contradict it (cost over ``KEEP_COST``), or fit it loosely (over
``GOOD_COST``) while another chain fits (under it, ``SEPARATION`` times and
``GOOD_COST`` less). A
piece without a track (a new track), or taken off its own, goes to the chain
that fits it (cost under ``GOOD_COST``) when every other choice, for it and
for that chain, costs ``SEPARATION`` times as much and ``BAD_COST / 2`` more:
the pieces starting in one frame are assigned jointly (an assignment, not
greedy), in rounds (a piece placed is a partner of the rest: two neighbours
that come back together judge each other). Otherwise a return taken off its
track begins a chain of its own, and a piece that some chain fits without
being separated from the others is recorded as undecidable, with its
candidates (``metadata["ambiguities"]``, as the tracker's own). A return with
no partners to judge it keeps the tracker's decision.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from opticap.model.arrays import B1, F8, I8

__all__ = ["Pieces", "RejoinPlan", "apply_plan", "plan_rejoins"]

#: A pair is rigid in a window when its distance's spread is under this ...
RIGID_M = 0.002
#: ... plus this share of the distance (also the change allowed across a gap).
RIGID_SHARE = 0.02
#: Partners farther than this from the head are not asked (other segments).
PARTNER_MAX_M = 0.5
#: A distance's error beyond the spreads measured, metres.
NOISE_M = 0.0015
#: Partners a link needs to be judged at all.
MIN_PARTNERS = 3
#: A partner's vote is capped (one wrong partner does not decide).
Z_CAP = 6.0
#: A link of at most this mean ``z^2`` fits (rms ``z`` 2) ...
GOOD_COST = 4.0
#: ... of at least this one contradicts (rms ``z`` 4).
BAD_COST = 16.0
#: A return stays on the tracker's track at a cost up to this. 8 (rms ``z``
#: 2.8) on the test bed's 28 observation takes: unflagged swaps 296 -> 287,
#: fragments 754 -> 797; but a neighbour of two markers that trade places
#: then leaves its track too, and the pair's own evidence goes with it.
KEEP_COST = BAD_COST
#: A fit is separated when every rival costs this many times as much ...
SEPARATION = 4.0
#: The window of measured frames either side of a return: this long, ...
WINDOW_S = 1.0
#: ... and from this many frames to this many. Long: a pair across a joint
#: looks steady for a tenth of a second and changes by centimetres in one.
WINDOW_FRAMES = (10, 200)
#: A return lies within 0.2 m plus this speed times the gap of its head's end.
MAX_SPEED_M_S = 8.0


def rigid(mean: Any, spread: Any) -> Any:
    """Where a pair's distance (``mean``, its ``spread``: arrays or floats) is
    steady: the spread under ``RIGID_M`` plus ``RIGID_SHARE`` of the distance."""
    return spread <= RIGID_M + RIGID_SHARE * mean


def partners(mean: Any, spread: Any) -> Any:
    """:func:`rigid` pairs near enough to be asked (``PARTNER_MAX_M``)."""
    return (mean <= PARTNER_MAX_M) & rigid(mean, spread)


@dataclass
class Pieces:
    """The runs of two-camera samples of every track (see the module).

    ``column``, ``first``, ``last`` (first and last frame with a sample of two
    cameras or more), ``lo``/``hi`` (the rows it owns, ``hi`` exclusive) and
    ``prev`` (the piece before it on its track, -1 for a track's first), one
    value per piece in order of track and frame; ``at`` (F, M): the piece
    owning each measured sample, -1 elsewhere.
    """

    column: I8
    first: I8
    last: I8
    lo: I8
    hi: I8
    prev: I8
    at: NDArray[np.int32]

    @classmethod
    def of(cls, good: B1, present: B1, cuts: dict[int, I8] | None = None) -> Pieces:
        """The pieces of the tracks: runs of ``good`` samples, each also cut at
        the frames ``cuts[column]`` (where its partners' distances break)."""
        n_frames, n_cols = good.shape
        at = np.full((n_frames, n_cols), -1, np.int32)
        cols: list[int] = []
        firsts: list[int] = []
        lasts: list[int] = []
        los: list[int] = []
        his: list[int] = []
        prevs: list[int] = []
        for c in range(n_cols):
            rows = np.flatnonzero(good[:, c])
            if not len(rows):
                continue
            cut = np.flatnonzero(np.diff(rows) > 1) + 1
            if cuts is not None and c in cuts:
                extra = np.searchsorted(rows, cuts[c])
                extra = extra[(extra > 0) & (extra < len(rows))]
                cut = np.union1d(cut, extra)  # the cut frames are good ones
            starts = np.r_[rows[0], rows[cut]]
            ends = np.r_[rows[cut - 1], rows[-1]]
            owned = np.flatnonzero(present[:, c])
            lo = np.r_[min(int(owned[0]), int(starts[0])), starts[1:]]
            hi = np.r_[starts[1:], int(owned[-1]) + 1]
            for i in range(len(starts)):
                at[lo[i] : hi[i], c] = len(cols)
                prevs.append(len(cols) - 1 if i else -1)
                cols.append(c)
                firsts.append(int(starts[i]))
                lasts.append(int(ends[i]))
                los.append(int(lo[i]))
                his.append(int(hi[i]))
        at[~good] = -1
        a = [np.asarray(v, np.int64) for v in (cols, firsts, lasts, los, his, prevs)]
        return cls(a[0], a[1], a[2], a[3], a[4], a[5], at)

    def __len__(self) -> int:
        return len(self.column)


@dataclass
class RejoinPlan:
    """Which chain every piece ends on, and what was decided where.

    ``chain`` (one value per piece): the output track; chains ``0 .. M-1`` are
    the tracker's columns (a column none of whose pieces stay is empty), later
    ones begin at a contradicted return; -1: dropped. ``joined``: (frame,
    chain, column) where a piece that began ``column`` joined ``chain``;
    ``undecidable``: (frame, chain, candidate chains); ``dropped``: (frame,
    chain it left, samples) of a contradicted return too short to be a track
    of its own (the tracker's rule for a new track: ``confirm``).
    """

    pieces: Pieces
    chain: I8
    n_chains: int
    joined: list[tuple[int, int, int]] = field(default_factory=list)
    undecidable: list[tuple[int, int, list[int]]] = field(default_factory=list)
    dropped: list[tuple[int, int, int]] = field(default_factory=list)
    left_out: B1 | None = None  # (F, M) samples at a break that fit neither side

    @property
    def changed(self) -> bool:
        left_out = self.left_out is not None and bool(self.left_out.any())
        return left_out or bool(np.any(self.chain != self.pieces.column))


def _tail_rows(pieces: Pieces, good: B1, p: int, w: int) -> I8:
    """The first ``w`` frames of piece ``p`` with two-camera samples."""
    c, lo, hi = int(pieces.column[p]), int(pieces.first[p]), int(pieces.last[p]) + 1
    rows = lo + np.flatnonzero(good[lo:hi, c])
    return rows[:w]


def _head_rows(pieces: Pieces, good: B1, chain: list[int], w: int) -> tuple[I8, I8]:
    """The last ``w`` frames (and columns) with two-camera samples of a chain's pieces."""
    rows: list[I8] = []
    cols: list[I8] = []
    n = 0
    for p in reversed(chain):
        c, lo, hi = int(pieces.column[p]), int(pieces.first[p]), int(pieces.last[p]) + 1
        r = lo + np.flatnonzero(good[lo:hi, c])
        r = r[-(w - n) :]
        rows.append(r)
        cols.append(np.full(len(r), c, np.int64))
        n += len(r)
        if n >= w:
            break
    return np.concatenate(rows[::-1]), np.concatenate(cols[::-1])


def _distances(
    pos: F8, labels: Callable[[I8, I8], NDArray[Any]], rows: I8, cols: I8, skip: tuple[int, ...]
) -> tuple[I8, F8, F8]:
    """Per chain seen in ``rows`` (``labels(rows, columns)``: the chain of each
    sample there, -1 for none; ``skip`` left out): the median of its distance from the samples
    at ``rows, cols`` and the spread (1.4826 median absolute deviations: a
    real take's odd sample, a marker knocked or a blob merged for a frame,
    does not make a rigid pair look loose), where it has three samples."""
    others = _near_columns(pos, rows, cols)
    d = np.linalg.norm(pos[rows][:, others] - pos[rows, cols][:, None, :], axis=-1)
    lab = labels(rows, others)
    ok = lab >= 0
    for s in skip:
        ok &= lab != s
    keys, inverse = np.unique(lab[ok], return_inverse=True)
    n_all = np.bincount(inverse, minlength=len(keys))
    # Only the near ones can be partners: the rest is left out of the medians
    # (a pair with a tenth of its samples beyond the reach is no partner).
    d = d[ok]
    near = d <= 1.5 * PARTNER_MAX_M
    n = np.bincount(inverse[near], minlength=len(keys))
    keep = (n >= 3) & (n >= 0.9 * n_all)
    use = near & keep[inverse]
    remap = np.cumsum(keep) - 1
    d, inverse, n = d[use], remap[inverse[use]], n[keep]
    median = _group_medians(d, inverse, n)
    spread = 1.4826 * _group_medians(np.abs(d - median[inverse]), inverse, n)
    return keys[keep], median, spread


def _near_columns(pos: F8, rows: I8, cols: I8) -> I8:
    """The columns within a partner's reach (1.5 ``PARTNER_MAX_M``) of the
    samples at ``rows, cols`` at its first, middle or last row: the others
    cannot be partners, and a dense take's far markers are not measured."""
    probe = np.unique([0, len(rows) // 2, len(rows) - 1])
    d = np.linalg.norm(pos[rows[probe]] - pos[rows[probe], cols[probe]][:, None, :], axis=-1)
    return np.flatnonzero((np.nan_to_num(d, nan=np.inf) <= 1.5 * PARTNER_MAX_M).any(axis=0))


def _group_medians(values: F8, group: I8, counts: I8) -> F8:
    """The median of ``values`` (``0 <= values < 1``: metres within a partner's
    reach) in each group (``group``: 0 .. len(counts) - 1): one sort of
    ``2 group + value``."""
    v = np.sort(2.0 * group + values) - 2.0 * np.repeat(np.arange(len(counts)), counts)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    lo = start + (counts - 1) // 2
    hi = start + counts // 2
    if not len(v):
        return np.zeros(len(counts))
    return 0.5 * (v[np.minimum(lo, len(v) - 1)] + v[np.minimum(hi, len(v) - 1)])


def link_cost(head: tuple[I8, F8, F8], tail: tuple[I8, F8, F8]) -> float:
    """The cost of a tail continuing a head, from their partners' distances
    (:func:`_distances` of each); NaN with fewer than ``MIN_PARTNERS``."""
    hk, hm, hs = head
    tk, tm, ts = tail
    _, hi, ti = np.intersect1d(hk, tk, assume_unique=True, return_indices=True)
    m0, s0, m1, s1 = hm[hi], hs[hi], tm[ti], ts[ti]
    # Steady on both sides (a pair across a joint that moves in one window is not).
    steady = partners(m0, s0) & rigid(m1, s1)
    if int(steady.sum()) < MIN_PARTNERS:
        return math.nan
    m0, s0, m1, s1 = m0[steady], s0[steady], m1[steady], s1[steady]
    scale = np.sqrt(s0**2 + s1**2 + (NOISE_M + RIGID_SHARE * m0) ** 2)
    z2 = np.sort(np.minimum(np.abs(m1 - m0) / scale, Z_CAP) ** 2)
    # The best three quarters: a pair across a joint that held still before
    # the gap moves after it, and one such does not decide.
    return float(np.mean(z2[: max(MIN_PARTNERS, (3 * len(z2) + 3) // 4)]))


class _Planner:
    """The pass's state: chains of pieces, decided in the order the pieces start."""

    def __init__(self, pos: F8, good: B1, pieces: Pieces, w: int, reach: int, fps: float) -> None:
        self.pos, self.good, self.pieces, self.w, self.reach = pos, good, pieces, w, reach
        self.fps = fps
        n = len(pieces)
        self.plan = RejoinPlan(pieces, pieces.column.copy(), int(good.shape[1]))
        self.chain_end = np.full(self.plan.n_chains, -1, np.int64)
        self.chain_last = np.full(self.plan.n_chains, -1, np.int64)
        self.chain_pieces: list[list[int]] = [[] for _ in range(self.plan.n_chains)]
        self.later = [np.flatnonzero(pieces.column == c) for c in range(good.shape[1])]
        self.decided = np.zeros(n, bool)
        self.n_decided = 0  # the tail cache's clock: a decision may change partners
        self.head_cache: dict[int, tuple[int, tuple[I8, F8, F8] | None]] = {}
        self.tail_cache: tuple[tuple[int, int], tuple[I8, F8, F8] | None] = ((-1, -1), None)

    def labels(self, rows: I8, cols: I8) -> NDArray[Any]:
        """The chain of every two-camera sample in ``rows`` of ``cols``; -1 for none."""
        at = self.pieces.at[rows][:, cols]
        return np.where(at >= 0, self.plan.chain[np.maximum(at, 0)], -1)

    def head_stats(self, x: int) -> tuple[I8, F8, F8] | None:
        """Chain ``x``'s partners before its end (kept until it gets a piece: the
        pieces before a frame being decided are decided)."""
        last = int(self.chain_last[x])
        hit = self.head_cache.get(x)
        if hit is not None and hit[0] == last:
            return hit[1]
        rows, cols = _head_rows(self.pieces, self.good, self.chain_pieces[x], self.w)
        stats = _distances(self.pos, self.labels, rows, cols, (x,)) if len(rows) >= 3 else None
        self.head_cache[x] = (last, stats)
        return stats

    def tail_stats(self, p: int, skip: tuple[int, ...]) -> tuple[I8, F8, F8] | None:
        rows = _tail_rows(self.pieces, self.good, p, self.w)
        if len(rows) < 3:
            return None
        cols = np.full(len(rows), int(self.pieces.column[p]), np.int64)
        return _distances(self.pos, self.labels, rows, cols, skip)

    def candidates(self, p: int, t: int) -> I8:
        """Chains that ended before ``t`` within reach, whose end the piece may follow."""
        ended = np.flatnonzero((self.chain_end >= 0) & (self.chain_end < t))
        ended = ended[t - self.chain_end[ended] <= self.reach]
        if not len(ended):
            return ended
        ends = self.pieces.last[self.chain_last[ended]]
        cols = self.pieces.column[self.chain_last[ended]]
        start = self.pos[t, int(self.pieces.column[p])]
        gap_s = (t - ends) / self.fps
        miss = np.linalg.norm(self.pos[ends, cols] - start, axis=1)
        return np.asarray(ended[miss <= 0.2 + MAX_SPEED_M_S * gap_s], np.int64)

    def costs(self, p: int, cands: I8) -> F8:
        """The cost of piece ``p`` continuing each chain of ``cands`` (NaN: no evidence).

        The piece's partners are found once for all (a candidate ended before
        the piece: it is no partner of the head it is, and the head's own
        partners leave it out)."""
        out = np.full(len(cands), np.nan)
        if not len(cands):
            return out
        key = (p, self.n_decided)
        if self.tail_cache[0] != key:
            self.tail_cache = (key, self.tail_stats(p, (int(self.plan.chain[p]),)))
        tail = self.tail_cache[1]
        if tail is None:
            return out
        for i, x in enumerate(cands.tolist()):
            head = self.head_stats(x)
            if head is not None:
                out[i] = link_cost(head, tail)
        return out

    def put(self, p: int, x: int) -> None:
        """Piece ``p`` on chain ``x``; the later pieces of its track follow it for now."""
        pcs, plan = self.pieces, self.plan
        old = int(plan.chain[p])
        for q in self.later[int(pcs.column[p])].tolist():
            if q >= p and not self.decided[q] and int(plan.chain[q]) == old:
                plan.chain[q] = x
        self.decided[p] = True
        self.n_decided += 1
        self.chain_end[x] = max(int(self.chain_end[x]), int(pcs.last[p]))
        self.chain_last[x] = p
        self.chain_pieces[x].append(p)

    def new_chain(self) -> int:
        self.plan.n_chains += 1
        self.chain_end = np.append(self.chain_end, -1)
        self.chain_last = np.append(self.chain_last, -1)
        self.chain_pieces.append([])
        return self.plan.n_chains - 1

    def frame(self, t: int, starting: I8) -> None:
        """Decide the pieces that start at frame ``t``, jointly, in rounds: a
        decision makes its piece a partner of the others (two neighbours
        that come back together each judge the other)."""
        pending = [p for p in starting.tolist() if not self.keep_own(p, t)]
        free = pending
        while free:
            cands = {p: self.candidates(p, t) for p in free}
            costs = {p: self.costs(p, cands[p]) for p in free}
            # Final once a round decides nothing more (each other round decides one).
            self.assign(t, free, cands, costs, final=len(free) == len(pending))
            pending = [p for p in free if not self.decided[p]]
            free = [p for p in pending if not self.keep_own(p, t)]

    def own(self, p: int) -> int:
        """The chain the tracker put piece ``p`` on (-1: a track's first piece)."""
        prev = int(self.pieces.prev[p])
        return int(self.plan.chain[prev]) if prev >= 0 else -1

    def keep_own(self, p: int, t: int) -> bool:
        """Piece ``p`` stays on the tracker's chain unless its partners contradict
        it, or it fits that chain loosely and another clearly better."""
        own = self.own(p)
        if own < 0 or not 0 <= self.chain_end[own] < t:
            return False
        c = self.costs(p, np.array([own]))[0]
        if c > KEEP_COST:
            return False
        if c > GOOD_COST:
            others = self.costs(p, self.candidates(p, t))
            best = float(np.nanmin(others, initial=np.inf))
            # Off its track when another fits (a join still needs the full margin:
            # otherwise it is a track of its own, undecidable, not a silent keep).
            if best <= GOOD_COST and c >= max(SEPARATION * best, best + GOOD_COST):
                return False
        self.put(p, own)  # fits, or nothing to judge it by
        return True

    def assign(
        self, t: int, free: list[int], cands: dict[int, I8], costs: dict[int, F8], final: bool
    ) -> int:
        """The free pieces' assignment to the chains that ended; the separated
        fits are joined; with ``final``, the rest begin or keep their own
        chains. Returns the number joined."""
        pcs, plan = self.pieces, self.plan
        heads = sorted({int(x) for p in free for x in cands[p].tolist()})
        heads = [x for x in heads if self.chain_end[x] < t]  # not taken this frame
        C = np.full((len(free), len(heads)), np.inf)
        col = {x: j for j, x in enumerate(heads)}
        for i, p in enumerate(free):
            for x, c in zip(cands[p].tolist(), costs[p].tolist(), strict=True):
                if x in col and math.isfinite(c):
                    C[i, col[x]] = c
        chosen: dict[int, int] = {}
        if len(heads) and np.isfinite(C).any():
            big = np.where(np.isfinite(C), C, 1e6)
            for i, j in zip(*linear_sum_assignment(big), strict=True):
                c = C[i, j]
                rivals = np.r_[np.delete(C[i], j), np.delete(C[:, j], i)]
                rival = float(rivals.min()) if len(rivals) else math.inf
                if c <= GOOD_COST and rival >= max(SEPARATION * c, c + BAD_COST / 2):
                    chosen[int(i)] = heads[int(j)]
        for i, p in enumerate(free):
            if i in chosen:
                self.put(p, chosen[i])
                plan.joined.append((t, chosen[i], int(pcs.column[p])))
        if chosen or not final:
            return len(chosen)
        for i, p in enumerate(free):
            own = self.own(p)
            plausible = [heads[j] for j in np.argsort(C[i]) if C[i, j] < BAD_COST][:3]
            if own >= 0:  # contradicted: a chain of its own
                x = self.new_chain()
                self.put(p, x)
                plan.undecidable.append((t, x, [own, *[h for h in plausible if h != own]]))
            else:
                self.put(p, int(plan.chain[p]))
                if plausible:
                    plan.undecidable.append((t, int(plan.chain[p]), plausible))
        return 0


#: A break is looked for over this long either side of a frame, ...
BREAK_S = 0.1
#: ... from this many frames to this many.
BREAK_FRAMES = (3, 12)
#: Partners a column's break is judged by, the nearest ones.
BREAK_PARTNERS = 12
#: A column's frames are searched for breaks this many at a time.
BREAK_BLOCK = 20_000
#: Breaks of two tracks this near (metres) and this close in frames are one.
SNAP_M = 0.15
SNAP_FRAMES = 2


def find_breaks(pos: F8, good: B1, frame_rate: float) -> tuple[dict[int, I8], B1]:
    """Frames where a track's distances to its steady neighbours all change at
    once while it is measured throughout: where the tracker moved it onto
    another marker without a gap (a swap). Per column, the frames (each the
    first after the break) where the cost of the ``w`` frames after it
    continuing the ``w`` before, by :func:`link_cost`'s rule over the nearest
    ``BREAK_PARTNERS``, exceeds ``GOOD_COST``; one frame a run (its peak).

    A break found is a place to decide again, not a decision: the piece it
    starts keeps its track unless the long windows of the decision contradict it.
    Also returned: the samples at a break that fit neither side (``_sharpen``),
    to be left out.
    """
    w = int(np.clip(round(BREAK_S * frame_rate), *BREAK_FRAMES))
    n_cols = good.shape[1]
    out: dict[int, I8] = {}
    found: list[tuple[float, int, int]] = []  # (peak, frame, column)
    drop = np.zeros(good.shape, bool)
    for c in range(n_cols):
        rows = np.flatnonzero(good[:, c])
        if len(rows) < 2 * w + 1:
            continue
        # Its usual neighbours, from a few hundred of its frames.
        some = rows[:: max(1, len(rows) // 200)]
        d = _distances_to(pos, good, some, c, np.arange(n_cols))
        # Unseen counts as far: a column seen with it less than half the time is none.
        typical = np.median(np.nan_to_num(d, nan=np.inf), axis=0)
        near = np.flatnonzero(np.nan_to_num(typical, nan=np.inf) <= PARTNER_MAX_M)
        if len(near) < MIN_PARTNERS:
            continue
        near = near[np.argsort(typical[near])][:BREAK_PARTNERS]
        # Its rows a block at a time (a long take's distances are never all held),
        # each block with the 2 w rows either side a break there is judged by.
        for lo in range(0, len(rows), BREAK_BLOCK):
            at = np.arange(max(0, lo - 2 * w), min(len(rows), lo + BREAK_BLOCK + 2 * w))
            d = _distances_to(pos, good, rows[at], c, near)
            frames, peaks, ghosts = _break_frames(d, rows[at], w)
            mine = (frames >= rows[lo]) & (frames <= rows[min(lo + BREAK_BLOCK, len(rows)) - 1])
            found += [(float(v), int(f), c) for f, v in zip(frames[mine], peaks[mine], strict=True)]
            drop[ghosts, c] = True
    # Two tracks that traded markers break together: the weaker of two breaks
    # within SNAP_FRAMES of each other, on tracks this near, moves to the other's frame.
    taken: list[tuple[int, int]] = []
    for _, f, c in sorted(found, reverse=True):
        for g, other in taken:
            near_then = np.linalg.norm(pos[g, c] - pos[g, other]) <= SNAP_M if good[g, c] else False
            if other != c and 0 < abs(g - f) <= SNAP_FRAMES and near_then:
                f = g
                break
        taken.append((f, c))
    for f, c in taken:
        out.setdefault(c, np.zeros(0, np.int64))
        out[c] = np.union1d(out[c], [f]).astype(np.int64)
    return out, drop


def _distances_to(pos: F8, good: B1, rows: I8, c: int, cols: I8) -> F8:
    """(len(rows), len(cols)): column ``c``'s distance to ``cols`` at ``rows``;
    NaN where either has no two-camera sample, or for ``c`` itself."""
    d = np.linalg.norm(pos[rows][:, cols] - pos[rows, c][:, None, :], axis=-1)
    d[~good[rows][:, cols]] = np.nan
    d[:, cols == c] = np.nan
    return np.asarray(d)


def _break_frames(d: F8, rows: I8, w: int) -> tuple[I8, F8, I8]:
    """The frames of ``rows`` (consecutive runs) where the partners' distances
    ``d`` (len(rows), Q) in the ``w`` rows after differ from the ``w`` before,
    the peak of each, and the frames of samples at a break that fit neither side."""
    n = len(rows)
    # Means and spreads of every window of w rows (running sums: the medians of
    # _sharpen, robust and slower, only where a break is found).
    ok = np.isfinite(d)
    v = np.where(ok, d, 0.0)
    zero = np.zeros((1, d.shape[1]))
    c0, c1, c2 = (np.concatenate([zero, np.cumsum(x, axis=0)]) for x in (ok, v, v * v))
    with np.errstate(all="ignore"):
        k = c0[w:] - c0[:-w]  # (n - w + 1, Q): window rows i .. i + w - 1
        mean = (c1[w:] - c1[:-w]) / k
        sd = np.sqrt(np.maximum((c2[w:] - c2[:-w]) / k - mean**2, 0.0) * k / np.maximum(k - 1, 1))
        mean[k < w - 1] = np.nan  # windows missing more than a sample
    i = np.arange(w, n - w + 1)  # a break before row i: before = i - w .. i - 1, after = i ..
    m0, s0, m1, s1 = mean[i - w], sd[i - w], mean[i], sd[i]
    # The windows must be runs of consecutive frames.
    run = (rows[i + w - 1] - rows[i - w]) == 2 * w - 1
    steady = partners(m0, s0) & rigid(m1, s1)
    steady &= np.isfinite(m0) & np.isfinite(m1)
    scale = np.sqrt(s0**2 + s1**2 + (NOISE_M + RIGID_SHARE * np.nan_to_num(m0)) ** 2)
    z = np.where(steady, np.abs(m1 - m0) / scale, np.nan)
    n_steady = steady.sum(axis=1)
    take = np.minimum(np.maximum(MIN_PARTNERS, (3 * n_steady + 3) // 4), z.shape[1])

    def trimmed_mean(v: F8) -> F8:  # of the best three quarters, as link_cost
        cum = np.cumsum(np.nan_to_num(np.sort(v, axis=1)), axis=1)  # NaN sort last
        return np.asarray(cum[np.arange(len(v)), take - 1] / take)

    ok = (n_steady >= MIN_PARTNERS) & run
    score = np.where(ok, trimmed_mean(np.minimum(z, Z_CAP) ** 2), 0.0)
    hit = score > GOOD_COST  # a place to decide again: the decision is stricter
    if not hit.any():
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    # One frame a run of hits: its peak, by the votes uncapped (capped ones tie
    # either side of the frame where both windows are pure).
    peak = trimmed_mean(z**2)
    idx = np.flatnonzero(hit)
    groups = np.split(idx, np.flatnonzero(np.diff(idx) > w) + 1)
    best = [int(i[g[np.argmax(peak[g])]]) for g in groups]
    cuts, ghosts = zip(*(_sharpen(d, rows, b, w) for b in best), strict=True)
    return (
        np.asarray(rows[list(cuts)], np.int64),
        np.asarray(peak[np.asarray(best) - w]),
        np.concatenate([rows[g] for g in ghosts]).astype(np.int64),
    )


def _sharpen(d: F8, rows: I8, b: int, w: int) -> tuple[int, I8]:
    """A break found before row ``b``, placed exactly: each row near it is
    judged by the partners' distances away from it on either side (``w`` rows
    beyond the ``w`` either side, where the run has them); the break goes
    before the first row of the after side that follows the last of the before
    side, and the rows between, that fit neither (a merged blob's midpoint, a
    ghost for a frame or two), are returned to be left out."""
    n = len(rows)
    lo0, lo1 = (b - 2 * w, b - w) if b - 2 * w >= 0 else (max(0, b - w), b)
    hi0, hi1 = (b + w, b + 2 * w) if b + 2 * w <= n else (b, min(n, b + w))
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m0, m1 = np.nanmedian(d[lo0:lo1], axis=0), np.nanmedian(d[hi0:hi1], axis=0)
        s0 = 1.4826 * np.nanmedian(np.abs(d[lo0:lo1] - m0), axis=0)
        s1 = 1.4826 * np.nanmedian(np.abs(d[hi0:hi1] - m1), axis=0)
        steady = rigid(m0, s0) & rigid(m1, s1)
        steady &= np.abs(m1 - m0) > 3 * (NOISE_M + RIGID_SHARE * m0)  # partners that tell
        if int(steady.sum()) < MIN_PARTNERS:
            return b, np.zeros(0, np.int64)
        near = np.arange(max(0, b - w), min(n, b + w))
        tol = NOISE_M + RIGID_SHARE * m0[steady]
        e0 = np.nanmedian(np.abs(d[near][:, steady] - m0[steady]) / (tol + s0[steady]), axis=1)
        e1 = np.nanmedian(np.abs(d[near][:, steady] - m1[steady]) / (tol + s1[steady]), axis=1)
    side = np.where((e0 < 3) & (e0 < e1), 0, np.where((e1 < 3) & (e1 < e0), 1, -1))
    before = np.flatnonzero(side == 0)
    last0 = int(before[-1]) if len(before) else -1
    after = np.flatnonzero((side == 1) & (np.arange(len(near)) > last0))
    if not len(after):
        return b, np.zeros(0, np.int64)
    first1 = int(after[0])
    return int(near[first1]), np.asarray(near[last0 + 1 : first1], np.int64)


def plan_rejoins(
    pos: F8, good: B1, present: B1, frame_rate: float, reach_s: float, confirm: tuple[B1, int, int]
) -> RejoinPlan:
    """The chains of the take's pieces (see the module).

    ``pos`` (F, M, 3) the tracks' samples; ``good`` where they are measured by
    two cameras or more; ``present`` where they have any sample; ``reach_s``:
    how long a chain may be away and still be continued; ``confirm``: where
    three cameras or more measured the samples, and the two-camera samples a
    chain needs in all (``confirm_frames``, ``confirm_two_frames`` where
    never three): a contradicted return is a track of its own only when it
    has them, as a new track must, and is dropped otherwise.
    """
    cuts, drop = find_breaks(pos, good, frame_rate)
    good, present = good & ~drop, present & ~drop
    pieces = Pieces.of(good, present, cuts)
    w = int(np.clip(round(WINDOW_S * frame_rate), *WINDOW_FRAMES))
    reach = max(1, int(round(reach_s * frame_rate)))
    planner = _Planner(pos, good, pieces, w, reach, float(frame_rate))
    order = np.argsort(pieces.first, kind="stable")
    firsts = pieces.first[order]
    bounds = np.flatnonzero(np.diff(firsts)) + 1
    for group in np.split(order, bounds):
        if len(group):
            planner.frame(int(pieces.first[group[0]]), group)
    plan = planner.plan
    # The samples that fit neither side of a break go only where the identity
    # changed there: at a break that kept its track they are its marker's.
    moved = (pieces.prev >= 0) & (plan.chain != plan.chain[np.maximum(pieces.prev, 0)])
    left_out = np.zeros_like(drop)
    for q in np.flatnonzero(moved).tolist():
        c, start = int(pieces.column[q]), int(pieces.first[q])
        near = slice(max(0, start - 2 * SNAP_FRAMES - BREAK_FRAMES[1]), start + BREAK_FRAMES[1])
        left_out[near, c] = drop[near, c]
    plan.left_out = left_out
    wide, n_confirm, n_confirm_two = confirm
    for x in range(good.shape[1], plan.n_chains):
        mine = np.flatnonzero(plan.chain == x)
        spans = [(slice(pieces.first[q], pieces.last[q] + 1), pieces.column[q]) for q in mine]
        n = sum(int(good[rows, c].sum()) for rows, c in spans)
        three = any(wide[rows, c].any() for rows, c in spans)
        if n < (n_confirm if three else n_confirm_two):
            plan.chain[mine] = -1
            frame, source = next((t, c[0]) for t, y, c in plan.undecidable if y == x)
            plan.dropped.append((frame, source, n))
            plan.undecidable = [u for u in plan.undecidable if u[1] != x]
    return plan


def apply_plan(plan: RejoinPlan, columns: list[NDArray[Any]]) -> None:
    """The (F, M, ...) arrays of ``columns`` re-arranged to one column per
    non-empty chain, in chain order, the dropped pieces and the samples left
    out missing (NaN or 0). In place of the list's items, one at a time: with
    no other reference to them, a long take's table is held once and one of
    its arrays twice."""
    pcs = plan.pieces
    used = np.unique(plan.chain[plan.chain >= 0])
    out_col = np.full(plan.n_chains, -1, np.int64)
    out_col[used] = np.arange(len(used))
    kept = np.flatnonzero(plan.chain >= 0).tolist()
    for i in range(len(columns)):
        a = columns[i]
        fill = np.nan if np.issubdtype(a.dtype, np.floating) else 0
        b = np.full((a.shape[0], len(used), *a.shape[2:]), fill, a.dtype)
        for p in kept:
            lo, hi, c = int(pcs.lo[p]), int(pcs.hi[p]), int(pcs.column[p])
            segment = a[lo:hi, c]
            if plan.left_out is not None and plan.left_out[lo:hi, c].any():
                segment = segment.copy()
                segment[plan.left_out[lo:hi, c]] = fill
            b[lo:hi, out_col[plan.chain[p]]] = segment
        del a
        columns[i] = b  # the old array goes here, unless held elsewhere
