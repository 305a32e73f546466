"""Reprojection: every present marker sample projected into every camera and paired with a blob.

:func:`reproject` gives the dense ``(F, M, C)`` :class:`Reprojection`;
:func:`summarise` and :func:`summarise_reprojection` reduce it (the latter a
table of frames at a time, for a long take) to the :class:`ReprojectionSummary`
that :func:`opticap.outputs.quality.assess` needs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from opticap.errors import OpticapError
from opticap.model.arrays import B1, F8, I8, IP
from opticap.model.trajectories import Trajectories
from opticap.progress import ProgressCallback

if TYPE_CHECKING:
    from opticap.model.blobs import Blobs
    from opticap.model.rig import Rig

__all__ = [
    "RESIDUAL_BIN_PX",
    "QualityError",
    "Reprojection",
    "ReprojectionSummary",
    "cameras_seen",
    "reproject",
    "summarise",
    "summarise_reprojection",
]


class QualityError(OpticapError):
    """Trajectories, rig and blobs that do not fit together (cameras, frames)."""


# ---------------------------------------------------------------------------- reprojection


@dataclass(frozen=True, kw_only=True)
class _ReprojectionAxes:
    """The axes of a reprojection's arrays, and its gate: the attributes that
    :class:`Reprojection` and :class:`ReprojectionSummary` share (keyword-only)."""

    camera_names: tuple[str, ...]
    marker_ids: tuple[str, ...]
    first_frame: int
    frame_rate: float
    gate_px: float


@dataclass(frozen=True, eq=False)
class Reprojection(_ReprojectionAxes):
    """Every present marker sample projected into every camera and paired with a blob.

    Attributes
    ----------
    projected_px : (F, M, C, 2) float64
        Distorted pixels; NaN where the sample is MISSING, behind the camera or
        outside its image.
    blob_row : (F, M, C) int64
        Row of the matched blob in the Blobs table given to :func:`reproject`; -1 none.
    residual_px : (F, M, C) float64
        Distance of the matched blob from the projection, px; NaN where none.
    n_blobs : (F, C) int64
        Blobs of each camera in each frame.
    camera_names : tuple of str
        The C cameras, rig order.
    marker_ids : tuple of str
        The M markers, the trajectories' order.
    first_frame : int
        Take frame of row 0.
    frame_rate : float
        Hz, the trajectories'.
    gate_px : float
        The matching gate used.
    """

    projected_px: F8
    blob_row: I8
    residual_px: F8
    n_blobs: I8

    @property
    def in_image(self) -> B1:
        """(F, M, C) bool: the sample projects inside the camera's image."""
        return np.asarray(np.isfinite(self.projected_px[..., 0]))

    @property
    def matched(self) -> B1:
        """(F, M, C) bool: a blob was paired with the sample (same as :func:`cameras_seen`)."""
        return np.asarray(self.blob_row >= 0)


def _check_cameras(rig: Rig, blobs: Blobs) -> None:
    in_blobs = set(blobs.camera_names)
    in_rig = set(rig.names)
    if in_blobs != in_rig:
        only_b = sorted(in_blobs - in_rig)
        only_r = sorted(in_rig - in_blobs)
        parts = []
        if only_b:
            parts.append(f"the blobs have cameras {only_b} that the rig lacks")
        if only_r:
            parts.append(f"the rig has cameras {only_r} that the blobs lack")
        raise QualityError("; ".join(parts) + " (cameras are matched by name)")


def _assign_groups(d: F8, gate_px: float) -> tuple[I8, I8]:
    """Unique pairs (rows, cols) of a small distance matrix within the gate."""
    from scipy.optimize import linear_sum_assignment

    big = 1e6
    cost = np.where(d <= gate_px, d, big)
    r, c = linear_sum_assignment(cost)
    ok = cost[r, c] < big
    return r[ok].astype(np.int64), c[ok].astype(np.int64)


#: Frames matched at a time by :func:`reproject`.
_REPROJECT_FRAMES = 2000


