"""Intrinsic calibration of one camera from board views (Zhang's method, OpenCV).

:func:`calibrate_intrinsics` fits the camera matrix and the lens distortion to
the corners of several :class:`~opticap.calibrate.detect.BoardDetection` s of
one camera, drops outlier views and refits, and reports per-view residuals,
the standard deviation of each intrinsic and how much of the image the corners
cover. :func:`stereo_extrinsics` finds the pose of a second camera relative to
a first one from views that both took at the same time, intrinsics fixed.

Distortion models (``model``)
-----------------------------
``"opencv5"``
    OpenCV's ``(k1, k2, p1, p2, k3)`` (``cv2.calibrateCameraExtended``, flags 0).
``"k1k2"``
    Radial ``k1, k2`` only (``CALIB_ZERO_TANGENT_DIST | CALIB_FIX_K3``); ``dist``
    still has 5 terms, the last three 0.
``"fisheye"``
    OpenCV's fisheye model ``(k1, k2, k3, k4)`` (``cv2.fisheye.calibrate``,
    ``CALIB_RECOMPUTE_EXTRINSIC | CALIB_FIX_SKEW``). OpenCV gives no standard
    deviations for it; they are computed here the way ``calibrateCameraExtended``
    does for the other models: from the analytic Jacobian of
    ``cv2.fisheye.projectPoints`` over all views (intrinsics and every view's
    pose), ``cov = s^2 (J^T J)^-1`` with ``s^2 = sum(r^2) / (2 N - P)``.

Outlier views
-------------
After each fit, the view with the largest RMS reprojection error is dropped
when that RMS is above ``outlier_factor`` times the median view RMS and above
``min_outlier_rms_px`` (so that a set of excellent views keeps its spread), or
above ``max_view_rms_px``; the fit is then redone, until no view is dropped or
``min_views`` are left. One view at a time, because a bad view inflates the
others' residuals. Views are also skipped before any fit when they have fewer
than 6 corners or all their corners lie on one line (partial ChArUco views).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from opticap.calibrate.detect import BoardDetection, FolderDetections
from opticap.calibrate.errors import CalibrationError
from opticap.fileio import write_bytes
from opticap.model.arrays import B1, F4, F8, I8, U1
from opticap.model.camera import Camera

__all__ = [
    "Coverage",
    "DroppedView",
    "IntrinsicsModel",
    "IntrinsicsResult",
    "StereoResult",
    "calibrate_intrinsics",
    "stereo_extrinsics",
    "write_coverage_png",
]

logger = logging.getLogger(__name__)

IntrinsicsModel = Literal["opencv5", "k1k2", "fisheye"]

#: Names of the intrinsics whose standard deviations are reported, per model.
PARAMETER_NAMES: dict[str, tuple[str, ...]] = {
    "opencv5": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
    "k1k2": ("fx", "fy", "cx", "cy", "k1", "k2"),
    "fisheye": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}
_MIN_CORNERS_PER_VIEW = 6
_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_MAX_LISTED = 6


@dataclass(frozen=True)
class DroppedView:
    """A view left out of the fit: its source, its RMS (NaN if never fitted) and why."""

    source: str
    rms_px: float
    reason: str


@dataclass(frozen=True, eq=False)
class Coverage:
    """Where in the image the corners of the used views lie.

    Attributes
    ----------
    counts : (G, G) int64
        Corners per cell of a ``G x G`` grid over the image (row = image y).
    fraction : float
        Share of the cells with at least one corner, 0..1.
    corners : (4,) bool
        Whether the four corner cells (top-left, top-right, bottom-right,
        bottom-left) hold a corner: the image corners are where the distortion
        is largest and least constrained.
    """

    counts: I8
    fraction: float
    corners: B1


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """One camera's intrinsic calibration.

    Attributes
    ----------
    camera_name : str
    model : {"opencv5", "k1k2", "fisheye"}
    image_size : (int, int)
        Width and height, pixels.
    K : (3, 3) float64
        Camera matrix, pixels.
    dist : (5,) float64 (``(k1, k2, p1, p2, k3)``) or (4,) float64 (fisheye)
    rms_px : float
        RMS reprojection error over all corners of the used views, pixels.
    std : dict of str to float
        Standard deviation of each intrinsic (:data:`PARAMETER_NAMES`), pixels
        for ``fx fy cx cy``; 0 for intrinsics that were given (``fixed``).
    sources : tuple of str
        The views used, in input order.
    view_rms_px : (V,) float64
        RMS reprojection error of each used view, pixels.
    rvecs, tvecs : (V, 3) float64
        Each used view's board pose, ``R_cam_from_board`` as a Rodrigues
        vector and ``t_cam_from_board`` in metres.
    dropped : tuple of DroppedView
        Views left out, with the reason.
    no_board : tuple of str
        Images in which no board was found (when the input said so).
    coverage : Coverage
    corners_px : (M, 2) float64
        Every corner of the used views, distorted pixels ...
    corner_view : (M,) int64
        ... and the index (into ``sources``) of its view.
    fixed : bool
        Whether the intrinsics were given and only the views' poses fitted.
    """

    camera_name: str
    model: IntrinsicsModel
    image_size: tuple[int, int]
    K: F8
    dist: F8
    rms_px: float
    std: dict[str, float]
    sources: tuple[str, ...]
    view_rms_px: F8
    rvecs: F8
    tvecs: F8
    dropped: tuple[DroppedView, ...]
    no_board: tuple[str, ...]
    coverage: Coverage
    corners_px: F8
    corner_view: I8
    fixed: bool = False

    def to_camera(self, name: str | None = None) -> Camera:
        """A :class:`~opticap.model.camera.Camera` with these intrinsics at the world origin."""
        return Camera(
            name or self.camera_name or "camera",
            self.image_size,
            self.K,
            self.dist,
            model="fisheye" if self.model == "fisheye" else "opencv",
        )

    def to_metadata(self) -> dict[str, Any]:
        """TOML-ready summary for ``rig.metadata["calibration"]`` (per camera)."""
        return {
            "model": self.model,
            "rms_px": float(self.rms_px),
            "views_used": len(self.sources),
            "views_dropped": [
                {"source": d.source, "rms_px": _finite_or_none(d.rms_px), "reason": d.reason}
                for d in self.dropped
            ],
            "max_view_rms_px": float(np.max(self.view_rms_px)) if self.sources else 0.0,
            "std": {k: float(v) for k, v in self.std.items()},
            "coverage": float(self.coverage.fraction),
            "corner_cells_covered": int(np.count_nonzero(self.coverage.corners)),
            "no_board": list(self.no_board),
            "fixed": self.fixed,
        }


def _finite_or_none(value: float) -> float | str:
    return float(value) if math.isfinite(value) else "nan"


# ---------------------------------------------------------------------- input checks
def _listed(names: Sequence[str]) -> str:
    shown = ", ".join(names[:_MAX_LISTED])
    more = len(names) - _MAX_LISTED
    return shown + (f" and {more} more" if more > 0 else "")


def _usable(detection: BoardDetection) -> str | None:
    """Why a view cannot enter a fit (None when it can)."""
    if detection.n_corners < _MIN_CORNERS_PER_VIEW:
        return f"only {detection.n_corners} corners (at least {_MIN_CORNERS_PER_VIEW} needed)"
    obj = detection.object_points[:, :2]
    centred = obj - obj.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[1] < 1e-6 * max(s[0], 1e-300):
        return "all corners on one line"
    return None


def _check_sizes(
    detections: Sequence[BoardDetection], image_size: tuple[int, int] | None, who: str
) -> tuple[int, int]:
    sizes = [tuple(int(v) for v in d.image_size) for d in detections]
    expected = image_size if image_size is not None else sizes[0]
    expected = (int(expected[0]), int(expected[1]))
    odd = [d.source for d, s in zip(detections, sizes, strict=True) if s != expected]
    if odd:
        others = sorted({f"{s[0]}x{s[1]}" for s in sizes if s != expected})
        raise CalibrationError(
            f"{who}images of different sizes: expected {expected[0]}x{expected[1]}, "
            f"{', '.join(others)} in {_listed(odd)}"
        )
    return expected


# ---------------------------------------------------------------------- fitting
@dataclass
class _Fit:
    K: F8
    dist: F8
    rvecs: F8
    tvecs: F8
    view_rms: F8
    rms: float
    std: dict[str, float] = field(default_factory=dict)


def _obj(d: BoardDetection) -> F4:
    return np.ascontiguousarray(d.object_points, dtype=np.float32).reshape(-1, 1, 3)


def _img(d: BoardDetection) -> F4:
    return np.ascontiguousarray(d.xy_px, dtype=np.float32).reshape(-1, 1, 2)


def _project(model: str, obj: F8, rvec: F8, tvec: F8, K: F8, dist: F8) -> F8:
    pts = np.asarray(obj, np.float64).reshape(-1, 1, 3)
    if model == "fisheye":
        xy, _ = cv2.fisheye.projectPoints(pts, rvec.reshape(3, 1), tvec.reshape(3, 1), K, dist)
    else:
        xy, _ = cv2.projectPoints(pts, rvec.reshape(3, 1), tvec.reshape(3, 1), K, dist)
    return np.asarray(xy, np.float64).reshape(-1, 2)


def _residual_stats(
    model: str, views: Sequence[BoardDetection], K: F8, dist: F8, rvecs: F8, tvecs: F8
) -> tuple[F8, float]:
    sq = []
    for d, r, t in zip(views, rvecs, tvecs, strict=True):
        e = _project(model, d.object_points, r, t, K, dist) - d.xy_px
        sq.append(np.sum(e**2, axis=1))
    view_rms = np.array([math.sqrt(float(np.mean(s))) for s in sq])
    rms = math.sqrt(float(np.mean(np.concatenate(sq))))
    return view_rms, rms


def _fit_opencv(views: Sequence[BoardDetection], size: tuple[int, int], model: str) -> _Fit:
    flags = 0
    if model == "k1k2":
        flags = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
    rms, K_out, dist_out, rvecs, tvecs, std_in, _, _ = cv2.calibrateCameraExtended(
        [_obj(d) for d in views],
        [_img(d) for d in views],
        size,
        np.zeros((3, 3)),
        np.zeros(5),
        flags=flags,
        criteria=_CRITERIA,
    )
    K = np.asarray(K_out, np.float64)
    dist = np.zeros(5)
    dist_fit = np.asarray(dist_out, np.float64).reshape(-1)
    dist[: min(5, dist_fit.size)] = dist_fit[:5]
    rv = np.asarray(rvecs, np.float64).reshape(-1, 3)
    tv = np.asarray(tvecs, np.float64).reshape(-1, 3)
    view_rms, total = _residual_stats(model, views, K, dist, rv, tv)
    std_all = np.asarray(std_in, np.float64).reshape(-1)
    names = PARAMETER_NAMES[model]
    std = {n: float(std_all[i]) for i, n in enumerate(names)}
    logger.debug("calibrateCamera: OpenCV rms %.5f px, ours %.5f px", rms, total)
    return _Fit(K, dist, rv, tv, view_rms, total, std)


def _fit_fisheye(views: Sequence[BoardDetection], size: tuple[int, int]) -> _Fit:
    obj = [np.asarray(d.object_points, np.float64).reshape(-1, 1, 3) for d in views]
    img = [np.asarray(d.xy_px, np.float64).reshape(-1, 1, 2) for d in views]
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    try:
        _, K_out, D, rvecs, tvecs = cv2.fisheye.calibrate(
            obj, img, size, np.zeros((3, 3)), np.zeros((4, 1)), flags=flags, criteria=_CRITERIA
        )
    except cv2.error as exc:
        message = str(exc).strip().splitlines()[-1]
        raise CalibrationError(f"the fisheye fit failed: {message}") from None
    K = np.asarray(K_out, np.float64)
    dist = np.asarray(D, np.float64).reshape(4)
    rv = np.asarray(rvecs, np.float64).reshape(-1, 3)
    tv = np.asarray(tvecs, np.float64).reshape(-1, 3)
    view_rms, total = _residual_stats("fisheye", views, K, dist, rv, tv)
    std = _fisheye_std(views, K, dist, rv, tv)
    return _Fit(K, dist, rv, tv, view_rms, total, std)


def _fisheye_std(
    views: Sequence[BoardDetection], K: F8, dist: F8, rvecs: F8, tvecs: F8
) -> dict[str, float]:
    """Standard deviations of (fx, fy, cx, cy, k1..k4) from the fit's Jacobian."""
    n_views = len(views)
    n_params = 8 + 6 * n_views
    blocks = []
    residuals = []
    for v, (d, r, t) in enumerate(zip(views, rvecs, tvecs, strict=True)):
        pts = np.asarray(d.object_points, np.float64).reshape(-1, 1, 3)
        xy, jac = cv2.fisheye.projectPoints(pts, r.reshape(3, 1), t.reshape(3, 1), K, dist)
        jac = np.asarray(jac, np.float64)
        J = np.zeros((jac.shape[0], n_params))
        J[:, :8] = jac[:, :8]
        J[:, 8 + 6 * v : 14 + 6 * v] = jac[:, 8:14]
        blocks.append(J)
        residuals.append((np.asarray(xy, np.float64).reshape(-1, 2) - d.xy_px).reshape(-1))
    J = np.concatenate(blocks)
    r = np.concatenate(residuals)
    dof = max(r.size - n_params, 1)
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        sd = np.sqrt(np.clip(np.diag(cov)[:8], 0.0, None))
    except np.linalg.LinAlgError:
        sd = np.full(8, np.nan)
    return {n: float(sd[i]) for i, n in enumerate(PARAMETER_NAMES["fisheye"])}


