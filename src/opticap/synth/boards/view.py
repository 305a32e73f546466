"""A board seen by a camera: its pose in the camera, its corners' true pixels, whether it is whole.

The truth of a view (:class:`BoardTruth`) is the corners' projections through
:meth:`opticap.model.camera.Camera.project` (distorted pixels), with ids and which of
them are inside the image. A camera sees a board only from its printed side (the
board's -z side, OpenCV's board frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.boards import BoardSpec, sheet_extent
from opticap.errors import SceneError
from opticap.model.arrays import B1, F8, I8
from opticap.model.camera import Camera

__all__ = [
    "BoardTruth",
    "board_outline",
    "board_pose_in_camera",
    "board_truth",
    "check_pose",
    "faces_camera",
    "image_r_max",
    "project_cam",
    "sees_board_whole",
    "squares_centre",
    "whole_board_problem",
]

_OUTLINE_SAMPLES_PER_EDGE = 64


def squares_centre(spec: BoardSpec) -> F8:
    u0, v0, u1, v1 = spec.squares_extent()
    return np.array([(u0 + u1) / 2, (v0 + v1) / 2, 0.0])


def board_outline(
    spec: BoardSpec, per_edge: int = _OUTLINE_SAMPLES_PER_EDGE, sheet: bool = True
) -> F8:
    """(4 * per_edge, 3) points around the sheet's edge (or the squares'), board frame, metres."""
    u0, v0, u1, v1 = sheet_extent(spec) if sheet else spec.squares_extent()
    s = np.arange(per_edge) / per_edge
    edges = [
        np.column_stack([u0 + (u1 - u0) * s, np.full(per_edge, v0)]),
        np.column_stack([np.full(per_edge, u1), v0 + (v1 - v0) * s]),
        np.column_stack([u1 - (u1 - u0) * s, np.full(per_edge, v1)]),
        np.column_stack([np.full(per_edge, u0), v1 - (v1 - v0) * s]),
    ]
    uv = np.concatenate(edges)
    return np.column_stack([uv, np.zeros(len(uv))])


def image_r_max(camera: Camera) -> float:
    W, H = camera.size
    corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5]])
    r = np.hypot(*camera.undistort(corners).T)
    # Where the lens model cannot be inverted at the corners, no fold check is possible.
    return float(np.max(r)) if np.all(np.isfinite(r)) else math.inf


def check_pose(R: ArrayLike, t: ArrayLike, what: str = "R_cam_from_board") -> tuple[F8, F8]:
    R_arr = np.asarray(R, dtype=np.float64)
    t_arr = np.asarray(t, dtype=np.float64).reshape(-1)
    if R_arr.shape != (3, 3) or t_arr.shape != (3,):
        raise SceneError(
            f"{what} must be (3, 3) with a (3,) translation, got {R_arr.shape} and {t_arr.shape}"
        )
    if not (np.all(np.isfinite(R_arr)) and np.all(np.isfinite(t_arr))):
        raise SceneError(f"{what} or its translation contains non-finite numbers")
    if np.max(np.abs(R_arr @ R_arr.T - np.eye(3))) > 1e-6 or np.linalg.det(R_arr) < 0:
        raise SceneError(f"{what} is not a rotation matrix")
    return R_arr, t_arr


def board_pose_in_camera(
    camera: Camera, R_world_from_board: ArrayLike, t_world_from_board: ArrayLike
) -> tuple[F8, F8]:
    """A board's world pose as seen by a camera.

    Returns
    -------
    R_cam_from_board : (3, 3) float64
    t_cam_from_board : (3,) float64, metres
    """
    R_wb, t_wb = check_pose(R_world_from_board, t_world_from_board, "R_world_from_board")
    R_cb = camera.R_cam_from_world @ R_wb
    t_cb = camera.R_cam_from_world @ t_wb + camera.t_cam_from_world
    return R_cb, t_cb


def project_cam(camera: Camera, points_cam: F8) -> F8:
    """:meth:`Camera.project` of camera-frame points: distorted pixels, NaN behind the camera."""
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy_norm = points_cam[:, :2] / np.where(z > 0, z, np.nan)[:, None]
    return camera.distort(xy_norm)


def faces_camera(R_cam_from_board: F8, t_cam_from_board: F8) -> bool:
    # The printed face is on the board's -z side: the camera centre (the origin of
    # the camera frame) must be there, i.e. n . (0 - t) < 0 with n the board z axis.
    return float(R_cam_from_board[:, 2] @ t_cam_from_board) > 0


def _visible_px(camera: Camera, points_cam: F8, r_max: float, margin_px: float) -> tuple[F8, B1]:
    """Projections and whether they are in the image (in front, no fold of the lens model)."""
    xy_px = project_cam(camera, points_cam)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.hypot(points_cam[:, 0], points_cam[:, 1]) / points_cam[:, 2]
        ok = (points_cam[:, 2] > 0) & (r <= r_max * 1.02) & camera.in_image(xy_px, -margin_px)
    return xy_px, np.asarray(ok)


@dataclass(frozen=True, eq=False)
class BoardTruth:
    """Ground truth of one rendered board view.

    Attributes
    ----------
    camera_name : str
        The camera that took the view.
    board : {"chessboard", "charuco"}
        Which kind of board.
    ids : (N,) int64
        Corner ids (chessboard: ``j * columns + i``; ChArUco: OpenCV's ids).
    points_board : (N, 3) float64
        Corners in the board frame, metres.
    xy_px : (N, 2) float64
        True distorted pixel positions (``Camera.project``), whether or not in
        the image; NaN for corners behind the camera.
    visible : (N,) bool
        In front of the camera, on the board's printed side, inside the image
        (pixel centres 0 .. size - 1, plus half a pixel).
    R_cam_from_board : (3, 3) float64
    t_cam_from_board : (3,) float64, metres
    """

    camera_name: str
    board: str
    ids: I8
    points_board: F8
    xy_px: F8
    visible: B1
    R_cam_from_board: F8
    t_cam_from_board: F8

    @property
    def n_visible(self) -> int:
        """How many corners are visible."""
        return int(np.count_nonzero(self.visible))


def board_truth(
    camera: Camera, spec: BoardSpec, R_cam_from_board: ArrayLike, t_cam_from_board: ArrayLike
) -> BoardTruth:
    """True corner pixels of a board pose, without rendering (see :class:`BoardTruth`)."""
    R, t = check_pose(R_cam_from_board, t_cam_from_board)
    points_board = spec.object_points()
    points_cam = points_board @ R.T + t
    xy_px, visible = _visible_px(camera, points_cam, image_r_max(camera), 0.0)
    if not faces_camera(R, t):
        visible = np.zeros(len(points_board), dtype=bool)
    return BoardTruth(camera.name, spec.kind, spec.ids(), points_board, xy_px, visible, R, t.copy())


def whole_board_problem(
    camera: Camera,
    spec: BoardSpec,
    R_cam_from_board: F8,
    t_cam_from_board: F8,
    margin_px: float,
    r_max: float,
) -> str | None:
    """Why the camera does not see all the squares (None when it does)."""
    if not faces_camera(R_cam_from_board, t_cam_from_board):
        return "sees the back of the board"
    outline_cam = board_outline(spec, sheet=False) @ R_cam_from_board.T + t_cam_from_board
    if np.any(outline_cam[:, 2] <= 0):
        return "has part of the board behind it"
    _, ok = _visible_px(camera, outline_cam, r_max, margin_px)
    if not np.all(ok):
        return (
            f"sees {100 * np.mean(~ok):.0f} % of the edge of the squares outside the image "
            f"(or closer than {margin_px:g} px to its border)"
        )
    return None


def sees_board_whole(
    camera: Camera,
    spec: BoardSpec,
    R_cam_from_board: ArrayLike,
    t_cam_from_board: ArrayLike,
    margin_px: float = 0.0,
) -> bool:
    """Whether all the board's squares are in the image, printed side towards the camera.

    ``margin_px`` keeps the squares that many pixels inside the image border
    (the white paper margin around them may be cut off by the border).
    """
    R, t = check_pose(R_cam_from_board, t_cam_from_board)
    return whole_board_problem(camera, spec, R, t, margin_px, image_r_max(camera)) is None
