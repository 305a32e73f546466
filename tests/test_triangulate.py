"""Tests of N-camera triangulation (DLT + Gauss-Newton) and the seed's mid-point method."""

from __future__ import annotations

import numpy as np
import pytest

from opticap.correspondence.triangulate import (
    RigGeometry,
    TriangulationError,
    triangulate,
    triangulate_groups,
    triangulate_midpoint,
    triangulate_rig,
)
from opticap.errors import OpticapError
from opticap.model.camera import Camera
from opticap.model.points import PointFlag
from opticap.model.rig import Rig
from opticap.synth.rigs import ring_rig, seed_rig

NEAR = int(PointFlag.NEAR_BASELINE)


def volume_points(n: int, seed: int) -> np.ndarray:
    """Points in the capture volume of the synthetic rigs (2 x 2 x 2 m around the centre)."""
    rng = np.random.default_rng(seed)
    return rng.uniform([-1.0, -1.0, 0.1], [1.0, 1.0, 2.0], (n, 3))


def ideal_obs(geo: RigGeometry, X: np.ndarray) -> np.ndarray:
    """(G, C, 2) ideal pixels of world points in every camera."""
    xy, _ = geo.project(X)
    return np.ascontiguousarray(xy.transpose(1, 0, 2))


def pair_rig() -> Rig:
    """Two parallel cameras 1 m apart along x, looking along +z (world = camera 1's frame)."""
    K = np.array([[1000.0, 0.0, 500.0], [0.0, 1000.0, 400.0], [0.0, 0.0, 1.0]])
    eye = np.eye(3)
    return Rig(
        [
            Camera("one", (1000, 800), K, np.zeros(5), eye, np.zeros(3)),
            Camera("two", (1000, 800), K, np.zeros(5), eye, np.array([-1.0, 0.0, 0.0])),
        ]
    )


# ---------------------------------------------------------------------- geometry
def test_geometry_matches_the_cameras():
    rig = ring_rig(4, seed=3)
    geo = RigGeometry.from_rig(rig)
    assert geo.names == rig.names
    assert geo.P.shape == (4, 3, 4) and geo.K_inv.shape == (4, 3, 3)
    X = volume_points(50, seed=1)
    xy, depth = geo.project(X)
    for c, cam in enumerate(rig.cameras):
        assert np.max(np.abs(xy[c] - cam.project_ideal(X))) < 1e-9
        assert np.allclose(depth[c], cam.world_to_cam(X)[:, 2])
        assert np.allclose(geo.centres[c], cam.center_world)
        d = geo.rays(c, xy[c])
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
        v = X - cam.center_world
        off = np.linalg.norm(np.cross(v, d), axis=1)
        assert np.max(off) < 1e-9 and np.all(np.sum(v * d, axis=1) > 0)
    # One camera index per pixel.
    cams = np.arange(50) % 4
    d = geo.rays(cams, xy[cams, np.arange(50)])
    assert d.shape == (50, 3)
    assert np.max(np.linalg.norm(np.cross(X - geo.centres[cams], d), axis=1)) < 1e-9


def test_project_behind_camera_is_nan_with_negative_depth():
    rig = seed_rig()
    geo = RigGeometry.from_rig(rig)
    xy, depth = geo.project([[0.0, -6.0, 1.3]])  # behind both cameras
    assert np.all(np.isnan(xy)) and np.all(depth < 0)


# ---------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("rig", [ring_rig(4, seed=0), ring_rig(8, seed=1), seed_rig(seed=2)])
def test_exact_recovery_without_noise(rig):
    geo = RigGeometry.from_rig(rig)
    X = volume_points(5000, seed=2)
    tri = triangulate(geo, ideal_obs(geo, X))
    assert np.all(tri.valid)
    assert np.max(np.abs(tri.points_world - X)) < 1e-9
    assert np.max(tri.residual_px) < 1e-6 and np.max(tri.residual_mm) < 1e-6
    assert np.all(tri.n_cameras == len(rig))
    assert np.all(np.isfinite(tri.per_camera_px))
    # The linear solution alone is exact too.
    lin = triangulate(geo, ideal_obs(geo, X), iterations=0)
    assert np.max(np.abs(lin.points_world - X)) < 1e-9


