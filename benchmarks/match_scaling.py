"""Correspondence cost against the number of markers and cameras (issue #5), on synthetic frames.

    .venv/bin/python benchmarks/match_scaling.py                    # 25-200 markers, 4-16 cameras
    .venv/bin/python benchmarks/match_scaling.py --frames 5 --cameras 4 8
    .venv/bin/python benchmarks/match_scaling.py --profile 200x16    # cProfile one case

Rigs are ``ring_rig(C, (1280, 1024), focal_px=0.8 * 1280, seed=0)``: C cameras
on a 3.5 m ring, 2.5 and 2.0 m high, aimed 0.8 m above the floor. Each frame
is an independent draw of M markers uniform in a 1.6 x 1.6 x 1.8 m box
(x, y in -0.8..0.8 m, z in 0..1.8 m), which every camera sees whole. The same
marker positions are used for every camera count. Blobs come from
:func:`opticap.synth.observe.observe` with the default
:class:`~opticap.synth.observe.ObservationModel` (0.15 px noise, 14 mm
markers merging where their discs overlap, 1 % drops, 0.3 false blobs and one
static reflection per camera and frame) but no body occlusion.

Each frame is matched alone from geometry (``Matcher(rig).match_frame``, no
predictions), one process, one thread. Frames of the different marker counts
are interleaved, so that a change in the shared machine's load hits every
count alike. Reported per case (markers x cameras):

* ms per frame: median over the frames (one warm-up frame first, not counted),
  and the 90th percentile;
* us per marker: the median divided by M, flat when the cost is linear in M;
* grouped: share of the marker-frames seen by two or more cameras that one of
  the frame's points groups (the rule of ``tests/test_match.py``: the marker is
  in every blob of the point, merged blobs counting for all their markers);
* mixed: points whose blobs share no marker; false: points built on a false
  blob or reflection; duplicate: points whose markers another point of the
  frame already groups (points in all: grouped markers plus these three);
* ratio 200/25: the time at the largest marker count over that at the smallest,
  per camera count (linear would be their marker ratio, 8).

The table is printed, then one JSON line per case and one per camera count.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.correspondence.match import FrameMatch, Matcher  # noqa: E402
from opticap.evaluate import evaluate_grouping  # noqa: E402
from opticap.model.rig import Rig  # noqa: E402
from opticap.synth.observe import Observation, ObservationModel, observe  # noqa: E402
from opticap.synth.rigs import ring_rig  # noqa: E402

SIZE = (1280, 1024)
FOCAL_PX = 0.8 * 1280
BOX_LO = np.array([-0.8, -0.8, 0.0])
BOX_HI = np.array([0.8, 0.8, 1.8])


@dataclass
class Case:
    """One marker count on one rig: its observation, frames (rows) and results."""

    markers: int
    obs: Observation
    frames: list[tuple[int, np.ndarray]]
    times: list[float]
    matches: list[FrameMatch]


def random_markers(n_frames: int, n_markers: int, seed: int) -> np.ndarray:
    """(F, M, 3) independent uniform draws in the box, metres."""
    rng = np.random.default_rng([seed, n_markers])
    return rng.uniform(BOX_LO, BOX_HI, (n_frames, n_markers, 3))


def score(matches: list[FrameMatch], obs: Observation) -> tuple[float, int, int, int]:
    """Share of >= 2-camera marker-frames grouped; mixed, false-blob and duplicate points.

    A duplicate is a point whose markers another point of the frame already groups.

    Only the frames of ``matches`` count (the warm-up frame is left out).
    """
    frame = np.concatenate([np.full(len(m), m.frame, dtype=np.int64) for m in matches])
    rows = np.concatenate([m.blob_rows for m in matches])
    timed = np.array([m.frame for m in matches], dtype=np.int64)
    g = evaluate_grouping(frame, rows, obs.markers_of_blob, obs.n_views, frames=timed)
    return g.share, g.n_mixed, g.n_false, g.n_duplicate


def build_cases(rig: Rig, markers: list[int], n_frames: int, seed: int) -> list[Case]:
    """Observe ``n_frames + 1`` frames (the first is the warm-up) for every marker count."""
    model = ObservationModel(occlusion=False, seed=seed)
    cases = []
    for m in markers:
        obs = observe(random_markers(n_frames + 1, m, seed), rig, model)
        all_rows = np.arange(len(obs.blobs), dtype=np.int64)
        frames = [(f, all_rows[rows]) for f, rows in obs.blobs.frame_slices()]
        cases.append(Case(m, obs, frames, [], []))
    return cases


def run_rig(
    n_cameras: int, markers: list[int], n_frames: int, seed: int
) -> list[dict[str, object]]:
    """Time and score every marker count on one rig; one result dict per count."""
    rig = ring_rig(n_cameras, SIZE, focal_px=FOCAL_PX, seed=0)
    matcher = Matcher(rig)
    cases = build_cases(rig, markers, n_frames, seed)
    for k in range(n_frames + 1):
        for case in cases:  # interleaved: one frame of each marker count in turn
            f, rows = case.frames[k]
            t0 = time.perf_counter()
            m = matcher.match_frame(case.obs.blobs, rows, frame=f)
            dt = time.perf_counter() - t0
            if k > 0:
                case.times.append(dt)
                case.matches.append(m)
    out: list[dict[str, object]] = []
    for case in cases:
        obs = case.obs
        share, mixed, from_false, duplicate = score(case.matches, obs)
        need = obs.n_views[1:] >= 2  # frame 0 is the warm-up
        ms = 1000 * float(np.median(case.times))
        out.append(
            {
                "markers": case.markers,
                "cameras": n_cameras,
                "frames": len(case.times),
                "blobs_per_frame": round(len(obs.blobs) / len(case.frames), 1),
                "points_per_frame": round(sum(len(m) for m in case.matches) / len(case.matches), 1),
                "ms_per_frame_median": round(ms, 2),
                "ms_per_frame_p90": round(1000 * float(np.percentile(case.times, 90)), 2),
                "us_per_marker": round(1000 * ms / case.markers, 1),
                "grouped": round(share, 5),
                "need_marker_frames": int(need.sum()),
                "mixed": mixed,
                "from_false": from_false,
                "duplicate": duplicate,
            }
        )
    return out


def profile(markers: int, n_cameras: int, n_frames: int, seed: int) -> None:
    """Print the functions that take the time of ``n_frames`` frames of one case."""
    rig = ring_rig(n_cameras, SIZE, focal_px=FOCAL_PX, seed=0)
    matcher = Matcher(rig)
    (case,) = build_cases(rig, [markers], n_frames, seed)
    matcher.match_frame(case.obs.blobs, case.frames[0][1], frame=case.frames[0][0])
    prof = cProfile.Profile()
    prof.enable()
    for f, rows in case.frames[1:]:
        matcher.match_frame(case.obs.blobs, rows, frame=f)
    prof.disable()
    for key in ("tottime", "cumulative"):
        text = io.StringIO()
        pstats.Stats(prof, stream=text).sort_stats(key).print_stats(15)
        print(f"--- {markers} markers, {n_cameras} cameras, {n_frames} frames, by {key}")
        print(text.getvalue())


def table(rows: list[dict[str, object]], ratios: dict[int, float], markers: list[int]) -> str:
    """The results as a Markdown table, then the time ratio per camera count."""
    lines = [
        "| markers | cameras | blobs/frame | ms/frame (p90) | us/marker "
        "| grouped % | mixed | false | duplicate |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['markers']} | {r['cameras']} | {r['blobs_per_frame']} "
            f"| {r['ms_per_frame_median']:.1f} ({r['ms_per_frame_p90']:.1f}) "
            f"| {r['us_per_marker']:.0f} | {100 * float(str(r['grouped'])):.2f} "
            f"| {r['mixed']} | {r['from_false']} | {r['duplicate']} |"
        )
    lines.append("")
    lo, hi = min(markers), max(markers)
    for c, q in ratios.items():
        lines.append(f"{c} cameras: time at {hi} / {lo} markers = {q:.1f} (linear: {hi / lo:g})")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--markers", type=int, nargs="+", default=[25, 50, 100, 200])
    parser.add_argument("--cameras", type=int, nargs="+", default=[4, 8, 16])
    parser.add_argument("--frames", type=int, default=20, help="timed frames per case")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", metavar="MxC", help="cProfile M markers on C cameras instead")
    args = parser.parse_args()
    if args.frames < 1:
        parser.error("--frames: expected 1 or more")
    if args.profile:
        m, _, c = args.profile.partition("x")
        profile(int(m), int(c), args.frames, args.seed)
        return 0
    markers = sorted(args.markers)
    rows: list[dict[str, object]] = []
    ratios: dict[int, float] = {}
    t_start = time.perf_counter()
    for c in args.cameras:
        res = run_rig(c, markers, args.frames, args.seed)
        rows.extend(res)
        ms = [float(str(r["ms_per_frame_median"])) for r in res]
        ratios[c] = ms[-1] / ms[0]
        print(f"{c} cameras done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    print(table(rows, ratios, markers))
    for r in rows:
        print(json.dumps(r))
    lo, hi = markers[0], markers[-1]
    for c, q in ratios.items():
        print(json.dumps({"cameras": c, f"time_ratio_{hi}_over_{lo}": round(q, 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
