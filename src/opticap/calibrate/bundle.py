"""Bundle adjustment in pieces: camera packing, point models, residuals, sparsity, a thin driver.

The pieces (each testable alone):

* :class:`CameraBlock` and :func:`pack_cameras` / :func:`unpack_cameras`: the
  camera part of the parameter vector. Per camera that is not fixed: its
  Rodrigues vector and translation (world to camera, metres), then the
  intrinsics named in ``CameraBlock.intrinsics`` (any of ``fx, fy, cx, cy`` and
  the distortion terms ``k1, k2, p1, p2, k3``; fisheye ``k1 .. k4``).
* Point models (:class:`FreePoints`, :class:`RigidBodyPoints`, or your own
  object with the :class:`PointModel` protocol): a function from their own
  parameters to 3D points in the world, and which parameters each point
  depends on (for the Jacobian sparsity). The wand (three markers from a
  centre and a direction) and boards (corners from a board pose) are point
  models; the camera part is shared.
* :func:`project_observations`: pixels of the observed points, vectorised
  over observations (camera index, point index).
* :func:`jacobian_sparsity`: the sparse structure of the residual Jacobian,
  for ``scipy.optimize.least_squares(jac_sparsity=...)``.
* :func:`adjust`: the driver; returns a :class:`BundleResult` (refined
  cameras, model parameters and points, per-camera RMS in px, iterations,
  status).

The residual is ``projected_px - observed_px`` in distorted pixels, two rows
per observation (x then y).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from opticap.model.arrays import B1, F8, I8
from opticap.model.camera import Camera, rodrigues
from opticap.model.geometry import fisheye_theta_d, opencv_distort, rotation_from_rodrigues
from opticap.progress import ProgressCallback

__all__ = [
    "INTRINSIC_NAMES",
    "BundleResult",
    "CameraBlock",
    "FreePoints",
    "Observations",
    "PointModel",
    "RigidBodyPoints",
    "adjust",
    "jacobian_sparsity",
    "pack_cameras",
    "project_observations",
    "rotations_from_rodrigues",
    "unpack_cameras",
]

logger = logging.getLogger(__name__)

#: Intrinsic parameter names that can be refined, per lens model, and the
#: index of each distortion term in ``Camera.dist``.
INTRINSIC_NAMES: dict[str, tuple[str, ...]] = {
    "opencv": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
    "fisheye": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}
_K_INDEX = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}


# ---------------------------------------------------------------------- rotations
def rotations_from_rodrigues(rvecs: ArrayLike) -> F8:
    """Rotation matrices of many Rodrigues vectors.

    Parameters
    ----------
    rvecs : (N, 3) float, radians (axis times angle)

    Returns
    -------
    (N, 3, 3) float64
    """
    r = np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)
    angle = np.linalg.norm(r, axis=1)
    small = angle < 1e-12
    safe = np.where(small, 1.0, angle)
    k = r / safe[:, None]
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -k[:, 2], k[:, 1]
    K[:, 1, 0], K[:, 1, 2] = k[:, 2], -k[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -k[:, 1], k[:, 0]
    s = np.sin(angle)[:, None, None]
    c = (1.0 - np.cos(angle))[:, None, None]
    R = np.eye(3)[None] + s * K + c * (K @ K)
    # First order near zero: R = I + [r]x.
    if np.any(small):
        rs = r[small]
        Ks = np.zeros((len(rs), 3, 3))
        Ks[:, 0, 1], Ks[:, 0, 2] = -rs[:, 2], rs[:, 1]
        Ks[:, 1, 0], Ks[:, 1, 2] = rs[:, 2], -rs[:, 0]
        Ks[:, 2, 0], Ks[:, 2, 1] = -rs[:, 1], rs[:, 0]
        R[small] = np.eye(3)[None] + Ks
    return R


# ---------------------------------------------------------------------- cameras
@dataclass(frozen=True)
class CameraBlock:
    """Which camera parameters are free.

    Parameters
    ----------
    n_cameras : int
    fixed : tuple of bool, optional
        Per camera: pose held fixed (e.g. the first camera, to fix the
        gauge). Default none fixed.
    intrinsics : tuple of str
        Intrinsics refined for every free camera, in this order (names from
        :data:`INTRINSIC_NAMES`); default none (poses only).
    fixed_intrinsics : tuple of bool, optional
        Per camera: keep its intrinsics fixed (known intrinsics); default none.

    Per camera the free parameters are, in order: ``rvec (3), t (3)`` unless
    the pose is fixed, then ``intrinsics`` unless they are fixed.
    """

    n_cameras: int
    fixed: tuple[bool, ...] = ()
    intrinsics: tuple[str, ...] = ()
    fixed_intrinsics: tuple[bool, ...] = ()

    def __post_init__(self) -> None:
        if self.n_cameras < 1:
            raise ValueError(f"n_cameras must be >= 1, got {self.n_cameras}")
        for name in ("fixed", "fixed_intrinsics"):
            value = tuple(bool(v) for v in getattr(self, name)) or (False,) * self.n_cameras
            if len(value) != self.n_cameras:
                raise ValueError(f"{name}: expected {self.n_cameras} flags, got {len(value)}")
            object.__setattr__(self, name, value)
        known = set(INTRINSIC_NAMES["opencv"]) | set(INTRINSIC_NAMES["fisheye"])
        unknown = [n for n in self.intrinsics if n not in known]
        if unknown:
            raise ValueError(f"intrinsics: unknown names {unknown}; known {sorted(known)}")
        if len(set(self.intrinsics)) != len(self.intrinsics):
            raise ValueError(f"intrinsics: repeated names in {self.intrinsics}")
        object.__setattr__(self, "intrinsics", tuple(self.intrinsics))

    def n_params_of(self, camera: int) -> int:
        """Number of free parameters of camera ``camera`` (0 when fixed)."""
        pose = 0 if self.fixed[camera] else 6
        return pose + (0 if self.fixed_intrinsics[camera] else len(self.intrinsics))

    @property
    def offsets(self) -> I8:
        """(n_cameras + 1,) int: start of each camera's parameters; the last is the total."""
        sizes = [self.n_params_of(i) for i in range(self.n_cameras)]
        return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    @property
    def n_params(self) -> int:
        """Total number of camera parameters."""
        return int(self.offsets[-1])


