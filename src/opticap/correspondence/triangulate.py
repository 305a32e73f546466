"""Triangulation of 3D points from any number of cameras, vectorised over points.

Input is in *ideal* pixels (undistorted, see :mod:`opticap.model.camera`), one
``(G, C, 2)`` array: G groups (candidate 3D points), C cameras of the rig in
rig order, NaN where a camera has no observation. Groups seen by different
numbers of cameras go through one call.

Method (:func:`triangulate`)
    1. Linear solution: the inhomogeneous DLT, ``(u P_3 - P_1) . (X, 1) = 0``
       and ``(v P_3 - P_2) . (X, 1) = 0`` per camera, solved in the least-squares
       sense through its 3 x 3 normal equations (closed-form, batched over groups).
    2. ``iterations`` Gauss-Newton steps on the reprojection error in ideal
       pixels (3 x 3 normal equations again).
    3. Residuals: RMS reprojection error over the used cameras (px), RMS
       distance of the used rays from the point (mm), and the largest angle
       between any two used rays.

The angle between two rays is the angle between their *lines*, 0 to 90
degrees, so that rays that are nearly parallel and rays that nearly point at
each other (a point on the baseline between two facing cameras, whose images
lie at the epipoles) both come out near 0. A point whose largest ray angle is
below ``min_angle_deg`` is returned, but flagged
:attr:`opticap.model.points.PointFlag.NEAR_BASELINE`: its depth is poorly determined.

A group is *valid* when it has at least two finite observations, its solution
is finite and it lies in front of every camera used. Nothing here raises for
bad geometry or missing data, and nothing warns; only input of the wrong shape
raises :class:`TriangulationError`.

:func:`triangulate_midpoint` is the seed system's two-camera method: the middle
of the shortest segment between the two rays.

Speed: one compiled kernel (numba, no fast-math) solves every group in turn,
the 3 x 3 normal equations of the DLT and of each Gauss-Newton step in closed
form, so that a call on a few dozen groups (as the matcher makes several times a
frame) costs about 0.1 ms and large batches run at about a million points a
second on one core. The camera matrices must have no skew (as
:class:`opticap.model.camera.Camera` guarantees).
``benchmarks/triangulate_peers.py`` measures it against aniposelib and OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.correspondence._records import TriArrays
from opticap.errors import OpticapError
from opticap.model.arrays import B1, F8, I8
from opticap.model.points import PointFlag

if TYPE_CHECKING:
    from opticap.model.rig import Rig

__all__ = [
    "RigGeometry",
    "Triangulation",
    "TriangulationError",
    "triangulate",
    "triangulate_groups",
    "triangulate_midpoint",
    "triangulate_rig",
]

#: A 3 x 3 normal matrix with ``det < _SINGULAR * (trace / 3) ** 3`` is singular
#: (rays exactly parallel): its solution is NaN.
_SINGULAR = 1e-13


class TriangulationError(OpticapError, ValueError):
    """Input of the wrong shape for triangulation."""


def _readonly(a: ArrayLike) -> F8:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class RigGeometry:
    """Projection matrices and camera centres of a rig, for triangulation.

    Cheap to build (:meth:`from_rig`); build it once per take. Cameras are in
    rig order and carry their ``names``.

    Attributes
    ----------
    names : tuple of str
        Camera names, rig order.
    P : (C, 3, 4) float64
        ``K [R | t]``: world points (metres) to homogeneous ideal pixels.
    K, K_inv : (C, 3, 3) float64
        Camera matrices and their inverses.
    R : (C, 3, 3) float64
        Rotations world to camera.
    t : (C, 3) float64
        Translations world to camera, metres.
    centres : (C, 3) float64
        Camera centres in the world frame, metres.
    """

    names: tuple[str, ...]
    P: F8
    K: F8
    K_inv: F8
    R: F8
    t: F8
    centres: F8

    @classmethod
    def from_rig(cls, rig: Rig) -> RigGeometry:
        """The geometry of a :class:`opticap.model.rig.Rig` (lens distortion is not used)."""
        K = np.stack([cam.K for cam in rig.cameras])
        R = np.stack([cam.R_cam_from_world for cam in rig.cameras])
        t = np.stack([cam.t_cam_from_world for cam in rig.cameras])
        P = K @ np.concatenate([R, t[:, :, None]], axis=2)
        return cls(
            names=tuple(rig.names),
            P=_readonly(P),
            K=_readonly(K),
            K_inv=_readonly(np.linalg.inv(K)),
            R=_readonly(R),
            t=_readonly(t),
            centres=_readonly(-np.einsum("cji,cj->ci", R, t)),
        )

    @property
    def n_cameras(self) -> int:
        """Number of cameras C."""
        return len(self.names)

    def rays(self, cam: int | ArrayLike, xy_ideal_px: ArrayLike) -> F8:
        """Unit directions in the world frame of the rays through ideal pixels.

        Parameters
        ----------
        cam : int or (N,) int
            Camera index (rig order), one for all pixels or one per pixel.
        xy_ideal_px : (N, 2) float
            Ideal pixels; NaN gives a NaN direction.

        Returns
        -------
        (N, 3) float64 unit vectors, world frame, pointing away from the camera.
        """
        xy = np.ascontiguousarray(np.asarray(xy_ideal_px, dtype=np.float64).reshape(-1, 2))
        c = np.ascontiguousarray(np.broadcast_to(np.asarray(cam, dtype=np.int64), (len(xy),)))
        if len(c) and (c.min() < 0 or c.max() >= self.n_cameras):
            raise IndexError(f"camera index out of range 0..{self.n_cameras - 1}")
        return rays_kernel(self.ray_matrices, c, xy)

    def project(self, points_world: ArrayLike) -> tuple[F8, F8]:
        """Project world points into every camera, in ideal pixels.

        Parameters
        ----------
        points_world : (N, 3) float, metres

        Returns
        -------
        xy_ideal_px : (C, N, 2) float64, NaN where the point is not in front of
            the camera (depth <= 0) or not finite.
        depth : (C, N) float64, ``z`` in the camera frame, metres (negative
            behind the camera).
        """
        X = np.ascontiguousarray(np.asarray(points_world, dtype=np.float64).reshape(-1, 3))
        return project_kernel(self.P, X)

    @cached_property
    def ray_matrices(self) -> F8:
        """(C, 3, 3) ``R^T K^-1``: ideal pixel (x, y, 1) to a world direction."""
        return np.ascontiguousarray(np.einsum("cji,cjk->cik", self.R, self.K_inv))


@numba.njit(cache=True, nogil=True)
def project_kernel(P: F8, X: F8) -> tuple[F8, F8]:  # pragma: no cover - compiled
    """:meth:`RigGeometry.project`: (C, N, 2) ideal px (NaN unless depth > 0), (C, N) depth."""
    n_cam, n = P.shape[0], X.shape[0]
    xy = np.empty((n_cam, n, 2))
    z = np.empty((n_cam, n))
    for c in range(n_cam):
        for k in range(n):
            x0, x1, x2 = X[k, 0], X[k, 1], X[k, 2]
            h0 = P[c, 0, 0] * x0 + P[c, 0, 1] * x1 + P[c, 0, 2] * x2 + P[c, 0, 3]
            h1 = P[c, 1, 0] * x0 + P[c, 1, 1] * x1 + P[c, 1, 2] * x2 + P[c, 1, 3]
            h2 = P[c, 2, 0] * x0 + P[c, 2, 1] * x1 + P[c, 2, 2] * x2 + P[c, 2, 3]
            z[c, k] = h2
            if h2 > 0:
                xy[c, k, 0] = h0 / h2
                xy[c, k, 1] = h1 / h2
            else:
                xy[c, k, 0] = np.nan
                xy[c, k, 1] = np.nan
    return xy, z


@numba.njit(cache=True, nogil=True)
def rays_kernel(M: F8, cam: I8, xy: F8) -> F8:  # pragma: no cover - compiled
    """:meth:`RigGeometry.rays`: unit world directions ``M[cam] (x, y, 1)``, normalised."""
    out = np.empty((xy.shape[0], 3))
    for k in range(xy.shape[0]):
        m = M[cam[k]]
        d0 = m[0, 0] * xy[k, 0] + m[0, 1] * xy[k, 1] + m[0, 2]
        d1 = m[1, 0] * xy[k, 0] + m[1, 1] * xy[k, 1] + m[1, 2]
        d2 = m[2, 0] * xy[k, 0] + m[2, 1] * xy[k, 1] + m[2, 2]
        norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        out[k, 0] = d0 / norm
        out[k, 1] = d1 / norm
        out[k, 2] = d2 / norm
    return out


class Triangulation(TriArrays):
    """Triangulated groups, one row per group: the record the compiled stages fill
    (:class:`~opticap.correspondence._records.TriArrays`), with a length and ``used``.

    Attributes
    ----------
    points_world : (G, 3) float64
        World positions, metres; NaN where not ``valid``.
    residual_px : (G,) float64
        RMS reprojection error over the used cameras, ideal pixels; NaN where not valid.
    per_camera_px : (G, C) float64
        Reprojection error of each used camera, ideal pixels; NaN where unused
        or not valid.
    residual_mm : (G,) float64
        RMS distance of the used rays from the point, mm; NaN where not valid.
    n_cameras : (G,) int16
        Number of cameras with a finite observation.
    ray_angle_deg : (G,) float64
        Largest angle between the lines of any two used rays, 0 to 90 degrees
        (near 0: rays nearly parallel or pointing at each other, the point is
        near a baseline); NaN with fewer than two rays.
    flags : (G,) uint8
        :class:`opticap.model.points.PointFlag` bits: ``NEAR_BASELINE`` where
        ``ray_angle_deg < min_angle_deg``.
    valid : (G,) bool
        At least two finite observations, finite solution, in front of every
        used camera.
    """

    def __len__(self) -> int:
        return len(self.points_world)

    @property
    def used(self) -> B1:
        """(G, C) bool: which cameras contributed to each valid group."""
        return np.asarray(np.isfinite(self.per_camera_px))


def _empty(G: int, C: int) -> dict[str, NDArray[np.generic]]:
    return {
        "points_world": np.full((G, 3), np.nan),
        "residual_px": np.full(G, np.nan),
        "per_camera_px": np.full((G, C), np.nan),
        "residual_mm": np.full(G, np.nan),
        "n_cameras": np.zeros(G, dtype=np.int16),
        "ray_angle_deg": np.full(G, np.nan),
        "flags": np.zeros(G, dtype=np.uint8),
        "valid": np.zeros(G, dtype=bool),
    }


def _check_xy(xy_ideal_px: ArrayLike, n_cameras: int) -> F8:
    try:
        xy = np.asarray(xy_ideal_px, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TriangulationError(f"xy_ideal_px: expected numbers, {exc}") from None
    if xy.ndim != 3 or xy.shape[1:] != (n_cameras, 2):
        raise TriangulationError(
            f"xy_ideal_px: expected shape (G, {n_cameras}, 2) for the rig's {n_cameras} "
            f"cameras, got {xy.shape}"
        )
    return xy


# ---------------------------------------------------------------------- the solver (compiled)
@numba.njit(cache=True, nogil=True, inline="always")
def adjugate_solve(
    H: tuple[float, float, float, float, float, float], g: tuple[float, float, float]
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """``det(H)`` and ``adj(H) g`` for a symmetric 3x3 ``H = [[a, b, c], [b, d, e], [c, e, f]]``
    given as ``(a, b, c, d, e, f)``: the solution of ``H x = g`` is ``adj(H) g / det(H)``,
    divided by the caller once it knows ``det`` is safe to divide by."""
    a, b, c, d, e, f = H
    g0, g1, g2 = g
    A11 = d * f - e * e
    A12 = c * e - b * f
    A13 = b * e - c * d
    A22 = a * f - c * c
    A23 = b * c - a * e
    A33 = a * d - b * b
    return (
        a * A11 + b * A12 + c * A13,
        A11 * g0 + A12 * g1 + A13 * g2,
        A12 * g0 + A22 * g1 + A23 * g2,
        A13 * g0 + A23 * g1 + A33 * g2,
    )


@numba.njit(cache=True, nogil=True, inline="always")
def _sym3(
    H: tuple[float, float, float, float, float, float], g: tuple[float, float, float]
) -> tuple[bool, float, float, float]:  # pragma: no cover - compiled
    """Solve ``H x = g`` for symmetric ``H`` (as :func:`adjugate_solve` takes it).

    Not ok where ``H`` is singular or not positive definite:
    ``det <= _SINGULAR * (trace / 3) ** 3``.
    """
    det, y0, y1, y2 = adjugate_solve(H, g)
    scale = (H[0] + H[3] + H[5]) / 3.0
    if not det > _SINGULAR * scale * scale * scale:
        return False, np.nan, np.nan, np.nan
    inv = 1.0 / det
    return True, y0 * inv, y1 * inv, y2 * inv


@numba.njit(cache=True, nogil=True, inline="always")
def _direction(
    K: F8, R: F8, c: int, u: float, v: float
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Unit world direction of camera ``c``'s ray through the ideal pixel ``(u, v)``."""
    x = (u - K[c, 0, 2]) / K[c, 0, 0]
    y = (v - K[c, 1, 2]) / K[c, 1, 1]
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    x *= inv
    y *= inv
    return (
        R[c, 0, 0] * x + R[c, 1, 0] * y + R[c, 2, 0] * inv,
        R[c, 0, 1] * x + R[c, 1, 1] * y + R[c, 2, 1] * inv,
        R[c, 0, 2] * x + R[c, 1, 2] * y + R[c, 2, 2] * inv,
    )


