"""The records of an evaluation: its settings, the scores and their plain-text summaries.

Every score is a frozen dataclass; most have ``as_dict()`` (JSON-friendly,
NaN as ``None``) and the take-level ones ``summary()`` (a plain-text table).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8, I8


@dataclass(frozen=True)
class EvalSettings:
    """Parameters of the evaluation.

    Attributes
    ----------
    gate_mm : float
        Largest distance between a found and a true position that can be a
        match, mm (default 15).
    measured_only : bool
        :func:`evaluate_trajectories` only: score only MEASURED found samples
        (PREDICTED and FILLED ones are ignored, neither matched nor false).
    """

    gate_mm: float = 15.0
    measured_only: bool = False

    def __post_init__(self) -> None:
        if not (
            isinstance(self.gate_mm, int | float)
            and math.isfinite(self.gate_mm)
            and self.gate_mm > 0
        ):
            raise ValueError(f"gate_mm: must be a positive number of mm, got {self.gate_mm!r}")


def jsonable(value: Any, details: bool) -> Any:
    """``value`` in plain JSON types: records by their ``as_dict()``, NaN as None."""
    if hasattr(value, "as_dict"):
        return value.as_dict()
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return [jsonable(v, details) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, details) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [jsonable(v, details) for v in value]
    return value


def dataclass_dict(obj: Any, details: bool = False, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """The fields of a dataclass (less ``skip``) as a JSON-friendly dict."""
    return {
        f.name: jsonable(getattr(obj, f.name), details) for f in fields(obj) if f.name not in skip
    }


class JsonRecord:
    """Gives a dataclass record ``as_dict()``: its fields, JSON-friendly (NaN as None)."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (NaN as None)."""
        return dataclass_dict(self)


def pct(x: float) -> str:
    """A share as ``' 12.34 %'``; ``'   n/a'`` when not finite."""
    return "   n/a" if not math.isfinite(x) else f"{100.0 * x:6.2f} %"


@dataclass(frozen=True)
class ErrorStats(JsonRecord):
    """Distribution of position errors, mm (NaN when there are none)."""

    n: int
    median_mm: float
    mean_mm: float
    rms_mm: float
    p95_mm: float
    max_mm: float

    @classmethod
    def from_errors(cls, errors_mm: ArrayLike) -> ErrorStats:
        """Statistics of ``(N,)`` errors in mm."""
        e = np.asarray(errors_mm, dtype=np.float64).ravel()
        if not len(e):
            return cls(0, math.nan, math.nan, math.nan, math.nan, math.nan)
        return cls(
            n=len(e),
            median_mm=float(np.median(e)),
            mean_mm=float(np.mean(e)),
            rms_mm=float(np.sqrt(np.mean(e * e))),
            p95_mm=float(np.percentile(e, 95)),
            max_mm=float(np.max(e)),
        )

    def line(self) -> str:
        """``median 1.20  mean 1.35  rms 1.50  p95 2.80  max 9.10`` (mm)."""
        if not self.n:
            return "no matches"
        return (
            f"median {self.median_mm:.2f}  mean {self.mean_mm:.2f}  rms {self.rms_mm:.2f}  "
            f"p95 {self.p95_mm:.2f}  max {self.max_mm:.2f}"
        )


