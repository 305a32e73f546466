"""Synthetic calibration boards: rendered exactly enough to calibrate against.

The images are checked with OpenCV's own detectors and calibration (corners to
a tenth of a pixel, intrinsics to 0.5 %), against an exact area integral of
the chessboard, and for the properties of the generated poses and files.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from opticap.errors import DataFileError, SceneError
from opticap.model.camera import Camera
from opticap.model.rig import Rig
from opticap.synth.boards import (
    R_WORLD_FROM_FLOOR_BOARD,
    BoardRenderSettings,
    CharucoSpec,
    ChessboardSpec,
    board_pose_in_camera,
    board_texture,
    board_truth,
    floor_board_pose,
    load_calibration_truth,
    random_board_poses,
    render_board,
    sees_board_whole,
    spec_from_dict,
    upright_board_pose,
    volume_centre,
    write_calibration_images,
)

K_TRUE = np.array([[620.0, 0.0, 361.3], [0.0, 618.5, 238.7], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.28, 0.09, 0.0012, -0.0008, 0.0])
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.001)


def lens_camera(name: str = "c1", R=None, t=None, dist=DIST_TRUE) -> Camera:
    """720 x 480, f ~ 620 px, strong barrel distortion (k1 = -0.28, k2 = 0.09)."""
    R = np.eye(3) if R is None else R
    t = np.zeros(3) if t is None else t
    return Camera(name, (720, 480), K_TRUE, dist, R, t)


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera rotation and translation of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def ring_rig(n: int = 4, radius: float = 3.5, height: float = 2.0) -> Rig:
    """Cameras on a circle, all looking at (0, 0, 1)."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        R, t = look_at([radius * np.cos(a), radius * np.sin(a), height], [0.0, 0.0, 1.0])
        cams.append(lens_camera(f"ring{i}", R, t))
    return Rig(cams)


def detect_chessboard(image: np.ndarray, spec: ChessboardSpec) -> np.ndarray | None:
    found, corners = cv2.findChessboardCorners(image, spec.inner_corners)
    if not found:
        return None
    return cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), SUBPIX).reshape(-1, 2)


@pytest.fixture(scope="module")
def chessboard_views():
    """12 rendered chessboard views (noise sigma 2) and what OpenCV detects in them."""
    cam = lens_camera()
    spec = ChessboardSpec()
    views = []
    for k, (R, t) in enumerate(random_board_poses(cam, spec, 12, seed=3)):
        image, truth = render_board(cam, spec, R, t, noise_sigma=2.0, seed=k)
        views.append((image, truth, detect_chessboard(image, spec)))
    return cam, spec, views


# ---------------------------------------------------------------------- board definitions
def test_chessboard_object_points_follow_opencv_layout():
    spec = ChessboardSpec()
    pts = spec.object_points()
    assert pts.shape == (54, 3) and spec.n_corners == 54
    assert np.array_equal(spec.ids(), np.arange(54))
    # x fastest, origin at the first inner corner, 40 mm apart, z = 0
    assert np.allclose(pts[0], 0.0) and np.allclose(pts[1], [0.04, 0, 0])
    assert np.allclose(pts[9], [0, 0.04, 0]) and np.allclose(pts[-1], [0.32, 0.20, 0])
    assert np.all(pts[:, 2] == 0)


def test_charuco_object_points_are_opencvs_by_id():
    spec = CharucoSpec()
    ours = spec.object_points()
    theirs = np.asarray(spec.board().getChessboardCorners()).reshape(-1, 3)
    assert ours.shape == (24, 3)
    assert np.array_equal(ours, theirs)
    assert np.allclose(ours[0], [0.04, 0.04, 0]) and np.allclose(ours[5], [0.08, 0.08, 0])


def test_textures_black_white_margin_and_off_sheet():
    chess = ChessboardSpec()
    # top-left square black, its neighbours white, the paper margin white, off-sheet NaN
    uv = [[-0.02, -0.02], [0.02, -0.02], [-0.02, 0.02], [-0.06, 0.1], [-0.09, 0]]
    values = board_texture(chess, uv)
    assert values[:4].tolist() == [0.0, 1.0, 1.0, 1.0] and np.isnan(values[4])
    normal, inverted = CharucoSpec(), CharucoSpec(inverted=True)
    rng = np.random.default_rng(0)
    on_squares = rng.uniform([0.0, 0.0], [0.2, 0.28], size=(500, 2))
    normal_on, inverted_on = board_texture(normal, on_squares), board_texture(inverted, on_squares)
    assert np.array_equal(inverted_on, 1.0 - normal_on)
    assert board_texture(normal, [[0.02, 0.02]])[0] == 0.0  # square (0, 0) is black in OpenCV's
    margin = [[-0.02, 0.1], [0.22, 0.1]]
    assert np.all(board_texture(normal, margin) == 1)
    assert np.all(board_texture(inverted, margin) == 1)


