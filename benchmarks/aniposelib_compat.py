"""Does aniposelib load opticap's rig files and project exactly as opticap does?

Two steps in two virtual environments (aniposelib pulls in ``opencv-contrib-python``,
a second OpenCV package that must never share an environment with the project's
``opencv-python-headless``); ``benchmarks/aniposelib_compat.sh`` runs both::

    PYTHONPATH=src .venv/bin/python benchmarks/aniposelib_compat.py write DIR
    .venv-aniposelib/bin/python benchmarks/aniposelib_compat.py check DIR

``write`` (opticap's environment) saves rigs with :func:`opticap.io.rigfile.save_rig`
into ``DIR/<case>/calibration.toml``, with world points and opticap's own
projections of them in ``DIR/<case>/expected.npz``:

``points_world``
    (N, 3) float64, metres, in front of every camera.
``xy_px``
    (C, N, 2) float64, distorted pixels, cameras in rig order.
``camera_names``
    (C,) str, rig order.
``fisheye``
    (C,) bool, which cameras use OpenCV's fisheye model.

Cases: ``synthetic`` (twelve cameras ``cam_1`` .. ``cam_12``, so that sorting the
names would put ``cam_10`` before ``cam_2``; two of them fisheye), and
``bts-gait9`` (the real seven-camera BTS calibration, read and saved again by
opticap, with the vendor's 3D markers) when ``../shared/data`` is there.

``check`` (aniposelib's environment; it has no opticap) loads each file with
``aniposelib.cameras.CameraGroup.load`` and compares ``CameraGroup.project``
(``(C, N, 2)``) with opticap's projections. It exits non-zero when the largest
difference is above ``TOLERANCE_PX``, when the camera names do not come out in
the rig order, or when a camera's lens model differs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Largest difference, pixels, between aniposelib's projections and opticap's.
TOLERANCE_PX = 1e-6

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
BTS = SHARED / "bts-gait9-7cam-ir"


# ---------------------------------------------------------------------- write (opticap's env)
def _look_at(
    eye: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World-to-camera rotation and translation of a camera at ``eye`` looking at ``target``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def _synthetic_rig(seed: int = 0) -> Any:
    """Twelve cameras on a 4 m ring, ``cam_1`` .. ``cam_12``; ``cam_4`` and ``cam_11`` fisheye."""
    from opticap.model.camera import Camera
    from opticap.model.rig import Rig, WorldFrame

    rng = np.random.default_rng(seed)
    cameras = []
    for i in range(1, 13):
        angle = 2 * np.pi * i / 12 + rng.uniform(-0.1, 0.1)
        eye = np.array([4.0 * np.cos(angle), 4.0 * np.sin(angle), rng.uniform(2.0, 3.0)])
        target = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.8, 1.2)])
        R, t = _look_at(eye, target)
        f = rng.uniform(550.0, 900.0)
        K = np.array(
            [
                [f, 0.0, rng.uniform(630.0, 650.0)],
                [0.0, f * rng.uniform(0.998, 1.002), rng.uniform(350.0, 370.0)],
                [0.0, 0.0, 1.0],
            ]
        )
        if i in (4, 11):
            dist = np.array([0.05, -0.01, 0.002, -0.0005]) * rng.uniform(0.5, 1.5)
            model = "fisheye"
        else:
            dist = np.array([-0.28, 0.09, 0.0012, -0.0008, -0.012]) * rng.uniform(0.5, 1.5)
            model = "opencv"
        cameras.append(Camera(f"cam_{i}", (1280, 720), K, dist, R, t, model=model))
    return Rig(cameras, WorldFrame(definition="synthetic", origin="ring centre, floor"))


def _write_case(folder: Path, rig: Any, points_world: NDArray[np.float64]) -> int:
    from opticap.io.rigfile import load_rig, save_rig

    folder.mkdir(parents=True, exist_ok=True)
    path = save_rig(rig, folder / "calibration.toml")
    saved = load_rig(path)  # what the file says, not what was in memory
    in_front = np.ones(len(points_world), dtype=bool)
    for cam in saved:
        in_front &= cam.world_to_cam(points_world)[:, 2] > 0.05
    points = points_world[in_front]
    np.savez(
        folder / "expected.npz",
        points_world=points,
        xy_px=saved.project(points),
        camera_names=np.array(saved.names, dtype=str),
        fisheye=np.array([cam.model == "fisheye" for cam in saved]),
    )
    return len(points)


def write(folder: Path) -> int:
    """Write the rig files and opticap's projections into ``folder``; returns 0."""
    from opticap.io.rigfile import load_rig

    rng = np.random.default_rng(1)
    points = rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], size=(2000, 3))
    n = _write_case(folder / "synthetic", _synthetic_rig(), points)
    print(f"synthetic: 12 cameras (2 fisheye), {n} points")
    if (BTS / "calibration.toml").exists() and (BTS / "vendor3d.npz").exists():
        rig = load_rig(BTS / "calibration.toml")
        xyz = np.load(BTS / "vendor3d.npz")["xyz_m"].reshape(-1, 3)
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)][::10]
        n = _write_case(folder / "bts-gait9", rig, xyz)
        print(f"bts-gait9: {len(rig)} cameras, {n} vendor marker positions")
    else:
        print(f"bts-gait9: skipped ({BTS} not found)")
    return 0


