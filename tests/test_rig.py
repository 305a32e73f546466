"""The rig: epipolar geometry against the seed's formula and OpenCV, and identity by name."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from opticap.model.camera import Camera
from opticap.model.geometry import skew
from opticap.model.rig import Rig

# A realistic lens of a 720x480 camera (barrel, small tangential terms).
SEED_DIST = (-0.28, 0.09, 0.0012, -0.0008, -0.012)


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera rotation and translation of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def K_of(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def seed_rig() -> Rig:
    """The seed's set-up: two 720x480 cameras 1 m apart, both looking at a point 3 m away."""
    target = np.array([0.0, 3.0, 1.5])
    cams = []
    for name, x, K in (
        ("left", -0.5, K_of(620.0, 618.5, 361.3, 238.7)),
        ("right", 0.5, K_of(612.0, 611.0, 356.2, 242.9)),
    ):
        R, t = look_at([x, 0.0, 1.5], target)
        cams.append(Camera(name, (720, 480), K, np.array(SEED_DIST), R, t))
    return Rig(cams, metadata={"test_volume": ([-0.8, 2.0, 0.8], [0.8, 4.0, 2.2])})


def ring_rig(n: int, seed: int = 0) -> Rig:
    """``n`` cameras on a 4 m ring, 2.2-2.8 m high, looking near the centre; all different."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        angle = 2 * np.pi * i / n + rng.uniform(-0.1, 0.1)
        eye = [4.0 * np.cos(angle), 4.0 * np.sin(angle), rng.uniform(2.2, 2.8)]
        target = [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.2)]
        R, t = look_at(eye, target)
        f = rng.uniform(550.0, 700.0)
        K = K_of(f, f * rng.uniform(0.998, 1.002), rng.uniform(350, 370), rng.uniform(230, 250))
        dist = np.array(SEED_DIST) * rng.uniform(0.5, 1.5)
        cams.append(Camera(f"cam_{i + 1}", (720, 480), K, dist, R, t))
    return Rig(cams, metadata={"test_volume": ([-1.0, -1.0, 0.3], [1.0, 1.0, 1.8])})


RIGS = {
    "seed-pair": seed_rig,
    "ring-2": lambda: ring_rig(2, seed=2),
    "ring-3": lambda: ring_rig(3, seed=3),
    "ring-5": lambda: ring_rig(5, seed=5),
    "ring-8": lambda: ring_rig(8, seed=8),
}


@pytest.fixture(params=sorted(RIGS))
def rig(request) -> Rig:
    return RIGS[request.param]()


def points_seen_by_all(rig: Rig, n: int = 200, seed: int = 0) -> np.ndarray:
    """World points (metres) in front of every camera and inside every image."""
    rng = np.random.default_rng(seed)
    lo, hi = rig.metadata["test_volume"]
    X = rng.uniform(lo, hi, size=(4 * n, 3))
    keep = np.ones(len(X), dtype=bool)
    for cam in rig:
        keep &= cam.in_image(cam.project(X))
    X = X[keep][:n]
    assert len(X) >= n // 2, "test scene: too few points seen by every camera"
    return X


def ordered_pairs(rig: Rig):
    return list(itertools.permutations(rig.names, 2))


# ---------------------------------------------------------------------- epipolar constraint
def test_projected_points_lie_on_their_epipolar_lines_to_1e9_px(rig):
    X = points_seen_by_all(rig)
    worst = 0.0
    for a, b in ordered_pairs(rig):
        xa, xb = rig[a].project_ideal(X), rig[b].project_ideal(X)
        lines = rig.epipolar_lines(a, b, xa)
        assert np.allclose(np.hypot(lines[:, 0], lines[:, 1]), 1.0, atol=1e-14)
        distance_px = np.abs(np.sum(lines[:, :2] * xb, axis=1) + lines[:, 2])
        worst = max(worst, float(distance_px.max()))
        # The raw bilinear form, for a unit-norm F and pixel-sized coordinates.
        F = rig.fundamental(a, b)
        ha = np.column_stack([xa, np.ones(len(xa))])
        hb = np.column_stack([xb, np.ones(len(xb))])
        assert np.max(np.abs(np.einsum("ni,ij,nj->n", hb, F, ha))) < 1e-9
    assert worst < 1e-9, f"max distance from the epipolar line {worst:.3g} px"


def test_epipolar_lines_of_undistorted_detections_to_1e6_px(rig):
    """The pipeline's way: distorted pixels, undistorted to ideal pixels, then F."""
    X = points_seen_by_all(rig, seed=1)
    for a, b in ordered_pairs(rig):
        xa = rig[a].undistort_px(rig[a].project(X))
        xb = rig[b].undistort_px(rig[b].project(X))
        lines = rig.epipolar_lines(a, b, xa)
        distance_px = np.abs(np.sum(lines[:, :2] * xb, axis=1) + lines[:, 2])
        assert np.max(distance_px) < 1e-6
        # The distorted pixels themselves are far off the lines: undistortion matters.
        raw = rig.epipolar_lines(a, b, rig[a].project(X))
        raw_px = np.abs(np.sum(raw[:, :2] * rig[b].project(X), axis=1) + raw[:, 2])
        assert np.max(raw_px) > 0.5


