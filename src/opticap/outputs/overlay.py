"""Overlay videos: each camera's frames with its blobs and the reprojected markers drawn on.

The quickest way to see why a marker went wrong: a detection that is missing
or merged, a reprojection that lands beside its blob (a calibration or
synchronisation problem), a label on the wrong marker.

- :func:`draw_overlay` draws one frame (pure: image in, new image out).
- :func:`write_overlays` streams a take through it, one H.264 video per camera
  (``overlay-<camera>.mp4``, written with :class:`opticap.io.video.VideoWriter`:
  ``yuv420p``, so ordinary players open it; temporary name, renamed when done).

What is drawn (colours BGR, antialiased, sizes in output pixels)
-----------------------------------------------------------------
- every blob of the camera: a cyan ring at its centroid, radius from its area;
  a merged blob (``BlobFlag.MERGED`` or ``count > 1``) as a magenta double ring
  with ``x<count>``;
- every present marker (status not MISSING) that reprojects into the image:
  a cross at ``camera.project(position)`` in the colour of its status
  (:data:`STATUS_COLOURS`: MEASURED green, PREDICTED yellow, FILLED_SPLINE
  orange, FILLED_RIGID pink) and its id as the label;
- a thin line in the status colour from the reprojection to the nearest blob
  within ``match_px`` (3 px in the source image; for a merged blob, within its
  radius ``sqrt(area / pi)`` if that is larger);
- a marker that reprojects into the image but has no blob within ``match_px``
  gets a red ring (:data:`UNSEEN_COLOUR`) and a red label. The camera may have
  a reason not to see it (another marker or the body in front): the ring says
  only that there is no detection where the marker should be;
- a header line on a dark strip: camera, frame, time, and the markers seen
  (with a blob) / in view (reprojecting into the image) / present, and the
  number of blobs.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import OpticapError
from opticap.io.frames import Frame, FrameSource, SyncedTake
from opticap.io.video import VideoWriter
from opticap.model.arrays import B1, F8, I8, U1
from opticap.model.blobs import BlobFlag, Blobs
from opticap.model.camera import Camera
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories
from opticap.progress import ProgressCallback

__all__ = [
    "BLOB_COLOUR",
    "MERGED_COLOUR",
    "STATUS_COLOURS",
    "UNSEEN_COLOUR",
    "OverlaySettings",
    "draw_overlay",
    "overlay_name",
    "write_overlays",
]

logger = logging.getLogger(__name__)

Colour = tuple[int, int, int]

STATUS_COLOURS: dict[Status, Colour] = {
    Status.MEASURED: (0, 255, 0),
    Status.PREDICTED: (0, 255, 255),
    Status.FILLED_SPLINE: (0, 165, 255),
    Status.FILLED_RIGID: (203, 102, 255),
}
"""BGR colour of a marker's cross and label, by :class:`~opticap.model.trajectories.Status`."""

UNSEEN_COLOUR: Colour = (0, 0, 255)
"""BGR colour of the ring and label of a marker in view with no blob near it (red)."""

BLOB_COLOUR: Colour = (255, 255, 0)
"""BGR colour of a blob's ring (cyan)."""

MERGED_COLOUR: Colour = (255, 0, 255)
"""BGR colour of a merged blob's double ring (magenta)."""

