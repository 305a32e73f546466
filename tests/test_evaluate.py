"""Tests of opticap.evaluate with constructed cases whose scores are known exactly."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from opticap.errors import OpticapError
from opticap.evaluate import (
    EvalSettings,
    evaluate_points,
    evaluate_trajectories,
    label_breaks,
    match_frame,
    rigid_align,
)
from opticap.model.markerset import parse_markerset
from opticap.model.points import Points
from opticap.model.trajectories import Status, Trajectories, track_id

N_FRAMES, N_MARKERS, FIRST = 200, 10, 100


def rotation(axis: list[float], angle_deg: float) -> np.ndarray:
    """Rodrigues' formula: rotation by ``angle_deg`` about ``axis``."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    a = math.radians(angle_deg)
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def truth_scene(first_frame: int = FIRST) -> Trajectories:
    """10 named markers >= 150 mm apart, moving smoothly over 200 frames (100 Hz)."""
    grid = np.array([[x, y, 1.0] for x in (0.0, 0.2, 0.4, 0.6, 0.8) for y in (0.0, 0.3)])
    t = np.arange(N_FRAMES) / 100.0
    sway = np.stack([0.3 * np.sin(t), 0.1 * np.cos(2 * t), 0.05 * t], axis=1)
    pos = grid[None, :, :] + sway[:, None, :]
    names = [f"M{j:02d}" for j in range(N_MARKERS)]
    return Trajectories.from_positions(pos, names, 100.0, first_frame=first_frame, labelled=True)


def as_tracks(truth: Trajectories, positions: np.ndarray | None = None) -> Trajectories:
    """The truth (or other positions) as unlabelled tracks T0001..T0010."""
    pos = truth.positions if positions is None else positions
    ids = [track_id(j + 1) for j in range(truth.n_markers)]
    return Trajectories.from_positions(pos, ids, truth.frame_rate, first_frame=truth.first_frame)


def as_points(truth: Trajectories, positions: np.ndarray | None = None) -> Points:
    pos = truth.positions if positions is None else positions
    rows, cols = np.nonzero(~np.isnan(pos[:, :, 0]))
    return Points(
        frame=rows + truth.first_frame, points_world=pos[rows, cols], camera_names=("a", "b")
    )


# ---------------------------------------------------------------------------- matching rule


def test_match_frame_gate_inside_and_outside() -> None:
    truth = np.array([[0.0, 0.0, 1.0]])
    inside = truth + np.array([0.0149, 0.0, 0.0])
    outside = truth + np.array([0.0151, 0.0, 0.0])
    i, j, d = match_frame(inside, truth, 15.0)
    assert (i.tolist(), j.tolist()) == ([0], [0]) and d[0] == pytest.approx(14.9, abs=1e-9)
    i, j, d = match_frame(outside, truth, 15.0)
    assert len(i) == 0 and len(d) == 0
    assert len(match_frame(np.zeros((0, 3)), truth, 15.0)[0]) == 0
    assert len(match_frame(inside, np.full((1, 3), np.nan), 15.0)[0]) == 0


def test_match_frame_maximises_gated_matches() -> None:
    # Truth A, B 15 mm apart; p1 is 14 mm from A and 1 mm from B, p2 14 mm from B and
    # 20 mm from A. Least total distance without the gate pairs p1-B, p2-A (21 mm, but
    # p2-A is beyond the gate: one match); the gated rule pairs p1-A, p2-B (two matches).
    A, B = np.array([0.0, 0.0, 0.0]), np.array([0.015, 0.0, 0.0])
    p1 = np.array([0.014, 0.0, 0.0])
    x = 0.0143
    p2 = np.array([x, math.sqrt(0.020**2 - x**2), 0.0])
    assert np.linalg.norm(p2 - B) * 1000 == pytest.approx(14.0, abs=0.01)
    i, j, d = match_frame(np.stack([p1, p2]), np.stack([A, B]), 15.0)
    assert i.tolist() == [0, 1] and j.tolist() == [0, 1]
    np.testing.assert_allclose(d, [14.0, 14.0], atol=0.01)


def test_settings_validated() -> None:
    with pytest.raises(ValueError, match="gate_mm"):
        EvalSettings(gate_mm=0.0)
    with pytest.raises(ValueError, match="gate_mm"):
        EvalSettings(gate_mm=math.nan)