@numba.njit(cache=True, nogil=True, inline="always")
def _dlt(xy: F8, P: F8, g: int, used: B1, X: F8) -> None:  # pragma: no cover
    """Group ``g``'s linear (DLT) point into ``X``: rows ``u P_3 - P_1`` and
    ``v P_3 - P_2`` of every used camera, solved by their normal equations; NaN if
    singular."""
    a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
    for c in range(xy.shape[1]):
        if not used[c]:
            continue
        u, v = xy[g, c, 0], xy[g, c, 1]
        for row in range(2):
            t = u if row == 0 else v
            r0 = t * P[c, 2, 0] - P[c, row, 0]
            r1 = t * P[c, 2, 1] - P[c, row, 1]
            r2 = t * P[c, 2, 2] - P[c, row, 2]
            r3 = t * P[c, 2, 3] - P[c, row, 3]
            a00 += r0 * r0
            a01 += r0 * r1
            a02 += r0 * r2
            a11 += r1 * r1
            a12 += r1 * r2
            a22 += r2 * r2
            b0 += r0 * r3
            b1 += r1 * r3
            b2 += r2 * r3
    ok, x0, x1, x2 = _sym3((a00, a01, a02, a11, a12, a22), (b0, b1, b2))
    X[0], X[1], X[2] = -x0, -x1, -x2
    if not ok:
        X[0] = X[1] = X[2] = np.nan