def _dist_index(model: str, name: str) -> int:
    names = INTRINSIC_NAMES[model][4:]
    if name not in names:
        raise ValueError(f"intrinsic {name!r} does not exist in the {model!r} model")
    return names.index(name)


def pack_cameras(cameras: Sequence[Camera], block: CameraBlock) -> F8:
    """The camera part of the parameter vector.

    Parameters
    ----------
    cameras : sequence of Camera, length ``block.n_cameras``
    block : CameraBlock

    Returns
    -------
    (block.n_params,) float64: per free camera ``rvec (3), t (3) metres``, then
    its intrinsics in ``block.intrinsics`` order (px, or unitless for distortion).
    """
    if len(cameras) != block.n_cameras:
        raise ValueError(f"cameras: expected {block.n_cameras}, got {len(cameras)}")
    parts: list[F8] = []
    for i, cam in enumerate(cameras):
        if not block.fixed[i]:
            parts.append(np.asarray(cam.rvec, dtype=np.float64))
            parts.append(np.asarray(cam.t_cam_from_world, dtype=np.float64))
        if block.fixed_intrinsics[i]:
            continue
        values = []
        for name in block.intrinsics:
            if name in _K_INDEX:
                values.append(float(cam.K[_K_INDEX[name]]))
            else:
                values.append(float(cam.dist[_dist_index(cam.model, name)]))
        parts.append(np.asarray(values, dtype=np.float64))
    return np.concatenate(parts) if parts else np.zeros(0)


def _camera_arrays(x_cameras: F8, cameras: Sequence[Camera], block: CameraBlock) -> tuple[F8, ...]:
    """Per camera rotation (C, 3, 3), t (C, 3), fx, fy, cx, cy (C,), dist (C, 5)."""
    C = block.n_cameras
    rvec = np.empty((C, 3))
    t = np.empty((C, 3))
    K4 = np.empty((C, 4))
    dist = np.zeros((C, 5))
    offsets = block.offsets
    for i, cam in enumerate(cameras):
        K4[i] = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
        dist[i, : len(cam.dist)] = cam.dist
        o = int(offsets[i])
        if block.fixed[i]:
            rvec[i] = cam.rvec
            t[i] = cam.t_cam_from_world
        else:
            rvec[i] = x_cameras[o : o + 3]
            t[i] = x_cameras[o + 3 : o + 6]
            o += 6
        if block.fixed_intrinsics[i]:
            continue
        for j, name in enumerate(block.intrinsics):
            value = x_cameras[o + j]
            if name in _K_INDEX:
                K4[i, ("fx", "fy", "cx", "cy").index(name)] = value
            else:
                dist[i, _dist_index(cam.model, name)] = value
    R = rotations_from_rodrigues(rvec)
    return R, t, K4[:, 0], K4[:, 1], K4[:, 2], K4[:, 3], dist


