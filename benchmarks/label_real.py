"""Labelling (tracks in, named markers out) on the real BTS take and on synthetic CMU takes.

    .venv/bin/python benchmarks/label_real.py              # everything (several minutes)
    .venv/bin/python benchmarks/label_real.py --quick      # fewer frames, one timing run
    .venv/bin/python benchmarks/label_real.py --only bts

BTS: the vendor's 2D centroids and calibration, tracked by opticap
(:func:`~opticap.tracking.track.track_take`, 250 Hz), then named by
:func:`~opticap.labelling.label.label` with the Davis marker set, the lab's y up given
(and again with the up axis left to the fit). The vendor's 3D is not used by the
labelling, only to score it: :func:`~opticap.evaluate.evaluate_labels` against
the vendor's 24 named tracks (its 6 unnamed ``Mk##`` dropped), once as they are
and once keeping only the vendor samples that two or more cameras support (a
blob within 1.5 px of the projection, as ``benchmarks/track_real.py`` does),
and once more leaving out, of those, the vendor's samples where its own labels
break its own segments' distances (:func:`~opticap.evaluate.label_breaks`: the
vendor's names trading places; read off the vendor's 3D alone).

Synthetic: the CMU walk (41 markers, or the seed's 10) through the observation
model and the tracker, as ``tests/test_label.py`` builds them: 4 and 8 cameras,
4 cameras with a whole arm hidden 50, 100 and 250 frames, the seed's 10 markers
on 2 cameras. For the arm events, the share of the arm's samples seen by two or
more cameras in the 30 frames after its return that carry the right name.

Labelling seconds are the median of 3 runs of ``label()`` alone (1 with
``--quick``), on this machine's cores as they are.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from track_real import vendor_support  # noqa: E402

from opticap.evaluate import LabelScore, evaluate_labels, label_breaks  # noqa: E402
from opticap.io.rigfile import load_rig  # noqa: E402
from opticap.labelling.label import LabelSettings, label  # noqa: E402
from opticap.model.blobs import Blobs  # noqa: E402
from opticap.model.markerset import SEED10_FROM_CMU41, MarkerSet, builtin_markerset  # noqa: E402
from opticap.model.trajectories import Status, Trajectories  # noqa: E402
from opticap.synth.motion import cmu_excerpt  # noqa: E402
from opticap.synth.observe import real_motion_take  # noqa: E402
from opticap.tracking.track import track_take  # noqa: E402

BTS = ROOT.parent / "shared" / "data" / "bts-gait9-7cam-ir"
Y_UP = LabelSettings(up=(0.0, 1.0, 0.0))
Z_UP = LabelSettings(up=(0.0, 0.0, 1.0))
ARM = ("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN")
EVENTS = (("L", 100, 50), ("R", 220, 100), ("L", 420, 250))
HOWS = ("initial fit", "segment shape", "neighbours")


def timed_label(
    tracks: Trajectories, markerset: MarkerSet, settings: LabelSettings, repeats: int
) -> tuple[Trajectories, float]:
    """The result of ``label`` and the median of ``repeats`` wall times."""
    seconds = []
    out = tracks
    for _ in range(repeats):
        t0 = time.perf_counter()
        out, _ = label(tracks, markerset, settings)
        seconds.append(time.perf_counter() - t0)
    return out, statistics.median(seconds)


def pieces_by_how(out: Trajectories) -> dict[str, int]:
    """Named pieces counted by how they were named."""
    counts = Counter(p["how"] for p in out.metadata["labelling"]["pieces"] if p["name"])
    return {h: counts.get(h, 0) for h in HOWS}


def pct(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.2f} %"


def wrong_text(score: LabelScore) -> str:
    w = score.wrong_by_marker
    return ", ".join(f"{k} {v}" for k, v in sorted(w.items(), key=lambda kv: -kv[1])) or "-"


# --------------------------------------------------------------------------- BTS


def misplaced(out: Trajectories, vendor: np.ndarray, labels: list[str], gate: float = 0.015) -> str:
    """Per name: the vendor tracks (unnamed ``Mk##`` included) its measured samples sit on instead.

    ``vendor`` is (F, 30, 3); a sample sits on the nearest vendor point within ``gate`` metres.
    """
    parts = []
    for c, name in enumerate(out.marker_ids):
        if not out.labelled[c]:
            continue
        p = np.where((out.status[:, c] == Status.MEASURED)[:, None], out.positions[:, c], np.nan)
        d = np.linalg.norm(p[:, None, :] - vendor, axis=-1)
        d = np.where(np.isfinite(d), d, np.inf)
        near = d.min(axis=1) < gate
        other = Counter(labels[i] for i in d.argmin(axis=1)[near] if labels[i] != name)
        if other:
            rows = np.flatnonzero(near & (np.array(labels)[d.argmin(axis=1)] != name))
            top = ", ".join(f"{k} {v}" for k, v in other.most_common(2))
            parts.append(f"{name}: {top} (frames {rows[0]}-{rows[-1]})")
    return "; ".join(parts)


def bts(repeats: int, n_frames: int | None, auto_up: bool) -> None:
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        raw = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = [str(s) for s in npz["labels"]]
    if n_frames is not None:
        blobs = blobs.for_frames(0, n_frames)
        raw = raw[:n_frames]
    every = raw
    keep = [j for j, m in enumerate(labels) if not m.startswith("Mk")]
    raw = raw[:, keep]
    names = [labels[j] for j in keep]
    support = vendor_support(blobs, rig, raw)
    supported = raw.copy()
    supported[support < 2] = np.nan
    consistent = supported.copy()
    davis = builtin_markerset("davis")
    consistent[label_breaks(Trajectories.from_positions(raw, names, 250.0), davis)] = np.nan
    vendor = {
        "raw": Trajectories.from_positions(raw, names, 250.0),
        "supported >= 2": Trajectories.from_positions(supported, names, 250.0),
        "supported, outside the vendor's label trades": Trajectories.from_positions(
            consistent, names, 250.0
        ),
    }
    t0 = time.perf_counter()
    tracks = track_take(blobs, rig, 250.0)
    track_s = time.perf_counter() - t0
    out, label_s = timed_label(tracks, davis, Y_UP, repeats)
    rec = out.metadata["labelling"]
    n = raw.shape[0]
    print(
        f"\n### BTS gait9, 7 cameras, 250 Hz, {n} frames, Davis marker set ({len(names)} names)\n"
    )
    print(
        f"{tracks.n_markers} tracks in {track_s:.1f} s tracking; labelling {label_s:.2f} s "
        f"(median of {repeats}; {1000 * label_s / n:.2f} s per 1000 frames); "
        f"initial fit named {rec['initial_fit']['named']} tracks, "
        f"RMS {rec['initial_fit']['rms_mm']:.1f} mm; model pairs {rec['model']['pairs']}; "
        f"{len(rec['unlabelled'])} tracks unlabelled; {len(rec['splits'])} splits; "
        f"named pieces {pieces_by_how(out)}.\n"
    )
    print(
        "| vendor samples | agreement | both | wrong | unmatched | unlabelled on a marker "
        "| wrong by marker |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    figures: dict[str, object] = {
        "take": "bts",
        "frames": n,
        "tracks": tracks.n_markers,
        "track_s": round(track_s, 2),
        "label_s": round(label_s, 2),
        "label_s_per_1000_frames": round(1000 * label_s / n, 2),
        "unlabelled_tracks": len(rec["unlabelled"]),
    }
    for what, truth in vendor.items():
        s = evaluate_labels(out, truth)
        tag = {"raw": "raw", "supported >= 2": "supported"}.get(what, "consistent")
        figures[f"agreement_{tag}"] = round(s.agreement, 5)
        figures[f"wrong_{tag}"] = s.n_wrong
        print(
            f"| {what} | {pct(s.agreement)} | {s.n_both} | {s.n_wrong} | {s.n_unmatched} | "
            f"{s.n_unlabelled} | {wrong_text(s)} |"
        )
    conf = rec["confidence"]
    low = {k: round(v, 3) for k, v in conf.items() if v is None or v < 0.99}
    print(f"\nconfidence below 0.99: {low or '-'}")
    unnamed = [m for m in davis.markers if conf.get(m) is None]
    print(f"names never given: {unnamed or '-'}")
    print(f"splits: {rec['splits'] or '-'}")
    loose = [f"{u['track']} ({u['samples']}: {u['reason']})" for u in rec["unlabelled"]]
    print(f"unlabelled: {'; '.join(loose) or '-'}")
    print(f"named samples on another vendor track (all 30): {misplaced(out, every, labels) or '-'}")
    if auto_up:
        auto, auto_s = timed_label(tracks, davis, LabelSettings(up=None), 1)
        s = evaluate_labels(auto, vendor["supported >= 2"])
        same = all(
            np.array_equal(
                np.isfinite(auto.positions[:, j, 0]), np.isfinite(out.positions[:, j, 0])
            )
            and np.allclose(auto.positions[:, j], out.positions[:, j], equal_nan=True)
            for j in range(len(davis.markers))
        )
        print(
            f"\nup=None (auto): agreement {pct(s.agreement)} (supported), wrong {s.n_wrong}, "
            f"{len(auto.metadata['labelling']['unlabelled'])} unlabelled, "
            f"same named columns as up=y: {same}, {auto_s:.2f} s"
        )
    print(json.dumps(figures))


# --------------------------------------------------------------------------- synthetic


def arm_hidden(n_frames: int) -> np.ndarray:
    names = cmu_excerpt().names
    hidden = np.zeros((n_frames, len(names)), dtype=bool)
    for side, start, n in EVENTS:
        for m in ARM:
            hidden[start : start + n, names.index(side + m)] = True
    return hidden


def returns(out: Trajectories, n_views: np.ndarray) -> list[tuple[str, float, str]]:
    """Per arm event: share of seen samples named right in the 30 frames after return."""
    names = cmu_excerpt().names
    rows = []
    for side, start, n in EVENTS:
        back = start + n
        hits = seen_total = 0
        worst = (1.0, "")
        for m in ARM:
            j = out.marker_ids.index(side + m)
            seen = n_views[back : back + 30, names.index(side + m)] >= 2
            named = out.status[back : back + 30, j] == Status.MEASURED
            hits += int(named[seen].sum())
            seen_total += int(seen.sum())
            if seen.any() and named[seen].mean() < worst[0]:
                worst = (float(named[seen].mean()), side + m)
        share = hits / seen_total if seen_total else float("nan")
        rows.append(
            (
                f"{side} arm hidden {n} frames from {start}",
                share,
                f"{worst[1]} {pct(worst[0])}" if worst[1] else "-",
            )
        )
    return rows


def synthetic(repeats: int, quick: bool) -> None:
    cmu41 = builtin_markerset("cmu41")
    seed10 = builtin_markerset("seed10")
    full = 400 if quick else 796
    cases: list[tuple[str, Callable[[], Any], MarkerSet, bool]] = [
        ("CMU walk, 4 cameras", lambda: real_motion_take(4, full, seed=1), cmu41, False),
        ("CMU walk, 8 cameras", lambda: real_motion_take(8, full, seed=2), cmu41, False),
        (
            "CMU walk, 4 cameras, arm hidden 50/100/250",
            lambda: real_motion_take(4, 796, seed=1, hidden=arm_hidden(796)),
            cmu41,
            True,
        ),
        (
            "seed's 10 markers, 2 cameras",
            lambda: real_motion_take(2, 400, seed=3, markers=SEED10_FROM_CMU41),
            seed10,
            False,
        ),
    ]
    if quick:
        cases = [cases[0], cases[2], cases[3]]
    table = []
    figures: list[dict[str, object]] = []
    event_rows: list[tuple[str, float, str]] = []
    for title, make, markerset, events in cases:
        rig, obs = make()
        t0 = time.perf_counter()
        tracks = track_take(obs.blobs, rig, 100.0)
        track_s = time.perf_counter() - t0
        out, label_s = timed_label(tracks, markerset, Z_UP, repeats)
        s = evaluate_labels(out, obs.truth)
        rec = out.metadata["labelling"]
        how = pieces_by_how(out)
        n = tracks.n_frames
        table.append(
            f"| {title}, {n} frames | {tracks.n_markers} | {pct(s.agreement)} | {s.n_wrong} | "
            f"{pct(s.n_unlabelled / s.n_named if s.n_named else float('nan'))} | "
            f"{len(rec['unlabelled'])} | {len(rec['splits'])} | "
            f"{how['initial fit']} / {how['segment shape']} / {how['neighbours']} | "
            f"{label_s:.2f} s ({1000 * label_s / n:.2f} s per 1000 frames) | {track_s:.1f} s |"
        )
        figures.append(
            {
                "take": title,
                "frames": n,
                "tracks": tracks.n_markers,
                "agreement": round(s.agreement, 5),
                "wrong": s.n_wrong,
                "label_s": round(label_s, 2),
                "label_s_per_1000_frames": round(1000 * label_s / n, 2),
                "track_s": round(track_s, 2),
            }
        )
        if events:
            event_rows = returns(out, obs.n_views)
        print(f"{title}: {s}", file=sys.stderr)
    print("\n### Synthetic CMU takes through the tracker (100 Hz, observation model)\n")
    print(
        "| take | tracks | agreement | wrong | unlabelled share | unlabelled tracks | splits | "
        "pieces named by initial fit / segment shape / neighbours | labelling | tracking |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(table))
    if event_rows:
        print(
            "\n| arm event (4 cameras) | named right within 30 frames of return "
            "| worst marker (if under 100 %) |"
        )
        print("| --- | --- | --- |")
        for what, share, worst in event_rows:
            print(f"| {what} | {pct(share)} | {worst} |")
    for row in figures:
        print(json.dumps(row))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", choices=("bts", "synthetic"), default=None)
    parser.add_argument(
        "--quick", action="store_true", help="BTS's first 800 frames, fewer takes, one timing run"
    )
    args = parser.parse_args()
    repeats = 1 if args.quick else 3
    if args.only in (None, "bts"):
        if (BTS / "detections.csv.gz").is_file():
            bts(repeats, 800 if args.quick else None, auto_up=not args.quick)
        else:
            print(f"label_real: no BTS data in {BTS}; skipped", file=sys.stderr)
    if args.only in (None, "synthetic"):
        synthetic(repeats, args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
