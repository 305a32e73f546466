"""Compiled polish of the matcher's result (:mod:`._match_kernels`): each camera's blobs
reassigned to the frame's points where it lowers the residuals, blobs whose size
disagrees left out of the solve, merged blobs deblended, duplicates joined.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from opticap.correspondence._assignment import assign_allowed
from opticap.correspondence._match_records import CameraPoints, PolishPoints, Settings, SizeRef
from opticap.correspondence._match_search import NOT_ALLOWED, duplicate_pairs
from opticap.correspondence._match_solve import (
    MAX_FLOAT,
    blob_size,
    copy_tri,
    copy_tri_row,
    empty_tri,
    finite_or,
    put_tri_rows,
    solve,
    take,
    used_counts,
)
from opticap.correspondence._records import FrameBlobs, RigArrays, TriArrays
from opticap.correspondence._windows import by_x, window
from opticap.correspondence.triangulate import project_kernel, solve_kernel
from opticap.model.arrays import B1, F8, I8


@numba.njit(cache=True, nogil=True)
def hidden_points(
    xy: F8, depth: F8, ok: B1, front: B1, hide2: float
) -> B1:  # pragma: no cover - compiled
    """Points (of ``ok``) within ``sqrt(hide2)`` px of a nearer ``front`` point of
    ``ok``: hidden behind it in this camera. The ``front`` points are sorted
    by x, so that a point looks only at those in its x window."""
    n_points = len(xy)
    hidden = np.zeros(n_points, np.bool_)
    order, xs = by_x(xy[:, 0], np.flatnonzero(ok & front))
    for i in range(n_points):
        if not ok[i]:
            continue
        lo, hi = window(xs, xy[i, 0], np.sqrt(hide2))
        for j in order[lo:hi]:
            if depth[j] < depth[i]:
                dx, dy = xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]
                if dx * dx + dy * dy < hide2:
                    hidden[i] = True
                    break
    return hidden


@numba.njit(cache=True, nogil=True)
def polish_edges(
    blob_xy: F8, blob: I8, may_merge: B1, points: CameraPoints, gate: float, hide2: float
) -> tuple[I8, I8, F8]:  # pragma: no cover - compiled
    """One camera's allowed (blob slot, point) pairs for ``Matcher._polish`` and
    their costs, px: slot, point and cost arrays, by slot.

    ``blob`` holds each slot's blob (a merged blob once per marker it may hold),
    ``blob_xy`` each slot's position, ``points`` the points' projections
    (``xy``, ``depth``) and ``current`` blobs in this camera. A point (of
    ``ok``) hidden behind a nearer ``front`` point
    (:func:`hidden_points`) may take only slots of blobs that ``may_merge``; the
    blobs hidden points held are allowed to every point within 1.5 gates, as a
    point's own blob is; other pairs within a gate. The points are sorted by x,
    so that a slot looks only at those in its x window: the work grows with
    the pairs near each other, not with all pairs.
    """
    xy, depth, ok, front, current = points.xy, points.depth, points.ok, points.front, points.current
    n_slots, n_points = len(blob), len(xy)
    hidden = hidden_points(xy, depth, ok, front, hide2)
    given_up = np.zeros(n_slots, np.bool_)
    if n_slots:
        held = np.zeros(blob.max() + 1, np.bool_)  # blobs that hidden points held
        for k in range(n_points):
            if hidden[k] and 0 <= current[k] < len(held):
                held[current[k]] = True
        for r in range(n_slots):
            given_up[r] = held[blob[r]]
    order, xs = by_x(xy[:, 0], np.flatnonzero(ok))
    size = 4 * (n_slots + 1)
    e_r, e_k, e_d = np.empty(size, np.int64), np.empty(size, np.int64), np.empty(size)
    n = 0
    for r in range(n_slots):
        lo, hi = window(xs, blob_xy[r, 0], 1.5 * gate)
        for k in order[lo:hi]:
            if hidden[k] and not may_merge[r]:
                continue
            dx, dy = blob_xy[r, 0] - xy[k, 0], blob_xy[r, 1] - xy[k, 1]
            d = np.sqrt(dx * dx + dy * dy)
            if d <= gate or ((current[k] == blob[r] or given_up[r]) and d <= 1.5 * gate):
                if n == size:
                    size *= 2
                    e_r = np.concatenate((e_r, np.empty(size - n, np.int64)))
                    e_k = np.concatenate((e_k, np.empty(size - n, np.int64)))
                    e_d = np.concatenate((e_d, np.empty(size - n)))
                e_r[n], e_k[n], e_d[n] = r, k, d
                n += 1
    return e_r[:n], e_k[:n], e_d[:n]


@numba.njit(cache=True, nogil=True)
def camera_slots(
    blob_xy: F8,
    starts: I8,
    capacity: I8,
    points: PolishPoints,
    c: int,
    gate: float,
    hide2: float,
) -> tuple[
    I8, I8, I8, F8
]:  # fmt: skip  # pragma: no cover - compiled
    """Camera ``c``'s blob slots (a merged blob once per marker it may hold) and
    their allowed (slot, point) pairs with costs for ``Matcher._polish``
    (:func:`polish_edges`)."""
    lo, hi = starts[c], starts[c + 1]
    blob = np.repeat(np.arange(lo, hi), capacity[lo:hi])
    seen = CameraPoints(
        np.ascontiguousarray(points.xy[c]), np.ascontiguousarray(points.depth[c]),
        points.valid & (points.depth[c] > 0), np.ascontiguousarray(points.front[:, c]),
        np.ascontiguousarray(points.groups[:, c]),
    )  # fmt: skip
    e_r, e_k, e_d = polish_edges(blob_xy[blob], blob, capacity[blob] > 1, seen, gate, hide2)
    return blob, e_r, e_k, e_d


@numba.njit(cache=True, nogil=True)
def _polish_cameras(
    blob_xy: F8,
    starts: I8,
    capacity: I8,
    points: PolishPoints,
    gate: float,
    hide2: float,
    solve: bool,
) -> tuple[I8, B1]:  # pragma: no cover - compiled
    """:func:`polish_pass`, and with ``solve`` :func:`polish`: each camera's slots and
    allowed pairs made once, settled one-to-one or by the assignment solve."""
    groups, valid, depth = points.groups, points.valid, points.depth
    out = groups.copy()
    n_points = groups.shape[0]
    to_solve = np.zeros(groups.shape[1], np.bool_)
    for c in range(groups.shape[1]):
        if starts[c + 1] == starts[c] or not (valid & (depth[c] > 0)).any():
            continue
        blob, e_r, e_k, e_d = camera_slots(blob_xy, starts, capacity, points, c, gate, hide2)
        out[:, c] = -1
        if len(blob) == 0:
            continue
        per_slot = np.bincount(e_r, minlength=len(blob))
        per_point = np.bincount(e_k, minlength=n_points)
        if per_slot.max() <= 1 and per_point.max() <= 1:
            for q in range(len(e_r)):  # one-to-one: the pairs are the assignment
                out[e_k[q], c] = blob[e_r[q]]
            continue
        to_solve[c] = True
        if solve:  # each connected piece of the pairs solved apart
            r, k = assign_allowed(len(blob), n_points, e_r, e_k, e_d, NOT_ALLOWED)
            for q in range(len(r)):
                out[k[q], c] = blob[r[q]]
    return out, to_solve


@numba.njit(cache=True, nogil=True)
def polish_pass(
    blob_xy: F8, starts: I8, capacity: I8, points: PolishPoints, gate: float, hide2: float
) -> tuple[I8, B1]:  # pragma: no cover - compiled
    """``Matcher._polish`` for every camera whose allowed (slot, point) pairs
    (:func:`polish_edges`) are one-to-one: then those pairs are the assignment.

    Returns the polished groups and, per camera, whether it still needs the
    assignment solve (its column then left at -1). A camera without blobs or
    without a point in front of it keeps its column.
    """
    return _polish_cameras(blob_xy, starts, capacity, points, gate, hide2, False)


@numba.njit(cache=True, nogil=True)
def polish(
    blob_xy: F8, starts: I8, capacity: I8, points: PolishPoints, gate: float, hide2: float
) -> I8:  # pragma: no cover - compiled
    """``Matcher._polish``: each camera's blobs given to the points that predict them
    best. Cameras whose allowed pairs are one-to-one are settled as
    :func:`polish_pass` settles them; the others (a blob or a point with two
    allowed partners) by the minimum-cost assignment of their allowed slots and
    points."""
    return _polish_cameras(blob_xy, starts, capacity, points, gate, hide2, True)[0]


@numba.njit(cache=True, nogil=True)
def size_outliers(
    fr: FrameBlobs, groups: I8, tri: TriArrays, rig: RigArrays, s: Settings, size_ref: SizeRef
) -> tuple[I8, TriArrays]:  # pragma: no cover - compiled
    """Leave out of each point's solve the blobs whose size disagrees (``size_tol``).

    The marker's diameter seen by camera c is ``depth * sqrt(area) / focal``
    up to a constant (:func:`blob_size`); the camera whose estimate is
    furthest from the median of the point's cameras (or, where ``size_ref`` is
    found, from the frame's marker size) leaves while it is more than ``size_tol``
    off (or four times the sizes' median deviation, where they are noisier:
    lossy video's chroma blocks make areas coarse; with ``size_ref``, four
    times its spread) and three or more cameras are left before it goes. A
    drop that would leave the point invalid or at a near-baseline angle is
    undone. Returns the groups and their triangulation (the same arrays where
    nothing changed).
    """
    G, C = groups.shape
    if s.size_tol == 0 or G == 0:
        return groups, tri
    n = used_counts(groups)
    many = np.flatnonzero(tri.valid & (n >= 3))
    if len(many) == 0:
        return groups, tri
    sub = groups[many]
    size = np.full((len(many), C), np.nan)
    for k in range(len(many)):
        for c in range(C):
            b = sub[k, c]
            if b >= 0:
                size[k, c] = blob_size(rig, c, tri.points_world[many[k]], fr.area[b])
    limit = math.log1p(s.size_tol)
    if size_ref.found:
        limit = max(limit, 4.0 * size_ref.spread)
    changed = np.zeros(len(many), np.bool_)
    dev = np.empty((len(many), C))
    judge = np.empty(len(many), np.int64)
    known = np.empty(C)
    first = True
    for _ in range(C - 2):
        n_judge = 0
        for k in range(len(many)):
            n_known = 0
            for c in range(C):
                if np.isfinite(size[k, c]):
                    known[n_known] = size[k, c]
                    n_known += 1
            if n_known < 3:
                continue
            if size_ref.found:
                scale = size_ref.size
            else:
                row = np.sort(known[:n_known])
                scale = 0.5 * (row[(n_known - 1) // 2] + row[n_known // 2])
            for c in range(C):
                d = np.abs(np.log(size[k, c] / scale))
                dev[n_judge, c] = d if np.isfinite(d) else -1.0
            judge[n_judge] = k
            n_judge += 1
        if n_judge == 0:
            break
        if not size_ref.found and first:
            spread_now = dev[:n_judge].ravel()
            spread_now = spread_now[spread_now >= 0]
            if len(spread_now) >= 10:
                limit = max(limit, 4.0 * np.median(spread_now))
        first = False
        any_off = False
        for j in range(n_judge):
            worst = np.argmax(dev[j])
            if dev[j, worst] > limit:
                any_off = True
                k = judge[j]
                sub[k, worst] = -1
                size[k, worst] = np.nan
                changed[k] = True
        if not any_off:
            break
    rows = np.flatnonzero(changed)
    if len(rows) == 0:
        return groups, tri
    new = solve(fr.xy, sub[rows], rig, s)
    groups = groups.copy()
    out = copy_tri(tri)
    for k in range(len(rows)):
        if not new.valid[k] or (new.flags[k] & s.near_flag) != 0:
            continue
        g = many[rows[k]]
        groups[g] = sub[rows[k]]
        copy_tri_row(out, g, new, k)
    return groups, out


@numba.njit(cache=True, nogil=True)
def needs_deblend(groups: I8, merged_like: B1, capacity: I8) -> bool:  # pragma: no cover - compiled
    """Whether a point uses a blob of two merged markers (and another point is there)."""
    if groups.shape[0] < 2:
        return False
    for g in range(groups.shape[0]):
        for c in range(groups.shape[1]):
            b = groups[g, c]
            if b >= 0 and merged_like[b] and capacity[b] == 2:
                return True
    return False


@numba.njit(cache=True, nogil=True)
def deblend_points(
    fr: FrameBlobs, groups: I8, tri: TriArrays, rig: RigArrays, s: Settings, camera_px: float
) -> TriArrays:  # pragma: no cover - compiled
    """``Matcher._deblend``: each point's own image out of a blob it shares with
    one other point.

    A blob of two merged markers is centred between their images, each
    weighing by its apparent area (``1 / depth^2``): with the other marker's
    image ``q`` (its point projected), this one's is ``c + (w_q / w_p) (c - q)``.
    The other point is the one projected within the blob's reach (its radius
    from its area, at least ``reproject_px``), if only one is. Two points on
    one blob are corrected in turn, three rounds. A point keeps the correction
    when its solve stays valid and its residual drops, or stays within
    ``camera_px``. Returns the triangulation (the same where nothing was kept).
    """
    blob_xy, merged_like, capacity, area = fr.xy, fr.merged_like, fr.capacity, fr.area
    reproject_px, P = s.reproject_px, rig.P
    G, C = groups.shape
    if not needs_deblend(groups, merged_like, capacity):
        return tri
    n_merged = 0
    for g in range(G):
        for c in range(C):
            b = groups[g, c]
            if b >= 0 and merged_like[b] and capacity[b] == 2:
                n_merged += 1
    pts = np.empty(n_merged, np.int64)
    cams = np.empty(n_merged, np.int64)
    reach = np.empty(n_merged)
    q = 0
    for g in range(G):
        for c in range(C):
            b = groups[g, c]
            if b >= 0 and merged_like[b] and capacity[b] == 2:
                pts[q], cams[q] = g, c
                r = np.sqrt(area[b] / np.pi)
                reach[q] = reproject_px if np.isnan(r) or r < reproject_px else r
                q += 1
    xy = np.full((G, C, 2), np.nan)
    for g in range(G):
        for c in range(C):
            if groups[g, c] >= 0:
                xy[g, c, 0] = blob_xy[groups[g, c], 0]
                xy[g, c, 1] = blob_xy[groups[g, c], 1]
    touched = np.unique(pts)
    cur = copy_tri(tri)
    for _ in range(3):
        proj, depth = project_kernel(P, cur.points_world)
        new_xy = xy.copy()
        moved = False
        for q in range(n_merged):
            i, c, b = pts[q], cams[q], groups[pts[q], cams[q]]
            j, n_near = -1, 0
            for k in range(G):
                if k == i:
                    continue
                dx, dy = proj[c, k, 0] - blob_xy[b, 0], proj[c, k, 1] - blob_xy[b, 1]
                if finite_or(np.sqrt(dx * dx + dy * dy), np.inf, MAX_FLOAT, -MAX_FLOAT) <= reach[q]:
                    j = k
                    n_near += 1
            if n_near != 1 or not depth[c, i] > 0:
                continue
            ratio = math.pow(depth[c, i] / depth[c, j], 2.0)  # w_q / w_p
            new_xy[i, c, 0] = blob_xy[b, 0] + ratio * (blob_xy[b, 0] - proj[c, j, 0])
            new_xy[i, c, 1] = blob_xy[b, 1] + ratio * (blob_xy[b, 1] - proj[c, j, 1])
            moved = True
        if not moved:
            break
        xy = new_xy
        n = len(touched)
        sol = empty_tri(n, C)
        solve_kernel(
            np.ascontiguousarray(xy[touched]), P, rig.K, rig.R, s.iterations, s.min_angle_deg,
            s.near_flag, sol,
        )  # fmt: skip
        put_tri_rows(cur, touched, sol)
    keep = np.zeros(len(touched), np.bool_)
    for a in range(len(touched)):
        t = touched[a]
        old = finite_or(tri.residual_px[t], np.inf, MAX_FLOAT, -MAX_FLOAT)
        new = finite_or(cur.residual_px[t], np.inf, MAX_FLOAT, -MAX_FLOAT)
        keep[a] = cur.valid[t] and (new <= old or new <= camera_px)
    kept = touched[keep]
    out = copy_tri(tri)
    put_tri_rows(out, kept, take(cur, kept))
    return out


@numba.njit(cache=True, nogil=True)
def merge_duplicates(
    blob_xy: F8, groups: I8, pred: I8, tri: TriArrays, gate: float, rig: RigArrays, s: Settings
) -> tuple[I8, I8, TriArrays]:  # pragma: no cover
    """Join points closer than ``duplicate_m`` seen by different cameras: one marker.

    A marker whose blobs split between a group and a leftover pair would
    otherwise give two points a few millimetres apart. Nearest first, joined
    when the union still fits (residual within ``gate``); the joined point
    keeps a prediction either had. Returns the groups, their predictions and
    their triangulation (the same where nothing was joined).
    """
    G = groups.shape[0]
    if G < 2:
        return groups, pred, tri
    X = tri.points_world.copy()
    for g in range(G):
        for j in range(3):
            if np.isnan(X[g, j]):
                X[g, j] = 1e9
    i_s, j_s, d = duplicate_pairs(X, groups, s.duplicate_m)
    if len(i_s) == 0:
        return groups, pred, tri
    groups = groups.copy()
    alive = np.ones(G, np.bool_)
    for q in np.argsort(d, kind="mergesort"):  # nearest first
        i, j = i_s[q], j_s[q]
        if not (alive[i] and alive[j]):
            continue
        shared = False
        for c in range(groups.shape[1]):
            if groups[i, c] >= 0 and groups[j, c] >= 0:
                shared = True
        if shared:
            continue
        union = np.where(groups[i] >= 0, groups[i], groups[j]).reshape(1, -1)
        t = solve(blob_xy, union, rig, s)
        if not t.valid[0] or t.residual_px[0] > gate:
            continue
        keep, drop = (i, j) if pred[i] >= 0 or pred[j] < 0 else (j, i)
        groups[keep] = union[0]
        alive[drop] = False
    idx = np.flatnonzero(alive)
    groups, pred = groups[idx], pred[idx]
    return groups, pred, solve(blob_xy, groups, rig, s)


#: A contradicting view must have the point this far inside its image (share of its
#: width): ideal pixels near the border may lie outside the distorted image.
_INSIDE_SHARE = 0.05

#: ... and two blobs within this many radii of the merged image around its projection,
#: on either side of it (the markers seen apart, the point half-way between them): a
#: marker the body hides shows nothing there, or neighbours that do not straddle it.
_APART_RADII = 3.0


@numba.njit(cache=True, nogil=True, inline="always")
def image_reach(area: float, floor_px: float) -> float:  # pragma: no cover - compiled
    """How far from a blob's centre a marker on it may project: the radius of its area,
    at least ``floor_px`` (which an unknown, NaN, area keeps)."""
    r = math.sqrt(area / math.pi)
    return r if r > floor_px else floor_px


@numba.njit(cache=True, nogil=True, inline="always")
def _straddled(xy: F8, near: I8, x: float, y: float, within_px: float) -> bool:
    """Whether two of the blobs ``near`` have their mid-point within ``within_px`` of (x, y)."""
    for i in range(len(near)):
        for j in range(i + 1, len(near)):
            mx = 0.5 * (xy[near[i], 0] + xy[near[j], 0]) - x
            my = 0.5 * (xy[near[i], 1] + xy[near[j], 1]) - y
            if mx * mx + my * my <= within_px * within_px:
                return True
    return False


@numba.njit(cache=True, nogil=True, inline="always")
def _contradicts(fr: FrameBlobs, c: int, x: float, y: float, around: float, s: Settings) -> bool:
    """Whether camera ``c`` shows no blob at (x, y) but two around it, on either side."""
    near = np.empty(fr.starts[c + 1] - fr.starts[c], np.int64)
    n_near = 0
    for b in range(fr.starts[c], fr.starts[c + 1]):
        reach = image_reach(fr.area[b], s.reproject_px)
        dx, dy = fr.xy[b, 0] - x, fr.xy[b, 1] - y
        d2 = dx * dx + dy * dy
        if d2 <= reach * reach:
            return False
        if d2 <= around * around:
            near[n_near] = b
            n_near += 1
    return _straddled(fr.xy, near[:n_near], x, y, s.reproject_px)


@numba.njit(cache=True, nogil=True, inline="always")
def contradicted(fr: FrameBlobs, groups: I8, tri: TriArrays, rig: RigArrays, s: Settings) -> B1:
    """Points of two cameras with a merged blob that ``s.contradict_views`` views
    contradict (``MatchSettings.contradict_views``): no blob where the point
    projects, and two around it on either side of it."""
    G, C = groups.shape
    out = np.zeros(G, np.bool_)
    if s.contradict_views <= 0 or C <= 2:
        return out
    # The candidates, and the radius of their merged images (their markers lie within).
    judged = np.empty(G, np.int64)
    around = np.empty(G)
    n = 0
    for g in range(G):
        if not tri.valid[g] or tri.n_cameras[g] != 2:
            continue
        radius = -1.0
        for c in range(C):
            b = groups[g, c]
            if b >= 0 and fr.merged_like[b]:
                radius = max(radius, image_reach(fr.area[b], s.reproject_px))
        if radius > 0:
            judged[n] = g
            around[n] = _APART_RADII * radius
            n += 1
    if n == 0:
        return out
    xy, _ = project_kernel(rig.P, tri.points_world[judged[:n]])  # NaN behind a camera
    for k in range(n):
        g = judged[k]
        empty = 0
        for c in range(C):
            if groups[g, c] >= 0:
                continue
            x, y = xy[c, k, 0], xy[c, k, 1]
            m = _INSIDE_SHARE * rig.sizes[c, 0]
            if not (m <= x <= rig.sizes[c, 0] - m and m <= y <= rig.sizes[c, 1] - m):
                continue
            if _contradicts(fr, c, x, y, around[k], s):
                empty += 1
        out[g] = empty >= s.contradict_views
    return out