def unpack_cameras(
    x_cameras: ArrayLike, cameras: Sequence[Camera], block: CameraBlock
) -> tuple[Camera, ...]:
    """Cameras with the parameters of ``x_cameras`` (inverse of :func:`pack_cameras`).

    Fixed cameras and parameters not in the block are taken from ``cameras``.
    """
    x = np.asarray(x_cameras, dtype=np.float64).reshape(-1)
    if x.shape != (block.n_params,):
        raise ValueError(f"x_cameras: expected ({block.n_params},), got {x.shape}")
    _R, t, fx, fy, cx, cy, dist = _camera_arrays(x, cameras, block)
    out = []
    for i, cam in enumerate(cameras):
        if block.n_params_of(i) == 0:
            out.append(cam)
            continue
        K = np.array([[fx[i], 0.0, cx[i]], [0.0, fy[i], cy[i]], [0.0, 0.0, 1.0]])
        if block.fixed[i]:
            R_i = cam.R_cam_from_world
        else:
            R_i = rotation_from_rodrigues(x[block.offsets[i] : block.offsets[i] + 3])
        out.append(
            cam.replace(
                K=K,
                dist=dist[i, : len(cam.dist)].copy(),
                R_cam_from_world=R_i,
                t_cam_from_world=t[i],
            )
        )
    return tuple(out)


# ---------------------------------------------------------------------- observations
@dataclass(frozen=True, eq=False)
class Observations:
    """2D observations of model points by cameras.

    Parameters
    ----------
    camera : (M,) int
        Index into the cameras given to :func:`adjust`.
    point : (M,) int
        Index into the point model's points.
    xy_px : (M, 2) float
        Observed distorted pixels, finite.
    """

    camera: I8
    point: I8
    xy_px: F8

    def __post_init__(self) -> None:
        cam = np.asarray(self.camera, dtype=np.int64).reshape(-1)
        pt = np.asarray(self.point, dtype=np.int64).reshape(-1)
        xy = np.asarray(self.xy_px, dtype=np.float64).reshape(-1, 2)
        if not len(cam) == len(pt) == len(xy):
            raise ValueError(
                f"observations: camera ({len(cam)}), point ({len(pt)}) and xy_px ({len(xy)}) "
                "differ in length"
            )
        if not np.all(np.isfinite(xy)):
            raise ValueError("observations: xy_px has non-finite values")
        object.__setattr__(self, "camera", cam)
        object.__setattr__(self, "point", pt)
        object.__setattr__(self, "xy_px", xy)

    def __len__(self) -> int:
        return len(self.camera)

    def select(self, mask: ArrayLike) -> Observations:
        """The observations where ``mask`` is true."""
        m = np.asarray(mask, dtype=bool)
        return Observations(self.camera[m], self.point[m], self.xy_px[m])


def _distort(x: F8, y: F8, dist: F8, fisheye: B1) -> tuple[F8, F8]:
    """Distorted normalised coordinates, per observation coefficients (M, 5)."""
    k1, k2, p1, p2, k3 = dist.T
    xd, yd = opencv_distort(x, y, k1, k2, p1, p2, k3)
    if np.any(fisheye):
        f = fisheye
        # fisheye coefficients are (k1, k2, k3, k4) in the first four slots
        c1, c2, c3, c4 = dist[f, 0], dist[f, 1], dist[f, 2], dist[f, 3]
        r = np.sqrt(x[f] * x[f] + y[f] * y[f])
        theta_d = fisheye_theta_d(np.arctan(r), c1, c2, c3, c4)
        scale = np.divide(theta_d, r, out=np.ones_like(r), where=r > 1e-300)
        xd[f] = x[f] * scale
        yd[f] = y[f] * scale
    return xd, yd


