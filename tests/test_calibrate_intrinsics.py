"""Intrinsic calibration: OpenCV's published result, rendered cameras with known truth, errors.

Numbers measured when these tests were written (OpenCV 5.1): OpenCV's left
images RMS 0.19624 px (published 0.19633), K within 0.05 px of the published
matrix; stereo baseline 3.328 squares; rendered 720x480 and 1280x1024 cameras
focal within 0.1 %, principal point within 0.5 px.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from opticap.calibrate.detect import BoardDetection, FolderDetections, detect_board, detect_folder
from opticap.calibrate.errors import CalibrationError
from opticap.calibrate.intrinsics import (
    IntrinsicsResult,
    calibrate_intrinsics,
    stereo_extrinsics,
    write_coverage_png,
)
from opticap.model.camera import Camera
from opticap.synth.boards import (
    CharucoSpec,
    ChessboardSpec,
    random_board_poses,
    render_board,
    write_calibration_images,
)
from opticap.synth.rigs import preset_rig

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
STEREO = SHARED / "chessboard-opencv-stereo"
CALISCOPE = SHARED / "charuco-4cam-caliscope"
CHESS = ChessboardSpec((9, 6), 0.04)

_CACHE: dict[str, tuple[Camera, list[BoardDetection]]] = {}


def _need(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"real data not here: {path}")


def _rendered(
    key: str, camera: Camera, spec: ChessboardSpec | CharucoSpec, n: int, seed: int
) -> tuple[Camera, list[BoardDetection]]:
    """Detections of ``n`` rendered views (cached per key: rendering is the slow part)."""
    if key not in _CACHE:
        detections = []
        for k, (R, t) in enumerate(random_board_poses(camera, spec, n=n, seed=seed)):
            image, _ = render_board(camera, spec, R, t, seed=100 * seed + k)
            found = detect_board(image, spec, f"{key}_{k:03d}.png")
            assert found is not None, f"{key} view {k}"
            detections.append(found)
        _CACHE[key] = (camera, detections)
    return _CACHE[key]


def _first_camera(preset: str) -> Camera:
    return preset_rig(preset).cameras[0]


def _check_truth(result: IntrinsicsResult, camera: Camera) -> None:
    K, K_true = result.K, camera.K
    assert abs(K[0, 0] / K_true[0, 0] - 1) < 0.002  # focal within 0.2 %
    assert abs(K[1, 1] / K_true[1, 1] - 1) < 0.002
    assert np.abs(K[:2, 2] - K_true[:2, 2]).max() < 1.0  # principal point within 1 px


# ---------------------------------------------------------------------- real: OpenCV's set
def _stereo_side(side: str) -> FolderDetections:
    files = sorted(STEREO.glob(f"{side}*.jpg"))
    # The default settings are OpenCV's published procedure: findChessboardCorners,
    # cornerSubPix window (5, 5), (EPS + COUNT, 30, 0.1); square 1; flags 0.
    return detect_folder(files, ChessboardSpec((9, 6), 1.0), camera=side)


def test_opencv_published_left_calibration() -> None:
    _need(STEREO)
    result = calibrate_intrinsics(_stereo_side("left"))
    assert result.camera_name == "left" and len(result.sources) == 13 and result.dropped == ()
    assert abs(result.rms_px - 0.196334638) < 0.01
    published = np.array([[532.80992, 0, 342.49522], [0, 532.93346, 233.88793], [0, 0, 1]])
    assert np.abs(result.K - published).sum() < 10
    assert np.abs(result.K - published).sum() < 0.2  # measured 0.05
    dist = [-0.281325576, 0.0291130406, 0.00121234330, -0.000140825372, 0.154865844]
    assert np.abs(result.dist - dist).sum() < 0.02
    # Standard deviations from calibrateCameraExtended: about half a pixel.
    assert 0.1 < result.std["fx"] < 2.0 and 0.1 < result.std["cx"] < 2.0
    assert set(result.std) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}
    assert result.view_rms_px.shape == (13,) and result.view_rms_px.max() < 0.3
    # The board stays in the middle of OpenCV's images: no corner cell is covered.
    assert 0.4 < result.coverage.fraction < 0.8 and not result.coverage.corners.any()


def test_opencv_stereo_baseline() -> None:
    _need(STEREO)
    left, right = _stereo_side("left"), _stereo_side("right")
    by_name = {Path(d.source).name.replace("right", ""): d for d in right.detections}
    pairs = [(d, by_name[Path(d.source).name.replace("left", "")]) for d in left.detections]
    result = stereo_extrinsics(pairs, calibrate_intrinsics(left), calibrate_intrinsics(right))
    assert len(result.pairs) == 13
    assert abs(result.baseline_m / 3.33 - 1) < 0.01  # squares
    assert result.rms_px < 0.25  # measured 0.2175
    angle = math.degrees(math.acos((np.trace(result.R_second_from_first) - 1) / 2))
    assert angle < 0.5


def test_caliscope_chessboard_too_few_views_names_camera_and_files() -> None:
    folder = CALISCOPE / "chessboard_intrinsic"
    _need(folder)
    files = sorted(folder.glob("cam_0_*.jpg"))
    found = detect_folder(files, ChessboardSpec((9, 6), 0.04), camera="cam_0")
    assert len(found.detections) == 4
    with pytest.raises(CalibrationError) as info:
        calibrate_intrinsics(found)
    message = str(info.value)
    assert "cam_0" in message and "4 usable views" in message and "6 needed" in message
    assert "cam_0_frame_100.jpg" in message and "no board in" in message
    assert "cam_0_frame_000.jpg" in message


# ---------------------------------------------------------------------- rendered truth
@pytest.mark.parametrize("preset", ["seed-2cam", "ring-4-hd"])
def test_rendered_chessboard_recovers_the_truth(preset: str) -> None:
    camera, detections = _rendered(preset, _first_camera(preset), CHESS, 10, 1)
    result = calibrate_intrinsics(detections, camera=camera.name)
    _check_truth(result, camera)
    assert abs(result.dist[0] - camera.dist[0]) < 0.01  # k1
    assert result.rms_px < 0.15 and result.dropped == ()
    # random_board_poses reaches into the image corners: every cell of a 4 x 4
    # grid holds corners (a 10 x 10 grid's corner cells are mostly paper margin).
    assert result.coverage.fraction > 0.75
    coarse = calibrate_intrinsics(detections, coverage_grid=4).coverage
    assert coarse.corners.all() and coarse.fraction == 1.0
    to_camera = result.to_camera()
    assert to_camera.size == camera.size and to_camera.model == "opencv"


def test_k1k2_model_keeps_tangential_and_k3_zero() -> None:
    camera, detections = _rendered("seed-2cam", _first_camera("seed-2cam"), CHESS, 10, 1)
    result = calibrate_intrinsics(detections, model="k1k2")
    _check_truth(result, camera)
    assert np.all(result.dist[2:] == 0) and set(result.std) == {"fx", "fy", "cx", "cy", "k1", "k2"}
    # The seed's lenses are k1, k2 only: the fit finds them.
    assert abs(result.dist[0] - camera.dist[0]) < 0.005
    assert abs(result.dist[1] - camera.dist[1]) < 0.02


def test_fisheye_model_on_a_rendered_fisheye_camera() -> None:
    camera = Camera(
        "fish",
        (480, 360),
        np.array([[210.0, 0, 242.0], [0, 210.0, 176.0], [0, 0, 1]]),
        np.array([0.03, 0.004, -0.002, 0.0005]),
        model="fisheye",
    )
    _, detections = _rendered("fisheye", camera, CHESS, 8, 2)
    result = calibrate_intrinsics(detections, model="fisheye")
    _check_truth(result, camera)
    assert result.dist.shape == (4,) and abs(result.dist[0] - camera.dist[0]) < 0.005
    assert result.rms_px < 0.25  # small squares in a 480x360 image
    # Standard deviations from the fisheye Jacobian: small, finite, positive.
    assert all(0 < result.std[n] < 1.0 for n in ("fx", "fy", "cx", "cy"))
    assert result.to_camera().model == "fisheye"
    # Known fisheye intrinsics reused: poses from the undistorted corners.
    reused = calibrate_intrinsics(detections[:2], model="fisheye", fixed=camera)
    # The true lens explains these two views about as well as the fitted one
    # (their corners, small near the image corners, carry ~0.3 px of detection error).
    assert reused.fixed and reused.rms_px < 0.4
    assert np.abs(reused.view_rms_px - result.view_rms_px[:2]).max() < 0.1


def test_charuco_partial_inverted_views_calibrate() -> None:
    camera = Camera(
        "cam",
        (720, 480),
        np.array([[700.0, 0, 356.0], [0, 700.0, 243.0], [0, 0, 1]]),
        np.array([-0.2, 0.08, 0, 0, 0]),
    )
    spec = CharucoSpec((5, 7), 0.04, 0.03, "DICT_4X4_50", inverted=True)
    _, detections = _rendered("charuco", camera, spec, 10, 3)
    # Keep only the corners of the left half of the image in three views:
    # ChArUco views may be partial and still count.
    cut = []
    for k, d in enumerate(detections):
        keep = d.xy_px[:, 0] < 360 if k < 3 else np.ones(d.n_corners, bool)
        cut.append(
            BoardDetection(
                d.ids[keep],
                d.xy_px[keep],
                d.object_points[keep],
                d.image_size,
                d.source,
                d.board,
                d.orientation,
            )
        )
    result = calibrate_intrinsics(cut, model="k1k2")
    assert len(result.sources) + len([v for v in result.dropped if "corners" in v.reason]) == 10
    assert abs(result.K[0, 0] / 700 - 1) < 0.003 and np.abs(result.K[:2, 2] - [356, 243]).max() < 1


def test_outlier_view_is_dropped_and_the_fit_redone() -> None:
    _, detections = _rendered("seed-2cam", _first_camera("seed-2cam"), CHESS, 10, 1)
    clean = calibrate_intrinsics(detections)
    rng = np.random.default_rng(0)
    bad = detections[4]
    noisy = BoardDetection(
        bad.ids,
        bad.xy_px + rng.normal(0, 2.0, bad.xy_px.shape),
        bad.object_points,
        bad.image_size,
        bad.source,
        bad.board,
        bad.orientation,
    )
    result = calibrate_intrinsics([*detections[:4], noisy, *detections[5:]])
    assert [v.source for v in result.dropped] == [bad.source]
    assert result.dropped[0].rms_px > 1.0 and "median" in result.dropped[0].reason
    assert bad.source not in result.sources
    np.testing.assert_allclose(result.K, calibrate_intrinsics(detections[:4] + detections[5:]).K)
    assert clean.dropped == ()
    # An absolute limit drops views too.
    strict = calibrate_intrinsics(detections, max_view_rms_px=float(np.sort(clean.view_rms_px)[-2]))
    assert len(strict.dropped) >= 1 and "max_view_rms_px" in strict.dropped[0].reason


def test_fixed_intrinsics_are_reused() -> None:
    camera, detections = _rendered("seed-2cam", _first_camera("seed-2cam"), CHESS, 10, 1)
    result = calibrate_intrinsics(detections[:3], fixed=camera)
    assert result.fixed and np.array_equal(result.K, camera.K)
    assert all(v == 0 for v in result.std.values())
    assert result.rms_px < 0.15 and result.rvecs.shape == (3, 3)


def test_deterministic_and_seeded_subset() -> None:
    _, detections = _rendered("seed-2cam", _first_camera("seed-2cam"), CHESS, 10, 1)
    a = calibrate_intrinsics(detections, max_views=8, seed=3)
    b = calibrate_intrinsics(detections, max_views=8, seed=3)
    assert a.sources == b.sources and len(a.sources) == 8
    assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
    assert np.array_equal(a.view_rms_px, b.view_rms_px)


def test_errors_name_the_files() -> None:
    _, detections = _rendered("seed-2cam", _first_camera("seed-2cam"), CHESS, 10, 1)
    d = detections[2]
    other = BoardDetection(
        d.ids, d.xy_px, d.object_points, (800, 600), "odd.png", d.board, d.orientation
    )
    with pytest.raises(CalibrationError, match=r"different sizes.*800x600 in odd\.png"):
        calibrate_intrinsics([*detections, other], camera="c1")
    with pytest.raises(CalibrationError, match=r"camera 'c1': no board found in any image"):
        calibrate_intrinsics(FolderDetections([], ["a.png", "b.png"], "c1"))
    with pytest.raises(CalibrationError, match=r"a\.png, b\.png"):
        calibrate_intrinsics(FolderDetections([], ["a.png", "b.png"], "c1"))
    with pytest.raises(CalibrationError, match="unknown model"):
        calibrate_intrinsics(detections, model="pinhole")  # type: ignore[arg-type]


def test_coverage_png_and_metadata(tmp_path: Path) -> None:
    _, detections = _rendered("seed-2cam", _first_camera("seed-2cam"), CHESS, 10, 1)
    result = calibrate_intrinsics(detections, camera="c1")
    path = write_coverage_png(result, tmp_path / "c1_coverage.png")
    picture = cv2.imread(str(path))
    assert picture is not None and picture.shape[1] == min(800, result.image_size[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c1_coverage.png"]
    assert result.coverage.counts.sum() == len(result.corners_px) == 10 * CHESS.n_corners
    meta = result.to_metadata()
    assert meta["views_used"] == 10 and meta["model"] == "opencv5"
    assert meta["corner_cells_covered"] == int(result.coverage.corners.sum())
    assert math.isclose(meta["rms_px"], result.rms_px)


def test_caliscope_intrinsics_reused_on_the_real_charuco_video() -> None:
    root = CALISCOPE / "post_optimization"
    video = root / "calibration" / "extrinsic" / "cam_1.mp4"
    _need(video)
    with open(root / "camera_array.toml", "rb") as f:
        theirs = tomllib.load(f)["cameras"]["1"]
    known = Camera(
        "cam_1", tuple(theirs["size"]), np.array(theirs["matrix"]), np.array(theirs["distortions"])
    )
    spec = CharucoSpec((4, 5), 0.054, 0.054 * 0.75, "DICT_4X4_1000", inverted=True)
    found = detect_folder(video, spec, camera="cam_1", step=4)
    reused = calibrate_intrinsics(found, fixed=known)
    # caliscope's intrinsics explain our corners to a fraction of a pixel.
    assert reused.fixed and reused.rms_px < 0.6
    # A fit on these views alone: the board covers a fifth of the image, so the
    # standard deviations say the focal length is known to about 2 %.
    fitted = calibrate_intrinsics(found, model="k1k2")
    assert fitted.coverage.fraction < 0.3 and fitted.rms_px < reused.rms_px
    assert abs(fitted.K[0, 0] / known.K[0, 0] - 1) < 4 * fitted.std["fx"] / known.K[0, 0] + 0.01


def test_written_calibration_images_of_a_rig(tmp_path: Path) -> None:
    rig = preset_rig("seed-2cam")
    # 12 views: with 7, a ChArUco board's principal point is only good to about
    # 1.4 px (its standard deviation says 0.9 px).
    written = write_calibration_images(tmp_path, rig, n_views=12, seed=5)
    for camera in rig:
        folder = written.folder / "intrinsics" / camera.name
        for kind, spec in (("chessboard", ChessboardSpec()), ("charuco", CharucoSpec())):
            found = detect_folder(sorted(folder.glob(f"{kind}_*.png")), spec, camera=camera.name)
            assert len(found.detections) == 12 and found.no_board == []
            result = calibrate_intrinsics(found, model="k1k2")
            assert result.camera_name == camera.name and len(result.sources) >= 10
            _check_truth(result, camera)
            # The errors agree with the reported standard deviations.
            for i, name in enumerate(("cx", "cy")):
                assert abs(result.K[i, 2] - camera.K[i, 2]) < 3 * result.std[name] + 0.1


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["seed-2cam", "ring-4", "ring-8"])
def test_every_camera_of_2_4_8_camera_rigs(preset: str) -> None:
    """The acceptance figures for every camera of rendered 2-, 4- and 8-camera rigs."""
    for i, camera in enumerate(preset_rig(preset, seed=11)):
        _, detections = _rendered(f"all-{preset}-{camera.name}", camera, CHESS, 10, 20 + i)
        _check_truth(calibrate_intrinsics(detections, camera=camera.name), camera)
