"""Scores of found 3D points or trajectories against ground truth.

One matching rule everywhere (:func:`match_frame`): in each frame, found
positions are assigned one-to-one to true marker positions by
``scipy.optimize.linear_sum_assignment`` on Euclidean distance, where pairs
farther apart than the gate (:attr:`EvalSettings.gate_mm`) are forbidden. The
assignment therefore makes as many gated matches as possible and, among those,
minimises the total distance; pairs beyond the gate are never matches.

Which true markers count:

- a true marker that is NaN in a frame is not expected there (and cannot be matched);
- with an ``expected`` mask ``(F, M) bool`` (for example "seen by >= 2 cameras"),
  a finite true marker that is not expected can still be matched, but such a
  match is counted as ``extra`` (neither a hit nor a false point), and the
  marker is not a miss when nothing matches it.

Definitions (counts over marker-frames):

- completeness = matched expected / expected;
- false = found positions matched to no true marker; false rate = false / found;
- position errors in mm over every match (hits and extras), in the world frame
  and after the best rigid alignment (Kabsch, no scale) of all matched found
  positions of the take onto their true positions;
- identity swap (trajectories): a found track, matched to true marker A in some
  frame, is next matched (in a later frame, gaps allowed) to a different true
  marker B. Two tracks that exchange markers make two swap events, one per track;
- fragment: a true marker's matched found track changes to another track
  (a swap of two tracks also makes one fragment per true marker involved).

The scores are frozen dataclasses with ``as_dict()`` (JSON-friendly, NaN as
``None``) and ``summary()`` (a plain-text table). Nothing here prints.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from opticap.errors import OpticapError
from opticap.model.markerset import MarkerSet
from opticap.model.points import Points
from opticap.model.trajectories import Status, Trajectories

__all__ = [
    "ErrorStats",
    "EvalSettings",
    "FrameCounts",
    "GroupingScore",
    "LabelScore",
    "PointScore",
    "RigidAlignment",
    "StatusScore",
    "SwapEvent",
    "TrackIdentity",
    "TrackScore",
    "evaluate_grouping",
    "evaluate_labels",
    "evaluate_points",
    "evaluate_trajectories",
    "label_breaks",
    "match_frame",
    "rigid_align",
]

logger = logging.getLogger(__name__)

_FILLED = (Status.FILLED_SPLINE, Status.FILLED_RIGID)
_SCORED_STATUSES = (Status.MEASURED, Status.PREDICTED, Status.FILLED_SPLINE, Status.FILLED_RIGID)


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


# ---------------------------------------------------------------------------- results


def _jsonable(value: Any, details: bool) -> Any:
    if hasattr(value, "as_dict"):
        return value.as_dict()
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return [_jsonable(v, details) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, details) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_jsonable(v, details) for v in value]
    return value


def _dataclass_dict(obj: Any, details: bool = False, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    return {
        f.name: _jsonable(getattr(obj, f.name), details) for f in fields(obj) if f.name not in skip
    }


@dataclass(frozen=True)
class ErrorStats:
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

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (NaN as None)."""
        return _dataclass_dict(self)

    def line(self) -> str:
        """``median 1.20  mean 1.35  rms 1.50  p95 2.80  max 9.10`` (mm)."""
        if not self.n:
            return "no matches"
        return (
            f"median {self.median_mm:.2f}  mean {self.mean_mm:.2f}  rms {self.rms_mm:.2f}  "
            f"p95 {self.p95_mm:.2f}  max {self.max_mm:.2f}"
        )


