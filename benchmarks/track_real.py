"""Tracking (blobs in, trajectories out) on the real BTS take and on synthetic real motion.

    .venv/bin/python benchmarks/track_real.py             # BTS, then 4 and 8 synthetic cameras
    .venv/bin/python benchmarks/track_real.py --only bts

BTS: the vendor's 2D centroids and calibration, tracked by opticap, scored against
the vendor's 30 labelled tracks. The vendor's own tracks are not clean: some jump
between markers (for example its "c7" and "r head back" trade places at frame
1366 while no blob lies where it puts them). So a vendor sample counts only where
two or more cameras have a blob within 1.5 px of its projection, and each of our
swaps is also reported as *verified* when both vendor tracks involved are present,
supported and move under 20 mm a frame for 5 frames either side.

Synthetic: the CMU walk (41 markers) seen by 4 and 8 cameras through the
documented observation model (:mod:`opticap.synth.observe`), 100 Hz, 796 frames.
Times: seconds for the whole take on one core, and frames a second; for BTS
the take is tracked twice in the process, and the figures are the second run's
(``first_seconds``: the first, which also loads the loop's compiled functions
from numba's cache, about 0.3 s once a process).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.blobs import Blobs  # noqa: E402
from opticap.evaluate import evaluate_trajectories  # noqa: E402
from opticap.rig import load_rig  # noqa: E402
from opticap.track import track_take  # noqa: E402
from opticap.trajectories import Status, Trajectories  # noqa: E402

BTS = ROOT.parent / "shared" / "data" / "bts-gait9-7cam-ir"


def vendor_support(blobs: Blobs, rig, pos: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    """(F, M) cameras with a blob within 1.5 px of each vendor sample's projection."""
    F, M, _ = pos.shape
    support = np.zeros((F, M), dtype=int)
    for cam in rig.cameras:
        proj = cam.project_ideal(pos.reshape(-1, 3)).reshape(F, M, 2)
        for f in range(F):
            q = blobs.xy_ideal_px[blobs.rows_for(f, cam.name)]
            ok = np.isfinite(proj[f, :, 0])
            if len(q) and ok.any():
                d, _ = cKDTree(q).query(proj[f, ok])
                support[f, np.flatnonzero(ok)[d < 1.5]] += 1
    return support


def bts() -> dict[str, object]:
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        raw = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = [str(s) for s in npz["labels"]]
    support = vendor_support(blobs, rig, raw)
    pos = raw.copy()
    pos[support < 2] = np.nan
    truth = Trajectories.from_positions(pos, labels, 250.0)
    t0 = time.perf_counter()
    track_take(blobs, rig, 250.0)
    first_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracks = track_take(blobs, rig, 250.0)
    seconds = time.perf_counter() - t0
    score = evaluate_trajectories(tracks, truth)
    print(score.summary())

    def intact(m: int, f: int, w: int = 5) -> bool:
        seg = raw[max(f - w, 0) : f + w + 1, m]
        if np.isnan(seg).any() or (support[max(f - w, 0) : f + w + 1, m] < 2).any():
            return False
        return bool(np.linalg.norm(np.diff(seg, axis=0), axis=1).max() < 0.02)

    verified = [
        e
        for e in score.swap_events
        if intact(labels.index(e.from_truth), e.frame) and intact(labels.index(e.to_truth), e.frame)
    ]
    extra = short_tracks(tracks, raw, labels)
    for e in extra:
        print(
            f"  short track {e['track']}: {e['samples']} samples, frames {e['frames']}, up to "
            f"{e['max_cameras']} cameras; nearest vendor marker {e['vendor']}, within 15 mm "
            f"of it in {e['within_15mm']} frames (the vendor has it in {e['vendor_frames']})"
        )
    return {
        "take": "bts-gait9 (7 cameras, 250 Hz, 1686 frames)",
        "short_tracks": extra,
        "vendor_samples_supported": int(np.isfinite(pos[:, :, 0]).sum()),
        "found_within_15mm": round(score.completeness, 5),
        "tracks": tracks.n_markers,
        "vendor_tracks": len(labels),
        "swaps_vs_vendor": score.n_swaps,
        "swaps_verified": len(verified),
        "fragments": score.n_fragments,
        "false_samples": round(score.false_rate, 5),
        "ambiguities": len(tracks.metadata["ambiguities"]),
        "median_residual_px": round(float(np.nanmedian(tracks.residual_px)), 4),
        "seconds": round(seconds, 2),
        "frames_per_s": round(1686 / seconds, 1),
        "first_seconds": round(first_seconds, 2),
    }


def short_tracks(tracks: Trajectories, raw: np.ndarray, labels: list[str]) -> list[dict]:  # type: ignore[type-arg]
    """Tracks of fewer than 400 measured samples, each beside the vendor marker
    nearest it (median over its samples) and how often it lies within 15 mm of it:
    a piece of a real marker where the vendor's own track is missing or shorter."""
    out = []
    measured = tracks.status == Status.MEASURED
    for j in range(tracks.n_markers):
        f = np.flatnonzero(measured[:, j])
        if not len(f) or len(f) >= 400:
            continue
        d = np.linalg.norm(raw[f] - tracks.positions[f, j][:, None, :], axis=2) * 1000
        with np.errstate(all="ignore"):
            median = np.array(
                [np.nanmedian(col) if np.isfinite(col).any() else np.inf for col in d.T]
            )
        k = int(np.argmin(median))
        out.append(
            {
                "track": tracks.marker_ids[j],
                "samples": len(f),
                "frames": f"{f.min()}-{f.max()}",
                "max_cameras": int(tracks.n_cameras[:, j].max()),
                "vendor": labels[k],
                "within_15mm": int(np.sum(d[:, k] < 15)),
                "vendor_frames": int(np.isfinite(raw[f, k, 0]).sum()),
            }
        )
    return out


def synthetic(n_cameras: int) -> dict[str, object]:
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(n_cameras, 796, seed=1)
    t0 = time.perf_counter()
    tracks = track_take(obs.blobs, rig, 100.0)
    seconds = time.perf_counter() - t0
    score = evaluate_trajectories(tracks, obs.truth, expected=obs.n_views >= 2)
    print(score.summary())
    return {
        "take": f"CMU walk, {n_cameras} cameras, 100 Hz, 796 frames (observation model)",
        "found_within_15mm": round(score.completeness, 5),
        "tracks": tracks.n_markers,
        "true_markers": obs.truth.n_markers,
        "swaps": score.n_swaps,
        "fragments": score.n_fragments,
        "false_samples": round(score.false_rate, 5),
        "ambiguities": len(tracks.metadata["ambiguities"]),
        "error_aligned_rms_mm": round(score.error_aligned.rms_mm, 3),
        "seconds": round(seconds, 1),
        "frames_per_s": round(796 / seconds, 1),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", choices=("bts", "synthetic"), default=None)
    args = parser.parse_args()
    results = []
    if args.only in (None, "bts"):
        if (BTS / "detections.csv.gz").is_file():
            results.append(bts())
        else:
            print(f"track_real: no BTS data in {BTS}; skipped", file=sys.stderr)
    if args.only in (None, "synthetic"):
        results += [synthetic(4), synthetic(8)]
    for r in results:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
