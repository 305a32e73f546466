"""Triangulation side by side with peers: opticap, aniposelib and OpenCV, on the same 2D input.

::

    .venv/bin/python benchmarks/triangulate_peers.py                  # 50,000 points, 4 cameras
    .venv/bin/python benchmarks/triangulate_peers.py --points 20000 --repeats 7 --cameras 8

Input: a synthetic ring rig (:func:`opticap.synth.rigs.ring_rig`, 720x480 with
realistic lens distortion), N random points in the capture volume that every
camera sees, their *distorted* pixels plus Gaussian noise (``--sigma`` px, seeded).
Every pipeline gets exactly these pixels and has to undistort them itself
(equal work); errors are 3D distances from the true points, mm.

``opticap``
    :meth:`opticap.model.camera.Camera.undistort_px` per camera, then
    :func:`opticap.correspondence.triangulate.triangulate` (DLT + 2 Gauss-Newton steps), both
    timed; the rig's :class:`~opticap.correspondence.triangulate.RigGeometry` is built once
    beforehand, as once per take. NumPy, one thread (``OPENBLAS_NUM_THREADS=1``).
``aniposelib``
    ``CameraGroup.triangulate(xy_px, undistort=True)`` (``cv2.undistortPoints``
    then a JAX-vectorised SVD per point), in its own virtual environment
    ``.venv-aniposelib`` (made as ``benchmarks/aniposelib_compat.sh`` makes it,
    if missing). The rig goes over as the ``calibration.toml`` that
    :func:`opticap.io.rigfile.save_rig` writes, the pixels as an ``.npz``; the
    worker (this script with ``aniposelib-worker``, kept running) times one
    call per request and writes its points back. JAX uses the threads it likes
    (both cores here).
``opticap triangulate() alone``
    For reference, not equal work: :func:`~opticap.correspondence.triangulate.triangulate` on
    pixels undistorted beforehand.
``opencv``
    Two views only (cameras 0 and 1): ``cv2.undistortPoints`` then
    ``cv2.triangulatePoints`` on normalised coordinates; opticap on the same two
    views beside it.

Each is run once untimed (warm: JIT compilation, caches), then in ``--repeats``
rounds of every pipeline once each, so that bursts of load on a shared machine
hit all of them alike: the table gives medians, the speed ratios the median
(and range) of the per-round ratios. Prints a table and one JSON line per
pipeline, and one with the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ANIPOSE_VENV = REPO / ".venv-aniposelib"


# ---------------------------------------------------------------------- aniposelib's side
def aniposelib_worker(folder: Path) -> None:
    """Runs in aniposelib's environment (no opticap there): time ``CameraGroup.triangulate``.

    Loads the rig and the pixels, runs once to warm up (JAX compiles), prints
    ``ready``, then for each ``run`` line on stdin runs once more and prints the
    seconds it took; ``save`` writes the last points to ``aniposelib.npz``, ``quit`` ends.
    """
    import aniposelib
    from aniposelib.cameras import CameraGroup

    cgroup = CameraGroup.load(str(folder / "calibration.toml"))
    data = np.load(folder / "input.npz")
    names = [str(n) for n in data["camera_names"]]
    if cgroup.get_names() != names:
        raise SystemExit(f"aniposelib camera order {cgroup.get_names()} != {names}")
    xy_px = np.ascontiguousarray(data["xy_px"])  # (C, N, 2)
    points = cgroup.triangulate(xy_px, undistort=True, progress=False)  # warm: JAX compiles
    version = getattr(aniposelib, "__version__", "?")
    print(f"ready {version}", flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == "run":
            t0 = time.perf_counter()
            points = cgroup.triangulate(xy_px, undistort=True, progress=False)
            print(time.perf_counter() - t0, flush=True)
        elif command == "save":
            np.savez(folder / "aniposelib.npz", points=points)
            print("saved", flush=True)
        else:
            break


class AniposelibRemote:
    """aniposelib's worker in its own environment, one timed run per call."""

    def __init__(self, rig: Any, xy_px: np.ndarray, folder: Path) -> None:
        from opticap.io.rigfile import save_rig

        python = ensure_aniposelib_venv()
        self.folder = folder
        save_rig(rig, folder / "calibration.toml")
        np.savez(folder / "input.npz", xy_px=xy_px, camera_names=np.array(rig.names))
        env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
        script = str(Path(__file__).resolve())
        self.proc = subprocess.Popen(
            [str(python), "-I", script, "aniposelib-worker", str(folder)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.version = self._ask(None).split()[-1]

    def _ask(self, command: str | None) -> str:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        if command is not None:
            self.proc.stdin.write(command + "\n")
            self.proc.stdin.flush()
        answer = self.proc.stdout.readline()
        if not answer:
            raise RuntimeError("aniposelib worker stopped (see its error above)")
        return answer.strip()

    def run_once(self) -> float:
        return float(self._ask("run"))

    def points(self) -> np.ndarray:
        self._ask("save")
        return np.array(np.load(self.folder / "aniposelib.npz")["points"])

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write("quit\n")
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def ensure_aniposelib_venv() -> Path:
    python = ANIPOSE_VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {ANIPOSE_VENV} (aniposelib, numpy) ...", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", str(ANIPOSE_VENV)], check=True)
    check = subprocess.run([str(python), "-c", "import aniposelib"], capture_output=True)
    if check.returncode != 0:
        subprocess.run(
            [str(python), "-m", "pip", "install", "--quiet", "aniposelib", "numpy"], check=True
        )
    return python


