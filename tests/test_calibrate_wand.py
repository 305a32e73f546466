"""Wand calibration and the floor (opticap.calibrate.wand, opticap.calibrate.floor).

Fast tests use wand blobs simulated from the synthetic wand's path
(``opticap.synth.wand.WandMotion``, the renderer's true image centres plus
0.05 px Gaussian noise) and an L-frame of four floor markers seen for 25 frames.
The slow test renders a lossless wand take and the floor board, measures the
blobs with a threshold and an intensity-weighted centroid, detects the board
with cv2.aruco, and compares with the true rig.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.calibrate.errors import CalibrationError
from opticap.calibrate.floor import (
    R_WORLD_FROM_FLOOR_BOARD,
    apply_world,
    fit_rigid,
    floor_from_board,
    floor_from_markers,
)
from opticap.calibrate.wand import (
    WandPoints,
    WandSettings,
    calibrate_wand,
    identify_wand,
    triangulate_norm,
)
from opticap.io.rigfile import load_rig, save_rig
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.synth import boards as synth_boards
from opticap.synth.rigs import preset_rig
from opticap.synth.wand import WAND_OFFSETS_M, WandMotion

NOISE_PX = 0.05
N_FRAMES = 150  # 6 s at 25 fps
#: An L-frame: origin, a marker 0.3 m and one 0.8 m along x, one 0.5 m along y;
#: 40 mm balls lying on the floor (centres 20 mm up).
LAYOUT_M = np.array([[0.0, 0.0, 0.02], [0.3, 0.0, 0.02], [0.8, 0.0, 0.02], [0.0, 0.5, 0.02]])
#: Where the L-frame lies in the true world: turned 30 degrees, shifted.
_A = np.radians(30.0)
R_TRUE_FROM_L = np.array([[np.cos(_A), -np.sin(_A), 0.0], [np.sin(_A), np.cos(_A), 0.0], [0, 0, 1]])
T_TRUE_FROM_L = np.array([-0.2, 0.1, 0.0])


# ---------------------------------------------------------------------- helpers
def simulate_wand(rig: Rig, n_frames: int = N_FRAMES, noise_px: float = NOISE_PX, seed: int = 0):
    """Blobs of the synthetic wand: true projections + noise, in the image, not merged."""
    X = WandMotion(seed=seed + 101).at(np.arange(n_frames) / 25.0)
    rng = np.random.default_rng(seed)
    fr, cm, xs, ys = [], [], [], []
    for c, cam in enumerate(rig.cameras):
        xy = cam.project(X.reshape(-1, 3)).reshape(n_frames, 3, 2)
        inside = cam.in_image(xy.reshape(-1, 2), -3).reshape(n_frames, 3)
        ok = np.all(np.isfinite(xy), axis=2) & inside
        gap = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=3) + 1e9 * np.eye(3)
        ok &= gap.min(axis=2) > 8  # blobs closer than 8 px would merge
        xy = xy + rng.normal(0.0, noise_px, xy.shape)
        f, m = np.nonzero(ok)
        fr.append(f)
        cm.append(np.full(len(f), c))
        xs.append(xy[f, m, 0])
        ys.append(xy[f, m, 1])
    return Blobs(
        frame=np.concatenate(fr),
        camera=np.concatenate(cm),
        x=np.concatenate(xs),
        y=np.concatenate(ys),
        camera_names=rig.names,
    )


def simulate_lframe(rig: Rig, n_frames: int = 25, noise_px: float = NOISE_PX, seed: int = 0):
    """Blobs of the L-frame markers (shuffled per camera), ``n_frames`` frames of noise."""
    P = LAYOUT_M @ R_TRUE_FROM_L.T + T_TRUE_FROM_L
    rng = np.random.default_rng(seed + 3)
    fr: list[int] = []
    cm: list[int] = []
    xs: list[float] = []
    ys: list[float] = []
    for f in range(n_frames):
        for c, cam in enumerate(rig.cameras):
            xy = cam.project(P) + rng.normal(0.0, noise_px, (len(P), 2))
            order = rng.permutation(len(P))
            fr += [f] * len(P)
            cm += [c] * len(P)
            xs += list(xy[order, 0])
            ys += list(xy[order, 1])
    return Blobs(frame=fr, camera=cm, x=xs, y=ys, camera_names=rig.names)


def pose_errors(estimate: Rig, truth: Rig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per camera: centre error (mm) and rotation error (degrees)."""
    centre, angle = [], []
    for cam in estimate.cameras:
        true = truth[cam.name]
        dR = cam.R_cam_from_world @ true.R_cam_from_world.T
        angle.append(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
        centre.append(np.linalg.norm(cam.center_world - true.center_world) * 1e3)
    return np.array(centre), np.array(angle)


def in_true_world(floor_rig: Rig) -> Rig:
    """The L-frame world moved to the true world (where the L-frame was laid)."""
    return apply_world(floor_rig, R_TRUE_FROM_L, T_TRUE_FROM_L, floor_rig.world)


def pair_rig() -> Rig:
    """Two cameras 90 degrees apart on the ring (ring-4's cam1 and cam2)."""
    return preset_rig("ring-4").subset(["cam1", "cam2"])


# ---------------------------------------------------------------------- identification
def test_identify_wand_orders_markers_whatever_the_blob_order():
    pts = np.array([[100.0, 100.0], [136.0, 100.0], [200.0, 100.0]])  # 0, 0.18, 0.5 scaled
    for perm in ([0, 1, 2], [2, 0, 1], [1, 2, 0], [2, 1, 0]):
        idx = identify_wand(pts[perm])
        assert idx is not None
        np.testing.assert_array_equal(pts[perm][idx], pts)


def test_identify_wand_refuses_bent_short_and_ambiguous_views():
    assert identify_wand(np.array([[100.0, 100.0], [136.0, 110.0], [200.0, 100.0]])) is None
    assert identify_wand(np.array([[100.0, 100.0], [102.0, 100.0], [105.0, 100.0]])) is None
    # middle blob halfway: which end is which cannot be told
    assert identify_wand(np.array([[100.0, 100.0], [150.0, 100.0], [200.0, 100.0]])) is None
    assert identify_wand(np.zeros((4, 2))) is None


def test_settings_refuse_a_symmetric_wand():
    with pytest.raises(ValueError, match="halfway"):
        WandSettings(offsets_m=(0.0, 0.25, 0.5))
    with pytest.raises(ValueError, match="increasing"):
        WandSettings(offsets_m=(0.0, 0.5, 0.18))


def test_wand_model_keeps_the_length_exact():
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.3, 1.0]])
    model = WandPoints(np.array(WAND_OFFSETS_M), d)
    params = model.pack(np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 0.5]]))
    params[3::5] = [0.2, -0.7]
    params[4::5] = [0.1, 0.4]
    X = model.points(params).reshape(2, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(X[:, 2] - X[:, 0], axis=1), 0.5, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(X[:, 1] - X[:, 0], axis=1), 0.18, atol=1e-12)
    assert model.sparsity().shape == (6, 10)


