"""Benchmark: rendering a synthetic take (10 s, 4 cameras, 720x480, CMU motion).

Run: ``.venv/bin/python benchmarks/render_take.py [--seconds 10] [--repeats 1]``.

Reports the wall time of the whole take (goal: under 60 s on the 2-core
development machine), the median time per rendered frame and camera, and, as a
baseline measured in the same process, the time to encode the same number of
frames of a static image with the same video writer, so that the ratio says what
the rendering itself costs beyond writing video.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from opticap.io.video import VideoWriter
from opticap.synth.scene import MotionScene, RenderScene, RigScene, Scene, VideoScene
from opticap.synth.take import write_take


def encode_baseline(n_frames: int, size: tuple[int, int], folder: Path) -> float:
    """Seconds to encode n_frames of a fixed noisy image per camera, 4 cameras, in sequence."""
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    start = time.perf_counter()
    for cam in range(4):
        with VideoWriter(
            folder / f"base{cam}.mkv", fps=25, size=size, lossless_codec="h264"
        ) as writer:
            for _ in range(n_frames):
                writer.write(image)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--workers", type=int, default=0)
    args = parser.parse_args()
    # The packaged CMU excerpt is 7.97 s; for 10 s take the same stretch of the full
    # recording from ../shared when it is there (the performer then leaves the 2 x 2 m
    # square a little, which does not change what rendering costs).
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "c3d" / "cmu" / "01_01.c3d"
    if shared.is_file():
        motion = MotionScene(source=str(shared), start_s=5.0, duration_s=args.seconds)
    else:
        motion = MotionScene(source="cmu", duration_s=min(args.seconds, 7.9))
    scene = Scene(
        seed=1,
        rig=RigScene(preset="ring-4", fps=25.0),
        motion=motion,
        render=RenderScene(mode="colour", exposure_ms=8.0, blur_samples=3),
        video=VideoScene(kinds=("lossless",)),
    )
    totals, per_frame = [], []
    with tempfile.TemporaryDirectory() as tmp:
        n_frames = int(round(scene.motion.duration_s * scene.rig.fps))
        baseline = encode_baseline(n_frames, (720, 480), Path(tmp))
        for k in range(args.repeats):
            manifest = write_take(
                replace(scene, seed=1 + k), Path(tmp) / f"take{k}", workers=args.workers or None
            )
            totals.append(manifest["seconds"])
            per_frame.extend(
                s / n_frames * 1e3 for s in manifest["render_seconds_per_camera"].values()
            )
    result = {
        "take": f"{scene.motion.duration_s:g} s, 4 cameras 720x480, {n_frames} frames, "
        "CMU motion, 8 ms blur (3 samples), lossless H.264 (qp 0)",
        "wall_s_median": round(statistics.median(totals), 2),
        "render_ms_per_frame_camera_median": round(statistics.median(per_frame), 2),
        "baseline_encode_only_s": round(baseline, 2),
        "ratio_to_encode_only": round(statistics.median(totals) / baseline, 2),
        "workers": manifest["workers"],
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