@numba.njit(cache=True, nogil=True, inline="always")
def _gauss_newton_step(
    xy: F8, P: F8, g: int, used: B1, X: F8, h: F8
) -> None:  # pragma: no cover - compiled
    """One Gauss-Newton step of ``X`` on group ``g``'s reprojection error in ideal
    pixels (a step that is singular or not finite is not taken); ``h`` is scratch."""
    a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
    for c in range(xy.shape[1]):
        if not used[c]:
            continue
        for k in range(3):
            h[c, k] = P[c, k, 0] * X[0] + P[c, k, 1] * X[1] + P[c, k, 2] * X[2] + P[c, k, 3]
        iz = 1.0 / h[c, 2]
        uh = h[c, 0] * iz
        vh = h[c, 1] * iz
        eu = uh - xy[g, c, 0]
        ev = vh - xy[g, c, 1]
        ju0 = (P[c, 0, 0] - uh * P[c, 2, 0]) * iz
        ju1 = (P[c, 0, 1] - uh * P[c, 2, 1]) * iz
        ju2 = (P[c, 0, 2] - uh * P[c, 2, 2]) * iz
        jv0 = (P[c, 1, 0] - vh * P[c, 2, 0]) * iz
        jv1 = (P[c, 1, 1] - vh * P[c, 2, 1]) * iz
        jv2 = (P[c, 1, 2] - vh * P[c, 2, 2]) * iz
        a00 += ju0 * ju0 + jv0 * jv0
        a01 += ju0 * ju1 + jv0 * jv1
        a02 += ju0 * ju2 + jv0 * jv2
        a11 += ju1 * ju1 + jv1 * jv1
        a12 += ju1 * ju2 + jv1 * jv2
        a22 += ju2 * ju2 + jv2 * jv2
        b0 += ju0 * eu + jv0 * ev
        b1 += ju1 * eu + jv1 * ev
        b2 += ju2 * eu + jv2 * ev
    ok, x0, x1, x2 = _sym3((a00, a01, a02, a11, a12, a22), (b0, b1, b2))
    if ok and np.isfinite(x0) and np.isfinite(x1) and np.isfinite(x2):
        X[0] -= x0
        X[1] -= x1
        X[2] -= x2


