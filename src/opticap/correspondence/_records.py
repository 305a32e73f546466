"""Records the compiled stages take: a few named groups of arrays, not long argument lists.

Each is a :class:`typing.NamedTuple`, which numba passes into and out of compiled
functions as a typed struct (its fields read by name inside them). Building one
copies nothing: the fields are the arrays the caller already holds.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from numpy.typing import NDArray

from opticap.model.arrays import B1, F8, I2, I8, U1

__all__ = ["BlobTable", "FrameBlobs", "RigArrays", "TriArrays"]


class RigArrays(NamedTuple):
    """A rig as the compiled stages take it: cameras in rig order.

    Fields
    ------
    P : (C, 3, 4) float64
        ``K [R | t]``: world points (metres) to homogeneous ideal pixels.
    K : (C, 3, 3) float64
        Camera matrices.
    R : (C, 3, 3) float64
        Rotations world to camera.
    centres : (C, 3) float64
        Camera centres, world frame, metres.
    focal : (C,) float64
        Focal lengths ``K[0, 0]``, px.
    ray_matrices : (C, 3, 3) float64
        ``R^T K^-1``: an ideal pixel (x, y, 1) to a world direction.
    pair_index : (Q, 2) int64
        The camera pairs ``(a, b)``, ``a < b``, in order.
    pair_F : (Q, 3, 3) float64
        Each pair's fundamental matrix, ideal px of ``a`` to lines of ``b``.
    sizes : (C, 2) float64
        Image width and height, px.
    """

    P: F8
    K: F8
    R: F8
    centres: F8
    focal: F8
    ray_matrices: F8
    pair_index: I8
    pair_F: F8
    sizes: F8


class TriArrays(NamedTuple):
    """A triangulation, one row per group: the compiled stages write it in place, and
    :class:`opticap.correspondence.triangulate.Triangulation` (which documents the
    fields) is the same record as the library returns it.
    """

    points_world: F8
    residual_px: F8
    per_camera_px: F8
    residual_mm: F8
    n_cameras: I2
    ray_angle_deg: F8
    flags: U1
    valid: B1


class FrameBlobs(NamedTuple):
    """One frame's usable blobs (finite ideal px), local indices 0..N-1 sorted by
    camera (:func:`opticap.correspondence._match_kernels.frame_blobs`).

    Fields
    ------
    rows : (N,) int64
        Rows of the caller's blob table.
    camera : (N,) int64
        Camera, rig order.
    xy : (N, 2) float64
        Ideal px.
    rays : (N, 3) float64
        Unit world directions.
    capacity : (N,) int64
        Markers the blob may explain.
    merged_like : (N,) bool
        May hold more than one marker.
    area : (N,) float64
        px^2, NaN where unknown.
    starts : (C + 1,) int64
        Camera ``c``'s blobs are ``starts[c]:starts[c + 1]``.
    given : (N0,) int64
        Every row given, usable or not.
    """

    rows: I8
    camera: I8
    xy: F8
    rays: F8
    capacity: I8
    merged_like: B1
    area: F8
    starts: I8
    given: I8


class BlobTable(NamedTuple):
    """The columns of a :class:`opticap.model.blobs.Blobs` table that the matcher reads
    (:func:`opticap.correspondence._match_kernels.frame_blobs`), in the table's dtypes.

    Fields
    ------
    camera : (N,) int
        The table's camera codes.
    rig_index : (n_codes,) int64
        Each code's camera in rig order.
    xu, yu : (N,) float64
        Ideal (undistorted) px.
    marker_count, flags : (N,) int
        The detector's marker count and :class:`opticap.model.blobs.BlobFlag` bits.
    area : (N,) float
        px^2.
    """

    camera: NDArray[Any]
    rig_index: I8
    xu: F8
    yu: F8
    marker_count: NDArray[Any]
    flags: NDArray[Any]
    area: NDArray[Any]
