"""Tests for opticap.io.frames: video and image-folder sources, timing events, synced takes."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.errors import FrameSourceError
from opticap.io.frames import (
    Frame,
    FrameSource,
    ImageFolderSource,
    SyncedTake,
    VideoSource,
    natural_key,
    open_source,
)
from opticap.io.video import VideoKind, write_video

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
EXTRINSIC = SHARED / "charuco-4cam-caliscope" / "post_optimization" / "calibration" / "extrinsic"

W, H = 64, 48


def numbered_grey(n: int, first: int = 0) -> list[NDArray[np.uint8]]:
    """Grey frames whose value tells the frame number: frame k is all 10 * (first + k)."""
    return [np.full((H, W), 10 * (first + k), np.uint8) for k in range(n)]


def frame_number(frame: Frame) -> int:
    return round(float(frame.grey().mean()) / 10)


def write_with_pts(path: Path, pts: Sequence[int], rate: int = 25) -> None:
    """FFV1 grey video whose frame j has value 10 * j and pts pts[j] (time base 1 / rate)."""
    with av.open(str(path), "w") as container:
        stream = container.add_stream("ffv1", rate=rate)
        stream.width, stream.height, stream.pix_fmt = W, H, "gray"
        for j, p in enumerate(pts):
            frame = av.VideoFrame.from_ndarray(np.full((H, W), 10 * j, np.uint8), format="gray")
            frame.pts = p
            frame.time_base = Fraction(1, rate)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)


def write_images(folder: Path, names: Sequence[str], shape: tuple[int, ...] = (H, W, 3)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        image = np.full(shape, 10 * k, np.uint8)
        image[0, 0] = 255  # something not flat
        assert cv2.imwrite(str(folder / name), image)


# ------------------------------------------------------------------ VideoSource
@pytest.mark.parametrize(("kind", "name"), [("lossless", "cam.mkv"), ("lossy", "cam.mp4")])
def test_video_source_basics(tmp_path: Path, kind: VideoKind, name: str) -> None:
    path = write_video(tmp_path / name, numbered_grey(10), fps=25, kind=kind)
    source = open_source(path)
    assert isinstance(source, VideoSource)
    assert isinstance(source, FrameSource)
    assert source.frame_count == 10  # mkv: counted from packets; mp4: from the container
    assert source.size == (W, H)
    assert source.rate == 25
    frames = list(source)
    assert [f.index for f in frames] == list(range(10))
    assert [f.source_index for f in frames] == list(range(10))
    assert [frame_number(f) for f in frames] == list(range(10))
    np.testing.assert_allclose([f.time_s for f in frames], np.arange(10) / 25, atol=0.0005)
    assert (frames[0].width, frames[0].height) == (W, H)
    assert frames[0].grey().shape == (H, W)
    assert frames[0].bgr().shape == (H, W, 3)
    assert source.timing_events == []
    assert list(source)[3].index == 3  # iterating again works


def test_yuv420_planes_have_half_size_chroma(tmp_path: Path) -> None:
    width, height = 70, 50  # FFmpeg pads rows of these planes (80 and 48 bytes)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (height, width, 3), dtype=np.uint8)]
    path = write_video(tmp_path / "cam.mp4", frames, fps=25, kind="lossy")
    (frame,) = list(VideoSource(path))
    assert frame.pixel_format == "yuv420p"
    assert frame.chroma_subsampling == (2, 2)
    y, u, v = frame.yuv()
    assert y.shape == (50, 70) and u.shape == (25, 35) and v.shape == (25, 35)
    assert y.dtype == u.dtype == v.dtype == np.uint8
    np.testing.assert_array_equal(frame.grey(), y)
    # the luma is the decoder's plane: limited range, as FFmpeg's own gray conversion expands it
    with av.open(str(path)) as container:
        decoded = next(container.decode(video=0))
        expanded = decoded.to_ndarray(format="gray").astype(float)
    np.testing.assert_allclose(expanded, np.clip((y - 16.0) * 255 / 219, 0, 255), atol=1.0)


def test_planes_without_copy_are_views_of_the_decoded_frame(tmp_path: Path) -> None:
    width, height = 70, 50  # padded rows: the views are not contiguous
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(3)]
    decoded = list(VideoSource(write_video(tmp_path / "cam.mp4", frames, fps=25, kind="lossy")))
    views = [frame.yuv(copy=False) for frame in decoded]
    for frame, planes in zip(decoded, views, strict=True):
        for view, copied in zip(planes, frame.yuv(), strict=True):
            np.testing.assert_array_equal(view, copied)  # each frame's own buffer, kept alive
            assert not view.flags.owndata and copied.flags.owndata
        assert np.shares_memory(frame.grey(copy=False), planes[0])
        assert not np.shares_memory(frame.grey(), planes[0])
    assert not np.array_equal(views[0][0], views[2][0])


def test_yuv444_lossless_planes(tmp_path: Path) -> None:
    frames = [np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)]
    (frame,) = list(VideoSource(write_video(tmp_path / "cam.mkv", frames, fps=25)))
    assert frame.pixel_format == "yuv444p"
    assert frame.chroma_subsampling == (1, 1)
    assert [p.shape for p in frame.yuv()] == [(H, W)] * 3
    # BT.601 limited range luma of what was written, within rounding
    b, g, r = (frames[0][:, :, i].astype(float) for i in range(3))
    luma = 16 + (65.481 * r + 128.553 * g + 24.966 * b) / 255
    np.testing.assert_allclose(frame.grey(), luma, atol=1.0)


def test_grey_video_yuv_has_neutral_chroma(tmp_path: Path) -> None:
    (frame,) = list(VideoSource(write_video(tmp_path / "ir.mkv", numbered_grey(1, 7), fps=25)))
    y, u, v = frame.yuv()
    assert frame.pixel_format == "gray"
    assert (y == 70).all() and (u == 128).all() and (v == 128).all()


def test_dropped_frame_is_reported_not_raised(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "cam.mkv"
    write_with_pts(path, [0, 1, 2, 3, 5, 6, 7, 10, 11])  # 4 and 8, 9 missing
    source = VideoSource(path)
    with caplog.at_level(logging.WARNING, logger="opticap.io.video_source"):
        frames = list(source)
    assert len(frames) == source.frame_count == 9
    events = source.timing_events
    assert [(e.kind, e.index, e.missing) for e in events] == [("dropped", 4, 1), ("dropped", 7, 2)]
    assert events[0].time_s == pytest.approx(0.2) and events[0].previous_time_s == pytest.approx(
        0.12
    )
    assert sum("dropped" in r.message for r in caplog.records) == 2
    assert "cam.mkv" in caplog.records[0].message
    # times come from the pts, not from the index
    np.testing.assert_allclose(frames[4].time_s, 5 / 25)


def test_duplicated_pts_is_reported(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "cam.mkv"
    write_with_pts(path, [0, 1, 2, 2, 3, 4])
    source = VideoSource(path)
    with caplog.at_level(logging.WARNING, logger="opticap.io.video_source"):
        frames = list(source)
    assert len(frames) == 6
    assert [(e.kind, e.index, e.missing) for e in source.timing_events] == [("duplicate", 3, 0)]
    assert any("repeats" in r.message for r in caplog.records)
    # random access by index still reaches the second of the two equal timestamps
    assert frame_number(source.read(3)) == 3
    assert frame_number(source.read(2)) == 2
    assert frame_number(source.read(4)) == 4


@pytest.mark.parametrize(("kind", "name"), [("lossless", "cam.mkv"), ("lossy", "cam.mp4")])
def test_random_access_matches_iteration(tmp_path: Path, kind: VideoKind, name: str) -> None:
    path = write_video(tmp_path / name, numbered_grey(25), fps=30, kind=kind)
    source = VideoSource(path)
    for index in (0, 17, 24, 5):
        frame = source.read(index)
        assert frame.index == index
        assert frame_number(frame) == index
        assert frame.time_s == pytest.approx(index / 30, abs=0.0005)
    part = list(source.iter_frames(start=20))
    assert [f.index for f in part] == [20, 21, 22, 23, 24]
    assert [frame_number(f) for f in part] == [20, 21, 22, 23, 24]
    assert [f.index for f in source.iter_frames(3, 6)] == [3, 4, 5]
    with pytest.raises(FrameSourceError, match="frame 25 is out of range"):
        source.read(25)


def test_rate_override(tmp_path: Path) -> None:
    path = write_video(tmp_path / "cam.mkv", numbered_grey(3), fps=25)
    source = open_source(path, rate="30000/1001")
    assert source.rate == Fraction(30000, 1001)
    assert source.read(1).time_s == pytest.approx(0.04)  # times still from the pts


def test_open_source_errors(tmp_path: Path) -> None:
    with pytest.raises(FrameSourceError, match=r"nope\.mkv: no such video file or image folder"):
        open_source(tmp_path / "nope.mkv")
    junk = tmp_path / "junk.mp4"
    junk.write_text("this is not a video")
    with pytest.raises(FrameSourceError, match=r"junk\.mp4: cannot open as a video"):
        open_source(junk)
    (tmp_path / "imgs").mkdir()
    with pytest.raises(FrameSourceError, match="imgs: an image folder needs a frame rate"):
        open_source(tmp_path / "imgs")


# ------------------------------------------------------------ ImageFolderSource
def test_image_folder_natural_order_and_times(tmp_path: Path) -> None:
    names = ["frame_1.png", "frame_2.png", "frame_10.png", "frame_11.PNG"]
    write_images(tmp_path / "cam", names)
    (tmp_path / "cam" / "notes.txt").write_text("ignored")
    source = open_source(tmp_path / "cam", rate=120)
    assert isinstance(source, ImageFolderSource)
    assert [p.name for p in source.files] == names
    assert source.frame_count == 4 and source.size == (W, H) and source.pixel_format == "bgr24"
    frames = list(source)
    assert [int(f.bgr()[1, 1, 0]) for f in frames] == [0, 10, 20, 30]  # PNG is exact
    assert [f.time_s for f in frames] == pytest.approx([0, 1 / 120, 2 / 120, 3 / 120])
    assert source.read(2).bgr()[1, 1, 0] == 20
    assert [f.index for f in source.iter_frames(1, 3)] == [1, 2]
    assert frames[0].chroma_subsampling == (1, 1)


def test_image_folder_grey_and_yuv(tmp_path: Path) -> None:
    write_images(tmp_path / "ir", ["a.png"], shape=(H, W))
    (frame,) = list(ImageFolderSource(tmp_path / "ir", 25))
    assert frame.pixel_format == "gray"
    assert frame.grey().shape == (H, W) and frame.bgr().shape == (H, W, 3)
    y, u, v = frame.yuv()
    assert (u == 128).all() and (v == 128).all()
    np.testing.assert_array_equal(y, frame.grey())
    colour = np.zeros((H, W, 3), np.uint8)
    colour[:] = (255, 0, 0)  # pure blue: Cb high, Cr low (cv2 YCrCb, full range)
    cv2.imwrite(str(tmp_path / "blue.png"), colour)
    (tmp_path / "c").mkdir()
    (tmp_path / "blue.png").rename(tmp_path / "c" / "blue.png")
    y, u, v = ImageFolderSource(tmp_path / "c", 25).read(0).yuv()
    assert int(y[0, 0]) == 29 and int(u[0, 0]) == 255 and int(v[0, 0]) == 107


def test_image_folder_errors(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrameSourceError, match="empty: the folder has no images"):
        ImageFolderSource(tmp_path / "empty", 25)
    with pytest.raises(FrameSourceError, match="no such image folder"):
        ImageFolderSource(tmp_path / "missing", 25)
    write_images(tmp_path / "mixed", ["f1.png", "f2.png"])
    cv2.imwrite(str(tmp_path / "mixed" / "f3.png"), np.zeros((H + 2, W, 3), np.uint8))
    source = ImageFolderSource(tmp_path / "mixed", 25)
    with pytest.raises(FrameSourceError, match=r"f3.png: the image is 64x50 but the first"):
        list(source)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "f1.png").write_bytes(b"not a png")
    with pytest.raises(FrameSourceError, match=r"f1\.png: cannot decode the image"):
        ImageFolderSource(tmp_path / "bad", 25)
    with pytest.raises(FrameSourceError, match="rate must be > 0"):
        ImageFolderSource(tmp_path / "mixed", 0)


def test_natural_key() -> None:
    names = ["cam_10", "cam_2", "Cam_1", "cam_02b", "cam"]
    assert sorted(names, key=natural_key) == ["cam", "Cam_1", "cam_2", "cam_02b", "cam_10"]


# ------------------------------------------------------------------- SyncedTake
def make_take(folder: Path, counts: dict[str, int], fps: int = 25) -> dict[str, VideoSource]:
    folder.mkdir(parents=True, exist_ok=True)
    return {
        name: VideoSource(write_video(folder / f"{name}.mkv", numbered_grey(n), fps=fps))
        for name, n in counts.items()
    }


def test_synced_take_yields_all_cameras_in_given_order(tmp_path: Path) -> None:
    sources = make_take(tmp_path, {"cam_10": 6, "cam_2": 6})
    take = SyncedTake(sources)
    assert take.camera_names == ("cam_10", "cam_2")
    assert len(take) == 6 and take.rate == 25
    seen = list(take)
    assert [t for t, _ in seen] == list(range(6))
    for t, group in seen:
        assert list(group) == ["cam_10", "cam_2"]
        assert all(frame.index == t and frame_number(frame) == t for frame in group.values())


def test_synced_take_count_mismatch_names_both(tmp_path: Path) -> None:
    sources = make_take(tmp_path, {"cam_0": 6, "cam_1": 5})
    with pytest.raises(FrameSourceError) as error:
        SyncedTake(sources)
    message = str(error.value)
    for part in ("cam_0", "cam_1", "cam_0.mkv", "cam_1.mkv", "5 frames", "has 6"):
        assert part in message


def test_synced_take_rate_mismatch_even_with_offsets(tmp_path: Path) -> None:
    sources = make_take(tmp_path / "a", {"cam_0": 4})
    sources |= make_take(tmp_path / "b", {"cam_1": 4}, fps=30)
    with pytest.raises(FrameSourceError, match=r"cam_1.*30 fps.*cam_0.*cam_0.mkv.*25 fps"):
        SyncedTake(sources, offsets={"cam_1": 0})


def test_synced_take_offsets_use_the_overlap(tmp_path: Path) -> None:
    sources = make_take(tmp_path, {"a": 10, "b": 8, "c": 9})
    take = SyncedTake(sources, offsets={"a": 2, "c": -1})
    # take frame t is a's frame t + 2, b's t, c's t - 1; all have one for t = 1 .. 7
    assert take.frames == range(1, 8)
    for t, group in take:
        assert frame_number(group["a"]) == t + 2
        assert frame_number(group["b"]) == t
        assert frame_number(group["c"]) == t - 1
        assert group["a"].index == t and group["a"].source_index == t + 2
    sub = SyncedTake(sources, offsets={"a": 2}, start=3, stop=5)
    assert [(t, frame_number(g["a"])) for t, g in sub] == [(3, 5), (4, 6)]
    with pytest.raises(FrameSourceError, match="'z'"):
        SyncedTake(sources, offsets={"z": 1})


def test_synced_take_from_folder(tmp_path: Path) -> None:
    make_take(tmp_path, {"cam_10": 3, "cam_2": 3})
    write_images(tmp_path / "cam_3", ["0.png", "1.png", "2.png"])
    (tmp_path / "CHARUCO").mkdir()  # a folder without images is not a camera
    (tmp_path / "CHARUCO" / "xy.csv").write_text("x,y\n")
    take = SyncedTake.from_folder(tmp_path, rate=25)
    assert take.camera_names == ("cam_2", "cam_3", "cam_10")
    assert isinstance(take.sources["cam_3"], ImageFolderSource)
    assert len(list(take)) == 3
    picked = SyncedTake.from_folder(tmp_path, camera_names=["cam_10", "cam_2"])
    assert picked.camera_names == ("cam_10", "cam_2")
    with pytest.raises(FrameSourceError, match=r"no video or image folder for camera.*'cam_7'"):
        SyncedTake.from_folder(tmp_path, camera_names=["cam_7"])
    with pytest.raises(FrameSourceError, match="needs a frame rate"):
        SyncedTake.from_folder(tmp_path)
    write_video(tmp_path / "cam_2.mp4", numbered_grey(3), fps=25, kind="lossy")
    with pytest.raises(FrameSourceError, match="'cam_2' has more than one candidate"):
        SyncedTake.from_folder(tmp_path, camera_names=["cam_2"])


# -------------------------------------------------------------------- real data
def test_real_webcam_mp4() -> None:
    path = EXTRINSIC / "cam_0.mp4"
    if not path.is_file():
        pytest.skip(f"real data not present: {path}")
    source = open_source(path)
    assert source.frame_count == 57
    assert source.size == (1280, 720)
    assert source.rate == 6
    frames = list(source)
    assert len(frames) == 57
    times = np.array([f.time_s for f in frames])
    assert np.all(np.diff(times) > 0)
    np.testing.assert_allclose(np.diff(times), 1 / 6, atol=1e-3)
    assert source.timing_events == []
    y, u, v = frames[0].yuv()
    assert y.shape == (720, 1280) and u.shape == v.shape == (360, 640)
    # bgr() by OpenCV agrees with FFmpeg's accurate conversion (mean < 0.5 level)
    decoded = frames[0]._data
    assert isinstance(decoded, av.VideoFrame)
    accurate = decoded.to_ndarray(
        format="bgr24",
        interpolation=av.video.reformatter.Interpolation.BILINEAR
        | av.video.reformatter.Interpolation.ACCURATE_RND
        | av.video.reformatter.Interpolation.FULL_CHR_H_INT,
    )
    assert np.abs(frames[0].bgr().astype(int) - accurate).mean() < 0.5
    assert frame_from_read_equals(source, frames, 40)


def frame_from_read_equals(source: FrameSource, frames: list[Frame], index: int) -> bool:
    return bool(np.array_equal(source.read(index).grey(), frames[index].grey()))


def test_real_four_camera_take() -> None:
    if not (EXTRINSIC / "cam_3.mp4").is_file():
        pytest.skip(f"real data not present: {EXTRINSIC}")
    take = SyncedTake.from_folder(EXTRINSIC, stop=2)
    assert take.camera_names == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert take.rate == 6
    assert [s.frame_count for s in take.sources.values()] == [57] * 4
    seen = list(take)
    assert [t for t, _ in seen] == [0, 1]
    assert all(f.width == 1280 and f.height == 720 for _, g in seen for f in g.values())