@numba.njit(cache=True, nogil=True)
def _residuals(
    xy: F8, P: F8, K: F8, g: int, used: B1, X: F8, h: F8, per_camera_px: F8
) -> tuple[bool, float, float]:  # pragma: no cover - compiled
    """Group ``g``'s reprojection errors (each camera's into ``per_camera_px[g]``):
    whether ``X`` is in front of every used camera, the sum of squared errors (px^2)
    and of squared distances of the rays from ``X`` (m^2)."""
    in_front = True
    err2_sum = 0.0
    dist2_sum = 0.0
    for c in range(xy.shape[1]):
        if not used[c]:
            continue
        for k in range(3):
            h[c, k] = P[c, k, 0] * X[0] + P[c, k, 1] * X[1] + P[c, k, 2] * X[2] + P[c, k, 3]
        z = h[c, 2]
        if not z > 0:
            in_front = False
        u, v = xy[g, c, 0], xy[g, c, 1]
        du = h[c, 0] / z - u
        dv = h[c, 1] / z - v
        e2 = du * du + dv * dv
        err2_sum += e2
        per_camera_px[g, c] = np.sqrt(e2)
        # |Y x m| / |m| with m = (xn, yn, 1) the observed direction, Y the point.
        ifx = 1.0 / K[c, 0, 0]
        ify = 1.0 / K[c, 1, 1]
        xn = (u - K[c, 0, 2]) * ifx
        yn = (v - K[c, 1, 2]) * ify
        dxn = du * ifx
        dyn = dv * ify
        im2 = 1.0 / (xn * xn + yn * yn + 1.0)
        cross = dxn * yn - dyn * xn
        dist2_sum += (dxn * dxn + dyn * dyn + cross * cross) * z * z * im2
    return in_front, err2_sum, dist2_sum


