"""Board detection: chessboard ids follow the physical board, ChArUco partial and inverted views.

Rendered boards are compared with their truth corner by corner (by id); the
real images are OpenCV's stereo sample set and caliscope's four webcams.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pytest

from opticap.calibrate.detect import (
    BoardDetection,
    DetectionSettings,
    FolderDetections,
    _orient_chessboard,
    detect_board,
    detect_folder,
    list_images,
)
from opticap.calibrate.errors import CalibrationError
from opticap.model.camera import Camera
from opticap.model.geometry import rotation_from_rodrigues
from opticap.synth.boards import CharucoSpec, ChessboardSpec, random_board_poses, render_board

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
STEREO = SHARED / "chessboard-opencv-stereo"
CALISCOPE = SHARED / "charuco-4cam-caliscope"
EXTRINSIC = CALISCOPE / "post_optimization" / "calibration" / "extrinsic"

CAMERA = Camera(
    "cam",
    (720, 480),
    np.array([[700.0, 0, 356.0], [0, 700.0, 243.0], [0, 0, 1]]),
    np.array([-0.2, 0.08, 0, 0, 0]),
)
CHESS = ChessboardSpec((9, 6), 0.04)


def _need(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"real data not here: {path}")


def _half_turn(
    spec: ChessboardSpec | CharucoSpec, R: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The same board placement turned by 180 degrees about its normal, through its centre."""
    u0, v0, u1, v1 = spec.squares_extent()
    c = np.array([(u0 + u1) / 2, (v0 + v1) / 2, 0.0])
    Rz = rotation_from_rodrigues([0.0, 0.0, np.pi])
    # x_cam = R (Rz (x - c) + c) + t
    return R @ Rz, R @ (c - Rz @ c) + t


def _corner_errors(det: BoardDetection, truth_xy: np.ndarray) -> np.ndarray:
    return np.linalg.norm(det.xy_px - truth_xy[det.ids], axis=1)


@pytest.mark.parametrize("method", ["classic", "sb"])
def test_chessboard_half_turn_ids_follow_the_board(method: Literal["classic", "sb"]) -> None:
    settings = DetectionSettings(chessboard_method=method)
    R, t = random_board_poses(CAMERA, CHESS, n=1, seed=4, max_tilt_deg=25)[0]
    orientations = []
    for pose in ((R, t), _half_turn(CHESS, R, t)):
        image, truth = render_board(CAMERA, CHESS, pose[0], pose[1], seed=1)
        det = detect_board(image, CHESS, "view", settings)
        assert det is not None
        assert det.orientation in ("colour", "colour-flipped")
        orientations.append(det.orientation)
        # Every id lands on its own physical corner: a wrong half turn would be
        # off by the size of the board (hundreds of pixels).
        assert _corner_errors(det, truth.xy_px).max() < 0.25
        np.testing.assert_allclose(det.object_points, CHESS.object_points())
    # OpenCV's findChessboardCorners already puts the origin on the black
    # corner square; findChessboardCornersSB starts at the other end, so its
    # grid is reversed here (the correction does real work).
    expected = "colour" if method == "classic" else "colour-flipped"
    assert orientations == [expected, expected]


def test_reversed_or_mirrored_grids_are_repaired() -> None:
    R, t = random_board_poses(CAMERA, CHESS, n=1, seed=4, max_tilt_deg=25)[0]
    image, truth = render_board(CAMERA, CHESS, R, t, seed=1)
    grid = truth.xy_px.reshape(6, 9, 2)
    cases = {
        "as is": grid,
        "half turn": grid[::-1, ::-1],
        "mirrored rows": grid[:, ::-1],
        "mirrored columns": grid[::-1, :],
    }
    for name, corners in cases.items():
        xy, orientation = _orient_chessboard(image, corners.reshape(-1, 2), CHESS)
        assert np.abs(xy - truth.xy_px).max() < 1e-9, name
        expected = "colour" if name in ("as is", "mirrored rows") else "colour-flipped"
        assert orientation == expected, name


def test_symmetric_chessboard_is_reported_ambiguous() -> None:
    spec = ChessboardSpec((8, 6), 0.04)  # 9 x 7 squares: the same after a half turn
    R, t = random_board_poses(CAMERA, spec, n=1, seed=2, max_tilt_deg=20)[0]
    image, _ = render_board(CAMERA, spec, R, t, seed=0)
    det = detect_board(image, spec)
    assert det is not None and det.orientation == "ambiguous"


def test_no_board_gives_none_and_grey_or_bgr_alike() -> None:
    blank = np.full((240, 320), 128, np.uint8)
    assert detect_board(blank, CHESS) is None
    assert detect_board(np.dstack([blank] * 3), CHESS) is None
    assert detect_board(blank, CharucoSpec()) is None
    with pytest.raises(CalibrationError, match="uint8"):
        detect_board(blank.astype(np.float32), CHESS)


