"""Tests of Trajectories and Status."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from opticap.errors import DataFileError
from opticap.model.trajectories import TRAJECTORIES_FORMAT_VERSION, Status, Trajectories, track_id


def sample() -> Trajectories:
    """6 frames (take frames 10..15), 3 markers with gaps, statuses and residuals."""
    rng = np.random.default_rng(3)
    pos = rng.normal(size=(6, 3, 3))
    status = np.full((6, 3), Status.MEASURED, dtype=np.uint8)
    status[2:4, 0] = Status.MISSING
    status[5, 0] = Status.PREDICTED
    status[:, 2] = Status.MISSING
    status[1, 2] = Status.FILLED_SPLINE
    pos[status == Status.MISSING] = np.nan
    residual = np.where(status == Status.MEASURED, 0.25, np.nan)
    ncam = np.where(status == Status.MEASURED, 3, 0)
    return Trajectories(
        positions=pos,
        marker_ids=("LASI", "T0002", "RASI"),
        status=status,
        frame_rate=250.0,
        first_frame=10,
        residual_px=residual,
        n_cameras=ncam,
        labelled=[True, False, True],
        metadata={"source": "test"},
    )


def test_shape_time_and_access() -> None:
    t = sample()
    assert (t.n_frames, t.n_markers, len(t)) == (6, 3, 6)
    assert t.frames.tolist() == list(range(10, 16))
    np.testing.assert_allclose(t.times_s, np.arange(10, 16) / 250.0)
    assert t.marker("T0002").shape == (6, 3)
    assert t.status.dtype == np.uint8 and t.n_cameras.dtype == np.int16
    assert t.count_by_status() == {
        "MISSING": 7,
        "MEASURED": 9,
        "PREDICTED": 1,
        "FILLED_SPLINE": 1,
        "FILLED_RIGID": 0,
    }
    with pytest.raises(KeyError, match="no marker 'X'"):
        t.marker("X")
    with pytest.raises(ValueError):
        t.positions[0, 0, 0] = 1.0
    assert t.row_of_frame(12) == 2
    with pytest.raises(IndexError):
        t.row_of_frame(16)
    assert track_id(2) == "T0002"


def test_from_positions_sets_status_and_nan_rows() -> None:
    pos = np.zeros((3, 2, 3))
    pos[1, 0] = np.nan
    pos[2, 1, 2] = np.nan  # one NaN coordinate: the whole sample is missing
    t = Trajectories.from_positions(pos, ["a", "b"], 100.0, labelled=True)
    assert t.status.tolist() == [[1, 1], [0, 1], [1, 0]]
    assert np.isnan(t.positions[2, 1]).all()
    assert t.labelled.tolist() == [True, True]
    assert Trajectories.from_positions(pos, ["a", "b"], 100.0).labelled.tolist() == [False, False]
    e = Trajectories.empty(["a"], 50.0, n_frames=4, first_frame=2)
    assert e.positions.shape == (4, 1, 3) and np.all(e.status == Status.MISSING)
    assert Trajectories.empty(["a"], 50.0).positions.shape == (0, 1, 3)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda v: v["status"].__setitem__((0, 1), Status.MISSING),
            "row 0, marker 'T0002' is MISSING but not NaN",
        ),
        (
            lambda v: v["positions"].__setitem__((0, 1), np.nan),
            "row 0, marker 'T0002' is NaN but not MISSING",
        ),
        (lambda v: v["positions"].__setitem__((0, 1, 1), np.nan), "only some coordinates"),
        (lambda v: v["positions"].__setitem__((0, 1, 1), np.inf), "infinite"),
        (lambda v: v["status"].__setitem__((0, 1), 9), "unknown value 9"),
        (lambda v: v.update(marker_ids=("a", "a", "b")), "unique"),
        (lambda v: v.update(marker_ids=("a", "b")), r"expected shape \(F, 2, 3\)"),
        (lambda v: v.update(residual_px=np.zeros((6, 2))), "residual_px"),
        (lambda v: v.update(n_cameras=-np.ones((6, 3))), "n_cameras"),
        (lambda v: v.update(labelled=[1, 0, 1]), "labelled"),
        (lambda v: v.update(frame_rate=0.0), "frame_rate"),
        (lambda v: v.update(first_frame=-1), "first_frame"),
        (lambda v: v.update(first_frame=1.5), "first_frame"),
    ],
)
def test_invariants_checked(mutate: object, message: str) -> None:
    t = sample()
    values = {
        "positions": t.positions.copy(),
        "marker_ids": t.marker_ids,
        "status": t.status.copy(),
        "frame_rate": t.frame_rate,
        "first_frame": t.first_frame,
        "residual_px": t.residual_px,
        "n_cameras": t.n_cameras,
        "labelled": t.labelled,
    }
    mutate(values)  # type: ignore[operator]
    with pytest.raises(ValueError, match=message):
        Trajectories(**values)  # type: ignore[arg-type]


def test_segments_slice_select_rename() -> None:
    t = sample()
    assert t.segments("LASI") == [(10, 12), (14, 16)]
    assert t.segments("T0002") == [(10, 16)]
    assert t.segments("RASI") == [(11, 12)]
    part = t.slice_frames(12, 15)
    assert part.first_frame == 12 and part.n_frames == 3
    np.testing.assert_array_equal(part.positions, t.positions[2:5])
    assert part.segments("LASI") == [(14, 15)]
    assert t.slice_frames(0, 11).n_frames == 1  # clipped
    assert t.slice_frames(20, 30).positions.shape == (0, 3, 3)
    assert t.slice_frames(*t.segments("LASI")[1]).n_frames == 2
    sel = t.select_markers(["RASI", "LASI"])
    assert sel.marker_ids == ("RASI", "LASI") and sel.labelled.tolist() == [True, True]
    np.testing.assert_array_equal(sel.status[:, 1], t.status[:, 0])
    with pytest.raises(ValueError, match="repeated"):
        t.select_markers(["LASI", "LASI"])
    r = t.rename({"T0002": "RTHI"})
    assert r.marker_ids == ("LASI", "RTHI", "RASI") and r.labelled.tolist() == [True, True, True]
    assert t.rename({"T0002": "X"}, mark_labelled=False).labelled.tolist() == [True, False, True]
    with pytest.raises(ValueError, match="unique"):
        t.rename({"T0002": "LASI"})
    with pytest.raises(KeyError):
        t.rename({"nope": "x"})


def test_npz_round_trip(tmp_path: Path) -> None:
    t = sample()
    path = t.save(tmp_path / "take.traj.npz")
    assert [f.name for f in tmp_path.iterdir()] == ["take.traj.npz"]
    back = Trajectories.load(path)
    for key in ("positions", "status", "residual_px", "n_cameras", "labelled"):
        a, b = getattr(t, key), getattr(back, key)
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert (back.marker_ids, back.frame_rate, back.first_frame) == (t.marker_ids, 250.0, 10)
    assert back.metadata == {"source": "test"}


def test_npz_errors(tmp_path: Path) -> None:
    path = sample().save(tmp_path / "t.npz")
    with np.load(path) as npz:
        arrays = dict(npz)

    def write(name: str, **changes: np.ndarray) -> Path:
        a = dict(arrays)
        a.update(changes)
        out = tmp_path / name
        with open(out, "wb") as f:
            np.savez(f, **a)
        return out

    with pytest.raises(DataFileError, match="newer"):
        Trajectories.load(write("v.npz", format_version=np.array(TRAJECTORIES_FORMAT_VERSION + 1)))
    status = arrays["status"].copy()
    status[0, 1] = 0
    with pytest.raises(DataFileError, match="MISSING but not NaN"):
        Trajectories.load(write("s.npz", status=status))
    with pytest.raises(DataFileError, match="column 'frame_rate'"):
        Trajectories.load(write("r.npz", frame_rate=np.array([250.0, 1.0])))
    with pytest.raises(DataFileError, match="'trajectories' file, not a blobs"):
        from opticap.model.blobs import Blobs

        Blobs.load(path)


def test_long_csv(tmp_path: Path) -> None:
    t = sample()
    path = t.to_csv(tmp_path / "t.csv")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == [
        "frame", "time_s", "marker", "x", "y", "z",
        "residual_px", "residual_mm", "n_cameras", "status",
    ]  # fmt: skip
    assert len(rows) - 1 == int(np.count_nonzero(t.present)) == 11
    first = rows[1]
    assert first[:3] == ["10", "0.04", "LASI"] and first[-1] == "MEASURED"
    assert first[6] == "0.25"
    assert float(first[3]) == t.positions[0, 0, 0]  # full precision
    predicted = [r for r in rows[1:] if r[-1] == "PREDICTED"]
    assert predicted == [predicted[0]] and predicted[0][0] == "15" and predicted[0][6] == ""
    full = t.to_csv(tmp_path / "full.csv", include_missing=True)
    assert len(full.read_text().splitlines()) == 1 + 18
