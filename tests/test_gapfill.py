"""Tests of gap filling and the zero-phase low-pass (opticap.tracking.gapfill)."""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline, make_smoothing_spline
from scipy.signal import butter, sosfiltfilt

from opticap.errors import OpticapError
from opticap.model.trajectories import Status, Trajectories
from opticap.synth.motion import cmu_excerpt, place_in_volume
from opticap.tracking.gapfill import (
    GapFillError,
    GapFillSettings,
    LowpassSettings,
    _gcv_smooth,
    _roughness,
    fill_gaps,
    lowpass,
)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
BTKDATA = SHARED / "c3d" / "btkdata"


def line_traj(n: int = 40, rate: float = 100.0, markers: int = 1) -> Trajectories:
    """Markers moving along x at 1 m/s (x = frame / rate), y = marker index."""
    pos = np.zeros((n, markers, 3))
    pos[:, :, 0] = (np.arange(n) / rate)[:, None]
    pos[:, :, 1] = np.arange(markers)[None, :]
    return Trajectories.from_positions(
        pos,
        [f"T{j + 1:04d}" for j in range(markers)],
        rate,
        residual_px=np.full((n, markers), 0.3),
        n_cameras=np.full((n, markers), 4),
    )


def with_missing(traj: Trajectories, rows: slice, col: int = 0) -> Trajectories:
    pos = traj.positions.copy()
    st = traj.status.copy()
    res = traj.residual_px.copy()
    ncam = traj.n_cameras.copy()
    pos[rows, col] = np.nan
    st[rows, col] = Status.MISSING
    res[rows, col] = np.nan
    ncam[rows, col] = 0
    return traj.replace(positions=pos, status=st, residual_px=res, n_cameras=ncam)


# --------------------------------------------------------------------------- real motion


def cut_gaps(length: int, seed: int) -> tuple[Trajectories, NDArray[np.float64], NDArray[np.bool_]]:
    """The CMU excerpt (41 markers, 120 Hz, no gaps) with 10 gaps per marker cut out."""
    motion = place_in_volume(cmu_excerpt())
    truth = motion.points_world
    rng = np.random.default_rng(seed)
    starts = 30 + 90 * np.arange(10)[:, None] + rng.integers(0, 40, size=(10, motion.n_markers))
    pos = truth.copy()
    for k in range(10):
        for j in range(motion.n_markers):
            pos[starts[k, j] : starts[k, j] + length, j] = np.nan
    traj = Trajectories.from_positions(pos, motion.names, motion.rate_hz, labelled=True)
    return traj, truth, np.isnan(pos[:, :, 0])


# Measured (spline / woltring), 410 gaps each, error in mm over the filled samples:
#  5 frames: RMS 2.17 / 1.87, median 0.58 / 0.58
# 10 frames: RMS 3.33 / 3.08, median 0.98 / 0.98
# 25 frames: RMS 9.46 / 9.05, median 3.08 / 3.07
# (The RMS is dominated by a few gaps over spikes of the recording itself, e.g. T10.)
@pytest.mark.parametrize("method", ["spline", "woltring"])
@pytest.mark.parametrize(
    ("length", "rms_mm", "median_mm"), [(5, 3.0, 1.0), (10, 4.5, 1.5), (25, 12.0, 4.5)]
)
def test_fill_error_on_cmu_motion(
    length: int, rms_mm: float, median_mm: float, method: str
) -> None:
    traj, truth, cut = cut_gaps(length, seed=length)
    out = fill_gaps(traj, GapFillSettings(max_gap_s=0.25, method=method))  # type: ignore[arg-type]
    assert np.all(out.status[cut] == Status.FILLED_SPLINE)
    assert np.all(out.status[~cut] == Status.MEASURED)
    np.testing.assert_array_equal(out.positions[~cut], traj.positions[~cut])
    err_mm = np.linalg.norm(out.positions[cut] - truth[cut], axis=1) * 1e3
    assert np.sqrt(np.mean(err_mm**2)) < rms_mm
    assert np.median(err_mm) < median_mm
    meta = out.metadata["gap_fill"]
    assert meta["gaps_filled"] == 410
    assert meta["samples_filled"] == 410 * length
    assert meta["gaps_left"] == 0 and meta["woltring_fallback"] == 0


