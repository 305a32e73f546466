"""A long generated 2D-centroid take through ``opticap reconstruct``: time and peak memory.

    .venv/bin/python benchmarks/long_take.py --minutes 2          # measured in a few minutes
    .venv/bin/python benchmarks/long_take.py                      # the issue's hour (hours)
    .venv/bin/python benchmarks/long_take.py --out /tmp/hour --reuse   # again, same take

The Whole-job issue asks for one hour at 120 Hz from 8 cameras with 40 markers
(432,000 frames, about 138 million centroids), peak memory under 2 GB. This
script generates such a take of ``--minutes``: 40 markers on smooth random paths
(sums of slow sinusoids, 0.2-1.8 m high, within 1.2 m of the centre) seen by a
ring of 8 cameras at 1280x1024 (:func:`opticap.synth.rigs.ring_rig`, lens
distortion), each centroid with 0.1 px of Gaussian noise, and a camera's view
only where the marker projects inside its image. It writes the rig and the
centroids (``frame,camera,x,y``, gzip level 1) into ``--out`` and runs
``opticap reconstruct --quiet --json`` on them in a child process, measuring its
wall time and peak resident memory (``getrusage`` of the children). One JSON
line: the take's size, generation time, reconstruct time and frames a second,
peak memory in MB, and reconstruct's own summary.
"""

from __future__ import annotations

import argparse
import gzip
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.io.rigfile import save_rig  # noqa: E402
from opticap.synth.rigs import ring_rig  # noqa: E402


def marker_paths(n_markers: int, seed: int) -> tuple[np.ndarray, ...]:
    """Frequencies, phases and amplitudes of each marker's path (3 terms per axis)."""
    rng = np.random.default_rng(seed)
    freq = rng.uniform(0.05, 0.4, (n_markers, 3, 3))  # Hz: a slow walk's pace
    phase = rng.uniform(0, 2 * np.pi, (n_markers, 3, 3))
    amp = rng.uniform(0.1, 0.4, (n_markers, 3, 3)) * np.array([1.0, 1.0, 0.5])[None, :, None]
    centre = np.column_stack(
        [rng.uniform(-0.3, 0.3, n_markers), rng.uniform(-0.3, 0.3, n_markers),
         rng.uniform(0.7, 1.3, n_markers)]
    )  # fmt: skip
    return freq, phase, amp, centre


def positions(paths: tuple[np.ndarray, ...], times_s: np.ndarray) -> np.ndarray:
    """(T, M, 3) marker positions, metres."""
    freq, phase, amp, centre = paths
    wave = np.sin(2 * np.pi * freq[None] * times_s[:, None, None, None] + phase[None])
    return centre[None] + np.sum(amp[None] * wave, axis=3)


def write_take(folder: Path, minutes: float, rate: float, n_cameras: int, n_markers: int) -> dict:
    """The rig and the centroid file of the take; their sizes."""
    rig = ring_rig(n_cameras, (1280, 1024), focal_px=1100.0, seed=3)
    save_rig(rig, folder / "rig.toml")
    paths = marker_paths(n_markers, seed=5)
    rng = np.random.default_rng(7)
    n_frames = int(round(minutes * 60 * rate))
    chunk = 2400
    rows = 0
    path = folder / "take.csv.gz"
    with gzip.open(path, "wt", compresslevel=1, newline="") as out:
        out.write("frame,camera,x,y\n")
        for start in range(0, n_frames, chunk):
            frames = np.arange(start, min(start + chunk, n_frames))
            xyz = positions(paths, frames / rate).reshape(-1, 3)
            frame_of = np.repeat(frames, n_markers)
            f_all, c_all, xy_all = [], [], []
            for c, cam in enumerate(rig.cameras):
                xy = cam.project(xyz) + rng.normal(0.0, 0.1, (len(xyz), 2))
                ok = np.isfinite(xy).all(axis=1)
                ok &= (xy[:, 0] >= 0) & (xy[:, 0] < cam.width)
                ok &= (xy[:, 1] >= 0) & (xy[:, 1] < cam.height)
                f_all.append(frame_of[ok])
                c_all.append(np.full(int(ok.sum()), c))
                xy_all.append(xy[ok])
            f_cat, c_cat, xy_cat = np.concatenate(f_all), np.concatenate(c_all), np.vstack(xy_all)
            order = np.lexsort((c_cat, f_cat))  # by frame, then camera
            names = [cam.name for cam in rig.cameras]
            out.write(
                "".join(
                    f"{f},{names[c]},{x:.3f},{y:.3f}\n"
                    for f, c, (x, y) in zip(
                        f_cat[order].tolist(), c_cat[order].tolist(), xy_cat[order].tolist(),
                        strict=True,
                    )
                )
            )  # fmt: skip
            rows += len(order)
    return {"frames": n_frames, "centroids": rows, "file_mb": round(path.stat().st_size / 1e6, 1)}