def _refine_fisheye_pose(d: BoardDetection, K: F8, dist: F8, rvec: Any, tvec: Any) -> tuple[F8, F8]:
    """The board pose that minimises the pixel (not normalised) reprojection error."""
    from scipy.optimize import least_squares

    def residuals(x: F8) -> F8:
        return (_project("fisheye", d.object_points, x[:3], x[3:], K, dist) - d.xy_px).ravel()

    x0 = np.concatenate(
        [np.asarray(rvec, np.float64).ravel(), np.asarray(tvec, np.float64).ravel()]
    )
    fit = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    return fit.x[:3], fit.x[3:]


def _fit_fixed(views: Sequence[BoardDetection], camera: Camera, model: str) -> _Fit:
    """Board poses with known intrinsics (``solvePnP`` per view)."""
    K = np.asarray(camera.K, np.float64)
    dist = np.asarray(camera.dist, np.float64)
    rv, tv = [], []
    for d in views:
        if model == "fisheye":
            xy_norm = cv2.fisheye.undistortPoints(
                np.asarray(d.xy_px, np.float64).reshape(-1, 1, 2), K, dist
            )
            ok, r, t = cv2.solvePnP(d.object_points, xy_norm, np.eye(3), None)
            if ok:
                r, t = _refine_fisheye_pose(d, K, dist, r, t)
        else:
            ok, r, t = cv2.solvePnP(d.object_points, d.xy_px, K, dist)
        if not ok:
            raise CalibrationError(f"no board pose fits the corners of {d.source}")
        rv.append(np.asarray(r, np.float64).reshape(3))
        tv.append(np.asarray(t, np.float64).reshape(3))
    rvecs, tvecs = np.array(rv).reshape(-1, 3), np.array(tv).reshape(-1, 3)
    view_rms, total = _residual_stats(model, views, K, dist, rvecs, tvecs)
    std = {n: 0.0 for n in PARAMETER_NAMES[model]}
    return _Fit(K, dist, rvecs, tvecs, view_rms, total, std)