@numba.njit(cache=True, nogil=True, inline="always")
def _widest_angle_deg(
    xy: F8, K: F8, R: F8, g: int, used: B1, d: F8
) -> float:  # pragma: no cover - compiled
    """The largest angle between two of group ``g``'s rays, degrees: from the largest
    ``|d_i x d_j|^2 = 1 - (d_i . d_j)^2`` over pairs of unit world directions."""
    C = xy.shape[1]
    best = 0.0
    for c in range(C):
        if used[c]:
            d[c, 0], d[c, 1], d[c, 2] = _direction(K, R, c, xy[g, c, 0], xy[g, c, 1])
    for i in range(C):
        if not used[i]:
            continue
        for j in range(i + 1, C):
            if not used[j]:
                continue
            dot = d[i, 0] * d[j, 0] + d[i, 1] * d[j, 1] + d[i, 2] * d[j, 2]
            s2 = 1.0 - dot * dot
            if s2 > best:
                best = s2
    return float(np.degrees(np.arcsin(np.sqrt(min(best, 1.0)))))


@numba.njit(cache=True, nogil=True)
def solve_kernel(
    xy: F8,  # (n, C, 2) ideal pixels, NaN where unused
    P: F8,  # (C, 3, 4)
    K: F8,  # (C, 3, 3)
    R: F8,  # (C, 3, 3) world to camera
    iterations: int,
    min_angle_deg: float,
    near_flag: int,
    out: TriArrays,  # (n,) rows, written
) -> None:  # pragma: no cover - compiled; equal to the NumPy reference in the tests
    """The method of the module docstring on each group of ``xy``, into ``out``'s rows:
    the linear point (:func:`_dlt`), ``iterations`` Gauss-Newton steps, the residuals
    (:func:`_residuals`) and the widest ray angle (:func:`_widest_angle_deg`)."""
    points, residual_px, per_camera_px = out.points_world, out.residual_px, out.per_camera_px
    residual_mm, n_cameras, ray_angle_deg = out.residual_mm, out.n_cameras, out.ray_angle_deg
    flags, valid = out.flags, out.valid
    n, C = xy.shape[0], xy.shape[1]
    nan = np.nan
    used = np.zeros(C, dtype=np.bool_)
    h = np.zeros((C, 3))
    d = np.zeros((C, 3))
    X = np.zeros(3)
    for g in range(n):
        m = 0
        for c in range(C):
            used[c] = np.isfinite(xy[g, c, 0]) and np.isfinite(xy[g, c, 1])
            if used[c]:
                m += 1
        n_cameras[g] = m
        for c in range(C):
            per_camera_px[g, c] = nan
        if m < 2:
            points[g, 0] = points[g, 1] = points[g, 2] = nan
            residual_px[g] = residual_mm[g] = ray_angle_deg[g] = nan
            flags[g] = 0
            valid[g] = False
            continue
        _dlt(xy, P, g, used, X)
        for _ in range(iterations):
            _gauss_newton_step(xy, P, g, used, X, h)
        finite = np.isfinite(X[0]) and np.isfinite(X[1]) and np.isfinite(X[2])
        in_front, err2_sum, dist2_sum = _residuals(xy, P, K, g, used, X, h, per_camera_px)
        angle = _widest_angle_deg(xy, K, R, g, used, d)
        ray_angle_deg[g] = angle
        flags[g] = near_flag if angle < min_angle_deg else 0
        ok_g = finite and in_front
        valid[g] = ok_g
        if ok_g:
            points[g, 0], points[g, 1], points[g, 2] = X[0], X[1], X[2]
            residual_px[g] = np.sqrt(err2_sum / m)
            residual_mm[g] = 1000.0 * np.sqrt(dist2_sum / m)
        else:
            points[g, 0] = points[g, 1] = points[g, 2] = nan
            residual_px[g] = residual_mm[g] = nan
            for c in range(C):
                per_camera_px[g, c] = nan