# ---------------------------------------------------------------------- our side
def make_input(n_cameras: int, n_points: int, sigma: float, seed: int) -> dict[str, Any]:
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(n_cameras, seed=seed)
    rng = np.random.default_rng(seed)
    chunks = []
    while sum(len(c) for c in chunks) < n_points:
        X = rng.uniform([-1.0, -1.0, 0.1], [1.0, 1.0, 2.0], (2 * n_points, 3))
        xy = rig.project(X)
        seen = np.all([cam.in_image(xy[c]) for c, cam in enumerate(rig.cameras)], axis=0)
        chunks.append(X[seen])
    X = np.concatenate(chunks)[:n_points]
    xy_px = rig.project(X) + rng.normal(0.0, sigma, (n_cameras, n_points, 2))
    return {"rig": rig, "points_world": X, "xy_px": xy_px}


def ours(rig: Any, xy_px: np.ndarray, cams: list[int]) -> Any:
    """Undistort (per camera) and triangulate the given cameras' pixels: a callable."""
    from opticap.correspondence.triangulate import RigGeometry, triangulate

    sub = rig.subset([rig.names[c] for c in cams])
    geometry = RigGeometry.from_rig(sub)  # once per take, not timed
    cameras = sub.cameras
    pixels = [np.ascontiguousarray(xy_px[c]) for c in cams]

    def pipeline() -> Any:
        ideal = np.stack([cam.undistort_px(p) for cam, p in zip(cameras, pixels, strict=True)], 1)
        return triangulate(geometry, ideal, iterations=2).points_world

    return pipeline


def ours_triangulate_only(rig: Any, xy_px: np.ndarray) -> Any:
    """:func:`triangulate` alone, on pixels undistorted beforehand (not equal work: a reference)."""
    from opticap.correspondence.triangulate import RigGeometry, triangulate

    geometry = RigGeometry.from_rig(rig)
    ideal = np.stack([cam.undistort_px(xy_px[c]) for c, cam in enumerate(rig.cameras)], 1)
    return lambda: triangulate(geometry, ideal, iterations=2).points_world


def opencv(rig: Any, xy_px: np.ndarray) -> Any:
    """``cv2.undistortPoints`` and ``cv2.triangulatePoints`` for cameras 0 and 1: a callable."""
    import cv2

    cams = [rig.cameras[0], rig.cameras[1]]
    Rt = [np.hstack([c.R_cam_from_world, c.t_cam_from_world[:, None]]) for c in cams]
    pixels = [np.ascontiguousarray(xy_px[i]).reshape(-1, 1, 2) for i in range(2)]

    def pipeline() -> Any:
        norm = [
            cv2.undistortPoints(p, c.K, c.dist).reshape(-1, 2).T
            for c, p in zip(cams, pixels, strict=True)
        ]
        h = cv2.triangulatePoints(Rt[0], Rt[1], norm[0], norm[1])
        return (h[:3] / h[3]).T

    return pipeline