def _coverage(corners_px: F8, size: tuple[int, int], grid: int) -> Coverage:
    W, H = size
    counts = np.zeros((grid, grid), np.int64)
    if len(corners_px):
        cx = np.clip((corners_px[:, 0] + 0.5) / W * grid, 0, grid - 1).astype(np.int64)
        cy = np.clip((corners_px[:, 1] + 0.5) / H * grid, 0, grid - 1).astype(np.int64)
        np.add.at(counts, (cy, cx), 1)
    g = grid - 1
    corners = np.array([counts[0, 0], counts[0, g], counts[g, g], counts[g, 0]]) > 0
    return Coverage(counts, float(np.mean(counts > 0)), corners)


def calibrate_intrinsics(
    detections: Sequence[BoardDetection] | FolderDetections,
    image_size: tuple[int, int] | None = None,
    model: IntrinsicsModel = "opencv5",
    fixed: Camera | None = None,
    *,
    camera: str = "",
    max_view_rms_px: float = math.inf,
    outlier_factor: float = 3.0,
    min_outlier_rms_px: float = 0.5,
    min_views: int = 6,
    max_views: int | None = None,
    seed: int = 0,
    coverage_grid: int = 10,
) -> IntrinsicsResult:
    """Calibrate one camera's intrinsics from its board views.

    Parameters
    ----------
    detections : sequence of BoardDetection, or FolderDetections
        The views (one camera). A :class:`FolderDetections` also names the
        images without a board, for the result and for error messages.
    image_size : (int, int), optional
        Width and height, pixels; by default the views' own size. Every view
        must have it.
    model : {"opencv5", "k1k2", "fisheye"}
        Distortion model (module docstring).
    fixed : Camera, optional
        Known intrinsics to reuse: only each view's pose is fitted, and the
        result reports the residuals of these intrinsics (``std`` all 0). Its
        model must match ``model`` ("fisheye" or one of the OpenCV models).
    camera : str
        The camera's name, for messages and the result (default: the
        FolderDetections' camera).
    max_view_rms_px : float
        A view with a larger RMS is always an outlier, pixels.
    outlier_factor, min_outlier_rms_px : float
        A view is an outlier when its RMS is above ``outlier_factor`` times the
        median view RMS and above ``min_outlier_rms_px`` (module docstring).
    min_views : int
        Fewest usable views (6: Zhang's method needs a few; fewer is an error).
    max_views : int, optional
        Use at most this many views, drawn at random with ``seed`` (a long
        video gives hundreds of nearly identical views).
    seed : int
        Seeds that draw.
    coverage_grid : int
        Cells per side of the coverage grid.

    Returns
    -------
    IntrinsicsResult

    Raises
    ------
    CalibrationError
        Fewer than ``min_views`` usable views (naming the camera, the views and
        the images without a board), views of different image sizes (naming
        them), bad arguments, or a fit that fails.
    """
    no_board: tuple[str, ...] = ()
    if isinstance(detections, FolderDetections):
        no_board = tuple(detections.no_board)
        camera = camera or detections.camera
        views_in = list(detections.detections)
    else:
        views_in = list(detections)
    who = f"camera {camera!r}: " if camera else ""
    size = _check_request(views_in, no_board, image_size, model, fixed, min_views, who)
    views, dropped = _select_views(views_in, max_views, seed, who)
    need = 1 if fixed is not None else int(min_views)
    if len(views) < need:
        _refuse_too_few(views, dropped, no_board, need, who)
    limits = (outlier_factor, min_outlier_rms_px, max_view_rms_px)
    views, result = _fit_dropping_outliers(views, dropped, need, limits, fixed, model, size, who)
    corners_px = np.concatenate([d.xy_px for d in views]).reshape(-1, 2)
    corner_view = np.concatenate([np.full(d.n_corners, k, np.int64) for k, d in enumerate(views)])
    res = IntrinsicsResult(
        camera_name=camera,
        model=model,
        image_size=size,
        K=result.K,
        dist=result.dist,
        rms_px=result.rms,
        std=result.std,
        sources=tuple(d.source for d in views),
        view_rms_px=result.view_rms,
        rvecs=result.rvecs,
        tvecs=result.tvecs,
        dropped=tuple(dropped),
        no_board=no_board,
        coverage=_coverage(corners_px, size, int(coverage_grid)),
        corners_px=corners_px,
        corner_view=corner_view,
        fixed=fixed is not None,
    )
    logger.info(
        "%s%s fit on %d views: RMS %.4f px, fx %.2f fy %.2f cx %.2f cy %.2f, coverage %.0f %%",
        who,
        model,
        len(views),
        res.rms_px,
        res.K[0, 0],
        res.K[1, 1],
        res.K[0, 2],
        res.K[1, 2],
        100 * res.coverage.fraction,
    )
    return res