def test_epipole_is_where_the_other_centre_projects_and_all_lines_meet_there(rig):
    X = points_seen_by_all(rig, seed=2)
    for a, b in ordered_pairs(rig):
        e_b = rig.epipole(a, b)
        expected = rig[b].project_ideal(rig[a].center_world[None, :])[0]
        assert np.all(np.isfinite(expected)), "test rig: a centre behind another camera"
        np.testing.assert_allclose(e_b, expected, rtol=1e-12, atol=1e-9)
        # Every epipolar line in b passes through e_b (pixels, relative to how far e_b is).
        lines = rig.epipolar_lines(a, b, rig[a].project_ideal(X))
        distance_px = np.abs(lines[:, :2] @ e_b + lines[:, 2])
        assert np.max(distance_px) < 1e-9 * max(1.0, float(np.linalg.norm(e_b)))
        # Homogeneously: e_b^T F = 0.
        F = rig.fundamental(a, b)
        h = np.append(e_b, 1.0)
        assert np.linalg.norm(h @ F) < 1e-12 * np.linalg.norm(h)


def test_fundamental_transposed_is_the_reverse_pair_and_has_rank_two(rig):
    for a, b in ordered_pairs(rig):
        F_ab, F_ba = rig.fundamental(a, b), rig.fundamental(b, a)
        assert np.linalg.norm(F_ab) == pytest.approx(1.0, abs=1e-14)
        sign = np.sign(np.sum(F_ab.T * F_ba))
        np.testing.assert_allclose(F_ab.T, sign * F_ba, atol=1e-13)
        s = np.linalg.svd(F_ab, compute_uv=False)
        assert s[1] / s[0] > 1e-6, "rank 1 or less"
        assert s[2] / s[0] < 1e-12, f"rank 3: singular values {s}"


def test_fundamental_matches_the_seed_formula(rig):
    """``F = A2^-T [t]x R A1^-1`` with ``(R, t)`` taking camera 1 coordinates into camera 2."""
    for a, b in ordered_pairs(rig):
        cam1, cam2 = rig[a], rig[b]
        R = cam2.R_cam_from_world @ cam1.R_cam_from_world.T
        t = cam2.t_cam_from_world - R @ cam1.t_cam_from_world
        tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
        F_seed = np.linalg.inv(cam2.K).T @ tx @ R @ np.linalg.inv(cam1.K)
        F_seed /= np.linalg.norm(F_seed)
        F = rig.fundamental(a, b)
        sign = np.sign(np.sum(F * F_seed))
        np.testing.assert_allclose(F, sign * F_seed, atol=1e-13)
        # and the pieces: relative pose and essential matrix
        R_rig, t_rig = rig.relative_pose(a, b)
        np.testing.assert_allclose(R_rig, R, atol=1e-15)
        np.testing.assert_allclose(t_rig, t, atol=1e-15)
        np.testing.assert_allclose(rig.essential(a, b), skew(t) @ R, atol=1e-15)


def test_relative_pose_maps_camera_a_coordinates_into_camera_b(rig):
    X = points_seen_by_all(rig, seed=3)
    for a, b in ordered_pairs(rig):
        R, t = rig.relative_pose(a, b)
        np.testing.assert_allclose(
            rig[a].world_to_cam(X) @ R.T + t, rig[b].world_to_cam(X), atol=1e-12
        )