def _project(traj: Trajectories, rig: Rig) -> F8:
    """(F, M, C, 2) distorted pixels of every present sample; NaN outside the image."""
    f_n, m_n, c_n = traj.n_frames, traj.n_markers, len(rig.names)
    projected = np.full((f_n, m_n, c_n, 2), np.nan)
    pf, pm = np.nonzero(traj.present)
    pts = traj.positions[pf, pm]
    for c, cam in enumerate(rig.cameras):
        if not len(pts):
            break
        xy = cam.project(pts)
        xy[~cam.in_image(xy)] = np.nan
        projected[pf, pm, c] = xy
    return projected


@dataclass(frozen=True, eq=False)
class _FrameBlobs:
    """The blobs of the trajectories' frames, by frame, cameras in rig order."""

    rows: IP  # (B,) rows in the Blobs table
    frame: I8  # (B,) row of the trajectories
    camera: I8  # (B,) rig index
    xy: F8  # (B, 2) distorted px
    capacity: I8  # (B,) markers a blob may be the image of (a merged one: count)
    n_blobs: I8  # (F, C)


def _frame_blobs(traj: Trajectories, rig: Rig, blobs: Blobs) -> _FrameBlobs:
    f_n, c_n = traj.n_frames, len(rig.names)
    lo, hi = traj.first_frame, traj.first_frame + f_n
    keep = (blobs.frame >= lo) & (blobs.frame < hi)
    rows = np.flatnonzero(keep)  # by frame, as every Blobs table (the chunks below)
    to_rig = np.array([rig.index(n) for n in blobs.camera_names], dtype=np.int64)
    b_frame = blobs.frame[rows] - lo
    b_cam = to_rig[blobs.camera[rows]] if len(rows) else np.zeros(0, np.int64)
    n_blobs = np.zeros((f_n, c_n), np.int64)
    np.add.at(n_blobs, (b_frame, b_cam), 1)
    return _FrameBlobs(
        rows=rows,
        frame=b_frame,
        camera=b_cam,
        xy=np.column_stack([blobs.x[rows], blobs.y[rows]]),
        capacity=np.maximum(blobs.count[rows].astype(np.int64), 1),
        n_blobs=n_blobs,
    )


def _solve_contested(
    bad_keys: I8, q_key: I8, q_xy: F8, b_key: I8, c_xy: F8, c_cap: I8, gate_px: float
) -> tuple[list[I8], list[I8]]:
    """Exact matches (queries, blobs) of the (frame, camera) groups where a blob is
    claimed by more markers than it can hold."""
    match_q: list[I8] = []
    match_b: list[I8] = []
    q_order = np.argsort(q_key, kind="stable")
    b_order = np.argsort(b_key, kind="stable")
    q_sorted, b_sorted = q_key[q_order], b_key[b_order]
    for key in bad_keys.tolist():
        qs = q_order[np.searchsorted(q_sorted, key) : np.searchsorted(q_sorted, key, "right")]
        bs = b_order[np.searchsorted(b_sorted, key) : np.searchsorted(b_sorted, key, "right")]
        bs = np.repeat(bs, c_cap[bs])
        d = np.hypot(
            q_xy[qs, 0][:, None] - c_xy[bs, 0][None], q_xy[qs, 1][:, None] - c_xy[bs, 1][None]
        )
        r, cc = _assign_groups(d, gate_px)
        match_q.append(qs[r])
        match_b.append(bs[cc])
    return match_q, match_b


