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

The stages are here; the steps they call sit beside them, by concern:
:mod:`._match_records` (the records and settings), :mod:`._match_solve`
(triangulating and refining groups, the gates and the marker size),
:mod:`._match_search` (epipolar candidates, nearest blobs, growing and
assigning groups), :mod:`._match_polish` (the polish, off-size blobs,
deblending, duplicates) and :mod:`._match_pairs` (the two-camera rules). This
module re-exports what the matcher and the tests use of them.

The stages are inlined into :func:`match_frame_stages` at numba's IR level
(``inline="always"``): numba links every compiled callee's code into its caller
and optimises it again, so a stage kept as a call would have its code
optimised once more on the first run after an install (about a fifth longer,
docs/benchmarks.md); inlined, the frame's code is optimised once, to the same
arithmetic. Called from Python (the tests do), a stage compiles on its own.

Each makes the choices of the NumPy code it replaced, in the same arithmetic
order, so that a frame's points come out bit for bit the same;
``tests/test_match_compiled.py`` checks each against the original, kept there.
"""

from __future__ import annotations

import numba
import numpy as np

from opticap.correspondence._match_pairs import (
    EXHAUSTIVE_EDGES,
    RULE_ORDER,
    RULE_RESIDUAL,
    RULE_SKIP,
    best_matching,
    held_apart,
    pair_groups,
    resolve_pairs,
)
from opticap.correspondence._match_polish import (
    contradicted,
    deblend_points,
    image_reach,
    merge_duplicates,
    polish,
    polish_edges,
    polish_pass,
    size_outliers,
)
from opticap.correspondence._match_records import (
    CameraPoints,
    Candidates,
    FrameResult,
    Gates,
    Grown,
    PolishPoints,
    Settings,
    SizeRef,
    Taken,
)
from opticap.correspondence._match_search import (
    NOT_ALLOWED,
    assign,
    best_seeds,
    duplicate_pairs,
    epipolar_scan,
    greedy_groups,
    large_for_camera,
    nearest_blobs,
    prediction_radius,
    unique_rows,
)
from opticap.correspondence._match_solve import (
    MAX_FLOAT,
    MERGED_FIRST_PX,
    SIZE_FIRST_PX,
    accepted_groups,
    camera_depth,
    find_gates,
    finite_or,
    off_ray_m,
    refine,
    single_by_size,
    size_reference,
    solve,
    take,
    used_counts,
)
from opticap.correspondence._records import BlobTable, FrameBlobs, RigArrays, TriArrays
from opticap.correspondence.triangulate import project_kernel, rays_kernel
from opticap.model.arrays import F8, I8

__all__ = [
    "EXHAUSTIVE_EDGES",
    "MERGED_FIRST_PX",
    "NOT_ALLOWED",
    "RULE_ORDER",
    "RULE_RESIDUAL",
    "RULE_SKIP",
    "SIZE_FIRST_PX",
    "CameraPoints",
    "Candidates",
    "Gates",
    "PolishPoints",
    "Settings",
    "SizeRef",
    "assemble",
    "best_matching",
    "deblend_points",
    "duplicate_pairs",
    "explain_merged",
    "frame_blobs",
    "geometry_stage",
    "greedy_groups",
    "held_blobs",
    "leftover_pairs",
    "match_frame_stages",
    "merged_pairs",
    "nearest_blobs",
    "polish",
    "polish_edges",
    "polish_pass",
    "predicted_stage",
    "refine",
    "result_stage",
]


@numba.njit(cache=True, nogil=True, inline="always")
def predicted_stage(
    fr: FrameBlobs, remaining: I8, positions: F8, sigma_m: F8, rig: RigArrays, s: Settings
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
    two = used_counts(near_blob) >= 2
    groups = near_blob[two]
    index = keep[two]
    tri = solve(fr.xy, groups, rig, s)
    gates = find_gates(groups, tri, False, s)
    size_ref = size_reference(fr, groups, tri, rig, s)
    if size_ref.found:
        single_by_size(fr, groups, tri, size_ref, remaining, rig, s)
    groups, tri = refine(fr, groups, tri, rig, s, gates.camera_px, size_ref)
    ok = accepted_groups(tri, gates.camera_px, s)
    fit = np.empty(len(index))
    for k in range(len(index)):
        p = index[k]
        x0, x1, x2 = positions[p, 0], positions[p, 1], positions[p, 2]
        total, count = 0.0, 0
        for c in range(n_cam):
            d = camera_depth(P, c, x0, x1, x2)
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
def geometry_stage(
    fr: FrameBlobs, remaining: I8, rig: RigArrays, s: Settings, gates: Gates, size_ref: SizeRef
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
        a = off_ray_m(seed, centres[camera[u[k]]], rays[u[k]])
        gap[k] = a + off_ray_m(seed, centres[camera[v[k]]], rays[v[k]])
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
    sel = np.flatnonzero(accepted_groups(tri, gates.camera_px, s))
    groups, tri = groups[sel], take(tri, sel)
    pred = np.full(len(groups), -1, np.int64)
    kept, kept_pred = assign(groups, pred, tri, remaining, np.zeros(len(groups)), s)
    return Grown(kept, kept_pred, groups, all_pairs, gates, size_ref)


@numba.njit(cache=True, nogil=True)
def assemble(
    fr: FrameBlobs, groups: I8, pred: I8, tri: TriArrays, explained: I8, s: Settings
) -> FrameResult:  # pragma: no cover - compiled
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


@numba.njit(cache=True, nogil=True, inline="always")
def result_stage(
    fr: FrameBlobs, groups: I8, pred: I8, rig: RigArrays,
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
                X[g, j] = finite_or(X[g, j], 0.0, MAX_FLOAT, -MAX_FLOAT)
        xy, depth = project_kernel(rig.P, X)
        n = used_counts(groups)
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
    # Merge ghosts go; their blobs stay explained (``polished``), not free for rays.
    tri.valid[contradicted(fr, final, tri, rig, s)] = False
    return assemble(fr, final, pred, tri, polished, s)


@numba.njit(cache=True, nogil=True, inline="always")
def explain_merged(
    fr: FrameBlobs, remaining: I8, taken: I8, rig: RigArrays, s: Settings
) -> None:  # pragma: no cover - compiled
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
        reach = image_reach(area[b], s.reproject_px)
        c = camera[b]
        on = 0
        for g in range(taken.shape[0]):
            dx, dy = xy[c, g, 0] - blob_xy[b, 0], xy[c, g, 1] - blob_xy[b, 1]
            if np.sqrt(dx * dx + dy * dy) <= reach and taken[g, c] != b:
                on += 1
        remaining[b] -= on


@numba.njit(cache=True, nogil=True, inline="always")
def held_blobs(
    fr: FrameBlobs, remaining: I8, positions: F8, sigma_m: F8, met: I8, rig: RigArrays, s: Settings
) -> I8:  # pragma: no cover - compiled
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
def leftover_pairs(
    fr: FrameBlobs, remaining: I8, groups: I8,
    seed_pairs: I8, held: I8, gate: float, rig: RigArrays,
    s: Settings,
) -> I8:  # fmt: skip  # pragma: no cover - compiled
    """Two-camera points among the blobs no larger group explains (the two-camera rules).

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
        keep[k] = not (merged_like[ua[k]] and merged_like[ub[k]]) and not held_apart(
            held, ua[k], ub[k]
        )
    ua, ub = ua[:n][keep], ub[:n][keep]
    if len(ua) == 0:
        return none
    ctri = solve(fr.xy, pair_groups(ua, ub, camera, n_cam), rig, s)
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
    return pair_groups(out_a[:n_out], out_b[:n_out], camera, n_cam)


