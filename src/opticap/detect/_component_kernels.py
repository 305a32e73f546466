"""Compiled kernels of :func:`opticap.detect.filters.collect_candidates`: components and moments.

The readable statement of the algorithm is in :mod:`opticap.detect.filters`: the
binary image's 8-connected components (runs of pixels row by row, joined by
union-find), each measured on its ROI (its box grown by ``pad``) as the
centroid and second moments of a weight (one plane minus the median of the
ROI's outer ring, or the chroma vector minus the ring's medians projected on the
component's mean direction; other components' pixels weigh nothing), see
:func:`opticap.detect.filters.weighted_centre`. This module only makes it fast.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba
import numpy as np

from opticap.model.arrays import B1, F4, F8, I4, I8, U1

__all__ = ["MeasureRules", "measure_components", "moments", "nonzero_chunks"]


def nonzero_chunks(binary: U1) -> tuple[I8, int]:
    """Flat indices of the 8-pixel pieces of ``binary``'s rows that hold a nonzero pixel
    (one piece a row where the width is not a multiple of 8), and the piece length."""
    if binary.shape[1] % 8 == 0:
        words = binary.view(np.uint64)
        return np.flatnonzero(words != 0), 8
    return np.flatnonzero(binary.max(axis=1)), binary.shape[1]


@numba.njit(cache=True, nogil=True)
def _runs(binary: U1, chunks: I8, chunk: int) -> tuple[I4, ...]:  # pragma: no cover - compiled
    """Runs of nonzero pixels, row by row: ``row, start, end`` (end exclusive), and the
    index of each row's first run (``row_first``, H + 1 entries).

    Only the ``chunks`` are read: flat indices (raster order) of the ``chunk``-pixel
    pieces of the rows that hold a nonzero pixel (a row's last piece may be shorter).
    A run starts in some piece, and a piece starts at most half its pixels' runs.
    """
    H, W = binary.shape
    per_row = (W + chunk - 1) // chunk
    cap = ((chunk + 1) // 2) * len(chunks)
    row = np.empty(cap, np.int32)
    start = np.empty(cap, np.int32)
    end = np.empty(cap, np.int32)
    row_first = np.zeros(H + 1, np.int32)
    n = 0
    open_run = False
    last_y = -1
    last_x = -1  # the pixel after the last one read
    for k in range(len(chunks)):
        y, piece = divmod(chunks[k], per_row)
        x_lo = piece * chunk
        x_hi = min(x_lo + chunk, W)
        if open_run and (y != last_y or x_lo != last_x):
            end[n] = last_x
            n += 1
            open_run = False
        if y != last_y:
            for yy in range(last_y + 1, y + 1):
                row_first[yy] = n
            last_y = y
        for x in range(x_lo, x_hi):
            on = binary[y, x] != 0
            if on != open_run:
                if on:
                    row[n] = y
                    start[n] = x
                else:
                    end[n] = x
                    n += 1
                open_run = on
        last_x = x_hi
    if open_run:
        end[n] = last_x
        n += 1
    for yy in range(last_y + 1, H + 1):
        row_first[yy] = n
    return row[:n], start[:n], end[:n], row_first


@numba.njit(cache=True, nogil=True, inline="always")
def _root(parent: I4, i: int) -> int:  # pragma: no cover
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def _components(binary: U1, chunks: I8, chunk: int) -> tuple[I4, I4, I4, I4]:
    # pragma: no cover - compiled
    """8-connected components of ``binary`` from its runs.

    Returns the runs (``row, start, end``) sorted by component, each component's
    first run in that order (K + 1 entries), in the order of their first pixel
    (raster order).
    """
    row, start, end, row_first = _runs(binary, chunks, chunk)
    n = len(row)
    parent = np.arange(n).astype(np.int32)
    H = binary.shape[0]
    for y in range(1, H):
        j = row_first[y - 1]
        j_end = row_first[y]
        for i in range(row_first[y], row_first[y + 1]):
            # runs of the row above touching run i (8-connected: columns within one)
            while j < j_end and end[j] < start[i]:
                j += 1
            k = j
            while k < j_end and start[k] <= end[i]:
                a = _root(parent, i)
                b = _root(parent, k)
                if a != b:
                    if a < b:
                        parent[b] = a
                    else:
                        parent[a] = b
                k += 1
    # Compact labels in raster order of each component's first run.
    label = np.full(n, -1, np.int32)
    n_comp = 0
    comp_of_run = np.empty(n, np.int32)
    for i in range(n):
        r = _root(parent, i)
        if label[r] < 0:
            label[r] = n_comp
            n_comp += 1
        comp_of_run[i] = label[r]
    first = np.zeros(n_comp + 1, np.int32)
    for i in range(n):
        first[comp_of_run[i] + 1] += 1
    for k in range(n_comp):
        first[k + 1] += first[k]
    fill = first[:-1].copy()
    order = np.empty(n, np.int32)
    for i in range(n):
        c = comp_of_run[i]
        order[fill[c]] = i
        fill[c] += 1
    return row[order], start[order], end[order], first


class MeasureRules(NamedTuple):
    """How :func:`measure_components` weighs and measures (see :func:`collect_candidates`)."""

    n_planes: int  # 1: intensity, 2: chroma (Cb, Cr), 3: coverage (Cb, Cr and the luma)
    pad: int  # plane px the ROI grows beyond the component's box
    saturate: float
    du_default: float  # the chroma direction where a component has none of its own
    dv_default: float
    min_area: int  # plane px
    max_area: int
    reach: int  # -1: the whole ROI weighs
    luma: LumaRules  # coverage: where the full-resolution luma lies under a plane pixel


class LumaRules(NamedTuple):
    """The full-resolution luma plane under the detection plane's pixels (coverage)."""

    sx: int  # full-resolution pixels per plane pixel
    sy: int
    left: bool  # 4:2:x chroma co-sited with the even luma column (else centred)
    black: float  # the luma plane's black level (16 limited range, 0 full)


@numba.njit(cache=True, nogil=True)
def measure_components(
    binary: U1, chunks: I8, chunk: int, plane_a: U1, plane_b: U1, luma: U1, rules: MeasureRules
) -> F8:  # pragma: no cover - compiled
    """Every component's ``cx, cy`` (plane px), area, m00, mu20, mu11, mu02 and box
    ``left, top, width, height``; components outside the area limits are left out.

    The weight over the component's box grown by ``pad``: one plane minus the
    median of the ROI's outer ring; or, with two planes (Cb, Cr), their vector
    minus the ring's medians projected on the component's mean direction
    (float32, as the weights are stored); or, with three (Cb, Cr and the
    full-resolution ``luma``), the share of each pixel the marker covers
    (:func:`_coverage`). Other components' pixels weigh nothing.
    """
    n_planes, pad, saturate, du_default, dv_default, min_area, max_area, reach, lr = rules
    row, start, end, first = _components(binary, chunks, chunk)
    plane_h, plane_w = binary.shape
    n_comp = len(first) - 1
    out = np.empty((n_comp, 11))
    hist = np.zeros(256, np.int32)
    kept = 0
    for k in range(n_comp):
        lo, hi = first[k], first[k + 1]
        bx0, bx1, by0, by1, area = _component_box(row, start, end, lo, hi, plane_w, plane_h)
        bw, bh = bx1 - bx0, by1 - by0
        if bw * bh < min_area or area < min_area or area > max_area:
            continue
        x0 = bx0 - pad if bx0 > pad else 0
        y0 = by0 - pad if by0 > pad else 0
        x1 = min(bx1 + pad, plane_w)
        y1 = min(by1 + pad, plane_h)
        h, w = y1 - y0, x1 - x0
        roi = (y0, x0, h, w)
        runs = (row, start, end)
        comp = (lo, hi, area)
        mine = _own_pixels(runs, comp, roi)
        # Ring medians (the upper median of the ROI's outermost ring), by histogram.
        bg = np.zeros(2)
        for p in range(min(n_planes, 2)):
            plane = plane_a if p == 0 else plane_b
            bg[p] = _ring_median(plane, roi, hist)
        wgt = _roi_weights(
            plane_a, plane_b, min(n_planes, 2), roi, bg, runs, comp, (du_default, dv_default)
        )
        if n_planes == 3:
            y_roi = _luma_under(luma, roi, lr)
            _coverage(wgt, plane_a, plane_b, y_roi, roi, bg, runs, comp)
        _weigh_out_others(wgt, binary, mine, roi, runs, comp, reach)
        cx, cy, m00, m20, m11, m02 = moments(wgt, saturate)
        o = out[kept]
        o[0] = x0 + cx
        o[1] = y0 + cy
        o[2] = area
        o[3] = m00
        o[4] = m20
        o[5] = m11
        o[6] = m02
        o[7] = bx0
        o[8] = by0
        o[9] = bw
        o[10] = bh
        kept += 1
    return out[:kept]


@numba.njit(cache=True, nogil=True)
def _component_box(
    row: I4, start: I4, end: I4, lo: int, hi: int, plane_w: int, plane_h: int
) -> tuple[int, int, int, int, int]:  # pragma: no cover - compiled
    """The box ``x0, x1, y0, y1`` (end exclusive) and area of the runs ``lo .. hi - 1``."""
    bx0, bx1, by0, by1 = plane_w, 0, plane_h, 0
    area = 0
    for r in range(lo, hi):
        area += end[r] - start[r]
        bx0 = min(bx0, start[r])
        bx1 = max(bx1, end[r])
        by0 = min(by0, row[r])
        by1 = max(by1, row[r] + 1)
    return bx0, bx1, by0, by1, area


@numba.njit(cache=True, nogil=True)
def _own_pixels(runs: Any, comp: Any, roi: Any) -> B1:  # pragma: no cover
    """(h, w) bool: the ROI's pixels of the component (``runs`` rows, starts, ends;
    ``comp`` its runs ``lo, hi`` and area; ``roi`` its ``y0, x0, h, w``)."""
    row, start, end = runs
    lo, hi, _ = comp
    y0, x0, h, w = roi
    mine = np.zeros((h, w), np.bool_)
    for r in range(lo, hi):
        for c in range(start[r], end[r]):
            mine[row[r] - y0, c - x0] = True
    return mine


@numba.njit(cache=True, nogil=True)
def _ring_median(plane: U1, roi: Any, hist: I4) -> int:  # pragma: no cover - compiled
    """The upper median of the ROI's outermost ring of ``plane``, by histogram (0 if none)."""
    y0, x0, h, w = roi
    hist[:] = 0
    n_ring = 0
    for r in range(h):
        edge_row = r == 0 or r == h - 1 or h < 3 or w < 3
        for c in range(w):
            if edge_row or c == 0 or c == w - 1:
                hist[plane[y0 + r, x0 + c]] += 1
                n_ring += 1
    half = n_ring // 2
    acc = 0
    median = 0
    for value in range(256):
        acc += hist[value]
        if acc > half:
            median = value
            break
    return median


@numba.njit(cache=True, nogil=True)
def _roi_weights(
    plane_a: U1,
    plane_b: U1,
    n_planes: int,
    roi: Any,
    bg: F8,
    runs: Any,
    comp: Any,
    default: tuple[float, float],
) -> F4:  # pragma: no cover - compiled
    """(h, w) float32 weights of the ROI: one plane minus its ring median; or, with two
    planes, their vector minus the ring medians projected on the component's mean
    direction (``default`` where it has none of its own)."""
    y0, x0, h, w = roi
    wgt = np.empty((h, w), np.float32)
    if n_planes == 1:
        for r in range(h):
            for c in range(w):
                wgt[r, c] = np.float32(plane_a[y0 + r, x0 + c] - bg[0])
        return wgt
    row, start, end = runs
    lo, hi, area = comp
    su = 0.0
    sv = 0.0
    for r in range(lo, hi):
        for c in range(start[r], end[r]):
            su += plane_a[row[r], c]
            sv += plane_b[row[r], c]
    du = su / area - bg[0]
    dv = sv / area - bg[1]
    norm = np.hypot(du, dv)
    if norm > 1e-6:
        du /= norm
        dv /= norm
    else:
        du, dv = default
    gamma = -(du * bg[0] + dv * bg[1])
    for r in range(h):
        for c in range(w):
            wgt[r, c] = np.float32(
                du * plane_a[y0 + r, x0 + c] + dv * plane_b[y0 + r, x0 + c] + gamma
            )
    return wgt


@numba.njit(cache=True, nogil=True)
def _luma_under(luma: U1, roi: Any, lr: LumaRules) -> F8:  # pragma: no cover - compiled
    """(h, w) the full-resolution luma above black, averaged over each ROI plane pixel's
    footprint: its ``sx`` by ``sy`` block (centred chroma), or rows ``sy`` by columns
    ``x - 1, x, x + 1`` weighted 1, 2, 1 (chroma co-sited with the even column)."""
    y0, x0, h, w = roi
    H, W = luma.shape
    out = np.empty((h, w))
    for r in range(h):
        for c in range(w):
            acc = 0.0
            total = 0.0
            for dy in range(lr.sy):
                yy = min((y0 + r) * lr.sy + dy, H - 1)
                if lr.left and lr.sx == 2:
                    for dx, k in ((-1, 1.0), (0, 2.0), (1, 1.0)):
                        xx = min(max((x0 + c) * 2 + dx, 0), W - 1)
                        acc += k * luma[yy, xx]
                        total += k
                else:
                    for dx in range(lr.sx):
                        xx = min((x0 + c) * lr.sx + dx, W - 1)
                        acc += luma[yy, xx]
                        total += 1.0
            out[r, c] = acc / total - lr.black
    return out


#: Coverage: the lit core whose colour is the marker's, share of the peak weight.
_CORE_SHARE = 0.7
#: ... and the least background brightness, and sine squared of the angle between
#: the background's and the marker's colour, that tell the two apart; below either
#: the chroma weight stays.
_MIN_BACKGROUND = 8.0
_MIN_SIN2 = 0.04
#: ... and the least shading (coverage times shading over coverage) a ball's pixel has.
_MIN_SHADING = 0.2


@numba.njit(cache=True, nogil=True)
def _coverage(
    wgt: F4, plane_a: U1, plane_b: U1, y_roi: F8, roi: Any, bg: F8, runs: Any, comp: Any
) -> None:  # pragma: no cover - compiled
    """The chroma weights ``wgt`` (in place) as the share of each pixel the marker covers
    (``y_roi``: the luma above black under each ROI pixel).

    A pixel is ``(1 - a) B + q M`` in (luma above black, Cb, Cr about neutral):
    ``B`` the background (the ring's medians), ``M`` the marker's colour (the
    mean of its lit core, the component's pixels of at least ``_CORE_SHARE`` of
    the peak weight), ``a`` the marker's coverage and ``q`` coverage times
    shading; ``a`` by least squares over the three values, clipped to 0..1.
    Shading scales ``q`` alone, so a ball lit from one side weighs as much on
    its dark side as on its bright one. Where the background is too dark or of
    the marker's colour, the chroma weights stay.
    """
    y0, x0, h, w = roi
    row, start, end = runs
    lo, hi, _ = comp
    peak = 0.0
    for r in range(lo, hi):
        for c in range(start[r], end[r]):
            peak = max(peak, float(wgt[row[r] - y0, c - x0]))
    if not peak > 0:
        return
    m = np.zeros(3)
    n = 0
    for r in range(lo, hi):
        for c in range(start[r], end[r]):
            if wgt[row[r] - y0, c - x0] >= _CORE_SHARE * peak:
                m[0] += y_roi[row[r] - y0, c - x0]
                m[1] += plane_a[row[r], c] - 128.0
                m[2] += plane_b[row[r], c] - 128.0
                n += 1
    m /= n
    # The background's luma: the upper median of the ring, as for the chroma planes.
    ring = np.empty(2 * (h + w))
    k = 0
    for r in range(h):
        for c in range(w):
            if r == 0 or r == h - 1 or c == 0 or c == w - 1:
                ring[k] = y_roi[r, c]
                k += 1
    bg_y = np.sort(ring[:k])[k // 2]
    b = np.array([bg_y, bg[0] - 128.0, bg[1] - 128.0])
    bb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
    mm = m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
    bm = b[0] * m[0] + b[1] * m[1] + b[2] * m[2]
    det = bb * mm - bm * bm
    if bb < _MIN_BACKGROUND * _MIN_BACKGROUND or not det > _MIN_SIN2 * bb * mm:
        return
    for r in range(h):
        for c in range(w):
            d0 = y_roi[r, c] - bg_y
            d1 = plane_a[y0 + r, x0 + c] - bg[0]
            d2 = plane_b[y0 + r, x0 + c] - bg[1]
            bd = b[0] * d0 + b[1] * d1 + b[2] * d2
            md = m[0] * d0 + m[1] * d1 + m[2] * d2
            a = (bm * md - mm * bd) / det
            q = (bb * md - bm * bd) / det
            # Shading q / a of at least _MIN_SHADING: a dark pixel of no chroma
            # (cloth beside the ball) is no ball however much darker than the wall.
            a = min(a, q / _MIN_SHADING)
            wgt[r, c] = np.float32(min(max(a, 0.0), 1.0))


@numba.njit(cache=True, nogil=True)
def _weigh_out_others(
    wgt: F4, binary: U1, mine: B1, roi: Any, runs: Any, comp: Any, reach: int
) -> None:  # pragma: no cover - compiled
    """Other components reaching into the ROI weigh nothing; with ``reach >= 0``,
    neither do pixels farther than that from the component's own (in place)."""
    y0, x0, h, w = roi
    row, start, end = runs
    lo, hi, _ = comp
    if reach >= 0:
        near = np.zeros((h, w), np.bool_)
        for r in range(lo, hi):
            ry0 = max(row[r] - y0 - reach, 0)
            ry1 = min(row[r] - y0 + reach + 1, h)
            cx0 = max(start[r] - x0 - reach, 0)
            cx1 = min(end[r] - x0 + reach, w)
            for rr in range(ry0, ry1):
                for c in range(cx0, cx1):
                    near[rr, c] = True
    for r in range(h):
        for c in range(w):
            if (binary[y0 + r, x0 + c] != 0 and not mine[r, c]) or (reach >= 0 and not near[r, c]):
                wgt[r, c] = 0.0


@numba.njit(cache=True, nogil=True)
def moments(
    wgt: F4, saturate: float
) -> tuple[float, float, float, float, float, float]:  # pragma: no cover - compiled
    """:func:`weighted_centre` of one ROI (``wgt`` clipped in place)."""
    h, w = wgt.shape
    if saturate < 1:
        peak = -np.inf
        for r in range(h):
            for c in range(w):
                peak = max(peak, wgt[r, c])
        if peak > 0:
            limit = np.float32(saturate * peak)
            for r in range(h):
                for c in range(w):
                    if wgt[r, c] > limit:
                        wgt[r, c] = limit
    m00 = m10 = m01 = m20 = m11 = m02 = 0.0
    for r in range(h):
        for c in range(w):
            v = float(wgt[r, c])
            m00 += v
            m10 += v * c
            m01 += v * r
            m20 += v * c * c
            m11 += v * c * r
            m02 += v * r * r
    if not m00 > 0:
        return np.nan, np.nan, 0.0, 0.0, 0.0, 0.0
    cx = m10 / m00
    cy = m01 / m00
    return cx, cy, m00, m20 / m00 - cx * cx, m11 / m00 - cx * cy, m02 / m00 - cy * cy
