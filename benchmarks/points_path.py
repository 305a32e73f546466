"""The points path (blobs to trajectories: tracker and matcher in one loop), frames a second.

    .venv/bin/python benchmarks/points_path.py               # 10-200 markers, 2-16 cameras
    .venv/bin/python benchmarks/points_path.py --markers 10 30 --cameras 2 4 --frames 50

For every camera count C and marker count M: ``ring_rig(C, (1280, 1024),
focal_px=1024, seed=0)`` (C cameras on a 3.5 m ring, 2.5 and 2.0 m high) sees M
markers moving on smooth random paths (:func:`opticap.synth.motion.random_smooth`:
a 1.6 m cube around (0, 0, 1) m, 0.5 m/s RMS, markers may pass close to each
other) at 100 Hz, through the observation model (0.15 px noise, 14 mm markers
merging where their discs overlap, 1 % drops, 0.3 false blobs and one static
reflection per camera and frame; markers hide only each other). The blobs are
made first; then :func:`opticap.tracking.track.track_take` runs on them, one process, one
thread, and is timed whole (its set-up included).

Reported per case: frames a second, ms per frame, us per marker-frame (and, in
the same run, the ms per frame of the tracker alone and of the pass after it
that re-decides returns by the take's geometry, ``rejoin_s``), and the
share of true marker-frames seen by two or more cameras that a track holds within
15 mm (:func:`opticap.evaluate.evaluate_trajectories`), with its identity swaps.
Also the start apart: the take's first ``START_FRAMES`` frames tracked alone
(``start_ms``: until the first tracks exist every blob is free and matched from
geometry alone, all pairs of blobs of every camera pair, a one-off that grows
with the square of the blobs), and the frames after it (``steady_ms_per_frame``:
the whole take's time less the start's, over the other frames), which run on
the predictions. A baseline (triangulating every marker's true blobs with
:func:`opticap.correspondence.triangulate.triangulate`, one call per frame) is timed in the same
run, and each case's time is also given as a ratio to it. One JSON line per case;
last, per camera count, ``steady_growth``: the time a marker-frame after the
start at the most markers over that at the fewest (1 where the time a frame is
linear in the markers).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.correspondence.triangulate import RigGeometry, triangulate  # noqa: E402
from opticap.evaluate import evaluate_trajectories  # noqa: E402
from opticap.synth.motion import random_smooth  # noqa: E402
from opticap.synth.observe import ObservationModel, observe  # noqa: E402
from opticap.synth.rigs import ring_rig  # noqa: E402
from opticap.tracking.track import TrackSettings, track_take  # noqa: E402

RATE = 100.0
#: Frames tracked alone to time the start (see :func:`run_case`).
START_FRAMES = 20
SIZE = (1280, 1024)


def baseline_ms(rig, obs, n_frames: int) -> float:  # type: ignore[no-untyped-def]
    """ms per frame to triangulate every marker from its true projections (no search)."""
    geometry = RigGeometry.from_rig(rig)
    xy = np.asarray(obs.true_xy_px)  # (F, C, M, 2)
    ideal = np.empty_like(xy)
    for c, cam in enumerate(rig):
        ideal[:, c] = cam.undistort_px(xy[:, c].reshape(-1, 2)).reshape(xy[:, c].shape)
    t0 = time.perf_counter()
    for f in range(n_frames):
        triangulate(geometry, np.transpose(ideal[f], (1, 0, 2)))
    return 1000 * (time.perf_counter() - t0) / n_frames


def run_case(n_cameras: int, n_markers: int, n_frames: int, seed: int) -> dict[str, object]:
    rig = ring_rig(n_cameras, SIZE, focal_px=0.8 * SIZE[0], seed=0)
    motion = random_smooth(n_markers, n_frames / RATE, RATE, seed, extent_m=1.6)
    points = np.asarray(motion.points_world)[:n_frames]
    obs = observe(points, rig, ObservationModel(occlusion=False, seed=seed), fps=RATE)
    t0 = time.perf_counter()
    tracks = track_take(obs.blobs, rig, RATE)
    seconds = time.perf_counter() - t0
    # The start (every blob free until the first tracks are made: geometry alone,
    # all pairs of blobs of every camera pair) is a one-off; the frames after it
    # run on the predictions. Their time: the whole take's less that of its
    # first START_FRAMES frames alone.
    t0 = time.perf_counter()
    track_take(obs.blobs.for_frames(0, START_FRAMES), rig, RATE)
    start_seconds = time.perf_counter() - t0
    # The tracker alone, without the pass over the finished take that re-decides
    # its returns by the take's geometry (TrackSettings.rejoin_s).
    t0 = time.perf_counter()
    track_take(obs.blobs, rig, RATE, TrackSettings(rejoin_s=0.0))
    alone_seconds = time.perf_counter() - t0
    steady_ms = 1000 * (seconds - start_seconds) / (n_frames - START_FRAMES)
    truth = obs.truth
    expected = np.asarray(obs.n_views) >= 2
    score = evaluate_trajectories(tracks, truth, expected=expected)
    base = baseline_ms(rig, obs, min(n_frames, 50))
    ms = 1000 * seconds / n_frames
    return {
        "cameras": n_cameras,
        "markers": n_markers,
        "frames": n_frames,
        "frames_per_s": round(n_frames / seconds, 1),
        "ms_per_frame": round(ms, 2),
        "start_ms": round(1000 * start_seconds, 1),
        "steady_ms_per_frame": round(steady_ms, 3),
        "steady_us_per_marker_frame": round(1000 * steady_ms / n_markers, 1),
        "tracker_alone_ms_per_frame": round(1000 * alone_seconds / n_frames, 2),
        "rejoin_ms_per_frame": round(1000 * (seconds - alone_seconds) / n_frames, 2),
        "us_per_marker_frame": round(1000 * ms / n_markers, 1),
        "baseline_ms_per_frame": round(base, 3),
        "ratio_to_baseline": round(ms / base, 1),
        "completeness": round(float(score.completeness), 5),
        "swaps": int(score.n_swaps),
        "tracks": tracks.n_markers,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markers", type=int, nargs="+", default=[10, 30, 100, 200])
    parser.add_argument("--cameras", type=int, nargs="+", default=[2, 4, 8, 16])
    parser.add_argument("--frames", type=int, default=200, help="frames per case")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = []
    run_case(2, 5, START_FRAMES + 5, args.seed)  # loads the compiled loop (once a process)
    print(f"{'cams':>4} {'markers':>7} {'fps':>8} {'ms/frame':>9} {'us/m-f':>7} "
          f"{'x base':>7} {'start ms':>8} {'steady':>7} {'us/m-f':>7} {'complete':>9} "
          f"{'swaps':>5} {'tracks':>6}")  # fmt: skip
    for c in args.cameras:
        for m in args.markers:
            r = run_case(c, m, args.frames, args.seed)
            rows.append(r)
            print(f"{c:>4} {m:>7} {r['frames_per_s']:>8} {r['ms_per_frame']:>9} "
                  f"{r['us_per_marker_frame']:>7} {r['ratio_to_baseline']:>7} "
                  f"{r['start_ms']:>8} {r['steady_ms_per_frame']:>7} "
                  f"{r['steady_us_per_marker_frame']:>7} "
                  f"{100 * float(r['completeness']):>8.2f}% {r['swaps']:>5} {r['tracks']:>6}",
                  flush=True)  # fmt: skip
    for r in rows:
        print(json.dumps(r))
    # How the time a marker-frame after the start grows from the fewest markers to
    # the most, per camera count (1: linear in the markers).
    for c in args.cameras:
        mine = sorted((r for r in rows if r["cameras"] == c), key=lambda r: int(r["markers"]))
        if len(mine) >= 2:
            lo, hi = mine[0], mine[-1]
            growth = float(hi["steady_us_per_marker_frame"]) / float(
                lo["steady_us_per_marker_frame"]
            )
            print(json.dumps({
                "cameras": c, "markers": f"{lo['markers']}-{hi['markers']}",
                "steady_growth": round(growth, 3),
            }))  # fmt: skip


if __name__ == "__main__":
    main()
