"""Write videos: lossless FFV1 in Matroska, or lossy H.264 in MP4.

The synthetic renderer writes its camera views with this module; the frame
sources in :mod:`opticap.io.frames` read them back.

Two kinds of video:

``"lossless"``
    FFV1 in Matroska (``.mkv``), or with ``lossless_codec="h264"`` H.264 at
    qp 0 (x264's lossless mode: the same decoded planes, cheaper to encode).
    Colour frames are stored as ``yuv444p`` (no chroma subsampling; BT.601,
    limited range: reading back ``bgr()`` is within 2 grey levels of what was
    written) or, with FFV1 and ``pixel_format="bgr0"``, as RGB (bit exact).
    Grey frames (infrared cameras) come back bit exact.
``"lossy"``
    H.264 (libx264) in MP4 (``.mp4``; ``.mkv`` and ``.mov`` work too),
    ``yuv420p``, constant rate factor ``crf`` (default 20; users record with
    18..23; any 0..51 is accepted), preset ``fast``. Colour is BT.601 limited
    range. Grey frames go into the luma plane as they are, with neutral chroma
    and the stream tagged full range, so that ``Frame.grey()`` gives back the
    written values (up to compression).

Frame ``k`` has presentation time ``k / fps``: pts ``k`` in time base ``1 / fps``.
MP4 keeps that exactly; Matroska stores milliseconds, so times read back from a
``.mkv`` are rounded to the nearest millisecond.

A video is written to a hidden temporary file in the destination folder and
renamed over the destination only when it was closed successfully, so that an
interrupted run never leaves a half-written video.
"""

from __future__ import annotations

import logging
import os
import secrets
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Literal, cast, get_args

import av
import av.error
import numpy as np
from av.video.reformatter import ColorRange, Colorspace, Interpolation

from opticap.errors import OpticapError
from opticap.io.frames import as_rate
from opticap.model.arrays import U1

__all__ = ["LOSSLESS_PIXEL_FORMATS", "LosslessCodec", "VideoKind", "VideoWriter", "write_video"]

logger = logging.getLogger(__name__)

VideoKind = Literal["lossless", "lossy"]
LosslessCodec = Literal["ffv1", "h264"]

LOSSLESS_PIXEL_FORMATS: tuple[str, ...] = ("yuv444p", "bgr0")
"""Pixel formats offered for lossless colour video (``gray`` is used for grey)."""

_X264_PRESETS = (
    "ultrafast",
    "superfast",
    "veryfast",
    "faster",
    "fast",
    "medium",
    "slow",
    "slower",
    "veryslow",
)

# Without ACCURATE_RND swscale's BGR -> 4:2:0 conversion is biased by 1-3 levels.
_ACCURATE_SWSCALE = Interpolation.BILINEAR | Interpolation.ACCURATE_RND

_CONTAINER_FORMATS = {".mkv": "matroska", ".mp4": "mp4", ".mov": "mov"}
_SUFFIXES: dict[str, tuple[str, ...]] = {"lossless": (".mkv",), "lossy": (".mp4", ".mkv", ".mov")}


