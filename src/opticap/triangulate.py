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

Speed: both sets of normal equations are linear in a few per-camera features
(``w, u, v, u^2 + v^2`` for the DLT), so they are one small matrix product over
all groups, and the 3 x 3 systems are solved in closed form; groups go through
in blocks of a few thousand so that the temporaries stay in cache. The camera
matrices must have no skew (as :class:`opticap.camera.Camera` guarantees).
``benchmarks/triangulate_peers.py`` measures it against aniposelib and OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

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

    @cached_property
    def prepared(self) -> _Prepared:
        """The solver's constants for this rig, computed once."""
        return _prepare(self)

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
    positive definite. Call inside ``np.errstate(divide="ignore", invalid="ignore")``.
    """
    a, b, c, d, e, f, g0, g1, g2 = N
    A11 = d * f
    A11 -= e * e
    A12 = c * e
    A12 -= b * f
    A13 = b * e
    A13 -= c * d
    A22 = a * f
    A22 -= c * c
    A23 = b * c
    A23 -= a * e
    A33 = a * d
    A33 -= b * b
    det = a * A11
    det += b * A12
    det += c * A13
    scale = a + d
    scale += f
    scale *= 1.0 / 3.0
    inv = 1.0 / det
    inv[~(det > _SINGULAR * scale * scale * scale)] = np.nan
    out = np.empty((3, len(a)))
    for row, (p, q, r) in enumerate(((A11, A12, A13), (A12, A22, A23), (A13, A23, A33))):
        x = out[row]
        np.multiply(p, g0, out=x)
        x += q * g1
        x += r * g2
        x *= inv
    return out


@dataclass(frozen=True)
class _Prepared:
    """Per-call constants of the solver, from the projection matrices."""

    P_rows: _F8  # (3C, 3) P[:, :, :3] stacked
    P_col: _F8  # (3C, 1) P[:, :, 3]
    Q: _F8  # (9, 4C): normal equations from features (w, u, v, u^2 + v^2) per camera
    G: _F8  # (3, 3C): gradient from features (ru / z, rv / z, (u ru + v rv) / z)
    ifx: _F8  # (C, 1) 1 / fx
    ify: _F8  # (C, 1) 1 / fy
    ncx: _F8  # (C, 1) -cx / fx
    ncy: _F8  # (C, 1) -cy / fy
    Rt: _F8  # (3, 3, C, 1): Rt[k, j, c] = R[c, j, k], world direction from camera axes
    pairs: tuple[tuple[int, NDArray[np.intp]], ...]  # (i, all j > i)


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
    fx, fy, cx, cy = g.K[:, 0, 0], g.K[:, 1, 1], g.K[:, 0, 2], g.K[:, 1, 2]
    return _Prepared(
        P_rows=np.ascontiguousarray(P[:, :, :3].reshape(3 * C, 3)),
        P_col=np.ascontiguousarray(P[:, :, 3].reshape(3 * C, 1)),
        Q=np.ascontiguousarray(Q),
        G=np.ascontiguousarray(G),
        ifx=(1.0 / fx)[:, None],
        ify=(1.0 / fy)[:, None],
        ncx=(-cx / fx)[:, None],
        ncy=(-cy / fy)[:, None],
        Rt=np.ascontiguousarray(g.R.transpose(2, 1, 0))[:, :, :, None],
        pairs=tuple((i, np.arange(i + 1, C)) for i in range(C - 1)),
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
    C = pre.ifx.shape[0]
    n = xy.shape[0]
    u = np.ascontiguousarray(xy[:, :, 0].T)  # (C, n)
    v = np.ascontiguousarray(xy[:, :, 1].T)
    used = np.isfinite(u)
    used &= np.isfinite(v)
    unused = ~used
    n_cam = used.sum(axis=0)
    w = used.astype(np.float64)
    np.copyto(u, 0.0, where=unused)
    np.copyto(v, 0.0, where=unused)

    F = np.empty((7 * C, n))
    N = np.empty((9, n))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Linear (DLT) from the normal equations, one GEMM over per-camera features.
        F[:C] = w
        F[C : 2 * C] = u
        F[2 * C : 3 * C] = v
        s = F[3 * C : 4 * C]
        np.multiply(u, u, out=s)
        s += v * v
        np.matmul(pre.Q, F[: 4 * C], out=N)
        X = _solve_sym3(N)
        X *= -1.0

        # Gauss-Newton on the reprojection error in ideal pixels.
        for _ in range(iterations):
            h = (pre.P_rows @ X + pre.P_col).reshape(C, 3, n)
            iz = np.divide(w, h[:, 2])
            uh = h[:, 0] * iz  # zero for unused cameras, as are u, v
            vh = h[:, 1] * iz
            a = F[:C]
            np.multiply(iz, iz, out=a)
            np.multiply(a, uh, out=F[C : 2 * C])
            np.multiply(a, vh, out=F[2 * C : 3 * C])
            s = F[3 * C : 4 * C]
            np.multiply(uh, uh, out=s)
            s += vh * vh
            s *= a
            ru = F[4 * C : 5 * C]
            rv = F[5 * C : 6 * C]
            np.subtract(uh, u, out=ru)
            np.subtract(vh, v, out=rv)
            t = F[6 * C :]
            np.multiply(uh, ru, out=t)
            t += vh * rv
            ru *= iz
            rv *= iz
            t *= iz
            np.matmul(pre.Q[:6], F[: 4 * C], out=N[:6])
            np.matmul(pre.G, F[4 * C :], out=N[6:])
            step = _solve_sym3(N)
            np.copyto(step, 0.0, where=np.isnan(step))
            X -= step

        # Reprojection residuals and depth.
        h = (pre.P_rows @ X + pre.P_col).reshape(C, 3, n)
        z = h[:, 2]
        rz = 1.0 / z
        du = h[:, 0] * rz
        du -= u
        dv = h[:, 1] * rz
        dv -= v
        err2 = du * du
        err2 += dv * dv
        err2 *= w
        in_front = ~np.any((z <= 0) & used, axis=0)
        inv_n = 1.0 / np.maximum(n_cam, 1)
        res_px = np.sqrt(err2.sum(axis=0) * inv_n)

        # Distance of each used ray from the point: with m = (xn, yn, 1) the
        # observed direction and Y = z (xn + dxn, yn + dyn, 1) the point, both
        # in the camera frame, |Y x m| / |m|.
        xn = u * pre.ifx
        xn += pre.ncx
        yn = v * pre.ify
        yn += pre.ncy
        du *= pre.ifx  # dxn
        dv *= pre.ify  # dyn
        im2 = xn * xn
        im2 += yn * yn
        im2 += 1.0
        np.divide(w, im2, out=im2)  # w / |m|^2
        cross = du * yn
        cross -= dv * xn
        dist2 = du * du
        dist2 += dv * dv
        dist2 += cross * cross
        dist2 *= z * z
        dist2 *= im2
        res_mm = 1000.0 * np.sqrt(dist2.sum(axis=0) * inv_n)

        # Largest angle between the lines of two used rays: the largest
        # |d_i x d_j|^2 = w_i w_j - (d_i . d_j)^2 of unit directions (zero if unused).
        inv_m = np.sqrt(im2)
        xn *= inv_m
        yn *= inv_m
        Rt = pre.Rt
        d = [Rt[k, 0] * xn + Rt[k, 1] * yn + Rt[k, 2] * inv_m for k in range(3)]  # (C, n)
        best = np.zeros(n)
        for i, js in pre.pairs:
            dot = d[0][js] * d[0][i]
            dot += d[1][js] * d[1][i]
            dot += d[2][js] * d[2][i]
            dot *= dot
            np.subtract(w[js] * w[i], dot, out=dot)
            np.maximum(best, dot.max(axis=0), out=best)
        angle = np.degrees(np.arcsin(np.sqrt(np.minimum(best, 1.0))))

    enough = n_cam >= 2
    angle[~enough] = np.nan
    valid = enough & in_front
    valid &= np.isfinite(X).all(axis=0)
    invalid = ~valid
    out["n_cameras"][sl] = n_cam
    out["ray_angle_deg"][sl] = angle
    with np.errstate(invalid="ignore"):
        out["flags"][sl] = (angle < min_angle_deg) * np.uint8(PointFlag.NEAR_BASELINE)
    out["valid"][sl] = valid
    X[:, invalid] = np.nan
    res_px[invalid] = np.nan
    res_mm[invalid] = np.nan
    out["points_world"][sl] = X.T
    out["residual_px"][sl] = res_px
    out["residual_mm"][sl] = res_mm
    err = np.sqrt(err2)
    unused |= invalid
    err[unused] = np.nan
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
    pre = geometry.prepared
    for start in range(0, G, _CHUNK):
        sl = slice(start, min(G, start + _CHUNK))
        _solve_chunk(pre, xy[sl], int(iterations), float(min_angle_deg), out, sl)
    return _result(out)


def triangulate_rig(rig: Rig, xy_ideal_px: ArrayLike, **kw: Any) -> Triangulation:
    """:func:`triangulate` with the geometry of a :class:`opticap.rig.Rig`."""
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
