"""Tuning aids for the command line: preview a frame, read one, suggest thresholds.

:func:`preview` draws one frame with its mask and detections; :func:`read_frame`
reads one frame of a video or an image; :func:`suggest_thresholds` proposes
detector settings from a frame in which the user says how many markers are visible.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal, overload

import cv2
import numpy as np
from numpy.typing import NDArray

from opticap.detect.base import Detector
from opticap.detect.bright import BrightSettings
from opticap.detect.colour import ColourSettings, plane_range_of
from opticap.errors import FrameSourceError, OpticapError
from opticap.io.frames import VIDEO_SUFFIXES, Frame, open_source
from opticap.model.arrays import B1, U1
from opticap.model.blobs import BlobFlag

__all__ = ["SUGGEST_CHROMA_STEPS", "preview", "read_frame", "suggest_thresholds"]

logger = logging.getLogger(__name__)

_COLOUR_OK = (0, 255, 0)
_COLOUR_MERGED = (0, 255, 255)
_COLOUR_FLAGGED = (255, 128, 0)
_COLOUR_MASKED = (0, 0, 255)
_SHIFT = 4


def preview(frame: Frame | U1, detector: Detector, mask: B1 | None = None) -> U1:
    """One frame with its static mask and detections drawn, for tuning by eye.

    Parameters
    ----------
    frame : Frame, or (H, W, 3) BGR / (H, W) grey uint8 image
        An image is wrapped as an image-file frame (its YUV planes come from
        OpenCV's full-range conversion, see :meth:`opticap.io.frames.Frame.yuv`).
    detector : Detector
    mask : (H, W) bool, optional
        Drawn as a red tint; passed to the detector.

    Returns
    -------
    (H, W, 3) uint8
        BGR. Each blob gets a circle of its area's radius plus 3 px and a
        cross at its centre: green for a clean blob, yellow (with the count)
        for a merged one, blue for one at the border or joined from pieces,
        red for a masked one. A line of text at the top gives the number of
        blobs.
    """
    if isinstance(frame, np.ndarray):
        frame = _image_frame(frame)
    if mask is not None and mask.shape != (frame.height, frame.width):
        raise ValueError(
            f"mask: shape {mask.shape} does not match the frame ({frame.height}, {frame.width})"
        )
    blobs = detector.detect(frame, mask)
    image = frame.bgr()
    if mask is not None and mask.any():
        tinted = image.copy()
        tinted[mask] = (0.5 * tinted[mask] + 0.5 * np.array([0, 0, 255])).astype(np.uint8)
        image = tinted
        contours, _ = cv2.findContours(
            mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        cv2.drawContours(image, contours, -1, _COLOUR_MASKED, 1, cv2.LINE_AA)
    scale = 1 << _SHIFT
    for x, y, area, count, flags in zip(
        blobs.x.tolist(),
        blobs.y.tolist(),
        blobs.area.tolist(),
        blobs.count.tolist(),
        blobs.flags.tolist(),
        strict=True,
    ):
        if flags & BlobFlag.MASKED:
            colour = _COLOUR_MASKED
        elif flags & BlobFlag.MERGED or count > 1:
            colour = _COLOUR_MERGED
        elif flags & (BlobFlag.AT_BORDER | BlobFlag.SPLIT_JOINED):
            colour = _COLOUR_FLAGGED
        else:
            colour = _COLOUR_OK
        radius = float(np.sqrt(max(area, 0.0) / np.pi)) + 3.0 if np.isfinite(area) else 6.0
        centre = (round(x * scale), round(y * scale))
        cv2.circle(image, centre, round(radius * scale), colour, 1, cv2.LINE_AA, _SHIFT)
        arm = round(2 * scale)
        cv2.line(
            image,
            (centre[0] - arm, centre[1]),
            (centre[0] + arm, centre[1]),
            colour,
            1,
            cv2.LINE_AA,
            _SHIFT,
        )
        cv2.line(
            image,
            (centre[0], centre[1] - arm),
            (centre[0], centre[1] + arm),
            colour,
            1,
            cv2.LINE_AA,
            _SHIFT,
        )
        if count > 1:
            cv2.putText(
                image,
                str(count),
                (round(x + radius), round(y - radius)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                colour,
                1,
                cv2.LINE_AA,
            )
    cv2.putText(
        image,
        f"{len(blobs)} blobs",
        (4, 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return image


def _image_frame(image: U1) -> Frame:
    if (
        image.dtype != np.uint8
        or image.ndim not in (2, 3)
        or (image.ndim == 3 and image.shape[2] != 3)
    ):
        raise ValueError(
            f"frame: expected an (H, W) or (H, W, 3) uint8 image, got {image.dtype} {image.shape}"
        )
    return Frame(
        index=0,
        time_s=0.0,
        width=int(image.shape[1]),
        height=int(image.shape[0]),
        pixel_format="gray" if image.ndim == 2 else "bgr24",
        chroma_subsampling=(1, 1),
        source_index=0,
        _data=np.ascontiguousarray(image),
    )


def read_frame(path: str | Path, index: int = 0) -> Frame:
    """One frame of a video file or image folder (for preview and suggest), by index."""
    path = Path(path)
    if path.is_file() and path.suffix.lower() not in VIDEO_SUFFIXES:
        encoded = np.fromfile(path, dtype=np.uint8)
        decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR) if encoded.size else None
        if decoded is None:
            raise FrameSourceError("not an image or video opticap can read", path)
        return _image_frame(np.asarray(decoded, dtype=np.uint8))
    source = open_source(path, rate=25 if path.is_dir() else None)
    return source.read(index)


#: Minimum-chroma values tried by :func:`suggest_thresholds` for colour (analog U/V scale).
SUGGEST_CHROMA_STEPS = tuple(round(0.02 + 0.01 * k, 2) for k in range(39))


def _round_blobs(binary: NDArray[Any], min_area: float, scale: float) -> tuple[int, int, float]:
    """(round blobs of similar size, other blobs, median area px^2) of a binary image."""
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1:
        return 0, 0, float("nan")
    w = stats[1:, cv2.CC_STAT_WIDTH].astype(np.float64)
    h = stats[1:, cv2.CC_STAT_HEIGHT].astype(np.float64)
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64) * scale
    big = area >= min_area
    fill = stats[1:, cv2.CC_STAT_AREA] / (w * h)
    aspect = np.maximum(w, h) / np.minimum(w, h)
    round_ = big & (fill >= 0.5) & (aspect <= 2.0)
    if not round_.any():
        return 0, int(big.sum()), float("nan")
    median = float(np.median(area[round_]))
    similar = round_ & (area >= median / 3.0) & (area <= median * 3.0)
    return int(similar.sum()), int((big & ~similar).sum()), median


def _best_run(valid: Sequence[bool]) -> int | None:
    """Index of the middle of the longest run of True (the first such run), or None."""
    best: tuple[int, int] | None = None
    start = None
    for i, ok in enumerate([*valid, False]):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            if best is None or i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    if best is None:
        return None
    return (best[0] + best[1] - 1) // 2


@overload
def suggest_thresholds(
    frame: Frame | U1,
    n_markers: int,
    kind: Literal["bright"],
    base: ColourSettings | BrightSettings | None = None,
    mask: B1 | None = None,
) -> BrightSettings: ...


@overload
def suggest_thresholds(
    frame: Frame | U1,
    n_markers: int,
    kind: Literal["colour"],
    base: ColourSettings | BrightSettings | None = None,
    mask: B1 | None = None,
) -> ColourSettings: ...


def suggest_thresholds(
    frame: Frame | U1,
    n_markers: int,
    kind: Literal["colour", "bright"],
    base: ColourSettings | BrightSettings | None = None,
    mask: B1 | None = None,
) -> ColourSettings | BrightSettings:
    """Propose thresholds from a frame in which ``n_markers`` markers are visible.

    Tries a family of thresholds and keeps those under which the frame shows
    exactly ``n_markers`` round blobs of similar size (fill of the bounding box
    >= 0.5, aspect <= 2, areas within a factor 3 of their median; other blobs
    are allowed, as the detector's filters reject them); the suggestion is the
    middle of the widest such range of thresholds, the one with the most
    margin either way.

    Parameters
    ----------
    frame : Frame, or (H, W, 3) BGR / (H, W) grey uint8 image
    n_markers : int
        Markers wholly visible in the frame, >= 1.
    kind : {"colour", "bright"}
        ``"bright"``: the grey level (every level 1..254). ``"colour"``: the
        minimum chroma ``s`` of the orange box ``-0.436 < U < -s``,
        ``s < V < 0.436`` (analog U, V scale; the seed's box is s = 0.150),
        ``s`` in :data:`SUGGEST_CHROMA_STEPS`.
    base : ColourSettings or BrightSettings, optional
        Settings whose other fields (luma range, filters, ...) are kept.
    mask : (H, W) bool, optional
        Static mask: blobs there are not counted.

    Returns
    -------
    ColourSettings or BrightSettings

    Raises
    ------
    OpticapError
        When no threshold gives exactly ``n_markers`` such blobs; the message
        gives the counts seen.
    """
    if isinstance(n_markers, bool) or not isinstance(n_markers, int) or n_markers < 1:
        raise ValueError(f"n_markers: expected an integer >= 1, got {n_markers!r}")
    if kind not in ("colour", "bright"):
        raise ValueError(f"kind: expected 'colour' or 'bright', got {kind!r}")
    if isinstance(frame, np.ndarray):
        frame = _image_frame(frame)
    if mask is not None and mask.shape != (frame.height, frame.width):
        raise ValueError(
            f"mask: shape {mask.shape} does not match the frame ({frame.height}, {frame.width})"
        )
    counts: list[tuple[int, int]] = []
    if kind == "bright":
        settings_b = base if isinstance(base, BrightSettings) else BrightSettings()
        grey = frame.grey()
        if mask is not None:
            grey = np.where(mask, 0, grey).astype(np.uint8)
        levels = list(range(1, 255))
        min_area = max(settings_b.filters.min_area_px, 3.0)
        for level in levels:
            _, binary = cv2.threshold(grey, level, 255, cv2.THRESH_BINARY)
            good, other, _ = _round_blobs(binary, min_area, 1.0)
            counts.append((good, other))
        pick = _best_run([good == n_markers for good, _ in counts])
        if pick is None:
            raise _no_suggestion(n_markers, kind, levels, counts)
        logger.info("suggested grey threshold %d", levels[pick])
        return replace(settings_b, threshold=levels[pick])
    settings_c = base if isinstance(base, ColourSettings) else ColourSettings()
    fmt = frame.pixel_format  # full-range planes: image files and JPEG-range video
    full = fmt in ("bgr24", "gray") or fmt.startswith("yuvj")
    y, u, v = frame.yuv()
    sx = round(y.shape[1] / u.shape[1])
    sy = round(y.shape[0] / u.shape[0])
    keep = None
    if settings_c.y_range != (0.0, 1.0):
        ylo, yhi = plane_range_of(settings_c.y_range, "y", full)
        keep = cv2.inRange(np.ascontiguousarray(y[::sy, ::sx]), ylo, yhi)
    if mask is not None:
        unmasked = np.where(mask[::sy, ::sx], 0, 255).astype(np.uint8)
        keep = unmasked if keep is None else cv2.bitwise_and(keep, unmasked)
    min_area = max(settings_c.filters.min_area_px, 3.0)
    for s in SUGGEST_CHROMA_STEPS:
        ulo, uhi = plane_range_of((-0.436, -s), "u", full)
        vlo, vhi = plane_range_of((s, 0.436), "v", full)
        binary = cv2.bitwise_and(cv2.inRange(u, ulo, uhi), cv2.inRange(v, vlo, vhi))
        if keep is not None:
            binary = cv2.bitwise_and(binary, keep)
        good, other, _ = _round_blobs(binary, min_area, float(sx * sy))
        counts.append((good, other))
    pick = _best_run([good == n_markers for good, _ in counts])
    if pick is None:
        raise _no_suggestion(n_markers, kind, list(SUGGEST_CHROMA_STEPS), counts)
    s = SUGGEST_CHROMA_STEPS[pick]
    logger.info("suggested minimum chroma %.2f", s)
    return replace(settings_c, u_range=(-0.436, -s), v_range=(s, 0.436))


def _no_suggestion(
    n_markers: int, kind: str, values: Sequence[float], counts: Sequence[tuple[int, int]]
) -> OpticapError:
    seen = sorted({good for good, _ in counts})
    closest = min(range(len(counts)), key=lambda i: abs(counts[i][0] - n_markers))
    return OpticapError(
        f"no {kind} threshold gives exactly {n_markers} round blobs of similar size "
        f"(counts seen: {seen}; closest {counts[closest][0]} at {values[closest]})"
    )
