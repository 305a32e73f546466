"""The bundle adjustment's pieces (opticap.calibrate.bundle), each alone, then the driver."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.sparse

from opticap.calibrate.bundle import (
    CameraBlock,
    FreePoints,
    Observations,
    RigidBodyPoints,
    adjust,
    jacobian_sparsity,
    pack_cameras,
    project_observations,
    rotations_from_rodrigues,
    unpack_cameras,
)
from opticap.model.camera import Camera
from opticap.model.geometry import rotation_from_rodrigues
from opticap.synth.rigs import preset_rig


def _points(n: int = 60, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.8, -0.8, 0.3], [0.8, 0.8, 1.8], (n, 3))


def _observe(cameras, X, noise_px=0.0, seed=1) -> Observations:
    rng = np.random.default_rng(seed)
    cam, pt, xy = [], [], []
    for c, camera in enumerate(cameras):
        p = camera.project(X)
        ok = camera.in_image(p)
        cam += [c] * int(ok.sum())
        pt += list(np.flatnonzero(ok))
        xy.append(p[ok] + rng.normal(0, noise_px, (int(ok.sum()), 2)))
    return Observations(np.array(cam), np.array(pt), np.concatenate(xy))


def _perturb(cameras, rot_rad=0.01, t_m=0.02, seed=2):
    rng = np.random.default_rng(seed)
    out = [cameras[0]]
    for cam in cameras[1:]:
        dR = rotation_from_rodrigues(rng.normal(0, rot_rad, 3))
        out.append(
            cam.replace(
                R_cam_from_world=dR @ cam.R_cam_from_world,
                t_cam_from_world=cam.t_cam_from_world + rng.normal(0, t_m, 3),
            )
        )
    return out


def test_rotations_match_opencv_and_small_angles():
    rng = np.random.default_rng(0)
    r = np.vstack([rng.normal(size=(5, 3)), [[0, 0, 0], [1e-14, 0, 0], [np.pi, 0, 0]]])
    R = rotations_from_rodrigues(r)
    for rv, Ri in zip(r, R, strict=True):
        np.testing.assert_allclose(Ri, cv2.Rodrigues(rv)[0], atol=1e-12)


def test_pack_unpack_round_trip_with_fixed_cameras_and_intrinsics():
    rig = preset_rig("ring-4")
    block = CameraBlock(
        4,
        fixed=(True, False, False, False),
        intrinsics=("fx", "cy", "k1", "k3"),
        fixed_intrinsics=(False, False, True, False),
    )
    assert [block.n_params_of(i) for i in range(4)] == [4, 10, 6, 10]
    assert block.n_params == 30
    x = pack_cameras(rig.cameras, block)
    assert x.shape == (30,)
    back = unpack_cameras(x, rig.cameras, block)
    for a, b in zip(rig.cameras, back, strict=True):
        np.testing.assert_allclose(a.K, b.K, atol=1e-12)
        np.testing.assert_allclose(a.dist, b.dist, atol=1e-15)
        np.testing.assert_allclose(a.R_cam_from_world, b.R_cam_from_world, atol=1e-12)
        np.testing.assert_allclose(a.t_cam_from_world, b.t_cam_from_world, atol=1e-12)
    # the values go where their names say
    x2 = x.copy()
    x2[0] += 5.0  # camera 1 (pose fixed): fx
    x2[4 + 6 + 2] = -0.3  # camera 2: k1
    moved = unpack_cameras(x2, rig.cameras, block)
    assert moved[0].K[0, 0] == pytest.approx(rig.cameras[0].K[0, 0] + 5.0)
    np.testing.assert_array_equal(moved[0].R_cam_from_world, rig.cameras[0].R_cam_from_world)
    assert moved[1].dist[0] == pytest.approx(-0.3)


def test_block_refuses_bad_names_and_lengths():
    with pytest.raises(ValueError, match="unknown"):
        CameraBlock(2, intrinsics=("f",))
    with pytest.raises(ValueError, match="expected 2 flags"):
        CameraBlock(2, fixed=(True,))
    rig = preset_rig("ring-4")
    with pytest.raises(ValueError, match="does not exist"):
        pack_cameras(rig.cameras, CameraBlock(4, intrinsics=("k4",)))


@pytest.mark.parametrize("model", ["opencv", "fisheye"])
def test_projection_agrees_with_camera_project(model: str):
    rig = preset_rig("ring-4")
    cams = list(rig.cameras)
    if model == "fisheye":
        cams = [c.replace(model="fisheye", dist=np.array([0.05, -0.01, 0.002, 0.0])) for c in cams]
    X = _points()
    obs = _observe(cams, X)
    block = CameraBlock(4, intrinsics=("fx", "fy", "cx", "cy", "k1", "k2"))
    xy = project_observations(pack_cameras(cams, block), cams, block, X, obs.camera, obs.point)
    np.testing.assert_allclose(xy, obs.xy_px, atol=1e-9)


def test_sparsity_covers_the_numerical_jacobian():
    rig = preset_rig("ring-4")
    X = _points(12)
    obs = _observe(rig.cameras, X)
    block = CameraBlock(4, fixed=(True, False, False, False), intrinsics=("fx", "k1"))
    model = FreePoints(len(X))
    S = jacobian_sparsity(block, model.sparsity(), obs)
    n_cam = block.n_params
    assert S.shape == (2 * len(obs), n_cam + 3 * len(X))
    x0 = np.concatenate([pack_cameras(rig.cameras, block), model.pack(X)])

    def f(x):
        pts = model.points(x[n_cam:])
        return project_observations(x[:n_cam], rig.cameras, block, pts, obs.camera, obs.point)

    J = np.zeros(S.shape)
    for j in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[j]))
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = ((f(xp) - f(xm)) / (2 * h)).reshape(-1)
    structure = S.toarray() > 0
    assert not np.any((np.abs(J) > 1e-9) & ~structure)  # nothing outside the pattern
    # and the pattern is tight: every structural entry of a pose column is live
    assert np.mean(np.abs(J[structure]) > 1e-12) > 0.9


def test_rigid_body_model():
    body = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    model = RigidBodyPoints(body, 2)
    R = np.stack([rotation_from_rodrigues([0.1, 0.2, 0.3]), np.eye(3)])
    t = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    X = model.points(model.pack(R, t)).reshape(2, 3, 3)
    np.testing.assert_allclose(X[0], body @ R[0].T + t[0], atol=1e-12)
    np.testing.assert_allclose(X[1], body + t[1], atol=1e-12)
    S = model.sparsity()
    assert isinstance(S, scipy.sparse.csr_matrix)
    assert S.shape == (6, 12)
    assert S[4].nnz == 6 and S[4, 6:].nnz == 6


def test_adjust_free_points_recovers_poses():
    """Two cameras fixed (gauge and scale): the others and the points are found, noise free."""
    rig = preset_rig("ring-4")
    X = _points(80)
    obs = _observe(rig.cameras, X)
    start = _perturb(list(rig.cameras))
    start[1] = rig.cameras[1]
    rng = np.random.default_rng(3)
    model = FreePoints(len(X))
    block = CameraBlock(4, fixed=(True, True, False, False))
    result = adjust(start, model, model.pack(X + rng.normal(0, 0.02, X.shape)), obs, block)
    assert result.success
    for est, true in zip(result.cameras, rig.cameras, strict=True):
        np.testing.assert_allclose(est.center_world, true.center_world, atol=1e-6)
    np.testing.assert_allclose(result.points_world, X, atol=1e-6)
    assert max(result.rms_px.values()) < 1e-5
    assert sum(result.n_observations.values()) == len(obs)


def test_adjust_board_poses_and_intrinsics():
    """Board poses (a rigid body of known size fixes the scale) and refined focal lengths."""
    rig = preset_rig("ring-4")
    grid = np.stack(np.meshgrid(np.arange(6), np.arange(4)), -1).reshape(-1, 2) * 0.1
    body = np.column_stack([grid, np.zeros(len(grid))])
    rng = np.random.default_rng(4)
    n_poses = 8
    R = np.stack([rotation_from_rodrigues(rng.normal(0, 0.5, 3)) for _ in range(n_poses)])
    t = rng.uniform([-0.5, -0.5, 0.6], [0.5, 0.5, 1.4], (n_poses, 3))
    model = RigidBodyPoints(body, n_poses)
    X = model.points(model.pack(R, t))
    obs = _observe(rig.cameras, X, noise_px=0.05)
    start = [
        c.replace(K=c.K * np.array([[1.01, 1, 1], [1, 1.01, 1], [1, 1, 1]]))
        for c in _perturb(list(rig.cameras), 0.005, 0.01)
    ]
    block = CameraBlock(4, fixed=(True, False, False, False), intrinsics=("fx", "fy"))
    result = adjust(start, model, model.pack(R, t), obs, block, f_scale_px=0.5)
    assert result.success
    for est, true in zip(result.cameras, rig.cameras, strict=True):
        assert abs(est.K[0, 0] / true.K[0, 0] - 1) < 2e-3
        np.testing.assert_allclose(est.center_world, true.center_world, atol=5e-3)
    for v in result.rms_px.values():
        assert 0.04 < v < 0.1


def test_adjust_with_robust_loss_survives_outliers():
    rig = preset_rig("ring-4")
    X = _points(80)
    obs = _observe(rig.cameras, X, noise_px=0.05)
    rng = np.random.default_rng(6)
    bad = rng.random(len(obs)) < 0.05
    xy = obs.xy_px.copy()
    xy[bad] += rng.uniform(10, 40, (int(bad.sum()), 2))
    obs_bad = Observations(obs.camera, obs.point, xy)
    start = _perturb(list(rig.cameras), 0.003, 0.005)
    start[1] = rig.cameras[1]
    model = FreePoints(len(X))
    block = CameraBlock(4, fixed=(True, True, False, False))
    robust = adjust(start, model, model.pack(X), obs_bad, block, loss="cauchy", f_scale_px=0.5)
    plain = adjust(start, model, model.pack(X), obs_bad, block, loss="linear")
    clean = adjust(start, model, model.pack(X), obs, block, loss="linear")

    def worst_m(result):
        return max(
            np.linalg.norm(a.center_world - b.center_world)
            for a, b in zip(result.cameras, rig.cameras, strict=True)
        )

    # measured: 0.66 mm robust (Cauchy), 39.8 mm plain, 0.62 mm without the outliers
    assert worst_m(robust) < 2 * worst_m(clean) + 1e-4
    assert worst_m(plain) > 5 * worst_m(robust)
    good = robust.error_px[~bad]
    assert np.sqrt(np.mean(good**2)) < 0.1


def test_adjust_validates_its_input():
    rig = preset_rig("ring-4")
    model = FreePoints(2)
    obs = Observations(np.array([0, 5]), np.array([0, 1]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="camera index"):
        adjust(rig.cameras, model, np.zeros(6), obs)
    obs = Observations(np.array([0, 1]), np.array([0, 2]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="point index"):
        adjust(rig.cameras, model, np.zeros(6), obs)
    with pytest.raises(ValueError, match="model_params"):
        adjust(rig.cameras, model, np.zeros(5), obs)
    with pytest.raises(ValueError, match="differ in length"):
        Observations(np.array([0]), np.array([0, 1]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        Observations(np.array([0]), np.array([0]), np.full((1, 2), np.nan))
    empty = adjust(
        rig.cameras, model, np.zeros(6), Observations(np.zeros(0), np.zeros(0), np.zeros((0, 2)))
    )
    assert empty.residuals_px.shape == (0, 2)
    assert all(np.isnan(v) for v in empty.rms_px.values())
    assert isinstance(empty.cameras[0], Camera)