def _check_request(
    views_in: Sequence[BoardDetection],
    no_board: Sequence[str],
    image_size: tuple[int, int] | None,
    model: str,
    fixed: Camera | None,
    min_views: int,
    who: str,
) -> tuple[int, int]:
    """Refuse an unknown model, a fixed camera of another model or size, no views at all;
    the views' common image size."""
    if model not in PARAMETER_NAMES:
        raise CalibrationError(
            f"{who}unknown model {model!r} (expected 'opencv5', 'k1k2' or 'fisheye')"
        )
    if fixed is not None and (fixed.model == "fisheye") != (model == "fisheye"):
        raise CalibrationError(
            f"{who}the fixed intrinsics are of the {fixed.model!r} model, not {model!r}"
        )
    if int(min_views) != min_views or min_views < 1:
        raise CalibrationError(f"min_views must be a positive integer, got {min_views!r}")
    if not views_in:
        where = f" (no board in {_listed(list(no_board))})" if no_board else ""
        raise CalibrationError(f"{who}no board found in any image{where}")
    size = _check_sizes(views_in, image_size, who)
    if fixed is not None and tuple(fixed.size) != size:
        raise CalibrationError(
            f"{who}the fixed intrinsics are for {fixed.size[0]}x{fixed.size[1]} images, "
            f"the views are {size[0]}x{size[1]}"
        )
    return size


