"""The matcher's compiled per-frame passes give what their plain-Python originals gave.

The greedy assignment of groups and the per-camera polish were Python loops (a
heap of keys, an assignment solve per camera); the compiled passes must choose
the same groups and blobs on any input, including conflicts, lost cameras and
re-queued groups. The references below are those loops, kept verbatim.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from opticap.correspondence._match_kernels import (
    EXHAUSTIVE_EDGES,
    NOT_ALLOWED,
    CameraPoints,
    Candidates,
    PolishPoints,
    SizeRef,
    duplicate_pairs,
    greedy_groups,
    nearest_blobs,
    polish,
    polish_edges,
    polish_pass,
)
from opticap.correspondence.match import Matcher


def greedy_reference(
    groups: NDArray[np.int64],
    pred: NDArray[np.int64],
    near: NDArray[np.bool_],
    fit: NDArray[np.float64],
    residual: NDArray[np.float64],
    per: NDArray[np.float64],
    remaining: NDArray[np.int64],
    min_cameras: int,
) -> tuple[list[list[int]], list[int]]:
    n = np.count_nonzero(groups >= 0, axis=1)
    heap = []
    for i in range(len(groups)):
        if pred[i] >= 0 or n[i] >= 3:
            tier = 0 if pred[i] >= 0 else 1
            heap.append((tier, int(near[i]), float(fit[i]), -int(n[i]), float(residual[i]), i))
    heapq.heapify(heap)
    current, left, per_l, pred_l = groups.tolist(), remaining.tolist(), per.tolist(), pred.tolist()
    n_cam = groups.shape[1]
    taken: list[list[int]] = []
    taken_pred: list[int] = []
    used_pred: set[int] = set()
    while heap:
        tier, nb, f_i, _n, _res, i = heapq.heappop(heap)
        g, p = current[i], pred_l[i]
        if p >= 0 and p in used_pred:
            continue
        cams = [c for c in range(n_cam) if g[c] >= 0]
        keep = [c for c in cams if left[g[c]] > 0]
        if len(keep) == len(cams):
            for c in cams:
                left[g[c]] -= 1
            taken.append(list(g))
            taken_pred.append(p)
            if p >= 0:
                used_pred.add(p)
            continue
        if len(keep) < max(2 if p >= 0 else 3, min_cameras):
            continue
        current[i] = [g[c] if c in keep else -1 for c in range(n_cam)]
        rms = math.sqrt(sum(per_l[i][c] * per_l[i][c] for c in keep) / len(keep))
        heapq.heappush(heap, (tier, nb, f_i, -len(keep), rms, i))
    remaining[:] = left
    return taken, taken_pred


def test_greedy_groups_chooses_as_the_heap_did() -> None:
    rng = np.random.default_rng(11)
    n_requeued = 0
    for trial in range(400):
        n_cam, n_groups = int(rng.integers(2, 9)), int(rng.integers(0, 25))
        per_cam = int(rng.integers(1, 6))  # few blobs a camera: many conflicts
        groups = rng.integers(0, per_cam, (n_groups, n_cam)) + per_cam * np.arange(n_cam)
        groups[rng.random((n_groups, n_cam)) < 0.35] = -1
        pred = np.where(rng.random(n_groups) < 0.5, rng.integers(0, 8, n_groups), -1)
        near = rng.random(n_groups) < 0.2
        fit = np.where(pred >= 0, rng.random(n_groups).round(1), 0.0)  # ties, settled later
        residual = rng.random(n_groups).round(2)
        per = rng.random((n_groups, n_cam))
        remaining = rng.integers(0, 3, per_cam * n_cam)
        want_left = remaining.copy()
        want, want_pred = greedy_reference(
            groups, pred, near, fit, residual, per, want_left, trial % 3 + 1
        )
        got_left = remaining.copy()
        cand = Candidates(
            groups, pred, np.count_nonzero(groups >= 0, axis=1), near, fit, residual, per
        )
        chosen, kept = greedy_groups(cand, got_left, trial % 3 + 1)
        assert kept.tolist() == want and pred[chosen].tolist() == want_pred
        assert np.array_equal(got_left, want_left)
        n_requeued += int((kept != groups[chosen]).any(axis=1).sum())
    assert n_requeued > 50  # groups that lost a blob and were taken with the rest


def polish_costs(
    blob_xy, blob, may_merge, xy, depth, ok, front, current, gate, hide2
) -> NDArray[np.float64]:  # type: ignore[no-untyped-def]
    """One camera's dense (blob slot, point) costs, px, or NOT_ALLOWED: the
    all-pairs loops the compiled polish replaced with its x windows."""
    n_slots, n_points = len(blob), len(xy)
    hidden = np.zeros(n_points, np.bool_)
    for i in range(n_points):
        if not ok[i]:
            continue
        for j in range(n_points):
            if ok[j] and front[j] and depth[j] < depth[i]:
                dx, dy = xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]
                if dx * dx + dy * dy < hide2:
                    hidden[i] = True
                    break
    cost = np.full((n_slots, n_points), NOT_ALLOWED)
    for r in range(n_slots):
        given_up = any(hidden[k] and current[k] == blob[r] for k in range(n_points))
        for k in range(n_points):
            if not ok[k] or (hidden[k] and not may_merge[r]):
                continue
            dx, dy = blob_xy[r, 0] - xy[k, 0], blob_xy[r, 1] - xy[k, 1]
            d = np.sqrt(dx * dx + dy * dy)
            if d <= gate or ((current[k] == blob[r] or given_up) and d <= 1.5 * gate):
                cost[r, k] = d
    return cost


def polish_reference(
    blob_xy, starts, capacity, xy, depth, valid, front, groups, gate, hide2
) -> NDArray[np.int64]:  # type: ignore[no-untyped-def]
    out = groups.copy()
    for c in range(groups.shape[1]):
        lo, hi = int(starts[c]), int(starts[c + 1])
        ok = valid & (depth[c] > 0)
        if hi == lo or not ok.any():
            continue
        blob = np.repeat(np.arange(lo, hi), capacity[lo:hi])
        sub = polish_costs(
            blob_xy[blob], blob, capacity[blob] > 1, np.ascontiguousarray(xy[c]),
            np.ascontiguousarray(depth[c]), ok, np.ascontiguousarray(front[:, c]),
            np.ascontiguousarray(groups[:, c]), gate, hide2,
        )  # fmt: skip
        out[:, c] = -1
        rows_any = (sub < NOT_ALLOWED).any(axis=1)
        if not rows_any.any():
            continue
        r_keep = np.flatnonzero(rows_any)
        k_keep = np.flatnonzero((sub < NOT_ALLOWED).any(axis=0))
        sub = sub[np.ix_(r_keep, k_keep)]
        r, k = linear_sum_assignment(sub)
        good = sub[r, k] < NOT_ALLOWED
        out[k_keep[k[good]], c] = blob[r_keep[r[good]]]
    return out


def test_polish_pass_settles_one_to_one_cameras_as_the_solve_did() -> None:
    rng = np.random.default_rng(5)
    n_direct = n_solve = 0
    for _ in range(300):
        n_cam, n_points = int(rng.integers(2, 8)), int(rng.integers(1, 12))
        counts = rng.integers(0, n_points + 3, n_cam)
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        xy = rng.uniform(0, 60, (n_cam, n_points, 2))
        depth = np.where(
            rng.random((n_cam, n_points)) < 0.1, -1.0, rng.uniform(1, 5, (n_cam, n_points))
        )
        blob_xy = rng.uniform(0, 60, (int(starts[-1]), 2))
        for c in range(n_cam):  # most blobs near a point's projection
            k = rng.integers(0, n_points, counts[c])
            blob_xy[starts[c] : starts[c + 1]] = xy[c, k] + rng.normal(0, 0.3, (counts[c], 2))
        capacity = np.where(rng.random(int(starts[-1])) < 0.1, 2, 1).astype(np.int64)
        capacity[rng.random(int(starts[-1])) < 0.05] = 0
        valid = rng.random(n_points) < 0.9
        groups = np.full((n_points, n_cam), -1, np.int64)
        for c in range(n_cam):
            if counts[c]:
                g = rng.integers(starts[c], starts[c + 1], n_points)
                groups[:, c] = np.where(rng.random(n_points) < 0.7, g, -1)
        front = rng.random((n_points, n_cam)) < 0.7
        gate, hide2 = float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.0, 4.0))
        want = polish_reference(
            blob_xy, starts, capacity, xy, depth, valid, front, groups, gate, hide2
        )
        points = PolishPoints(xy, depth, valid, front, groups)
        got, to_solve = polish_pass(blob_xy, starts, capacity, points, gate, hide2)
        settled = ~to_solve
        assert np.array_equal(got[:, settled], want[:, settled])
        assert (got[:, to_solve] == -1).all()  # left for the solve
        full = polish(blob_xy, starts, capacity, points, gate, hide2)
        assert np.array_equal(full, want)  # the compiled solve where pairs conflict
        n_direct += int(settled.sum())
        n_solve += int(to_solve.sum())
    assert n_direct > 200 and n_solve > 50


def test_polish_edges_are_the_dense_costs_allowed_pairs() -> None:
    """The x windows find every pair the all-pairs loops allowed, at the same cost,
    on sparse and on crowded cameras (every point within a gate of every slot)."""
    rng = np.random.default_rng(8)
    for trial in range(200):
        n_points, n_slots = int(rng.integers(0, 40)), int(rng.integers(0, 40))
        spread = 2.0 if trial % 4 == 0 else 300.0  # crowded: many pairs a slot
        xy = rng.uniform(0, spread, (n_points, 2))
        depth = rng.uniform(1, 5, n_points)
        blob = np.sort(rng.integers(10, 10 + max(n_slots, 1), n_slots))
        blob_xy = rng.uniform(0, spread, (n_slots, 2))
        near = rng.random(n_slots) < 0.5  # most slots on a point
        if n_points:
            blob_xy[near] = xy[rng.integers(0, n_points, near.sum())] + rng.normal(
                0, 1, (near.sum(), 2)
            )
        may_merge = rng.random(n_slots) < 0.3
        ok, front = rng.random(n_points) < 0.9, rng.random(n_points) < 0.6
        current = np.where(
            rng.random(n_points) < 0.5, rng.integers(10, 10 + max(n_slots, 1), n_points), -1
        )
        gate, hide2 = float(rng.uniform(0.5, 4.0)), float(rng.uniform(0.0, 9.0))
        dense = polish_costs(blob_xy, blob, may_merge, xy, depth, ok, front, current, gate, hide2)
        seen = CameraPoints(xy, depth, ok, front, current)
        e_r, e_k, e_d = polish_edges(blob_xy, blob, may_merge, seen, gate, hide2)
        got = np.full((n_slots, n_points), NOT_ALLOWED)
        got[e_r, e_k] = e_d
        assert len(set(zip(e_r.tolist(), e_k.tolist(), strict=True))) == len(e_r)  # each pair once
        assert np.array_equal(got, dense)


def nearest_reference(xy, depth, radius, blob_xy, starts, avail) -> NDArray[np.int64]:  # type: ignore[no-untyped-def]
    """The nearest available blob within radius by brute force, the first of equals."""
    n_cam, n_points = depth.shape
    out = np.full((n_points, n_cam), -1, np.int64)
    for c in range(n_cam):
        for p in range(n_points):
            x, y = xy[c, p]
            if not (depth[c, p] > 0 and np.isfinite(x) and np.isfinite(y)):
                continue
            best, best_d2 = -1, np.inf
            for b in range(starts[c], starts[c + 1]):
                if avail[b]:
                    d2 = (x - blob_xy[b, 0]) ** 2 + (y - blob_xy[b, 1]) ** 2
                    if d2 < best_d2:
                        best, best_d2 = b, d2
            if best >= 0 and np.sqrt(best_d2) <= radius[p, c]:
                out[p, c] = best
    return out


def test_nearest_blobs_as_brute_force() -> None:
    """Windows in x give the brute-force choice, ties (blobs at one place) included."""
    rng = np.random.default_rng(21)
    for trial in range(200):
        n_cam, n_points = int(rng.integers(1, 5)), int(rng.integers(0, 30))
        counts = rng.integers(0, 30, n_cam)
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        blob_xy = rng.uniform(0, 100, (int(starts[-1]), 2)).round(0 if trial % 3 == 0 else 6)
        xy = rng.uniform(0, 100, (n_cam, n_points, 2)).round(0 if trial % 3 == 0 else 6)
        xy[rng.random((n_cam, n_points)) < 0.05] = np.nan
        depth = np.where(rng.random((n_cam, n_points)) < 0.1, -1.0, 2.0)
        radius = rng.choice([0.0, 1.0, 5.0, 30.0, np.inf], (n_points, n_cam))
        avail = rng.random(int(starts[-1])) < 0.8
        args = (xy, depth, radius, blob_xy, starts, avail)
        assert np.array_equal(nearest_blobs(*args), nearest_reference(*args))


def test_duplicate_pairs_as_all_pairs() -> None:
    """The x windows give the all-pairs loop's candidates, in its order (i, then j)."""
    rng = np.random.default_rng(17)
    n_found = 0
    for trial in range(300):
        n, n_cam = int(rng.integers(0, 40)), int(rng.integers(2, 6))
        spread = 0.02 if trial % 2 else 1.0
        points = rng.uniform(0, spread, (n, 3))
        points[rng.random(n) < 0.1] = 1e9  # as the merge puts the invalid ones
        groups = np.where(rng.random((n, n_cam)) < 0.4, rng.integers(0, 50, (n, n_cam)), -1)
        want = [
            (i, j, float(np.sqrt(np.sum((points[i] - points[j]) ** 2))))
            for i in range(n)
            for j in range(i + 1, n)
            if np.sqrt(np.sum((points[i] - points[j]) ** 2)) < 0.01
            and not ((groups[i] >= 0) & (groups[j] >= 0)).any()
        ]
        i_s, j_s, d = duplicate_pairs(points, groups, 0.01)
        assert list(zip(i_s.tolist(), j_s.tolist(), strict=True)) == [(i, j) for i, j, _ in want]
        assert np.allclose(d, [w[2] for w in want], rtol=1e-15, atol=0)
        n_found += len(want)
    assert n_found > 300


