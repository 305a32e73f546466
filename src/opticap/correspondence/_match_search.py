"""Compiled search of the matcher's stages (:mod:`._match_kernels`): epipolar candidate pairs,
the nearest blob of each camera to a point, the greedy growth of groups, seeds,
duplicates and the assignment of groups to blobs.
"""

from __future__ import annotations

import numba
import numpy as np

from opticap.correspondence._match_records import Candidates, Settings
from opticap.correspondence._match_solve import MAX_FLOAT, finite_or, used_counts
from opticap.correspondence._records import RigArrays, TriArrays
from opticap.correspondence._windows import by_x, close_pairs, window
from opticap.model.arrays import B1, F8, I8


@numba.njit(cache=True, nogil=True)
def epipolar_scan(
    xy: F8, starts: I8, avail: B1, rig: RigArrays, eps: float, us: I8, vs: I8, write: bool
) -> int:  # pragma: no cover - compiled
    """The pairs of :func:`epipolar_candidates`, counted (and written when ``write``)."""
    pairs, fundamental = rig.pair_index, rig.pair_F
    n = 0
    for q in range(pairs.shape[0]):
        F = fundamental[q]
        for u in range(starts[pairs[q, 0]], starts[pairs[q, 0] + 1]):
            if not avail[u]:
                continue
            xa, ya = xy[u, 0], xy[u, 1]
            lb0 = xa * F[0, 0] + ya * F[0, 1] + F[0, 2]
            lb1 = xa * F[1, 0] + ya * F[1, 1] + F[1, 2]
            lb2 = xa * F[2, 0] + ya * F[2, 1] + F[2, 2]
            norm_b = eps * np.hypot(lb0, lb1)
            for v in range(starts[pairs[q, 1]], starts[pairs[q, 1] + 1]):
                if not avail[v]:
                    continue
                xb, yb = xy[v, 0], xy[v, 1]
                alg = abs(lb0 * xb + lb1 * yb + lb2)
                if not alg < norm_b:
                    continue
                la0 = xb * F[0, 0] + yb * F[1, 0] + F[2, 0]
                la1 = xb * F[0, 1] + yb * F[1, 1] + F[2, 1]
                if alg < eps * np.hypot(la0, la1):
                    if write:
                        us[n] = u
                        vs[n] = v
                    n += 1
    return n


def epipolar_candidates(xy: F8, starts: I8, avail: B1, rig: RigArrays, eps: float) -> tuple[I8, I8]:
    """``Matcher._epipolar_pairs``: blob pairs within ``eps`` px of each other's epipolar line.

    For each camera pair ``(a, b)`` of ``rig.pair_index`` (``x_b^T F x_a = 0``),
    every available blob ``u`` of ``a`` and ``v`` of ``b``, in that order, whose
    algebraic error is under ``eps`` times the length of both lines' normals.
    """
    empty = np.zeros(0, np.int64)
    n = epipolar_scan(xy, starts, avail, rig, eps, empty, empty, False)
    us, vs = np.empty(n, np.int64), np.empty(n, np.int64)
    epipolar_scan(xy, starts, avail, rig, eps, us, vs, True)
    return us, vs


@numba.njit(cache=True, nogil=True)
def nearest_blobs(
    xy: F8, depth: F8, radius: F8, blob_xy: F8, starts: I8, avail: B1
) -> I8:  # pragma: no cover - compiled
    """``Matcher._nearest``: (P, C) nearest available blob within radius, or -1.

    ``xy`` (C, P, 2) and ``depth`` (C, P) are the points' projections,
    ``radius`` (P, C) px; camera ``c``'s blobs are ``starts[c]:starts[c + 1]``.
    The first of equally near blobs wins. Each camera's available blobs are
    sorted by x, and a point looks only at those within its radius in x.
    """
    n_cam, n_points = depth.shape
    out = np.full((n_points, n_cam), -1, np.int64)
    for c in range(n_cam):
        cand = starts[c] + np.flatnonzero(avail[starts[c] : starts[c + 1]])
        order, xs = by_x(blob_xy[:, 0], cand)
        for p in range(n_points):
            x, y = xy[c, p, 0], xy[c, p, 1]
            if not (depth[c, p] > 0 and np.isfinite(x) and np.isfinite(y)):
                continue
            best, best_d2 = -1, np.inf
            lo, hi = window(xs, x, radius[p, c])
            for b in order[lo:hi]:
                dx, dy = x - blob_xy[b, 0], y - blob_xy[b, 1]
                d2 = dx * dx + dy * dy
                if d2 < best_d2 or (d2 == best_d2 and b < best):
                    best, best_d2 = b, d2
            if best >= 0 and np.sqrt(best_d2) <= radius[p, c]:
                out[p, c] = best
    return out


