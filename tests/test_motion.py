"""Marker motion for synthetic takes: the CMU excerpt, resampling, rigid segments, capsules."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from opticap.io.c3d import MarkerMotion
from opticap.synth import motion as mo

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CMU_C3D = SHARED / "c3d" / "cmu" / "01_01.c3d"
ROOT = Path(__file__).resolve().parents[1]
HEAD = ("LFHD", "RFHD", "LBHD", "RBHD")
FEET = ("LHEE", "RHEE", "LTOE", "RTOE", "LMT5", "RMT5")
MARKER_RADIUS_M = 0.007


@pytest.fixture(scope="module")
def excerpt() -> MarkerMotion:
    return mo.place_in_volume(mo.cmu_excerpt())


# --------------------------------------------------------------------------- the CMU excerpt


def test_excerpt_loads_41_markers_at_120_hz_z_up() -> None:
    motion = mo.cmu_excerpt()
    assert motion.n_markers == 41 and "RBAC-1" not in motion.names
    assert motion.rate_hz == 120.0
    assert 7.5 < motion.duration_s < 12.5
    head_z = motion.select(HEAD).points_world[..., 2].mean(axis=1)
    feet_z = motion.select(FEET).points_world[..., 2].mean(axis=1)
    assert np.all(head_z - feet_z > 1.2)  # z up, every frame
    lowest = np.nanmin(motion.select(FEET).points_world[..., 2])
    assert 0.0 < lowest < 0.06  # the floor is z = 0: feet markers just above it
    data = ROOT / "src" / "opticap" / "data"
    assert (data / mo.CMU_EXCERPT_FILE).stat().st_size < 1_000_000
    acknowledgement = (data / "CMU_ACKNOWLEDGEMENT.txt").read_text()
    assert "obtained from mocap.cs.cmu.edu" in acknowledgement
    assert "NSF EIA-0196217" in acknowledgement
    assert f"C3D frames {motion.first_frame} to {motion.first_frame + motion.n_frames - 1}" in (
        acknowledgement
    )


def test_excerpt_stays_within_a_2_m_square_after_placement(excerpt: MarkerMotion) -> None:
    xy = excerpt.points_world[..., :2]
    assert np.nanmax(np.abs(xy)) <= 1.0  # metres: the 2 x 2 m square around the centre
    recorded = mo.cmu_excerpt()
    np.testing.assert_array_equal(excerpt.points_world[..., 2], recorded.points_world[..., 2])
    moved = mo.place_in_volume(recorded, (0.5, -2.0), centre_on="mean")
    mean_xy = np.nanmean(moved.points_world[..., :2].reshape(-1, 2), axis=0)
    np.testing.assert_allclose(mean_xy, [0.5, -2.0], atol=1e-9)
    raised = MarkerMotion(recorded.names, recorded.points_world + np.array([0, 0, 0.3]), 120.0)
    floored = mo.place_in_volume(raised, floor="markers", marker_radius_m=MARKER_RADIUS_M)
    lowest = np.nanmin(floored.points_world[..., 2], axis=1)
    assert np.percentile(lowest, 1.0) == pytest.approx(MARKER_RADIUS_M, abs=1e-9)


def _load_tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "make_cmu_excerpt", ROOT / "tools" / "make_cmu_excerpt.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_packaged_excerpt_is_what_the_tool_makes(tmp_path: Path) -> None:
    if not CMU_C3D.is_file():
        pytest.skip(f"shared CMU file {CMU_C3D} not found")
    tool = _load_tool()
    npz_path, _ = tool.make_excerpt(CMU_C3D, tmp_path)
    packaged = ROOT / "src" / "opticap" / "data" / mo.CMU_EXCERPT_FILE
    with np.load(npz_path) as made, np.load(packaged) as shipped:
        assert sorted(made.files) == sorted(shipped.files)
        for key in made.files:
            np.testing.assert_array_equal(made[key], shipped[key], err_msg=key)
    assert (tmp_path / "CMU_ACKNOWLEDGEMENT.txt").read_text() == (
        packaged.parent / "CMU_ACKNOWLEDGEMENT.txt"
    ).read_text()


def test_window_rule_picks_the_longest_window_that_fits() -> None:
    tool = _load_tool()
    # One marker walks 0 -> 3 m along x over 3 s, then stands still for 2 s.
    t = np.arange(0, 5.0, 0.01)
    x = np.minimum(t, 3.0)
    motion = MarkerMotion(("m",), np.stack([x, 0 * t, 0 * t + 1], axis=-1)[:, None], 100.0)
    start, length, side = tool.choose_window(motion, duration_s=4.0, max_side_m=0.5)
    assert side <= 0.5
    assert length == 250  # the last 0.5 m of walking (50 samples) + 2 s standing (200)
    assert start == motion.n_frames - length
    start, length, side = tool.choose_window(motion, duration_s=1.0, max_side_m=0.5)
    assert (length, side) == (100, 0.0) and start >= 300  # 1 s fits standing still


# --------------------------------------------------------------------------- resampling


def test_resample_25_fps_matches_the_recording(excerpt: MarkerMotion) -> None:
    camera = mo.resample(excerpt, 25.0)
    assert camera.rate_hz == 25.0 and camera.names == excerpt.names
    assert camera.n_frames == int(excerpt.duration_s * 25) + 1
    # Every 5th camera frame (0.2 s) falls on a 120 Hz sample (every 24th).
    k = np.arange(0, camera.n_frames, 5)
    exact = np.abs(camera.points_world[k] - excerpt.points_world[k // 5 * 24])
    assert np.nanmax(exact) < 1e-9  # metres
    # Elsewhere it stays close to the straight line between the two neighbouring
    # samples: measured 0.05 mm median, 0.59 mm 99th percentile, 2.3 mm at most,
    # where STRN stalls for two samples and then jumps 23 mm (a glitch in the
    # recording, which a spline through the samples must follow).
    t = camera.times_s
    j = np.minimum(np.floor(t * 120 + 1e-9).astype(int), excerpt.n_frames - 2)
    w = (t * 120 - j)[:, None, None]
    linear = (1 - w) * excerpt.points_world[j] + w * excerpt.points_world[j + 1]
    between = np.linalg.norm(camera.points_world - linear, axis=-1)
    assert np.percentile(between, 99) < 1e-3  # metres
    assert np.max(between) < 3e-3


def test_spline_predicts_left_out_samples_to_a_millimetre(excerpt: MarkerMotion) -> None:
    """Fit every other sample (60 Hz) and predict the samples left out."""
    half = MarkerMotion(excerpt.names, excerpt.points_world[::2], 60.0)
    predicted = mo.MotionSampler(half).at(excerpt.times_s[1::2])
    error_mm = np.linalg.norm(predicted - excerpt.points_world[1::2], axis=-1) * 1e3
    error_mm = error_mm[np.isfinite(error_mm)]
    assert np.median(error_mm) < 0.3  # measured 0.20 mm
    assert np.sqrt(np.mean(error_mm**2)) < 1.2  # measured 0.91 mm (fast jumps, landing impacts)


def test_short_gaps_are_filled_long_gaps_stay_nan() -> None:
    truth = mo.random_smooth(3, 4.0, 120.0, seed=1, extent_m=1.0, speed_m_s=1.0)
    points = np.array(truth.points_world)
    points[100:112, 0] = np.nan  # 12 samples = 0.1 s: bridged
    points[200:260, 1] = np.nan  # 0.5 s: kept as a gap
    points[:10, 2] = np.nan  # before the first sample of marker 2: no extrapolation
    gappy = MarkerMotion(truth.names, points, 120.0)
    filled = mo.resample(gappy, 120.0)
    short = np.linalg.norm(
        filled.points_world[100:112, 0] - truth.points_world[100:112, 0], axis=-1
    )
    assert np.all(np.isfinite(short)) and short.max() < 2e-3  # metres, at 1 m/s
    assert np.isnan(filled.points_world[200:260, 1]).all()
    assert (
        np.isfinite(filled.points_world[199, 1]).all()
        and np.isfinite(filled.points_world[260, 1]).all()
    )
    assert np.isnan(filled.points_world[:10, 2]).all()
    times = np.array([-0.5, 0.0, 1.0 / 240, 10.0])
    at = mo.MotionSampler(gappy).at(times)
    assert at.shape == (4, 3, 3)
    assert np.isnan(at[0]).all() and np.isnan(at[3]).all()
    np.testing.assert_allclose(at[1, 0], truth.points_world[0, 0], atol=1e-12)
    mid = 0.5 * (truth.points_world[0, 0] + truth.points_world[1, 0])
    assert np.linalg.norm(at[2, 0] - mid) < 1e-4


def test_resample_with_camera_times() -> None:
    source = mo.orbit(2, radius_m=1.0, period_s=2.0, duration_s=2.0, rate_hz=100.0)
    times = 0.013 + np.arange(10) / 30.0
    camera = mo.resample(source, 30.0, times)
    angle = 2 * np.pi * times / 2.0
    np.testing.assert_allclose(camera.points_world[:, 0, 0], np.cos(angle), atol=1e-6)
    with pytest.raises(ValueError, match="evenly spaced"):
        mo.resample(source, 25.0, times)


# --------------------------------------------------------------------------- rigid segments


def test_cmu_segments_cover_the_excerpt_once(excerpt: MarkerMotion) -> None:
    listed = [m for markers in mo.CMU_SEGMENTS.values() for m in markers]
    assert sorted(listed) == sorted(excerpt.names)


def test_rigidify_makes_segments_rigid_and_stays_close(excerpt: MarkerMotion) -> None:
    rigid, fits = mo.rigidify(excerpt)
    by_name = {fit.name: fit for fit in fits}
    assert [f.name for f in fits] == list(mo.CMU_SEGMENTS)
    for fit in fits:
        index = [excerpt.index(n) for n in fit.markers]
        if not fit.rigid:
            assert len(fit.markers) < 3 and fit.reason == "fewer than 3 markers"
            np.testing.assert_array_equal(
                rigid.points_world[:, index], excerpt.points_world[:, index]
            )
            continue
        p = rigid.points_world[:, index]
        distance = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
        spread = np.nanmax(distance, axis=0) - np.nanmin(distance, axis=0)
        assert spread.max() < 1e-9, fit.name  # metres
        assert fit.rms_change_m < 0.015, fit.name
    assert not by_name["l_thigh"].rigid and by_name["pelvis"].rigid
    # Measured: pelvis 2.8, feet 1.5, forearms 1.5-2.1, upper arms 3.8, thorax 6.5,
    # head 11.1 mm RMS (the head markers drift by up to 55 mm for 1 s of the excerpt).
    assert by_name["pelvis"].rms_change_m < 0.004
    assert by_name["l_foot"].rms_change_m < 0.003
    change = np.linalg.norm(rigid.points_world - excerpt.points_world, axis=-1)
    assert np.sqrt(np.nanmean(change**2)) < 0.006  # all markers: measured 4.6 mm


def test_rigidify_recovers_a_noisy_rigid_body() -> None:
    truth = mo.rigid_body_spin(5, duration_s=2.0, rate_hz=100.0, seed=3)
    rng = np.random.default_rng(0)
    noisy_points = truth.points_world + rng.normal(0, 0.001, truth.points_world.shape)
    noisy_points[50, 0] = np.nan
    noisy = MarkerMotion(truth.names, noisy_points, truth.rate_hz)
    segments = {"body": truth.names}
    rigid, (fit,) = mo.rigidify(noisy, segments)
    assert np.isnan(rigid.points_world[50, 0]).all()  # missing stays missing by default
    before = np.sqrt(np.nanmean(np.sum((noisy_points - truth.points_world) ** 2, axis=-1)))
    after = np.sqrt(np.nanmean(np.sum((rigid.points_world - truth.points_world) ** 2, axis=-1)))
    # A pose has 6 degrees of freedom for 15 coordinates: noise shrinks to about
    # sqrt(6 / 15) = 0.63 of itself (measured 0.62).
    assert after < 0.7 * before
    filled, _ = mo.rigidify(noisy, segments, fill_missing=True)
    assert np.linalg.norm(filled.points_world[50, 0] - truth.points_world[50, 0]) < 0.003
    assert fit.R_world_from_segment.shape == (truth.n_frames, 3, 3)
    np.testing.assert_allclose(
        np.linalg.det(fit.R_world_from_segment), 1.0, atol=1e-12
    )  # proper rotations
    exact, _ = mo.rigidify(truth, segments)
    np.testing.assert_allclose(exact.points_world, truth.points_world, atol=1e-9)


def test_rigidify_checks_segments(excerpt: MarkerMotion) -> None:
    with pytest.raises(ValueError, match="in both"):
        mo.rigidify(excerpt, {"a": ("LFHD", "RFHD", "LBHD"), "b": ("LBHD", "RBHD", "C7")})
    with pytest.raises(ValueError, match="not in the motion"):
        mo.rigidify(excerpt, {"a": ("LFHD", "RFHD", "NOPE")})


# --------------------------------------------------------------------------- capsules


def _distance_to_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Independent check: distance of points (F, M, 3) to segments (F, K, 3): (F, K, M)."""
    out = np.empty((points.shape[0], a.shape[1], points.shape[1]))
    for k in range(a.shape[1]):
        ab = b[:, k] - a[:, k]
        length2 = np.maximum(np.einsum("fi,fi->f", ab, ab), 1e-300)
        s = np.einsum("fmi,fi->fm", points - a[:, k, None], ab) / length2[:, None]
        closest = a[:, k, None] + np.clip(s, 0, 1)[..., None] * ab[:, None]
        out[:, k] = np.linalg.norm(points - closest, axis=-1)
    return out


