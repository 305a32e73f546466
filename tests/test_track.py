"""Tracking with the matcher in the loop (opticap.tracking.track)."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.evaluate import evaluate_trajectories
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.model.trajectories import Status
from opticap.tracking.track import Tracker, TrackSettings, motion_matrices, track_take


def seen_blobs(
    rig: Rig,
    n_frames: int,
    points_of: Callable[[int, int], list[NDArray[np.float64]]],
    rng: np.random.Generator,
    noise_px: float,
) -> Blobs:
    """Blobs of ``n_frames`` frames: in frame ``f`` camera ``c`` sees ``points_of(f, c)``
    (world points, projected, with ``noise_px`` of Gaussian noise each axis)."""
    rows: dict[str, list[float]] = {"frame": [], "x": [], "y": []}
    cams: list[str] = []
    for f in range(n_frames):
        for c, cam in enumerate(rig.cameras):
            pts = points_of(f, c)
            if not pts:
                continue
            for x, y in cam.project(np.array(pts)) + rng.normal(0, noise_px, (len(pts), 2)):
                rows["frame"].append(f)
                rows["x"].append(float(x))
                rows["y"].append(float(y))
                cams.append(cam.name)
    return Blobs.from_camera_names(camera=cams, camera_names=rig.names, **rows)


@pytest.fixture(scope="module")
def walk4():  # type: ignore[no-untyped-def]
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 300, seed=1)
    return rig, obs, track_take(obs.blobs, rig, 100.0)


def test_real_motion_four_cameras_no_swap(walk4) -> None:  # type: ignore[no-untyped-def]
    """CMU walk, 41 markers, 4 cameras, body occluders, corrupted centroids, 100 Hz."""
    _, obs, tracks = walk4
    score = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2)
    print(score.summary())
    assert score.n_swaps == 0
    assert score.completeness >= 0.995
    assert score.false_rate < 0.01
    assert score.error_aligned.rms_mm < 1.0
    assert tracks.n_markers <= obs.truth.n_markers + 5
    st = tracks.status[~np.isnan(tracks.positions[:, :, 0])]
    assert set(np.unique(st).tolist()) <= {Status.MEASURED, Status.PREDICTED}
    assert tracks.metadata["stage"] == "track"


def test_a_streamed_take_gives_the_same_trajectories(walk4, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A long take comes as tables of whole frames (Blobs.iter_csv): the same
    trajectories as the whole table, with chunks shorter than the backward warm
    start, a gap of empty frames between two chunks, and the samples packed
    across chunk boundaries."""
    import opticap.tracking.track as track_module

    rig, obs, _ = walk4
    f = obs.blobs.frame
    blobs = obs.blobs.select((f < 150) & ((f < 63) | (f >= 74)))
    whole = track_take(blobs, rig, 100.0)
    monkeypatch.setattr(track_module, "_PACK_FRAMES", 13)
    chunks = [blobs.for_frames(a, a + 7) for a in range(0, 150, 7)]
    assert any(len(c) == 0 for c in chunks)
    streamed = track_take(iter(chunks), rig, 100.0)
    assert streamed.marker_ids == whole.marker_ids and streamed.n_frames == whole.n_frames == 150
    for name in ("positions", "status", "residual_px", "residual_mm", "n_cameras"):
        assert np.array_equal(getattr(streamed, name), getattr(whole, name), equal_nan=True), name
    assert (whole.n_cameras == 1).any()  # single-camera samples, pinned to their rays


def test_the_loop_groups_blobs_of_one_marker(walk4) -> None:  # type: ignore[no-untyped-def]
    """With the tracker's predictions the matcher groups nearly every marker seen twice.

    Measured 99.943 %, no point mixing two markers (before the matcher's hidden-behind
    rule: 99.885 % and 9 mixed points, markers in line with a camera whose one blob
    fits both).
    """
    from test_match import grouping_score

    rig, obs, _ = walk4
    tracker = Tracker(rig, 100.0)
    rows = np.arange(len(obs.blobs))
    tables = [
        tracker.step(obs.blobs, rows[sl], f).to_points() for f, sl in obs.blobs.frame_slices()
    ]
    from opticap.model.points import Points

    points = Points.concat(tables, camera_names=rig.names)
    share, mixed, from_false = grouping_score(points, obs)
    print(f"in the loop: {100 * share:.3f} % grouped, {mixed} mixed, {from_false} with false blobs")
    assert share >= 0.999
    assert mixed == 0


