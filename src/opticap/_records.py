"""Records the compiled stages take: a few named groups of arrays, not long argument lists.

Each is a :class:`typing.NamedTuple`, which numba passes into and out of compiled
functions as a typed struct (its fields read by name inside them). Building one
copies nothing: the fields are the arrays the caller already holds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["RigArrays"]

_F8 = NDArray[np.float64]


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
    """

    P: _F8
    K: _F8
    R: _F8
    centres: _F8
    focal: _F8
    ray_matrices: _F8
    pair_index: NDArray[np.int64]
    pair_F: _F8
