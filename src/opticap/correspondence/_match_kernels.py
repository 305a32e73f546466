"""Compiled stages of :meth:`opticap.correspondence.match.Matcher.match_frame` (``Matcher`` below).

The stages take a few records (:class:`typing.NamedTuple`, fields read by name):
the frame's usable blobs, sorted by camera (:class:`~opticap.correspondence._records.FrameBlobs`,
from :func:`frame_blobs`), the rig (:class:`~opticap.correspondence._records.RigArrays`), a
triangulation, one row per group (:class:`~opticap.correspondence._records.TriArrays`), the
matcher's settings and flags, built once (:class:`Settings`), and the frame's
residual gates and marker size (:class:`Gates`, :class:`SizeRef`), found by the
first stage that can. In the order ``Matcher.match_frame`` calls them:

1. predictions (:func:`predicted_stage`): each takes the nearest blob per camera;
   the groups are triangulated, refined (:func:`refine`) and assigned first;
2. epipolar candidates and groups (:func:`geometry_stage`): candidate pairs among
   the blobs left, grown by the nearest blob of every other camera, triangulated,
   refined and assigned greedily (:func:`assign`);
3. leftovers: merged blobs explained (:func:`explain_merged`), blobs held for
   predictions (:func:`held_blobs`), two-camera points (:func:`leftover_pairs`)
   and merged pairs (:func:`merged_pairs`);
4. the result (:func:`result_stage`): duplicates joined, blobs polished, off-size
   blobs left out of the solve, merged blobs deblended.

Each makes the choices of the NumPy code it replaced, in the same arithmetic
order, so that a frame's points come out bit for bit the same;
``tests/test_match_compiled.py`` checks each against the original, kept there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from opticap.correspondence._assignment import assign_allowed
from opticap.correspondence._records import BlobTable, FrameBlobs, RigArrays, TriArrays
from opticap.correspondence._windows import by_x, window
from opticap.correspondence.triangulate import project_kernel, rays_kernel, solve_kernel

__all__: list[str] = []

_F8 = NDArray[np.float64]


class Settings(NamedTuple):
    """What the compiled stages need of :class:`opticap.correspondence.match.MatchSettings`, the rig
    and the flags; built once by the Matcher. Pixels are ideal px."""

    iterations: int
    min_angle_deg: float
    near_flag: int  # PointFlag.NEAR_BASELINE
    reject_px: float
    reject_sigma: float
    has_pair_px: bool
    pair_px: float
    predict_px: float
    predict_max_px: float
    size_tol: float
    min_cameras: int
    mean_focal: float  # px
    epipolar_px: float
    reproject_px: float
    duplicate_m: float
    hide2_px2: float  # hide_px squared
    deblend: bool
    rule: int  # the two-camera ambiguity rule, RULE_RESIDUAL, RULE_ORDER or RULE_SKIP
    merged_flag: int  # BlobFlag.MERGED
    merged_area_ratio: float
    from_merged: int  # PointFlag.FROM_MERGED
    predicted_aid: int  # PointFlag.PREDICTED_AID


class Gates(NamedTuple):
    """The frame's residual gates, ideal px (:func:`find_gates`)."""

    found: bool
    camera_px: float  # a camera's residual in a group
    pair_px: float  # a two-camera point's residual


class SizeRef(NamedTuple):
    """The frame's marker size (:func:`size_reference`): ``found`` with ten or more
    blobs to judge by."""

    found: bool
    size: float  # the median of depth * sqrt(area) / focal (metres, up to a constant)
    spread: float  # the median |log| deviation of the blobs' sizes from it


class Taken(NamedTuple):
    """What :func:`predicted_stage` gives: the groups taken, their predictions, and the
    gates and marker size it found."""

    groups: NDArray[np.int64]  # (K, C) blobs, -1 for none
    prediction: NDArray[np.int64]  # (K,) the prediction of each
    gates: Gates
    size_ref: SizeRef


class Grown(NamedTuple):
    """What :func:`geometry_stage` gives: the groups taken and their predictions (-1),
    the refined groups that passed and the epipolar pairs (for the two-camera step),
    the gates and the marker size."""

    groups: NDArray[np.int64]  # (K, C)
    prediction: NDArray[np.int64]  # (K,)
    candidates: NDArray[np.int64]  # (G, C)
    seed_pairs: NDArray[np.int64]  # (Q, 2) blob pairs
    gates: Gates
    size_ref: SizeRef


class FrameResult(NamedTuple):
    """The frame's points (:func:`assemble`)."""

    blob_rows: NDArray[np.int64]  # (K, C) rows of the blob table, -1 for none
    prediction: NDArray[np.int64]  # (K,) -1 for none
    tri: TriArrays
    unused_rows: NDArray[np.int64]  # (U,) rows given that no point explains


class Candidates(NamedTuple):
    """Groups competing in :func:`greedy_groups`, one row each."""

    groups: NDArray[np.int64]  # (G, C) blobs, -1 for none
    prediction: NDArray[np.int64]  # (G,) -1 for none
    n_used: NDArray[np.int64]  # (G,) cameras
    near: NDArray[np.bool_]  # (G,) near a baseline
    fit: _F8  # (G,) how near its prediction (0 for none)
    residual_px: _F8  # (G,)
    per_camera_px: _F8  # (G, C) finite


class PolishPoints(NamedTuple):
    """The frame's points as :func:`polish` takes them."""

    xy: _F8  # (C, P, 2) projections, ideal px
    depth: _F8  # (C, P) metres
    valid: NDArray[np.bool_]  # (P,)
    front: NDArray[np.bool_]  # (P, C) seen by two other cameras: may hide one behind it
    groups: NDArray[np.int64]  # (P, C) blobs, -1 for none


class CameraPoints(NamedTuple):
    """The frame's points as one camera sees them (:func:`polish_edges`)."""

    xy: _F8  # (P, 2) projections, ideal px
    depth: _F8  # (P,) metres
    ok: NDArray[np.bool_]  # (P,) valid and in front
    front: NDArray[np.bool_]  # (P,)
    current: NDArray[np.int64]  # (P,) each point's blob in this camera, -1 for none


#: Added to a merged-looking blob's residual when choosing which camera leaves a group.
MERGED_FIRST_PX = 1e6
#: ... and to a blob whose size disagrees with the group's (after the merged ones).
SIZE_FIRST_PX = 1e5


@numba.njit(cache=True, nogil=True)
def solve_rows(
    blob_xy: _F8,
    groups: NDArray[np.int64],
    rows: NDArray[np.int64],
    rig: RigArrays,
    s: Settings,
    out: TriArrays,
) -> None:  # pragma: no cover - compiled
    """Triangulate ``groups[rows]`` (rows of ``blob_xy``, -1 for none) into those rows
    of ``out`` (as :func:`opticap.correspondence.triangulate.triangulate_groups`)."""
    n, C = len(rows), groups.shape[1]
    xy = np.full((n, C, 2), np.nan)
    for k in range(n):
        for c in range(C):
            b = groups[rows[k], c]
            if b >= 0:
                xy[k, c, 0] = blob_xy[b, 0]
                xy[k, c, 1] = blob_xy[b, 1]
    sol = TriArrays(
        np.empty((n, 3)), np.empty(n), np.empty((n, C)), np.empty(n), np.empty(n, np.int16),
        np.empty(n), np.empty(n, np.uint8), np.empty(n, np.bool_),
    )  # fmt: skip
    solve_kernel(xy, rig.P, rig.K, rig.R, s.iterations, s.min_angle_deg, s.near_flag, sol)
    for k in range(n):
        g = rows[k]
        for j in range(3):
            out.points_world[g, j] = sol.points_world[k, j]
        for c in range(C):
            out.per_camera_px[g, c] = sol.per_camera_px[k, c]
        out.residual_px[g] = sol.residual_px[k]
        out.residual_mm[g] = sol.residual_mm[k]
        out.n_cameras[g] = sol.n_cameras[k]
        out.ray_angle_deg[g] = sol.ray_angle_deg[k]
        out.flags[g] = sol.flags[k]
        out.valid[g] = sol.valid[k]


