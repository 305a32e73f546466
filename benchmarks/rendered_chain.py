"""Rendered real motion through detection, correspondence and tracking (Tracking issue, point 1).

    .venv/bin/python benchmarks/rendered_chain.py               # 4 and 8 cameras, 100 fps, 2 s
    .venv/bin/python benchmarks/rendered_chain.py --cameras 4 --fps 50 --seconds 2 --out /tmp/chain

For each camera count: the packaged CMU walk (41 markers, body occluders, two
skin-like distractors) rendered by ``ring-4`` / ``ring-8`` (720x480, colour
markers, 2 ms exposure blur, sensor noise) as lossless and as ordinary lossy
H.264 (crf 20); the take is rendered once into ``--out`` and reused. Then, with
the rig the take was rendered with (calibration is measured elsewhere): the
colour detector with the seed's thresholds (:func:`opticap.detect.run.detect_take`),
the tracker with the matcher in the loop (:func:`opticap.tracking.track.track_take`),
scored against the true trajectories (:func:`opticap.evaluate.evaluate_trajectories`)
over the marker-frames that two or more cameras saw (visible fraction >= 0.5):
share reconstructed within 15 mm, identity swaps, fragments, RMS error in the
world and after rigid alignment, and undecidable re-identifications per 1,000
marker-frames. Then the tracks are named with the CMU marker set
(:func:`opticap.labelling.label.label`, z up, no ground truth) and the names scored
(:func:`opticap.evaluate.evaluate_labels`: names given of 41, agreement, samples
on another marker). One JSON line per case.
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

from opticap.detect.colour import ColourSettings  # noqa: E402
from opticap.detect.run import detect_take  # noqa: E402
from opticap.evaluate import evaluate_labels, evaluate_trajectories  # noqa: E402
from opticap.io.rigfile import load_rig  # noqa: E402
from opticap.labelling.label import LabelSettings, label  # noqa: E402
from opticap.model.markerset import builtin_markerset  # noqa: E402
from opticap.model.trajectories import Trajectories  # noqa: E402
from opticap.synth.scene import scene_from_dict  # noqa: E402
from opticap.synth.take import write_take  # noqa: E402
from opticap.tracking.track import track_take  # noqa: E402


def render(folder: Path, cameras: int, fps: float, seconds: float) -> Path:
    scene = {
        "seed": 11,
        "rig": {"preset": f"ring-{cameras}", "fps": fps},
        "motion": {"source": "cmu", "duration_s": seconds},
        "render": {"supersample": 2, "exposure_ms": 2.0, "blur_samples": 3, "distractors": 2},
        "video": {"kinds": ["lossless", "lossy"]},
    }
    take = folder / f"ring{cameras}-{fps:g}fps-{seconds:g}s"
    if not (take / "manifest.json").is_file():
        write_take(scene_from_dict(scene), take, workers=2)
    return take


def run_case(take: Path, kind: str) -> dict[str, object]:
    rig = load_rig(take / "rig.toml")
    fps = float(json.loads((take / "manifest.json").read_text())["fps"])
    videos = take / ("videos" if kind == "lossless" else "videos-lossy")
    t0 = time.perf_counter()
    blobs = detect_take(videos, dict.fromkeys(rig.names, ColourSettings()), rig=rig, workers=2)
    t_detect = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracks = track_take(blobs, rig, fps)
    t_track = time.perf_counter() - t0
    truth = Trajectories.load(take / "truth" / "trajectories.npz")
    image = np.load(take / "truth" / "image_truth.npz")
    seen = (image["visible_fraction"] >= 0.5).sum(axis=0) >= 2
    score = evaluate_trajectories(tracks, truth, expected=seen[: truth.n_frames])
    marker_frames = int(seen.sum())
    n_amb = len(tracks.metadata["ambiguities"])
    # Names from the CMU marker set, no ground truth used (the world is z up).
    t0 = time.perf_counter()
    named, _ = label(tracks, builtin_markerset("cmu41"), LabelSettings(up=(0.0, 0.0, 1.0)))
    t_label = time.perf_counter() - t0
    names = evaluate_labels(named, truth)
    given = int(sum(np.isfinite(named.positions[:, j, 0]).any() for j in range(41)))
    return {
        "cameras": len(rig),
        "video": kind,
        "fps": fps,
        "frames": tracks.n_frames,
        "tracks": tracks.n_markers,
        "markers": truth.n_markers,
        "completeness": round(float(score.completeness), 5),
        "swaps": int(score.n_swaps),
        "fragments": int(score.n_fragments),
        "rms_world_mm": round(float(score.error_world.rms_mm), 3),
        "rms_aligned_mm": round(float(score.error_aligned.rms_mm), 3),
        "undecidable_per_1000": round(1000 * n_amb / max(marker_frames, 1), 3),
        "labels_given": given,
        "label_agreement": round(float(names.agreement), 5),
        "label_wrong": int(names.n_wrong),
        "label_unlabelled_tracks": len(named.metadata["labelling"]["unlabelled"]),
        "detect_s": round(t_detect, 1),
        "track_s": round(t_track, 1),
        "label_s": round(t_label, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, nargs="+", default=[4, 8])
    parser.add_argument("--fps", type=float, default=100.0)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "renders")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for c in args.cameras:
        t0 = time.perf_counter()
        take = render(args.out, c, args.fps, args.seconds)
        print(f"ring-{c}: take ready in {time.perf_counter() - t0:.0f} s ({take})", flush=True)
        for kind in ("lossless", "lossy"):
            r = run_case(take, kind)
            rows.append(r)
            print(
                f"  {kind:>8}: {100 * float(r['completeness']):.2f} % within 15 mm, "
                f"{r['swaps']} swaps, {r['fragments']} fragments, {r['tracks']} tracks for "
                f"{r['markers']}, {r['rms_aligned_mm']} mm aligned ({r['rms_world_mm']} world), "
                f"{r['undecidable_per_1000']} undecidable / 1000; labels {r['labels_given']} of "
                f"41 given, {100 * float(r['label_agreement']):.2f} % agreement, "
                f"{r['label_wrong']} wrong",
                flush=True,
            )
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