def test_epipolar_lines_agree_with_opencv(rig):
    X = points_seen_by_all(rig, seed=4)
    for a, b in ordered_pairs(rig):
        F = rig.fundamental(a, b)
        xa, xb = rig[a].project_ideal(X), rig[b].project_ideal(X)
        ours = rig.epipolar_lines(a, b, xa)
        theirs = cv2.computeCorrespondEpilines(xa.reshape(-1, 1, 2), 1, F).reshape(-1, 3)
        np.testing.assert_allclose(ours, theirs, atol=1e-9)
        # whichImage=2 uses F^T: lines in a of points of b, same as our (b, a)
        back = cv2.computeCorrespondEpilines(xb.reshape(-1, 1, 2), 2, F).reshape(-1, 3)
        ours_back = rig.epipolar_lines(b, a, xb)
        sign = np.sign(np.sum(back * ours_back, axis=1))[:, None]
        np.testing.assert_allclose(ours_back, sign * back, atol=1e-9)


def test_cv2_find_fundamental_mat_recovers_our_F():
    rig = seed_rig()
    X = points_seen_by_all(rig, seed=5)
    xa, xb = rig["left"].project_ideal(X), rig["right"].project_ideal(X)
    F_cv, _ = cv2.findFundamentalMat(xa, xb, cv2.FM_8POINT)
    F_cv /= np.linalg.norm(F_cv)
    F = rig.fundamental("left", "right")
    sign = np.sign(np.sum(F * F_cv))
    assert np.max(np.abs(F - sign * F_cv)) < 1e-6


def test_empty_points_keep_their_shape():
    rig = seed_rig()
    assert rig.epipolar_lines("left", "right", np.empty((0, 2))).shape == (0, 3)
    assert rig.project(np.empty((0, 3))).shape == (2, 0, 2)


# ---------------------------------------------------------------------- identity by name
def twelve_cameras() -> list[Camera]:
    """cam_1..cam_12, each with its own focal length (600 + index px) and position."""
    cams = []
    for i in range(1, 13):
        angle = 2 * np.pi * i / 12
        R, t = look_at([4.0 * np.cos(angle), 4.0 * np.sin(angle), 2.5], [0.0, 0.0, 1.0])
        K = K_of(600.0 + i, 600.0 + i, 360.0, 240.0)
        cams.append(Camera(f"cam_{i}", (720, 480), K, np.zeros(5), R, t))
    return cams


def test_lookup_by_name_not_position():
    cams = twelve_cameras()
    rig = Rig(cams)
    assert rig.names == tuple(f"cam_{i}" for i in range(1, 13))
    assert rig["cam_10"] is cams[9]
    assert rig["cam_10"].K[0, 0] == 610.0
    assert rig["cam_2"].K[0, 0] == 602.0
    assert rig.index("cam_10") == 9
    assert "cam_10" in rig and "cam_13" not in rig
    with pytest.raises(KeyError, match="cam_13"):
        rig["cam_13"]


def test_duplicate_names_are_rejected():
    cams = twelve_cameras()
    with pytest.raises(ValueError, match="cam_3"):
        Rig([*cams, cams[2].replace(t_cam_from_world=np.array([0.0, 0.0, 5.0]))])


def test_subset_keeps_the_given_order():
    rig = Rig(twelve_cameras())
    order = ["cam_10", "cam_2", "cam_1", "cam_12"]
    sub = rig.subset(order)
    assert sub.names == tuple(order)
    assert [c.K[0, 0] for c in sub] == [610.0, 602.0, 601.0, 612.0]
    X = np.array([[0.1, -0.2, 1.0], [0.3, 0.2, 1.4]])
    np.testing.assert_array_equal(sub.project(X)[0], rig["cam_10"].project(X))
    np.testing.assert_array_equal(
        sub.fundamental("cam_2", "cam_10"), rig.fundamental("cam_2", "cam_10")
    )
    with pytest.raises(KeyError, match="cam_0"):
        rig.subset(["cam_1", "cam_0"])


def test_project_stacks_cameras_in_rig_order_and_replace_camera_keeps_it():
    rig = Rig(twelve_cameras())
    X = np.array([[0.0, 0.0, 1.0]])
    xy = rig.project(X)
    assert xy.shape == (12, 1, 2)
    for i, name in enumerate(rig.names):
        np.testing.assert_array_equal(xy[i], rig[name].project(X))
    moved = rig["cam_7"].replace(K=K_of(700.0, 700.0, 360.0, 240.0))
    new = rig.replace_camera(moved)
    assert new.names == rig.names
    assert new["cam_7"].K[0, 0] == 700.0 and rig["cam_7"].K[0, 0] == 607.0
