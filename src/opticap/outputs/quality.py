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

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from opticap.fileio import json_safe
from opticap.model.trajectories import Trajectories
from opticap.outputs.quality_figures import (
    CameraQuality,
    MarkerQuality,
    calibration_figures,
    camera_figures,
    event_records,
    marker_figures,
)
from opticap.outputs.quality_warnings import (
    QualitySettings,
    QualityWarning,
    calibration_warnings,
    camera_warnings,
    event_warnings,
    fold,
    marker_warnings,
)
from opticap.outputs.reprojection import RESIDUAL_BIN_PX as RESIDUAL_BIN_PX
from opticap.outputs.reprojection import QualityError as QualityError
from opticap.outputs.reprojection import (
    Reprojection,
    ReprojectionSummary,
    cameras_seen,
    reproject,
    summarise,
    summarise_reprojection,
)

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
    markers = marker_figures(traj)
    present = traj.present
    summary = (
        summarise(reprojection, present) if isinstance(reprojection, Reprojection) else reprojection
    )
    cameras = camera_figures(summary, present) if summary is not None else ()
    events = event_records(traj)
    cal = calibration_figures(rig, calibration)
    records: list[QualityWarning] = []
    if summary is not None:
        records += camera_warnings(cameras, summary, traj.labelled, s)
    records += calibration_warnings(cal, s)
    records += marker_warnings(markers, s, traj.frame_rate)
    records += event_warnings(events, markers)
    records = fold(records, s.max_warnings_per_kind)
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