@dataclass(frozen=True)
class RigidAlignment:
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
    def R(self) -> NDArray[np.float64]:
        """(3, 3) rotation matrix."""
        return np.array(self.R_truth_from_found, dtype=np.float64)

    @property
    def t_m(self) -> NDArray[np.float64]:
        """(3,) translation, metres."""
        return np.array(self.t_truth_from_found_mm, dtype=np.float64) / 1000.0

    def apply(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """Move ``(N, 3)`` found positions (metres) into the truth's frame."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return np.asarray(p @ self.R.T + self.t_m)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return _dataclass_dict(self)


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


@dataclass(frozen=True, eq=False)
class FrameCounts:
    """Per-frame counts for plots; every array is ``(F,) int64``, one entry per scored frame."""

    frames: NDArray[np.int64]
    n_expected: NDArray[np.int64]
    n_matched: NDArray[np.int64]
    n_missed: NDArray[np.int64]
    n_extra: NDArray[np.int64]
    n_false: NDArray[np.int64]
    n_found: NDArray[np.int64]

    def as_dict(self, details: bool = True) -> dict[str, Any]:
        """Lists of ints."""
        return _dataclass_dict(self)


@dataclass(frozen=True)
class StatusScore:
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

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return _dataclass_dict(self)


@dataclass(frozen=True)
class TrackIdentity:
    """The true marker a found track matches most (``truth_id`` None if never matched)."""

    found_id: str
    truth_id: str | None
    n_matched: int
    purity: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return _dataclass_dict(self)


@dataclass(frozen=True)
class SwapEvent:
    """A found track that jumped from one true marker to another at ``frame``."""

    frame: int
    found_id: str
    from_truth: str
    to_truth: str

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return _dataclass_dict(self)


def _pct(x: float) -> str:
    return "   n/a" if not math.isfinite(x) else f"{100.0 * x:6.2f} %"


@dataclass(frozen=True, eq=False)
class PointScore:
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
    n_found: int
    n_outside: int
    n_expected: int
    n_matched: int
    n_missed: int
    n_extra: int
    n_false: int
    completeness: float
    false_rate: float
    error_world: ErrorStats
    error_aligned: ErrorStats
    alignment: RigidAlignment
    per_frame: FrameCounts

    def as_dict(self, details: bool = False) -> dict[str, Any]:
        """JSON-friendly dict; ``per_frame`` only with ``details``."""
        out = _dataclass_dict(self, details, skip=("settings", "per_frame"))
        out["settings"] = {"gate_mm": float(self.settings.gate_mm)}
        if details:
            out["per_frame"] = self.per_frame.as_dict()
        return out

    def summary(self) -> str:
        """A short plain-text table."""
        a = self.alignment
        lines = [
            f"points vs truth: {self.n_frames} frames, gate {self.settings.gate_mm:g} mm",
            f"  completeness        {_pct(self.completeness)}  "
            f"({self.n_matched} of {self.n_expected} expected marker-frames)",
            f"  false points        {_pct(self.false_rate)}  "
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
class TrackScore:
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
    n_found: int
    n_expected: int
    n_matched: int
    n_missed: int
    n_extra: int
    n_false: int
    completeness: float
    false_rate: float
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
        out = _dataclass_dict(self, details, skip=("settings", "per_frame", "swap_events"))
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
            f"  completeness        {_pct(self.completeness)}  "
            f"({self.n_matched} of {self.n_expected} expected marker-frames)",
        ]
        for name, s in self.by_status.items():
            if s.n_found:
                lines.append(
                    f"    {name:<16}  {_pct(s.completeness)}  ({s.n_matched} matched, "
                    f"{s.n_false} false, error median {s.error_world.median_mm:.2f} mm)"
                )
        worst = sorted(((n, k) for k, n in self.swaps_per_track.items() if n), reverse=True)[:5]
        lines += [
            f"  false samples       {_pct(self.false_rate)}  "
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
                f"  label accuracy      {_pct(self.label_accuracy)}  "
                f"({self.n_label_wrong} of {self.n_label_checked} samples wrongly named)"
            )
        return "\n".join(lines)


# ---------------------------------------------------------------------------- matching


def match_frame(
    found_world: ArrayLike, truth_world: ArrayLike, gate_mm: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Gated one-to-one assignment of found to true positions in one frame.

    Parameters
    ----------
    found_world : (n, 3) float, metres
    truth_world : (m, 3) float, metres; rows with NaN are never matched.
    gate_mm : float
        Pairs farther apart than this are never matched.

    Returns
    -------
    i_found, i_truth : (K,) int64
        Matched rows, sorted by ``i_found``.
    distance_mm : (K,) float64
        Their distances, mm, each ``<= gate_mm``.

    Notes
    -----
    Distances above the gate get a cost larger than any sum of gated
    distances, so the assignment first maximises the number of matches within
    the gate and then minimises their total distance.

    Examples
    --------
    >>> i, j, d = match_frame([[0, 0, 0], [1, 0, 0]], [[1.005, 0, 0], [0, 0, 0.002]], 15.0)
    >>> i.tolist(), j.tolist(), np.round(d, 6).tolist()
    ([0, 1], [1, 0], [2.0, 5.0])
    """
    f = np.asarray(found_world, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(truth_world, dtype=np.float64).reshape(-1, 3)
    empty = np.zeros(0, dtype=np.int64)
    if not len(f) or not len(t):
        return empty, empty.copy(), np.zeros(0)
    d = np.sqrt(((f[:, None, :] - t[None, :, :]) ** 2).sum(axis=2)) * 1000.0
    allowed = d <= gate_mm  # False for NaN
    if not allowed.any():
        return empty, empty.copy(), np.zeros(0)
    forbidden = (gate_mm + 1.0) * (min(d.shape) + 1)
    cost = np.where(allowed, d, forbidden)
    rows, cols = linear_sum_assignment(cost)
    keep = allowed[rows, cols]
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64), d[rows[keep], cols[keep]]


def _check_expected(expected: ArrayLike | None, truth: Trajectories) -> NDArray[np.bool_]:
    finite = ~np.isnan(truth.positions[:, :, 0])
    if expected is None:
        return finite
    exp = np.asarray(expected)
    shape = (truth.n_frames, truth.n_markers)
    if exp.shape != shape:
        raise ValueError(
            f"expected: must have the truth's shape {shape} (frames, markers), got {exp.shape}"
        )
    if exp.dtype != np.bool_:
        raise ValueError(f"expected: must be boolean, got dtype {exp.dtype}")
    return finite & exp


def _errors_after(
    alignment: RigidAlignment, found: NDArray[np.float64], true: NDArray[np.float64]
) -> NDArray[np.float64]:
    if not len(found):
        return np.zeros(0)
    return np.asarray(np.linalg.norm(alignment.apply(found) - true, axis=1) * 1000.0)


def evaluate_points(
    found: Points,
    truth: Trajectories,
    settings: EvalSettings | None = None,
    expected: ArrayLike | None = None,
) -> PointScore:
    """Score per-frame 3D points against ground-truth trajectories.

    Parameters
    ----------
    found : Points
        Frames are take frame numbers, aligned with ``truth`` by number.
    truth : Trajectories
        True positions; NaN where a marker is not expected.
    settings : EvalSettings, optional
        Default ``EvalSettings()`` (15 mm gate).
    expected : (F, M) bool, optional
        Truth-shaped mask of the true marker-frames that should be found.

    Returns
    -------
    PointScore
    """
    settings = EvalSettings() if settings is None else settings
    if not isinstance(found, Points):
        raise TypeError(f"found: expected Points, got {type(found).__name__}")
    if not isinstance(truth, Trajectories):
        raise TypeError(f"truth: expected Trajectories, got {type(truth).__name__}")
    exp = _check_expected(expected, truth)
    n_rows = truth.n_frames
    t0 = truth.first_frame
    inside = (found.frame >= t0) & (found.frame < t0 + n_rows)
    n_outside = int(np.count_nonzero(~inside))
    if n_outside:
        logger.warning(
            "%d found points lie in frames that the truth (%d..%d) does not cover; not scored",
            n_outside,
            t0,
            t0 + n_rows - 1,
        )
    index = found.frame_index
    pf_found, pf_matched, pf_extra, pf_false = (np.zeros(n_rows, np.int64) for _ in range(4))
    pair_found: list[NDArray[np.int64]] = []
    pair_truth: list[NDArray[np.int64]] = []
    pair_row: list[NDArray[np.int64]] = []
    pair_dist: list[NDArray[np.float64]] = []
    for frame, rows in index:
        r = frame - t0
        if not 0 <= r < n_rows:
            continue
        fp = found.points_world[rows]
        valid = np.flatnonzero(~np.isnan(truth.positions[r, :, 0]))
        i, j, d = match_frame(fp, truth.positions[r, valid], settings.gate_mm)
        j = valid[j]
        hit = exp[r, j]
        pf_found[r] = len(fp)
        pf_matched[r] = int(np.count_nonzero(hit))
        pf_extra[r] = len(i) - pf_matched[r]
        pf_false[r] = len(fp) - len(i)
        pair_found.append(rows.start + i)
        pair_truth.append(j)
        pair_row.append(np.full(len(i), r, dtype=np.int64))
        pair_dist.append(d)
    fi = np.concatenate(pair_found) if pair_found else np.zeros(0, np.int64)
    tj = np.concatenate(pair_truth) if pair_truth else np.zeros(0, np.int64)
    tr = np.concatenate(pair_row) if pair_row else np.zeros(0, np.int64)
    dist = np.concatenate(pair_dist) if pair_dist else np.zeros(0)
    pf_expected = exp.sum(axis=1).astype(np.int64)
    found_xyz = found.points_world[fi]
    true_xyz = truth.positions[tr, tj]
    alignment = rigid_align(found_xyz, true_xyz)
    n_found = int(pf_found.sum())
    n_expected = int(pf_expected.sum())
    n_matched = int(pf_matched.sum())
    n_false = int(pf_false.sum())
    return PointScore(
        settings=settings,
        n_frames=n_rows,
        n_found=n_found,
        n_outside=n_outside,
        n_expected=n_expected,
        n_matched=n_matched,
        n_missed=n_expected - n_matched,
        n_extra=int(pf_extra.sum()),
        n_false=n_false,
        completeness=n_matched / n_expected if n_expected else math.nan,
        false_rate=n_false / n_found if n_found else math.nan,
        error_world=ErrorStats.from_errors(dist),
        error_aligned=ErrorStats.from_errors(_errors_after(alignment, found_xyz, true_xyz)),
        alignment=alignment,
        per_frame=FrameCounts(
            frames=truth.frames,
            n_expected=pf_expected,
            n_matched=pf_matched,
            n_missed=pf_expected - pf_matched,
            n_extra=pf_extra,
            n_false=pf_false,
            n_found=pf_found,
        ),
    )


def _changes(seq: NDArray[np.int64]) -> NDArray[np.int64]:
    """Positions ``p`` (into ``seq``) where ``seq[p] != seq[p - 1]``."""
    return np.flatnonzero(seq[1:] != seq[:-1]) + 1


def evaluate_trajectories(
    found: Trajectories,
    truth: Trajectories,
    settings: EvalSettings | None = None,
    expected: ArrayLike | None = None,
) -> TrackScore:
    """Score found trajectories (tracks or labelled markers) against ground truth.

    Parameters
    ----------
    found : Trajectories
        Aligned with ``truth`` by take frame number; only the frames both cover
        are scored. Samples that are MISSING (or, with
        ``settings.measured_only``, not MEASURED) are not scored.
    truth : Trajectories
        True positions; NaN where a marker is not expected.
    settings : EvalSettings, optional
        Default ``EvalSettings()``.
    expected : (F, M) bool, optional
        Truth-shaped mask of the true marker-frames that should be found.

    Returns
    -------
    TrackScore

    Raises
    ------
    OpticapError
        If the two cover no common frame.
    """
    settings = EvalSettings() if settings is None else settings
    for name, obj in (("found", found), ("truth", truth)):
        if not isinstance(obj, Trajectories):
            raise TypeError(f"{name}: expected Trajectories, got {type(obj).__name__}")
    exp_all = _check_expected(expected, truth)
    lo = max(found.first_frame, truth.first_frame)
    hi = min(found.first_frame + found.n_frames, truth.first_frame + truth.n_frames)
    if hi <= lo:
        raise OpticapError(
            f"found frames {found.first_frame}..{found.first_frame + found.n_frames - 1} and "
            f"truth frames {truth.first_frame}..{truth.first_frame + truth.n_frames - 1} "
            "have no frame in common"
        )
    fs = slice(lo - found.first_frame, hi - found.first_frame)
    ts = slice(lo - truth.first_frame, hi - truth.first_frame)
    f_pos = found.positions[fs]
    f_status = found.status[fs]
    t_pos = truth.positions[ts]
    exp = exp_all[ts]
    n_rows, m_found = f_status.shape
    m_truth = truth.n_markers
    if settings.measured_only:
        scored = f_status == Status.MEASURED
    else:
        scored = f_status != Status.MISSING

    truth_of_found = np.full((n_rows, m_found), -1, dtype=np.int64)
    dist = np.full((n_rows, m_found), np.nan)
    t_valid = ~np.isnan(t_pos[:, :, 0])
    for r in range(n_rows):
        cand_f = np.flatnonzero(scored[r])
        cand_t = np.flatnonzero(t_valid[r])
        if not len(cand_f) or not len(cand_t):
            continue
        i, j, d = match_frame(f_pos[r, cand_f], t_pos[r, cand_t], settings.gate_mm)
        truth_of_found[r, cand_f[i]] = cand_t[j]
        dist[r, cand_f[i]] = d

    matched = truth_of_found >= 0
    rr, kk = np.nonzero(matched)
    jj = truth_of_found[rr, kk]
    hit = np.zeros_like(matched)
    hit[rr, kk] = exp[rr, jj]
    extra = matched & ~hit
    false = scored & ~matched

    found_xyz = f_pos[rr, kk]
    true_xyz = t_pos[rr, jj]
    alignment = rigid_align(found_xyz, true_xyz)
    err_world = dist[rr, kk]
    err_aligned = _errors_after(alignment, found_xyz, true_xyz)
    aligned_grid = np.full((n_rows, m_found), np.nan)
    aligned_grid[rr, kk] = err_aligned

    n_expected = int(exp.sum())

    def status_score(mask: NDArray[np.bool_]) -> StatusScore:
        sel = mask & matched
        n_hit = int(np.count_nonzero(hit & mask))
        return StatusScore(
            n_found=int(np.count_nonzero(scored & mask)),
            n_matched=n_hit,
            n_extra=int(np.count_nonzero(extra & mask)),
            n_false=int(np.count_nonzero(false & mask)),
            completeness=n_hit / n_expected if n_expected else math.nan,
            error_world=ErrorStats.from_errors(dist[sel]),
            error_aligned=ErrorStats.from_errors(aligned_grid[sel]),
        )

    by_status: dict[str, StatusScore] = {
        s.name: status_score(f_status == s) for s in _SCORED_STATUSES
    }
    by_status["FILLED"] = status_score(np.isin(f_status, np.array(_FILLED, dtype=np.uint8)))

    # Identity: swaps per found track, fragments per true marker.
    swaps_per_track: dict[str, int] = {}
    events: list[SwapEvent] = []
    for k, fid in enumerate(found.marker_ids):
        rows_k = np.flatnonzero(matched[:, k])
        seq = truth_of_found[rows_k, k]
        ch = _changes(seq)
        swaps_per_track[fid] = len(ch)
        events += [
            SwapEvent(
                frame=int(rows_k[p] + lo),
                found_id=fid,
                from_truth=truth.marker_ids[int(seq[p - 1])],
                to_truth=truth.marker_ids[int(seq[p])],
            )
            for p in ch.tolist()
        ]
    events.sort(key=lambda e: (e.frame, e.found_id))
    found_of_truth = np.full((n_rows, m_truth), -1, dtype=np.int64)
    found_of_truth[rr, jj] = kk
    fragments: dict[str, int] = {}
    for jt, tid in enumerate(truth.marker_ids):
        seq = found_of_truth[:, jt]
        fragments[tid] = len(_changes(seq[seq >= 0]))

    # Labels: matched samples where both the track and the true marker are named.
    f_lab = found.labelled[kk]
    t_lab = truth.labelled[jj]
    both = f_lab & t_lab
    f_names = (
        np.asarray(found.marker_ids, dtype=object)[kk] if len(kk) else np.zeros(0, dtype=object)
    )
    t_names = (
        np.asarray(truth.marker_ids, dtype=object)[jj] if len(jj) else np.zeros(0, dtype=object)
    )
    n_checked = int(np.count_nonzero(both))
    n_wrong = int(np.count_nonzero(both & (f_names != t_names)))

    identities = []
    for k, fid in enumerate(found.marker_ids):
        seq = truth_of_found[matched[:, k], k]
        if len(seq):
            counts = np.bincount(seq, minlength=m_truth)
            best = int(np.argmax(counts))
            identities.append(
                TrackIdentity(fid, truth.marker_ids[best], len(seq), float(counts[best] / len(seq)))
            )
        else:
            identities.append(TrackIdentity(fid, None, 0, math.nan))

    pf_expected = exp.sum(axis=1).astype(np.int64)
    pf_matched = hit.sum(axis=1).astype(np.int64)
    n_found = int(np.count_nonzero(scored))
    n_matched = int(pf_matched.sum())
    n_false = int(np.count_nonzero(false))
    return TrackScore(
        settings=settings,
        first_frame=lo,
        n_frames=n_rows,
        n_found=n_found,
        n_expected=n_expected,
        n_matched=n_matched,
        n_missed=n_expected - n_matched,
        n_extra=int(np.count_nonzero(extra)),
        n_false=n_false,
        completeness=n_matched / n_expected if n_expected else math.nan,
        false_rate=n_false / n_found if n_found else math.nan,
        by_status=by_status,
        n_swaps=sum(swaps_per_track.values()),
        swaps_per_track=swaps_per_track,
        swap_events=tuple(events),
        n_fragments=sum(fragments.values()),
        fragments_per_marker=fragments,
        error_world=ErrorStats.from_errors(err_world),
        error_aligned=ErrorStats.from_errors(err_aligned),
        alignment=alignment,
        label_accuracy=(n_checked - n_wrong) / n_checked if n_checked else math.nan,
        n_label_checked=n_checked,
        n_label_wrong=n_wrong,
        n_label_unnamed=int(np.count_nonzero(~f_lab & t_lab)),
        identities=tuple(identities),
        per_frame=FrameCounts(
            frames=np.arange(lo, hi, dtype=np.int64),
            n_expected=pf_expected,
            n_matched=pf_matched,
            n_missed=pf_expected - pf_matched,
            n_extra=extra.sum(axis=1).astype(np.int64),
            n_false=false.sum(axis=1).astype(np.int64),
            n_found=scored.sum(axis=1).astype(np.int64),
        ),
    )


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


def evaluate_grouping(
    frame: ArrayLike,
    blob_rows: ArrayLike,
    markers_of_blob: ArrayLike,
    n_views: ArrayLike,
    frames: ArrayLike | None = None,
) -> GroupingScore:
    """Score which blobs the points group, against each blob's true markers.

    Parameters
    ----------
    frame : (N,) int
        Frame of each point (``Points.frame``).
    blob_rows : (N, C) int
        Blob rows of each point, -1 where a camera is unused (``Points.blob_rows``).
    markers_of_blob : (B, K) int
        Per blob row its true markers, -1 padded (a false blob has none), as in
        :class:`opticap.synth.observe.Observation`.
    n_views : (F, M) int
        Cameras in which each marker produced a blob.
    frames : (S,) int, optional
        Frames to score; default all of ``n_views``.

    Returns
    -------
    GroupingScore
    """
    frame_a = np.asarray(frame, dtype=np.int64).reshape(-1)
    rows_a = np.asarray(blob_rows, dtype=np.int64)
    mob = np.asarray(markers_of_blob, dtype=np.int64)
    views = np.asarray(n_views)
    scored = np.arange(views.shape[0]) if frames is None else np.asarray(frames, dtype=np.int64)
    keep = np.isin(frame_a, scored)
    good = np.zeros(views.shape, dtype=bool)
    mixed = false = duplicate = 0
    for f, rows_all in zip(frame_a[keep].tolist(), rows_a[keep], strict=True):
        rows = rows_all[rows_all >= 0]
        sets = [set(mob[r][mob[r] >= 0].tolist()) for r in rows]
        common = set.intersection(*sets) if sets else set()
        if not common:
            if any(not s for s in sets):
                false += 1
            else:
                mixed += 1
            continue
        if good[f, list(common)].all():
            duplicate += 1
        good[f, list(common)] = True
    need = views[scored] >= 2
    n_expected = int(need.sum())
    n_grouped = int((good[scored] & need).sum())
    return GroupingScore(
        share=n_grouped / n_expected if n_expected else float("nan"),
        n_expected=n_expected,
        n_grouped=n_grouped,
        n_points=int(keep.sum()),
        n_mixed=mixed,
        n_false=false,
        n_duplicate=duplicate,
    )


@dataclass(frozen=True)
class LabelScore:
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

    def as_dict(self) -> dict[str, Any]:
        return _dataclass_dict(self)


def evaluate_labels(
    found: Trajectories,
    truth: Trajectories,
    *,
    gate_mm: float = 15.0,
    statuses: tuple[Status, ...] = (Status.MEASURED,),
) -> LabelScore:
    """Score the names of labelled trajectories against the truth, name by name.

    Only found samples whose status is in ``statuses`` count (by default the
    measured ones: the labels, not the gap filling, are judged). Rows are
    aligned by take frame; names absent from the truth are ignored.
    """
    if not (math.isfinite(gate_mm) and gate_mm > 0):
        raise ValueError(f"gate_mm: expected > 0, got {gate_mm}")
    lo = max(found.first_frame, truth.first_frame)
    hi = min(found.first_frame + found.n_frames, truth.first_frame + truth.n_frames)
    gate = gate_mm / 1000.0
    empty = LabelScore(math.nan, 0, 0, 0, 0, 0, {}, 0)
    if hi <= lo:
        return empty
    fr = slice(lo - found.first_frame, hi - found.first_frame)
    tr = slice(lo - truth.first_frame, hi - truth.first_frame)
    use = np.isin(found.status[fr], [int(s) for s in statuses])
    fpos = np.where(use[..., None], found.positions[fr], np.nan)
    tpos = truth.positions[tr]
    tindex = {m: j for j, m in enumerate(truth.marker_ids)}
    n_both = n_agree = n_named = n_wrong = n_unmatched = n_loose = 0
    wrong: dict[str, int] = {}
    for c, name in enumerate(found.marker_ids):
        present = np.isfinite(fpos[:, c, 0])
        if not present.any():
            continue
        # Distance of each found sample to every true marker of its frame.
        d = np.linalg.norm(fpos[present, c][:, None, :] - tpos[present], axis=-1)
        near = np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=1) < gate
        if not found.labelled[c] or name not in tindex:
            n_loose += int(near.sum())
            continue
        j = tindex[name]
        own = d[:, j]
        both = np.isfinite(own)
        n_both += int(both.sum())
        n_agree += int((own[both] < gate).sum())
        n_named += int(present.sum())
        nearest = np.argmin(np.where(np.isfinite(d), d, np.inf), axis=1)
        bad = near & (nearest != j) & ~(own < gate)
        n_wrong += int(bad.sum())
        n_unmatched += int((~near).sum())
        if bad.any():
            wrong[name] = int(bad.sum())
    return LabelScore(
        agreement=n_agree / n_both if n_both else math.nan,
        n_both=n_both,
        n_agree=n_agree,
        n_named=n_named,
        n_wrong=n_wrong,
        n_unmatched=n_unmatched,
        wrong_by_marker=wrong,
        n_unlabelled=n_loose,
    )