def test_gauss_newton_lowers_the_reprojection_error_of_dlt():
    rig = ring_rig(4, seed=0)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(4000, seed=3)
    rng = np.random.default_rng(7)
    xy = ideal_obs(geo, X) + rng.normal(0.0, 0.5, (len(X), 4, 2))
    dlt = triangulate(geo, xy, iterations=0)
    gn = triangulate(geo, xy, iterations=2)
    more = triangulate(geo, xy, iterations=6)
    assert np.all(gn.valid) and np.all(dlt.valid)
    # Gauss-Newton minimises the squared reprojection error: never worse, point by point.
    assert np.all(gn.residual_px <= dlt.residual_px + 1e-9)
    assert np.mean(gn.residual_px) < np.mean(dlt.residual_px)
    # Two steps have converged (to well under a micrometre).
    assert np.max(np.abs(gn.points_world - more.points_world)) < 1e-7
    err_gn = np.linalg.norm(gn.points_world - X, axis=1)
    err_dlt = np.linalg.norm(dlt.points_world - X, axis=1)
    assert np.mean(err_gn) <= np.mean(err_dlt)
    assert 1e3 * np.mean(err_gn) < 3.0  # mm, 0.5 px noise, 4 cameras about 3.5 m away
    # per_camera_px is consistent with residual_px.
    rms = np.sqrt(np.mean(gn.per_camera_px**2, axis=1))
    assert np.allclose(rms, gn.residual_px)


def test_residuals_on_a_constructed_case():
    # Camera one at the origin, two at x = 1 m, both looking along +z, f = 1000 px. The
    # point (0.5, 0, 5) projects to u = 500 +- 100, v = 400; moving v by +10 px in one and
    # -10 px in the other is symmetric under a half turn about the line x = 0.5, y = 0,
    # so the least-squares point stays (0.5, 0, 5), each camera 10 px off.
    rig = pair_rig()
    xy = np.array([[[600.0, 410.0], [400.0, 390.0]]])
    tri = triangulate_rig(rig, xy, iterations=5)
    assert tri.valid[0] and tri.n_cameras[0] == 2
    assert np.allclose(tri.points_world[0], [0.5, 0.0, 5.0], atol=1e-12)
    assert np.allclose(tri.per_camera_px[0], [10.0, 10.0], atol=1e-9)
    assert tri.residual_px[0] == pytest.approx(10.0, abs=1e-9)
    # Distance of (0.5, 0, 5) from the ray through (0.1, 0.01, 1): |X x m| / |m|.
    m = np.array([0.1, 0.01, 1.0])
    X = np.array([0.5, 0.0, 5.0])
    dist_mm = 1000 * np.linalg.norm(np.cross(X, m)) / np.linalg.norm(m)
    assert tri.residual_mm[0] == pytest.approx(dist_mm, rel=1e-9)
    assert dist_mm == pytest.approx(49.9975, abs=1e-3)
    # Angle between the rays (0.1, 0.01, 1) and (-0.1, -0.01, 1).
    m2 = np.array([-0.1, -0.01, 1.0])
    angle = np.degrees(np.arccos(m @ m2 / (np.linalg.norm(m) * np.linalg.norm(m2))))
    assert tri.ray_angle_deg[0] == pytest.approx(angle, abs=1e-9)
    assert tri.flags[0] == 0


def test_residuals_agree_with_an_independent_computation():
    rig = ring_rig(5, seed=4)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(300, seed=5)
    rng = np.random.default_rng(11)
    xy = ideal_obs(geo, X) + rng.normal(0.0, 1.0, (len(X), 5, 2))
    xy[::3, 1] = np.nan
    tri = triangulate(geo, xy)
    P = tri.points_world
    proj, _ = geo.project(P)
    err = np.linalg.norm(proj.transpose(1, 0, 2) - xy, axis=2)  # (G, C), NaN unused
    assert np.allclose(tri.per_camera_px, err, equal_nan=True, atol=1e-9)
    assert np.allclose(tri.residual_px, np.sqrt(np.nanmean(err**2, axis=1)), atol=1e-9)
    dist = np.full(err.shape, np.nan)
    for c, cam in enumerate(rig.cameras):
        seen = np.all(np.isfinite(xy[:, c]), axis=1)
        origins, dirs = cam.rays_from_norm(cam.norm_from_ideal_px(xy[seen, c]))
        dist[seen, c] = np.linalg.norm(np.cross(P[seen] - origins, dirs), axis=1)
    assert np.allclose(tri.residual_mm, 1000 * np.sqrt(np.nanmean(dist**2, axis=1)), rtol=1e-6)


