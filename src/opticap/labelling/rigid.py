"""Rigid bodies: batched Kabsch fits, 6-DoF poses and rigid-body gap filling.

A :class:`RigidBody` is a named set of markers with a fixed shape in its own
frame (metres). Its pose in a frame is the rigid transform that maps the shape
onto the measured markers::

    x_world = R_world_from_body @ x_body + t_world_from_body

so ``t_world_from_body`` is where the body frame's origin is (the centroid of
the learned shape, unless a shape is given with another origin).

- :func:`kabsch` fits ``R`` (proper, det +1), ``t`` and optionally a scale
  (Umeyama) per frame, vectorised over frames (its home is
  :mod:`opticap.labelling.kabsch`; importable from here).
- :meth:`RigidBody.from_trajectories` learns a shape from the samples where at
  least three of its markers are MEASURED (pose, bring into the body frame,
  average; as :func:`opticap.synth.motion.rigidify`).
- :func:`rigid_poses` poses a body in every frame (:class:`RigidPoses`).
- :func:`fill_rigid` puts a segment's missing markers where the segment's pose,
  fitted to its other markers, says (status FILLED_RIGID); run it before
  :func:`opticap.tracking.gapfill.fill_gaps`, which leaves FILLED_RIGID samples alone
  and uses them as anchors.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from opticap.errors import OpticapError
from opticap.fileio import csv_text, format_floats, write_text
from opticap.labelling.kabsch import kabsch
from opticap.model.arrays import B1, F8, I8, IP, U1
from opticap.model.trajectories import Status, Trajectories

__all__ = [
    "PoseWeighting",
    "RigidBody",
    "RigidBodyError",
    "RigidPoses",
    "fill_rigid",
    "kabsch",
    "rigid_poses",
]

logger = logging.getLogger(__name__)


#: How :func:`rigid_poses` weights a frame's markers: all alike, or by their
#: triangulation residual (``Trajectories.residual_px``).
PoseWeighting = Literal["equal", "residual"]

#: Residual weighting: a marker's weight is ``1 / (floor**2 + residual_px**2)``.
_RESIDUAL_FLOOR_PX = 0.1

#: Shape refinements (pose every frame, average in the body frame) of
#: :meth:`RigidBody.from_trajectories` after the shape covers all its markers.
_SHAPE_ITERATIONS = 3


class RigidBodyError(OpticapError, ValueError):
    """A rigid body that cannot be built or used with the given trajectories."""


# --------------------------------------------------------------------------- bodies and poses


def _frame_rows(traj: Trajectories, frames: Iterable[int] | None) -> B1:
    """(F,) bool of the rows of ``frames`` (take frame numbers); all rows for None."""
    rows = np.ones(traj.n_frames, dtype=bool)
    if frames is None:
        return rows
    wanted = np.asarray(list(frames), dtype=np.int64) - traj.first_frame
    rows[:] = False
    rows[wanted[(wanted >= 0) & (wanted < traj.n_frames)]] = True
    return rows


@dataclass(frozen=True, eq=False)
class RigidBody:
    """A named set of markers with a fixed shape.

    Attributes
    ----------
    name : str
    markers : tuple of str, length K
        Marker ids (as in the trajectories), unique.
    shape_m : (K, 3) float64, metres, body frame
        Each marker's position in the body frame (read-only); the learned
        shape has its centroid at the origin and the axes of the first frame
        used (a body frame defined by the data, not by anatomy).
    """

    name: str
    markers: tuple[str, ...]
    shape_m: F8

    def __post_init__(self) -> None:
        markers = tuple(str(m) for m in self.markers)
        if len(set(markers)) != len(markers) or len(markers) < 3:
            raise RigidBodyError(
                f"rigid body {self.name!r}: expected at least 3 unique markers, got {list(markers)}"
            )
        shape = np.array(self.shape_m, dtype=np.float64)
        if shape.shape != (len(markers), 3) or not np.all(np.isfinite(shape)):
            raise RigidBodyError(
                f"rigid body {self.name!r}: shape_m: expected finite ({len(markers)}, 3), "
                f"got {shape.shape}"
            )
        shape.setflags(write=False)
        object.__setattr__(self, "markers", markers)
        object.__setattr__(self, "shape_m", shape)

    @classmethod
    def from_trajectories(
        cls,
        traj: Trajectories,
        markers: Sequence[str],
        name: str | None = None,
        *,
        frames: Iterable[int] | None = None,
    ) -> RigidBody:
        """Learn a body's shape from the frames where at least 3 of its markers are MEASURED.

        Start from the first frame that measures the most markers; pose every
        frame that measures at least 3 markers of the shape so far (Kabsch),
        bring all its measured markers into the body frame and average them
        (NaN-mean over frames); repeat until every marker is placed, then 3
        more times. Markers measured only in frames with fewer than 3 others
        cannot be placed.

        Parameters
        ----------
        traj : Trajectories
        markers : sequence of str
            At least 3 marker ids of ``traj``.
        name : str, optional
            Default ``"+".join(markers)``.
        frames : iterable of int, optional
            Take frame numbers to learn from (default all).

        Raises
        ------
        RigidBodyError
            If a marker is not in ``traj``, or the markers cannot all be placed
            (no frame measures 3 of them, or a marker is never measured with
            3 placed others).
        """
        names = tuple(str(m) for m in markers)
        label = "+".join(names) if name is None else str(name)
        if len(names) < 3 or len(set(names)) != len(names):
            raise RigidBodyError(
                f"rigid body {label!r}: expected at least 3 unique markers, got {list(names)}"
            )
        absent = [m for m in names if m not in traj.marker_ids]
        if absent:
            raise RigidBodyError(
                f"rigid body {label!r}: markers {absent} are not in the trajectories"
            )
        cols = [traj.index(m) for m in names]
        points = traj.positions[:, cols]
        measured = (traj.status[:, cols] == Status.MEASURED) & _frame_rows(traj, frames)[:, None]
        shape = learn_shape(points, measured)
        if isinstance(shape, str):
            raise RigidBodyError(f"rigid body {label!r}: {shape}")
        return cls(label, names, shape)


def learn_shape(points: F8, measured: B1, *, start: int | None = None) -> F8 | str:
    """The shape (K, 3), centroid at 0, from points (F, K, 3) where measured; or why not.

    The shape starts from frame ``start`` (default: the first frame that
    measures the most markers), so it is oriented as the markers are there;
    see :meth:`RigidBody.from_trajectories` for the iteration.
    """
    count = measured.sum(axis=1)
    if count.size == 0 or count.max() < 3:
        return "no frame measures 3 of its markers"
    first = int(np.argmax(count)) if start is None else int(start)
    shape = np.where(measured[first][:, None], points[first], np.nan)
    shape = shape - np.nanmean(shape, axis=0)
    refinements = 0
    for _ in range(points.shape[1] + _SHAPE_ITERATIONS):
        known = np.asarray(np.isfinite(shape).all(axis=1), dtype=bool)
        weights = (measured & known[None]).astype(np.float64)
        rotation, translation, _ = kabsch(np.where(known[:, None], shape, 0.0), points, weights)
        posed = np.isfinite(translation).all(axis=1)
        use = measured[posed]
        local = np.einsum("fji,fkj->fki", rotation[posed], points[posed] - translation[posed, None])
        n = use.sum(axis=0)
        total = np.einsum(
            "fk,fki->ki", use.astype(np.float64), np.where(use[..., None], local, 0.0)
        )
        placed = n > 0
        new = np.full(shape.shape, np.nan)
        new[placed] = total[placed] / n[placed, None]
        new[placed] -= new[placed].mean(axis=0)
        progress = not np.array_equal(placed, known)
        shape = new
        if placed.all():
            refinements += 1
            if refinements > _SHAPE_ITERATIONS:
                break
        elif not progress:
            break
    if not np.isfinite(shape).all():
        return "some markers are never measured together with 3 others"
    return np.asarray(shape)


@dataclass(frozen=True, eq=False)
class RigidPoses:
    """The pose of a rigid body in every frame.

    Attributes
    ----------
    body : RigidBody
    frames : (F,) int64
        Take frame numbers.
    R_world_from_body : (F, 3, 3) float64
        NaN where fewer than 3 markers were used.
    t_world_from_body : (F, 3) float64, metres, world frame
        Position of the body frame's origin; NaN likewise.
    rms_residual_m : (F,) float64, metres
        RMS distance between the used markers and the posed shape; NaN likewise.
    n_markers : (F,) int64
        Markers used in each frame (after dropping outliers).
    dropped : (F, K) bool
        Usable markers left out of the frame's fit as outliers (columns in
        ``body.markers`` order).
    """

    body: RigidBody
    frames: I8
    R_world_from_body: F8
    t_world_from_body: F8
    rms_residual_m: F8
    n_markers: I8
    dropped: B1

    @property
    def valid(self) -> B1:
        """(F,) bool: frames with a pose."""
        return np.asarray(np.isfinite(self.t_world_from_body).all(axis=1))

    def euler_deg(self, seq: str = "xyz") -> F8:
        """(F, 3) float64 Euler angles of ``R_world_from_body``, degrees (scipy's ``seq``); NaN
        where there is no pose. Lower case: extrinsic axes; upper case: intrinsic."""
        out = np.full((len(self.frames), 3), np.nan)
        ok = self.valid
        if ok.any():
            out[ok] = Rotation.from_matrix(self.R_world_from_body[ok]).as_euler(seq, degrees=True)
        return out

    def quaternions_xyzw(self) -> F8:
        """(F, 4) unit quaternions ``(x, y, z, w)`` of ``R_world_from_body``, NaN if none."""
        out = np.full((len(self.frames), 4), np.nan)
        ok = self.valid
        if ok.any():
            out[ok] = Rotation.from_matrix(self.R_world_from_body[ok]).as_quat()
        return out

    def to_csv(self, path: str | Path) -> Path:
        """Write ``frame,x,y,z,qx,qy,qz,qw,rms_residual_mm,n_markers`` atomically.

        One line per frame; ``x, y, z`` is ``t_world_from_body`` in metres,
        ``q*`` the rotation ``R_world_from_body`` as a unit quaternion (scalar
        last); a frame without a pose has empty fields. Gzip when the name
        ends in ``.gz``.
        """
        q = self.quaternions_xyzw()
        columns = [
            self.frames.astype(str).tolist(),
            *(format_floats(self.t_world_from_body[:, i]) for i in range(3)),
            *(format_floats(q[:, i]) for i in range(4)),
            format_floats(1e3 * self.rms_residual_m),
            self.n_markers.astype(str).tolist(),
        ]
        header = ("frame", "x", "y", "z", "qx", "qy", "qz", "qw", "rms_residual_mm", "n_markers")
        return write_text(path, csv_text(header, columns))


def _residuals(shape: F8, points: F8, used: B1, rotation: F8, t: F8) -> F8:
    """(F,) RMS distance of the used points from the posed shape."""
    posed = np.einsum("fij,kj->fki", rotation, shape) + t[:, None]
    d2 = np.where(used, np.sum((posed - np.where(used[..., None], points, 0.0)) ** 2, axis=-1), 0.0)
    n = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.sqrt(d2.sum(axis=1) / n))


def _check_status_list(use: Iterable[Status | int]) -> U1:
    values = np.asarray([int(s) for s in use], dtype=np.int64)
    if values.size == 0 or np.any((values < 0) | (values >= len(Status))):
        raise RigidBodyError(f"use: expected Status values, got {list(use)}")
    return values.astype(np.uint8)


def _drop_outliers(shape: F8, points: F8, weights: F8, factor: float, min_m: float) -> B1:
    """(F, K) bool: the markers to leave out as outliers, at most ``n - 3`` per frame.

    In every frame with 4 or more usable markers (``weights > 0``), each marker
    in turn is left out and the shape posed on the others; the subset that
    fits itself best (smallest RMS residual ``s1``) is kept, and the marker it
    leaves out dropped, when that marker lies more than ``min_m`` from where
    the subset's pose puts it and the next best subset's residual is more
    than ``factor * s1`` (unambiguous: when two markers are off, every subset
    holds one and nothing is dropped). Repeated while markers are dropped and
    4 or more remain.
    """
    f, k = weights.shape
    w = weights.copy()
    dropped = np.zeros((f, k), dtype=bool)
    rows = np.flatnonzero(np.count_nonzero(w > 0, axis=1) >= 4)
    while rows.size:
        pts, wr = points[rows], w[rows]
        used = wr > 0
        leave_out = np.full((rows.size, k), np.nan)  # distance of the left-out marker
        fit = np.full((rows.size, k), np.inf)  # RMS residual of the others
        for j in range(k):
            wj = wr.copy()
            wj[:, j] = 0.0
            rotation, t, _ = kabsch(shape, pts, wj)
            predicted = rotation @ shape[j] + t
            gap = np.linalg.norm(predicted - np.where(used[:, j, None], pts[:, j], 0.0), axis=1)
            residual = _residuals(shape, pts, wj > 0, rotation, t)
            leave_out[:, j] = np.where(used[:, j], gap, np.nan)
            fit[:, j] = np.where(used[:, j] & np.isfinite(residual), residual, np.inf)
        order = np.argsort(fit, axis=1)
        best, second = order[:, 0], order[:, 1]
        i = np.arange(rows.size)
        gap_best, fit_best, fit_second = leave_out[i, best], fit[i, best], fit[i, second]
        # Unambiguous: every other subset, holding the outlier, fits far worse.
        out = np.isfinite(gap_best) & (gap_best > min_m) & (fit_second > factor * fit_best)
        rows, best = rows[out], best[out]
        dropped[rows, best] = True
        w[rows, best] = 0.0
        rows = rows[np.count_nonzero(w[rows] > 0, axis=1) >= 4]
    return dropped


def rigid_poses(
    traj: Trajectories,
    body: RigidBody,
    *,
    use: Iterable[Status | int] = (Status.MEASURED,),
    outlier_factor: float | None = 3.0,
    outlier_min_m: float = 0.003,
    weighting: PoseWeighting = "residual",
) -> RigidPoses:
    """The body's pose in every frame of ``traj``, fitted (Kabsch) to its markers.

    **Outliers.** In a frame with 4 or more usable markers, one that disagrees
    with the others is dropped and the pose refitted without it: each marker
    in turn is left out and the shape posed on the rest; the rest that fit
    each other best (RMS residual ``s1``) are kept, and the marker they leave
    out is dropped (``RigidPoses.dropped``) when it lies more than
    ``outlier_min_m`` from where their pose puts it and every other subset
    fits more than ``outlier_factor`` times worse than ``s1`` (so that the
    outlier is unambiguous: with two markers off nothing is dropped); again
    while 4 or more markers remain. A marker mislabelled, or triangulated from
    a wrong or merged blob, is then left out instead of tilting the pose. (A plain test of the full
    fit's residuals does not work with 4 markers: the fit spreads an outlier
    over all of them, its own residual is only about twice the others'.)

    **Weights.** With ``weighting="residual"`` (default) a marker counts
    ``1 / (0.1**2 + residual_px**2)`` (``traj.residual_px``, the triangulation
    residual; NaN counts as the median): a sample triangulated from rays that
    disagree, often a partly hidden or merged blob, counts less.

    Parameters
    ----------
    traj : Trajectories
        Contains every marker of ``body``.
    body : RigidBody
    use : statuses
        Samples used for the fit (default MEASURED only).
    outlier_factor : float or None
        See above (default 3); None fits every usable marker.
    outlier_min_m : float, metres
        A marker closer than this to where the others put it is never dropped
        (default 3 mm; 2 mm dropped good markers of 720x480 cameras).
    weighting : {"residual", "equal"}
        See above; ``"equal"``: every marker alike.

    Returns
    -------
    RigidPoses
        NaN pose in frames with fewer than 3 usable markers.

    Raises
    ------
    RigidBodyError
        If a marker of the body is not in ``traj``, or a setting is invalid.
    """
    absent = [m for m in body.markers if m not in traj.marker_ids]
    if absent:
        raise RigidBodyError(
            f"rigid body {body.name!r}: markers {absent} are not in the trajectories"
        )
    if outlier_factor is not None and not (
        isinstance(outlier_factor, int | float | np.integer | np.floating)
        and not isinstance(outlier_factor, bool)
        and math.isfinite(outlier_factor)
        and outlier_factor > 0
    ):
        raise RigidBodyError(
            f"outlier_factor: expected a finite number > 0 or None, got {outlier_factor!r}"
        )
    _check_distance("outlier_min_m", outlier_min_m)
    if weighting not in ("equal", "residual"):
        raise RigidBodyError(f"weighting: expected 'equal' or 'residual', got {weighting!r}")
    statuses = _check_status_list(use)
    cols = [traj.index(m) for m in body.markers]
    points = traj.positions[:, cols]
    used = np.isin(traj.status[:, cols], statuses) & np.isfinite(points).all(axis=-1)
    if weighting == "residual":
        r = traj.residual_px[:, cols]
        known = used & np.isfinite(r)
        typical = float(np.median(r[known])) if known.any() else 0.0
        r = np.where(known, r, typical)
        weights = np.where(used, 1.0 / (_RESIDUAL_FLOOR_PX**2 + r**2), 0.0)
    else:
        weights = used.astype(np.float64)
    if outlier_factor is None:
        dropped = np.zeros(used.shape, dtype=bool)
    else:
        dropped = _drop_outliers(
            body.shape_m, points, weights, float(outlier_factor), float(outlier_min_m)
        )
        used &= ~dropped
        weights[dropped] = 0.0
    rotation, translation, _ = kabsch(body.shape_m, points, weights)
    residual = _residuals(body.shape_m, points, used, rotation, translation)
    n = used.sum(axis=1).astype(np.int64)
    residual[n < 3] = np.nan
    for arr in (rotation, translation, residual, n, dropped):
        arr.setflags(write=False)
    frames = traj.frames
    frames.setflags(write=False)
    return RigidPoses(body, frames, rotation, translation, residual, n, dropped)


# --------------------------------------------------------------------------- rigid-body fill


def _run_lengths(mask: B1) -> I8:
    """(F, M) int64: for each True sample, the length of its column's run of True; 0 elsewhere."""
    f = mask.shape[0]
    rows = np.arange(f)[:, None]
    before = np.maximum.accumulate(np.where(mask, -1, rows), axis=0)  # last False row at or before
    after = np.minimum.accumulate(np.where(mask, f, rows)[::-1], axis=0)[::-1]  # first at or after
    return np.asarray(np.where(mask, after - before - 1, 0), dtype=np.int64)


def _min_rotation(u: F8, v: F8) -> F8:
    """(N, 3, 3) the smallest rotations taking unit vectors u (N, 3) onto unit vectors v."""
    cross = np.cross(u, v)
    sin = np.linalg.norm(cross, axis=1)
    angle = np.arctan2(sin, np.sum(u * v, axis=1))
    axis = cross / np.maximum(sin, 1e-15)[:, None]
    return np.asarray(Rotation.from_rotvec(axis * angle[:, None]).as_matrix())


def _reference_rotations(frames: IP, prev: IP, nxt: IP, rotation_full: F8) -> F8:
    """(N, 3, 3) rotations at ``frames``, slerped between the full poses at ``prev`` and ``nxt``.

    (A cubic rotation spline through more poses was tried: with noisy poses one
    frame apart its derivatives overshoot, and it was worse on the CMU walk.)
    """
    r0, r1 = rotation_full[prev], rotation_full[nxt]
    alpha = ((frames - prev) / (nxt - prev))[:, None]
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", r0, r1)).as_rotvec()
    return np.asarray(np.einsum("nij,njk->nik", r0, Rotation.from_rotvec(alpha * rel).as_matrix()))


def _two_marker_poses(
    shape: F8, points: F8, measured: B1, frames: IP, ref: F8
) -> tuple[F8, F8, F8]:
    """Poses in ``frames`` where exactly two markers are measured.

    The reference rotation ``ref`` (interpolated through the full poses around
    the gap) is turned by the smallest rotation that aligns the shape's line
    between the two markers with the measured one; the two markers' midpoint
    fixes the translation. Returns R (N, 3, 3), t (N, 3) and the RMS residual
    (N,) of the two markers.
    """
    donors = np.argsort(~measured[frames], axis=1, kind="stable")[:, :2]  # (N, 2)
    xa = points[frames, donors[:, 0]]
    xb = points[frames, donors[:, 1]]
    sa, sb = shape[donors[:, 0]], shape[donors[:, 1]]
    d_world, d_shape = xb - xa, sb - sa
    len_world = np.linalg.norm(d_world, axis=1)
    len_shape = np.linalg.norm(d_shape, axis=1)
    u = np.einsum("nij,nj->ni", ref, d_shape) / len_shape[:, None]
    v = d_world / len_world[:, None]
    rotation = np.einsum("nij,njk->nik", _min_rotation(u, v), ref)
    t = 0.5 * (xa + xb) - np.einsum("nij,nj->ni", rotation, 0.5 * (sa + sb))
    return rotation, t, 0.5 * np.abs(len_world - len_shape)


@dataclass(frozen=True, eq=False)
class _SegmentFill:
    values: F8  # (F, K, 3) NaN where not filled
    write: B1  # (F, K)
    two_marker: B1  # (F, K) filled from two markers


def _fill_segment(
    points: F8, status: U1, shape: F8, limit: int | None, min_markers: int, max_residual_m: float
) -> _SegmentFill:
    f, k = status.shape
    measured = (status == Status.MEASURED) & np.isfinite(points).all(axis=-1)
    writable = (status == Status.MISSING) | (status == Status.FILLED_SPLINE)
    gap_length = _run_lengths(~measured)
    if limit is not None:
        writable &= gap_length <= limit
    n = measured.sum(axis=1)
    # Where a sample is filled it is not measured, so the donors are all measured markers.
    rotation, translation, _ = kabsch(shape, points, measured.astype(np.float64))
    residual = _residuals(shape, points, measured, rotation, translation)
    full = (n >= 3) & (residual <= max_residual_m)
    use_full = full & (n >= min_markers)
    values = np.full((f, k, 3), np.nan)
    if use_full.any():
        values[use_full] = (
            np.einsum("fij,kj->fki", rotation[use_full], shape) + translation[use_full, None]
        )
    two = np.zeros(f, dtype=bool)
    if min_markers <= 2:
        rows = np.arange(f)
        prev = np.maximum.accumulate(np.where(full, rows, -1))
        nxt = np.minimum.accumulate(np.where(full, rows, f)[::-1])[::-1]
        candidate = (n == 2) & (prev >= 0) & (nxt < f) & (writable & ~measured).any(axis=1)
        if limit is not None:
            candidate &= nxt - prev - 1 <= limit
        frames = np.flatnonzero(candidate)
        if frames.size:
            ref = _reference_rotations(frames, prev[frames], nxt[frames], rotation)
            r2, t2, res2 = _two_marker_poses(shape, points, measured, frames, ref)
            ok = res2 <= max_residual_m
            frames, r2, t2 = frames[ok], r2[ok], t2[ok]
            values[frames] = np.einsum("fij,kj->fki", r2, shape) + t2[:, None]
            two[frames] = True
    write = writable & ~measured & np.isfinite(values).all(axis=-1)
    return _SegmentFill(values, write, write & two[:, None])


def fill_rigid(
    traj: Trajectories,
    segments: Mapping[str, Sequence[str]],
    *,
    max_gap_frames: int | None = None,
    min_markers: int = 3,
    max_residual_m: float = 0.005,
    shapes: Mapping[str, RigidBody] | None = None,
) -> Trajectories:
    """Fill markers of rigid segments from the segment's other markers (rigid-body fill).

    For each segment, its shape is learned from the trajectories
    (:meth:`RigidBody.from_trajectories`, MEASURED samples) or taken from
    ``shapes``. In every frame the segment is posed (:func:`kabsch`) on its
    MEASURED markers; a sample of a segment marker that is MISSING or
    FILLED_SPLINE (never MEASURED or PREDICTED), in a gap (run of non-MEASURED
    samples of that marker) of at most ``max_gap_frames``, is put where the
    posed shape says when at least ``min_markers`` other markers (and at
    least 3) are MEASURED in that frame and their RMS fit residual is at most
    ``max_residual_m``.

    With ``min_markers=2``, a frame with exactly two measured markers is also
    filled (for segments of three markers, which then lose their pose when one
    is hidden): the line through the two markers fixes two rotational degrees
    of freedom and their midpoint the position; the turn about the line is
    interpolated (slerp) between the full poses (3 or more markers, residual
    within ``max_residual_m``) at the nearest frames before and after; frames
    without a full pose on both sides (within ``max_gap_frames``) are not
    filled this way. The residual check is then half the difference between
    the measured and the shape's distance of the two markers. This is much
    less accurate than a fill from 3 markers (centimetres on a walking
    subject's limbs over 0.5 s gaps, see the docs), but far better than a
    spline.

    Parameters
    ----------
    traj : Trajectories
        Labelled trajectories, metres.
    segments : mapping of segment name to marker ids
        Markers absent from ``traj`` are ignored; a segment with fewer than 3
        markers in ``traj`` (or whose shape cannot be learned) is skipped (said
        in the metadata).
    max_gap_frames : int or None
        Longest gap filled, frames (>= 1); None (default): any.
    min_markers : int
        Fewest MEASURED other markers to fill from, >= 2 (default 3).
    max_residual_m : float, metres
        Largest RMS fit residual of those markers (default 5 mm).
    shapes : mapping of segment name to RigidBody, optional
        Shapes to use instead of learning them; a body's markers must be in
        ``traj`` (its name need not match the key).

    Returns
    -------
    Trajectories
        A copy in which filled samples have status FILLED_RIGID, the posed
        shape's position, ``residual_px`` NaN and ``n_cameras`` 0.
        ``metadata["rigid_fill"]`` (replacing any earlier one) holds
        ``method`` ("rigid"), ``max_gap_frames``, ``min_markers``,
        ``max_residual_m``, ``segments`` (per segment: ``markers`` used,
        ``shape`` "learned" or "given", ``skipped`` reason or None,
        ``samples_filled``, ``two_marker_samples``), ``samples_filled``
        (total), ``samples_filled_per_marker``, ``spline_replaced`` (of the
        filled samples, those that were FILLED_SPLINE) and
        ``two_marker_samples``.

    Raises
    ------
    RigidBodyError
        For bad settings, a marker in two segments, or a given shape whose
        markers are not in ``traj``.
    """
    _check_fill_settings(max_gap_frames, min_markers, max_residual_m)
    shapes = {} if shapes is None else dict(shapes)
    _check_segments(traj, segments)
    out = _Filled(traj)
    for segment, markers in segments.items():
        given = shapes.get(segment)
        body, skipped = _segment_body(traj, segment, markers, given)
        record = out.per_segment[segment] = _segment_record(body, given, skipped)
        if body is None:
            logger.info("rigid fill: segment %s skipped: %s", segment, skipped)
            continue
        cols = np.asarray([traj.index(m) for m in body.markers], dtype=np.intp)
        result = _fill_segment(
            traj.positions[:, cols],
            traj.status[:, cols],
            body.shape_m,
            None if max_gap_frames is None else int(max_gap_frames),
            int(min_markers),
            float(max_residual_m),
        )
        out.write(body, cols, result, record)
    meta: dict[str, Any] = {
        "method": "rigid",
        "max_gap_frames": None if max_gap_frames is None else int(max_gap_frames),
        "min_markers": int(min_markers),
        "max_residual_m": float(max_residual_m),
        "segments": out.per_segment,
        "samples_filled": out.total,
        "samples_filled_per_marker": out.per_marker,
        "spline_replaced": out.replaced,
        "two_marker_samples": out.total_two,
    }
    logger.info("rigid fill: %d samples filled in %d segments", out.total, len(out.per_segment))
    return traj.replace(
        positions=out.positions,
        status=out.status,
        residual_px=out.residual_px,
        residual_mm=out.residual_mm,
        n_cameras=out.n_cameras,
        metadata={**traj.metadata, "rigid_fill": meta},
    )


def _check_distance(name: str, value: object) -> None:
    """Raise :class:`RigidBodyError` unless ``value`` is a finite distance >= 0 m."""
    if isinstance(value, bool) or not (
        isinstance(value, int | float | np.integer | np.floating)
        and math.isfinite(value)
        and value >= 0
    ):
        raise RigidBodyError(f"{name}: expected a finite distance >= 0 m, got {value!r}")


def _check_fill_settings(
    max_gap_frames: int | None, min_markers: int, max_residual_m: float
) -> None:
    """Raise :class:`RigidBodyError` for a bad setting of :func:`fill_rigid`."""
    if max_gap_frames is not None and (
        isinstance(max_gap_frames, bool)
        or not isinstance(max_gap_frames, int | np.integer)
        or max_gap_frames < 1
    ):
        raise RigidBodyError(
            f"max_gap_frames: expected an integer >= 1 or None, got {max_gap_frames!r}"
        )
    if (
        isinstance(min_markers, bool)
        or not isinstance(min_markers, int | np.integer)
        or min_markers < 2
    ):
        raise RigidBodyError(f"min_markers: expected an integer >= 2, got {min_markers!r}")
    _check_distance("max_residual_m", max_residual_m)


def _check_segments(traj: Trajectories, segments: Mapping[str, Sequence[str]]) -> None:
    """Raise :class:`RigidBodyError` when a marker of ``traj`` is in two segments."""
    seen: dict[str, str] = {}
    for segment, markers in segments.items():
        for marker in markers:
            if marker in seen and marker in traj.marker_ids:
                raise RigidBodyError(
                    f"segments: marker {marker!r} is in both {seen[marker]!r} and {segment!r}"
                )
            seen[marker] = segment


def _segment_body(
    traj: Trajectories, segment: str, markers: Sequence[str], given: RigidBody | None
) -> tuple[RigidBody | None, str | None]:
    """The body a segment is filled from (``given``, or learned from ``traj``), or why none.

    Raises :class:`RigidBodyError` when a given body's markers are not in ``traj``.
    """
    if given is not None:
        absent = [m for m in given.markers if m not in traj.marker_ids]
        if absent:
            raise RigidBodyError(
                f"shapes[{segment!r}]: markers {absent} are not in the trajectories"
            )
        return given, None
    names = [m for m in markers if m in traj.marker_ids]
    if len(names) < 3:
        return None, f"fewer than 3 markers in the trajectories ({len(names)})"
    try:
        return RigidBody.from_trajectories(traj, names, segment), None
    except RigidBodyError as exc:
        return None, exc.reason.split(": ", 1)[-1]


def _segment_record(
    body: RigidBody | None, given: RigidBody | None, skipped: str | None
) -> dict[str, Any]:
    """A segment's entry of ``metadata["rigid_fill"]["segments"]``, before it is filled."""
    return {
        "markers": list(body.markers) if body is not None else [],
        "shape": "given" if given is not None else "learned",
        "skipped": skipped,
        "samples_filled": 0,
        "two_marker_samples": 0,
    }


class _Filled:
    """The arrays :func:`fill_rigid` writes (copies of the take's) and its counts."""

    def __init__(self, traj: Trajectories) -> None:
        self.positions = traj.positions.copy()
        self.status = traj.status.copy()
        self.residual_px = traj.residual_px.copy()
        self.residual_mm = traj.residual_mm.copy()
        self.n_cameras = traj.n_cameras.copy()
        self.per_segment: dict[str, Any] = {}
        self.per_marker: dict[str, int] = {}
        self.total = self.replaced = self.total_two = 0

    def write(
        self, body: RigidBody, cols: IP, result: _SegmentFill, record: dict[str, Any]
    ) -> None:
        """Write one segment's fill into the columns ``cols`` (its markers); count it."""
        rows, sub = np.nonzero(result.write)
        cc = cols[sub]
        self.replaced += int(np.count_nonzero(self.status[rows, cc] == Status.FILLED_SPLINE))
        self.positions[rows, cc] = result.values[rows, sub]
        self.status[rows, cc] = Status.FILLED_RIGID
        self.residual_px[rows, cc] = np.nan
        self.residual_mm[rows, cc] = np.nan
        self.n_cameras[rows, cc] = 0
        counts = result.write.sum(axis=0)
        for name, count in zip(body.markers, counts.tolist(), strict=True):
            self.per_marker[name] = self.per_marker.get(name, 0) + int(count)
        record["samples_filled"] = int(counts.sum())
        record["two_marker_samples"] = int(np.count_nonzero(result.two_marker))
        self.total += record["samples_filled"]
        self.total_two += record["two_marker_samples"]
