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

from opticap.evaluate import evaluate_trajectories  # noqa: E402
from opticap.io.rigfile import load_rig  # noqa: E402
from opticap.labelling.rigid import kabsch  # noqa: E402
from opticap.model.blobs import Blobs  # noqa: E402
from opticap.model.trajectories import Status, Trajectories  # noqa: E402
from opticap.tracking.track import track_take  # noqa: E402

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


#: The subject's markers by the body part they lie on: the Davis set's segments
#: (its thigh and shank sharing the knee markers), the trunk with the pelvis, and
#: the six unnamed foot markers (the vendor's ``Mk##``) on the foot of their side,
#: so that every part has four or more. Used only to say where a vendor marker
#: was in frames where the vendor has none (:func:`placed_by_body_part`).
BODY_PARTS = {
    "trunk": ("c7", "r should", "l should", "sacrum", "r asis", "l asis"),
    "head": ("r head front", "r head back", "l head front", "l head back"),
    "r thigh": ("r thigh", "r bar 1", "r knee 1", "r knee 2"),
    "l thigh": ("l thigh", "l bar 1", "l knee 1", "l knee 2"),
    "r shank": ("r knee 1", "r knee 2", "r bar 2", "r mall"),
    "l shank": ("l knee 1", "l knee 2", "l bar 2", "l mall"),
    "r foot": ("r mall", "r met", "Mk19", "Mk20", "Mk22"),
    "l foot": ("l mall", "l met", "Mk23", "Mk28", "Mk29"),
}

#: A short track lies on a vendor marker when it is within this distance of it
#: (the vendor's sample, or where the vendor has none, the marker placed by its
#: body part) in at least half the frames where the marker's place is known.
ON_MARKER_M = 0.015


def bts_reference() -> dict[str, object]:
    """The BTS take and the vendor's tracks, kept where two cameras support them."""
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        raw = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = [str(s) for s in npz["labels"]]
    support = vendor_support(blobs, rig, raw)
    pos = raw.copy()
    pos[support < 2] = np.nan
    truth = Trajectories.from_positions(pos, labels, 250.0)
    return {
        "rig": rig,
        "blobs": blobs,
        "raw": raw,
        "labels": labels,
        "support": support,
        "truth": truth,
    }


def bts() -> dict[str, object]:
    ref = bts_reference()
    t0 = time.perf_counter()
    track_take(ref["blobs"], ref["rig"], 250.0)
    first_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracks = track_take(ref["blobs"], ref["rig"], 250.0)
    seconds = time.perf_counter() - t0
    figures = bts_figures(tracks, ref)
    for e in figures["short_tracks"]:
        print(
            f"  short track {e['track']}: {e['samples']} samples, frames {e['frames']}, up to "
            f"{e['max_cameras']} cameras; within 15 mm of vendor marker {e['vendor']} in "
            f"{e['vendor_frames']} frames, and of it placed by its body part in "
            f"{e['placed_frames']} of {e['placed_known']}: "
            + ("a real marker" if e["on_marker"] else "not shown real")
        )
    figures.update(
        seconds=round(seconds, 2),
        frames_per_s=round(1686 / seconds, 1),
        first_seconds=round(first_seconds, 2),
    )
    return figures


def bts_figures(tracks: Trajectories, ref: dict[str, object]) -> dict[str, object]:
    """The issue's BTS figures for ``tracks`` against :func:`bts_reference`."""
    raw, labels, support, truth = ref["raw"], ref["labels"], ref["support"], ref["truth"]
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
    short = {e["track"] for e in extra}
    long_on = [i.truth_id for i in score.identities if i.found_id not in short]
    shown = [e for e in extra if e["on_marker"]]
    return {
        "take": "bts-gait9 (7 cameras, 250 Hz, 1686 frames)",
        "short_tracks": extra,
        "vendor_samples_supported": int(np.isfinite(truth.positions[:, :, 0]).sum()),
        "found_within_15mm": round(score.completeness, 5),
        "tracks": tracks.n_markers,
        "vendor_tracks": len(labels),
        "tracks_shown_real": len(shown),
        # long tracks beyond one a vendor marker, and short ones on no vendor marker
        "tracks_not_shown": len(long_on) - len(set(long_on) - {None}) + len(extra) - len(shown),
        "swaps_vs_vendor": score.n_swaps,
        "swaps_verified": len(verified),
        "fragments": score.n_fragments,
        "false_samples": round(score.false_rate, 5),
        "ambiguities": len(tracks.metadata["ambiguities"]),
        "median_residual_px": round(float(np.nanmedian(tracks.residual_px)), 4),
    }


