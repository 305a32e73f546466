"""The warnings of a take's quality in plain words, and the thresholds that raise them.

Each warning is a sentence naming cameras by their rig name and markers by
their id (a :class:`QualityWarning`), most important first; sentences of one
kind beyond :attr:`QualitySettings.max_warnings_per_kind` are folded into one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from opticap.model.arrays import B1
from opticap.outputs.quality_figures import CameraQuality, MarkerQuality
from opticap.outputs.reprojection import ReprojectionSummary

__all__ = [
    "QualitySettings",
    "QualityWarning",
    "calibration_warnings",
    "camera_warnings",
    "event_warnings",
    "fold",
    "marker_warnings",
]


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


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _others_median(values: Sequence[float], i: int) -> float:
    rest = np.array([v for k, v in enumerate(values) if k != i and math.isfinite(v)])
    return float(np.median(rest)) if len(rest) else float("nan")


def camera_warnings(
    cams: tuple[CameraQuality, ...], rep: ReprojectionSummary, labelled: B1, s: QualitySettings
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


def marker_warnings(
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


def event_warnings(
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


def calibration_warnings(cal: dict[str, Any], s: QualitySettings) -> list[QualityWarning]:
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


def fold(records: list[QualityWarning], limit: int) -> list[QualityWarning]:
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
