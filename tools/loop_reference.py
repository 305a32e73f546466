"""Write ``tests/data/loop_reference.npz``: what the per-frame loop gives on small takes.

    .venv/bin/python tools/loop_reference.py

Three short takes of the packaged CMU walk (2, 4 and 8 cameras,
:func:`opticap.synth.observe.real_motion_take`) through
:func:`opticap.correspondence.match.match_take`
(geometry alone) and :func:`opticap.tracking.track.track_take` (the loop with predictions):
each point's frame and blob rows, each track's statuses, camera counts and
positions (float32). ``tests/test_loop_reference.py`` runs the same and compares.
The file was written by the NumPy loop (commit 97e2196) before the loop was
compiled, so that the compiled loop is held to the choices it made; rewrite it
only for a change meant to alter the loop's results, and say so. Choices added
since, that the NumPy loop did not make, are off here (:data:`SINCE_OFF`) and
tested by their own tests.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "data" / "loop_reference.npz"

#: (cameras, rig seed) of the takes, 60 frames each at 100 Hz.
TAKES = ((2, 11), (4, 12), (8, 13))
N_FRAMES = 60


#: Matcher settings the NumPy loop did not have, off: merge ghosts that empty views
#: contradict (#25).
SINCE_OFF = {"contradict_views": 0}
#: ... and the tracker's (the geometric re-identification after the take, the
#: neighbours' check and the coasting rivals in the gate, the short ends and
#: the wrong edges cut).
TRACK_SINCE_OFF = {
    "rejoin_s": 0.0,
    "neighbours": False,
    "coasting_rivals": False,
    "cut_short_ends": False,
    "cut_wrong_edges": False,
}


def loop_results() -> dict[str, np.ndarray]:
    """The arrays the file holds, from the code on ``sys.path``."""
    from opticap.correspondence.match import MatchSettings, match_take
    from opticap.synth.observe import real_motion_take
    from opticap.tracking.track import TrackSettings, track_take

    out: dict[str, np.ndarray] = {}
    settings = MatchSettings(**SINCE_OFF)
    for n_cam, seed in TAKES:
        rig, obs = real_motion_take(n_cam, N_FRAMES, seed=seed)
        points = match_take(obs.blobs, rig, settings)
        tracks = track_take(
            obs.blobs, rig, 100.0, TrackSettings(**TRACK_SINCE_OFF), match_settings=settings
        )
        key = f"c{n_cam}"
        out[f"{key}_match_frame"] = points.frame.astype(np.int32)
        out[f"{key}_match_rows"] = points.blob_rows.astype(np.int32)
        out[f"{key}_track_status"] = tracks.status.astype(np.uint8)
        out[f"{key}_track_ncam"] = tracks.n_cameras.astype(np.int8)
        out[f"{key}_track_xyz"] = tracks.positions.astype(np.float32)
    return out


def main() -> None:
    sys.path.insert(0, str(ROOT / "src"))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(OUT, **loop_results())
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