def test_triangulate_norm_recovers_points_and_marks_single_views_nan():
    rig = preset_rig("ring-4")
    X = np.array([[0.1, 0.2, 1.0], [-0.3, 0.4, 1.5]])
    norm = np.stack([cam.undistort(cam.project(X)) for cam in rig.cameras])
    norm[1:, 1] = np.nan
    R = np.stack([c.R_cam_from_world for c in rig.cameras])
    t = np.stack([c.t_cam_from_world for c in rig.cameras])
    out = triangulate_norm(norm, R, t)
    np.testing.assert_allclose(out[0], X[0], atol=1e-9)
    assert np.all(np.isnan(out[1]))


# ---------------------------------------------------------------------- acceptance (simulated)
@pytest.mark.parametrize(
    ("name", "max_wand_rms_mm"),
    [
        # Two cameras: each point is triangulated from two rays only, so the
        # per-frame length scatter is ~ sqrt(2) * (3.5 m / 705 px) * 0.05 px
        # = 0.35 mm, whatever the calibration; measured 0.33-0.40 mm.
        ("pair", 0.5),
        ("ring-4", 0.3),
        ("ring-8", 0.3),
    ],
)
def test_wand_and_lframe_recover_the_true_rig(name: str, max_wand_rms_mm: float):
    truth = pair_rig() if name == "pair" else preset_rig(name)
    result = calibrate_wand(simulate_wand(truth), truth)
    assert result.rig.world.definition == "wand"
    assert abs(result.wand_length_error_mean_mm) < 0.1
    assert result.wand_length_error_rms_mm < max_wand_rms_mm
    for cam in truth.names:
        assert 0.05 < result.reprojection_rms_px[cam] < 0.1  # the 0.05 px noise, x and y
        assert result.frames_per_camera[cam] > 100
    floor = floor_from_markers(result.rig, simulate_lframe(truth), LAYOUT_M)
    assert floor.rig.world.definition == "floor"
    assert floor.rig.world.up == (0.0, 0.0, 1.0)
    assert abs(floor.scale_ratio - 1) < 2e-4
    centre_mm, angle_deg = pose_errors(in_true_world(floor.rig), truth)
    # measured (pair, ring-4, ring-8): centres 0.63, 0.87, 0.31 mm; rotations
    # 0.008, 0.014, 0.005 degrees
    assert centre_mm.max() < 2.0, centre_mm
    assert angle_deg.max() < 0.02, angle_deg
    calib = floor.rig.metadata["calibration"]
    assert calib["method"] == "wand"
    assert calib["floor"]["method"] == "markers"
    assert calib["wand_length_error_rms_mm"] == result.wand_length_error_rms_mm


