"""The best rigid motion (Kabsch, no scale) of found onto true positions; errors after it."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from opticap.evaluate.records import RigidAlignment
from opticap.model.arrays import F8

__all__ = ["errors_after", "rigid_align"]


def rigid_align(found_world: ArrayLike, truth_world: ArrayLike) -> RigidAlignment:
    """Kabsch: the rotation and translation (no scale) that best map found onto truth.

    Parameters
    ----------
    found_world, truth_world : (N, 3) float, metres
        Matched pairs.

    Returns
    -------
    RigidAlignment
        With the rotation angle in degrees and the translation in mm.
    """
    src = np.asarray(found_world, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(truth_world, dtype=np.float64).reshape(-1, 3)
    if src.shape != dst.shape:
        raise ValueError(f"found_world {src.shape} and truth_world {dst.shape} differ in shape")
    n = len(src)
    R = np.eye(3)
    if n == 0:
        t = np.zeros(3)
        ok = False
    else:
        cs, cd = src.mean(axis=0), dst.mean(axis=0)
        H = (src - cs).T @ (dst - cd)
        U, S, Vt = np.linalg.svd(H)
        ok = n >= 3 and S[0] > 0 and S[1] > 1e-9 * S[0]
        if ok:
            d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
            R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
        t = cd - R @ cs
    # Rotation angle from sin and cos together: accurate for small and large angles.
    sin = 0.5 * math.hypot(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    cos = 0.5 * (np.trace(R) - 1.0)
    angle = math.degrees(math.atan2(sin, cos))
    return RigidAlignment(
        R_truth_from_found=tuple(tuple(float(v) for v in row) for row in R),
        t_truth_from_found_mm=tuple(float(v) for v in t * 1000.0),
        angle_deg=angle,
        translation_mm=float(np.linalg.norm(t) * 1000.0),
        n_pairs=n,
        ok=bool(ok),
    )


def errors_after(alignment: RigidAlignment, found: F8, true: F8) -> F8:
    """Distances, mm, of ``(N, 3)`` found positions moved by ``alignment`` from their true ones."""
    if not len(found):
        return np.zeros(0)
    return np.asarray(np.linalg.norm(alignment.apply(found) - true, axis=1) * 1000.0)