def _select_views(
    views_in: Sequence[BoardDetection], max_views: int | None, seed: int, who: str
) -> tuple[list[BoardDetection], list[DroppedView]]:
    """The usable views (at most ``max_views`` of them, drawn with ``seed``) and the
    unusable ones with the reason."""
    dropped: list[DroppedView] = []
    views: list[BoardDetection] = []
    for d in views_in:
        why = _usable(d)
        if why is None:
            views.append(d)
        else:
            dropped.append(DroppedView(d.source, math.nan, why))
    if max_views is not None and len(views) > max_views:
        rng = np.random.default_rng(seed)
        keep = np.sort(rng.choice(len(views), size=int(max_views), replace=False))
        views = [views[i] for i in keep]
        logger.info("%susing %d of the views, drawn with seed %d", who, len(views), seed)
    return views, dropped


def _refuse_too_few(
    views: Sequence[BoardDetection],
    dropped: Sequence[DroppedView],
    no_board: Sequence[str],
    need: int,
    who: str,
) -> None:
    """Raise the error for too few usable views, naming the files of each kind."""
    parts = [f"only {len(views)} usable views of the board ({need} needed)"]
    if views:
        parts.append(f"board in {_listed([d.source for d in views])}")
    if dropped:
        parts.append(f"unusable: {_listed([d.source for d in dropped])}")
    if no_board:
        parts.append(f"no board in {_listed(list(no_board))}")
    raise CalibrationError(who + "; ".join(parts))