def test_seed_rig_figures():
    """The seed's two cameras 1.2 m apart: depth from a short baseline limits the wand length."""
    truth = preset_rig("seed-2cam")
    result = calibrate_wand(simulate_wand(truth), truth)
    # measured 0.95 mm RMS: (3.5 m)^2 / (705 px * 1.2 m) * 0.07 px ~ 1 mm depth scatter
    assert result.wand_length_error_rms_mm < 1.5
    floor = floor_from_markers(result.rig, simulate_lframe(truth), LAYOUT_M)
    centre_mm, angle_deg = pose_errors(in_true_world(floor.rig), truth)
    assert centre_mm.max() < 3.0, centre_mm
    assert angle_deg.max() < 0.03, angle_deg


def test_floor_board_sets_the_world():
    """A face-up ChArUco board on the floor (true corners + 0.05 px) as the world."""
    truth = preset_rig("ring-4")
    result = calibrate_wand(simulate_wand(truth), truth)
    spec = synth_boards.CharucoSpec(squares=(4, 5), square_m=0.2, marker_m=0.15)
    R_wb, t_wb = synth_boards.floor_board_pose(truth, spec)
    obj = spec.object_points()
    rng = np.random.default_rng(5)
    detections = {
        cam.name: (
            np.arange(len(obj)),
            cam.project(obj @ R_wb.T + t_wb) + rng.normal(0, 0.05, (len(obj), 2)),
        )
        for cam in truth.cameras
    }
    np.testing.assert_array_equal(R_WORLD_FROM_FLOOR_BOARD, synth_boards.R_WORLD_FROM_FLOOR_BOARD)
    floor = floor_from_board(result.rig, detections, obj, t_world_from_board=t_wb)
    assert floor.n_points == len(obj)
    assert abs(floor.scale_ratio - 1) < 1e-3
    assert floor.fit_rms_mm < 0.5
    centre_mm, angle_deg = pose_errors(floor.rig, truth)
    # 12 corners on 0.6 x 0.8 m: the board's tilt is known to ~0.03 degrees at
    # 0.05 px (measured 1.4 mm, 0.025 degrees); an L-frame seen for a second does better
    assert centre_mm.max() < 5.0, centre_mm
    assert angle_deg.max() < 0.1, angle_deg
    # a floor at z = 0: the board corners triangulate onto it
    for cam in floor.rig.cameras:
        assert cam.center_world[2] > 1.5


# ---------------------------------------------------------------------- behaviour
def test_two_runs_give_identical_rigs():
    truth = preset_rig("ring-4")
    blobs = simulate_wand(truth, n_frames=80)
    a = calibrate_wand(blobs, truth).rig
    b = calibrate_wand(blobs, truth).rig
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        np.testing.assert_array_equal(ca.R_cam_from_world, cb.R_cam_from_world)
        np.testing.assert_array_equal(ca.t_cam_from_world, cb.t_cam_from_world)


