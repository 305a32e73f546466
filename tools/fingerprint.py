"""Fingerprints of what the per-frame loop gives, for behaviour-preserving changes.

    .venv/bin/python tools/fingerprint.py > before.txt     # on the commit before
    .venv/bin/python tools/fingerprint.py > after.txt      # on the change
    diff before.txt after.txt                              # empty: bit-identical

One line per take and array: the SHA-256 of the array's bytes (positions,
statuses, camera counts, residuals, blob rows, ...) of :func:`opticap.match.match_take`
and :func:`opticap.track.track_take` on the packaged CMU walk seen by 2, 4 and 8
cameras (the observation model), 30 and 200 random markers on 8 cameras and,
where ../shared is beside the checkout, the BTS take with its undecidable
re-identifications (in the trajectories' metadata).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
BTS = ROOT.parent / "shared" / "data" / "bts-gait9-7cam-ir"


def _digest(value: object) -> str:
    if isinstance(value, np.ndarray):
        return hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()[:16]
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _lines(name: str, obj: object) -> list[str]:
    out = []
    for key, value in sorted(vars(obj).items()):
        if isinstance(value, np.ndarray):
            out.append(f"{name} {key} {value.shape} {_digest(value)}")
        elif key == "metadata":
            out.append(f"{name} metadata {_digest(value)}")
    return out


def fingerprints() -> list[str]:
    """Every line the script prints, from the code on ``sys.path``."""
    from opticap.match import match_take
    from opticap.synth.motion import random_smooth
    from opticap.synth.observe import ObservationModel, observe, real_motion_take
    from opticap.synth.rigs import ring_rig
    from opticap.track import track_take

    lines: list[str] = []
    for n_cam, seed in ((2, 11), (4, 12), (8, 13)):
        rig, obs = real_motion_take(n_cam, 150, seed=seed)
        lines += _lines(f"cmu{n_cam} match", match_take(obs.blobs, rig))
        lines += _lines(f"cmu{n_cam} track", track_take(obs.blobs, rig, 100.0))
    for n_markers in (30, 200):
        rig = ring_rig(8, (1280, 720), focal_px=0.8 * 1280, seed=0)
        motion = random_smooth(n_markers, 60 / 100.0, 100.0, 3, extent_m=1.6)
        pts = np.asarray(motion.points_world)[:60]
        obs = observe(pts, rig, ObservationModel(occlusion=False, seed=3), fps=100.0)
        lines += _lines(f"random{n_markers} track", track_take(obs.blobs, rig, 100.0))
    if BTS.is_dir():
        from opticap.blobs import Blobs
        from opticap.rig import load_rig

        rig = load_rig(BTS / "calibration.toml")
        blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
        lines += _lines("bts track", track_take(blobs, rig, 250.0))
    return lines


if __name__ == "__main__":
    print("\n".join(fingerprints()))
