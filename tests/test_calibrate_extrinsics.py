"""Extrinsics and the world frame from boards (the board method), for N cameras.

Synthetic: the floor board rendered in every camera of the 2, 4 and 8 camera
presets and detected, plus boards seen by pairs of cameras (true corners with
0.2 px noise) for the camera graph; the true rig's world is the floor board's,
so the errors are camera centres in mm and rotations in degrees. Real: the four
webcams of caliscope's test session, compared with caliscope's own result.
"""

from __future__ import annotations

import csv
import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.calibrate.detect import detect_board
from opticap.calibrate.errors import CalibrationError
from opticap.calibrate.extrinsics import (
    R_WORLD_FROM_BOARD,
    BoardObservation,
    ExtrinsicsResult,
    ExtrinsicsSettings,
    calibrate_extrinsics,
)
from opticap.io.rigfile import import_caliscope, load_rig, save_rig
from opticap.model.camera import Camera, rodrigues
from opticap.model.rig import Rig
from opticap.synth.boards import (
    R_WORLD_FROM_FLOOR_BOARD,
    CharucoSpec,
    ChessboardSpec,
    board_pose_in_camera,
    board_truth,
    floor_board_pose,
    render_board,
    upright_board_pose,
    volume_centre,
)
from opticap.synth.rigs import preset_rig

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CALISCOPE = SHARED / "charuco-4cam-caliscope" / "post_optimization"

#: A floor poster big enough to detect from 3.5 m in 720 x 480 (0.8 x 1.12 m).
FLOOR_SPEC = CharucoSpec(squares=(5, 7), square_m=0.16, marker_m=0.12, dictionary="DICT_4X4_50")
#: The seed's two cameras see the floor at a grazing angle: their world board
#: stands upright (``world="upright"``), as in the seed.
SEED_SPEC = CharucoSpec(squares=(5, 7), square_m=0.12, marker_m=0.09, dictionary="DICT_4X4_50")
#: Hand-held boards for the camera graph.
PAIR_SPEC = CharucoSpec(squares=(5, 7), square_m=0.08, marker_m=0.06, dictionary="DICT_4X4_50")


def _spec_for(preset: str) -> CharucoSpec:
    return SEED_SPEC if preset == "seed-2cam" else FLOOR_SPEC


def _squares_centre(spec: CharucoSpec) -> NDArray[np.float64]:
    u0, v0, u1, v1 = spec.squares_extent()
    return np.array([(u0 + u1) / 2, (v0 + v1) / 2, 0.0])


def _bare(rig: Rig) -> dict[str, Camera]:
    """The true intrinsics, poses wiped."""
    return {
        c.name: c.replace(R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3)) for c in rig
    }


