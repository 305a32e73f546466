"""The figures of a take's quality, per camera and per marker, its events and calibration.

See :mod:`opticap.outputs.quality` for what each figure means.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from opticap.model.arrays import B1, F8
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs.reprojection import ReprojectionSummary
from opticap.tracking.gapfill import true_runs

if TYPE_CHECKING:
    from opticap.model.rig import Rig

__all__ = [
    "CameraQuality",
    "MarkerQuality",
    "calibration_figures",
    "camera_figures",
    "event_records",
    "marker_figures",
]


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


def _nan_stat(values: F8, what: str) -> float:
    v = values[np.isfinite(values)]
    if not len(v):
        return float("nan")
    if what == "median":
        return float(np.median(v))
    if what == "p95":
        return float(np.percentile(v, 95))
    return float(np.sqrt(np.mean(v * v)))


def marker_figures(traj: Trajectories) -> tuple[MarkerQuality, ...]:
    out = []
    f_n = traj.n_frames
    for j, mid in enumerate(traj.marker_ids):
        st = traj.status[:, j]
        counts = np.bincount(st, minlength=len(Status))
        starts, stops = true_runs(st == Status.MISSING)
        lengths = stops - starts
        filled_mask = (st == Status.FILLED_SPLINE) | (st == Status.FILLED_RIGID)
        fill_starts, _ = true_runs(filled_mask)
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


def camera_figures(rep: ReprojectionSummary, present: B1) -> tuple[CameraQuality, ...]:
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


def event_records(traj: Trajectories) -> dict[str, Any]:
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
    rejoined = [
        {k: j[k] for k in ("frame", "track", "joined", "dropped_samples") if k in j}
        for j in meta.get("rejoined") or []
    ]
    return {
        "n_splits": len(splits),
        "n_unlabelled": len(unlabelled),
        "n_ambiguities": len(ambiguities),
        "n_stitched": len(stitched),
        "n_rejoined": sum("joined" in j for j in rejoined),
        "splits": splits,
        "unlabelled": unlabelled,
        "ambiguities": ambiguities,
        "stitched": stitched,
        "rejoined": rejoined,
        # Samples cut from tracks' ends (opticap.tracking.tails): a lost track's
        # short last return, and runs' edge frames that were another marker's.
        "short_ends_cut": int(meta.get("short_ends_cut") or 0),
        "wrong_edges_cut": int(meta.get("wrong_edges_cut") or 0),
    }


def _per_camera_table(value: Any) -> dict[str, float] | None:
    if (
        isinstance(value, Mapping)
        and value
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value.values())
    ):
        return {str(k): float(v) for k, v in value.items()}
    return None


def calibration_figures(rig: Rig | None, calibration: Mapping[str, Any] | None) -> dict[str, Any]:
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
