"""Synthetic calibration imagery: chessboards and ChArUco boards seen by the cameras.

Planar targets are rendered *exactly* through each camera's lens model, so
that the Calibration stage can be tested against known intrinsics, poses and
corner pixels.

The boards themselves (their frame, corners and ids) are defined in
:mod:`opticap.calibrate.boards`, where calibration finds them; this module only
renders them.

Rendering
---------
Ray casting: every pixel is split into ``supersample x supersample``
sub-pixels; their undistorted normalised coordinates are computed once per
camera (Newton inversion of the lens model on a coarse grid, then a bicubic
spline, good to about 1e-5 px). Per board pose the sub-pixels' rays are
intersected with the board plane (a homography of the normalised coordinates),
the texture is sampled bilinearly from a copy that was area-averaged to about
the size of one sub-pixel's footprint on the board (so that edges move
continuously with the pose instead of snapping to sub-pixels), and the
sub-pixels are averaged into pixels. Sub-pixels whose ray misses the sheet, or
every sub-pixel when the camera sees the back of the board, show the
background: a mid-grey gradient. A mild lighting gradient, optional Gaussian
blur and Gaussian sensor noise (seeded) follow.

The truth of a view (:class:`BoardTruth`) is the corners' projections through
:meth:`opticap.model.camera.Camera.project` (distorted pixels), with ids and which of
them are inside the image.

Files
-----
:func:`write_calibration_images` writes per camera
``intrinsics/<cam>/chessboard_000.png ...`` and ``charuco_000.png ...``, the
floor board ``world/<cam>.png`` (and optionally the upright board,
``world_upright/<cam>.png``), with ``truth.npz``, ``truth.toml`` and the true
rig ``rig_truth.toml`` beside them. The layout is documented in
``docs/formats.md``.

Modules
-------
:mod:`~opticap.synth.boards.texture`
    the printed sheet as a texel pyramid;
:mod:`~opticap.synth.boards.view`
    a board's pose in a camera, its true corner pixels, whether it is seen whole;
:mod:`~opticap.synth.boards.raycast`
    :func:`render_board`, ray casting through the lens model;
:mod:`~opticap.synth.boards.poses`
    random, floor and upright board poses;
:mod:`~opticap.synth.boards.imageset`
    :func:`write_calibration_images` and its truth files.

This package names what the rest may use (also the board definitions of
:mod:`opticap.calibrate.boards`, for the tests and the synthetic takes).
"""

from opticap.calibrate.boards import BoardSpec, CharucoSpec, ChessboardSpec, spec_from_dict
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD
from opticap.synth.boards.imageset import (
    BOARD_SETS,
    CalibrationImages,
    load_calibration_truth,
    write_calibration_images,
)
from opticap.synth.boards.poses import (
    floor_board_pose,
    random_board_poses,
    upright_board_pose,
    volume_centre,
)
from opticap.synth.boards.raycast import BoardRenderSettings, render_board
from opticap.synth.boards.texture import board_texture
from opticap.synth.boards.view import (
    BoardTruth,
    board_pose_in_camera,
    board_truth,
    sees_board_whole,
)

__all__ = [
    "BOARD_SETS",
    "R_WORLD_FROM_FLOOR_BOARD",
    "BoardRenderSettings",
    "BoardSpec",
    "BoardTruth",
    "CalibrationImages",
    "CharucoSpec",
    "ChessboardSpec",
    "board_pose_in_camera",
    "board_texture",
    "board_truth",
    "floor_board_pose",
    "load_calibration_truth",
    "random_board_poses",
    "render_board",
    "sees_board_whole",
    "spec_from_dict",
    "upright_board_pose",
    "volume_centre",
    "write_calibration_images",
]
