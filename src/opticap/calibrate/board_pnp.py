"""Single-camera board poses (stage 1 of the board calibration), and the pose algebra.

``cv2.solvePnP`` (IPPE on the undistorted corners for a planar board, refined by
Levenberg-Marquardt) per camera and view; poses with too few corners, corners on a
line or a large reprojection error are rejected with the reason. Poses compose as
``T_a_from_c = T_a_from_b @ T_b_from_c``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from opticap.calibrate.extrinsics_records import (
    BoardObservation,
    BoardPose,
    ExtrinsicsSettings,
    RejectedView,
    ViewId,
)
from opticap.model.arrays import F8
from opticap.model.camera import Camera
from opticap.model.geometry import rotation_from_rodrigues


def mean_rotation(rotations: Sequence[F8], weights: Sequence[float]) -> Any:
    """Chordal L2 mean of rotations: the rotation nearest to their weighted sum."""
    M = np.sum([w * R for R, w in zip(rotations, weights, strict=True)], axis=0)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return U @ D @ Vt


def compose(R_ab: F8, t_ab: F8, R_bc: F8, t_bc: Any) -> tuple[F8, F8]:
    """``T_a_from_c = T_a_from_b @ T_b_from_c``."""
    return R_ab @ R_bc, R_ab @ t_bc + t_ab


def invert(R: F8, t: F8) -> tuple[Any, Any]:
    return R.T, -R.T @ t


def project_cam(camera: Camera, points_cam: F8) -> F8:
    """Camera-frame points to distorted pixels; points not in front are pushed to z = 1e-6."""
    z = np.maximum(points_cam[:, 2], 1e-6)
    return camera.distort(points_cam[:, :2] / z[:, None])


def _pose_one(
    camera: Camera, obs: BoardObservation, settings: ExtrinsicsSettings
) -> BoardPose | str:
    """The board pose of one observation, or why there is none."""
    if obs.ambiguous and not settings.accept_ambiguous:
        return (
            "board orientation ambiguous under a half turn (a chessboard of even x even "
            "or odd x odd squares?): use a ChArUco board or a chessboard with an odd "
            "number of squares one way and an even number the other"
        )
    xy_norm = camera.undistort(obs.xy_px)
    ok = np.all(np.isfinite(xy_norm), axis=1) & np.all(np.isfinite(obs.points_board), axis=1)
    n = int(np.count_nonzero(ok))
    if n < settings.min_corners:
        return f"{n} usable corners (fewer than {settings.min_corners})"
    pts = obs.points_board[ok]
    img = xy_norm[ok]
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 0 or sv[1] / sv[0] < settings.min_spread:
        return "corners on (nearly) one line"
    planar = sv[2] <= 1e-9 * max(sv[0], 1e-12) and np.max(np.abs(pts[:, 2])) < 1e-9
    obj = np.ascontiguousarray(pts, dtype=np.float64)
    im = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 1, 2)
    eye = np.eye(3)
    flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
    try:
        n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, im, eye, None, flags=flags)
    except cv2.error as exc:
        return f"solvePnP failed ({str(exc).strip().splitlines()[-1]})"
    best: BoardPose | None = None
    for k in range(int(n_sol)):
        rvec, tvec = cv2.solvePnPRefineLM(obj, im, eye, None, rvecs[k].copy(), tvecs[k].copy())
        R = rotation_from_rodrigues(np.asarray(rvec).reshape(3))
        t = np.asarray(tvec, dtype=np.float64).reshape(3)
        points_cam = pts @ R.T + t
        if np.any(points_cam[:, 2] <= 0):
            continue
        err = project_cam(camera, points_cam) - obs.xy_px[ok]
        rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
        if best is None or rms < best.rms_px:
            best = BoardPose(R, t, rms)
    if best is None:
        return "no board pose in front of the camera"
    if not best.rms_px <= settings.max_pnp_rms_px:
        return (
            f"board pose reprojects with {best.rms_px:.2f} px RMS "
            f"(over {settings.max_pnp_rms_px:g} px)"
        )
    return best


def board_poses_pnp(
    intrinsics: Mapping[str, Camera],
    observations: Iterable[BoardObservation],
    settings: ExtrinsicsSettings | None = None,
) -> tuple[dict[tuple[str, ViewId], BoardPose], list[RejectedView]]:
    """Per camera and view, the board pose from its own corners (``cv2.solvePnP``).

    Parameters
    ----------
    intrinsics : mapping str -> Camera
        Each camera's intrinsics and distortion (its pose is not used).
    observations : iterable of BoardObservation
    settings : ExtrinsicsSettings, optional

    Returns
    -------
    poses : dict (camera name, view) -> BoardPose
        ``R_cam_from_board``, ``t_cam_from_board`` (metres) and reprojection RMS (px).
    rejected : list of RejectedView
        Observations without a usable pose, with the reason.
    """
    settings = settings if settings is not None else ExtrinsicsSettings()
    poses: dict[tuple[str, ViewId], BoardPose] = {}
    rejected: list[RejectedView] = []
    for obs in observations:
        result = _pose_one(intrinsics[obs.camera_name], obs, settings)
        if isinstance(result, str):
            rejected.append(RejectedView(obs.camera_name, obs.view, result))
        else:
            poses[(obs.camera_name, obs.view)] = result
    return poses, rejected
