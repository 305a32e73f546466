"""Compiled steps of :meth:`opticap.match.Matcher.match_frame`.

Each makes the choices of the NumPy code it replaces, in the same arithmetic
order, so that a frame's points come out bit for bit the same;
``tests/test_match_compiled.py`` checks each against the original, kept there.
A triangulation is carried as a tuple of its eight arrays (:data:`Tri`).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from opticap.triangulate import _solve_kernel

__all__: list[str] = []

_F8 = NDArray[np.float64]
#: A triangulation's arrays: points, residual_px, per_camera_px, residual_mm, n_cameras,
#: ray_angle_deg, flags, valid (the fields of :class:`opticap.triangulate.Triangulation`).
Tri = tuple[Any, ...]

#: Added to a merged-looking blob's residual when choosing which camera leaves a group.
MERGED_FIRST_PX = 1e6
#: ... and to a blob whose size disagrees with the group's (after the merged ones).
SIZE_FIRST_PX = 1e5


@numba.njit(cache=True, nogil=True)
def solve_rows(
    blob_xy: _F8,
    groups: NDArray[np.int64],
    rows: NDArray[np.int64],
    P: _F8,
    K: _F8,
    R: _F8,
    iterations: int,
    min_angle_deg: float,
    near_flag: int,
    points: _F8,
    residual_px: _F8,
    per_camera_px: _F8,
    residual_mm: _F8,
    n_cameras: NDArray[np.int16],
    ray_angle_deg: _F8,
    flags: NDArray[np.uint8],
    valid: NDArray[np.bool_],
) -> None:  # pragma: no cover - compiled
    """Triangulate ``groups[rows]`` (rows of ``blob_xy``, -1 for none) into those rows
    of the triangulation's arrays (as :func:`opticap.triangulate.triangulate_groups`)."""
    n, C = len(rows), groups.shape[1]
    xy = np.full((n, C, 2), np.nan)
    for k in range(n):
        for c in range(C):
            b = groups[rows[k], c]
            if b >= 0:
                xy[k, c, 0] = blob_xy[b, 0]
                xy[k, c, 1] = blob_xy[b, 1]
    pts = np.empty((n, 3))
    res = np.empty(n)
    per = np.empty((n, C))
    res_mm = np.empty(n)
    n_c = np.empty(n, np.int16)
    ang = np.empty(n)
    fl = np.empty(n, np.uint8)
    ok = np.empty(n, np.bool_)
    _solve_kernel(
        xy, P, K, R, iterations, min_angle_deg, pts, res, per, res_mm, n_c, ang, fl, ok, near_flag
    )
    for k in range(n):
        g = rows[k]
        for j in range(3):
            points[g, j] = pts[k, j]
        for c in range(C):
            per_camera_px[g, c] = per[k, c]
        residual_px[g] = res[k]
        residual_mm[g] = res_mm[k]
        n_cameras[g] = n_c[k]
        ray_angle_deg[g] = ang[k]
        flags[g] = fl[k]
        valid[g] = ok[k]


@numba.njit(cache=True, nogil=True, inline="always")
def _depth(P: _F8, c: int, x0: float, x1: float, x2: float) -> float:  # pragma: no cover
    """Camera ``c``'s depth of a point, as :func:`opticap.triangulate._project_kernel`."""
    return P[c, 2, 0] * x0 + P[c, 2, 1] * x1 + P[c, 2, 2] * x2 + P[c, 2, 3]


@numba.njit(cache=True, nogil=True)
def deviant_camera(
    groups: NDArray[np.int64],
    g: int,
    points: _F8,
    area: _F8,
    P: _F8,
    focal: _F8,
    has_ref: bool,
    ref: float,
    limit: float,
) -> int:  # pragma: no cover - compiled
    """Group ``g``'s camera whose blob's size disagrees most (``Matcher._size_deviant``), or -1.

    The size camera ``c``'s blob gives is ``depth * sqrt(area) / focal``; with
    three or more known, the one furthest (``|log|``) from their median (or from
    ``ref``) when more than ``limit`` off.
    """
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
    if has_ref:
        scale = ref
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
    blob_xy: _F8,
    merged_like: NDArray[np.bool_],
    area: _F8,
    groups: NDArray[np.int64],
    tri: Tri,
    P: _F8,
    K: _F8,
    R: _F8,
    focal: _F8,
    iterations: int,
    min_angle_deg: float,
    near_flag: int,
    reject: float,
    size_tol: float,
    has_ref: bool,
    ref: float,
    ref_spread: float,
) -> tuple[NDArray[np.int64], Tri]:  # pragma: no cover - compiled
    """:meth:`opticap.match.Matcher._refine`: each group's worst camera dropped while its
    residual exceeds ``reject``; returns the groups and their triangulation (copies)."""
    groups = groups.copy()
    points, residual_px, per_camera_px = tri[0].copy(), tri[1].copy(), tri[2].copy()
    residual_mm, n_cameras, ray_angle_deg = tri[3].copy(), tri[4].copy(), tri[5].copy()
    flags, valid = tri[6].copy(), tri[7].copy()
    G, C = groups.shape
    limit = math.log1p(size_tol)
    if has_ref:
        limit = max(limit, 4.0 * ref_spread)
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
                if b >= 0 and merged_like[b] and per >= 0:
                    per = per + MERGED_FIRST_PX
                ranked[c] = per
            if size_tol != 0:
                d = deviant_camera(groups, g, points, area, P, focal, has_ref, ref, limit)
                if d >= 0:
                    ranked[d] += SIZE_FIRST_PX
            groups[g, np.argmax(ranked)] = -1
        solve_rows(
            blob_xy, groups, redo[:n_redo], P, K, R, iterations, min_angle_deg, near_flag,
            points, residual_px, per_camera_px, residual_mm, n_cameras, ray_angle_deg, flags,
            valid,
        )  # fmt: skip
    out = (points, residual_px, per_camera_px, residual_mm, n_cameras, ray_angle_deg, flags, valid)
    return groups, out
