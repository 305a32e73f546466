"""Static masks: image regions where a blob sits through most of a take (lamps, reflections).

A mask is an (H, W) bool image per camera, True where detections are ignored.
:func:`find_static_mask` builds one from the blob centres of a first detection
pass (all frames, or a sample spread over the take); :func:`save_mask_png` and
:func:`load_mask_png` store it as a black-and-white PNG (white = masked) that
the user can correct in any paint program.

The rule
--------
A place is *static* when, in at least ``min_fraction`` of the frames given, a
blob centre lies within ``tolerance_px`` of it. Every static place is masked
with a disc of ``radius_px`` around it. A real marker that stands still for
that share of the frames is masked too: build the mask from a take (or a
sample of frames) in which the performer moves, or raise ``min_fraction``;
markers that move more than ``tolerance_px`` between most frames never vote
for one place often enough.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike

from opticap.errors import DataFileError
from opticap.fileio import write_bytes
from opticap.io.image_folder import decode_image
from opticap.model.arrays import B1, U1
from opticap.model.blobs import Blobs

__all__ = ["find_static_mask", "load_mask_png", "mask_from_blobs", "save_mask_png"]

logger = logging.getLogger(__name__)


def _check_size(image_size: tuple[int, int]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size: expected (width, height), got {image_size!r}") from None
    if width <= 0 or height <= 0:
        raise ValueError(f"image_size: expected positive (width, height), got {image_size!r}")
    return width, height


def _disc(radius_px: float) -> U1:
    r = max(0, int(np.ceil(radius_px - 0.5)))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= radius_px * radius_px).astype(np.uint8)


def find_static_mask(
    blob_positions_per_frame: Sequence[ArrayLike],
    image_size: tuple[int, int],
    min_fraction: float = 0.8,
    radius_px: float = 8.0,
    tolerance_px: float = 1.5,
) -> B1:
    """Mask the places where a blob sits in most frames.

    Parameters
    ----------
    blob_positions_per_frame : sequence of (N_f, 2) float arrays
        Blob centres ``(x, y)`` in distorted pixels (centre of the top-left
        pixel is (0, 0)), one array per frame; a frame without blobs is an
        empty ``(0, 2)`` array and still counts as a frame.
    image_size : (width, height)
        Pixels.
    min_fraction : float
        Share of the frames (0 < f <= 1) in which a blob must be at a place
        for the place to be masked.
    radius_px : float
        Radius of the disc masked around each static place, px: make it at
        least the radius of the largest reflection plus its blur.
    tolerance_px : float
        How far, px, a blob centre may wander (noise, sub-pixel jitter) and
        still count as the same place.

    Returns
    -------
    (H, W) bool
        True where masked. All False when no frames are given.

    Notes
    -----
    Each frame votes once for every pixel within ``tolerance_px`` of one of
    its blobs (and for the pixel nearest to each blob); pixels with at least
    ``ceil(min_fraction * frames)`` votes are static, and the mask is the
    static pixels grown by ``radius_px``. Cost: a few small-window operations
    per blob; no full-image work per frame.
    """
    width, height = _check_size(image_size)
    if not 0.0 < float(min_fraction) <= 1.0:
        raise ValueError(f"min_fraction: expected 0 < f <= 1, got {min_fraction!r}")
    if not (np.isfinite(radius_px) and radius_px >= 0):
        raise ValueError(f"radius_px: expected a finite value >= 0, got {radius_px!r}")
    if not (np.isfinite(tolerance_px) and tolerance_px >= 0):
        raise ValueError(f"tolerance_px: expected a finite value >= 0, got {tolerance_px!r}")
    n_frames = len(blob_positions_per_frame)
    mask = np.zeros((height, width), dtype=np.bool_)
    if n_frames == 0:
        return mask
    votes = np.zeros((height, width), dtype=np.uint32)
    stamp = np.full((height, width), -1, dtype=np.int64)  # last frame that voted per pixel
    r_tol = max(0, int(np.ceil(tolerance_px)))
    for k, positions in enumerate(blob_positions_per_frame):
        xy = np.asarray(positions, dtype=np.float64)
        if xy.size == 0:
            continue
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(
                f"blob_positions_per_frame[{k}]: expected shape (N, 2), got {xy.shape}"
            )
        for x, y in xy[np.all(np.isfinite(xy), axis=1)]:
            cx, cy = round(float(x)), round(float(y))
            x0, x1 = max(0, cx - r_tol), min(width, cx + r_tol + 1)
            y0, y1 = max(0, cy - r_tol), min(height, cy + r_tol + 1)
            if x0 >= x1 or y0 >= y1:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1]
            near = (xx - x) ** 2 + (yy - y) ** 2 <= tolerance_px * tolerance_px
            if x0 <= cx < x1 and y0 <= cy < y1:
                near[cy - y0, cx - x0] = True  # the nearest pixel always votes
            roi_stamp = stamp[y0:y1, x0:x1]
            new = near & (roi_stamp != k)  # one vote per frame and pixel
            votes[y0:y1, x0:x1] += new
            roi_stamp[new] = k
    need = int(np.ceil(float(min_fraction) * n_frames - 1e-9))
    static = (votes >= max(1, need)).astype(np.uint8)
    if not static.any():
        return mask
    grown = cv2.dilate(static, _disc(radius_px)) if radius_px > 0 else static
    mask = grown.astype(np.bool_)
    n_places = cv2.connectedComponents(static)[0] - 1
    logger.info(
        "static mask: %d place(s) with a blob in >= %d of %d frames, %d px masked",
        n_places,
        need,
        n_frames,
        int(mask.sum()),
    )
    return mask


def mask_from_blobs(
    blobs: Blobs,
    camera: str,
    image_size: tuple[int, int],
    frames: Sequence[int] | None = None,
    *,
    min_fraction: float = 0.8,
    radius_px: float = 8.0,
    tolerance_px: float = 1.5,
) -> B1:
    """:func:`find_static_mask` for one camera of a Blobs table (a first detection pass).

    Parameters
    ----------
    blobs : Blobs
        Detections of the take (or of a sample of its frames).
    camera : str
        Camera name, one of ``blobs.camera_names``.
    image_size : (width, height)
        The camera's frame size, px.
    frames : sequence of int, optional
        The frames that were detected (frames without blobs count too).
        Default: every frame from the table's first to its last frame.
    min_fraction, radius_px, tolerance_px
        As for :func:`find_static_mask`.

    Returns
    -------
    (H, W) bool
        True where masked.
    """
    if camera not in blobs.camera_names:
        raise ValueError(f"camera: {camera!r} is not in the table's {list(blobs.camera_names)}")
    c = blobs.camera_names.index(camera)
    rows = blobs.camera == c
    frame = blobs.frame[rows]
    xy = np.stack([blobs.x[rows], blobs.y[rows]], axis=1)
    if frames is None:
        all_frames = (
            np.arange(int(blobs.frame.min()), int(blobs.frame.max()) + 1)
            if len(blobs)
            else np.zeros(0, np.int64)
        )
    else:
        all_frames = np.unique(np.asarray(frames, dtype=np.int64))
    order = np.argsort(frame, kind="stable")
    frame, xy = frame[order], xy[order]
    lo = np.searchsorted(frame, all_frames, side="left")
    hi = np.searchsorted(frame, all_frames, side="right")
    per_frame = [xy[a:b] for a, b in zip(lo.tolist(), hi.tolist(), strict=True)]
    return find_static_mask(per_frame, image_size, min_fraction, radius_px, tolerance_px)


def save_mask_png(mask: ArrayLike, path: str | Path) -> Path:
    """Write a mask as an 8-bit grey PNG, white (255) = masked, black (0) = kept, atomically.

    Parameters
    ----------
    mask : (H, W) bool
    path : str or Path
        Written to a temporary name in the same folder, then renamed.

    Returns
    -------
    Path
        The file written.
    """
    arr = np.asarray(mask)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"mask: expected a non-empty (H, W) array, got shape {arr.shape}")
    if arr.dtype != np.bool_:
        raise ValueError(f"mask: expected a bool array, got dtype {arr.dtype}")
    ok, encoded = cv2.imencode(".png", np.where(arr, 255, 0).astype(np.uint8))
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise DataFileError("cannot encode the mask as PNG", path)
    return write_bytes(path, encoded.tobytes())


def load_mask_png(path: str | Path, size: tuple[int, int] | None = None) -> B1:
    """Read a mask image: light pixels (grey level >= 128) are masked.

    Parameters
    ----------
    path : str or Path
        A PNG (or any image OpenCV reads) in grey, colour or with alpha, as a
        paint program may save it; colour is reduced to its grey level and
        fully transparent pixels count as not masked.
    size : (width, height), optional
        The camera's frame size; a mask of another size is refused.

    Returns
    -------
    (H, W) bool
        True where masked.

    Raises
    ------
    DataFileError
        Naming the file: missing, not an image, or of the wrong size.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError("no such mask image", path)
    try:
        image = decode_image(path)
    except OSError as error:
        raise DataFileError(f"cannot read the mask image: {error}", path) from error
    if image is None:
        raise DataFileError("not an image OpenCV can read (expected a PNG mask)", path)
    if image.dtype == np.uint16:
        image = (np.asarray(image, np.uint16) // 256).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise DataFileError(f"unsupported mask image type {image.dtype} (expected 8-bit)", path)
    alpha = None
    if image.ndim == 3 and image.shape[2] == 4:
        alpha = image[:, :, 3]
        image = image[:, :, :3]
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    mask = image >= 128
    if alpha is not None:
        mask &= alpha > 0
    height, width = mask.shape
    if size is not None:
        want_w, want_h = _check_size(size)
        if (width, height) != (want_w, want_h):
            raise DataFileError(
                f"the mask is {width}x{height} px but the camera's frames are {want_w}x{want_h} px",
                path,
            )
    return mask