#: The cost of a (blob, point) pair ``Matcher._polish`` does not allow.
NOT_ALLOWED = 1e6


@numba.njit(cache=True, nogil=True)
def greedy_groups(
    cand: Candidates, remaining: I8, min_cameras: int
) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """:func:`assign`'s greedy pass: the chosen groups' indices and their blobs.

    Candidates (predicted groups, and others of three cameras or more) are taken
    best first by the key (predicted first, not near the baseline, fit, more
    cameras, residual, index). A group whose blobs are all still free takes
    them; one that lost some keeps the rest where enough cameras remain (two for
    a prediction, three otherwise, at least ``min_cameras``) and competes again
    with its new count and residual. A prediction is taken once. ``remaining`` is
    updated in place.
    """
    groups, pred, n_used, near, fit = (
        cand.groups, cand.prediction, cand.n_used, cand.near, cand.fit
    )  # fmt: skip
    residual, per_camera = cand.residual_px, cand.per_camera_px
    n_groups, n_cam = groups.shape
    current = groups.copy()
    tier = np.where(pred >= 0, 0, 1)
    nb = near.astype(np.int64)
    neg_n = -n_used.astype(np.int64)
    res = residual.copy()
    live = (pred >= 0) | (n_used >= 3)
    used_pred = np.zeros(max(pred.max() + 1, 1) if n_groups else 1, np.bool_)
    chosen = np.empty(n_groups, np.int64)
    n_chosen = 0
    while True:
        best = -1
        for i in range(n_groups):
            if not live[i]:
                continue
            if best < 0:
                best = i
                continue
            # Lexicographic, as Python compares tuples (the index settles ties).
            if tier[i] != tier[best]:
                less = tier[i] < tier[best]
            elif nb[i] != nb[best]:
                less = nb[i] < nb[best]
            elif fit[i] != fit[best]:
                less = fit[i] < fit[best]
            elif neg_n[i] != neg_n[best]:
                less = neg_n[i] < neg_n[best]
            elif res[i] != res[best]:
                less = res[i] < res[best]
            else:
                less = i < best
            if less:
                best = i
        if best < 0:
            break
        i = best
        live[i] = False
        p = pred[i]
        if p >= 0 and used_pred[p]:
            continue
        n_cams, n_keep = 0, 0
        for c in range(n_cam):
            if current[i, c] >= 0:
                n_cams += 1
                if remaining[current[i, c]] > 0:
                    n_keep += 1
        if n_keep == n_cams:
            for c in range(n_cam):
                if current[i, c] >= 0:
                    remaining[current[i, c]] -= 1
            chosen[n_chosen] = i
            n_chosen += 1
            if p >= 0:
                used_pred[p] = True
            continue
        floor = 2 if p >= 0 else 3
        if n_keep < max(floor, min_cameras):
            continue
        total = 0.0
        for c in range(n_cam):
            b = current[i, c]
            if b >= 0:
                if remaining[b] > 0:
                    total += per_camera[i, c] * per_camera[i, c]
                else:
                    current[i, c] = -1
        neg_n[i] = -n_keep
        res[i] = np.sqrt(total / n_keep)
        live[i] = True
    chosen = chosen[:n_chosen]
    return chosen, current[chosen]


@numba.njit(cache=True, nogil=True)
def duplicate_pairs(
    points: F8, groups: I8, within_m: float
) -> tuple[I8, I8, F8]:  # pragma: no cover
    """``Matcher._merge_duplicates``' candidates: pairs ``i < j`` (in that order) of
    points closer than ``within_m`` whose groups share no camera, and their
    distances (:func:`~opticap.correspondence._windows.close_pairs`)."""
    n, n_cam = groups.shape
    i_s, j_s, dist = close_pairs(points, np.arange(n), within_m)
    keep = np.ones(len(i_s), np.bool_)
    for q in range(len(i_s)):
        for c in range(n_cam):
            if groups[i_s[q], c] >= 0 and groups[j_s[q], c] >= 0:
                keep[q] = False
                break
    return i_s[keep], j_s[keep], dist[keep]


