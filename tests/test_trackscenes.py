"""Tests of the tracker's acceptance scenes (opticap.synth.trackscenes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from opticap.detect.bright import BrightSettings
from opticap.detect.run import detect_take
from opticap.errors import SceneError
from opticap.model.trajectories import Trajectories
from opticap.synth.trackscenes import (
    CROSSING_MARKERS,
    NEIGHBOUR_MAX_M,
    SCENE_MODEL,
    SINGLE_CANDIDATES,
    CrossingEvent,
    HiddenEvent,
    TrackScene,
    crossing_scene,
    render_track_scene,
    seed_occlusion_scene,
)


@pytest.fixture(scope="module", params=[9, 21, 32])
def single(request: pytest.FixtureRequest) -> TrackScene:
    return seed_occlusion_scene(request.param)


@pytest.fixture(scope="module")
def pair() -> TrackScene:
    return seed_occlusion_scene(32, together=True)


@pytest.fixture(scope="module")
def crossing() -> TrackScene:
    return crossing_scene()


def _check_hiding(scene: TrackScene) -> None:
    """Each hidden marker: in no blob of any camera exactly in its frames, seen around them."""
    obs = scene.observation
    mask = np.zeros_like(scene.hidden)
    assert len(scene.hidden_events) == len(scene.events) and not scene.crossing_events
    for event in scene.hidden_events:
        frames = np.arange(event.first_frame, event.first_frame + event.n_frames)
        mask[frames, event.marker] = True
        assert not obs.visible[frames, :, event.marker].any()
        in_blob = (obs.markers_of_blob == event.marker).any(axis=1)
        assert not np.isin(obs.blobs.frame[in_blob], frames).any()
        # Seen by two or more cameras just before and just after the gap ...
        assert obs.n_views[event.first_frame - 1, event.marker] >= 2
        assert obs.n_views[event.first_frame + event.n_frames, event.marker] >= 2
        # ... and in the geometry of the gap the cameras would have seen it.
        assert np.isfinite(obs.true_xy_px[frames, :, event.marker]).all()
    np.testing.assert_array_equal(scene.hidden, mask)
    assert not scene.hidden.flags.writeable


def test_one_marker_hidden_from_every_camera(single: TrackScene) -> None:
    (event,) = single.hidden_events
    marker, first, n = event  # a plain (marker, first frame, n frames) tuple too
    assert event == HiddenEvent(marker, first, n) and single.events == (event,)
    assert single.n_frames == 2 * 20 + n and event.first_frame == 20
    assert single.fps == 25.0 and len(single.rig) == 4
    assert all(c.size == (720, 480) for c in single.rig)
    assert single.marker_names[event.marker] in SINGLE_CANDIDATES
    _check_hiding(single)
    # Nothing else is hidden on purpose: other markers are seen as a rendered take's are.
    others = np.delete(single.observation.n_views, event.marker, axis=1)
    assert (others >= 2).mean() > 0.97
    # It moves a lot while hidden (measured: 965, 1122, 1027 mm for 9, 21, 32 frames).
    chord_mm, path_mm = single.displacement_mm(event)
    assert chord_mm > 600.0 and path_mm >= chord_mm
    assert f"({n} frames)" in single.description and f"{chord_mm:.0f} mm" in single.description


def test_two_neighbours_hidden_together(pair: TrackScene) -> None:
    assert len(pair.events) == 2
    events = pair.hidden_events
    assert len(events) == 2
    a, b = (e.marker for e in events)
    assert {(e.first_frame, e.n_frames) for e in events} == {(20, 32)}
    _check_hiding(pair)
    truth = pair.observation.truth.positions
    apart = np.linalg.norm(truth[:, a] - truth[:, b], axis=1)
    assert apart.max() < NEIGHBOUR_MAX_M  # measured 0.12-0.13 m (LKNE and LSHN)
    assert min(pair.displacement_mm(e)[0] for e in events) > 600.0
    assert a != b


def test_scenes_are_deterministic_and_seeded() -> None:
    one, two = seed_occlusion_scene(9), seed_occlusion_scene(9)
    for key in ("frame", "camera", "x", "y", "area"):
        np.testing.assert_array_equal(
            getattr(one.observation.blobs, key), getattr(two.observation.blobs, key)
        )
    np.testing.assert_array_equal(one.hidden, two.hidden)
    assert one.events == two.events and one.description == two.description
    other = seed_occlusion_scene(9, seed=1)
    assert not np.allclose(other.rig.cameras[0].K, one.rig.cameras[0].K)
    c1, c2 = crossing_scene(seed=3), crossing_scene(seed=3)
    np.testing.assert_array_equal(c1.observation.truth.positions, c2.observation.truth.positions)
    np.testing.assert_array_equal(c1.observation.blobs.x, c2.observation.blobs.x)
    c3 = crossing_scene(seed=4)
    assert not np.allclose(
        c3.observation.truth.positions[:, -1], c1.observation.truth.positions[:, -1]
    )


def test_crossing_pair_closest_approach_and_views(crossing: TrackScene) -> None:
    (event,) = crossing.crossing_events
    assert crossing.events == (event,) and not crossing.hidden_events
    assert isinstance(event, CrossingEvent)
    names = crossing.marker_names
    assert (names[event.marker_a], names[event.marker_b]) == CROSSING_MARKERS
    assert len(names) == 43 and crossing.fps == 100.0 and not crossing.hidden.any()
    truth = crossing.observation.truth.positions
    apart = np.linalg.norm(truth[:, event.marker_a] - truth[:, event.marker_b], axis=1)
    assert int(np.argmin(apart)) == event.frame == crossing.n_frames // 2
    assert apart.min() == pytest.approx(0.03, abs=1e-9) and event.distance_m == pytest.approx(0.03)
    # They do cross: far apart at both ends, walking speeds.
    assert apart[0] > 0.5 and apart[-1] > 0.5
    speed = np.linalg.norm(np.diff(truth[:, [event.marker_a, event.marker_b]], axis=0), axis=-1)
    assert 0.9 < speed.mean() * 100.0 < 1.7
    views = crossing.observation.n_views
    around = slice(event.frame - 10, event.frame + 11)
    assert (views[around][:, [event.marker_a, event.marker_b]] >= 2).all()
    # The body is there too, and seen as usual.
    assert (views[:, :41] >= 2).mean() > 0.97
    closer = crossing_scene(min_distance_m=0.025, seed=1)
    t = closer.observation.truth.positions
    assert np.linalg.norm(t[:, -2] - t[:, -1], axis=1).min() == pytest.approx(0.025, abs=1e-9)


def test_bad_arguments_name_the_problem() -> None:
    with pytest.raises(SceneError, match="n_hidden_frames"):
        seed_occlusion_scene(0)
    with pytest.raises(SceneError, match="excerpt"):
        seed_occlusion_scene(180)
    with pytest.raises(SceneError, match="n_cameras"):
        seed_occlusion_scene(9, n_cameras=1)
    with pytest.raises(SceneError, match="min_distance_m"):
        crossing_scene(min_distance_m=SCENE_MODEL.marker_diameter_m / 2)
    with pytest.raises(SceneError, match="fps"):
        crossing_scene(fps=0.0)


def test_render_misses_the_hidden_marker_in_its_frames(tmp_path: Path) -> None:
    scene = seed_occlusion_scene(4, n_cameras=3, margin_frames=3)
    (event,) = scene.hidden_events
    folder = render_track_scene(scene, tmp_path / "take", workers=1)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["frames"] == 10 and manifest["events"][0]["marker"] == event.marker
    truth = Trajectories.load(folder / "truth" / "trajectories.npz")
    np.testing.assert_array_equal(truth.positions, scene.observation.truth.positions)
    blobs = detect_take(
        folder / "videos", dict.fromkeys(scene.rig.names, BrightSettings()), workers=1
    )
    obs = scene.observation
    frames = range(event.first_frame, event.first_frame + event.n_frames)
    for f in range(scene.n_frames):
        found = 0
        for c in range(len(scene.rig)):
            xy = obs.true_xy_px[f, c, event.marker]
            rows = (blobs.frame == f) & (blobs.camera == c)
            gap = np.hypot(blobs.x[rows] - xy[0], blobs.y[rows] - xy[1])
            near = gap.min() if gap.size else np.inf
            if f in frames:
                others = np.hypot(*(obs.true_xy_px[f, c] - xy).T)
                others[event.marker] = np.inf
                if np.nanmin(others) > 4.0:  # nothing else drawn there
                    assert near > 2.0, (f, c, near)
            elif obs.visible[f, c, event.marker]:
                found += near < 0.5
        if f in (event.first_frame - 1, event.first_frame + event.n_frames):
            assert found >= 2  # detected in two or more cameras just before and after
    # The renderer's truth agrees: not drawn in its frames, drawn around them.
    with np.load(folder / "truth" / "image_truth.npz") as image:
        fraction = image["visible_fraction"][:, :, event.marker]  # (C, F)
        np.testing.assert_array_equal(image["hidden"], scene.hidden)
    assert (fraction[:, list(frames)] == 0).all()
    around = [event.first_frame - 1, event.first_frame + event.n_frames]
    assert (fraction[:, around] > 0.5).sum(axis=0).min() >= 2