# ---------------------------------------------------------------------- check (aniposelib's env)
def check(folder: Path) -> int:
    """Load each case with aniposelib and compare; returns the exit status."""
    from aniposelib.cameras import CameraGroup, FisheyeCamera

    cases = sorted(p.parent for p in folder.glob("*/calibration.toml"))
    if not cases:
        print(f"no */calibration.toml under {folder}: run 'write' first", file=sys.stderr)
        return 2
    failed = False
    for case in cases:
        expected = np.load(case / "expected.npz")
        points = np.asarray(expected["points_world"], dtype=np.float64)
        ours = np.asarray(expected["xy_px"], dtype=np.float64)
        names = [str(n) for n in expected["camera_names"]]
        cgroup = CameraGroup.load(str(case / "calibration.toml"))
        theirs = np.asarray(cgroup.project(points), dtype=np.float64)
        their_names = [str(n) for n in cgroup.get_names()]
        their_fisheye = [isinstance(cam, FisheyeCamera) for cam in cgroup.cameras]

        problems = []
        if their_names != names:
            problems.append(f"camera order differs: aniposelib {their_names}, opticap {names}")
        if their_fisheye != [bool(v) for v in expected["fisheye"]]:
            problems.append(f"lens models differ: aniposelib fisheye = {their_fisheye}")
        if theirs.shape != ours.shape:
            problems.append(f"shape {theirs.shape} from aniposelib, {ours.shape} from opticap")
            worst = float("inf")
        else:
            finite = np.isfinite(ours)
            if not np.array_equal(finite, np.isfinite(theirs)):
                problems.append("NaN in different places")
            diff = np.abs(theirs - ours)[finite & np.isfinite(theirs)]
            worst = float(diff.max()) if diff.size else 0.0
            per_camera = np.nanmax(np.abs(theirs - ours).reshape(len(names), -1), axis=1)
            for name, value, fish in zip(names, per_camera, their_fisheye, strict=True):
                print(f"  {case.name} {name:>8}{' (fisheye)' if fish else '':10} {value:.3g} px")
        if worst > TOLERANCE_PX:
            problems.append(f"max difference {worst:.3g} px > {TOLERANCE_PX:g} px")
        status = "FAIL" if problems else "ok"
        print(
            f"{case.name}: {len(names)} cameras, {len(points)} points, "
            f"max |aniposelib - opticap| = {worst:.3g} px, names in order: "
            f"{their_names == names} -> {status}"
        )
        for problem in problems:
            print(f"  {case.name}: {problem}", file=sys.stderr)
        failed |= bool(problems)
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("step", choices=["write", "check"])
    parser.add_argument("folder", type=Path)
    args = parser.parse_args(argv)
    return write(args.folder) if args.step == "write" else check(args.folder)


if __name__ == "__main__":
    sys.exit(main())