def test_disconnected_cameras_are_refused_by_name():
    truth = preset_rig("ring-4")
    blobs = simulate_wand(truth, n_frames=120)
    cam = blobs.camera
    first = blobs.frame < 60
    keep = (first & (cam < 2)) | (~first & (cam >= 2))
    with pytest.raises(
        CalibrationError, match=r"disconnected.*cam3.*cam4|disconnected.*cam1.*cam2"
    ):
        calibrate_wand(blobs.select(keep), truth)


def test_weakly_connected_camera_is_reported():
    truth = preset_rig("ring-4")
    blobs = simulate_wand(truth, n_frames=100)
    keep = (blobs.camera != 3) | (blobs.frame < 25)  # cam4 sees the wand for 1 s only
    messages: list[str] = []
    result = calibrate_wand(
        blobs.select(keep), truth, progress=lambda stage, done, total: messages.append(stage)
    )
    assert result.weak_cameras == ("cam4",)
    assert result.rig.metadata["calibration"]["weak_cameras"] == ["cam4"]
    assert ("cam4" in {child for _, child in result.tree}) and len(result.tree) == 3
    assert any("bundle adjustment" in m for m in messages)


def test_stray_blobs_and_missing_intrinsics():
    truth = preset_rig("ring-4")
    blobs = simulate_wand(truth, n_frames=100)
    rng = np.random.default_rng(2)
    stray_frames = rng.choice(100, 20, replace=False)
    stray = Blobs(
        frame=stray_frames,
        camera=np.zeros(20, int),
        x=rng.uniform(0, 719, 20),
        y=rng.uniform(0, 479, 20),
        camera_names=truth.names,
    )
    noisy = Blobs.concat([blobs, stray])
    result = calibrate_wand(noisy, {cam.name: cam for cam in truth.cameras})
    clean = calibrate_wand(blobs, truth)
    assert result.frames_per_camera["cam1"] <= clean.frames_per_camera["cam1"] - 15
    assert result.wand_length_error_rms_mm < 0.3
    with pytest.raises(CalibrationError, match=r"no intrinsics.*cam4"):
        calibrate_wand(blobs, {cam.name: cam for cam in truth.cameras[:3]})


def test_refined_intrinsics_and_rig_file_round_trip(tmp_path: Path):
    truth = preset_rig("ring-8")
    blobs = simulate_wand(truth, n_frames=100)
    start = {
        cam.name: cam.replace(K=cam.K * np.array([[1.004, 1, 1], [1, 1.004, 1], [1, 1, 1]]))
        for cam in truth.cameras
    }
    result = calibrate_wand(blobs, start, WandSettings(refine_intrinsics=("fx", "fy")))
    for cam in result.rig.cameras:
        true = truth[cam.name]
        # started 0.4 % off; measured within 0.1 %
        assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < 0.002
        assert abs(cam.K[1, 1] / true.K[1, 1] - 1) < 0.002
        np.testing.assert_array_equal(cam.K[:2, 2], true.K[:2, 2])  # not refined
    path = save_rig(result.rig, tmp_path / "rig.toml")
    back = load_rig(path)
    assert back.world.definition == "wand"
    calib = back.metadata["calibration"]
    assert calib["refined_intrinsics"] == ["fx", "fy"]
    assert calib["frames_per_camera"]["cam1"] == result.frames_per_camera["cam1"]


def test_fit_rigid_and_floor_errors():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 3))
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    R_fit, t_fit, scale = fit_rigid(a, a @ R.T + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, [1.0, 2.0, 3.0], atol=1e-12)
    assert scale == pytest.approx(1.0)
    rig = preset_rig("ring-4")
    with pytest.raises(CalibrationError, match="not in the rig"):
        floor_from_board(rig, {"nope": (np.arange(3), np.zeros((3, 2)))}, np.zeros((3, 3)))
    with pytest.raises(CalibrationError, match="at least two cameras"):
        floor_from_board(rig, {"cam1": (np.arange(3), np.zeros((3, 2)))}, np.zeros((3, 3)))
    with pytest.raises(CalibrationError, match="layout_m"):
        floor_from_markers(rig, Blobs.empty(rig.names), np.zeros((2, 3)))
    with pytest.raises(CalibrationError, match="no frame"):
        floor_from_markers(rig, Blobs.empty(rig.names), LAYOUT_M)