def test_spline_reproduces_cubics_exactly() -> None:
    n = 60
    t = np.arange(n, dtype=np.float64)
    pos = np.stack([1e-6 * t**3 - 1e-4 * t**2 + 0.01 * t, 0.002 * t, np.full(n, 0.5)], axis=1)
    traj = Trajectories.from_positions(pos[:, None], ["A"], 100.0)
    gapped = with_missing(traj, slice(20, 30))
    out = fill_gaps(gapped)
    np.testing.assert_allclose(out.positions, pos[:, None], atol=1e-12)
    woltring = fill_gaps(gapped, GapFillSettings(method="woltring"))
    np.testing.assert_allclose(woltring.positions[20:30], pos[20:30, None], atol=2e-4)


def test_consume_fills_the_tables_own_arrays() -> None:
    """With ``consume`` a long take's table is filled in its own arrays (held once):
    the same result as a copy, nothing new allocated for the arrays."""
    n = 60
    t = np.arange(n, dtype=np.float64)
    pos = np.stack([0.01 * t, 0.002 * t, np.full(n, 0.5)], axis=1)
    gapped = with_missing(Trajectories.from_positions(pos[:, None], ["A"], 100.0), slice(20, 30))
    copied = fill_gaps(gapped)
    assert not np.shares_memory(copied.positions, gapped.positions)
    filled = fill_gaps(gapped, consume=True)
    assert np.shares_memory(filled.positions, gapped.positions)
    for name in ("positions", "status", "residual_px", "residual_mm", "n_cameras"):
        assert np.array_equal(getattr(filled, name), getattr(copied, name), equal_nan=True)
        assert not getattr(filled, name).flags.writeable


# --------------------------------------------------------------------------- which gaps


def test_limit_in_frames_and_seconds() -> None:
    assert GapFillSettings().limit_frames(250.0) == 25
    assert GapFillSettings().limit_frames(120.0) == 12
    assert GapFillSettings(max_gap_frames=5).limit_frames(120.0) == 5
    assert GapFillSettings(max_gap_frames=50).limit_frames(120.0) == 12
    assert GapFillSettings(max_gap_frames=50, max_gap_s=None).limit_frames(120.0) == 50
    assert GapFillSettings(max_gap_s=None).limit_frames(120.0) is None
    assert GapFillSettings(max_gap_s=0.001).limit_frames(120.0) == 0


def test_gaps_longer_than_the_limit_stay_missing() -> None:
    traj = line_traj(n=80, rate=120.0, markers=2)  # default limit: 12 frames
    traj = with_missing(traj, slice(10, 22), col=0)  # 12: filled
    traj = with_missing(traj, slice(40, 53), col=0)  # 13: left
    traj = with_missing(traj, slice(30, 43), col=1)  # 13: left
    out = fill_gaps(traj)
    assert np.all(out.status[10:22, 0] == Status.FILLED_SPLINE)
    np.testing.assert_allclose(out.positions[10:22, 0, 0], np.arange(10, 22) / 120.0, atol=1e-12)
    for rows, col in ((slice(40, 53), 0), (slice(30, 43), 1)):
        assert np.all(out.status[rows, col] == Status.MISSING)
        assert np.all(np.isnan(out.positions[rows, col]))
    meta = out.metadata["gap_fill"]
    assert meta["limit_frames"] == 12
    assert (meta["gaps_filled"], meta["samples_filled"]) == (1, 12)
    assert (meta["gaps_left"], meta["samples_left"]) == (2, 26)
    assert fill_gaps(traj, GapFillSettings(max_gap_frames=5)).metadata["gap_fill"]["gaps_left"] == 3
    unlimited = fill_gaps(traj, GapFillSettings(max_gap_s=None))
    assert unlimited.count_by_status()["MISSING"] == 0


def test_track_ends_are_not_extrapolated() -> None:
    traj = line_traj(n=30, markers=3)
    traj = with_missing(traj, slice(0, 4), col=0)  # leading
    traj = with_missing(traj, slice(25, 30), col=0)  # trailing
    traj = with_missing(traj, slice(10, 13), col=0)  # interior: filled
    traj = with_missing(traj, slice(1, 30), col=1)  # one anchor only
    traj = with_missing(traj, slice(0, 30), col=2)  # nothing
    out = fill_gaps(traj, GapFillSettings(max_gap_s=None))
    expect = traj.status.copy()
    expect[10:13, 0] = Status.FILLED_SPLINE
    np.testing.assert_array_equal(out.status, expect)
    assert np.all(np.isnan(out.positions[:4, 0])) and np.all(np.isnan(out.positions[25:, 0]))
    assert out.metadata["gap_fill"]["gaps_filled"] == 1


