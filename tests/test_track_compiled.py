"""opticap.tracking.track's compiled per-frame passes give what their plain-Python originals gave.

The references below are the loops the compiled passes replaced, kept verbatim
(the one-track-a-marker pass, the gate distances, the single-camera blob choice),
run on random inputs with conflicts and ties.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from opticap.synth.rigs import seed_rig
from opticap.tracking._track_kernels import RayGate, gate_pairs, single_blob_picks
from opticap.tracking.track import Tracker, _one_track_a_marker


def one_track_reference(
    points: NDArray[np.float64], point_track: NDArray[np.int64], run: NDArray[np.int64], w: float
) -> None:
    claimed = np.flatnonzero(point_track >= 0)
    if len(claimed) < 2:
        return
    d = np.linalg.norm(points[claimed, None, :] - points[None, claimed, :], axis=-1)
    i_s, j_s = np.nonzero(np.triu(np.nan_to_num(d, nan=np.inf) < w, 1))
    for i, j in zip(claimed[i_s].tolist(), claimed[j_s].tolist(), strict=True):
        if point_track[i] < 0 or point_track[j] < 0:
            continue
        loser = i if run[point_track[i]] < run[point_track[j]] else j
        point_track[loser] = -1


def test_one_track_a_marker_releases_as_before() -> None:
    rng = np.random.default_rng(3)
    released = 0
    for _ in range(300):
        n = int(rng.integers(0, 15))
        points = rng.uniform(0, 0.05, (n, 3))  # many within 10 mm of another
        points[rng.random(n) < 0.1] = np.nan
        point_track = np.where(rng.random(n) < 0.8, rng.permutation(n), -1)
        run = rng.integers(0, 4, max(n, 1))  # ties: the later point lets go
        want, got = point_track.copy(), point_track.copy()
        one_track_reference(points, want, run, 0.01)
        _one_track_a_marker(points, got, run, 0.01)
        assert np.array_equal(got, want)
        released += int((got != point_track).sum())
    assert released > 100


def test_gate_pairs_as_the_eigen_decomposition_gave() -> None:
    """The gate's covariance (prediction's plus point's) inverted by its adjugate gives
    the Mahalanobis distance the principal axes gave (``eigh``, as before)."""
    rng = np.random.default_rng(4)
    n_inside = 0
    for trial in range(200):
        n, t = int(rng.integers(0, 30)), int(rng.integers(0, 30))
        spread = 0.02 if trial % 2 else 0.2  # the x windows then leave most tracks out
        z, pred = rng.normal(0, spread, (n, 3)), rng.normal(0, spread, (t, 3))
        var_pred = rng.uniform(1e-6, 1e-4, t)
        # Point covariances of two to eight rays: long along nearly parallel rays.
        axes = np.linalg.qr(rng.normal(size=(max(n, 1), 3, 3)))[0][:n]
        lam = rng.uniform(1e-8, 1e-4, (n, 3)) * np.where(rng.random((n, 1)) < 0.3, [1, 1, 1e3], 1)
        cov = np.einsum("kia,ka,kja->kij", axes, lam, axes)
        extra = rng.uniform(1e-8, 1e-6, n)
        limit = rng.uniform(0.01, 0.05, t)
        diff = z[:, None, :] - pred[None, :, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        along = np.einsum("ijk,ikl->ijl", diff, axes)
        total = var_pred[None, :, None] + lam[:, None, :] + extra[:, None, None]
        maha = np.einsum("ijl,ijl->ij", along**2, 1.0 / total)
        inside = d2 <= limit[None, :] ** 2
        allowed = (maha <= 9.0) & inside
        e_i, e_j, e_maha, e_d2 = gate_pairs(z, pred, var_pred, cov, extra, limit, 9.0)
        assert np.lexsort((e_j, e_i)).tolist() == list(range(len(e_i)))  # by point, track
        got = np.zeros((n, t), bool)
        got[e_i, e_j] = True
        assert len(e_i) == got.sum()  # each pair once
        assert np.allclose(e_d2, d2[e_i, e_j], rtol=1e-12, atol=0)
        assert np.allclose(e_maha, maha[e_i, e_j], rtol=1e-8, atol=0)
        near_edge = np.isclose(maha, 9.0, rtol=1e-7) | np.isclose(d2, limit[None, :] ** 2)
        assert np.array_equal(got[~near_edge], allowed[~near_edge])
        n_inside += int(allowed.sum())
    assert n_inside > 50


def test_measurement_covariance_inverts_the_ray_information() -> None:
    from opticap.tracking._track_kernels import measurement_covariance, ray_information
    from opticap.tracking.track import TrackSettings

    rng = np.random.default_rng(8)
    centres = rng.uniform(-3, 3, (6, 3))
    points = rng.uniform(-1, 1, (40, 3))
    used = rng.random((40, 6)) < 0.6
    used[:, :2] = True
    focal = rng.uniform(800, 1500, 6)
    residual_mm = rng.uniform(0, 0.5, 40)
    tracker = Tracker(seed_rig(), 100.0, TrackSettings(centroid_px=0.2))
    s = tracker._kernel_settings
    cov, extra = measurement_covariance(points, used, residual_mm, centres, focal, s)
    info = ray_information(points, centres, focal, used, 0.2)
    assert np.allclose(cov, np.linalg.inv(info), rtol=1e-9, atol=1e-15)
    assert np.allclose(extra, s.measurement_var + (residual_mm / 1000) ** 2, rtol=1e-14)


def picks_reference(cam, xu, yu, xy, depth, sigma_m, focal, gate_px, gate_sigma, ray_gate_px):  # type: ignore[no-untyped-def]
    best: dict[int, tuple[float, int, int]] = {}
    for c in np.unique(cam):
        sel = np.flatnonzero(cam == c)
        q = np.column_stack([xu[sel], yu[sel]])
        ok = depth[c] > 0
        if not ok.any():
            continue
        radius = gate_px + gate_sigma * sigma_m * focal[c] / np.where(ok, depth[c], 1.0)
        radius = np.minimum(radius, ray_gate_px)
        d = np.linalg.norm(q[:, None, :] - xy[c][None, :, :], axis=2)
        d[:, ~ok] = np.inf
        score = d / radius[None, :]
        for k in range(xy.shape[1]):
            j = int(np.argmin(score[:, k]))
            if score[j, k] <= 1.0:
                row = int(sel[j])
                if row not in best or score[j, k] < best[row][0]:
                    best[row] = (float(score[j, k]), k, int(c))
    chosen: dict[int, tuple[float, int, int]] = {}
    for row, (score_, k, c) in best.items():
        if k not in chosen or score_ < chosen[k][0]:
            chosen[k] = (score_, row, c)
    return [(k, row, c) for k, (_, row, c) in chosen.items()]


def test_single_blob_picks_choose_as_the_dictionaries_did() -> None:
    rng = np.random.default_rng(6)
    n_picks = 0
    for _ in range(300):
        n_cam, n_tracks, n = (
            int(rng.integers(2, 8)),
            int(rng.integers(1, 10)),
            int(rng.integers(1, 25)),
        )
        cam = rng.integers(0, n_cam, n)
        xy = rng.uniform(0, 40, (n_cam, n_tracks, 2))
        depth = np.where(
            rng.random((n_cam, n_tracks)) < 0.15, -1.0, rng.uniform(1, 5, (n_cam, n_tracks))
        )
        k_of = rng.integers(0, n_tracks, n)  # blobs near some track's projection
        xu = xy[cam, k_of, 0] + rng.normal(0, 2.0, n)
        yu = xy[cam, k_of, 1] + rng.normal(0, 2.0, n)
        sigma_m = rng.uniform(0, 0.01, n_tracks)
        focal = rng.uniform(800, 1200, n_cam)
        args = (cam, xu, yu, xy, depth, sigma_m, focal, 2.0, 3.0, 8.0)
        want = picks_reference(*args)
        ks, picks, cams = single_blob_picks(*args[:7], RayGate(*args[7:]))
        assert list(zip(ks.tolist(), picks.tolist(), cams.tolist(), strict=True)) == want
        n_picks += len(want)
    assert n_picks > 300


def test_drop_columns_in_place_is_the_fancy_index() -> None:
    from opticap.tracking import track

    rng = np.random.default_rng(8)
    for shape, dtype in (((1000, 7, 3), np.float64), ((1001, 9), np.uint8), ((5, 1), np.int16)):
        for _ in range(5):
            a = (rng.random(shape) * 100).astype(dtype)
            keep = rng.random(shape[1]) < 0.6
            want = a[:, keep]
            old_step = track._DROP_BLOCK_VALUES
            track._DROP_BLOCK_VALUES = 50  # many blocks
            try:
                track._drop_columns(a, keep)
            finally:
                track._DROP_BLOCK_VALUES = old_step
            assert a.shape == want.shape and np.array_equal(a, want)
            assert a.base is None and a.flags.c_contiguous  # its own memory, shrunk