@numba.njit(cache=True, nogil=True, inline="always")
def merged_pairs(
    fr: FrameBlobs, remaining: I8, held: I8, gate: float, rig: RigArrays, s: Settings
) -> I8:  # pragma: no cover - compiled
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
        if count[a] == 1 and not paired_fresh[a] and not held_apart(held, a, b):
            a_side[m], b_side[m] = a, b
            m += 1
    if m == 0:
        return none
    groups = pair_groups(a_side[:m], b_side[:m], camera, n_cam)
    tri = solve(blob_xy, groups, rig, s)
    ok = np.zeros(m, np.bool_)
    for k in range(m):
        if tri.valid[k] and tri.residual_px[k] <= gate:
            remaining[a_side[k]] -= 1
            ok[k] = True
    return groups[ok]


@numba.njit(cache=True, nogil=True, inline="always")
def frame_blobs(
    rows: I8, table: BlobTable, rig: RigArrays, s: Settings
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


@numba.njit(cache=True, nogil=True)
def match_frame_stages(
    rows: I8, table: BlobTable, positions_world: F8, sigma_m: F8,
    has_predictions: bool, rig: RigArrays, s: Settings,
) -> FrameResult:  # fmt: skip  # pragma: no cover - compiled
    """``Matcher.match_frame``: every stage of one frame in one compiled call.

    The blobs ``rows`` of ``table`` (:func:`frame_blobs`); with predictions
    (``positions_world`` (M, 3), ``sigma_m`` (M,)), their groups first
    (:func:`predicted_stage`); epipolar candidates grown into groups among the
    blobs left (:func:`geometry_stage`); merged blobs explained, blobs held for
    unmet predictions, two-camera points and merged pairs; then the result
    (:func:`result_stage`).
    """
    fr = frame_blobs(rows, table, rig, s)
    n_cam = rig.P.shape[0]
    remaining = fr.capacity.copy()
    gates, size_ref = Gates(False, 0.0, 0.0), SizeRef(False, 0.0, 0.0)
    taken = np.zeros((0, n_cam), np.int64)
    taken_pred = np.zeros(0, np.int64)
    predicted = has_predictions and len(positions_world) > 0
    if predicted and len(fr.rows):
        first = predicted_stage(fr, remaining, positions_world, sigma_m, rig, s)
        gates, size_ref = first.gates, first.size_ref
        taken, taken_pred = first.groups, first.prediction
    grown = geometry_stage(fr, remaining, rig, s, gates, size_ref)
    so_far = np.concatenate((taken, grown.groups))
    pred_so_far = np.concatenate((taken_pred, grown.prediction))
    explain_merged(fr, remaining, so_far, rig, s)
    if s.hold and predicted:
        held = held_blobs(fr, remaining, positions_world, sigma_m, pred_so_far, rig, s)
    else:
        held = np.full(len(fr.rows), -1, np.int64)
    pair_px = grown.gates.pair_px
    pairs = leftover_pairs(fr, remaining, grown.candidates, grown.seed_pairs, held, pair_px, rig, s)
    more = merged_pairs(fr, remaining, held, pair_px, rig, s)
    groups_all = np.concatenate((so_far, pairs, more))
    pred_all = np.concatenate((pred_so_far, np.full(len(pairs) + len(more), -1, np.int64)))
    return result_stage(fr, groups_all, pred_all, rig, s, grown.gates.camera_px, grown.size_ref)
