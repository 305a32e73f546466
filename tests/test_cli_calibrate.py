"""``opticap calibrate``, run as a user runs it, on rendered board images."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from opticap.io.rigfile import load_rig
from opticap.synth.boards import write_calibration_images
from opticap.synth.rigs import seed_rig


def opticap(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "opticap", *args], capture_output=True, text=True, timeout=300
    )


def as_json(result: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    """The one JSON object a command printed with ``--json``."""
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert isinstance(record, dict)
    return record


@pytest.fixture(scope="module")
def boards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("boards")
    write_calibration_images(folder, seed_rig(seed=5), n_views=8, seed=5)
    return folder


def test_intrinsics_from_a_folder_of_camera_folders(boards: Path, tmp_path: Path) -> None:
    out = tmp_path / "intrinsics.toml"
    result = opticap(
        "calibrate",
        "intrinsics",
        str(boards / "intrinsics"),
        "--pattern",
        "chessboard_*.png",
        "--board",
        "chessboard",
        "--size",
        "9x6",
        "--square-mm",
        "40",
        "--out",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    truth = seed_rig(seed=5)
    rig = load_rig(out)
    assert rig.names == ("left", "right")
    for name in rig.names:
        assert rig[name].K[0, 0] == pytest.approx(truth[name].K[0, 0], rel=0.002)
        # 8 views only: the principal point to 2 px (the 1 px acceptance has more views).
        assert np.allclose(rig[name].K[:2, 2], truth[name].K[:2, 2], atol=2.0)
        assert (tmp_path / "intrinsics-coverage" / f"{name}.png").is_file()
    assert rig.metadata["calibration"]["stage"] == "intrinsics"
    assert "RMS px" in result.stdout
    # --json: the same figures, one object (one camera here, to keep it short).
    record = as_json(
        opticap(
            "calibrate", "intrinsics", f"left={boards / 'intrinsics' / 'left'}",
            "--pattern", "chessboard_*.png", "--out", str(tmp_path / "left.toml"), "--json",
        )
    )  # fmt: skip
    left = load_rig(tmp_path / "left.toml")["left"]
    figures = record["cameras"]["left"]
    assert list(record["cameras"]) == ["left"] and figures["views"] == 8
    assert figures["fx_px"] == left.K[0, 0] and figures["cx_px"] == left.K[0, 2]
    assert 0 < figures["rms_px"] < 1 and 0 < figures["coverage"] <= 1
    assert record["coverage_images"] == str(tmp_path / "left-coverage")


def test_square_count_mistake_is_one_clear_line(boards: Path, tmp_path: Path) -> None:
    result = opticap(
        "calibrate",
        "intrinsics",
        f"left={boards / 'intrinsics' / 'left'}",
        "--pattern",
        "chessboard_*.png",
        "--size",
        "10x7",
        "--out",
        str(tmp_path / "x.toml"),
    )
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "inner corners" in lines[0], result.stderr
    assert not (tmp_path / "x.toml").exists()


def test_wand_then_floor_board(tmp_path: Path) -> None:
    """The commercial route: wand for the poses, then a board on the floor for the world."""
    import cv2

    from opticap.io.rigfile import save_rig
    from opticap.model.blobs import Blobs
    from opticap.model.rig import Rig
    from opticap.synth.boards import (
        CharucoSpec,
        board_pose_in_camera,
        floor_board_pose,
        render_board,
    )
    from opticap.synth.rigs import preset_rig
    from opticap.synth.wand import WandMotion

    truth = preset_rig("ring-4", seed=2)
    rng = np.random.default_rng(0)
    points = WandMotion(seed=4).at(np.arange(150) / 25.0)  # (F, 3, 3)
    rows = []
    for c, cam in enumerate(truth):
        xy = cam.project(points.reshape(-1, 3)).reshape(len(points), 3, 2)
        xy += rng.normal(0, 0.05, xy.shape)
        for f in range(len(points)):
            if np.all(cam.in_image(xy[f], margin=-2)):
                rows.extend((f, c, x, y) for x, y in xy[f])
    frame, camera, x, y = (np.array(v) for v in zip(*rows, strict=True))
    Blobs(frame=frame, camera=camera, x=x, y=y, camera_names=truth.names).save(
        tmp_path / "wand.npz"
    )
    posed_not = Rig(
        [cam.replace(R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3)) for cam in truth]
    )
    save_rig(posed_not, tmp_path / "intrinsics.toml")
    wand = as_json(
        opticap(
            "calibrate",
            "wand",
            "--intrinsics",
            str(tmp_path / "intrinsics.toml"),
            "--blobs",
            str(tmp_path / "wand.npz"),
            "--out",
            str(tmp_path / "wand.toml"),
            "--json",
        )
    )
    assert list(wand["cameras"]) == list(truth.names) and wand["frames_used"] > 100
    assert wand["wand_length_error_rms_mm"] < 1.0
    assert all(c["reprojection_rms_px"] < 0.2 for c in wand["cameras"].values())
    spec = CharucoSpec(squares=(4, 5), square_m=0.2, marker_m=0.15)
    R_wb, t_wb = floor_board_pose(truth, spec)
    (tmp_path / "floor").mkdir()
    for cam in truth:
        image, _ = render_board(cam, spec, *board_pose_in_camera(cam, R_wb, t_wb), 1.0, 0)
        cv2.imwrite(str(tmp_path / "floor" / f"{cam.name}.png"), image)
    result = opticap(
        "calibrate",
        "floor",
        "--rig",
        str(tmp_path / "wand.toml"),
        str(tmp_path / "floor"),
        "--board",
        "charuco",
        "--size",
        "4x5",
        "--square-mm",
        "200",
        "--marker-mm",
        "150",
        "--out",
        str(tmp_path / "rig.toml"),
    )
    assert result.returncode == 0, result.stderr
    assert "floor fit RMS" in result.stdout and "reprojection RMS px" in result.stdout
    rig = load_rig(tmp_path / "rig.toml")
    assert rig.world.definition == "floor" and rig.world.up == (0.0, 0.0, 1.0)
    # The world's origin is the board's origin corner: the true centres shifted by it.
    for cam in truth:
        expected = cam.center_world - t_wb
        assert np.linalg.norm(rig[cam.name].center_world - expected) < 0.003


def test_extrinsics_from_the_floor_board(boards: Path, tmp_path: Path) -> None:
    from opticap.io.rigfile import save_rig
    from opticap.model.rig import Rig

    truth = seed_rig(seed=5)
    unposed = Rig(
        [c.replace(R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3)) for c in truth]
    )
    save_rig(unposed, tmp_path / "intrinsics.toml")
    world = boards / "world"
    result = opticap(
        "calibrate",
        "extrinsics",
        f"left={world / 'left.png'}",
        f"right={world / 'right.png'}",
        "--intrinsics",
        str(tmp_path / "intrinsics.toml"),
        "--board",
        "charuco",
        "--size",
        "4x5",
        "--square-mm",
        "200",
        "--marker-mm",
        "150",
        "--out",
        str(tmp_path / "rig.toml"),
        "--json",
    )
    record = as_json(result)
    rig = load_rig(tmp_path / "rig.toml")
    assert rig.world.definition == "floor"
    assert list(record["cameras"]) == list(rig.names) and record["views_left_out"] == 0
    assert record["world_origin"] == rig.world.origin
    for name in rig.names:  # heights above the floor do not depend on where the board's origin is
        assert abs(rig[name].center_world[2] - truth[name].center_world[2]) < 0.03