def _result(out: dict[str, NDArray[np.generic]]) -> Triangulation:
    for a in out.values():
        a.setflags(write=False)
    return Triangulation(**out)  # type: ignore[arg-type]


def triangulate(
    geometry: RigGeometry,
    xy_ideal_px: ArrayLike,
    *,
    iterations: int = 2,
    min_angle_deg: float = 1.0,
) -> Triangulation:
    """Triangulate groups of observations from any number of cameras.

    Parameters
    ----------
    geometry : RigGeometry
        The rig's cameras.
    xy_ideal_px : (G, C, 2) float
        Ideal (undistorted) pixels of each group in each camera, rig order;
        NaN where a camera has no observation. Groups may have different
        numbers of observations.
    iterations : int
        Gauss-Newton steps on the reprojection error after the linear solution
        (0: the DLT solution alone).
    min_angle_deg : float
        Groups whose largest ray angle is below this are flagged
        ``NEAR_BASELINE`` (still returned).

    Returns
    -------
    Triangulation
        One row per group. Groups with fewer than two observations, singular
        geometry (exactly parallel rays) or a point behind a used camera are
        ``valid == False``, with NaN positions; never an exception.

    Raises
    ------
    TriangulationError
        If ``xy_ideal_px`` is not ``(G, C, 2)`` for the rig's C cameras.

    Examples
    --------
    >>> from opticap.synth.rigs import ring_rig
    >>> rig = ring_rig(4, distortion=False)
    >>> geo = RigGeometry.from_rig(rig)
    >>> X = np.array([[0.1, -0.2, 1.0]])
    >>> xy, _ = geo.project(X)
    >>> tri = triangulate(geo, xy.transpose(1, 0, 2))
    >>> bool(np.allclose(tri.points_world, X)), int(tri.n_cameras[0]), bool(tri.valid[0])
    (True, 4, True)
    """
    return _solve(geometry, _check_xy(xy_ideal_px, geometry.n_cameras), iterations, min_angle_deg)