def test_specs_validate_and_round_trip():
    for bad in (
        lambda: ChessboardSpec((1, 6)),
        lambda: ChessboardSpec(square_m=0.0),
        lambda: CharucoSpec(marker_m=0.05),
        lambda: CharucoSpec(dictionary="DICT_NOPE"),
        lambda: CharucoSpec(squares=(11, 11), dictionary="DICT_4X4_50"),  # 60 markers
        lambda: spec_from_dict({"kind": "circles"}),
    ):
        with pytest.raises(SceneError):
            bad()
    for spec in (ChessboardSpec((7, 5), 0.03), CharucoSpec((4, 5), 0.18, 0.135, inverted=True)):
        assert spec_from_dict(spec.to_dict()) == spec


# ---------------------------------------------------------------------- exactness
def _box_integral(lo: np.ndarray, hi: np.ndarray, start: float, n: int, s: float):
    """Exact integrals over [lo, hi] of 'inside the squares' and of the square wave (+1 on even)."""

    def inside(x):
        return np.clip(x - start, 0.0, n * s)

    def wave(x):
        y = inside(x)
        return s - np.abs(np.mod(y, 2 * s) - s)

    return inside(hi) - inside(lo), wave(hi) - wave(lo)


def test_render_equals_exact_area_integral():
    """Face-on through a pinhole, every pixel must be the exact area average of the board."""
    cam = lens_camera(dist=np.zeros(5))
    spec = ChessboardSpec()
    t = np.array([-0.163, -0.117, 0.7])
    # whole grey levels for black and white, so that rounding to uint8 adds no bias
    settings = BoardRenderSettings(black=26 / 255, white=217 / 255, lighting=0.0)
    image, truth = render_board(cam, spec, np.eye(3), t, noise_sigma=0.0, settings=settings)
    fx, fy, cx, cy = 620.0, 618.5, 361.3, 238.7
    x = np.arange(720.0)
    y = np.arange(480.0)
    u_lo, u_hi = (x - 0.5 - cx) / fx * t[2] - t[0], (x + 0.5 - cx) / fx * t[2] - t[0]
    v_lo, v_hi = (y - 0.5 - cy) / fy * t[2] - t[1], (y + 0.5 - cy) / fy * t[2] - t[1]
    u0, v0, _, _ = spec.squares_extent()
    a_u, s_u = _box_integral(u_lo, u_hi, u0, 10, 0.04)
    a_v, s_v = _box_integral(v_lo, v_hi, v0, 7, 0.04)
    area = (u_hi - u_lo)[None, :] * (v_hi - v_lo)[:, None]
    black = (a_v[:, None] * a_u[None, :] + s_v[:, None] * s_u[None, :]) / 2 / area
    exact = (settings.white - (settings.white - settings.black) * black) * 255
    # compare where the pixel lies wholly on the sheet (its outer edge is point sampled)
    on_sheet = (u_lo[None, :] > u0 - 0.04) & (u_hi[None, :] < 0.36 + 0.04)
    on_sheet = on_sheet & (v_lo[:, None] > v0 - 0.04) & (v_hi[:, None] < 0.24 + 0.04)
    diff = image.astype(float)[on_sheet] - exact[on_sheet]
    assert on_sheet.sum() > 100_000
    assert abs(diff.mean()) < 0.05  # no bias, grey levels
    assert np.sqrt(np.mean(diff**2)) < 1.0
    assert np.max(np.abs(diff)) < 15  # edge pixels (of a 191 contrast): the texture filter
    # and OpenCV finds the same corners in both images, to 0.01 px
    ref = np.clip(np.rint(exact), 0, 255).astype(np.uint8)
    start = truth.xy_px.astype(np.float32).reshape(-1, 1, 2)
    ours = cv2.cornerSubPix(image, start.copy(), (5, 5), (-1, -1), SUBPIX).reshape(-1, 2)
    theirs = cv2.cornerSubPix(ref, start.copy(), (5, 5), (-1, -1), SUBPIX).reshape(-1, 2)
    shift = np.linalg.norm(ours - theirs, axis=1)
    assert np.median(shift) < 0.01 and shift.max() < 0.02  # measured 0.000 and 0.006 px