def _fit(
    views: Sequence[BoardDetection],
    fixed: Camera | None,
    model: str,
    size: tuple[int, int],
    who: str,
) -> _Fit:
    """One fit of ``views``: the poses only (``fixed``), fisheye, or OpenCV's model."""
    if fixed is not None:
        return _fit_fixed(views, fixed, model)
    if model == "fisheye":
        return _fit_fisheye(views, size)
    try:
        return _fit_opencv(views, size, model)
    except cv2.error as exc:
        raise CalibrationError(
            f"{who}the fit failed: {str(exc).strip().splitlines()[-1]}"
        ) from None


def _fit_dropping_outliers(
    views: list[BoardDetection],
    dropped: list[DroppedView],
    need: int,
    limits: tuple[float, float, float],
    fixed: Camera | None,
    model: str,
    size: tuple[int, int],
    who: str,
) -> tuple[list[BoardDetection], _Fit]:
    """Fit, then drop the worst view and fit again while it is out of step: above
    ``outlier_factor`` x the median (and ``min_outlier_rms_px``), or above
    ``max_view_rms_px`` (``limits`` in that order). Dropped views join ``dropped``."""
    outlier_factor, min_outlier_rms_px, max_view_rms_px = limits
    result = _fit(views, fixed, model, size, who)
    while len(views) > need:
        median = float(np.median(result.view_rms))
        limit = min(max(outlier_factor * median, min_outlier_rms_px), max_view_rms_px)
        worst = int(np.argmax(result.view_rms))
        value = float(result.view_rms[worst])
        if value <= limit:
            break
        if value > max_view_rms_px:
            reason = f"view RMS {value:.3f} px above max_view_rms_px {max_view_rms_px:g} px"
        else:
            reason = (
                f"view RMS {value:.3f} px above {outlier_factor:g} x the median "
                f"{median:.3f} px (and above {min_outlier_rms_px:g} px)"
            )
        logger.info("%sdropping %s: %s", who, views[worst].source, reason)
        dropped.append(DroppedView(views[worst].source, value, reason))
        views = views[:worst] + views[worst + 1 :]
        result = _fit(views, fixed, model, size, who)
    if len(views) == need and float(np.max(result.view_rms)) > max_view_rms_px:
        logger.warning(
            "%sonly %d views left; the worst has RMS %.3f px", who, need, np.max(result.view_rms)
        )
    return views, result


