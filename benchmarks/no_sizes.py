"""Centroids without size columns: the demo's take tracked from ``frame, camera, x, y`` only.

    make demo                                                  # renders opticap-demo/take once
    .venv/bin/python benchmarks/no_sizes.py                    # the demo's take
    .venv/bin/python benchmarks/no_sizes.py --take /tmp/demo/take

Most systems export 2D centroids as ``frame, camera, x, y``: no area, no marker
count, no merged flag. The demo's take (4 cameras, 50 fps, 40 mm balls) is
detected once (the seed's colour thresholds), then tracked twice with the true
rig: with the detector's sizes, and with area unknown (NaN), count 1 and no
flags, as such an import gives. Scored against the truth over the marker-frames
two or more cameras see (visible fraction >= 0.5). Issue #25 asks for found
within one point of the take with sizes, and no more swaps. One JSON line per run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.detect.colour import ColourSettings  # noqa: E402
from opticap.detect.run import detect_take  # noqa: E402
from opticap.evaluate import evaluate_trajectories  # noqa: E402
from opticap.io.rigfile import load_rig  # noqa: E402
from opticap.model.trajectories import Trajectories  # noqa: E402
from opticap.tracking.track import track_take  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--take", type=Path, default=ROOT / "opticap-demo" / "take")
    args = parser.parse_args()
    take = args.take
    if not (take / "manifest.json").is_file():
        print(f"no_sizes: no rendered take in {take}; run `make demo` first", file=sys.stderr)
        return 1
    rig = load_rig(take / "rig.toml")
    fps = float(json.loads((take / "manifest.json").read_text())["fps"])
    truth = Trajectories.load(take / "truth" / "trajectories.npz")
    image = np.load(take / "truth" / "image_truth.npz")
    seen = ((image["visible_fraction"] >= 0.5).sum(axis=0) >= 2)[: truth.n_frames]
    blobs = detect_take(take / "videos", dict.fromkeys(rig.names, ColourSettings()), rig=rig)
    bare = blobs.replace(
        area=np.full(len(blobs), np.nan, np.float32),
        count=np.ones(len(blobs), np.uint8),
        flags=np.zeros(len(blobs), np.uint8),
    )
    for name, table in (("with sizes", blobs), ("frame,camera,x,y", bare)):
        tracks = track_take(table, rig, fps)
        score = evaluate_trajectories(tracks, truth, expected=seen)
        print(
            json.dumps(
                {
                    "blobs": name,
                    "found": round(float(score.completeness), 5),
                    "swaps": int(score.n_swaps),
                    "fragments": int(score.n_fragments),
                    "tracks": tracks.n_markers,
                    "rms_mm": round(float(score.error_world.rms_mm), 3),
                    "false_samples": round(float(score.false_rate), 5),
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