def test_the_first_frames_start_with_velocities_from_a_backward_pass() -> None:
    """25 fps, the CMU walk from 2 s: the hands swing past each other's markers in
    the first frames. Tracks started from nothing have no velocity yet and took
    their neighbours' points (5 swaps, measured); begun from the tracks of a
    backward pass over the first 0.2 s, none."""
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 25, seed=1, fps=25.0, start_s=2.0, size=(720, 480))
    swaps = {}
    for warm in (0.0, 0.2):
        tracks = track_take(obs.blobs, rig, 25.0, TrackSettings(warm_start_s=warm))
        swaps[warm] = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2).n_swaps
    assert swaps[0.2] == 0
    assert swaps[0.0] >= 2


def test_a_lost_track_is_stitched_to_the_one_that_continues_it() -> None:
    """Marker A is hidden from every camera for 10 frames, longer than it may coast:
    its track is lost and a new one starts when it returns; after the take the two
    are joined (stitch) into A's column, the new one's column dropped from the
    table in place, and B and C, tracked throughout, keep theirs."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    rng = np.random.default_rng(3)
    n = 90
    f = np.arange(n)[:, None]
    a = np.array([0.0, 0.0, 1.0]) + f * np.array([0.003, 0.001, 0.0])
    b = np.array([0.3, 0.2, 1.2]) + f * np.array([-0.002, 0.0, 0.001])
    c = np.array([-0.3, 0.1, 0.8]) + f * np.array([0.0, 0.002, 0.0])
    blobs = seen_blobs(
        rig, n, lambda k, _: ([] if 40 <= k < 50 else [a[k]]) + [b[k], c[k]], rng, 0.1
    )
    settings = TrackSettings(coast_s=0.03)
    tracks = track_take(blobs, rig, 100.0, settings)
    assert len(tracks.metadata["stitched"]) == 1
    assert tracks.n_markers == 3
    for truth in (a, b, c):
        err = np.linalg.norm(tracks.positions - truth[:, None], axis=-1)
        k = int(np.nanargmin(err[10]))  # its column
        seen = tracks.status[:, k] == Status.MEASURED
        assert seen.sum() >= (n - 10 if truth is a else n) - 2
        assert np.nanmax(err[seen, k]) < 0.003
    assert all(
        arr.base is None and arr.flags.c_contiguous
        for arr in (tracks.positions, tracks.status, tracks.residual_px, tracks.n_cameras)
    )
    unstitched = track_take(blobs, rig, 100.0, TrackSettings(coast_s=0.03, stitch_s=0.0))
    assert unstitched.n_markers == 4


def test_ghosts_do_not_start_tracks() -> None:
    """A false point that lives two frames never becomes a trajectory."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    rng = np.random.default_rng(0)
    n = 30
    start = np.array([0.0, 0.0, 1.0])
    path = start + np.linspace(0, 0.3, n)[:, None] * np.array([1.0, 0.2, 0.0])
    ghost = np.array([0.5, -0.4, 1.5])
    blobs = seen_blobs(
        rig, n, lambda f, c: [path[f]] + ([ghost] if f in (10, 11) else []), rng, 0.1
    )
    tracks = track_take(blobs, rig, 100.0)
    assert tracks.n_markers == 1
    err = np.linalg.norm(tracks.positions[:, 0] - path, axis=1)
    assert np.nanmax(err) < 0.003


