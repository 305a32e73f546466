"""Frame sources: one camera's video or image folder, and several cameras as one take.

Every later stage reads pixels through this module.

- :class:`VideoSource` reads one video file with PyAV, decoding lazily: frames
  come one at a time and a take is never loaded into memory.
- :class:`ImageFolderSource` reads a folder of images in natural order
  (``frame_2`` before ``frame_10``) at a rate the user gives.
- :func:`open_source` picks one of the two for a path.
- :class:`SyncedTake` reads several cameras together, keyed by camera name,
  with per-camera integer frame offsets.

A :class:`Frame` holds one decoded frame and converts it on request:
:meth:`Frame.bgr`, :meth:`Frame.grey` (the luma plane itself) and
:meth:`Frame.yuv` (the decoder's planes, no colour conversion).

Timing. ``Frame.time_s`` is the container's presentation time (pts times the
stream time base, in seconds, not shifted to start at zero) where the container
has one, else ``index / rate``. While iterating, a video source compares
successive presentation times: a step of more than 1.5 frame durations is a
*dropped* event (with the number of frames missing), a step of zero or less is a
*duplicate* event. The events are logged as warnings and kept in
``source.timing_events``; they are never errors, and frames are not inserted or
removed: frame indices count the frames as decoded.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Generator, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Literal, Protocol, runtime_checkable

import av
import av.error
import cv2
import numpy as np
from av.video.reformatter import ColorRange, Interpolation
from numpy.typing import NDArray

from opticap.errors import FrameSourceError
from opticap.fileio import natural_key

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "Frame",
    "FrameSource",
    "ImageFolderSource",
    "SyncedTake",
    "TimingEvent",
    "VideoSource",
    "as_rate",
    "natural_key",
    "open_source",
]

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""Image file suffixes an image folder is read from (case does not matter)."""

VIDEO_SUFFIXES: tuple[str, ...] = (".mkv", ".mp4", ".avi", ".mov")
"""Video file suffixes :meth:`SyncedTake.from_folder` looks for (case does not matter)."""

DROPPED_GAP_FRAMES = 1.5
"""A pts step larger than this many frame durations is a dropped-frame event."""

RATE_RTOL = 1e-6
"""Relative tolerance within which the frame rates of a take's cameras must agree."""

_MAX_TIMING_WARNINGS = 10

# swscale's default YUV -> RGB path is off by up to 3 levels for 4:2:0 input;
# these flags make it round correctly (about 7x slower at 720p).
_ACCURATE_SWSCALE = (
    Interpolation.BILINEAR | Interpolation.ACCURATE_RND | Interpolation.FULL_CHR_H_INT
)

# AVColorSpace values that mean the BT.601 matrix: unspecified, BT470BG, SMPTE170M.
_BT601_COLORSPACES = frozenset({2, 5, 6})

# 8-bit planar YUV formats whose planes yuv() hands out as they are.
_PLANAR_YUV8 = frozenset(
    {
        "yuv420p",
        "yuvj420p",
        "yuv422p",
        "yuvj422p",
        "yuv444p",
        "yuvj444p",
        "yuv440p",
        "yuvj440p",
        "yuv411p",
        "yuv410p",
    }
)


# ------------------------------------------------------------------------ helpers
def as_rate(
    value: Fraction | int | float | str, name: str = "rate", path: str | Path | None = None
) -> Fraction:
    """A frame rate as an exact fraction of frames per second.

    Parameters
    ----------
    value : Fraction, int, float or str
        ``25``, ``29.97``, ``Fraction(30000, 1001)`` or ``"30000/1001"``.
        A float is taken at its shortest decimal form (``29.97`` is ``2997/100``).
    name : str
        The argument's name, for the error message.
    path : str or Path, optional
        The file the rate belongs to, for the error message.

    Returns
    -------
    Fraction
        Frames per second, > 0.

    Raises
    ------
    FrameSourceError
        When the value is not a finite number > 0.

    Examples
    --------
    >>> as_rate("30000/1001"), as_rate(29.97), as_rate(120)
    (Fraction(30000, 1001), Fraction(2997, 100), Fraction(120, 1))
    """
    try:
        if isinstance(value, bool):
            raise TypeError
        if isinstance(value, float | np.floating):
            if not math.isfinite(value):
                raise ValueError
            rate = Fraction(repr(float(value)))
        elif isinstance(value, int | np.integer):
            rate = Fraction(int(value))
        else:
            rate = Fraction(value)
    except (TypeError, ValueError, ZeroDivisionError):
        raise FrameSourceError(
            f"{name} must be a number of frames per second, got {value!r}", path
        ) from None
    if rate <= 0:
        raise FrameSourceError(f"{name} must be > 0 frames per second, got {value!r}", path)
    return rate