# ---------------------------------------------------------------------------- points


def test_points_perfect() -> None:
    truth = truth_scene()
    s = evaluate_points(as_points(truth), truth)
    assert s.completeness == 1.0 and s.n_false == 0 and s.n_extra == 0 and s.n_missed == 0
    assert s.n_found == s.n_expected == s.n_matched == N_FRAMES * N_MARKERS
    assert s.error_world.max_mm < 1e-9 and s.error_aligned.max_mm < 1e-6
    assert s.alignment.ok and s.alignment.angle_deg < 1e-6 and s.alignment.translation_mm < 1e-6
    assert s.per_frame.frames[0] == FIRST and np.all(s.per_frame.n_matched == N_MARKERS)
    assert s.false_rate == 0.0


def test_points_noise_of_known_sigma() -> None:
    truth = truth_scene()
    sigma_mm = 1.0
    rng = np.random.default_rng(11)
    noisy = truth.positions + rng.normal(scale=sigma_mm / 1000.0, size=truth.positions.shape)
    s = evaluate_points(as_points(truth, noisy), truth)
    assert s.completeness == 1.0 and s.n_false == 0
    # 3D error of isotropic Gaussian noise: Maxwell distribution.
    median = sigma_mm * 1.5381722544550522  # sqrt(chi2.ppf(0.5, 3))
    p95 = sigma_mm * 2.7954834829151074  # sqrt(chi2.ppf(0.95, 3))
    assert s.error_world.median_mm == pytest.approx(median, abs=0.06)
    assert s.error_world.rms_mm == pytest.approx(math.sqrt(3) * sigma_mm, abs=0.06)
    assert s.error_world.mean_mm == pytest.approx(2 * math.sqrt(2 / math.pi) * sigma_mm, abs=0.06)
    assert s.error_world.p95_mm == pytest.approx(p95, abs=0.15)
    # Aligning pure noise barely changes anything.
    assert s.error_aligned.median_mm == pytest.approx(s.error_world.median_mm, abs=0.05)
    # 1 mm noise on 2000 points spread over ~0.5 m: the fitted motion is ~0.01 deg, ~0.2 mm.
    assert s.alignment.angle_deg < 0.05 and s.alignment.translation_mm < 1.0


def test_points_false_point_far_away_and_outside_frames() -> None:
    truth = truth_scene()
    good = as_points(truth)
    ghost = Points(frame=[FIRST + 7], points_world=[[5.0, 5.0, 5.0]], camera_names=("a", "b"))
    outside = Points(
        frame=[FIRST - 1, FIRST + N_FRAMES],
        points_world=[[0, 0, 1], [0, 0, 1]],
        camera_names=("a", "b"),
    )
    s = evaluate_points(Points.concat([good, ghost, outside]), truth)
    assert s.n_false == 1 and s.n_outside == 2
    assert s.n_found == N_FRAMES * N_MARKERS + 1
    assert s.false_rate == pytest.approx(1 / (N_FRAMES * N_MARKERS + 1))
    assert s.completeness == 1.0
    assert s.per_frame.n_false[7] == 1 and s.per_frame.n_false.sum() == 1


def test_points_just_inside_and_just_outside_the_gate() -> None:
    truth = truth_scene()
    pos = truth.positions.copy()
    pos[10, 0] += [0.0149, 0.0, 0.0]  # inside: matched, error 14.9 mm
    pos[20, 1] += [0.0, 0.0151, 0.0]  # outside: a false point and a miss
    s = evaluate_points(as_points(truth, pos), truth)
    assert s.n_false == 1 and s.n_missed == 1
    assert s.completeness == pytest.approx(1 - 1 / (N_FRAMES * N_MARKERS))
    assert s.error_world.max_mm == pytest.approx(14.9, abs=1e-6)
    wide = evaluate_points(as_points(truth, pos), truth, EvalSettings(gate_mm=16.0))
    assert wide.n_false == 0 and wide.completeness == 1.0
    assert wide.error_world.max_mm == pytest.approx(15.1, abs=1e-6)