# ---------------------------------------------------------------------- missing cameras
def test_nan_cameras_are_ignored():
    rig = ring_rig(6, seed=5)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(400, seed=6)
    rng = np.random.default_rng(3)
    xy = ideal_obs(geo, X) + rng.normal(0.0, 0.3, (len(X), 6, 2))
    xy[:, 2] = np.nan
    xy[:, 4, 1] = np.nan  # half an observation is no observation
    xy[:, 4, 0] = 1e9  # and its other half is never looked at
    tri = triangulate(geo, xy)
    keep = [0, 1, 3, 5]
    sub = triangulate_rig(rig.subset([rig.names[i] for i in keep]), xy[:, keep])
    assert np.all(tri.valid) and np.all(tri.n_cameras == 4)
    assert np.allclose(tri.points_world, sub.points_world, atol=1e-12, rtol=0)
    assert np.allclose(tri.residual_px, sub.residual_px)
    assert np.allclose(tri.residual_mm, sub.residual_mm)
    assert np.all(np.isnan(tri.per_camera_px[:, [2, 4]]))
    assert np.array_equal(tri.used, np.isfinite(xy).all(axis=2))


def test_fewer_than_two_cameras_is_invalid_without_warnings():
    rig = ring_rig(4, seed=0)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(3, seed=7)
    xy = ideal_obs(geo, X)
    xy[0, 1:] = np.nan  # one camera
    xy[1] = np.nan  # none
    tri = triangulate(geo, xy)
    assert tri.valid.tolist() == [False, False, True]
    assert tri.n_cameras.tolist() == [1, 0, 4]
    assert np.all(np.isnan(tri.points_world[:2])) and np.all(np.isnan(tri.residual_px[:2]))
    assert np.all(np.isnan(tri.ray_angle_deg[:2])) and np.all(tri.flags[:2] == 0)
    assert np.allclose(tri.points_world[2], X[2], atol=1e-9)
    empty = triangulate(geo, np.empty((0, 4, 2)))
    assert empty.points_world.shape == (0, 3) and empty.per_camera_px.shape == (0, 4)
    assert len(empty) == 0


def test_mixed_camera_counts_in_one_call():
    rig = ring_rig(8, seed=2)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(600, seed=8)
    rng = np.random.default_rng(5)
    xy = ideal_obs(geo, X) + rng.normal(0.0, 0.3, (len(X), 8, 2))
    counts = rng.integers(0, 9, len(X))
    for g, k in enumerate(counts):
        hidden = rng.permutation(8)[: 8 - k]
        xy[g, hidden] = np.nan
    tri = triangulate(geo, xy)
    assert np.array_equal(tri.n_cameras, counts)
    assert np.array_equal(tri.valid, counts >= 2)
    err_mm = 1000 * np.linalg.norm(tri.points_world - X, axis=1)
    assert np.nanmax(err_mm[counts >= 2]) < 30
    # Each group as if triangulated alone with the cameras that saw it.
    for g in np.flatnonzero(counts >= 2)[:25]:
        cams = np.flatnonzero(np.isfinite(xy[g, :, 0]))
        alone = triangulate_rig(rig.subset([rig.names[c] for c in cams]), xy[g : g + 1, cams])
        assert np.allclose(alone.points_world[0], tri.points_world[g], atol=1e-10)
        assert alone.residual_px[0] == pytest.approx(tri.residual_px[g], rel=1e-9)