def project_observations(
    x_cameras: F8,
    cameras: Sequence[Camera],
    block: CameraBlock,
    points_world: F8,
    camera_index: I8,
    point_index: I8,
) -> F8:
    """Project the observed points with the cameras of a parameter vector.

    Parameters
    ----------
    x_cameras : (block.n_params,) float
    cameras : sequence of Camera
        Lens models, image sizes and fixed values.
    block : CameraBlock
    points_world : (P, 3) float, metres
    camera_index, point_index : (M,) int

    Returns
    -------
    xy_px : (M, 2) float64, distorted pixels (points behind a camera project
    through z = |z|, so the residual stays finite and large).
    """
    R, t, fx, fy, cx, cy, dist = _camera_arrays(x_cameras, cameras, block)
    fisheye = np.array([cam.model == "fisheye" for cam in cameras])
    c = camera_index
    X = np.einsum("mij,mj->mi", R[c], points_world[point_index]) + t[c]
    z = np.abs(X[:, 2])
    z = np.where(z < 1e-9, 1e-9, z)
    xd, yd = _distort(X[:, 0] / z, X[:, 1] / z, dist[c], fisheye[c])
    return np.stack([fx[c] * xd + cx[c], fy[c] * yd + cy[c]], axis=1)


# ---------------------------------------------------------------------- point models
class PointModel(Protocol):
    """What :func:`adjust` needs of a point model.

    Attributes
    ----------
    n_params : int
        Length of the model's parameter vector.
    n_points : int
        Number of 3D points it makes.
    """

    @property
    def n_params(self) -> int: ...

    @property
    def n_points(self) -> int: ...

    def points(self, params: F8) -> F8:
        """``(n_points, 3)`` world points, metres, from ``(n_params,)`` parameters."""
        ...

    def sparsity(self) -> scipy.sparse.csr_matrix:
        """``(n_points, n_params)`` sparse: non-zero where a point depends on a parameter."""
        ...


@dataclass(frozen=True)
class FreePoints:
    """Independent 3D points: the parameters are the points themselves, ``(P * 3,)`` metres."""

    count: int

    @property
    def n_params(self) -> int:
        return 3 * self.count

    @property
    def n_points(self) -> int:
        return self.count

    def points(self, params: F8) -> F8:
        return np.asarray(params, dtype=np.float64).reshape(self.count, 3)

    def pack(self, points_world: ArrayLike) -> F8:
        """Parameters of the given ``(P, 3)`` points."""
        return np.asarray(points_world, dtype=np.float64).reshape(-1).copy()

    def sparsity(self) -> scipy.sparse.csr_matrix:
        rows = np.repeat(np.arange(self.count), 3)
        cols = np.arange(3 * self.count)
        return scipy.sparse.csr_matrix(
            (np.ones(len(rows)), (rows, cols)), shape=(self.count, self.n_params)
        )


@dataclass(frozen=True, eq=False)
class RigidBodyPoints:
    """A rigid body (a board, a wand) seen in several poses.

    Point ``k * B + j`` is body point ``j`` in pose ``k``:
    ``R(rvec_k) @ body_points[j] + t_k``; parameters ``(n_poses * 6,)`` are
    ``rvec (3), t (3) metres`` per pose (``R_world_from_body``, ``t_world_from_body``).

    Parameters
    ----------
    body_points : (B, 3) float, metres in the body frame
    n_poses : int
    """

    body_points: F8
    n_poses: int

    def __post_init__(self) -> None:
        body = np.asarray(self.body_points, dtype=np.float64).reshape(-1, 3)
        object.__setattr__(self, "body_points", body)

    @property
    def n_params(self) -> int:
        return 6 * self.n_poses

    @property
    def n_points(self) -> int:
        return self.n_poses * len(self.body_points)

    def points(self, params: F8) -> F8:
        p = np.asarray(params, dtype=np.float64).reshape(self.n_poses, 6)
        R = rotations_from_rodrigues(p[:, :3])
        X = np.einsum("kij,bj->kbi", R, self.body_points) + p[:, None, 3:]
        return np.asarray(X.reshape(-1, 3))

    def pack(self, R_world_from_body: ArrayLike, t_world_from_body: ArrayLike) -> F8:
        """Parameters of poses ``(n_poses, 3, 3)`` and ``(n_poses, 3)`` metres."""
        R = np.asarray(R_world_from_body, dtype=np.float64).reshape(-1, 3, 3)
        t = np.asarray(t_world_from_body, dtype=np.float64).reshape(-1, 3)
        return np.concatenate(
            [np.concatenate([rodrigues(r), tt]) for r, tt in zip(R, t, strict=True)]
        )

    def sparsity(self) -> scipy.sparse.csr_matrix:
        B = len(self.body_points)
        rows = np.repeat(np.arange(self.n_points), 6)
        pose = np.repeat(np.arange(self.n_poses), B)
        cols = (6 * pose[:, None] + np.arange(6)[None]).reshape(-1)
        return scipy.sparse.csr_matrix(
            (np.ones(len(rows)), (rows, cols)), shape=(self.n_points, self.n_params)
        )


