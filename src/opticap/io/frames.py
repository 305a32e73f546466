"""Frame sources: one camera's video or image folder, and several cameras as one take.

Every later stage reads pixels through this module.

- :class:`VideoSource` reads one video file with PyAV, decoding lazily: frames
  come one at a time and a take is never loaded into memory.
- :class:`ImageFolderSource` reads a folder of images in natural order
  (``frame_2`` before ``frame_10``) at a rate the user gives.
- :func:`open_source` picks one of the two for a path.
- :class:`SyncedTake` reads several cameras together, keyed by camera name,
  with per-camera integer frame offsets.

By concern: :mod:`opticap.io.frame` (:class:`Frame` and its conversions),
:mod:`opticap.io.source` (the :class:`FrameSource` interface, rates, timing
events), :mod:`opticap.io.video_source`, :mod:`opticap.io.image_folder`; this
module opens a source for a path and synchronises several.

A :class:`Frame` holds one decoded frame and converts it on request:
:meth:`Frame.bgr`, :meth:`Frame.grey` (the luma plane itself) and
:meth:`Frame.yuv` (the decoder's planes, no colour conversion).

Timing (presentation times, dropped and duplicated frames): see
:mod:`opticap.io.video_source`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import numpy as np

from opticap.errors import FrameSourceError
from opticap.fileio import natural_key
from opticap.io.frame import Frame
from opticap.io.image_folder import IMAGE_SUFFIXES, ImageFolderSource
from opticap.io.source import FrameSource, TimingEvent, as_rate
from opticap.io.video_source import DROPPED_GAP_FRAMES as DROPPED_GAP_FRAMES
from opticap.io.video_source import VideoSource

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

VIDEO_SUFFIXES: tuple[str, ...] = (".mkv", ".mp4", ".avi", ".mov")
"""Video file suffixes :meth:`SyncedTake.from_folder` looks for (case does not matter)."""

RATE_RTOL = 1e-6
"""Relative tolerance within which the frame rates of a take's cameras must agree."""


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
