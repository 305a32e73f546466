"""Gap filling and zero-phase low-pass filtering of trajectories, after tracking.

:func:`fill_gaps` bridges short interior gaps of each marker by a spline
through the samples on either side; the samples it writes get
:attr:`Status.FILLED_SPLINE`. :func:`lowpass` smooths every contiguous run of
present samples with a zero-phase Butterworth filter. Both are off the
tracking path and record what they did in the output's ``metadata``
(``"gap_fill"``, ``"lowpass"``).

Definitions (per marker):

- an **anchor** is a present sample that is not PREDICTED (MEASURED,
  FILLED_RIGID, or FILLED_SPLINE from an earlier pass): the spline goes through
  anchors only, never through the tracker's coasted predictions;
- a **gap** is a maximal run of non-anchor samples (MISSING, PREDICTED) with an
  anchor on both sides. Runs before a marker's first anchor or after its last
  are track ends and are never filled (no extrapolation);
- a gap of at most the effective limit (:meth:`GapFillSettings.limit_frames`)
  is filled: its MISSING samples always, its PREDICTED samples when
  :attr:`GapFillSettings.fill_predicted`; longer gaps are left exactly as they
  are (MISSING stays MISSING);
- the spline's **context** is up to ``context_frames`` anchors before the gap
  and as many after it, counted over anchors and so across other short gaps,
  but never across a gap that is too long to fill or beyond the track's ends.

Times are frame numbers, so the result does not depend on the frame rate
except through the limit ``max_gap_s``.
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt

from opticap.errors import OpticapError
from opticap.model.arrays import B1, F8, IP
from opticap.model.trajectories import Status, Trajectories

__all__ = ["GapFillError", "GapFillSettings", "LowpassSettings", "fill_gaps", "lowpass"]

logger = logging.getLogger(__name__)

FillMethod = Literal["spline", "woltring"]

#: Fewest context anchors for a GCV smoothing spline (as ``make_smoothing_spline``).
_MIN_GCV_SAMPLES = 5


class GapFillError(OpticapError, ValueError):
    """Impossible settings for gap filling or low-pass filtering."""


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclass(frozen=True)
class GapFillSettings:
    """Parameters of :func:`fill_gaps`.

    Attributes
    ----------
    max_gap_frames : int or None
        Longest gap filled, in frames (>= 1); None: no limit in frames.
    max_gap_s : float or None
        Longest gap filled, in seconds; ``max_gap_s * frame_rate`` rounded
        down gives frames (0.1 s: 12 frames at 120 Hz, 25 at 250 Hz); None: no
        limit in seconds. The effective limit is the smaller of the two
        (:meth:`limit_frames`); gaps longer than it stay as they are (MISSING
        stays MISSING). Both None: every interior gap is filled.
    method : {"spline", "woltring"}
        ``"spline"`` (default): a cubic spline (``scipy.interpolate.CubicSpline``,
        not-a-knot ends) through the context anchors, so it passes through them
        exactly; with one anchor each side it is a straight line, with three in
        all a parabola. ``"woltring"``: a cubic smoothing spline whose smoothing
        is chosen by generalised cross-validation, as Woltring's GCVSPL, fitted
        to the context anchors, one per coordinate, and used only for the gap:
        anchors keep their measured values, so a filled run may join them
        with a small step (the noise the spline smoothed away). It is
        ``scipy.interpolate.make_smoothing_spline``'s spline (the same
        objective, checked in the tests), but ``lam`` is searched over 16
        decades, as SciPy's bounded search in ``(0, n)`` can stop in a local
        minimum, and gaps with the same layout of anchors are solved together.
        A gap with fewer than 5 context anchors is filled by ``"spline"``
        instead (counted in the metadata).
    context_frames : int
        Anchors used on each side of a gap, >= 1 (default 10).
    fill_predicted : bool
        Whether PREDICTED samples (the tracker coasting) inside a gap short
        enough to fill are replaced by the spline (default True). When False
        they are kept as predicted, and only the gap's MISSING samples are
        filled (the spline still goes through anchors only).
    """

    max_gap_frames: int | None = None
    max_gap_s: float | None = 0.1
    method: FillMethod = "spline"
    context_frames: int = 10
    fill_predicted: bool = True

    def __post_init__(self) -> None:
        if self.max_gap_frames is not None and (
            not _is_int(self.max_gap_frames) or self.max_gap_frames < 1
        ):
            raise GapFillError(
                f"max_gap_frames: expected an integer >= 1 or None, got {self.max_gap_frames!r}"
            )
        if self.max_gap_s is not None and (
            isinstance(self.max_gap_s, bool)
            or not isinstance(self.max_gap_s, int | float | np.integer | np.floating)
            or not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0)
        ):
            raise GapFillError(
                f"max_gap_s: expected a positive number of seconds or None, got {self.max_gap_s!r}"
            )
        if self.method not in ("spline", "woltring"):
            raise GapFillError(f"method: expected 'spline' or 'woltring', got {self.method!r}")
        if not _is_int(self.context_frames) or self.context_frames < 1:
            raise GapFillError(
                f"context_frames: expected an integer >= 1, got {self.context_frames!r}"
            )
        if not isinstance(self.fill_predicted, bool | np.bool_):
            raise GapFillError(
                f"fill_predicted: expected True or False, got {self.fill_predicted!r}"
            )

    def limit_frames(self, frame_rate: float) -> int | None:
        """The longest gap filled at ``frame_rate`` (Hz), in frames; None: no limit.

        >>> GapFillSettings().limit_frames(250.0)
        25
        >>> GapFillSettings(max_gap_frames=10).limit_frames(250.0)
        10
        """
        limits = []
        if self.max_gap_frames is not None:
            limits.append(int(self.max_gap_frames))
        if self.max_gap_s is not None:
            # The small tolerance keeps 0.1 s x 250 Hz at 25 frames despite rounding.
            limits.append(math.floor(float(self.max_gap_s) * float(frame_rate) + 1e-9))
        return min(limits) if limits else None


@dataclass(frozen=True, eq=False)
class _Gap:
    """One gap of one marker, with its context anchors (rows of the table)."""

    marker: int
    start: int  # first row of the gap
    length: int
    anchors: IP  # rows of the context anchors, increasing


def _find_gaps(anchor: B1, limit: int | None, context: int) -> tuple[list[_Gap], int, int]:
    """Gaps short enough to fill, and the count of interior gaps (and their rows) left.

    ``anchor`` is (F, M) bool. Vectorised over the anchors of each marker.
    """
    gaps: list[_Gap] = []
    left = 0
    left_rows = 0
    big = np.iinfo(np.int64).max if limit is None else limit
    for j in range(anchor.shape[1]):
        rows = np.flatnonzero(anchor[:, j])
        if rows.size < 2:
            continue
        length = np.diff(rows) - 1  # gap after anchor k, between rows[k] and rows[k + 1]
        too_long = length > big
        left += int(np.count_nonzero(too_long))
        left_rows += int(length[too_long].sum())
        # Pieces: runs of anchors not separated by a gap too long to fill.
        piece = np.concatenate([[0], np.cumsum(too_long)])
        piece_first = np.searchsorted(piece, piece, side="left")
        piece_last = np.searchsorted(piece, piece, side="right") - 1
        ks = np.flatnonzero((length > 0) & ~too_long)
        lo = np.maximum(ks - context + 1, piece_first[ks])
        hi = np.minimum(ks + context, piece_last[ks])
        for k, a, b in zip(ks.tolist(), lo.tolist(), hi.tolist(), strict=True):
            gaps.append(_Gap(j, int(rows[k]) + 1, int(length[k]), rows[a : b + 1]))
    return gaps, left, left_rows


def _group(gaps: list[_Gap]) -> dict[tuple[int, ...], list[_Gap]]:
    """Gaps by layout: length and anchor offsets from the gap's first row."""
    groups: dict[tuple[int, ...], list[_Gap]] = defaultdict(list)
    for gap in gaps:
        groups[(gap.length, *(gap.anchors - gap.start).tolist())].append(gap)
    return groups


