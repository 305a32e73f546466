"""``opticap calibrate``, run as a user runs it, on rendered board images."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from opticap.rigfile import load_rig
from opticap.synth.boards import write_calibration_images
from opticap.synth.rigs import seed_rig


def opticap(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "opticap", *args], capture_output=True, text=True, timeout=300
    )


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
