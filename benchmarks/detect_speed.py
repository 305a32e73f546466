"""Benchmark: marker detection speed, and reading and detecting a take on two cores.

Run: ``.venv/bin/python benchmarks/detect_speed.py [--repeats 3] [--sizes 720x480,1280x1024]``.

For each frame size and each detector (colour: orange discs and a skin-like
distractor on a grey, noisy background, H.264 4:2:0 crf 20; bright: IR-like
bright discs on a dark, noisy background, H.264 grey), two cameras' videos are
encoded with :class:`opticap.io.video.VideoWriter`, then measured in the same run:

``decode``
    Decode-only frame rate of one camera on **one core** (a child process pinned
    to one CPU with ``os.sched_setaffinity``): iterating
    :class:`opticap.io.frames.VideoSource`, touching nothing.
``detect``
    Detection only, ms per frame on one core (``cv2.setNumThreads(1)``), on
    planes decoded beforehand: ``ColourDetector.detect_planes`` or
    ``BrightDetector.detect_grey``; median over frames and repeats, and the 90th
    percentile.
``pipeline``
    :func:`opticap.detect.run.detect_take` on the folder of both cameras with
    ``workers=2`` (two processes, each decoding and detecting one camera),
    camera-frames per second over the whole call, and in the steady state (the
    slope of the progress reports between 10 % and 90 % of the take). The
    workers are forked from a server that loads the detectors once per
    process (:func:`opticap.detect.run.worker_context`): the run's first call
    pays for starting it (about 2.5 s), reported apart as ``first_call``; the
    repeats that follow are what every later take of a run sees.

The ratio ``pipeline / decode`` is the goal's figure (>= 0.9): two cores
reading and detecting against one core only decoding, measured one right after
the other in each repeat; the median of the repeats' ratios is reported.
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from opticap.detect.bright import BrightDetector, BrightSettings
from opticap.detect.colour import ColourDetector, ColourSettings
from opticap.detect.run import detect_take
from opticap.io.frames import VideoSource
from opticap.io.video import VideoWriter

N_MARKERS = 20
FRAMES = {(720, 480): 1000, (1280, 1024): 300, (1920, 1080): 300}


def synthetic_frames(
    kind: str, size: tuple[int, int], n_frames: int, phase: float, seed: int
) -> list[NDArray[np.uint8]]:
    """Moving discs on a noisy background: BGR (colour) or grey (bright) uint8 frames."""
    width, height = size
    rng = np.random.default_rng(seed)
    radius = 5.0 * width / 720.0
    centres = rng.uniform([0.1 * width, 0.1 * height], [0.9 * width, 0.9 * height], (N_MARKERS, 2))
    noise = [rng.normal(0.0, 2.0, (height, width)).astype(np.float32) for _ in range(4)]
    shift = 4
    frames = []
    for k in range(n_frames):
        t = phase + 0.08 * k
        xy = centres + 0.05 * width * np.stack([np.cos(t + np.arange(N_MARKERS))] * 2, axis=1)
        xy[:, 1] *= 0.8
        if kind == "colour":
            image = np.full((height, width, 3), (120, 120, 120), np.uint8)
            cv2.ellipse(
                image,
                (width // 5, height // 4),
                (width // 14, height // 10),
                20,
                0,
                360,
                (120, 150, 200),
                -1,
            )  # skin-like distractor
            colour: tuple[int, ...] = (30, 110, 230)
        else:
            image = np.full((height, width), 15, np.uint8)
            cv2.circle(image, (width // 3, height // 5), round(radius), 200, -1)  # reflection
            colour = (240,)
        for x, y in xy:
            centre = (round(x * (1 << shift)), round(y * (1 << shift)))
            cv2.circle(image, centre, round(radius * (1 << shift)), colour, -1, cv2.LINE_AA, shift)
        n = noise[k % len(noise)]
        noisy = image.astype(np.float32) + (n[:, :, None] if image.ndim == 3 else n)
        frames.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return frames


def write_videos(kind: str, size: tuple[int, int], n_frames: int, folder: Path) -> None:
    for c, name in enumerate(("cam1", "cam2")):
        frames = synthetic_frames(kind, size, n_frames, phase=1.7 * c, seed=c)
        with VideoWriter(
            folder / f"{name}.mp4", fps=25, size=size, kind="lossy", grey=(kind == "bright")
        ) as writer:
            for frame in frames:
                writer.write(frame)


def _decode_pinned(path: str, out: Any) -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    source = VideoSource(path)
    start = time.perf_counter()
    n = sum(1 for _ in source)
    out.put((n, time.perf_counter() - start))


def decode_rate_one_core(path: Path) -> float:
    """Frames per second decoding one video on one pinned core (child process)."""
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    process = context.Process(target=_decode_pinned, args=(str(path), out))
    process.start()
    n, seconds = out.get()
    process.join()
    return float(n / seconds)


def detect_ms(kind: str, path: Path) -> list[float]:
    """Per-frame detection times, ms, on planes decoded beforehand (one thread)."""
    cv2.setNumThreads(1)
    times = []
    if kind == "colour":
        planes = [frame.yuv() for frame in VideoSource(path)]
        colour = ColourDetector(ColourSettings())
        for y, u, v in planes:
            t0 = time.perf_counter()
            colour.detect_planes(y, u, v)
            times.append(1e3 * (time.perf_counter() - t0))
    else:
        greys = [frame.grey() for frame in VideoSource(path)]
        bright = BrightDetector(BrightSettings())
        for grey in greys:
            t0 = time.perf_counter()
            bright.detect_grey(grey)
            times.append(1e3 * (time.perf_counter() - t0))
    return times


def pipeline_rate(kind: str, folder: Path, n_frames: int) -> tuple[float, float, int]:
    """Camera-frames per second of ``detect_take(workers=2)``: whole call, and steady state.

    The steady rate is the least-squares slope of the camera-frames done
    against time, from the progress reports between 10 % and 90 % of the take
    (process start and the last frames left out).
    """
    settings: ColourSettings | BrightSettings = (
        ColourSettings() if kind == "colour" else BrightSettings()
    )
    detectors = {"cam1": settings, "cam2": settings}
    total = 2 * n_frames
    marks: list[tuple[float, int]] = []

    def progress(stage: str, done: int, of: int) -> None:
        marks.append((time.perf_counter(), done))

    start = time.perf_counter()
    blobs = detect_take(folder, detectors, workers=2, progress=progress)
    whole = time.perf_counter() - start
    window = [(t, d) for t, d in marks if 0.1 * total <= d <= 0.9 * total]
    steady = float("nan")
    if len(window) >= 3:
        t, d = np.array(window, dtype=float).T
        steady = float(np.polyfit(t - t[0], d, 1)[0])
    return total / whole, steady, len(blobs)


def _median_ratio(values: list[float], baselines: list[float]) -> float:
    return statistics.median(a / b for a, b in zip(values, baselines, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", default="720x480,1280x1024,1920x1080")
    parser.add_argument("--frames", type=int, default=0, help="frames per camera (0: default)")
    args = parser.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    report: dict[str, Any] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            w, h = size
            n_frames = args.frames or FRAMES.get((w, h), 100)
            for kind in ("colour", "bright"):
                folder = Path(tmp) / f"{kind}_{w}x{h}"
                folder.mkdir()
                write_videos(kind, (w, h), n_frames, folder)
                decode, detect, pipe, steady, n_blobs = [], [], [], [], 0
                first, _, _ = pipeline_rate(kind, folder, n_frames)  # server start, if not yet
                for _ in range(args.repeats):
                    decode.append(decode_rate_one_core(folder / "cam1.mp4"))
                    detect.extend(detect_ms(kind, folder / "cam1.mp4"))
                    rate, rate_steady, n_blobs = pipeline_rate(kind, folder, n_frames)
                    pipe.append(rate)
                    steady.append(rate_steady)
                decode_fps = statistics.median(decode)
                row = {
                    "size": f"{w}x{h}",
                    "detector": kind,
                    "frames_per_camera": n_frames,
                    "blobs_per_frame": round(n_blobs / (2 * n_frames), 2),
                    "decode_fps_one_core": round(decode_fps, 1),
                    "decode_ms_one_core": round(1e3 / decode_fps, 3),
                    "detect_ms_median": round(statistics.median(detect), 3),
                    "detect_ms_p90": round(float(np.percentile(detect, 90)), 3),
                    "pipeline_fps_first_call": round(first, 1),
                    "pipeline_fps_two_cores": round(statistics.median(pipe), 1),
                    "ratio_pipeline_to_decode": round(_median_ratio(pipe, decode), 3),
                    "pipeline_fps_steady": round(statistics.median(steady), 1),
                    "ratio_steady_to_decode": round(_median_ratio(steady, decode), 3),
                    "ratios_steady_each_repeat": [
                        round(a / b, 3) for a, b in zip(steady, decode, strict=True)
                    ],
                }
                results.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    report["results"] = results
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
