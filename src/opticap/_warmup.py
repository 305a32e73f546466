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


def build() -> None:
    """Compile the loop's functions by tracking a short rendered take (their types
    are those of any take's) and matching it from geometry alone."""
    from opticap.correspondence.match import match_take
    from opticap.synth.observe import real_motion_take
    from opticap.tracking.track import track_take

    for n_cameras in (2, 4):  # the two-camera rules too
        rig, obs = real_motion_take(n_cameras, 40, seed=1)
        track_take(obs.blobs, rig, 100.0)
        match_take(obs.blobs, rig)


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