# ---------------------------------------------------------------------- coverage picture
def coverage_image(result: IntrinsicsResult, max_width: int = 800) -> U1:
    """A BGR picture of the corners over the image area (see :func:`write_coverage_png`).

    Returns
    -------
    (h, w, 3) uint8, the image area scaled to at most ``max_width`` pixels wide.
    """
    W, H = result.image_size
    scale = min(1.0, max_width / W)
    w, h = max(1, round(W * scale)), max(1, round(H * scale))
    picture = np.full((h, w, 3), 40, np.uint8)
    counts = result.coverage.counts
    g = counts.shape[0]
    for (r, c), n in np.ndenumerate(counts):
        x0, x1 = round(c * w / g), round((c + 1) * w / g)
        y0, y1 = round(r * h / g), round((r + 1) * h / g)
        if n > 0:
            picture[y0:y1, x0:x1] = (60, 90, 60)
        cv2.rectangle(picture, (x0, y0), (x1 - 1, y1 - 1), (90, 90, 90), 1)
    n_views = max(1, len(result.sources))
    for k in range(len(result.sources)):
        hue = int(180 * k / n_views)
        bgr = cv2.cvtColor(np.array([[[hue, 200, 255]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
        colour = tuple(int(v) for v in bgr)
        for x, y in result.corners_px[result.corner_view == k] * scale:
            cv2.circle(picture, (round(x), round(y)), 2, colour, -1, lineType=cv2.LINE_AA)
    text = f"{result.camera_name or 'camera'}  RMS {result.rms_px:.3f} px"
    text += f"  coverage {100 * result.coverage.fraction:.0f} %"
    cv2.putText(picture, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    return picture


def write_coverage_png(result: IntrinsicsResult, path: str | Path, max_width: int = 800) -> Path:
    """Write the detected corners over the image area as a PNG (atomically).

    Each view's corners are dots of one colour; cells of the coverage grid that
    hold a corner are tinted green.
    """
    ok, encoded = cv2.imencode(".png", coverage_image(result, max_width))
    if not ok:
        raise CalibrationError("cannot encode the coverage picture", path)
    return write_bytes(path, encoded.tobytes())


# ---------------------------------------------------------------------- stereo
@dataclass(frozen=True, eq=False)
class StereoResult:
    """The pose of a second camera relative to a first, intrinsics fixed.

    Attributes
    ----------
    R_second_from_first : (3, 3) float64
    t_second_from_first : (3,) float64, metres (board units)
        ``x_second = R @ x_first + t``.
    rms_px : float
        RMS reprojection error over both cameras, pixels.
    baseline_m : float
        Distance between the camera centres, ``|t|``.
    pairs : tuple of (str, str)
        The sources of the pairs used.
    """

    R_second_from_first: F8
    t_second_from_first: F8
    rms_px: float
    baseline_m: float
    pairs: tuple[tuple[str, str], ...]


def stereo_extrinsics(
    pairs: Sequence[tuple[BoardDetection, BoardDetection]],
    first: IntrinsicsResult,
    second: IntrinsicsResult,
) -> StereoResult:
    """Relative pose of two cameras from simultaneous views, with ``cv2.stereoCalibrate``.

    Parameters
    ----------
    pairs : sequence of (BoardDetection, BoardDetection)
        The same board pose seen by the first and the second camera; only the
        corner ids both saw are used.
    first, second : IntrinsicsResult
        The two cameras' intrinsics (OpenCV models), kept fixed.

    Raises
    ------
    CalibrationError
        No pair with 6 common corners, or a fisheye camera.
    """
    if "fisheye" in (first.model, second.model):
        raise CalibrationError("stereo_extrinsics supports the OpenCV models, not fisheye")
    obj, img1, img2, used = [], [], [], []
    for a, b in pairs:
        common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
        if common.size < _MIN_CORNERS_PER_VIEW:
            continue
        obj.append(np.asarray(a.object_points[ia], np.float32).reshape(-1, 1, 3))
        img1.append(np.asarray(a.xy_px[ia], np.float32).reshape(-1, 1, 2))
        img2.append(np.asarray(b.xy_px[ib], np.float32).reshape(-1, 1, 2))
        used.append((a.source, b.source))
    if not used:
        raise CalibrationError(f"no pair of views with {_MIN_CORNERS_PER_VIEW} common corners")
    rms, _, _, _, _, R, t, _, _ = cv2.stereoCalibrate(
        obj,
        img1,
        img2,
        first.K,
        first.dist,
        second.K,
        second.dist,
        first.image_size,
        flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=_CRITERIA,
    )
    t_ = np.asarray(t, np.float64).reshape(3)
    return StereoResult(
        np.asarray(R, np.float64), t_, float(rms), float(np.linalg.norm(t_)), tuple(used)
    )
