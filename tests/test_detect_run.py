"""Whole takes through the detectors on both cores; bad files; preview and suggest."""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.detect.bright import BrightDetector, BrightSettings
from opticap.detect.colour import ColourDetector, ColourSettings
from opticap.detect.run import detect_take, missing_frames, preview, read_frame, suggest_thresholds
from opticap.errors import FrameSourceError, OpticapError
from opticap.io.frames import ImageFolderSource, SyncedTake, VideoSource
from opticap.io.rigfile import load_rig
from opticap.model.blobs import Blobs
from opticap.synth.scene import scene_from_dict
from opticap.synth.take import write_take

COLUMNS = ("frame", "camera", "x", "y", "xu", "yu", "area", "count", "flags")


@pytest.fixture(scope="module")
def colour_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("colour") / "take"
    scene = scene_from_dict(
        {
            "seed": 2,
            "rig": {"preset": "seed-2cam"},
            "motion": {"source": "random", "duration_s": 0.2, "n_markers": 5},
            "render": {"noise_sigma": 2.0, "distractors": 3},
        }
    )
    write_take(scene, folder, workers=1)
    return folder


@pytest.fixture(scope="module")
def ir_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("ir") / "take"
    scene = scene_from_dict(
        {
            "seed": 4,
            "rig": {"preset": "seed-2cam"},
            "motion": {"source": "random", "duration_s": 0.2, "n_markers": 6},
            "markers": {"diameter_mm": 25.0},
            "render": {"mode": "ir", "noise_sigma": 1.0, "distractors": 3},
        }
    )
    write_take(scene, folder, workers=1)
    return folder


def _truth(take: Path) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    image = np.load(take / "truth" / "image_truth.npz")
    return image["xy_px"], image["visible_fraction"] >= 0.5


def _same(a: Blobs, b: Blobs) -> bool:
    return a.camera_names == b.camera_names and all(
        np.array_equal(getattr(a, c), getattr(b, c), equal_nan=True) for c in COLUMNS
    )


def test_colour_take_on_two_cores_matches_truth_and_one_core(colour_take: Path) -> None:
    detectors = {"right": ColourSettings(), "left": ColourSettings()}
    rig = load_rig(colour_take / "rig.toml")
    calls: list[tuple[str, int, int]] = []
    two = detect_take(
        colour_take / "videos",
        detectors,
        rig=rig,
        workers=2,
        progress=lambda stage, done, total: calls.append((stage, done, total)),
    )
    one = detect_take(colour_take / "videos", detectors, rig=rig, workers=1)
    assert _same(one, two)
    assert two.camera_names == ("left", "right")  # take (natural) order, not the mapping's
    assert calls[0] == ("detect", 0, 10) and calls[-1] == ("detect", 10, 10)
    assert all(b >= a for (_, a, _), (_, b, _) in itertools.pairwise(calls))
    order = np.lexsort((two.camera, two.frame))
    assert np.array_equal(order, np.arange(len(two)))
    assert np.all(np.isfinite(two.xu)) and np.all(np.isfinite(two.yu))
    meta = two.metadata["detect"]
    assert meta["frames"] == [0, 5] and meta["missing"] == {}
    assert meta["detectors"]["left"]["kind"] == "colour"
    # Every visible marker found once, within 0.1 px of the analytic centroid; nothing else.
    xy_true, visible = _truth(colour_take)
    assert len(two) == int(visible.sum()) == 50
    errors = []
    for c in range(2):
        for f in range(5):
            rows = (two.frame == f) & (two.camera == c)
            xy = np.stack([two.x[rows], two.y[rows]], axis=1)
            truth = xy_true[c, f][visible[c, f]]
            d = np.linalg.norm(xy[:, None] - truth[None], axis=2)
            assert np.all(np.sort(d.argmin(axis=1)) == np.arange(len(truth)))
            errors.extend(d.min(axis=1))
    assert max(errors) < 0.1
    # A SyncedTake with a frame range and the caller's detector left untouched.
    detector = ColourDetector()
    take = SyncedTake.from_folder(colour_take / "videos", start=1, stop=3)
    part = detect_take(take, {"left": detector, "right": detector}, workers=1)
    assert detector.history.reference() is None  # each camera ran on its own copy
    assert part.metadata["detect"]["frames"] == [1, 3]
    assert np.array_equal(np.unique(part.frame), [1, 2])


