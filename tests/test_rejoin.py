"""Identities after gaps by the take's own geometry (:mod:`opticap.tracking.rejoin`)."""

from __future__ import annotations

import numpy as np
import pytest

from opticap.tracking.rejoin import RejoinPlan, apply_plan, find_breaks, plan_rejoins
from opticap.tracking.track import TrackSettings, track_take


def _walking_cluster(n_frames: int = 400, fps: float = 100.0) -> np.ndarray:
    """(F, 6, 3): a rigid cluster of six markers 60-250 mm apart, carried along
    a curve and turning, so that motion alone says little after a gap."""
    rng = np.random.default_rng(3)
    shape = np.array(
        [
            [0, 0, 0],
            [0.12, 0, 0],
            [0.08, 0.05, 0.0],
            [0.2, 0.1, 0],
            [0.1, 0.2, 0.1],
            [0.05, 0.05, 0.2],
        ]
    )
    t = np.arange(n_frames) / fps
    out = np.empty((n_frames, len(shape), 3))
    for f, s in enumerate(t):
        a = 0.8 * s
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out[f] = shape @ rot.T + [1.2 * s, 0.3 * np.sin(2 * s), 1.0]
    return out + rng.normal(0, 0.0005, out.shape)


def _columns(truth: np.ndarray, pieces: list[tuple[int, int, int, int]]) -> np.ndarray:
    """A tracker's table: one column per (column, marker, first, stop) piece."""
    n_cols = 1 + max(c for c, _, _, _ in pieces)
    pos = np.full((truth.shape[0], n_cols, 3), np.nan)
    for c, m, lo, hi in pieces:
        pos[lo:hi, c] = truth[lo:hi, m]
    return pos


def _rejoined(pos: np.ndarray) -> tuple[RejoinPlan, np.ndarray]:
    """The plan for a tracker's table (every sample two-camera), and the table after it."""
    good = np.isfinite(pos[..., 0])
    plan = plan_rejoins(pos, good, good, 100.0, 60.0, (good, 4, 5))
    table = [pos]
    apply_plan(plan, table)
    return plan, table[0]


def _traded(truth: np.ndarray) -> np.ndarray:
    """The tracker's table where columns 1 and 2 trade markers at frame 200, both
    measured throughout."""
    pieces = [(c, c, 0, 400) for c in (0, 3, 4, 5)]
    pieces += [(1, 1, 0, 200), (1, 2, 200, 400), (2, 2, 0, 200), (2, 1, 200, 400)]
    return _columns(truth, pieces)


def test_a_new_track_after_a_long_gap_joins_the_marker_it_is() -> None:
    truth = _walking_cluster()
    # Marker 1 away for 150 frames (1.5 s: the cluster moved 1.8 m); it came
    # back as the tracker's column 6. Column 1 is its track before the gap.
    pieces = [(c, c, 0, 400) for c in range(6) if c != 1] + [(1, 1, 0, 100), (6, 1, 250, 400)]
    plan, out = _rejoined(_columns(truth, pieces))
    assert out.shape[1] == 6
    np.testing.assert_allclose(out[250:, 1], truth[250:, 1])
    assert [(t, x) for t, x, _ in plan.joined] == [(250, 1)]
    assert not plan.undecidable


def test_a_return_on_another_markers_track_is_taken_off_it() -> None:
    truth = _walking_cluster()
    # Marker 1 away from frame 100; at 250 the tracker put marker 2's return
    # (after its own gap) on marker 1's column, and marker 1 came back as column 6.
    pieces = [(c, c, 0, 400) for c in (0, 3, 4, 5)]
    pieces += [(1, 1, 0, 100), (1, 2, 250, 400), (2, 2, 0, 240), (6, 1, 250, 400)]
    _, out = _rejoined(_columns(truth, pieces))
    assert out.shape[1] == 6
    for m in range(6):  # every column holds one marker, before and after the gaps
        rows = np.isfinite(out[:, m, 0])
        held = np.linalg.norm(out[rows, m][:, None] - truth[rows], axis=-1).argmin(axis=1)
        assert len(set(held.tolist())) == 1, (m, set(held.tolist()))


def test_returns_without_distances_to_judge_them_keep_the_trackers_choice() -> None:
    truth = _walking_cluster()
    # Only two markers: no pair of partners; nothing is decided.
    plan, _ = _rejoined(_columns(truth, [(0, 0, 0, 400), (1, 1, 0, 100), (2, 1, 250, 400)]))
    assert not plan.changed and not plan.joined and not plan.undecidable


def test_a_walker_hidden_for_a_second_comes_back_on_its_own_track() -> None:
    """The CMU walk (4 cameras, 100 Hz): T10 hidden from every camera for 100
    frames. The tracker alone starts a new track for it; with the geometry it
    is its old one."""
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 796, seed=1)
    m = obs.truth.marker_ids.index("T10")
    hidden = np.zeros(obs.truth.positions.shape[:2], bool)
    hidden[400:500, m] = True
    _, seen = real_motion_take(4, 796, seed=1, hidden=hidden)
    b = seen.blobs
    blobs = b.select((b.frame >= 250) & (b.frame < 560))
    truth = obs.truth.positions[:, m]

    def holder(tracks, frames: range) -> set[str]:  # type: ignore[no-untyped-def]
        out = set()
        for f in frames:
            d = np.linalg.norm(tracks.positions[f - tracks.first_frame] - truth[f], axis=1)
            out.add(tracks.marker_ids[int(np.nanargmin(d))])
        return out

    for rejoin_s, same in ((0.0, False), (60.0, True)):
        tracks = track_take(blobs, rig, 100.0, TrackSettings(rejoin_s=rejoin_s))
        before, after = holder(tracks, range(390, 400)), holder(tracks, range(505, 515))
        assert len(before) == 1 and len(after) == 1
        assert (before == after) is same, (rejoin_s, before, after)


def test_a_swap_without_a_gap_is_found_and_undone() -> None:
    truth = _walking_cluster()
    pos = _traded(truth)
    breaks, _ = find_breaks(pos, np.isfinite(pos[..., 0]), 100.0)
    # The two, at the frame they traded (their neighbours see two partners move: a
    # place to decide again, where they keep their tracks).
    assert breaks[1].tolist() == [200] and breaks[2].tolist() == [200]
    _, out = _rejoined(pos)
    assert out.shape[1] == 6
    np.testing.assert_allclose(out, truth)


def test_breaks_are_found_the_same_a_block_at_a_time(monkeypatch: pytest.MonkeyPatch) -> None:
    from opticap.tracking import rejoin

    pos = _traded(_walking_cluster())
    good = np.isfinite(pos[..., 0])
    whole, drop = find_breaks(pos, good, 100.0)
    monkeypatch.setattr(rejoin, "BREAK_BLOCK", 37)
    blocks, drop_blocks = find_breaks(pos, good, 100.0)
    assert {c: v.tolist() for c, v in blocks.items()} == {c: v.tolist() for c, v in whole.items()}
    np.testing.assert_array_equal(drop_blocks, drop)
