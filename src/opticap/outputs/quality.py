"""Quality figures of a reconstructed take: reprojection, coverage, gaps, events, warnings.

Two steps:

:func:`reproject`
    projects every present sample of a :class:`~opticap.model.trajectories.Trajectories`
    into every camera of the rig (distorted pixels) and pairs each projection with
    one blob of that camera and frame (one blob per marker, one marker per blob, or
    up to ``count`` markers for a merged blob, within ``gate_px``). The result, a
    :class:`Reprojection`, holds the dense ``(F, M, C)`` arrays: which blob each
    marker matched in each camera and how far it was.
:func:`assess`
    turns trajectories (and a reprojection, and the rig's calibration figures) into
    a :class:`Quality`: JSON-ready figures per camera and per marker, the identity
    events the tracker and the labeller recorded, the calibration residuals, and
    ``warnings``: plain sentences naming cameras by their rig name and markers by
    their id. The thresholds are a :class:`QualitySettings`.

Camera figures (per camera, rig name)
    ``blobs_per_frame_median``; ``explained_fraction`` (blobs matched by a marker,
    over the blobs of the trajectories' frames); ``residual_median_px``,
    ``residual_p95_px``, ``residual_rms_px`` (distance of each matched blob from the
    marker's projection, distorted px); ``found_fraction`` (present samples that
    project into the image and found a blob there); ``marker_seen`` (per marker, the
    share of its present samples this camera matched).

Marker figures (per marker id)
    ``completeness`` (present samples over frames), ``measured``, ``predicted``,
    ``filled`` (spline + rigid) sample counts, ``gaps`` (runs of MISSING samples,
    leading and trailing runs included), ``longest_gap_frames`` / ``_s``, ``fills``
    (runs of filled samples).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from opticap.errors import OpticapError
from opticap.fileio import json_safe
from opticap.model.trajectories import Status, Trajectories

if TYPE_CHECKING:
    from opticap.model.blobs import Blobs
    from opticap.model.rig import Rig

__all__ = [
    "CameraQuality",
    "MarkerQuality",
    "Quality",
    "QualitySettings",
    "QualityWarning",
    "Reprojection",
    "ReprojectionSummary",
    "assess",
    "cameras_seen",
    "reproject",
    "summarise",
    "summarise_reprojection",
]

logger = logging.getLogger(__name__)


class QualityError(OpticapError):
    """Trajectories, rig and blobs that do not fit together (cameras, frames)."""


# ---------------------------------------------------------------------------- reprojection


@dataclass(frozen=True, eq=False)
class Reprojection:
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

    projected_px: NDArray[np.float64]
    blob_row: NDArray[np.int64]
    residual_px: NDArray[np.float64]
    n_blobs: NDArray[np.int64]
    camera_names: tuple[str, ...]
    marker_ids: tuple[str, ...]
    first_frame: int
    frame_rate: float
    gate_px: float

    @property
    def in_image(self) -> NDArray[np.bool_]:
        """(F, M, C) bool: the sample projects inside the camera's image."""
        return np.asarray(np.isfinite(self.projected_px[..., 0]))

    @property
    def matched(self) -> NDArray[np.bool_]:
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