# ---------------------------------------------------------------------- rendered (slow)
def _measure_blobs(video_folder: Path, names: tuple[str, ...], threshold: float = 16.0) -> Blobs:
    """Orange markers: weight = Cr - 128 (V plane); threshold, 8-connected, weighted centroid."""
    from opticap.io.frames import open_source

    fr: list[NDArray[np.int64]] = []
    cm: list[NDArray[np.int64]] = []
    xs: list[NDArray[np.float64]] = []
    ys: list[NDArray[np.float64]] = []
    for c, name in enumerate(names):
        for k, frame in enumerate(open_source(video_folder / f"{name}.mkv")):
            _, _, cr = frame.yuv()
            w = np.clip(cr.astype(np.float64) - 128.0, 0.0, None)
            mask = cv2.dilate((w > threshold).astype(np.uint8), np.ones((3, 3), np.uint8))
            n, labels = cv2.connectedComponents(mask, connectivity=8)
            if n <= 1:
                continue
            idx = np.flatnonzero(labels)
            lab = labels.ravel()[idx]
            weight = w.ravel()[idx]
            yy, xx = np.divmod(idx, w.shape[1])
            s = np.bincount(lab, weight, n)[1:]
            ok = s > 0
            fr.append(np.full(int(ok.sum()), k))
            cm.append(np.full(int(ok.sum()), c))
            xs.append(np.bincount(lab, weight * xx, n)[1:][ok] / s[ok])
            ys.append(np.bincount(lab, weight * yy, n)[1:][ok] / s[ok])
    return Blobs(
        frame=np.concatenate(fr),
        camera=np.concatenate(cm),
        x=np.concatenate(xs),
        y=np.concatenate(ys),
        camera_names=names,
    )