def _plane_array(plane: av.video.plane.VideoPlane, copy: bool = True) -> NDArray[np.uint8]:
    """One 8-bit plane as a ``(height, width)`` array, row padding stripped.

    A copy, or (``copy=False``) a view of the decoder's buffer, which the view
    keeps alive (rows ``line_size`` apart: not C-contiguous where padded).
    """
    rows, line = plane.height, plane.line_size
    data = np.frombuffer(memoryview(plane), dtype=np.uint8, count=rows * line)
    view = data.reshape(rows, line)[:, : plane.width]
    return view.copy() if copy else view


def _cvt(image: NDArray[np.uint8], code: int) -> NDArray[np.uint8]:
    """``cv2.cvtColor`` typed for uint8 images."""
    return np.asarray(cv2.cvtColor(image, code), dtype=np.uint8)


def _subsampling(fmt: av.VideoFormat) -> tuple[int, int]:
    """(horizontal, vertical) chroma subsampling of a pixel format: (2, 2) for 4:2:0."""
    probe = 1024
    return probe // fmt.chroma_width(probe), probe // fmt.chroma_height(probe)


# -------------------------------------------------------------------------- Frame
@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded frame of one camera.

    Attributes
    ----------
    index : int
        0-based frame number: in the source, or in the take (after the camera's
        offset) when it comes from a :class:`SyncedTake`.
    time_s : float
        Presentation time in seconds, from the container's pts where there is
        one, else ``index / rate``.
    width, height : int
        Pixels.
    pixel_format : str
        The decoder's pixel format (FFmpeg name, e.g. ``"yuv420p"``); for an
        image file ``"bgr24"`` or ``"gray"``.
    chroma_subsampling : tuple of int
        (horizontal, vertical) chroma subsampling of :meth:`yuv`: (2, 2) for
        4:2:0, (2, 1) for 4:2:2, (1, 1) for 4:4:4.
    source_index : int
        0-based frame number in the file or folder, whatever the offsets.
    """

    index: int
    time_s: float
    width: int
    height: int
    pixel_format: str
    chroma_subsampling: tuple[int, int]
    source_index: int
    _data: av.VideoFrame | NDArray[np.uint8] = field(repr=False)

    def bgr(self) -> NDArray[np.uint8]:
        """The frame as BGR.

        Returns
        -------
        (H, W, 3) uint8
            A new array. 8-bit 4:2:0 BT.601 limited-range video (most H.264,
            untagged included) is converted by OpenCV (``COLOR_YUV2BGR_I420``,
            about 0.6 ms at 1280x720); anything else by FFmpeg's swscale with
            accurate rounding, using the colour space and range the stream is
            tagged with (about 10 ms at 1280x720). :meth:`grey` is cheaper still.
        """
        data = self._data
        if isinstance(data, np.ndarray):
            if data.ndim == 2:
                return _cvt(data, cv2.COLOR_GRAY2BGR)
            return data.copy()
        if (
            data.format.name == "yuv420p"
            and data.colorspace in _BT601_COLORSPACES
            and data.color_range != ColorRange.JPEG
            and data.width % 2 == 0
            and data.height % 2 == 0
        ):
            # OpenCV's I420 conversion is BT.601 limited range, unbiased and fast.
            planes = [_plane_array(plane).ravel() for plane in data.planes[:3]]
            i420 = np.concatenate(planes).reshape(data.height * 3 // 2, data.width)
            return _cvt(i420, cv2.COLOR_YUV2BGR_I420)
        converted = data.to_ndarray(format="bgr24", interpolation=_ACCURATE_SWSCALE)
        return np.ascontiguousarray(converted, dtype=np.uint8)

    def grey(self, copy: bool = True) -> NDArray[np.uint8]:
        """The luma plane, straight from the decoder without colour conversion.

        Parameters
        ----------
        copy : bool
            False: for 8-bit planar video, a view of the decoded frame's
            buffer instead of a copy (about 0.1 ms saved at 720x480), which
            the view keeps alive; not to be written to. Other sources are
            copied regardless.

        Returns
        -------
        (H, W) uint8
            A new array. For limited-range ("MPEG", most H.264) video the values
            are coded luma, 16 (black) to 235 (white); for ``gray`` and
            full-range video 0 to 255. Formats without a luma plane (RGB video,
            colour images) are converted with ``cv2.cvtColor(..., COLOR_BGR2GRAY)``
            (BT.601 weights); high bit-depth or packed video with swscale.
        """
        data = self._data
        if isinstance(data, np.ndarray):
            if data.ndim == 2:
                return data.copy()
            return _cvt(data, cv2.COLOR_BGR2GRAY)
        fmt = data.format
        first = fmt.components[0]
        if not fmt.is_rgb and fmt.is_planar and first.is_luma and first.bits == 8:
            return _plane_array(data.planes[0], copy)
        if fmt.is_rgb:
            return _cvt(self.bgr(), cv2.COLOR_BGR2GRAY)
        return _plane_array(data.reformat(format="gray").planes[0])

    def yuv(
        self, copy: bool = True
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]]:
        """The Y, U (Cb) and V (Cr) planes.

        Parameters
        ----------
        copy : bool
            False: for 8-bit planar YUV video, views of the decoded frame's
            buffers instead of copies (about 0.3 ms saved at 720x480), which
            the views keep alive; not to be written to. Other sources are
            copied regardless.

        Returns
        -------
        y : (H, W) uint8
        u, v : (ceil(H / sy), ceil(W / sx)) uint8
            ``(sx, sy) = chroma_subsampling``: half size for 4:2:0.

        Notes
        -----
        For 8-bit planar YUV video (``yuv420p``, ``yuv444p``, ...) these are
        the decoder's planes as they are, padding stripped. ``gray`` video
        gives its luma with full-size chroma planes of 128. Other formats (RGB,
        NV12, high bit depth) are converted by swscale to 8-bit planar YUV of
        the same subsampling. For image files the planes come from
        ``cv2.cvtColor(bgr, COLOR_BGR2YCrCb)``: BT.601 full range ("JPEG"),
        4:4:4; grey images give chroma planes of 128.
        """
        data = self._data
        if isinstance(data, np.ndarray):
            if data.ndim == 2:
                neutral = np.full_like(data, 128)
                return data.copy(), neutral, neutral.copy()
            ycrcb = _cvt(data, cv2.COLOR_BGR2YCrCb)
            return (
                np.ascontiguousarray(ycrcb[:, :, 0]),
                np.ascontiguousarray(ycrcb[:, :, 2]),
                np.ascontiguousarray(ycrcb[:, :, 1]),
            )
        name = data.format.name
        if name == "gray":
            luma = _plane_array(data.planes[0], copy)
            neutral = np.full_like(luma, 128)
            return luma, neutral, neutral.copy()
        if name not in _PLANAR_YUV8:
            target = {(2, 2): "yuv420p", (2, 1): "yuv422p"}.get(self.chroma_subsampling, "yuv444p")
            data = data.reformat(format=target)
        y, u, v = (_plane_array(plane, copy) for plane in data.planes[:3])
        return y, u, v


@dataclass(frozen=True)
class TimingEvent:
    """A dropped or duplicated frame found from a video's presentation times.

    Attributes
    ----------
    kind : {"dropped", "duplicate"}
        ``"dropped"``: the step from the previous frame is more than 1.5 frame
        durations; ``"duplicate"``: the presentation time did not increase.
    index : int
        Source frame index of the frame after the gap, or of the duplicate.
    time_s : float
        Its presentation time, seconds.
    previous_time_s : float
        The presentation time of the frame before it, seconds.
    missing : int
        Frames missing in the gap (``round(step * rate) - 1``, at least 1); 0 for
        a duplicate.
    """

    kind: Literal["dropped", "duplicate"]
    index: int
    time_s: float
    previous_time_s: float
    missing: int


# ------------------------------------------------------------------ FrameSource
@runtime_checkable
class FrameSource(Protocol):
    """What every frame source offers (:class:`VideoSource`, :class:`ImageFolderSource`)."""

    @property
    def path(self) -> Path:
        """The video file or image folder."""
        ...

    @property
    def rate(self) -> Fraction:
        """Frames per second."""
        ...

    @property
    def frame_count(self) -> int:
        """Number of frames."""
        ...

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        ...

    @property
    def timing_events(self) -> list[TimingEvent]:
        """Dropped and duplicated frames seen in the latest iteration."""
        ...

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Frames ``start`` to ``stop - 1``, one at a time."""
        ...

    def read(self, index: int) -> Frame:
        """One frame by index."""
        ...

    def __iter__(self) -> Iterator[Frame]: ...


