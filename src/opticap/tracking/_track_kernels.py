"""Compiled steps of :meth:`opticap.tracking.track.Tracker.step` (``Tracker`` below).

Each makes the choices of the NumPy code it replaced, in the same arithmetic
order (where NumPy's own order differs from a plain loop, as in ``einsum``'s
sums of three products or the pairwise sum of eight, it is kept, so that the
tracks come out bit for bit the same); ``tests/test_track_compiled.py``
checks the passes against their originals, kept there.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from opticap.correspondence._assignment import assign_allowed
from opticap.correspondence._records import RigArrays
from opticap.correspondence._windows import by_x, window
from opticap.correspondence.triangulate import project_kernel as _project
from opticap.correspondence.triangulate import rays_kernel

__all__: list[str] = []

_F8 = NDArray[np.float64]


@numba.njit(cache=True, nogil=True)
def release_one_of_two(
    points: NDArray[np.float64],
    point_track: NDArray[np.int64],
    run: NDArray[np.int64],
    within_m: float,
) -> None:  # pragma: no cover - compiled
    """``_one_track_a_marker``'s pass: claimed pairs in order (first point, then second).

    Which pairs are close is settled before any point lets go; the claimed points
    are sorted by x, so that a point looks only at those within ``within_m`` in x.
    """
    n = len(points)
    claimed = np.flatnonzero(point_track >= 0)
    order, xs = by_x(points[:, 0], claimed)
    size = 2 * len(claimed) + 1
    a_s, b_s = np.empty(size, np.int64), np.empty(size, np.int64)
    m = 0
    for i in claimed:
        lo, hi = window(xs, points[i, 0], within_m)
        for j in order[lo:hi]:
            if j <= i:
                continue
            dx = points[i, 0] - points[j, 0]
            dy = points[i, 1] - points[j, 1]
            dz = points[i, 2] - points[j, 2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) < within_m:
                if m == size:
                    size *= 2
                    a_s = np.concatenate((a_s, np.empty(size - m, np.int64)))
                    b_s = np.concatenate((b_s, np.empty(size - m, np.int64)))
                a_s[m], b_s[m] = i, j
                m += 1
    a_s, b_s = a_s[:m], b_s[:m]
    for q in np.argsort(a_s * n + b_s, kind="mergesort"):  # by first point, then second
        i, j = a_s[q], b_s[q]
        if point_track[i] < 0 or point_track[j] < 0:
            continue
        loser = i if run[point_track[i]] < run[point_track[j]] else j
        point_track[loser] = -1


@numba.njit(cache=True, nogil=True, inline="always")
def _solve_sym3(
    a: tuple[float, float, float, float, float, float], b: tuple[float, float, float]
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``A x = b`` for a symmetric positive definite 3x3 ``A`` (by its adjugate);
    ``a`` is ``A``'s upper triangle (a00, a01, a02, a11, a12, a22)."""
    a00, a01, a02, a11, a12, a22 = a
    b0, b1, b2 = b
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) * inv,
        (c01 * b0 + c11 * b1 + c12 * b2) * inv,
        (c02 * b0 + c12 * b1 + c22 * b2) * inv,
    )


