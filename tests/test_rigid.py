"""Rigid bodies: Kabsch fits, learned shapes, 6-DoF poses and rigid-body gap filling."""

from __future__ import annotations

import functools
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from opticap.correspondence.match import match_take
from opticap.labelling.rigid import (
    RigidBody,
    RigidBodyError,
    _run_lengths,
    fill_rigid,
    kabsch,
    rigid_poses,
)
from opticap.model.trajectories import Status, Trajectories
from opticap.synth.motion import (
    CMU_SEGMENTS,
    MotionSampler,
    cmu_excerpt,
    place_in_volume,
    rigid_body_spin,
    rigidify,
)
from opticap.synth.observe import observe
from opticap.synth.rigs import ring_rig
from opticap.tracking.gapfill import GapFillSettings, fill_gaps

FloatArray = NDArray[np.float64]

SHAPE = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.08, 0.0], [0.02, 0.03, 0.06]])
SHAPE = SHAPE - SHAPE.mean(axis=0)
NAMES = ("a", "b", "c", "d")


def spinning(n_frames: int = 60, seed: int = 0) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Points (F, 4, 3) of SHAPE under random smooth poses, and the poses R (F,3,3), t (F,3)."""
    rng = np.random.default_rng(seed)
    f = np.arange(n_frames)[:, None]
    rotvec = rng.normal(size=3) + 0.05 * f * rng.normal(size=3)
    rotation = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.array([0.5, -0.2, 1.0]) + 0.01 * f * np.array([1.0, 0.5, -0.2])
    return np.einsum("fij,kj->fki", rotation, SHAPE) + t[:, None], rotation, t


def angle_deg(a: FloatArray, b: FloatArray) -> FloatArray:
    """(F,) angle of the rotation between a and b (F, 3, 3), degrees."""
    rel = np.einsum("fji,fjk->fik", a, b)
    return np.degrees(np.linalg.norm(Rotation.from_matrix(rel).as_rotvec(), axis=1))


# --------------------------------------------------------------------------- kabsch


def test_kabsch_recovers_pose_and_scale() -> None:
    points, rotation, t = spinning()
    r, tt, s = kabsch(SHAPE, points)
    assert np.allclose(r, rotation, atol=1e-12) and np.allclose(tt, t) and np.allclose(s, 1.0)
    r, tt, s = kabsch(SHAPE, 1.7 * (points - t[:, None]) + t[:, None], scale=True)
    assert np.allclose(r, rotation, atol=1e-12) and np.allclose(s, 1.7)
    assert np.allclose(tt, t)  # SHAPE is centred, so t is where its centroid goes
    # Single frame: the frame axis is dropped.
    r1, t1, s1 = kabsch(SHAPE, points[3])
    assert r1.shape == (3, 3) and t1.shape == (3,) and s1.shape == ()


def test_kabsch_never_mirrors_and_needs_three_points() -> None:
    mirrored = SHAPE * np.array([1.0, 1.0, -1.0])
    r, _, _ = kabsch(SHAPE, mirrored)
    assert np.isclose(np.linalg.det(r), 1.0)
    points, rotation, _ = spinning(5)
    points = points.copy()
    points[1, :2] = np.nan  # 2 usable
    weights = np.ones((5, 4))
    weights[2, [0, 1]] = 0.0  # 2 usable
    points[3, 0] = 1e3  # an outlier, but weight 0 removes it
    weights[3, 0] = 0.0
    r, t, s = kabsch(SHAPE, points, weights)
    assert np.isnan(r[1]).all() and np.isnan(t[2]).all() and np.isnan(s[1])
    assert np.allclose(r[[0, 3, 4]], rotation[[0, 3, 4]])
    with pytest.raises(ValueError, match="points"):
        kabsch(SHAPE, points[:, :3])


# --------------------------------------------------------------------------- bodies and poses


def traj_of(points: FloatArray, names: tuple[str, ...] = NAMES) -> Trajectories:
    return Trajectories.from_positions(points, names, 100.0, labelled=True)


def test_learned_shape_and_poses_match_the_truth() -> None:
    points, rotation, t = spinning()
    rng = np.random.default_rng(3)
    noisy = points + rng.normal(scale=1e-4, size=points.shape)
    noisy[:30, 3] = np.nan  # "d" only from frame 30
    noisy[45:, 0] = np.nan  # and "a" only up to 44: only frames 30-44 see all four
    traj = traj_of(noisy)
    body = RigidBody.from_trajectories(traj, NAMES, "prop")
    assert body.name == "prop" and body.markers == NAMES
    # Same shape up to a rigid motion.
    r, tt, _ = kabsch(body.shape_m, SHAPE)
    assert np.abs(body.shape_m @ r.T + tt - SHAPE).max() < 3e-4
    assert np.allclose(body.shape_m.mean(axis=0), 0.0, atol=1e-12)
    poses = rigid_poses(traj, body)
    assert poses.n_markers.tolist() == [3] * 30 + [4] * 15 + [3] * 15
    # SHAPE = r @ body + tt, so R_world_from_body = R_world_from_true @ r.
    err = angle_deg(rotation @ r, poses.R_world_from_body)
    assert err.max() < 0.5
    origin = t + np.einsum("fij,j->fi", rotation, tt)  # the body origin in the world
    assert np.allclose(poses.t_world_from_body, origin, atol=5e-4)
    assert np.all(poses.rms_residual_m < 4e-4)
    assert poses.euler_deg().shape == (60, 3) and poses.quaternions_xyzw().shape == (60, 4)


def test_poses_are_nan_with_fewer_than_three_markers(tmp_path: Path) -> None:
    points, _, _ = spinning(10)
    points[4, :2] = np.nan
    traj = traj_of(points)
    body = RigidBody("prop", NAMES, SHAPE)
    poses = rigid_poses(traj, body)
    assert not poses.valid[4] and poses.valid.sum() == 9 and poses.n_markers[4] == 2
    assert np.isnan(poses.euler_deg()[4]).all()
    text = poses.to_csv(tmp_path / "p.csv").read_text().splitlines()
    assert text[0] == "frame,x,y,z,qx,qy,qz,qw,rms_residual_mm,n_markers"
    assert len(text) == 11 and text[5].startswith("4,,,")
    # PREDICTED samples are not used unless asked for.
    status = traj.status.copy()
    status[2, :2] = Status.PREDICTED
    poses = rigid_poses(traj.replace(status=status), body)
    assert not poses.valid[2]
    poses = rigid_poses(traj.replace(status=status), body, use=(Status.MEASURED, Status.PREDICTED))
    assert poses.valid[2]


def test_an_outlier_marker_is_dropped() -> None:
    """One marker 1 cm off in some frames (a mislabel, a ghost): left out, the pose kept."""
    points, rotation, t = spinning(80)
    rng = np.random.default_rng(5)
    noisy = points + rng.normal(scale=0.2e-3 / np.sqrt(3), size=points.shape)
    bad_frames = np.arange(3, 80, 7)
    bad_marker = bad_frames % 4
    direction = rng.normal(size=(bad_frames.size, 3))
    noisy[bad_frames, bad_marker] += 0.01 * direction / np.linalg.norm(direction, axis=1)[:, None]
    noisy[40, 1] = np.nan  # a frame with 3 markers: nothing can be dropped there
    traj = traj_of(noisy)
    body = RigidBody("prop", NAMES, SHAPE)
    poses = rigid_poses(traj, body)
    expected = np.zeros((80, 4), dtype=bool)
    expected[bad_frames, bad_marker] = True
    assert np.array_equal(poses.dropped, expected)
    assert poses.n_markers[bad_frames].tolist() == [3] * bad_frames.size
    assert poses.n_markers[40] == 3 and poses.n_markers.sum() == 4 * 80 - bad_frames.size - 1
    err = angle_deg(rotation, poses.R_world_from_body)
    assert err.max() < 0.5 and np.abs(poses.t_world_from_body - t).max() < 1e-3
    assert poses.rms_residual_m.max() < 1e-3
    # Without the drop the 1 cm error tilts the pose by degrees.
    plain = rigid_poses(traj, body, outlier_factor=None)
    assert not plain.dropped.any() and angle_deg(rotation, plain.R_world_from_body).max() > 2.0
    # Noise alone (0.2 mm) never drops a marker.
    clean = rigid_poses(traj_of(points + rng.normal(scale=1e-4, size=points.shape)), body)
    assert not clean.dropped.any()


def test_residual_weighting() -> None:
    """A sample with a large triangulation residual counts less (NaN counts as the median)."""
    points, rotation, _ = spinning(20)
    obs = points.copy()
    obs[:, 0, 0] += 0.002  # marker "a" 2 mm off everywhere, under the outlier gate
    residual = np.full((20, 4), 0.1)
    residual[:, 0] = 2.0
    residual[:5, 2] = np.nan
    traj = traj_of(obs).replace(residual_px=residual)
    body = RigidBody("prop", NAMES, SHAPE)
    weighted = angle_deg(rotation, rigid_poses(traj, body).R_world_from_body)
    equal = angle_deg(rotation, rigid_poses(traj, body, weighting="equal").R_world_from_body)
    assert weighted.max() < 0.1 * equal.min()
    with pytest.raises(RigidBodyError, match="weighting"):
        rigid_poses(traj, body, weighting="cams")  # type: ignore[arg-type]
    with pytest.raises(RigidBodyError, match="outlier_factor"):
        rigid_poses(traj, body, outlier_factor=0.0)
    with pytest.raises(RigidBodyError, match="outlier_min_m"):
        rigid_poses(traj, body, outlier_min_m=-1.0)


def test_body_errors() -> None:
    points, _, _ = spinning(10)
    traj = traj_of(points)
    with pytest.raises(RigidBodyError, match="not in the trajectories"):
        RigidBody.from_trajectories(traj, ("a", "b", "zz"))
    sparse = points.copy()
    sparse[:, 2:] = np.nan
    with pytest.raises(RigidBodyError, match="no frame measures 3"):
        RigidBody.from_trajectories(traj_of(sparse), NAMES)
    with pytest.raises(RigidBodyError, match="at least 3"):
        RigidBody("x", ("a", "b"), SHAPE[:2])
    with pytest.raises(RigidBodyError, match="not in the trajectories"):
        rigid_poses(traj, RigidBody("x", ("a", "b", "q"), SHAPE[:3]))


def test_run_lengths() -> None:
    mask = np.array([[1, 0], [1, 1], [0, 1], [1, 1]], dtype=bool)
    assert _run_lengths(mask).tolist() == [[2, 0], [2, 3], [0, 3], [1, 3]]


# --------------------------------------------------------------------------- fill, unit level


def test_fill_rigid_writes_only_missing_and_spline_samples() -> None:
    points, _, _ = spinning(40)
    obs = points.copy()
    obs[10:20, 0] = np.nan  # a 10-frame gap in "a"
    obs[30:33, 1] = np.nan  # a 3-frame gap in "b"
    status = np.where(np.isnan(obs[..., 0]), Status.MISSING, Status.MEASURED).astype(np.uint8)
    obs[30, 1] = points[30, 1] + 0.01  # a spline-filled sample (wrong by 1 cm) ...
    status[30, 1] = Status.FILLED_SPLINE
    obs[31, 1] = points[31, 1] + 0.01  # ... and a tracker prediction, kept
    status[31, 1] = Status.PREDICTED
    traj = Trajectories.from_positions(obs, NAMES, 100.0, status, labelled=True, metadata={"x": 1})
    out = fill_rigid(traj, {"prop": NAMES, "other": ("zz", "yy")})
    filled = out.status == Status.FILLED_RIGID
    assert filled[10:20, 0].all() and filled[[30, 32], 1].all() and filled.sum() == 12
    assert out.status[31, 1] == Status.PREDICTED and np.allclose(out.positions[31, 1], obs[31, 1])
    assert np.abs(out.positions[filled] - points[filled]).max() < 1e-9
    assert np.isnan(out.residual_px[filled]).all() and (out.n_cameras[filled] == 0).all()
    keep = ~filled
    assert np.array_equal(out.positions[keep], traj.positions[keep], equal_nan=True)
    meta = out.metadata["rigid_fill"]
    assert out.metadata["x"] == 1 and meta["method"] == "rigid"
    assert meta["samples_filled"] == 12 and meta["spline_replaced"] == 1
    assert meta["samples_filled_per_marker"] == {"a": 10, "b": 2, "c": 0, "d": 0}
    assert meta["segments"]["other"]["skipped"].startswith("fewer than 3")
    assert meta["segments"]["prop"]["markers"] == list(NAMES)
    # The gap limit: the 10-frame gap is too long for 5 (the 3-frame run of b is not).
    short = fill_rigid(traj, {"prop": NAMES}, max_gap_frames=5)
    assert short.metadata["rigid_fill"]["samples_filled"] == 2
    # The spline pass afterwards leaves FILLED_RIGID samples alone.
    after = fill_gaps(out, GapFillSettings(max_gap_s=None))
    assert np.array_equal(after.status == Status.FILLED_RIGID, filled)
    assert np.array_equal(after.positions[filled], out.positions[filled])


def test_fill_rigid_checks_residual_and_donors() -> None:
    points, _, _ = spinning(20)
    obs = points.copy()
    obs[:, 0] = np.nan
    obs[5:10, 1] += 0.02  # "b" 2 cm off in frames 5-9: the fit residual is large there
    obs[15:, 2] = np.nan  # only b, d in 15..19: 2 donors
    traj = traj_of(obs)
    body = RigidBody("prop", NAMES, SHAPE)
    out = fill_rigid(traj, {"prop": NAMES}, shapes={"prop": body})
    filled = out.status[:, 0] == Status.FILLED_RIGID
    assert filled.tolist() == [True] * 5 + [False] * 5 + [True] * 5 + [False] * 5
    assert out.metadata["rigid_fill"]["segments"]["prop"]["shape"] == "given"
    loose = fill_rigid(traj, {"prop": NAMES}, shapes={"prop": body}, max_residual_m=0.05)
    assert (loose.status[:15, 0] == Status.FILLED_RIGID).all()
    with pytest.raises(RigidBodyError, match="min_markers"):
        fill_rigid(traj, {"prop": NAMES}, min_markers=1)
    with pytest.raises(RigidBodyError, match="in both"):
        fill_rigid(traj, {"p": NAMES, "q": ("a", "b", "c")})


def test_two_marker_fill_interpolates_the_turn() -> None:
    """Three markers, one hidden: the line of the other two and the end poses give the pose."""
    points, _, _ = spinning(60)
    three = points[:, :3]
    obs = three.copy()
    obs[20:40, 2] = np.nan
    traj = traj_of(obs, NAMES[:3])
    assert fill_rigid(traj, {"p": NAMES[:3]}).metadata["rigid_fill"]["samples_filled"] == 0
    out = fill_rigid(traj, {"p": NAMES[:3]}, min_markers=2)
    assert out.metadata["rigid_fill"]["two_marker_samples"] == 20
    err = np.linalg.norm(out.positions[20:40, 2] - three[20:40, 2], axis=-1)
    # The turn about the line is slerped between the poses at frames 19 and 40
    # (the true motion is not a slerp: it spins about a drifting axis).
    assert err.max() < 0.01


# --------------------------------------------------------------------------- CMU acceptance

RIGID_SEGMENTS = {k: v for k, v in CMU_SEGMENTS.items() if len(v) >= 3}
FPS = 100.0
GAP = 50


@functools.cache
def cmu_at_100hz(rigid: bool) -> tuple[tuple[str, ...], FloatArray]:
    motion = place_in_volume(cmu_excerpt())
    if rigid:
        motion, _ = rigidify(motion, fill_missing=True)
    times = np.arange(int(motion.duration_s * FPS) + 1) / FPS
    return motion.names, MotionSampler(motion).at(times)


def gap_mask(names: tuple[str, ...], n_frames: int) -> NDArray[np.bool_]:
    """50-frame gaps in every marker of the rigid segments, one marker of a segment at a time."""
    hide = np.zeros((n_frames, len(names)), dtype=bool)
    for markers in RIGID_SEGMENTS.values():
        for j, name in enumerate(markers):
            for i, start in enumerate((40, 420)):
                a = start + 75 * j + 7 * i
                if a + GAP < n_frames - 5:
                    hide[a : a + GAP, names.index(name)] = True
    return hide


def cut(rigid: bool, noise_m: float = 0.3e-3) -> tuple[Trajectories, FloatArray, NDArray[np.bool_]]:
    names, truth = cmu_at_100hz(rigid)
    rng = np.random.default_rng(7)
    # noise_m is the 3D RMS: per axis noise_m / sqrt(3).
    noisy = truth + rng.normal(scale=noise_m / np.sqrt(3.0), size=truth.shape)
    hide = gap_mask(names, len(truth)) & np.isfinite(truth[..., 0])
    noisy[hide] = np.nan
    return Trajectories.from_positions(noisy, names, FPS, labelled=True), truth, hide


def errors_mm(out: Trajectories, truth: FloatArray, mask: NDArray[np.bool_]) -> FloatArray:
    return np.asarray(np.linalg.norm(out.positions[mask] - truth[mask], axis=-1) * 1e3)


def columns(names: tuple[str, ...], segments: dict[str, tuple[str, ...]]) -> list[int]:
    return [names.index(m) for v in segments.values() for m in v]


def test_rigid_fill_of_rigidified_cmu_within_2mm() -> None:
    traj, truth, hide = cut(rigid=True)
    out = fill_rigid(traj, RIGID_SEGMENTS, max_gap_frames=GAP, min_markers=2)
    filled = out.status == Status.FILLED_RIGID
    assert np.array_equal(filled, hide)  # every hidden sample, nothing else
    # Segments of 4 and 5 markers (head, thorax, pelvis): 3 or more donors.
    big = np.zeros_like(hide)
    big[:, columns(traj.marker_ids, {k: v for k, v in RIGID_SEGMENTS.items() if len(v) > 3})] = True
    e = errors_mm(out, truth, hide & big)
    assert np.sqrt(np.mean(e**2)) < 1.0 and e.max() < 2.0, (np.sqrt(np.mean(e**2)), e.max())
    # Segments of 3 markers (arms, feet): two donors and an interpolated turn.
    e3 = errors_mm(out, truth, hide & ~big)
    spline = fill_gaps(traj, GapFillSettings(max_gap_frames=GAP, max_gap_s=None))
    es = errors_mm(spline, truth, hide & ~big)
    assert np.sqrt(np.mean(e3**2)) < 15.0
    assert np.sqrt(np.mean(e3**2)) < 0.3 * np.sqrt(np.mean(es**2))


def test_rigid_fill_beats_the_spline_on_real_cmu() -> None:
    traj, truth, hide = cut(rigid=False)
    out = fill_rigid(traj, RIGID_SEGMENTS, max_gap_frames=GAP, min_markers=2)
    filled = hide & (out.status == Status.FILLED_RIGID)
    assert filled.sum() > 0.7 * hide.sum()
    spline = fill_gaps(traj, GapFillSettings(max_gap_frames=GAP, max_gap_s=None))
    er, es = errors_mm(out, truth, filled), errors_mm(spline, truth, filled)
    assert np.sqrt(np.mean(er**2)) < 0.4 * np.sqrt(np.mean(es**2))
    assert np.median(er) < 0.5 * np.median(es)


# --------------------------------------------------------------------------- rendered prop


def test_poses_of_an_observed_prop() -> None:
    """rigid_body_spin(4) seen by 4 cameras (observation model) -> match_take -> rigid_poses."""
    motion = rigid_body_spin(4, duration_s=2.0)
    truth = motion.points_world
    rig = ring_rig(4, (1280, 1024), focal_px=0.8 * 1280, seed=0)
    obs = observe(truth, rig, fps=FPS, names=motion.names)
    points = match_take(obs.blobs, rig)
    # Identity from the truth (labelling is not under test): nearest true marker within 1 cm.
    d = np.linalg.norm(points.points_world[:, None] - truth[points.frame], axis=-1)
    near, dmin = d.argmin(axis=1), d.min(axis=1)
    pos = np.full(truth.shape, np.nan)
    order = np.argsort(-dmin)
    order = order[dmin[order] < 0.01]  # nearest last, so it wins a shared marker
    pos[points.frame[order], near[order]] = points.points_world[order]
    traj = Trajectories.from_positions(pos, motion.names, FPS, labelled=True)
    body = RigidBody.from_trajectories(traj, motion.names, "prop")
    poses = rigid_poses(traj, body)
    # The learned body frame is fixed in the true body: pose its shape on the truth.
    r_true, t_true, _ = kabsch(body.shape_m, truth)
    ok = poses.valid
    assert ok.mean() > 0.95
    ang = angle_deg(r_true[ok], poses.R_world_from_body[ok])
    pos_mm = np.linalg.norm(poses.t_world_from_body[ok] - t_true[ok], axis=1) * 1e3
    rms_ang, p95_ang = np.sqrt(np.mean(ang**2)), np.percentile(ang, 95)
    rms_pos, p95_pos = np.sqrt(np.mean(pos_mm**2)), np.percentile(pos_mm, 95)
    # Measured: 1.45 / 2.9 deg, 0.35 / 0.62 mm (markers 25-50 mm from the centre; plain
    # Kabsch, before the residual weighting and the outlier drop).
    assert rms_ang < 2.0 and p95_ang < 3.5, (rms_ang, p95_ang)
    assert rms_pos < 0.5 and p95_pos < 1.0, (rms_pos, p95_pos)


# ----------------------------------------------------------------------- rendered prop, issue #7


def _benchmark(name: str) -> ModuleType:
    """A module of benchmarks/ (the prop scene and its chain live in benchmarks/rigid_pose.py)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_rendered_prop_pose_within_half_a_degree_and_a_millimetre(tmp_path: Path) -> None:
    """Issue #7: a realistic 4-marker prop (10-17 cm) rendered by 4 cameras at 720x480,
    detected, tracked (track_take), posed: orientation RMS < 0.5 deg, origin RMS < 1 mm."""
    bench = _benchmark("rigid_pose")
    rig = ring_rig(4, (720, 480), seed=0)
    motion = bench.prop_motion("large")
    fps, n_frames = 50.0, 100
    tracks, _ = bench.chain_rendered(motion, rig, n_frames, fps, tmp_path / "videos")
    e = bench.measure(tracks, motion, n_frames, fps)
    assert e["posed"] == 1.0
    # Measured: 0.09 / 0.14 / 0.31 deg and 0.09 / 0.14 / 0.33 mm (RMS / p95 / max); p95 is
    # held to the acceptance values themselves, which leaves 3x headroom there too.
    assert e["deg"]["rms"] < 0.5 and e["mm"]["rms"] < 1.0, (e["deg"], e["mm"])
    assert e["deg"]["p95"] < 0.5 and e["mm"]["p95"] < 1.0, (e["deg"], e["mm"])