def _rotate_z(angle_deg: float) -> NDArray[np.float64]:
    a = np.radians(angle_deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _world_board(preset: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``R_world_from_board, t_world_from_board`` of the board defining the world."""
    rig = preset_rig(preset)
    if preset == "seed-2cam":
        return upright_board_pose(rig, SEED_SPEC)
    return floor_board_pose(rig, FLOOR_SPEC)


def _in_board_world(
    rig: Rig, R_wb: NDArray[np.float64], t_wb: NDArray[np.float64], spec: CharucoSpec
) -> Rig:
    """The true rig in the world the board defines (origin at the centre of its squares)."""
    R_w_new = R_wb @ R_WORLD_FROM_BOARD.T
    t_w_new = R_wb @ _squares_centre(spec) + t_wb
    return Rig(
        [
            c.replace(
                R_cam_from_world=c.R_cam_from_world @ R_w_new,
                t_cam_from_world=c.R_cam_from_world @ t_w_new + c.t_cam_from_world,
            )
            for c in rig
        ]
    )


@functools.lru_cache(maxsize=4)
def _floor_observations(preset: str) -> tuple[BoardObservation, ...]:
    """The world board rendered in every camera and detected (view "floor")."""
    rig = preset_rig(preset)
    spec = _spec_for(preset)
    R_wb, t_wb = _world_board(preset)
    out = []
    for k, cam in enumerate(rig):
        image, _ = render_board(cam, spec, *board_pose_in_camera(cam, R_wb, t_wb), seed=k)
        detection = detect_board(image, spec)
        assert detection is not None, cam.name
        out.append(BoardObservation.from_detection(cam.name, "floor", detection))
    return tuple(out)


def _truth_observation(
    cam: Camera,
    spec: CharucoSpec,
    view: str | int,
    R_wb: NDArray[np.float64],
    t_wb: NDArray[np.float64],
    rng: np.random.Generator | None,
    noise_px: float = 0.2,
) -> BoardObservation:
    truth = board_truth(cam, spec, *board_pose_in_camera(cam, R_wb, t_wb))
    obs = BoardObservation.from_truth(view, truth)
    if rng is None:
        return obs
    noisy = obs.xy_px + rng.normal(0.0, noise_px, obs.xy_px.shape)
    return BoardObservation(obs.camera_name, view, obs.ids, noisy, obs.points_board)


def _pair_observations(
    rig: Rig, pairs: Sequence[tuple[str, str]], n_views: int = 4, seed: int = 0
) -> list[BoardObservation]:
    """Boards held up to pairs of cameras (true corners + 0.2 px noise), each view one pair."""
    rng = np.random.default_rng(seed)
    centre = volume_centre(rig)
    out: list[BoardObservation] = []
    for a, b in pairs:
        towards = (rig[a].center_world + rig[b].center_world) / 2
        for k in range(n_views):
            position = centre + np.array([*rng.uniform(-0.6, 0.6, 2), rng.uniform(0.4, 1.4)])
            position[2] = rng.uniform(0.5, 1.5)
            z_board = position - towards
            z_board += rng.normal(0.0, 0.15, 3) * np.linalg.norm(z_board)
            z_board /= np.linalg.norm(z_board)
            x_board = np.cross([0.0, 0.0, 1.0], z_board)
            x_board /= np.linalg.norm(x_board)
            R_wb = np.column_stack([x_board, np.cross(z_board, x_board), z_board])
            R_wb = R_wb @ _rotate_z(rng.uniform(-30, 30))
            t_wb = position - R_wb @ _squares_centre(PAIR_SPEC)
            view = f"{a}-{b}-{k}"
            for name in (a, b):
                obs = _truth_observation(rig[name], PAIR_SPEC, view, R_wb, t_wb, rng)
                if obs.n_corners >= 8:
                    out.append(obs)
    return out


def _ring_pairs(rig: Rig) -> list[tuple[str, str]]:
    names = rig.names
    return [(names[i], names[(i + 1) % len(names)]) for i in range(len(names))]


def _errors(result: Rig, truth: Rig) -> tuple[float, float]:
    """Largest camera centre error (mm) and rotation error (degrees)."""
    dc = max(np.linalg.norm(result[c.name].center_world - c.center_world) for c in truth)
    dr = max(
        np.degrees(
            np.linalg.norm(rodrigues(result[c.name].R_cam_from_world @ c.R_cam_from_world.T))
        )
        for c in truth
    )
    return 1000 * float(dc), float(dr)


def _calibrate(
    rig: Rig, observations: Sequence[BoardObservation], spec: CharucoSpec, **kw: object
) -> ExtrinsicsResult:
    return calibrate_extrinsics(
        _bare(rig),
        observations,
        origin_board=_squares_centre(spec),
        **kw,  # type: ignore[arg-type]
    )


# ---------------------------------------------------------------------- synthetic acceptance
#: Largest centre (mm) and rotation (deg) errors from the world board alone
#: (one rendered and detected view per camera, seen from 3.5 m and more),
#: measured: seed-2cam (upright board) 14.0 mm 0.23 deg, ring-4 15.3 mm
#: 0.13 deg, ring-8 13.2 mm 0.17 deg.
FLOOR_ONLY_LIMITS = {"seed-2cam": (25.0, 0.4), "ring-4": (30.0, 0.25), "ring-8": (30.0, 0.3)}


@pytest.mark.parametrize("preset", ["seed-2cam", "ring-4", "ring-8"])
def test_floor_board_alone_defines_the_world(preset: str) -> None:
    rig = preset_rig(preset)
    obs = _floor_observations(preset)
    world = "upright" if preset == "seed-2cam" else "floor"
    result = _calibrate(rig, obs, _spec_for(preset), world=world)
    expected = _in_board_world(rig, *_world_board(preset), _spec_for(preset))
    if world == "floor":  # the synthetic world's axes are the floor board's
        assert _errors(expected, rig)[1] < 1e-9
    centre_mm, rotation_deg = _errors(result.rig, expected)
    limit_mm, limit_deg = FLOOR_ONLY_LIMITS[preset]
    assert centre_mm < limit_mm and rotation_deg < limit_deg, (centre_mm, rotation_deg)
    assert result.world_view == "floor"
    if world == "upright":
        assert result.rig.world.definition == "upright-board"
        assert result.rig.world.up == (0.0, 1.0, 0.0)
        return
    assert result.rig.world.definition == "floor"
    assert result.rig.world.up == (0.0, 0.0, 1.0)
    assert "floor z = 0" in result.rig.world.origin
    assert all(r < 0.6 for r in result.rms_px.values()), result.rms_px
    # The board defining the world lies on z = 0 with the floor board's axes.
    R_wb, t_wb = result.board_poses_world["floor"]
    np.testing.assert_allclose(R_wb, R_WORLD_FROM_FLOOR_BOARD, atol=1e-12)
    np.testing.assert_allclose(R_WORLD_FROM_BOARD, R_WORLD_FROM_FLOOR_BOARD)
    np.testing.assert_allclose(t_wb + R_wb @ _squares_centre(_spec_for(preset)), 0.0, atol=1e-12)


@pytest.mark.parametrize("preset", ["ring-4", "ring-8"])
def test_camera_graph_without_a_view_seen_by_all(preset: str) -> None:
    rig = preset_rig(preset)
    # The floor board is not seen by the last camera, which joins through the graph.
    floor = [o for o in _floor_observations(preset) if o.camera_name != rig.names[-1]]
    pairs = _pair_observations(rig, _ring_pairs(rig), n_views=8, seed=1)
    observations = floor + pairs
    seen_by: dict[object, int] = {}
    for o in observations:
        seen_by[o.view] = seen_by.get(o.view, 0) + 1
    assert max(seen_by.values()) < len(rig)
    result = _calibrate(rig, observations, FLOOR_SPEC, world_view="floor")
    expected = _in_board_world(rig, *_world_board(preset), FLOOR_SPEC)
    centre_mm, rotation_deg = _errors(result.rig, expected)
    alone = _calibrate(rig, _floor_observations(preset), FLOOR_SPEC)
    alone_mm, alone_deg = _errors(alone.rig, expected)
    # Measured: ring-4 3.0 mm 0.049 deg, ring-8 4.8 mm 0.074 deg (floor alone above).
    assert centre_mm <= alone_mm and rotation_deg <= alone_deg, (centre_mm, alone_mm)
    assert centre_mm < 10.0 and rotation_deg < 0.12, (centre_mm, rotation_deg)
    assert len(result.tree) == len(rig) - 1
    assert sum(link.in_tree for link in result.links) == len(rig) - 1
    assert result.weak_cameras == ()
    assert all(r < 0.4 for r in result.rms_px.values()), result.rms_px
    # The bundle adjustment improves on the chain initialisation.
    assert sum(result.rms_px.values()) <= sum(result.rms_px_initial.values()) + 1e-9


def test_all_views_together_are_best() -> None:
    rig = preset_rig("ring-4")
    observations = list(_floor_observations("ring-4")) + _pair_observations(
        rig, _ring_pairs(rig), n_views=8, seed=1
    )
    result = _calibrate(rig, observations, FLOOR_SPEC)
    centre_mm, rotation_deg = _errors(
        result.rig, _in_board_world(rig, *_world_board("ring-4"), FLOOR_SPEC)
    )
    # Measured: 3.0 mm, 0.040 deg.
    assert centre_mm < 6.0 and rotation_deg < 0.07, (centre_mm, rotation_deg)


def test_view_out_of_step_is_dropped_and_the_fit_redone() -> None:
    """One camera's corners of the floor view 10 px off (bad sync, wrong frame): dropped."""
    rig = preset_rig("ring-4")
    observations = list(_floor_observations("ring-4")) + _pair_observations(
        rig, _ring_pairs(rig), n_views=8, seed=1
    )
    k = next(i for i, o in enumerate(observations) if o.camera_name == "cam2")
    bad = observations[k]
    moved = bad.xy_px + np.array([10.0, 0.0])
    observations[k] = BoardObservation("cam2", "floor", bad.ids, moved, bad.points_board)
    result = _calibrate(rig, observations, FLOOR_SPEC)
    dropped = [r for r in result.rejected if "after the bundle adjustment" in r.reason]
    # Measured: 5.05 px RMS after the first fit (limit 1.58 px); after the
    # refit 2.8 mm, 0.037 deg.
    assert [(r.camera_name, r.view) for r in dropped] == [("cam2", "floor")]
    assert result.n_views["cam2"] == 16
    centre_mm, rotation_deg = _errors(
        result.rig, _in_board_world(rig, *_world_board("ring-4"), FLOOR_SPEC)
    )
    assert centre_mm < 6.0 and rotation_deg < 0.07, (centre_mm, rotation_deg)


def test_disconnected_graph_is_refused_naming_the_cameras() -> None:
    rig = preset_rig("ring-4")
    observations = _pair_observations(rig, [("cam1", "cam2"), ("cam3", "cam4")], n_views=3)
    with pytest.raises(CalibrationError) as info:
        calibrate_extrinsics(_bare(rig), observations)
    message = str(info.value)
    assert "[cam1, cam2] and [cam3, cam4]" in message
    assert "'cam2' and 'cam3' together" in message


def test_camera_without_any_board_is_a_disconnected_group() -> None:
    rig = preset_rig("ring-4")
    observations = _pair_observations(rig, [("cam1", "cam2"), ("cam2", "cam3")], n_views=3)
    with pytest.raises(CalibrationError, match=r"\[cam4\]"):
        calibrate_extrinsics(_bare(rig), observations)


def test_weakly_connected_camera_is_reported() -> None:
    rig = preset_rig("ring-4")
    observations = _pair_observations(rig, [("cam1", "cam2"), ("cam2", "cam3")], n_views=4)
    observations += _pair_observations(rig, [("cam3", "cam4")], n_views=1, seed=5)
    result = calibrate_extrinsics(_bare(rig), observations)
    assert result.weak_cameras == ("cam4",)
    assert result.rig.metadata["calibration"]["weak_cameras"] == ["cam4"]


def test_half_turned_board_gives_the_same_world() -> None:
    """The ids resolve the half turn: the world turns with the board, never a flip."""
    rig = preset_rig("ring-4")
    R_wb, t_wb = floor_board_pose(rig, FLOOR_SPEC)
    centre = _squares_centre(FLOOR_SPEC)
    half = np.diag([-1.0, -1.0, 1.0])  # a half turn about the board's normal
    R_turned = R_wb @ half
    t_turned = R_wb @ centre + t_wb - R_turned @ centre
    results = {}
    for name, (R, t) in {"upright": (R_wb, t_wb), "turned": (R_turned, t_turned)}.items():
        obs = [_truth_observation(c, FLOOR_SPEC, "floor", R, t, None) for c in rig]
        results[name] = _calibrate(rig, obs, FLOOR_SPEC, settings=ExtrinsicsSettings(bundle=False))
    expected = _in_board_world(rig, R_wb, t_wb, FLOOR_SPEC)
    centre_mm, rotation_deg = _errors(results["upright"].rig, expected)
    assert centre_mm < 1e-6 and rotation_deg < 1e-6
    # The turned board's world: the same origin, floor and up, x and y turned with the board.
    turned_truth = Rig(
        [c.replace(R_cam_from_world=c.R_cam_from_world @ _rotate_z(180).T) for c in expected]
    )
    centre_mm, rotation_deg = _errors(results["turned"].rig, turned_truth)
    assert centre_mm < 1e-6 and rotation_deg < 1e-6
    for c in expected:
        turned = results["turned"].rig[c.name]
        assert turned.center_world[2] == pytest.approx(c.center_world[2], abs=1e-9)
        assert turned.center_world[:2] == pytest.approx(-c.center_world[:2], abs=1e-9)


def test_half_turned_board_rendered_and_detected() -> None:
    rig = preset_rig("ring-4")
    R_wb, t_wb = floor_board_pose(rig, FLOOR_SPEC)
    centre = _squares_centre(FLOOR_SPEC)
    R_turned = R_wb @ np.diag([-1.0, -1.0, 1.0])
    t_turned = R_wb @ centre + t_wb - R_turned @ centre
    obs = []
    for k, cam in enumerate(rig):
        image, _ = render_board(
            cam, FLOOR_SPEC, *board_pose_in_camera(cam, R_turned, t_turned), seed=k
        )
        detection = detect_board(image, FLOOR_SPEC)
        assert detection is not None
        obs.append(BoardObservation.from_detection(cam.name, "floor", detection))
    result = _calibrate(rig, obs, FLOOR_SPEC)
    expected = _in_board_world(rig, R_wb, t_wb, FLOOR_SPEC)
    turned_truth = Rig(
        [c.replace(R_cam_from_world=c.R_cam_from_world @ _rotate_z(180).T) for c in expected]
    )
    centre_mm, rotation_deg = _errors(result.rig, turned_truth)
    # Measured: 13.8 mm 0.17 deg (one view per camera, as in the floor-alone test).
    assert centre_mm < 30.0 and rotation_deg < 0.25, (centre_mm, rotation_deg)


def _rendered_chessboard_observations(
    rig: Rig, spec: ChessboardSpec, half_turn: bool
) -> tuple[list[BoardObservation], NDArray[np.float64], NDArray[np.float64]]:
    """The chessboard on the floor (turned by a half turn about its centre), rendered, detected."""
    R_wb, t_wb = floor_board_pose(rig, spec)
    centre = _chessboard_centre(spec)
    R = R_wb @ np.diag([-1.0, -1.0, 1.0]) if half_turn else R_wb
    t = R_wb @ centre + t_wb - R @ centre
    out = []
    for k, cam in enumerate(rig):
        image, _ = render_board(cam, spec, *board_pose_in_camera(cam, R, t), seed=k)
        detection = detect_board(image, spec)
        assert detection is not None, cam.name
        out.append(BoardObservation.from_detection(cam.name, "floor", detection))
    return out, R_wb, t_wb


def _chessboard_centre(spec: ChessboardSpec) -> NDArray[np.float64]:
    columns, rows = spec.inner_corners
    return np.array([(columns - 1) * spec.square_m / 2, (rows - 1) * spec.square_m / 2, 0.0])


def test_half_turned_chessboard_resolved_by_the_corner_colour() -> None:
    """9 x 6 inner corners (10 x 7 squares): the detector tells the half turn by colour."""
    rig = preset_rig("ring-4")
    spec = ChessboardSpec(inner_corners=(9, 6), square_m=0.1)
    obs, R_wb, t_wb = _rendered_chessboard_observations(rig, spec, half_turn=True)
    assert not any(o.ambiguous for o in obs)
    result = calibrate_extrinsics(_bare(rig), obs, origin_board=_chessboard_centre(spec))
    centre = _chessboard_centre(spec)
    R_w_new = R_wb @ R_WORLD_FROM_BOARD.T
    t_w_new = R_wb @ centre + t_wb
    turned_truth = Rig(
        [
            c.replace(
                R_cam_from_world=c.R_cam_from_world @ R_w_new @ _rotate_z(180).T,
                t_cam_from_world=c.R_cam_from_world @ t_w_new + c.t_cam_from_world,
            )
            for c in rig
        ]
    )
    centre_mm, rotation_deg = _errors(result.rig, turned_truth)
    # Measured: 0.79 mm, 0.012 deg (54 sub-pixel corners per camera; the
    # unturned board: 1.7 mm, 0.019 deg).
    assert centre_mm < 3.0 and rotation_deg < 0.04, (centre_mm, rotation_deg)


def test_ambiguous_chessboard_is_refused_not_flipped() -> None:
    """7 x 5 inner corners (8 x 6 squares) look the same turned: no silent flip."""
    rig = preset_rig("ring-4").subset(["cam1", "cam3"])
    spec = ChessboardSpec(inner_corners=(7, 5), square_m=0.12)
    obs, _, _ = _rendered_chessboard_observations(rig, spec, half_turn=False)
    assert all(o.ambiguous for o in obs)
    with pytest.raises(CalibrationError, match="ambiguous under a half turn"):
        calibrate_extrinsics(_bare(rig), obs)


def test_upright_board_gives_the_seed_world() -> None:
    rig = preset_rig("seed-2cam")
    R_wb, t_wb = upright_board_pose(rig, SEED_SPEC)
    obs = [_truth_observation(c, SEED_SPEC, 0, R_wb, t_wb, None) for c in rig]
    result = _calibrate(rig, obs, SEED_SPEC, world="upright")
    assert result.rig.world.definition == "upright-board"
    assert result.rig.world.up == (0.0, 1.0, 0.0)
    # The seed's world axes are (x_board, -y_board, -z_board), origin at the board centre.
    R_truth_from_seed = R_wb @ R_WORLD_FROM_BOARD.T
    origin = R_wb @ _squares_centre(SEED_SPEC) + t_wb
    np.testing.assert_allclose(R_truth_from_seed @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)
    for c in rig:
        ours = result.rig[c.name]
        np.testing.assert_allclose(
            R_truth_from_seed @ ours.center_world + origin, c.center_world, atol=1e-6
        )
        np.testing.assert_allclose(
            ours.R_cam_from_world, c.R_cam_from_world @ R_truth_from_seed, atol=1e-8
        )
        # The cameras are on the +z side of the board (z towards the cameras).
        assert ours.center_world[2] > 2.0


def test_same_input_same_rig_to_the_last_digit(tmp_path: Path) -> None:
    rig = preset_rig("ring-4")
    observations = list(_floor_observations("ring-4")) + _pair_observations(
        rig, _ring_pairs(rig), n_views=2, seed=3
    )
    a = _calibrate(rig, observations, FLOOR_SPEC)
    b = _calibrate(rig, observations, FLOOR_SPEC)
    for name in rig.names:
        assert np.array_equal(a.rig[name].R_cam_from_world, b.rig[name].R_cam_from_world)
        assert np.array_equal(a.rig[name].t_cam_from_world, b.rig[name].t_cam_from_world)
    assert a.rms_px == b.rms_px
    # The metadata goes into a rig file and back.
    path = tmp_path / "rig.toml"
    save_rig(a.rig, path)
    loaded = load_rig(path)
    assert loaded.world.definition == "floor"
    calibration = loaded.metadata["calibration"]
    assert calibration["method"] == "board"
    assert calibration["world_view"] == "floor"
    assert calibration["rms_px"] == pytest.approx(dict(a.rms_px))
    assert len(calibration["links"]) == len(a.links)


def test_progress_is_reported_by_callback() -> None:
    rig = preset_rig("ring-4")
    stages: list[tuple[str, int, int]] = []
    _calibrate(
        rig,
        _floor_observations("ring-4"),
        FLOOR_SPEC,
        progress=lambda stage, done, total: stages.append((stage, done, total)),
    )
    assert stages[0] == ("board poses", 0, 5)
    assert stages[-1] == ("done", 5, 5)
    steps = [done for _, done, _ in stages]
    assert steps == sorted(steps) and {total for *_, total in stages} == {5}


def test_bad_views_are_rejected_and_reported() -> None:
    rig = preset_rig("ring-4")
    observations = list(_floor_observations("ring-4"))
    line = observations[0]
    first_row = line.points_board[:, 1] == line.points_board[0, 1]
    observations.append(
        BoardObservation(
            "cam1", "line", line.ids[first_row], line.xy_px[first_row], line.points_board[first_row]
        )
    )
    few = observations[1]
    observations.append(
        BoardObservation("cam2", "few", few.ids[:4], few.xy_px[:4], few.points_board[:4])
    )
    result = _calibrate(rig, observations, FLOOR_SPEC)
    reasons = {(r.camera_name, r.view): r.reason for r in result.rejected}
    assert "line" in reasons[("cam1", "line")] or "corners" in reasons[("cam1", "line")]
    assert "4 usable corners" in reasons[("cam2", "few")]


def test_input_errors_name_what_is_wrong() -> None:
    rig = preset_rig("ring-4")
    obs = list(_floor_observations("ring-4"))
    stranger = BoardObservation("cam9", "floor", obs[0].ids, obs[0].xy_px, obs[0].points_board)
    with pytest.raises(CalibrationError, match="cam9"):
        calibrate_extrinsics(_bare(rig), [*obs, stranger])
    with pytest.raises(CalibrationError, match="two observations of view 'floor'"):
        calibrate_extrinsics(_bare(rig), [*obs, obs[0]])
    with pytest.raises(CalibrationError, match="no usable board view"):
        calibrate_extrinsics(_bare(rig), [])
    with pytest.raises(CalibrationError, match="world view 'nope'"):
        calibrate_extrinsics(_bare(rig), obs, world_view="nope")
    with pytest.raises(ValueError, match="xy_px"):
        BoardObservation("cam1", 0, np.arange(3), np.zeros((2, 2)), np.zeros((3, 3)))


# ---------------------------------------------------------------------- real data: caliscope
def _triangulate(
    rig: Rig, observations: Sequence[BoardObservation]
) -> dict[object, dict[int, NDArray[np.float64]]]:
    """Per view, each corner seen by two or more cameras, by DLT on undistorted rays."""
    rows: dict[object, dict[int, list[NDArray[np.float64]]]] = {}
    for o in observations:
        cam = rig[o.camera_name]
        xy_norm = cam.undistort(o.xy_px)
        P = np.hstack([cam.R_cam_from_world, cam.t_cam_from_world[:, None]])
        for i, (x, y) in zip(o.ids.tolist(), xy_norm, strict=True):
            if np.isfinite(x):
                rows.setdefault(o.view, {}).setdefault(i, []).extend(
                    [x * P[2] - P[0], y * P[2] - P[1]]
                )
    out: dict[object, dict[int, NDArray[np.float64]]] = {}
    for view, corners in rows.items():
        for i, A in corners.items():
            if len(A) >= 4:
                X = np.linalg.svd(np.array(A))[2][-1]
                out.setdefault(view, {})[i] = X[:3] / X[3]
    return out


def _distance_rms_mm(
    points: dict[object, dict[int, NDArray[np.float64]]], board: NDArray[np.float64]
) -> tuple[float, int]:
    """RMS over frames of (distance between two triangulated corners - true distance), mm."""
    errors = []
    for corners in points.values():
        ids = sorted(corners)
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                i, j = ids[a], ids[b]
                measured = np.linalg.norm(corners[i] - corners[j])
                errors.append(measured - np.linalg.norm(board[i] - board[j]))
    e = np.array(errors)
    return 1000 * float(np.sqrt(np.mean(e**2))), len(e)


def _similarity(
    src: NDArray[np.float64], dst: NDArray[np.float64]
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Umeyama: ``dst ~ s R src + t``."""
    ms, md = src.mean(0), dst.mean(0)
    U, S, Vt = np.linalg.svd((dst - md).T @ (src - ms) / len(src))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum((src - ms) ** 2, axis=1)))
    return s, R, md - s * R @ ms


@functools.lru_cache(maxsize=1)
def _caliscope_observations() -> tuple[BoardObservation, ...]:
    av = pytest.importorskip("av")
    spec = CALISCOPE_SPEC
    out = []
    for c in range(4):
        with av.open(str(CALISCOPE / "calibration" / "extrinsic" / f"cam_{c}.mp4")) as container:
            for k, frame in enumerate(container.decode(video=0)):
                detection = detect_board(frame.to_ndarray(format="gray"), spec)
                if detection is not None:
                    out.append(BoardObservation.from_detection(f"cam_{c}", k, detection))
    return tuple(out)


#: caliscope's board (charuco.toml): 4 x 5 squares of 5.4 cm, markers 0.75 of a
#: square, DICT_4X4_1000, inverted. Five rows: OpenCV's legacy pattern is the
#: same as the current one, and the current one is what detects here.
CALISCOPE_SPEC = CharucoSpec(
    squares=(4, 5), square_m=0.054, marker_m=0.0405, dictionary="DICT_4X4_1000", inverted=True
)


def test_caliscope_four_webcams_against_caliscope() -> None:
    videos = [CALISCOPE / "calibration" / "extrinsic" / f"cam_{c}.mp4" for c in range(4)]
    if not (CALISCOPE / "camera_array.toml").exists() or not all(v.exists() for v in videos):
        pytest.skip(f"real data absent: {CALISCOPE}")
    theirs = import_caliscope(CALISCOPE / "camera_array.toml")
    observations = _caliscope_observations()
    # mp4 frame k is caliscope's sync_index k + 35 in all four cameras.
    world_view = min(int(o.view) for o in observations if o.camera_name == "cam_0")  # type: ignore[call-overload]
    result = calibrate_extrinsics(theirs, observations, world_view=world_view)
    assert set(result.n_views) == set(theirs.names)
    assert result.weak_cameras == ()
    # Measured: 0.79, 1.62, 1.46, 0.73 px (the board moves; frames of one index
    # are up to 20 ms apart between cameras). caliscope's median is 0.9-1.5 px.
    assert max(result.rms_px.values()) < 2.0, result.rms_px

    # Camera centres and rotations against caliscope's, after a similarity transform.
    names = theirs.names
    ours_c = np.array([result.rig[n].center_world for n in names])
    theirs_c = np.array([theirs[n].center_world for n in names])
    s, R, t = _similarity(ours_c, theirs_c)
    assert abs(s - 1.0) < 0.02, s  # measured 0.9944
    centre_mm = [1000 * np.linalg.norm(s * R @ ours_c[i] + t - theirs_c[i]) for i in range(4)]
    rotation_deg = [
        np.degrees(
            np.linalg.norm(
                rodrigues(result.rig[n].R_cam_from_world @ R.T @ theirs[n].R_cam_from_world.T)
            )
        )
        for n in names
    ]
    # Measured: 6.2, 3.9, 7.0, 9.1 mm; 0.61, 0.59, 0.25, 0.52 degrees.
    assert max(centre_mm) < 15.0, centre_mm
    assert max(rotation_deg) < 1.0, rotation_deg

    # Triangulated corners against the board's true geometry.
    board = CALISCOPE_SPEC.object_points()
    ours_mm, n_ours = _distance_rms_mm(_triangulate(result.rig, observations), board)
    theirs_rig_mm, _ = _distance_rms_mm(_triangulate(theirs, observations), board)
    xyz: dict[object, dict[int, NDArray[np.float64]]] = {}
    with open(CALISCOPE / "calibration" / "extrinsic" / "CHARUCO" / "xyz_CHARUCO.csv") as f:
        for row in csv.DictReader(f):
            xyz.setdefault(int(row["sync_index"]), {})[int(row["keypoint_id"])] = np.array(
                [float(row["x_coord"]), float(row["y_coord"]), float(row["z_coord"])]
            )
    caliscope_mm, n_caliscope = _distance_rms_mm(xyz, board)
    # caliscope's own triangulation: 1.18 mm over 3525 pairs (README); ours 1.14 mm
    # over 3354 pairs; caliscope's rig with our detections 1.20 mm.
    assert caliscope_mm == pytest.approx(1.18, abs=0.01) and n_caliscope == 3525
    assert n_ours > 3000
    assert ours_mm < caliscope_mm, (ours_mm, caliscope_mm)
    assert ours_mm < theirs_rig_mm, (ours_mm, theirs_rig_mm)