def test_empty_and_gapless_tables() -> None:
    empty = Trajectories.empty(["A", "B"], 100.0)
    assert fill_gaps(empty).metadata["gap_fill"]["gaps_filled"] == 0
    none = Trajectories.empty([], 100.0, n_frames=5)
    assert fill_gaps(none).n_markers == 0
    full = line_traj()
    out = fill_gaps(full)
    np.testing.assert_array_equal(out.positions, full.positions)
    np.testing.assert_array_equal(out.status, full.status)


# --------------------------------------------------------------------------- statuses and metadata


def test_statuses_residuals_and_metadata() -> None:
    traj = line_traj(n=40, markers=2)
    traj = with_missing(traj, slice(10, 15), col=0)
    pos = traj.positions.copy()
    st = traj.status.copy()
    pos[12:15, 0] = [5.0, 5.0, 5.0]  # the tracker coasted badly: the spline ignores it
    st[12:15, 0] = Status.PREDICTED
    st[20, 1] = Status.FILLED_RIGID
    traj = traj.replace(positions=pos, status=st, metadata={"source": "test"})

    out = fill_gaps(traj)
    assert np.all(out.status[10:15, 0] == Status.FILLED_SPLINE)
    np.testing.assert_allclose(out.positions[10:15, 0, 0], np.arange(10, 15) / 100.0, atol=1e-12)
    assert np.all(np.isnan(out.residual_px[10:15, 0])) and np.all(out.n_cameras[10:15, 0] == 0)
    keep = np.ones((40, 2), dtype=bool)
    keep[10:15, 0] = False
    np.testing.assert_array_equal(out.positions[keep], traj.positions[keep])
    np.testing.assert_array_equal(out.status[keep], traj.status[keep])
    np.testing.assert_array_equal(out.residual_px[keep], traj.residual_px[keep])
    np.testing.assert_array_equal(out.n_cameras[keep], traj.n_cameras[keep])
    assert out.metadata["source"] == "test"
    meta = out.metadata["gap_fill"]
    assert meta == {
        "settings": {
            "max_gap_frames": None,
            "max_gap_s": 0.1,
            "method": "spline",
            "context_frames": 10,
            "fill_predicted": True,
        },
        "limit_frames": 10,
        "gaps_filled": 1,
        "samples_filled": 5,
        "predicted_refilled": 3,
        "gaps_left": 0,
        "samples_left": 0,
        "woltring_fallback": 0,
    }
    json.dumps(out.metadata)
    assert traj.status[12, 0] == Status.PREDICTED  # the input is unchanged

    kept = fill_gaps(traj, GapFillSettings(fill_predicted=False))
    assert np.all(kept.status[10:12, 0] == Status.FILLED_SPLINE)
    assert np.all(kept.status[12:15, 0] == Status.PREDICTED)
    np.testing.assert_array_equal(kept.positions[12:15, 0], traj.positions[12:15, 0])
    np.testing.assert_allclose(kept.positions[10:12, 0, 0], [0.10, 0.11], atol=1e-12)
    assert kept.metadata["gap_fill"]["predicted_refilled"] == 0
    assert kept.metadata["gap_fill"]["samples_filled"] == 2


def test_save_load_keeps_the_record(tmp_path: Path) -> None:
    out = fill_gaps(with_missing(line_traj(), slice(5, 8)))
    back = Trajectories.load(out.save(tmp_path / "t.traj.npz"))
    assert back.metadata["gap_fill"] == out.metadata["gap_fill"]
    assert back.count_by_status()["FILLED_SPLINE"] == 3