def test_bright_take_one_detector_for_all_cameras(ir_take: Path) -> None:
    take = SyncedTake.from_folder(ir_take / "videos")
    blobs = detect_take(take, BrightSettings(), workers=2)
    assert blobs.camera_names == take.camera_names
    # 6 markers and 3 static reflections in each of 2 cameras and 5 frames (no mask).
    assert len(blobs) == 5 * 2 * 9
    same = detect_take(take, BrightDetector(BrightSettings()), workers=1)
    assert _same(blobs, same)


def test_truncated_video_error_or_skip(colour_take: Path, tmp_path: Path) -> None:
    videos = tmp_path / "videos"
    shutil.copytree(colour_take / "videos", videos)
    data = (videos / "right.mkv").read_bytes()
    (videos / "right.mkv").write_bytes(data[: int(len(data) * 0.6)])
    kept = VideoSource(videos / "right.mkv").frame_count
    assert 0 < kept < 5
    detectors = dict.fromkeys(("left", "right"), ColourSettings())
    with pytest.raises(FrameSourceError, match=rf"right\.mkv: camera 'right' has {kept} frames"):
        detect_take(videos, detectors, workers=1)
    blobs = detect_take(videos, detectors, workers=2, on_bad_frame="skip")
    missing = missing_frames(blobs)
    assert missing["left"].size == 0
    assert np.array_equal(missing["right"], np.arange(kept, 5))
    assert "right.mkv: camera 'right', frame" in blobs.metadata["detect"]["reasons"][0]
    assert np.count_nonzero(blobs.camera == 0) == 25
    assert np.count_nonzero(blobs.camera == 1) == 5 * kept
    assert set(blobs.frame[blobs.camera == 1].tolist()) == set(range(kept))


def test_missing_camera_file_error_or_skip(colour_take: Path, tmp_path: Path) -> None:
    videos = tmp_path / "videos"
    shutil.copytree(colour_take / "videos", videos)
    (videos / "right.mkv").unlink()
    detectors = dict.fromkeys(("left", "right"), ColourSettings())
    with pytest.raises(FrameSourceError, match="camera 'right': no video file"):
        detect_take(videos, detectors, workers=1)
    blobs = detect_take(videos, detectors, workers=1, on_bad_frame="skip")
    assert blobs.camera_names == ("left", "right")
    assert np.array_equal(missing_frames(blobs)["right"], np.arange(5))
    assert blobs.metadata["detect"]["missing"] == {"right": [[0, 5]]}
    assert np.all(blobs.camera == 0) and len(blobs) == 25


def test_unreadable_frame_error_or_skip(colour_take: Path, tmp_path: Path) -> None:
    images = tmp_path / "left"
    images.mkdir()
    for frame in VideoSource(colour_take / "videos" / "left.mkv"):
        cv2.imwrite(str(images / f"frame_{frame.index:04d}.png"), frame.bgr())
    (images / "frame_0002.png").write_bytes(b"\x89PNG broken")
    intact = tmp_path / "right"  # a second camera, so that two processes run
    shutil.copytree(images, intact)
    cv2.imwrite(
        str(intact / "frame_0002.png"),
        VideoSource(colour_take / "videos" / "left.mkv").read(2).bgr(),
    )
    take = SyncedTake(
        {"left": ImageFolderSource(images, 25), "right": ImageFolderSource(intact, 25)}
    )
    detectors = {"left": ColourSettings(), "right": ColourSettings()}
    for workers in (1, 2):  # the error crosses the process boundary with its message
        with pytest.raises(FrameSourceError, match=r"frame_0002\.png: camera 'left', frame 2"):
            detect_take(take, detectors, workers=workers)
    blobs = detect_take(take, detectors, workers=2, on_bad_frame="skip")
    assert np.array_equal(missing_frames(blobs)["left"], [2])
    assert missing_frames(blobs)["right"].size == 0
    assert set(blobs.frame[blobs.camera == 0].tolist()) == {0, 1, 3, 4}
    assert len(blobs) == 20 + 25