def _match_chunk(
    lo_f: int,
    hi_f: int,
    projected: F8,
    fb: _FrameBlobs,
    spacing: float,
    gate_px: float,
    blob_row: I8,
    residual: F8,
) -> None:
    """Match the projections of frames ``lo_f .. hi_f - 1`` to their blobs, in place."""
    from scipy.spatial import cKDTree

    c_n = projected.shape[2]
    b_frame = fb.frame
    b = slice(int(np.searchsorted(b_frame, lo_f)), int(np.searchsorted(b_frame, hi_f)))
    qf, qm, qc = np.nonzero(np.isfinite(projected[lo_f:hi_f, ..., 0]))
    if not len(qf) or b.stop == b.start:
        return
    qf += lo_f
    c_xy, c_cap = fb.xy[b], fb.capacity[b]
    b_key = b_frame[b] * c_n + fb.camera[b]
    q_key = qf * c_n + qc
    q_xy = projected[qf, qm, qc]
    tree = cKDTree(np.column_stack([c_xy[:, 0] + b_key * spacing, c_xy[:, 1]]))
    dist, idx = tree.query(
        np.column_stack([q_xy[:, 0] + q_key * spacing, q_xy[:, 1]]), distance_upper_bound=gate_px
    )
    del tree
    hit = np.isfinite(dist)
    q_hit = np.flatnonzero(hit)
    claimed = idx[q_hit]
    claims = np.bincount(claimed, minlength=len(c_xy))
    over = claims[claimed] > c_cap[claimed]
    # Groups (frame, camera) where a blob is claimed too often: solve them exactly.
    bad_keys = np.unique(q_key[q_hit[over]])
    in_bad = np.isin(q_key[q_hit], bad_keys)
    good = q_hit[~in_bad]
    match_q = [good]
    match_b = [idx[good]]
    if len(bad_keys):
        more_q, more_b = _solve_contested(bad_keys, q_key, q_xy, b_key, c_xy, c_cap, gate_px)
        match_q += more_q
        match_b += more_b
    mq = np.concatenate(match_q)
    mb = np.concatenate(match_b)
    blob_row[qf[mq], qm[mq], qc[mq]] = fb.rows[b][mb]
    residual[qf[mq], qm[mq], qc[mq]] = np.hypot(
        q_xy[mq, 0] - c_xy[mb, 0], q_xy[mq, 1] - c_xy[mb, 1]
    )


def reproject(traj: Trajectories, rig: Rig, blobs: Blobs, *, gate_px: float = 3.0) -> Reprojection:
    """Project every present marker into every camera and match it to that camera's blobs.

    Parameters
    ----------
    traj : Trajectories
        World frame, metres; every present sample (MEASURED, PREDICTED, FILLED_*) is
        projected.
    rig : Rig
        Cameras matched to ``blobs.camera_names`` by name; the result is in rig order.
    blobs : Blobs
        The take's blobs (``x, y`` distorted px). Frames outside the trajectories'
        range are ignored.
    gate_px : float
        A blob further than this from a projection is never its match.

    Returns
    -------
    Reprojection

    Raises
    ------
    OpticapError
        When a camera is in the rig and not in the blobs, or the reverse.

    Notes
    -----
    The samples of each chunk of frames go through one KD-tree query: each
    (frame, camera) is moved to its own region of a plane, so a nearest
    neighbour never crosses a frame or a camera. Where two markers claim the
    same blob, that frame and camera is solved by ``linear_sum_assignment`` (the
    most pairs within the gate, then the least total distance).
    """
    if not (math.isfinite(gate_px) and gate_px > 0):
        raise QualityError(f"gate_px must be a positive number of pixels, got {gate_px!r}")
    _check_cameras(rig, blobs)
    names = rig.names
    f_n, m_n, c_n = traj.n_frames, traj.n_markers, len(names)
    projected = _project(traj, rig)
    fb = _frame_blobs(traj, rig, blobs)
    blob_row = np.full((f_n, m_n, c_n), -1, np.int64)
    residual = np.full((f_n, m_n, c_n), np.nan)
    spacing = 2.0 * max(max(cam.size) for cam in rig.cameras) + 10.0 * gate_px
    # Frames a chunk at a time (the blobs are sorted by frame): a long take's
    # queries and KD-tree are never all held at once.
    for lo_f in range(0, f_n, _REPROJECT_FRAMES):
        hi_f = min(lo_f + _REPROJECT_FRAMES, f_n)
        _match_chunk(lo_f, hi_f, projected, fb, spacing, gate_px, blob_row, residual)
    n_blobs = fb.n_blobs
    for a in (projected, blob_row, residual, n_blobs):
        a.setflags(write=False)
    return Reprojection(
        projected_px=projected,
        blob_row=blob_row,
        residual_px=residual,
        n_blobs=n_blobs,
        camera_names=tuple(names),
        marker_ids=traj.marker_ids,
        first_frame=traj.first_frame,
        frame_rate=traj.frame_rate,
        gate_px=float(gate_px),
    )


