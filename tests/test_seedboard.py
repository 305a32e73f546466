"""The seed's board accuracy scene (opticap.synth.seedboard), with known correspondences.

One take is rendered, calibrated and detected for the whole module (about 20 s
on 2 cores). The triangulation here is the plain linear method
(``cv2.triangulatePoints`` on the calibrated rig's ideal pixels), with each
blob assigned to the nearest projection of a true marker: the
correspondence-driven version of this test lives with ``opticap.correspond``.

Measured (seed 0, board 2 m from the cameras, 10 frames): intrinsics RMS
0.050 / 0.047 px, upright board 0.078 px; camera centres 5 mm and 0.13 deg
from the truth; per marker-frame error mean 0.145 mm, max 0.37 mm (the seed:
2.165 mm, max 3.37 mm).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.errors import OpticapError, SceneError
from opticap.model.rig import Rig
from opticap.synth.seedboard import (
    MARKER_DIAMETER_M,
    SEED_MAX_ERROR_MM,
    SEED_MEAN_ERROR_MM,
    SeedBoardTake,
    seed_board_take,
    seed_table,
)

#: Our target for the mean error (issue 5), mm.
TARGET_MEAN_MM = 0.5


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> SeedBoardTake:
    return seed_board_take(tmp_path_factory.mktemp("seedboard"), seed=0)


def _angle_deg(R: NDArray[np.float64]) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def _triangulate_known(take: SeedBoardTake) -> NDArray[np.float64]:
    """(F, 12, 3) marker positions from the blobs nearest to each true marker's projection."""
    rig, blobs = take.rig, take.blobs
    P = [
        rig[n].K @ np.column_stack([rig[n].R_cam_from_world, rig[n].t_cam_from_world])
        for n in rig.names
    ]
    projected = {n: take.true_rig[n].project(take.markers_true_world) for n in rig.names}
    out = np.full((take.n_frames, len(take.marker_names), 3), np.nan)
    for f in range(take.n_frames):
        ideal = []
        for name in rig.names:
            rows = blobs.rows_for(f, name)
            xy = np.column_stack([blobs.x[rows], blobs.y[rows]])
            nearest = np.linalg.norm(xy[None] - projected[name][:, None], axis=2).argmin(axis=1)
            assert len(set(nearest.tolist())) == len(nearest), "two markers share a blob"
            ideal.append(np.column_stack([blobs.xu[rows], blobs.yu[rows]])[nearest])
        X = cv2.triangulatePoints(P[0], P[1], ideal[0].T, ideal[1].T)
        out[f] = (X[:3] / X[3]).T
    return out


# ---------------------------------------------------------------------- the scene
def test_markers_are_the_seed_grid(take: SeedBoardTake) -> None:
    assert take.marker_names == tuple(f"m{k:02d}" for k in range(1, 13))
    W = take.markers_world
    assert W.shape == (12, 3)
    np.testing.assert_allclose(W[:, 2], 0.0, atol=1e-12)  # on the board's face
    xs, ys = np.unique(W[:, 0].round(9)), np.unique(W[:, 1].round(9))
    np.testing.assert_allclose(xs, [0.0, 0.04, 0.08, 0.12], atol=1e-12)
    np.testing.assert_allclose(ys, [0.0, 0.04, 0.08], atol=1e-12)
    # the same points in the true rig's world, through the documented transform
    mapped = take.markers_true_world @ take.R_world_from_true.T + take.t_world_from_true
    np.testing.assert_allclose(mapped, W, atol=1e-12)
    # the board world: y up (true +z), z towards the cameras
    np.testing.assert_allclose(take.R_world_from_true @ [0, 0, 1.0], [0, 1.0, 0], atol=1e-12)
    towards = np.mean([c.center_world for c in take.true_rig_in_world], axis=0)
    assert towards[2] > 1.5
    # the renderer's centroids are the centres' projections (15 mm spheres, 2 m away)
    for c, cam in enumerate(take.true_rig):
        xy = cam.project(take.markers_true_world)
        assert np.max(np.abs(take.truth_xy_px[c] - xy[None])) < 0.05
    assert MARKER_DIAMETER_M == 0.015


def test_calibration_is_sane(take: SeedBoardTake) -> None:
    rig, truth = take.rig, take.true_rig_in_world
    assert rig.world.definition == "upright-board"
    assert rig.names == truth.names == ("left", "right")
    for name in rig.names:
        assert take.intrinsics_views[name] == 10
        assert take.intrinsics_rms_px[name] < 0.1, take.intrinsics_rms_px
        assert take.extrinsics_rms_px[name] < 0.15, take.extrinsics_rms_px
        found, true = rig[name], truth[name]
        assert abs(found.K[0, 0] / true.K[0, 0] - 1) < 2e-3
        assert np.max(np.abs(found.K[:2, 2] - true.K[:2, 2])) < 1.0
        assert abs(found.dist[0] - true.dist[0]) < 0.01
        # the rig against the truth in the board's world
        centre_mm = 1e3 * np.linalg.norm(found.center_world - true.center_world)
        rotation_deg = _angle_deg(found.R_cam_from_world @ true.R_cam_from_world.T)
        print(f"\n{name}: centre off by {centre_mm:.1f} mm, rotation by {rotation_deg:.3f} deg")
        assert centre_mm < 15.0
        assert rotation_deg < 0.3
    R, t = rig.relative_pose("left", "right")
    R0, t0 = truth.relative_pose("left", "right")
    baseline_mm = 1e3 * abs(np.linalg.norm(t) - np.linalg.norm(t0))
    relative_deg = _angle_deg(R @ R0.T)
    print(
        f"\nintrinsics RMS {take.intrinsics_rms_px} px, board {take.extrinsics_rms_px} px, "
        f"baseline off by {baseline_mm:.1f} mm, relative rotation by {relative_deg:.3f} deg"
    )
    assert baseline_mm < 15.0  # of 1.2 m, from one board view (measured 6.9 mm)
    assert relative_deg < 0.4  # measured 0.21 deg
    assert take.rig.metadata["calibration"]["method"] == "board"


