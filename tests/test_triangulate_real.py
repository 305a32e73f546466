"""Triangulation on real data: caliscope's ChArUco corners with caliscope's cameras.

``../shared/data/charuco-4cam-caliscope/post_optimization/``: four 1280x720
webcams, caliscope's calibration (``camera_array.toml``), the ChArUco corners it
detected (``xy_CHARUCO.csv``, with board ids, so correspondences are known) and
the 3D corners it triangulated (``xyz_CHARUCO.csv``). The board (``charuco.toml``)
has 4 x 5 squares of 5.4 cm, so 3 x 4 inner corners; OpenCV's ChArUco ids run
row-major over them, x fastest. For every pair of corners triangulated at the
same sync index, the distance between them is compared with the board's.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from opticap.correspondence.triangulate import triangulate_rig
from opticap.io.rigfile import import_caliscope

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
CALISCOPE = SHARED / "charuco-4cam-caliscope" / "post_optimization"
CHARUCO = CALISCOPE / "calibration" / "extrinsic" / "CHARUCO"

pytestmark = pytest.mark.skipif(
    not (CHARUCO / "xy_CHARUCO.csv").exists(), reason="caliscope data not in ../shared/data"
)


def board_corners(ids: np.ndarray) -> np.ndarray:
    """(N, 2) board-frame positions of ChArUco inner corners, metres, from ``charuco.toml``."""
    board = tomllib.loads((CALISCOPE / "charuco.toml").read_text())
    square = board["square_size_override_cm"] / 100.0
    inner_cols = board["columns"] - 1
    return np.column_stack([(ids % inner_cols + 1) * square, (ids // inner_cols + 1) * square])


def distance_errors_mm(sync: np.ndarray, ids: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Measured minus true distance for every pair of corners of one sync index, mm."""
    truth = board_corners(ids)
    errors = []
    for s in np.unique(sync):
        rows = np.flatnonzero(sync == s)
        i, j = np.triu_indices(len(rows), 1)
        i, j = rows[i], rows[j]
        measured = np.linalg.norm(points[i] - points[j], axis=1)
        true = np.linalg.norm(truth[i] - truth[j], axis=1)
        errors.append(measured - true)
    return 1000.0 * np.concatenate(errors)


def test_board_distances_no_worse_than_caliscope():
    rig = import_caliscope(CALISCOPE / "camera_array.toml")
    obs = np.genfromtxt(CHARUCO / "xy_CHARUCO.csv", delimiter=",", names=True)
    sync = obs["sync_index"].astype(int)
    cam = obs["cam_id"].astype(int)
    ids = obs["keypoint_id"].astype(int)
    # The id-to-grid mapping agrees with the board coordinates caliscope stored.
    assert np.allclose(board_corners(ids), np.column_stack([obs["obj_loc_x"], obs["obj_loc_y"]]))

    px = np.column_stack([obs["img_loc_x"], obs["img_loc_y"]])
    ideal = np.full_like(px, np.nan)
    for c in np.unique(cam):
        seen = cam == c
        ideal[seen] = rig[f"cam_{c}"].undistort_px(px[seen])
    keys, group = np.unique(np.column_stack([sync, ids]), axis=0, return_inverse=True)
    xy = np.full((len(keys), len(rig), 2), np.nan)
    xy[group.ravel(), [rig.index(f"cam_{c}") for c in cam]] = ideal
    tri = triangulate_rig(rig, xy)
    assert np.array_equal(tri.valid, tri.n_cameras >= 2)
    assert not np.any(tri.flags)
    ok = tri.valid
    ours = distance_errors_mm(keys[ok, 0], keys[ok, 1], tri.points_world[ok])

    theirs_xyz = np.genfromtxt(CHARUCO / "xyz_CHARUCO.csv", delimiter=",", names=True)
    theirs = distance_errors_mm(
        theirs_xyz["sync_index"].astype(int),
        theirs_xyz["keypoint_id"].astype(int),
        np.column_stack([theirs_xyz["x_coord"], theirs_xyz["y_coord"], theirs_xyz["z_coord"]]),
    )
    rms_ours = float(np.sqrt(np.mean(ours**2)))
    rms_theirs = float(np.sqrt(np.mean(theirs**2)))
    print(
        f"\ncaliscope ChArUco board distances: ours RMS {rms_ours:.4f} mm over {len(ours)} pairs "
        f"({ok.sum()} corners, median reprojection {np.median(tri.residual_px[ok]):.3f} px); "
        f"caliscope's RMS {rms_theirs:.4f} mm over {len(theirs)} pairs"
    )
    assert len(ours) == len(theirs)  # the same corners triangulated
    assert rms_ours <= rms_theirs
    assert rms_ours < 1.5