def cameras_seen(reprojection: Reprojection | ReprojectionSummary) -> B1:
    """(F, M, C) bool: camera ``c`` has a blob for marker ``m`` in frame ``f``.

    Columns are ``reprojection.camera_names``; e.g. the camera mask of a C3D
    writer.
    """
    return np.asarray(reprojection.matched)


#: Width of the residual histogram's bins in a :class:`ReprojectionSummary`, px.
RESIDUAL_BIN_PX = 1e-4


@dataclass(frozen=True)
class ReprojectionSummary(_ReprojectionAxes):
    """What :func:`assess` needs of a :class:`Reprojection`, without its dense floats.

    A long take's reprojection is never held (an hour of 40 markers and 8
    cameras is 4 GB of projections, blob rows and residuals):
    :func:`summarise_reprojection` reduces it a chunk of frames at a time to
    this. Residual figures come from a histogram of :data:`RESIDUAL_BIN_PX`
    bins (the median within half a bin, 0.00005 px, of the exact one).

    Attributes
    ----------
    matched : (F, M, C) bool
        A blob was paired with the sample (:func:`cameras_seen`).
    n_blobs : (F, C) int64
    n_explained, n_in_image : (C,) int64
        Blobs matched by a marker; present samples projected inside the image.
    n_in_view, n_seen : (M, C) int64
        Per marker and camera, present samples in the image, and those matched.
    residual_hist : (C, B) int64
        Counts of matched residuals in bins of ``RESIDUAL_BIN_PX`` from 0.
    residual_sq_sum : (C,) float64
        Sum of squared residuals, px^2 (for the RMS).
    camera_names, marker_ids, first_frame, frame_rate, gate_px
        As :class:`Reprojection`.
    """

    matched: B1
    n_blobs: I8
    n_explained: I8
    n_in_image: I8
    n_in_view: I8
    n_seen: I8
    residual_hist: I8
    residual_sq_sum: F8

    @property
    def n_frames(self) -> int:
        return int(self.matched.shape[0])

    def residual_stat(self, c: int, what: str) -> float:
        """Median, ``"p95"`` or ``"rms"`` of camera ``c``'s residuals, px; NaN without any."""
        hist = self.residual_hist[c]
        n = int(hist.sum())
        if not n:
            return float("nan")
        if what == "rms":
            return float(np.sqrt(self.residual_sq_sum[c] / n))
        q = 0.5 if what == "median" else 0.95
        k = int(np.searchsorted(np.cumsum(hist), q * n))
        return (k + 0.5) * RESIDUAL_BIN_PX


def _summary_parts(rep: Reprojection, present: B1, n_bins: int) -> dict[str, NDArray[Any]]:
    """The sums of one (dense) reprojection that a :class:`ReprojectionSummary` adds up."""
    matched, in_image = rep.matched, rep.in_image
    c_n = len(rep.camera_names)
    hist = np.zeros((c_n, n_bins), np.int64)
    sq = np.zeros(c_n)
    explained = np.zeros(c_n, np.int64)
    for c in range(c_n):
        res = rep.residual_px[:, :, c]
        res = res[np.isfinite(res)]
        k = np.minimum((res / RESIDUAL_BIN_PX).astype(np.int64), n_bins - 1)
        hist[c] = np.bincount(k, minlength=n_bins)
        sq[c] = float(np.sum(res * res))
        rows = rep.blob_row[:, :, c]
        explained[c] = len(np.unique(rows[rows >= 0]))
    in_view = in_image & present[:, :, None]
    return {
        "n_explained": explained,
        "n_in_image": in_image.sum(axis=(0, 1)).astype(np.int64),
        "n_in_view": in_view.sum(axis=0).astype(np.int64),
        "n_seen": (matched & in_view).sum(axis=0).astype(np.int64),
        "residual_hist": hist,
        "residual_sq_sum": sq,
    }