def _pieces(track: NDArray[np.float64], step_m: float) -> NDArray[np.intp]:
    """Piece index per frame of one (F, 3) track, -1 where missing.

    A piece ends at a gap and where the track steps more than ``step_m`` off
    its constant-velocity prediction (a jump from one marker to another).
    """
    piece = np.full(len(track), -1, dtype=np.intp)
    k = -1
    prev: list[NDArray[np.float64]] = []
    for f, p in enumerate(track):
        if not np.isfinite(p[0]):
            prev = []
            continue
        if len(prev) >= 2:
            cut = bool(np.linalg.norm(p - (2 * prev[-1] - prev[-2])) > step_m)
        elif len(prev) == 1:
            cut = bool(np.linalg.norm(p - prev[-1]) > 2 * step_m)
        else:
            cut = True
        if cut:
            k += 1
            prev = []
        piece[f] = k
        prev = [*prev, p][-2:]
    return piece


def label_breaks(
    truth: Trajectories,
    markerset: MarkerSet,
    *,
    tol_m: float = 0.015,
    step_m: float = 0.02,
) -> NDArray[np.bool_]:
    """Where a reference's own labels break its own geometry (another system's labels, say).

    Each named track of ``truth`` is cut into pieces at gaps and where it
    steps more than ``step_m`` off its constant-velocity prediction; a piece
    is flagged when, for most of the marker's segment partners in
    ``markerset`` seen with it (at least three frames each), the median
    distance over the piece is more than ``tol_m`` off the median of that
    pair over the whole of ``truth``: the name has moved to another marker
    there (two names trading places). Only ``truth`` is read, never the
    labels being judged, so leaving the flagged samples out of a score
    favours no one.

    Returns
    -------
    (F, K) bool
        True on the flagged samples of ``truth``'s columns (names absent from
        the marker set are never flagged).
    """
    if not (math.isfinite(tol_m) and tol_m > 0 and math.isfinite(step_m) and step_m > 0):
        raise ValueError(f"tol_m, step_m: expected > 0, got {tol_m}, {step_m}")
    names = list(truth.marker_ids)
    index = {m: j for j, m in enumerate(names)}
    partners: dict[str, set[str]] = {m: set() for m in names}
    for seg in markerset.segments:
        for a in seg.markers:
            if a in index:
                partners[a].update(b for b in seg.markers if b != a and b in index)
    pos = truth.positions
    flagged = np.zeros(pos.shape[:2], dtype=bool)
    for name, j in index.items():
        if not partners[name]:
            continue
        others = [index[b] for b in sorted(partners[name])]
        d = np.linalg.norm(pos[:, others] - pos[:, j : j + 1], axis=-1)  # (F, P)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a pair never seen together
            whole = np.nanmedian(d, axis=0)
        piece = _pieces(pos[:, j], step_m)
        for k in range(int(piece.max()) + 1):
            rows = piece == k
            votes = []
            for c in range(len(others)):
                dd = d[rows, c]
                dd = dd[np.isfinite(dd)]
                if len(dd) >= 3:
                    votes.append(bool(abs(float(np.median(dd)) - whole[c]) > tol_m))
            if votes and 2 * sum(votes) > len(votes):
                flagged[rows, j] = True
    return flagged