def _check_range(start: int, stop: int | None, path: Path) -> None:
    if isinstance(start, bool) or not isinstance(start, int | np.integer) or start < 0:
        raise FrameSourceError(f"start must be a frame index >= 0, got {start!r}", path)
    if stop is not None and (
        isinstance(stop, bool) or not isinstance(stop, int | np.integer) or stop < start
    ):
        raise FrameSourceError(f"stop must be a frame index >= start ({start}), got {stop!r}", path)


# -------------------------------------------------------------------- VideoSource
class VideoSource:
    """One camera's video file, read with PyAV.

    Parameters
    ----------
    path : str or Path
        A video file FFmpeg can read (``.mkv``, ``.mp4``, ``.avi``, ``.mov``, ...).
        The first video stream is used.
    rate : Fraction, int, float or str, optional
        Frames per second to use instead of the container's (for cameras that
        write a wrong rate). Times still come from the pts.

    Attributes
    ----------
    path : Path
    rate : Fraction
        Frames per second: the stream's average rate, else FFmpeg's guess.
    size : tuple of int
        (width, height) in pixels.
    pixel_format : str
        The decoder's pixel format, e.g. ``"yuv420p"``.
    timing_events : list of TimingEvent
        Dropped and duplicated frames found in the latest iteration (empty
        before the first).

    Raises
    ------
    FrameSourceError
        When the file is missing, FFmpeg cannot open it, it has no video stream
        or no frame rate.

    Notes
    -----
    ``frame_count`` is the stream's frame count where the container stores
    one (MP4, MOV); otherwise (Matroska, many AVI) the packets are counted once,
    which reads the file but decodes nothing. Each iteration opens the file
    afresh, so a source can be iterated several times; there is nothing to close.
    """

    def __init__(self, path: str | Path, rate: Fraction | int | float | str | None = None) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FrameSourceError("no such video file", self.path)
        if not self.path.is_file():
            raise FrameSourceError("not a file; a video source needs a video file", self.path)
        container = self._open()
        try:
            if not container.streams.video:
                raise FrameSourceError("the file has no video stream", self.path)
            stream = container.streams.video[0]
            context = stream.codec_context
            self.size: tuple[int, int] = (int(context.width), int(context.height))
            self.pixel_format: str = context.pix_fmt or "unknown"
            self._stream_frames = int(stream.frames or 0)
            self._time_base: Fraction | None = stream.time_base
            container_rate = stream.average_rate or stream.guessed_rate
        finally:
            container.close()
        if rate is not None:
            self.rate: Fraction = as_rate(rate, "rate", self.path)
        elif container_rate:
            self.rate = Fraction(container_rate)
        else:
            raise FrameSourceError(
                "the video stream has no frame rate; give the rate explicitly", self.path
            )
        if self.size[0] <= 0 or self.size[1] <= 0:
            raise FrameSourceError(f"the video stream has no frame size ({self.size})", self.path)
        self.timing_events: list[TimingEvent] = []
        self._pts_index: list[int] | None = None
        self._counted: int | None = None

    def __repr__(self) -> str:
        return f"VideoSource({str(self.path)!r}, rate={self.rate}, size={self.size})"

    def _open(self) -> av.container.InputContainer:
        try:
            return av.open(str(self.path), "r")
        except av.error.FFmpegError as error:
            reason = getattr(error, "strerror", None) or str(error)
            raise FrameSourceError(f"cannot open as a video: {reason}", self.path) from error

    # ---------------------------------------------------------------- counting
    def _scan(self) -> int:
        """Read all packets once (no decoding): the frame count, and the sorted pts."""
        if self._counted is not None:
            return self._counted
        container = self._open()
        count, pts_values, all_pts = 0, [], True
        try:
            stream = container.streams.video[0]
            for packet in container.demux(stream):
                if packet.size == 0:  # the demuxer's end-of-stream marker
                    continue
                count += 1
                if packet.pts is None:
                    all_pts = False
                else:
                    pts_values.append(int(packet.pts))
        except av.error.FFmpegError as error:
            raise FrameSourceError(
                f"cannot read the video's packets: {error}", self.path
            ) from error
        finally:
            container.close()
        self._counted = count
        self._pts_index = sorted(pts_values) if all_pts else None
        return count

    @property
    def frame_count(self) -> int:
        """Number of frames: from the container, else counted (see Notes)."""
        if self._stream_frames > 0:
            return self._stream_frames
        return self._scan()

    # --------------------------------------------------------------- decoding
    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Decode frames ``start`` to ``stop - 1`` (all by default), one at a time.

        Parameters
        ----------
        start : int
            First frame index; the source seeks to the key frame before it
            where the pts allow, else decodes from the beginning.
        stop : int, optional
            One past the last frame index.

        Yields
        ------
        Frame
            With ``index == source_index``.

        Raises
        ------
        FrameSourceError
            When the video cannot be decoded.
        """
        _check_range(start, stop, self.path)
        events: list[TimingEvent] = []
        self.timing_events = events
        return self._frames(int(start), None if stop is None else int(stop), events)

    def read(self, index: int) -> Frame:
        """Decode one frame by index (seek, then decode).

        Raises
        ------
        FrameSourceError
            When ``index`` is not in ``0 .. frame_count - 1`` or cannot be decoded.
        """
        count = self.frame_count
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise FrameSourceError(f"frame index must be an integer, got {index!r}", self.path)
        if not 0 <= index < count:
            raise FrameSourceError(f"frame {index} is out of range ({count} frames)", self.path)
        frames = self._frames(int(index), int(index) + 1, None)
        try:
            frame = next(frames, None)
        finally:
            frames.close()
        if frame is None:
            raise FrameSourceError(f"frame {index} could not be decoded", self.path)
        return frame

    def _frames(
        self, start: int, stop: int | None, events: list[TimingEvent] | None
    ) -> Generator[Frame, None, None]:
        if stop is not None and stop <= start:
            return
        container = self._open()
        index = start
        previous: Fraction | None = None
        duration = 1 / self.rate
        try:
            for av_frame in self._decode_from(container, start):
                if av_frame.pts is not None and self._time_base is not None:
                    time = av_frame.pts * self._time_base
                else:
                    time = index * duration
                if events is not None and previous is not None:
                    self._check_timing(events, index, time, previous, duration)
                previous = time
                fmt = av_frame.format
                yield Frame(
                    index=index,
                    time_s=float(time),
                    width=int(av_frame.width),
                    height=int(av_frame.height),
                    pixel_format=fmt.name,
                    chroma_subsampling=_subsampling(fmt),
                    source_index=index,
                    _data=av_frame,
                )
                index += 1
                if stop is not None and index >= stop:
                    break  # before decoding one frame too many
        except av.error.FFmpegError as error:
            raise FrameSourceError(
                f"cannot decode frame near {index}: {error}", self.path
            ) from error
        finally:
            container.close()
        if events and len(events) > _MAX_TIMING_WARNINGS:
            dropped = sum(e.missing for e in events if e.kind == "dropped")
            duplicates = sum(e.kind == "duplicate" for e in events)
            logger.warning(
                "%s: %d timing events in all: %d frames dropped, %d duplicated",
                self.path,
                len(events),
                dropped,
                duplicates,
            )

    def _decode_from(
        self, container: av.container.InputContainer, start: int
    ) -> Iterator[av.VideoFrame]:
        """Decoded frames of ``container`` from frame ``start`` on."""
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        if start == 0:
            yield from container.decode(stream)
            return
        self._scan()
        pts_index = self._pts_index
        if pts_index is None or start >= len(pts_index):
            # No pts to seek by: decode from the beginning and drop frames.
            for k, av_frame in enumerate(container.decode(stream)):
                if k >= start:
                    yield av_frame
            return
        target = pts_index[start]
        equal_before = start - bisect.bisect_left(pts_index, target)
        container.seek(target, stream=stream, backward=True, any_frame=False)
        started = False
        for av_frame in container.decode(stream):
            if not started:
                if av_frame.pts is None or av_frame.pts > target:
                    break  # the seek overshot, or no pts: fall back below
                if av_frame.pts < target:
                    continue
                if equal_before > 0:
                    equal_before -= 1
                    continue
                started = True
            yield av_frame
        if started:
            return
        logger.debug("%s: seeking to frame %d failed; decoding from the start", self.path, start)
        container.seek(0, stream=stream, backward=True, any_frame=False)
        for k, av_frame in enumerate(container.decode(stream)):
            if k >= start:
                yield av_frame

    def _check_timing(
        self,
        events: list[TimingEvent],
        index: int,
        time: Fraction,
        previous: Fraction,
        duration: Fraction,
    ) -> None:
        step = time - previous
        if step <= 0:
            event = TimingEvent("duplicate", index, float(time), float(previous), 0)
        elif step > DROPPED_GAP_FRAMES * duration:
            missing = max(1, round(step / duration) - 1)
            event = TimingEvent("dropped", index, float(time), float(previous), missing)
        else:
            return
        events.append(event)
        if len(events) <= _MAX_TIMING_WARNINGS:
            if event.kind == "dropped":
                logger.warning(
                    "%s: about %d frame(s) dropped before frame %d (%.4f s after %.4f s)",
                    self.path,
                    event.missing,
                    index,
                    event.time_s,
                    event.previous_time_s,
                )
            else:
                logger.warning(
                    "%s: frame %d repeats or goes back in time (%.4f s after %.4f s)",
                    self.path,
                    index,
                    event.time_s,
                    event.previous_time_s,
                )
            if len(events) == _MAX_TIMING_WARNINGS:
                logger.warning("%s: further timing events are not logged one by one", self.path)

    def close(self) -> None:
        """Nothing to release (each iteration opens and closes the file); for symmetry."""

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


# ------------------------------------------------------------- ImageFolderSource
def _read_image(path: Path) -> NDArray[np.uint8]:
    """An image file as (H, W) grey or (H, W, 3) BGR uint8; alpha is dropped."""
    try:
        encoded = np.fromfile(path, dtype=np.uint8)
    except OSError as error:
        raise FrameSourceError(f"cannot read the image: {error}", path) from error
    decoded = cv2.imdecode(encoded, cv2.IMREAD_UNCHANGED) if encoded.size else None
    if decoded is None:
        raise FrameSourceError("cannot decode the image", path)
    if decoded.dtype != np.uint8:
        raise FrameSourceError(
            f"the image is {decoded.dtype}; only 8-bit images are supported", path
        )
    image: NDArray[np.uint8] = np.asarray(decoded, dtype=np.uint8)
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            image = image[:, :, 0]
        elif channels == 4:
            image = _cvt(image, cv2.COLOR_BGRA2BGR)
        elif channels != 3:
            raise FrameSourceError(f"the image has {channels} channels", path)
    return np.ascontiguousarray(image, dtype=np.uint8)


class ImageFolderSource:
    """One camera's frames as a folder of image files.

    Parameters
    ----------
    folder : str or Path
        A folder of images (``.png .jpg .jpeg .bmp .tif .tiff``, any case),
        taken in natural order of their names (``frame_2`` before ``frame_10``).
        Hidden files (names starting with ``.``) are skipped.
    rate : Fraction, int, float or str
        Frames per second; frame ``k`` is at ``k / rate`` seconds.

    Attributes
    ----------
    path : Path
        The folder.
    files : tuple of Path
        The images, in frame order.
    rate : Fraction
    size : tuple of int
        (width, height) of the first image; every image must have it.
    pixel_format : str
        ``"bgr24"`` or ``"gray"``, of the first image.
    timing_events : list of TimingEvent
        Always empty (images carry no timestamps).

    Raises
    ------
    FrameSourceError
        When the folder is missing, holds no images, the rate is invalid, or
        the first image cannot be read. An image of another size than the first,
        or one that cannot be read, is an error naming it when it is reached.
    """

    def __init__(self, folder: str | Path, rate: Fraction | int | float | str) -> None:
        self.path = Path(folder)
        if not self.path.exists():
            raise FrameSourceError("no such image folder", self.path)
        if not self.path.is_dir():
            raise FrameSourceError("not a folder of images", self.path)
        self.rate: Fraction = as_rate(rate, "rate", self.path)
        self.files: tuple[Path, ...] = tuple(
            sorted(
                (
                    p
                    for p in self.path.iterdir()
                    if p.suffix.lower() in IMAGE_SUFFIXES
                    and not p.name.startswith(".")
                    and p.is_file()
                ),
                key=lambda p: natural_key(p.name),
            )
        )
        if not self.files:
            raise FrameSourceError(
                f"the folder has no images ({' '.join(IMAGE_SUFFIXES)})", self.path
            )
        first = _read_image(self.files[0])
        self.size: tuple[int, int] = (int(first.shape[1]), int(first.shape[0]))
        self.pixel_format: str = "gray" if first.ndim == 2 else "bgr24"
        self.timing_events: list[TimingEvent] = []

    def __repr__(self) -> str:
        return (
            f"ImageFolderSource({str(self.path)!r}, rate={self.rate}, "
            f"{len(self.files)} images, size={self.size})"
        )

    @property
    def frame_count(self) -> int:
        """Number of images."""
        return len(self.files)

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Read images ``start`` to ``stop - 1`` (all by default), one at a time.

        Yields
        ------
        Frame
            ``time_s = index / rate``.

        Raises
        ------
        FrameSourceError
            For an image that cannot be read or has another size than the first.
        """
        _check_range(start, stop, self.path)
        end = len(self.files) if stop is None else min(int(stop), len(self.files))
        return (self._frame(k) for k in range(int(start), end))

    def read(self, index: int) -> Frame:
        """Read one image by index.

        Raises
        ------
        FrameSourceError
            When ``index`` is not in ``0 .. frame_count - 1``, or for a bad image.
        """
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise FrameSourceError(f"frame index must be an integer, got {index!r}", self.path)
        if not 0 <= index < len(self.files):
            raise FrameSourceError(
                f"frame {index} is out of range ({len(self.files)} images)", self.path
            )
        return self._frame(int(index))

    def _frame(self, index: int) -> Frame:
        file = self.files[index]
        image = _read_image(file)
        size = (int(image.shape[1]), int(image.shape[0]))
        if size != self.size:
            raise FrameSourceError(
                f"the image is {size[0]}x{size[1]} but the first image of the folder "
                f"({self.files[0].name}) is {self.size[0]}x{self.size[1]}",
                file,
            )
        return Frame(
            index=index,
            time_s=float(index / self.rate),
            width=size[0],
            height=size[1],
            pixel_format="gray" if image.ndim == 2 else "bgr24",
            chroma_subsampling=(1, 1),
            source_index=index,
            _data=image,
        )

    def close(self) -> None:
        """Nothing to release; for symmetry with other sources."""

    def __enter__(self) -> ImageFolderSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def open_source(
    path: str | Path, rate: Fraction | int | float | str | None = None
) -> VideoSource | ImageFolderSource:
    """Open a video file or an image folder as a frame source.

    Parameters
    ----------
    path : str or Path
        A video file (-> :class:`VideoSource`) or a folder of images
        (-> :class:`ImageFolderSource`).
    rate : Fraction, int, float or str, optional
        Frames per second: required for a folder; for a video it replaces the
        container's rate.

    Raises
    ------
    FrameSourceError
        When the path does not exist, FFmpeg cannot open the file, or a folder
        is given without a rate.
    """
    path = Path(path)
    if path.is_dir():
        if rate is None:
            raise FrameSourceError("an image folder needs a frame rate (frames per second)", path)
        return ImageFolderSource(path, rate)
    if path.is_file():
        return VideoSource(path, rate)
    raise FrameSourceError("no such video file or image folder", path)