def triangulate_groups(
    geometry: RigGeometry,
    xy_ideal_px: F8,
    groups: I8,
    *,
    iterations: int = 2,
    min_angle_deg: float = 1.0,
) -> Triangulation:
    """:func:`triangulate` of groups given as rows of observations.

    ``xy_ideal_px`` (N, 2) holds every observation's ideal pixel; ``groups``
    (G, C) the row of each group's observation in each camera, -1 for none.
    The same result as :func:`triangulate` on the gathered (G, C, 2) pixels,
    without building them in Python: the matcher triangulates a frame's
    candidate groups this way several times a frame.
    """
    if groups.shape[1] != geometry.n_cameras:
        raise TriangulationError(
            f"groups: expected {geometry.n_cameras} columns for the rig's cameras, "
            f"got {groups.shape[1]}"
        )
    xy = _gather_xy(np.ascontiguousarray(xy_ideal_px, dtype=np.float64), groups)
    return _solve(geometry, xy, iterations, min_angle_deg)


def _solve(geometry: RigGeometry, xy: F8, iterations: int, min_angle_deg: float) -> Triangulation:
    """The compiled solver on (G, C, 2) ideal pixels, NaN where a camera has none."""
    if iterations < 0:
        raise TriangulationError(f"iterations: expected >= 0, got {iterations}")
    G, C = xy.shape[:2]
    out: dict[str, Any] = _empty(G, C)
    solve_kernel(
        np.ascontiguousarray(xy),
        geometry.P,
        geometry.K,
        geometry.R,
        int(iterations),
        float(min_angle_deg),
        int(PointFlag.NEAR_BASELINE),
        TriArrays(**out),
    )
    return _result(out)


@numba.njit(cache=True, nogil=True)
def _gather_xy(xy: F8, groups: I8) -> F8:  # pragma: no cover - compiled
    """(G, C, 2) pixels of ``groups``' rows of ``xy``; NaN where a group has none."""
    G, C = groups.shape
    out = np.full((G, C, 2), np.nan)
    for g in range(G):
        for c in range(C):
            r = groups[g, c]
            if r >= 0:
                out[g, c, 0] = xy[r, 0]
                out[g, c, 1] = xy[r, 1]
    return out


def triangulate_rig(rig: Rig, xy_ideal_px: ArrayLike, **kw: Any) -> Triangulation:
    """:func:`triangulate` with the geometry of a :class:`opticap.model.rig.Rig`."""
    return triangulate(RigGeometry.from_rig(rig), xy_ideal_px, **kw)


