"""Blob candidates, sub-pixel centres and the filters that turn candidates into blobs.

Both detectors (:mod:`~opticap.detect.colour`, :mod:`~opticap.detect.bright`)
threshold a plane into a binary image and :func:`collect_candidates` finds its
components (outer contours with ``cv2.findContours``, ~30x cheaper than
``cv2.connectedComponentsWithStats`` on a whole frame; each component's small
ROI, its box grown by a few pixels, is then labelled on its own) and hands each
ROI to :func:`weighted_centre`: the centre is the centroid of a *weight*
(colour distance or intensity above the local background), not the binary
mean. The resulting :class:`Candidates` go through :func:`filter_candidates`:

1. static mask: candidates whose centre falls on a masked pixel are dropped
   (or kept and flagged MASKED);
2. absolute area limits;
3. joining split pieces (blur, interlacing): pieces closer than
   ``join_distance`` marker diameters whose areas add up to about one marker;
4. area relative to a reference: the running median of the single-marker
   areas of recent frames (:class:`AreaHistory`), or this frame's median (before
   there is a history, or when this frame has 5 or more candidates and its median
   is outside the area limits of the history's: a history formed on distractors
   alone must not lock the markers out);
5. shape: fill ratio of the bounding box and elongation from second moments;
6. merged blobs: ``count`` estimated from the area ratio and the elongation;
7. image border: AT_BORDER for blobs whose box touches the border.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from opticap.blobs import BlobFlag
from opticap.detect.base import FrameBlobs

__all__ = [
    "AreaHistory",
    "Candidates",
    "FilterSettings",
    "collect_candidates",
    "filter_candidates",
    "largest_area_px",
    "plane_border_median",
    "weighted_centre",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FilterSettings:
    """Which candidates become blobs.

    Attributes
    ----------
    min_area_px, max_area_px : float
        Absolute limits on the binary area, px^2 (full-resolution pixels).
    min_area_ratio : float
        Smallest area relative to the reference (median single-marker area).
    max_markers : int
        Largest number of markers a merged blob may hold; blobs with an area
        ratio above ``max_markers + 0.5`` are rejected (room objects, skin).
    merge_ratio : float
        Area ratio from which a blob counts as merged (``count = round(ratio)``).
    merge_elongation : float
        Elongation (ratio of the second-moment axes) from which a blob of area
        ratio >= 1.25 counts as two markers.
    max_elongation : float
        Largest elongation of a single-marker blob (motion blur stretches them).
    min_fill : float
        Smallest ``area / (box width * box height)``; a disc has 0.785.
    join_distance : float
        Split pieces closer than this many marker diameters are joined.
    join_max_ratio : float
        Joined pieces must add up to at most this area ratio.
    border_px : int
        Boxes within this many pixels of the image edge are flagged AT_BORDER.
    keep_masked : bool
        Keep masked candidates, flagged MASKED, instead of dropping them.
    history : int
        Frames in the running median of the reference area.
    """

    min_area_px: float = 3.0
    max_area_px: float = 20000.0
    min_area_ratio: float = 0.25
    max_markers: int = 4
    merge_ratio: float = 1.6
    merge_elongation: float = 1.8
    max_elongation: float = 3.0
    min_fill: float = 0.4
    join_distance: float = 1.0
    join_max_ratio: float = 1.4
    border_px: int = 1
    keep_masked: bool = False
    history: int = 25

    def __post_init__(self) -> None:
        if not 0 <= self.min_area_px <= self.max_area_px:
            raise ValueError(
                f"need 0 <= min_area_px <= max_area_px, got {self.min_area_px}, {self.max_area_px}"
            )
        if self.max_markers < 1 or self.history < 1:
            raise ValueError("max_markers and history must be >= 1")
        if not 0 <= self.min_fill <= 1:
            raise ValueError(f"min_fill must be in 0..1, got {self.min_fill}")

    def to_dict(self) -> dict[str, Any]:
        """Plain values for a TOML table."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> FilterSettings:
        """Settings from :meth:`to_dict`'s layout; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown filter settings {unknown}; known: {sorted(known)}")
        return cls(**values)


@dataclass(frozen=True)
class Candidates:
    """Thresholded components of one frame with their weighted centres.

    Attributes
    ----------
    x, y : (N,) float64
        Weighted centres, full-resolution distorted pixels.
    area : (N,) float64
        Binary area, full-resolution px^2.
    box : (N, 4) int64
        ``left, top, width, height`` in full-resolution pixels.
    weight : (N,) float64
        Sum of the weights (combines centres when pieces are joined).
    mu : (N, 3) float64
        Central second moments ``mu20, mu11, mu02`` of the weight / weight, px^2.
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    area: NDArray[np.float64]
    box: NDArray[np.int64]
    weight: NDArray[np.float64]
    mu: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.x)

    def take(self, index: NDArray[Any]) -> Candidates:
        return Candidates(
            self.x[index],
            self.y[index],
            self.area[index],
            self.box[index],
            self.weight[index],
            self.mu[index],
        )


