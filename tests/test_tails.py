"""A track's last return too short to start a track from is cut (:mod:`opticap.tracking.tails`)."""

from __future__ import annotations

import numpy as np

from opticap.model.trajectories import Status
from opticap.tracking.tails import cut_short_ends


def _table(n_cameras: np.ndarray) -> list[np.ndarray]:
    """A table of (frames, columns) samples: measured where ``n_cameras`` > 0."""
    F, M = n_cameras.shape
    st = np.where(n_cameras > 0, Status.MEASURED, Status.MISSING).astype(np.uint8)
    pos = np.where(n_cameras[..., None] > 0, 1.0, np.nan) * np.ones((F, M, 3))
    res = np.where(n_cameras > 0, 0.1, np.nan)
    return [pos, st, res, res.copy(), n_cameras.astype(np.int16)]


def test_a_short_last_return_and_what_led_to_it_are_cut() -> None:
    ncam = np.zeros((20, 3), int)
    ncam[:10, 0] = 2  # a track: ten frames, one camera for three, two frames, lost
    ncam[10:13, 0] = 1
    ncam[13:15, 0] = 2
    ncam[:10, 1] = 3  # ends on a long run: kept whole
    ncam[10:12, 1] = 1
    ncam[4:6, 2] = 2  # one short run only (the tracker confirmed it): kept
    table = _table(ncam)
    assert cut_short_ends(table) == 5
    pos, st, _, res_mm, n = table
    assert (st[:10, 0] == Status.MEASURED).all() and (st[10:, 0] == Status.MISSING).all()
    assert np.isnan(pos[10:, 0]).all() and (n[10:, 0] == 0).all() and np.isnan(res_mm[10:, 0]).all()
    assert (st[:12, 1] == Status.MEASURED).all()
    assert (st[4:6, 2] == Status.MEASURED).all()


def test_a_last_run_of_three_frames_stays() -> None:
    ncam = np.zeros((20, 1), int)
    ncam[:10, 0] = 2
    ncam[12:15, 0] = 2
    table = _table(ncam)
    assert cut_short_ends(table) == 0
    assert (table[1][12:15, 0] == Status.MEASURED).all()