# ---------------------------------------------------------------------- OpenCV on the images
def test_chessboard_corners_within_a_tenth_of_a_pixel(chessboard_views):
    _, _, views = chessboard_views
    errors = []
    for _, truth, corners in views:
        assert corners is not None, "findChessboardCorners missed a view"
        assert truth.n_visible == 54
        # same order as the truth (rolls stay within 30 degrees of upright)
        errors.append(np.linalg.norm(corners - truth.xy_px, axis=1))
    errors = np.concatenate(errors)
    assert np.median(errors) < 0.1  # measured 0.045 px
    assert np.percentile(errors, 99) < 0.25  # measured about 0.15 px


def test_calibrate_camera_recovers_the_lens(chessboard_views):
    cam, spec, views = chessboard_views
    obj = [spec.object_points().astype(np.float32)] * len(views)
    img = [corners.astype(np.float32) for _, _, corners in views]
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, cam.size, None, None)
    assert rms < 0.2  # measured 0.053 px
    assert np.allclose([K[0, 0], K[1, 1]], [620.0, 618.5], rtol=0.005)
    assert abs(K[0, 2] - 361.3) < 2 and abs(K[1, 2] - 238.7) < 2
    assert abs(dist.ravel()[0] - DIST_TRUE[0]) < 0.02


def test_charuco_corners_found_with_their_ids():
    cam = lens_camera()
    spec = CharucoSpec()
    detector = cv2.aruco.CharucoDetector(spec.board())
    errors, found, visible = [], 0, 0
    for k, (R, t) in enumerate(random_board_poses(cam, spec, 6, seed=5)):
        image, truth = render_board(cam, spec, R, t, noise_sigma=2.0, seed=k)
        corners, ids, _, _ = detector.detectBoard(image)
        assert ids is not None
        ids = ids.ravel()
        assert np.all(truth.visible[ids])
        errors.append(np.linalg.norm(corners.reshape(-1, 2) - truth.xy_px[ids], axis=1))
        found += len(ids)
        visible += truth.n_visible
    errors = np.concatenate(errors)
    assert found == visible  # every corner, measured 144 of 144
    assert np.median(errors) < 0.15  # measured 0.05 px
    assert np.max(errors) < 0.5  # a wrong id would be a square (> 20 px) off


def test_inverted_charuco_needs_inverted_marker_detection():
    cam = lens_camera()
    spec = CharucoSpec(inverted=True)
    R, t = random_board_poses(cam, spec, 1, seed=2)[0]
    image, truth = render_board(cam, spec, R, t, noise_sigma=2.0, seed=1)
    _, ids, _, _ = cv2.aruco.CharucoDetector(spec.board()).detectBoard(image)
    assert ids is None or len(ids) < 4  # black and white really are swapped
    params = cv2.aruco.DetectorParameters()
    params.detectInvertedMarker = True
    detector = cv2.aruco.CharucoDetector(spec.board(), cv2.aruco.CharucoParameters(), params)
    corners, ids, _, _ = detector.detectBoard(image)
    assert ids is not None and len(ids) == truth.n_visible == 24
    errors = np.linalg.norm(corners.reshape(-1, 2) - truth.xy_px[ids.ravel()], axis=1)
    assert np.median(errors) < 0.15


