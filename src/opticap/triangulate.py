"""Triangulation of 3D points from any number of cameras, vectorised over points.

Input is in *ideal* pixels (undistorted, see :mod:`opticap.camera`), one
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
:attr:`opticap.points.PointFlag.NEAR_BASELINE`: its depth is poorly determined.

A group is *valid* when it has at least two finite observations, its solution
is finite and it lies in front of every camera used. Nothing here raises for
bad geometry or missing data, and nothing warns; only input of the wrong shape
raises :class:`TriangulationError`.

:func:`triangulate_midpoint` is the seed system's two-camera method: the middle
of the shortest segment between the two rays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import OpticapError
from opticap.points import PointFlag

if TYPE_CHECKING:
    from opticap.rig import Rig

__all__ = [
    "RigGeometry",
    "Triangulation",
    "TriangulationError",
    "triangulate",
    "triangulate_midpoint",
    "triangulate_rig",
]

#: Groups solved at once; small enough that the temporaries stay in cache.
_CHUNK = 4096

#: A 3 x 3 normal matrix with ``det < _SINGULAR * (trace / 3) ** 3`` is singular
#: (rays exactly parallel): its solution is NaN.
_SINGULAR = 1e-13

_F8 = NDArray[np.float64]


class TriangulationError(OpticapError, ValueError):
    """Input of the wrong shape for triangulation."""


def _readonly(a: ArrayLike) -> _F8:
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
    P: _F8
    K: _F8
    K_inv: _F8
    R: _F8
    t: _F8
    centres: _F8

    @classmethod
    def from_rig(cls, rig: Rig) -> RigGeometry:
        """The geometry of a :class:`opticap.rig.Rig` (lens distortion is not used)."""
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

    def rays(self, cam: int | ArrayLike, xy_ideal_px: ArrayLike) -> _F8:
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
        xy = np.asarray(xy_ideal_px, dtype=np.float64).reshape(-1, 2)
        c = np.broadcast_to(np.asarray(cam, dtype=np.intp), (len(xy),))
        M = np.einsum("cji,cjk->cik", self.R, self.K_inv)[c]  # (N, 3, 3) R^T K^-1
        d = M[:, :, 0] * xy[:, 0:1] + M[:, :, 1] * xy[:, 1:2] + M[:, :, 2]
        with np.errstate(invalid="ignore"):
            return np.asarray(d / np.linalg.norm(d, axis=1, keepdims=True))

    def project(self, points_world: ArrayLike) -> tuple[_F8, _F8]:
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
        X = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        h = np.einsum("cij,nj->cni", self.P[:, :, :3], X) + self.P[:, None, :, 3]
        z = h[:, :, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = h[:, :, :2] / np.where(z > 0, z, np.nan)[:, :, None]
        return xy, np.asarray(z)


@dataclass(frozen=True, eq=False)
class Triangulation:
    """Triangulated groups, one row per group.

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
        :class:`opticap.points.PointFlag` bits: ``NEAR_BASELINE`` where
        ``ray_angle_deg < min_angle_deg``.
    valid : (G,) bool
        At least two finite observations, finite solution, in front of every
        used camera.
    """

    points_world: _F8
    residual_px: _F8
    per_camera_px: _F8
    residual_mm: _F8
    n_cameras: NDArray[np.int16]
    ray_angle_deg: _F8
    flags: NDArray[np.uint8]
    valid: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.points_world)

    @property
    def used(self) -> NDArray[np.bool_]:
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


def _check_xy(xy_ideal_px: ArrayLike, n_cameras: int) -> _F8:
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


# ---------------------------------------------------------------------- batched 3 x 3 algebra
#: Entries of a symmetric 4 x 4 normal matrix that the solver needs: the upper
#: triangle of the 3 x 3 block, then the right-hand side column.
_II = np.array([0, 0, 0, 1, 1, 2, 0, 1, 2])
_JJ = np.array([0, 1, 2, 1, 2, 2, 3, 3, 3])


def _solve_sym3(N: _F8) -> _F8:
    """Solve ``H x = g`` for ``N = (H00, H01, H02, H11, H12, H22, g0, g1, g2)``, each ``(n,)``.

    Closed-form (adjugate), ``(3, n)``; NaN where ``H`` is singular or not
    positive definite.
    """
    a, b, c, d, e, f, g0, g1, g2 = N
    A11 = d * f - e * e
    A12 = c * e - b * f
    A13 = b * e - c * d
    A22 = a * f - c * c
    A23 = b * c - a * e
    A33 = a * d - b * b
    det = a * A11 + b * A12 + c * A13
    scale = (a + d + f) * (1.0 / 3.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.where(det > _SINGULAR * scale * scale * scale, 1.0 / det, np.nan)
        out = np.empty((3, len(a)))
        out[0] = (A11 * g0 + A12 * g1 + A13 * g2) * inv
        out[1] = (A12 * g0 + A22 * g1 + A23 * g2) * inv
        out[2] = (A13 * g0 + A23 * g1 + A33 * g2) * inv
    return out


@dataclass(frozen=True)
class _Prepared:
    """Per-call constants of the solver, from the projection matrices."""

    P_rows: _F8  # (3C, 3) P[:, :, :3] stacked
    P_col: _F8  # (3C, 1) P[:, :, 3]
    Q: _F8  # (9, 4C): normal equations from features (w, u, v, u^2 + v^2) per camera
    G: _F8  # (3, 3C): gradient from features (ru / z, rv / z, (u ru + v rv) / z)
    intr: _F8  # (4, C, 1): fx, fy, cx, cy
    R: _F8  # (C, 3, 3)


def _prepare(g: RigGeometry) -> _Prepared:
    P = g.P
    C = P.shape[0]
    P0, P1, P2 = P[:, 0], P[:, 1], P[:, 2]  # (C, 4)

    def outer(a: _F8, b: _F8) -> _F8:
        return np.asarray(np.einsum("ci,cj->cij", a, b))

    # Rows of the DLT are u P_3 - P_1 and v P_3 - P_2 (weight w), so the sum of
    # their outer products is w Q0 + u Qu + v Qv + (u^2 + v^2) Qs per camera.
    blocks = [
        outer(P0, P0) + outer(P1, P1),
        -(outer(P2, P0) + outer(P0, P2)),
        -(outer(P2, P1) + outer(P1, P2)),
        outer(P2, P2),
    ]
    Q = np.concatenate([blk[:, _II, _JJ].T for blk in blocks], axis=1)  # (9, 4C)
    G = np.concatenate([P0[:, :3].T, P1[:, :3].T, -P2[:, :3].T], axis=1)  # (3, 3C)
    intr = np.stack([g.K[:, 0, 0], g.K[:, 1, 1], g.K[:, 0, 2], g.K[:, 1, 2]])[:, :, None]
    return _Prepared(
        P_rows=np.ascontiguousarray(P[:, :, :3].reshape(3 * C, 3)),
        P_col=np.ascontiguousarray(P[:, :, 3].reshape(3 * C, 1)),
        Q=np.ascontiguousarray(Q),
        G=np.ascontiguousarray(G),
        intr=intr,
        R=g.R,
    )


# ---------------------------------------------------------------------- the solver
def _solve_chunk(
    pre: _Prepared,
    xy: _F8,
    iterations: int,
    min_angle_deg: float,
    out: dict[str, NDArray[np.generic]],
    sl: slice,
) -> None:
    C = pre.R.shape[0]
    n = xy.shape[0]
    u = np.ascontiguousarray(xy[:, :, 0].T)  # (C, n)
    v = np.ascontiguousarray(xy[:, :, 1].T)
    used = np.isfinite(u)
    used &= np.isfinite(v)
    n_cam = used.sum(axis=0)
    w = used.astype(np.float64)
    u[~used] = 0.0
    v[~used] = 0.0

    F = np.empty((7 * C, n))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Linear (DLT) from the normal equations, one GEMM over per-camera features.
        F[:C] = w
        F[C : 2 * C] = u
        F[2 * C : 3 * C] = v
        np.multiply(u, u, out=F[3 * C : 4 * C])
        F[3 * C : 4 * C] += v * v
        X = -_solve_sym3(pre.Q @ F[: 4 * C])

        # Gauss-Newton on the reprojection error in ideal pixels.
        for _ in range(iterations):
            h = (pre.P_rows @ X + pre.P_col).reshape(C, 3, n)
            rz = 1.0 / h[:, 2]
            uh = h[:, 0] * rz
            vh = h[:, 1] * rz
            iz = w * rz
            a = F[:C]
            np.multiply(iz, iz, out=a)
            np.multiply(a, uh, out=F[C : 2 * C])
            np.multiply(a, vh, out=F[2 * C : 3 * C])
            np.multiply(uh * uh + vh * vh, a, out=F[3 * C : 4 * C])
            ru = F[4 * C : 5 * C]
            rv = F[5 * C : 6 * C]
            np.subtract(uh, u, out=ru)
            ru *= iz
            np.subtract(vh, v, out=rv)
            rv *= iz
            np.multiply(uh, ru, out=F[6 * C :])
            F[6 * C :] += vh * rv
            N = np.empty((9, n))
            np.matmul(pre.Q[:6], F[: 4 * C], out=N[:6])
            np.matmul(pre.G, F[4 * C :], out=N[6:])
            step = _solve_sym3(N)
            X -= np.where(np.isfinite(step), step, 0.0)

        # Reprojection residuals and depth.
        h = (pre.P_rows @ X + pre.P_col).reshape(C, 3, n)
        z = h[:, 2]
        rz = 1.0 / z
        du = h[:, 0] * rz - u
        dv = h[:, 1] * rz - v
        err2 = du * du + dv * dv
        err2[~used] = 0.0
        in_front = np.all((z > 0) | ~used, axis=0)
        n_safe = np.maximum(n_cam, 1)
        res_px = np.sqrt(err2.sum(axis=0) / n_safe)

        # Distance of each used ray from the point: with m = (xn, yn, 1) the
        # observed direction and Y = z (xn + dxn, yn + dyn, 1) the point, both
        # in the camera frame, |Y x m| / |m|.
        fx, fy, cx, cy = pre.intr
        xn = (u - cx) / fx
        yn = (v - cy) / fy
        dxn = du / fx
        dyn = dv / fy
        m2 = 1.0 + xn * xn + yn * yn
        cross = dxn * yn - dyn * xn
        dist2 = (dxn * dxn + dyn * dyn + cross * cross) * (z * z) / m2
        dist2[~used] = 0.0
        res_mm = 1000.0 * np.sqrt(dist2.sum(axis=0) / n_safe)

        # Largest angle between the lines of two used rays.
        if C > 1:
            inv_m = 1.0 / np.sqrt(m2)
            xn *= inv_m
            yn *= inv_m
            R = pre.R  # world direction d = R^T m / |m|
            d = R[:, 0, :].T[:, :, None] * xn + R[:, 1, :].T[:, :, None] * yn
            d += R[:, 2, :].T[:, :, None] * inv_m  # (3, C, n)
            ia, ib = np.triu_indices(C, 1)
            cos = d[0, ia] * d[0, ib]
            cos += d[1, ia] * d[1, ib]
            cos += d[2, ia] * d[2, ib]
            np.abs(cos, out=cos)
            cos[~(used[ia] & used[ib])] = 1.0
            min_cos = cos.min(axis=0)
            angle = np.degrees(np.arccos(np.minimum(min_cos, 1.0)))
        else:
            angle = np.zeros(n)

    enough = n_cam >= 2
    angle[~enough] = np.nan
    valid = enough & np.isfinite(X).all(axis=0) & in_front
    out["n_cameras"][sl] = n_cam
    out["ray_angle_deg"][sl] = angle
    with np.errstate(invalid="ignore"):
        out["flags"][sl] = (angle < min_angle_deg) * np.uint8(PointFlag.NEAR_BASELINE)
    out["valid"][sl] = valid
    invalid = ~valid
    X[:, invalid] = np.nan
    res_px[invalid] = np.nan
    res_mm[invalid] = np.nan
    out["points_world"][sl] = X.T
    out["residual_px"][sl] = res_px
    out["residual_mm"][sl] = res_mm
    err = np.sqrt(err2)
    err[~used | invalid] = np.nan
    out["per_camera_px"][sl] = err.T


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
    xy = _check_xy(xy_ideal_px, geometry.n_cameras)
    if iterations < 0:
        raise TriangulationError(f"iterations: expected >= 0, got {iterations}")
    G, C = xy.shape[:2]
    out = _empty(G, C)
    pre = _prepare(geometry)
    for start in range(0, G, _CHUNK):
        sl = slice(start, min(G, start + _CHUNK))
        _solve_chunk(pre, xy[sl], int(iterations), float(min_angle_deg), out, sl)
    return _result(out)


def triangulate_rig(rig: Rig, xy_ideal_px: ArrayLike, **kw: float) -> Triangulation:
    """:func:`triangulate` with the geometry of a :class:`opticap.rig.Rig`."""
    return triangulate(RigGeometry.from_rig(rig), xy_ideal_px, **kw)  # type: ignore[arg-type]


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