def test_capsules_never_contain_a_marker(excerpt: MarkerMotion) -> None:
    capsules = mo.body_capsules(
        excerpt.points_world, excerpt.names, marker_radius_m=MARKER_RADIUS_M
    )
    f, k = excerpt.n_frames, len(mo.CMU_CAPSULE_RADII_M)
    assert capsules.endpoints_world.shape == (f, k, 2, 3)
    assert capsules.radii_m.shape == (f, k)
    assert set(capsules.names) == set(mo.CMU_CAPSULE_RADII_M)
    a, b = capsules.endpoints_world[:, :, 0], capsules.endpoints_world[:, :, 1]
    distance = _distance_to_segments(excerpt.points_world, a, b)
    clearance = distance - capsules.radii_m[..., None] - MARKER_RADIUS_M
    assert np.nanmin(clearance) > 0  # every marker, every capsule, every frame
    nominal = np.array([mo.CMU_CAPSULE_RADII_M[n] for n in capsules.names])
    assert np.all(capsules.radii_m <= nominal)
    # Still limb-sized (measured medians: torso 0.10, thighs 0.047, upper arms 0.035,
    # shanks 0.032, forearms 0.027-0.034, head 0.074 m).
    median = dict(zip(capsules.names, np.median(capsules.radii_m, axis=0), strict=True))
    assert median["torso"] > 0.08 and median["head"] > 0.06
    assert min(median[n] for n in ("l_thigh", "r_thigh")) > 0.04
    assert min(median[n] for n in capsules.names) > 0.02