def test_a_marker_split_in_two_points_gives_a_coasting_track_nothing() -> None:
    """Marker A is tracked; marker B, 2 cm beside A's path, is hidden from frame 20
    and its coasting prediction runs onto A. In frames 30-32 A's blobs split in two
    groups of two cameras whose points lie 9 mm above and below it (blobs cut by
    the body: the rendered walk had this). A's track takes one point; the other is
    a second image of A and must not re-identify B there (it did: B's track then
    sat on A's marker, and in the rendered walk took it over for good)."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    rng = np.random.default_rng(2)
    n = 40
    f = np.arange(n)
    a = np.column_stack([0.002 * f, 0 * f, 1.0 + 0 * f])
    b = np.column_stack([0.35 - 0.01 * f, 0.02 + 0 * f, 1.0 + 0 * f])
    off = np.array([0.0, 0.0, 0.009])

    def seen(k: int, c: int) -> list[NDArray[np.float64]]:
        pts = [a[k] + (off if c < 2 else -off) if 30 <= k < 33 else a[k]]
        return [*pts, b[k]] if k < 20 else pts

    blobs = seen_blobs(rig, n, seen, rng, 0.05)
    on_a = {}
    for within in (0.0, 0.02):
        tracks = track_take(
            blobs, rig, 100.0, TrackSettings(second_image_m=within, warm_start_s=0.0)
        )
        assert tracks.n_markers == 2
        near = np.linalg.norm(tracks.positions[20:] - a[20:, None], axis=-1) < 0.03
        measured = tracks.status[20:] == Status.MEASURED
        on_a[within] = np.flatnonzero((near & measured).any(axis=0)).tolist()
    assert on_a[0.02] == [0]  # only A's own track
    assert on_a[0.0] == [0, 1]  # without the rule B's track measures A


def test_points_on_a_merged_blob_take_their_own_image_out_of_it() -> None:
    """The CMU walk with 40 mm balls at 720x480 (3.5 % of the blobs hold two
    markers): a point whose blob holds its neighbour too takes its own image out
    of it (the blob's centre less the neighbour's projection, by their sizes).
    Measured RMS 1.17 mm and 99.80 % found, against 1.34 mm and 99.58 % with the
    blob's centre."""
    from opticap.correspondence.match import MatchSettings
    from opticap.synth.observe import ObservationModel, real_motion_take

    model = ObservationModel(marker_diameter_m=0.04)
    rig, obs = real_motion_take(4, 300, seed=1, size=(720, 480), model=model)
    score = {}
    for deblend in (False, True):
        tracks = track_take(obs.blobs, rig, 100.0, match_settings=MatchSettings(deblend=deblend))
        score[deblend] = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2)
    assert score[True].n_swaps == 0
    assert score[True].error_aligned.rms_mm < 0.92 * score[False].error_aligned.rms_mm
    assert score[True].completeness >= score[False].completeness