def test_groups_of_rows_give_what_the_gathered_pixels_give():
    rig = ring_rig(6, seed=4)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(300, seed=3)
    rng = np.random.default_rng(9)
    xy = ideal_obs(geo, X) + rng.normal(0.0, 0.3, (len(X), 6, 2))
    rows = np.arange(len(X) * 6).reshape(len(X), 6)  # observation (g, c) on row 6 g + c
    groups = np.where(rng.random(rows.shape) < 0.3, -1, rows)
    groups = groups[rng.permutation(len(groups))]  # rows in any order
    gathered = np.full((len(groups), 6, 2), np.nan)
    gathered[groups >= 0] = xy.reshape(-1, 2)[groups[groups >= 0]]
    for iterations in (0, 2):
        want = triangulate(geo, gathered, iterations=iterations, min_angle_deg=5.0)
        got = triangulate_groups(
            geo, xy.reshape(-1, 2), groups, iterations=iterations, min_angle_deg=5.0
        )
        for name in ("points_world", "residual_px", "per_camera_px", "residual_mm",
                     "n_cameras", "ray_angle_deg", "flags", "valid"):  # fmt: skip
            assert np.array_equal(getattr(got, name), getattr(want, name), equal_nan=True), name
        assert not got.points_world.flags.writeable
    assert triangulate_groups(geo, xy.reshape(-1, 2), groups[:0]).points_world.shape == (0, 3)
    with pytest.raises(TriangulationError, match="expected 6 columns"):
        triangulate_groups(geo, xy.reshape(-1, 2), groups[:, :5])


def test_sixteen_cameras_two_hundred_markers():
    rig = ring_rig(16, seed=9)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(200, seed=9)
    rng = np.random.default_rng(9)
    xy = ideal_obs(geo, X) + rng.normal(0.0, 0.3, (200, 16, 2))
    tri = triangulate(geo, xy)
    assert np.all(tri.valid) and np.all(tri.n_cameras == 16)
    assert 1000 * np.max(np.linalg.norm(tri.points_world - X, axis=1)) < 2.0
    assert np.all(tri.ray_angle_deg > 80)  # opposite cameras of the ring are about 90 deg


# ---------------------------------------------------------------------- degenerate geometry
def test_point_on_the_baseline_between_facing_cameras_is_flagged():
    rig = ring_rig(2, seed=0)  # two cameras facing each other across the volume
    geo = RigGeometry.from_rig(rig)
    c0, c1 = geo.centres
    on_line = c0 + np.array([0.3, 0.5, 0.7])[:, None] * (c1 - c0)
    near = (c0 + c1) / 2 + np.array([0.0, 0.0, 0.01])  # 1 cm off the baseline: 0.65 deg
    off = np.array([[0.0, 0.0, 0.8]])
    X = np.vstack([on_line, near, off])
    tri = triangulate(geo, ideal_obs(geo, X))
    assert np.all(tri.flags[:4] & NEAR) and tri.flags[4] == 0
    assert np.all(tri.ray_angle_deg[:3] < 1e-3)
    # Flagged, so never a silently wrong point: where a position comes back for a point on
    # the line, the flag is there; a point just off it is still right.
    assert tri.ray_angle_deg[3] < 1.0
    assert np.allclose(tri.points_world[4], off[0], atol=1e-9)


def test_parallel_rays_are_flagged_and_never_raise():
    rig = pair_rig()
    geo = RigGeometry.from_rig(rig)
    # Exactly parallel rays: the same pixel in two parallel cameras (a point at infinity).
    xy = np.array([[[520.0, 410.0], [520.0, 410.0]]])
    tri = triangulate(geo, xy)
    assert tri.flags[0] & NEAR and tri.ray_angle_deg[0] == pytest.approx(0.0, abs=1e-5)
    assert not tri.valid[0] and np.all(np.isnan(tri.points_world[0]))
    # Nearly parallel: a point 1 km away is returned but flagged.
    far = np.array([[20.0, 3.0, 1000.0]])
    tri = triangulate(geo, ideal_obs(geo, far))
    assert tri.flags[0] & NEAR and tri.ray_angle_deg[0] < 0.1
    mid = triangulate_midpoint(geo, 0, 1, xy[:, 0], xy[:, 1])
    assert not mid.valid[0] and mid.flags[0] & NEAR


def test_point_behind_a_camera_is_invalid():
    rig = seed_rig(distortion=False)
    geo = RigGeometry.from_rig(rig)
    X = np.array([[0.2, -6.0, 1.3], [0.2, 0.5, 1.0]])  # behind both cameras, in front
    h = np.einsum("cij,nj->nci", geo.P, np.column_stack([X, np.ones(2)]))
    xy = h[:, :, :2] / h[:, :, 2:]  # the images of the point through the back of the lens
    tri = triangulate(geo, xy)
    assert tri.valid.tolist() == [False, True]
    assert np.all(np.isnan(tri.points_world[0])) and np.isnan(tri.residual_px[0])
    assert np.allclose(tri.points_world[1], X[1], atol=1e-9)
    mid = triangulate_midpoint(geo, 0, 1, xy[:, 0], xy[:, 1])
    assert mid.valid.tolist() == [False, True]


