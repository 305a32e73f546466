"""The colour detector on rendered seed-rig frames: the seed's three situations, accuracy, 4:2:0."""

from __future__ import annotations

import itertools
from functools import cache
from pathlib import Path

import av
import numpy as np
import pytest
from av.video.reformatter import ColorRange, Colorspace
from numpy.typing import NDArray

from opticap.detect.base import Detector, FrameBlobs
from opticap.detect.bright import (
    BrightDetector,
    BrightSettings,
    detector_settings_from_dict,
    make_detector,
)
from opticap.detect.colour import ColourDetector, ColourSettings, plane_range_of, uv_to_plane
from opticap.detect.filters import FilterSettings
from opticap.io.frames import open_source
from opticap.io.video import VideoWriter
from opticap.model.blobs import BlobFlag
from opticap.synth.render import CameraRenderer, FrameTruth, RenderSettings, camera_style
from opticap.synth.rigs import preset_rig

# The seed's scene: 10 orange balls of 40 mm about 3.5 m from the left camera (8 px across).
CAMERA = preset_rig("seed-2cam")["left"]
_X = np.linspace(-0.6, 0.6, 5)
MARKERS_WORLD = np.array([[x, 0.0, z] for z in (0.7, 1.3) for x in _X])
MARKERS_WORLD[:, 1] += np.linspace(-0.2, 0.2, 10)
# Skin-coloured head and a dark torso behind the markers.
BODY_WORLD = np.array([[[0.0, 0.5, 1.65], [0.0, 0.5, 1.8]], [[0.0, 0.5, 0.9], [0.0, 0.5, 1.45]]])
BODY_RADII = np.array([0.1, 0.15])
BODY_SKIN = np.array([True, False])


def yuv444(bgr: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], ...]:
    """BGR to BT.601 limited-range 4:4:4 planes exactly as the lossless writer stores them."""
    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(bgr), format="bgr24").reformat(
        format="yuv444p",
        src_colorspace=Colorspace.ITU601,
        dst_colorspace=Colorspace.ITU601,
        dst_color_range=ColorRange.MPEG,
    )
    return tuple(
        np.frombuffer(memoryview(p), np.uint8)
        .reshape(frame.height, p.line_size)[:, : frame.width]
        .copy()
        for p in frame.planes
    )


def renderer(**changes: object) -> CameraRenderer:
    settings = RenderSettings(**{"mode": "colour", "noise_sigma": 2.0, **changes})  # type: ignore[arg-type]
    return CameraRenderer(CAMERA, settings, camera_style(CAMERA, settings, 3), seed=1)


