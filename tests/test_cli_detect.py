"""``opticap detect``, run as a user runs it, on a small rendered IR take."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from opticap.model.blobs import Blobs
from opticap.synth.scene import scene_from_dict
from opticap.synth.take import write_take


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
def take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("ir") / "take"
    scene = scene_from_dict(
        {
            "seed": 2,
            "rig": {"preset": "seed-2cam"},
            "motion": {"source": "random", "duration_s": 0.4, "n_markers": 6},
            "markers": {"diameter_mm": 30.0},
            "render": {"mode": "ir", "distractors": 3},
        }
    )
    write_take(scene, folder, workers=1)
    return folder


def test_run_with_automatic_static_masks(take: Path, tmp_path: Path) -> None:
    out = tmp_path / "out" / "blobs.npz"
    result = opticap(
        "detect",
        "run",
        str(take / "videos"),
        "--kind",
        "ir",
        "--auto-mask",
        "--rig",
        str(take / "rig.toml"),
        "--out",
        str(out),
        "--json",
    )
    record = as_json(result)
    from opticap.detect.mask import load_mask_png

    blobs = Blobs.load(out)
    assert record["blobs"] == len(blobs) and record["frames"] == len(blobs.frames)
    assert record["static_masks"] == str(tmp_path / "out" / "blobs-masks")
    counts = blobs.counts_per_camera()
    assert record["blobs_per_frame"] == {n: c / record["frames"] for n, c in counts.items()}
    truth = np.load(take / "truth" / "image_truth.npz")
    expected = 0
    for c, name in enumerate(("left", "right")):
        mask = load_mask_png(tmp_path / "out" / "blobs-masks" / f"{name}.png", (720, 480))
        xy = truth["xy_px"][c]
        visible = truth["visible_fraction"][c] >= 0.9
        col = np.clip(np.rint(xy[..., 0]), 0, 719).astype(int)
        row = np.clip(np.rint(xy[..., 1]), 0, 479).astype(int)
        # A marker passing over a masked reflection is lost there, as it would be in a lab.
        expected += int((visible & ~mask[row, col]).sum())
        assert mask.sum() > 0
    # The reflections are masked: what is left is the markers.
    assert len(blobs) == expected
    assert np.all(np.isfinite(blobs.xu))


def test_preview_and_suggest(take: Path, tmp_path: Path) -> None:
    result = opticap(
        "detect", "preview", str(take / "videos"), "--kind", "ir", "--out", str(tmp_path / "p")
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "p" / "left.png").is_file() and "blobs in frame 0" in result.stdout
    truth = np.load(take / "truth" / "image_truth.npz")
    n = int((truth["visible_fraction"][0, 0] >= 0.9).sum()) + 3  # markers and reflections
    result = opticap(
        "detect", "suggest", str(take / "videos" / "left.mkv"), "--markers", str(n), "--kind", "ir"
    )
    assert result.returncode == 0, result.stderr
    assert 'kind = "bright"' in result.stdout
    record = as_json(
        opticap(
            "detect", "suggest", str(take / "videos" / "left.mkv"), "--markers", str(n),
            "--kind", "ir", "--json",
        )
    )  # fmt: skip
    assert record["markers"] == n and record["settings"]["kind"] == "bright"
    shown = as_json(
        opticap(
            "detect", "preview", str(take / "videos"), "--kind", "ir", "--frame", "1",
            "--out", str(tmp_path / "p1"), "--json",
        )
    )  # fmt: skip
    assert shown["frame"] == 1 and list(shown["cameras"]) == ["left", "right"]
    assert shown["cameras"]["left"]["image"] == str(tmp_path / "p1" / "left.png")
    assert all(c["blobs"] > 0 for c in shown["cameras"].values())


def test_overlay_json(take: Path, tmp_path: Path) -> None:
    record = as_json(
        opticap(
            "overlay", str(take / "videos"), "--rig", str(take / "rig.toml"),
            "--traj", str(take / "truth" / "trajectories.npz"), "--camera", "left",
            "--scale", "0.5", "--out", str(tmp_path / "o"), "--json",
        )
    )  # fmt: skip
    assert list(record["files"]) == ["left"]
    assert Path(record["files"]["left"]).is_file()


def test_missing_take_folder_is_one_line(tmp_path: Path) -> None:
    result = opticap("detect", "run", str(tmp_path / "nothing"), "--out", str(tmp_path / "b.npz"))
    assert result.returncode == 2
    assert len([line for line in result.stderr.splitlines() if line.strip()]) == 1