# ---------------------------------------------------------------------- the seed's method
def test_midpoint_is_the_seed_method_on_a_hand_case():
    rig = pair_rig()
    geo = RigGeometry.from_rig(rig)
    xa, xb = np.array([[600.0, 410.0]]), np.array([[400.0, 390.0]])
    mid = triangulate_midpoint(geo, 0, 1, xa, xb)
    # Seed: a d1 - b d2 = c (d1 x d2) + (C2 - C1), solved for a, b, c by hand.
    d1 = np.array([0.1, 0.01, 1.0])
    d2 = np.array([-0.1, -0.01, 1.0])
    C1, C2 = np.zeros(3), np.array([1.0, 0.0, 0.0])
    a, b, _ = np.linalg.solve(np.column_stack([d1, -d2, -np.cross(d1, d2)]), C2 - C1)
    p, q = C1 + a * d1, C2 + b * d2
    assert mid.valid[0] and mid.n_cameras[0] == 2
    assert np.allclose(mid.points_world[0], (p + q) / 2, atol=1e-12)
    # On the symmetry axis x = 0.5, y = 0, but nearer than the least-squares point (z = 5).
    assert np.allclose(mid.points_world[0, :2], [0.5, 0.0], atol=1e-12)
    assert mid.points_world[0, 2] == pytest.approx(5.0 / 1.01, rel=1e-12)
    assert mid.residual_mm[0] == pytest.approx(500 * np.linalg.norm(p - q), rel=1e-12)
    assert mid.per_camera_px[0, 0] == pytest.approx(mid.per_camera_px[0, 1], rel=1e-12)
    assert mid.residual_px[0] > 10.0  # the least-squares point's 10 px


def test_midpoint_agrees_with_triangulate_for_two_cameras():
    rig = seed_rig(seed=1)
    geo = RigGeometry.from_rig(rig)
    X = volume_points(500, seed=10) * [0.5, 0.5, 1.0]
    xy = ideal_obs(geo, X)
    mid = triangulate_midpoint(geo, 0, 1, xy[:, 0], xy[:, 1])
    assert np.all(mid.valid) and np.max(np.abs(mid.points_world - X)) < 1e-9
    rng = np.random.default_rng(1)
    noisy = xy + rng.normal(0.0, 0.3, xy.shape)
    mid = triangulate_midpoint(geo, 0, 1, noisy[:, 0], noisy[:, 1])
    gn = triangulate(geo, noisy)
    # Both near the truth; Gauss-Newton has the lower reprojection error.
    assert np.all(gn.residual_px <= mid.residual_px + 1e-9)
    err_mid = 1000 * np.mean(np.linalg.norm(mid.points_world - X, axis=1))
    err_gn = 1000 * np.mean(np.linalg.norm(gn.points_world - X, axis=1))
    assert err_mid < 10 and err_gn < 10  # mm; 1.2 m baseline 3.5 m away, 0.3 px
    assert np.allclose(mid.ray_angle_deg, gn.ray_angle_deg, atol=1e-9)


# ---------------------------------------------------------------------- errors
def test_wrong_shapes_raise_one_line_errors():
    geo = RigGeometry.from_rig(ring_rig(4))
    with pytest.raises(TriangulationError, match=r"\(G, 4, 2\)"):
        triangulate(geo, np.zeros((5, 3, 2)))
    with pytest.raises(OpticapError):
        triangulate(geo, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="iterations"):
        triangulate(geo, np.zeros((1, 4, 2)), iterations=-1)
    with pytest.raises(TriangulationError, match="same camera"):
        triangulate_midpoint(geo, 1, 1, np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(TriangulationError, match="cam_b"):
        triangulate_midpoint(geo, 0, 7, np.zeros((1, 2)), np.zeros((1, 2)))


def test_results_are_read_only():
    geo = RigGeometry.from_rig(ring_rig(3))
    tri = triangulate(geo, ideal_obs(geo, volume_points(4, seed=0)))
    with pytest.raises(ValueError):
        tri.points_world[0, 0] = 1.0
    assert tri.flags.dtype == np.uint8 and tri.n_cameras.dtype == np.int16
    assert tri.valid.dtype == bool