def test_a_single_camera_sample_sits_on_its_ray_where_its_neighbours_put_it() -> None:
    """A marker moving on a circle is seen by one camera only for 6 frames. Along
    that camera's ray the forward filter only guesses (it runs on straight);
    moved along the ray to where the track's samples on both sides put it, the
    samples are much closer to the truth."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    rng = np.random.default_rng(3)
    n = 50
    t = np.arange(n) / 100.0
    path = np.column_stack([0.3 * np.cos(8 * t), 0.3 * np.sin(8 * t), 1.0 + 0 * t])
    blobs = seen_blobs(rig, n, lambda f, c: [] if 20 <= f < 26 and c > 0 else [path[f]], rng, 0.05)
    err = {}
    for pin in (0.0, 0.1):
        tracks = track_take(blobs, rig, 100.0, TrackSettings(ray_pin_s=pin))
        assert tracks.n_markers == 1
        assert np.all(tracks.n_cameras[20:26, 0] == 1)
        err[pin] = np.linalg.norm(tracks.positions[20:26, 0] - path[20:26], axis=1).max()
    assert err[0.1] < 0.002  # measured 0.75 mm (19 mm left to the forward filter)
    assert err[0.0] > 3 * err[0.1]


def test_a_point_off_along_its_rays_pulls_its_track_less() -> None:
    """For three frames two cameras see the marker, one blob off along the
    epipolar line (a merged blob's centre), so the point lies 30 mm off along
    the poorly known direction of its two rays; then one camera alone sees it.
    Updated with its variance in the direction it moves the track, the point
    turns the track's velocity less, and the single-camera samples that follow
    (whose depth is the filter's) drift about half as far."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    c0 = rig.cameras[0].center_world
    n = 60
    t = np.arange(n) / 100.0
    path = np.column_stack([0.3 + 0.5 * t, -0.1 + 0.2 * t, 1.0 + 0 * t])

    def points_of(f: int, c: int) -> list[NDArray[np.float64]]:
        if 20 <= f < 23 and c == 2:
            ray = (path[f] - c0) / np.linalg.norm(path[f] - c0)
            return [path[f] + 0.03 * ray]  # cam 0 sees no difference
        if 20 <= f < 30 and c != 0:
            return []
        return [path[f]]

    blobs = seen_blobs(rig, n, points_of, np.random.default_rng(1), 0.05)
    drift = {}
    for anisotropic in (True, False):
        tracks = track_take(
            blobs, rig, 100.0, TrackSettings(anisotropic=anisotropic, ray_pin_s=0.0)
        )
        assert tracks.n_markers == 1
        assert tracks.n_cameras[20:23, 0].tolist() == [2, 2, 2]
        err = np.linalg.norm(tracks.positions[:, 0] - path, axis=1)
        drift[anisotropic] = err[29] - err[23]
    assert drift[True] < 0.7 * drift[False]  # measured 4 against 8 mm


def test_two_tracks_on_one_marker_keep_one() -> None:
    """Two tracks measured in the previous frame took points 4 mm apart: one marker
    (a coasting track had re-identified on a second image of it, 22 mm off, and
    then both followed it; on the lossy 8-camera walk that was a swap). The one
    with the longer run of measured frames keeps its point; the other's point is a
    second image, for no other track."""
    from opticap.tracking._track_kernels import second_images as _second_images
    from opticap.tracking.track import _one_track_a_marker

    points = np.array([[0.0, 0.0, 1.0], [0.004, 0.0, 1.0], [0.5, 0.0, 1.0]])
    point_track = np.array([0, 1, 2])
    run = np.array([1, 40, 7])
    _one_track_a_marker(points, point_track, run, 0.02)
    assert point_track.tolist() == [-1, 1, 2]
    assert _second_images(points, point_track, 0.02).tolist() == [True, False, False]


def test_stitching_joins_a_track_to_the_one_that_continues_it() -> None:
    """Track 0 ends at frame 19, track 1 starts at 25 on the same straight line,
    track 2 starts at 25 half a metre away: 1 continues 0. With a second start
    near the line (4 mm from the first), nothing is joined: both sides must be
    unique."""
    from opticap.tracking.track import _stitch

    n = 50
    f = np.arange(n)
    line = np.column_stack([0.01 * f, 0.002 * f, 1.0 + 0 * f])  # 1 m/s at 100 Hz
    pos = np.full((n, 4, 3), np.nan)
    st = np.zeros((n, 4), dtype=np.uint8)
    pos[:20, 0] = line[:20]
    pos[25:, 1] = line[25:]
    pos[25:, 2] = line[25:] + np.array([0.0, 0.5, 0.0])
    pos[25:, 3] = line[25:] + np.array([0.0, 0.5, 0.3])
    st[np.isfinite(pos[..., 0])] = Status.MEASURED
    ncam = np.where(st == Status.MEASURED, 3, 0).astype(np.int16)
    settings = TrackSettings()
    assert _stitch(pos, st, ncam, 100.0, settings) == [(0, 1)]
    pos[25:, 3] = line[25:] + np.array([0.0, 0.004, 0.0])
    assert _stitch(pos, st, ncam, 100.0, settings) == []
    assert _stitch(pos, st, ncam, 100.0, TrackSettings(stitch_s=0.04)) == []  # gap too long


def test_a_ghost_of_two_cameras_needs_longer_to_count() -> None:
    """A false point that only two cameras make, living 4 frames (100 Hz): as long
    as a track of three cameras needs (``confirm_s``), shorter than two cameras'
    0.05 s. It never becomes a trajectory; with the two-camera rule off it does."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    rng = np.random.default_rng(4)
    n = 30
    path = np.array([0.0, 0.0, 1.0]) + np.linspace(0, 0.3, n)[:, None] * np.array([1.0, 0.2, 0.0])
    ghost = np.array([0.5, -0.4, 1.5]) + np.linspace(0, 0.05, n)[:, None] * np.array([0, 1.0, 0])
    blobs = seen_blobs(
        rig, n, lambda f, c: [path[f]] + ([ghost[f]] if 10 <= f < 14 and c < 2 else []), rng, 0.1
    )
    assert track_take(blobs, rig, 100.0).n_markers == 1
    assert track_take(blobs, rig, 100.0, TrackSettings(confirm_two_s=0.0)).n_markers == 2


def test_coasting_bridges_an_occlusion_and_loss_ends_it() -> None:
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    rng = np.random.default_rng(1)
    n = 80
    t = np.arange(n) / 100.0
    path = np.column_stack([0.5 * t, 0.1 * np.sin(3 * t), 1.0 + 0 * t])
    hidden = set(range(30, 40)) | set(range(50, 80))
    blobs = seen_blobs(rig, n, lambda f, c: [] if f in hidden else [path[f]], rng, 0.1)
    tracks = track_take(blobs, rig, 100.0, TrackSettings(coast_s=0.2))
    assert tracks.n_markers == 1  # one identity through the 10-frame occlusion
    st = tracks.status[:, 0]
    assert np.all(st[30:40] == Status.PREDICTED)
    assert np.all(st[50:] == Status.MISSING)  # lost; no extrapolation after the last sighting
    err = np.linalg.norm(tracks.positions[30:40, 0] - path[30:40], axis=1)
    assert err.max() < 0.02  # a straight extrapolation of a curving path


def test_motion_matrices() -> None:
    F, Q = motion_matrices("acceleration", 0.04, 1.0)
    np.testing.assert_allclose(F, [[1, 0.04, 0.0008], [0, 1, 0.04], [0, 0, 1]])
    assert np.all(np.linalg.eigvalsh(Q) > 0)
    F, Q = motion_matrices("velocity", 0.01, 2.0)
    np.testing.assert_allclose(F, [[1, 0.01], [0, 1]])
    np.testing.assert_allclose(Q, 4.0 * np.array([[1e-6 / 3, 5e-5], [5e-5, 0.01]]))


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="model"):
        TrackSettings(model="jerk")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="coast_s"):
        TrackSettings(coast_s=0.0)
    with pytest.raises(ValueError, match="warm_start_s"):
        TrackSettings(warm_start_s=-0.1)
    with pytest.raises(ValueError, match="confirm_two_s"):
        TrackSettings(confirm_two_s=-0.1)
    with pytest.raises(ValueError, match="stitch_s"):
        TrackSettings(stitch_s=-1.0)
    with pytest.raises(ValueError, match="stitch_m"):
        TrackSettings(stitch_m=0.0)
    with pytest.raises(ValueError, match="second_image_m"):
        TrackSettings(second_image_m=float("nan"))
    with pytest.raises(ValueError, match="rejoin_s"):
        TrackSettings(rejoin_s=-1.0)


@pytest.mark.parametrize(
    ("n_hidden", "together"), [(9, False), (21, False), (32, False), (32, True)]
)
def test_seed_occlusion_test_reidentifies(n_hidden: int, together: bool) -> None:
    """The seed's test (25 fps, the body moving): a marker hidden from every camera
    comes back on its own track (the seed failed at 32 frames). The tracker
    alone starts a new track for it (a fragment, not a swap); the take's
    geometry (``rejoin_s``) puts it back on its own."""
    from opticap.synth.trackscenes import seed_occlusion_scene

    scene = seed_occlusion_scene(n_hidden, together=together)
    obs = scene.observation
    tracks = track_take(obs.blobs, scene.rig, scene.fps)
    score = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2)
    for event in scene.hidden_events:
        name = obs.truth.marker_ids[event.marker]
        assert score.fragments_per_marker.get(name, 0) == 0, (name, score.fragments_per_marker)
    assert len(tracks.metadata["rejoined"]) == len(scene.hidden_events)
    hidden = {obs.truth.marker_ids[e.marker] for e in scene.hidden_events}
    assert not [e for e in score.swap_events if {e.from_truth, e.to_truth} & hidden]
    # 32 frames alone: one swap elsewhere, left open (the heel strike at frame 6:
    # the heel's point 114 mm from its prediction, the ankle's 53 mm).
    assert score.n_swaps <= (1 if n_hidden == 32 and not together else 0)


def test_two_markers_crossing_do_not_swap() -> None:
    from opticap.synth.trackscenes import crossing_scene

    scene = crossing_scene()
    obs = scene.observation
    tracks = track_take(obs.blobs, scene.rig, scene.fps)
    score = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2)
    assert score.n_swaps == 0 and score.completeness > 0.999


BTS_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "bts-gait9-7cam-ir"


@pytest.mark.skipif(
    not (BTS_DATA / "detections.csv.gz").is_file(), reason=f"no BTS data in {BTS_DATA}"
)
def test_real_bts_take_against_the_vendors_tracks() -> None:
    """Issue #6 on the real take: 99 % of the vendor's supported samples within 15 mm,
    no verified swap, the vendor's residual or better, and no track beyond one a
    vendor marker that is not shown to lie on a real marker (benchmarks/track_real.py
    scores it; the vendor's own label trades make its raw swap count not ours)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "track_real.py"
    spec = importlib.util.spec_from_file_location("_bench_track_real", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    ref = bench.bts_reference()
    figures = bench.bts_figures(track_take(ref["blobs"], ref["rig"], 250.0), ref)
    assert figures["found_within_15mm"] >= 0.99
    assert figures["swaps_verified"] == 0
    assert figures["median_residual_px"] <= 0.131  # the vendor's own median
    # 35 tracks: one on each of the vendor's 30 markers, and 5 short ones on a
    # real marker where the vendor has none or its label is on another marker.
    assert figures["tracks_not_shown"] == 0, figures["short_tracks"]
    assert figures["tracks"] <= figures["vendor_tracks"] + figures["tracks_shown_real"]
    assert figures["ambiguities"] <= 1e-3 * figures["vendor_samples_supported"]