def test_context_stops_at_long_gaps_and_crosses_short_ones() -> None:
    rng = np.random.default_rng(5)
    n = 120
    pos = np.cumsum(rng.normal(0, 0.002, size=(n, 1, 3)), axis=0)
    traj = Trajectories.from_positions(pos, ["A"], 100.0)
    settings = GapFillSettings(max_gap_frames=8, max_gap_s=None, context_frames=6)
    # A short gap at 60..64 right after a long one (40..55): anchors 55..59 only before it.
    gapped = with_missing(with_missing(traj, slice(40, 55)), slice(60, 64))
    out = fill_gaps(gapped, settings)
    before = np.r_[55:60]
    after = np.r_[64:70]
    x = np.r_[before, after]
    expect = CubicSpline(x.astype(float), pos[x, 0], axis=0)(np.arange(60, 64.0))
    np.testing.assert_allclose(out.positions[60:64, 0], expect, atol=1e-12)
    assert np.all(out.status[40:55, 0] == Status.MISSING)
    # Two short gaps: the context of each takes anchors across the other.
    gapped = with_missing(with_missing(traj, slice(60, 64)), slice(66, 68))
    out = fill_gaps(gapped, settings)
    x = np.r_[54:60, 64:66, 68:72]
    expect = CubicSpline(x.astype(float), pos[x, 0], axis=0)(np.arange(60, 64.0))
    np.testing.assert_allclose(out.positions[60:64, 0], expect, atol=1e-12)


# --------------------------------------------------------------------------- the GCV spline


def test_roughness_matrix_is_the_natural_spline_penalty() -> None:
    rng = np.random.default_rng(2)
    x = np.sort(rng.choice(40, size=12, replace=False)).astype(float)
    f = rng.normal(size=12)
    spline = CubicSpline(x, f, bc_type="natural")
    fine = np.linspace(x[0], x[-1], 20001)
    second = spline(fine, 2)
    integral = np.sum((second[1:] ** 2 + second[:-1] ** 2) / 2 * np.diff(fine))
    assert f @ _roughness(x) @ f == pytest.approx(integral, rel=1e-5)


def scipy_gcv(x: NDArray[np.float64], y: NDArray[np.float64], lam: float) -> float:
    """GCV score of ``make_smoothing_spline(x, y, lam)``, from its hat matrix."""
    n = x.size
    hat = make_smoothing_spline(x, np.eye(n), lam=lam)(x)  # column i: the fit of e_i
    resid = y - hat @ y
    return float(n * resid @ resid / np.trace(np.eye(n) - hat) ** 2)


def test_woltring_smoothing_agrees_with_scipy_gcv_spline() -> None:
    rng = np.random.default_rng(7)
    x = np.r_[-10:0, 8:18].astype(float)
    y = np.sin(x / 6.0)[:, None] * [0.1, 0.05, 0.02] + rng.normal(0, 0.002, size=(20, 3))
    fitted, lam = _gcv_smooth(x, y)
    for c in range(3):
        # The same smoothing spline as SciPy's for the same lam ...
        ref = make_smoothing_spline(x, y[:, c], lam=float(lam[c]))(x)
        np.testing.assert_allclose(fitted[:, c], ref, atol=1e-10)
        # ... and a lam at least as good by GCV as the one SciPy chooses.
        spline = make_smoothing_spline(x, y[:, c], lam=None)
        scipy_fit = spline(x)
        best = [scipy_gcv(x, y[:, c], lam) for lam in np.geomspace(1e-4, 1e4, 33)]
        ours = scipy_gcv(x, y[:, c], float(lam[c]))
        assert ours <= min(best) * (1 + 1e-3)
        if c != 1:  # column 1: SciPy's bounded search stops in a local minimum
            np.testing.assert_allclose(fitted[:, c], scipy_fit, atol=5e-5)


def test_woltring_falls_back_with_few_anchors() -> None:
    traj = with_missing(line_traj(), slice(10, 14))
    out = fill_gaps(traj, GapFillSettings(method="woltring", context_frames=2))
    assert out.metadata["gap_fill"]["woltring_fallback"] == 1
    np.testing.assert_allclose(out.positions[10:14, 0, 0], np.arange(10, 14) / 100.0, atol=1e-12)


# --------------------------------------------------------------------------- low-pass


