"""The camera model against OpenCV, and its inverse over the whole image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from opticap.model.camera import Camera, CameraModelError, rodrigues
from opticap.model.geometry import rotation_from_rodrigues


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)):
    """World-to-camera rotation and translation of a camera at ``eye`` looking at ``target``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


DEFAULT_K = np.array([[620.0, 0.0, 361.3], [0.0, 618.5, 238.7], [0.0, 0.0, 1.0]])
BTS_K = np.array([[628.0, 0.0, 258.8], [0.0, 627.8, 216.5], [0.0, 0.0, 1.0]])


def make_camera(
    dist=(-0.28, 0.09, 0.0012, -0.0008, -0.012), model="opencv", size=(720, 480), K=DEFAULT_K
):
    R, t = look_at(np.array([3.0, -2.0, 1.8]), np.array([0.0, 0.0, 1.0]))
    return Camera("c1", size, K, np.array(dist), R, t, model=model)


def scene_points(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([-1.0, -1.0, 0.0], [1.0, 1.0, 2.0], size=(n, 3))


def test_project_agrees_with_opencv_to_1e9_px():
    cam = make_camera()
    X = scene_points(500)
    ours = cam.project(X)
    theirs, _ = cv2.projectPoints(X, cam.rvec, cam.t_cam_from_world, cam.K, cam.dist)
    assert np.max(np.abs(ours - theirs.reshape(-1, 2))) < 1e-9


def test_fisheye_project_agrees_with_opencv():
    cam = make_camera(dist=(0.05, -0.01, 0.002, -0.0005), model="fisheye")
    X = scene_points(300, seed=1)
    ours = cam.project(X)
    theirs, _ = cv2.fisheye.projectPoints(
        X.reshape(-1, 1, 3), cam.rvec, cam.t_cam_from_world, cam.K, cam.dist
    )
    assert np.max(np.abs(ours - theirs.reshape(-1, 2))) < 1e-9


def image_grid(cam: Camera, step: int = 4) -> np.ndarray:
    xs = np.arange(-0.5, cam.width, step)
    ys = np.arange(-0.5, cam.height, step)
    gx, gy = np.meshgrid(np.append(xs, cam.width - 0.5), np.append(ys, cam.height - 0.5))
    return np.column_stack([gx.ravel(), gy.ravel()])


@pytest.mark.parametrize(
    ("dist", "model", "size", "K"),
    [
        ((-0.28, 0.09, 0.0012, -0.0008, -0.012), "opencv", (720, 480), DEFAULT_K),
        # the BTS IR cameras' strong k1 (512x384)
        ((-0.3047, -0.0071, 0.0, 0.0, 0.0), "opencv", (512, 384), BTS_K),
        # a caliscope webcam (pincushion-like higher terms)
        ((0.0986, -0.2197, 0.0004, -0.0026, 0.0807), "opencv", (720, 480), DEFAULT_K),
        ((0.05, -0.01, 0.002, -0.0005), "fisheye", (720, 480), DEFAULT_K),
    ],
)
def test_undistort_then_distort_returns_input_over_whole_image(dist, model, size, K):
    cam = make_camera(dist=dist, model=model, size=size, K=K)
    xy = image_grid(cam)
    back = cam.distort(cam.undistort(xy))
    assert np.all(np.isfinite(back))
    assert np.max(np.abs(back - xy)) < 1e-6


def test_undistort_agrees_with_opencv_iterative():
    cam = make_camera()
    xy = image_grid(cam, step=16)
    theirs = cv2.undistortPoints(
        xy.reshape(-1, 1, 2),
        cam.K,
        cam.dist,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14),
    ).reshape(-1, 2)
    assert np.max(np.abs(cam.undistort(xy) - theirs)) * 620 < 1e-4


def test_rays_pass_through_the_point():
    cam = make_camera()
    X = scene_points(200, seed=2)
    origins, dirs = cam.rays(cam.project(X))
    v = X - origins
    along = np.sum(v * dirs, axis=1)
    off_ray = np.linalg.norm(v - along[:, None] * dirs, axis=1)
    assert np.max(off_ray) < 1e-9
    assert np.all(along > 0)
    assert np.allclose(origins, cam.center_world)


def test_projection_matrix_and_centre():
    cam = make_camera(dist=(0, 0, 0, 0, 0))
    X = scene_points(50, seed=3)
    h = np.column_stack([X, np.ones(len(X))]) @ cam.P.T
    assert np.allclose(h[:, :2] / h[:, 2:], cam.project(X), atol=1e-9)
    assert np.allclose(cam.P @ np.append(cam.center_world, 1.0), 0.0, atol=1e-9)
    assert np.allclose(cam.center_world, [3.0, -2.0, 1.8])


def test_points_behind_camera_are_nan():
    cam = make_camera()
    behind = cam.center_world - 1.0 * cam.R_cam_from_world[2]
    assert np.all(np.isnan(cam.project(behind[None])))


def test_ideal_pixels_round_trip():
    cam = make_camera()
    X = scene_points(100, seed=4)
    ideal = cam.project_ideal(X)
    assert np.max(np.abs(cam.distort_ideal_px(ideal) - cam.project(X))) < 1e-9
    assert np.max(np.abs(cam.undistort_px(cam.project(X)) - ideal)) < 1e-7


def test_distortion_jacobian_matches_finite_differences():
    for model, dist in [
        ("opencv", (-0.28, 0.09, 0.0012, -0.0008, -0.012)),
        ("fisheye", (0.05, -0.01, 0.002, -0.0005)),
    ]:
        cam = make_camera(dist=dist, model=model)
        xy = np.random.default_rng(5).uniform(-0.5, 0.5, size=(50, 2))
        J = cam.distortion_jacobian(xy)
        h = 1e-7
        for j in range(2):
            d = np.zeros(2)
            d[j] = h
            fd = (cam.distort(xy + d) - cam.distort(xy - d)) / (2 * h)
            fd /= np.array([cam.K[0, 0], cam.K[1, 1]])
            assert np.allclose(J[:, :, j], fd, atol=1e-6)


def test_rodrigues_round_trip_near_pi():
    for rvec in ([0.1, -0.2, 0.3], [np.pi - 1e-9, 0, 0], [1.0, 2.0, -2.0]):
        R = rotation_from_rodrigues(rvec)
        assert np.allclose(R, cv2.Rodrigues(np.array(rvec, dtype=float))[0], atol=1e-12)
        assert np.allclose(rotation_from_rodrigues(rodrigues(R)), R, atol=1e-12)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"K": np.eye(2)}, "matrix"),
        ({"K": np.array([[600, 1.0, 300], [0, 600, 200], [0, 0, 1]])}, "matrix"),
        ({"dist": [0.1, np.nan, 0, 0, 0]}, "distortions"),
        ({"R_cam_from_world": np.diag([1.0, 1.0, -1.0])}, "rotation"),
        ({"R_cam_from_world": np.ones((3, 3))}, "rotation"),
        ({"t_cam_from_world": [0.0, 1.0]}, "translation"),
        ({"size": (720, -1)}, "size"),
        ({"name": ""}, "name"),
    ],
)
def test_bad_parameters_name_the_field(changes, field):
    base = make_camera()
    with pytest.raises(CameraModelError) as info:
        base.replace(**changes)
    assert info.value.field == field


def test_seed_k1_k2_is_padded():
    cam = make_camera(dist=(-0.2, 0.05))
    assert cam.dist.tolist() == [-0.2, 0.05, 0.0, 0.0, 0.0]
