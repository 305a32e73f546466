"""Compiled triangulation of candidate groups, for the matcher's stages (:mod:`._match_kernels`):
groups solved into a triangulation's rows (:class:`~._records.TriArrays`), refined by
leaving out the camera that disagrees most, gated by the frame's residuals and the
marker size its blobs give.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from opticap.correspondence._match_records import Gates, Settings, SizeRef
from opticap.correspondence._records import FrameBlobs, RigArrays, TriArrays
from opticap.correspondence.triangulate import solve_kernel
from opticap.model.arrays import B1, F8, I8

#: Added to a merged-looking blob's residual when choosing which camera leaves a group.
MERGED_FIRST_PX = 1e6


#: ... and to a blob whose size disagrees with the group's (after the merged ones).
SIZE_FIRST_PX = 1e5


@numba.njit(cache=True, nogil=True)
def solve_rows(
    blob_xy: F8, groups: I8, rows: I8, rig: RigArrays, s: Settings, out: TriArrays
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
        copy_tri_row(out, rows[k], sol, k)


@numba.njit(cache=True, nogil=True, inline="always")
def camera_depth(P: F8, c: int, x0: float, x1: float, x2: float) -> float:  # pragma: no cover
    """Camera ``c``'s depth of a point, as :func:`.triangulate.project_kernel`."""
    return P[c, 2, 0] * x0 + P[c, 2, 1] * x1 + P[c, 2, 2] * x2 + P[c, 2, 3]


@numba.njit(cache=True, nogil=True)
def deviant_camera(
    groups: I8, g: int, points: F8, area: F8, rig: RigArrays, size_ref: SizeRef, limit: float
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
            size[c] = camera_depth(P, c, x0, x1, x2) * np.sqrt(area[b]) / focal[c]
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
    groups: I8,
    tri: TriArrays,
    rig: RigArrays,
    s: Settings,
    reject: float,
    size_ref: SizeRef,
) -> tuple[I8, TriArrays]:  # pragma: no cover - compiled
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
    out = copy_tri(tri)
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


MAX_FLOAT = float(np.finfo(np.float64).max)


@numba.njit(cache=True, nogil=True, inline="always")
def finite_or(x: float, nan: float, posinf: float, neginf: float) -> float:  # pragma: no cover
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
    blob_xy: F8, groups: I8, rig: RigArrays, s: Settings
) -> TriArrays:  # pragma: no cover - compiled
    """``Matcher._triangulate``: every group triangulated."""
    tri = empty_tri(groups.shape[0], groups.shape[1])
    solve_rows(blob_xy, groups, np.arange(groups.shape[0]), rig, s, tri)
    return tri


@numba.njit(cache=True, nogil=True, inline="always")
def copy_tri_row(dst: TriArrays, g: int, src: TriArrays, k: int) -> None:  # pragma: no cover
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
def take(tri: TriArrays, idx: I8) -> TriArrays:  # pragma: no cover - compiled
    """Rows ``idx`` of a triangulation."""
    return TriArrays(
        tri.points_world[idx], tri.residual_px[idx], tri.per_camera_px[idx],
        tri.residual_mm[idx], tri.n_cameras[idx], tri.ray_angle_deg[idx], tri.flags[idx],
        tri.valid[idx],
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def copy_tri(tri: TriArrays) -> TriArrays:  # pragma: no cover - compiled
    """A copy of a triangulation's arrays."""
    return TriArrays(
        tri.points_world.copy(), tri.residual_px.copy(), tri.per_camera_px.copy(),
        tri.residual_mm.copy(), tri.n_cameras.copy(), tri.ray_angle_deg.copy(),
        tri.flags.copy(), tri.valid.copy(),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def used_counts(groups: I8) -> I8:  # pragma: no cover - compiled
    n = np.zeros(groups.shape[0], np.int64)
    for g in range(groups.shape[0]):
        for c in range(groups.shape[1]):
            if groups[g, c] >= 0:
                n[g] += 1
    return n


@numba.njit(cache=True, nogil=True)
def find_gates(
    groups: I8, tri: TriArrays, fallback: bool, s: Settings
) -> Gates:  # pragma: no cover - compiled
    """The frame's residual gates: per camera and for a two-camera point, ideal px.

    Both follow the noise: from the median residual of the frame's candidate
    groups of three or more cameras (robust to the few wrong ones), capped by
    ``reject_px``; ``pair_px`` overrides the second. With fewer than ten such
    residuals: ``reject_px`` if ``fallback``, else not found.
    """
    n = used_counts(groups)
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
    rig: RigArrays, c: int, point: F8, area: float
) -> float:  # pragma: no cover - compiled
    """The marker's size a blob of ``area`` gives in camera ``c`` at ``point``'s depth
    (``depth * sqrt(area) / focal``, up to a constant)."""
    return camera_depth(rig.P, c, point[0], point[1], point[2]) * np.sqrt(area) / rig.focal[c]


@numba.njit(cache=True, nogil=True)
def size_reference(
    fr: FrameBlobs, groups: I8, tri: TriArrays, rig: RigArrays, s: Settings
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
    n = used_counts(groups)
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
    fr: FrameBlobs, groups: I8, tri: TriArrays, size_ref: SizeRef,
    remaining: I8, rig: RigArrays, s: Settings,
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
def accepted_groups(
    tri: TriArrays, camera_px: float, s: Settings
) -> B1:  # pragma: no cover - compiled
    """Valid points of ``min_cameras`` or more within ``camera_px``."""
    G = len(tri.residual_px)
    ok = np.empty(G, np.bool_)
    for g in range(G):
        ok[g] = (
            tri.valid[g] and tri.n_cameras[g] >= s.min_cameras and tri.residual_px[g] <= camera_px
        )
    return ok


@numba.njit(cache=True, nogil=True, inline="always")
def off_ray_m(point: F8, centre: F8, ray: F8) -> float:  # pragma: no cover - compiled
    """Distance (metres) of ``point`` from the ray ``centre + t ray`` (unit ``ray``)."""
    a0, a1, a2 = point[0] - centre[0], point[1] - centre[1], point[2] - centre[2]
    along = a0 * ray[0] + a1 * ray[1] + a2 * ray[2]
    e0, e1, e2 = a0 - along * ray[0], a1 - along * ray[1], a2 - along * ray[2]
    return np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


@numba.njit(cache=True, nogil=True)
def put_tri_rows(tri: TriArrays, rows: I8, sub: TriArrays) -> None:  # pragma: no cover
    """Rows ``rows`` of the triangulation's arrays set to ``sub``'s, in place."""
    for a in range(len(rows)):
        copy_tri_row(tri, rows[a], sub, a)
