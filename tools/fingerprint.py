"""Fingerprints of what the per-frame loop gives, for behaviour-preserving changes.

    .venv/bin/python tools/fingerprint.py > before.txt     # on the commit before
    .venv/bin/python tools/fingerprint.py > after.txt      # on the change
    diff before.txt after.txt                              # empty: bit-identical

One line per take and array: the SHA-256 of the array's bytes (positions,
statuses, camera counts, residuals, blob rows, ...) of
:func:`opticap.correspondence.match.match_take` and
:func:`opticap.tracking.track.track_take` on the packaged CMU walk seen by 2, 4 and 8
cameras (the observation model), the 4-camera take labelled with the ``cmu41``
marker set, 30 and 200 random markers on 8 cameras, the colour and bright
detectors on rendered frames, the undistortion and,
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


def detection_lines() -> list[str]:
    """Blobs the colour and bright detectors find on rendered seed-rig frames, and
    pixels undistorted through the OpenCV model."""
    import cv2

    from opticap.detect.bright import BrightDetector
    from opticap.detect.colour import ColourDetector
    from opticap.synth.render import CameraRenderer, RenderSettings, camera_style
    from opticap.synth.rigs import preset_rig

    camera = preset_rig("seed-2cam")["left"]
    rng = np.random.default_rng(5)
    markers = np.column_stack(
        [rng.uniform(-0.8, 0.8, 40), rng.uniform(-0.3, 0.3, 40), rng.uniform(0.3, 1.8, 40)]
    )
    body = np.array([[[0.0, 0.5, 1.65], [0.0, 0.5, 1.8]], [[0.0, 0.5, 0.9], [0.0, 0.5, 1.45]]])
    lines = []
    for mode in ("colour", "ir"):
        settings = RenderSettings(mode=mode, noise_sigma=2.0, distractors=3)  # type: ignore[arg-type]
        r = CameraRenderer(camera, settings, camera_style(camera, settings, 3), seed=1)
        img, _ = r.render(markers[None], body[None], np.array([0.1, 0.15]), np.array([True, False]))
        if mode == "colour":
            y, u, v = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2YUV))
            fb = ColourDetector().detect_planes(y, u, v)
        else:
            grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            fb = BrightDetector().detect_grey(grey)
        lines += _lines(f"detect {mode}", fb)
    xy = rng.uniform(0, 720, (500, 2))
    lines.append(f"undistort {_digest(camera.undistort_px(xy))}")
    return lines


def fingerprints() -> list[str]:
    """Every line the script prints, from the code on ``sys.path``."""
    from opticap.correspondence.match import match_take
    from opticap.labelling.label import label
    from opticap.model.markerset import builtin_markerset
    from opticap.synth.motion import random_smooth
    from opticap.synth.observe import ObservationModel, observe, real_motion_take
    from opticap.synth.rigs import ring_rig
    from opticap.tracking.track import track_take

    lines: list[str] = detection_lines()
    for n_cam, seed in ((2, 11), (4, 12), (8, 13)):
        rig, obs = real_motion_take(n_cam, 150, seed=seed)
        lines += _lines(f"cmu{n_cam} match", match_take(obs.blobs, rig))
        tracks = track_take(obs.blobs, rig, 100.0)
        lines += _lines(f"cmu{n_cam} track", tracks)
        if n_cam == 4:
            labelled, _ = label(tracks, builtin_markerset("cmu41"))
            lines += _lines(f"cmu{n_cam} label", labelled)
            lines.append(f"cmu{n_cam} label ids {_digest(list(labelled.marker_ids))}")
    for n_markers in (30, 200):
        rig = ring_rig(8, (1280, 720), focal_px=0.8 * 1280, seed=0)
        motion = random_smooth(n_markers, 60 / 100.0, 100.0, 3, extent_m=1.6)
        pts = np.asarray(motion.points_world)[:60]
        obs = observe(pts, rig, ObservationModel(occlusion=False, seed=3), fps=100.0)
        lines += _lines(f"random{n_markers} track", track_take(obs.blobs, rig, 100.0))
    if BTS.is_dir():
        from opticap.io.rigfile import load_rig
        from opticap.model.blobs import Blobs

        rig = load_rig(BTS / "calibration.toml")
        blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
        lines += _lines("bts track", track_take(blobs, rig, 250.0))
    return lines


if __name__ == "__main__":
    print("\n".join(fingerprints()))
