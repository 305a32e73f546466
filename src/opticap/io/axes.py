"""The axes of exported files: turning opticap's world so that its up is a file's up.

opticap's own worlds are z up (a floor calibration); a rig taken over from
another system may say otherwise in ``rig.world.up``. Files for other tools
ask for an up axis: C3D viewers (Mokka, Vicon Nexus, Visual3D) expect z up,
OpenSim's TRC y up. :func:`rotation_to_up` is the smallest rotation that takes
the world's up to the file's, so a z-up world written y up becomes
``(x, z, -y)``: x kept, right-handed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from opticap.errors import OpticapError
from opticap.model.arrays import F8
from opticap.model.geometry import rotation_between

__all__ = ["UP_AXES", "UP_DIRECTIONS", "rotation_to_up"]

#: The up axes a file may be written with.
UP_AXES: dict[str, tuple[float, float, float]] = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
}


#: Up directions a user may name for a world (``--up``, ``[take] up``), signed.
UP_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    **UP_AXES,
    "-x": (-1.0, 0.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "-z": (0.0, 0.0, -1.0),
}


def rotation_to_up(world_up: ArrayLike, up: str) -> F8:
    """The rotation ``R`` (3, 3) with ``R @ world_up`` along the axis ``up``.

    Parameters
    ----------
    world_up : (3,) float
        Up in world coordinates (``Rig.world.up``; ``(0, 0, 1)`` for z up).
    up : {"x", "y", "z"}
        The file's up axis.

    Returns
    -------
    (3, 3) float64
        The smallest rotation doing it; the identity when they already agree,
        a half turn about x (y and z negated) when they are opposite.

    Raises
    ------
    OpticapError
        For an unknown axis name or a zero ``world_up``.
    """
    if up not in UP_AXES:
        raise OpticapError(f"up axis {up!r} is not one of {sorted(UP_AXES)}")
    a = np.asarray(world_up, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(a))
    if not np.isfinite(norm) or norm == 0.0:
        raise OpticapError(f"world up {a.tolist()} is not a direction")
    a = a / norm
    return rotation_between(a, np.asarray(UP_AXES[up], dtype=np.float64))