def test_detector_finds_every_marker_in_every_frame(take: SeedBoardTake) -> None:
    blobs = take.blobs
    assert blobs.camera_names == take.true_rig.names
    for f in range(take.n_frames):
        for c, name in enumerate(blobs.camera_names):
            rows = blobs.rows_for(f, name)
            xy = np.column_stack([blobs.x[rows], blobs.y[rows]])
            assert len(xy) == 12, (f, name, len(xy))
            gap = np.linalg.norm(xy[None] - take.truth_xy_px[c, f][:, None], axis=2).min(axis=1)
            assert gap.max() < 0.1, (f, name, gap.max())
    assert np.all(np.isfinite(blobs.xu)) and np.all(np.isfinite(blobs.yu))
    # undistorted with the calibrated rig, not the true one
    again = blobs.with_undistortion(take.rig)
    np.testing.assert_array_equal(again.xu, blobs.xu)


# ---------------------------------------------------------------------- the accuracy test
def test_known_correspondences_beat_the_seed(take: SeedBoardTake) -> None:
    points = _triangulate_known(take)
    error_mm = 1e3 * np.linalg.norm(points - take.markers_world[None], axis=2)
    mean_mm, max_mm = float(error_mm.mean()), float(error_mm.max())
    print("\nframe 0, as the seed's table:")
    print(seed_table(points[0], take.markers_world, take.marker_names))
    print(
        f"over {take.n_frames} frames x 12 markers: mean {mean_mm:.3f} mm, max {max_mm:.3f} mm "
        f"(seed {SEED_MEAN_ERROR_MM} / {SEED_MAX_ERROR_MM} mm); "
        f"take built in {take.timings_s['total']:.1f} s"
    )
    assert mean_mm < TARGET_MEAN_MM
    assert max_mm < SEED_MAX_ERROR_MM / 3


# ---------------------------------------------------------------------- the table
def test_seed_table_layout() -> None:
    truth = np.array([[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.0, 0.04, 0.0]])
    found = truth + np.array([[0.0, 0.0, 0.001], [0.0, 0.002, 0.0], [np.nan, np.nan, np.nan]])
    text = seed_table(found, truth, ("a", "b", "c"))
    lines = text.splitlines()
    assert lines[0].split("|")[1:-1] == [
        " marker ",
        " true x ",
        " true y ",
        " true z ",
        " measured x ",
        " measured y ",
        " measured z ",
        " error ",
    ]
    assert lines[2] == "| a | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 1.00 | 1.000 |"
    assert lines[3] == "| b | 40.00 | 0.00 | 0.00 | 40.00 | 2.00 | 0.00 | 2.000 |"
    assert lines[4] == "| c | 0.00 | 40.00 | 0.00 | - | - | - | not found |"
    assert lines[-1] == (
        "mean error 1.500 mm, max 2.000 mm over 2 of 3 markers (mm, the board's world)"
    )
    assert seed_table(truth[:1], truth[:1]).splitlines()[2].startswith("| 1 | ")


@pytest.mark.parametrize(
    ("found", "truth"),
    [(np.zeros((3, 3)), np.zeros((4, 3))), (np.zeros((3, 2)), np.zeros((3, 2))), ("x", "y")],
)
def test_seed_table_refuses_bad_shapes(found: object, truth: object) -> None:
    with pytest.raises(OpticapError, match="must"):
        seed_table(found, truth)  # type: ignore[arg-type]


@pytest.mark.parametrize("kwargs", [{"n_views": 5}, {"n_frames": 0}, {"board_distance_m": -1.0}])
def test_bad_arguments_are_scene_errors(tmp_path: Path, kwargs: dict[str, object]) -> None:
    with pytest.raises(SceneError):
        seed_board_take(tmp_path, **kwargs)  # type: ignore[arg-type]
    assert not any(tmp_path.iterdir())


def test_true_rig_in_world_is_a_rig(take: SeedBoardTake) -> None:
    moved = take.true_rig_in_world
    assert isinstance(moved, Rig)
    # the same cameras: projections of the markers agree in both worlds
    for cam in take.true_rig:
        np.testing.assert_allclose(
            moved[cam.name].project(take.markers_world),
            cam.project(take.markers_true_world),
            atol=1e-9,
        )


def test_correspondence_and_triangulation_beat_the_seed(take: SeedBoardTake) -> None:
    """The seed's test through our own stages: calibrated rig, detector, match, triangulate."""
    from opticap.correspondence.match import match_take
    from opticap.evaluate import match_frame

    points = match_take(take.blobs, take.rig)
    errors = []
    for f in range(take.n_frames):
        rows = points.frame_rows(f)
        found = points.points_world[rows]
        assert len(found) == 12, f"frame {f}: {len(found)} points"
        i, j, d = match_frame(found, take.markers_world, 15.0)
        assert len(i) == 12 and sorted(j.tolist()) == list(range(12))
        assert np.all(points.n_cameras[rows] == 2)
        errors.append(d)
        if f == 0:
            ordered = np.full((12, 3), np.nan)
            ordered[j] = found[i]
            print("\n" + seed_table(ordered, take.markers_world, take.marker_names))
    err = np.concatenate(errors)
    print(f"match + triangulate: mean {err.mean():.3f} mm, max {err.max():.3f} mm over {len(err)}")
    assert err.mean() < 0.5  # the seed: 2.165 mm mean, 3.37 mm max