class VideoWriter:
    """Write one camera's frames to a video file, one frame at a time.

    Use it as a context manager: the file appears under ``path`` when the
    ``with`` block ends normally; if the block raises, the temporary file is
    deleted and nothing is left behind.

    Parameters
    ----------
    path : str or Path
        The video to write. Its suffix picks the container: ``.mkv`` for
        ``kind="lossless"``; ``.mp4`` (or ``.mkv``, ``.mov``) for ``"lossy"``.
        The folder must exist. An existing file is replaced on close.
    fps : Fraction, int, float or str
        Frame rate in frames per second, e.g. ``25``, ``120``,
        ``Fraction(30000, 1001)`` or ``"30000/1001"``.
    size : tuple of int
        ``(width, height)`` of every frame in pixels. Lossy (4:2:0) video needs
        both even.
    kind : {"lossless", "lossy"}
        FFV1 in Matroska, or H.264 (see the module docstring).
    crf : int
        H.264 constant rate factor, 0..51 (lower is better; 18..23 is what
        users record with). Ignored for lossless video.
    grey : bool
        Frames are ``(H, W) uint8`` greyscale instead of ``(H, W, 3)`` BGR.
    pixel_format : str, optional
        Lossless colour only: ``"yuv444p"`` (default) or ``"bgr0"`` (exact RGB).
    preset : str
        libx264 speed preset for lossy video (default ``"fast"``).
    lossless_codec : {"ffv1", "h264"}
        Lossless video as FFV1 (default, the archival standard) or as H.264 at
        qp 0 (x264's lossless mode, preset ultrafast: about 2.5 times cheaper to
        encode at the same size), ``yuv444p`` or ``gray``; not with ``bgr0``.

    Raises
    ------
    OpticapError
        For an invalid setting, a suffix that does not fit the kind, or a
        folder that does not exist or cannot be written.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = pathlib.Path(folder) / "cam0.mkv"
    ...     with VideoWriter(path, fps=25, size=(64, 48), grey=True) as writer:
    ...         for k in range(3):
    ...             writer.write(np.full((48, 64), 10 * k, dtype=np.uint8))
    ...     print(writer.frame_count, path.is_file())
    3 True
    """

    def __init__(
        self,
        path: str | Path,
        fps: Fraction | int | float | str,
        size: tuple[int, int],
        kind: VideoKind = "lossless",
        crf: int = 20,
        grey: bool = False,
        pixel_format: str | None = None,
        preset: str = "fast",
        lossless_codec: LosslessCodec = "ffv1",
    ) -> None:
        self.path = Path(path)
        self.fps = as_rate(fps, "fps", self.path)
        self.kind: VideoKind = _check_kind(kind, self.path)
        self.size = _check_size(size, self.path)
        self.grey = bool(grey)
        if lossless_codec not in get_args(LosslessCodec):
            raise OpticapError(
                f"lossless_codec must be 'ffv1' or 'h264', got {lossless_codec!r}", self.path
            )
        self.lossless_codec: LosslessCodec = lossless_codec
        self.crf = _check_crf(crf, self.path)
        if preset not in _X264_PRESETS:
            raise OpticapError(f"preset must be one of {', '.join(_X264_PRESETS)}, got {preset!r}")
        self.pixel_format = _pick_pixel_format(self.kind, self.grey, pixel_format, self.path)
        if self.lossless_codec == "h264" and self.pixel_format == "bgr0":
            raise OpticapError("lossless H.264 stores yuv444p or gray, not bgr0", self.path)
        width, height = self.size
        if self.pixel_format == "yuv420p" and (width % 2 or height % 2):
            raise OpticapError(
                f"lossy (4:2:0) video needs an even width and height, got {width}x{height}",
                self.path,
            )
        suffix = self.path.suffix.lower()
        if suffix not in _SUFFIXES[self.kind]:
            raise OpticapError(
                f"a {self.kind} video must end in {' or '.join(_SUFFIXES[self.kind])},"
                f" got {self.path.suffix or 'no suffix'!r}",
                self.path,
            )
        folder = self.path.parent
        if not folder.is_dir():
            raise OpticapError("the folder to write the video into does not exist", folder)

        self.frame_count = 0
        self._closed = False
        self._time_base = 1 / self.fps
        # A fresh hidden name in the same folder (not mkstemp: it would make the video 0600).
        self._tmp_path = folder / f".{self.path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"
        try:
            self._container = av.open(str(self._tmp_path), "w", format=_CONTAINER_FORMATS[suffix])
        except (av.error.FFmpegError, OSError) as error:
            self._tmp_path.unlink(missing_ok=True)
            raise OpticapError(f"cannot start writing the video: {error}", self.path) from error
        try:
            self._stream = self._add_stream(preset)
        except (av.error.FFmpegError, ValueError) as error:
            self._closed = True
            self._container.close()
            self._tmp_path.unlink(missing_ok=True)
            raise OpticapError(
                f"cannot set up the {self.kind} encoder: {error}", self.path
            ) from error
        logger.debug(
            "writing %s: %s %s %s at %s fps",
            self.path,
            self.kind,
            self.pixel_format,
            self.size,
            self.fps,
        )

    def _add_stream(self, preset: str) -> av.VideoStream:
        if self.kind == "lossless" and self.lossless_codec == "h264":
            # qp 0 is x264's mathematically lossless mode; ultrafast keeps it cheap.
            codec, options = "libx264", {"qp": "0", "preset": "ultrafast"}
        elif self.kind == "lossless":
            # Level 3 allows slice threading and stores a CRC per slice.
            codec, options = "ffv1", {"level": "3", "slicecrc": "1"}
        else:
            codec, options = "libx264", {"crf": str(self.crf), "preset": preset}
        stream = cast(
            av.VideoStream, self._container.add_stream(codec, rate=self.fps, options=options)
        )
        stream.width, stream.height = self.size
        stream.pix_fmt = self.pixel_format
        stream.time_base = self._time_base
        context = stream.codec_context
        context.time_base = self._time_base
        if self.pixel_format in ("yuv444p", "yuv420p"):
            context.colorspace = Colorspace.ITU601
            full = self.grey  # grey goes into the luma plane untouched, see _grey_frame
            context.color_range = ColorRange.JPEG if full else ColorRange.MPEG
        elif self.pixel_format == "gray":
            context.color_range = ColorRange.JPEG
        return stream

    # ------------------------------------------------------------------ writing
    def write(self, frame: U1) -> None:
        """Append one frame.

        Parameters
        ----------
        frame : (H, W, 3) uint8 BGR, or (H, W) uint8 for a grey writer
            ``(H, W)`` must match ``size`` (``W, H``).

        Raises
        ------
        OpticapError
            When the frame is not a uint8 array of the expected shape.
        """
        self._check_open()
        width, height = self.size
        expected = (height, width) if self.grey else (height, width, 3)
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != expected:
            got = (
                f"{frame.shape} {frame.dtype}"
                if isinstance(frame, np.ndarray)
                else type(frame).__name__
            )
            what = "grey" if self.grey else "BGR"
            raise OpticapError(
                f"frame {self.frame_count} is {got}; expected a {expected} uint8 {what} array"
                f" for this {width}x{height} video",
                self.path,
            )
        if self.grey:
            if self.pixel_format == "gray":
                av_frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="gray")
            else:
                neutral = np.full(((height + 1) // 2, (width + 1) // 2), 128, dtype=np.uint8)
                av_frame = _frame_from_planes((frame, neutral, neutral), "yuv420p", width, height)
                av_frame.color_range = ColorRange.JPEG
        else:
            bgr = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="bgr24")
            if self.pixel_format == "bgr0":
                av_frame = bgr.reformat(format="bgr0")
            else:
                av_frame = bgr.reformat(
                    format=self.pixel_format,
                    src_colorspace=Colorspace.ITU601,
                    dst_colorspace=Colorspace.ITU601,
                    dst_color_range=ColorRange.MPEG,
                    # only 4:2:0 needs it; for 4:4:4 it changes nothing and costs 2x
                    interpolation=_ACCURATE_SWSCALE if self.pixel_format == "yuv420p" else None,
                )
                av_frame.colorspace = Colorspace.ITU601
        self._encode(av_frame)

    def write_yuv(self, y: U1, u: U1, v: U1) -> None:
        """Append one colour frame given as Y, U (Cb) and V (Cr) planes, skipping BGR.

        The planes are stored as they are: BT.601, limited range (black is
        Y = 16, white Y = 235, neutral chroma 128), which is what this writer
        produces from BGR.

        Parameters
        ----------
        y : (H, W) uint8
        u, v : (H, W) uint8 for ``yuv444p`` (lossless), (ceil(H/2), ceil(W/2)) uint8
            for ``yuv420p`` (lossy)

        Raises
        ------
        OpticapError
            For planes of the wrong shape or dtype, or a grey or ``bgr0`` writer.
        """
        self._check_open()
        if self.grey or self.pixel_format not in ("yuv444p", "yuv420p"):
            raise OpticapError(
                f"write_yuv needs a yuv444p or yuv420p colour video, this one is "
                f"{'grey ' if self.grey else ''}{self.pixel_format}",
                self.path,
            )
        width, height = self.size
        if self.pixel_format == "yuv444p":
            chroma = (height, width)
        else:
            chroma = ((height + 1) // 2, (width + 1) // 2)
        for name, plane, shape in (("y", y, (height, width)), ("u", u, chroma), ("v", v, chroma)):
            if not isinstance(plane, np.ndarray) or plane.dtype != np.uint8 or plane.shape != shape:
                got = (
                    f"{plane.shape} {plane.dtype}"
                    if isinstance(plane, np.ndarray)
                    else type(plane).__name__
                )
                raise OpticapError(
                    f"frame {self.frame_count}: plane {name} is {got}; expected {shape} uint8"
                    f" for {self.pixel_format} {width}x{height}",
                    self.path,
                )
        av_frame = _frame_from_planes((y, u, v), self.pixel_format, width, height)
        av_frame.colorspace = Colorspace.ITU601
        av_frame.color_range = ColorRange.MPEG
        self._encode(av_frame)

    def _encode(self, av_frame: av.VideoFrame) -> None:
        av_frame.pts = self.frame_count
        av_frame.time_base = self._time_base
        try:
            for packet in self._stream.encode(av_frame):
                self._container.mux(packet)
        except av.error.FFmpegError as error:
            self.abort()
            raise OpticapError(
                f"cannot write frame {self.frame_count}: {error}", self.path
            ) from error
        self.frame_count += 1

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"the video writer for {self.path} is closed")

    # ------------------------------------------------------------------ closing
    @property
    def closed(self) -> bool:
        """Whether :meth:`close` or :meth:`abort` has been called."""
        return self._closed

    def close(self) -> Path:
        """Finish the video and rename it to ``path``; calling it again does nothing.

        Returns
        -------
        Path
            The video written.

        Raises
        ------
        OpticapError
            When no frame was written (nothing is left behind) or the encoder or
            the disk fails.
        """
        if self._closed:
            return self.path
        if self.frame_count == 0:
            self.abort()
            raise OpticapError("no frames were written; the video was not created", self.path)
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
            self._container.close()
        except av.error.FFmpegError as error:
            self.abort()
            raise OpticapError(f"cannot finish the video: {error}", self.path) from error
        self._closed = True
        try:
            os.replace(self._tmp_path, self.path)
        except OSError as error:
            self._tmp_path.unlink(missing_ok=True)
            raise OpticapError(
                f"cannot move the finished video into place: {error}", self.path
            ) from error
        logger.info("wrote %s: %d frames at %s fps", self.path, self.frame_count, self.fps)
        return self.path

    def abort(self) -> None:
        """Stop writing and delete the temporary file; ``path`` is left untouched."""
        if self._closed:
            return
        self._closed = True
        try:
            self._container.close()
        except av.error.FFmpegError:
            logger.debug("error while closing an aborted video %s", self._tmp_path, exc_info=True)
        self._tmp_path.unlink(missing_ok=True)
        logger.debug("aborted writing %s", self.path)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_video(
    path: str | Path,
    frames: Iterable[U1],
    fps: Fraction | int | float | str,
    kind: VideoKind = "lossless",
    crf: int = 20,
    grey: bool | None = None,
    pixel_format: str | None = None,
    preset: str = "fast",
) -> Path:
    """Write all ``frames`` to a video; the size comes from the first frame.

    Parameters
    ----------
    path : str or Path
        The video to write (see :class:`VideoWriter` for suffixes).
    frames : iterable of (H, W, 3) uint8 BGR or (H, W) uint8 grey arrays
        Consumed one at a time; all of the same shape.
    fps : Fraction, int, float or str
        Frames per second.
    kind, crf, pixel_format, preset
        As for :class:`VideoWriter`.
    grey : bool, optional
        Default: grey when the first frame is two-dimensional.

    Returns
    -------
    Path
        ``path``, once the last frame is in it (until then the frames go to a
        temporary file beside it).

    Raises
    ------
    OpticapError
        When there are no frames, or for anything :class:`VideoWriter` rejects.
    """
    iterator = iter(frames)
    first = next(iterator, None)
    if first is None:
        raise OpticapError("no frames to write", path)
    if not isinstance(first, np.ndarray) or first.ndim not in (2, 3):
        raise OpticapError(
            f"frames must be (H, W, 3) or (H, W) uint8 arrays, the first is "
            f"{getattr(first, 'shape', type(first).__name__)}",
            path,
        )
    is_grey = first.ndim == 2 if grey is None else grey
    size = (int(first.shape[1]), int(first.shape[0]))
    with VideoWriter(path, fps, size, kind, crf, is_grey, pixel_format, preset) as writer:
        writer.write(first)
        for frame in iterator:
            writer.write(frame)
    return writer.path


# ---------------------------------------------------------------------- helpers
def _check_kind(kind: str, path: Path) -> VideoKind:
    if kind not in get_args(VideoKind):
        raise OpticapError(f"kind must be 'lossless' or 'lossy', got {kind!r}", path)
    return kind  # type: ignore[return-value]


def _check_size(size: tuple[int, int], path: Path) -> tuple[int, int]:
    try:
        width, height = (int(s) for s in size)
        ok = (width, height) == tuple(size) and width > 0 and height > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise OpticapError(f"size must be (width, height) in whole pixels > 0, got {size!r}", path)
    return width, height


def _check_crf(crf: int, path: Path) -> int:
    if isinstance(crf, bool) or not isinstance(crf, int | np.integer) or not 0 <= crf <= 51:
        raise OpticapError(f"crf must be a whole number from 0 to 51, got {crf!r}", path)
    return int(crf)


def _pick_pixel_format(kind: str, grey: bool, pixel_format: str | None, path: Path) -> str:
    if kind == "lossy":
        allowed: tuple[str, ...]
        default, allowed = "yuv420p", ("yuv420p",)
    elif grey:
        default, allowed = "gray", ("gray",)
    else:
        default, allowed = "yuv444p", LOSSLESS_PIXEL_FORMATS
    if pixel_format is None:
        return default
    if pixel_format not in allowed:
        what = f"{kind} {'grey' if grey else 'colour'} video"
        raise OpticapError(
            f"pixel_format {pixel_format!r} is not offered for {what}; use {' or '.join(allowed)}",
            path,
        )
    return pixel_format


def _frame_from_planes(
    planes: tuple[U1, ...], pixel_format: str, width: int, height: int
) -> av.VideoFrame:
    """An ``av.VideoFrame`` of 8-bit planar ``pixel_format`` with ``planes`` copied in."""
    av_frame = av.VideoFrame(width, height, pixel_format)
    for plane, values in zip(av_frame.planes, planes, strict=True):
        rows, cols = values.shape
        buffer = np.frombuffer(memoryview(plane), dtype=np.uint8, count=plane.line_size * rows)
        buffer.reshape(rows, plane.line_size)[:, :cols] = values
    return av_frame
