"""The true image centroid of a spherical marker, computed independently of the rasteriser.

A sphere seen by a pinhole camera has an elliptical outline: the section of the
cone of rays tangent to the sphere by the image plane. Through a distorting
lens the outline is the distorted image of that ellipse. The centroid of the
marker's image (a uniformly bright disc, as retroreflective markers look) is
the area centroid of the region inside that outline: here the outline is
sampled finely, distorted with the camera's model and integrated with the
shoelace formula. Without distortion it equals the conic's centre in closed
form (:func:`ellipse_centre_norm`), which the tests use as a check.
"""

from __future__ import annotations

import numpy as np

from opticap.model.arrays import F8
from opticap.model.camera import Camera

__all__ = ["ellipse_centre_norm", "outline_norm", "polygon_area_centroid", "sphere_image_centroid"]


def outline_norm(centres_cam: F8, radius_m: float, n: int = 1024) -> F8:
    """Outline of spheres in normalised image coordinates.

    Parameters
    ----------
    centres_cam : (M, 3) float64
        Sphere centres in the camera frame, metres, in front of the camera.
    radius_m : float
        Sphere radius, metres.
    n : int
        Outline samples.

    Returns
    -------
    (M, n, 2) float64 normalised coordinates, NaN for spheres that are not
    wholly in front of the camera.
    """
    c = np.asarray(centres_cam, dtype=np.float64).reshape(-1, 3)
    dist = np.linalg.norm(c, axis=1)
    c_hat = c / dist[:, None]
    sin_a = np.clip(radius_m / dist, 0.0, 1.0)
    cos_a = np.sqrt(1.0 - sin_a**2)
    # An orthonormal pair perpendicular to each centre direction.
    helper = np.where(np.abs(c_hat[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(c_hat, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(c_hat, e1)
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = np.cos(phi)[None, :, None] * e1[:, None, :] + np.sin(phi)[None, :, None] * e2[:, None, :]
    d = cos_a[:, None, None] * c_hat[:, None, :] + sin_a[:, None, None] * ring
    z = d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = d[..., :2] / np.where(z > 1e-9, z, np.nan)[..., None]
    bad = ~np.all(np.isfinite(xy), axis=(1, 2)) | (dist <= radius_m)
    xy[bad] = np.nan
    return xy


def polygon_area_centroid(polygons: F8) -> tuple[F8, F8]:
    """Signed area and area centroid of closed polygons (shoelace formula).

    Parameters
    ----------
    polygons : (M, n, 2) float64
        Vertices in order; the last connects back to the first.

    Returns
    -------
    area : (M,) float64 (positive for counter-clockwise in x-right, y-up axes)
    centroid : (M, 2) float64
    """
    p = np.asarray(polygons, dtype=np.float64)
    # Shift to a local origin for accuracy.
    origin = p.mean(axis=1, keepdims=True)
    q = p - origin
    x, y = q[..., 0], q[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = ((x + xn) * cross).sum(axis=1) / (6.0 * area)
        cy = ((y + yn) * cross).sum(axis=1) / (6.0 * area)
    return area, np.stack([cx, cy], axis=1) + origin[:, 0, :]


def sphere_image_centroid(
    camera: Camera, centres_world: F8, diameter_m: float, n: int = 1024
) -> tuple[F8, F8]:
    """True centroid and area of spherical markers' images, distorted pixels.

    Parameters
    ----------
    camera : Camera
    centres_world : (M, 3) float64, metres
    diameter_m : float
        Marker diameter, metres.
    n : int
        Outline samples (the error falls as 1/n^2; 1024 gives far below 1e-4 px).

    Returns
    -------
    xy_px : (M, 2) float64, NaN where the sphere is not wholly in front of the camera.
    area_px : (M,) float64, the image area in square pixels.
    """
    centres_cam = camera.world_to_cam(centres_world)
    outline = outline_norm(centres_cam, 0.5 * diameter_m, n)
    m = outline.shape[0]
    px = camera.distort(outline.reshape(-1, 2)).reshape(m, n, 2)
    area, centroid = polygon_area_centroid(px)
    return centroid, np.abs(area)


def ellipse_centre_norm(centres_cam: F8, radius_m: float) -> F8:
    """Centre of the outline ellipse of spheres in normalised coordinates (closed form).

    The outline is the conic ``x^T Q x = 0`` with ``Q = c c^T - (|c|^2 - r^2) I``
    for homogeneous image points ``x = (u, v, 1)``; its centre is
    ``-A^-1 b`` with ``A = Q[:2, :2]`` and ``b = Q[:2, 2]``.
    """
    c = np.asarray(centres_cam, dtype=np.float64).reshape(-1, 3)
    k = np.sum(c * c, axis=1) - radius_m**2
    Q = c[:, :, None] * c[:, None, :] - k[:, None, None] * np.eye(3)[None]
    A = Q[:, :2, :2]
    b = Q[:, :2, 2]
    return np.asarray(-np.linalg.solve(A, b[..., None])[..., 0])
