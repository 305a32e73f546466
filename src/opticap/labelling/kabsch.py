"""The one Kabsch / Umeyama fit: similarity (or rigid) transforms from a shape onto points.

:func:`kabsch` is vectorised over frames, weighted, NaN-aware, and returns
proper rotations only (a mirrored fit is never returned). Rigid-body poses and
fills (:mod:`opticap.labelling.rigid`), the segment shapes of the labelling and
the synthetic motion's rigid segments all fit through it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8

__all__ = ["kabsch"]


def kabsch(
    shape_local: ArrayLike,
    points: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    scale: bool = False,
) -> tuple[F8, F8, F8]:
    """Least-squares similarity (or rigid) transforms from a shape onto points, per frame.

    Minimises ``sum_k w_k |s R @ shape_k + t - points_k|^2`` in every frame
    (Kabsch; with ``scale`` Umeyama 1991), over proper rotations only
    (``det R = +1``; a mirrored fit is never returned).

    Parameters
    ----------
    shape_local : (K, 3) float
        The shape in its own frame.
    points : (F, K, 3) or (K, 3) float
        The measured points, same units; NaN allowed (such a point is unused).
    weights : (F, K) or (K,) float >= 0, optional
        Per point; default 1 for every finite point. A point counts as usable
        where its weight is > 0 and it is finite.
    scale : bool
        Fit a scale ``s`` too (Umeyama); default False, ``s = 1``.

    Returns
    -------
    R : (F, 3, 3) float64
        ``R_world_from_shape``; NaN in frames with fewer than 3 usable points.
    t : (F, 3) float64
        ``t_world_from_shape``; NaN likewise.
    s : (F,) float64
        Scale (1 without ``scale``); NaN likewise.
        With (K, 3) points, the frame axis is dropped: (3, 3), (3,), ().

    Notes
    -----
    Three collinear points leave the rotation about their line undetermined;
    no check is made.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> shape = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> R = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    >>> r, t, s = kabsch(shape, 2.0 * shape @ R.T + [1, 2, 3], scale=True)
    >>> bool(np.allclose(r, R)), np.round(t, 6).tolist(), round(float(s), 6)
    (True, [1.0, 2.0, 3.0], 2.0)
    """
    shape = np.asarray(shape_local, dtype=np.float64)
    if shape.ndim != 2 or shape.shape[1] != 3:
        raise ValueError(f"shape_local: expected shape (K, 3), got {shape.shape}")
    k = shape.shape[0]
    pts = np.asarray(points, dtype=np.float64)
    single = pts.ndim == 2
    if single:
        pts = pts[None]
    if pts.ndim != 3 or pts.shape[1:] != (k, 3):
        raise ValueError(f"points: expected shape (F, {k}, 3) or ({k}, 3), got {pts.shape}")
    f = pts.shape[0]
    if weights is None:
        w = np.ones((f, k))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape == (k,):
            w = np.broadcast_to(w, (f, k))
        if w.shape != (f, k):
            raise ValueError(f"weights: expected shape ({f}, {k}) or ({k},), got {w.shape}")
        if np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError("weights: expected finite values >= 0")
    usable = (
        (w > 0) & np.isfinite(pts).all(axis=-1) & np.asarray(np.isfinite(shape).all(axis=-1))[None]
    )
    w = np.where(usable, w, 0.0)
    x = np.where(usable[..., None], pts, 0.0)
    r = np.where(np.isfinite(shape), shape, 0.0)
    posed = np.count_nonzero(usable, axis=1) >= 3
    total = np.where(posed, w.sum(axis=1), 1.0)[:, None]  # (F, 1)
    c_x = np.einsum("fk,fki->fi", w, x) / total
    c_r = np.einsum("fk,ki->fi", w, r) / total
    r0 = r[None] - c_r[:, None]  # (F, K, 3)
    x0 = x - c_x[:, None]
    h = np.einsum("fk,fki,fkj->fij", w, r0, x0)  # cross-covariance, shape to points
    u, sv, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("fji,fkj->fik", vt, u)))
    d[d == 0] = 1.0
    correction = np.ones((f, 3))
    correction[:, 2] = d
    rotation = np.einsum("fji,fj,fkj->fik", vt, correction, u)
    if scale:
        var = np.einsum("fk,fki,fki->f", w, r0, r0)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.sum(sv * correction, axis=1) / var
    else:
        s = np.ones(f)
    translation = c_x - s[:, None] * np.einsum("fij,fj->fi", rotation, c_r)
    rotation[~posed] = np.nan
    translation[~posed] = np.nan
    s = np.where(posed, s, np.nan)
    if single:
        return rotation[0], translation[0], s[0]
    return rotation, translation, s