@dataclass(frozen=True)
class RigidAlignment(JsonRecord):
    """The rigid motion that best maps found positions onto true ones (least squares).

    ``p_truth = R_truth_from_found @ p_found + t_truth_from_found`` (metres).
    ``ok`` is False when fewer than 3 non-collinear pairs fix the rotation; then
    the alignment is a pure translation (of the centroids), or the identity
    without pairs.
    """

    R_truth_from_found: tuple[tuple[float, ...], ...]
    t_truth_from_found_mm: tuple[float, ...]
    angle_deg: float
    translation_mm: float
    n_pairs: int
    ok: bool

    @property
    def R(self) -> F8:
        """(3, 3) rotation matrix."""
        return np.array(self.R_truth_from_found, dtype=np.float64)

    @property
    def t_m(self) -> F8:
        """(3,) translation, metres."""
        return np.array(self.t_truth_from_found_mm, dtype=np.float64) / 1000.0

    def apply(self, points_world: ArrayLike) -> F8:
        """Move ``(N, 3)`` found positions (metres) into the truth's frame."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return np.asarray(p @ self.R.T + self.t_m)


@dataclass(frozen=True, eq=False)
class FrameCounts:
    """Per-frame counts for plots; every array is ``(F,) int64``, one entry per scored frame."""

    frames: I8
    n_expected: I8
    n_matched: I8
    n_missed: I8
    n_extra: I8
    n_false: I8
    n_found: I8

    def as_dict(self, details: bool = True) -> dict[str, Any]:
        """Lists of ints."""
        return dataclass_dict(self)


@dataclass(frozen=True)
class StatusScore(JsonRecord):
    """Figures of the found samples of one status (or a group of statuses).

    ``completeness`` is matched expected marker-frames of this status over *all*
    expected marker-frames, so the statuses' completeness adds up to the total.
    """

    n_found: int
    n_matched: int
    n_extra: int
    n_false: int
    completeness: float
    error_world: ErrorStats
    error_aligned: ErrorStats


@dataclass(frozen=True)
class TrackIdentity(JsonRecord):
    """The true marker a found track matches most (``truth_id`` None if never matched)."""

    found_id: str
    truth_id: str | None
    n_matched: int
    purity: float


@dataclass(frozen=True)
class SwapEvent(JsonRecord):
    """A found track that jumped from one true marker to another at ``frame``."""

    frame: int
    found_id: str
    from_truth: str
    to_truth: str


@dataclass(frozen=True, eq=False)
class MatchCounts:
    """The counts both scores share: found against expected, matched, missed, extra, false.

    ``n_matched + n_missed == n_expected`` and ``n_matched + n_extra + n_false
    == n_found``; ``completeness`` is ``n_matched / n_expected`` and
    ``false_rate`` is ``n_false / n_found`` (NaN when the count is 0).
    """

    n_found: int
    n_expected: int
    n_matched: int
    n_missed: int
    n_extra: int
    n_false: int
    completeness: float
    false_rate: float

    @staticmethod
    def fields_from(
        n_found: int, n_expected: int, n_matched: int, n_extra: int, n_false: int
    ) -> dict[str, Any]:
        """The counts' fields, with the misses and both shares worked out, as keywords."""
        return {
            "n_found": n_found,
            "n_expected": n_expected,
            "n_matched": n_matched,
            "n_missed": n_expected - n_matched,
            "n_extra": n_extra,
            "n_false": n_false,
            "completeness": n_matched / n_expected if n_expected else math.nan,
            "false_rate": n_false / n_found if n_found else math.nan,
        }


@dataclass(frozen=True, eq=False)
class PointScore(MatchCounts):
    """Found 3D points against ground-truth trajectories.

    Attributes
    ----------
    n_frames : frames scored (those the truth covers).
    n_found : found points in those frames; ``n_outside`` more lie in frames
        the truth does not cover (not scored).
    n_expected, n_matched, n_missed : expected true marker-frames, those matched,
        those not matched (``n_matched + n_missed == n_expected``).
    n_extra : found points matched to true markers that were not expected.
    n_false : found points matched to nothing (``n_matched + n_extra + n_false == n_found``).
    completeness : ``n_matched / n_expected``; false_rate : ``n_false / n_found``.
    error_world, error_aligned : position errors over all matches, mm.
    alignment : the rigid alignment of found onto truth over all matches.
    per_frame : per-frame counts.
    """

    settings: EvalSettings
    n_frames: int
    n_outside: int
    error_world: ErrorStats
    error_aligned: ErrorStats
    alignment: RigidAlignment
    per_frame: FrameCounts

    def as_dict(self, details: bool = False) -> dict[str, Any]:
        """JSON-friendly dict; ``per_frame`` only with ``details``."""
        out = dataclass_dict(self, details, skip=("settings", "per_frame"))
        out["settings"] = {"gate_mm": float(self.settings.gate_mm)}
        if details:
            out["per_frame"] = self.per_frame.as_dict()
        return out

    def summary(self) -> str:
        """A short plain-text table."""
        a = self.alignment
        lines = [
            f"points vs truth: {self.n_frames} frames, gate {self.settings.gate_mm:g} mm",
            f"  completeness        {pct(self.completeness)}  "
            f"({self.n_matched} of {self.n_expected} expected marker-frames)",
            f"  false points        {pct(self.false_rate)}  "
            f"({self.n_false} of {self.n_found} found)",
            f"  extra (unexpected)  {self.n_extra:8d}",
            f"  error world   [mm]  {self.error_world.line()}",
            f"  error aligned [mm]  {self.error_aligned.line()}",
            f"  alignment           {a.angle_deg:.4f} deg, {a.translation_mm:.2f} mm"
            + ("" if a.ok else " (rotation not determined)"),
        ]
        if self.n_outside:
            lines.append(f"  outside truth       {self.n_outside:8d} found points not scored")
        return "\n".join(lines)


