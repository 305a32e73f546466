"""The camera model: pinhole with OpenCV lens distortion, world-to-camera pose.

Conventions (``docs/conventions.md``): the camera frame is OpenCV's (x right,
y down, z forward); pixels have the centre of the top-left pixel at (0, 0);
``R_cam_from_world`` and ``t_cam_from_world`` map world points into the camera,
``x_cam = R_cam_from_world @ x_world + t_cam_from_world``; metres.

Three kinds of 2D coordinates appear throughout opticap:

``xy_px``
    distorted pixels, what the sensor records;
``xy_norm``
    normalised image coordinates ``(x_cam / z_cam, y_cam / z_cam)``, no distortion;
``xy_ideal_px``
    ideal pixels ``K @ (x_norm, y_norm, 1)``: where an undistorted pinhole
    camera with the same matrix would see the point. Fundamental matrices and
    the ``xu, yu`` columns of the Blobs table are in ideal pixels.

Every method is vectorised over a leading axis of N points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numba
import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import B1, F8
from opticap.model.geometry import fisheye_theta_d, opencv_distort

__all__ = ["Camera", "CameraModelError", "DistortionModel", "rodrigues"]

DistortionModel = Literal["opencv", "fisheye"]

#: Number of distortion coefficients each model takes.
N_DIST: dict[str, int] = {"opencv": 5, "fisheye": 4}

_NEWTON_ITERATIONS = 40
_NEWTON_TOL = 1e-15
#: The OpenCV-model path stops when every point, distorted again, is this close to its
#: pixel (or the Newton step is below _NEWTON_TOL).
_RESIDUAL_TOL_PX = 1e-10


class CameraModelError(ValueError):
    """A camera parameter with the wrong shape or value; ``field`` names it."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.reason = message
        super().__init__(f"field {field!r}: {message}")


def _as_array(value: ArrayLike, field: str, shape: tuple[int, ...]) -> F8:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CameraModelError(field, f"expected numbers of shape {shape}: {exc}") from None
    if array.shape != shape:
        raise CameraModelError(field, f"expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise CameraModelError(field, "contains non-finite numbers")
    array.setflags(write=False)
    return array


def rodrigues(R: ArrayLike) -> F8:
    """Rodrigues vector (axis times angle, radians) of a rotation matrix.

    Uses SciPy's quaternion route, which stays accurate near 180 degrees.
    """
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec())