def match(
    fb: FrameBlobs, truth: FrameTruth, min_fraction: float = 0.99
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distance from each visible marker to its nearest blob, and from each blob to its marker."""
    seen = truth.xy_px[truth.visible_fraction >= min_fraction]
    d = np.hypot(fb.x[:, None] - seen[None, :, 0], fb.y[:, None] - seen[None, :, 1])
    if not d.size:
        return np.full(len(seen), np.inf), np.full(len(fb), np.inf)
    return d.min(axis=0), d.min(axis=1)


@cache
def seed_frame(**changes: object) -> tuple[tuple[NDArray[np.uint8], ...], FrameTruth]:
    r = renderer(distractors=3, **changes)
    img, truth = r.render(MARKERS_WORLD[None], BODY_WORLD[None], BODY_RADII, BODY_SKIN)
    return yuv444(img), truth


# ------------------------------------------------------------------ thresholds and settings
def test_thresholds_in_plane_values() -> None:
    # limited range: Cb = 128 + 112 U / 0.436, Cr = 128 + 112 V / 0.615
    assert uv_to_plane(-0.436, "u") == pytest.approx(16.0)
    assert uv_to_plane(0.436, "u") == pytest.approx(240.0)
    assert uv_to_plane(0.615, "v") == pytest.approx(240.0)
    assert uv_to_plane(1.0, "y") == pytest.approx(235.0)
    assert uv_to_plane(-0.436, "u", full_range=True) == pytest.approx(0.5)
    # the seed's open ranges as inclusive integer bounds for cv2.inRange
    assert plane_range_of((-0.436, -0.150), "u") == (17, 89)
    assert plane_range_of((0.150, 0.436), "v") == (156, 207)
    # the renderer's orange (BGR 0.12, 0.47, 0.96) is inside, its skin colour outside
    bgr = np.array([[[0.12, 0.47, 0.96], [0.55, 0.67, 0.87]]]) * 255
    _, u, v = yuv444(np.rint(bgr).astype(np.uint8))
    (_, _), (ulo, uhi), (vlo, vhi) = ColourDetector().plane_bounds()
    inside = (ulo <= u) & (u <= uhi) & (vlo <= v) & (v <= vhi)
    assert inside.tolist() == [[True, False]]


def test_settings_round_trip_and_make_detector() -> None:
    s = ColourSettings(v_range=(0.1, 0.4), filters=FilterSettings(max_markers=3))
    d = s.to_dict()
    assert d["kind"] == "colour" and d["v_range"] == [0.1, 0.4]
    assert detector_settings_from_dict(d) == s
    b = BrightSettings(threshold=None)
    assert b.to_dict()["threshold"] == "auto"
    assert detector_settings_from_dict(b.to_dict()) == b
    assert isinstance(make_detector(s), ColourDetector)
    assert isinstance(make_detector(b), BrightDetector)
    assert isinstance(make_detector(s), Detector)
    with pytest.raises(ValueError, match="unknown colour detector settings"):
        ColourSettings.from_dict({"u_rnage": [0, 1]})
    with pytest.raises(ValueError, match="low < high"):
        ColourSettings(u_range=(0.2, -0.2))
    with pytest.raises(ValueError, match="kind"):
        detector_settings_from_dict({"kind": "sonar"})
    with pytest.raises(ValueError, match="reach_px"):
        ColourSettings(reach_px=-2)
    with pytest.raises(ValueError, match="reach_px"):
        BrightSettings(reach_px=-2)


def test_bad_planes_are_refused() -> None:
    det = ColourDetector()
    y = np.zeros((8, 8), np.uint8)
    with pytest.raises(ValueError, match="u and v"):
        det.detect_planes(y, y, y[:4, :4])
    with pytest.raises(ValueError, match="2D uint8"):
        det.detect_planes(y.astype(np.float32), y, y)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mask"):
        det.detect_planes(y, y, y, np.zeros((4, 4), bool))
    fb = det.detect_planes(y, np.full_like(y, 128), np.full_like(y, 128))
    assert len(fb) == 0 and fb.x.shape == (0,)


# ------------------------------------------------------------------ the seed's three situations
def test_good_thresholds_find_all_ten_and_no_distractor() -> None:
    (y, u, v), truth = seed_frame()
    assert np.all(truth.visible_fraction > 0.99)
    fb = ColourDetector().detect_planes(y, u, v)
    to_blob, to_marker = match(fb, truth)
    assert len(fb) == 10
    assert to_blob.max() < 0.15  # px: every marker found, centred
    assert to_marker.max() < 0.15  # px: no blob away from a marker (room objects, skin)
    assert np.all(fb.count == 1) and np.all(fb.flags == 0)


def test_one_marker_almost_hidden_is_not_reported() -> None:
    # A cloth capsule between the camera and marker 9, so that ~10 % of it shows.
    r = renderer(distractors=3)
    centre = CAMERA.center_world
    marker = MARKERS_WORLD[9]
    side = np.cross(marker - centre, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    q = centre + 0.6 * (marker - centre) + 0.0418 * side
    up = np.array([0.0, 0.0, 0.3])
    capsules = np.concatenate([BODY_WORLD, [[q - up, q + up]]])
    img, truth = r.render(
        MARKERS_WORLD[None],
        capsules[None],
        np.append(BODY_RADII, 0.05),
        np.append(BODY_SKIN, False),
    )
    assert 0.05 < truth.visible_fraction[9] < 0.2
    fb = ColourDetector().detect_planes(*yuv444(img))
    to_blob, to_marker = match(fb, truth)
    # The seed's 9/10: the ~4 px^2 that show are partly covered edge pixels whose
    # chroma, mixed with the dark cloth, falls outside the thresholds (not even a
    # candidate; were it one, its area ratio < 0.25 would reject it). The nine others
    # are found and nothing else.
    assert len(fb) == 9 and len(to_blob) == 9
    assert to_blob.max() < 0.15 and to_marker.max() < 0.15
    d_hidden = np.hypot(fb.x - truth.xy_px[9, 0], fb.y - truth.xy_px[9, 1])
    assert d_hidden.min() > 5.0


def test_loosened_thresholds_candidates_rejected_by_filters() -> None:
    (y, u, v), truth = seed_frame()
    loose = {"u_range": (-0.436, -0.04), "v_range": (0.06, 0.436)}
    permissive = FilterSettings(
        min_area_px=0, min_area_ratio=0, max_markers=10_000, min_fill=0, max_elongation=1e9
    )
    everything = ColourDetector(ColourSettings(**loose, filters=permissive))  # type: ignore[arg-type]
    candidates = everything.detect_planes(y, u, v)
    _, to_marker = match(candidates, truth)
    # skin head and room objects pass the loosened thresholds
    assert np.count_nonzero(to_marker > 3.0) >= 3
    fb = ColourDetector(ColourSettings(**loose)).detect_planes(y, u, v)  # type: ignore[arg-type]
    to_blob, to_marker = match(fb, truth)
    assert len(fb) == 10 and to_blob.max() < 0.15 and to_marker.max() < 0.15


# ------------------------------------------------------------------ centre accuracy
def _rms_over_frames(exposure_s: float, frames: int = 3) -> float:
    r = renderer(distractors=0, exposure_s=exposure_s, blur_samples=9 if exposure_s else 1)
    det = ColourDetector()
    errors = []
    velocity = np.array([2.0, 0.0, 1.0])  # m/s: 8 ms blur streaks ~ 3.5 px
    for k in range(frames):
        base = MARKERS_WORLD + np.array([0.013, 0.0, 0.007]) * k
        times = (np.arange(9) - 4) / 8 * exposure_s
        samples = base[None] + times[:, None, None] * velocity if exposure_s else base[None]
        img, truth = r.render(samples, truth_world=base)
        fb = det.detect_planes(*yuv444(img))
        to_blob, to_marker = match(fb, truth)
        assert len(fb) == 10 and to_marker.max() < 0.5
        errors.append(to_blob)
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def test_centre_accuracy_unblurred_lossless() -> None:
    # measured 0.023 px (8 px markers, noise sigma 2)
    assert _rms_over_frames(0.0) < 0.05


def test_centre_accuracy_motion_blur() -> None:
    # measured 0.051 px (9 ms exposure, 2.2 m/s)
    assert _rms_over_frames(0.009) < 0.15


def test_skin_beside_a_ball_does_not_pull_its_centre() -> None:
    """An 8 px orange ball on grey with skin from 1.5 px beside it (a head marker
    beside the head). Skin has some of the ball's colour without passing the
    thresholds; weighed over the whole ROI it pulled the centre 0.19 px towards
    it (0.74 px on a rendered head marker); only the ball's pixels and the ring
    touching them weigh now. Weighed by coverage (``centre="coverage"``), skin, which is
    no mixture of the ball and the wall, does not pull it even over the whole ROI."""
    from opticap.synth.render import ORANGE_BGR, SKIN_BGR

    grey, skin, orange = np.full(3, 0.45), np.array(SKIN_BGR), np.array(ORANGE_BGR)
    ss = 8
    rms = {}
    for reach, centre in itertools.product((-1, 1), ("chroma", "coverage")):
        err = []
        for k in range(12):
            cx, cy = 30.0 + 0.37 * k, 30.0 + 0.21 * k
            yy, xx = (np.mgrid[0 : 60 * ss, 0 : 60 * ss] + 0.5) / ss - 0.5
            ball = ((xx - cx) ** 2 + (yy - cy) ** 2 <= 4.0**2)[..., None]
            beside = (xx < cx - 5.5)[..., None]
            img = np.where(ball, orange, np.where(beside, skin, grey))
            img = img.reshape(60, ss, 60, ss, 3).mean(axis=(1, 3))
            bgr = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
            settings = ColourSettings(reach_px=reach, centre=centre)  # type: ignore[arg-type]
            fb = ColourDetector(settings).detect_planes(*yuv444(bgr))
            assert len(fb) == 1
            err.append(np.hypot(fb.x[0] - cx, fb.y[0] - cy))
        rms[reach, centre] = float(np.sqrt(np.mean(np.square(err))))
    assert rms[1, "chroma"] < 0.02  # measured 0.005 px
    assert rms[-1, "chroma"] > 0.1  # the whole ROI: measured 0.19 px
    assert rms[1, "coverage"] < 0.02 and rms[-1, "coverage"] < 0.02


def test_frame_path_lossless_and_lossy_420(tmp_path: Path) -> None:
    r = renderer(distractors=0)
    images, truths = [], []
    for k in range(2):
        img, truth = r.render((MARKERS_WORLD + np.array([0.011 * k, 0, 0]))[None])
        images.append(img)
        truths.append(truth)
    for kind, limit in (("lossless", 0.05), ("lossy", 0.3)):
        path = tmp_path / ("a.mkv" if kind == "lossless" else "a.mp4")
        with VideoWriter(path, 25, CAMERA.size, kind=kind) as writer:  # type: ignore[arg-type]
            for img in images:
                writer.write(img)
        det = ColourDetector()
        errors = []
        for frame, truth, img in zip(open_source(path).iter_frames(), truths, images, strict=True):
            fb = det.detect(frame)
            to_blob, to_marker = match(fb, truth)
            assert len(fb) == 10 and to_marker.max() < 1.0, kind
            errors.append(to_blob)
            if kind == "lossless":
                same = det.detect_planes(*yuv444(img))
                np.testing.assert_allclose(fb.x, same.x, atol=0.02)
        rms = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
        # measured: lossless 0.023 px; lossy H.264 4:2:0 crf 20 0.17 px
        assert rms < limit, (kind, rms)


# ------------------------------------------------------------------ mask, border, merged
def test_mask_drops_or_flags() -> None:
    (y, u, v), truth = seed_frame()
    mask = np.zeros(y.shape, bool)
    cx, cy = np.rint(truth.xy_px[0]).astype(int)
    mask[cy - 6 : cy + 7, cx - 6 : cx + 7] = True
    fb = ColourDetector().detect_planes(y, u, v, mask)
    assert len(fb) == 9
    kept = ColourDetector(ColourSettings(filters=FilterSettings(keep_masked=True)))
    fb = kept.detect_planes(y, u, v, mask)
    assert len(fb) == 10
    assert np.count_nonzero(fb.flags & BlobFlag.MASKED) == 1


def test_border_and_merged_flags() -> None:
    r = renderer(distractors=0, skin=False)
    markers = MARKERS_WORLD.copy()
    markers[1] = markers[0] + [0.035, 0.0, 0.0]  # touching marker 0: one merged blob
    # marker 9 half out of the image on the right
    px_per_m = CAMERA.K[0, 0] / 3.5
    for _ in range(5):
        markers[9, 0] += (CAMERA.size[0] - 1 - CAMERA.project(markers[9:10])[0, 0]) / px_per_m
    img, truth = r.render(markers[None])
    fb = ColourDetector().detect_planes(*yuv444(img))
    assert len(fb) == 9
    merged = np.flatnonzero(fb.flags & BlobFlag.MERGED)
    assert len(merged) == 1 and fb.count[merged[0]] == 2
    pair = truth.xy_px[:2].mean(axis=0)
    assert np.hypot(fb.x[merged[0]] - pair[0], fb.y[merged[0]] - pair[1]) < 0.5
    border = np.flatnonzero(fb.flags & BlobFlag.AT_BORDER)
    assert len(border) == 1 and fb.x[border[0]] > CAMERA.size[0] - 6


def test_interlace_combs_closed() -> None:
    # Markers moving 2 m/s upwards, fields 20 ms apart: two combs 8 px apart.
    r = renderer(distractors=0, interlaced=True, exposure_s=0.004, blur_samples=4)
    velocity = np.array([0.0, 0.0, 2.0])
    times = np.array([-0.021, -0.019, -0.001, 0.001])
    img, truth = r.render(
        MARKERS_WORLD[None] + times[:, None, None] * velocity,
        truth_world=MARKERS_WORLD - 0.01 * velocity,
    )
    planes = yuv444(img)
    assert len(ColourDetector().detect_planes(*planes)) > 10  # the comb's rows come apart
    fb = ColourDetector(ColourSettings(interlaced=True)).detect_planes(*planes)
    to_blob, _ = match(fb, truth, 0.5)
    assert len(fb) == 10 and np.all(fb.count == 1)
    assert to_blob.max() < 0.3  # measured 0.11 px: centre between the two fields


def test_marker_cut_in_two_is_joined() -> None:
    # A thin capsule (6 mm) across marker 0, half-way to the camera: two halves.
    r = renderer(distractors=0, skin=False)
    centre = CAMERA.center_world
    q = centre + 0.5 * (MARKERS_WORLD[0] - centre)
    up = np.array([0.0, 0.0, 0.2])
    img, truth = r.render(
        MARKERS_WORLD[None],
        np.array([[q - up, q + up]])[None],
        np.array([0.003]),
        np.array([False]),
    )
    assert 0.4 < truth.visible_fraction[0] < 0.8
    fb = ColourDetector().detect_planes(*yuv444(img))
    to_blob, _ = match(fb, truth, 0.4)
    assert len(fb) == 10
    joined = np.flatnonzero(fb.flags & BlobFlag.SPLIT_JOINED)
    assert len(joined) == 1 and fb.count[joined[0]] == 1
    d = np.hypot(fb.x[joined[0]] - truth.xy_px[0, 0], fb.y[joined[0]] - truth.xy_px[0, 1])
    assert d < 0.1  # measured 0.018 px: the cut is symmetric
    assert to_blob.max() < 0.1


def _side_lit_bias(centre: str, light: tuple[float, float, float] | None) -> NDArray[np.float64]:
    """Mean centre error (px, x and y) over the seed scene's ten balls (8 px across)."""
    r = renderer(distractors=0, light_dir=light)
    det = ColourDetector(ColourSettings(centre=centre))  # type: ignore[arg-type]
    errors = []
    for k in range(3):
        base = MARKERS_WORLD + np.array([0.013, 0.0, 0.007]) * k
        img, truth = r.render(base[None])
        fb = det.detect_planes(*yuv444(img))
        d = np.hypot(
            fb.x[:, None] - truth.xy_px[None, :, 0], fb.y[:, None] - truth.xy_px[None, :, 1]
        )
        nearest, found = d.argmin(axis=0), d.min(axis=0) < 3.0
        assert found.sum() >= 8  # the chroma weight's halves of a ball may count as two
        xy = np.column_stack([fb.x[nearest], fb.y[nearest]])
        errors.append((xy - truth.xy_px)[found])
    return np.concatenate(errors).mean(axis=0)


def test_a_ball_lit_from_above_has_its_centre_where_its_outline_has_it() -> None:
    """Light from above: the ball's lower half is dark, its chroma under the seed's
    thresholds. By chroma weight the centre moved up by about a third of the
    radius; by coverage (the binary grown into the shaded side, each pixel
    weighed by the share the ball covers) it stays."""
    chroma = _side_lit_bias("chroma", (0.0, 0.0, 1.0))
    coverage = _side_lit_bias("coverage", (0.0, 0.0, 1.0))
    assert chroma[1] < -0.8  # up in the image
    assert np.abs(coverage).max() < 0.05
    # From the camera's side and the right: 1.47 px to the right by chroma.
    assert _side_lit_bias("chroma", (1.0, -1.0, 0.3))[0] > 1.0
    assert np.abs(_side_lit_bias("coverage", (1.0, -1.0, 0.3))).max() < 0.05
    assert np.abs(_side_lit_bias("coverage", None)).max() < 0.05


def test_centre_weight_is_a_known_kind() -> None:
    with pytest.raises(ValueError, match="centre"):
        ColourSettings(centre="brightness")  # type: ignore[arg-type]
    assert ColourSettings.from_dict(ColourSettings(centre="chroma").to_dict()).centre == "chroma"