# ---------------------------------------------------------------------- poses
def test_random_poses_fit_tilt_fill_and_cover_the_image():
    cam = lens_camera()
    spec = ChessboardSpec()
    poses = random_board_poses(cam, spec, 15, seed=11)
    assert len(poses) == 15
    tilts, fills, corners = [], [], []
    cover = np.zeros((480, 720), np.uint8)
    for R, t in poses:
        assert sees_board_whole(cam, spec, R, t, margin_px=7.9)
        tilts.append(np.degrees(np.arccos(R[2, 2])))
        truth = board_truth(cam, spec, R, t)
        assert truth.n_visible == 54
        hull = cv2.convexHull(truth.xy_px.astype(np.float32)).reshape(-1, 2)
        mask = np.zeros_like(cover)
        cv2.fillPoly(mask, [np.rint(hull).astype(np.int32)], 1)
        fills.append(mask.mean())
        cover |= mask
        corners.append(truth.xy_px)
    tilts, fills = np.array(tilts), np.array(fills)
    assert tilts.max() <= 50.0 + 1e-9 and tilts.max() > 35 and tilts.min() < 15
    # the inner-corner grid (8 x 5 of the 10 x 7 squares) covers 5 % to 60 % of the image
    assert fills.min() > 0.04 and fills.max() < 0.6 and np.ptp(fills) > 0.15
    assert cover.mean() > 0.55  # measured 0.64
    # every image corner is reached: some corner within 20 % of the width and height
    pts = np.concatenate(corners)
    for corner in ([0, 0], [719, 0], [0, 479], [719, 479]):
        reach = np.max(np.abs(pts - corner) / [720, 480], axis=1)
        assert reach.min() < 0.2
    # deterministic with the seed
    again = random_board_poses(cam, spec, 15, seed=11)
    assert all(
        np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        for a, b in zip(poses, again, strict=True)
    )
    other = random_board_poses(cam, spec, 1, seed=12)
    assert not np.allclose(poses[0][1], other[0][1])


def test_portrait_charuco_is_turned_to_the_landscape_image():
    cam = lens_camera()
    spec = CharucoSpec()  # 5 x 7 squares: taller than wide
    for R, _ in random_board_poses(cam, spec, 6, seed=1):
        board_x_in_image = R[:2, 0]
        assert abs(board_x_in_image[1]) > abs(board_x_in_image[0])  # board x runs up or down


def test_random_poses_reject_bad_arguments():
    cam = lens_camera()
    with pytest.raises(SceneError):
        random_board_poses(cam, ChessboardSpec(), 3, fill=(0.5, 0.2))
    with pytest.raises(SceneError):
        random_board_poses(cam, ChessboardSpec(), -1)
    with pytest.raises(SceneError):
        random_board_poses(cam, ChessboardSpec(), 1, margin_px=200)


# ---------------------------------------------------------------------- world boards
def test_floor_board_lies_on_the_floor_seen_whole_by_a_ring():
    rig = ring_rig()
    assert np.allclose(volume_centre(rig), [0.0, 0.0, 1.0], atol=1e-9)
    for spec in (ChessboardSpec(), CharucoSpec((4, 5), 0.2, 0.15)):
        R, t = floor_board_pose(rig, spec)
        assert np.array_equal(R, R_WORLD_FROM_FLOOR_BOARD)
        points_world = spec.object_points() @ R.T + t
        assert np.max(np.abs(points_world[:, 2])) < 1e-12  # on z = 0
        # the squares are centred on the volume centre's foot, x and y along the world's
        u0, v0, u1, v1 = spec.squares_extent()
        centre = R @ [(u0 + u1) / 2, (v0 + v1) / 2, 0] + t
        assert np.allclose(centre, 0.0, atol=1e-12)
        assert np.allclose(points_world[1] - points_world[0], [spec.square_m, 0, 0])
        for cam in rig:
            R_cb, t_cb = board_pose_in_camera(cam, R, t)
            assert sees_board_whole(cam, spec, R_cb, t_cb, margin_px=2.0)
            assert board_truth(cam, spec, R_cb, t_cb).n_visible == spec.n_corners


def test_floor_charuco_detected_by_every_ring_camera():
    rig = ring_rig()
    spec = CharucoSpec((4, 5), 0.2, 0.15)  # write_calibration_images' default floor board
    R_wb, t_wb = floor_board_pose(rig, spec)
    detector = cv2.aruco.CharucoDetector(spec.board())
    for cam in rig:
        image, truth = render_board(cam, spec, *board_pose_in_camera(cam, R_wb, t_wb), seed=4)
        corners, ids, _, _ = detector.detectBoard(image)
        assert ids is not None and len(ids) == 12, cam.name
        errors = np.linalg.norm(corners.reshape(-1, 2) - truth.xy_px[ids.ravel()], axis=1)
        assert np.median(errors) < 0.15, cam.name


def test_world_boards_raise_naming_the_camera_that_misses_them():
    rig = ring_rig()
    R, t = look_at([0.0, -3.0, 2.0], [0.0, -6.0, 2.0])  # looks away from the volume
    away = Rig([*rig.cameras, lens_camera("away", R, t)])
    with pytest.raises(SceneError, match="'away'"):
        floor_board_pose(away, ChessboardSpec(), centre_world=(0.0, 0.0))
    with pytest.raises(SceneError, match="surround"):
        upright_board_pose(rig, ChessboardSpec())
    # three cameras of the ring: the board faces the middle one, the others see it edge on
    with pytest.raises(SceneError, match=r"not seen whole: camera 'ring\d'"):
        upright_board_pose(Rig(rig.cameras[:3]), ChessboardSpec())