@pytest.mark.slow
def test_rendered_wand_take_and_floor_board(tmp_path: Path):
    from opticap.fileio import load_npz
    from opticap.synth.scene import scene_from_dict
    from opticap.synth.take import render_settings, scene_rig
    from opticap.synth.wand import write_wand_take

    scene = scene_from_dict(
        {
            "rig": {"preset": "ring-4"},
            "render": {"supersample": 2},
            "calibration": {"wand": True, "wand_duration_s": 4.0},
            "video": {"lossless_codec": "ffv1"},
        }
    )
    truth = scene_rig(scene)
    folder = tmp_path / "wand"
    write_wand_take(folder, truth, scene, render_settings(scene), workers=2)
    blobs = _measure_blobs(folder / "videos", truth.names)
    result = calibrate_wand(blobs, truth)

    # the floor board, rendered and detected
    spec = synth_boards.CharucoSpec(squares=(4, 5), square_m=0.2, marker_m=0.15)
    R_wb, t_wb = synth_boards.floor_board_pose(truth, spec)
    detector = cv2.aruco.CharucoDetector(spec.board())
    detections = {}
    for i, cam in enumerate(truth.cameras):
        R_cb, t_cb = synth_boards.board_pose_in_camera(cam, R_wb, t_wb)
        image, _ = synth_boards.render_board(cam, spec, R_cb, t_cb, seed=i)
        corners, ids, _, _ = detector.detectBoard(image)
        assert ids is not None and len(ids) == spec.n_corners
        corners = cv2.cornerSubPix(
            image,
            corners.astype(np.float32),
            (5, 5),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4),
        )
        detections[cam.name] = (ids.reshape(-1), corners.reshape(-1, 2).astype(np.float64))
    floor = floor_from_board(result.rig, detections, spec.object_points(), t_world_from_board=t_wb)
    centre_mm, angle_deg = pose_errors(floor.rig, truth)
    # measured: blobs 0.029 px RMS, wand length error mean 0.003 mm, RMS 0.113 mm;
    # board fit 0.24 mm, scale 1.00002; cameras 1.14 mm, 0.0168 degrees (the
    # board's 12 corners limit the world's tilt; with the L-frame: 0.73 mm, 0.0116)
    assert result.wand_length_error_rms_mm < 0.3
    assert abs(floor.scale_ratio - 1) < 1e-3
    assert centre_mm.max() < 2.0, centre_mm
    assert angle_deg.max() < 0.02, angle_deg

    # the same take from the true image centroids + 0.05 px, world from an L-frame
    arrays, _, _ = load_npz(folder / "truth.npz", "wand-truth", 1)
    xy = arrays["xy_px"]
    seen = arrays["visible_fraction"] > 0.5
    gap = np.linalg.norm(xy[:, :, :, None] - xy[:, :, None], axis=4) + 1e9 * np.eye(3)
    seen &= gap.min(axis=3) > 8  # blobs closer than 8 px would merge
    rng = np.random.default_rng(4)
    c, f, m = np.nonzero(seen & np.all(np.isfinite(xy), axis=3))
    noisy = xy[c, f, m] + rng.normal(0, NOISE_PX, (len(c), 2))
    inside = np.array(
        [truth.cameras[ci].in_image(p[None], -3)[0] for ci, p in zip(c, noisy, strict=True)]
    )
    true_blobs = Blobs(
        frame=f[inside],
        camera=c[inside],
        x=noisy[inside, 0],
        y=noisy[inside, 1],
        camera_names=truth.names,
    )
    # measured: wand length RMS 0.230 mm; cameras 0.81 mm, 0.0138 degrees
    result2 = calibrate_wand(true_blobs, truth)
    floor2 = floor_from_markers(result2.rig, simulate_lframe(truth), LAYOUT_M)
    centre2, angle2 = pose_errors(in_true_world(floor2.rig), truth)
    assert result2.wand_length_error_rms_mm < 0.3
    assert centre2.max() < 2.0, centre2
    assert angle2.max() < 0.02, angle2
    # the measured blobs, world from the L-frame: the wand part alone
    floor3 = floor_from_markers(result.rig, simulate_lframe(truth), LAYOUT_M)
    centre3, angle3 = pose_errors(in_true_world(floor3.rig), truth)
    assert centre3.max() < 2.0, centre3
    assert angle3.max() < 0.02, angle3


@pytest.mark.slow
@pytest.mark.parametrize(
    ("preset", "cameras"), [("ring-4", ("cam1", "cam2")), ("ring-8", None)], ids=["2cam", "8cam"]
)
def test_rendered_wand_take_2_and_8_cameras(tmp_path: Path, preset, cameras):
    """Two cameras (a quarter turn apart) and eight, from rendered lossless video."""
    from opticap.synth.scene import scene_from_dict
    from opticap.synth.take import render_settings
    from opticap.synth.wand import write_wand_take

    truth = preset_rig(preset)
    if cameras:
        truth = truth.subset(cameras)
    save_rig(truth, tmp_path / "rig.toml")
    scene = scene_from_dict(
        {
            "rig": {"file": str(tmp_path / "rig.toml")},
            "render": {"supersample": 2},
            "calibration": {"wand": True, "wand_duration_s": 6.0},
        }
    )
    folder = tmp_path / "wand"
    write_wand_take(folder, truth, scene, render_settings(scene), workers=2)
    result = calibrate_wand(_measure_blobs(folder / "videos", truth.names), truth)
    # Measured, 2 cameras: wand length RMS 0.187 mm (mean 0.006 mm), reprojection
    # 0.025-0.028 px, centres 0.71 mm, rotations 0.0093 degrees; 8 cameras: 0.083 mm,
    # 0.29 mm, 0.0045 degrees. The rendered blobs' centroid noise is about 0.02 px, not
    # the 0.05 px of the simulated tests (two cameras: 0.33 mm there).
    assert result.wand_length_error_rms_mm < 0.3, result.wand_length_error_rms_mm
    floor = floor_from_markers(result.rig, simulate_lframe(truth), LAYOUT_M)
    centre_mm, angle_deg = pose_errors(in_true_world(floor.rig), truth)
    assert centre_mm.max() < 2.0, centre_mm
    assert angle_deg.max() < 0.02, angle_deg
