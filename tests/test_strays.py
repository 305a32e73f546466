"""Ghost and static tracks (:mod:`opticap.tracking.strays`) and their place in the exports."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from opticap.errors import OpticapError
from opticap.model.trajectories import Trajectories
from opticap.outputs.export import ExportSettings, export_trajectories
from opticap.tracking.strays import find_strays

FPS = 100.0


def _subject(n_frames: int = 300, still: bool = False) -> np.ndarray:
    """(F, 5, 3): a rigid cluster of five markers, walking (or standing still), 1 mm noise."""
    rng = np.random.default_rng(0)
    shape = np.array([[0, 0, 1], [0.1, 0, 1], [0, 0.12, 1.1], [0.15, 0.1, 1.2], [0.05, 0.2, 1]])
    walk = np.zeros((n_frames, 1, 3))
    if not still:
        walk[:, 0, 0] = np.linspace(0, 2.0, n_frames)
    return shape[None] + walk + rng.normal(0, 0.001, (n_frames, len(shape), 3))


def _tracks(pos: np.ndarray, n_cameras: np.ndarray | None = None) -> Trajectories:
    ids = [f"T{k + 1:04d}" for k in range(pos.shape[1])]
    ncam = np.full(pos.shape[:2], 4, np.int16) if n_cameras is None else n_cameras
    ncam = np.where(np.isfinite(pos[..., 0]), ncam, 0).astype(np.int16)
    return Trajectories.from_positions(pos, ids, FPS, n_cameras=ncam)


def test_a_lamp_that_sits_still_away_from_the_subject_is_static() -> None:
    lamp = np.array([2.5, 1.5, 2.0]) + np.random.default_rng(1).normal(0, 0.0005, (300, 1, 3))
    strays = find_strays(_tracks(np.concatenate([_subject(), lamp], axis=1)), 4)
    assert [(s.track, s.kind) for s in strays] == [("T0006", "static")]


def test_a_subject_standing_still_is_not_static() -> None:
    assert find_strays(_tracks(_subject(still=True)), 4) == []


def test_a_short_two_camera_point_without_neighbours_is_a_ghost() -> None:
    pos = np.concatenate([_subject(), np.full((300, 2, 3), np.nan)], axis=1)
    ncam = np.full(pos.shape[:2], 4)
    rng = np.random.default_rng(2)
    # A ghost: 40 frames by two cameras, wandering near the subject.
    pos[100:140, 5] = pos[100:140, 0] + [0.2, 0, 0] + np.cumsum(rng.normal(0, 0.01, (40, 3)), 0)
    ncam[100:140, 5] = 2
    # A real marker seen by two cameras for 40 frames: steady beside its neighbours.
    pos[100:140, 6] = pos[100:140, 1] + [0, 0.05, 0]
    ncam[100:140, 6] = 2
    strays = find_strays(_tracks(pos, ncam), 4)
    assert [(s.track, s.kind) for s in strays] == [("T0006", "ghost")]
    # Two cameras see every point as a pair: no ghost is told from a marker.
    assert find_strays(_tracks(pos, ncam), 2) == []
    # A track a marker set named is the subject's.
    named = _tracks(pos, ncam).rename({"T0006": "LASI"})
    assert find_strays(named, 4) == []


def test_a_short_track_that_keeps_no_distance_is_a_ghost_in_any_rig() -> None:
    """A track of 0.15 s that hops from marker to marker (a fast limb's leapfrog:
    four cameras saw each point) has no steady neighbour; one as short beside its
    segment has. Two cameras or four, the hopping one is a ghost."""
    pos = np.concatenate([_subject(), np.full((300, 2, 3), np.nan)], axis=1)
    hops = np.arange(100, 115)
    pos[hops, 5] = pos[hops, np.array([0, 2, 3])[hops % 3]] + [0.002, 0, 0]  # 0, 2, 3 in turn
    pos[hops, 6] = pos[hops, 1] + [0, 0.05, 0]
    for n_cameras in (2, 4):
        strays = find_strays(_tracks(pos), n_cameras)
        assert [(s.track, s.kind) for s in strays] == [("T0006", "ghost")], n_cameras
        assert "no steady neighbour" in strays[0].why


def test_exports_leave_the_strays_out_and_the_record_lists_them(tmp_path: Path) -> None:
    lamp = np.full((300, 1, 3), [2.5, 1.5, 2.0])
    traj = _tracks(np.concatenate([_subject(), lamp], axis=1))
    done = export_trajectories(traj, tmp_path / "a", settings=ExportSettings(formats=("csv-wide",)))
    header = done.files["csv-wide"].read_text().splitlines()[0]
    record = json.loads(done.record.read_text())
    assert "T0005" in header and "T0006" not in header
    assert [s["track"] for s in record["strays"]] == ["T0006"] and not record["strays_written"]
    kept = ExportSettings(formats=("csv-wide",), strays="include")
    done = export_trajectories(traj, tmp_path / "b", settings=kept)
    assert "T0006" in done.files["csv-wide"].read_text().splitlines()[0]


def test_the_strays_setting_is_checked() -> None:
    with pytest.raises(OpticapError, match="strays"):
        ExportSettings(strays="drop")
