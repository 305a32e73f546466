"""Tests of the Points table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from opticap.errors import DataFileError
from opticap.model.blobs import Blobs
from opticap.model.points import POINTS_FORMAT_VERSION, PointFlag, Points

NAMES = ("cam1", "cam2", "cam10")


def sample() -> Points:
    return Points(
        frame=[2, 0, 2, 1],
        points_world=[[0.0, 0.0, 1.0], [0.1, 0.2, 0.3], [1.0, 1.0, 1.0], [0.5, 0.5, 0.5]],
        residual_px=[0.1, 0.2, np.nan, 0.4],
        residual_mm=[1.0, 2.0, 3.0, np.nan],
        blob_rows=[[4, 5, -1], [0, 1, 2], [6, -1, 7], [-1, 3, -1]],
        flags=[0, PointFlag.NEAR_BASELINE, 0, PointFlag.FROM_MERGED],
        camera_names=NAMES,
        metadata={"stage": "test"},
    )


def assert_same(a: Points, b: Points) -> None:
    assert a.camera_names == b.camera_names
    for key in Points._COLUMNS:
        va, vb = getattr(a, key), getattr(b, key)
        assert va.dtype == vb.dtype and va.shape == vb.shape, key
        np.testing.assert_array_equal(va, vb, err_msg=key)


def test_construction_sorts_by_frame_and_derives_n_cameras() -> None:
    p = sample()
    assert p.frame.tolist() == [0, 1, 2, 2]
    assert p.points_world[2].tolist() == [0.0, 0.0, 1.0]  # stable within frame 2
    assert p.n_cameras.tolist() == [3, 1, 2, 2]
    assert p.blob_rows.dtype == np.int64 and p.blob_rows.shape == (4, 3)
    assert p.n_cameras.dtype == np.int16 and p.flags.dtype == np.uint8
    assert p.blob_rows_of("cam10").tolist() == [2, -1, -1, 7]
    with pytest.raises(ValueError):
        p.points_world[0, 0] = 5.0


@pytest.mark.parametrize(
    ("changes", "column"),
    [
        ({"points_world": [[0, 0, np.nan]]}, "points_world"),
        ({"points_world": [[0, 0]]}, "points_world"),
        ({"blob_rows": [[0, 1]]}, "blob_rows"),
        ({"blob_rows": [[0, -2, 1]]}, "blob_rows"),
        ({"n_cameras": [2]}, "n_cameras"),  # blob_rows record 3
        ({"residual_px": [-1.0]}, "residual_px"),
        ({"flags": [8]}, "flags"),
        ({"frame": [-3]}, "frame"),
    ],
)
def test_validation_names_the_column(changes: dict[str, object], column: str) -> None:
    args: dict[str, object] = {
        "frame": [0],
        "points_world": [[0.0, 0.0, 1.0]],
        "blob_rows": [[0, 1, 2]],
        "camera_names": NAMES,
    }
    args.update(changes)
    with pytest.raises(ValueError, match=f"column '{column}'"):
        Points(**args)  # type: ignore[arg-type]


def test_n_cameras_without_blob_rows_is_free() -> None:
    p = Points(frame=[0], points_world=[[0, 0, 1]], n_cameras=[4], camera_names=NAMES)
    assert p.n_cameras.tolist() == [4] and p.blob_rows.tolist() == [[-1, -1, -1]]


def test_empty_keeps_shapes(tmp_path: Path) -> None:
    e = Points.empty(NAMES)
    assert e.points_world.shape == (0, 3) and e.blob_rows.shape == (0, 3)
    assert len(e.frames) == 0 and len(e.for_frame(0)) == 0
    back = Points.load(e.save(tmp_path / "e.npz"))
    assert_same(back, e)


def test_frame_access_select_concat() -> None:
    p = sample()
    assert p.for_frame(2).residual_mm.tolist() == [1.0, 3.0]
    assert [(f, len(t)) for f, t in p.iter_frames()] == [(0, 1), (1, 1), (2, 2)]
    assert p.frame_rows(5) == slice(4, 4)
    assert p.select(p.n_cameras >= 2).frame.tolist() == [0, 2, 2]
    other = Points(
        frame=[1],
        points_world=[[9.0, 9.0, 9.0]],
        blob_rows=[[8, 9]],
        camera_names=("cam10", "side"),
    )
    c = Points.concat([p, other])
    assert c.camera_names == ("cam1", "cam2", "cam10", "side")
    assert c.frame.tolist() == [0, 1, 1, 2, 2]
    assert c.blob_rows[2].tolist() == [-1, -1, 8, 9]  # remapped by name
    assert c.blob_rows[1].tolist() == [-1, 3, -1, -1]
    with pytest.raises(ValueError, match="no tables"):
        Points.concat([])


def test_npz_round_trip_and_errors(tmp_path: Path) -> None:
    p = sample()
    path = p.save(tmp_path / "take.points.npz")
    assert [f.name for f in tmp_path.iterdir()] == ["take.points.npz"]
    back = Points.load(path)
    assert_same(back, p)
    assert back.metadata == {"stage": "test"}
    blobs = Blobs.empty(NAMES).save(tmp_path / "b.npz")
    with pytest.raises(DataFileError, match="'blobs' file, not a points file"):
        Points.load(blobs)
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["format_version"] = np.array(POINTS_FORMAT_VERSION + 1)
    with open(tmp_path / "new.npz", "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(DataFileError, match="newer"):
        Points.load(tmp_path / "new.npz")
    arrays["format_version"] = np.array(1)
    arrays["blob_rows"] = arrays["blob_rows"][:, :2]
    with open(tmp_path / "bad.npz", "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(DataFileError, match="column 'blob_rows'"):
        Points.load(tmp_path / "bad.npz")


def test_csv_export(tmp_path: Path) -> None:
    path = sample().to_csv(tmp_path / "p.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "frame,x,y,z,residual_px,n_cameras"
    assert lines[1] == "0,0.1,0.2,0.3,0.2,3"
    assert lines[3] == "2,0.0,0.0,1.0,0.1,2"
    assert lines[4] == "2,1.0,1.0,1.0,,2"  # NaN residual is an empty field
    with pytest.raises(ValueError, match="unknown"):
        sample().to_csv(tmp_path / "q.csv", columns=("frame", "w"))


def test_check_blob_rows_against_blobs() -> None:
    blobs = Blobs(
        frame=[0, 0, 1, 1],
        camera=[0, 1, 0, 1],
        x=[1.0, 2.0, 3.0, 4.0],
        y=[1.0, 2.0, 3.0, 4.0],
        camera_names=("a", "b"),
    )
    good = Points(
        frame=[0, 1],
        points_world=[[0, 0, 1], [0, 0, 1]],
        blob_rows=[[0, 1], [2, 3]],
        camera_names=("a", "b"),
    )
    good.check_blob_rows(blobs)
    # Camera order of the points differs from the blobs': still checked by name.
    swapped = Points(
        frame=[0], points_world=[[0, 0, 1]], blob_rows=[[1, 0]], camera_names=("b", "a")
    )
    swapped.check_blob_rows(blobs)
    wrong_frame = Points(
        frame=[1], points_world=[[0, 0, 1]], blob_rows=[[0, -1]], camera_names=("a", "b")
    )
    with pytest.raises(ValueError, match="another frame"):
        wrong_frame.check_blob_rows(blobs)
    wrong_cam = Points(
        frame=[0], points_world=[[0, 0, 1]], blob_rows=[[1, -1]], camera_names=("a", "b")
    )
    with pytest.raises(ValueError, match="another camera"):
        wrong_cam.check_blob_rows(blobs)
    beyond = Points(
        frame=[0], points_world=[[0, 0, 1]], blob_rows=[[9, -1]], camera_names=("a", "b")
    )
    with pytest.raises(ValueError, match="beyond"):
        beyond.check_blob_rows(blobs)