def test_points_rigid_misalignment() -> None:
    truth = truth_scene()
    angle_deg = 2.0
    R = rotation([1.0, 2.0, 3.0], angle_deg)
    t = np.array([0.02, -0.01, 0.005])  # 23 mm
    moved = truth.positions @ R.T + t
    s = evaluate_points(as_points(truth, moved), truth, EvalSettings(gate_mm=100.0))
    assert s.completeness == 1.0
    assert s.error_world.median_mm > 20.0  # large in the world frame
    assert s.error_aligned.max_mm < 1e-6  # but a rigid motion away
    assert s.alignment.angle_deg == pytest.approx(angle_deg, abs=1e-6)
    R_back = s.alignment.R
    np.testing.assert_allclose(R_back, R.T, atol=1e-9)
    np.testing.assert_allclose(s.alignment.t_m, -R.T @ t, atol=1e-9)
    # With the default 15 mm gate, most of these points are beyond it.
    assert evaluate_points(as_points(truth, moved), truth).completeness < 0.5


def test_rigid_align_degenerate_cases() -> None:
    a = rigid_align(np.zeros((0, 3)), np.zeros((0, 3)))
    assert not a.ok and a.n_pairs == 0 and a.angle_deg == 0.0
    b = rigid_align([[0, 0, 0], [1, 0, 0]], [[0, 0, 0.01], [1, 0, 0.01]])
    assert not b.ok and b.translation_mm == pytest.approx(10.0)  # translation only
    with pytest.raises(ValueError, match="shape"):
        rigid_align(np.zeros((2, 3)), np.zeros((3, 3)))


def test_points_expected_mask() -> None:
    truth = truth_scene()
    expected = np.ones((N_FRAMES, N_MARKERS), dtype=bool)
    expected[:50, 3] = False  # marker 3 should not be found in frames 0..49
    pos = truth.positions.copy()
    pos[:25, 3] = np.nan  # ... and is not found in 0..24: no misses there
    s = evaluate_points(as_points(truth, pos), truth, expected=expected)
    assert s.n_expected == N_FRAMES * N_MARKERS - 50
    assert s.completeness == 1.0 and s.n_missed == 0
    assert s.n_extra == 25 and s.n_false == 0  # found in 25..49: extra, not false
    assert s.n_matched + s.n_extra + s.n_false == s.n_found
    # Without the mask, frames 0..24 of marker 3 are misses.
    plain = evaluate_points(as_points(truth, pos), truth)
    assert plain.n_missed == 25 and plain.n_extra == 0
    with pytest.raises(ValueError, match="expected"):
        evaluate_points(as_points(truth), truth, expected=expected[:10])
    with pytest.raises(ValueError, match="boolean"):
        evaluate_points(as_points(truth), truth, expected=expected.astype(int))


def test_truth_nan_is_not_expected() -> None:
    truth = truth_scene()
    pos = truth.positions.copy()
    pos[50:60, 2] = np.nan
    gappy = Trajectories.from_positions(pos, truth.marker_ids, 100.0, first_frame=FIRST)
    s = evaluate_points(as_points(gappy), gappy)
    assert s.n_expected == N_FRAMES * N_MARKERS - 10 and s.completeness == 1.0
    # A found point where the truth has nothing is false.
    s2 = evaluate_points(as_points(truth), gappy)
    assert s2.n_false == 10 and s2.completeness == 1.0


# ---------------------------------------------------------------------------- trajectories


def test_tracks_perfect() -> None:
    truth = truth_scene()
    s = evaluate_trajectories(as_tracks(truth), truth)
    assert s.completeness == 1.0 and s.n_false == 0 and s.n_swaps == 0 and s.n_fragments == 0
    assert s.error_world.max_mm < 1e-9 and s.error_aligned.max_mm < 1e-6
    assert [(i.found_id, i.truth_id, i.purity) for i in s.identities][:2] == [
        ("T0001", "M00", 1.0),
        ("T0002", "M01", 1.0),
    ]
    assert s.by_status["MEASURED"].completeness == 1.0 and s.by_status["PREDICTED"].n_found == 0
    assert math.isnan(s.label_accuracy) and s.n_label_checked == 0  # tracks are unlabelled
    assert (s.first_frame, s.n_frames) == (FIRST, N_FRAMES)


