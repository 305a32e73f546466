"""The tracker's compiled gate (:mod:`._track_kernels`): each point's variance and
covariance from its rays, the gated Mahalanobis pairs of points and predictions,
the minimum-cost assignment with the undecidable re-identifications and the
neighbours' check of its choices (:func:`neighbour_gate`), the one-track-a-marker
pass and second images, single-camera blob picks, the Kalman update.
"""

from __future__ import annotations

import numba
import numpy as np

from opticap.correspondence._assignment import assign_allowed
from opticap.correspondence._windows import by_x, close_pairs, window
from opticap.correspondence.triangulate import adjugate_solve
from opticap.model.arrays import B1, F8, I2, I8
from opticap.tracking._track_records import GatePairs, OtherTracks, RayGate, Settings, TrackState


@numba.njit(cache=True, nogil=True)
def release_one_of_two(
    points: F8, point_track: I8, run: I8, within_m: float
) -> None:  # pragma: no cover - compiled
    """``_one_track_a_marker``'s pass: claimed pairs in order (first point, then second).

    Which pairs are close is settled before any point lets go
    (:func:`~opticap.correspondence._windows.close_pairs`).
    """
    a_s, b_s, _ = close_pairs(points, np.flatnonzero(point_track >= 0), within_m)
    for q in range(len(a_s)):  # by first point, then second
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
    det, y0, y1, y2 = adjugate_solve(a, b)
    inv = 1.0 / det
    return y0 * inv, y1 * inv, y2 * inv


@numba.njit(cache=True, nogil=True)
def gate_pairs(
    z: F8,
    pred: F8,
    var_pred: F8,
    cov: F8,
    extra: F8,
    limit_m: F8,
    gate2: float,
) -> tuple[
    I8, I8, F8, F8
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
    points: F8, centres: F8, focal: F8, used: B1, centroid_px: float
) -> F8:  # pragma: no cover - compiled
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


@numba.njit(cache=True, nogil=True)
def single_blob_picks(
    cam: I8, xu: F8, yu: F8, xy: F8, depth: F8, sigma_m: F8, focal: F8, gate: RayGate
) -> tuple[I8, I8, I8]:  # pragma: no cover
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