def _layout(key: tuple[int, ...], members: list[_Gap], positions: F8) -> tuple[F8, F8, IP, IP]:
    """Anchor offsets (n,), anchor values (n, G, 3), target rows (L, G) and columns (G,)."""
    length, offsets = key[0], np.asarray(key[1:], dtype=np.float64)
    cols = np.array([g.marker for g in members], dtype=np.intp)
    anchor_rows = np.stack([g.anchors for g in members], axis=1)  # (n, G)
    y = positions[anchor_rows, cols[None, :]]
    starts = np.array([g.start for g in members], dtype=np.intp)
    target_rows = starts[None, :] + np.arange(length)[:, None]
    return offsets, y, target_rows, cols


class _GapValues:
    """The filled samples, gathered as ``values[rows, cols] = xyz`` (never a whole-take array)."""

    def __init__(self) -> None:
        self._parts: list[tuple[IP, IP, F8]] = []

    def __setitem__(self, key: tuple[Any, Any], value: F8) -> None:
        rows, cols = np.broadcast_arrays(*key)
        self._parts.append((rows.ravel(), cols.ravel(), np.asarray(value).reshape(-1, 3)))

    def samples(self) -> tuple[IP, IP, F8]:
        """Rows, columns and (n, 3) positions; of a sample written twice, the last."""
        if not self._parts:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, 3))
        rows = np.concatenate([p[0] for p in self._parts])
        cols = np.concatenate([p[1] for p in self._parts])
        xyz = np.concatenate([p[2] for p in self._parts])
        key = rows.astype(np.int64) * (int(cols.max()) + 1) + cols
        _, last = np.unique(key[::-1], return_index=True)
        keep = np.sort(len(key) - 1 - last)
        return rows[keep], cols[keep], xyz[keep]