def watch(child: subprocess.Popen[str], t0: float, every_s: float = 0.2) -> list[list[float]]:
    """[seconds, VmRSS MB, VmHWM MB] of a running child: every change of its high-water
    mark by 10 MB or more, and every 10 seconds."""
    timeline: list[list[float]] = []
    status = Path(f"/proc/{child.pid}/status")
    last_hwm, last_t = 0.0, -1e9
    while child.poll() is None:
        try:
            fields = dict(
                line.split(":", 1) for line in status.read_text().splitlines() if ":" in line
            )
            rss = int(fields["VmRSS"].split()[0]) / 1024
            hwm = int(fields["VmHWM"].split()[0]) / 1024
        except (OSError, KeyError, ValueError):  # not Linux, or the child just ended
            break
        t = time.perf_counter() - t0
        if hwm - last_hwm >= 10 or t - last_t >= 10:
            timeline.append([round(t, 1), round(rss), round(hwm)])
            last_hwm, last_t = hwm, t
        time.sleep(every_s)
    return timeline


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=120.0)
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--markers", type=int, default=40)
    parser.add_argument("--out", type=Path, help="folder (default: a temporary one)")
    parser.add_argument(
        "--reuse", action="store_true",
        help="use the take already in --out when it was made with the same settings "
             "(the seeds are fixed, so it is the same file)",
    )  # fmt: skip
    args = parser.parse_args()
    folder = args.out or Path(tempfile.mkdtemp(prefix="opticap-long-"))
    folder.mkdir(parents=True, exist_ok=True)
    settings = {k: getattr(args, k) for k in ("minutes", "rate", "cameras", "markers")}
    made = folder / "take.json"
    t0 = time.perf_counter()
    if args.reuse and made.exists() and json.loads(made.read_text())["settings"] == settings:
        take = json.loads(made.read_text())["take"]
    else:
        made.unlink(missing_ok=True)
        take = write_take(folder, args.minutes, args.rate, args.cameras, args.markers)
        made.write_text(json.dumps({"settings": settings, "take": take}))
    generate_s = time.perf_counter() - t0
    command = [
        str(Path(sys.executable).with_name("opticap")),
        "reconstruct", "--rig", str(folder / "rig.toml"), "--rate", f"{args.rate:g}",
        "--out", str(folder / "out"), "--quiet", "--json", "--no-cache",
        str(folder / "take.csv.gz"),
    ]  # fmt: skip
    wall0 = time.time()
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        child = subprocess.Popen(command, stdout=out, stderr=err, text=True)
        timeline = watch(child, t0)
        returncode = child.wait()
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    seconds = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # Linux: KiB
    if returncode != 0:
        sys.exit(f"reconstruct failed ({returncode}): {stderr.strip()[-2000:]}")
    try:
        summary = json.loads(stdout)
    except ValueError:
        summary = {"stdout": stdout[-2000:]}
    files = {
        p.relative_to(folder / "out").as_posix(): round(p.stat().st_mtime - wall0, 1)
        for p in (folder / "out").rglob("*")
        if p.is_file()
    }
    print(
        json.dumps(
            {
                "minutes": args.minutes,
                "rate_hz": args.rate,
                "cameras": args.cameras,
                "markers": args.markers,
                **take,
                "generate_s": round(generate_s, 1),
                "reconstruct_s": round(seconds, 1),
                "frames_per_s": round(take["frames"] / seconds, 1),
                "peak_memory_mb": round(peak_mb, 1),
                # The child's resident memory (VmRSS) and its high-water mark (VmHWM),
                # MB, every few seconds; and when each output file was last written.
                "memory_timeline": timeline,
                "files_written_s": files,
                "summary": summary,
            }
        )
    )


if __name__ == "__main__":
    main()
