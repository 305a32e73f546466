"""The bright-blob detector on rendered IR frames: accuracy, reflections and a mask, interlace."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.detect.base import FrameBlobs
from opticap.detect.bright import BrightDetector, BrightSettings
from opticap.detect.filters import FilterSettings
from opticap.model.blobs import BlobFlag
from opticap.synth.render import CameraRenderer, FrameTruth, RenderSettings, camera_style
from opticap.synth.rigs import preset_rig

CAMERA = preset_rig("seed-2cam")["left"]
_X = np.linspace(-0.6, 0.6, 5)
MARKERS_WORLD = np.array([[x, 0.0, z] for z in (0.7, 1.3) for x in _X])
MARKERS_WORLD[:, 1] += np.linspace(-0.2, 0.2, 10)


def renderer(**changes: object) -> tuple[CameraRenderer, NDArray[np.float64]]:
    settings = RenderSettings(**{"mode": "ir", "noise_sigma": 2.0, **changes})  # type: ignore[arg-type]
    style = camera_style(CAMERA, settings, 3)
    return CameraRenderer(CAMERA, settings, style, seed=1), style.patches


def match(
    fb: FrameBlobs, truth: FrameTruth, min_fraction: float = 0.99
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    seen = truth.xy_px[truth.visible_fraction >= min_fraction]
    d = np.hypot(fb.x[:, None] - seen[None, :, 0], fb.y[:, None] - seen[None, :, 1])
    return d.min(axis=0), d.min(axis=1)


def _rms(exposure_s: float, diameter_m: float = 0.04, frames: int = 3) -> float:
    r, _ = renderer(
        distractors=0,
        exposure_s=exposure_s,
        blur_samples=9 if exposure_s else 1,
        marker_diameter_m=diameter_m,
    )
    det = BrightDetector()
    errors = []
    velocity = np.array([2.0, 0.0, 1.0])
    for k in range(frames):
        base = MARKERS_WORLD + np.array([0.013, 0.0, 0.007]) * k
        times = (np.arange(9) - 4) / 8 * exposure_s
        samples = base[None] + times[:, None, None] * velocity if exposure_s else base[None]
        img, truth = r.render(samples, truth_world=base)
        fb = det.detect_grey(img)
        to_blob, to_marker = match(fb, truth, 0.9)
        assert len(fb) == 10 and to_marker.max() < 0.5
        errors.append(to_blob)
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def test_centre_accuracy_unblurred() -> None:
    # measured 0.019 px (8 px discs, noise sigma 2)
    assert _rms(0.0) < 0.05


def test_centre_accuracy_motion_blur() -> None:
    # measured 0.018 px (9 ms, 2.2 m/s)
    assert _rms(0.009) < 0.15


def test_small_markers_reported() -> None:
    # 4 px discs: measured 0.034 px
    assert _rms(0.0, diameter_m=0.02, frames=2) < 0.1


def test_reflections_found_then_masked() -> None:
    r, patches = renderer(distractors=5)
    img, truth = r.render(MARKERS_WORLD[None])
    det = BrightDetector()
    fb = det.detect_grey(img)
    to_blob, to_marker = match(fb, truth)
    assert to_blob.max() < 0.1
    assert np.count_nonzero(to_marker > 1.0) >= 2  # static reflections are blobs too
    mask = np.zeros(img.shape, np.uint8)
    for cx, cy, ax, *_ in patches:
        cv2.circle(mask, (round(cx), round(cy)), int(np.ceil(ax)) + 2, 255, -1)
    fb = det.detect_grey(img, mask.astype(bool))
    to_blob, to_marker = match(fb, truth)
    assert len(fb) == 10 and to_blob.max() < 0.1 and to_marker.max() < 0.1
    kept = BrightDetector(BrightSettings(filters=FilterSettings(keep_masked=True)))
    fb = kept.detect_grey(img, mask.astype(bool))
    assert np.count_nonzero(fb.flags & BlobFlag.MASKED) >= 2


def test_auto_threshold() -> None:
    r, _ = renderer(distractors=0)
    img, truth = r.render(MARKERS_WORLD[None])
    det = BrightDetector(BrightSettings(threshold=None))
    assert 60 < det.level(img) < 160  # dark background ~ 20 grey levels
    to_blob, to_marker = match(det.detect_grey(img), truth)
    assert to_blob.max() < 0.1 and to_marker.max() < 0.1


def test_interlace_combs_closed() -> None:
    # Markers moving 2 m/s upwards, fields 20 ms apart: two combs 8 px apart.
    r, _ = renderer(distractors=0, interlaced=True, exposure_s=0.004, blur_samples=4)
    velocity = np.array([0.0, 0.0, 2.0])
    times = np.array([-0.021, -0.019, -0.001, 0.001])
    img, truth = r.render(
        MARKERS_WORLD[None] + times[:, None, None] * velocity,
        truth_world=MARKERS_WORLD - 0.01 * velocity,
    )
    plain = BrightDetector().detect_grey(img)
    assert len(plain) > 10  # the comb's rows come apart
    fb = BrightDetector(BrightSettings(interlaced=True)).detect_grey(img)
    to_blob, _ = match(fb, truth, 0.5)
    assert len(fb) == 10 and np.all(fb.count == 1)
    assert to_blob.max() < 0.3  # measured 0.15 px: centre between the two fields


def test_bad_input() -> None:
    det = BrightDetector()
    with pytest.raises(ValueError, match="2D uint8"):
        det.detect_grey(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="mask"):
        det.detect_grey(np.zeros((4, 4), np.uint8), np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="threshold"):
        BrightSettings(threshold=300)
    empty = det.detect_grey(np.zeros((16, 16), np.uint8))
    assert len(empty) == 0 and empty.count.dtype == np.uint8
