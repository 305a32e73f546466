"""opticap.match's compiled per-frame passes give what their plain-Python originals gave.

The greedy assignment of groups and the per-camera polish were Python loops (a
heap of keys, an assignment solve per camera); the compiled passes must choose
the same groups and blobs on any input, including conflicts, lost cameras and
re-queued groups. The references below are those loops, kept verbatim.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from opticap.match import _NOT_ALLOWED, _greedy_groups, _polish_costs, _polish_pass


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
        chosen, kept = _greedy_groups(
            groups, pred, np.count_nonzero(groups >= 0, axis=1), near, fit, residual, per,
            got_left, trial % 3 + 1,
        )  # fmt: skip
        assert kept.tolist() == want and pred[chosen].tolist() == want_pred
        assert np.array_equal(got_left, want_left)
        n_requeued += int((kept != groups[chosen]).any(axis=1).sum())
    assert n_requeued > 50  # groups that lost a blob and were taken with the rest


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
        sub = _polish_costs(
            blob_xy[blob], blob, capacity[blob] > 1, np.ascontiguousarray(xy[c]),
            np.ascontiguousarray(depth[c]), ok, np.ascontiguousarray(front[:, c]),
            np.ascontiguousarray(groups[:, c]), gate, hide2,
        )  # fmt: skip
        out[:, c] = -1
        rows_any = (sub < _NOT_ALLOWED).any(axis=1)
        if not rows_any.any():
            continue
        r_keep = np.flatnonzero(rows_any)
        k_keep = np.flatnonzero((sub < _NOT_ALLOWED).any(axis=0))
        sub = sub[np.ix_(r_keep, k_keep)]
        r, k = linear_sum_assignment(sub)
        good = sub[r, k] < _NOT_ALLOWED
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
        got, to_solve = _polish_pass(
            blob_xy, starts, capacity, xy, depth, valid, front, groups, gate, hide2
        )
        settled = ~to_solve
        assert np.array_equal(got[:, settled], want[:, settled])
        assert (got[:, to_solve] == -1).all()  # left for the solve
        n_direct += int(settled.sum())
        n_solve += int(to_solve.sum())
    assert n_direct > 200 and n_solve > 50