def summary(name: str, times: list[float], points: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    err = 1000.0 * np.linalg.norm(points - truth, axis=1)
    t = float(np.median(times))
    return {
        "pipeline": name,
        "points": len(truth),
        "median_s": t,
        "points_per_s": len(truth) / t,
        "mean_error_mm": float(np.nanmean(err)),
        "median_error_mm": float(np.nanmedian(err)),
        "p99_error_mm": float(np.nanpercentile(err, 99)),
        "failed": int(np.sum(~np.isfinite(err))),
        "repeats": len(times),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command")
    worker = sub.add_parser("aniposelib-worker", help="internal: run in aniposelib's venv")
    worker.add_argument("folder", type=Path)
    parser.add_argument("--points", type=int, default=50_000)
    parser.add_argument("--cameras", type=int, default=4)
    parser.add_argument("--sigma", type=float, default=0.3, help="pixel noise, px")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-aniposelib", action="store_true")
    args = parser.parse_args(argv)
    if args.command == "aniposelib-worker":
        aniposelib_worker(args.folder)
        return 0

    sys.path.insert(0, str(REPO / "src"))
    data = make_input(args.cameras, args.points, args.sigma, args.seed)
    rig, X, xy_px = data["rig"], data["points_world"], data["xy_px"]
    C = args.cameras
    local = {
        f"opticap, {C} cameras": ours(rig, xy_px, list(range(C))),
        "opticap, 2 cameras (0, 1)": ours(rig, xy_px, [0, 1]),
        "OpenCV triangulatePoints, 2 cameras (0, 1)": opencv(rig, xy_px),
        f"(opticap triangulate() alone, {C} cameras)": ours_triangulate_only(rig, xy_px),
    }
    times: dict[str, list[float]] = {name: [] for name in local}
    points = {name: fn() for name, fn in local.items()}  # warm
    with tempfile.TemporaryDirectory(prefix="triangulate-peers-") as tmp:
        remote = None if args.no_aniposelib else AniposelibRemote(rig, xy_px, Path(tmp))
        anipose_name = "" if remote is None else f"aniposelib {remote.version}, {C} cameras"
        if remote is not None:
            times[anipose_name] = []
        try:
            # Rounds: every pipeline once per round, so that a burst of load on this
            # shared machine hits all of them alike; ratios are taken per round.
            for _ in range(args.repeats):
                for name, fn in local.items():
                    t0 = time.perf_counter()
                    points[name] = fn()
                    times[name].append(time.perf_counter() - t0)
                if remote is not None:
                    times[anipose_name].append(remote.run_once())
            if remote is not None:
                points[anipose_name] = remote.points()
        finally:
            if remote is not None:
                remote.close()

    order = [f"opticap, {C} cameras", anipose_name, *list(local)[1:]]
    rows = [summary(name, times[name], points[name], X) for name in order if name]
    print(
        f"\n{args.points} points, ring of {C} cameras 720x480 with distortion, "
        f"noise {args.sigma} px on distorted pixels, medians of {args.repeats} warm rounds"
    )
    print(f"{'pipeline':46s} {'points/s':>11s} {'mean mm':>8s} {'median mm':>9s} {'p99 mm':>7s}")
    for r in rows:
        print(
            f"{r['pipeline']:46s} {r['points_per_s']:11,.0f} {r['mean_error_mm']:8.3f} "
            f"{r['median_error_mm']:9.3f} {r['p99_error_mm']:7.3f}"
        )

    def ratio(slow: str, fast: str) -> tuple[float, float, float]:
        per_round = np.array(times[slow]) / np.array(times[fast])
        return float(np.median(per_round)), float(per_round.min()), float(per_round.max())

    ratios = {}
    if anipose_name:
        ratios["opticap_over_aniposelib"] = ratio(anipose_name, f"opticap, {C} cameras")
    ratios["opticap_over_opencv_2views"] = ratio(
        "OpenCV triangulatePoints, 2 cameras (0, 1)", "opticap, 2 cameras (0, 1)"
    )
    for key, (med, lo, hi) in ratios.items():
        print(f"speed ratio {key}: {med:.1f}x (median of rounds; range {lo:.1f}-{hi:.1f})")
    for r in rows:
        print(json.dumps(r))
    print(json.dumps({"speed_ratios": ratios}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