def noisy_sine(rate: float = 120.0, n: int = 600) -> tuple[Trajectories, NDArray[np.float64]]:
    t = np.arange(n) / rate
    clean = np.stack(
        [0.1 * np.sin(2 * np.pi * 1.0 * t), 0.05 * np.cos(2 * np.pi * 0.5 * t), t * 0], 1
    )
    rng = np.random.default_rng(11)
    noisy = clean + rng.normal(0, 0.002, size=clean.shape)
    return Trajectories.from_positions(noisy[:, None], ["A"], rate), clean


def test_lowpass_reduces_noise_without_phase_lag() -> None:
    traj, clean = noisy_sine()
    out = lowpass(traj, LowpassSettings(cutoff_hz=6.0, order=4))
    inner = slice(30, -30)
    before = np.sqrt(np.mean((traj.positions[inner, 0] - clean[inner]) ** 2))
    after = np.sqrt(np.mean((out.positions[inner, 0] - clean[inner]) ** 2))
    assert after < before / 3  # measured: 2.0 mm -> 0.61 mm
    # Zero phase: the peaks of the 1 Hz sine stay where they are (every 120 frames from 30).
    x = out.positions[:, 0, 0]
    peaks = [30 + 120 * k for k in range(5)]
    for p in peaks:
        window = x[p - 20 : p + 21]
        # sub-frame peak from a parabola through the top three samples
        i = int(np.argmax(window))
        a, b, c = window[i - 1 : i + 2]
        offset = i - 20 + 0.5 * (a - c) / (a - 2 * b + c)
        assert abs(offset) < 0.5
    # and the lag that best aligns filtered and clean is zero
    lags = np.arange(-5, 6)
    score = [np.sum(np.roll(x, lag)[50:-50] * clean[50:-50, 0]) for lag in lags]
    assert lags[int(np.argmax(score))] == 0
    np.testing.assert_array_equal(out.status, traj.status)
    meta = out.metadata["lowpass"]
    assert meta["cutoff_hz"] == 6.0 and meta["order"] == 4 and meta["effective_order"] == 8
    assert meta["zero_phase"] is True and meta["padlen"] == 15
    assert (meta["runs_filtered"], meta["samples_filtered"]) == (1, 600)


def test_lowpass_runs_gaps_and_short_runs() -> None:
    traj, _ = noisy_sine()
    traj = with_missing(with_missing(traj, slice(200, 210)), slice(220, 600))  # run 210..220 short
    traj = traj.replace(status=np.where(traj.present, Status.FILLED_SPLINE, Status.MISSING))
    out = lowpass(traj)
    np.testing.assert_array_equal(out.status, traj.status)
    assert np.all(np.isnan(out.positions[200:210, 0]))
    np.testing.assert_array_equal(out.positions[210:220], traj.positions[210:220])
    alone = lowpass(traj.slice_frames(0, 200))
    np.testing.assert_array_equal(out.positions[:200], alone.positions)
    meta = out.metadata["lowpass"]
    assert (meta["runs_filtered"], meta["runs_left"], meta["samples_left"]) == (1, 1, 10)


def test_lowpass_equals_sosfiltfilt_run_by_run() -> None:
    traj, _, _ = cut_gaps(10, seed=4)  # 41 markers, 451 runs of many lengths
    out = lowpass(traj, LowpassSettings(cutoff_hz=8.0, order=3))
    sos = butter(3, 8.0, output="sos", fs=traj.frame_rate)
    expect = traj.positions.copy()
    for j, name in enumerate(traj.marker_ids):
        for a, b in traj.segments(name):
            expect[a:b, j] = sosfiltfilt(sos, traj.positions[a:b, j], axis=0)
    np.testing.assert_allclose(out.positions, expect, rtol=0, atol=1e-15)
    assert out.metadata["lowpass"]["runs_filtered"] == 451
    assert out.metadata["lowpass"]["padlen"] == 3 * (
        2 * len(sos) + 1 - 1
    )  # one first-order section


def test_cutoff_at_or_above_nyquist_is_an_error() -> None:
    traj, _ = noisy_sine(rate=120.0)
    for cutoff in (60.0, 75.0):
        with pytest.raises(GapFillError, match="Nyquist frequency 60 Hz") as info:
            lowpass(traj, LowpassSettings(cutoff_hz=cutoff))
        assert isinstance(info.value, OpticapError) and isinstance(info.value, ValueError)
        assert "\n" not in str(info.value)
    lowpass(traj, LowpassSettings(cutoff_hz=59.0))