def _fill_cubic(gaps: list[_Gap], positions: F8, out: _GapValues) -> None:
    """Interpolating cubic splines, one per layout of gaps (vectorised over its gaps)."""
    for key, members in _group(gaps).items():
        offsets, y, target_rows, cols = _layout(key, members, positions)
        spline = CubicSpline(offsets, y, axis=0)  # not-a-knot ends
        out[target_rows, cols[None, :]] = spline(np.arange(key[0], dtype=np.float64))


def _roughness(x: F8) -> F8:
    """``K`` with ``f @ K @ f`` the integral of the squared second derivative.

    Of the natural cubic spline through values ``f`` at the increasing knots
    ``x`` (n >= 3): ``K = Q R^-1 Q^T`` (Green and Silverman 1994, section 2.1).
    """
    n = x.size
    h = np.diff(x)
    q = np.zeros((n, n - 2))
    j = np.arange(n - 2)
    q[j, j] = 1.0 / h[:-1]
    q[j + 1, j] = -1.0 / h[:-1] - 1.0 / h[1:]
    q[j + 2, j] = 1.0 / h[1:]
    r = np.diag((h[:-1] + h[1:]) / 3.0)
    r[j[:-1], j[:-1] + 1] = r[j[:-1] + 1, j[:-1]] = h[1:-1] / 6.0
    return np.asarray(q @ np.linalg.solve(r, q.T))


#: GCV search grid: ``lambda * median(nonzero eigenvalue of K)`` from 1e-6 to 1e10,
#: ten points a decade; then 21 points across the best one's neighbours.
_GCV_GRID = 10.0 ** np.linspace(-6.0, 10.0, 161)
_GCV_REFINE = 10.0 ** np.linspace(-0.1, 0.1, 21)


def _gcv_score(lam: F8, k: F8, z: F8) -> F8:
    """GCV score (up to the factor n) for ``lam`` (..., P), eigenvalues k (n,), z (n, P)."""
    shrink = lam[..., None] * k / (1.0 + lam[..., None] * k)  # (..., P, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.sum(shrink**2 * z.T**2, axis=-1) / np.sum(shrink, axis=-1) ** 2
    return np.asarray(np.where(np.isfinite(score), score, np.inf))