def weighted_centre(
    weight_roi: NDArray[np.float32], saturate: float
) -> tuple[float, float, float, float, float, float]:
    """Centroid of a background-subtracted weight over one ROI.

    Parameters
    ----------
    weight_roi : (h, w) float32
        Background-subtracted signal (colour distance or intensity), 0 on the
        background, other blobs' pixels already zeroed. Modified in place.
    saturate : float
        Fraction of the ROI's peak above which the weight is clipped (1: no
        clipping), to flatten shading inside a marker; clipping partly covered
        pixels costs a few hundredths of a pixel, so the detectors default to
        1. Negative values (background noise) are kept so that noise averages
        out instead of biasing the centre towards the ROI's middle.

    Returns
    -------
    cx, cy : float
        Centre in ROI pixels (0, 0 = centre of the ROI's top-left pixel).
    m00 : float
        Weight sum.
    mu20, mu11, mu02 : float
        Central second moments divided by ``m00``, px^2.
    """
    peak = cv2.minMaxLoc(weight_roi)[1]
    if peak > 0 and saturate < 1:
        cv2.threshold(weight_roi, saturate * peak, 0, cv2.THRESH_TRUNC, dst=weight_roi)
    m = cv2.moments(weight_roi)
    m00 = m["m00"]
    if not m00 > 0:
        return np.nan, np.nan, 0.0, 0.0, 0.0, 0.0
    return (
        m["m10"] / m00,
        m["m01"] / m00,
        m00,
        m["mu20"] / m00,
        m["mu11"] / m00,
        m["mu02"] / m00,
    )


