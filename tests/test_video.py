"""Tests for opticap.io.video: writing lossless and lossy videos, read back with PyAV."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pytest
from av.video.reformatter import Interpolation
from numpy.typing import NDArray

from opticap.errors import OpticapError
from opticap.io.frames import VideoSource
from opticap.io.video import VideoWriter, write_video

W, H = 64, 48
ACCURATE = Interpolation.BILINEAR | Interpolation.ACCURATE_RND | Interpolation.FULL_CHR_H_INT


def random_bgr(n: int, seed: int = 0, size: tuple[int, int] = (W, H)) -> list[NDArray[np.uint8]]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]


def smooth_bgr(n: int) -> list[NDArray[np.uint8]]:
    """Gradients with a bright moving disk: what a camera sees, compressible."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    frames = []
    for k in range(n):
        disk = 200.0 * (np.hypot(xx - 20 - 2 * k, yy - 24) < 6)
        b = 40 + xx + disk
        g = 60 + yy + disk
        r = 80 + 0.5 * (xx + yy) + disk
        frames.append(np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8))
    return frames


def decode(path: Path) -> tuple[list[NDArray[np.uint8]], list[float], dict[str, object]]:
    """Frames (BGR, by accurate swscale), times and stream facts, with PyAV alone."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames, times = [], []
        for frame in container.decode(stream):
            frames.append(
                np.asarray(frame.to_ndarray(format="bgr24", interpolation=ACCURATE), np.uint8)
            )
            times.append(float(frame.time))
        info: dict[str, object] = {
            "codec": stream.codec_context.name,
            "pix_fmt": stream.codec_context.pix_fmt,
            "rate": stream.average_rate,
        }
        return frames, times, info


def max_diff(a: list[NDArray[np.uint8]], b: list[NDArray[np.uint8]]) -> int:
    return max(int(np.abs(x.astype(int) - y.astype(int)).max()) for x, y in zip(a, b, strict=True))


def test_lossless_yuv444_round_trip_within_two_levels(tmp_path: Path) -> None:
    frames = random_bgr(10)
    path = write_video(tmp_path / "cam.mkv", frames, fps=25)
    assert path == tmp_path / "cam.mkv"
    back, times, info = decode(path)
    assert info["codec"] == "ffv1"
    assert info["pix_fmt"] == "yuv444p"
    assert len(back) == 10
    # BT.601 limited-range rounding, measured: max 2 levels, mean about 0.4
    assert max_diff(back, frames) <= 2
    assert (
        np.mean([np.abs(a.astype(int) - b).mean() for a, b in zip(back, frames, strict=True)]) < 0.5
    )
    np.testing.assert_allclose(times, np.arange(10) / 25, atol=0.0005)


def test_lossless_bgr0_is_exact(tmp_path: Path) -> None:
    frames = random_bgr(5, seed=1)
    path = write_video(tmp_path / "cam.mkv", frames, fps=120, pixel_format="bgr0")
    back, _, info = decode(path)
    assert info["pix_fmt"] == "bgr0"
    assert max_diff(back, frames) == 0


def test_lossless_grey_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 256, (H, W), dtype=np.uint8) for _ in range(6)]
    path = write_video(tmp_path / "ir.mkv", frames, fps=120)
    source = VideoSource(path)
    assert source.pixel_format == "gray"
    got = [frame.grey() for frame in source]
    assert max_diff(got, frames) == 0
    assert max_diff([f.bgr()[:, :, 1] for f in source], frames) == 0


@pytest.mark.parametrize("fps", [25, 120, Fraction(30000, 1001), "30000/1001"])
def test_mp4_rate_and_exact_timestamps(tmp_path: Path, fps: int | Fraction | str) -> None:
    frames = smooth_bgr(8)
    path = write_video(tmp_path / "cam.mp4", frames, fps=fps, kind="lossy")
    rate = Fraction(fps)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert stream.average_rate == rate
        assert stream.frames == 8
        pts = [Fraction(f.pts or 0) * (stream.time_base or 1) for f in container.decode(stream)]
    # frame k at k / fps, exactly
    assert pts == [Fraction(k) / rate for k in range(8)]


def test_mkv_timestamps_are_milliseconds(tmp_path: Path) -> None:
    path = write_video(tmp_path / "cam.mkv", random_bgr(6), fps=Fraction(30000, 1001))
    _, times, info = decode(path)
    assert info["rate"] == Fraction(30000, 1001)
    np.testing.assert_allclose(times, np.arange(6) * 1001 / 30000, atol=0.0005)


@pytest.mark.parametrize(("crf", "limit"), [(18, 1.2), (23, 1.5)])
def test_lossy_quality_on_camera_like_frames(tmp_path: Path, crf: int, limit: float) -> None:
    frames = smooth_bgr(10)
    path = write_video(tmp_path / "cam.mp4", frames, fps=25, kind="lossy", crf=crf)
    back = [frame.bgr() for frame in VideoSource(path)]
    errors = np.array([a.astype(int) - b for a, b in zip(back, frames, strict=True)])
    # measured: mean |error| 0.96 levels at crf 18, 1.22 at crf 23 (4:2:0 at the disk edge)
    assert np.abs(errors).mean() < limit
    assert np.abs(errors.reshape(-1, 3).mean(axis=0)).max() < 0.5  # no colour bias


def test_lossy_flat_colour_has_no_bias(tmp_path: Path) -> None:
    # swscale's default BGR <-> 4:2:0 conversion is 2-3 levels off on this colour
    flat = np.empty((H, W, 3), np.uint8)
    flat[:] = (60, 120, 180)
    path = write_video(tmp_path / "cam.mp4", [flat] * 3, fps=25, kind="lossy")
    for frame in VideoSource(path):
        assert np.abs(frame.bgr().astype(int) - flat).max() <= 1
    back, _, _ = decode(path)  # other readers (accurate swscale) agree
    assert np.abs(back[0].astype(int) - flat).max() <= 1


def test_lossy_grey_keeps_values_in_luma(tmp_path: Path) -> None:
    frames = [f[:, :, 1].copy() for f in smooth_bgr(6)]
    path = write_video(tmp_path / "ir.mp4", frames, fps=25, kind="lossy", crf=18)
    source = VideoSource(path)
    got = [frame.grey() for frame in source]
    diff = [np.abs(a.astype(int) - b).mean() for a, b in zip(got, frames, strict=True)]
    assert np.mean(diff) < 1.5  # full range luma: no 16..235 rescaling
    grey_from_bgr = [frame.bgr()[:, :, 0] for frame in source]
    assert (
        np.mean(
            [np.abs(a.astype(int) - b).mean() for a, b in zip(grey_from_bgr, frames, strict=True)]
        )
        < 2
    )


def test_write_yuv_planes_are_stored_as_given(tmp_path: Path) -> None:
    width, height = 70, 50  # rows padded in FFmpeg's buffers
    rng = np.random.default_rng(3)
    planes = [tuple(rng.integers(16, 236, (height, width), dtype=np.uint8) for _ in range(3))]
    with VideoWriter(tmp_path / "cam.mkv", 25, (width, height)) as writer:
        for y, u, v in planes:
            writer.write_yuv(y, u, v)
    (frame,) = list(VideoSource(tmp_path / "cam.mkv"))
    for got, want in zip(frame.yuv(), planes[0], strict=True):
        np.testing.assert_array_equal(got, want)


def test_write_yuv_lossy_420(tmp_path: Path) -> None:
    y = np.full((H, W), 120, np.uint8)
    c = np.full((H // 2, W // 2), 128, np.uint8)
    with VideoWriter(tmp_path / "cam.mp4", 25, (W, H), kind="lossy") as writer:
        writer.write_yuv(y, c, c)
        with pytest.raises(OpticapError, match="plane u"):
            writer.write_yuv(y, y, y)
    (frame,) = list(VideoSource(tmp_path / "cam.mp4"))
    got_y, got_u, _ = frame.yuv()
    assert got_u.shape == (H // 2, W // 2)
    assert abs(float(got_y.mean()) - 120) < 1


def test_bad_frames_are_clear_errors(tmp_path: Path) -> None:
    path = tmp_path / "cam.mkv"
    with VideoWriter(path, 25, (W, H)) as writer:
        with pytest.raises(OpticapError, match=r"frame 0 is \(48, 64\) uint8; expected"):
            writer.write(np.zeros((H, W), np.uint8))
        with pytest.raises(OpticapError, match="float64"):
            writer.write(np.zeros((H, W, 3)))  # type: ignore[arg-type]
        with pytest.raises(OpticapError, match=r"\(47, 64, 3\)"):
            writer.write(np.zeros((H - 1, W, 3), np.uint8))
        writer.write(np.zeros((H, W, 3), np.uint8))
    assert VideoSource(path).frame_count == 1


@pytest.mark.parametrize(
    ("name", "kwargs", "message"),
    [
        ("cam.mp4", {}, "lossless video must end in .mkv"),
        ("cam.avi", {"kind": "lossy"}, "lossy video must end in"),
        ("cam.mkv", {"kind": "raw"}, "kind must be"),
        ("cam.mp4", {"kind": "lossy", "crf": 52}, "crf must be"),
        ("cam.mp4", {"kind": "lossy", "size": (63, 48)}, "even width and height"),
        ("cam.mkv", {"size": (0, 48)}, "size must be"),
        ("cam.mkv", {"pixel_format": "yuv420p"}, "pixel_format 'yuv420p' is not offered"),
        ("cam.mkv", {"fps": 0}, "> 0 frames per second"),
    ],
)
def test_bad_settings(tmp_path: Path, name: str, kwargs: dict[str, Any], message: str) -> None:
    args: dict[str, Any] = {"fps": 25, "size": (W, H)} | kwargs
    with pytest.raises(OpticapError, match=message):
        VideoWriter(tmp_path / name, **args)
    assert list(tmp_path.iterdir()) == []


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(OpticapError, match="does not exist"):
        VideoWriter(tmp_path / "nope" / "cam.mkv", 25, (W, H))


def test_file_appears_only_on_close(tmp_path: Path) -> None:
    path = tmp_path / "cam.mkv"
    writer = VideoWriter(path, 25, (W, H))
    writer.write(random_bgr(1)[0])
    assert not path.exists()
    assert len(list(tmp_path.iterdir())) == 1  # the hidden temporary file
    assert writer.close() == path
    assert writer.close() == path  # twice is fine
    assert [p.name for p in tmp_path.iterdir()] == ["cam.mkv"]
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert path.stat().st_mode == plain.stat().st_mode  # usual permissions, not 0600
    with pytest.raises(ValueError, match="closed"):
        writer.write(random_bgr(1)[0])


def test_exception_in_with_block_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "cam.mkv"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), VideoWriter(path, 25, (W, H)) as writer:
        writer.write(random_bgr(1)[0])
        raise RuntimeError("renderer failed")
    assert path.read_bytes() == b"old"  # the previous file is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["cam.mkv"]


def test_no_frames_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(OpticapError, match="no frames"):
        write_video(tmp_path / "cam.mkv", [], fps=25)
    with pytest.raises(OpticapError, match="no frames were written"):
        VideoWriter(tmp_path / "cam.mkv", 25, (W, H)).close()
    assert list(tmp_path.iterdir()) == []


def test_replaces_existing_video(tmp_path: Path) -> None:
    path = tmp_path / "cam.mkv"
    write_video(path, random_bgr(3), fps=25)
    write_video(path, random_bgr(5), fps=25)
    assert VideoSource(path).frame_count == 5


def test_lossless_h264_decodes_to_the_same_planes_as_ffv1(tmp_path: Path) -> None:
    from opticap.io.frames import open_source

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(4)]
    for name, codec in (("x264.mkv", "h264"), ("ffv1.mkv", "ffv1")):
        with VideoWriter(tmp_path / name, 25, (64, 48), lossless_codec=codec) as writer:
            for frame in frames:
                writer.write(frame)
    x264 = [f.yuv() for f in open_source(tmp_path / "x264.mkv")]
    ffv1 = [f.yuv() for f in open_source(tmp_path / "ffv1.mkv")]
    assert len(x264) == len(ffv1) == 4
    for a, b in zip(x264, ffv1, strict=True):
        for plane_a, plane_b in zip(a, b, strict=True):
            assert np.array_equal(plane_a, plane_b)
    grey = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(3)]
    with VideoWriter(tmp_path / "g.mkv", 25, (64, 48), grey=True, lossless_codec="h264") as w:
        for frame in grey:
            w.write(frame)
    back = [f.grey() for f in open_source(tmp_path / "g.mkv")]
    assert all(np.array_equal(a, b) for a, b in zip(back, grey, strict=True))
    with pytest.raises(OpticapError):
        VideoWriter(tmp_path / "b.mkv", 25, (64, 48), pixel_format="bgr0", lossless_codec="h264")
