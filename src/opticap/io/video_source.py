"""A camera's video file as a frame source, decoded lazily with PyAV.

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
from collections.abc import Generator, Iterator
from fractions import Fraction
from pathlib import Path

import av
import av.error

from opticap.errors import FrameSourceError
from opticap.io.frame import Frame, subsampling_of
from opticap.io.source import NothingToClose, TimingEvent, as_rate, check_index, check_range

__all__ = ["DROPPED_GAP_FRAMES", "VideoSource"]

logger = logging.getLogger(__name__)

DROPPED_GAP_FRAMES = 1.5
"""A pts step larger than this many frame durations is a dropped-frame event."""

_MAX_TIMING_WARNINGS = 10


class VideoSource(NothingToClose):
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
        check_range(start, stop, self.path)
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
        check_index(index, self.frame_count, "frames", self.path)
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
                    chroma_subsampling=subsampling_of(fmt),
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