def test_bad_arguments(colour_take: Path) -> None:
    videos = colour_take / "videos"
    with pytest.raises(ValueError, match="on_bad_frame"):
        detect_take(videos, {"left": ColourSettings()}, on_bad_frame="ignore")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"detectors\['left'\]"):
        detect_take(videos, {"left": 3})
    take = SyncedTake.from_folder(videos)
    with pytest.raises(ValueError, match=r"no detector for camera\(s\) \['right'\]"):
        detect_take(take, {"left": ColourSettings()})
    with pytest.raises(OpticapError, match="the mask is 10x10 px"):
        detect_take(take, ColourSettings(), masks={"left": np.zeros((10, 10), bool)}, workers=1)


def test_preview_draws_detections_and_mask(colour_take: Path, tmp_path: Path) -> None:
    frame = read_frame(colour_take / "videos" / "left.mkv", 0)
    assert read_frame(colour_take / "videos" / "left.mkv", 3).index == 3
    cv2.imwrite(str(tmp_path / "one.png"), frame.bgr())
    as_image = preview(read_frame(tmp_path / "one.png"), ColourDetector())
    assert as_image.shape == (frame.height, frame.width, 3)
    mask = np.zeros((frame.height, frame.width), bool)
    mask[:40, :60] = True
    image = preview(frame, ColourDetector(), mask)
    assert image.shape == (frame.height, frame.width, 3) and image.dtype == np.uint8
    plain = frame.bgr()
    # Red tint in the mask, untouched far from it and from the markers.
    assert image[30, 50, 2] > plain[30, 50, 2] + 40
    assert np.array_equal(image[470, 700], plain[470, 700])
    # A green ring around each detection, radius ~ sqrt(area / pi) + 3 px.
    blobs = ColourDetector().detect(frame)
    green = (image[:, :, 1] > 200) & (image[:, :, 0] < 80) & (image[:, :, 2] < 80)
    for x, y, area in zip(blobs.x, blobs.y, blobs.area, strict=True):
        r = float(np.sqrt(area / np.pi)) + 3
        assert green[round(y), round(x + r) - 1 : round(x + r) + 2].any()


def test_suggest_thresholds_bright_and_colour(ir_take: Path, colour_take: Path) -> None:
    xy_true, visible = _truth(ir_take)
    frame = VideoSource(ir_take / "videos" / "left.mkv").read(0)
    n = int(visible[0, 0].sum())
    settings = suggest_thresholds(frame, n, "bright")
    assert isinstance(settings, BrightSettings) and settings.threshold is not None
    assert len(BrightDetector(settings).detect(frame)) == n
    # With the reflections masked, the count holds over a wider range: a lower level.
    mask = np.zeros((frame.height, frame.width), bool)
    all_blobs = BrightDetector(BrightSettings(threshold=60)).detect(frame)
    for x, y in zip(all_blobs.x, all_blobs.y, strict=True):
        if np.nanmin(np.hypot(xy_true[0, 0, :, 0] - x, xy_true[0, 0, :, 1] - y)) > 3:
            cv2.circle(mask.view(np.uint8), (round(x), round(y)), 8, 1, -1)
    masked = suggest_thresholds(frame, n, "bright", mask=mask)
    assert masked.threshold is not None and masked.threshold < settings.threshold
    assert len(BrightDetector(masked).detect(frame, mask)) == n
    with pytest.raises(OpticapError, match="no bright threshold gives exactly 40"):
        suggest_thresholds(frame, 40, "bright")

    _, visible_c = _truth(colour_take)
    frame = VideoSource(colour_take / "videos" / "right.mkv").read(0)
    n = int(visible_c[1, 0].sum())
    colour = suggest_thresholds(frame, n, "colour")
    assert isinstance(colour, ColourSettings)
    assert colour.u_range[0] == -0.436 and 0.02 <= colour.v_range[0] <= 0.4
    assert len(ColourDetector(colour).detect(frame)) == n