def _gcv_smooth(x: F8, y: F8) -> tuple[F8, F8]:
    """The GCV cubic smoothing spline of each column of ``y`` (n, P) at the knots ``x``.

    The smoothing spline minimises ``sum (y - f)^2 + lam * integral f''^2``
    (the objective of ``scipy.interpolate.make_smoothing_spline``); it is the
    natural cubic spline through ``f = (I + lam K)^-1 y``. ``lam`` is chosen
    per column to minimise the generalised cross-validation score
    ``n |(I - S) y|^2 / tr(I - S)^2`` (Craven and Wahba 1979; Woltring 1986)
    by a search over 16 decades, so the global minimum is found (SciPy's
    bounded search of ``lam`` in ``(0, n)`` can stop in a local one). The
    eigenvectors of ``K`` make every column and every ``lam`` one product.

    Returns
    -------
    fitted : (n, P) float64
        Values of the smoothing splines at ``x``.
    lam : (P,) float64
        The chosen ``lam`` of each column.
    """
    k, u = np.linalg.eigh(_roughness(x))
    k = np.clip(k, 0.0, None)
    scale = float(np.median(k[2:])) if k.size > 2 else 1.0
    z = u.T @ y  # (n, P)
    grid = _GCV_GRID / (scale if scale > 0 else 1.0)
    coarse = _gcv_score(np.broadcast_to(grid[:, None], (grid.size, z.shape[1])), k, z)
    fine = grid[np.argmin(coarse, axis=0)][None, :] * _GCV_REFINE[:, None]  # (21, P)
    lam = fine[np.argmin(_gcv_score(fine, k, z), axis=0), np.arange(z.shape[1])]
    keep = 1.0 / (1.0 + lam[None, :] * k[:, None])  # (n, P)
    return np.asarray(u @ (keep * z)), lam


def _fill_woltring(gaps: list[_Gap], positions: F8, out: _GapValues) -> list[_Gap]:
    """GCV smoothing splines, per gap and coordinate, vectorised per layout.

    Returns the gaps with too few anchors, which are left to :func:`_fill_cubic`.
    """
    fallback: list[_Gap] = []
    for key, members in _group(gaps).items():
        if len(key) - 1 < _MIN_GCV_SAMPLES:
            fallback.extend(members)
            continue
        offsets, y, target_rows, cols = _layout(key, members, positions)
        n, g, _ = y.shape
        fitted = _gcv_smooth(offsets, y.reshape(n, 3 * g))[0].reshape(n, g, 3)
        spline = CubicSpline(offsets, fitted, axis=0, bc_type="natural")
        out[target_rows, cols[None, :]] = spline(np.arange(key[0], dtype=np.float64))
    return fallback


def _owned(a: NDArray[Any], consume: bool) -> NDArray[Any]:
    """``a`` itself, made writable, when it may be consumed and owns its memory; else a copy."""
    if consume and a.base is None:
        a.setflags(write=True)
        return a
    return a.copy()