@numba.njit(cache=True, nogil=True, inline="always")
def _depth(P: _F8, c: int, x0: float, x1: float, x2: float) -> float:  # pragma: no cover
    """Camera ``c``'s depth of a point, as :func:`.triangulate.project_kernel`."""
    return P[c, 2, 0] * x0 + P[c, 2, 1] * x1 + P[c, 2, 2] * x2 + P[c, 2, 3]


@numba.njit(cache=True, nogil=True)
def deviant_camera(
    groups: NDArray[np.int64],
    g: int,
    points: _F8,
    area: _F8,
    rig: RigArrays,
    size_ref: SizeRef,
    limit: float,
) -> int:  # pragma: no cover - compiled
    """Group ``g``'s camera whose blob's size disagrees most, or -1.

    The size camera ``c``'s blob gives is ``depth * sqrt(area) / focal``; with
    three or more known, the one furthest (``|log|``) from their median (or,
    where ``size_ref`` is found, from the frame's marker size) when more than
    ``limit`` off.
    """
    P, focal = rig.P, rig.focal
    C = groups.shape[1]
    size = np.full(C, np.nan)
    x0, x1, x2 = points[g, 0], points[g, 1], points[g, 2]
    n_known = 0
    for c in range(C):
        b = groups[g, c]
        if b >= 0:
            size[c] = _depth(P, c, x0, x1, x2) * np.sqrt(area[b]) / focal[c]
            if np.isfinite(size[c]):
                n_known += 1
    if n_known < 3:
        return -1
    if size_ref.found:
        scale = size_ref.size
    else:
        known = np.empty(n_known)
        k = 0
        for c in range(C):
            if np.isfinite(size[c]):
                known[k] = size[c]
                k += 1
        known.sort()
        scale = 0.5 * (known[(n_known - 1) // 2] + known[n_known // 2])
    worst, worst_dev = -1, -np.inf
    for c in range(C):
        dev = np.abs(np.log(size[c] / scale))
        if not np.isfinite(dev):
            dev = -1.0
        if dev > worst_dev:
            worst, worst_dev = c, dev
    return worst if worst_dev > limit else -1


@numba.njit(cache=True, nogil=True)
def refine(
    fr: FrameBlobs,
    groups: NDArray[np.int64],
    tri: TriArrays,
    rig: RigArrays,
    s: Settings,
    reject: float,
    size_ref: SizeRef,
) -> tuple[NDArray[np.int64], TriArrays]:  # pragma: no cover - compiled
    """Drop each group's worst camera while its residual exceeds ``reject`` (px);
    returns the groups and their triangulation (copies).

    A blob that may hold several markers goes first (the one of them with the
    largest residual): its centre lies between its markers, and with two such
    blobs among four cameras the least-squares point lies between them, where
    a right camera can show the largest residual. Next, in a group of three or
    more blobs of known area, the one whose size disagrees most
    (:func:`deviant_camera`): a blob cut by the body 2.5 px off pulled the point
    so that two right cameras left first, and the marker came out as two
    points. Where ``size_ref`` is found (the frame's marker size and spread,
    :func:`size_reference`), sizes are judged against the frame's marker instead
    of the group's median: of four cameras, two cut by the body make a median
    half-way, and neither looked off.
    """
    groups = groups.copy()
    out = _copy_tri(tri)
    per_camera_px = out.per_camera_px
    G, C = groups.shape
    limit = math.log1p(s.size_tol)
    if size_ref.found:
        limit = max(limit, 4.0 * size_ref.spread)
    redo = np.empty(G, np.int64)
    ranked = np.empty(C)
    for _ in range(C - 2):
        n_redo = 0
        for g in range(G):
            worst_px = -1.0
            n = 0
            for c in range(C):
                v = per_camera_px[g, c]
                if np.isfinite(v) and v > worst_px:
                    worst_px = v
                if groups[g, c] >= 0:
                    n += 1
            if worst_px > reject and n > 2:
                redo[n_redo] = g
                n_redo += 1
        if n_redo == 0:
            break
        for k in range(n_redo):
            g = redo[k]
            for c in range(C):
                v = per_camera_px[g, c]
                per = v if np.isfinite(v) else -1.0
                b = groups[g, c]
                if b >= 0 and fr.merged_like[b] and per >= 0:
                    per = per + MERGED_FIRST_PX
                ranked[c] = per
            if s.size_tol != 0:
                d = deviant_camera(groups, g, out.points_world, fr.area, rig, size_ref, limit)
                if d >= 0:
                    ranked[d] += SIZE_FIRST_PX
            groups[g, np.argmax(ranked)] = -1
        solve_rows(fr.xy, groups, redo[:n_redo], rig, s, out)
    return groups, out


@numba.njit(cache=True, nogil=True)
def epipolar_scan(
    xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    avail: NDArray[np.bool_],
    rig: RigArrays,
    eps: float,
    us: NDArray[np.int64],
    vs: NDArray[np.int64],
    write: bool,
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


def epipolar_candidates(
    xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    avail: NDArray[np.bool_],
    rig: RigArrays,
    eps: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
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
    xy: NDArray[np.float64],
    depth: NDArray[np.float64],
    radius: NDArray[np.float64],
    blob_xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    avail: NDArray[np.bool_],
) -> NDArray[np.int64]:  # pragma: no cover - compiled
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
def hidden_points(
    xy: _F8, depth: _F8, ok: NDArray[np.bool_], front: NDArray[np.bool_], hide2: float
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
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
    blob_xy: _F8,
    blob: NDArray[np.int64],
    may_merge: NDArray[np.bool_],
    points: CameraPoints,
    gate: float,
    hide2: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], _F8]:  # pragma: no cover - compiled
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
    blob_xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    capacity: NDArray[np.int64],
    points: PolishPoints,
    c: int,
    gate: float,
    hide2: float,
) -> tuple[
    NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]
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
    blob_xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    capacity: NDArray[np.int64],
    points: PolishPoints,
    gate: float,
    hide2: float,
    solve: bool,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:  # pragma: no cover - compiled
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
    blob_xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    capacity: NDArray[np.int64],
    points: PolishPoints,
    gate: float,
    hide2: float,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:  # pragma: no cover - compiled
    """``Matcher._polish`` for every camera whose allowed (slot, point) pairs
    (:func:`polish_edges`) are one-to-one: then those pairs are the assignment.

    Returns the polished groups and, per camera, whether it still needs the
    assignment solve (its column then left at -1). A camera without blobs or
    without a point in front of it keeps its column.
    """
    return _polish_cameras(blob_xy, starts, capacity, points, gate, hide2, False)


@numba.njit(cache=True, nogil=True)
def polish(
    blob_xy: NDArray[np.float64],
    starts: NDArray[np.int64],
    capacity: NDArray[np.int64],
    points: PolishPoints,
    gate: float,
    hide2: float,
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    """``Matcher._polish``: each camera's blobs given to the points that predict them
    best. Cameras whose allowed pairs are one-to-one are settled as
    :func:`polish_pass` settles them; the others (a blob or a point with two
    allowed partners) by the minimum-cost assignment of their allowed slots and
    points."""
    return _polish_cameras(blob_xy, starts, capacity, points, gate, hide2, True)[0]


@numba.njit(cache=True, nogil=True)
def greedy_groups(
    cand: Candidates, remaining: NDArray[np.int64], min_cameras: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover - compiled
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
    points: NDArray[np.float64], groups: NDArray[np.int64], within_m: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:  # pragma: no cover
    """``Matcher._merge_duplicates``' candidates: pairs ``i < j`` (in that order) of
    points closer than ``within_m`` whose groups share no camera, and their
    distances. The points are sorted by x, so that a point looks only at those
    within ``within_m`` in x."""
    n, n_cam = groups.shape
    order, xs = by_x(points[:, 0], np.arange(n))
    i_l, j_l, d_l = [0], [0], [0.0]  # typed; the first entries dropped below
    for i in range(n):
        lo, hi = window(xs, points[i, 0], within_m)
        for j in order[lo:hi]:
            if j <= i:
                continue
            dx = points[i, 0] - points[j, 0]
            dy = points[i, 1] - points[j, 1]
            dz = points[i, 2] - points[j, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if not d < within_m:
                continue
            shared = False
            for c in range(n_cam):
                if groups[i, c] >= 0 and groups[j, c] >= 0:
                    shared = True
                    break
            if not shared:
                i_l.append(i)
                j_l.append(int(j))
                d_l.append(d)
    i_s, j_s = np.array(i_l[1:], np.int64), np.array(j_l[1:], np.int64)
    dist = np.array(d_l[1:])
    by_pair = np.argsort(i_s * n + j_s, kind="mergesort")
    return i_s[by_pair], j_s[by_pair], dist[by_pair]


@numba.njit(cache=True, nogil=True)
def large_for_camera(
    camera: NDArray[np.int64], area: NDArray[np.float64], n_cam: int, ratio: float
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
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


# --------------------------------------------------------------------------- the frame's stages


_MAX = float(np.finfo(np.float64).max)


@numba.njit(cache=True, nogil=True, inline="always")
def _finite_or(x: float, nan: float, posinf: float, neginf: float) -> float:  # pragma: no cover
    """``np.nan_to_num`` of one value."""
    if np.isnan(x):
        return nan
    if x == np.inf:
        return posinf
    if x == -np.inf:
        return neginf
    return x


@numba.njit(cache=True, nogil=True)
def empty_tri(G: int, C: int) -> TriArrays:  # pragma: no cover - compiled
    """A triangulation of ``G`` groups, every row to be solved."""
    return TriArrays(
        np.full((G, 3), np.nan), np.full(G, np.nan), np.full((G, C), np.nan),
        np.full(G, np.nan), np.zeros(G, np.int16), np.full(G, np.nan),
        np.zeros(G, np.uint8), np.zeros(G, np.bool_),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def solve(
    blob_xy: _F8, groups: NDArray[np.int64], rig: RigArrays, s: Settings
) -> TriArrays:  # pragma: no cover - compiled
    """``Matcher._triangulate``: every group triangulated."""
    tri = empty_tri(groups.shape[0], groups.shape[1])
    solve_rows(blob_xy, groups, np.arange(groups.shape[0]), rig, s, tri)
    return tri


@numba.njit(cache=True, nogil=True, inline="always")
def _copy_row(dst: TriArrays, g: int, src: TriArrays, k: int) -> None:  # pragma: no cover
    """Row ``g`` of a triangulation's arrays set to row ``k`` of another's."""
    dst.points_world[g] = src.points_world[k]
    dst.residual_px[g] = src.residual_px[k]
    dst.per_camera_px[g] = src.per_camera_px[k]
    dst.residual_mm[g] = src.residual_mm[k]
    dst.n_cameras[g] = src.n_cameras[k]
    dst.ray_angle_deg[g] = src.ray_angle_deg[k]
    dst.flags[g] = src.flags[k]
    dst.valid[g] = src.valid[k]


@numba.njit(cache=True, nogil=True)
def take(tri: TriArrays, idx: NDArray[np.int64]) -> TriArrays:  # pragma: no cover - compiled
    """Rows ``idx`` of a triangulation."""
    return TriArrays(
        tri.points_world[idx], tri.residual_px[idx], tri.per_camera_px[idx],
        tri.residual_mm[idx], tri.n_cameras[idx], tri.ray_angle_deg[idx], tri.flags[idx],
        tri.valid[idx],
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _copy_tri(tri: TriArrays) -> TriArrays:  # pragma: no cover - compiled
    """A copy of a triangulation's arrays."""
    return TriArrays(
        tri.points_world.copy(), tri.residual_px.copy(), tri.per_camera_px.copy(),
        tri.residual_mm.copy(), tri.n_cameras.copy(), tri.ray_angle_deg.copy(),
        tri.flags.copy(), tri.valid.copy(),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _n_used(groups: NDArray[np.int64]) -> NDArray[np.int64]:  # pragma: no cover - compiled
    n = np.zeros(groups.shape[0], np.int64)
    for g in range(groups.shape[0]):
        for c in range(groups.shape[1]):
            if groups[g, c] >= 0:
                n[g] += 1
    return n


@numba.njit(cache=True, nogil=True)
def find_gates(
    groups: NDArray[np.int64], tri: TriArrays, fallback: bool, s: Settings
) -> Gates:  # pragma: no cover - compiled
    """The frame's residual gates: per camera and for a two-camera point, ideal px.

    Both follow the noise: from the median residual of the frame's candidate
    groups of three or more cameras (robust to the few wrong ones), capped by
    ``reject_px``; ``pair_px`` overrides the second. With fewer than ten such
    residuals: ``reject_px`` if ``fallback``, else not found.
    """
    n = _n_used(groups)
    per = tri.per_camera_px
    values = np.empty(per.size)
    res = np.empty(groups.shape[0])
    n_values = n_res = 0
    res_nan = False
    for g in range(groups.shape[0]):
        if n[g] >= 3:
            for c in range(groups.shape[1]):
                if np.isfinite(per[g, c]):
                    values[n_values] = per[g, c]
                    n_values += 1
            res[n_res] = tri.residual_px[g]
            res_nan |= np.isnan(tri.residual_px[g])
            n_res += 1
    if n_values < 10:
        if not fallback:
            return Gates(False, s.reject_px, s.reject_px)
        camera_px = pair_px = s.reject_px
    else:
        camera_px = min(s.reject_px, s.reject_sigma * np.median(values[:n_values]))
        # Python's min(a, NaN) is a (the median of residuals with a NaN is NaN).
        pair_px = s.reject_px if res_nan else min(s.reject_px, 3.5 * np.median(res[:n_res]))
    if s.has_pair_px:
        pair_px = s.pair_px
    return Gates(True, camera_px, pair_px)


@numba.njit(cache=True, nogil=True)
def blob_size(
    rig: RigArrays, c: int, point: _F8, area: float
) -> float:  # pragma: no cover - compiled
    """The marker's size a blob of ``area`` gives in camera ``c`` at ``point``'s depth
    (``depth * sqrt(area) / focal``, up to a constant)."""
    return _depth(rig.P, c, point[0], point[1], point[2]) * np.sqrt(area) / rig.focal[c]


@numba.njit(cache=True, nogil=True)
def size_reference(
    fr: FrameBlobs, groups: NDArray[np.int64], tri: TriArrays, rig: RigArrays, s: Settings
) -> SizeRef:  # pragma: no cover - compiled
    """The frame's marker size and spread.

    The median size its blobs give (:func:`blob_size`), in valid groups of
    three or more cameras, merged-looking blobs left out, and the median
    ``|log|`` deviation from it; not found with fewer than 10 such blobs (or
    ``size_tol`` 0). The markers are identical: the same physical size in
    every camera.
    """
    if s.size_tol == 0 or groups.shape[0] == 0:
        return SizeRef(False, 0.0, 0.0)
    n = _n_used(groups)
    sizes = np.empty(groups.size)
    k = 0
    for g in range(groups.shape[0]):
        if not (tri.valid[g] and n[g] >= 3):
            continue
        for c in range(groups.shape[1]):
            b = groups[g, c]
            if fr.merged_like[max(b, 0)] or b < 0:
                continue
            v = blob_size(rig, c, tri.points_world[g], fr.area[b])
            if np.isfinite(v):
                sizes[k] = v
                k += 1
    if k < 10:
        return SizeRef(False, 0.0, 0.0)
    sizes = sizes[:k]
    ref = np.median(sizes)
    return SizeRef(True, ref, np.median(np.abs(np.log(sizes / ref))))


@numba.njit(cache=True, nogil=True)
def single_by_size(
    fr: FrameBlobs, groups: NDArray[np.int64], tri: TriArrays, size_ref: SizeRef,
    remaining: NDArray[np.int64], rig: RigArrays, s: Settings,
) -> None:  # fmt: skip  # pragma: no cover - compiled
    """Merged-looking blobs whose size at their predicted point's depth is one
    marker's (within ``size_tol`` of the frame's marker size) hold one marker.

    Lossy video's half-size chroma makes blob areas coarse, and the detector
    flags about half its merged blobs on one marker (1,338 of 2,634 on the
    rendered walk's 4-camera lossy take): such a blob may then serve two
    points, a marker hidden behind its neighbour among them. Updates
    ``fr.merged_like``, ``fr.capacity`` and ``remaining`` in place.
    """
    merged_like, capacity, ref = fr.merged_like, fr.capacity, size_ref.size
    limit = math.log1p(s.size_tol)
    one = np.zeros(len(merged_like), np.bool_)
    for g in range(groups.shape[0]):
        if not tri.valid[g]:
            continue
        for c in range(groups.shape[1]):
            b = groups[g, c]
            if b < 0 or not merged_like[b]:
                continue
            if np.abs(np.log(blob_size(rig, c, tri.points_world[g], fr.area[b]) / ref)) < limit:
                one[b] = True
    for b in range(len(one)):
        if one[b]:
            merged_like[b] = False
            capacity[b] = 1
            remaining[b] = 1


@numba.njit(cache=True, nogil=True)
def assign(
    groups: NDArray[np.int64], pred: NDArray[np.int64], tri: TriArrays,
    remaining: NDArray[np.int64], fit: _F8, s: Settings,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # fmt: skip  # pragma: no cover - compiled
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
            per[g, c] = _finite_or(tri.per_camera_px[g, c], 0.0, _MAX, -_MAX)
    cand = Candidates(groups, pred, _n_used(groups), near, fit, tri.residual_px, per)
    chosen, kept = greedy_groups(cand, remaining, s.min_cameras)
    return kept, pred[chosen]


@numba.njit(cache=True, nogil=True)
def _accepted(
    tri: TriArrays, camera_px: float, s: Settings
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
    """Valid points of ``min_cameras`` or more within ``camera_px``."""
    G = len(tri.residual_px)
    ok = np.empty(G, np.bool_)
    for g in range(G):
        ok[g] = (
            tri.valid[g] and tri.n_cameras[g] >= s.min_cameras and tri.residual_px[g] <= camera_px
        )
    return ok


@numba.njit(cache=True, nogil=True)
def predicted_stage(
    fr: FrameBlobs,
    remaining: NDArray[np.int64],
    positions: _F8,
    sigma_m: _F8,
    rig: RigArrays,
    s: Settings,
) -> Taken:  # pragma: no cover - compiled
    """Step 1 of ``Matcher.match_frame``: the predictions' groups, settled first.

    Each finite prediction takes, per camera, the nearest blob within its gate
    (``predict_px`` plus three times its projected uncertainty, at most
    ``predict_max_px``); groups of two or more cameras are triangulated and
    refined at the frame's gate, and kept where their point lies near the
    prediction (within three sigma plus ``predict_px`` at the cameras' mean
    depth; else the blobs were wrong). How near ranks them in the greedy
    assignment: the squared distance over the gate's variance, so that of
    several predictions that found the same blobs the nearest wins.
    ``fr.merged_like``, ``fr.capacity`` (blobs of one marker's size) and
    ``remaining`` are updated in place. Returns the groups taken, their
    predictions, the gates and the frame's marker size.
    """
    P = rig.P
    n_cam = P.shape[0]
    keep = np.empty(len(positions), np.int64)
    n_keep = 0
    for p in range(len(positions)):
        if np.isfinite(positions[p, 0]) and np.isfinite(positions[p, 1]):
            if np.isfinite(positions[p, 2]):
                keep[n_keep] = p
                n_keep += 1
    keep = keep[:n_keep]
    pos = positions[keep]
    sigma = sigma_m[keep]
    xy, depth = project_kernel(P, pos)
    radius = prediction_radius(sigma, depth, rig.focal, s)
    near_blob = nearest_blobs(xy, depth, radius, fr.xy, fr.starts, np.ones(len(fr.xy), np.bool_))
    two = _n_used(near_blob) >= 2
    groups = near_blob[two]
    index = keep[two]
    tri = solve(fr.xy, groups, rig, s)
    gates = find_gates(groups, tri, False, s)
    size_ref = size_reference(fr, groups, tri, rig, s)
    if size_ref.found:
        single_by_size(fr, groups, tri, size_ref, remaining, rig, s)
    groups, tri = refine(fr, groups, tri, rig, s, gates.camera_px, size_ref)
    ok = _accepted(tri, gates.camera_px, s)
    fit = np.empty(len(index))
    for k in range(len(index)):
        p = index[k]
        x0, x1, x2 = positions[p, 0], positions[p, 1], positions[p, 2]
        total, count = 0.0, 0
        for c in range(n_cam):
            d = _depth(P, c, x0, x1, x2)
            if d > 0:
                total += d
                count += 1
        mean_depth = total / count if count else 0.0
        floor_m = s.predict_px * mean_depth / s.mean_focal
        gate_m = 3.0 * sigma_m[p] + floor_m
        dx = tri.points_world[k, 0] - x0
        dy = tri.points_world[k, 1] - x1
        dz = tri.points_world[k, 2] - x2
        dist_m = np.sqrt(dx * dx + dy * dy + dz * dz)
        if np.isnan(dist_m):
            dist_m = np.inf
        near = tri.valid[k] and dist_m <= gate_m
        ok[k] &= near
        f3 = floor_m / 3.0
        fit[k] = dist_m * dist_m / (sigma_m[p] * sigma_m[p] + f3 * f3) if near else np.inf
    sel = np.flatnonzero(ok)
    kept, kept_pred = assign(groups[sel], index[sel], take(tri, sel), remaining, fit[sel], s)
    return Taken(kept, kept_pred, gates, size_ref)


@numba.njit(cache=True, nogil=True, inline="always")
def _off_ray(point: _F8, centre: _F8, ray: _F8) -> float:  # pragma: no cover - compiled
    """Distance (metres) of ``point`` from the ray ``centre + t ray`` (unit ``ray``)."""
    a0, a1, a2 = point[0] - centre[0], point[1] - centre[1], point[2] - centre[2]
    along = a0 * ray[0] + a1 * ray[1] + a2 * ray[2]
    e0, e1, e2 = a0 - along * ray[0], a1 - along * ray[1], a2 - along * ray[2]
    return np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


#: Each blob seeds groups from at most this many of its best epipolar candidates.
SEEDS_PER_BLOB = 3


@numba.njit(cache=True, nogil=True)
def _stable_order(keys: _F8, order: NDArray[np.int64]) -> NDArray[np.int64]:  # pragma: no cover
    """``order`` sorted stably by ``keys[order]``."""
    return order[np.argsort(keys[order], kind="mergesort")]


@numba.njit(cache=True, nogil=True)
def best_seeds(
    u: NDArray[np.int64], v: NDArray[np.int64], gap: _F8
) -> NDArray[np.int64]:  # pragma: no cover - compiled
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
def unique_rows(a: NDArray[np.int64]) -> NDArray[np.int64]:  # pragma: no cover - compiled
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
def geometry_stage(
    fr: FrameBlobs,
    remaining: NDArray[np.int64],
    rig: RigArrays,
    s: Settings,
    gates: Gates,
    size_ref: SizeRef,
) -> Grown:  # pragma: no cover - compiled
    """Steps 2-4 of ``Matcher.match_frame`` among the blobs left (``remaining > 0``).

    Epipolar candidate pairs (within ``epipolar_px``), their mid-points (in
    front of both cameras) grown into groups by the nearest free blob of every
    other camera within ``reproject_px``, the groups triangulated and refined,
    and the greedy assignment (``remaining`` updated in place). The gates and
    the frame's marker size are found here where step 1 had none.
    """
    blob_xy, camera, rays, starts = fr.xy, fr.camera, fr.rays, fr.starts
    P, centres = rig.P, rig.centres
    n_cam = P.shape[0]
    avail = remaining > 0
    empty = np.zeros(0, np.int64)
    n_pairs = epipolar_scan(blob_xy, starts, avail, rig, s.epipolar_px, empty, empty, False)
    u = np.empty(n_pairs, np.int64)
    v = np.empty(n_pairs, np.int64)
    epipolar_scan(blob_xy, starts, avail, rig, s.epipolar_px, u, v, True)
    # Mid-points of the rays' shortest segments, in front of both cameras.
    seeds = np.empty((n_pairs, 3))
    front = np.zeros(n_pairs, np.bool_)
    for k in range(n_pairs):
        ca, cb = centres[camera[u[k]]], centres[camera[v[k]]]
        da, db = rays[u[k]], rays[v[k]]
        w0, w1, w2 = ca[0] - cb[0], ca[1] - cb[1], ca[2] - cb[2]
        b = da[0] * db[0] + da[1] * db[1] + da[2] * db[2]
        d = da[0] * w0 + da[1] * w1 + da[2] * w2
        e = db[0] * w0 + db[1] * w1 + db[2] * w2
        denom = 1.0 - b * b
        s_a = (b * e - d) / denom
        s_b = (e - b * d) / denom
        finite = True
        for j in range(3):
            seeds[k, j] = 0.5 * (ca[j] + s_a * da[j] + cb[j] + s_b * db[j])
            finite &= np.isfinite(seeds[k, j])
        front[k] = s_a > 0 and s_b > 0 and finite
    sel = np.flatnonzero(front)
    u, v, seeds = u[sel], v[sel], seeds[sel]
    all_pairs = np.empty((len(u), 2), np.int64)
    all_pairs[:, 0] = u
    all_pairs[:, 1] = v
    # How far apart the two rays pass at the mid-point: the best few seeds per blob.
    gap = np.empty(len(u))
    for k in range(len(u)):
        seed = seeds[k]
        a = _off_ray(seed, centres[camera[u[k]]], rays[u[k]])
        gap[k] = a + _off_ray(seed, centres[camera[v[k]]], rays[v[k]])
    keep = best_seeds(u, v, gap)
    u, v, seeds = u[keep], v[keep], seeds[keep]
    xy, depth = project_kernel(P, seeds)
    radius = np.full((len(u), n_cam), s.reproject_px)
    grown = nearest_blobs(xy, depth, radius, blob_xy, starts, avail)
    for k in range(len(u)):
        grown[k, camera[u[k]]] = u[k]
        grown[k, camera[v[k]]] = v[k]
    grown = unique_rows(grown)
    tri = solve(blob_xy, grown, rig, s)
    if not gates.found:
        gates = find_gates(grown, tri, True, s)
    if not size_ref.found:
        size_ref = size_reference(fr, grown, tri, rig, s)
    groups, tri = refine(fr, grown, tri, rig, s, gates.camera_px, size_ref)
    sel = np.flatnonzero(_accepted(tri, gates.camera_px, s))
    groups, tri = groups[sel], take(tri, sel)
    pred = np.full(len(groups), -1, np.int64)
    kept, kept_pred = assign(groups, pred, tri, remaining, np.zeros(len(groups)), s)
    return Grown(kept, kept_pred, groups, all_pairs, gates, size_ref)


@numba.njit(cache=True, nogil=True)
def size_outliers(
    fr: FrameBlobs, groups: NDArray[np.int64], tri: TriArrays, rig: RigArrays, s: Settings,
    size_ref: SizeRef,
) -> tuple[NDArray[np.int64], TriArrays]:  # fmt: skip  # pragma: no cover - compiled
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
    n = _n_used(groups)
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
    out = _copy_tri(tri)
    for k in range(len(rows)):
        if not new.valid[k] or (new.flags[k] & s.near_flag) != 0:
            continue
        g = many[rows[k]]
        groups[g] = sub[rows[k]]
        _copy_row(out, g, new, k)
    return groups, out


@numba.njit(cache=True, nogil=True)
def needs_deblend(
    groups: NDArray[np.int64], merged_like: NDArray[np.bool_], capacity: NDArray[np.int64]
) -> bool:  # pragma: no cover - compiled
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
    fr: FrameBlobs, groups: NDArray[np.int64], tri: TriArrays, rig: RigArrays, s: Settings,
    camera_px: float,
) -> TriArrays:  # fmt: skip  # pragma: no cover - compiled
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
    cur = _copy_tri(tri)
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
                if _finite_or(np.sqrt(dx * dx + dy * dy), np.inf, _MAX, -_MAX) <= reach[q]:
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
        _put_rows(cur, touched, sol)
    keep = np.zeros(len(touched), np.bool_)
    for a in range(len(touched)):
        t = touched[a]
        old = _finite_or(tri.residual_px[t], np.inf, _MAX, -_MAX)
        new = _finite_or(cur.residual_px[t], np.inf, _MAX, -_MAX)
        keep[a] = cur.valid[t] and (new <= old or new <= camera_px)
    kept = touched[keep]
    out = _copy_tri(tri)
    _put_rows(out, kept, take(cur, kept))
    return out


@numba.njit(cache=True, nogil=True)
def _put_rows(tri: TriArrays, rows: NDArray[np.int64], sub: TriArrays) -> None:  # pragma: no cover
    """Rows ``rows`` of the triangulation's arrays set to ``sub``'s, in place."""
    for a in range(len(rows)):
        _copy_row(tri, rows[a], sub, a)


@numba.njit(cache=True, nogil=True)
def assemble(
    fr: FrameBlobs, groups: NDArray[np.int64], pred: NDArray[np.int64], tri: TriArrays,
    explained: NDArray[np.int64], s: Settings,
) -> FrameResult:  # fmt: skip  # pragma: no cover - compiled
    """The frame's points: valid ones of two cameras or more, their blobs' rows, flags
    (``from_merged``, ``predicted_aid``), predictions, and the rows given that no
    point explains (``explained``: every point's blobs, those left out of its
    solve for their size included)."""
    rows, given, merged_like = fr.rows, fr.given, fr.merged_like
    C = groups.shape[1]
    ok = np.flatnonzero(tri.valid & (tri.n_cameras >= 2))
    out = take(tri, ok)
    blob_rows = np.full((len(ok), C), -1, np.int64)
    for k in range(len(ok)):
        merged = False
        for c in range(C):
            b = groups[ok[k], c]
            if b >= 0:
                blob_rows[k, c] = rows[b]
                merged |= merged_like[b]
        if merged:
            out.flags[k] |= s.from_merged
        if pred[ok[k]] >= 0:
            out.flags[k] |= s.predicted_aid
    used = np.zeros(len(rows), np.bool_)
    for g in range(explained.shape[0]):
        for c in range(C):
            if explained[g, c] >= 0:
                used[explained[g, c]] = True
    used_rows = np.sort(rows[used])
    unused = np.empty(len(given), np.int64)
    n = 0
    for r in given:
        k = np.searchsorted(used_rows, r)
        if not (k < len(used_rows) and used_rows[k] == r):
            unused[n] = r
            n += 1
    return FrameResult(blob_rows, pred[ok], out, unused[:n])


@numba.njit(cache=True, nogil=True)
def merge_duplicates(
    blob_xy: _F8, groups: NDArray[np.int64], pred: NDArray[np.int64], tri: TriArrays,
    gate: float, rig: RigArrays, s: Settings,
) -> tuple[NDArray[np.int64], NDArray[np.int64], TriArrays]:  # fmt: skip  # pragma: no cover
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


@numba.njit(cache=True, nogil=True)
def result_stage(
    fr: FrameBlobs, groups: NDArray[np.int64], pred: NDArray[np.int64], rig: RigArrays,
    s: Settings, camera_px: float, size_ref: SizeRef,
) -> FrameResult:  # fmt: skip  # pragma: no cover - compiled
    """``Matcher._result``: the frame's points from the groups taken, duplicates
    joined, blobs polished, off-size blobs left out of the solve and (with
    ``deblend``) merged blobs deblended. Returns :func:`assemble`'s record."""
    C = groups.shape[1]
    tri = solve(fr.xy, groups, rig, s)
    groups, pred, tri = merge_duplicates(fr.xy, groups, pred, tri, camera_px, rig, s)
    G = groups.shape[0]
    polished = groups
    if G:
        X = tri.points_world.copy()
        for g in range(G):
            for j in range(3):
                X[g, j] = _finite_or(X[g, j], 0.0, _MAX, -_MAX)
        xy, depth = project_kernel(rig.P, X)
        n = _n_used(groups)
        front = np.empty((G, C), np.bool_)
        for g in range(G):
            for c in range(C):
                front[g, c] = n[g] - (1 if groups[g, c] >= 0 else 0) >= 2
        points = PolishPoints(xy, depth, tri.valid, front, groups)
        polished = polish(fr.xy, fr.starts, fr.capacity, points, camera_px, s.hide2_px2)
        if not (polished == groups).all():
            tri = solve(fr.xy, polished, rig, s)
    final, tri = size_outliers(fr, polished, tri, rig, s, size_ref)
    if s.deblend:
        tri = deblend_points(fr, final, tri, rig, s, camera_px)
    return assemble(fr, final, pred, tri, polished, s)


# --------------------------------------------------------------------------- blobs left over


@numba.njit(cache=True, nogil=True)
def prediction_radius(sigma: _F8, depth: _F8, focal: _F8, s: Settings) -> _F8:  # pragma: no cover
    """(P, C) gate radius, px, around projected predictions of uncertainty ``sigma``
    (P,) metres at camera depths ``depth`` (C, P): ``predict_px`` plus three times
    the projected uncertainty, at most ``predict_max_px``."""
    n_cam, n = depth.shape
    radius = np.empty((n, n_cam))
    for p in range(n):
        for c in range(n_cam):
            sigma_px = (sigma[p] * focal[c]) / depth[c, p]
            r = s.predict_px + 3.0 * _finite_or(sigma_px, 0.0, 0.0, -_MAX)
            radius[p, c] = min(r, s.predict_max_px)
    return radius


@numba.njit(cache=True, nogil=True)
def explain_merged(
    fr: FrameBlobs, remaining: NDArray[np.int64], taken: NDArray[np.int64], rig: RigArrays,
    s: Settings,
) -> None:  # fmt: skip  # pragma: no cover - compiled
    """Count a merged blob as used by the points taken so far that lie on it.

    A merged blob's centre lies between its markers, so their points often
    leave it out (its residual is too large) although it is their image; it
    must not then pair with some other blob into a ghost. Each taken point
    that does not use it but projects within the blob's radius (at least
    ``reproject_px``) uses up one of its markers. Updates ``remaining`` (below
    zero where more points lie on a blob than it was thought to hold).
    """
    blob_xy, camera, area = fr.xy, fr.camera, fr.area
    candidates = np.flatnonzero(fr.merged_like & (remaining > 0))
    if len(candidates) == 0 or taken.shape[0] == 0:
        return
    tri = solve(blob_xy, taken, rig, s)
    xy, _ = project_kernel(rig.P, tri.points_world)  # NaN where invalid or behind
    for b in candidates:
        reach = s.reproject_px
        r = np.sqrt(area[b] / np.pi)
        if r > reach:  # fmax: NaN (unknown area) keeps reproject_px
            reach = r
        c = camera[b]
        on = 0
        for g in range(taken.shape[0]):
            dx, dy = xy[c, g, 0] - blob_xy[b, 0], xy[c, g, 1] - blob_xy[b, 1]
            if np.sqrt(dx * dx + dy * dy) <= reach and taken[g, c] != b:
                on += 1
        remaining[b] -= on


@numba.njit(cache=True, nogil=True)
def held_blobs(
    fr: FrameBlobs, remaining: NDArray[np.int64], positions: _F8, sigma_m: _F8,
    met: NDArray[np.int64], rig: RigArrays, s: Settings,
) -> NDArray[np.int64]:  # fmt: skip  # pragma: no cover - compiled
    """Per blob, the prediction it is held for (``MatchSettings.hold``), or -1.

    Each finite prediction that got no point (not in ``met``) holds, in every
    camera, the free blob nearest its projection within its gate; of two
    predictions on one blob, the nearer (in gate radii) holds it.
    """
    blob_xy, P = fr.xy, rig.P
    n = len(blob_xy)
    held = np.full(n, -1, np.int64)
    unmet = np.ones(len(positions), np.bool_)
    for p in met:
        if p >= 0:
            unmet[p] = False
    for p in range(len(positions)):
        for j in range(3):
            if not np.isfinite(positions[p, j]):
                unmet[p] = False
    keep = np.flatnonzero(unmet)
    free = remaining > 0
    if len(keep) == 0 or not free.any():
        return held
    pos = positions[keep]
    xy, depth = project_kernel(P, pos)
    radius = prediction_radius(sigma_m[keep], depth, rig.focal, s)
    near = nearest_blobs(xy, depth, radius, blob_xy, fr.starts, free)
    best = np.full(n, np.inf)
    for k in range(len(keep)):
        for c in range(P.shape[0]):
            b = near[k, c]
            if b < 0:
                continue
            dx, dy = xy[c, k, 0] - blob_xy[b, 0], xy[c, k, 1] - blob_xy[b, 1]
            score = np.sqrt(dx * dx + dy * dy) / radius[k, c]
            if score < best[b]:
                best[b] = score
                held[b] = keep[k]
    return held


@numba.njit(cache=True, nogil=True, inline="always")
def _held_apart(held: NDArray[np.int64], a: int, b: int) -> bool:  # pragma: no cover
    """Whether blobs ``a`` and ``b`` are held for two different predictions."""
    return held[a] >= 0 and held[b] >= 0 and held[a] != held[b]


@numba.njit(cache=True, nogil=True)
def _pair_groups(
    a: NDArray[np.int64], b: NDArray[np.int64], camera: NDArray[np.int64], n_cam: int
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    """(K, C) groups of the blob pairs ``a``, ``b``."""
    out = np.full((len(a), n_cam), -1, np.int64)
    for k in range(len(a)):
        out[k, camera[a[k]]] = a[k]
        out[k, camera[b[k]]] = b[k]
    return out


#: Residual (px) below which two pairings fit equally well, for the ordering rule
#: (squared as Python squares it).
ORDER_FLOOR2_PX = 0.1**2

#: Components with more candidate pairs than this are matched greedily, not exhaustively.
EXHAUSTIVE_EDGES = 12

#: Two-camera ambiguity rules (``MatchSettings.ambiguous`` as the compiled steps take it).
RULE_RESIDUAL, RULE_ORDER, RULE_SKIP = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def best_matching(
    ea: NDArray[np.int64], eb: NDArray[np.int64], cost: _F8, n_nodes: int
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    """The most pairs with no blob twice, then the lowest total ``cost``: the chosen
    edges' indices, cheapest first.

    Exhaustive for small components (the usual case: a few blobs sharing
    candidates), including a pair before leaving it out; greedy, lowest cost
    first, for larger ones.
    """
    m = len(ea)
    order = np.argsort(cost, kind="mergesort")
    used = np.zeros(n_nodes, np.bool_)
    if m > EXHAUSTIVE_EDGES:
        out = np.empty(m, np.int64)
        n = 0
        for k in order:
            if not used[ea[k]] and not used[eb[k]]:
                used[ea[k]] = used[eb[k]] = True
                out[n] = k
                n += 1
        return out[:n]
    # Depth-first over the edges in cost order: phase 0 entering, 1 after the branch
    # that includes the edge, 2 after the one that leaves it out.
    phase = np.zeros(m + 1, np.int64)
    total = np.zeros(m + 1)
    chosen = np.zeros(m, np.bool_)
    best = np.zeros(m, np.bool_)
    best_n, best_total = 0, 0.0
    n_chosen = 0
    k = 0
    while True:
        if phase[k] == 0:
            if n_chosen + (m - k) < best_n or k == m:
                if k == m and not n_chosen + (m - k) < best_n:
                    if n_chosen > best_n or (n_chosen == best_n and total[k] < best_total):
                        best_n, best_total = n_chosen, total[k]
                        best[:] = chosen
                if k == 0:
                    break
                k -= 1
                continue
            phase[k] = 1
            a, b = ea[order[k]], eb[order[k]]
            if not used[a] and not used[b]:
                used[a] = used[b] = True
                chosen[k] = True
                n_chosen += 1
                total[k + 1] = total[k] + cost[order[k]]
                phase[k + 1] = 0
                k += 1
                continue
        if phase[k] == 1:
            if chosen[k]:
                used[ea[order[k]]] = used[eb[order[k]]] = False
                chosen[k] = False
                n_chosen -= 1
            phase[k] = 2
            total[k + 1] = total[k]
            phase[k + 1] = 0
            k += 1
            continue
        if k == 0:
            break
        k -= 1
    return order[np.flatnonzero(best)]


@numba.njit(cache=True, nogil=True)
def _ordered(
    ea: NDArray[np.int64], eb: NDArray[np.int64], rays: _F8, centres: _F8, ca: int, cb: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover - compiled
    """The seed's ordering rule: the k-th blob along the epipolar line in one image
    with the k-th in the other (by the angle of its ray from the baseline), where
    that pair is a candidate; none where the counts differ."""
    a_nodes = np.unique(ea)
    b_nodes = np.unique(eb)
    none = np.zeros(0, np.int64)
    if len(a_nodes) != len(b_nodes):
        return none, none
    b0, b1, b2 = (
        centres[cb, 0] - centres[ca, 0],
        centres[cb, 1] - centres[ca, 1],
        centres[cb, 2] - centres[ca, 2],
    )
    norm = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    b0, b1, b2 = b0 / norm, b1 / norm, b2 / norm
    alpha = np.empty(len(a_nodes))
    for q in range(len(a_nodes)):
        r = rays[a_nodes[q]]
        alpha[q] = np.arccos(min(max((r[0] * b0 + r[1] * b1) + r[2] * b2, -1.0), 1.0))
    beta = np.empty(len(b_nodes))
    for q in range(len(b_nodes)):
        r = rays[b_nodes[q]]
        beta[q] = np.arccos(min(max((r[0] * b0 + r[1] * b1) + r[2] * b2, -1.0), 1.0))
    a_sorted = a_nodes[np.argsort(alpha)]
    b_sorted = b_nodes[np.argsort(beta)]
    out_a = np.empty(len(a_sorted), np.int64)
    out_b = np.empty(len(a_sorted), np.int64)
    n = 0
    for q in range(len(a_sorted)):
        for e in range(len(ea)):
            if ea[e] == a_sorted[q] and eb[e] == b_sorted[q]:
                out_a[n], out_b[n] = a_sorted[q], b_sorted[q]
                n += 1
                break
    return out_a[:n], out_b[:n]


@numba.njit(cache=True, nogil=True)
def resolve_component(
    ea: NDArray[np.int64], eb: NDArray[np.int64], res: _F8, camera: NDArray[np.int64],
    rays: _F8, centres: _F8, rule: int, n_nodes: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # fmt: skip  # pragma: no cover - compiled
    """The pairs of one ambiguous component (blobs sharing candidates), in order.

    ``RULE_SKIP``: only pairs whose blobs have no other candidate.
    ``RULE_RESIDUAL``: :func:`best_matching` on the residuals. ``RULE_ORDER``
    (the seed's rules): a blob with a single candidate takes it (the lowest
    residual first), then for the rest the ordering rule (:func:`_ordered`),
    where its pairs fit about as well as the best-fitting ones (within 3 sigma
    of the best fit, at least ``ORDER_FLOOR2_PX`` a pair), else the best fit.
    """
    m = len(ea)
    out_a = np.empty(m, np.int64)
    out_b = np.empty(m, np.int64)
    n = 0
    count = np.zeros(n_nodes, np.int64)
    if rule == RULE_SKIP:
        for e in range(m):
            count[ea[e]] += 1
            count[eb[e]] += 1
        for e in range(m):
            if count[ea[e]] == 1 and count[eb[e]] == 1:
                out_a[n], out_b[n] = ea[e], eb[e]
                n += 1
        return out_a[:n], out_b[:n]
    if rule == RULE_RESIDUAL:
        best = best_matching(ea, eb, res, n_nodes)
        return ea[best], eb[best]
    alive = np.ones(m, np.bool_)
    while alive.any():
        count[:] = 0
        for e in range(m):
            if alive[e]:
                count[ea[e]] += 1
                count[eb[e]] += 1
        k, low = -1, np.inf
        for e in range(m):
            if alive[e] and (count[ea[e]] == 1 or count[eb[e]] == 1):
                if k < 0 or res[e] < low:
                    k, low = e, res[e]
        if k < 0:
            break
        a, b = ea[k], eb[k]
        out_a[n], out_b[n] = a, b
        n += 1
        for e in range(m):
            if ea[e] == a or ea[e] == b or eb[e] == a or eb[e] == b:
                alive[e] = False
    rest = np.flatnonzero(alive)
    if len(rest) == 0:
        return out_a[:n], out_b[:n]
    ra, rb, rres = ea[rest], eb[rest], res[rest]
    best = best_matching(ra, rb, rres, n_nodes)
    one_pair = True
    for e in range(len(rest)):
        if camera[ra[e]] != camera[ra[0]] or camera[rb[e]] != camera[rb[0]]:
            one_pair = False
    oa, ob = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if one_pair:
        oa, ob = _ordered(ra, rb, rays, centres, camera[ra[0]], camera[rb[0]])
    best_cost = 0.0
    for e in best:
        best_cost += math.pow(rres[e], 2.0)
    take_ordered = False
    if len(oa) == len(best):
        ordered_cost = 0.0
        for q in range(len(oa)):
            for e in range(len(rest)):
                if ra[e] == oa[q] and rb[e] == ob[q]:
                    ordered_cost += math.pow(rres[e], 2.0)
                    break
        tol = len(best) * ORDER_FLOOR2_PX + 9.0 * best_cost  # 3 sigma of the best fit
        take_ordered = ordered_cost <= best_cost + tol
    if take_ordered:
        for q in range(len(oa)):
            out_a[n], out_b[n] = oa[q], ob[q]
            n += 1
    else:
        for e in best:
            out_a[n], out_b[n] = ra[e], rb[e]
            n += 1
    return out_a[:n], out_b[:n]


@numba.njit(cache=True, nogil=True)
def resolve_pairs(
    ea: NDArray[np.int64], eb: NDArray[np.int64], res: _F8, camera: NDArray[np.int64],
    rays: _F8, centres: _F8, rule: int, n_nodes: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # fmt: skip  # pragma: no cover - compiled
    """Candidate pairs ``ea``, ``eb`` resolved: per connected component of blobs (in
    the order of their lowest blob), a lone pair is taken, an ambiguous one is
    :func:`resolve_component`'s."""
    m = len(ea)
    root = np.arange(n_nodes)
    for e in range(m):  # union-find, the lowest blob as each component's root
        a, b = ea[e], eb[e]
        while root[a] != a:
            a = root[a]
        while root[b] != b:
            b = root[b]
        if a != b:
            root[max(a, b)] = min(a, b)
    comp = np.empty(m, np.int64)
    for e in range(m):
        a = ea[e]
        while root[a] != a:
            a = root[a]
        comp[e] = a
    out_a = np.empty(m, np.int64)
    out_b = np.empty(m, np.int64)
    n = 0
    for c in np.unique(comp):
        members = np.flatnonzero(comp == c)
        if len(members) == 1:
            out_a[n], out_b[n] = ea[members[0]], eb[members[0]]
            n += 1
            continue
        pa, pb = resolve_component(
            ea[members], eb[members], res[members], camera, rays, centres, rule, n_nodes
        )
        for q in range(len(pa)):
            out_a[n], out_b[n] = pa[q], pb[q]
            n += 1
    return out_a[:n], out_b[:n]


@numba.njit(cache=True, nogil=True)
def leftover_pairs(
    fr: FrameBlobs, remaining: NDArray[np.int64], groups: NDArray[np.int64],
    seed_pairs: NDArray[np.int64], held: NDArray[np.int64], gate: float, rig: RigArrays,
    s: Settings,
) -> NDArray[np.int64]:  # fmt: skip  # pragma: no cover - compiled
    """Two-camera points among the blobs no larger group explains (the seed's rules).

    Candidates: every epipolar pair of never-used blobs, and the groups of
    steps 2-4 cut down to two never-used blobs (first seen first); not two
    merged-looking blobs, nor two held for different predictions. Those within
    ``gate`` (px) are taken, pairs near a baseline after the others (where
    their blobs are still free), each pass's pairs resolved by
    :func:`resolve_pairs` under ``s.rule``. Returns the pairs' groups;
    ``remaining`` is updated in place.
    """
    camera, merged_like, rays, centres = fr.camera, fr.merged_like, fr.rays, rig.centres
    n_cam = rig.P.shape[0]
    fresh = remaining == fr.capacity
    cap = len(seed_pairs) + groups.shape[0]
    ua = np.empty(cap, np.int64)
    ub = np.empty(cap, np.int64)
    n = 0
    idx = np.empty(n_cam, np.int64)
    for k in range(len(seed_pairs) + groups.shape[0]):
        if k < len(seed_pairs):
            a, b = seed_pairs[k, 0], seed_pairs[k, 1]
            if not (fresh[a] and fresh[b]):
                continue
        else:
            g = k - len(seed_pairs)
            m = 0
            for c in range(n_cam):
                x = groups[g, c]
                if x >= 0 and fresh[x]:
                    idx[m] = x
                    m += 1
            if m != 2:
                continue
            a, b = idx[0], idx[1]
        seen = False
        for j in range(n):
            if ua[j] == a and ub[j] == b:
                seen = True
                break
        if not seen:
            ua[n], ub[n] = a, b
            n += 1
    none = np.zeros((0, n_cam), np.int64)
    if n == 0:
        return none
    keep = np.zeros(n, np.bool_)
    for k in range(n):
        keep[k] = not (merged_like[ua[k]] and merged_like[ub[k]]) and not _held_apart(
            held, ua[k], ub[k]
        )
    ua, ub = ua[:n][keep], ub[:n][keep]
    if len(ua) == 0:
        return none
    ctri = solve(fr.xy, _pair_groups(ua, ub, camera, n_cam), rig, s)
    left = remaining.copy()
    out_a = np.empty(len(ua), np.int64)
    out_b = np.empty(len(ua), np.int64)
    n_out = 0
    for near_pass in (False, True):
        sel = np.empty(len(ua), np.int64)
        n_sel = 0
        for k in range(len(ua)):
            ok = ctri.valid[k] and ctri.residual_px[k] <= gate
            if ok and ((ctri.flags[k] & s.near_flag) != 0) == near_pass:
                sel[n_sel] = k
                n_sel += 1
        if 0 < n_sel < len(ua):
            m = 0
            for j in range(n_sel):
                k = sel[j]
                if left[ua[k]] > 0 and left[ub[k]] > 0:
                    sel[m] = k
                    m += 1
            n_sel = m
        sel = sel[:n_sel]
        pa, pb = resolve_pairs(
            ua[sel], ub[sel], ctri.residual_px[sel], camera, rays, centres, s.rule, len(remaining)
        )
        for q in range(len(pa)):
            left[pa[q]] -= 1
            left[pb[q]] -= 1
            out_a[n_out], out_b[n_out] = pa[q], pb[q]
            n_out += 1
    remaining[:] = left
    return _pair_groups(out_a[:n_out], out_b[:n_out], camera, n_cam)


@numba.njit(cache=True, nogil=True)
def merged_pairs(
    fr: FrameBlobs, remaining: NDArray[np.int64], held: NDArray[np.int64], gate: float,
    rig: RigArrays, s: Settings,
) -> NDArray[np.int64]:  # fmt: skip  # pragma: no cover - compiled
    """Leftover blobs against used, larger-than-usual blobs on their epipolar line.

    The leftover blob must not look merged itself: two merged images of the
    same two markers triangulate to a consistent point between them, a ghost.
    Nor may the two be held for different predictions. A fresh blob with
    exactly one such candidate takes it, unless it could also pair with another
    fresh blob: the two-camera rules left that one open, and a merged blob is
    no surer partner. Returns the points' groups; ``remaining`` is updated in
    place.
    """
    blob_xy, starts, camera = fr.xy, fr.starts, fr.camera
    capacity, merged_like = fr.capacity, fr.merged_like
    n_cam = rig.P.shape[0]
    N = len(blob_xy)
    none = np.zeros((0, n_cam), np.int64)
    is_fresh = (remaining == capacity) & ~merged_like
    # Used merged blobs that may still explain one more marker: fewer uses than
    # their count, or than two where the count is unknown (a large blob).
    mask = is_fresh.copy()
    any_used = False
    for b in range(N):
        if remaining[b] < capacity[b] and merged_like[b]:
            if remaining[b] > capacity[b] - max(capacity[b], 2):
                mask[b] = True
                any_used = True
    if not is_fresh.any() or not any_used:
        return none
    empty = np.zeros(0, np.int64)
    n = epipolar_scan(blob_xy, starts, mask, rig, s.epipolar_px, empty, empty, False)
    u = np.empty(n, np.int64)
    v = np.empty(n, np.int64)
    epipolar_scan(blob_xy, starts, mask, rig, s.epipolar_px, u, v, True)
    count = np.zeros(N, np.int64)
    paired_fresh = np.zeros(N, np.bool_)
    for k in range(n):
        if is_fresh[u[k]] != is_fresh[v[k]]:
            count[u[k] if is_fresh[u[k]] else v[k]] += 1
        elif is_fresh[u[k]]:
            paired_fresh[u[k]] = paired_fresh[v[k]] = True
    a_side = np.empty(n, np.int64)
    b_side = np.empty(n, np.int64)
    m = 0
    for k in range(n):
        if is_fresh[u[k]] == is_fresh[v[k]]:
            continue
        a, b = (u[k], v[k]) if is_fresh[u[k]] else (v[k], u[k])
        if count[a] == 1 and not paired_fresh[a] and not _held_apart(held, a, b):
            a_side[m], b_side[m] = a, b
            m += 1
    if m == 0:
        return none
    groups = _pair_groups(a_side[:m], b_side[:m], camera, n_cam)
    tri = solve(blob_xy, groups, rig, s)
    ok = np.zeros(m, np.bool_)
    for k in range(m):
        if tri.valid[k] and tri.residual_px[k] <= gate:
            remaining[a_side[k]] -= 1
            ok[k] = True
    return groups[ok]


# --------------------------------------------------------------------------- the frame's blobs


@numba.njit(cache=True, nogil=True)
def frame_blobs(
    rows: NDArray[np.int64], table: BlobTable, rig: RigArrays, s: Settings
) -> FrameBlobs:  # pragma: no cover - compiled
    """``Matcher._frame``: the usable blobs of ``rows`` of ``table`` (finite ideal
    pixels), sorted by camera (stable): their rows, rig camera, ideal pixels, unit
    world rays, capacity (markers a blob may explain: its count, at least two where
    merged), whether it may hold several markers (merged, a count above one, or an
    area ``merged_area_ratio`` times its camera's median), area (px^2, NaN where
    unknown), each camera's first local index (C + 1) and every row given."""
    rig_index, blob_camera, xu, yu = table.rig_index, table.camera, table.xu, table.yu
    count, flags, blob_area = table.marker_count, table.flags, table.area
    n_cam, merged_flag = rig.P.shape[0], s.merged_flag
    n0 = len(rows)
    ok = np.empty(n0, np.bool_)
    cam_all = np.empty(n0, np.int64)
    for k in range(n0):
        r = rows[k]
        ok[k] = np.isfinite(xu[r]) and np.isfinite(yu[r])
        cam_all[k] = rig_index[blob_camera[r]]
    kept = np.flatnonzero(ok)
    kept = kept[np.argsort(cam_all[kept], kind="mergesort")]
    n = len(kept)
    out_rows = rows[kept]
    camera = cam_all[kept]
    xy = np.empty((n, 2))
    capacity = np.empty(n, np.int64)
    merged_like = np.empty(n, np.bool_)
    area = np.empty(n)
    any_area = False
    for k in range(n):
        r = out_rows[k]
        xy[k, 0] = xu[r]
        xy[k, 1] = yu[r]
        c = max(int(count[r]), 1)
        merged = (int(flags[r]) & merged_flag) != 0
        merged_like[k] = merged or c > 1
        capacity[k] = max(c, 2) if merged or c > 1 else 1
        area[k] = np.float64(blob_area[r])
        any_area |= np.isfinite(area[k])
    if any_area:
        merged_like |= large_for_camera(camera, area, n_cam, s.merged_area_ratio)
    rays = rays_kernel(rig.ray_matrices, camera, xy)
    starts = np.searchsorted(camera, np.arange(n_cam + 1))
    # The rows given, copied: one array type whatever the caller's (a view, read-only).
    given = rows.copy()
    return FrameBlobs(out_rows, camera, xy, rays, capacity, merged_like, area, starts, given)