def test_tracks_swap_halfway_counts_two_events() -> None:
    truth = truth_scene()
    pos = truth.positions.copy()
    half = N_FRAMES // 2
    pos[half:, [0, 1]] = pos[half:, [1, 0]]  # tracks T0001 and T0002 exchange markers
    s = evaluate_trajectories(as_tracks(truth, pos), truth)
    assert s.completeness == 1.0 and s.error_world.max_mm < 1e-9
    assert s.n_swaps == 2  # one per track involved
    assert s.swaps_per_track["T0001"] == 1 and s.swaps_per_track["T0002"] == 1
    assert sum(s.swaps_per_track.values()) == 2
    assert [(e.frame, e.found_id, e.from_truth, e.to_truth) for e in s.swap_events] == [
        (FIRST + half, "T0001", "M00", "M01"),
        (FIRST + half, "T0002", "M01", "M00"),
    ]
    assert s.n_fragments == 2 and s.fragments_per_marker["M00"] == 1
    assert s.identities[0].purity == 0.5 and s.identities[2].purity == 1.0


def test_track_that_breaks_in_two_is_one_fragment_no_swap() -> None:
    truth = truth_scene()
    half = N_FRAMES // 2
    pos = np.concatenate([truth.positions, np.full((N_FRAMES, 1, 3), np.nan)], axis=1)
    pos[half:, N_MARKERS] = pos[half:, 0]  # a new track takes over marker 0
    pos[half:, 0] = np.nan
    ids = [track_id(j + 1) for j in range(N_MARKERS + 1)]
    found = Trajectories.from_positions(pos, ids, 100.0, first_frame=FIRST)
    s = evaluate_trajectories(found, truth)
    assert s.n_fragments == 1 and s.fragments_per_marker["M00"] == 1
    assert s.n_swaps == 0 and s.completeness == 1.0
    assert s.identities[N_MARKERS].truth_id == "M00" and s.identities[N_MARKERS].n_matched == half


def test_swap_across_a_gap_still_counts() -> None:
    truth = truth_scene()
    pos = truth.positions.copy()
    pos[90:110, 0] = np.nan  # T0001 lost for 20 frames ...
    pos[110:, 0] = truth.positions[110:, 5]  # ... and comes back on marker 5
    pos[110:, 5] = np.nan
    s = evaluate_trajectories(as_tracks(truth, pos), truth)
    assert s.swaps_per_track["T0001"] == 1 and s.n_swaps == 1
    assert s.swap_events[0].frame == FIRST + 110


def test_tracks_statuses_measured_only_and_false_samples() -> None:
    truth = truth_scene()
    pos = truth.positions.copy()
    status = np.full((N_FRAMES, N_MARKERS), Status.MEASURED, dtype=np.uint8)
    status[10:20, 0] = Status.PREDICTED
    pos[10:20, 0] += [0.005, 0.0, 0.0]  # predictions 5 mm off
    status[30:40, 1] = Status.FILLED_SPLINE
    status[40:45, 1] = Status.FILLED_RIGID
    status[50:55, 2] = Status.PREDICTED
    pos[50:55, 2] += [0.5, 0.0, 0.0]  # coasted far away: false samples and misses
    ids = [track_id(j + 1) for j in range(N_MARKERS)]
    found = Trajectories(
        positions=pos, marker_ids=ids, status=status, frame_rate=100.0, first_frame=FIRST
    )
    s = evaluate_trajectories(found, truth)
    total = N_FRAMES * N_MARKERS
    assert s.n_false == 5 and s.n_missed == 5
    assert s.by_status["PREDICTED"].n_found == 15 and s.by_status["PREDICTED"].n_false == 5
    assert s.by_status["PREDICTED"].completeness == pytest.approx(10 / total)
    assert s.by_status["PREDICTED"].error_world.median_mm == pytest.approx(5.0, abs=1e-6)
    assert s.by_status["FILLED_SPLINE"].n_matched == 10
    assert s.by_status["FILLED"].n_matched == 15
    parts = sum(s.by_status[k].completeness for k in ("MEASURED", "PREDICTED", "FILLED"))
    assert parts == pytest.approx(s.completeness)
    m = evaluate_trajectories(found, truth, EvalSettings(measured_only=True))
    assert m.n_found == total - 30 and m.n_false == 0
    assert m.completeness == pytest.approx((total - 30) / total)