def test_capsules_single_frame_and_missing_markers(excerpt: MarkerMotion) -> None:
    frame = np.array(excerpt.points_world[10])
    one = mo.body_capsules(frame, excerpt.names)
    assert one.endpoints_world.shape == (10, 2, 3) and one.radii_m.shape == (10,)
    frame[excerpt.index("LELB")] = np.nan
    gone = mo.body_capsules(frame, excerpt.names)
    lost = {n for n, r in zip(gone.names, gone.radii_m, strict=True) if np.isnan(r)}
    assert lost == {"l_upper_arm", "l_forearm"}
    assert np.isnan(gone.endpoints_world[gone.names.index("l_forearm")]).all()
    with pytest.raises(ValueError, match="'LFWT' is needed"):
        mo.body_capsules(np.zeros((3, 3)), ("a", "b", "c"))


# --------------------------------------------------------------------------- procedural motions


def test_static_grid() -> None:
    grid = mo.static_grid(3, 0.25, 1.5, n_frames=4, rate_hz=30.0)
    assert grid.points_world.shape == (4, 9, 3) and grid.rate_hz == 30.0
    np.testing.assert_allclose(grid.marker("grid_00_00")[0], [-0.25, -0.25, 1.5])
    np.testing.assert_allclose(grid.marker("grid_02_01")[0], [0.0, 0.25, 1.5])
    assert np.ptp(grid.points_world, axis=0).max() == 0.0


