"""Blob filters on hand-made candidates, and the weighted centre on drawn discs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.detect.filters import (
    AreaHistory,
    Candidates,
    FilterSettings,
    collect_candidates,
    filter_candidates,
    weighted_centre,
)
from opticap.model.blobs import BlobFlag

SIZE = (720, 480)
AREA = 50.0  # px^2: an 8 px marker


def cands(rows: list[tuple[float, float, float, float, float, float]]) -> Candidates:
    """Candidates from ``(x, y, area, box_w, box_h, elongation)`` rows (boxes centred)."""
    t = np.array(rows, float).reshape(-1, 6)
    x, y, area, bw, bh, e = t.T
    # second moments of an ellipse with axis ratio e and this area, major axis along x
    minor2 = area / (np.pi * e) / 4
    mu = np.column_stack([minor2 * e * e, np.zeros(len(t)), minor2])
    box = np.column_stack([np.floor(x - bw / 2), np.floor(y - bh / 2), bw, bh]).astype(np.int64)
    return Candidates(x, y, area, box, area.copy(), mu)


def single(x: float, y: float) -> tuple[float, float, float, float, float, float]:
    return (x, y, AREA, 8, 8, 1.0)


def test_singles_pass_unflagged() -> None:
    fb = filter_candidates(
        cands([single(100, 100), single(200, 100), single(300, 100)]), SIZE, FilterSettings()
    )
    assert len(fb) == 3 and np.all(fb.flags == 0) and np.all(fb.count == 1)
    assert fb.x.dtype == np.float64 and fb.area.dtype == np.float32


def test_area_relative_to_median_and_merged_count() -> None:
    rows = [single(100 * i, 100) for i in range(1, 6)]
    rows += [
        (600, 300, 2.1 * AREA, 16, 9, 1.9),  # two markers side by side
        (600, 400, 3.0 * AREA, 15, 15, 1.3),  # three in a clump
        (300, 300, 0.1 * AREA, 3, 2, 1.2),  # a speck
        (400, 300, 30 * AREA, 50, 40, 1.2),  # a room object
    ]
    fb = filter_candidates(cands(rows), SIZE, FilterSettings())
    assert len(fb) == 7
    merged = fb.flags & BlobFlag.MERGED != 0
    assert sorted(fb.count[merged].tolist()) == [2, 3]
    assert np.all(fb.count[~merged] == 1)


def test_elongated_pair_below_merge_ratio_counts_two() -> None:
    rows = [single(100 * i, 100) for i in range(1, 6)] + [(500, 300, 1.4 * AREA, 16, 7, 2.2)]
    fb = filter_candidates(cands(rows), SIZE, FilterSettings())
    assert fb.count[-1] == 2 and fb.flags[-1] & BlobFlag.MERGED


def test_shape_filters() -> None:
    rows = [single(100 * i, 100) for i in range(1, 6)]
    rows += [(500, 300, AREA, 30, 2, 5.0), (500, 400, AREA, 14, 14, 1.0)]  # a line, a ring
    fb = filter_candidates(cands(rows), SIZE, FilterSettings())
    assert len(fb) == 5


def test_split_pieces_joined() -> None:
    rows = [single(100 * i, 100) for i in range(1, 6)]
    rows += [(400, 300, 0.5 * AREA, 8, 4, 2.0), (400, 305, 0.45 * AREA, 8, 4, 2.0)]
    fb = filter_candidates(cands(rows), SIZE, FilterSettings())
    assert len(fb) == 6
    joined = np.flatnonzero(fb.flags & BlobFlag.SPLIT_JOINED)
    assert len(joined) == 1
    j = joined[0]
    # weighted by the pieces' weight sums (their areas here)
    assert fb.y[j] == pytest.approx((300 * 0.5 + 305 * 0.45) / 0.95)
    assert fb.area[j] == pytest.approx(0.95 * AREA)
    assert fb.count[j] == 1
    # two whole markers that close are not joined
    rows2 = [single(100 * i, 100) for i in range(1, 6)] + [single(400, 300), single(400, 306)]
    fb2 = filter_candidates(cands(rows2), SIZE, FilterSettings())
    assert len(fb2) == 7 and not np.any(fb2.flags & BlobFlag.SPLIT_JOINED)


def test_border_and_mask() -> None:
    rows = [single(100, 100), single(200, 100), (3.0, 200, AREA, 8, 8, 1.0)]
    fb = filter_candidates(cands(rows), SIZE, FilterSettings())
    assert (fb.flags & BlobFlag.AT_BORDER).tolist() == [0, 0, BlobFlag.AT_BORDER]
    mask = np.zeros(SIZE[::-1], bool)
    mask[95:105, 195:205] = True
    fb = filter_candidates(cands(rows), SIZE, FilterSettings(), mask=mask)
    assert len(fb) == 2 and not np.any(np.isclose(fb.x, 200))
    fb = filter_candidates(cands(rows), SIZE, FilterSettings(keep_masked=True), mask=mask)
    assert len(fb) == 3 and fb.flags[1] & BlobFlag.MASKED


def test_area_history_is_the_reference() -> None:
    history = AreaHistory(5)
    assert history.reference() is None
    for _ in range(5):
        filter_candidates(
            cands([single(100 * i, 100) for i in range(1, 4)]), SIZE, FilterSettings(), history
        )
    assert history.reference() == pytest.approx(AREA)
    # a frame with only a merged pair: judged against the history, not its own median
    fb = filter_candidates(
        cands([(300, 300, 2.0 * AREA, 16, 8, 2.0)]), SIZE, FilterSettings(), history
    )
    assert fb.count.tolist() == [2]
    empty = filter_candidates(cands([]), SIZE, FilterSettings(), history)
    assert len(empty) == 0 and empty.x.shape == (0,)
    history.reset()
    assert history.reference() is None


def test_a_history_of_distractors_alone_does_not_lock_the_markers_out() -> None:
    """Frames before the performer enters show only skin-like distractors: they make
    the history. The first frame with markers overrides it, and the history follows."""
    history = AreaHistory(5)
    blob = (0.0, 0.0, 20 * AREA, 40, 40, 1.1)
    distractors = [(100 + 200 * i, 400, *blob[2:]) for i in range(3)]
    for _ in range(5):
        filter_candidates(cands(distractors), SIZE, FilterSettings(), history)
    assert history.reference() == pytest.approx(20 * AREA)
    markers = [single(30 + 20 * i, 100 + 10 * (i % 3)) for i in range(30)]
    fb = filter_candidates(cands(markers + distractors), SIZE, FilterSettings(), history)
    assert len(fb) == 30 and np.all(fb.area == AREA)  # the markers, not the distractors
    for _ in range(3):
        filter_candidates(cands(markers + distractors), SIZE, FilterSettings(), history)
    assert history.reference() == pytest.approx(AREA)
    # A frame of a merged pair and two singles keeps judging against the history.
    few = [single(100, 100), single(200, 100), (300, 300, 2.0 * AREA, 16, 8, 2.0)]
    assert filter_candidates(cands(few), SIZE, FilterSettings(), history).count.tolist() == [
        1, 1, 2,
    ]  # fmt: skip


def test_a_history_of_specks_does_not_count_the_markers_as_merged() -> None:
    """A first frame of a few specks (the rendered take's first frame on one camera),
    then the markers with the specks: the reference must settle on the markers.

    Before, the history kept only the blobs it judged single: half-way between the
    specks and the markers, it counted every marker as two and remembered the
    specks, counting the markers as merged for the rest of the take."""
    history = AreaHistory(25)
    specks = [(100 + 50 * i, 450, 0.1 * AREA, 3, 2, 1.2) for i in range(4)]
    filter_candidates(cands(specks), SIZE, FilterSettings(), history)
    markers = [single(30 + 20 * i, 100 + 10 * (i % 3)) for i in range(30)]
    for _ in range(10):
        fb = filter_candidates(cands(markers + specks), SIZE, FilterSettings(), history)
        assert np.all(fb.count[fb.area == AREA] == 1)
    assert history.reference() == pytest.approx(AREA)


def _disc(cx: float, cy: float, r: float, shape: tuple[int, int] = (40, 40)) -> NDArray[np.float32]:
    """Anti-aliased disc (coverage 0..1) by 16x supersampling."""
    ss = 16
    h, w = shape
    ys, xs = np.mgrid[0 : h * ss, 0 : w * ss]
    inside = (xs / ss - 0.5 + 0.5 / ss - cx) ** 2 + (ys / ss - 0.5 + 0.5 / ss - cy) ** 2 < r * r
    return inside.reshape(h, ss, w, ss).mean(axis=(1, 3)).astype(np.float32)


def test_weighted_centre_beats_binary_mean() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        cx, cy = rng.uniform(7, 8, 2)
        cover = _disc(cx, cy, 4.0, (15, 15))  # the ROI: the disc's box grown by 2 px
        binary = (cover > 0.5).astype(np.uint8) * 255
        m = cv2.moments(binary, binaryImage=True)
        binary_err = np.hypot(m["m10"] / m["m00"] - cx, m["m01"] / m["m00"] - cy)
        noisy = cover * 80 + rng.normal(0, 1, cover.shape).astype(np.float32)
        x, y, *_ = weighted_centre(noisy, 1.0)
        err = np.hypot(x - cx, y - cy)
        assert err < 0.06  # px, with noise 1/80 of the signal over a 15 x 15 ROI
        assert err < binary_err or binary_err < 0.06


def test_collect_candidates_maps_subsampled_planes() -> None:
    # one disc drawn on a half-size plane: centres map with scale 2 and offset 0.5
    cover = _disc(20.3, 17.6, 3.0)
    binary = ((cover > 0.5) * 255).astype(np.uint8)
    plane = np.rint(30 + 200 * cover).astype(np.uint8)  # intensity over a flat background
    c = collect_candidates(binary, (plane,), scale=(2, 2), offset=(0.5, 0.5), saturate=1.0)
    assert len(c) == 1
    assert c.x[0] == pytest.approx(2 * 20.3 + 0.5, abs=0.05)
    assert c.y[0] == pytest.approx(2 * 17.6 + 0.5, abs=0.05)
    assert c.area[0] == 4 * np.count_nonzero(binary)
    empty = np.zeros((8, 8), np.uint8)
    assert len(collect_candidates(empty, (empty,))) == 0
    with pytest.raises(ValueError, match="chroma"):
        collect_candidates(binary, (plane,), weight="chroma")


def test_collect_candidates_measures_each_component_alone() -> None:
    """Two discs whose grown boxes overlap: each centre from its own pixels only,
    the neighbour's pixels weighing nothing, and the same as measuring it alone
    (sharp discs: a neighbour's anti-aliased fringe below the threshold would weigh)."""
    a = _disc(12.2, 14.7, 3.0, (40, 40))
    b = _disc(19.6, 15.1, 2.5, (40, 40))
    both = np.maximum(a, b)
    binary = ((both > 0.5) * 255).astype(np.uint8)
    assert len(cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0]) == 2
    plane = np.where(binary > 0, 200, 20).astype(np.uint8)
    c = collect_candidates(binary, (plane,), pad=3)
    order = np.argsort(c.x)
    for k, disc in zip(order, (a, b), strict=True):
        alone = ((disc > 0.5) * 255).astype(np.uint8)
        ref = collect_candidates(alone, (np.where(alone > 0, 200, 20).astype(np.uint8),), pad=3)
        assert c.area[k] == ref.area[0] == np.count_nonzero(alone)
        assert c.x[k] == pytest.approx(ref.x[0], abs=1e-9)
        assert c.y[k] == pytest.approx(ref.y[0], abs=1e-9)
    # chroma: two planes, the weight along the blob's own colour
    u = np.where(binary > 0, 68, 128).astype(np.uint8)
    v = np.where(binary > 0, 178, 128).astype(np.uint8)
    cc = collect_candidates(binary, (u, v), weight="chroma", pad=3)
    assert np.allclose(np.sort(cc.x), np.sort(c.x), atol=1e-6)


def test_settings_validate_and_round_trip() -> None:
    s = FilterSettings(max_markers=3, keep_masked=True)
    assert FilterSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="min_area_px"):
        FilterSettings(min_area_px=10, max_area_px=5)
    with pytest.raises(ValueError, match="unknown filter settings"):
        FilterSettings.from_dict({"colour": 1})
