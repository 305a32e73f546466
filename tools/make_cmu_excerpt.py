"""Make the packaged CMU excerpt ``src/opticap/data/cmu_01_01_excerpt.npz``.

Source: ``01_01.c3d`` of the CMU Graphics Lab Motion Capture Database
(subject 1, trial 1: forward jumps on a playground, turn around; 42 points at
120 Hz, mm, Vicon). The performer travels about 4 m along x, so the whole
trial does not fit a small capture volume.

Rule for the window (implemented in :func:`choose_window`): among all windows
of consecutive frames, take the **longest, up to** ``--duration-s`` (12 s),
whose horizontal bounding box (x and y of every valid sample of every marker
in the window) fits a ``--max-side-m`` square (2.0 m, axis-aligned); among the
windows of that length, the one with the smallest box side; the earliest on a
tie. ``RBAC-1`` is dropped first (valid in 0.3 % of frames, a duplicate of
``RBAC``). For 01_01.c3d this gives about 8 s; a 12-s window needs a box of
3.35 m x 0.92 m (``--max-side-m 3.4``).

The CMU C3D lab frame is already z up with the floor at z = 0 (checked here:
head markers above foot markers in every frame where both are seen, and the
lowest foot markers near the floor), so positions are stored as recorded:
float32 mm, NaN where the recording has a gap (negative residual).

Run from the repository root::

    PYTHONPATH=src python tools/make_cmu_excerpt.py \\
        --source ../shared/data/c3d/cmu/01_01.c3d --out-dir src/opticap/data
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from opticap.io.c3d import MarkerMotion, read_c3d

logger = logging.getLogger("make_cmu_excerpt")

DROPPED = ("RBAC-1",)
EXCERPT_NAME = "cmu_01_01_excerpt.npz"
ACKNOWLEDGEMENT_NAME = "CMU_ACKNOWLEDGEMENT.txt"
HEAD = ("LFHD", "RFHD", "LBHD", "RBHD")
FEET = ("LHEE", "RHEE", "LTOE", "RTOE", "LMT5", "RMT5")


def _window_sides(lo: NDArray[np.float64], hi: NDArray[np.float64], length: int) -> NDArray:
    """Horizontal box side of every window of ``length`` frames: (F - length + 1,)."""
    span = [
        sliding_window_view(hi[:, axis], length).max(axis=1)
        - sliding_window_view(lo[:, axis], length).min(axis=1)
        for axis in range(2)
    ]
    return np.maximum(span[0], span[1])


def choose_window(
    motion: MarkerMotion, duration_s: float, max_side_m: float
) -> tuple[int, int, float]:
    """The window of the rule in the module docstring: (start, length in frames, box side m)."""
    points = motion.points_world
    with np.errstate(all="ignore"):
        lo = np.nanmin(points[..., :2], axis=1)  # (F, 2) per-frame minimum over markers
        hi = np.nanmax(points[..., :2], axis=1)
    # A frame with no valid marker constrains nothing.
    lo = np.where(np.isnan(lo), np.inf, lo)
    hi = np.where(np.isnan(hi), -np.inf, hi)
    longest = min(int(round(duration_s * motion.rate_hz)), motion.n_frames)

    def fits(length: int) -> bool:
        return bool(_window_sides(lo, hi, length).min() <= max_side_m)

    if not fits(1):
        raise SystemExit(f"no frame fits a {max_side_m} m square")
    if fits(longest):
        length = longest
    else:  # the box only grows with the length: bisect the longest window that fits
        good, bad = 1, longest
        while bad - good > 1:
            middle = (good + bad) // 2
            good, bad = (middle, bad) if fits(middle) else (good, middle)
        length = good
    sides = _window_sides(lo, hi, length)
    start = int(np.argmin(sides))  # argmin returns the first minimum: earliest on a tie
    return start, length, float(sides[start])


def check_z_up(motion: MarkerMotion) -> None:
    """Refuse a motion whose head is not above its feet, or whose floor is not near z = 0."""
    head_z = np.nanmean(motion.select(HEAD).points_world[..., 2], axis=1)
    feet_z = np.nanmean(motion.select(FEET).points_world[..., 2], axis=1)
    both = np.isfinite(head_z) & np.isfinite(feet_z)
    if not np.all(head_z[both] - feet_z[both] > 1.0):
        raise SystemExit("the head is not 1 m above the feet in every frame: not z up?")
    lowest = np.nanpercentile(motion.select(FEET).points_world[..., 2], 1.0)
    if not 0.0 < lowest < 0.1:
        raise SystemExit(f"the feet's 1st-percentile height is {lowest:.3f} m: floor not z = 0?")
    logger.info(
        "z up: head %.2f m above the feet (median), feet 1st percentile at %.3f m",
        float(np.median(head_z[both] - feet_z[both])),
        lowest,
    )


def _write_atomically(path: Path, write: Callable[[BinaryIO], object]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600; package data is world-readable
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def make_excerpt(
    source: Path, out_dir: Path, duration_s: float = 12.0, max_side_m: float = 2.0
) -> tuple[Path, Path]:
    """Write the excerpt and its acknowledgement into ``out_dir``; return their paths."""
    motion = read_c3d(source).drop(DROPPED)
    check_z_up(motion)
    start, length, side = choose_window(motion, duration_s, max_side_m)
    excerpt = motion.window(start / motion.rate_hz, (start + length) / motion.rate_hz)
    if excerpt.n_frames != length:
        raise SystemExit(f"window has {excerpt.n_frames} frames, expected {length}")
    logger.info(
        "window: samples %d..%d (file frames %d..%d), %.3f s, box side %.3f m",
        start,
        start + length - 1,
        excerpt.first_frame,
        excerpt.first_frame + length - 1,
        length / motion.rate_hz,
        side,
    )
    points_mm = (excerpt.points_world / 1e-3).astype(np.float32)
    out_dir.mkdir(parents=True, exist_ok=True)
    npz_path = out_dir / EXCERPT_NAME
    _write_atomically(
        npz_path,
        lambda stream: np.savez_compressed(
            stream,
            points_mm=points_mm,
            names=np.asarray(excerpt.names),
            rate_hz=np.float64(excerpt.rate_hz),
            first_frame=np.int64(excerpt.first_frame),
        ),
    )
    ack = (
        "The data used in this project was obtained from mocap.cs.cmu.edu.\n"
        "The database was created with funding from NSF EIA-0196217.\n"
        "\n"
        f"{EXCERPT_NAME} is copied from {source.name} (CMU subject 01, trial 01, Vicon,\n"
        f"120 Hz, mm): C3D frames {excerpt.first_frame} to"
        f" {excerpt.first_frame + length - 1} (header numbering,"
        f" {length} frames, {length / motion.rate_hz:.3f} s),\n"
        f"{excerpt.n_markers} markers (all but {', '.join(DROPPED)}), positions as recorded"
        " (z up), stored as float32 mm,\n"
        "NaN where the recording has a gap. Made by tools/make_cmu_excerpt.py"
        f" (--duration-s {duration_s:g} --max-side-m {max_side_m:g}).\n"
    )
    ack_path = out_dir / ACKNOWLEDGEMENT_NAME
    _write_atomically(ack_path, lambda stream: stream.write(ack.encode("utf-8")))
    return npz_path, ack_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=Path("../shared/data/c3d/cmu/01_01.c3d"))
    parser.add_argument("--out-dir", type=Path, default=Path("src/opticap/data"))
    parser.add_argument("--duration-s", type=float, default=12.0)
    parser.add_argument("--max-side-m", type=float, default=2.0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    npz_path, ack_path = make_excerpt(args.source, args.out_dir, args.duration_s, args.max_side_m)
    logger.info("wrote %s (%d bytes) and %s", npz_path, npz_path.stat().st_size, ack_path)


if __name__ == "__main__":
    main()