# --------------------------------------------------------------------------- refinement


def _size_limit(tol: float, size_ref: tuple[float, float] | None) -> float:
    """The ``|log|`` size deviation a blob may have: ``size_tol``, and with the frame's
    marker size (:meth:`Matcher._size_reference`) at least four times its spread."""
    return math.log1p(tol) if size_ref is None else max(math.log1p(tol), 4.0 * size_ref[1])


def _size_deviation(
    size: NDArray[np.float64], ref: float | None = None
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The rows of ``size`` (G, C) with three or more known sizes, and for them each
    size's ``|log(size / row median)|`` (or ``|log(size / ref)|``), -1 where unknown."""
    n_known = np.count_nonzero(np.isfinite(size), axis=1)
    judge = np.flatnonzero(n_known >= 3)
    if ref is None:
        # The median of each row's known sizes (NaN sort last).
        srt = np.sort(size[judge], axis=1)
        k = n_known[judge]
        j = np.arange(len(judge))
        med = 0.5 * (srt[j, (k - 1) // 2] + srt[j, k // 2])
        scale: NDArray[np.float64] | float = med[:, None]
    else:
        scale = ref
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = np.abs(np.log(size[judge] / scale))
    return judge, np.where(np.isfinite(dev), dev, -1.0)


def refine_compiled(matcher, fr, groups, tri, reject, size_ref):  # type: ignore[no-untyped-def]
    """The compiled refinement, called as the matcher calls it."""
    from opticap.correspondence._match_kernels import refine
    from opticap.correspondence.match import _arrays, _triangulation

    ref, spread = size_ref if size_ref is not None else (0.0, 0.0)
    out_g, out = refine(
        fr, groups, _arrays(tri), matcher.arrays, matcher._kernel_settings, float(reject),
        SizeRef(size_ref is not None, float(ref), float(spread)),
    )  # fmt: skip
    return out_g, _triangulation(out)


def size_deviant_reference(matcher, fr, groups, points, size_ref):  # type: ignore[no-untyped-def]
    """``Matcher._size_deviant`` before it was compiled."""
    out = np.zeros(groups.shape, dtype=bool)
    tol = matcher.settings.size_tol
    if tol == 0 or not len(groups):
        return out
    _, depth = matcher.geometry.project(points)
    focal = matcher.geometry.K[:, 0, 0]
    with np.errstate(invalid="ignore"):
        size = depth.T * np.sqrt(fr.area[np.maximum(groups, 0)]) / focal[None, :]
    size[groups < 0] = np.nan
    limit = _size_limit(tol, size_ref)
    judge, dev = _size_deviation(size, None if size_ref is None else size_ref[0])
    if not len(judge):
        return out
    worst = np.argmax(dev, axis=1)
    off = dev[np.arange(len(judge)), worst] > limit
    out[judge[off], worst[off]] = True
    return out


def refine_reference(matcher, fr, groups, tri, reject, size_ref):  # type: ignore[no-untyped-def]
    """``Matcher._refine`` before it was compiled."""
    from opticap.correspondence._match_kernels import MERGED_FIRST_PX, SIZE_FIRST_PX

    groups = groups.copy()
    for _ in range(len(matcher.rig) - 2):
        per = np.where(np.isfinite(tri.per_camera_px), tri.per_camera_px, -1.0)
        worst_px = per.max(axis=1, initial=-1.0)
        n = np.count_nonzero(groups >= 0, axis=1)
        redo = (worst_px > reject) & (n > 2)
        if not redo.any():
            break
        merged = (groups >= 0) & fr.merged_like[np.maximum(groups, 0)]
        ranked = np.where(merged & (per >= 0), per + MERGED_FIRST_PX, per)
        idx = np.flatnonzero(redo)
        ranked[idx] += SIZE_FIRST_PX * size_deviant_reference(
            matcher, fr, groups[idx], tri.points_world[idx], size_ref
        )
        worst = np.argmax(ranked, axis=1)
        groups[idx, worst[idx]] = -1
        sub = matcher._triangulate(fr, groups[idx])
        tri = _put(tri, idx, sub)
    return groups, tri


def _put(tri, idx, sub):  # type: ignore[no-untyped-def]
    """``tri`` with rows ``idx`` replaced by ``sub``'s (a copy)."""
    from opticap.correspondence.triangulate import Triangulation

    values = {}
    for k in tri._fields:
        a = getattr(tri, k).copy()
        a[idx] = getattr(sub, k)
        values[k] = a
    return Triangulation(**values)


def candidate_frames(n_cameras: int, n_frames: int, seed: int):  # type: ignore[no-untyped-def]
    """Frames of a rendered real-motion take with candidate groups: each marker's
    true blobs, some of them swapped for a neighbour's or dropped, and some blobs'
    areas cut or doubled (as a body's edge or a neighbour make them)."""
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(n_cameras, n_frames, seed=seed)
    matcher = Matcher(rig)
    rng = np.random.default_rng(seed)
    all_rows = np.arange(len(obs.blobs), dtype=np.int64)
    for f in range(n_frames):
        rows = all_rows[obs.blobs.frame_rows(f)]
        fr = matcher._frame(obs.blobs, rows)
        fr.area[:] *= np.where(rng.random(len(fr.area)) < 0.15, rng.uniform(0.4, 2.5), 1.0)
        fr.area[rng.random(len(fr.area)) < 0.05] = np.nan
        marker = obs.marker[fr.rows]
        ids = np.unique(marker[marker >= 0])
        groups = np.full((len(ids), n_cameras), -1, np.int64)
        for k, m in enumerate(ids):
            for b in np.flatnonzero(marker == m):
                groups[k, fr.camera[b]] = b
        for k, c in zip(*np.nonzero(rng.random(groups.shape) < 0.15), strict=True):
            lo, hi = fr.starts[c], fr.starts[c + 1]
            groups[k, c] = rng.integers(lo, hi) if hi > lo and rng.random() < 0.7 else -1
        yield matcher, fr, groups, matcher._triangulate(fr, groups)


def same_triangulation(a, b) -> bool:  # type: ignore[no-untyped-def]
    return all(
        np.array_equal(getattr(a, k), getattr(b, k), equal_nan=getattr(a, k).dtype.kind == "f")
        for k in a._fields
    )


def test_refine_drops_the_cameras_the_numpy_loop_dropped() -> None:
    rng = np.random.default_rng(3)
    n_changed = n_sized = 0
    for n_cam, seed in ((4, 1), (8, 2)):
        for matcher, fr, groups, tri in candidate_frames(n_cam, 12, seed):
            ref = (0.01 * float(rng.uniform(0.8, 1.2)), float(rng.uniform(0.01, 0.05)))
            for size_ref in (None, ref):
                reject = float(rng.uniform(0.3, 2.0))
                want_g, want_t = refine_reference(matcher, fr, groups, tri, reject, size_ref)
                got_g, got_t = refine_compiled(matcher, fr, groups, tri, reject, size_ref)
                assert np.array_equal(got_g, want_g) and same_triangulation(got_t, want_t)
                n_changed += int((want_g != groups).any(axis=1).sum())
                n_sized += int(size_deviant_reference(
                    matcher, fr, groups, tri.points_world, size_ref
                ).any())  # fmt: skip
    assert n_changed > 100 and n_sized > 10


def deblend_reference(matcher, fr, groups, tri, camera_px):  # type: ignore[no-untyped-def]
    """``Matcher._deblend`` before it was compiled."""
    from opticap.correspondence.triangulate import Triangulation, triangulate

    used = groups >= 0
    merged = used & fr.merged_like[np.maximum(groups, 0)]
    merged &= fr.capacity[np.maximum(groups, 0)] == 2
    if len(groups) < 2 or not merged.any():
        return tri
    pts, cams = np.nonzero(merged)
    blobs = groups[pts, cams]
    with np.errstate(invalid="ignore"):
        reach = np.fmax(matcher.settings.reproject_px, np.sqrt(fr.area[blobs] / np.pi))
    xy = np.full((*groups.shape, 2), np.nan)
    xy[used] = fr.xy[groups[used]]
    current = tri
    touched = np.unique(pts)
    for _ in range(3):
        proj, depth = matcher.geometry.project(current.points_world)
        new_xy = xy.copy()
        moved = False
        for i, c, b, r in zip(
            pts.tolist(), cams.tolist(), blobs.tolist(), reach.tolist(), strict=True
        ):
            d = np.linalg.norm(proj[c] - fr.xy[b], axis=1)
            d[i] = np.inf
            near = np.flatnonzero(np.nan_to_num(d, nan=np.inf) <= r)
            if len(near) != 1 or not depth[c, i] > 0:
                continue
            j = int(near[0])
            ratio = (depth[c, i] / depth[c, j]) ** 2
            new_xy[i, c] = fr.xy[b] + ratio * (fr.xy[b] - proj[c, j])
            moved = True
        if not moved:
            break
        xy = new_xy
        sol = triangulate(
            matcher.geometry, xy[touched], iterations=matcher.settings.iterations,
            min_angle_deg=matcher.settings.min_angle_deg,
        )  # fmt: skip
        current = _put(current, touched, sol)
    res_old = np.nan_to_num(tri.residual_px[touched], nan=np.inf)
    res_new = np.nan_to_num(current.residual_px[touched], nan=np.inf)
    keep = current.valid[touched] & ((res_new <= res_old) | (res_new <= camera_px))
    kept = touched[keep]
    return _put(tri, kept, Triangulation(**{k: getattr(current, k)[kept] for k in tri._fields}))


def test_deblend_corrects_the_points_the_numpy_loop_corrected() -> None:
    """Markers merged in a camera (one blob for two groups, as near markers give):
    the compiled deblending moves and keeps the points the NumPy loop did."""
    from opticap.correspondence._match_kernels import deblend_points
    from opticap.correspondence.match import _arrays, _triangulation

    rng = np.random.default_rng(12)
    n_merged = n_kept = 0
    for matcher, fr, groups, _ in candidate_frames(4, 30, 5):
        groups = groups.copy()
        xy, _ = matcher.geometry.project(matcher._triangulate(fr, groups).points_world)
        for c in range(groups.shape[1]):  # the nearest two points' blobs merged into one
            have = np.flatnonzero(groups[:, c] >= 0)
            if len(have) < 2:
                continue
            d = np.linalg.norm(xy[c, have][:, None] - xy[c, have][None], axis=2)
            d[np.arange(len(have)), np.arange(len(have))] = np.inf
            a, b = np.unravel_index(np.nanargmin(np.nan_to_num(d, nan=np.inf)), d.shape)
            keep_blob = groups[have[a], c]
            groups[have[b], c] = keep_blob
            fr.merged_like[keep_blob], fr.capacity[keep_blob] = True, 2
            n_merged += 1
        tri = matcher._triangulate(fr, groups)
        camera_px = float(rng.uniform(0.3, 3.0))
        want = deblend_reference(matcher, fr, groups, tri, camera_px)
        got = _triangulation(deblend_points(
            fr, groups, _arrays(tri), matcher.arrays, matcher._kernel_settings, camera_px
        ))  # fmt: skip
        assert same_triangulation(got, want)
        n_kept += int(not same_triangulation(want, tri))
    assert n_merged > 60 and n_kept > 10


# --------------------------------------------------------------------------- two-camera pairs


def best_matching_reference(
    edges: NDArray[np.int64], cost: NDArray[np.float64]
) -> Iterator[tuple[int, int]]:
    """``Matcher``'s ``_best_matching`` before it was compiled: the most pairs with no
    blob twice, then the lowest total residual.

    Exhaustive for small components (the usual case: a few blobs sharing
    candidates); greedy, lowest residual first, for larger ones.
    """
    order = np.argsort(cost, kind="stable")
    e = [(int(edges[k, 0]), int(edges[k, 1])) for k in order]
    c = [float(cost[k]) for k in order]
    if len(e) > EXHAUSTIVE_EDGES:
        used: set[int] = set()
        for a, b in e:
            if a not in used and b not in used:
                used |= {a, b}
                yield a, b
        return
    best: tuple[int, float, tuple[int, ...]] = (0, 0.0, ())

    def search(k: int, used: frozenset[int], chosen: tuple[int, ...], total: float) -> None:
        nonlocal best
        if len(chosen) + (len(e) - k) < best[0]:
            return  # cannot beat the best count
        if k == len(e):
            if len(chosen) > best[0] or (len(chosen) == best[0] and total < best[1]):
                best = (len(chosen), total, chosen)
            return
        a, b = e[k]
        if a not in used and b not in used:
            search(k + 1, used | {a, b}, (*chosen, k), total + c[k])
        search(k + 1, used, chosen, total)

    search(0, frozenset(), (), 0.0)
    for k in best[2]:
        yield e[k]


def test_best_matching_chooses_as_the_python_search_did() -> None:
    from opticap.correspondence._match_kernels import EXHAUSTIVE_EDGES, best_matching

    rng = np.random.default_rng(12)
    n_big = 0
    for trial in range(600):
        n_nodes = int(rng.integers(2, 12))
        m = int(rng.integers(1, 30))
        a = rng.integers(0, n_nodes // 2 + 1, m)
        b = rng.integers(n_nodes // 2 + 1, n_nodes + 1, m)
        edges = np.unique(np.column_stack([a, b]), axis=0)
        cost = rng.random(len(edges)).round(1 if trial % 2 else 6)  # ties, then none
        want = list(best_matching_reference(edges, cost))
        got = best_matching(edges[:, 0].copy(), edges[:, 1].copy(), cost, n_nodes + 1)
        assert [(int(edges[k, 0]), int(edges[k, 1])) for k in got] == want
        n_big += len(edges) > EXHAUSTIVE_EDGES
    assert n_big > 20