def test_rigid_body_spin_is_rigid_and_seeded() -> None:
    body = mo.rigid_body_spin(4, radius_m=0.1, seed=5)
    p = body.points_world
    distance = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
    assert np.ptp(distance, axis=0).max() < 1e-12
    off = ~np.eye(4, dtype=bool)
    assert distance[0][off].min() >= 0.05
    np.testing.assert_array_equal(mo.rigid_body_spin(4, radius_m=0.1, seed=5).points_world, p)
    assert not np.allclose(mo.rigid_body_spin(4, radius_m=0.1, seed=6).points_world, p)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) * body.rate_hz
    assert speed.max() < 2.0  # smooth: no jumps (m/s)


def test_random_smooth_stays_in_its_box_at_its_speed() -> None:
    motion = mo.random_smooth(20, 20.0, 100.0, seed=2, extent_m=1.5, speed_m_s=0.8)
    offset = motion.points_world - np.array([0.0, 0.0, 1.0])
    assert np.abs(offset).max() <= 0.75 + 1e-12
    speed = np.linalg.norm(np.diff(motion.points_world, axis=0), axis=-1) * motion.rate_hz
    rms = np.sqrt(np.mean(speed**2))
    assert rms == pytest.approx(0.8, rel=0.15)
    again = mo.random_smooth(20, 20.0, 100.0, seed=2, extent_m=1.5, speed_m_s=0.8)
    np.testing.assert_array_equal(again.points_world, motion.points_world)
    acceleration = np.diff(motion.points_world, 2, axis=0) * motion.rate_hz**2
    assert np.abs(acceleration).max() < 20.0  # m/s^2: smooth


def test_orbit() -> None:
    motion = mo.orbit(4, radius_m=0.6, period_s=2.0, height_m=1.2, duration_s=2.0, rate_hz=50.0)
    radius = np.linalg.norm(motion.points_world[..., :2], axis=-1)
    np.testing.assert_allclose(radius, 0.6)
    np.testing.assert_allclose(motion.points_world[..., 2], 1.2)
    np.testing.assert_allclose(motion.points_world[0], motion.points_world[-1], atol=1e-12)
    np.testing.assert_allclose(motion.marker("orbit_1")[0], [0.0, 0.6, 1.2], atol=1e-12)
