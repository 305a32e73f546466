"""Benchmark: rigid-body fill against spline fills on 50-frame gaps of the CMU walk.

Run: ``.venv/bin/python benchmarks/rigid_fill.py [--gap 50] [--noise-mm 0.3] [--rigidified]``.

The packaged CMU excerpt (subject 1, trial 1), placed in the volume and
resampled to 100 Hz, is the truth (as recorded, non-rigid skin markers; with
``--rigidified`` the :func:`~opticap.synth.motion.rigidify` version). Noise of
``--noise-mm`` (3D RMS) is added, and gaps of ``--gap`` frames are cut in every
marker of the segments of 3 or more markers, one marker of a segment at a time,
at two places each. Each gap is then filled by :func:`opticap.labelling.rigid.fill_rigid`
(``min_markers=2``), and by :func:`opticap.tracking.gapfill.fill_gaps` with the cubic
spline and with Woltring's GCV spline. Prints a markdown table of the error
(mm) per segment and overall, over the samples the rigid fill filled (its
coverage is the share of hidden samples it filled), and the spline errors over
all hidden samples.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from opticap.labelling.rigid import fill_rigid
from opticap.model.trajectories import Status, Trajectories
from opticap.synth.motion import CMU_SEGMENTS, MotionSampler, cmu_excerpt, place_in_volume, rigidify
from opticap.tracking.gapfill import GapFillSettings, fill_gaps

FPS = 100.0


def stats(e: np.ndarray) -> str:
    if e.size == 0:
        return "- | - | -"
    return f"{np.median(e):.1f} | {np.sqrt(np.mean(e**2)):.1f} | {e.max():.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gap", type=int, default=50)
    parser.add_argument("--noise-mm", type=float, default=0.3)
    parser.add_argument("--rigidified", action="store_true")
    parser.add_argument("--max-residual-mm", type=float, default=5.0)
    args = parser.parse_args()
    motion = place_in_volume(cmu_excerpt())
    if args.rigidified:
        motion, _ = rigidify(motion, fill_missing=True)
    times = np.arange(int(motion.duration_s * FPS) + 1) / FPS
    truth = MotionSampler(motion).at(times)
    names = motion.names
    segments = {k: v for k, v in CMU_SEGMENTS.items() if len(v) >= 3}
    hide = np.zeros(truth.shape[:2], dtype=bool)
    for markers in segments.values():
        for j, name in enumerate(markers):
            for i, start in enumerate((40, 420)):
                a = start + 75 * j + 7 * i
                if a + args.gap < len(times) - 5:
                    hide[a : a + args.gap, names.index(name)] = True
    hide &= np.isfinite(truth[..., 0])
    rng = np.random.default_rng(7)
    noisy = truth + rng.normal(scale=args.noise_mm * 1e-3 / np.sqrt(3.0), size=truth.shape)
    noisy[hide] = np.nan
    traj = Trajectories.from_positions(noisy, names, FPS, labelled=True)
    start = time.perf_counter()
    rigid = fill_rigid(
        traj,
        segments,
        max_gap_frames=args.gap,
        min_markers=2,
        max_residual_m=args.max_residual_mm * 1e-3,
    )
    seconds = time.perf_counter() - start
    spline = fill_gaps(traj, GapFillSettings(max_gap_frames=args.gap, max_gap_s=None))
    woltring = fill_gaps(
        traj, GapFillSettings(max_gap_frames=args.gap, max_gap_s=None, method="woltring")
    )
    err = {
        key: np.linalg.norm(out.positions - truth, axis=-1) * 1e3
        for key, out in (("rigid", rigid), ("spline", spline), ("woltring", woltring))
    }
    filled = hide & (rigid.status == Status.FILLED_RIGID)
    kind = "rigidified" if args.rigidified else "recorded (non-rigid)"
    print(
        f"CMU 01_01 excerpt, {kind}, 100 Hz, {args.gap}-frame gaps, noise {args.noise_mm} mm "
        f"RMS, rigid fill {seconds:.2f} s"
    )
    print()
    print(
        "| segment | markers | coverage | rigid median | RMS | max | spline median | RMS | max "
        "| spline (all hidden) median | RMS | max | woltring (all hidden) median | RMS | max |"
    )
    print("|" + " --- |" * 15)
    rows = [(name, list(markers)) for name, markers in segments.items()]
    rows.append(("all", [m for v in segments.values() for m in v]))
    for name, markers in rows:
        cols = [names.index(m) for m in markers]
        h = np.zeros_like(hide)
        h[:, cols] = True
        f, a = filled & h, hide & h
        cover = f.sum() / max(a.sum(), 1)
        print(
            f"| {name} | {len(set(markers))} | {100 * cover:.0f} % | {stats(err['rigid'][f])} "
            f"| {stats(err['spline'][f])} | {stats(err['spline'][a])} "
            f"| {stats(err['woltring'][a])} |"
        )
    meta = rigid.metadata["rigid_fill"]
    print()
    print(
        f"samples hidden {int(hide.sum())}, rigid-filled {meta['samples_filled']} "
        f"(from two markers: {meta['two_marker_samples']}); errors in mm"
    )


if __name__ == "__main__":
    main()