# -------------------------------------------------------------------- SyncedTake
class SyncedTake:
    """Several cameras read together as one synchronized take.

    Parameters
    ----------
    sources : mapping of str to FrameSource
        Camera name -> source; the order given is kept.
    offsets : mapping of str to int, optional
        Camera name -> integer frame offset: offset ``k`` means the camera's
        frame ``k`` is take frame 0 (so take frame ``t`` is the camera's frame
        ``t + k``). Cameras not named get 0. Negative offsets are allowed (the
        camera started late); take frames where some camera has no frame are
        left out.
    start, stop : int, optional
        Restrict the take to frames ``start .. stop - 1`` (take frame numbers).

    Attributes
    ----------
    camera_names : tuple of str
    rate : Fraction
        The common frame rate.
    frames : range
        The take frame numbers that iteration yields.

    Raises
    ------
    FrameSourceError
        Before anything is decoded: when the cameras' rates differ (relative
        1e-6), or, without offsets, their frame counts differ; the message names
        both cameras, files and numbers. With offsets the take is the overlap.

    Notes
    -----
    Frames are paired by decoded frame number, not by time: a dropped frame in
    one camera (see ``source.timing_events``) shifts its later frames.
    """

    def __init__(
        self,
        sources: Mapping[str, FrameSource],
        offsets: Mapping[str, int] | None = None,
        start: int = 0,
        stop: int | None = None,
    ) -> None:
        if not sources:
            raise FrameSourceError("a take needs at least one camera")
        self.sources: dict[str, FrameSource] = dict(sources)
        self.camera_names: tuple[str, ...] = tuple(self.sources)
        given_offsets = dict(offsets or {})
        unknown = [name for name in given_offsets if name not in self.sources]
        if unknown:
            raise FrameSourceError(
                f"offsets name camera(s) {', '.join(map(repr, unknown))} that the take does not"
                f" have (cameras: {', '.join(self.camera_names)})"
            )
        for name, offset in given_offsets.items():
            if isinstance(offset, bool) or not isinstance(offset, int | np.integer):
                raise FrameSourceError(
                    f"offset of camera {name!r} must be a whole number of frames, got {offset!r}",
                    self.sources[name].path,
                )
        self.offsets: dict[str, int] = {
            name: int(given_offsets.get(name, 0)) for name in self.camera_names
        }

        first_name = self.camera_names[0]
        first = self.sources[first_name]
        self.rate: Fraction = first.rate
        for name in self.camera_names[1:]:
            source = self.sources[name]
            if abs(source.rate - first.rate) > RATE_RTOL * first.rate:
                raise FrameSourceError(
                    f"camera {name!r} runs at {float(source.rate):.6g} fps ({source.rate}) but"
                    f" camera {first_name!r} ({first.path}) at {float(first.rate):.6g} fps"
                    f" ({first.rate})",
                    source.path,
                )
        counts = {name: self.sources[name].frame_count for name in self.camera_names}
        if offsets is None:
            for name in self.camera_names[1:]:
                if counts[name] != counts[first_name]:
                    raise FrameSourceError(
                        f"camera {name!r} has {counts[name]} frames but camera {first_name!r}"
                        f" ({first.path}) has {counts[first_name]}; give offsets to use the"
                        " overlap",
                        self.sources[name].path,
                    )
        if isinstance(start, bool) or not isinstance(start, int | np.integer) or start < 0:
            raise FrameSourceError(f"start must be a take frame >= 0, got {start!r}")
        if stop is not None and (
            isinstance(stop, bool) or not isinstance(stop, int | np.integer) or stop < start
        ):
            raise FrameSourceError(f"stop must be a take frame >= start ({start}), got {stop!r}")
        begin = max(max(-k for k in self.offsets.values()), int(start))
        end = min(counts[name] - self.offsets[name] for name in self.camera_names)
        if stop is not None:
            end = min(end, int(stop))
        self.frames: range = range(begin, max(begin, end))
        if not self.frames:
            logger.warning(
                "the take has no frames where all cameras have one (counts %s, offsets %s)",
                counts,
                self.offsets,
            )

    def __repr__(self) -> str:
        return (
            f"SyncedTake(cameras={list(self.camera_names)}, rate={self.rate}, "
            f"frames={self.frames.start}..{self.frames.stop - 1})"
        )

    @property
    def frame_count(self) -> int:
        """Number of take frames that iteration yields."""
        return len(self.frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[tuple[int, dict[str, Frame]]]:
        """Yield ``(take_frame, {camera_name: Frame})`` for every take frame.

        Each ``Frame.index`` is the take frame; ``Frame.source_index`` the
        camera's own frame number. Iteration stops early, with a warning, if a
        source has fewer frames than it said.
        """
        if not self.frames:
            return
        iterators = {
            name: self.sources[name].iter_frames(
                self.frames.start + self.offsets[name], self.frames.stop + self.offsets[name]
            )
            for name in self.camera_names
        }
        try:
            for take_index in self.frames:
                group: dict[str, Frame] = {}
                for name, iterator in iterators.items():
                    frame = next(iterator, None)
                    if frame is None:
                        logger.warning(
                            "%s: camera %r ended at take frame %d, before the %d frames expected",
                            self.sources[name].path,
                            name,
                            take_index,
                            self.frames.stop,
                        )
                        return
                    group[name] = replace(frame, index=take_index)
                yield take_index, group
        finally:
            for iterator in iterators.values():
                close = getattr(iterator, "close", None)
                if close is not None:
                    close()

    @classmethod
    def from_folder(
        cls,
        videos_dir: str | Path,
        camera_names: Sequence[str] | None = None,
        rate: Fraction | int | float | str | None = None,
        offsets: Mapping[str, int] | None = None,
        start: int = 0,
        stop: int | None = None,
    ) -> SyncedTake:
        """Find one video (or image sub-folder) per camera in a folder.

        Parameters
        ----------
        videos_dir : str or Path
            Holds ``<camera>.mkv|.mp4|.avi|.mov`` files and/or ``<camera>/``
            folders of images.
        camera_names : sequence of str, optional
            The cameras to take, in this order. Default: every video and every
            sub-folder that holds images, in natural order of the names.
        rate : Fraction, int, float or str, optional
            Frames per second: required for image folders; for videos it
            replaces the containers' rates.
        offsets, start, stop
            As for :class:`SyncedTake`.

        Raises
        ------
        FrameSourceError
            When the folder is missing, holds no cameras, a named camera is not
            there, or a camera has more than one candidate.
        """
        folder = Path(videos_dir)
        if not folder.is_dir():
            raise FrameSourceError("no such folder of videos", folder)
        candidates: dict[str, list[Path]] = {}
        for entry in folder.iterdir():
            if entry.name.startswith("."):
                continue
            if entry.is_file() and entry.suffix.lower() in VIDEO_SUFFIXES:
                candidates.setdefault(entry.stem, []).append(entry)
            elif entry.is_dir() and any(
                p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
                for p in entry.iterdir()
            ):
                candidates.setdefault(entry.name, []).append(entry)
        if camera_names is None:
            names = sorted(candidates, key=natural_key)
            if not names:
                raise FrameSourceError(
                    f"no camera videos ({' '.join(VIDEO_SUFFIXES)}) or image folders found", folder
                )
        else:
            names = list(camera_names)
            if len(set(names)) != len(names):
                raise FrameSourceError(f"camera names repeat: {names}", folder)
            missing = [name for name in names if name not in candidates]
            if missing:
                raise FrameSourceError(
                    f"no video or image folder for camera(s) {', '.join(map(repr, missing))}"
                    f" (found: {', '.join(sorted(candidates, key=natural_key)) or 'none'})",
                    folder,
                )
        sources: dict[str, FrameSource] = {}
        for name in names:
            paths = sorted(candidates[name], key=lambda p: natural_key(p.name))
            if len(paths) > 1:
                raise FrameSourceError(
                    f"camera {name!r} has more than one candidate: "
                    f"{', '.join(p.name for p in paths)}",
                    folder,
                )
            sources[name] = open_source(paths[0], rate)
        logger.info("take in %s: cameras %s", folder, ", ".join(names))
        return cls(sources, offsets=offsets, start=start, stop=stop)
