"""The gate's choices checked by the distances to a track's steady neighbours
(``TrackSettings.neighbours``, :func:`opticap.tracking._track_gate.neighbour_gate`),
and by the coasting tracks' predictions (``TrackSettings.coasting_rivals``)."""

from __future__ import annotations

import numpy as np

from opticap.evaluate import evaluate_trajectories
from opticap.tracking._track_gate import assign_points, neighbours
from opticap.tracking._track_records import HISTORY_FRAMES, OtherTracks, TrackState
from opticap.tracking.track import Tracker, TrackSettings, track_take


def _state(history_at: np.ndarray, predicted: np.ndarray) -> TrackState:
    """Tracks measured at ``history_at`` in every frame of the history, predicted at
    ``predicted``, with a loose prediction (the motion alone hardly decides)."""
    n = len(history_at)
    X = np.zeros((n, 2, 3))
    X[:, 0] = predicted
    P = np.zeros((n, 2, 2))
    P[:, 0, 0] = P[:, 1, 1] = 0.05**2
    history = np.repeat(history_at[:, None, :], HISTORY_FRAMES, axis=1)
    ones = np.ones(n, bool)
    return TrackState(np.arange(1, n + 1), X, P, np.full(n, 9), np.full(n, 9), ones, ones, history)


def _settings(neighbours_on: bool, coasting_rivals: bool = False):  # type: ignore[no-untyped-def]
    from opticap.synth.rigs import ring_rig

    tracker = Tracker(ring_rig(4, (720, 480), focal_px=700.0, seed=0), 100.0)
    return tracker._kernel_settings._replace(
        neighbours=neighbours_on, coasting_rivals=coasting_rivals
    )


def test_a_point_that_breaks_the_neighbours_distances_is_left() -> None:
    """Track 0 sits 40 mm from track 1 (coasting) and its prediction lies near track
    1's point (a sudden stop): by motion it would take track 1's marker. Its
    neighbours (tracks 2-4, already placed this frame) keep it on its own point."""
    at = np.array([[0, 0, 1.0], [0.04, 0, 1.0], [0, 0.1, 1.0], [0, 0, 1.1], [-0.1, 0, 1.0]])
    predicted = at.copy()
    predicted[0] = [0.03, 0, 1.0]
    predicted[1] = [0.045, 0, 1.0]
    state = _state(at, predicted)
    z = at[:2].copy()
    cov = np.repeat(np.eye(3)[None] * 1e-6, 2, axis=0)
    anchors = np.full((5, 3), np.nan)
    anchors[2:] = at[2:]
    group = np.array([0])
    for on, expected in ((False, [-1, 0]), (True, [0, -1])):
        out, _, _ = assign_points(
            group, z, cov, np.zeros(2), state, 10, _settings(on), OtherTracks(anchors, group[:0])
        )
        assert out.tolist() == expected, on


def test_neighbours_are_the_steady_ones() -> None:
    at = np.array([[0, 0, 1.0], [0.05, 0, 1.0], [0.3, 0, 1.0], [0.9, 0, 1.0]])
    state = _state(at, at)
    # Track 2 moves 30 mm against track 0 over the history: not steady.
    state.history[2, ::2, 0] += 0.03
    rows, mean, sigma = neighbours(0, state)
    assert rows.tolist() == [1]  # track 3 is too far
    assert np.isclose(mean[0], 0.05) and sigma[0] > 0


def test_seed_scenes_lose_no_marker_to_a_neighbour_s_motion() -> None:
    """The seed's scenes (25 fps, the feet 80-150 mm apart moving 50-100 mm a
    frame): by motion alone a track takes a neighbour's point and the marker
    comes back on a fragment; with its neighbours, none."""
    from opticap.synth.trackscenes import seed_occlusion_scene

    for n_hidden in (9, 21):
        scene = seed_occlusion_scene(n_hidden)
        obs = scene.observation
        fragments = {}
        for on in (False, True):
            # The edges' check after tracking off: it mends the 9-frame scene's too.
            settings = TrackSettings(neighbours=on, cut_wrong_edges=False)
            tracks = track_take(obs.blobs, scene.rig, scene.fps, settings)
            score = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2)
            assert score.n_swaps == 0
            fragments[on] = score.n_fragments
        assert fragments[True] == 0 < fragments[False], (n_hidden, fragments)


def test_a_point_a_coasting_neighbour_fits_is_left_to_it() -> None:
    """Track 0 was measured in the last frame, its own marker is unseen now, and
    the one point in its gate is track 1's (coasting a frame, it claims after the
    tracks measured): by motion track 0 takes it (a one-frame swap); its
    neighbours contradict it and fit track 1, so the point is left for track 1."""
    at = np.array([[0, 0, 1.0], [0.04, 0, 1.0], [0, 0.1, 1.0], [0, 0, 1.1], [-0.1, 0, 1.0]])
    state = _state(at, at)
    state.last[1] = 8  # coasting since frame 8
    z = at[1:2].copy()
    cov = np.eye(3)[None] * 1e-6
    anchors = np.full((5, 3), np.nan)
    anchors[2:] = at[2:]
    group = np.array([0])
    for later, expected in ((group[:0], [0]), (np.array([1]), [-1])):
        out, _, _ = assign_points(
            group, z, cov, np.zeros(1), state, 10, _settings(True), OtherTracks(anchors, later)
        )
        assert out.tolist() == expected, later


def test_a_point_far_out_in_a_gate_is_left_to_the_coasting_track_it_fits() -> None:
    """Track 0 (measured in the last frame, 10 mm sure) has lost its point; the one
    point in its gate, 30 mm (3 sigma) off, lies on the prediction of track 1,
    hidden for two frames: by motion alone track 0 takes it, with the coasting
    track asked it is left for track 1. No neighbours decide here."""
    at = np.array([[0, 0, 1.0], [0.03, 0, 1.0]])
    state = _state(at, at)
    state.P[0, 0, 0] = 0.01**2
    state.last[1] = 8
    z = at[1:2].copy()
    cov = np.eye(3)[None] * 1e-8
    anchors = np.full((2, 3), np.nan)
    group = np.array([0])
    for rivals, expected in ((False, [0]), (True, [-1])):
        out, _, _ = assign_points(
            group, z, cov, np.zeros(1), state, 10, _settings(False, rivals),
            OtherTracks(anchors, np.array([1])),
        )  # fmt: skip
        assert out.tolist() == expected, rivals
