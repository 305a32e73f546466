"""Tests of the 2D observation model (opticap.synth.observe)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from opticap.errors import SceneError
from opticap.io.c3d import MarkerMotion
from opticap.model.blobs import BlobFlag
from opticap.model.rig import Rig
from opticap.model.trajectories import Trajectories
from opticap.synth.centroid import sphere_image_centroid
from opticap.synth.motion import BodyCapsules, static_grid
from opticap.synth.observe import (
    MIN_VISIBLE_FRACTION,
    Observation,
    ObservationModel,
    observe,
    real_motion_take,
)
from opticap.synth.rigs import ring_rig

CLEAN = ObservationModel(
    noise_px=0.0, drop_rate=0.0, false_per_camera_frame=0.0, static_reflections=0
)


@pytest.fixture(scope="module")
def rig4() -> Rig:
    return ring_rig(4, (1280, 1024), focal_px=1024.0, seed=3)


@pytest.fixture(scope="module")
def take4() -> tuple[Rig, Observation]:
    return real_motion_take(4, 200)


def _still(points: np.ndarray, n_frames: int = 3) -> np.ndarray:
    return np.broadcast_to(np.asarray(points, dtype=np.float64), (n_frames, *np.shape(points)))


def _blobs_of(obs: Observation, frame: int, camera: int) -> np.ndarray:
    b = obs.blobs
    return np.flatnonzero((b.frame == frame) & (b.camera == camera))


# ----------------------------------------------------------------------------- the real take


def test_real_motion_take_4_and_8_cameras_see_the_performer() -> None:
    for n in (4, 8):
        t0 = time.perf_counter()
        rig, obs = real_motion_take(n, 120)
        seconds = time.perf_counter() - t0
        assert seconds < 10.0
        assert rig.names == obs.blobs.camera_names and len(rig) == n
        assert obs.visible.shape == (120, n, 41)
        assert len(obs.truth.marker_ids) == 41 and obs.truth.labelled.all()
        assert np.isfinite(obs.truth.positions).all()
        # Every camera has the performer in view: all markers project inside every image.
        for c, cam in enumerate(rig.cameras):
            assert cam.in_image(obs.true_xy_px[:, c].reshape(-1, 2)).mean() > 0.99
            # ... and sees most of them (the rest hidden by the body or merged away).
            assert obs.visible[:, c].mean() > 0.6
        # Correspondence needs two views: nearly every marker-frame has them.
        assert (obs.n_views >= 2).mean() > (0.99 if n == 4 else 0.999)
        assert set(np.unique(obs.blobs.frame)) == set(range(120))


def test_real_motion_take_is_deterministic_and_seeded(take4: tuple[Rig, Observation]) -> None:
    rig, obs = take4
    _, obs2 = real_motion_take(4, 200)
    for key in ("frame", "camera", "x", "y", "xu", "yu", "area", "count", "flags"):
        np.testing.assert_array_equal(getattr(obs.blobs, key), getattr(obs2.blobs, key))
    np.testing.assert_array_equal(obs.markers_of_blob, obs2.markers_of_blob)
    np.testing.assert_array_equal(obs.visible, obs2.visible)
    _, other = real_motion_take(4, 200, model=ObservationModel(seed=1))
    assert len(other.blobs) != len(obs.blobs) or not np.array_equal(other.blobs.x, obs.blobs.x)
    # The seed argument moves the rig, not the corruption.
    rig3, _ = real_motion_take(4, 5, seed=1)
    assert not np.allclose(rig3.cameras[0].K, rig.cameras[0].K)


def test_real_motion_take_rejects_too_many_frames() -> None:
    with pytest.raises(SceneError, match="n_frames"):
        real_motion_take(4, 10_000)
    with pytest.raises(SceneError, match="n_cameras"):
        real_motion_take(1, 10)


# ----------------------------------------------------------------------------- noise and truth


def test_noise_std_on_unmerged_blobs(take4: tuple[Rig, Observation]) -> None:
    _, obs = take4
    b = obs.blobs
    single = (obs.marker >= 0) & (b.count == 1) & ((b.flags & BlobFlag.AT_BORDER) == 0)
    assert single.sum() > 10_000
    true = obs.true_xy_px[b.frame[single], b.camera[single], obs.marker[single]]
    err = np.column_stack([b.x[single], b.y[single]]) - true
    std = err.std(axis=0)
    assert np.all(np.abs(std / obs.model.noise_px - 1.0) < 0.1), std
    assert np.all(np.abs(err.mean(axis=0)) < 0.01)


def test_clean_blobs_sit_on_the_true_centroid(rig4: Rig) -> None:
    grid = static_grid(4, 0.3, 1.0, n_frames=2)
    obs = observe(grid, rig4, CLEAN)
    b = obs.blobs
    assert (obs.marker >= 0).all() and (b.count == 1).all()
    true = obs.true_xy_px[b.frame, b.camera, obs.marker]
    np.testing.assert_allclose(np.column_stack([b.x, b.y]), true, atol=1e-9)
    # The closed-form centroid and area agree with the outline integral of the renderer's truth.
    for c, cam in enumerate(rig4.cameras):
        xy, area = sphere_image_centroid(cam, grid.points_world[0], 0.014, 2048)
        np.testing.assert_allclose(obs.true_xy_px[0, c], xy, atol=0.002)
        rows = _blobs_of(obs, 0, c)
        np.testing.assert_allclose(b.area[rows], area[obs.marker[rows]], rtol=1e-4)


def test_undistorted_columns_follow_the_rig(take4: tuple[Rig, Observation]) -> None:
    rig, obs = take4
    b = obs.blobs
    assert np.isfinite(b.xu).all() and np.isfinite(b.yu).all()
    for c, cam in enumerate(rig.cameras):
        rows = b.camera == c
        expected = cam.undistort_px(np.column_stack([b.x[rows], b.y[rows]]))
        np.testing.assert_allclose(np.column_stack([b.xu[rows], b.yu[rows]]), expected, atol=1e-9)


def test_rows_are_in_raster_order(take4: tuple[Rig, Observation]) -> None:
    _, obs = take4
    b = obs.blobs
    same = (np.diff(b.frame) == 0) & (np.diff(b.camera) == 0)
    dy = np.diff(b.y)
    assert np.all(dy[same] >= 0)
    assert np.all(np.diff(b.x)[same & (dy == 0)] >= 0)


# ----------------------------------------------------------------------------- visibility


def test_visible_is_consistent_with_blobs(take4: tuple[Rig, Observation]) -> None:
    _, obs = take4
    b = obs.blobs
    members = obs.markers_of_blob
    assert members.shape[0] == len(b) and members.shape[1] >= 2  # the take has merged blobs
    np.testing.assert_array_equal(members[:, 0], obs.marker)
    # count is the number of markers listed; false blobs list none and count 1.
    listed = (members >= 0).sum(axis=1)
    real = obs.marker >= 0
    np.testing.assert_array_equal(b.count[real], listed[real])
    assert (b.count[~real] == 1).all() and (listed[~real] == 0).all()
    merged = (b.flags & BlobFlag.MERGED) != 0
    np.testing.assert_array_equal(merged, b.count >= 2)
    # Each visible marker is in exactly one blob of its camera and frame, and only those.
    rows, cols = np.nonzero(members >= 0)
    f, c, m = b.frame[rows], b.camera[rows], members[rows, cols]
    assert obs.visible[f, c, m].all()
    assert len(rows) == int(obs.visible.sum())
    keys = (f * 100 + c) * 100 + m
    assert len(np.unique(keys)) == len(keys)
    np.testing.assert_array_equal(obs.n_views, obs.visible.sum(axis=1))


def test_markers_behind_or_outside_are_not_observed(rig4: Rig) -> None:
    cam = rig4.cameras[0]
    behind = cam.center_world - 0.5 * cam.R_cam_from_world[2]  # half a metre behind camera 0
    far_side = cam.center_world + 20.0 * cam.R_cam_from_world[0]  # far to its right
    obs = observe(_still([[0.0, 0.0, 1.0], behind, far_side]), rig4, CLEAN)
    assert obs.visible[:, 0, 0].all()
    assert not obs.visible[:, 0, 1:].any()
    assert np.isnan(obs.true_xy_px[:, 0, 1]).all()


def test_drop_rate(rig4: Rig) -> None:
    grid = static_grid(5, 0.25, 1.0, n_frames=400)
    model = dataclasses.replace(CLEAN, drop_rate=0.2, occlusion=False)
    obs = observe(grid, rig4, model)
    assert abs(obs.visible.mean() - 0.8) < 0.01
    assert len(obs.blobs) == int(obs.visible.sum())


# ----------------------------------------------------------------------------- merging


def _pair_along_ray(rig: Rig, lateral: float, behind: float) -> np.ndarray:
    """Two markers: B ``behind`` m farther than A on camera 0's ray, ``lateral`` m to the side."""
    cam = rig.cameras[0]
    a = np.array([0.0, 0.0, 1.0])
    ray = a - cam.center_world
    ray /= np.linalg.norm(ray)
    side = np.cross(ray, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    return np.stack([a, a + behind * ray + lateral * side])


def test_overlapping_markers_merge_into_one_blob(rig4: Rig) -> None:
    pts = _pair_along_ray(rig4, lateral=0.004, behind=0.06)
    obs = observe(_still(pts), rig4, dataclasses.replace(CLEAN, occlusion=False))
    b = obs.blobs
    rows = _blobs_of(obs, 0, 0)
    assert len(rows) == 1
    row = rows[0]
    assert b.count[row] == 2 and b.flags[row] & BlobFlag.MERGED
    assert obs.marker[row] == 0  # the nearer, larger marker first
    assert sorted(obs.markers_of_blob[row, :2].tolist()) == [0, 1]
    # Area-weighted centre, between the two true centroids.
    xy, area = sphere_image_centroid(rig4.cameras[0], pts, 0.014, 1024)
    expected = (area[:, None] * xy).sum(axis=0) / area.sum()
    np.testing.assert_allclose([b.x[row], b.y[row]], expected, atol=1e-3)
    np.testing.assert_allclose(b.area[row], area.sum(), rtol=1e-3)
    t = np.dot(expected - xy[0], xy[1] - xy[0]) / np.dot(xy[1] - xy[0], xy[1] - xy[0])
    assert 0.0 < t < 0.5  # nearer marker is larger, so the centre is closer to it
    assert obs.visible[:, 0].all()
    # From the side the two markers (6 cm apart) are two blobs.
    assert any(len(_blobs_of(obs, 0, c)) == 2 for c in (1, 2, 3))


def test_a_marker_hidden_behind_another_is_not_seen(rig4: Rig) -> None:
    pts = _pair_along_ray(rig4, lateral=0.002, behind=0.06)
    obs = observe(_still(pts), rig4, CLEAN)
    rows = _blobs_of(obs, 0, 0)
    assert len(rows) == 1
    assert obs.blobs.count[rows[0]] == 1 and obs.blobs.flags[rows[0]] == 0
    assert obs.visible[0, 0].tolist() == [True, False]
    np.testing.assert_allclose(
        [obs.blobs.x[rows[0]], obs.blobs.y[rows[0]]], obs.true_xy_px[0, 0, 0], atol=1e-9
    )
    assert MIN_VISIBLE_FRACTION == 0.5
    # Kept apart by a small merge_px, the hidden marker still makes no blob of its own.
    apart = observe(_still(pts), rig4, dataclasses.replace(CLEAN, merge_px=0.1))
    assert len(_blobs_of(apart, 0, 0)) == 1 and apart.visible[0, 0].tolist() == [True, False]


def test_merge_px_rule(rig4: Rig) -> None:
    pts = _pair_along_ray(rig4, lateral=0.025, behind=0.0)  # 25 mm apart: discs do not touch
    obs = observe(_still(pts), rig4, CLEAN)
    assert len(_blobs_of(obs, 0, 0)) == 2
    gap = np.linalg.norm(np.diff(obs.true_xy_px[0, 0], axis=0))
    merged = observe(_still(pts), rig4, dataclasses.replace(CLEAN, merge_px=float(gap) + 0.5))
    rows = _blobs_of(merged, 0, 0)
    assert len(rows) == 1 and merged.blobs.count[rows[0]] == 2
    np.testing.assert_allclose(
        [merged.blobs.x[rows[0]], merged.blobs.y[rows[0]]],
        obs.true_xy_px[0, 0].mean(axis=0),
        atol=0.05,
    )


# ----------------------------------------------------------------------------- false blobs


def test_false_blob_rate_is_poisson(rig4: Rig) -> None:
    nothing = np.full((3000, 1, 3), np.nan)
    model = dataclasses.replace(CLEAN, false_per_camera_frame=1.5)
    obs = observe(nothing, rig4, model)
    b = obs.blobs
    assert (obs.marker == -1).all() and not obs.visible.any()
    counts = np.zeros((3000, 4))
    np.add.at(counts, (b.frame, b.camera), 1)
    mean, var = counts.mean(), counts.var()
    assert abs(mean - 1.5) < 4 * np.sqrt(1.5 / counts.size)
    assert abs(var / mean - 1.0) < 0.1  # Poisson: variance equals the mean
    cam = rig4.cameras[0]
    assert abs(b.x.mean() - (cam.width - 1) / 2) < 0.03 * cam.width
    assert cam.in_image(np.column_stack([b.x, b.y])).all()


def test_static_reflections_stay_in_place(rig4: Rig) -> None:
    model = dataclasses.replace(CLEAN, static_reflections=3)
    obs = observe(np.full((50, 1, 3), np.nan), rig4, model)
    b = obs.blobs
    assert len(b) == 50 * 4 * 3
    for c in range(4):
        rows = np.flatnonzero(b.camera == c)
        xy = np.column_stack([b.x[rows], b.y[rows]]).reshape(50, 3, 2)
        np.testing.assert_array_equal(xy, np.broadcast_to(xy[0], xy.shape))
    first = np.column_stack([b.x, b.y])[_blobs_of(obs, 0, 0)]
    other = np.column_stack([b.x, b.y])[_blobs_of(obs, 0, 1)]
    assert not np.allclose(first, other)


# ----------------------------------------------------------------------------- body occlusion


def test_a_marker_behind_a_capsule_is_hidden(rig4: Rig) -> None:
    cam = rig4.cameras[0]
    marker = np.array([0.0, 0.0, 1.0])
    ray = marker - cam.center_world
    ray /= np.linalg.norm(ray)
    mid = marker - 0.5 * ray  # half a metre in front of the marker, towards camera 0
    half = np.array([0.0, 0.0, 0.2])
    ends = np.stack([mid - half, mid + half])[None]  # one vertical capsule, 0.4 m long
    capsules = BodyCapsules(("torso",), ends, np.array([0.1]))
    obs = observe(_still(marker[None]), rig4, CLEAN, capsules=capsules)
    assert not obs.visible[:, 0, 0].any()
    assert obs.visible[:, 1:, 0].any()  # some other camera still sees it
    clear = observe(
        _still(marker[None]), rig4, dataclasses.replace(CLEAN, occlusion=False), capsules
    )
    assert clear.visible[:, 0, 0].all()
    # A capsule beside the ray hides nothing.
    shifted = BodyCapsules(("torso",), ends + 0.5 * np.cross(ray, [0, 0, 1]), np.array([0.1]))
    assert observe(_still(marker[None]), rig4, CLEAN, capsules=shifted).visible[:, 0, 0].all()


def test_body_occlusion_in_the_real_take(take4: tuple[Rig, Observation]) -> None:
    _, obs = take4
    model = dataclasses.replace(obs.model, occlusion=False)
    _, open_view = real_motion_take(4, 200, model=model)
    hidden = 1.0 - obs.visible.mean() / open_view.visible.mean()
    assert 0.05 < hidden < 0.5  # the body hides a real share of the markers, not most


# ----------------------------------------------------------------------------- inputs


def test_inputs_motion_trajectories_and_array(rig4: Rig) -> None:
    grid = static_grid(3, 0.3, 1.0, n_frames=4, rate_hz=50.0)
    model = ObservationModel(seed=5)
    a = observe(grid, rig4, model)
    traj = Trajectories.from_positions(grid.points_world, grid.names, 50.0)
    b = observe(traj, rig4, model)
    c = observe(np.asarray(grid.points_world), rig4, model, fps=50.0, names=grid.names)
    for other in (b, c):
        np.testing.assert_array_equal(a.blobs.x, other.blobs.x)
        assert other.truth.marker_ids == grid.names and other.truth.frame_rate == 50.0
    assert a.truth.labelled.all()
    one = np.full((2, 1, 3), 1.0)
    assert observe(one, rig4).truth.marker_ids == ("m0",)


@pytest.mark.parametrize(
    "field, value",
    [
        ("noise_px", -0.1),
        ("marker_diameter_m", 0.0),
        ("drop_rate", 1.0),
        ("merge_px", float("nan")),
        ("false_per_camera_frame", -1.0),
        ("static_reflections", 1.5),
        ("seed", True),
    ],
)
def test_model_rejects_bad_values(field: str, value: object) -> None:
    with pytest.raises(SceneError, match=field):
        ObservationModel(**{field: value})  # type: ignore[arg-type]


def test_bad_motion_shape(rig4: Rig) -> None:
    with pytest.raises(SceneError, match="motion"):
        observe(np.zeros((3, 2)), rig4)
    with pytest.raises(SceneError, match="names"):
        observe(np.zeros((3, 2, 3)), rig4, names=["a"])
    motion = MarkerMotion(("a",), np.zeros((2, 1, 3)), 10.0)
    with pytest.raises(SceneError, match="capsules"):
        observe(motion, rig4, capsules=BodyCapsules(("x",), np.zeros((5, 1, 2, 3)), np.ones(5)))


# ----------------------------------------------------------------------------- deliberate hiding


def test_hidden_markers_are_seen_by_no_camera(take4: tuple[Rig, Observation]) -> None:
    rig, full = take4
    points = full.truth.positions[:40]
    names = full.truth.marker_ids
    plain = observe(points, rig, CLEAN, fps=100.0, names=names)
    none = observe(points, rig, CLEAN, fps=100.0, names=names, hidden=None)
    nothing = observe(
        points, rig, CLEAN, fps=100.0, names=names, hidden=np.zeros((40, 41), dtype=bool)
    )
    for other in (none, nothing):  # no mask, or an empty one: the very same observation
        np.testing.assert_array_equal(other.blobs.x, plain.blobs.x)
        np.testing.assert_array_equal(other.markers_of_blob, plain.markers_of_blob)
    hidden = np.zeros((40, 41), dtype=bool)
    m = names.index("RWRA")
    hidden[10:25, m] = True
    hidden[30, :5] = True
    obs = observe(points, rig, CLEAN, fps=100.0, names=names, hidden=hidden)
    assert not obs.visible[hidden.nonzero()[0], :, hidden.nonzero()[1]].any()
    in_hidden = hidden[obs.blobs.frame[:, None], np.maximum(obs.markers_of_blob, 0)]
    assert not (in_hidden & (obs.markers_of_blob >= 0)).any()  # in no blob, merged or not
    # Elsewhere nothing changes (the clean model draws no random numbers that matter).
    keep = ~hidden
    np.testing.assert_array_equal(
        obs.visible.transpose(0, 2, 1)[keep], plain.visible.transpose(0, 2, 1)[keep]
    )
    assert plain.visible[10:25, :, m].sum() > 30  # RWRA was seen there before it was covered
    np.testing.assert_array_equal(obs.true_xy_px, plain.true_xy_px)  # the truth is kept
    with pytest.raises(SceneError, match="hidden"):
        observe(points, rig, CLEAN, fps=100.0, names=names, hidden=np.zeros((40, 40), bool))
    with pytest.raises(SceneError, match="hidden"):
        observe(points, rig, CLEAN, fps=100.0, names=names, hidden=np.zeros((40, 41)))


def test_a_hidden_marker_hides_nothing(rig4: Rig) -> None:
    pts = _pair_along_ray(rig4, lateral=0.002, behind=0.06)
    assert observe(_still(pts), rig4, CLEAN).visible[0, 0].tolist() == [True, False]
    hidden = np.zeros((3, 2), dtype=bool)
    hidden[:, 0] = True  # cover the front marker: the one behind it shows, unmerged
    obs = observe(_still(pts), rig4, CLEAN, hidden=hidden)
    assert obs.visible[:, :, 0].sum() == 0 and obs.visible[:, 0, 1].all()
    rows = _blobs_of(obs, 0, 0)
    assert len(rows) == 1 and obs.marker[rows[0]] == 1 and obs.blobs.count[rows[0]] == 1
    np.testing.assert_allclose(
        [obs.blobs.x[rows[0]], obs.blobs.y[rows[0]]], obs.true_xy_px[0, 0, 1], atol=1e-9
    )
    # Hiding does not depend on the occlusion switch.
    free = observe(_still(pts), rig4, dataclasses.replace(CLEAN, occlusion=False), hidden=hidden)
    assert free.visible[:, :, 0].sum() == 0
