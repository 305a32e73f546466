"""Small geometry shared by every stage: cross-product matrices, rotations, the lens polynomials.

One home for each: the camera model, the bundle adjustment, the rig's epipolar
geometry, the exports' axis changes and the labelling all call these, so that
a formula is written (and fixed) once. Rotations are ``R @ v`` on column
vectors; angles in radians.

Examples
--------
>>> import numpy as np
>>> bool(np.allclose(skew([1.0, 2.0, 3.0]) @ [4.0, 5.0, 6.0], np.cross([1, 2, 3], [4, 5, 6])))
True
>>> R = rotation_about(np.array([0.0, 0.0, 1.0]), np.pi / 2)
>>> np.round(R @ [1.0, 0.0, 0.0], 12).tolist()
[0.0, 1.0, 0.0]
>>> x, z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
>>> np.round(rotation_between(x, z) @ x, 12).tolist()
[0.0, 0.0, 1.0]
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8

__all__ = [
    "fisheye_theta_d",
    "look_at",
    "opencv_distort",
    "rotation_about",
    "rotation_between",
    "rotation_from_rodrigues",
    "skew",
]


def skew(v: ArrayLike) -> F8:
    """The (3, 3) cross-product matrix ``[v]x`` with ``[v]x @ w == cross(v, w)``."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_about(axis: ArrayLike, angle: float) -> F8:
    """The rotation by ``angle`` about the unit vector ``axis`` (Rodrigues' formula)."""
    k = skew(axis)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def rotation_from_rodrigues(rvec: ArrayLike) -> F8:
    """Rotation matrix of a Rodrigues (axis times angle, radians) vector, as ``cv2.Rodrigues``.

    Parameters
    ----------
    rvec : (3,) float
        Axis-angle vector.

    Returns
    -------
    (3, 3) float64 rotation matrix.
    """
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(r))
    if angle < 1e-300:
        return np.eye(3)
    return rotation_about(r / angle, angle)


def rotation_between(a: ArrayLike, b: ArrayLike) -> F8:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``.

    Opposite vectors: a half turn about an axis at right angles to ``a`` (x
    made perpendicular to ``a``, or y where ``a`` is nearly x).
    """
    a = np.asarray(a, dtype=np.float64).reshape(3)
    b = np.asarray(b, dtype=np.float64).reshape(3)
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        k = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        k = k - (k @ a) * a
        k /= np.linalg.norm(k)
        return np.asarray(2.0 * np.outer(k, k) - np.eye(3))
    K = skew(axis / s)
    return np.asarray(np.eye(3) + s * K + (1.0 - c) * (K @ K))


def opencv_distort(x: Any, y: Any, k1: Any, k2: Any, p1: Any, p2: Any, k3: Any) -> tuple[Any, Any]:
    """OpenCV's lens model: undistorted normalised ``(x, y)`` to distorted ``(xd, yd)``.

    ``xd = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)``, and
    likewise ``yd`` with ``p1`` and ``p2`` swapped. Elementwise: the
    coefficients may be scalars (one camera) or arrays (one per observation).
    """
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    return xd, yd


def fisheye_theta_d(theta: Any, k1: Any, k2: Any, k3: Any, k4: Any) -> Any:
    """OpenCV's fisheye model: the distorted angle
    ``theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`` of the ray's
    angle ``theta = atan(r)``; the distorted point is ``(x, y) theta_d / r``."""
    t2 = theta * theta
    return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> tuple[F8, F8]:
    """World-to-camera rotation and translation of a camera at ``eye`` looking at ``target``.

    The image's x axis is horizontal and its y axis points down (towards
    ``-up``), OpenCV's camera frame.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye
