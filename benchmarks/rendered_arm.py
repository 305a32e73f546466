"""A whole arm hidden 50, 100 and 250 frames, rendered: do its names come back? (Labelling issue.)

    .venv/bin/python benchmarks/rendered_arm.py                 # render once (about 3 min), reuse
    .venv/bin/python benchmarks/rendered_arm.py --out /tmp/arm

The CMU walk (41 markers) as in ``benchmarks/label_real.py``'s arm case: 4 cameras
(ring, 720x480, the rendered chain's 40 mm orange balls), 100 Hz, 796 frames,
with a whole arm's seven markers (shoulder to finger) not drawn in three
stretches: the left arm for 50 frames from frame 100, the right for 100 from
220, the left for 250 from 420. Rendered by
:func:`opticap.synth.trackscenes.render_track_scene` (orange balls, the body's
capsules as occluders, lossless video, no motion blur), then the colour detector
with the seed's thresholds, the tracker and the labelling with the CMU set (z up,
no ground truth). Per event: the share of the arm's samples that two or more
cameras saw (visible fraction >= 0.5) in the 30 frames after its return that carry
their own name; and over the take the label agreement and the samples named on
another marker (:func:`opticap.evaluate.evaluate_labels`). One JSON line at the end.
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
from opticap.model.trajectories import Status, Trajectories  # noqa: E402
from opticap.synth.observe import ObservationModel, real_motion_take  # noqa: E402
from opticap.synth.trackscenes import HiddenEvent, TrackScene, render_track_scene  # noqa: E402
from opticap.tracking.track import track_take  # noqa: E402

ARM = ("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN")
EVENTS = (("L", 100, 50), ("R", 220, 100), ("L", 420, 250))
FRAMES = 796
DIAMETER_M = 0.040


def render(folder: Path) -> Path:
    if (folder / "manifest.json").is_file():
        return folder
    # The rendered chain's 40 mm balls (benchmarks/rendered_chain.py), not the
    # observation model's 14 mm markers (under 3 px across at 720x480).
    model = ObservationModel(marker_diameter_m=DIAMETER_M)
    rig, obs = real_motion_take(4, FRAMES, seed=1, model=model, size=(720, 480))
    names = list(obs.truth.marker_ids)
    hidden = np.zeros((FRAMES, len(names)), dtype=bool)
    events = []
    for side, start, n in EVENTS:
        for m in ARM:
            k = names.index(side + m)
            hidden[start : start + n, k] = True
            events.append(HiddenEvent(k, start, n))
    scene = TrackScene(
        rig, obs, hidden, "CMU walk, 4 cameras, arm hidden 50/100/250", tuple(events)
    )
    render_track_scene(scene, folder, mode="colour", workers=2)
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "renders" / "arm4-100fps-40mm"
    )
    args = parser.parse_args()
    t0 = time.perf_counter()
    take = render(args.out)
    print(f"take ready in {time.perf_counter() - t0:.0f} s ({take})", flush=True)
    rig = load_rig(take / "rig.toml")
    blobs = detect_take(take / "videos", dict.fromkeys(rig.names, ColourSettings()), rig=rig)
    tracks = track_take(blobs, rig, 100.0)
    truth = Trajectories.load(take / "truth" / "trajectories.npz")
    image = np.load(take / "truth" / "image_truth.npz")
    seen = (image["visible_fraction"] >= 0.5).sum(axis=0) >= 2  # (F, M)
    score = evaluate_trajectories(tracks, truth, expected=seen)
    t0 = time.perf_counter()
    named, _ = label(tracks, builtin_markerset("cmu41"), LabelSettings(up=(0.0, 0.0, 1.0)))
    label_s = time.perf_counter() - t0
    names_score = evaluate_labels(named, truth)
    events = []
    for side, start, n in EVENTS:
        back = start + n
        hits = total = 0
        for m in ARM:
            k = truth.marker_ids.index(side + m)
            j = named.marker_ids.index(side + m)
            own = np.linalg.norm(
                named.positions[back : back + 30, j] - truth.positions[back : back + 30, k], axis=1
            )
            good = (named.status[back : back + 30, j] == Status.MEASURED) & (own < 0.015)
            s = seen[back : back + 30, k]
            hits += int(good[s].sum())
            total += int(s.sum())
        share = hits / total if total else float("nan")
        events.append({"event": f"{side} arm hidden {n} frames from {start}", "named_right": share})
        print(
            f"  {side} arm hidden {n} frames from {start}: {100 * share:.2f} % of the "
            f"{total} seen samples in the 30 frames after its return named right",
            flush=True,
        )
    row = {
        "take": "CMU walk, 4 cameras 720x480, 100 fps, arm hidden 50/100/250, rendered",
        "tracks": tracks.n_markers,
        "completeness": round(float(score.completeness), 5),
        "swaps": int(score.n_swaps),
        "fragments": int(score.n_fragments),
        "rms_aligned_mm": round(float(score.error_aligned.rms_mm), 3),
        "label_agreement": round(float(names_score.agreement), 5),
        "label_wrong": int(names_score.n_wrong),
        "events": [{**e, "named_right": round(float(e["named_right"]), 5)} for e in events],
        "named_right_min": round(min(float(e["named_right"]) for e in events), 5),
        "label_s": round(label_s, 1),
    }
    print(json.dumps(row))


if __name__ == "__main__":
    main()
