"""Blob candidates, sub-pixel centres and the filters that turn candidates into blobs.

Both detectors (:mod:`~opticap.detect.colour`, :mod:`~opticap.detect.bright`)
threshold a plane into a binary image and :func:`collect_candidates` finds its
8-connected components and measures each on its small ROI, its box grown by a
few pixels, in one compiled kernel (runs of pixels row by row, joined by
union-find; several times cheaper than ``cv2.findContours`` and a Python loop
over the contours, which it replaced): the centre is the centroid of a
*weight* (colour distance or intensity above the local background,
:func:`weighted_centre`), not the binary mean.
The resulting :class:`Candidates` go through :func:`filter_candidates`:

1. static mask: candidates whose centre falls on a masked pixel are dropped
   (or kept and flagged MASKED);
2. absolute area limits;
3. joining split pieces (blur, interlacing): pieces closer than
   ``join_distance`` marker diameters whose areas add up to about one marker;
4. area relative to a reference: the running median of recent frames' median
   blob area (:class:`AreaHistory`; every kept blob clear of the border and the
   mask counts, merged ones too: a history of the blobs it judged single would
   lock itself in, since a reference too small counts most markers as merged
   and leaves only specks single), or this frame's median (before
   there is a history, or when this frame has 5 or more candidates and its median
   is outside the area limits of the history's: a history formed on distractors
   alone must not lock the markers out);
5. shape: fill ratio of the bounding box and elongation from second moments;
6. merged blobs: ``count`` estimated from the area ratio and the elongation;
7. image border: AT_BORDER for blobs whose box touches the border.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from opticap.detect._component_kernels import (
    LumaRules,
    MeasureRules,
    measure_components,
    moments,
    nonzero_chunks,
)
from opticap.detect.base import FrameBlobs
from opticap.model.arrays import B1, F4, F8, I8, U1
from opticap.model.blobs import BlobFlag

__all__ = [
    "AreaHistory",
    "Candidates",
    "FilterSettings",
    "Luma",
    "ThresholdDetector",
    "check_centre_settings",
    "collect_candidates",
    "filter_candidates",
    "largest_area_px",
    "settings_table",
    "settings_values",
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
        Smallest area relative to the reference (the running median blob area).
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


def settings_values(cls: Any, values: Mapping[str, Any], what: str) -> dict[str, Any]:
    """A detector settings class's keyword arguments from its ``to_dict`` layout.

    ``kind`` is checked against ``cls.kind`` and dropped, unknown keys are an
    error naming the ``what`` detector, and ``filters`` becomes a
    :class:`FilterSettings`.
    """
    values = dict(values)
    kind = values.pop("kind", cls.kind)
    if kind != cls.kind:
        raise ValueError(f"kind must be {cls.kind!r}, got {kind!r}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {what} detector settings {unknown}; known: {sorted(known)}")
    if "filters" in values:
        values["filters"] = FilterSettings.from_dict(values["filters"])
    return values


def settings_table(settings: Any) -> dict[str, Any]:
    """A detector settings object's plain values for a TOML table, ``kind`` first.

    ``filters`` becomes its own table (:meth:`FilterSettings.to_dict`) and tuples
    become lists; the other values are kept as they are (None too).
    """
    out: dict[str, Any] = {"kind": settings.kind}
    for f in fields(settings):
        value = getattr(settings, f.name)
        if isinstance(value, FilterSettings):
            out[f.name] = value.to_dict()
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def check_centre_settings(pad_px: int, reach_px: int, saturate: float) -> None:
    """Check the centre settings both detectors share (see their settings classes).

    Raises
    ------
    ValueError
        ``pad_px < 0``, ``reach_px < -1`` or ``saturate`` outside (0, 1].
    """
    if pad_px < 0:
        raise ValueError(f"pad_px must be >= 0, got {pad_px}")
    if reach_px < -1:
        raise ValueError(f"reach_px must be >= 0, or -1 for the whole ROI, got {reach_px}")
    if not 0 < saturate <= 1:
        raise ValueError(f"saturate must be in (0, 1], got {saturate}")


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

    x: F8
    y: F8
    area: F8
    box: I8
    weight: F8
    mu: F8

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
    weight_roi: F4, saturate: float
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
    w = np.ascontiguousarray(weight_roi, dtype=np.float32)
    out = moments(w, float(saturate))
    if w is not weight_roi:
        weight_roi[...] = w
    return out


#: Candidates a frame needs before its own median area may override the history's.
_OVERRIDE_CANDIDATES = 5


def _median(values: NDArray[Any]) -> float:
    """Median of a small 1D array (``np.median`` costs ~50 us of overhead here)."""
    ordered = np.sort(values)
    n = len(ordered)
    return float(ordered[n // 2]) if n % 2 else 0.5 * float(ordered[n // 2 - 1] + ordered[n // 2])


class AreaHistory:
    """Running median of recent frames' median blob area, one per camera.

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

    def update(self, areas: F8) -> None:
        """Remember one frame's blob areas (frames without blobs are skipped)."""
        if len(areas):
            self._medians.append(_median(areas))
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
    mask: B1 | None = None,
) -> FrameBlobs:
    """Blobs from one frame's candidates.

    Parameters
    ----------
    c : Candidates
    image_size : (width, height)
        Full-resolution image size, px.
    settings : FilterSettings
    history : AreaHistory, optional
        The camera's running area median; updated with this frame's blobs clear
        of the border and the mask.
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
            if history is not None:
                history.reset()  # the frames it remembers are not the markers' (a half-way
                # median of theirs and these would count the markers as merged)
    c, joined = _join(c, ref, settings)
    if masked.size != len(c):  # pieces were joined: judge the joined centres
        if mask is None:
            masked = np.zeros(len(c), bool)
        else:
            col = np.clip(np.rint(c.x).astype(np.int64), 0, width - 1)
            row = np.clip(np.rint(c.y).astype(np.int64), 0, height - 1)
            masked = mask[row, col]
    rules = _ClassifyRules(
        min_ratio=settings.min_area_ratio,
        max_ratio=settings.max_markers + 0.5,
        merge_ratio=settings.merge_ratio,
        merge_elongation=settings.merge_elongation,
        min_fill=settings.min_fill,
        max_elongation=settings.max_elongation,
        border=int(settings.border_px),
        width=int(width),
        height=int(height),
        merged_flag=int(BlobFlag.MERGED),
        joined_flag=int(BlobFlag.SPLIT_JOINED),
        border_flag=int(BlobFlag.AT_BORDER),
        masked_flag=int(BlobFlag.MASKED),
    )
    count, flags, ok, clear = _classify(c.area, c.box, c.mu, joined, masked, float(ref), rules)
    if history is not None:
        history.update(c.area[clear])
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


class _ClassifyRules(NamedTuple):
    """What :func:`_classify` judges a candidate by (from :class:`FilterSettings`)."""

    min_ratio: float  # area over the reference: at least
    max_ratio: float  # ... and at most (max_markers + 0.5)
    merge_ratio: float  # from this ratio, round(ratio) markers
    merge_elongation: float  # from ratio 1.25 with this elongation: two markers
    min_fill: float  # area over the box's, unless joined
    max_elongation: float  # of a single marker
    border: int  # px from the image's edge
    width: int  # image size, px
    height: int
    merged_flag: int  # the BlobFlag bits set
    joined_flag: int
    border_flag: int
    masked_flag: int


@numba.njit(cache=True, nogil=True)
def _classify(
    area: F8, box: I8, mu: F8, joined: B1, masked: B1, ref: float, rules: _ClassifyRules
) -> tuple[I8, U1, B1, B1]:
    # pragma: no cover - compiled
    """Per candidate: the marker count (from the area over ``ref`` and the elongation),
    the flags, whether it is kept (area ratio, fill, shape), and whether it is kept
    and clear of the border and the mask (for the area history)."""
    min_ratio, max_ratio, merge_ratio, merge_elongation = (
        rules.min_ratio, rules.max_ratio, rules.merge_ratio, rules.merge_elongation
    )  # fmt: skip
    min_fill, max_elongation = rules.min_fill, rules.max_elongation
    border, width, height = rules.border, rules.width, rules.height
    n = len(area)
    count = np.ones(n, np.int64)
    flags = np.zeros(n, np.uint8)
    ok = np.zeros(n, np.bool_)
    clear = np.zeros(n, np.bool_)
    for i in range(n):
        ratio = area[i] / ref
        mu20, mu11, mu02 = mu[i, 0], mu[i, 1], mu[i, 2]
        common = np.sqrt(max(((mu20 - mu02) / 2) ** 2 + mu11 * mu11, 0.0))
        mean = (mu20 + mu02) / 2
        elong = np.sqrt(max(mean + common, 1e-3) / max(mean - common, 1e-3))
        fill = area[i] / max(box[i, 2] * box[i, 3], 1)
        k = 1
        if ratio >= merge_ratio:
            k = max(int(np.rint(ratio)), 1)
        elif ratio >= 1.25 and elong >= merge_elongation:
            k = 2
        count[i] = k
        ok[i] = (
            min_ratio <= ratio <= max_ratio
            and (fill >= min_fill or joined[i])
            and (k > 1 or elong <= max_elongation)
        )
        f = 0
        if k > 1:
            f |= rules.merged_flag
        if joined[i]:
            f |= rules.joined_flag
        at_border = (
            box[i, 0] < border
            or box[i, 1] < border
            or box[i, 0] + box[i, 2] > width - border
            or box[i, 1] + box[i, 3] > height - border
        )
        if at_border:
            f |= rules.border_flag
        if masked[i]:
            f |= rules.masked_flag
        flags[i] = f
        clear[i] = ok[i] and not at_border and not masked[i]
    return count, flags, ok, clear


#: How a candidate's ROI is weighted: the plane above the ring's median
#: (``"intensity"``, one plane), the chroma vector above the ring's median
#: projected on the blob's own mean chroma direction (``"chroma"``, planes Cb, Cr),
#: or the share of each pixel the marker covers, whatever its shading
#: (``"coverage"``, planes Cb, Cr and the luma).
WeightKind = Literal["intensity", "chroma", "coverage"]


class Luma(NamedTuple):
    """The full-resolution luma plane for ``weight="coverage"``.

    Fields
    ------
    plane : (H, W) uint8
    left : bool
        Subsampled chroma co-sited with the even luma column (else centred).
    black : float
        The plane's black level: 16 in limited range, 0 in full range.
    """

    plane: U1
    left: bool
    black: float


def collect_candidates(
    binary: U1,
    planes: tuple[U1, ...],
    *,
    weight: WeightKind = "intensity",
    direction: tuple[float, float] = (1.0, 0.0),
    scale: tuple[int, int] = (1, 1),
    offset: tuple[float, float] = (0.0, 0.0),
    pad: int = 2,
    saturate: float = 1.0,
    min_plane_area: int = 1,
    max_plane_area: int | None = None,
    reach: int = -1,
    luma: Luma | None = None,
) -> Candidates:
    """Find ``binary``'s components and compute each component's weighted centre on a small ROI.

    Parameters
    ----------
    binary : (h, w) uint8
        Thresholded detection plane (nonzero inside), possibly subsampled.
    planes : tuple of (h, w) uint8
        The signal, at the binary's resolution: one plane for ``"intensity"``,
        Cb and Cr for ``"chroma"`` and ``"coverage"``.
    weight : {"intensity", "chroma", "coverage"}
        The background-subtracted weight (see :func:`weighted_centre`): the
        plane minus the median of the ROI's outer ring, or the chroma vector
        minus the ring's median projected on the blob's mean chroma direction
        (``direction`` when that mean is the background's); or each pixel's
        coverage by the marker, from its luma and chroma against the ring's and
        the marker's lit core (shading scales a pixel's colour, not its
        coverage: a ball lit from one side has its centre where its outline
        has it). Coverage keeps the chroma weight where the background is
        black or of the marker's colour.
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
    reach : int
        Only pixels within this many plane pixels of the component's own
        (8-connected distance) weigh; -1: the whole ROI. Something of the
        marker's colour beside it, but not in the binary (skin beside an orange
        ball), otherwise pulls the centre towards it.
    luma : Luma, optional
        The full-resolution luma plane, for ``"coverage"`` (required there).

    Notes
    -----
    One compiled kernel: the binary's runs row by row, joined into 8-connected
    components (union-find over touching runs); per component its box, area,
    the ring median, the weight with other components' pixels set to zero,
    clipping, moments. Components are in raster order of their first pixel.
    """
    n_given = 1 if weight == "intensity" else 2
    if len(planes) != n_given or any(p.shape != binary.shape for p in planes):
        raise ValueError(
            f"collect_candidates: {weight!r} needs {n_given} plane(s) shaped like the binary"
        )
    if weight == "coverage" and luma is None:
        raise ValueError("collect_candidates: 'coverage' needs the luma plane")
    n_planes = 3 if weight == "coverage" else n_given
    luma_plane = np.zeros((1, 1), np.uint8) if luma is None else np.ascontiguousarray(luma.plane)
    sx, sy = scale
    largest = np.iinfo(np.int32).max if max_plane_area is None else int(max_plane_area)
    binary = np.ascontiguousarray(binary)
    chunks, chunk = nonzero_chunks(binary)
    rules = MeasureRules(
        n_planes=n_planes,
        pad=int(pad),
        saturate=float(saturate),
        du_default=float(direction[0]),
        dv_default=float(direction[1]),
        min_area=int(min_plane_area),
        max_area=min(largest, np.iinfo(np.int32).max),
        reach=int(reach),
        luma=LumaRules(
            int(sx), int(sy), bool(luma.left) if luma else False,
            float(luma.black) if luma else 0.0,
        ),
    )  # fmt: skip
    t = measure_components(
        binary, chunks, chunk, np.ascontiguousarray(planes[0]), np.ascontiguousarray(planes[-1]),
        luma_plane, rules,
    )  # fmt: skip
    ox, oy = offset
    return Candidates(
        x=t[:, 0] * sx + ox,
        y=t[:, 1] * sy + oy,
        area=t[:, 2] * (sx * sy),
        box=(t[:, 7:11] * np.array([sx, sy, sx, sy])).astype(np.int64),
        weight=t[:, 3].copy(),
        mu=t[:, 4:7] * np.array([sx * sx, sx * sy, sy * sy]),
    )


class ThresholdDetector:
    """What both detectors share: one camera's settings, its area history, and the
    step from a thresholded binary image to blobs.

    Parameters
    ----------
    settings : ColourSettings or BrightSettings
        Any settings with a ``filters`` :class:`FilterSettings`.
    """

    def __init__(self, settings: Any) -> None:
        self.settings = settings
        self.history = AreaHistory(settings.filters.history)

    def reset(self) -> None:
        """Forget the area history (a new take)."""
        self.history.reset()

    def blobs_of(
        self,
        binary: NDArray[Any],
        planes: tuple[U1, ...],
        image_size: tuple[int, int],
        mask: B1 | None,
        *,
        scale: tuple[int, int] = (1, 1),
        **measure: Any,
    ) -> FrameBlobs:
        """Blobs of a thresholded detection plane (:func:`collect_candidates`, then
        :func:`filter_candidates` with the history).

        Parameters
        ----------
        binary : (h, w) array
            Thresholded detection plane (nonzero inside), made uint8.
        planes, scale, **measure
            As :func:`collect_candidates`; the area limits come from the filters
            and the history, in plane pixels of ``scale``.
        image_size : (width, height)
            Full-resolution image size, px.
        mask : (H, W) bool or None
            True where detections are ignored.
        """
        f = self.settings.filters
        cell_px = scale[0] * scale[1]
        cands = collect_candidates(
            np.asarray(binary, dtype=np.uint8),
            planes,
            scale=scale,
            min_plane_area=max(1, int(f.min_area_px // cell_px)),
            max_plane_area=int(largest_area_px(f, self.history) / cell_px) + 1,
            **measure,
        )
        return filter_candidates(cands, image_size, f, self.history, mask)