def placed_by_body_part(
    raw: np.ndarray, labels: list[str], m: int, frames: np.ndarray
) -> np.ndarray:
    """(len(frames), 3) where vendor marker ``m`` was in ``frames``; NaN where unknown.

    The vendor's sample where it has one. Elsewhere the marker is carried by a
    body part it lies on (:data:`BODY_PARTS`): the part's other markers present
    in the frame (three or more) are fitted (:func:`opticap.labelling.rigid.kabsch`) onto
    the same markers in the nearest frame where the vendor has all of them and
    ``m``, and that frame's ``m`` is moved with them; of the parts that can,
    the one whose markers fit best.
    """
    out = raw[frames, m].copy()
    parts = [
        [labels.index(o) for o in part if o != labels[m]]
        for part in BODY_PARTS.values()
        if labels[m] in part
    ]
    have_m = np.isfinite(raw[:, m, 0])
    for i, f in enumerate(frames):
        if have_m[f]:
            continue
        best = np.inf
        for mates in parts:
            refs = [r for r in mates if np.isfinite(raw[f, r, 0])]
            if len(refs) < 3:
                continue
            near = np.flatnonzero(have_m & np.isfinite(raw[:, refs, 0]).all(axis=1))
            if not len(near):
                continue
            g = near[np.argmin(np.abs(near - f))]
            shape = raw[g, refs] - raw[g, m]  # the marker at the shape's origin
            rot, t, _ = kabsch(shape, raw[f, refs])
            misfit = float(
                np.sqrt(np.mean(np.sum((shape @ rot.T + t - raw[f, refs]) ** 2, axis=1)))
            )
            if misfit < best:
                best, out[i] = misfit, t
    return out


def short_tracks(tracks: Trajectories, raw: np.ndarray, labels: list[str]) -> list[dict]:  # type: ignore[type-arg]
    """Tracks of fewer than 400 measured samples, each beside the vendor marker
    it lies on most: within 15 mm of the vendor's sample (``vendor_frames``) or,
    where the vendor has none, of the marker placed by its body part
    (:func:`placed_by_body_part`; ``placed_frames`` of ``placed_known``).

    ``on_marker`` (shown real): the vendor's own reconstruction, another
    system's, put a marker there in 10 frames or more; or the marker placed by
    its body part lies there in 10 frames or more and in at least half the
    frames where it is placed. A ghost (blobs of different markers paired) lies
    away from every marker. Either way the track is a piece of a real marker
    where the vendor's own track is missing, shorter or on another marker."""
    out = []
    measured = tracks.status == Status.MEASURED
    for j in range(tracks.n_markers):
        f = np.flatnonzero(measured[:, j])
        if not len(f) or len(f) >= 400:
            continue
        p = tracks.positions[f, j]
        places = np.stack([placed_by_body_part(raw, labels, k, f) for k in range(len(labels))], 1)
        d = np.linalg.norm(places - p[:, None, :], axis=2)
        by_vendor = np.isfinite(raw[f, :, 0])
        near = np.nan_to_num(d, nan=np.inf) < ON_MARKER_M
        on_vendor = (near & by_vendor).sum(axis=0)
        on_placed = (near & ~by_vendor).sum(axis=0)
        placed_known = (np.isfinite(d) & ~by_vendor).sum(axis=0)
        k = int(np.argmax(on_vendor + on_placed))
        with np.errstate(all="ignore"):
            median = float(np.nanmedian(d[:, k])) if np.isfinite(d[:, k]).any() else np.inf
        real = on_vendor[k] >= 10 or (on_placed[k] >= 10 and on_placed[k] >= 0.5 * placed_known[k])
        out.append(
            {
                "track": tracks.marker_ids[j],
                "samples": len(f),
                "frames": f"{f.min()}-{f.max()}",
                "max_cameras": int(tracks.n_cameras[:, j].max()),
                "vendor": labels[k],
                "median_mm": round(median * 1000, 1),
                "vendor_frames": int(on_vendor[k]),
                "placed_frames": int(on_placed[k]),
                "placed_known": int(placed_known[k]),
                "on_marker": bool(real),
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