def _check_rotation(R: F8, field: str) -> None:
    orthogonality = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if orthogonality > 1e-6:
        raise CameraModelError(
            field, f"not a rotation: R @ R.T differs from identity by {orthogonality:.3g}"
        )
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > 1e-6:
        raise CameraModelError(field, f"not a rotation: determinant {det:.6g} (a mirror?)")


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
        Unique name within a rig; cameras are identified by name, never by position.
    size : (int, int)
        Image width and height in pixels.
    K : (3, 3) float
        Camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels (no skew).
    dist : (5,) or (4,) float
        Distortion coefficients: OpenCV order ``(k1, k2, p1, p2, k3)`` for the
        ``"opencv"`` model (fewer are padded with zeros: the seed's ``(k1, k2)``
        works), ``(k1, k2, k3, k4)`` for OpenCV's ``"fisheye"`` model.
    R_cam_from_world : (3, 3) float
        Rotation world to camera.
    t_cam_from_world : (3,) float
        Translation world to camera, metres.
    model : {"opencv", "fisheye"}
        Lens model.
    """

    name: str
    size: tuple[int, int]
    K: F8
    dist: F8
    R_cam_from_world: F8 = field(default_factory=lambda: np.eye(3))
    t_cam_from_world: F8 = field(default_factory=lambda: np.zeros(3))
    model: DistortionModel = "opencv"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise CameraModelError("name", f"expected a non-empty string, got {self.name!r}")
        if self.model not in N_DIST:
            raise CameraModelError("model", f"expected one of {sorted(N_DIST)}, got {self.model!r}")
        try:
            width, height = (int(v) for v in self.size)
        except (TypeError, ValueError):
            raise CameraModelError("size", f"expected [width, height], got {self.size!r}") from None
        if width <= 0 or height <= 0 or (width, height) != tuple(self.size):
            raise CameraModelError("size", f"expected positive integers, got {self.size!r}")
        object.__setattr__(self, "size", (width, height))

        K = _as_array(self.K, "matrix", (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CameraModelError("matrix", "focal lengths must be positive")
        expected_zero = [K[0, 1], K[1, 0], K[2, 0], K[2, 1]]
        if any(abs(v) > 1e-12 for v in expected_zero) or abs(K[2, 2] - 1.0) > 1e-12:
            raise CameraModelError(
                "matrix", "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)"
            )
        object.__setattr__(self, "K", K)

        n = N_DIST[self.model]
        raw = np.array(self.dist, dtype=np.float64).reshape(-1)
        if self.model == "opencv" and raw.size < n:
            raw = np.concatenate([raw, np.zeros(n - raw.size)])
        object.__setattr__(self, "dist", _as_array(raw, "distortions", (n,)))

        R = _as_array(self.R_cam_from_world, "rotation", (3, 3))
        _check_rotation(R, "rotation")
        object.__setattr__(self, "R_cam_from_world", R)
        object.__setattr__(
            self, "t_cam_from_world", _as_array(self.t_cam_from_world, "translation", (3,))
        )

    # ------------------------------------------------------------------ basic geometry
    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    @property
    def center_world(self) -> F8:
        """(3,) camera centre in the world frame, metres."""
        return np.asarray(-self.R_cam_from_world.T @ self.t_cam_from_world)

    @property
    def P(self) -> F8:
        """(3, 4) projection matrix ``K [R | t]`` from world points to ideal pixels."""
        return np.asarray(
            self.K @ np.hstack([self.R_cam_from_world, self.t_cam_from_world[:, None]])
        )

    @property
    def T_cam_from_world(self) -> F8:
        """(4, 4) homogeneous world-to-camera transform."""
        T = np.eye(4)
        T[:3, :3] = self.R_cam_from_world
        T[:3, 3] = self.t_cam_from_world
        return T

    @property
    def rvec(self) -> F8:
        """(3,) Rodrigues vector of ``R_cam_from_world``."""
        return rodrigues(self.R_cam_from_world)

    def replace(self, **changes: Any) -> Camera:
        """A copy with some fields changed (``dataclasses.replace``)."""
        from dataclasses import replace

        return replace(self, **changes)

    def world_to_cam(self, points_world: ArrayLike) -> F8:
        """World points to the camera frame: ``(N, 3)`` metres to ``(N, 3)`` metres."""
        X = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return np.asarray(X @ self.R_cam_from_world.T + self.t_cam_from_world)

    # ------------------------------------------------------------------ distortion
    def distort(self, xy_norm: ArrayLike) -> F8:
        """Normalised coordinates to distorted pixels.

        Parameters
        ----------
        xy_norm : (N, 2) float
            ``(x / z, y / z)`` in the camera frame.

        Returns
        -------
        xy_px : (N, 2) float64, distorted pixels.
        """
        xy = np.asarray(xy_norm, dtype=np.float64).reshape(-1, 2)
        xd = self._distort_norm(xy[:, 0], xy[:, 1])
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        return np.stack([fx * xd[0] + cx, fy * xd[1] + cy], axis=1)

    def _distort_norm(self, x: F8, y: F8) -> tuple[F8, F8]:
        if self.model == "fisheye":
            k1, k2, k3, k4 = self.dist
            r = np.hypot(x, y)
            theta_d = fisheye_theta_d(np.arctan(r), k1, k2, k3, k4)
            scale = np.divide(theta_d, r, out=np.ones_like(r), where=r > 1e-300)
            return x * scale, y * scale
        k1, k2, p1, p2, k3 = self.dist
        return opencv_distort(x, y, k1, k2, p1, p2, k3)

    def distortion_jacobian(self, xy_norm: ArrayLike) -> F8:
        """Derivative of distorted normalised coordinates by undistorted ones.

        Returns
        -------
        (N, 2, 2) float64, ``J[n, i, j] = d xd_i / d x_j``. Multiply by
        ``diag(fx, fy)`` on the left for pixels.
        """
        xy = np.asarray(xy_norm, dtype=np.float64).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        J = np.empty((xy.shape[0], 2, 2))
        if self.model == "fisheye":
            k1, k2, k3, k4 = self.dist
            r = np.hypot(x, y)
            theta = np.arctan(r)
            t2 = theta * theta
            poly = 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
            dpoly = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            safe = np.where(r > 1e-12, r, 1.0)
            s = np.where(r > 1e-12, theta * poly / safe, 1.0)
            # ds/dr = (dtheta_d/dr * r - theta_d) / r^2, dtheta_d/dr = dpoly / (1 + r^2)
            ds_dr = np.where(r > 1e-12, (dpoly / (1 + r * r) * r - theta * poly) / safe**2, 0.0)
            ux, uy = np.where(r > 1e-12, x / safe, 0.0), np.where(r > 1e-12, y / safe, 0.0)
            J[:, 0, 0] = s + x * ds_dr * ux
            J[:, 0, 1] = x * ds_dr * uy
            J[:, 1, 0] = y * ds_dr * ux
            J[:, 1, 1] = s + y * ds_dr * uy
            return J
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + r2 * 3 * k3)
        J[:, 0, 0] = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        J[:, 0, 1] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        J[:, 1, 0] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        J[:, 1, 1] = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        return J

    def undistort(self, xy_px: ArrayLike) -> F8:
        """Distorted pixels to normalised coordinates (inverse of :meth:`distort`).

        Newton's method on the distortion model, so that distorting the result
        returns the input to far below 1e-6 px over the whole image. Pixels
        outside the region where the model can be inverted come back as NaN.

        Parameters
        ----------
        xy_px : (N, 2) float
            Distorted pixels.

        Returns
        -------
        xy_norm : (N, 2) float64.
        """
        px = np.asarray(xy_px, dtype=np.float64).reshape(-1, 2)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        target = np.stack([(px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy], axis=1)
        if not np.any(self.dist):
            return target
        if self.model == "opencv":
            return self._undistort_opencv(target)
        xy = target.copy()
        for _ in range(_NEWTON_ITERATIONS):
            xd, yd = self._distort_norm(xy[:, 0], xy[:, 1])
            residual = np.stack([xd, yd], axis=1) - target
            J = self.distortion_jacobian(xy)
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(np.abs(det) < 1e-12, np.nan, det)
            step_x = (J[:, 1, 1] * residual[:, 0] - J[:, 0, 1] * residual[:, 1]) / det
            step_y = (-J[:, 1, 0] * residual[:, 0] + J[:, 0, 0] * residual[:, 1]) / det
            xy[:, 0] -= step_x
            xy[:, 1] -= step_y
            with np.errstate(invalid="ignore"):
                largest = np.nanmax(np.abs(np.concatenate([step_x, step_y]))) if len(xy) else 0.0
            if not np.isfinite(largest) or largest < _NEWTON_TOL:
                break
        # Reject points where Newton converged to a fold of the model or not at all.
        xd, yd = self._distort_norm(xy[:, 0], xy[:, 1])
        error_px = np.hypot((xd - target[:, 0]) * fx, (yd - target[:, 1]) * fy)
        J = self.distortion_jacobian(xy)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        with np.errstate(invalid="ignore"):
            bad = ~(error_px < 1e-7) | ~(det > 0)
        xy[bad] = np.nan
        return xy

    def _undistort_opencv(self, target: F8) -> F8:
        """:meth:`undistort` for the OpenCV model: Newton's method point by point, compiled.

        A point has converged when distorting its estimate reproduces its pixel to
        ``_RESIDUAL_TOL_PX`` (Newton's next step would then be far below that), or
        when Newton's step falls below ``_NEWTON_TOL``; it is rejected (NaN) where
        Newton converged to a fold of the model or not at all.
        """
        k1, k2, p1, p2, k3 = (float(v) for v in self.dist)
        out = np.empty_like(target)
        focal2 = (float(self.K[0, 0]) ** 2, float(self.K[1, 1]) ** 2)
        _newton_opencv(np.ascontiguousarray(target), (k1, k2, p1, p2, k3), focal2, out)
        return out

    # ------------------------------------------------------------------ pixels and points
    def ideal_px(self, xy_norm: ArrayLike) -> F8:
        """Normalised coordinates to ideal (undistorted) pixels, ``K @ (x, y, 1)``."""
        xy = np.asarray(xy_norm, dtype=np.float64).reshape(-1, 2)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        return np.stack([fx * xy[:, 0] + cx, fy * xy[:, 1] + cy], axis=1)

    def norm_from_ideal_px(self, xy_ideal_px: ArrayLike) -> F8:
        """Ideal pixels to normalised coordinates."""
        xy = np.asarray(xy_ideal_px, dtype=np.float64).reshape(-1, 2)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        return np.stack([(xy[:, 0] - cx) / fx, (xy[:, 1] - cy) / fy], axis=1)

    def undistort_px(self, xy_px: ArrayLike) -> F8:
        """Distorted pixels to ideal pixels: ``(N, 2)`` to ``(N, 2)``, NaN where not invertible."""
        return self.ideal_px(self.undistort(xy_px))

    def distort_ideal_px(self, xy_ideal_px: ArrayLike) -> F8:
        """Ideal pixels to distorted pixels."""
        return self.distort(self.norm_from_ideal_px(xy_ideal_px))

    def project(self, points_world: ArrayLike) -> F8:
        """Project world points to distorted pixels.

        Agrees with ``cv2.projectPoints`` (``cv2.fisheye.projectPoints`` for the
        fisheye model) to 1e-9 px for points in front of the camera.

        Parameters
        ----------
        points_world : (N, 3) float, metres

        Returns
        -------
        xy_px : (N, 2) float64, NaN for points not in front of the camera.
        """
        X = self.world_to_cam(points_world)
        z = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = X[:, :2] / np.where(z > 0, z, np.nan)[:, None]
        return self.distort(xy)

    def project_ideal(self, points_world: ArrayLike) -> F8:
        """Project world points to ideal pixels (no distortion); NaN behind the camera."""
        X = self.world_to_cam(points_world)
        z = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = X[:, :2] / np.where(z > 0, z, np.nan)[:, None]
        return self.ideal_px(xy)

    def rays(self, xy_px: ArrayLike) -> tuple[F8, F8]:
        """Back-project distorted pixels to rays in the world frame.

        Returns
        -------
        origins : (N, 3) float64, the camera centre, metres.
        directions : (N, 3) float64 unit vectors, world frame, NaN where the
            pixel cannot be undistorted.
        """
        xy = self.undistort(xy_px)
        return self.rays_from_norm(xy)

    def rays_from_norm(self, xy_norm: ArrayLike) -> tuple[F8, F8]:
        """Rays in the world frame through normalised image coordinates."""
        xy = np.asarray(xy_norm, dtype=np.float64).reshape(-1, 2)
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        d_world = d_cam @ self.R_cam_from_world
        d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
        origins = np.broadcast_to(self.center_world, d_world.shape).copy()
        return origins, d_world

    def in_image(self, xy_px: ArrayLike, margin: float = 0.0) -> B1:
        """Whether pixels lie inside the image (pixel centres from 0 to size - 1).

        ``margin`` widens (positive) or narrows (negative) the accepted band, pixels.
        """
        xy = np.asarray(xy_px, dtype=np.float64).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return np.asarray(
                (xy[:, 0] >= -0.5 - margin)
                & (xy[:, 0] <= self.width - 0.5 + margin)
                & (xy[:, 1] >= -0.5 - margin)
                & (xy[:, 1] <= self.height - 0.5 + margin)
            )

    def __repr__(self) -> str:
        fx, fy = self.K[0, 0], self.K[1, 1]
        c = self.center_world
        return (
            f"Camera({self.name!r}, {self.width}x{self.height}, f=({fx:.1f}, {fy:.1f}) px, "
            f"{self.model}, centre=({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m)"
        )


@numba.njit(cache=True, nogil=True)
def _newton_opencv(
    target: F8, dist: tuple[float, float, float, float, float], focal2: tuple[float, float], out: F8
) -> None:  # pragma: no cover - compiled
    """Undistort normalised ``target`` (N, 2) into ``out`` (N, 2): Newton per point, NaN if not.

    ``dist`` is (k1, k2, p1, p2, k3). The Jacobian of the OpenCV model is
    symmetric; ``focal2`` holds the squared focal lengths (fx^2, fy^2), for the
    residual in pixels.
    """
    k1, k2, p1, p2, k3 = dist
    fx2, fy2 = focal2
    tol2 = _RESIDUAL_TOL_PX * _RESIDUAL_TOL_PX
    for i in range(target.shape[0]):
        tx, ty = target[i, 0], target[i, 1]
        x, y = tx, ty
        final = False
        error2 = np.nan
        det = np.nan
        for iteration in range(_NEWTON_ITERATIONS + 1):
            xx, yy, xy = x * x, y * y, x * y
            r2 = xx + yy
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            ex = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * xx) - tx
            ey = y * radial + p1 * (r2 + 2 * yy) + 2 * p2 * xy - ty
            dradial2 = 2 * k1 + r2 * (4 * k2 + r2 * 6 * k3)
            j00 = radial + xx * dradial2 + 2 * p1 * y + 6 * p2 * x
            j01 = xy * dradial2 + 2 * p1 * x + 2 * p2 * y
            j11 = radial + yy * dradial2 + 6 * p1 * y + 2 * p2 * x
            det = j00 * j11 - j01 * j01
            error2 = ex * ex * fx2 + ey * ey * fy2
            if final or not error2 >= tol2 or iteration == _NEWTON_ITERATIONS:
                break
            if abs(det) < 1e-12:
                error2 = np.nan
                break
            inv = 1.0 / det
            step_x = (j11 * ex - j01 * ey) * inv
            step_y = (j00 * ey - j01 * ex) * inv
            x -= step_x
            y -= step_y
            largest = max(abs(step_x), abs(step_y))
            if not np.isfinite(largest) or largest < _NEWTON_TOL:
                final = True  # evaluate once more at the result, then stop
        if error2 < 1e-14 and det > 0:
            out[i, 0] = x
            out[i, 1] = y
        else:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