def test_tracks_rigid_misalignment_and_subrange() -> None:
    truth = truth_scene()
    R = rotation([0.0, 0.0, 1.0], 1.5)
    moved = truth.positions @ R.T + np.array([0.0, 0.01, 0.0])
    found = as_tracks(truth, moved).slice_frames(FIRST + 50, FIRST + 150)
    s = evaluate_trajectories(found, truth, EvalSettings(gate_mm=60.0))
    assert (s.first_frame, s.n_frames) == (FIRST + 50, 100)
    assert s.n_expected == 100 * N_MARKERS and s.completeness == 1.0
    assert s.error_world.median_mm > 10.0 and s.error_aligned.max_mm < 1e-6
    assert s.alignment.angle_deg == pytest.approx(1.5, abs=1e-6)
    assert s.n_swaps == 0


def test_no_common_frames_is_an_error() -> None:
    truth = truth_scene()
    later = truth_scene(first_frame=FIRST + N_FRAMES)
    with pytest.raises(OpticapError, match="no frame in common"):
        evaluate_trajectories(later, truth)


def test_label_accuracy_when_both_sides_are_named() -> None:
    truth = truth_scene()
    names = list(truth.marker_ids)
    names[0], names[1] = "M01x", "M00x"  # two tracks wrongly named
    found = Trajectories.from_positions(
        truth.positions, names, 100.0, first_frame=FIRST, labelled=[True] * 9 + [False]
    )
    s = evaluate_trajectories(found, truth)
    assert s.n_label_checked == 9 * N_FRAMES
    assert s.n_label_wrong == 2 * N_FRAMES
    assert s.label_accuracy == pytest.approx(7 / 9)
    assert s.n_label_unnamed == N_FRAMES
    assert s.n_swaps == 0


def test_tracks_expected_mask() -> None:
    truth = truth_scene()
    expected = np.ones((N_FRAMES, N_MARKERS), dtype=bool)
    expected[:, 9] = False
    pos = truth.positions.copy()
    pos[:100, 9] = np.nan
    s = evaluate_trajectories(as_tracks(truth, pos), truth, expected=expected)
    assert s.completeness == 1.0 and s.n_extra == 100 and s.n_false == 0
    assert s.n_expected == N_FRAMES * (N_MARKERS - 1)


def test_scores_as_dict_and_summary() -> None:
    truth = truth_scene()
    pos = truth.positions.copy()
    pos[100:, [0, 1]] = pos[100:, [1, 0]]
    pos[5, 3] = np.nan
    track = evaluate_trajectories(as_tracks(truth, pos), truth)
    d = track.as_dict()
    json.dumps(d, allow_nan=False)  # NaN became None
    assert d["n_swaps"] == 2 and d["label_accuracy"] is None and "per_frame" not in d
    assert d["by_status"]["MEASURED"]["error_world"]["n"] == N_FRAMES * N_MARKERS - 1
    full = track.as_dict(details=True)
    json.dumps(full, allow_nan=False)
    assert len(full["per_frame"]["n_matched"]) == N_FRAMES and len(full["swap_events"]) == 2
    text = track.summary()
    assert "identity swaps" in text and "completeness" in text and "99.95 %" in text
    point = evaluate_points(as_points(truth), truth)
    pd = point.as_dict(details=True)
    json.dumps(pd, allow_nan=False)
    assert pd["completeness"] == 1.0 and pd["settings"] == {"gate_mm": 15.0}
    assert "false points" in point.summary()
    empty = evaluate_points(Points.empty(("a",)), truth)
    json.dumps(empty.as_dict(), allow_nan=False)
    assert empty.completeness == 0.0 and math.isnan(empty.false_rate)
    assert "no matches" in empty.summary()


# ---------------------------------------------------------------------------- real data

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
VENDOR = SHARED / "bts-gait9-7cam-ir" / "vendor3d.npz"