# ---------------------------------------------------------------------- sparsity, driver
def jacobian_sparsity(
    block: CameraBlock, model_sparsity: scipy.sparse.spmatrix, observations: Observations
) -> scipy.sparse.csr_matrix:
    """Sparse structure of the residual Jacobian.

    Columns are ``[camera parameters (block.n_params), model parameters]``;
    rows ``2 m, 2 m + 1`` are observation ``m``'s x and y residuals.

    Returns
    -------
    (2 M, block.n_params + n_model_params) CSR matrix of ones.
    """
    M = len(observations)
    offsets = block.offsets
    sizes = np.diff(offsets)
    rows: list[I8] = []
    cols: list[I8] = []
    # camera part: each observation depends on all free parameters of its camera
    size = sizes[observations.camera]
    n = int(size.sum())
    if n:
        obs = np.repeat(np.arange(M), size)
        within = np.arange(n) - np.repeat(np.cumsum(size) - size, size)
        col = np.repeat(offsets[observations.camera], size) + within
        for axis in (0, 1):
            rows.append(2 * obs + axis)
            cols.append(col)
    # model part
    S = scipy.sparse.csr_matrix(model_sparsity)
    sub = S[observations.point]
    coo = sub.tocoo()
    for axis in (0, 1):
        rows.append(2 * coo.row.astype(np.int64) + axis)
        cols.append(coo.col.astype(np.int64) + block.n_params)
    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    shape = (2 * M, block.n_params + S.shape[1])
    J = scipy.sparse.csr_matrix((np.ones(len(r)), (r, c)), shape=shape)
    J.data[:] = 1.0
    return J


@dataclass(frozen=True, eq=False)
class BundleResult:
    """What :func:`adjust` found.

    Attributes
    ----------
    cameras : tuple of Camera
        Refined, in the order given.
    model_params : (n_model_params,) float64
        Refined point-model parameters.
    points_world : (P, 3) float64, metres
        The model's points from ``model_params``.
    residuals_px : (M, 2) float64
        ``projected - observed`` per observation, distorted pixels.
    rms_px : dict of camera name to float
        Per-camera reprojection RMS (of the 2D error length), px; NaN for a
        camera without observations.
    n_observations : dict of camera name to int
    iterations : int
        Function evaluations of the optimiser.
    status : int
        ``scipy.optimize.least_squares`` status (> 0 converged).
    success : bool
    message : str
    cost : float
        Final robust cost.
    """

    cameras: tuple[Camera, ...]
    model_params: F8
    points_world: F8
    residuals_px: F8
    rms_px: dict[str, float]
    n_observations: dict[str, int]
    iterations: int
    status: int
    success: bool
    message: str
    cost: float
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def error_px(self) -> F8:
        """(M,) float64: length of each observation's reprojection error, px."""
        return np.asarray(np.hypot(self.residuals_px[:, 0], self.residuals_px[:, 1]))

    @property
    def rms_all_px(self) -> float:
        """RMS reprojection error over all observations, px."""
        e = self.error_px
        return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


def _per_camera_rms(
    cameras: Sequence[Camera], camera_index: I8, residuals: F8
) -> tuple[dict[str, float], dict[str, int]]:
    e2 = np.sum(residuals**2, axis=1)
    counts = np.bincount(camera_index, minlength=len(cameras))
    sums = np.bincount(camera_index, weights=e2, minlength=len(cameras))
    rms = {}
    for i, cam in enumerate(cameras):
        rms[cam.name] = float(np.sqrt(sums[i] / counts[i])) if counts[i] else float("nan")
    return rms, {cam.name: int(counts[i]) for i, cam in enumerate(cameras)}