def test_upright_board_stands_facing_cameras_on_one_side():
    rig = Rig(ring_rig(8).cameras[:3])
    spec = ChessboardSpec()
    R, t = upright_board_pose(rig, spec)
    assert np.allclose(R[:, 1], [0, 0, -1])  # board y straight down
    assert abs(R[2, 0]) < 1e-12 and abs(R[2, 2]) < 1e-12  # x and z horizontal
    for cam in rig:
        towards_cam = cam.center_world - t
        assert towards_cam @ R[:, 2] < 0  # printed face (-z) towards every camera
        assert sees_board_whole(cam, spec, *board_pose_in_camera(cam, R, t))
    points_world = spec.object_points() @ R.T + t
    assert points_world[:, 2].min() > 0  # above the floor


# ---------------------------------------------------------------------- rendering details
def test_same_seed_same_bytes_and_noise_as_asked():
    cam = lens_camera()
    spec = CharucoSpec()
    R, t = random_board_poses(cam, spec, 1, seed=9)[0]
    a, _ = render_board(cam, spec, R, t, noise_sigma=2.0, seed=7)
    b, _ = render_board(cam, spec, R, t, noise_sigma=2.0, seed=7)
    assert cv2.imencode(".png", a)[1].tobytes() == cv2.imencode(".png", b)[1].tobytes()
    settings = BoardRenderSettings(lighting=0.0, background=(0.5, 0.5))
    c, _ = render_board(cam, spec, R, t, noise_sigma=2.0, seed=8, settings=settings)
    d, _ = render_board(cam, spec, R, t, noise_sigma=2.0, seed=8 + 1000, settings=settings)
    # same scene (no lighting direction), other noise: difference of two N(0, 2) fields
    flat = np.abs(cv2.Laplacian(c, cv2.CV_32F)) < 20
    spread = np.std(c.astype(float)[flat] - d.astype(float)[flat])
    assert abs(spread - 2.0 * np.sqrt(2)) < 0.3


def test_back_of_the_board_shows_background_only():
    cam = lens_camera()
    spec = ChessboardSpec()
    R, t = random_board_poses(cam, spec, 1, seed=0)[0]
    flip = np.diag([1.0, -1.0, -1.0])  # the same sheet turned over about its x axis
    image, truth = render_board(cam, spec, R @ flip, t, noise_sigma=0.0)
    assert truth.n_visible == 0
    assert image.min() > 0.35 * 255 * 0.9  # no printed black anywhere


def test_board_partly_behind_the_camera_and_partly_outside():
    cam = lens_camera()
    spec = ChessboardSpec((9, 6), 0.1)
    # tilted 60 degrees about x, its first rows behind the camera, its face towards it
    tilt = cv2.Rodrigues(np.array([np.radians(60), 0.0, 0.0]))[0]
    t = np.array([-0.4, -0.3, -0.1])
    image, truth = render_board(cam, spec, tilt, t, noise_sigma=0.0)
    points_cam = spec.object_points() @ tilt.T + t
    behind = points_cam[:, 2] <= 0
    assert behind.any() and not behind.all()
    assert np.all(np.isnan(truth.xy_px[behind]))
    assert not truth.visible[behind].any()
    inside = cam.in_image(truth.xy_px) & ~behind
    assert np.array_equal(truth.visible, inside)
    assert truth.visible.any() and not truth.visible[~behind].all()
    # the visible corners are corners in the image: dark and bright around each
    for x, y in truth.xy_px[truth.visible]:
        if 3 < x < 716 and 3 < y < 476:
            patch = image[int(y) - 2 : int(y) + 3, int(x) - 2 : int(x) + 3]
            assert patch.min() < 60 and patch.max() > 180