@numba.njit(cache=True, nogil=True)
def large_for_camera(
    camera: I8, area: F8, n_cam: int, ratio: float
) -> B1:  # pragma: no cover - compiled
    """Blobs larger than ``ratio`` times their camera's median area (of the finite
    areas, in cameras with three or more)."""
    out = np.zeros(len(camera), np.bool_)
    for c in range(n_cam):
        sel = (camera == c) & np.isfinite(area)
        if np.count_nonzero(sel) >= 3:
            limit = ratio * np.median(area[sel])
            for i in range(len(camera)):
                if sel[i] and area[i] > limit:
                    out[i] = True
    return out


@numba.njit(cache=True, nogil=True)
def assign(
    groups: I8, pred: I8, tri: TriArrays, remaining: I8, fit: F8, s: Settings
) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """Greedy global assignment of groups of three or more cameras (and predicted ones).

    Predicted groups come first, the best-fitting prediction first; then by
    cameras (more first) and residual (:func:`greedy_groups`). ``remaining``
    (per blob, how many more points it may explain) is updated in place.
    Returns the groups taken (their blobs) and their predictions.
    """
    G, C = groups.shape
    near = np.empty(G, np.bool_)
    per = np.empty((G, C))
    for g in range(G):
        near[g] = (tri.flags[g] & s.near_flag) != 0
        for c in range(C):
            per[g, c] = finite_or(tri.per_camera_px[g, c], 0.0, MAX_FLOAT, -MAX_FLOAT)
    cand = Candidates(groups, pred, used_counts(groups), near, fit, tri.residual_px, per)
    chosen, kept = greedy_groups(cand, remaining, s.min_cameras)
    return kept, pred[chosen]


#: Each blob seeds groups from at most this many of its best epipolar candidates.
SEEDS_PER_BLOB = 3


@numba.njit(cache=True, nogil=True)
def _stable_order(keys: F8, order: I8) -> I8:  # pragma: no cover
    """``order`` sorted stably by ``keys[order]``."""
    return order[np.argsort(keys[order], kind="mergesort")]


@numba.njit(cache=True, nogil=True)
def best_seeds(u: I8, v: I8, gap: F8) -> I8:  # pragma: no cover - compiled
    """Seeds among the ``SEEDS_PER_BLOB`` closest-meeting ones of either of their blobs.

    A marker seen by C cameras yields C(C-1)/2 seed pairs that all grow into the
    same group; a few per blob find it, and the cost stops growing with the
    square of C. Of equally close ones, the first.
    """
    n = len(u)
    if n <= SEEDS_PER_BLOB * 2:
        return np.arange(n)
    keep = np.zeros(n, np.bool_)
    by_gap = _stable_order(gap, np.arange(n))
    for end in (u, v):
        order = _stable_order(end.astype(np.float64), by_gap)
        rank = 0
        for k in range(n):
            if k > 0 and end[order[k]] != end[order[k - 1]]:
                rank = 0
            if rank < SEEDS_PER_BLOB:
                keep[order[k]] = True
            rank += 1
    return np.flatnonzero(keep)


@numba.njit(cache=True, nogil=True)
def unique_rows(a: I8) -> I8:  # pragma: no cover - compiled
    """``np.unique(a, axis=0)``: the distinct rows, in lexicographic order."""
    n, C = a.shape
    order = np.arange(n)
    for c in range(C - 1, -1, -1):
        order = order[np.argsort(a[order, c], kind="mergesort")]
    out = np.empty_like(a)
    k = 0
    for i in range(n):
        r = order[i]
        if k > 0:
            same = True
            for c in range(C):
                if a[r, c] != out[k - 1, c]:
                    same = False
                    break
            if same:
                continue
        out[k] = a[r]
        k += 1
    return out[:k]


@numba.njit(cache=True, nogil=True)
def prediction_radius(sigma: F8, depth: F8, focal: F8, s: Settings) -> F8:  # pragma: no cover
    """(P, C) gate radius, px, around projected predictions of uncertainty ``sigma``
    (P,) metres at camera depths ``depth`` (C, P): ``predict_px`` plus three times
    the projected uncertainty, at most ``predict_max_px``."""
    n_cam, n = depth.shape
    radius = np.empty((n, n_cam))
    for p in range(n):
        for c in range(n_cam):
            sigma_px = (sigma[p] * focal[c]) / depth[c, p]
            r = s.predict_px + 3.0 * finite_or(sigma_px, 0.0, 0.0, -MAX_FLOAT)
            radius[p, c] = min(r, s.predict_max_px)
    return radius