# --------------------------------------------------------------------------- settings, speed


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_gap_frames": 0},
        {"max_gap_frames": 2.5},
        {"max_gap_s": 0.0},
        {"max_gap_s": float("nan")},
        {"method": "linear"},
        {"context_frames": 0},
        {"fill_predicted": "yes"},
    ],
)
def test_bad_gap_settings(kwargs: dict[str, object]) -> None:
    with pytest.raises(GapFillError):
        GapFillSettings(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("kwargs", [{"cutoff_hz": 0.0}, {"cutoff_hz": -1.0}, {"order": 0}])
def test_bad_lowpass_settings(kwargs: dict[str, object]) -> None:
    with pytest.raises(GapFillError):
        LowpassSettings(**kwargs)  # type: ignore[arg-type]


def test_deterministic() -> None:
    traj, _, _ = cut_gaps(10, seed=3)
    for method in ("spline", "woltring"):
        settings = GapFillSettings(method=method)  # type: ignore[arg-type]
        a, b = fill_gaps(traj, settings), fill_gaps(traj, settings)
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.metadata == b.metadata
    np.testing.assert_array_equal(lowpass(traj).positions, lowpass(traj).positions)


def test_fast_for_30_markers_2000_frames() -> None:
    truth = cmu_excerpt().points_world
    pos = np.concatenate([truth, truth[::-1], truth])[:2000, :30].copy()
    rng = np.random.default_rng(1)
    for j in range(30):
        for s in rng.integers(0, 1990, size=10):
            pos[s : s + rng.integers(1, 15), j] = np.nan
    traj = Trajectories.from_positions(pos, [f"T{j:04d}" for j in range(30)], 120.0)
    t0 = time.perf_counter()
    out = fill_gaps(traj)
    out = fill_gaps(traj, GapFillSettings(method="woltring"))
    lowpass(out)
    assert time.perf_counter() - t0 < 5.0  # measured about 0.5 s on a loaded 2-core machine
    assert out.metadata["gap_fill"]["gaps_filled"] > 200


# --------------------------------------------------------------------------- real gaps


@pytest.mark.parametrize(
    ("name", "interior"),
    [
        ("others/Gait.c3d", False),  # Motion Analysis, 100 Hz: track ends only, no interior gap
        ("c3d.org/sample20/phasespace_sample.c3d", True),  # PhaseSpace, 30 Hz: 226 real gaps
    ],
)
def test_real_gaps_of_recorded_takes(name: str, interior: bool) -> None:
    from opticap.io.c3d import read_c3d

    path = BTKDATA / name
    if not path.exists():
        pytest.skip(f"{path} not present (../shared/data)")
    motion = read_c3d(path)
    traj = Trajectories.from_positions(motion.points_world, motion.names, motion.rate_hz)
    out = fill_gaps(traj)
    limit = math.floor(0.1 * motion.rate_hz + 1e-9)
    meta = out.metadata["gap_fill"]
    assert meta["limit_frames"] == limit
    assert (meta["gaps_filled"] > 100) if interior else (meta["gaps_filled"] == 0)
    present = traj.present
    filled = 0
    for j in range(traj.n_markers):
        rows = np.flatnonzero(present[:, j])
        if rows.size == 0:
            assert not out.present[:, j].any()
            continue
        # Nothing changes outside the marker's first and last measured frames.
        assert not out.present[: rows[0], j].any() and not out.present[rows[-1] + 1 :, j].any()
        for a, b in itertools.pairwise(rows):
            length = b - a - 1
            if length:
                gap = out.status[a + 1 : b, j] == Status.FILLED_SPLINE
                assert gap.all() if length <= limit else not gap.any()
                filled += int(length <= limit)
    assert filled == meta["gaps_filled"]
    if interior:
        # Filled samples move no faster than measured ones do.
        speed = np.linalg.norm(np.diff(out.positions, axis=0), axis=2) * motion.rate_hz
        both = (out.status[1:] != Status.MISSING) & (out.status[:-1] != Status.MISSING)
        fill = Status.FILLED_SPLINE
        touches = (out.status[1:] == fill) | (out.status[:-1] == fill)
        assert np.max(speed[both & touches]) < 1.5 * np.max(speed[both & ~touches])
