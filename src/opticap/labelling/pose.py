"""The reference-pose fit: a marker set's reference pose fitted to one frame's points.

:class:`Fitter` tries every up axis (or the one given) and a ring of headings,
each refined by alternating a capped optimal assignment and a similarity fit
(:func:`similarity`, Umeyama with proper rotations only), then makes the fit
articulated: each segment of three or more assigned markers posed on its own
(:func:`segment_pose`, a slender segment held near the body's left-right axis),
its markers settled one at a time, and segments left incomplete settled along
the kinematic chains. :func:`opticap.labelling.initial.initialise` runs it on a
few frames.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from opticap.labelling.settings import LabelSettings
from opticap.model.arrays import F8, IP
from opticap.model.geometry import rotation_about, rotation_between
from opticap.model.markerset import MarkerSet

__all__ = ["Fitter", "FramePose", "segment_pose", "similarity"]


def similarity(source: F8, target: F8, scale_range: tuple[float, float]) -> tuple[F8, F8, float]:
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


def _capped_assignment(points: F8, predicted: F8, cap: float) -> tuple[IP, IP, float]:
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


def segment_pose(
    source: F8, target: F8, scale: float, left: F8 | None, reach_m: float = 0.3, weight: int = 3
) -> tuple[F8, F8]:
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
        r, t, _ = similarity(source, target, (scale, scale))
        return r, t
    axis = np.array([0.0, 1.0, 0.0])
    c_s = source.mean(axis=0)
    c_t = target.mean(axis=0)
    pad_s = np.tile(np.stack([c_s + reach_m * axis, c_s - reach_m * axis]), (weight, 1))
    step = scale * reach_m * left
    pad_t = np.tile(np.stack([c_t + step, c_t - step]), (weight, 1))
    r, t, _ = similarity(
        np.concatenate([source, pad_s]), np.concatenate([target, pad_t]), (scale, scale)
    )
    return r, t


@dataclass(frozen=True, eq=False)
class FramePose:
    predicted: F8  # (M, 3) reference markers posed in the world
    cost: float
    scale: float
    rotation: F8  # (3, 3) the whole body's


class Fitter:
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
        self, points: F8, rotation: F8, translation: F8, scale: float, iterations: int
    ) -> tuple[F8, F8, float, float, IP, IP]:
        cap = self.settings.fit_cap_m
        ref = self.reference
        rows = cols = np.zeros(0, dtype=np.intp)
        cost = math.inf
        for _ in range(iterations):
            predicted = scale * ref @ rotation.T + translation
            rows, cols, cost = _capped_assignment(points, predicted, cap)
            if len(rows) < 4:
                break
            rotation, translation, scale = similarity(ref[cols], points[rows], (0.75, 1.35))
        predicted = scale * ref @ rotation.T + translation
        rows, cols, cost = _capped_assignment(points, predicted, cap)
        return rotation, translation, scale, cost, rows, cols

    def fit(self, points: F8) -> FramePose:
        """The best articulated pose of the reference on ``points`` (n, 3)."""
        ref = self.reference
        best: tuple[float, F8, F8, float] | None = None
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
        return FramePose(predicted=predicted, cost=cost, scale=scale, rotation=rotation)

    def _settle_segment(
        self,
        seg: IP,
        points: F8,
        predicted: F8,
        marker_row: IP,
        scale: float,
        left: F8 | None,
        n_candidates: int = 3,
        tolerance_m: float = 0.03,
    ) -> tuple[F8, F8]:
        """Pose one segment, its markers' points settled one at a time.

        ``marker_row`` (M,) is updated in place. Each marker in turn may take
        one of the ``n_candidates`` free points nearest its predicted place
        (within the fit's cap) when that cuts the segment's residual by 30 %
        or more (a marker left unseen counts as a residual of
        ``tolerance_m``); two passes. A point another segment holds stays with
        it. ``left`` (the body's left-right axis) holds a slender segment's
        twist (:func:`segment_pose`); None poses it by its markers alone.
        """
        ref = self.reference
        cap = self.settings.fit_cap_m

        def cost(rows: IP) -> tuple[float, F8, F8]:
            seen = rows >= 0
            r, t = segment_pose(ref[seg[seen]], points[rows[seen]], scale, left)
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
        points: F8,
        predicted: F8,
        rows: IP,
        cols: IP,
        scale: float,
        body: F8,
        tolerance_m: float = 0.03,
        n_candidates: int = 7,
        max_turn_deg: float = 110.0,
    ) -> tuple[F8, IP, IP]:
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
            best: tuple[float, list[int], list[int], F8, F8] | None = None
            for choice in itertools.product(range(-1, len(near)), repeat=len(missing)):
                picked = [c for c in choice if c >= 0]
                if not picked or len(set(picked)) < len(picked):
                    continue
                chosen = [int(missing[i]) for i, c in enumerate(choice) if c >= 0]
                markers = np.concatenate([fixed, chosen])
                if len(markers) < 3:
                    continue
                obs = np.concatenate([fixed_points, points[near[picked]]])
                r, t, _ = similarity(ref[markers], obs, (scale, scale))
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
