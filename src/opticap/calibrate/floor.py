"""The world frame after a wand calibration: from a floor board or from markers on the floor.

A wand calibration's frame is arbitrary (the reference camera's). These
functions find the floor in it and move the rig so that the world is z up
with the floor at z = 0 (``WorldFrame(definition="floor")``):

* :func:`floor_from_board`: a board lying on the floor seen by the cameras
  (per-camera corner detections with ids). The board pose in the wand frame is
  fitted to the triangulated corners (Kabsch) and refined by minimising the
  corners' reprojection error in all cameras; the world is then
  ``T_world_from_board`` (by default the board's own frame turned face up,
  :data:`opticap.synth.boards.R_WORLD_FROM_FLOOR_BOARD`, origin at the board
  origin).
* :func:`floor_from_markers`: three or more markers lying on the floor in a
  known layout (an L-frame), seen in one or more frames. Blobs are matched
  across cameras by epipolar distance, triangulated, matched to the layout by
  trying every assignment (the one with the smallest rigid-fit error), and
  averaged over frames.

Both report a scale check: the fitted distances against the true ones.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.bundle import CameraBlock, Observations, RigidBodyPoints, adjust
from opticap.calibrate.errors import CalibrationError
from opticap.calibrate.wand import triangulate_px
from opticap.model.arrays import F8, I8
from opticap.model.blobs import Blobs
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD, Rig, WorldFrame

__all__ = [
    "R_WORLD_FROM_FLOOR_BOARD",
    "FloorResult",
    "apply_world",
    "fit_rigid",
    "floor_from_board",
    "floor_from_markers",
]

logger = logging.getLogger(__name__)


_MAX_LAYOUT_MARKERS = 6


@dataclass(frozen=True, eq=False)
class FloorResult:
    """A rig moved into the floor's world frame.

    Attributes
    ----------
    rig : Rig
        ``world.definition == "floor"``, z up; ``metadata["calibration"]["floor"]``
        holds the figures below.
    R_world_from_wand : (3, 3) float64
    t_world_from_wand : (3,) float64, metres
        ``x_world = R_world_from_wand @ x_wand + t_world_from_wand``.
    fit_rms_mm : float
        RMS distance between the triangulated points and the fitted layout or
        board, mm.
    scale_ratio : float
        Measured size over true size (least-squares similarity scale); 1 for a
        consistent wand length and floor layout.
    n_points : int
        Points (board corners or markers) in the fit.
    reprojection_rms_px : dict of str to float
        Board corners' reprojection RMS per camera after the pose refinement
        (board only; empty for markers).
    """

    rig: Rig
    R_world_from_wand: F8
    t_world_from_wand: F8
    fit_rms_mm: float
    scale_ratio: float
    n_points: int
    reprojection_rms_px: dict[str, float]


# ---------------------------------------------------------------------- geometry
def fit_rigid(points_a: ArrayLike, points_b: ArrayLike) -> tuple[F8, F8, float]:
    """Rigid transform (Kabsch) taking ``points_a`` onto ``points_b``, plus the similarity scale.

    Parameters
    ----------
    points_a, points_b : (N, 3) float, N >= 3, not all collinear

    Returns
    -------
    R_b_from_a : (3, 3) float64, a rotation (no mirror)
    t_b_from_a : (3,) float64
        ``points_b ~ points_a @ R.T + t``.
    scale : float
        The scale that a similarity fit (Umeyama) would add: ``|b| / |a|`` in
        the least-squares sense.
    """
    a = np.asarray(points_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(points_b, dtype=np.float64).reshape(-1, 3)
    if len(a) != len(b) or len(a) < 3:
        raise ValueError(f"fit_rigid: need two equal sets of >= 3 points, got {len(a)}, {len(b)}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    A, B = a - ca, b - cb
    U, S, Vt = np.linalg.svd(B.T @ A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    t = cb - R @ ca
    var_a = float(np.sum(A**2))
    scale = float(np.sum(S * np.diag(D)) / var_a) if var_a > 0 else float("nan")
    return R, t, scale


def apply_world(
    rig: Rig,
    R_world_from_old: ArrayLike,
    t_world_from_old: ArrayLike,
    world: WorldFrame,
    calibration_updates: Mapping[str, Any] | None = None,
) -> Rig:
    """The rig with its cameras expressed in a new world frame.

    Parameters
    ----------
    rig : Rig
    R_world_from_old : (3, 3) float
    t_world_from_old : (3,) float, metres
        ``x_world = R @ x_old + t``.
    world : WorldFrame
        The new world's description.
    calibration_updates : mapping, optional
        Merged into ``rig.metadata["calibration"]``.

    Returns
    -------
    Rig with ``R_cam_from_world = R_cam_from_old @ R.T`` and
    ``t_cam_from_world = t_cam_from_old - R_cam_from_world @ t``.
    """
    R = np.asarray(R_world_from_old, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t_world_from_old, dtype=np.float64).reshape(3)
    cams = []
    for cam in rig.cameras:
        R_new = cam.R_cam_from_world @ R.T
        # orthonormalise away rounding
        U, _, Vt = np.linalg.svd(R_new)
        R_new = U @ Vt
        cams.append(
            cam.replace(R_cam_from_world=R_new, t_cam_from_world=cam.t_cam_from_world - R_new @ t)
        )
    metadata = dict(rig.metadata)
    calibration = dict(metadata.get("calibration", {}))
    calibration.update(dict(calibration_updates or {}))
    metadata["calibration"] = calibration
    return Rig(cams, world=world, metadata=metadata)


def _invert(R: F8, t: F8) -> tuple[F8, F8]:
    return R.T, -R.T @ t


def _fit_rms_m(points_a: F8, points_b: F8, R_b_from_a: F8, t_b_from_a: F8) -> float:
    """RMS distance between ``points_b`` and ``points_a`` moved by the fit, metres."""
    residual = points_b - (points_a @ R_b_from_a.T + t_b_from_a)
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


# ---------------------------------------------------------------------- floor board
def _board_corners_px(
    rig: Rig, detections: Mapping[str, tuple[ArrayLike, ArrayLike]], obj: F8
) -> F8:
    """(C, N, 2) float64 pixels of each board corner in each rig camera, NaN where
    unseen; refuses a camera not in the rig, and ids that do not fit the board."""
    unknown = [n for n in detections if n not in rig]
    if unknown:
        raise CalibrationError(
            f"floor board: camera(s) {unknown} are not in the rig {list(rig.names)}"
        )
    names = [n for n in rig.names if n in detections]
    xy = np.full((len(rig), len(obj), 2), np.nan)
    for name in names:
        ids_raw, pts_raw = detections[name]
        ids = np.asarray(ids_raw, dtype=np.int64).reshape(-1)
        pts = np.asarray(pts_raw, dtype=np.float64).reshape(-1, 2)
        if len(ids) != len(pts):
            raise CalibrationError(
                f"floor board: camera {name!r} has {len(ids)} ids but {len(pts)} corners"
            )
        if len(ids) and (ids.min() < 0 or ids.max() >= len(obj)):
            raise CalibrationError(
                f"floor board: camera {name!r} has corner ids outside 0..{len(obj) - 1}"
            )
        xy[rig.index(name), ids] = pts
    return xy


def floor_from_board(
    rig: Rig,
    detections: Mapping[str, tuple[ArrayLike, ArrayLike]],
    object_points: ArrayLike,
    R_world_from_board: ArrayLike = R_WORLD_FROM_FLOOR_BOARD,
    t_world_from_board: ArrayLike = (0.0, 0.0, 0.0),
    *,
    f_scale_px: float = 1.0,
) -> FloorResult:
    """Set the world from a board lying on the floor.

    Parameters
    ----------
    rig : Rig
        Calibrated cameras (e.g. a wand calibration's rig), metres.
    detections : mapping of camera name to (ids, xy_px)
        Per camera the detected corners: ``ids`` (N,) int indexing
        ``object_points`` and ``xy_px`` (N, 2) distorted pixels. Cameras not in
        the rig are refused; cameras missing here are fine.
    object_points : (K, 3) float
        Board corners in the board frame, metres, row = corner id.
    R_world_from_board : (3, 3) float
        The board's orientation in the world; default face up, z up
        (:data:`R_WORLD_FROM_FLOOR_BOARD`).
    t_world_from_board : (3,) float, metres
        Where the board origin is in the world; default the world origin.
    f_scale_px : float
        Robust loss scale of the pose refinement.

    Returns
    -------
    FloorResult
        The rig in the world the board sets; ``n_points`` counts the corners of the fit.

    Raises
    ------
    CalibrationError
        Fewer than two cameras see the board, or fewer than 4 corners are seen
        by two cameras; a camera not in the rig.
    """
    obj = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    C = len(rig)
    xy = _board_corners_px(rig, detections, obj)
    seen = np.all(np.isfinite(xy), axis=2)
    cams_seeing = [rig.names[i] for i in range(C) if seen[i].any()]
    if len(cams_seeing) < 2:
        raise CalibrationError(
            f"floor board: seen by {cams_seeing or 'no camera'}; at least two cameras must see it"
        )
    X = triangulate_px(rig.cameras, xy)
    ok = np.all(np.isfinite(X), axis=1)
    if ok.sum() < 4:
        raise CalibrationError(
            f"floor board: only {int(ok.sum())} corners are seen by two cameras (need 4)"
        )
    R_wb, t_wb, scale = fit_rigid(obj[ok], X[ok])  # wand from board
    # refine the board pose on all corner observations, cameras fixed
    model = RigidBodyPoints(obj, 1)
    cam_i, pt_i = np.nonzero(seen)
    obs = Observations(cam_i, pt_i, xy[cam_i, pt_i])
    block = CameraBlock(C, fixed=(True,) * C, fixed_intrinsics=(True,) * C)
    fit = adjust(
        rig.cameras, model, model.pack(R_wb[None], t_wb[None]), obs, block, f_scale_px=f_scale_px
    )
    refined = model.points(fit.model_params)
    R_wb, t_wb, _ = fit_rigid(obj, refined)
    fit_rms_mm = _fit_rms_m(obj[ok], X[ok], R_wb, t_wb) * 1e3
    R_world_b = np.asarray(R_world_from_board, dtype=np.float64).reshape(3, 3)
    t_world_b = np.asarray(t_world_from_board, dtype=np.float64).reshape(3)
    R_b_w, t_b_w = _invert(R_wb, t_wb)  # board from wand
    R = R_world_b @ R_b_w
    t = R_world_b @ t_b_w + t_world_b
    rms = {k: v for k, v in fit.rms_px.items() if np.isfinite(v)}
    figures = {
        "floor": {
            "method": "board",
            "cameras": cams_seeing,
            "corners": int(ok.sum()),
            "fit_rms_mm": fit_rms_mm,
            "scale_ratio": scale,
            "reprojection_rms_px": rms,
        }
    }
    logger.info(
        "floor board: %d corners, fit RMS %.3f mm, scale ratio %.5f",
        int(ok.sum()),
        fit_rms_mm,
        scale,
    )
    new_rig = apply_world(
        rig,
        R,
        t,
        WorldFrame(
            definition="floor",
            up=(0.0, 0.0, 1.0),
            origin="floor board: x, y along the board, z up, floor z = 0",
        ),
        figures,
    )
    return FloorResult(new_rig, R, t, fit_rms_mm, scale, int(ok.sum()), rms)


# ---------------------------------------------------------------------- floor markers
def _match_to_reference(
    rig: Rig, ref: int, other: int, ideal_ref: F8, ideal_other: F8
) -> tuple[I8, float]:
    """Permutation of ``other``'s blobs matching ``ref``'s, by symmetric epipolar distance (px)."""
    F = rig.fundamental(rig.names[ref], rig.names[other])  # x_o^T F x_r = 0
    h_r = np.column_stack([ideal_ref, np.ones(len(ideal_ref))])
    h_o = np.column_stack([ideal_other, np.ones(len(ideal_other))])
    lines_o = h_r @ F.T  # lines in other, per ref blob
    lines_r = h_o @ F  # lines in ref, per other blob
    d_o = np.abs(h_o @ lines_o.T) / np.hypot(lines_o[:, 0], lines_o[:, 1])[None]  # (o, r)
    d_r = np.abs(h_r @ lines_r.T) / np.hypot(lines_r[:, 0], lines_r[:, 1])[None]  # (r, o)
    cost = d_o.T + d_r  # (r, o)
    K = len(ideal_ref)
    best: tuple[float, tuple[int, ...]] = (np.inf, tuple(range(K)))
    for perm in itertools.permutations(range(K)):
        c = float(sum(cost[i, perm[i]] for i in range(K)))
        if c < best[0]:
            best = (c, perm)
    return np.asarray(best[1], dtype=np.int64), best[0] / K


def _match_layout(points: F8, layout: F8) -> tuple[I8, float]:
    """Permutation p with ``points[p[k]]`` ~ layout marker ``k``, and its rigid-fit RMS (m)."""
    best: tuple[float, tuple[int, ...]] = (np.inf, tuple(range(len(layout))))
    for perm in itertools.permutations(range(len(layout))):
        P = points[list(perm)]
        R, t, _ = fit_rigid(layout, P)
        rms = _fit_rms_m(layout, P, R, t)
        if rms < best[0]:
            best = (rms, perm)
    return np.asarray(best[1], dtype=np.int64), best[0]


def floor_from_markers(
    rig: Rig,
    blobs: Blobs,
    layout_m: ArrayLike,
    *,
    max_epipolar_px: float = 3.0,
    origin: str = "floor markers (L-frame): origin and axes of the layout, z up, floor z = 0",
) -> FloorResult:
    """Set the world from three or more markers on the floor in a known layout.

    Parameters
    ----------
    rig : Rig
        Calibrated cameras.
    blobs : Blobs
        Frames in which only the floor markers are seen; in each frame, cameras
        with exactly as many blobs as the layout has markers are used (at
        least two), and the markers are averaged over frames.
    layout_m : (K, 3) float, 3 <= K <= 6
        Marker centres in the floor frame (z = 0 on the floor, or the marker
        radius above it), metres; distances must tell them apart (an L with
        unequal arms).
    max_epipolar_px : float
        Largest mean epipolar distance of a camera's matched blobs, px.
    origin : str
        Description of the world origin for the rig file.

    Returns
    -------
    FloorResult
        The rig in the world the layout sets; ``n_points`` is the number of markers.

    Raises
    ------
    CalibrationError
        A bad layout, or no frame where two cameras see all the markers.
    """
    layout = np.asarray(layout_m, dtype=np.float64)
    if layout.ndim != 2 or layout.shape[1] != 3 or not 3 <= len(layout) <= _MAX_LAYOUT_MARKERS:
        raise CalibrationError(
            f"floor markers: layout_m must be (K, 3) with 3 <= K <= {_MAX_LAYOUT_MARKERS}, "
            f"got {layout.shape}"
        )
    K = len(layout)
    missing = [n for n in blobs.camera_names if n not in rig]
    if missing:
        raise CalibrationError(f"floor markers: blob camera(s) {missing} are not in the rig")
    cam_of = [rig.index(n) for n in blobs.camera_names]
    per_frame: list[F8] = []
    for _, table in blobs.iter_frames():
        ideal: dict[int, F8] = {}
        raw: dict[int, F8] = {}
        for ci, name in enumerate(table.camera_names):
            rows = table.camera == ci
            if rows.sum() != K:
                continue
            px = np.column_stack([table.x[rows], table.y[rows]])
            r = cam_of[ci]
            raw[r] = px
            ideal[r] = rig[name].undistort_px(px)
        if len(ideal) < 2:
            continue
        order = sorted(ideal)
        ref = order[0]
        xy = np.full((len(rig), K, 2), np.nan)
        xy[ref] = raw[ref]
        for other in order[1:]:
            perm, cost = _match_to_reference(rig, ref, other, ideal[ref], ideal[other])
            if cost <= max_epipolar_px:
                xy[other] = raw[other][perm]
        X = triangulate_px(rig.cameras, xy)
        if not np.all(np.isfinite(X)):
            continue
        perm, _ = _match_layout(X, layout)
        per_frame.append(X[perm])
    if not per_frame:
        raise CalibrationError(
            f"floor markers: no frame in which two cameras each see exactly {K} blobs that match"
        )
    points = np.mean(np.stack(per_frame), axis=0)
    R_wf, t_wf, scale = fit_rigid(layout, points)  # wand from floor
    fit_rms_mm = _fit_rms_m(layout, points, R_wf, t_wf) * 1e3
    R, t = _invert(R_wf, t_wf)
    figures = {
        "floor": {
            "method": "markers",
            "markers": K,
            "frames": len(per_frame),
            "fit_rms_mm": fit_rms_mm,
            "scale_ratio": scale,
        }
    }
    logger.info(
        "floor markers: %d frames, fit RMS %.3f mm, scale ratio %.5f",
        len(per_frame),
        fit_rms_mm,
        scale,
    )
    new_rig = apply_world(
        rig, R, t, WorldFrame(definition="floor", up=(0.0, 0.0, 1.0), origin=origin), figures
    )
    return FloorResult(new_rig, R, t, fit_rms_mm, scale, K, {})
