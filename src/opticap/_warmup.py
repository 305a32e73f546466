"""The per-frame loop's compiled functions, built in a child process when not cached.

Numba compiles a function on its first call and keeps the machine code in its
cache (``cache=True``) for later processes; but the compiler keeps the memory it
used for the rest of the process: about 500 MiB for the loop's functions (a
fresh checkout's hour-long take peaked at 2,093 MiB instead of about 1,590).
:func:`build_in_child` builds them in a short child process where the cache
is cold, so that the job loads cached code and never holds the compiler's
memory. Where the child cannot run or cache (a read-only install without a
cache folder), the job compiles them itself, as before.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from typing import Any


def _kernels() -> Iterator[Any]:
    """The loop's largest compiled functions (their cache tells whether it is warm)."""
    from opticap.correspondence import match
    from opticap.tracking import track

    yield from match.LARGEST_KERNELS
    yield from track.LARGEST_KERNELS


def is_cached() -> bool:
    """Whether every one of the loop's largest functions has machine code cached for
    its source as it is now (numba's index of a function is dropped when its source
    changes)."""
    try:
        return all(k._cache._cache_file._load_index() for k in _kernels())
    except Exception:  # numba's cache internals differ: do not guess
        return True


def _warm_take(n_cameras: int) -> tuple[Any, Any]:
    """A small take whose types are those of any take: 20 markers moving smoothly for
    40 frames at 100 Hz, projected into ``n_cameras`` cameras on a 4 m ring."""
    import numpy as np

    from opticap.model.blobs import Blobs
    from opticap.model.camera import Camera
    from opticap.model.geometry import look_at
    from opticap.model.rig import Rig

    K = np.array([[800.0, 0.0, 640.0], [0.0, 800.0, 360.0], [0.0, 0.0, 1.0]])
    cameras = []
    for i in range(n_cameras):
        a = 2 * np.pi * (i + 0.5) / n_cameras
        R, t = look_at([4 * np.cos(a), 4 * np.sin(a), 2.0], [0.0, 0.0, 1.0])
        cameras.append(Camera(f"cam{i + 1}", (1280, 720), K, np.zeros(5), R, t))
    rig = Rig(cameras)
    rng = np.random.default_rng(1)
    base = rng.uniform([-0.6, -0.6, 0.4], [0.6, 0.6, 1.6], (20, 3))
    phase = np.sin(2 * np.pi * np.arange(40) / 100.0)
    points = base[None] + 0.2 * phase[:, None, None] * np.array([1.0, 0.5, 0.0])
    frame, camera, xy = [], [], []
    for c, cam in enumerate(cameras):
        px = cam.project(points.reshape(-1, 3))
        frame.append(np.repeat(np.arange(40), 20))
        camera.append(np.full(len(px), c))
        xy.append(px)
    f, cam_idx, p = np.concatenate(frame), np.concatenate(camera), np.concatenate(xy)
    order = np.lexsort((cam_idx, f))
    blobs = Blobs(
        frame=f[order], camera=cam_idx[order], x=p[order, 0], y=p[order, 1],
        area=np.full(len(p), 20.0), camera_names=rig.names,
    )  # fmt: skip
    return rig, blobs.with_undistortion(rig)


def build() -> None:
    """Compile the loop's functions by tracking a short take (their types are those of
    any take's) and matching it from geometry alone."""
    from opticap.correspondence.match import match_take
    from opticap.tracking.track import track_take

    for n_cameras in (2, 4):  # the two-camera rules too
        rig, blobs = _warm_take(n_cameras)
        track_take(blobs, rig, 100.0)
        match_take(blobs, rig)


def build_in_child(timeout_s: float = 600.0) -> bool:
    """Build the loop's compiled functions in a child process if they are not cached;
    whether they are cached afterwards."""
    if is_cached():
        return True
    try:
        subprocess.run(
            [sys.executable, "-c", "from opticap._warmup import build; build()"],
            capture_output=True, timeout=timeout_s, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return False
    return is_cached()
