"""Correspondence and triangulation from geometry alone on the real BTS take, and its cost.

    .venv/bin/python benchmarks/match_real.py             # all 1686 frames
    .venv/bin/python benchmarks/match_real.py --step 4    # every 4th frame

The BTS SMART take (``../shared/data/bts-gait9-7cam-ir``): the vendor's own 2D
centroids of seven IR cameras, its calibration and its labelled 3D. Every frame
is matched alone (no tracking) and scored against the vendor's 30 tracks:

* found: the vendor's marker-frames with one of our points within 15 mm;
* ghosts: our points within 15 mm of no vendor marker, over all frames and over
  the frames where the vendor reconstructed all 30 of its markers (elsewhere the
  vendor misses markers that are there: the performer entering and leaving);
  and split into *persistent* ones (a chain of such points at least 5 frames
  long, moving under 20 mm a frame: real markers the vendor lacks, or a static
  reflection seen by two cameras) and *transient* ones (the rest: coincidences
  of rays, the ghosts proper); also with chains that may pass over one frame
  without a point (a marker the vendor lacks, seen by two cameras, flickers);
* residual: median reprojection residual against the vendor's 0.131 px;
* time: milliseconds per frame, median of the per-frame times, one core.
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

from opticap.correspondence.match import Matcher, MatchSettings  # noqa: E402
from opticap.evaluate import evaluate_points, match_frame  # noqa: E402
from opticap.io.rigfile import load_rig  # noqa: E402
from opticap.model.blobs import Blobs  # noqa: E402
from opticap.model.points import Points  # noqa: E402
from opticap.model.trajectories import Trajectories  # noqa: E402

BTS = ROOT.parent / "shared" / "data" / "bts-gait9-7cam-ir"
VENDOR_RESIDUAL_PX = 0.131
MIN_CHAIN = 5
STEP_MM = 20.0


def persistent(frames: np.ndarray, xyz: np.ndarray, step: int, skip: int = 0) -> np.ndarray:
    """Which unmatched points belong to a chain of >= MIN_CHAIN points (each step < STEP_MM
    a frame); with ``skip``, a chain may pass over up to that many frames without a point."""
    order = np.argsort(frames, kind="stable")
    frames, xyz = frames[order], xyz[order]
    n = len(frames)
    nxt = np.full(n, -1)
    uniq = np.unique(frames)
    for f in uniq:
        a = np.flatnonzero(frames == f)
        for gap in range(1, skip + 2):
            b = np.flatnonzero(frames == f + gap * step)
            a = a[nxt[a] < 0]
            if len(b) and len(a):
                limit = STEP_MM / 1000 * step * gap
                d, j = cKDTree(xyz[b]).query(xyz[a], distance_upper_bound=limit)
                ok = np.isfinite(d)
                nxt[a[ok]] = b[j[ok]]
    prv = np.full(n, -1)
    prv[nxt[nxt >= 0]] = np.flatnonzero(nxt >= 0)
    length = np.zeros(n, dtype=int)
    for i in range(n):  # chain lengths, walked from each chain's start
        if prv[i] < 0:
            chain = [i]
            while nxt[chain[-1]] >= 0 and len(chain) < n:
                chain.append(nxt[chain[-1]])
            length[chain] = len(chain)
    out = np.zeros(n, dtype=bool)
    out[order] = length >= MIN_CHAIN
    return out


def parse_settings(text: str) -> dict[str, object]:
    """``"pair_px=0.3,ambiguous=skip"`` to keyword arguments (numbers where they parse)."""
    out: dict[str, object] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, value = item.partition("=")
        try:
            out[key.strip()] = float(value) if "." in value else int(value)
        except ValueError:
            out[key.strip()] = value.strip()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--step", type=int, default=1, help="match every STEP-th frame")
    parser.add_argument("--detail", action="store_true", help="describe the transient ghosts")
    parser.add_argument("--settings", default="", help="MatchSettings keywords, e.g. pair_px=0.3")
    args = parser.parse_args()
    if not (BTS / "detections.csv.gz").is_file():
        print(f"match_real: no BTS data in {BTS}", file=sys.stderr)
        return 2
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        pos = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = [str(s) for s in npz["labels"]]
    truth = Trajectories.from_positions(pos, labels, 250.0)
    frames = np.arange(0, pos.shape[0], args.step)
    settings = MatchSettings(**parse_settings(args.settings))
    matcher = Matcher(rig, settings)
    all_rows = np.arange(len(blobs))
    tables, times = [], []
    for f in frames:
        rows = all_rows[blobs.frame_rows(int(f))]
        t0 = time.perf_counter()
        m = matcher.match_frame(blobs, rows, frame=int(f))
        times.append(time.perf_counter() - t0)
        tables.append(m.to_points())
    points = Points.concat(tables, camera_names=rig.names)
    expected = np.zeros(pos.shape[:2], dtype=bool)
    expected[frames] = ~np.isnan(pos[frames, :, 0])
    score = evaluate_points(points, truth, expected=expected)

    ghost = np.zeros(len(points), dtype=bool)
    for f in frames:
        r = points.frame_rows(int(f))
        i, _, _ = match_frame(points.points_world[r], pos[f], 15.0)
        g = np.ones(r.stop - r.start, dtype=bool)
        g[i] = False
        ghost[r] = g
    n_vendor = (~np.isnan(pos[:, :, 0])).sum(axis=1)
    full = n_vendor[points.frame] == pos.shape[1]
    keep = persistent(points.frame[ghost], points.points_world[ghost], args.step)
    keep_skip = persistent(points.frame[ghost], points.points_world[ghost], args.step, skip=1)
    out = {
        "frames": len(frames),
        "found_within_15mm": round(score.completeness, 5),
        "points": len(points),
        "ghosts_all_frames": round(float(ghost.mean()), 5),
        "ghosts_full_vendor_frames": round(float(ghost[full].mean()), 5),
        "full_vendor_frames": int(np.isin(frames, np.flatnonzero(n_vendor == pos.shape[1])).sum()),
        "ghosts_persistent": int(keep.sum()),
        "ghosts_transient": int((~keep).sum()),
        "ghosts_transient_share": round(float((~keep).sum() / len(points)), 5),
        "ghosts_transient_share_skip1": round(float((~keep_skip).sum() / len(points)), 5),
        "median_residual_px": round(float(np.median(points.residual_px)), 4),
        "vendor_median_residual_px": VENDOR_RESIDUAL_PX,
        "median_error_mm": round(score.error_world.median_mm, 3),
        "ms_per_frame_median": round(1000 * float(np.median(times)), 2),
        "ms_per_frame_p90": round(1000 * float(np.percentile(times, 90)), 2),
    }
    print(score.summary())
    print(json.dumps(out))
    if args.detail:
        tr = np.flatnonzero(ghost)[~keep]
        near = pos[points.frame[tr]] - points.points_world[tr][:, None, :]
        dmin = np.nanmin(np.linalg.norm(near, axis=2), axis=1) * 1000
        print("transient by n_cameras", np.bincount(points.n_cameras[tr], minlength=8))
        print(f"transient: nearest vendor marker median {np.median(dmin):.0f} mm")
        print("transient in full vendor frames", int(full[tr].sum()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
