"""Labelling: names for tracked markers, from a marker set and a learned subject model.

The tracker (:mod:`opticap.tracking.track`) gives anonymous tracks that break at long
occlusions; this module names them. Three steps, all on MEASURED samples only
(never on the tracker's coasted predictions):

1. **Initialisation** (:func:`initialise`), without any labelled data. In a
   few frames of the first stretch of the take where most markers are seen,
   the marker set's reference pose is fitted to the tracked points: every up
   axis (or the one given) and 24 headings are tried, each refined by
   alternating an optimal assignment (``linear_sum_assignment``, with a
   distance cap so that extra points and hidden markers cost a constant) and
   a similarity fit (Umeyama: rotation, translation, one scale; proper
   rotations only, so a mirrored body does not fit its labels), then the fit
   is made articulated: every segment of three or more assigned markers is
   posed on its own and the assignment redone. A segment whose reference
   markers lie near a line (a shank's knee, wand and ankle) is posed with
   points along the body's left-right axis added, so that its flexion is free
   but its twist stays near the body's (its markers alone fit a medial ankle
   marker as well as the lateral one), and each of its markers may move to a
   nearby free point that fits the segment clearly better; a two-marker
   segment (a foot's ankle and toe) follows the body's orientation from the
   marker it shares. The distances from each track
   to each posed reference marker, averaged over the fitted frames, are
   assigned once more, globally, with the option of leaving a track
   unlabelled. Finally the labels are polished by exchanging pairs of names
   whenever that makes the intra-segment distances more constant over the
   window (against measurement noise for a rigid segment, a looser floor for
   a near-rigid one).

2. A **subject model** (:class:`SubjectModel`, :func:`learn_model`): the mean
   and spread of the distance between every two markers of a segment, and of
   any other two markers whose distance barely changes, learned from the
   initialised tracks over the first seconds (or from a static trial), as
   Qualisys AIM learns its model. Saved beside the take as TOML.

3. **Labelling through the take** (:func:`label`): names follow tracks. A
   labelled track whose distances to its labelled neighbours break the model
   for a while is split there (so a swap the tracker made is cut out instead
   of carried), and every unlabelled track or piece, in turn, is named from its
   distances to the labelled neighbours that are seen with it, among the names
   that are free while it is seen. A name is given only when it fits the model
   and clearly better than any other free name, and never to a piece that
   sits on a marker another piece already holds (the tracker's second track on
   one marker); otherwise the track stays unlabelled and is reported with the
   reason. Never forced.

The result is a :class:`~opticap.model.trajectories.Trajectories` with one column per
marker of the set (in the set's order, ``labelled`` True) followed by the
tracks that stayed unlabelled (their track ids, ``labelled`` False), and
``metadata["labelling"]``: the marker set, the initial fit, every named piece
(track, frames, how it was named, its cost and margin), every split, every
unlabelled track and why, and per marker the share of its measured samples
that agree with the model (``confidence``).
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import tomllib
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from opticap.errors import OpticapError
from opticap.fileio import write_text
from opticap.labelling.rigid import kabsch, learn_shape
from opticap.model.geometry import rotation_about, rotation_between
from opticap.model.markerset import MarkerSet
from opticap.model.trajectories import Status, Trajectories

__all__ = [
    "InitialFit",
    "LabelSettings",
    "LabellingError",
    "SubjectModel",
    "initialise",
    "label",
    "learn_model",
]

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Version of the subject-model TOML layout.
SUBJECT_MODEL_VERSION = 1


class LabellingError(OpticapError):
    """Labelling that cannot start: no frames where the marker set is seen, a bad model file."""


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class LabelSettings:
    """How tracks are named.

    Attributes
    ----------
    up : (3,) float or None, default None
        World up direction; None tries the six axis directions (the body's
        up is then found by the fit).
    init_window_s : float, default 2.0
        Length of the stretch of the take the initial fit uses: the first
        stretch in which the most markers are measured.
    init_frames : int, default 10
        Frames of that stretch that are fitted (evenly spread).
    headings : int, default 24
        Headings tried about the up axis in each fitted frame.
    fit_cap_m : float, default 0.15
        Assignment cap of the reference fit: a reference marker farther than
        this from every point counts as unseen.
    unlabelled_cost_m : float, default 0.08
        Mean distance above which a track is left unlabelled by the initial fit
        (half as much again for a marker of a segment too small to be posed on
        its own, such as a foot's toe marker: its place follows the body's
        orientation, not the joint's angle).
    model_s : float, default 3.0
        Seconds from the start of the initial labels over which the subject
        model is learned.
    model_max_std_m : float, default 0.012
        Pairs of markers of two segments joined by a joint join the model when
        their distance varies less than this.
    model_max_distance_m : float, default 0.6
        ... and when they are closer than this.
    std_floor_m : float, default 0.003
        Smallest spread the model uses (measurement noise).
    std_scale : float, default 1.5
        Spreads are multiplied by this (a learned spread is an estimate from
        a few seconds).
    reference_pairs_m : float, default 0.5
        Two markers of one segment closer than this in the (scaled) reference
        pose that the model has not learned together are judged by their
        reference distance ...
    reference_std : float, default 0.15
        ... with a spread of this share of it plus 1.5 cm.
    split_gap_frames : int, default 1
        A track that is not measured for more than this many frames is named
        again where it reappears (from its neighbours), as a new piece.
    relabel_frames : int, default 30
        Measured frames at the start of an unlabelled track that name it.
    min_evidence : int, default 4
        Fewest (frame, neighbour) distances a name must be judged on.
    accept_z : float, default 3.0
        RMS normalised distance error a name must stay under.
    margin : float, default 4.0
        Mean squared normalised error by which the best name must beat the
        second best.
    split_z : float, default 6.0
        Median normalised distance error to the neighbours above which a
        labelled track's sample is inconsistent ...
    split_frames : int, default 5
        ... and this many inconsistent measured samples in a row split the track.
    z_cap : float, default 10.0
        Normalised errors are capped at this (one bad neighbour does not
        dominate).
    """

    up: tuple[float, float, float] | None = None
    init_window_s: float = 2.0
    init_frames: int = 10
    headings: int = 24
    fit_cap_m: float = 0.15
    unlabelled_cost_m: float = 0.08
    model_s: float = 3.0
    model_max_std_m: float = 0.012
    model_max_distance_m: float = 0.6
    std_floor_m: float = 0.003
    std_scale: float = 1.5
    reference_pairs_m: float = 0.5
    reference_std: float = 0.15
    split_gap_frames: int = 1
    relabel_frames: int = 30
    min_evidence: int = 4
    accept_z: float = 3.0
    margin: float = 4.0
    split_z: float = 6.0
    split_frames: int = 5
    z_cap: float = 10.0

    def __post_init__(self) -> None:
        positive = {
            "init_window_s": self.init_window_s,
            "fit_cap_m": self.fit_cap_m,
            "unlabelled_cost_m": self.unlabelled_cost_m,
            "model_s": self.model_s,
            "model_max_std_m": self.model_max_std_m,
            "model_max_distance_m": self.model_max_distance_m,
            "std_floor_m": self.std_floor_m,
            "std_scale": self.std_scale,
            "accept_z": self.accept_z,
            "split_z": self.split_z,
            "z_cap": self.z_cap,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a number > 0, got {value}")
        if self.margin < 0:
            raise ValueError(f"margin: expected >= 0, got {self.margin}")
        for name, count in {
            "init_frames": self.init_frames,
            "headings": self.headings,
            "relabel_frames": self.relabel_frames,
            "min_evidence": self.min_evidence,
            "split_frames": self.split_frames,
            "split_gap_frames": self.split_gap_frames,
        }.items():
            if count < 1:
                raise ValueError(f"{name}: expected >= 1, got {count}")
        if self.up is not None:
            up = np.asarray(self.up, dtype=np.float64)
            if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
                raise ValueError(f"up: expected a non-zero 3-vector, got {self.up}")


# --------------------------------------------------------------------------- geometry


def _similarity(
    source: FloatArray, target: FloatArray, scale_range: tuple[float, float]
) -> tuple[FloatArray, FloatArray, float]:
    """Umeyama: R, t, s with target ~ s R source + t; proper rotation; scale clipped."""
    mu_s = source.mean(axis=0)
    mu_t = target.mean(axis=0)
    a = source - mu_s
    b = target - mu_t
    h = b.T @ a / len(source)
    u, sv, vt = np.linalg.svd(h)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rotation = u @ np.diag(d) @ vt
    var_s = float((a**2).sum() / len(source))
    scale = float((sv * d).sum() / var_s) if var_s > 0 else 1.0
    scale = float(np.clip(scale, *scale_range))
    translation = mu_t - scale * rotation @ mu_s
    return rotation, translation, scale


def _capped_assignment(
    points: FloatArray, predicted: FloatArray, cap: float
) -> tuple[IntArray, IntArray, float]:
    """Assign points to predicted markers; pairs beyond ``cap`` are not pairs.

    Returns point rows, marker columns (pairs within the cap) and the cost:
    sum over markers of the matched distance, ``cap`` for an unmatched one.
    """
    d = np.linalg.norm(points[:, None, :] - predicted[None, :, :], axis=-1)
    capped = np.minimum(d, cap)
    rows, cols = linear_sum_assignment(capped)
    keep = d[rows, cols] < cap
    cost = float(capped[rows, cols].sum() + cap * (predicted.shape[0] - len(rows)))
    return rows[keep], cols[keep], cost


def _segment_pose(
    source: FloatArray,
    target: FloatArray,
    scale: float,
    left: FloatArray | None,
    reach_m: float = 0.3,
    weight: int = 3,
) -> tuple[FloatArray, FloatArray]:
    """R, t with target ~ scale R source + t, the body's left-right axis kept.

    ``source`` is in the body frame (y to the subject's left); ``left`` is
    that axis in the world. Pairs of points ``reach_m`` either side of both
    centroids along those axes (``weight`` pairs) join the fit: a turn about
    the left-right axis (a joint's flexion) leaves them in place, any other
    turn moves them, so a segment whose markers alone leave its twist or
    tilt open (a shank's near-collinear three) is held near the body's.
    ``left`` None: no such points (the markers alone).
    """
    if left is None:
        r, t, _ = _similarity(source, target, (scale, scale))
        return r, t
    axis = np.array([0.0, 1.0, 0.0])
    c_s = source.mean(axis=0)
    c_t = target.mean(axis=0)
    pad_s = np.tile(np.stack([c_s + reach_m * axis, c_s - reach_m * axis]), (weight, 1))
    step = scale * reach_m * left
    pad_t = np.tile(np.stack([c_t + step, c_t - step]), (weight, 1))
    r, t, _ = _similarity(
        np.concatenate([source, pad_s]), np.concatenate([target, pad_t]), (scale, scale)
    )
    return r, t


@dataclass(frozen=True, eq=False)
class _FramePose:
    predicted: FloatArray  # (M, 3) reference markers posed in the world
    cost: float
    scale: float
    rotation: FloatArray  # (3, 3) the whole body's


class _Fitter:
    """Fits a marker set's reference pose to one frame's points."""

    def __init__(self, markerset: MarkerSet, settings: LabelSettings) -> None:
        self.reference = np.asarray(markerset.reference_m, dtype=np.float64)
        self.settings = settings
        members = {
            s.name: np.asarray([markerset.index(m) for m in s.markers], dtype=np.intp)
            for s in markerset.segments
        }
        self.segments = [idx for idx in members.values() if len(idx) >= 3]
        # Segments whose markers lie near a line leave their twist to the body.
        self.slender = []
        for idx in self.segments:
            sv = np.linalg.svd(
                self.reference[idx] - self.reference[idx].mean(axis=0), compute_uv=False
            )
            self.slender.append(bool(sv[1] < 0.4 * sv[0]))
        # Segments too small to pose on their own, each with a marker it shares
        # with a larger segment (a foot's ankle marker on the shank).
        posed = set().union(*(set(idx.tolist()) for idx in self.segments))
        self.small = []
        for idx in members.values():
            anchors = [int(i) for i in idx if int(i) in posed]
            if len(idx) < 3 and anchors:
                self.small.append((anchors[0], idx[idx != anchors[0]]))
        # Kinematic chains, parents first: (parent markers, child markers).
        self.chains = [(members[j.parent], members[j.child]) for j in markerset.joints]
        if settings.up is not None:
            up = np.asarray(settings.up, dtype=np.float64)
            self.ups = [up / np.linalg.norm(up)]
        else:
            self.ups = [s * e for e in np.eye(3) for s in (1.0, -1.0)]
        ref = self.reference
        self.centre = ref.mean(axis=0)
        self.height = float(np.ptp(ref[:, 2])) or 1.0

    def _refine(
        self,
        points: FloatArray,
        rotation: FloatArray,
        translation: FloatArray,
        scale: float,
        iterations: int,
    ) -> tuple[FloatArray, FloatArray, float, float, IntArray, IntArray]:
        cap = self.settings.fit_cap_m
        ref = self.reference
        rows = cols = np.zeros(0, dtype=np.intp)
        cost = math.inf
        for _ in range(iterations):
            predicted = scale * ref @ rotation.T + translation
            rows, cols, cost = _capped_assignment(points, predicted, cap)
            if len(rows) < 4:
                break
            rotation, translation, scale = _similarity(ref[cols], points[rows], (0.75, 1.35))
        predicted = scale * ref @ rotation.T + translation
        rows, cols, cost = _capped_assignment(points, predicted, cap)
        return rotation, translation, scale, cost, rows, cols

    def fit(self, points: FloatArray) -> _FramePose:
        """The best articulated pose of the reference on ``points`` (n, 3)."""
        ref = self.reference
        best: tuple[float, FloatArray, FloatArray, float] | None = None
        centroid = points.mean(axis=0)
        for up in self.ups:
            to_up = rotation_between(np.array([0.0, 0.0, 1.0]), up)
            extent = float(np.ptp(points @ up))
            scale0 = float(np.clip(extent / self.height, 0.75, 1.35))
            for h in range(self.settings.headings):
                rotation = rotation_about(up, 2 * math.pi * h / self.settings.headings) @ to_up
                translation = centroid - scale0 * rotation @ self.centre
                r, t, s, cost, _, _ = self._refine(points, rotation, translation, scale0, 4)
                if best is None or cost < best[0]:
                    best = (cost, r, t, s)
        assert best is not None
        _, rotation, translation, scale = best
        rotation, translation, scale, cost, rows, cols = self._refine(
            points, rotation, translation, scale, 10
        )
        predicted = scale * ref @ rotation.T + translation
        # Articulated: each segment of >= 3 assigned markers posed on its own,
        # turning freely about the body's left-right axis (flexion) and held
        # near the body's orientation otherwise; a smaller segment keeps the
        # body's orientation about the marker it shares.
        left = rotation[:, 1]
        for _ in range(3):
            marker_row = np.full(len(ref), -1, dtype=np.intp)
            marker_row[cols] = rows
            updated = predicted.copy()
            for seg, slender in zip(self.segments, self.slender, strict=True):
                if (marker_row[seg] >= 0).sum() < 3:
                    continue
                r, t = self._settle_segment(
                    seg, points, predicted, marker_row, scale, left if slender else None
                )
                updated[seg] = scale * ref[seg] @ r.T + t
            for anchor, others in self.small:
                at = points[marker_row[anchor]] if marker_row[anchor] >= 0 else updated[anchor]
                updated[others] = at + scale * (ref[others] - ref[anchor]) @ rotation.T
            predicted = updated
            rows, cols, cost = _capped_assignment(points, predicted, self.settings.fit_cap_m)
        predicted, rows, cols = self._complete_chains(
            points, predicted, rows, cols, scale, rotation
        )
        cap = self.settings.fit_cap_m
        d = np.linalg.norm(points[rows] - predicted[cols], axis=1)
        cost = float(np.minimum(d, cap).sum() + cap * (len(ref) - len(rows)))
        return _FramePose(predicted=predicted, cost=cost, scale=scale, rotation=rotation)

    def _settle_segment(
        self,
        seg: IntArray,
        points: FloatArray,
        predicted: FloatArray,
        marker_row: IntArray,
        scale: float,
        left: FloatArray | None,
        n_candidates: int = 3,
        tolerance_m: float = 0.03,
    ) -> tuple[FloatArray, FloatArray]:
        """Pose one segment, its markers' points settled one at a time.

        ``marker_row`` (M,) is updated in place. Each marker in turn may take
        one of the ``n_candidates`` free points nearest its predicted place
        (within the fit's cap) when that cuts the segment's residual by 30 %
        or more (a marker left unseen counts as a residual of
        ``tolerance_m``); two passes. A point another segment holds stays with
        it. ``left`` (the body's left-right axis) holds a slender segment's
        twist (:func:`_segment_pose`); None poses it by its markers alone.
        """
        ref = self.reference
        cap = self.settings.fit_cap_m

        def cost(rows: IntArray) -> tuple[float, FloatArray, FloatArray]:
            seen = rows >= 0
            r, t = _segment_pose(ref[seg[seen]], points[rows[seen]], scale, left)
            res = scale * ref[seg[seen]] @ r.T + t - points[rows[seen]]
            total = float((res**2).sum()) + tolerance_m**2 * float((~seen).sum())
            return total, r, t

        rows = marker_row[seg].copy()
        held = np.zeros(len(points), dtype=bool)
        held[marker_row[marker_row >= 0]] = True
        held[rows[rows >= 0]] = False
        best = cost(rows)
        for _ in range(2):
            changed = False
            for i, m in enumerate(seg.tolist()):
                d = np.linalg.norm(points - predicted[m], axis=1)
                near = np.flatnonzero(~held & (d < cap))
                near = near[np.argsort(d[near])][:n_candidates]
                for option in near.tolist():
                    if option == rows[i] or option in rows:
                        continue
                    trial = rows.copy()
                    trial[i] = option
                    c = cost(trial)
                    if c[0] < 0.7 * best[0]:
                        rows, best, changed = trial, c, True
            if not changed:
                break
        marker_row[seg] = rows
        return best[1], best[2]

    def _complete_chains(
        self,
        points: FloatArray,
        predicted: FloatArray,
        rows: IntArray,
        cols: IntArray,
        scale: float,
        body: FloatArray,
        tolerance_m: float = 0.03,
        n_candidates: int = 7,
        max_turn_deg: float = 110.0,
    ) -> tuple[FloatArray, IntArray, IntArray]:
        """Settle the markers of segments the fit left incomplete, along the chains.

        For each joint, parents first, a child segment with unassigned markers
        is posed from the parent's marker nearest to it (and the markers it
        shares with the parent): every way of giving its other markers the
        points they had or the free points nearby (or leaving them unseen) is
        fitted rigidly (proper rotation, the fit's scale), and the best one is
        kept when its RMS
        residual is under ``tolerance_m``. A missing marker costs as much as a
        residual of ``tolerance_m``. A segment turned more than ``max_turn_deg``
        from the body's fitted orientation is not a candidate: markers of a
        nearly flat segment (a forearm's, in the plane of the arm) fit their
        mirror image by half a turn about the segment, which no joint allows.
        """
        min_cos = math.cos(math.radians(max_turn_deg))
        ref = self.reference
        assigned = np.full(len(ref), -1, dtype=np.intp)
        assigned[cols] = rows
        used = np.zeros(len(points), dtype=bool)
        used[rows] = True
        predicted = predicted.copy()
        for parent, child in self.chains:
            if (assigned[child] >= 0).all():
                continue
            # Markers shared with the parent stay; the others are settled again
            # (the points they were given, free points nearby, or unseen).
            shared = child[np.isin(child, parent) & (assigned[child] >= 0)]
            missing = child[~np.isin(child, shared)]
            if len(missing) > 4:
                missing = missing[assigned[missing] < 0]
            have = shared if len(missing) <= 4 else child[assigned[child] >= 0]
            given = assigned[missing]
            given = given[given >= 0]
            used[given] = False
            pool = parent[assigned[parent] >= 0]
            pool = pool[~np.isin(pool, child)]
            if pool.size:
                centre = ref[child].mean(axis=0)
                anchor = pool[np.argmin(np.linalg.norm(ref[pool] - centre, axis=1))]
                fixed = np.concatenate([have, [anchor]])
            else:
                fixed = have
            if not fixed.size:
                used[given] = True
                continue
            reach = (
                1.3
                * scale
                * float(np.linalg.norm(ref[missing][:, None] - ref[fixed][None], axis=-1).max())
            )
            fixed_points = points[assigned[fixed]]
            dist = np.linalg.norm(points[:, None] - fixed_points[None], axis=-1).min(axis=1)
            near = np.flatnonzero(~used & (dist < reach + 0.05))
            limit = n_candidates if len(missing) <= 3 else 5
            near = near[np.argsort(dist[near])][:limit]
            near = np.unique(np.concatenate([given, near]))
            if not near.size:
                continue
            best: tuple[float, list[int], list[int], FloatArray, FloatArray] | None = None
            for choice in itertools.product(range(-1, len(near)), repeat=len(missing)):
                picked = [c for c in choice if c >= 0]
                if not picked or len(set(picked)) < len(picked):
                    continue
                chosen = [int(missing[i]) for i, c in enumerate(choice) if c >= 0]
                markers = np.concatenate([fixed, chosen])
                if len(markers) < 3:
                    continue
                obs = np.concatenate([fixed_points, points[near[picked]]])
                r, t, _ = _similarity(ref[markers], obs, (scale, scale))
                if (np.trace(body.T @ r) - 1) / 2 < min_cos:
                    continue
                res = scale * ref[markers] @ r.T + t - obs
                cost = float((res**2).sum()) + tolerance_m**2 * (len(missing) - len(chosen))
                if best is None or cost < best[0]:
                    best = (cost, chosen, [int(near[c]) for c in picked], r, t)
            if best is None:
                used[given] = True
                continue
            cost, chosen, picked_rows, r, t = best
            if cost > tolerance_m**2 * (len(fixed) + len(missing)):
                used[given] = True
                continue
            assigned[missing] = -1
            assigned[chosen] = picked_rows
            used[picked_rows] = True
            predicted[child] = scale * ref[child] @ r.T + t
        cols = np.flatnonzero(assigned >= 0)
        return predicted, assigned[cols], cols


# --------------------------------------------------------------------------- measured samples


def _measured(traj: Trajectories) -> FloatArray:
    """(F, K, 3) positions of MEASURED samples, NaN elsewhere."""
    return np.where((traj.status == Status.MEASURED)[..., None], traj.positions, np.nan)


def _window(seen: NDArray[np.bool_], frames: int) -> tuple[int, int]:
    """The first window of ``frames`` rows where the mean count of seen tracks is highest
    (within 5 % of the best)."""
    counts = seen.sum(axis=1).astype(np.float64)
    n = len(counts)
    frames = max(1, min(frames, n))
    csum = np.concatenate([[0.0], np.cumsum(counts)])
    means = (csum[frames:] - csum[:-frames]) / frames
    target = 0.95 * means.max()
    start = int(np.flatnonzero(means >= target)[0])
    return start, start + frames


# --------------------------------------------------------------------------- initialisation


@dataclass(frozen=True, eq=False)
class InitialFit:
    """What :func:`initialise` found.

    Attributes
    ----------
    names : dict of str to str
        Track id to marker name, for the tracks it named.
    frames : tuple of int
        Take frames that were fitted.
    cost_m : dict of str to float
        Per named track, its mean distance to its posed reference marker.
    fit_rms_m : float
        RMS distance of the named tracks to their posed reference markers.
    unlabelled : tuple of str
        Tracks seen in the window that got no name.
    scale : float
        Size of the subject against the reference pose (median over the frames).
    """

    names: dict[str, str]
    frames: tuple[int, ...]
    cost_m: dict[str, float]
    fit_rms_m: float
    unlabelled: tuple[str, ...]
    scale: float = 1.0


def _rigidity_polish(
    names_of: NDArray[np.intp],
    x: FloatArray,
    pairs: IntArray,
    floors: FloatArray,
    fit: FloatArray,
    max_passes: int = 5,
) -> NDArray[np.intp]:
    """Exchange names between tracks while that makes segment distances more constant.

    ``names_of`` (K,) marker index per track, -1 unlabelled; ``x`` (W, K, 3)
    measured positions over the window; ``pairs`` (P, 2) marker-index pairs in
    a common segment, with ``floors`` (P,) the spread each may have as a
    matter of course (measurement noise for a rigid segment's pair, more for a
    near-rigid one's); ``fit`` (K, M) each track's mean distance to each posed
    reference marker. The objective is, over every segment pair whose two
    names are held, the variance of the distance over the window against the
    pair's floor. Two named
    tracks may exchange names, or an unnamed track seen in the window may take
    a track's name (which leaves that one unnamed); either must halve the
    objective's terms it changes and cost the reference fit less than 5 cm.
    """
    names_of = names_of.copy()
    n_markers = int(pairs.max()) + 1 if len(pairs) else 0
    if not len(pairs):
        return names_of
    # Only named tracks and tracks seen in the window take part in an exchange:
    # work on those columns alone (a long fragmented take has hundreds of others).
    window_seen = np.isfinite(x[..., 0]).sum(axis=0) >= 5
    involved = np.flatnonzero((names_of >= 0) | window_seen)
    if involved.size < len(names_of):
        polished = names_of.copy()
        polished[involved] = _rigidity_polish(
            names_of[involved], x[:, involved], pairs, floors, fit[involved], max_passes
        )
        return polished
    partners: list[list[tuple[int, float]]] = [[] for _ in range(n_markers)]
    for (a, b), floor in zip(pairs.tolist(), floors.tolist(), strict=True):
        partners[a].append((b, floor))
        partners[b].append((a, floor))
    k_count = x.shape[1]
    # Distance series between every two tracks, and their spread.
    d = np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=-1)  # (W, K, K)
    with np.errstate(invalid="ignore"), _quiet():
        both = np.isfinite(d).sum(axis=0)
        spread = np.where(both >= 5, np.nanstd(d, axis=0), 0.05)
    spread = np.nan_to_num(spread, nan=0.05)

    def track_of() -> NDArray[np.intp]:
        t = np.full(n_markers, -1, dtype=np.intp)
        held = names_of >= 0
        t[names_of[held]] = np.flatnonzero(held)
        return t

    def local(marker: int, track: int, holder: NDArray[np.intp]) -> float:
        total = 0.0
        for p, floor in partners[marker]:
            other = holder[p]
            if other >= 0 and other != track:
                total += max(float(spread[track, other]), floor) ** 2 / floor**2
        return total

    for _ in range(max_passes):
        changed = False
        for i in range(k_count):
            for j in range(k_count):
                a, b = int(names_of[i]), int(names_of[j])
                if i == j or a < 0 or (b >= 0 and j < i) or (b < 0 and not window_seen[j]):
                    continue
                holder = track_of()
                if b >= 0:
                    # Two named tracks exchange names.
                    before = local(a, i, holder) + local(b, j, holder)
                    holder[a], holder[b] = j, i
                    after = local(a, j, holder) + local(b, i, holder)
                    worse_fit = fit[i, b] + fit[j, a] - fit[i, a] - fit[j, b]
                else:
                    # An unnamed track takes the name.
                    before = local(a, i, holder)
                    holder[a] = j
                    after = local(a, j, holder)
                    worse_fit = fit[j, a] - fit[i, a]
                if after < 0.5 * before and worse_fit < 0.05:
                    logger.debug("polish: track %d takes name %d from track %d", j, a, i)
                    names_of[i], names_of[j] = b, a
                    changed = True
        if not changed:
            break
    return names_of


def initialise(
    traj: Trajectories, markerset: MarkerSet, settings: LabelSettings | None = None
) -> InitialFit:
    """Name tracks from the marker set's reference pose alone (no labelled data).

    Parameters
    ----------
    traj : Trajectories
        Unlabelled tracks (:func:`opticap.tracking.track.track_take`).
    markerset : MarkerSet
    settings : LabelSettings, optional

    Returns
    -------
    InitialFit

    Raises
    ------
    LabellingError
        When no frame sees at least four tracks.
    """
    settings = settings or LabelSettings()
    x = _measured(traj)
    seen = np.isfinite(x[..., 0])
    n_markers = len(markerset.markers)
    w0, w1 = _window(seen, round(settings.init_window_s * traj.frame_rate))
    counts = seen[w0:w1].sum(axis=1)
    if counts.size == 0 or counts.max() < 4:
        raise LabellingError(
            f"no frame sees four tracks or more; the marker set {markerset.name!r} cannot be fitted"
        )
    # The fitted frames: evenly spread over the window, among its well-seen frames.
    good = np.flatnonzero(counts >= min(0.9 * counts.max(), 0.8 * n_markers)) + w0
    spread = np.linspace(0, len(good) - 1, min(settings.init_frames, len(good)))
    pick = np.unique(good[spread.round().astype(np.intp)])
    fitter = _Fitter(markerset, settings)
    cap = settings.fit_cap_m
    k_count = x.shape[1]
    poses = []
    for f in pick.tolist():
        cols = np.flatnonzero(seen[f])
        poses.append((fitter.fit(x[f, cols]), f, cols))
    # The frames the reference fits best (an odd pose, a jump, is left out).
    frame_costs = np.array([p.cost for p, _, _ in poses])
    keep = frame_costs <= np.median(frame_costs)
    kept = [pk for pk, k in zip(poses, keep, strict=True) if k]
    pick = pick[keep]

    def mean_distance(
        n: int, posed_in: Callable[[_FramePose, int], FloatArray | None]
    ) -> FloatArray:
        """(K, n): each track's mean distance to the n points ``posed_in(pose, frame)``
        gives, over the kept frames it is seen in (a track that ends or starts inside
        the window is judged where it is); tracks seen in fewer than 2 get ``cap``."""
        total = np.zeros((k_count, n))
        count = np.zeros(k_count)
        for pose, f, cols in kept:
            posed = posed_in(pose, f)
            if posed is None:
                continue
            total[cols] += np.minimum(
                np.linalg.norm(x[f, cols, None, :] - posed[None], axis=-1), cap
            )
            count[cols] += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count[:, None] >= min(2, len(pick)), total / count[:, None], cap)

    # Each track's mean distance to each posed reference marker.
    mean = mean_distance(n_markers, lambda pose, _: pose.predicted)
    # Globally: tracks to names, or to "unlabelled" at a fixed cost.
    # Each name's allowance: how far a track may be and still take it.
    allowance = np.full(n_markers, settings.unlabelled_cost_m)
    for _, others in fitter.small:
        allowance[others] *= 1.5
    dummy = np.ones((k_count, k_count))

    def assign() -> NDArray[np.intp]:
        rows, cols = linear_sum_assignment(np.hstack([mean / allowance, dummy]))
        names_of = np.full(k_count, -1, dtype=np.intp)
        named = cols < n_markers
        names_of[rows[named]] = cols[named]
        return names_of

    names_of = assign()
    # A small segment's markers again, from the track that took its shared
    # marker (a frame whose fit put the ankle on a wrong point puts the toe
    # off too; the assignment over the frames has settled the ankle).
    ref = fitter.reference
    redo = False
    for anchor, others in fitter.small:
        holder = np.flatnonzero(names_of == anchor)
        if not holder.size:
            continue

        def from_holder(
            pose: _FramePose,
            f: int,
            k: int = int(holder[0]),
            off: FloatArray = ref[others] - ref[anchor],
        ) -> FloatArray | None:
            at = x[f, k]
            return at + pose.scale * off @ pose.rotation.T if np.isfinite(at[0]) else None

        mean[:, others] = mean_distance(len(others), from_holder)
        redo = True
    if redo:
        names_of = assign()
    # Pairs of a rigid segment may vary by the measurement noise, pairs of a
    # near-rigid one (skin, a joint between them) by as much as the model allows.
    pairs = markerset.segment_pairs()
    rigid = {tuple(p) for p in markerset.segment_pairs(rigid=True).tolist()}
    floors = np.array(
        [
            settings.std_floor_m if tuple(p) in rigid else settings.model_max_std_m
            for p in pairs.tolist()
        ]
    )
    names_of = _rigidity_polish(names_of, x[w0:w1], pairs, floors, mean)
    ids = traj.marker_ids
    names = {ids[k]: markerset.markers[int(j)] for k, j in enumerate(names_of) if j >= 0}
    costs = {ids[k]: float(mean[k, j]) for k, j in enumerate(names_of) if j >= 0}
    window_seen = np.flatnonzero(seen[w0:w1].any(axis=0))
    unlabelled = tuple(ids[k] for k in window_seen if names_of[k] < 0)
    rms = float(np.sqrt(np.mean(np.square(list(costs.values()))))) if costs else math.nan
    frames = tuple(int(f) + traj.first_frame for f in pick)
    logger.info(
        "initial fit: %d of %d markers named in %d frames, RMS %.1f mm",
        len(names),
        n_markers,
        len(frames),
        1000 * rms,
    )
    scale = float(np.median([p.scale for (p, _, _), k in zip(poses, keep, strict=True) if k]))
    return InitialFit(
        names=names,
        frames=frames,
        cost_m=costs,
        fit_rms_m=rms,
        unlabelled=unlabelled,
        scale=scale,
    )


# --------------------------------------------------------------------------- subject model


@dataclass(frozen=True, eq=False)
class SubjectModel:
    """Distances between markers of one subject: mean and spread, learned.

    Attributes
    ----------
    markerset : str
        Name of the marker set.
    markers : tuple of str, length M
    pairs : (P, 2) int
        Marker-index pairs of the model (i < j).
    mean_m, std_m : (P,) float
        Mean and standard deviation of each pair's distance, metres.
    n_samples : (P,) int
        Frames each pair was learned from.
    source : str
        Where it was learned ("take frames a-b", "static trial ...").
    """

    markerset: str
    markers: tuple[str, ...]
    pairs: IntArray
    mean_m: FloatArray
    std_m: FloatArray
    n_samples: NDArray[np.int64]
    source: str = ""

    def matrices(self, settings: LabelSettings) -> tuple[FloatArray, FloatArray]:
        """(M, M) mean and effective spread (NaN off the model), symmetric."""
        m = len(self.markers)
        mean = np.full((m, m), np.nan)
        std = np.full((m, m), np.nan)
        eff = np.maximum(self.std_m, settings.std_floor_m) * settings.std_scale
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        mean[i, j] = mean[j, i] = self.mean_m
        std[i, j] = std[j, i] = eff
        return mean, std

    def save(self, path: str | Path) -> Path:
        """Write the model as TOML (atomically)."""
        lines = [
            f"version = {SUBJECT_MODEL_VERSION}",
            f"markerset = {_toml_str(self.markerset)}",
            f"source = {_toml_str(self.source)}",
            "",
        ]
        for (i, j), mu, sd, n in zip(
            self.pairs.tolist(), self.mean_m, self.std_m, self.n_samples, strict=True
        ):
            lines += [
                "[[pair]]",
                f"a = {_toml_str(self.markers[i])}",
                f"b = {_toml_str(self.markers[j])}",
                f"mean_mm = {1000 * mu:.3f}",
                f"std_mm = {1000 * sd:.3f}",
                f"n = {int(n)}",
                "",
            ]
        return write_text(path, "\n".join(lines))

    @classmethod
    def load(cls, path: str | Path, markerset: MarkerSet) -> SubjectModel:
        """Read a model saved by :meth:`save` for ``markerset``."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise LabellingError(f"cannot read the subject model: {exc}", path) from None
        except tomllib.TOMLDecodeError as exc:
            raise LabellingError(f"not TOML: {exc}", path) from None
        if data.get("version") != SUBJECT_MODEL_VERSION:
            raise LabellingError(f"expected version = {SUBJECT_MODEL_VERSION}", path)
        if data.get("markerset") != markerset.name:
            raise LabellingError(
                f"model is for marker set {data.get('markerset')!r}, not {markerset.name!r}", path
            )
        index = {m: k for k, m in enumerate(markerset.markers)}
        pairs, mean, std, count = [], [], [], []
        for k, p in enumerate(data.get("pair", [])):
            try:
                a, b = index[p["a"]], index[p["b"]]
                mu, sd, n = float(p["mean_mm"]), float(p["std_mm"]), int(p["n"])
            except KeyError as exc:
                raise LabellingError(f"pair {k + 1}: unknown or missing {exc}", path) from None
            except (TypeError, ValueError):
                raise LabellingError(
                    f"pair {k + 1}: mean_mm, std_mm, n must be numbers", path
                ) from None
            if not (math.isfinite(mu) and mu > 0 and math.isfinite(sd) and sd >= 0):
                raise LabellingError(f"pair {k + 1}: needs mean_mm > 0 and std_mm >= 0", path)
            pairs.append(sorted((a, b)))
            mean.append(mu / 1000)
            std.append(sd / 1000)
            count.append(n)
        return cls(
            markerset=markerset.name,
            markers=markerset.markers,
            pairs=np.asarray(pairs, dtype=np.intp).reshape(-1, 2),
            mean_m=np.asarray(mean),
            std_m=np.asarray(std),
            n_samples=np.asarray(count, dtype=np.int64),
            source=str(data.get("source", "")),
        )


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _adjacent(markerset: MarkerSet, *, joints: bool = True) -> NDArray[np.bool_]:
    """(M, M): markers in one segment or (``joints``) in two segments joined by a joint.

    A hand that rests by the thigh keeps its distance to it for a while; such
    a pair is no part of a subject model.
    """
    m = len(markerset.markers)
    members = {s.name: [markerset.index(x) for x in s.markers] for s in markerset.segments}
    out = np.zeros((m, m), dtype=bool)
    groups = list(members.values())
    if joints:
        groups += [members[j.parent] + members[j.child] for j in markerset.joints]
    for group in groups:
        idx = np.asarray(group, dtype=np.intp)
        out[np.ix_(idx, idx)] = True
    return out


def learn_model(
    positions: FloatArray,
    markerset: MarkerSet,
    settings: LabelSettings | None = None,
    source: str = "",
) -> SubjectModel:
    """Learn a subject model from labelled positions ``(F, M, 3)`` in the set's order.

    Every pair of markers in a common segment enters the model (at least 5
    frames with both seen); so does a pair across a joint (markers of two
    joined segments) whose distance varies less than
    ``settings.model_max_std_m`` and is shorter than
    ``settings.model_max_distance_m``.
    """
    settings = settings or LabelSettings()
    x = np.asarray(positions, dtype=np.float64)
    m = len(markerset.markers)
    if x.ndim != 3 or x.shape[1:] != (m, 3):
        raise ValueError(f"positions: expected shape (F, {m}, 3), got {x.shape}")
    d = np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=-1)
    n = np.isfinite(d).sum(axis=0)
    with np.errstate(invalid="ignore"), _quiet():
        mean = np.nanmean(np.where(n >= 5, d, np.nan), axis=0)
        std = np.nanstd(np.where(n >= 5, d, np.nan), axis=0)
    steady = (std < settings.model_max_std_m) & (mean < settings.model_max_distance_m)
    in_segment = _adjacent(markerset, joints=False)
    use = (in_segment | (steady & _adjacent(markerset))) & (n >= 5)
    use &= np.isfinite(mean)
    i, j = np.nonzero(np.triu(use, 1))
    return SubjectModel(
        markerset=markerset.name,
        markers=markerset.markers,
        pairs=np.stack([i, j], axis=1).astype(np.intp),
        mean_m=mean[i, j],
        std_m=std[i, j],
        n_samples=n[i, j].astype(np.int64),
        source=source,
    )


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence numpy's 'mean of empty slice' warnings inside a block."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


# --------------------------------------------------------------------------- labelling


@dataclass
class _Piece:
    """A track, or part of one after a split: measured rows of one column."""

    track: str
    column: int
    start: int  # row, inclusive
    stop: int  # row, exclusive
    name: int = -1
    how: str = ""
    cost: float = math.nan
    margin: float = math.nan
    reason: str = ""
    refused: set[int] = field(default_factory=set)  # names it broke from its start


@dataclass
class _State:
    x: FloatArray  # (F, K, 3) measured positions
    pieces: list[_Piece] = field(default_factory=list)
    named: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 3)))  # (F, M, 3)
    owner: NDArray[np.intp] = field(default_factory=lambda: np.zeros((0, 0), dtype=np.intp))

    def piece_rows(self, p: _Piece) -> IntArray:
        rows = np.arange(p.start, p.stop)
        return rows[np.isfinite(self.x[rows, p.column, 0])]

    def give(self, idx: int, name: int) -> None:
        p = self.pieces[idx]
        rows = self.piece_rows(p)
        rows = rows[self.owner[rows, name] < 0]
        p.name = name
        self.named[rows, name] = self.x[rows, p.column]
        self.owner[rows, name] = idx

    def take_back(self, idx: int) -> None:
        p = self.pieces[idx]
        rows = self.piece_rows(p)
        mine = self.owner[rows, p.name] == idx
        self.named[rows[mine], p.name] = np.nan
        self.owner[rows[mine], p.name] = -1
        p.name = -1


def _z(
    points: FloatArray,
    named: FloatArray,
    mean: FloatArray,
    std: FloatArray,
    z_cap: float,
) -> FloatArray:
    """Normalised distance errors: (n, M candidate names, M neighbours); NaN where no evidence.

    ``points`` (n, 3): one track over n frames; ``named`` (n, M, 3) the named
    markers in those frames; ``mean``/``std`` (M, M) the model.
    """
    d = np.linalg.norm(points[:, None, :] - named, axis=-1)  # (n, M)
    z = np.abs(d[:, None, :] - mean[None]) / std[None]
    return np.minimum(z, z_cap)


def label(
    traj: Trajectories,
    markerset: MarkerSet,
    settings: LabelSettings | None = None,
    *,
    model: SubjectModel | None = None,
    initial: InitialFit | None = None,
) -> tuple[Trajectories, SubjectModel]:
    """Name the tracks of a take.

    Parameters
    ----------
    traj : Trajectories
        Unlabelled tracks (track ids), as :func:`opticap.tracking.track.track_take` gives.
    markerset : MarkerSet
    settings : LabelSettings, optional
    model : SubjectModel, optional
        A model learned before (a static trial, an earlier take of the same
        subject); by default it is learned from the initialised tracks.
    initial : InitialFit, optional
        By default :func:`initialise` runs.

    Returns
    -------
    trajectories : Trajectories
        One column per marker of the set, then the unlabelled tracks; see the
        module documentation for ``metadata["labelling"]``.
    model : SubjectModel
        The model used (learned here unless given).
    """
    settings = settings or LabelSettings()
    if initial is None:
        initial = initialise(traj, markerset, settings)
    x = _measured(traj)
    n_frames, k_count = x.shape[:2]
    n_markers = len(markerset.markers)
    name_index = {m: j for j, m in enumerate(markerset.markers)}

    state = _State(
        x=x,
        named=np.full((n_frames, n_markers, 3), np.nan),
        owner=np.full((n_frames, n_markers), -1, dtype=np.intp),
    )
    seen = np.isfinite(x[..., 0])
    # Pieces: runs of measured samples. A track that reappears after a gap of
    # split_gap_frames or more is a new piece, named again from its neighbours
    # (the tracker's re-identification is not trusted blindly).
    fitted = np.asarray(initial.frames, dtype=np.intp) - traj.first_frame
    for k in range(k_count):
        rows = np.flatnonzero(seen[:, k])
        if not rows.size:
            continue
        breaks = np.flatnonzero(np.diff(rows) > settings.split_gap_frames) + 1
        for run in np.split(rows, breaks):
            state.pieces.append(_Piece(traj.marker_ids[k], k, int(run[0]), int(run[-1]) + 1))
    for idx, p in enumerate(state.pieces):
        track = traj.marker_ids[p.column]
        name = initial.names.get(track)
        # The initial fit names the pieces it saw.
        if name is None or not ((fitted >= p.start) & (fitted < p.stop)).any():
            continue
        state.give(idx, name_index[name])
        p.how = "initial fit"
        p.cost = initial.cost_m.get(track, math.nan)

    reference = markerset.reference_distances_m() * initial.scale
    same_segment = _adjacent(markerset, joints=False)
    first = min((p.start for p in state.pieces), default=0)
    learn_rows = slice(
        first, min(first + max(1, round(settings.model_s * traj.frame_rate)), n_frames)
    )
    source = (
        f"take frames {traj.first_frame + learn_rows.start}-"
        f"{traj.first_frame + learn_rows.stop - 1}"
    )
    given = model is not None
    if model is None:
        # A first model from the initial names alone, to name the rest of the window.
        model = learn_model(state.named[learn_rows], markerset, settings, source=source)
    mean, std = _model_matrices(model, reference, settings, same_segment)
    _name_pieces(state, mean, std, (), settings, markerset.markers, before_row=learn_rows.stop)
    if not given:
        model = learn_model(state.named[learn_rows], markerset, settings, source=source)
        mean, std = _model_matrices(model, reference, settings, same_segment)

    shapes = _learn_shapes(
        state.named[learn_rows], markerset, np.asarray(markerset.reference_m) * initial.scale
    )
    splits: list[dict[str, Any]] = []
    for _ in range(4):
        _name_pieces(state, mean, std, shapes, settings, markerset.markers)
        new_splits = _split_breaks(state, mean, std, settings, traj.first_frame)
        splits += new_splits
        if not new_splits:
            break
    _name_pieces(state, mean, std, shapes, settings, markerset.markers)
    out = _assemble(traj, state, markerset, mean, std, settings, initial, model, splits)
    return out, model


def _evidence(
    state: _State, idx: int, mean: FloatArray, std: FloatArray, settings: LabelSettings
) -> FloatArray:
    """Per candidate name, its mean squared normalised error; inf where the name is not
    free or has too little evidence."""
    p = state.pieces[idx]
    rows = state.piece_rows(p)[: settings.relabel_frames]
    points = state.x[rows, p.column]
    named = state.named[rows]
    z = _z(points, named, mean, std, settings.z_cap)  # (n, M, M)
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


def _model_matrices(
    model: SubjectModel,
    reference: FloatArray,
    settings: LabelSettings,
    same_segment: NDArray[np.bool_],
) -> tuple[FloatArray, FloatArray]:
    """The model's (M, M) mean and spread, with near pairs of one segment that it
    lacks taken from the reference pose."""
    mean, std = model.matrices(settings)
    near = (reference < settings.reference_pairs_m) & np.isnan(mean) & same_segment
    np.fill_diagonal(near, False)
    mean = np.where(near, reference, mean)
    std = np.where(near, settings.reference_std * reference + 0.015, std)
    return mean, std


def _name_pieces(
    state: _State,
    mean: FloatArray,
    std: FloatArray,
    shapes: Sequence[_SegmentShape],
    settings: LabelSettings,
    names: Sequence[str],
    n_looks: int = 5,
    before_row: int | None = None,
) -> None:
    """Name unlabelled pieces, surest first, until none can be.

    Two judges, the first preferred. **Segment shape**: in ``n_looks``
    frames spread over the piece's first ``relabel_frames`` measured frames,
    the segments with free names are fitted to the unlabelled points around
    their named ones (:func:`_reidentify_frame`); a name the piece gets in
    most looks and never another is given. **Neighbours**: the piece's
    distances to the named markers seen with it, against the model
    (:func:`_evidence`); a name that fits clearly better than the second best
    free name is given, the largest margin first, one at a time. After each
    naming the pieces seen at the same time are judged again (the new name is
    evidence for them, and no longer free): a whole arm that comes back at
    once is named from the shoulder outwards. With ``before_row``, only the
    pieces that start before that row are named.
    """
    accept = settings.accept_z**2
    open_pieces = [
        i
        for i, p in enumerate(state.pieces)
        if p.name < 0 and (before_row is None or p.start < before_row)
    ]
    spans = {i: (state.pieces[i].start, state.pieces[i].stop) for i in open_pieces}
    by_shape: dict[int, int] = {}
    by_distance: dict[int, tuple[float, int]] = {}

    def looks(idx: int) -> IntArray:
        measured = state.piece_rows(state.pieces[idx])[: settings.relabel_frames]
        if not measured.size:
            return measured
        pick = np.linspace(0, measured.size - 1, min(n_looks, measured.size)).round()
        return np.unique(measured[pick.astype(np.intp)])

    # Each looked-at frame's proposals, until a piece seen in it is named (they
    # depend only on that frame's names and open pieces).
    proposals: dict[int, dict[int, int]] = {}

    def proposed(row: int) -> dict[int, int]:
        if row not in proposals:
            proposals[row] = _reidentify_frame(state, row, open_pieces, shapes)
        return proposals[row]

    def shape_judge(idx: int) -> int:
        rows = looks(idx)
        votes = [m for r in rows.tolist() if (m := proposed(r).get(idx)) is not None]
        if not votes or len(set(votes)) != 1 or len(votes) < min(3, len(rows)):
            return -1
        marker = votes[0]
        if marker in state.pieces[idx].refused or not _is_free(state, idx, marker):
            return -1
        if _duplicated(state, idx) >= 0:
            return -1
        return marker

    def distance_judge(idx: int) -> tuple[float, int]:
        """(margin, best name), margin -inf when the piece cannot be named now."""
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

    def named(idx: int, marker: int, how: str) -> None:
        state.give(idx, marker)
        p = state.pieces[idx]
        p.how = how
        p.reason = ""
        open_pieces.remove(idx)
        by_shape.pop(idx, None)
        by_distance.pop(idx, None)
        start, stop = spans[idx]
        for row in [r for r in proposals if start <= r < stop]:
            del proposals[row]
        for other in open_pieces:
            a, b = spans[other]
            if a < stop and start < b:
                by_shape.pop(other, None)
                by_distance.pop(other, None)

    while open_pieces:
        for idx in open_pieces:
            if idx not in by_shape:
                by_shape[idx] = shape_judge(idx) if shapes else -1
        shaped = [i for i in open_pieces if by_shape[i] >= 0]
        if shaped:
            # Longest first; each only if its name is still free.
            idx = max(shaped, key=lambda i: len(state.piece_rows(state.pieces[i])))
            if _is_free(state, idx, by_shape[idx]):
                named(idx, by_shape[idx], "segment shape")
            else:
                by_shape[idx] = -1
            continue
        for idx in open_pieces:
            if idx not in by_distance:
                by_distance[idx] = distance_judge(idx)
        pick = max(open_pieces, key=lambda i: by_distance[i][0])
        margin, best = by_distance[pick]
        if margin == -math.inf:
            break
        named(pick, best, "neighbours")


def _duplicated(state: _State, idx: int, gate_m: float = 0.015) -> int:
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


def _is_free(state: _State, idx: int, marker: int) -> bool:
    """Whether no other piece holds ``marker`` in (more than a few of) the piece's frames."""
    rows = state.piece_rows(state.pieces[idx])
    holders = state.owner[rows, marker]
    return bool(((holders >= 0) & (holders != idx)).sum() <= max(2, 0.05 * len(rows)))


@dataclass(frozen=True, eq=False)
class _SegmentShape:
    """A segment's learned shape, with the parent's marker that anchors it."""

    points: IntArray  # marker indices: the segment's markers, then the anchor if any
    n_own: int  # how many of ``points`` are the segment's own markers
    parent: int  # index of the parent's shape in the list, -1 for a root
    shape: FloatArray  # (len(points), 3) metres, centred
    learned: bool  # from the subject (oriented as in the reference frame), else the reference pose


def _learn_shapes(
    named: FloatArray, markerset: MarkerSet, reference: FloatArray
) -> list[_SegmentShape]:
    """Each segment's shape (plus its anchor) from named positions ``(W, M, 3)``.

    Shapes start from one common frame (the one that sees most markers), so
    that the rotation from a parent's pose to its child's is near the identity
    in a typical pose and half a turn for a flipped one.
    """
    members = {
        sg.name: np.asarray([markerset.index(m) for m in sg.markers], dtype=np.intp)
        for sg in markerset.segments
    }
    parent_of = {j.child: j.parent for j in markerset.joints}
    order = [n for n in members if n not in parent_of] + [
        j.child for j in markerset.joints if j.child in members
    ]
    seen_count = np.isfinite(named[..., 0]).sum(axis=1)
    f_ref = int(np.argmax(seen_count)) if len(seen_count) else 0
    shapes: list[_SegmentShape] = []
    position: dict[str, int] = {}
    for name in order:
        if name in position:
            continue
        own = members[name]
        parent = parent_of.get(name)
        points = own
        if parent is not None:
            pool = members[parent][~np.isin(members[parent], own)]
            if pool.size:
                centre = reference[own].mean(axis=0)
                anchor = pool[np.argmin(np.linalg.norm(reference[pool] - centre, axis=1))]
                points = np.concatenate([own, [anchor]])
        if len(points) < 3:
            continue
        pts = named[:, points]
        complete = np.flatnonzero(np.isfinite(pts[..., 0]).all(axis=1))
        learned_shape = (
            learn_shape(
                pts[complete],
                np.ones((complete.size, len(points)), dtype=bool),
                start=int(np.argmin(np.abs(complete - f_ref))),
            )
            if complete.size >= 5
            else None
        )
        if isinstance(learned_shape, np.ndarray):
            shape = learned_shape
            learned = True
        else:
            shape = reference[points] - reference[points].mean(axis=0)
            learned = False
        position[name] = len(shapes)
        shapes.append(
            _SegmentShape(
                points=points,
                n_own=len(own),
                parent=position.get(parent, -1) if parent is not None else -1,
                shape=shape,
                learned=learned,
            )
        )
    return shapes


def _reidentify_frame(
    state: _State,
    row: int,
    open_pieces: Sequence[int],
    shapes: Sequence[_SegmentShape],
    tolerance_m: float = 0.015,
    max_turn_deg: float = 100.0,
    n_candidates: int = 6,
) -> dict[int, int]:
    """Name unlabelled pieces seen in one frame by fitting segment shapes to them.

    Segments are taken parents first. A segment with free names and at least
    one named point (its own or its anchor) is fitted, rigidly with a proper
    rotation, to every way of giving its free names to the unlabelled pieces
    near it (or leaving them unseen); the best way is kept when its RMS
    residual is under ``tolerance_m`` and the second best costs at least twice
    as much. A learned segment whose parent is posed may not turn more than
    ``max_turn_deg`` from it (no flipped forearm). Returns piece -> marker.
    """
    named = state.named[row]
    owner = state.owner[row]
    # The open pieces this frame lies in (a track split in pieces has one here at most).
    pieces = [i for i in open_pieces if state.pieces[i].start <= row < state.pieces[i].stop]
    columns = np.array([state.pieces[i].column for i in pieces], dtype=np.intp)
    where = state.x[row, columns]
    seen_here = np.isfinite(where[:, 0])
    pieces = [i for i, ok in zip(pieces, seen_here.tolist(), strict=True) if ok]
    if not pieces:
        return {}
    where = where[seen_here]
    taken = np.zeros(len(pieces), dtype=bool)
    poses: dict[int, FloatArray] = {}
    proposals: dict[int, int] = {}
    current = named.copy()
    min_cos = math.cos(math.radians(max_turn_deg))
    for k, sh in enumerate(shapes):
        if not sh.learned:
            continue
        have = np.isfinite(current[sh.points, 0])
        own = sh.points[: sh.n_own]
        free = own[~have[: sh.n_own] & (owner[own] < 0)]
        if have.sum() >= 3 and not free.size:
            rot, _, _ = _similarity(sh.shape[have], current[sh.points[have]], (1.0, 1.0))
            poses[k] = rot
            continue
        if not free.size or not have.any() or len(free) > 4:
            continue
        fixed_rows = np.flatnonzero(have)
        fixed_points = current[sh.points[fixed_rows]]
        free_rows = np.flatnonzero(np.isin(sh.points, free))
        reach = float(
            np.linalg.norm(sh.shape[free_rows][:, None] - sh.shape[fixed_rows][None], axis=-1).max()
        )
        dist = np.linalg.norm(where[:, None] - fixed_points[None], axis=-1).min(axis=1)
        near = np.flatnonzero(~taken & (dist < reach + 0.05))
        near = near[np.argsort(dist[near])][:n_candidates]
        if not near.size:
            continue
        parent_rot = poses.get(sh.parent) if sh.learned else None
        choices = np.array(
            list(itertools.product(range(-1, len(near)), repeat=len(free_rows))), dtype=np.intp
        )
        picked_n = (choices >= 0).sum(axis=1)
        # No point twice; at least one point; three points in all.
        marked = np.where(choices >= 0, choices, -np.arange(1, choices.shape[1] + 1))
        distinct = (np.diff(np.sort(marked, axis=1), axis=1) != 0).all(axis=1)
        valid = distinct & (picked_n >= 1) & (picked_n + len(fixed_rows) >= 3)
        choices = choices[valid]
        if not len(choices):
            continue
        n_c, n_pts = len(choices), len(sh.points)
        obs = np.zeros((n_c, n_pts, 3))
        weight = np.zeros((n_c, n_pts))
        obs[:, fixed_rows] = fixed_points
        weight[:, fixed_rows] = 1.0
        for i, r in enumerate(free_rows):
            use = choices[:, i] >= 0
            obs[use, r] = where[near[choices[use, i]]]
            weight[use, r] = 1.0
        rot, trans, _ = kabsch(sh.shape, obs, weight)
        res = np.einsum("cij,kj->cki", rot, sh.shape) + trans[:, None] - obs
        sq = (weight * (res**2).sum(axis=-1)).sum(axis=1)
        ok = np.ones(n_c, dtype=bool)
        if parent_rot is not None:
            ok = (np.einsum("ji,cji->c", parent_rot, rot) - 1) / 2 >= min_cos
        unseen = len(free_rows) - (choices >= 0).sum(axis=1)
        cost = np.where(ok, sq + tolerance_m**2 * unseen, np.inf)
        order = np.argsort(cost)
        first = int(order[0])
        if not np.isfinite(cost[first]):
            continue
        n_used = int(weight[first].sum())
        if cost[first] > tolerance_m**2 * n_used:
            continue
        if n_c > 1 and cost[order[1]] < 2 * cost[first] + 0.25 * tolerance_m**2:
            continue
        choice = choices[first].tolist()
        rot = rot[first]
        poses[k] = rot
        for i, c in enumerate(choice):
            if c < 0:
                continue
            marker = int(sh.points[free_rows[i]])
            proposals[pieces[int(near[c])]] = marker
            taken[near[c]] = True
            current[marker] = where[near[c]]
    return proposals


def _split_breaks(
    state: _State,
    mean: FloatArray,
    std: FloatArray,
    settings: LabelSettings,
    first_frame: int,
) -> list[dict[str, Any]]:
    """Split labelled pieces where their distances break the model; returns the splits."""
    splits = []
    for idx in range(len(state.pieces)):
        p = state.pieces[idx]
        if p.name < 0:
            continue
        rows = state.piece_rows(p)
        if rows.size < settings.split_frames:
            continue
        points = state.x[rows, p.column]
        named = state.named[rows].copy()
        named[:, p.name] = np.nan
        d = np.linalg.norm(points[:, None, :] - named, axis=-1)  # (n, M)
        z = np.abs(d - mean[p.name][None]) / std[p.name][None]
        ok = np.isfinite(z)
        enough = ok.sum(axis=1) >= 2
        with _quiet():
            med = np.nanmedian(np.where(ok, z, np.nan), axis=1)
        bad = enough & (med > settings.split_z)
        # First run of split_frames inconsistent samples in a row (among judged samples).
        judged = np.flatnonzero(enough)
        if judged.size < settings.split_frames:
            continue
        b = bad[judged].astype(np.int64)
        run = np.convolve(b, np.ones(settings.split_frames, dtype=np.int64), mode="valid")
        hits = np.flatnonzero(run == settings.split_frames)
        if not hits.size:
            continue
        # The break began where the error last rose above what the model accepts.
        k = int(hits[0])
        while k > 0 and med[judged[k - 1]] > settings.accept_z:
            k -= 1
        at = int(rows[judged[k]])
        if at <= p.start:
            # Broken from its first sample: the name itself is wrong.
            name = p.name
            state.take_back(idx)
            p.refused.add(name)
            p.how = ""
            p.reason = "broke the model from its start"
            splits.append(
                {"track": p.track, "frame": first_frame + at, "name": name, "whole": True}
            )
            continue
        name = p.name
        _cut(state, idx, at)
        splits.append({"track": p.track, "frame": first_frame + at, "name": name, "whole": False})
        # The track it swapped with, if any, is cut at the same frame: the one
        # whose samples fit this name from there on, and whose name fits this
        # track's samples, far better than as they were.
        window = np.arange(at, min(at + settings.relabel_frames, state.x.shape[0]))
        mine = state.x[window, p.column]
        for other in range(len(state.pieces)):
            q = state.pieces[other]
            if other == idx or q.name < 0 or not (q.start < at < q.stop):
                continue
            theirs = state.x[window, q.column]
            as_was = _fit_error(mine, name, window, state, mean, std, q.name, settings)
            as_was += _fit_error(theirs, q.name, window, state, mean, std, name, settings)
            swapped = _fit_error(mine, q.name, window, state, mean, std, q.name, settings)
            swapped += _fit_error(theirs, name, window, state, mean, std, name, settings)
            if swapped < 0.25 * as_was:
                splits.append(
                    {"track": q.track, "frame": first_frame + at, "name": q.name, "whole": False}
                )
                _cut(state, other, at)
    return splits


def _cut(state: _State, idx: int, at: int) -> None:
    """Split piece ``idx`` at row ``at``: the head keeps its name, the tail is unnamed."""
    p = state.pieces[idx]
    name = p.name
    state.take_back(idx)
    tail = _Piece(p.track, p.column, at, p.stop)
    p.stop = at
    state.give(idx, name)
    state.pieces.append(tail)


def _fit_error(
    points: FloatArray,
    name: int,
    rows: IntArray,
    state: _State,
    mean: FloatArray,
    std: FloatArray,
    skip: int,
    settings: LabelSettings,
) -> float:
    """Mean squared normalised distance error of ``points`` (over ``rows``) as ``name``,
    against the named markers but ``name`` and ``skip``; 0 without evidence."""
    named = state.named[rows].copy()
    named[:, [name, skip]] = np.nan
    z = _z(points, named, mean, std, settings.z_cap)[:, name, :]
    ok = np.isfinite(z)
    return float((z[ok] ** 2).mean()) if ok.any() else 0.0


def _assemble(
    traj: Trajectories,
    state: _State,
    markerset: MarkerSet,
    mean: FloatArray,
    std: FloatArray,
    settings: LabelSettings,
    initial: InitialFit,
    model: SubjectModel,
    splits: list[dict[str, Any]],
) -> Trajectories:
    n_frames = traj.n_frames
    n_markers = len(markerset.markers)
    names = markerset.markers
    # Unlabelled pieces, grouped back by track: a column each.
    loose: dict[str, list[_Piece]] = {}
    for p in state.pieces:
        if p.name < 0:
            loose.setdefault(p.track, []).append(p)
    loose_ids = sorted(loose)
    width = n_markers + len(loose_ids)
    pos = np.full((n_frames, width, 3), np.nan)
    status = np.zeros((n_frames, width), dtype=np.uint8)
    residual = np.full((n_frames, width), np.nan)
    residual_mm = np.full((n_frames, width), np.nan)
    cams = np.zeros((n_frames, width), dtype=np.int16)

    def put(rows: IntArray, dst: int, src: int, only_missing: bool) -> None:
        if only_missing:
            rows = rows[status[rows, dst] == Status.MISSING]
        pos[rows, dst] = traj.positions[rows, src]
        status[rows, dst] = traj.status[rows, src]
        residual[rows, dst] = traj.residual_px[rows, src]
        residual_mm[rows, dst] = traj.residual_mm[rows, src]
        cams[rows, dst] = traj.n_cameras[rows, src]

    # Measured samples first, then the tracker's coasted predictions where nothing measured.
    for i, p in enumerate(state.pieces):
        if p.name >= 0:
            rows = state.piece_rows(p)
            put(rows[state.owner[rows, p.name] == i], p.name, p.column, only_missing=False)
    for p in state.pieces:
        if p.name >= 0:
            rows = np.arange(p.start, p.stop)
            predicted = rows[traj.status[rows, p.column] == Status.PREDICTED]
            put(predicted, p.name, p.column, only_missing=True)
    for c, track in enumerate(loose_ids, start=n_markers):
        for p in loose[track]:
            put(np.arange(p.start, p.stop), c, p.column, only_missing=True)
    # Per marker: share of its measured samples consistent with the model.
    confidence: dict[str, float | None] = {}
    named = np.where(
        (status[:, :n_markers] == Status.MEASURED)[..., None], pos[:, :n_markers], np.nan
    )
    for j, name in enumerate(names):
        rows = np.flatnonzero(np.isfinite(named[:, j, 0]))
        if not rows.size:
            confidence[name] = None
            continue
        others = named[rows].copy()
        others[:, j] = np.nan
        d = np.linalg.norm(named[rows, j][:, None, :] - others, axis=-1)
        z = np.abs(d - mean[j][None]) / std[j][None]
        ok = np.isfinite(z)
        judged = ok.sum(axis=1) >= 1
        if not judged.any():
            confidence[name] = None
            continue
        with _quiet():
            med = np.nanmedian(np.where(ok, z, np.nan), axis=1)
        confidence[name] = float(np.mean(med[judged] <= settings.accept_z))
    f0 = traj.first_frame
    record = {
        "markerset": markerset.name,
        "markerset_source": markerset.source,
        "initial_fit": {
            "frames": list(initial.frames),
            "named": len(initial.names),
            "rms_mm": None if math.isnan(initial.fit_rms_m) else 1000 * initial.fit_rms_m,
        },
        "model": {"source": model.source, "pairs": len(model.pairs)},
        "pieces": [
            {
                "track": p.track,
                "first_frame": f0 + p.start,
                "last_frame": f0 + p.stop - 1,
                "name": names[p.name] if p.name >= 0 else None,
                "how": p.how or None,
                "cost": None if math.isnan(p.cost) else p.cost,
                "margin": None if math.isnan(p.margin) or math.isinf(p.margin) else p.margin,
                "reason": p.reason or None,
            }
            for p in state.pieces
        ],
        "splits": [{**s, "name": names[s["name"]]} for s in splits],
        "unlabelled": [
            {
                "track": t,
                "samples": int(sum(len(state.piece_rows(p)) for p in loose[t])),
                "reason": "; ".join(sorted({p.reason or "no name" for p in loose[t]})),
            }
            for t in loose_ids
        ],
        "confidence": confidence,
    }
    return Trajectories(
        positions=pos,
        marker_ids=list(names) + loose_ids,
        status=status,
        frame_rate=traj.frame_rate,
        first_frame=traj.first_frame,
        residual_px=residual,
        residual_mm=residual_mm,
        n_cameras=cams,
        labelled=np.arange(width) < n_markers,
        metadata={**traj.metadata, "labelling": record},
    )