def border_median(*rois: NDArray[Any]) -> tuple[float, ...]:
    """Median of the outermost ring of pixels of each of same-shaped 2D ROIs (local background)."""
    out = []
    for roi in rois:
        if roi.shape[0] < 3 or roi.shape[1] < 3:
            ring = roi.ravel().copy()
        else:
            ring = np.concatenate((roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]))
        ring.sort()
        out.append(float(ring[len(ring) // 2]))
    return tuple(out)


@lru_cache(maxsize=512)
def _ring_index(h: int, w: int, stride: int) -> NDArray[np.intp]:
    """Flat offsets (row stride ``stride``) of an h x w ROI's ring, as in :func:`border_median`."""
    rows, cols = np.mgrid[0:h, 0:w]
    flat = rows * stride + cols
    if h < 3 or w < 3:
        ring = flat.ravel()
    else:
        ring = np.concatenate((flat[0], flat[-1], flat[1:-1, 0], flat[1:-1, -1]))
    out = np.ascontiguousarray(ring, dtype=np.intp)
    out.flags.writeable = False
    return out


def plane_border_median(
    x0: int, y0: int, x1: int, y1: int, *planes: NDArray[Any]
) -> tuple[float, ...]:
    """:func:`border_median` of the ROI ``[y0:y1, x0:x1]`` of each of same-shaped planes.

    Parameters
    ----------
    x0, y0, x1, y1 : int
        ROI bounds, plane pixels (inside the planes).
    *planes : (H, W) C-contiguous arrays of one dtype
        Gathered by cached flat offsets: cheaper than slicing and sorting per ROI.
    """
    width = planes[0].shape[1]
    index = _ring_index(y1 - y0, x1 - x0, width)
    start = y0 * width + x0
    k = len(index) // 2
    out = []
    for plane in planes:
        ring = plane.reshape(-1)[start:].take(index)
        ring.sort()  # cheaper than partition on these few dozen values
        out.append(float(ring[k]))
    return tuple(out)


#: Candidates a frame needs before its own median area may override the history's.
_OVERRIDE_CANDIDATES = 5


def _median(values: NDArray[Any]) -> float:
    """Median of a small 1D array (``np.median`` costs ~50 us of overhead here)."""
    ordered = np.sort(values)
    n = len(ordered)
    return float(ordered[n // 2]) if n % 2 else 0.5 * float(ordered[n // 2 - 1] + ordered[n // 2])


class AreaHistory:
    """Running median of the single-marker blob area of recent frames, one per camera.

    Parameters
    ----------
    length : int
        Frames remembered.
    """

    def __init__(self, length: int = 25) -> None:
        self._medians: deque[float] = deque(maxlen=length)
        self._reference: float | None = None  # cached until the next update or reset

    def reference(self) -> float | None:
        """Median area of recent frames, px^2, or None before the first frame with blobs."""
        if self._reference is None and self._medians:
            self._reference = _median(np.fromiter(self._medians, float, len(self._medians)))
        return self._reference

    def update(self, single_areas: NDArray[np.float64]) -> None:
        """Remember one frame's single-marker areas (frames without blobs are skipped)."""
        if len(single_areas):
            self._medians.append(_median(single_areas))
            self._reference = None

    def reset(self) -> None:
        self._medians.clear()
        self._reference = None


def largest_area_px(settings: FilterSettings, history: AreaHistory | None) -> float:
    """Largest candidate area worth a centre, px^2: twice what the area filter keeps.

    Components far above ``max_markers`` times the recent reference area (room
    objects, skin) are skipped before any ROI work; before there is a history,
    only ``max_area_px`` applies.
    """
    ref = history.reference() if history is not None else None
    if ref is None:
        return settings.max_area_px
    return min(settings.max_area_px, 2.0 * (settings.max_markers + 0.5) * ref)


def _elongation(mu: NDArray[np.float64]) -> NDArray[np.float64]:
    mu20, mu11, mu02 = mu[:, 0], mu[:, 1], mu[:, 2]
    common = np.sqrt(np.maximum(((mu20 - mu02) / 2) ** 2 + mu11**2, 0.0))
    mean = (mu20 + mu02) / 2
    big = mean + common
    small = np.maximum(mean - common, 1e-3)
    return np.asarray(np.sqrt(np.maximum(big, 1e-3) / small))


def _join(c: Candidates, ref: float, settings: FilterSettings) -> tuple[Candidates, NDArray[Any]]:
    """Join split pieces: union of pairs that are close and together about one marker."""
    n = len(c)
    joined = np.zeros(n, bool)
    if n < 2:
        return c, joined
    diameter = 2.0 * np.sqrt(ref / np.pi)
    dx = c.x[:, None] - c.x[None, :]
    dy = c.y[:, None] - c.y[None, :]
    close = np.hypot(dx, dy) < settings.join_distance * diameter
    small = c.area < settings.join_max_ratio * ref * 0.85
    ii, jj = np.nonzero(close & small[:, None] & small[None, :])
    upper = ii < jj
    if not upper.any():
        return c, joined
    ii, jj = ii[upper], jj[upper]
    group = np.arange(n)

    def root(i: int) -> int:
        while group[i] != i:
            i = int(group[i])
        return i

    for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
        ri, rj = root(i), root(j)
        if ri == rj:
            continue
        members = [k for k in range(n) if root(k) in (ri, rj)]
        if c.area[members].sum() <= settings.join_max_ratio * ref:
            group[max(ri, rj)] = min(ri, rj)
    roots = np.array([root(k) for k in range(n)])
    keys, inverse, sizes = np.unique(roots, return_inverse=True, return_counts=True)
    if len(keys) == n:
        return c, joined
    w = np.bincount(inverse, weights=c.weight).astype(np.float64)
    x = np.bincount(inverse, weights=c.weight * c.x) / w
    y = np.bincount(inverse, weights=c.weight * c.y) / w
    area = np.bincount(inverse, weights=c.area).astype(np.float64)
    left = np.full(len(keys), np.iinfo(np.int64).max)
    top = left.copy()
    right = np.full(len(keys), np.iinfo(np.int64).min)
    bottom = right.copy()
    np.minimum.at(left, inverse, c.box[:, 0])
    np.minimum.at(top, inverse, c.box[:, 1])
    np.maximum.at(right, inverse, c.box[:, 0] + c.box[:, 2])
    np.maximum.at(bottom, inverse, c.box[:, 1] + c.box[:, 3])
    # Second moments about the joined centre (parallel-axis theorem).
    ex = c.x - x[inverse]
    ey = c.y - y[inverse]
    mu = np.column_stack(
        [
            np.bincount(inverse, weights=c.weight * (c.mu[:, 0] + ex * ex)) / w,
            np.bincount(inverse, weights=c.weight * (c.mu[:, 1] + ex * ey)) / w,
            np.bincount(inverse, weights=c.weight * (c.mu[:, 2] + ey * ey)) / w,
        ]
    )
    box = np.column_stack([left, top, right - left, bottom - top])
    out = Candidates(x, y, area, box, w, mu)
    return out, sizes > 1


def filter_candidates(
    c: Candidates,
    image_size: tuple[int, int],
    settings: FilterSettings,
    history: AreaHistory | None = None,
    mask: NDArray[np.bool_] | None = None,
) -> FrameBlobs:
    """Blobs from one frame's candidates.

    Parameters
    ----------
    c : Candidates
    image_size : (width, height)
        Full-resolution image size, px.
    settings : FilterSettings
    history : AreaHistory, optional
        The camera's running area median; updated with this frame's single blobs.
    mask : (H, W) bool, optional
        True where detections are ignored (static mask).

    Returns
    -------
    FrameBlobs
    """
    width, height = image_size
    keep = np.isfinite(c.x) & np.isfinite(c.y)
    keep &= (c.area >= settings.min_area_px) & (c.area <= settings.max_area_px)
    if not keep.all():
        c = c.take(np.flatnonzero(keep))
    masked = np.zeros(len(c), bool)
    if mask is not None and len(c):
        col = np.clip(np.rint(c.x).astype(np.int64), 0, width - 1)
        row = np.clip(np.rint(c.y).astype(np.int64), 0, height - 1)
        masked = mask[row, col]
        if not settings.keep_masked and masked.any():
            c = c.take(np.flatnonzero(~masked))
            masked = masked[~masked]
    if not len(c):
        return FrameBlobs.empty()
    ref = history.reference() if history is not None else None
    if ref is None:
        ref = _median(c.area)
    elif len(c) >= _OVERRIDE_CANDIDATES:
        # A history that most of this frame's candidates would fail (it formed on
        # frames without markers, where only distractors passed, or the markers' size
        # changed) yields to the frame's own median: it would otherwise lock itself in.
        own = _median(c.area)
        if not settings.min_area_ratio <= own / ref <= settings.max_markers + 0.5:
            logger.debug("area reference %.1f px^2 overridden by this frame's %.1f", ref, own)
            ref = own
    c, joined = _join(c, ref, settings)
    if masked.size != len(c):  # pieces were joined: judge the joined centres
        if mask is None:
            masked = np.zeros(len(c), bool)
        else:
            col = np.clip(np.rint(c.x).astype(np.int64), 0, width - 1)
            row = np.clip(np.rint(c.y).astype(np.int64), 0, height - 1)
            masked = mask[row, col]
    ratio = c.area / ref
    elong = _elongation(c.mu)
    fill = c.area / np.maximum(c.box[:, 2] * c.box[:, 3], 1)
    count = np.ones(len(c), np.int64)
    many = ratio >= settings.merge_ratio
    count[many] = np.rint(ratio[many]).astype(np.int64)
    count[~many & (ratio >= 1.25) & (elong >= settings.merge_elongation)] = 2
    count = np.maximum(count, 1)
    ok = ratio >= settings.min_area_ratio
    ok &= ratio <= settings.max_markers + 0.5
    ok &= (fill >= settings.min_fill) | joined
    ok &= (count > 1) | (elong <= settings.max_elongation)
    flags = np.zeros(len(c), np.uint8)
    flags[count > 1] |= np.uint8(BlobFlag.MERGED)
    flags[joined] |= np.uint8(BlobFlag.SPLIT_JOINED)
    b = settings.border_px
    at_border = (
        (c.box[:, 0] < b)
        | (c.box[:, 1] < b)
        | (c.box[:, 0] + c.box[:, 2] > width - b)
        | (c.box[:, 1] + c.box[:, 3] > height - b)
    )
    flags[at_border] |= np.uint8(BlobFlag.AT_BORDER)
    flags[masked] |= np.uint8(BlobFlag.MASKED)
    if history is not None:
        history.update(c.area[ok & (count == 1) & ~at_border & ~masked])
    idx = np.flatnonzero(ok)
    if logger.isEnabledFor(logging.DEBUG):
        logger.debug("%d candidates, %d blobs, reference area %.1f px^2", len(c), len(idx), ref)
    return FrameBlobs(
        x=c.x[idx].astype(np.float64),
        y=c.y[idx].astype(np.float64),
        area=c.area[idx].astype(np.float32),
        count=np.minimum(count[idx], 255).astype(np.uint8),
        flags=flags[idx],
    )


def roi_bounds(
    box: tuple[int, int, int, int], pad: int, shape: tuple[int, ...]
) -> tuple[int, int, int, int]:
    """``x0, y0, x1, y1`` of a box ``(left, top, width, height)`` grown by ``pad``, clipped."""
    x0 = max(box[0] - pad, 0)
    y0 = max(box[1] - pad, 0)
    x1 = min(box[0] + box[2] + pad, shape[1])
    y1 = min(box[1] + box[3] + pad, shape[0])
    return x0, y0, x1, y1


#: ``weight(x0, y0, x1, y1, inside) -> (h, w) float32``: background-subtracted weight of
#: the ROI ``[y0:y1, x0:x1]`` of the detection plane; ``inside`` (h, w) uint8 is nonzero
#: (1, or the binary's 255 when the blob is alone in its ROI) on this blob's thresholded
#: pixels, 0 elsewhere, read-only (a mask for ``cv2.mean``). The weight must be a new
#: array: it is modified.
WeightFn = Callable[[int, int, int, int, NDArray[np.uint8]], NDArray[np.float32]]


def collect_candidates(
    binary: NDArray[np.uint8],
    weight: WeightFn,
    *,
    scale: tuple[int, int] = (1, 1),
    offset: tuple[float, float] = (0.0, 0.0),
    pad: int = 2,
    saturate: float = 1.0,
    min_plane_area: int = 1,
    max_plane_area: int | None = None,
) -> Candidates:
    """Find ``binary``'s components and compute each component's weighted centre on a small ROI.

    Parameters
    ----------
    binary : (h, w) uint8
        Thresholded detection plane (255 inside), possibly subsampled.
    weight : callable
        Weight of one ROI (see ``WeightFn``); other components' pixels are zeroed here.
    scale : (sx, sy)
        Full-resolution pixels per plane pixel (2, 2 for 4:2:0 chroma).
    offset : (ox, oy)
        Full-resolution position of plane pixel (0, 0)'s centre.
    pad : int
        ROI growth around the component's box, plane pixels.
    saturate : float
        See :func:`weighted_centre`.
    min_plane_area, max_plane_area : int
        Components outside these plane-pixel areas are skipped before any ROI work.
    """
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    sx, sy = scale
    ox, oy = offset
    plane_h, plane_w = binary.shape[:2]
    clip = saturate < 1
    bounding_rect = cv2.boundingRect
    contour_area = cv2.contourArea
    connected = cv2.connectedComponents
    count_nonzero = cv2.countNonZero
    moments = cv2.moments
    rows: list[tuple[float, ...]] = []
    for contour in contours:
        bx, by, bw, bh = bounding_rect(contour)
        if bw * bh < min_plane_area:
            continue
        if max_plane_area is not None and contour_area(contour) > max_plane_area:
            continue
        x0 = bx - pad if bx > pad else 0
        y0 = by - pad if by > pad else 0
        x1 = min(bx + bw + pad, plane_w)
        y1 = min(by + bh + pad, plane_h)
        # Label the small ROI only: separates this component from neighbours in the ROI.
        binary_roi = binary[y0:y1, x0:x1]
        n_labels, labels = connected(binary_roi, connectivity=8)
        if n_labels == 2:  # this component alone in the ROI
            inside = binary_roi
            area = count_nonzero(binary_roi)
        else:
            px, py = contour[0, 0]
            inside_b = labels == labels[py - y0, px - x0]
            inside = inside_b.view(np.uint8)
            area = count_nonzero(inside)
        if area < min_plane_area:
            continue
        w = weight(x0, y0, x1, y1, inside)
        if n_labels > 2:  # other components reach into the ROI
            w[~inside_b & (labels != 0)] = 0.0
        if clip:
            peak = cv2.minMaxLoc(w)[1]
            if peak > 0:
                cv2.threshold(w, saturate * peak, 0, cv2.THRESH_TRUNC, dst=w)
        m = moments(w)
        m00 = m["m00"]
        if m00 > 0:
            cx = m["m10"] / m00
            cy = m["m01"] / m00
            m20, m11, m02 = m["mu20"] / m00, m["mu11"] / m00, m["mu02"] / m00
        else:
            cx = cy = math.nan
            m00 = m20 = m11 = m02 = 0.0
        rows.append(
            (
                (x0 + cx) * sx + ox,
                (y0 + cy) * sy + oy,
                area * sx * sy,
                bx * sx,
                by * sy,
                bw * sx,
                bh * sy,
                m00,
                m20 * sx * sx,
                m11 * sx * sy,
                m02 * sy * sy,
            )
        )
    table = np.array(rows, dtype=np.float64).reshape(len(rows), 11)
    return Candidates(
        x=table[:, 0],
        y=table[:, 1],
        area=table[:, 2],
        box=table[:, 3:7].astype(np.int64),
        weight=table[:, 7],
        mu=table[:, 8:11],
    )
