"""The built-in example: a synthetic 4-camera take of real human motion (CMU 01_01).

For now the demo renders the take (videos, calibration imagery, wand, ground
truth) and reports what it made; the reconstruction stages plug in here as
they land. A second run reuses the rendered take when its scene is unchanged.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from opticap.synth.scene import (
    CalibrationScene,
    MotionScene,
    RenderScene,
    RigScene,
    Scene,
    VideoScene,
)
from opticap.synth.take import ProgressCallback, write_take

__all__ = ["DEMO_SCENE", "run_demo"]

#: The demo's scene: 4 cameras at 720x480, 25 fps, 4 s of the packaged CMU excerpt.
DEMO_SCENE = Scene(
    seed=7,
    rig=RigScene(preset="ring-4", fps=25.0),
    motion=MotionScene(source="cmu", start_s=0.0, duration_s=4.0),
    render=RenderScene(mode="colour", exposure_ms=8.0, blur_samples=3),
    video=VideoScene(kinds=("lossless", "lossy")),
    calibration=CalibrationScene(boards=True, views=12, wand=True, wand_duration_s=4.0),
)


def _same_scene(take: Path, scene: Scene) -> bool:
    try:
        with (take / "scene.toml").open("rb") as f:
            stored = tomllib.load(f)
        manifest = json.loads((take / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    expected = tomllib.loads(__import__("tomli_w").dumps(scene.to_dict()))
    return bool(stored == expected and manifest.get("opticap_synthetic_take") == 1)


def run_demo(out_dir: str | Path, progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Render (or reuse) the demo take in ``out_dir/take`` and summarise it.

    Returns
    -------
    dict with ``manifest`` (the take's), ``reused`` (bool) and ``text`` (a
    plain-text summary for the command line).
    """
    out = Path(out_dir)
    take = out / "take"
    reused = _same_scene(take, DEMO_SCENE)
    if reused:
        manifest = json.loads((take / "manifest.json").read_text())
    else:
        manifest = write_take(DEMO_SCENE, take, progress=progress)
    truth = np.load(take / "truth" / "image_truth.npz")
    visible = truth["visible_fraction"] >= 0.5
    in_two = (visible.sum(axis=0) >= 2).mean()
    per_camera = visible.mean(axis=(1, 2)) * visible.shape[2]
    lines = [
        ("reused the take rendered before" if reused else "rendered a new take") + f" in {take}",
        f"marker-frames seen by >= 2 cameras: {100 * in_two:.1f} %",
        "markers visible per frame by camera: "
        + ", ".join(
            f"{name} {n:.1f}" for name, n in zip(manifest["cameras"], per_camera, strict=True)
        ),
        f"open first: {take / 'videos-lossy' / (manifest['cameras'][0] + '.mp4')}",
    ]
    return {"manifest": manifest, "reused": reused, "text": "\n".join(lines)}
