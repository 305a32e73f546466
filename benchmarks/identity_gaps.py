"""Long gaps: a marker hidden from every camera, and where it comes back (#25, item 6).

    .venv/bin/python benchmarks/identity_gaps.py                 # BTS and the CMU walk, 400 trials
    .venv/bin/python benchmarks/identity_gaps.py --trials 5      # 5 a cell (100 trials)
    .venv/bin/python benchmarks/identity_gaps.py --only cmu

Two takes: the shared BTS take (the vendor's 2D centroids and calibration, 7
cameras, 250 Hz; skipped without ``../shared``) and the packaged CMU walk seen
by 4 cameras through the observation model (100 Hz, 796 frames). Per trial, a
marker (or, separately, the marker and its nearest neighbour together) is
hidden from every camera for 5, 25, 50, 100 or 250 frames from a seeded random
frame: on BTS its 2D centroids within 1.5 px of the projection of the vendor's
sample are removed, so that the rest of the take stays real; in the walk the
observation model leaves its blobs out (:func:`~opticap.synth.observe.observe`'s
``hidden``). Trials need the marker known for 10 frames either side of the gap.
The take is tracked from 150 frames before the gap to 60 after it (default
settings); a trial counts only where a track held every hidden marker in the
5 frames before the gap (on BTS a few vendor markers are off ours by more than
15 mm), and the marker's return is judged on the first 10 frames after the
gap in which its truth is known, by the track within 15 mm of it in most of
them:

- **own**: the track that held it in the 5 frames before the gap;
- **new**: a track with no sample before the gap;
- **other**: a track that held another marker before the gap;
- **not found**: no track within 15 mm in most of those frames;
- **flagged**: of the returns not on their own track, those the tracker
  recorded as undecidable (``metadata["ambiguities"]``, a record at the return
  naming the track), or that started a new track (a fragment, not a swap).

One JSON line per take, gap and mode; then a table.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.io.rigfile import load_rig  # noqa: E402
from opticap.model.arrays import F8  # noqa: E402
from opticap.model.blobs import Blobs  # noqa: E402
from opticap.model.rig import Rig  # noqa: E402
from opticap.model.trajectories import Trajectories  # noqa: E402
from opticap.tracking.track import TrackSettings, track_take  # noqa: E402

BTS = ROOT.parent / "shared" / "data" / "bts-gait9-7cam-ir"
GAPS = (5, 25, 50, 100, 250)
SETTINGS = TrackSettings()  # --rejoin-s changes it
BEFORE, AFTER, JUDGE, HOLD, WITHIN_M = 150, 60, 10, 5, 0.015


@dataclass(frozen=True, eq=False)
class Take:
    """A take to hide markers in: its rig, rate, truth and how to make its blobs."""

    name: str
    rig: Rig
    fps: float
    truth: F8  # (F, M, 3), NaN where unknown
    names: tuple[str, ...]
    blobs_hiding: Any  # (hidden (F, M) bool, lo, hi) -> Blobs of frames lo..hi-1


def bts_take() -> Take:
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        raw = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = tuple(str(s) for s in npz["labels"])
    proj = {c.name: c.project_ideal(raw.reshape(-1, 3)).reshape(*raw.shape[:2], 2) for c in rig}
    frame, camera = blobs.frame, blobs.camera_of_rows
    xy = blobs.xy_ideal_px

    def blobs_hiding(hidden: np.ndarray, lo: int, hi: int) -> Blobs:
        keep = (frame >= lo) & (frame < hi)
        for f, m in zip(*np.nonzero(hidden[lo:hi]), strict=True):
            rows = np.flatnonzero(keep & (frame == lo + f))
            for cam in rig.names:
                p = proj[cam][lo + f, m]
                at = rows[camera[rows] == cam]
                if np.isfinite(p).all() and len(at):
                    keep[at[np.hypot(*(xy[at] - p).T) < 1.5]] = False
        return blobs.select(keep)

    return Take("BTS gait9, 7 cameras, 250 Hz", rig, 250.0, raw, labels, blobs_hiding)


def cmu_take() -> Take:
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 796, seed=1)
    truth = obs.truth.positions

    def blobs_hiding(hidden: np.ndarray, lo: int, hi: int) -> Blobs:
        _, seen = real_motion_take(4, 796, seed=1, hidden=hidden)
        b = seen.blobs
        return b.select((b.frame >= lo) & (b.frame < hi))

    return Take(
        "CMU walk, 4 cameras, 100 Hz", rig, 100.0, truth, obs.truth.marker_ids, blobs_hiding
    )


def holder(tracks: Trajectories, truth: np.ndarray, m: int, frames: np.ndarray) -> str | None:
    """The track within 15 mm of marker ``m`` in most of ``frames`` (take frames), or None."""
    rows = frames - tracks.first_frame
    rows = rows[(rows >= 0) & (rows < tracks.n_frames)]
    votes: Counter[str] = Counter()
    for r in rows:
        d = np.linalg.norm(tracks.positions[r] - truth[r + tracks.first_frame, m], axis=1)
        if np.nanmin(d, initial=np.inf) < WITHIN_M:
            votes[tracks.marker_ids[int(np.nanargmin(d))]] += 1
    if not votes:
        return None
    best, n = votes.most_common(1)[0]
    return best if n * 2 > len(rows) else None


def trial(take: Take, markers: list[int], start: int, gap: int) -> dict[str, Any]:
    """Hide ``markers`` for ``gap`` frames from ``start``; the return of each."""
    n_frames = take.truth.shape[0]
    hidden = np.zeros(take.truth.shape[:2], bool)
    hidden[start : start + gap, markers] = True
    lo, hi = max(0, start - BEFORE), min(n_frames, start + gap + AFTER)
    tracks = track_take(take.blobs_hiding(hidden, lo, hi), take.rig, take.fps, SETTINGS)
    ambiguities = tracks.metadata.get("ambiguities", [])
    out = []
    for m in markers:
        known = np.isfinite(take.truth[:, m]).all(axis=1)
        before = np.arange(start - HOLD, start)
        after = np.arange(start + gap, hi)
        after = after[known[after]][:JUDGE]
        own = holder(tracks, take.truth, m, before)
        back = holder(tracks, take.truth, m, after) if len(after) else None
        if own is None:
            kind = "untracked"  # no track held it before the gap: nothing to come back to
        elif back is None:
            kind = "not found"
        elif back == own:
            kind = "own"
        else:
            col = tracks.marker_ids.index(back)
            first = int(np.flatnonzero(np.isfinite(tracks.positions[:, col, 0]))[0])
            kind = "new" if first + tracks.first_frame >= start else "other"
        flagged = False
        if kind in ("new", "other"):
            at = int(after[0]) if len(after) else start + gap
            flagged = kind == "new" or any(
                abs(int(a["frame"]) - at) <= JUDGE
                and (a["new_track"] == back or back in a["candidates"])
                for a in ambiguities
            )
        out.append({"kind": kind, "flagged": flagged})
    return {"returns": out}


def nearest_neighbour(truth: np.ndarray, m: int) -> int:
    with np.errstate(invalid="ignore"):
        d = np.nanmedian(np.linalg.norm(truth - truth[:, m : m + 1], axis=-1), axis=0)
    d[m] = np.inf
    return int(np.nanargmin(d))


def run_take(take: Take, trials: int, seed: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    n_frames, n_markers = take.truth.shape[:2]
    known = np.isfinite(take.truth).all(axis=-1)
    rows = []
    for gap in GAPS:
        for mode in ("one", "two"):
            counts: Counter[str] = Counter()
            flagged = wrong = 0
            done = 0
            for _ in range(trials * 50):
                if done == trials:
                    break
                start = int(rng.integers(HOLD + 10, n_frames - gap - JUDGE - 10))
                m = int(rng.integers(n_markers))
                markers = [m] if mode == "one" else [m, nearest_neighbour(take.truth, m)]
                span = np.r_[start - 10 : start, start + gap : start + gap + 10]
                if not known[np.ix_(span, markers)].all():
                    continue
                returns = trial(take, markers, start, gap)["returns"]
                if any(r["kind"] == "untracked" for r in returns):
                    continue  # a marker no track held before the gap (the vendor's own is off)
                for r in returns:
                    counts[r["kind"]] += 1
                    if r["kind"] in ("new", "other"):
                        wrong += 1
                        flagged += r["flagged"]
                done += 1
            n = sum(counts.values())
            rows.append(
                {
                    "take": take.name, "gap_frames": gap, "hidden": mode, "trials": done,
                    "returns": n, "own": counts["own"], "new": counts["new"],
                    "other": counts["other"], "not_found": counts["not found"],
                    "own_share": round(counts["own"] / n, 3) if n else None,
                    "wrong_flagged": f"{flagged}/{wrong}",
                }
            )  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=20, help="trials per take, gap and mode")
    parser.add_argument("--only", choices=("bts", "cmu"), default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--rejoin-s", type=float, default=None, help="TrackSettings.rejoin_s (0: the tracker alone)"
    )
    args = parser.parse_args()
    if args.rejoin_s is not None:
        global SETTINGS
        SETTINGS = TrackSettings(rejoin_s=args.rejoin_s)
    rows = []
    if args.only in (None, "bts"):
        if (BTS / "detections.csv.gz").is_file():
            rows += run_take(bts_take(), args.trials, args.seed)
        else:
            print(f"identity_gaps: no BTS data in {BTS}; skipped", file=sys.stderr)
    if args.only in (None, "cmu"):
        rows += run_take(cmu_take(), args.trials, args.seed)
    keys = ("take", "gap_frames", "hidden", "returns", "own", "new", "other", "not_found",
            "wrong_flagged")  # fmt: skip
    print("\n| " + " | ".join(keys) + " |\n|" + "|".join(" --- " for _ in keys) + "|")
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in keys) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