_WHITE: Colour = (255, 255, 255)
_HEADER_COLOUR: Colour = _WHITE
_SHADOW: Colour = (0, 0, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_SHIFT = 4  # cv2 sub-pixel bits: coordinates are drawn to 1/16 px
_ONE = 1 << _SHIFT


@dataclass(frozen=True)
class OverlaySettings:
    """What :func:`draw_overlay` and :func:`write_overlays` draw and how they encode.

    Attributes
    ----------
    match_px : float
        A marker's reprojection and a blob within this distance (distorted px of
        the source image) are joined by a line; a marker in view with no blob
        this close is marked unseen. Default 3.
    labels : bool
        Draw marker ids beside the crosses.
    header : bool
        Draw the header line.
    crf : int
        H.264 constant rate factor of the videos, 0..51 (default 18: thin
        coloured lines survive 4:2:0 compression).
    preset : str
        libx264 preset (default ``"veryfast"``: about twice the speed of
        ``"fast"`` at the same size for these pictures).
    """

    match_px: float = 3.0
    labels: bool = True
    header: bool = True
    crf: int = 18
    preset: str = "veryfast"

    def __post_init__(self) -> None:
        if not (isinstance(self.match_px, int | float) and math.isfinite(self.match_px)) or (
            self.match_px < 0
        ):
            raise OpticapError(f"match_px must be a finite number >= 0, got {self.match_px!r}")


def overlay_name(camera: str) -> str:
    """File name of a camera's overlay video: ``overlay-<camera>.mp4``."""
    return f"overlay-{camera}.mp4"


# ---------------------------------------------------------------------- drawing
def _output_size(size: tuple[int, int], scale: float) -> tuple[int, int]:
    width, height = size
    return max(1, round(width * scale)), max(1, round(height * scale))


def _check_scale(scale: float) -> float:
    if (
        isinstance(scale, bool)
        or not isinstance(scale, int | float | np.floating)
        or not math.isfinite(scale)
        or not 0.05 <= scale <= 16
    ):
        raise OpticapError(f"scale must be a number from 0.05 to 16, got {scale!r}")
    return float(scale)


def _fixed(xy: F8) -> list[tuple[int, int]]:
    """(N, 2) points in output pixels as cv2's fixed-point coordinates (``shift=_SHIFT``)."""
    return [(int(a), int(b)) for a, b in np.rint(xy * _ONE).astype(np.int64).tolist()]


def _text(image: U1, text: str, origin: tuple[int, int], colour: Colour, font_scale: float) -> None:
    """Text with a dark shadow, readable on bright and dark backgrounds."""
    # (a thicker dark copy as outline would not do: Hershey glyphs advance with the thickness)
    shadow = (origin[0] + 1, origin[1] + 1)
    cv2.putText(image, text, shadow, _FONT, font_scale, _SHADOW, 1, cv2.LINE_AA)
    cv2.putText(image, text, origin, _FONT, font_scale, colour, 1, cv2.LINE_AA)


def _as_bgr(image: U1, camera: Camera) -> U1:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise OpticapError(
            f"image must be a uint8 array, got {getattr(image, 'dtype', type(image).__name__)}"
        )
    expected = (camera.height, camera.width)
    if (
        image.shape[:2] != expected
        or image.ndim not in (2, 3)
        or (image.ndim == 3 and image.shape[2] not in (1, 3))
    ):
        raise OpticapError(
            f"image is {image.shape}, but camera {camera.name!r} is"
            f" {camera.width}x{camera.height}: expected ({camera.height}, {camera.width}[, 3])"
        )
    if image.ndim == 2 or image.shape[2] == 1:
        return np.asarray(cv2.cvtColor(image.reshape(expected), cv2.COLOR_GRAY2BGR), np.uint8)
    return image


@dataclass(frozen=True, eq=False)
class _Canvas:
    """The output image being drawn on, and the sizes of what is drawn, output px."""

    out: U1
    sx: float  # output over source pixels, x
    sy: float  # output over source pixels, y
    mean_s: float
    font_scale: float
    arm: float  # half-length of a cross
    thick: int

    def to_out(self, xy_px: F8) -> F8:
        """(N, 2) source pixels in output pixels."""
        # pixel centres map to pixel centres: (0, 0) is the centre of the top-left pixel
        sx, sy = self.sx, self.sy
        return np.column_stack([(xy_px[:, 0] + 0.5) * sx - 0.5, (xy_px[:, 1] + 0.5) * sy - 0.5])


def _canvas(image: U1, camera: Camera, scale: float) -> _Canvas:
    """A copy of the camera's image at the output size (enlarged by repeating pixels)."""
    bgr = _as_bgr(image, camera)
    out_w, out_h = _output_size(camera.size, scale)
    if (out_w, out_h) == camera.size:
        out = bgr.copy()
    else:
        shrink = out_w < camera.width
        interpolation = cv2.INTER_AREA if shrink else cv2.INTER_NEAREST
        out = np.asarray(cv2.resize(bgr, (out_w, out_h), interpolation=interpolation), np.uint8)
    sx, sy = out_w / camera.width, out_h / camera.height
    mean_s = math.sqrt(sx * sy)
    return _Canvas(
        out=out,
        sx=sx,
        sy=sy,
        mean_s=mean_s,
        font_scale=float(np.clip(out_w / 1800.0, 0.35, 0.7)),
        arm=max(4.0, 6.0 * min(1.0, mean_s * 2)),
        thick=2 if out_w >= 320 else 1,
    )


@dataclass(frozen=True, eq=False)
class _CameraBlobs:
    """One camera's blobs of the frame (empty without a table or without the camera)."""

    xy: F8  # (B, 2) distorted px
    area: F8  # (B,) px^2
    merged: B1  # (B,)
    count: NDArray[Any]  # (B,) markers in each blob
    given: bool  # the table has the camera: a marker without a blob is unseen


def _camera_blobs(blobs_of_frame: Blobs | None, camera: Camera) -> _CameraBlobs:
    if blobs_of_frame is not None and camera.name in blobs_of_frame.camera_names:
        own = blobs_of_frame.camera == blobs_of_frame.camera_index(camera.name)
        return _CameraBlobs(
            xy=blobs_of_frame.xy_px[own],
            area=blobs_of_frame.area[own].astype(np.float64),
            merged=((blobs_of_frame.flags[own] & int(BlobFlag.MERGED)) != 0)
            | (blobs_of_frame.count[own] > 1),
            count=blobs_of_frame.count[own],
            given=True,
        )
    return _CameraBlobs(
        xy=np.empty((0, 2)),
        area=np.empty(0),
        merged=np.zeros(0, dtype=bool),
        count=np.zeros(0, dtype=np.uint8),
        given=False,
    )


def _draw_blobs(canvas: _Canvas, blobs: _CameraBlobs) -> tuple[F8, F8]:
    """Rings at the blobs; returns their centres (output px) and radii (source px)."""
    out, merged = canvas.out, blobs.merged
    radius_src = np.where(np.isfinite(blobs.area), np.sqrt(np.nan_to_num(blobs.area) / np.pi), 0.0)
    radius = np.maximum(radius_src * canvas.mean_s + 2.5, 5.0)  # of the ring, output px
    blob_out = canvas.to_out(blobs.xy)
    blob_fx = _fixed(blob_out)
    radius_fx = np.rint(radius * _ONE).astype(np.int64).tolist()
    plain = np.flatnonzero(~merged).tolist()
    for k in plain:
        cv2.circle(out, blob_fx[k], radius_fx[k], BLOB_COLOUR, 1, cv2.LINE_AA, _SHIFT)
    for k in np.flatnonzero(merged).tolist():
        centre, r = blob_fx[k], radius_fx[k]
        cv2.circle(out, centre, r, MERGED_COLOUR, canvas.thick, cv2.LINE_AA, _SHIFT)
        cv2.circle(out, centre, r + 3 * _ONE, MERGED_COLOUR, 1, cv2.LINE_AA, _SHIFT)
        label_at = (int(blob_out[k, 0] + radius[k] + 4), int(blob_out[k, 1] + radius[k] + 4))
        _text(out, f"x{max(int(blobs.count[k]), 2)}", label_at, MERGED_COLOUR, canvas.font_scale)
    return blob_out, radius_src


def _marker_states(
    positions: ArrayLike, ids: Sequence[str] | None, status: ArrayLike | None
) -> tuple[F8, list[str], U1, B1]:
    """The checked positions (M, 3), ids, statuses (M,) and present (M,) of the markers."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise OpticapError(f"positions must be (M, 3) metres, got shape {pos.shape}")
    m = len(pos)
    marker_ids = [str(i) for i in ids] if ids is not None else [str(j) for j in range(m)]
    if len(marker_ids) != m:
        raise OpticapError(f"ids has {len(marker_ids)} entries for {m} positions")
    finite = np.isfinite(pos).all(axis=1)
    if status is None:
        st = np.where(finite, Status.MEASURED, Status.MISSING).astype(np.uint8)
    else:
        st = np.asarray(status).astype(np.uint8).reshape(-1)
        if st.shape != (m,):
            raise OpticapError(f"status has shape {st.shape} for {m} positions")
        if m and int(st.max()) >= len(Status):
            raise OpticapError(f"status has an unknown value {int(st.max())}")
    return pos, marker_ids, st, finite & (st != Status.MISSING)


def _project_markers(camera: Camera, pos: F8, present: B1) -> F8:
    """(M, 2) distorted px of the present markers; NaN for the others."""
    xy = np.full((len(pos), 2), np.nan)
    if np.count_nonzero(present):
        xy[present] = camera.project(pos[present])
        # a point far outside the view can fold back into it through the
        # distortion polynomial: keep only points whose ideal projection is near the image
        ideal = camera.project_ideal(pos[present])
        near = camera.in_image(ideal, margin=0.5 * max(camera.size))
        xy[np.flatnonzero(present)[~near]] = np.nan
    return xy


def _nearest_blobs(xy_view: F8, blobs: _CameraBlobs, radius_src: F8, match_px: float) -> I8:
    """Per marker in view, its nearest blob within the gate; -1 none."""
    nearest = np.full(len(xy_view), -1, dtype=np.int64)
    if len(xy_view) and len(blobs.xy):
        d = np.linalg.norm(xy_view[:, None, :] - blobs.xy[None, :, :], axis=2)
        # a merged blob holds markers anywhere inside it, not only at its centroid
        gate = np.where(blobs.merged, np.maximum(match_px, radius_src), match_px)
        d = np.where(d <= gate[None, :], d, np.inf)
        best = np.argmin(d, axis=1)
        ok = np.isfinite(d[np.arange(len(xy_view)), best])
        nearest[ok] = best[ok]
    return nearest


def _draw_crosses(canvas: _Canvas, marker_out: F8, st_view: U1, nearest: I8, blob_out: F8) -> None:
    """A cross per marker in view and a line to its blob, in its status's colour."""
    arm, out = canvas.arm, canvas.out
    seen = nearest >= 0
    # the four ends of each cross: (K, 4, 2), drawn per colour in one call
    ends = marker_out[:, None, :] + np.array([[-arm, 0], [arm, 0], [0, -arm], [0, arm]])
    ends_fx = np.rint(ends * _ONE).astype(np.int32)
    for value in np.unique(st_view).tolist():
        colour = STATUS_COLOURS.get(Status(value), (255, 255, 255))
        group = np.flatnonzero(st_view == value)
        links = group[seen[group]]
        if len(links):
            pairs = np.stack([marker_out[links], blob_out[nearest[links]]], axis=1)
            lines = list(np.rint(pairs * _ONE).astype(np.int32))
            cv2.polylines(out, lines, False, colour, 1, cv2.LINE_AA, _SHIFT)
        arms = list(ends_fx[group].reshape(-1, 2, 2))
        cv2.polylines(out, arms, False, colour, canvas.thick, cv2.LINE_AA, _SHIFT)


def _draw_markers(
    canvas: _Canvas,
    camera: Camera,
    blobs: _CameraBlobs,
    blob_out: F8,
    radius_src: F8,
    markers: tuple[ArrayLike, Sequence[str] | None, ArrayLike | None],
    settings: OverlaySettings,
) -> tuple[int, int, int]:
    """Crosses, links, unseen rings and labels; returns the markers seen, in view, present."""
    pos, marker_ids, st, present = _marker_states(*markers)
    n_present = int(np.count_nonzero(present))
    xy = _project_markers(camera, pos, present)
    in_view = present & camera.in_image(xy)
    n_view = int(np.count_nonzero(in_view))
    view = np.flatnonzero(in_view)
    nearest = _nearest_blobs(xy[view], blobs, radius_src, settings.match_px)
    n_seen = int(np.count_nonzero(nearest >= 0))
    marker_out = canvas.to_out(xy[view]) if len(view) else np.empty((0, 2))
    seen = nearest >= 0
    unseen = ~seen if blobs.given else np.zeros(len(view), dtype=bool)
    centre_fx = _fixed(marker_out)
    arm = canvas.arm
    ring = int(round((arm + 4) * _ONE))
    for k in np.flatnonzero(unseen).tolist():
        cv2.circle(canvas.out, centre_fx[k], ring, UNSEEN_COLOUR, 2, cv2.LINE_AA, _SHIFT)
    _draw_crosses(canvas, marker_out, st[view], nearest, blob_out)
    if settings.labels:
        origins = np.rint(marker_out + np.array([arm + 3, -arm - 2])).astype(np.int64).tolist()
        for k, j in enumerate(view.tolist()):
            colour = UNSEEN_COLOUR if unseen[k] else STATUS_COLOURS.get(Status(int(st[j])), _WHITE)
            _text(canvas.out, marker_ids[j], tuple(origins[k]), colour, canvas.font_scale)
    return n_seen, n_view, n_present


def _draw_header(canvas: _Canvas, parts: list[str]) -> None:
    """The header line on a darkened strip at the top."""
    out, font_scale = canvas.out, canvas.font_scale
    text = "  ".join(parts)
    (_, text_h), base = cv2.getTextSize(text, _FONT, font_scale, 1)
    strip = text_h + base + 6
    out[:strip] = (out[:strip].astype(np.uint16) * 2 // 5).astype(np.uint8)
    _text(out, text, (4, text_h + 3), _HEADER_COLOUR, font_scale)


def draw_overlay(
    image: U1,
    camera: Camera,
    blobs_of_frame: Blobs | None,
    positions: ArrayLike | None,
    ids: Sequence[str] | None,
    status: ArrayLike | None,
    *,
    header: str | None = None,
    scale: float = 1.0,
    settings: OverlaySettings | None = None,
) -> U1:
    """Draw one frame's blobs and reprojected markers on a camera image.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR or (H, W) uint8 grey
        The camera's frame, ``(W, H) == camera.size``. Not modified.
    camera : Camera
        Projects the markers (distorted px).
    blobs_of_frame : Blobs, optional
        This frame's blobs; only the rows of ``camera.name`` are drawn (other
        cameras' rows and a table without this camera are ignored). ``None``:
        no blobs, and no marker is marked unseen.
    positions : (M, 3) float, metres, world frame, optional
        Marker positions in this frame; NaN where missing.
    ids : sequence of M str, optional
        Marker ids, the labels.
    status : (M,) int, optional
        :class:`~opticap.model.trajectories.Status` of each marker; default MEASURED
        where the position is finite. MISSING markers are not drawn.
    header : str, optional
        Start of the header line (default: the camera name); the counts
        follow it.
    scale : float
        Output size over input size (0.05..16), e.g. 0.5 for a half-size
        video, 2 to look closely at a small image. Enlarging repeats pixels
        (nearest neighbour), so single pixels stay visible.
    settings : OverlaySettings, optional

    Returns
    -------
    (round(H * scale), round(W * scale), 3) uint8 BGR
        A new image.

    Raises
    ------
    OpticapError
        For an image of another size than the camera, or arrays whose shapes
        do not agree.

    Examples
    --------
    >>> import numpy as np
    >>> from opticap.model.camera import Camera
    >>> cam = Camera("c", (64, 48), np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]),
    ...              np.zeros(5))
    >>> out = draw_overlay(np.zeros((48, 64), np.uint8), cam, None,
    ...                    [[0.0, 0.0, 2.0]], ["M1"], [1], settings=OverlaySettings(header=False))
    >>> out.shape, (out[24, 32] > 200).tolist()   # the cross at the principal point: green
    ((48, 64, 3), [False, True, False])
    """
    settings = settings or OverlaySettings()
    scale = _check_scale(scale)
    canvas = _canvas(image, camera, scale)
    blobs = _camera_blobs(blobs_of_frame, camera)
    blob_out, radius_src = _draw_blobs(canvas, blobs)
    n_seen = n_view = n_present = 0
    if positions is not None:
        markers = (positions, ids, status)
        n_seen, n_view, n_present = _draw_markers(
            canvas, camera, blobs, blob_out, radius_src, markers, settings
        )
    if settings.header:
        title = camera.name if header is None else header
        parts = [title, f"blobs {len(blobs.xy)}"] if blobs_of_frame is not None else [title]
        if positions is not None:
            parts.append(f"markers {n_seen} seen / {n_view} in view / {n_present} present")
        _draw_header(canvas, parts)
    return canvas.out


# ---------------------------------------------------------------------- videos
@dataclass(frozen=True)
class _CameraJob:
    name: str
    source: FrameSource
    offset: int
    frames: range


def _sources(
    source: SyncedTake | Mapping[str, FrameSource] | str | Path,
) -> tuple[dict[str, FrameSource], dict[str, int], dict[str, range], bool]:
    """Per camera: source, offset (take frame 0 = source frame offset), take frames; opened?"""
    opened = False
    if isinstance(source, str | Path):
        source = SyncedTake.from_folder(source)
        opened = True
    if isinstance(source, SyncedTake):
        names = source.camera_names
        return (
            dict(source.sources),
            dict(source.offsets),
            dict.fromkeys(names, source.frames),
            opened,
        )
    if isinstance(source, Mapping):
        sources: dict[str, FrameSource] = {}
        for name, one in source.items():
            if not isinstance(one, FrameSource):
                raise OpticapError(
                    f"source of camera {name!r} is a {type(one).__name__}, not a frame source"
                )
            sources[str(name)] = one
        return (
            sources,
            dict.fromkeys(sources, 0),
            {name: range(one.frame_count) for name, one in sources.items()},
            False,
        )
    raise OpticapError(
        "source must be a SyncedTake, a mapping of camera name to frame source, or a folder"
        f" of videos, got {type(source).__name__}"
    )


def _plan(
    sources: Mapping[str, FrameSource],
    offsets: Mapping[str, int],
    available: Mapping[str, range],
    rig: Rig,
    cameras: Sequence[str] | None,
    frames: range | None,
) -> list[_CameraJob]:
    """Check everything before a file is written; one job per camera."""
    if cameras is None:
        names = list(rig.names)
    elif isinstance(cameras, str):
        names = [cameras]
    else:
        names = [str(c) for c in cameras]
    if not names:
        raise OpticapError("no cameras to write overlays for")
    if len(set(names)) != len(names):
        raise OpticapError(f"cameras repeat: {names}")
    not_in_rig = [n for n in names if n not in rig]
    if not_in_rig:
        raise OpticapError(
            f"camera(s) {', '.join(map(repr, not_in_rig))} not in the rig"
            f" (rig cameras: {', '.join(rig.names)})"
        )
    missing = [n for n in names if n not in sources]
    if missing:
        raise OpticapError(
            f"camera(s) {', '.join(map(repr, missing))} of the rig not in the frame source"
            f" (source cameras: {', '.join(sources) or 'none'})"
        )
    if frames is not None:
        if not isinstance(frames, range):
            raise OpticapError(f"frames must be a range of take frames, got {frames!r}")
        if frames.step <= 0 or len(frames) == 0:
            raise OpticapError(f"frames must be a non-empty ascending range, got {frames!r}")
    jobs = []
    for name in names:
        cam, src = rig[name], sources[name]
        if tuple(src.size) != cam.size:
            raise OpticapError(
                f"camera {name!r}: the video is {src.size[0]}x{src.size[1]} but the rig's"
                f" camera is {cam.width}x{cam.height}",
                src.path,
            )
        have = available[name]
        if frames is None:
            todo = have
        else:
            if frames.start < have.start or frames[-1] >= have.stop:
                raise OpticapError(
                    f"camera {name!r}: frames {frames.start}..{frames[-1]} are not all in the"
                    f" take's frames {have.start}..{have.stop - 1}",
                    src.path,
                )
            todo = frames
        if len(todo) == 0:
            raise OpticapError(f"camera {name!r}: the source has no frames", src.path)
        jobs.append(_CameraJob(name, src, int(offsets.get(name, 0)), todo))
    return jobs


def _frames_of(job: _CameraJob) -> Iterator[tuple[int, Frame]]:
    """``(take frame, Frame)`` for the job's frames, decoded one at a time."""
    todo = job.frames
    iterator = job.source.iter_frames(todo.start + job.offset, todo[-1] + 1 + job.offset)
    try:
        for k, frame in enumerate(iterator):
            take_frame = todo.start + k
            if (take_frame - todo.start) % todo.step == 0:
                yield take_frame, frame
    finally:
        close = getattr(iterator, "close", None)
        if close is not None:
            close()


def write_overlays(
    folder: str | Path,
    source: SyncedTake | Mapping[str, FrameSource] | str | Path,
    rig: Rig,
    *,
    blobs: Blobs | None = None,
    traj: Trajectories | None = None,
    cameras: Sequence[str] | None = None,
    frames: range | None = None,
    scale: float = 1.0,
    progress: ProgressCallback | None = None,
    settings: OverlaySettings | None = None,
) -> dict[str, Path]:
    """Write one overlay video per camera: its frames with blobs and reprojected markers.

    Parameters
    ----------
    folder : str or Path
        Where the videos go (created if missing): ``overlay-<camera>.mp4``,
        H.264 ``yuv420p`` at the take's frame rate (divided by ``frames.step``).
        An existing video of the same name is replaced when the new one is
        complete.
    source : SyncedTake, mapping of camera name to frame source, or folder
        The take's frames. A :class:`~opticap.io.frames.SyncedTake` keeps its
        offsets and frame range; a mapping is read from frame 0 of each
        source; a folder is opened with ``SyncedTake.from_folder``.
    rig : Rig
        Projects the markers; cameras by name. Each camera's size must be its
        video's.
    blobs : Blobs, optional
        The take's blobs (take frame numbers, distorted ``x, y``).
    traj : Trajectories, optional
        Markers (or tracks) to reproject; row ``frame - first_frame``.
    cameras : sequence of str, optional
        Cameras to write; default every camera of the rig.
    frames : range, optional
        Take frames to write (a step > 1 skips frames); default every frame
        of the take.
    scale : float
        Output size over the camera's size (0.05..16); an odd output width or
        height gets one black column or row (4:2:0 needs even sizes).
    progress : callable(done, total), optional
        Called after each frame written; ``total`` counts the frames of all
        cameras.
    settings : OverlaySettings, optional

    Returns
    -------
    dict of str to Path
        Camera name -> video written, in the order of ``cameras``.

    Raises
    ------
    OpticapError
        Before anything is written: a camera not in the rig or not in the
        source, a video whose size is not the rig camera's, frames outside
        the take, a bad ``scale``.

    Notes
    -----
    Frames are decoded, drawn and encoded one at a time; nothing holds the
    video in memory. Cameras are written one after another; each file
    appears only when complete.
    """
    settings = settings or OverlaySettings()
    scale = _check_scale(scale)
    sources, offsets, available, opened = _sources(source)
    try:
        jobs = _plan(sources, offsets, available, rig, cameras, frames)
        if traj is not None and jobs:
            rate = float(jobs[0].source.rate)
            if abs(traj.frame_rate - rate) > 1e-6 * rate:
                logger.warning(
                    "the trajectories are at %g Hz but the videos at %g fps", traj.frame_rate, rate
                )
        out_dir = Path(folder)
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise OpticapError(f"cannot create the folder: {error}", out_dir) from error
        total = sum(len(job.frames) for job in jobs)
        done = 0
        written: dict[str, Path] = {}

        def report() -> None:
            nonlocal done
            done += 1
            if progress is not None:
                progress("overlays", done, total)

        for job in jobs:
            written[job.name] = _write_one(
                out_dir, job, rig[job.name], blobs, traj, scale, settings, report
            )
        return written
    finally:
        if opened:
            for one in sources.values():
                close = getattr(one, "close", None)
                if close is not None:
                    close()


def _write_one(
    out_dir: Path,
    job: _CameraJob,
    camera: Camera,
    blobs: Blobs | None,
    traj: Trajectories | None,
    scale: float,
    settings: OverlaySettings,
    report: Callable[[], None],
) -> Path:
    rate = Fraction(job.source.rate)
    fps = rate / job.frames.step
    out_w, out_h = _output_size(camera.size, scale)
    even = (out_w + out_w % 2, out_h + out_h % 2)
    cam_blobs: Blobs | None = None
    if blobs is not None:
        if camera.name in blobs.camera_names:
            cam_blobs = blobs.for_camera(camera.name)
        else:
            logger.warning(
                "camera %r has no column in the blobs (cameras: %s); no blobs drawn",
                camera.name,
                ", ".join(blobs.camera_names),
            )
    path = out_dir / overlay_name(camera.name)
    started = time.perf_counter()
    with VideoWriter(
        path, fps, even, kind="lossy", crf=settings.crf, preset=settings.preset
    ) as writer:
        for take_frame, frame in _frames_of(job):
            positions = ids = status = None
            if traj is not None:
                ids = traj.marker_ids
                row = take_frame - traj.first_frame
                if 0 <= row < traj.n_frames:
                    positions, status = traj.positions[row], traj.status[row]
                else:
                    positions = np.full((traj.n_markers, 3), np.nan)
                    status = np.zeros(traj.n_markers, np.uint8)
            header = f"{camera.name}  frame {take_frame}  {float(take_frame / rate):.3f} s"
            image = frame.grey() if frame.pixel_format in ("gray", "gray8") else frame.bgr()
            drawn = draw_overlay(
                image,
                camera,
                None if cam_blobs is None else cam_blobs.for_frame(take_frame),
                positions,
                ids,
                status,
                header=header,
                scale=scale,
                settings=settings,
            )
            if drawn.shape[:2] != (even[1], even[0]):
                drawn = np.asarray(
                    cv2.copyMakeBorder(
                        drawn, 0, even[1] - out_h, 0, even[0] - out_w, cv2.BORDER_CONSTANT
                    ),
                    np.uint8,
                )
            writer.write(drawn)
            report()
    seconds = time.perf_counter() - started
    if writer.frame_count < len(job.frames):
        logger.warning(
            "%s: camera %r ended after %d of %d frames",
            job.source.path,
            camera.name,
            writer.frame_count,
            len(job.frames),
        )
    logger.info(
        "wrote %s: %d frames in %.1f s (%.1f frames/s)",
        path,
        writer.frame_count,
        seconds,
        writer.frame_count / max(seconds, 1e-9),
    )
    return path