def fill_gaps(
    traj: Trajectories, settings: GapFillSettings | None = None, *, consume: bool = False
) -> Trajectories:
    """Fill each marker's short interior gaps by a spline through the samples around them.

    See the module docstring for what an anchor, a gap and the context are.

    Parameters
    ----------
    traj : Trajectories
        Positions in metres.
    settings : GapFillSettings, optional
        Default ``GapFillSettings()``: cubic spline, gaps up to 0.1 s, 10
        anchors each side, PREDICTED samples re-filled.
    consume : bool
        Fill ``traj``'s own arrays where they own their memory instead of
        copying them (a long take's table is then held once): ``traj``, and
        any table sharing its arrays, must not be used afterwards.

    Returns
    -------
    Trajectories
        A copy (or with ``consume``, the same arrays) in which the filled
        samples have status FILLED_SPLINE, the spline's position,
        ``residual_px`` NaN and ``n_cameras`` 0; every other sample is
        unchanged. ``metadata["gap_fill"]`` (replacing any earlier one) holds
        ``settings`` (the :class:`GapFillSettings` fields), ``limit_frames``
        (the effective limit, None for none), ``gaps_filled``,
        ``samples_filled``, ``predicted_refilled`` (of those, samples that were
        PREDICTED), ``gaps_left`` and ``samples_left`` (interior gaps too long
        to fill, and their non-anchor samples) and ``woltring_fallback`` (gaps
        filled by the cubic spline instead).

    Examples
    --------
    >>> pos = np.zeros((8, 1, 3)); pos[:, 0, 0] = np.arange(8.0); pos[3:5] = np.nan
    >>> t = Trajectories.from_positions(pos, ["T0001"], frame_rate=100.0)
    >>> out = fill_gaps(t)
    >>> out.positions[3:5, 0, 0].round(6).tolist(), out.metadata["gap_fill"]["samples_filled"]
    ([3.0, 4.0], 2)
    """
    settings = GapFillSettings() if settings is None else settings
    if not isinstance(settings, GapFillSettings):
        raise GapFillError(f"settings: expected GapFillSettings, got {type(settings).__name__}")
    status = traj.status
    anchor = (status != Status.MISSING) & (status != Status.PREDICTED)
    limit = settings.limit_frames(traj.frame_rate)
    gaps, gaps_left, samples_left = _find_gaps(anchor, limit, settings.context_frames)

    values = _GapValues()
    fallback: list[_Gap] = []
    if settings.method == "woltring":
        fallback = _fill_woltring(gaps, traj.positions, values)
        _fill_cubic(fallback, traj.positions, values)
    else:
        _fill_cubic(gaps, traj.positions, values)

    rows, cols, xyz = values.samples()
    writable = status[rows, cols] == Status.MISSING
    if settings.fill_predicted:
        writable |= status[rows, cols] == Status.PREDICTED
    put = writable & ~np.isnan(xyz[:, 0])
    rows, cols, xyz = rows[put], cols[put], xyz[put]
    write = np.zeros(status.shape, dtype=bool)
    write[rows, cols] = True
    # A gap counts as filled when it wrote at least one sample.
    n_filled_gaps = sum(bool(write[g.start : g.start + g.length, g.marker].any()) for g in gaps)
    n_samples = int(np.count_nonzero(write))
    n_predicted = int(np.count_nonzero(write & (status == Status.PREDICTED)))

    # Copies, or with ``consume`` the input's own arrays (a long take's table held once).
    positions = _owned(traj.positions, consume)
    positions[rows, cols] = xyz
    new_status = _owned(traj.status, consume)
    new_status[rows, cols] = Status.FILLED_SPLINE
    residual = _owned(traj.residual_px, consume)
    residual[rows, cols] = np.nan
    residual_mm = _owned(traj.residual_mm, consume)
    residual_mm[rows, cols] = np.nan
    n_cameras = _owned(traj.n_cameras, consume)
    n_cameras[rows, cols] = 0
    record: dict[str, Any] = {
        "settings": {
            "max_gap_frames": None
            if settings.max_gap_frames is None
            else int(settings.max_gap_frames),
            "max_gap_s": None if settings.max_gap_s is None else float(settings.max_gap_s),
            "method": str(settings.method),
            "context_frames": int(settings.context_frames),
            "fill_predicted": bool(settings.fill_predicted),
        },
        "limit_frames": limit,
        "gaps_filled": n_filled_gaps,
        "samples_filled": n_samples,
        "predicted_refilled": n_predicted,
        "gaps_left": gaps_left,
        "samples_left": samples_left,
        "woltring_fallback": len(fallback) if settings.method == "woltring" else 0,
    }
    metadata = {**traj.metadata, "gap_fill": record}
    logger.info(
        "gap fill (%s, up to %s frames): %d gaps, %d samples filled; %d gaps left",
        settings.method,
        limit,
        n_filled_gaps,
        n_samples,
        gaps_left,
    )
    for column in (positions, new_status, residual, residual_mm, n_cameras):
        column.setflags(write=False)  # handed over, not copied again
    return traj.replace(
        positions=positions,
        status=new_status,
        residual_px=residual,
        residual_mm=residual_mm,
        n_cameras=n_cameras,
        metadata=metadata,
    )


# --------------------------------------------------------------------------- low-pass


@dataclass(frozen=True)
class LowpassSettings:
    """Parameters of :func:`lowpass`.

    Attributes
    ----------
    cutoff_hz : float
        Cut-off of the Butterworth design, Hz (default 6, typical for gait);
        must be below the Nyquist frequency (half the frame rate). It is the
        -3 dB point of one pass; run forwards and backwards, the zero-phase
        result is -6 dB there (no cut-off correction is applied).
    order : int
        Order of the Butterworth design, >= 1 (default 4). Forwards and
        backwards (``sosfiltfilt``) the effective order is doubled (8, a
        roll-off of 160 dB per decade).
    """

    cutoff_hz: float = 6.0
    order: int = 4

    def __post_init__(self) -> None:
        if (
            isinstance(self.cutoff_hz, bool)
            or not isinstance(self.cutoff_hz, int | float | np.integer | np.floating)
            or not (math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0)
        ):
            raise GapFillError(
                f"cutoff_hz: expected a positive number of Hz, got {self.cutoff_hz!r}"
            )
        if not _is_int(self.order) or not 1 <= self.order <= 20:
            raise GapFillError(f"order: expected an integer from 1 to 20, got {self.order!r}")


