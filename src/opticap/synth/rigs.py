"""Synthetic camera rigs around a capture volume, with realistic lens distortion.

The default volume keeps a performer within about 2 x 2 m on the floor (world
z up, floor z = 0, volume centred on the origin). Cameras stand on a ring of
3.5 m radius, mounted high (2.5 and 2.0 m, alternately) as mocap cameras are,
and look at a point 0.8 m above the floor, so that each sees the whole floor
board at the centre of the volume (a 1.2 x 1.4 m ChArUco sheet, which defines
the world) and the head of a standing performer. The focal length is
chosen so that a 40 mm marker 4 m away is at least 7 px across at 720x480,
and scales with the image width for other sizes.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8
from opticap.model.camera import Camera
from opticap.model.geometry import look_at
from opticap.model.rig import Rig, WorldFrame

__all__ = ["look_at", "preset_rig", "realistic_distortion", "ring_rig", "seed_rig"]

RigPreset = Literal["seed-2cam", "ring-4", "ring-8", "ring-4-hd", "ring-8-hd"]


def realistic_distortion(rng: np.random.Generator) -> F8:
    """OpenCV (k1, k2, p1, p2, k3) of an ordinary wide-ish lens: mild barrel, small tangential."""
    return np.array(
        [
            rng.uniform(-0.30, -0.18),
            rng.uniform(0.05, 0.12),
            rng.uniform(-1e-3, 1e-3),
            rng.uniform(-1e-3, 1e-3),
            rng.uniform(-0.02, 0.0),
        ]
    )


def ring_rig(
    n_cameras: int = 4,
    size: tuple[int, int] = (720, 480),
    radius_m: float = 3.5,
    heights_m: tuple[float, ...] = (2.5, 2.0),
    target: ArrayLike = (0.0, 0.0, 0.8),
    focal_px: float | None = None,
    distortion: bool = True,
    seed: int = 0,
    names: tuple[str, ...] | None = None,
) -> Rig:
    """Cameras evenly spaced on a ring, looking at ``target``.

    Parameters
    ----------
    n_cameras : int
        2 to 16.
    size : (int, int)
        Image width and height, px.
    radius_m : float
        Horizontal distance from the volume centre.
    heights_m : tuple of float
        Camera heights above the floor, used in turn.
    target : (3,) float
        Point all cameras look at, metres.
    focal_px : float, optional
        Focal length; default ``0.98 * width`` (705 px at 720 wide).
    distortion : bool
        Realistic lens distortion (seeded) or none.
    seed : int
        For distortion, principal point and small pose jitter.
    names : tuple of str, optional
        Camera names; default ``cam1 .. camN``.
    """
    if not 2 <= n_cameras <= 16:
        raise ValueError(f"n_cameras must be 2..16, got {n_cameras}")
    rng = np.random.default_rng(seed)
    w, h = size
    f = 0.98 * w if focal_px is None else float(focal_px)
    names = names or tuple(f"cam{i + 1}" for i in range(n_cameras))
    if len(names) != n_cameras:
        raise ValueError("names must have one entry per camera")
    cameras = []
    for i in range(n_cameras):
        angle = 2 * np.pi * i / n_cameras + np.pi / n_cameras + rng.uniform(-0.05, 0.05)
        eye = np.array(
            [radius_m * np.cos(angle), radius_m * np.sin(angle), heights_m[i % len(heights_m)]]
        )
        aim = np.asarray(target, dtype=np.float64) + rng.uniform(-0.1, 0.1, 3)
        R, t = look_at(eye, aim)
        K = np.array(
            [
                [f * rng.uniform(0.995, 1.005), 0.0, (w - 1) / 2 + rng.uniform(-0.02, 0.02) * w],
                [0.0, f * rng.uniform(0.995, 1.005), (h - 1) / 2 + rng.uniform(-0.02, 0.02) * h],
                [0.0, 0.0, 1.0],
            ]
        )
        dist = realistic_distortion(rng) if distortion else np.zeros(5)
        cameras.append(Camera(names[i], (w, h), K, dist, R, t))
    return Rig(
        cameras,
        WorldFrame(
            definition="synthetic", origin="volume centre on the floor; x, y horizontal, z up"
        ),
        {"calibration": {"source": f"opticap.synth.rigs.ring_rig(n={n_cameras}, seed={seed})"}},
    )


def seed_rig(distortion: bool = True, seed: int = 0) -> Rig:
    """The seed system's set-up: two 720x480 cameras side by side, 25 fps, in front of the volume.

    The cameras stand 1.2 m apart, 3.5 m from the volume centre, both aimed at
    it, as two tripods in front of a performer.
    """
    rng = np.random.default_rng(seed)
    w, h = 720, 480
    f = 0.98 * w
    cameras = []
    for name, x in (("left", -0.6), ("right", 0.6)):
        R, t = look_at([x, -3.5, 1.3], [0.0, 0.0, 1.0])
        K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
        dist = np.array([rng.uniform(-0.25, -0.15), rng.uniform(0.03, 0.08), 0.0, 0.0, 0.0])
        cameras.append(Camera(name, (w, h), K, dist if distortion else np.zeros(5), R, t))
    return Rig(
        cameras,
        WorldFrame(definition="synthetic", origin="volume centre on the floor; z up"),
        {"calibration": {"source": "opticap.synth.rigs.seed_rig"}},
    )


def preset_rig(name: str, seed: int = 0) -> Rig:
    """A named rig.

    ``seed-2cam`` (the seed's two cameras), ``ring-4``, ``ring-8`` (720x480) and
    ``ring-4-hd``, ``ring-8-hd`` (1280x1024).
    """
    if name == "seed-2cam":
        return seed_rig(seed=seed)
    presets = {
        "ring-4": (4, (720, 480)),
        "ring-8": (8, (720, 480)),
        "ring-4-hd": (4, (1280, 1024)),
        "ring-8-hd": (8, (1280, 1024)),
    }
    if name not in presets:
        raise ValueError(f"unknown rig preset {name!r}; choose from {['seed-2cam', *presets]}")
    n, size = presets[name]
    # 1280x1024 is 5:4: the volume's height fits with a focal length of 0.8 * width.
    focal = 0.98 * size[0] if size[0] / size[1] > 1.4 else 0.8 * size[0]
    return ring_rig(n, size, focal_px=focal, seed=seed)