def adjust(
    cameras: Sequence[Camera],
    model: PointModel,
    model_params: ArrayLike,
    observations: Observations,
    block: CameraBlock | None = None,
    *,
    loss: str = "huber",
    f_scale_px: float = 1.0,
    max_nfev: int | None = None,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    progress: ProgressCallback | None = None,
) -> BundleResult:
    """Refine cameras and a point model so that the model reprojects onto the observations.

    Parameters
    ----------
    cameras : sequence of Camera
        Initial cameras; ``observations.camera`` indexes them.
    model : PointModel
        E.g. ``FreePoints(P)``, ``RigidBodyPoints(...)`` or a wand model.
    model_params : (model.n_params,) float
        Initial model parameters.
    observations : Observations
    block : CameraBlock, optional
        Free camera parameters; default: the first camera fixed (the gauge),
        the others' poses free, intrinsics fixed.
    loss : str
        ``least_squares`` loss (``"linear"``, ``"huber"``, ``"soft_l1"``, ``"cauchy"``).
    f_scale_px : float
        Residual size in px where the robust loss starts to act.
    max_nfev, ftol, xtol, gtol :
        Passed to ``least_squares`` (``x_scale="jac"``, method ``"trf"``).
    progress : callable, optional
        Called with a one-line message before and after the solve.

    Returns
    -------
    BundleResult

    Raises
    ------
    ValueError
        When the observations refer to cameras or points that do not exist,
        or the parameter vector has the wrong length.
    """
    cams = tuple(cameras)
    block, p0 = _checked_inputs(cams, model, model_params, observations, block, f_scale_px)

    n_cam = block.n_params
    cam_i, pt_i, obs_xy = observations.camera, observations.point, observations.xy_px

    def residuals(x: F8) -> F8:
        points = model.points(x[n_cam:])
        xy = project_observations(x[:n_cam], cams, block, points, cam_i, pt_i)
        return np.asarray((xy - obs_xy).reshape(-1))

    x0 = np.concatenate([pack_cameras(cams, block), p0])
    sparsity = jacobian_sparsity(block, model.sparsity(), observations)
    if progress is not None:
        progress(f"bundle adjustment: {len(cams)} cameras, {len(observations)} observations", 0, 0)
    if len(x0) == 0 or len(observations) == 0:
        x = x0
        status, nfev, message, cost, success = 0, 0, "nothing to adjust", 0.0, True
    else:
        sol = least_squares(
            residuals,
            x0,
            jac_sparsity=sparsity,
            method="trf",
            loss=loss,
            f_scale=float(f_scale_px),
            x_scale="jac",
            tr_options={"atol": 1e-12, "btol": 1e-12},
            max_nfev=max_nfev,
            ftol=ftol,
            xtol=xtol,
            gtol=gtol,
        )
        x = sol.x
        status, nfev, message = int(sol.status), int(sol.nfev), str(sol.message)
        cost, success = float(sol.cost), bool(sol.success)
    refined = unpack_cameras(x[:n_cam], cams, block)
    params = np.asarray(x[n_cam:]).copy()
    points = model.points(params)
    res = (residuals(x) if len(observations) else np.zeros(0)).reshape(-1, 2)
    rms, counts = _per_camera_rms(cams, cam_i, res)
    logger.info(
        "bundle adjustment: %d cameras, %d observations, %d evaluations, status %d, RMS %s px",
        len(cams),
        len(observations),
        nfev,
        status,
        ", ".join(f"{k} {v:.3f}" for k, v in rms.items()),
    )
    if progress is not None:
        progress(f"bundle adjustment done: status {status}, {nfev} evaluations", 0, 0)
    return BundleResult(
        cameras=refined,
        model_params=params,
        points_world=points,
        residuals_px=res,
        rms_px=rms,
        n_observations=counts,
        iterations=nfev,
        status=status,
        success=success,
        message=message,
        cost=cost,
    )


def _checked_inputs(
    cams: tuple[Camera, ...],
    model: PointModel,
    model_params: ArrayLike,
    observations: Observations,
    block: CameraBlock | None,
    f_scale_px: float,
) -> tuple[CameraBlock, F8]:
    """:func:`adjust`'s camera block (default: the first camera fixed) and start
    parameters, after checking the sizes and indices of its inputs."""
    block = (
        block
        if block is not None
        else CameraBlock(len(cams), fixed=(True,) + (False,) * (len(cams) - 1))
    )
    if block.n_cameras != len(cams):
        raise ValueError(f"block: for {block.n_cameras} cameras, {len(cams)} given")
    p0 = np.asarray(model_params, dtype=np.float64).reshape(-1)
    if p0.shape != (model.n_params,):
        raise ValueError(f"model_params: expected ({model.n_params},), got {p0.shape}")
    if len(observations) and (
        observations.camera.min() < 0 or observations.camera.max() >= len(cams)
    ):
        raise ValueError(f"observations: camera index outside 0..{len(cams) - 1}")
    if len(observations) and (
        observations.point.min() < 0 or observations.point.max() >= model.n_points
    ):
        raise ValueError(f"observations: point index outside 0..{model.n_points - 1}")
    if not f_scale_px > 0:
        raise ValueError(f"f_scale_px must be positive, got {f_scale_px}")
    return block, p0