def test_charuco_partial_and_inverted_views() -> None:
    spec = CharucoSpec((5, 7), 0.04, 0.03, "DICT_4X4_50", inverted=True)
    R, t = random_board_poses(CAMERA, spec, n=1, seed=5, max_tilt_deg=20)[0]
    image, truth = render_board(CAMERA, spec, R, t, seed=2)
    whole = detect_board(image, spec)
    assert whole is not None and whole.orientation == "ids"
    assert whole.n_corners == spec.n_corners
    assert _corner_errors(whole, truth.xy_px).max() < 0.3
    # Slide the board sideways until its centre is on the right image border.
    u0, v0, u1, v1 = spec.squares_extent()
    centre_cam = R @ np.array([(u0 + u1) / 2, (v0 + v1) / 2, 0.0]) + t
    x_edge = (719.0 - 356.0) / 700.0 * centre_cam[2]
    t_partial = t + np.array([x_edge - centre_cam[0], 0.0, 0.0])
    image, truth = render_board(CAMERA, spec, R, t_partial, seed=3)
    part = detect_board(image, spec)
    assert part is not None
    assert 4 <= part.n_corners < spec.n_corners
    assert np.all(np.diff(part.ids) > 0)
    assert np.all(truth.visible[part.ids])
    assert _corner_errors(part, truth.xy_px).max() < 0.3
    np.testing.assert_allclose(part.object_points, spec.object_points()[part.ids])
    # A half-turned ChArUco board keeps its ids on the physical corners.
    image, truth = render_board(CAMERA, spec, *_half_turn(spec, R, t), seed=4)
    turned = detect_board(image, spec)
    assert turned is not None and turned.n_corners == spec.n_corners
    assert _corner_errors(turned, truth.xy_px).max() < 0.3
    # Without detectInvertedMarker the inverted board is not found.
    plain = CharucoSpec((5, 7), 0.04, 0.03, "DICT_4X4_50", inverted=False)
    assert detect_board(image, plain) is None


def test_square_count_mistake_is_explained(tmp_path: Path) -> None:
    R, t = random_board_poses(CAMERA, CHESS, n=1, seed=6, max_tilt_deg=20)[0]
    image, _ = render_board(CAMERA, CHESS, R, t, seed=0)
    cv2.imwrite(str(tmp_path / "board_1.png"), image)
    cv2.imwrite(str(tmp_path / "empty_2.png"), np.full((480, 720), 90, np.uint8))
    squares = ChessboardSpec((10, 7), 0.04)  # the squares, not the inner corners
    with pytest.raises(CalibrationError) as info:
        detect_folder(tmp_path, squares, camera="cam_3")
    message = str(info.value)
    assert "cam_3" in message and "10x7" in message and "9x6" in message
    assert "board_1.png" in message and "inner corners" in message
    # The right count finds it, and the empty image is reported, not an error.
    found = detect_folder(tmp_path, CHESS, camera="cam_3")
    assert [Path(d.source).name for d in found.detections] == ["board_1.png"]
    assert [Path(s).name for s in found.no_board] == ["empty_2.png"]


def test_list_images_natural_order(tmp_path: Path) -> None:
    for name in ("f_10.png", "f_2.png", "f_1.jpg", ".hidden.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in list_images(tmp_path)] == ["f_1.jpg", "f_2.png", "f_10.png"]


def test_detection_is_deterministic() -> None:
    R, t = random_board_poses(CAMERA, CHESS, n=1, seed=8)[0]
    image, _ = render_board(CAMERA, CHESS, R, t, seed=0)
    a, b = detect_board(image, CHESS), detect_board(image, CHESS)
    assert a is not None and b is not None
    assert np.array_equal(a.xy_px, b.xy_px) and np.array_equal(a.ids, b.ids)


# ---------------------------------------------------------------------- real images
def test_opencv_stereo_left_images() -> None:
    _need(STEREO)
    files = sorted(STEREO.glob("left*.jpg"))
    found = detect_folder(files, ChessboardSpec((9, 6), 1.0), camera="left")
    assert len(found.detections) == 13 and found.no_board == []
    for det in found.detections:
        assert det.image_size == (640, 480)
        assert det.xy_px.shape == (54, 2) and det.orientation in ("colour", "colour-flipped")


def test_caliscope_chessboard_frames_report_the_empty_one() -> None:
    folder = CALISCOPE / "chessboard_intrinsic"
    _need(folder)
    found = detect_folder(folder, ChessboardSpec((9, 6), 0.04))
    assert isinstance(found, FolderDetections)
    assert [Path(s).name for s in found.no_board] == ["cam_0_frame_000.jpg"]
    assert len(found.detections) == 7
    assert all(d.image_size == (1280, 720) for d in found.detections)


def test_caliscope_charuco_video_matches_caliscope_corners() -> None:
    video = EXTRINSIC / "cam_0.mp4"
    _need(video)
    # caliscope's charuco.toml: 4 x 5, DICT_4X4_1000, square 5.4 cm, aruco_scale 0.75, inverted
    spec = CharucoSpec((4, 5), 0.054, 0.054 * 0.75, "DICT_4X4_1000", inverted=True)
    found = detect_folder(video, spec, step=14)
    assert len(found.detections) == 5 and found.no_board == []
    theirs: dict[tuple[int, int], tuple[float, float]] = {}
    with open(EXTRINSIC / "CHARUCO" / "xy_CHARUCO.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row["cam_id"] == "0":
                key = (int(row["sync_index"]), int(row["keypoint_id"]))
                theirs[key] = (float(row["img_loc_x"]), float(row["img_loc_y"]))
    errors = []
    for det in found.detections:
        frame = int(det.source.rsplit("#", 1)[1])
        for corner, xy in zip(det.ids, det.xy_px, strict=True):
            key = (frame + 35, int(corner))  # timestamps.csv: sync index = frame + 35
            if key in theirs:
                errors.append(np.hypot(*(xy - np.array(theirs[key]))))
    assert len(errors) >= 50
    # The same ids at the same places (caliscope refines differently: < 1 px).
    assert float(np.median(errors)) < 0.5 and float(np.max(errors)) < 1.5