@numba.njit(cache=True, nogil=True)
def gate_pairs(
    z: NDArray[np.float64],
    pred: NDArray[np.float64],
    var_pred: NDArray[np.float64],
    cov: NDArray[np.float64],
    extra: NDArray[np.float64],
    limit_m: NDArray[np.float64],
    gate2: float,
) -> tuple[
    NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]
]:  # fmt: skip  # pragma: no cover - compiled
    """:func:`assign_points`' gate: the (point, track) pairs of points ``z`` and
    predictions ``pred`` that pass both the track's distance limit ``limit_m``
    and the gate ``gate2`` on the Mahalanobis distance (the prediction's
    variance ``var_pred`` in every direction plus the point's covariance:
    ``cov`` from its rays, plus ``extra`` in every direction), by point and
    then track. Returns points, tracks, Mahalanobis and squared distances.

    The predictions are sorted by x, so that a point looks only at those within
    the largest limit in x: the work grows with the pairs near each other.
    """
    n, n_tracks = len(z), len(pred)
    order, xs = by_x(pred[:, 0], np.arange(n_tracks))
    widest = limit_m.max() if n_tracks else 0.0
    size = 4 * (n + 1)
    e_i, e_j = np.empty(size, np.int64), np.empty(size, np.int64)
    e_maha, e_d2 = np.empty(size), np.empty(size)
    found = np.empty(n_tracks, np.int64)
    m = 0
    for i in range(n):
        c = cov[i]
        n_found = 0
        lo, hi = window(xs, z[i, 0], widest)
        for j in order[lo:hi]:
            k = n_found  # insertion, so that the tracks come in index order
            while k > 0 and found[k - 1] > j:
                found[k] = found[k - 1]
                k -= 1
            found[k] = j
            n_found += 1
        for f in range(n_found):
            j = found[f]
            dx = z[i, 0] - pred[j, 0]
            dy = z[i, 1] - pred[j, 1]
            dz = z[i, 2] - pred[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if not d2 <= limit_m[j] * limit_m[j]:
                continue
            v = var_pred[j] + extra[i]
            x0, x1, x2 = _solve_sym3(
                (c[0, 0] + v, c[0, 1], c[0, 2], c[1, 1] + v, c[1, 2], c[2, 2] + v), (dx, dy, dz)
            )
            maha = dx * x0 + dy * x1 + dz * x2
            if not maha <= gate2:
                continue
            if m == size:
                size *= 2
                e_i = np.concatenate((e_i, np.empty(size - m, np.int64)))
                e_j = np.concatenate((e_j, np.empty(size - m, np.int64)))
                e_maha = np.concatenate((e_maha, np.empty(size - m)))
                e_d2 = np.concatenate((e_d2, np.empty(size - m)))
            e_i[m], e_j[m], e_maha[m], e_d2[m] = i, j, maha, d2
            m += 1
    return e_i[:m], e_j[:m], e_maha[:m], e_d2[:m]


MAX_FLOAT = float(np.finfo(np.float64).max)


@numba.njit(cache=True, nogil=True)
def ray_information(
    points: NDArray[np.float64],
    centres: NDArray[np.float64],
    focal: NDArray[np.float64],
    used: NDArray[np.bool_],
    centroid_px: float,
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """:func:`measurement_axes`' (K, 3, 3) information of each point: per
    used camera ``(focal / (centroid_px * distance))**2`` times the projector
    across the camera's ray (``I - u u^T``), plus the identity (a 1 m prior)."""
    n_points, n_cam = used.shape
    info = np.zeros((n_points, 3, 3))
    u = np.empty(3)
    for k in range(n_points):
        for c in range(n_cam):
            d0 = points[k, 0] - centres[c, 0]
            d1 = points[k, 1] - centres[c, 1]
            d2 = points[k, 2] - centres[c, 2]
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            w = (focal[c] / (centroid_px * dist)) ** 2 if used[k, c] else 0.0
            u[0], u[1], u[2] = d0 / dist, d1 / dist, d2 / dist
            for a in range(3):  # as nan_to_num
                if np.isnan(u[a]):
                    u[a] = 0.0
                elif np.isinf(u[a]):
                    u[a] = MAX_FLOAT if u[a] > 0 else -MAX_FLOAT
            for i in range(3):
                for j in range(3):
                    info[k, i, j] += w * ((1.0 if i == j else 0.0) - u[i] * u[j])
        for i in range(3):
            info[k, i, i] += 1.0
    return info


class RayGate(NamedTuple):
    """The gate of a single-camera update: ``px`` plus ``sigma`` times the track's
    uncertainty in px, at most ``max_px``."""

    px: float
    sigma: float
    max_px: float


@numba.njit(cache=True, nogil=True)
def single_blob_picks(
    cam: NDArray[np.int64],
    xu: NDArray[np.float64],
    yu: NDArray[np.float64],
    xy: NDArray[np.float64],
    depth: NDArray[np.float64],
    sigma_m: NDArray[np.float64],
    focal: NDArray[np.float64],
    gate: RayGate,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover
    """:func:`frame_update`'s choice of one free blob per unmeasured confirmed track.

    Camera by camera, each track (projected at ``xy`` (C, T, 2), ``depth`` (C, T))
    proposes its nearest blob (camera ``cam``, ideal px ``xu``, ``yu``) in its
    :class:`RayGate` (its uncertainty ``sigma_m`` in px at focal ``focal``); a
    blob proposed by several tracks goes to the best score, and a track proposed
    several blobs keeps its best. Returns (track, blob, camera) in the order the
    choices were first made (the order of the dictionaries this replaced).
    """
    gate_px, gate_sigma, ray_gate_px = gate.px, gate.sigma, gate.max_px
    n_cam, n_tracks = depth.shape
    n = len(cam)
    score_b = np.full(n, np.inf)
    track_b = np.full(n, -1, np.int64)
    first = np.empty(n, np.int64)  # blobs in the order first proposed
    n_first = 0
    for c in range(n_cam):
        sel = np.flatnonzero(cam == c)
        if len(sel) == 0:
            continue
        ok = depth[c] > 0
        if not ok.any():
            continue
        radius = np.empty(n_tracks)
        for k in range(n_tracks):
            r = gate_px + gate_sigma * sigma_m[k] * focal[c] / (depth[c, k] if ok[k] else 1.0)
            radius[k] = min(r, ray_gate_px)
        for k in range(n_tracks):
            best_j, best_s = -1, np.inf
            for j in range(len(sel)):
                if ok[k]:
                    dx = xu[sel[j]] - xy[c, k, 0]
                    dy = yu[sel[j]] - xy[c, k, 1]
                    sc = np.sqrt(dx * dx + dy * dy) / radius[k]
                else:
                    sc = np.inf
                if np.isnan(sc):  # as argmin: the first NaN
                    best_j, best_s = j, sc
                    break
                if best_j < 0 or sc < best_s:
                    best_j, best_s = j, sc
            if best_s <= 1.0:
                b = sel[best_j]
                if track_b[b] < 0:
                    first[n_first] = b
                    n_first += 1
                    score_b[b], track_b[b] = best_s, k
                elif best_s < score_b[b]:
                    score_b[b], track_b[b] = best_s, k
    score_t = np.full(n_tracks, np.inf)
    blob_t = np.full(n_tracks, -1, np.int64)
    order = np.empty(n_tracks, np.int64)  # tracks in the order first chosen
    n_order = 0
    for q in range(n_first):
        b = first[q]
        k = track_b[b]
        if blob_t[k] < 0:
            order[n_order] = k
            n_order += 1
            score_t[k], blob_t[k] = score_b[b], b
        elif score_b[b] < score_t[k]:
            score_t[k], blob_t[k] = score_b[b], b
    ks = order[:n_order].copy()
    picks = blob_t[ks]
    return ks, picks, cam[picks]


# --------------------------------------------------------------------------- the frame's update


class Settings(NamedTuple):
    """What the compiled frame update needs of the tracker and its settings."""

    measurement_var: float  # measurement_m squared, m^2
    centroid_px: float
    mean_focal: float  # px
    gate2: float  # gate_sigma squared
    gate_sigma: float
    max_gate_m: float
    reid_gate_m: float
    reid_ratio: float
    second_image_m: float
    anisotropic: bool
    single_camera: bool
    predict_px: float
    ray_gate_px: float
    confirm_frames: int
    confirm_two_frames: int
    max_coast: int
    speed_var: float  # initial_speed_m_s squared
    accel_var: float  # (initial_speed_m_s * frame_rate / 4) squared
    measured_status: int  # the samples' Status codes
    predicted_status: int


class TrackState(NamedTuple):
    """The active tracks, one row each (a struct of arrays).

    Fields
    ------
    ids : (T,) int64
    X : (T, k, 3) float64
        Kalman state: position (m), velocity (m/frame) and, with ``k == 3``,
        acceleration (m/frame^2).
    P : (T, k, k) float64
        State covariance (the same for x, y and z).
    last : (T,) int64
        Frame last measured.
    run : (T,) int64
        Frames measured in a row, up to ``last``.
    confirmed : (T,) bool
    wide : (T,) bool
        Seen by three or more cameras at least once.
    """

    ids: NDArray[np.int64]
    X: _F8
    P: _F8
    last: NDArray[np.int64]
    run: NDArray[np.int64]
    confirmed: NDArray[np.bool_]
    wide: NDArray[np.bool_]


class FramePoints(NamedTuple):
    """A frame's match as the update takes it (fields of
    :class:`opticap.correspondence.match.FrameMatch`).

    Fields
    ------
    points : (K, 3) float64, world, metres
    residual_px, residual_mm, ray_angle_deg : (K,) float64
    n_cameras : (K,) int16
    used : (K, C) bool
        Cameras whose blob the point uses.
    unused_rows : (U,) int64
        Rows of the blob table that no point used.
    """

    points: _F8
    residual_px: _F8
    residual_mm: _F8
    n_cameras: NDArray[np.int16]
    ray_angle_deg: _F8
    used: NDArray[np.bool_]
    unused_rows: NDArray[np.int64]


class BlobColumns(NamedTuple):
    """The blob table's columns that the single-camera updates read.

    Fields
    ------
    xu, yu : (N,) float64
        Ideal (undistorted) px.
    camera : (N,) int
        The table's camera codes.
    rig_index : (n_codes,) int64
        Each code's camera in rig order.
    """

    xu: _F8
    yu: _F8
    camera: NDArray[Any]
    rig_index: NDArray[np.int64]


class FrameUpdate(NamedTuple):
    """What :func:`frame_update` returns.

    Fields
    ------
    tracks : TrackState
        The tracks after the frame (lost ones gone, new ones added).
    samples : (n, N_SAMPLE_COLUMNS) float64
        The frame's samples.
    next_id : int
    newly_confirmed : (m,) int64
        Ids of the tracks confirmed in this frame.
    undecidable_new : (a,) int64
        Ids of the new tracks started at undecidable re-identifications.
    undecidable_candidates : (a, T') int64
        Each one's candidates' ids, the chosen first, -1 padded.
    """

    tracks: TrackState
    samples: _F8
    next_id: int
    newly_confirmed: NDArray[np.int64]
    undecidable_new: NDArray[np.int64]
    undecidable_candidates: NDArray[np.int64]


#: Sample columns: frame, track id, x, y, z, status, residual px, cameras, residual mm,
#: and for a single-camera update its ray's origin and direction.
N_SAMPLE_COLUMNS = 15


@numba.njit(cache=True, nogil=True)
def numpy_sum(a: _F8) -> float:  # pragma: no cover - compiled
    """``a.sum()`` of a short vector (up to 128 values) in NumPy's order: in turn below
    eight values, else eight running sums joined pairwise, then the rest."""
    n = len(a)
    if n < 8:
        total = 0.0
        for i in range(n):
            total += a[i]
        return total
    r = a[:8].copy()
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += a[i + j]
        i += 8
    total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        total += a[i]
        i += 1
    return total


@numba.njit(cache=True, nogil=True)
def measurement_variance(
    points: _F8, ray_angle_deg: _F8, n_cameras: NDArray[np.int16], residual_mm: _F8,
    centres: _F8, s: Settings,
) -> _F8:  # fmt: skip  # pragma: no cover - compiled
    """Each point's variance (m^2): the lateral noise at its mean camera distance
    over the sine of its rays' angle (at least 0.05), shared among its cameras,
    plus ``measurement_m`` and its residual. A point from two nearly parallel
    rays is poorly known in depth; from many well-spread rays, to about the
    lateral noise."""
    n_cam = len(centres)
    out = np.empty(len(points))
    dist = np.empty(n_cam)
    for k in range(len(points)):
        for c in range(n_cam):
            d0 = points[k, 0] - centres[c, 0]
            d1 = points[k, 1] - centres[c, 1]
            d2 = points[k, 2] - centres[c, 2]
            dist[c] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        lateral = s.centroid_px * (numpy_sum(dist) / n_cam) / s.mean_focal
        sin = max(np.sin(np.radians(ray_angle_deg[k])), 0.05)
        if np.isnan(ray_angle_deg[k]):
            sin = np.nan
        n = max(np.float64(n_cameras[k]) - 1.0, 1.0)
        q = lateral / sin
        e = residual_mm[k] / 1000.0
        out[k] = s.measurement_var + q * q / n + e * e
    return out


@numba.njit(cache=True, nogil=True)
def measurement_covariance(
    points: _F8, used: NDArray[np.bool_], residual_mm: _F8, centres: _F8, focal: _F8,
    s: Settings,
) -> tuple[_F8, _F8]:  # fmt: skip  # pragma: no cover - compiled
    """Each point's covariance from its rays (K, 3, 3), m^2, and the variance it has
    besides in every direction (K,): ``measurement_m`` and its own residual.

    Every used camera's ray pins the point in the two directions across it
    (:func:`ray_information`); along the rays it is known only as well as their
    spread allows (two nearly parallel rays: poorly in depth, well sideways).
    The covariance is the inverse of the summed information (whose 1 m prior
    keeps it invertible).
    """
    info = ray_information(points, centres, focal, used, s.centroid_px)
    cov = np.empty((len(points), 3, 3))
    extra = np.empty(len(points))
    for k in range(len(points)):
        m = info[k]
        for j in range(3):
            e0, e1, e2 = (
                (1.0 if j == 0 else 0.0),
                (1.0 if j == 1 else 0.0),
                (1.0 if j == 2 else 0.0),
            )
            col = _solve_sym3((m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2]), (e0, e1, e2))
            for i in range(3):
                cov[k, i, j] = col[i]
        e_m = residual_mm[k] / 1000.0
        extra[k] = s.measurement_var + e_m * e_m
    return cov, extra


@numba.njit(cache=True, nogil=True)
def _kalman_update(
    X: _F8, P: _F8, i: int, z0: float, z1: float, z2: float, r: float
) -> None:  # pragma: no cover - compiled
    """Kalman update of track ``i`` with a position ``z`` of variance ``r`` (m^2)."""
    k = X.shape[1]
    S = P[i, 0, 0] + r
    gain = np.empty(k)
    for a in range(k):
        gain[a] = P[i, a, 0] / S
    innov0, innov1, innov2 = z0 - X[i, 0, 0], z1 - X[i, 0, 1], z2 - X[i, 0, 2]
    for a in range(k):
        X[i, a, 0] += gain[a] * innov0
        X[i, a, 1] += gain[a] * innov1
        X[i, a, 2] += gain[a] * innov2
    for a in range(k):
        for b in range(k):
            P[i, a, b] = P[i, a, b] - gain[a] * gain[b] * S


@numba.njit(cache=True, nogil=True)
def assign_points(
    tracks: NDArray[np.int64], z: _F8, cov: _F8, extra: _F8, state: TrackState, frame: int,
    s: Settings,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:  # fmt: skip
    """Points ``z`` to the rows ``tracks`` of ``state`` (-1 for none), by the
    minimum-cost assignment of Mahalanobis distances inside the gates.

    A point whose track was unmeasured for a while, with another such candidate
    track nearly as near (``reid_ratio``), is undecidable: it takes no track.
    Returns the rows, and per undecidable point its index and its candidates'
    ids (-1 padded), the chosen first.
    """
    X, P, last, ids = state.X, state.P, state.last, state.ids
    n, T = len(z), len(tracks)
    pred = np.empty((T, 3))
    var_pred = np.empty(T)
    limit = np.empty(T)
    for j in range(T):
        for a in range(3):
            pred[j, a] = X[tracks[j], 0, a]
        var_pred[j] = P[tracks[j], 0, 0]
        limit[j] = s.reid_gate_m if frame - last[tracks[j]] > 1 else s.max_gate_m
    e_i, e_j, e_maha, e_d2 = gate_pairs(z, pred, var_pred, cov, extra, limit, s.gate2)
    out = np.full(n, -1, np.int64)
    if len(e_i) == 0:
        return out, np.zeros(0, np.int64), np.zeros((0, T), np.int64)
    per_point = np.bincount(e_i, minlength=n)
    if per_point.max() <= 1 and np.bincount(e_j, minlength=T).max() <= 1:
        # Each point fits one track at most and each track one point: the pairs are
        # the assignment, and no point has another candidate (nothing undecidable).
        for q in range(len(e_i)):
            out[e_i[q]] = tracks[e_j[q]]
        return out, np.zeros(0, np.int64), np.zeros((0, T), np.int64)
    # The minimum-cost assignment with 1e6 outside the gates, solved for each
    # connected piece of the allowed pairs apart (the same pairs, by point).
    rows, cols = assign_allowed(n, T, e_i, e_j, e_maha, 1e6)
    first = np.zeros(n + 1, np.int64)  # point i's pairs: first[i]:first[i + 1]
    first[1:] = np.cumsum(per_point)
    n_coasting = 0
    for q in range(len(rows)):
        n_coasting += frame - last[tracks[cols[q]]] > 1
    amb_point = np.empty(n_coasting, np.int64)
    amb_ids = np.full((n_coasting, T), -1, np.int64)
    n_amb = 0
    for q in range(len(rows)):
        i, j = rows[q], cols[q]
        if frame - last[tracks[j]] > 1:
            dist_j = 0.0
            for e in range(first[i], first[i + 1]):
                if e_j[e] == j:
                    dist_j = np.sqrt(e_d2[e])
            n_close = 0
            for e in range(first[i], first[i + 1]):
                o = e_j[e]
                if o != j and np.sqrt(e_d2[e]) < s.reid_ratio * dist_j:
                    if frame - last[tracks[o]] > 1:
                        n_close += 1
                        amb_ids[n_amb, n_close] = ids[tracks[o]]
            if n_close:
                amb_ids[n_amb, 0] = ids[tracks[j]]
                amb_point[n_amb] = i
                n_amb += 1
                continue
        out[i] = tracks[j]
    return out, amb_point[:n_amb], amb_ids[:n_amb]


@numba.njit(cache=True, nogil=True)
def second_images(
    points: _F8, point_track: NDArray[np.int64], within_m: float
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
    """Unclaimed points within ``within_m`` of a claimed one (the same marker again)."""
    n = len(points)
    out = np.zeros(n, np.bool_)
    for i in range(n):
        if point_track[i] >= 0:
            continue
        for j in range(n):
            if point_track[j] < 0:
                continue
            dx = points[i, 0] - points[j, 0]
            dy = points[i, 1] - points[j, 1]
            dz = points[i, 2] - points[j, 2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) < within_m:
                out[i] = True
                break
    return out


@numba.njit(cache=True, nogil=True)
def _sample_rows(
    out: _F8, frame: int, track_ids: NDArray[np.int64], xyz: _F8, status: int,
    residual_px: _F8, n_cameras: NDArray[Any], residual_mm: _F8,
) -> int:  # fmt: skip  # pragma: no cover - compiled
    """Sample rows (:data:`N_SAMPLE_COLUMNS`) at the start of ``out``; how many."""
    for k in range(len(track_ids)):
        out[k, 0] = frame
        out[k, 1] = track_ids[k]
        out[k, 2:5] = xyz[k]
        out[k, 5] = status
        out[k, 6] = residual_px[k]
        out[k, 7] = n_cameras[k]
        out[k, 8] = residual_mm[k]
        out[k, 9:15] = np.nan
    return len(track_ids)


class Claims(NamedTuple):
    """Which track each of a frame's points went to (:func:`claim_points`).

    Fields
    ------
    point_track : (K,) int64
        Each point's track row, -1 for none.
    second : (K,) bool
        Points that are a second image of a claimed marker (they start no track).
    undecidable : (a,) int64
        Points whose re-identification was undecidable, and ``candidates`` (a, T)
        their candidate tracks' ids, the chosen first, -1 padded.
    cov : (K, 3, 3) float64
        Each point's covariance from its rays, m^2 (:func:`measurement_covariance`),
        and ``extra`` (K,) the variance it has besides in every direction.
    """

    point_track: NDArray[np.int64]
    second: NDArray[np.bool_]
    undecidable: NDArray[np.int64]
    candidates: NDArray[np.int64]
    cov: _F8
    extra: _F8


@numba.njit(cache=True, nogil=True)
def claim_points(
    state: TrackState, m: FramePoints, rig: RigArrays, s: Settings, frame: int
) -> Claims:  # pragma: no cover - compiled
    """Points to tracks: the tracks measured in the previous frame claim first; two of
    them on one marker keep the longer run, and the other's point is a second image;
    the tracks coasting may then claim what is left (re-identification), where
    decidable (:func:`assign_points`)."""
    points, T = m.points, len(state.ids)
    n_pts = len(points)
    point_track = np.full(n_pts, -1, np.int64)
    second = np.zeros(n_pts, np.bool_)
    amb_point = np.zeros(0, np.int64)
    amb_ids = np.zeros((0, max(T, 1)), np.int64)
    cov = np.zeros((0, 3, 3))
    extra = np.zeros(0)
    if T and n_pts:
        cov, extra = measurement_covariance(
            points, m.used, m.residual_mm, rig.centres, rig.focal, s
        )
        for first in (True, False):
            group = np.flatnonzero((frame - state.last <= 1) == first)
            free = np.flatnonzero((point_track < 0) & ~second)
            if len(group) and len(free):
                pt, a_pt, a_ids = assign_points(
                    group, points[free], cov[free], extra[free], state, frame, s
                )
                point_track[free] = pt
                if len(a_pt):
                    amb_point = np.concatenate((amb_point, free[a_pt]))
                    pad = np.full((len(a_pt), amb_ids.shape[1]), -1, np.int64)
                    pad[:, : a_ids.shape[1]] = a_ids
                    amb_ids = np.concatenate((amb_ids, pad))
            if first and s.second_image_m > 0:
                release_one_of_two(points, point_track, state.run, s.second_image_m)
                second = second_images(points, point_track, s.second_image_m)
    return Claims(point_track, second, amb_point, amb_ids, cov, extra)


@numba.njit(cache=True, nogil=True)
def point_updates(
    state: TrackState, m: FramePoints, claims: Claims, r_all: _F8, s: Settings
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
    """The Kalman update of every track from its point (variance ``r_all``); a point
    from nearly parallel rays is known only to its covariance along the innovation
    (``anisotropic``). Returns which tracks were measured."""
    X, P, points = state.X, state.P, m.points
    cov, extra = claims.cov, claims.extra
    idx = np.flatnonzero(claims.point_track >= 0)
    tr = claims.point_track[idx]
    measured = np.zeros(len(state.ids), np.bool_)
    for q in range(len(idx)):
        k, i = idx[q], tr[q]
        r = r_all[k]
        if s.anisotropic:
            d0 = points[k, 0] - X[i, 0, 0]
            d1 = points[k, 1] - X[i, 0, 1]
            d2 = points[k, 2] - X[i, 0, 2]
            norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if norm > 0:
                u0, u1, u2 = d0 / norm, d1 / norm, d2 / norm
                c = cov[k]
                r_dir = (
                    u0 * (c[0, 0] * u0 + c[0, 1] * u1 + c[0, 2] * u2)
                    + u1 * (c[1, 0] * u0 + c[1, 1] * u1 + c[1, 2] * u2)
                    + u2 * (c[2, 0] * u0 + c[2, 1] * u1 + c[2, 2] * u2)
                ) + extra[k]
                r = max(r, r_dir)
        _kalman_update(X, P, i, points[k, 0], points[k, 1], points[k, 2], r)
        measured[i] = True
    return measured


@numba.njit(cache=True, nogil=True)
def ray_updates(
    state: TrackState, m: FramePoints, blobs: BlobColumns, rig: RigArrays, s: Settings,
    measured: NDArray[np.bool_],
) -> tuple[NDArray[np.int64], _F8]:  # fmt: skip  # pragma: no cover - compiled
    """Single-camera updates along rays for the confirmed tracks still unmeasured: each
    takes its free blob (:func:`single_blob_picks`) and is moved to the nearest point
    of that blob's ray. They refine the state but do not reset the loss clock.
    Returns the tracks so updated and their rays (n, 6: origin, unit direction)."""
    X, P = state.X, state.P
    xu, yu, blob_camera, rig_index = blobs
    centres, focal = rig.centres, rig.focal
    single_t = np.zeros(0, np.int64)
    single_ray = np.zeros((0, 6))
    cand = np.flatnonzero(~measured & state.confirmed)
    unused_rows = m.unused_rows
    if not (s.single_camera and len(cand) and len(unused_rows)):
        return single_t, single_ray
    free_rows = unused_rows[np.isfinite(xu[unused_rows])]
    cam = rig_index[blob_camera[free_rows].astype(np.int64)]
    pred = np.empty((len(cand), 3))
    sigma = np.empty(len(cand))
    for q in range(len(cand)):
        pred[q] = X[cand[q], 0]
        sigma[q] = np.sqrt(P[cand[q], 0, 0] + s.measurement_var)
    xy, depth = _project(rig.P, pred)
    gate = RayGate(s.predict_px, s.gate_sigma, s.ray_gate_px)
    ks, picks, cams = single_blob_picks(
        cam, xu[free_rows], yu[free_rows], xy, depth, sigma, focal, gate
    )
    single_t = cand[ks]
    single_ray = np.empty((len(ks), 6))
    rows_xy = np.empty((len(ks), 2))
    rows_xy[:, 0] = xu[free_rows[picks]]
    rows_xy[:, 1] = yu[free_rows[picks]]
    rays = rays_kernel(rig.ray_matrices, cams, rows_xy)
    for q in range(len(ks)):
        ti, c = cand[ks[q]], cams[q]
        ray = rays[q]
        o = centres[c]
        w0, w1, w2 = X[ti, 0, 0] - o[0], X[ti, 0, 1] - o[1], X[ti, 0, 2] - o[2]
        t = (w0 * ray[0] + w1 * ray[1]) + w2 * ray[2]
        lateral = 0.5 * np.sqrt(w0 * w0 + w1 * w1 + w2 * w2) / focal[c]  # 0.5 px there
        # As Python's float power (the C library's pow), not a product.
        var = max(s.measurement_var, math.pow(lateral, 2.0))
        _kalman_update(X, P, ti, o[0] + ray[0] * t, o[1] + ray[1] * t, o[2] + ray[2] * t, var)
        single_ray[q, 0], single_ray[q, 1], single_ray[q, 2] = o[0], o[1], o[2]
        single_ray[q, 3], single_ray[q, 4], single_ray[q, 5] = ray[0], ray[1], ray[2]
    return single_t, single_ray


@numba.njit(cache=True, nogil=True)
def frame_samples(
    state: TrackState, m: FramePoints, claims: Claims, single: tuple[NDArray[np.int64], _F8],
    coasting: NDArray[np.int64], new_ids: NDArray[np.int64], s: Settings, frame: int,
) -> _F8:  # fmt: skip  # pragma: no cover - compiled
    """The frame's samples (:data:`N_SAMPLE_COLUMNS`): the measured tracks, those
    updated along a ray (``single``: rows and rays), the ``coasting`` ones at their
    prediction, then the new tracks ``new_ids`` at the points nobody claimed."""
    ids, X = state.ids, state.X
    points, residual_px, residual_mm, n_cameras = (
        m.points,
        m.residual_px,
        m.residual_mm,
        m.n_cameras,
    )
    single_t, single_ray = single
    idx = np.flatnonzero(claims.point_track >= 0)
    tr = claims.point_track[idx]
    new = np.flatnonzero((claims.point_track < 0) & ~claims.second)
    rows = np.empty((len(idx) + len(single_t) + len(coasting) + len(new), N_SAMPLE_COLUMNS))
    n = _sample_rows(
        rows, frame, ids[tr], points[idx], s.measured_status, residual_px[idx], n_cameras[idx],
        residual_mm[idx],
    )  # fmt: skip
    for q in range(len(single_t)):
        rows[n, 0], rows[n, 1] = frame, ids[single_t[q]]
        rows[n, 2:5] = X[single_t[q], 0]
        rows[n, 5], rows[n, 6], rows[n, 7], rows[n, 8] = s.measured_status, np.nan, 1, np.nan
        rows[n, 9:15] = single_ray[q]
        n += 1
    nan = np.full(len(coasting), np.nan)
    n += _sample_rows(
        rows[n:], frame, ids[coasting], X[coasting, 0], s.predicted_status, nan,
        np.zeros(len(coasting), np.int64), nan,
    )  # fmt: skip
    n += _sample_rows(
        rows[n:], frame, new_ids, points[new], s.measured_status, residual_px[new],
        n_cameras[new], residual_mm[new],
    )  # fmt: skip
    return rows


@numba.njit(cache=True, nogil=True)
def next_state(
    state: TrackState, alive: NDArray[np.int64], points_new: _F8, new_ids: NDArray[np.int64],
    s: Settings, frame: int,
) -> TrackState:  # fmt: skip  # pragma: no cover - compiled
    """The tracks ``alive`` and one new tentative track at each of ``points_new``: at
    rest, with the measurement's variance in position and the initial speed's (and
    acceleration's) in the rest of the state."""
    ids, X, P, last, run, confirmed, wide = state
    k = X.shape[1]
    n_new = len(new_ids)
    X0 = np.zeros((n_new, k, 3))
    P0 = np.zeros((n_new, k, k))
    for q in range(n_new):
        X0[q, 0] = points_new[q]
        P0[q, 0, 0] = s.measurement_var
        P0[q, 1, 1] = s.speed_var
        if k == 3:
            P0[q, 2, 2] = s.accel_var
    return TrackState(
        np.concatenate((ids[alive], new_ids)),
        np.concatenate((X[alive], X0)),
        np.concatenate((P[alive], P0)),
        np.concatenate((last[alive], np.full(n_new, frame, np.int64))),
        np.concatenate((run[alive], np.ones(n_new, np.int64))),
        np.concatenate((confirmed[alive], np.zeros(n_new, np.bool_))),
        np.concatenate((wide[alive], np.zeros(n_new, np.bool_))),
    )


@numba.njit(cache=True, nogil=True)
def frame_update(
    state: TrackState,
    m: FramePoints,
    blobs: BlobColumns,
    rig: RigArrays,
    s: Settings,
    frame: int,
    next_id: int,
) -> FrameUpdate:  # pragma: no cover - compiled
    """``Tracker.step`` after the frame's match: points to tracks (:func:`claim_points`),
    the Kalman updates (:func:`point_updates`, then along single cameras' rays for the
    confirmed tracks left: :func:`ray_updates`), the tracks confirmed and lost, the
    samples (:func:`frame_samples`) and the tracks started (:func:`next_state`).

    ``state``'s arrays are updated in place (``X``, ``P``, ``last``, ``run``,
    ``confirmed``, ``wide``), and the tracks after the frame returned
    (:class:`FrameUpdate`).
    """
    ids, last, run, confirmed, wide = state.ids, state.last, state.run, state.confirmed, state.wide
    T = len(ids)
    r_all = measurement_variance(
        m.points, m.ray_angle_deg, m.n_cameras, m.residual_mm, rig.centres, s
    )
    claims = claim_points(state, m, rig, s, frame)
    measured = point_updates(state, m, claims, r_all, s)
    single_t, single_ray = ray_updates(state, m, blobs, rig, s, measured)
    idx = np.flatnonzero(claims.point_track >= 0)
    tr = claims.point_track[idx]
    new = np.flatnonzero((claims.point_track < 0) & ~claims.second)
    single = np.zeros(T, np.bool_)
    single[single_t] = True
    for i in range(T):
        if measured[i]:
            last[i] = frame
            run[i] += 1
        else:
            run[i] = 0
    for q in range(len(idx)):
        wide[tr[q]] |= m.n_cameras[idx[q]] >= 3
    newly = ~confirmed & (run >= s.confirm_frames) & (wide | (run >= s.confirm_two_frames))
    confirmed |= newly
    coasting = np.flatnonzero(~measured & ~single & confirmed)
    new_ids = np.arange(next_id, next_id + len(new))
    rows = frame_samples(state, m, claims, (single_t, single_ray), coasting, new_ids, s, frame)
    # Tentative tracks that missed a frame die; confirmed ones are lost after coasting
    # too long. New tracks from the points nobody claimed.
    alive = np.flatnonzero((measured | confirmed) & (frame - last <= s.max_coast))
    tracks = next_state(state, alive, m.points[new], new_ids, s, frame)
    # Undecidable re-identifications: the new track each such point started.
    amb_point = claims.undecidable
    amb_new = np.empty(len(amb_point), np.int64)
    for q in range(len(amb_point)):
        amb_new[q] = new_ids[np.flatnonzero(new == amb_point[q])[0]]
    return FrameUpdate(tracks, rows, next_id + len(new), ids[newly], amb_new, claims.candidates)


@numba.njit(cache=True, nogil=True)
def predict(
    X: _F8, P: _F8, F: _F8, Q: _F8, confirmed: NDArray[np.bool_]
) -> tuple[_F8, _F8, _F8, _F8]:  # pragma: no cover - compiled
    """The tracks' states and covariances one frame on (``F X``, ``F P F^T + Q``),
    and the confirmed ones' predicted positions (M, 3) and one-sigma radii (M,)."""
    T, k = X.shape[0], X.shape[1]
    Xn = np.empty_like(X)
    Pn = np.empty_like(P)
    FP = np.empty((k, k))
    for t in range(T):
        for i in range(k):
            for c in range(3):
                total = 0.0
                for j in range(k):
                    total += F[i, j] * X[t, j, c]
                Xn[t, i, c] = total
        for i in range(k):
            for j in range(k):
                total = 0.0
                for m in range(k):
                    total += F[i, m] * P[t, m, j]
                FP[i, j] = total
        for i in range(k):
            for j in range(k):
                total = 0.0
                for m in range(k):
                    total += FP[i, m] * F[j, m]
                Pn[t, i, j] = total + Q[i, j]
    sel = np.flatnonzero(confirmed)
    pred = np.empty((len(sel), 3))
    sigma = np.empty(len(sel))
    for q in range(len(sel)):
        pred[q] = Xn[sel[q], 0]
        sigma[q] = np.sqrt(Pn[sel[q], 0, 0])
    return Xn, Pn, pred, sigma


@numba.njit(cache=True, nogil=True)
def _polyfit_at_zero(t: _F8, x: _F8, deg: int) -> _F8:  # pragma: no cover - compiled
    """The least-squares polynomial of degree ``deg`` through ``x`` (n, 3) at times
    ``t`` (n,), at time 0: as ``numpy.polynomial.polynomial.polyfit`` computes it
    (columns of the Vandermonde matrix scaled to unit length, LAPACK's ``gelsd``)."""
    n = len(t)
    van = np.empty((n, deg + 1))
    for i in range(n):
        van[i, 0] = 1.0
        for d in range(1, deg + 1):
            van[i, d] = van[i, d - 1] * t[i]
    scl = np.empty(deg + 1)
    for d in range(deg + 1):
        total = 0.0
        for i in range(n):
            total += van[i, d] * van[i, d]
        scl[d] = np.sqrt(total) if total != 0 else 1.0
    for i in range(n):
        for d in range(deg + 1):
            van[i, d] /= scl[d]
    coef = np.linalg.lstsq(van, x, n * np.finfo(np.float64).eps)[0]
    return coef[0] / scl[0]


@numba.njit(cache=True, nogil=True)
def pin_to_rays(
    pos: _F8, ncam: NDArray[np.int16], at: NDArray[np.int64], rays: _F8, reach: int
) -> None:  # pragma: no cover - compiled
    """Single-camera samples moved along their ray to where the track's neighbours put them.

    Along its one ray a single-camera sample is only the forward filter's
    guess. Where the track has samples of two cameras or more within
    ``reach`` frames on both sides, a polynomial in time through up to three
    of them on each side (cubic with four or more, else a line) gives the
    position, and the sample takes the point of its ray nearest to it.
    ``at`` (n, 2) holds each single-camera sample's row and column, ``rays``
    (n, 6) its ray (origin, unit direction). ``pos`` is changed in place.
    """
    F = pos.shape[0]
    for k in range(len(at)):
        r, c = at[k, 0], at[k, 1]
        before = np.empty(3, np.int64)
        n_before = 0
        for q in range(r - 1, max(r - reach, 0) - 1, -1):  # the nearest three, latest first
            if ncam[q, c] >= 2:
                before[n_before] = q
                n_before += 1
                if n_before == 3:
                    break
        after = np.empty(3, np.int64)
        n_after = 0
        for q in range(r + 1, min(r + reach + 1, F)):
            if ncam[q, c] >= 2:
                after[n_after] = q
                n_after += 1
                if n_after == 3:
                    break
        if n_before == 0 or n_after == 0:
            continue
        n = n_before + n_after
        t = np.empty(n)
        x = np.empty((n, 3))
        for q in range(n_before):  # in time order
            row = before[n_before - 1 - q]
            t[q] = row - r
            x[q] = pos[row, c]
        for q in range(n_after):
            t[n_before + q] = after[q] - r
            x[n_before + q] = pos[after[q], c]
        near = _polyfit_at_zero(t, x, 3 if n >= 4 else 1)
        o0, o1, o2 = rays[k, 0], rays[k, 1], rays[k, 2]
        d0, d1, d2 = rays[k, 3], rays[k, 4], rays[k, 5]
        along = ((near[0] - o0) * d0 + (near[1] - o1) * d1) + (near[2] - o2) * d2
        pos[r, c, 0] = o0 + d0 * along
        pos[r, c, 1] = o1 + d1 * along
        pos[r, c, 2] = o2 + d2 * along