@numba.njit(cache=True, nogil=True)
def numpy_sum(a: F8) -> float:  # pragma: no cover - compiled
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
    points: F8, ray_angle_deg: F8, n_cameras: I2, residual_mm: F8, centres: F8, s: Settings
) -> F8:  # pragma: no cover - compiled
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
    points: F8, used: B1, residual_mm: F8, centres: F8, focal: F8, s: Settings
) -> tuple[F8, F8]:  # pragma: no cover - compiled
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
def kalman_update(
    X: F8, P: F8, i: int, z0: float, z1: float, z2: float, r: float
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


#: A track's neighbours (``TrackState.history``): the other tracks nearer than
#: NEIGHBOUR_MAX_M whose distance to it, over the frames of the history in which
#: both were measured (NEIGHBOUR_FRAMES at least), stayed within NEIGHBOUR_SPREAD_M
#: plus NEIGHBOUR_SPREAD_SHARE of it; the NEIGHBOURS nearest.
NEIGHBOUR_MAX_M = 0.5
NEIGHBOUR_FRAMES = 6
NEIGHBOUR_SPREAD_M = 0.003
NEIGHBOUR_SPREAD_SHARE = 0.02
NEIGHBOURS = 6
#: A distance's standard deviation: its spread plus this (two points' noise).
NEIGHBOUR_NOISE_M = 0.002
#: One neighbour's term is its z squared, at most NEIGHBOUR_CAP; a pair's misfit is
#: the mean of the best three quarters of the terms, and a pair whose misfit is over
#: NEIGHBOUR_REJECT with three neighbours or more placed leaves the gate.
NEIGHBOUR_CAP = 16.0
NEIGHBOUR_REJECT = 9.0
#: ... when a rival pair's misfit is under this (the neighbours fit it).
NEIGHBOUR_GOOD = 4.0
#: Rounds of the assignment, each with the neighbours where the previous one put them.
NEIGHBOUR_ROUNDS = 3
#: A pair far out in its track's gate (Mahalanobis over COASTING_FAR, two
#: standard deviations) whose point a coasting track's prediction explains
#: COASTING_BETTER times better is left out: the point is left to the coasting
#: track, and the track measured in the last frame coasts or takes another.
COASTING_FAR = 4.0
COASTING_BETTER = 9.0


@numba.njit(cache=True, nogil=True)
def _leave_to_coasting(
    n: int, pairs: tuple[I8, I8, F8, F8], l_i: I8, l_maha: F8
) -> tuple[I8, I8, F8, F8]:  # pragma: no cover - compiled
    """The gate's ``pairs`` (points, tracks, Mahalanobis, squared distances) of
    the tracks measured in the last frame, less those whose point a coasting
    track explains far better (``l_i``, ``l_maha``: its gate's points and
    Mahalanobis distances; :data:`COASTING_FAR`, :data:`COASTING_BETTER`)."""
    e_i, e_j, e_maha, e_d2 = pairs
    best = np.full(n, np.inf)
    for q in range(len(l_i)):
        best[l_i[q]] = min(best[l_i[q]], l_maha[q])
    keep = np.ones(len(e_i), np.bool_)
    for q in range(len(e_i)):
        keep[q] = not (e_maha[q] > COASTING_FAR and best[e_i[q]] * COASTING_BETTER < e_maha[q])
    if keep.all():
        return e_i, e_j, e_maha, e_d2
    return e_i[keep], e_j[keep], e_maha[keep], e_d2[keep]


@numba.njit(cache=True, nogil=True, inline="always")
def _distance(a: F8, b: F8) -> float:  # pragma: no cover - compiled
    """Euclidean distance of two 3-vectors."""
    return np.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


@numba.njit(cache=True, nogil=True)
def neighbours(row: int, state: TrackState) -> tuple[I8, F8, F8]:  # pragma: no cover - compiled
    """Track ``row``'s steady neighbours: their rows, mean distances and the standard
    deviations of those distances (nearest first)."""
    X, history = state.X, state.history
    T = len(state.ids)
    near = NEIGHBOUR_MAX_M + 0.2  # the predictions, before the history is read
    rows = np.empty(T, np.int64)
    mean = np.empty(T)
    sigma = np.empty(T)
    n = 0
    for k in range(T):
        d0 = X[row, 0, 0] - X[k, 0, 0]
        d1 = X[row, 0, 1] - X[k, 0, 1]
        d2 = X[row, 0, 2] - X[k, 0, 2]
        if k == row or not d0 * d0 + d1 * d1 + d2 * d2 <= near * near:
            continue
        count, s1, s2 = 0, 0.0, 0.0
        for h in range(history.shape[1]):
            a, b = history[row, h], history[k, h]
            if np.isfinite(a[0]) and np.isfinite(b[0]):
                d = _distance(a, b)
                count += 1
                s1 += d
                s2 += d * d
        if count < NEIGHBOUR_FRAMES:
            continue
        mu = s1 / count
        spread = np.sqrt(max(s2 / count - mu * mu, 0.0))
        if mu > NEIGHBOUR_MAX_M or spread > NEIGHBOUR_SPREAD_M + NEIGHBOUR_SPREAD_SHARE * mu:
            continue
        rows[n], mean[n], sigma[n] = k, mu, spread + NEIGHBOUR_NOISE_M
        n += 1
    order = np.argsort(mean[:n])[:NEIGHBOURS]
    return rows[order], mean[order], sigma[order]


@numba.njit(cache=True, nogil=True)
def neighbour_misfit(
    point: F8, rows: I8, mean: F8, sigma: F8, pos: F8
) -> tuple[float, int]:  # pragma: no cover - compiled
    """How far ``point`` would take a track's distances to its neighbours (``rows``,
    their ``mean`` distances and ``sigma``) at their positions ``pos`` (NaN where
    unknown) from what they were: the mean of the best three quarters of the capped
    squared z, and how many neighbours it counts (0 below two)."""
    terms = np.empty(len(rows))
    n = 0
    for q in range(len(rows)):
        p = pos[rows[q]]
        if not np.isfinite(p[0]):
            continue
        d = _distance(point, p)
        terms[n] = min(((d - mean[q]) / sigma[q]) ** 2, NEIGHBOUR_CAP)
        n += 1
    if n < 2:
        return 0.0, 0
    best = np.sort(terms[:n])[: max(2, (3 * n + 3) // 4)]
    return best.mean(), n


@numba.njit(cache=True, nogil=True)
def _misfits(
    z: F8, e_i: I8, e_j: I8, use: B1, nb: tuple[I8, F8, F8, I8], pos: F8
) -> F8:  # pragma: no cover - compiled
    """Each pair's :func:`neighbour_misfit` (pairs ``use`` only; NaN where fewer than
    three neighbours are placed): point ``e_i``, track ``e_j`` (its neighbours in
    ``nb``: rows, means, sigmas, counts, by ``e_j``)."""
    nb_rows, nb_mean, nb_sigma, n_nb = nb
    out = np.full(len(e_i), np.nan)
    for e in range(len(e_i)):
        j = e_j[e]
        k = n_nb[j]
        if use[e] and k >= 3:
            m_e, counted = neighbour_misfit(
                z[e_i[e]], nb_rows[j, :k], nb_mean[j, :k], nb_sigma[j, :k], pos
            )
            if counted >= 3:
                out[e] = m_e
    return out


@numba.njit(cache=True, nogil=True)
def _neighbour_table(
    rows_of: I8, e_j: I8, use: B1, state: TrackState
) -> tuple[I8, F8, F8, I8]:  # pragma: no cover - compiled
    """The neighbours (:func:`neighbours`) of the tracks ``rows_of[e_j]`` of the pairs
    ``use``, by index of ``rows_of``: rows, means, sigmas and counts (-1: not looked up)."""
    T = len(rows_of)
    nb_rows = np.full((T, NEIGHBOURS), -1, np.int64)
    nb_mean = np.zeros((T, NEIGHBOURS))
    nb_sigma = np.ones((T, NEIGHBOURS))
    n_nb = np.full(T, -1, np.int64)
    for e in range(len(e_j)):
        j = e_j[e]
        if use[e] and n_nb[j] < 0:
            r, mu, sg = neighbours(rows_of[j], state)
            n_nb[j] = len(r)
            nb_rows[j, : len(r)], nb_mean[j, : len(r)], nb_sigma[j, : len(r)] = r, mu, sg
    return nb_rows, nb_mean, nb_sigma, n_nb


@numba.njit(cache=True, nogil=True)
def neighbour_gate(
    tracks: I8, z: F8, pairs: GatePairs, state: TrackState, others: OtherTracks,
    later_pairs: GatePairs,
) -> tuple[I8, I8, B1]:  # fmt: skip  # pragma: no cover - compiled
    """:func:`assign_points`' minimum-cost assignment where the gate leaves a choice
    (a point with two tracks or more, a track with two points or more, or a point
    that a track claiming later also gates: ``others.later``, with ``later_pairs``
    the pairs of its gate): such a pair leaves when the point would break its
    track's distances to its steady neighbours (:func:`neighbour_misfit` over
    NEIGHBOUR_REJECT) while they fit a rival (the same track with another point,
    or the same point with another track, a later one included) within
    NEIGHBOUR_GOOD. The neighbours are where the previous round's assignment put
    them (or at ``others.anchors``). Returns the chosen pairs (points, rows of
    ``tracks``) and which of the gate's pairs stayed."""
    e_i, e_j, e_maha = pairs
    later, anchors = others.later, others.anchors
    l_i, l_j = later_pairs.point, later_pairs.track
    n, T = len(z), len(tracks)
    per_point = np.bincount(e_i, minlength=n)
    per_track = np.bincount(e_j, minlength=T)
    for i in l_i:
        per_point[i] += 1
    contested = np.zeros(len(e_i), np.bool_)
    for e in range(len(e_i)):
        contested[e] = per_point[e_i[e]] > 1 or per_track[e_j[e]] > 1
    nb = _neighbour_table(tracks, e_j, contested, state)
    l_use = np.ones(len(l_i), np.bool_)
    l_nb = _neighbour_table(later, l_j, l_use, state)
    keep = np.ones(len(e_i), np.bool_)
    rows, cols = assign_allowed(n, T, e_i, e_j, e_maha, 1e6)
    for _ in range(NEIGHBOUR_ROUNDS):
        pos = anchors.copy()
        for q in range(len(rows)):
            pos[tracks[cols[q]]] = z[rows[q]]
        misfit = _misfits(z, e_i, e_j, contested, nb, pos)
        l_misfit = _misfits(z, l_i, l_j, l_use, l_nb, pos)
        # A pair leaves when its neighbours contradict it and fit a rival well.
        changed = False
        for e in range(len(e_i)):
            stays = True
            if misfit[e] > NEIGHBOUR_REJECT:
                for f in range(len(e_i)):
                    rival = f != e and (e_j[f] == e_j[e] or e_i[f] == e_i[e])
                    if rival and misfit[f] <= NEIGHBOUR_GOOD:
                        stays = False
                        break
                for f in range(len(l_i)):
                    if l_i[f] == e_i[e] and l_misfit[f] <= NEIGHBOUR_GOOD:
                        stays = False
                        break
            changed |= stays != keep[e]
            keep[e] = stays
        if not changed:
            break
        sel = np.flatnonzero(keep)
        rows, cols = assign_allowed(n, T, e_i[sel], e_j[sel], e_maha[sel], 1e6)
    return rows, cols, keep


@numba.njit(cache=True, nogil=True)
def assign_points(
    tracks: I8, z: F8, cov: F8, extra: F8, state: TrackState, frame: int, s: Settings,
    others: OtherTracks,
) -> tuple[I8, I8, I8]:  # fmt: skip
    """Points ``z`` to the rows ``tracks`` of ``state`` (-1 for none), by the
    minimum-cost assignment of Mahalanobis distances inside the gates; with
    ``s.neighbours``, checked by the tracks' neighbours (:func:`neighbour_gate`).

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
    l_i, l_j = np.zeros(0, np.int64), np.zeros(0, np.int64)
    later = others.later
    if (s.neighbours or s.coasting_rivals) and len(later):
        l_pred = np.empty((len(later), 3))
        l_var = np.empty(len(later))
        for j in range(len(later)):
            l_pred[j] = X[later[j], 0]
            l_var[j] = P[later[j], 0, 0]
        l_limit = np.full(len(later), s.reid_gate_m)
        l_i, l_j, l_maha, _ = gate_pairs(z, l_pred, l_var, cov, extra, l_limit, s.gate2)
        if s.coasting_rivals:
            e_i, e_j, e_maha, e_d2 = _leave_to_coasting(n, (e_i, e_j, e_maha, e_d2), l_i, l_maha)
            if len(e_i) == 0:
                return out, np.zeros(0, np.int64), np.zeros((0, T), np.int64)
        if not s.neighbours:
            l_i, l_j = l_i[:0], l_j[:0]
    per_point = np.bincount(e_i, minlength=n)
    later_gated = np.zeros(n, np.bool_)
    for i in l_i:
        later_gated[i] = True
    alone = not later_gated[e_i].any()
    if alone and per_point.max() <= 1 and np.bincount(e_j, minlength=T).max() <= 1:
        # Each point fits one track at most and each track one point: the pairs are
        # the assignment, and no point has another candidate (nothing undecidable).
        for q in range(len(e_i)):
            out[e_i[q]] = tracks[e_j[q]]
        return out, np.zeros(0, np.int64), np.zeros((0, T), np.int64)
    # The minimum-cost assignment with 1e6 outside the gates, solved for each
    # connected piece of the allowed pairs apart (the same pairs, by point); with
    # the neighbours' check where the gate leaves a choice.
    if s.neighbours:
        later_pairs = GatePairs(l_i, l_j, np.zeros(len(l_i)))
        rows, cols, keep = neighbour_gate(
            tracks, z, GatePairs(e_i, e_j, e_maha), state, others, later_pairs
        )
        e_i, e_j, e_maha, e_d2 = e_i[keep], e_j[keep], e_maha[keep], e_d2[keep]
        per_point = np.bincount(e_i, minlength=n)
    else:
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
    points: F8, point_track: I8, within_m: float
) -> B1:  # pragma: no cover - compiled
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