def test_color_output_and_blur():
    cam = lens_camera()
    spec = ChessboardSpec()
    R, t = random_board_poses(cam, spec, 1, seed=4)[0]
    settings = BoardRenderSettings(color=True, blur_sigma_px=1.0)
    image, truth = render_board(cam, spec, R, t, noise_sigma=1.0, seed=3, settings=settings)
    assert image.shape == (480, 720, 3) and image.dtype == np.uint8
    assert np.std(image[..., 0].astype(float) - image[..., 2]) < 2.0
    corners = detect_chessboard(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), spec)
    assert corners is not None
    assert np.median(np.linalg.norm(corners - truth.xy_px, axis=1)) < 0.1


def test_render_rejects_bad_input():
    cam = lens_camera()
    with pytest.raises(SceneError):
        render_board(cam, ChessboardSpec(), np.ones((3, 3)), np.zeros(3))
    with pytest.raises(SceneError):
        render_board(cam, ChessboardSpec(), np.eye(3), np.array([0, 0, 1.0]), noise_sigma=-1)
    with pytest.raises(SceneError):
        BoardRenderSettings(black=0.9, white=0.5)


def test_render_speed():
    """Well under 0.2 s a view (CPU time of all threads, so that a busy machine does not count)."""
    cam = lens_camera()
    spec = ChessboardSpec()
    poses = random_board_poses(cam, spec, 4, seed=2)
    render_board(cam, spec, *poses[0])  # the camera's sub-pixel rays, once
    times = []
    for R, t in poses:
        start = time.process_time()
        render_board(cam, spec, R, t)
        times.append(time.process_time() - start)
    assert min(times) < 0.2  # measured 45-120 ms (wall clock 40-70 ms on 2 idle cores)


# ---------------------------------------------------------------------- files
def test_write_calibration_images_layout_truth_and_determinism(tmp_path: Path):
    rig = Rig(ring_rig().cameras[:2])
    calls = []
    out = write_calibration_images(
        tmp_path / "a", rig, n_views=1, seed=5, progress=lambda stage, d, n: calls.append((d, n))
    )
    names = rig.names
    expected = {
        f"intrinsics/{c}/{kind}_{k:03d}.png"
        for c in names
        for kind in ("chessboard", "charuco")
        for k in range(1)
    } | {f"world/{c}.png" for c in names}
    written = {p.relative_to(out.folder).as_posix() for p in out.folder.rglob("*.png")}
    assert written == expected
    assert not [p for p in out.folder.rglob(".*")]  # no temporary files left
    assert calls[-1] == (6, 6)
    assert out.truth_npz.is_file() and out.truth_toml.is_file() and out.rig_toml.is_file()

    specs, arrays, meta = load_calibration_truth(out.folder)
    assert specs["chessboard"] == ChessboardSpec() and specs["world"].kind == "charuco"
    assert meta["seed"] == 5 and arrays["camera_names"].tolist() == list(names)
    assert arrays["chessboard_xy_px"].shape == (2, 54, 2)
    assert arrays["charuco_visible"].shape == (2, 24)
    assert arrays["world_camera"].tolist() == list(names)
    assert np.max(np.abs(arrays["world_points_world"][:, 2])) < 1e-12
    # the truth belongs to the image written under its file name
    row = 1
    cam = rig[str(arrays["chessboard_camera"][row])]
    image = cv2.imread(str(out.folder / str(arrays["chessboard_file"][row])), cv2.IMREAD_GRAYSCALE)
    corners = detect_chessboard(image, specs["chessboard"])
    assert corners is not None and image.shape == (cam.height, cam.width)
    assert np.median(np.linalg.norm(corners - arrays["chessboard_xy_px"][row], axis=1)) < 0.1
    R_cb, t_cb = board_pose_in_camera(
        cam, arrays["world_R_world_from_board"], arrays["world_t_world_from_board"]
    )
    i = int(np.flatnonzero(arrays["world_camera"] == cam.name)[0])
    assert np.allclose(arrays["world_R_cam_from_board"][i], R_cb)
    assert np.allclose(arrays["world_t_cam_from_board"][i], t_cb)

    # same seed, same bytes; seeds derive from camera names, so one camera is enough
    # (its floor board pose is not the same: the volume centre depends on the rig)
    again = write_calibration_images(tmp_path / "b", rig.subset([names[1]]), n_views=1, seed=5)
    for rel in sorted(again.files["chessboard"] + again.files["charuco"]):
        assert (out.folder / rel).read_bytes() == (again.folder / rel).read_bytes(), rel


def test_load_calibration_truth_missing_folder(tmp_path: Path):
    with pytest.raises(DataFileError, match=r"truth\.npz"):
        load_calibration_truth(tmp_path / "nothing")
