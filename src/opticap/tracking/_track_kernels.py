"""Compiled steps of :meth:`opticap.tracking.track.Tracker.step` (``Tracker`` below).

Each makes the choices of the NumPy code it replaced, in the same arithmetic
order (where NumPy's own order differs from a plain loop, as in ``einsum``'s
sums of three products or the pairwise sum of eight, it is kept, so that the
tracks come out bit for bit the same); ``tests/test_track_compiled.py``
checks the passes against their originals, kept there.

The frame's update is here, in its stages (:func:`frame_update`); the records it
takes and returns are in :mod:`._track_records`, and the gate it claims points
with (variances, Mahalanobis pairs, the assignment, second images, single-camera
picks, the Kalman update) in :mod:`._track_gate`. The stages are inlined into
:func:`frame_update` at numba's IR level (``inline="always"``), so that the
first run after an install optimises their code once, not once in each stage
and again in the frame (see :mod:`opticap.correspondence._match_kernels`).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from opticap.correspondence._records import RigArrays
from opticap.correspondence.triangulate import project_kernel as _project
from opticap.correspondence.triangulate import rays_kernel
from opticap.model.arrays import B1, F8, I2, I8
from opticap.tracking._track_gate import (
    assign_points,
    gate_pairs,
    kalman_update,
    measurement_covariance,
    measurement_variance,
    ray_information,
    release_one_of_two,
    second_images,
    single_blob_picks,
)
from opticap.tracking._track_records import (
    HISTORY_FRAMES,
    N_SAMPLE_COLUMNS,
    BlobColumns,
    Claims,
    FramePoints,
    FrameUpdate,
    OtherTracks,
    RayGate,
    Settings,
    TrackState,
)

__all__ = [
    "HISTORY_FRAMES",
    "N_SAMPLE_COLUMNS",
    "BlobColumns",
    "Claims",
    "FramePoints",
    "FrameUpdate",
    "RayGate",
    "Settings",
    "TrackState",
    "claim_points",
    "frame_samples",
    "frame_update",
    "gate_pairs",
    "measurement_covariance",
    "next_state",
    "pin_to_rays",
    "point_updates",
    "predict",
    "ray_information",
    "ray_updates",
    "release_one_of_two",
    "second_images",
    "single_blob_picks",
]


@numba.njit(cache=True, nogil=True)
def _sample_rows(
    out: F8, frame: int, track_ids: I8, xyz: F8, status: int,
    residual_px: F8, n_cameras: NDArray[Any], residual_mm: F8,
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


@numba.njit(cache=True, nogil=True, inline="always")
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
                anchors = np.full((T, 3), np.nan)  # the points claimed so far
                if s.neighbours:
                    for q in np.flatnonzero(point_track >= 0):
                        anchors[point_track[q]] = points[q]
                later = np.flatnonzero(frame - state.last > 1) if first else group[:0]
                pt, a_pt, a_ids = assign_points(
                    group, points[free], cov[free], extra[free], state, frame, s,
                    OtherTracks(anchors, later),
                )  # fmt: skip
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


@numba.njit(cache=True, nogil=True, inline="always")
def point_updates(
    state: TrackState, m: FramePoints, claims: Claims, r_all: F8, s: Settings
) -> B1:  # pragma: no cover - compiled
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
        kalman_update(X, P, i, points[k, 0], points[k, 1], points[k, 2], r)
        measured[i] = True
    return measured


@numba.njit(cache=True, nogil=True, inline="always")
def ray_updates(
    state: TrackState, m: FramePoints, blobs: BlobColumns, rig: RigArrays, s: Settings, measured: B1
) -> tuple[I8, F8]:  # pragma: no cover - compiled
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
        kalman_update(X, P, ti, o[0] + ray[0] * t, o[1] + ray[1] * t, o[2] + ray[2] * t, var)
        single_ray[q, 0], single_ray[q, 1], single_ray[q, 2] = o[0], o[1], o[2]
        single_ray[q, 3], single_ray[q, 4], single_ray[q, 5] = ray[0], ray[1], ray[2]
    return single_t, single_ray


@numba.njit(cache=True, nogil=True, inline="always")
def frame_samples(
    state: TrackState, m: FramePoints, claims: Claims, single: tuple[I8, F8],
    coasting: I8, new_ids: I8, s: Settings, frame: int,
) -> F8:  # fmt: skip  # pragma: no cover - compiled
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


@numba.njit(cache=True, nogil=True, inline="always")
def next_state(
    state: TrackState, alive: I8, points_new: F8, new_ids: I8, s: Settings, frame: int
) -> TrackState:  # pragma: no cover - compiled
    """The tracks ``alive`` and one new tentative track at each of ``points_new``: at
    rest, with the measurement's variance in position and the initial speed's (and
    acceleration's) in the rest of the state."""
    ids, X, P, last, run, confirmed, wide, history = state
    k = X.shape[1]
    n_new = len(new_ids)
    X0 = np.zeros((n_new, k, 3))
    P0 = np.zeros((n_new, k, k))
    H0 = np.full((n_new, history.shape[1], 3), np.nan)
    for q in range(n_new):
        X0[q, 0] = points_new[q]
        H0[q, frame % history.shape[1]] = points_new[q]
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
        np.concatenate((history[alive], H0)),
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
    slot = frame % state.history.shape[1]
    state.history[:, slot] = np.nan
    for q in range(len(idx)):
        wide[tr[q]] |= m.n_cameras[idx[q]] >= 3
        state.history[tr[q], slot] = m.points[idx[q]]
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
    X: F8, P: F8, F: F8, Q: F8, confirmed: B1
) -> tuple[F8, F8, F8, F8]:  # pragma: no cover - compiled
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
def _polyfit_at_zero(t: F8, x: F8, deg: int) -> F8:  # pragma: no cover - compiled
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
    pos: F8, ncam: I2, at: I8, rays: F8, reach: int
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