def true_runs(present: B1) -> tuple[IP, IP]:
    """Starts and stops (half-open rows) of the True runs of a 1-D mask."""
    edges = np.diff(np.concatenate([[0], present.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def _padlen(sos: F8) -> int:
    """``scipy.signal.sosfiltfilt``'s default pad length for ``sos``."""
    zeros = min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * (2 * len(sos) + 1 - zeros)


def lowpass(traj: Trajectories, settings: LowpassSettings | None = None) -> Trajectories:
    """Zero-phase Butterworth low-pass of every contiguous run of present samples.

    Each run of non-MISSING samples of each marker (whatever their status) is
    filtered forwards and backwards (``scipy.signal.butter(..., output="sos")``
    then ``sosfiltfilt``, odd padding), so there is no phase lag and nothing is
    carried across a gap. Runs of at most the filter's pad length
    (``3 * (2 * sections + 1)``, 15 samples for order 4) are left as they are.

    Parameters
    ----------
    traj : Trajectories
        Positions in metres.
    settings : LowpassSettings, optional
        Default ``LowpassSettings()``: 6 Hz, order 4.

    Returns
    -------
    Trajectories
        A copy with filtered positions; statuses, residuals and camera counts
        unchanged. ``metadata["lowpass"]`` (replacing any earlier one) holds
        ``cutoff_hz``, ``order``, ``effective_order`` (``2 * order``),
        ``zero_phase`` (True), ``padlen``, ``runs_filtered``,
        ``samples_filtered``, ``runs_left`` and ``samples_left`` (runs too
        short to filter).

    Raises
    ------
    GapFillError
        If ``cutoff_hz`` is not below the Nyquist frequency of the frame rate.
    """
    settings = LowpassSettings() if settings is None else settings
    if not isinstance(settings, LowpassSettings):
        raise GapFillError(f"settings: expected LowpassSettings, got {type(settings).__name__}")
    nyquist = 0.5 * traj.frame_rate
    if settings.cutoff_hz >= nyquist:
        raise GapFillError(
            f"cutoff_hz: {settings.cutoff_hz:g} Hz is not below the Nyquist frequency "
            f"{nyquist:g} Hz of {traj.frame_rate:g} Hz frames"
        )
    sos = np.asarray(
        butter(settings.order, settings.cutoff_hz, btype="low", output="sos", fs=traj.frame_rate),
        dtype=np.float64,
    )
    padlen = _padlen(sos)
    positions = traj.positions.copy()
    present = traj.present
    # Runs of every marker, grouped by length so that one call filters all runs of
    # a length (the usual case: every marker over every frame, one call).
    starts_list, cols_list = [], []
    for j in range(traj.n_markers):
        starts, stops = true_runs(present[:, j])
        starts_list.append(np.stack([starts, stops - starts], axis=1))
        cols_list.append(np.full(starts.size, j, dtype=np.intp))
    runs = np.concatenate(starts_list) if starts_list else np.zeros((0, 2), np.intp)
    run_cols = np.concatenate(cols_list) if cols_list else np.zeros(0, np.intp)
    short = runs[:, 1] <= padlen
    runs_left, samples_left = int(np.count_nonzero(short)), int(runs[short, 1].sum())
    runs_done, samples_done = int(np.count_nonzero(~short)), int(runs[~short, 1].sum())
    for length in np.unique(runs[~short, 1]).tolist():
        pick = (runs[:, 1] == length) & ~short
        rows = runs[pick, 0][None, :] + np.arange(length)[:, None]  # (n, G)
        cols = run_cols[pick][None, :]
        positions[rows, cols] = sosfiltfilt(sos, traj.positions[rows, cols], axis=0, padlen=padlen)
    record: dict[str, Any] = {
        "cutoff_hz": float(settings.cutoff_hz),
        "order": int(settings.order),
        "effective_order": 2 * int(settings.order),
        "zero_phase": True,
        "padlen": padlen,
        "runs_filtered": runs_done,
        "samples_filtered": samples_done,
        "runs_left": runs_left,
        "samples_left": samples_left,
    }
    logger.info(
        "low-pass %g Hz order %d: %d runs filtered, %d runs too short",
        settings.cutoff_hz,
        settings.order,
        runs_done,
        runs_left,
    )
    return traj.replace(positions=positions, metadata={**traj.metadata, "lowpass": record})
