"""A track's ends that are not its marker's are cut (:mod:`opticap.tracking.tails`): a last
return too short to start a track from, and a run's edge frames that break its
partners' distances."""

from __future__ import annotations

import numpy as np

from opticap.model.trajectories import Status
from opticap.tracking.tails import cut_short_ends, cut_wrong_edges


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


def _foot(frames: int = 30, rate: float = 25.0, seed: int = 0) -> np.ndarray:
    """(frames, 5, 3): a rigid cluster of five markers 60-140 mm apart swinging
    forward 150 mm a frame, with 0.5 mm of noise."""
    rng = np.random.default_rng(seed)
    body = np.array(
        [[0, 0, 0], [0.13, 0, 0], [0.07, 0.06, 0], [-0.08, 0.02, 0.03], [0.2, 0.03, -0.02]]
    )
    t = np.arange(frames) / rate
    path = np.column_stack([3.75 * t, 0.1 * np.sin(4 * t), 0.05 * t])
    return path[:, None, :] + body[None] + rng.normal(0, 0.0005, (frames, 5, 3))


def test_a_run_that_starts_and_ends_on_a_neighbour_loses_those_frames() -> None:
    truth = _foot()
    ncam = np.full(truth.shape[:2], 3)
    ncam[:3, 0] = ncam[-2:, 0] = 0  # track 0 starts at frame 3 and is lost two before the end
    table = _table(ncam)
    table[0][:] = np.where(ncam[..., None] > 0, truth, np.nan)
    clean = [a.copy() for a in table]
    assert cut_wrong_edges(clean, 25.0) == 0  # a rigid cluster, every track its own
    # Track 0 took marker 1's points for its first two frames, and marker 3's
    # for its last one (the leapfrog of a fast limb at 25 fps).
    table[0][3:5, 0] = truth[3:5, 1]
    table[0][-3, 0] = truth[-3, 3]
    assert cut_wrong_edges(table, 25.0) == 3
    st = table[1]
    assert (st[3:5, 0] == Status.MISSING).all() and st[-3, 0] == Status.MISSING
    assert (st[5:-3, 0] == Status.MEASURED).all() and (st[:, 1:] == Status.MEASURED).all()
    assert np.isnan(table[0][3:5, 0]).all() and (table[4][3:5, 0] == 0).all()


def test_the_takes_first_and_last_frames_are_no_edge() -> None:
    """A track there began or ended with the take: neither started at rest nor lost."""
    truth = _foot()
    table = _table(np.full(truth.shape[:2], 3))
    table[0][:] = truth
    table[0][:2, 0] = truth[:2, 1]
    table[0][-1, 0] = truth[-1, 3]
    assert cut_wrong_edges(table, 25.0) == 0


def test_an_edge_with_too_few_partners_is_left_alone() -> None:
    truth = _foot()[:, :3]  # two partners: three distances are needed to judge
    table = _table(np.full(truth.shape[:2], 3))
    table[0][:] = truth
    table[1][:3, 0] = Status.MISSING
    table[0][3:5, 0] = truth[3:5, 1]
    assert cut_wrong_edges(table, 25.0) == 0