def _n_bins(gate_px: float) -> int:
    return int(math.ceil(gate_px / RESIDUAL_BIN_PX)) + 1


def summarise(rep: Reprojection, present: B1) -> ReprojectionSummary:
    """The :class:`ReprojectionSummary` of a dense reprojection (``present``: the
    trajectories' present samples, (F, M))."""
    parts = _summary_parts(rep, present, _n_bins(rep.gate_px))
    return ReprojectionSummary(
        matched=rep.matched,
        n_blobs=rep.n_blobs,
        camera_names=rep.camera_names,
        marker_ids=rep.marker_ids,
        first_frame=rep.first_frame,
        frame_rate=rep.frame_rate,
        gate_px=rep.gate_px,
        **parts,
    )


def summarise_reprojection(
    traj: Trajectories,
    rig: Rig,
    blobs: Iterable[Blobs],
    *,
    gate_px: float = 3.0,
    progress: ProgressCallback | None = None,
) -> ReprojectionSummary:
    """:func:`reproject` a take streamed as tables of whole frames in frame order
    (e.g. :meth:`~opticap.model.blobs.Blobs.iter_csv`), reduced a table at a time.

    The same figures as :func:`summarise` of the whole take's reprojection
    (each table's frames are reprojected alone: their blob rows count from the
    table's first). Blob tables of frames outside the trajectories are skipped.
    ``progress("quality", done, total)`` is called with the trajectories' frames done.
    """
    from opticap.model.blobs import Blobs

    f_n, m_n, c_n = traj.n_frames, traj.n_markers, len(rig)
    lo = traj.first_frame
    n_bins = _n_bins(gate_px)
    matched = np.zeros((f_n, m_n, c_n), dtype=bool)
    n_blobs = np.zeros((f_n, c_n), np.int64)
    sums: dict[str, NDArray[Any]] = {}
    names: tuple[str, ...] | None = None
    done = 0  # rows of the trajectories reprojected

    def add(stop: int, table: Blobs) -> None:
        nonlocal done
        if stop <= done:
            return
        part = traj.slice_frames(lo + done, lo + stop)
        rep = reproject(part, rig, table, gate_px=gate_px)
        matched[done:stop] = rep.matched
        n_blobs[done:stop] = rep.n_blobs
        for key, value in _summary_parts(rep, part.present, n_bins).items():
            sums[key] = sums[key] + value if key in sums else value
        done = stop
        if progress is not None:
            progress("quality", done, f_n)

    for table in blobs:
        if names is None:
            names = table.camera_names
        if not len(table):
            continue
        stop = min(int(table.frame[-1]) - lo + 1, f_n)
        add(stop, table.for_frames(lo + done, lo + stop))
    if names is None:
        raise QualityError("summarise_reprojection: no blob tables")
    add(f_n, Blobs.empty(names))  # the frames after the last blob
    for a in (matched, n_blobs):
        a.setflags(write=False)
    if not sums:  # no frames
        empty = reproject(traj, rig, Blobs.empty(names), gate_px=gate_px)
        sums = _summary_parts(empty, traj.present, n_bins)
    return ReprojectionSummary(
        matched=matched,
        n_blobs=n_blobs,
        camera_names=tuple(rig.names),
        marker_ids=traj.marker_ids,
        first_frame=lo,
        frame_rate=traj.frame_rate,
        gate_px=float(gate_px),
        **sums,
    )