def triangulate_midpoint(
    geometry: RigGeometry,
    cam_a: int,
    cam_b: int,
    xy_a: ArrayLike,
    xy_b: ArrayLike,
    *,
    min_angle_deg: float = 1.0,
) -> Triangulation:
    """The seed's two-camera triangulation: the middle of the shortest segment between the rays.

    With unit ray directions ``d1``, ``d2`` from the centres ``c1``, ``c2``,
    the closest points are ``c1 + s d1`` and ``c2 + t d2`` with
    ``s d1 - t d2 + (c1 - c2)`` perpendicular to both rays (the seed's
    ``a d1 - b d2 = c (d1 x d2)``).

    Parameters
    ----------
    geometry : RigGeometry
    cam_a, cam_b : int
        Camera indices (rig order), different.
    xy_a, xy_b : (N, 2) float
        Ideal pixels in the two cameras; NaN gives an invalid row.
    min_angle_deg : float
        Rows whose ray angle is below this are flagged ``NEAR_BASELINE``;
        exactly parallel rays are invalid.

    Returns
    -------
    Triangulation
        ``per_camera_px`` has the rig's C columns, NaN except ``cam_a`` and
        ``cam_b``; ``residual_mm`` is the RMS distance of the two rays from
        the midpoint (half the segment).
    """
    C = geometry.n_cameras
    for name, cam in (("cam_a", cam_a), ("cam_b", cam_b)):
        if not 0 <= int(cam) < C:
            raise TriangulationError(f"{name}: expected a camera index 0..{C - 1}, got {cam}")
    if int(cam_a) == int(cam_b):
        raise TriangulationError(f"cam_a and cam_b are the same camera ({cam_a})")
    a = np.asarray(xy_a, dtype=np.float64)
    b = np.asarray(xy_b, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or b.shape != a.shape:
        raise TriangulationError(
            f"xy_a, xy_b: expected two (N, 2) arrays, got {a.shape} and {b.shape}"
        )
    N = len(a)
    out = _empty(N, C)
    d1 = geometry.rays(cam_a, a)
    d2 = geometry.rays(cam_b, b)
    c1 = geometry.centres[cam_a]
    c2 = geometry.centres[cam_b]
    w0 = c1 - c2
    with np.errstate(divide="ignore", invalid="ignore"):
        bb = np.sum(d1 * d2, axis=1)
        dd = d1 @ w0
        ee = d2 @ w0
        denom = 1.0 - bb * bb
        denom = np.where(denom > 1e-15, denom, np.nan)
        s = (bb * ee - dd) / denom
        t = (ee - bb * dd) / denom
        p = c1 + s[:, None] * d1
        q = c2 + t[:, None] * d2
        X = 0.5 * (p + q)
        half_mm = 500.0 * np.linalg.norm(p - q, axis=1)
        xy, depth = geometry.project(X)
        err_a = np.hypot(*(xy[cam_a] - a).T)
        err_b = np.hypot(*(xy[cam_b] - b).T)
        angle = np.degrees(np.arccos(np.clip(np.abs(bb), 0.0, 1.0)))
    finite = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    valid = finite & np.all(np.isfinite(X), axis=1) & (depth[cam_a] > 0) & (depth[cam_b] > 0)
    angle = np.where(finite, angle, np.nan)
    out["n_cameras"][:] = 2 * finite
    out["ray_angle_deg"][:] = angle
    with np.errstate(invalid="ignore"):
        out["flags"][:] = np.where(angle < min_angle_deg, int(PointFlag.NEAR_BASELINE), 0)
    out["valid"][:] = valid
    out["points_world"][:] = np.where(valid[:, None], X, np.nan)
    out["residual_mm"][:] = np.where(valid, half_mm, np.nan)
    out["residual_px"][:] = np.where(valid, np.sqrt(0.5 * (err_a**2 + err_b**2)), np.nan)
    out["per_camera_px"][:, cam_a] = np.where(valid, err_a, np.nan)
    out["per_camera_px"][:, cam_b] = np.where(valid, err_b, np.nan)
    return _result(out)