def test_real_vendor_tracks_with_a_swap() -> None:
    """The BTS vendor's 30 gappy tracks (1686 frames): a swap of two tracks is found exactly."""
    if not VENDOR.is_file():
        pytest.skip(f"real BTS data not found: {VENDOR}")
    with np.load(VENDOR) as npz:
        pos = np.transpose(npz["xyz_m"], (1, 0, 2))  # (frames, tracks, 3)
        labels = [str(s) for s in npz["labels"]]
        rate = float(npz["rate"])
    truth = Trajectories.from_positions(
        pos, labels, rate, labelled=[not n.startswith("Mk") for n in labels]
    )
    a, b = labels.index("sacrum"), labels.index("c7")
    both = np.flatnonzero(~np.isnan(pos[:, a, 0]) & ~np.isnan(pos[:, b, 0]))
    swap_at = int(both[len(both) // 2])
    swapped = pos.copy()
    swapped[swap_at:, [a, b]] = swapped[swap_at:, [b, a]]
    found = Trajectories.from_positions(
        swapped, [track_id(j + 1) for j in range(len(labels))], rate
    )
    s = evaluate_trajectories(found, truth)
    assert s.n_expected == int(np.count_nonzero(~np.isnan(pos[:, :, 0]))) and s.completeness == 1.0
    assert s.n_swaps == 2 and s.n_false == 0 and s.error_world.max_mm == 0.0
    assert {(e.frame, e.from_truth, e.to_truth) for e in s.swap_events} == {
        (swap_at, "sacrum", "c7"),
        (swap_at, "c7", "sacrum"),
    }


def test_evaluate_grouping_counts_each_kind() -> None:
    from opticap.evaluate import evaluate_grouping

    # Blobs: 0, 1 of marker 0; 2 of marker 1; 3 merged (markers 0 and 1); 4 false.
    mob = np.array([[0, -1], [0, -1], [1, -1], [0, 1], [-1, -1]])
    n_views = np.array([[2, 2]])  # one frame, both markers seen twice
    rows = np.array(
        [
            [0, 1],  # marker 0
            [2, 3],  # marker 1 (through the merged blob)
            [0, 2],  # mixed
            [4, 2],  # with a false blob
            [1, 3],  # marker 0 again: a duplicate
        ]
    )
    g = evaluate_grouping(np.zeros(5, dtype=np.int64), rows, mob, n_views)
    assert (g.share, g.n_expected, g.n_grouped, g.n_points) == (1.0, 2, 2, 5)
    assert (g.n_mixed, g.n_false, g.n_duplicate) == (1, 1, 1)
    none = evaluate_grouping(np.zeros(1, dtype=np.int64), rows[2:3], mob, n_views)
    assert none.share == 0.0 and none.n_mixed == 1


_TRIANGLE_SET = """
[markerset]
name = "tri"
units = "mm"
[reference]
"A" = [0.0, 0.0, 1000.0]
"B" = [0.0, 120.0, 1000.0]
"C" = [0.0, 0.0, 900.0]
"D" = [50.0, 0.0, 1000.0]
[[segments]]
name = "body"
markers = ["A", "B", "C", "D"]
"""


def test_label_breaks_flags_where_two_names_trade_places_and_nothing_else() -> None:
    """A moving rigid body whose reference labels B and C trade places for frames 40-79."""
    markerset = parse_markerset(_TRIANGLE_SET, "tri.toml")
    n = 150
    t = np.arange(n) / 100.0
    shape = markerset.reference_m
    angle = 0.8 * np.sin(2 * np.pi * 0.7 * t)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0] = c
    rot[:, 0, 1] = -s
    rot[:, 1, 0] = s
    rot[:, 1, 1] = c
    rot[:, 2, 2] = 1.0
    pos = np.einsum("fij,mj->fmi", rot, shape) + np.stack([0.5 * t, 0 * t, 0 * t], axis=1)[:, None]
    pos += np.random.default_rng(0).normal(0.0, 0.0005, pos.shape)
    clean = Trajectories.from_positions(pos, list(markerset.markers), 100.0)
    assert not label_breaks(clean, markerset).any()
    traded = pos.copy()
    traded[40:80, [1, 2]] = pos[40:80, [2, 1]]
    traded[100:103, 3] = np.nan  # a gap alone is not a break
    flags = label_breaks(
        Trajectories.from_positions(traded, list(markerset.markers), 100.0), markerset
    )
    assert flags[40:80, 1].all() and flags[40:80, 2].all()
    assert not flags[:, [0, 3]].any()
    assert not flags[:40].any() and not flags[80:].any()
    with pytest.raises(ValueError, match="tol_m"):
        label_breaks(clean, markerset, tol_m=0.0)