@dataclass(frozen=True, eq=False)
class TrackScore(MatchCounts):
    """Found trajectories against ground-truth trajectories.

    Counts as in :class:`PointScore`, over samples (track-frames) in the frames
    both cover. Also: ``by_status`` (MEASURED, PREDICTED, FILLED_SPLINE,
    FILLED_RIGID and FILLED = both fills), identity swaps (``n_swaps``, per
    found track, and each event), fragments (per true marker), label accuracy
    where both sides are labelled (NaN when no sample can be checked), and the
    dominant true marker of each found track.
    """

    settings: EvalSettings
    first_frame: int
    n_frames: int
    by_status: Mapping[str, StatusScore]
    n_swaps: int
    swaps_per_track: Mapping[str, int]
    swap_events: tuple[SwapEvent, ...]
    n_fragments: int
    fragments_per_marker: Mapping[str, int]
    error_world: ErrorStats
    error_aligned: ErrorStats
    alignment: RigidAlignment
    label_accuracy: float
    n_label_checked: int
    n_label_wrong: int
    n_label_unnamed: int
    identities: tuple[TrackIdentity, ...]
    per_frame: FrameCounts

    def as_dict(self, details: bool = False) -> dict[str, Any]:
        """JSON-friendly dict; ``per_frame`` and ``swap_events`` only with ``details``."""
        out = dataclass_dict(self, details, skip=("settings", "per_frame", "swap_events"))
        out["settings"] = {
            "gate_mm": float(self.settings.gate_mm),
            "measured_only": bool(self.settings.measured_only),
        }
        if details:
            out["per_frame"] = self.per_frame.as_dict()
            out["swap_events"] = [e.as_dict() for e in self.swap_events]
        return out

    def summary(self) -> str:
        """A short plain-text table."""
        a = self.alignment
        last = self.first_frame + self.n_frames - 1
        lines = [
            f"trajectories vs truth: frames {self.first_frame}..{last}, "
            f"gate {self.settings.gate_mm:g} mm"
            + (", measured samples only" if self.settings.measured_only else ""),
            f"  completeness        {pct(self.completeness)}  "
            f"({self.n_matched} of {self.n_expected} expected marker-frames)",
        ]
        for name, s in self.by_status.items():
            if s.n_found:
                lines.append(
                    f"    {name:<16}  {pct(s.completeness)}  ({s.n_matched} matched, "
                    f"{s.n_false} false, error median {s.error_world.median_mm:.2f} mm)"
                )
        worst = sorted(((n, k) for k, n in self.swaps_per_track.items() if n), reverse=True)[:5]
        lines += [
            f"  false samples       {pct(self.false_rate)}  "
            f"({self.n_false} of {self.n_found} found)",
            f"  identity swaps      {self.n_swaps:8d}"
            + (f"  (most: {', '.join(f'{k} {n}' for n, k in worst)})" if worst else ""),
            f"  fragments           {self.n_fragments:8d}",
            f"  error world   [mm]  {self.error_world.line()}",
            f"  error aligned [mm]  {self.error_aligned.line()}",
            f"  alignment           {a.angle_deg:.4f} deg, {a.translation_mm:.2f} mm"
            + ("" if a.ok else " (rotation not determined)"),
        ]
        if self.n_label_checked:
            lines.append(
                f"  label accuracy      {pct(self.label_accuracy)}  "
                f"({self.n_label_wrong} of {self.n_label_checked} samples wrongly named)"
            )
        return "\n".join(lines)


@dataclass(frozen=True)
class GroupingScore:
    """Correspondence against the truth of every blob (synthetic observations).

    Attributes
    ----------
    share : grouped / expected (NaN when nothing is expected).
    n_expected : marker-frames seen by two or more cameras (in the frames scored).
    n_grouped : of those, the ones that some point's blobs all belong to.
    n_points : points scored.
    n_mixed : points whose blobs belong to no one marker in common (blobs of two markers).
    n_false : points with a blob of no marker at all (false blobs, reflections).
    n_duplicate : points whose marker another point of the frame already grouped.
    """

    share: float
    n_expected: int
    n_grouped: int
    n_points: int
    n_mixed: int
    n_false: int
    n_duplicate: int


@dataclass(frozen=True)
class LabelScore(JsonRecord):
    """Named samples against named truth (labelling).

    Attributes
    ----------
    agreement : agreeing / both (NaN when no name is in both): of the samples
        where the found and the true trajectories both have a marker of that
        name, the share within the gate of each other.
    n_both : such samples.
    n_agree : of those, within ``gate_mm``.
    n_named : found samples with a name of the truth (the samples scored below).
    n_wrong : named samples nearer (within the gate) to another true marker
        than to their own name's: a wrong label.
    n_unmatched : named samples within the gate of no true marker.
    wrong_by_marker : name -> wrong samples, for names with any.
    n_unlabelled : samples of unlabelled columns that sit on a true marker
        (within the gate): markers left without a name.
    """

    agreement: float
    n_both: int
    n_agree: int
    n_named: int
    n_wrong: int
    n_unmatched: int
    wrong_by_marker: dict[str, int]
    n_unlabelled: int