def _assign_groups(
    d: NDArray[np.float64], gate_px: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Unique pairs (rows, cols) of a small distance matrix within the gate."""
    from scipy.optimize import linear_sum_assignment

    big = 1e6
    cost = np.where(d <= gate_px, d, big)
    r, c = linear_sum_assignment(cost)
    ok = cost[r, c] < big
    return r[ok].astype(np.int64), c[ok].astype(np.int64)


#: Frames matched at a time by :func:`reproject`.
_REPROJECT_FRAMES = 2000


def reproject(
    traj: Trajectories,
    rig: Rig,
    blobs: Blobs,
    *,
    gate_px: float = 3.0,
) -> Reprojection:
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
    from scipy.spatial import cKDTree

    if not (math.isfinite(gate_px) and gate_px > 0):
        raise QualityError(f"gate_px must be a positive number of pixels, got {gate_px!r}")
    _check_cameras(rig, blobs)
    names = rig.names
    f_n, m_n, c_n = traj.n_frames, traj.n_markers, len(names)
    projected = np.full((f_n, m_n, c_n, 2), np.nan)
    present = traj.present
    pf, pm = np.nonzero(present)
    pts = traj.positions[pf, pm]
    for c, cam in enumerate(rig.cameras):
        if not len(pts):
            break
        xy = cam.project(pts)
        xy[~cam.in_image(xy)] = np.nan
        projected[pf, pm, c] = xy

    # Blobs of the trajectories' frames, cameras in rig order.
    lo, hi = traj.first_frame, traj.first_frame + f_n
    keep = (blobs.frame >= lo) & (blobs.frame < hi)
    rows = np.flatnonzero(keep)  # by frame, as every Blobs table (the chunks below)
    to_rig = np.array([rig.index(n) for n in blobs.camera_names], dtype=np.int64)
    b_frame = blobs.frame[rows] - lo
    b_cam = to_rig[blobs.camera[rows]] if len(rows) else np.zeros(0, np.int64)
    n_blobs = np.zeros((f_n, c_n), np.int64)
    np.add.at(n_blobs, (b_frame, b_cam), 1)
    b_xy = np.column_stack([blobs.x[rows], blobs.y[rows]])

    blob_row = np.full((f_n, m_n, c_n), -1, np.int64)
    residual = np.full((f_n, m_n, c_n), np.nan)
    # A merged blob (count k) may be the image of up to k markers.
    capacity = np.maximum(blobs.count[rows].astype(np.int64), 1)
    spacing = 2.0 * max(max(cam.size) for cam in rig.cameras) + 10.0 * gate_px
    # Frames a chunk at a time (the blobs are sorted by frame): a long take's
    # queries and KD-tree are never all held at once.
    for lo_f in range(0, f_n, _REPROJECT_FRAMES):
        hi_f = min(lo_f + _REPROJECT_FRAMES, f_n)
        b = slice(int(np.searchsorted(b_frame, lo_f)), int(np.searchsorted(b_frame, hi_f)))
        qf, qm, qc = np.nonzero(np.isfinite(projected[lo_f:hi_f, ..., 0]))
        if not len(qf) or b.stop == b.start:
            continue
        qf += lo_f
        c_xy, c_cap = b_xy[b], capacity[b]
        b_key = b_frame[b] * c_n + b_cam[b]
        q_key = qf * c_n + qc
        q_xy = projected[qf, qm, qc]
        tree = cKDTree(np.column_stack([c_xy[:, 0] + b_key * spacing, c_xy[:, 1]]))
        dist, idx = tree.query(
            np.column_stack([q_xy[:, 0] + q_key * spacing, q_xy[:, 1]]),
            distance_upper_bound=gate_px,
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
            q_order = np.argsort(q_key, kind="stable")
            b_order = np.argsort(b_key, kind="stable")
            q_sorted, b_sorted = q_key[q_order], b_key[b_order]
            for key in bad_keys.tolist():
                qs = q_order[
                    np.searchsorted(q_sorted, key) : np.searchsorted(q_sorted, key, "right")
                ]
                bs = b_order[
                    np.searchsorted(b_sorted, key) : np.searchsorted(b_sorted, key, "right")
                ]
                bs = np.repeat(bs, c_cap[bs])
                d = np.hypot(
                    q_xy[qs, 0][:, None] - c_xy[bs, 0][None],
                    q_xy[qs, 1][:, None] - c_xy[bs, 1][None],
                )
                r, cc = _assign_groups(d, gate_px)
                match_q.append(qs[r])
                match_b.append(bs[cc])
        mq = np.concatenate(match_q)
        mb = np.concatenate(match_b)
        blob_row[qf[mq], qm[mq], qc[mq]] = rows[b][mb]
        residual[qf[mq], qm[mq], qc[mq]] = np.hypot(
            q_xy[mq, 0] - c_xy[mb, 0], q_xy[mq, 1] - c_xy[mb, 1]
        )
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


def cameras_seen(reprojection: Reprojection | ReprojectionSummary) -> NDArray[np.bool_]:
    """(F, M, C) bool: camera ``c`` has a blob for marker ``m`` in frame ``f``.

    Columns are ``reprojection.camera_names``; e.g. the camera mask of a C3D
    writer.
    """
    return np.asarray(reprojection.matched)


#: Width of the residual histogram's bins in a :class:`ReprojectionSummary`, px.
RESIDUAL_BIN_PX = 1e-4


@dataclass(frozen=True)
class ReprojectionSummary:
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

    matched: NDArray[np.bool_]
    n_blobs: NDArray[np.int64]
    n_explained: NDArray[np.int64]
    n_in_image: NDArray[np.int64]
    n_in_view: NDArray[np.int64]
    n_seen: NDArray[np.int64]
    residual_hist: NDArray[np.int64]
    residual_sq_sum: NDArray[np.float64]
    camera_names: tuple[str, ...]
    marker_ids: tuple[str, ...]
    first_frame: int
    frame_rate: float
    gate_px: float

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


def _summary_parts(
    rep: Reprojection, present: NDArray[np.bool_], n_bins: int
) -> dict[str, NDArray[Any]]:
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


def summarise(rep: Reprojection, present: NDArray[np.bool_]) -> ReprojectionSummary:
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
    progress: Callable[[int, int], None] | None = None,
) -> ReprojectionSummary:
    """:func:`reproject` a take streamed as tables of whole frames in frame order
    (e.g. :meth:`~opticap.model.blobs.Blobs.iter_csv`), reduced a table at a time.

    The same figures as :func:`summarise` of the whole take's reprojection
    (each table's frames are reprojected alone: their blob rows count from the
    table's first). Blob tables of frames outside the trajectories are skipped.
    ``progress(done, total)`` is called with the trajectories' frames done.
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
            progress(done, f_n)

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


# ---------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class QualitySettings:
    """Thresholds of the quality warnings.

    Attributes
    ----------
    residual_ratio : float
        A camera whose median residual is at least this many times the median of
        the other cameras' medians (and at least ``residual_floor_px``) is named
        (default 3).
    residual_floor_px : float
        Residual medians below this never warn by ratio (default 0.5 px).
    residual_max_px : float
        A median residual above this warns whatever the others do (default 1.5 px;
        matches are gated at ``gate_px``, 3 px by default).
    min_found_ratio : float
        A camera that found a blob for a smaller share of the markers projected
        into its image than this times the other cameras' median is named
        (default 0.6): a moved camera or a wrong pose.
    min_explained : float
        A camera whose blobs are explained by a marker in a smaller share than
        this is named (default 0.4): reflections, a bad threshold.
    min_explained_ratio : float
        ... or in a smaller share than this times the other cameras' median
        (default 0.6).
    min_residuals : int
        Cameras with fewer matched samples get no residual warning (default 20).
    marker_seen_max : float
        A camera that matched a marker in at most this share of the frames where
        the marker was present and in its image (default 0.15) ...
    marker_seen_others : float
        ... while every other camera that had the marker in its image matched it
        in at least this share (default 0.9) is named with the marker (labelled
        markers only, three or more cameras)
        ("cam3 saw LWRA in 12 % of frames"): a blocked view, a mask.
    min_in_view_frames : int
        Camera-marker pairs in view for fewer frames are not judged (default 10).
    min_completeness : float
        A labelled marker present in a smaller share of the frames is named
        (default 0.9). Unlabelled tracks are summarised in one sentence.
    max_gap_s : float
        A labelled marker with a gap longer than this is named (default 0.5 s).
    max_warnings_per_kind : int
        Sentences of one kind beyond this are folded into one (default 10).
    """

    residual_ratio: float = 3.0
    residual_floor_px: float = 0.5
    residual_max_px: float = 1.5
    min_found_ratio: float = 0.6
    min_explained: float = 0.4
    min_explained_ratio: float = 0.6
    min_residuals: int = 20
    marker_seen_max: float = 0.15
    marker_seen_others: float = 0.9
    min_in_view_frames: int = 10
    min_completeness: float = 0.9
    max_gap_s: float = 0.5
    max_warnings_per_kind: int = 10


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True)
class QualityWarning:
    """One warning: the sentence and what it is about.

    ``kind`` is one of ``camera_residual``, ``camera_found``, ``camera_explained``,
    ``camera_marker``, ``marker_completeness``, ``marker_gap``, ``unlabelled``,
    ``identity``, ``calibration``. ``camera`` and ``marker`` name the subject (or are
    None).
    """

    kind: str
    text: str
    camera: str | None = None
    marker: str | None = None


@dataclass(frozen=True)
class CameraQuality:
    """Figures of one camera (see the module documentation); NaN where unknown."""

    name: str
    blobs: int
    blobs_per_frame_median: float
    explained_fraction: float
    matched: int
    residual_median_px: float
    residual_p95_px: float
    residual_rms_px: float
    in_image: int
    found_fraction: float
    marker_seen: dict[str, float]


@dataclass(frozen=True)
class MarkerQuality:
    """Figures of one marker or track (see the module documentation)."""

    id: str
    labelled: bool
    completeness: float
    present: int
    measured: int
    predicted: int
    filled: int
    filled_spline: int
    filled_rigid: int
    gaps: int
    longest_gap_frames: int
    longest_gap_s: float
    fills: int
    residual_median_px: float
    cameras_median: float


@dataclass(frozen=True)
class Quality:
    """Quality figures of a take; :meth:`as_dict` is JSON-ready (NaN as null).

    Attributes
    ----------
    n_frames, n_markers, first_frame, frame_rate, duration_s
        The trajectories'.
    cameras : tuple of CameraQuality
        Rig order; empty without a reprojection.
    markers : tuple of MarkerQuality
        The trajectories' column order.
    events : dict
        ``splits``, ``unlabelled`` (from ``metadata["labelling"]``), ``ambiguities``
        (the tracker's), each a list of small dicts, and their counts.
    calibration : dict
        ``method`` and ``rms_px`` per camera (from whichever calibration step
        recorded them), ``wand_length_error_rms_mm``, the ``floor`` fit where known.
    warnings : tuple of str
        Plain sentences, most important first.
    warning_records : tuple of QualityWarning
        The same, with their kind and subject.
    settings : QualitySettings
    """

    n_frames: int
    n_markers: int
    first_frame: int
    frame_rate: float
    duration_s: float
    cameras: tuple[CameraQuality, ...]
    markers: tuple[MarkerQuality, ...]
    events: dict[str, Any]
    calibration: dict[str, Any]
    warnings: tuple[str, ...]
    warning_records: tuple[QualityWarning, ...]
    settings: QualitySettings = field(default_factory=QualitySettings)

    def camera(self, name: str) -> CameraQuality:
        """The figures of one camera by name."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r} (cameras: {[c.name for c in self.cameras]})")

    def marker(self, marker_id: str) -> MarkerQuality:
        """The figures of one marker by id."""
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(f"no marker {marker_id!r}")

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON types only: NaN and infinities become None."""
        return json_safe(asdict(self))


# ---------------------------------------------------------------------------- figures


def _runs(mask: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Start and stop (half-open) of the True runs of a 1-D mask."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def _nan_stat(values: NDArray[np.float64], what: str) -> float:
    v = values[np.isfinite(values)]
    if not len(v):
        return float("nan")
    if what == "median":
        return float(np.median(v))
    if what == "p95":
        return float(np.percentile(v, 95))
    return float(np.sqrt(np.mean(v * v)))


def _marker_figures(traj: Trajectories) -> tuple[MarkerQuality, ...]:
    out = []
    f_n = traj.n_frames
    for j, mid in enumerate(traj.marker_ids):
        st = traj.status[:, j]
        counts = np.bincount(st, minlength=len(Status))
        starts, stops = _runs(st == Status.MISSING)
        lengths = stops - starts
        filled_mask = (st == Status.FILLED_SPLINE) | (st == Status.FILLED_RIGID)
        fill_starts, _ = _runs(filled_mask)
        longest = int(lengths.max()) if len(lengths) else 0
        present = f_n - int(counts[Status.MISSING])
        cams = traj.n_cameras[:, j][st == Status.MEASURED]
        out.append(
            MarkerQuality(
                id=mid,
                labelled=bool(traj.labelled[j]),
                completeness=present / f_n if f_n else float("nan"),
                present=present,
                measured=int(counts[Status.MEASURED]),
                predicted=int(counts[Status.PREDICTED]),
                filled=int(counts[Status.FILLED_SPLINE] + counts[Status.FILLED_RIGID]),
                filled_spline=int(counts[Status.FILLED_SPLINE]),
                filled_rigid=int(counts[Status.FILLED_RIGID]),
                gaps=len(lengths),
                longest_gap_frames=longest,
                longest_gap_s=longest / traj.frame_rate,
                fills=len(fill_starts),
                residual_median_px=_nan_stat(traj.residual_px[:, j], "median"),
                cameras_median=float(np.median(cams)) if len(cams) else float("nan"),
            )
        )
    return tuple(out)


def _camera_figures(
    rep: ReprojectionSummary, present: NDArray[np.bool_]
) -> tuple[CameraQuality, ...]:
    out = []
    n_present = present.sum(axis=0)  # (M,)
    per_marker = rep.n_seen  # matched samples are present ones in the image
    for c, name in enumerate(rep.camera_names):
        total = int(rep.n_blobs[:, c].sum())
        n_matched = int(rep.residual_hist[c].sum())
        n_in = int(rep.n_in_image[c])
        seen = {
            mid: (float(per_marker[j, c] / n_present[j]) if n_present[j] else float("nan"))
            for j, mid in enumerate(rep.marker_ids)
        }
        out.append(
            CameraQuality(
                name=name,
                blobs=total,
                blobs_per_frame_median=float(np.median(rep.n_blobs[:, c]))
                if rep.n_blobs.shape[0]
                else float("nan"),
                explained_fraction=int(rep.n_explained[c]) / total if total else float("nan"),
                matched=n_matched,
                residual_median_px=rep.residual_stat(c, "median"),
                residual_p95_px=rep.residual_stat(c, "p95"),
                residual_rms_px=rep.residual_stat(c, "rms"),
                in_image=n_in,
                found_fraction=n_matched / n_in if n_in else float("nan"),
                marker_seen=seen,
            )
        )
    return tuple(out)


def _events(traj: Trajectories) -> dict[str, Any]:
    meta = traj.metadata
    lab = meta.get("labelling") or {}
    splits = [
        {k: s.get(k) for k in ("track", "frame", "name", "whole")} for s in lab.get("splits") or []
    ]
    unlabelled = [
        {k: u.get(k) for k in ("track", "samples", "reason")} for u in lab.get("unlabelled") or []
    ]
    ambiguities = [
        {k: a.get(k) for k in ("frame", "new_track", "candidates")}
        for a in meta.get("ambiguities") or []
    ]
    stitched = [{k: j.get(k) for k in ("track", "joined")} for j in meta.get("stitched") or []]
    return {
        "n_splits": len(splits),
        "n_unlabelled": len(unlabelled),
        "n_ambiguities": len(ambiguities),
        "n_stitched": len(stitched),
        "splits": splits,
        "unlabelled": unlabelled,
        "ambiguities": ambiguities,
        "stitched": stitched,
    }


def _per_camera_table(value: Any) -> dict[str, float] | None:
    if (
        isinstance(value, Mapping)
        and value
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value.values())
    ):
        return {str(k): float(v) for k, v in value.items()}
    return None


def _calibration_figures(rig: Rig | None, calibration: Mapping[str, Any] | None) -> dict[str, Any]:
    cal: Mapping[str, Any] | None = calibration
    if cal is None and rig is not None:
        cal = rig.metadata.get("calibration")
    if not isinstance(cal, Mapping) or not cal:
        return {}
    out: dict[str, Any] = {"method": cal.get("method", cal.get("stage"))}
    rms = _per_camera_table(cal.get("rms_px")) or _per_camera_table(cal.get("reprojection_rms_px"))
    if rms is None and isinstance(cal.get("cameras"), Mapping):  # intrinsics step
        table = {
            str(k): v.get("rms_px") for k, v in cal["cameras"].items() if isinstance(v, Mapping)
        }
        rms = _per_camera_table(table)
        out["method"] = out["method"] or "intrinsics"
    if rms is not None:
        out["rms_px"] = rms
    for key in ("wand_length_error_rms_mm", "wand_length_error_mean_mm", "reference_camera"):
        if key in cal:
            out[key] = cal[key]
    if isinstance(cal.get("weak_cameras"), list):
        out["weak_cameras"] = [str(c) for c in cal["weak_cameras"]]
    floor = cal.get("floor")
    if isinstance(floor, Mapping):
        out["floor"] = {k: floor[k] for k in ("method", "fit_rms_mm", "scale_ratio") if k in floor}
    return out


# ---------------------------------------------------------------------------- warnings


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _others_median(values: Sequence[float], i: int) -> float:
    rest = np.array([v for k, v in enumerate(values) if k != i and math.isfinite(v)])
    return float(np.median(rest)) if len(rest) else float("nan")


def _camera_warnings(
    cams: tuple[CameraQuality, ...],
    rep: ReprojectionSummary,
    labelled: NDArray[np.bool_],
    s: QualitySettings,
) -> list[QualityWarning]:
    out: list[QualityWarning] = []
    med = [c.residual_median_px if c.matched >= s.min_residuals else math.nan for c in cams]
    found = [c.found_fraction for c in cams]
    expl = [c.explained_fraction for c in cams]
    for i, cam in enumerate(cams):
        other = _others_median(med, i)
        m = med[i]
        if math.isfinite(m) and m >= s.residual_floor_px and math.isfinite(other):
            ratio = m / max(other, 1e-9)
            if ratio >= s.residual_ratio:
                out.append(
                    QualityWarning(
                        "camera_residual",
                        f"{cam.name}: median residual {m:.1f} px, {ratio:.0f}x the others' "
                        f"median ({other:.2f} px) — check its calibration or its lens",
                        camera=cam.name,
                    )
                )
                continue
        if math.isfinite(m) and m > s.residual_max_px:
            out.append(
                QualityWarning(
                    "camera_residual",
                    f"{cam.name}: median residual {m:.1f} px (over {s.residual_max_px:g} px) "
                    "— check its calibration or its lens",
                    camera=cam.name,
                )
            )
    for i, cam in enumerate(cams):
        other = _others_median(found, i)
        if (
            math.isfinite(found[i])
            and math.isfinite(other)
            and found[i] < s.min_found_ratio * other
        ):
            out.append(
                QualityWarning(
                    "camera_found",
                    f"{cam.name} found a blob for only {_pct(found[i])} of the markers that "
                    f"project into its image (the others {_pct(other)}) — has it moved, or is "
                    "its pose wrong?",
                    camera=cam.name,
                )
            )
    for i, cam in enumerate(cams):
        other = _others_median(expl, i)
        e = expl[i]
        if not math.isfinite(e):
            continue
        if e < s.min_explained or (math.isfinite(other) and e < s.min_explained_ratio * other):
            out.append(
                QualityWarning(
                    "camera_explained",
                    f"{cam.name} explains only {_pct(e)} of its blobs"
                    + (f" (the others {_pct(other)})" if math.isfinite(other) else "")
                    + " — reflections or a bad threshold?",
                    camera=cam.name,
                )
            )
    # A camera blind to one marker that every other camera sees.
    n_view, n_seen = rep.n_in_view, rep.n_seen  # (M, C)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n_view >= s.min_in_view_frames, n_seen / np.maximum(n_view, 1), np.nan)
    n_cam = share.shape[1]
    if n_cam >= 3:
        for j, mid in enumerate(rep.marker_ids):
            if not labelled[j]:
                continue
            for c in range(n_cam):
                v = share[j, c]
                if not (math.isfinite(v) and v <= s.marker_seen_max):
                    continue
                rest = np.delete(share[j], c)
                rest = rest[np.isfinite(rest)]
                if len(rest) >= 2 and rest.min() >= s.marker_seen_others:
                    out.append(
                        QualityWarning(
                            "camera_marker",
                            f"{rep.camera_names[c]} saw {mid} in {_pct(v)} of the frames it had "
                            f"it in view (the other cameras at least {_pct(float(rest.min()))})",
                            camera=rep.camera_names[c],
                            marker=mid,
                        )
                    )
    return out


def _marker_warnings(
    markers: tuple[MarkerQuality, ...], s: QualitySettings, frame_rate: float
) -> list[QualityWarning]:
    out: list[QualityWarning] = []
    for m in markers:
        if not m.labelled:
            continue
        if m.present == 0:
            out.append(
                QualityWarning("marker_completeness", f"{m.id} was never found", marker=m.id)
            )
        elif m.completeness < s.min_completeness:
            out.append(
                QualityWarning(
                    "marker_completeness",
                    f"{m.id} is {_pct(m.completeness)} complete ({m.gaps} gap"
                    f"{'s' if m.gaps != 1 else ''}, longest {m.longest_gap_s:.1f} s)",
                    marker=m.id,
                )
            )
        elif m.longest_gap_s > s.max_gap_s:
            out.append(
                QualityWarning(
                    "marker_gap",
                    f"{m.id} has a gap of {m.longest_gap_s:.1f} s ({m.longest_gap_frames} frames)",
                    marker=m.id,
                )
            )
    return out


def _event_warnings(
    events: dict[str, Any], markers: tuple[MarkerQuality, ...]
) -> list[QualityWarning]:
    out: list[QualityWarning] = []
    labelled_any = any(m.labelled for m in markers)
    n_unl = sum(1 for m in markers if not m.labelled and m.present)
    if labelled_any and n_unl:
        samples = sum(m.present for m in markers if not m.labelled)
        out.append(
            QualityWarning(
                "unlabelled",
                f"{n_unl} track{'s' if n_unl != 1 else ''} ({samples} samples) stayed unlabelled",
            )
        )
    if events["n_splits"]:
        names = sorted({str(s["name"]) for s in events["splits"] if s.get("name")})
        out.append(
            QualityWarning(
                "identity",
                f"the labeller cut {events['n_splits']} track"
                f"{'s' if events['n_splits'] != 1 else ''} where they broke the subject model"
                + (
                    f" ({', '.join(names[:8])}{', ...' if len(names) > 8 else ''})" if names else ""
                ),
            )
        )
    if events["n_ambiguities"]:
        frames = [str(a["frame"]) for a in events["ambiguities"]]
        out.append(
            QualityWarning(
                "identity",
                f"{events['n_ambiguities']} undecidable re-identification"
                f"{'s' if events['n_ambiguities'] != 1 else ''} in tracking (frame"
                f"{'s' if len(frames) != 1 else ''} {', '.join(frames[:8])}"
                f"{', ...' if len(frames) > 8 else ''}): check the identity there",
            )
        )
    return out


def _calibration_warnings(cal: dict[str, Any], s: QualitySettings) -> list[QualityWarning]:
    out = []
    rms = cal.get("rms_px") or {}
    names = list(rms)
    values = [float(rms[n]) for n in names]
    for i, name in enumerate(names):
        other = _others_median(values, i)
        v = values[i]
        if (
            math.isfinite(v)
            and math.isfinite(other)
            and v >= s.residual_floor_px
            and v >= s.residual_ratio * max(other, 1e-9)
        ):
            out.append(
                QualityWarning(
                    "calibration",
                    f"{name}: calibration RMS {v:.2f} px, {v / max(other, 1e-9):.0f}x the "
                    f"others' median ({other:.2f} px)",
                    camera=name,
                )
            )
    for name in cal.get("weak_cameras") or []:
        out.append(
            QualityWarning(
                "calibration",
                f"{name} is weakly linked to the other cameras in the calibration",
                camera=name,
            )
        )
    return out


def _fold(records: list[QualityWarning], limit: int) -> list[QualityWarning]:
    out: list[QualityWarning] = []
    by_kind: dict[str, int] = {}
    extra: dict[str, int] = {}
    for r in records:
        by_kind[r.kind] = by_kind.get(r.kind, 0) + 1
        if by_kind[r.kind] <= limit:
            out.append(r)
        else:
            extra[r.kind] = extra.get(r.kind, 0) + 1
    for kind, n in extra.items():
        out.append(
            QualityWarning(kind, f"... and {n} more warning{'s' if n != 1 else ''} like these")
        )
    return out


# ---------------------------------------------------------------------------- assess


def assess(
    traj: Trajectories,
    rig: Rig | None = None,
    blobs: Blobs | None = None,
    *,
    reprojection: Reprojection | ReprojectionSummary | None = None,
    calibration: Mapping[str, Any] | None = None,
    settings: QualitySettings | None = None,
    gate_px: float = 3.0,
) -> Quality:
    """Quality figures and warnings of a reconstructed take.

    Parameters
    ----------
    traj : Trajectories
        Tracks or labelled markers.
    rig, blobs : optional
        With both (and no ``reprojection``), :func:`reproject` is run with
        ``gate_px``. Without a reprojection there are no camera figures.
    reprojection : Reprojection or ReprojectionSummary, optional
        Made by :func:`reproject` (or :func:`summarise_reprojection`) from these
        trajectories.
    calibration : mapping, optional
        Calibration figures; default ``rig.metadata["calibration"]``.
    settings : QualitySettings, optional

    Returns
    -------
    Quality
    """
    s = settings or QualitySettings()
    if reprojection is None and rig is not None and blobs is not None:
        reprojection = reproject(traj, rig, blobs, gate_px=gate_px)
    if reprojection is not None and (
        reprojection.marker_ids != traj.marker_ids
        or reprojection.first_frame != traj.first_frame
        or reprojection.matched.shape[0] != traj.n_frames
    ):
        raise QualityError(
            "the reprojection was made from other trajectories (markers or frames differ)"
        )
    markers = _marker_figures(traj)
    present = traj.present
    summary = (
        summarise(reprojection, present) if isinstance(reprojection, Reprojection) else reprojection
    )
    cameras = _camera_figures(summary, present) if summary is not None else ()
    events = _events(traj)
    cal = _calibration_figures(rig, calibration)
    records: list[QualityWarning] = []
    if summary is not None:
        records += _camera_warnings(cameras, summary, traj.labelled, s)
    records += _calibration_warnings(cal, s)
    records += _marker_warnings(markers, s, traj.frame_rate)
    records += _event_warnings(events, markers)
    records = _fold(records, s.max_warnings_per_kind)
    return Quality(
        n_frames=traj.n_frames,
        n_markers=traj.n_markers,
        first_frame=traj.first_frame,
        frame_rate=traj.frame_rate,
        duration_s=traj.n_frames / traj.frame_rate,
        cameras=cameras,
        markers=markers,
        events=events,
        calibration=cal,
        warnings=tuple(r.text for r in records),
        warning_records=tuple(records),
        settings=s,
    )
