"""Tests of the Blobs table: construction, frame index, NPZ and CSV files, undistortion."""

from __future__ import annotations

import gzip
import itertools
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from opticap.errors import DataFileError, OpticapError
from opticap.fileio import natural_key
from opticap.model.blobs import BLOBS_FORMAT_VERSION, BlobFlag, Blobs, FrameIndex

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BTS = SHARED / "bts-gait9-7cam-ir"


def small() -> Blobs:
    """Three cameras, frames 0, 1 and 3, rows given out of order."""
    return Blobs(
        frame=[1, 0, 0, 3, 0, 1],
        camera=[0, 2, 0, 1, 0, 0],
        x=[10.0, 20.0, 30.0, 40.0, 50.0, 60.0],
        y=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        area=[5.0, 6.0, 7.0, np.nan, 9.0, 10.0],
        count=[1, 1, 2, 1, 1, 1],
        flags=[0, 0, BlobFlag.MERGED, BlobFlag.AT_BORDER, 0, 0],
        camera_names=("cam1", "cam2", "cam10"),
        metadata={"source": "test", "threshold": np.float32(0.5), "n": np.int64(3)},
    )


def assert_same(a: Blobs, b: Blobs) -> None:
    assert a.camera_names == b.camera_names
    for key in Blobs._COLUMNS:
        va, vb = getattr(a, key), getattr(b, key)
        assert va.dtype == vb.dtype, key
        np.testing.assert_array_equal(va, vb, err_msg=key)


# ---------------------------------------------------------------------------- construction


def test_rows_sorted_stably_and_dtypes() -> None:
    b = small()
    assert b.frame.tolist() == [0, 0, 0, 1, 1, 3]
    assert b.camera.tolist() == [0, 0, 2, 0, 0, 1]
    # Detection order within (frame 0, cam1) and (frame 1, cam1) is kept.
    assert b.x.tolist() == [30.0, 50.0, 20.0, 10.0, 60.0, 40.0]
    assert (b.frame.dtype, b.camera.dtype, b.x.dtype, b.xu.dtype) == (
        np.int64,
        np.int16,
        np.float64,
        np.float64,
    )
    assert (b.area.dtype, b.count.dtype, b.flags.dtype) == (np.float32, np.uint8, np.uint8)
    assert np.all(np.isnan(b.xu)) and np.all(np.isnan(b.yu))
    assert b.metadata == {"source": "test", "threshold": 0.5, "n": 3}
    assert len(b) == 6 and b.frames.tolist() == [0, 1, 3]


def test_table_is_immutable() -> None:
    b = small()
    with pytest.raises(ValueError):
        b.x[0] = 1.0
    with pytest.raises(AttributeError):
        b.x = np.zeros(6)  # type: ignore[misc]
    # The caller's arrays are copied: changing them later does not change the table.
    x = np.array([1.0, 2.0])
    c = Blobs(frame=[0, 0], camera=[0, 0], x=x, y=[0.0, 0.0], camera_names=["a"])
    x[0] = 99.0
    assert c.x[0] == 1.0


@pytest.mark.parametrize(
    ("changes", "column"),
    [
        ({"x": [1.0, 2.0]}, "x"),
        ({"x": [1.0, np.nan, 3.0]}, "x"),
        ({"y": [1.0, np.inf, 3.0]}, "y"),
        ({"camera": [0, 2, 0]}, "camera"),
        ({"camera": [0, -1, 0]}, "camera"),
        ({"frame": [0, -1, 2]}, "frame"),
        ({"frame": [0.5, 1, 2]}, "frame"),
        ({"flags": [0, 16, 0]}, "flags"),
        ({"count": [1, 300, 1]}, "count"),
        ({"area": [1.0, -2.0, 1.0]}, "area"),
        ({"xu": [1.0, 2.0, 3.0], "yu": [1.0, np.nan, 3.0]}, "yu"),
        ({"x": ["a", "b", "c"]}, "x"),
    ],
)
def test_validation_names_the_column(changes: dict[str, object], column: str) -> None:
    args: dict[str, object] = {
        "frame": [0, 1, 2],
        "camera": [0, 1, 0],
        "x": [1.0, 2.0, 3.0],
        "y": [1.0, 2.0, 3.0],
        "camera_names": ("a", "b"),
    }
    args.update(changes)
    with pytest.raises(ValueError, match=f"column '{column}'"):
        Blobs(**args)  # type: ignore[arg-type]


def test_camera_names_validated() -> None:
    with pytest.raises(ValueError, match="unique"):
        Blobs.empty(("a", "a"))
    with pytest.raises(ValueError, match="non-empty"):
        Blobs.empty(("a", ""))
    with pytest.raises(TypeError, match="sequence of names"):
        Blobs.empty("cam1")


def test_empty_keeps_shapes_and_dtypes(tmp_path: Path) -> None:
    e = Blobs.empty(("cam1", "cam2"))
    assert len(e) == 0 and e.frames.shape == (0,) and e.xy_px.shape == (0, 2)
    assert e.camera.dtype == np.int16 and e.area.dtype == np.float32
    assert list(e.frame_slices()) == [] and len(e.for_frame(3)) == 0
    assert e.counts_per_camera() == {"cam1": 0, "cam2": 0}
    assert_same(Blobs.load(e.save(tmp_path / "e.npz")), e)
    e.to_csv(tmp_path / "e.csv")
    assert_same(Blobs.from_csv(tmp_path / "e.csv", camera_names=("cam1", "cam2")), e)


def test_natural_key() -> None:
    names = ["cam10", "cam2", "Cam1", "cam1", "side", "cam02"]
    assert sorted(names, key=natural_key) == ["Cam1", "cam1", "cam02", "cam2", "cam10", "side"]


# ---------------------------------------------------------------------------- access


def test_frame_index_and_per_frame_access() -> None:
    b = small()
    seen = []
    for frame, rows in b.frame_slices():
        assert np.all(b.frame[rows] == frame)
        seen.extend(range(rows.start, rows.stop))
    assert seen == list(range(len(b)))
    assert b.frame_rows(1) == slice(3, 5)
    assert b.frame_rows(2) == slice(5, 5)  # no rows, at the right place
    assert b.for_frame(0).x.tolist() == [30.0, 50.0, 20.0]
    assert len(b.for_frame(99)) == 0
    assert b.for_frames(1, 4).frame.tolist() == [1, 1, 3]
    assert [(f, len(t)) for f, t in b.iter_frames()] == [(0, 3), (1, 2), (3, 1)]
    assert b.rows_for(0, "cam10") == slice(2, 3)
    assert b.rows_for(0, "cam2") == slice(2, 2)
    idx = FrameIndex(b.frame)
    assert 3 in idx and 2 not in idx and len(idx) == 3
    with pytest.raises(ValueError, match="sorted"):
        FrameIndex(np.array([2, 1]))


def test_select_and_for_camera_keep_identity() -> None:
    b = small()
    cam10 = b.for_camera("cam10")
    assert cam10.camera_names == b.camera_names  # indices stay valid after the filter
    assert cam10.camera_of_rows.tolist() == ["cam10"] and cam10.x.tolist() == [20.0]
    picked = b.select(np.array([5, 0, 0]))  # row numbers: table order, each once
    assert picked.x.tolist() == [30.0, 40.0]
    assert b.select(b.x > 35).x.tolist() == [50.0, 60.0, 40.0]
    assert len(b.select(np.zeros(0, dtype=np.int64))) == 0
    with pytest.raises(ValueError, match="shape"):
        b.select(np.ones(3, dtype=bool))
    with pytest.raises(IndexError):
        b.select([6])
    with pytest.raises(ValueError, match="cam9"):
        b.for_camera("cam9")


def test_concat_matches_cameras_by_name() -> None:
    a = Blobs(frame=[1], camera=[0], x=[1.0], y=[1.0], camera_names=("left", "right"))
    b = Blobs(
        frame=[0, 1], camera=[0, 1], x=[2.0, 3.0], y=[2.0, 3.0], camera_names=("right", "top")
    )
    c = Blobs.concat([a, b])
    assert c.camera_names == ("left", "right", "top")
    assert c.frame.tolist() == [0, 1, 1]
    assert c.camera_of_rows.tolist() == ["right", "left", "top"]
    assert c.x.tolist() == [2.0, 1.0, 3.0]
    d = Blobs.concat([a, b], camera_names=("top", "right", "left"))
    assert d.camera_of_rows.tolist() == ["right", "top", "left"]
    with pytest.raises(ValueError, match="lacks 'left'"):
        Blobs.concat([a], camera_names=("right",))
    assert len(Blobs.concat([], camera_names=("a",))) == 0


def test_replace_validates() -> None:
    b = small()
    r = b.replace(flags=np.full(6, BlobFlag.MASKED))
    assert np.all(r.flags == 8) and np.all(b.flags != 8)
    with pytest.raises(ValueError, match="column 'x'"):
        b.replace(x=np.full(6, np.nan))


# ---------------------------------------------------------------------------- NPZ


def test_npz_round_trip_is_exact_and_atomic(tmp_path: Path) -> None:
    b = small().replace(xu=np.arange(6.0), yu=np.arange(6.0) * 2)
    path = b.save(tmp_path / "take.blobs.npz")
    assert path == tmp_path / "take.blobs.npz"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.blobs.npz"]  # no temp file left
    c = Blobs.load(path)
    assert_same(c, b)
    assert c.metadata == b.metadata
    with np.load(path) as npz:
        assert str(npz["opticap_format"]) == "blobs"
        assert int(npz["format_version"]) == BLOBS_FORMAT_VERSION


def _write_npz(path: Path, **arrays: np.ndarray) -> Path:
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def _good_arrays() -> dict[str, np.ndarray]:
    b = small()
    arrays = {key: getattr(b, key) for key in Blobs._COLUMNS}
    arrays["camera_names"] = np.array(b.camera_names)
    arrays["opticap_format"] = np.array("blobs")
    arrays["format_version"] = np.array(1)
    return arrays


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda a: a.pop("opticap_format"), "not an opticap blobs file"),
        (lambda a: a.update(opticap_format=np.array("points")), "'points' file, not a blobs"),
        (lambda a: a.update(format_version=np.array(BLOBS_FORMAT_VERSION + 1)), "newer"),
        (lambda a: a.pop("y"), "column 'y': missing"),
        (lambda a: a.update(x=a["x"][:4]), "column 'x': has 4 rows"),
        (lambda a: a.update(camera=np.array([0, 0, 0, 0, 0, 7])), "column 'camera'"),
        (lambda a: a.update(area=np.array(["a"] * 6)), "column 'area'"),
        (lambda a: a.update(camera_names=np.array([1, 2, 3])), "column 'camera_names'"),
    ],
)
def test_bad_npz_files(tmp_path: Path, mutate: object, message: str) -> None:
    arrays = _good_arrays()
    mutate(arrays)  # type: ignore[operator]
    path = _write_npz(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DataFileError, match=message) as info:
        Blobs.load(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_not_npz_files(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="file not found"):
        Blobs.load(tmp_path / "nope.npz")
    text = tmp_path / "text.npz"
    text.write_text("frame,camera,x,y\n")
    with pytest.raises(DataFileError, match="not an opticap blobs file"):
        Blobs.load(text)
    npy = tmp_path / "a.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(DataFileError, match=r"single \.npy array"):
        Blobs.load(npy)


def test_save_to_missing_folder_is_a_data_file_error(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="cannot write"):
        small().save(tmp_path / "no" / "such" / "b.npz")


# ---------------------------------------------------------------------------- CSV


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_csv_natural_camera_order_and_optional_area(tmp_path: Path) -> None:
    path = write(
        tmp_path / "d.csv",
        "frame,camera,x,y\n2,cam10,1.5,2.5\n0,cam2,3,4\n0,cam10,5,6\n0,cam2,7,8\n",
    )
    b = Blobs.from_csv(path)
    assert b.camera_names == ("cam2", "cam10")
    assert b.frame.tolist() == [0, 0, 0, 2]
    assert b.camera_of_rows.tolist() == ["cam2", "cam2", "cam10", "cam10"]
    assert b.x.tolist() == [3.0, 7.0, 5.0, 1.5]  # file order kept within a camera and frame
    assert np.all(np.isnan(b.area)) and b.metadata["source"] == "d.csv"
    given = Blobs.from_csv(path, camera_names=("cam10", "cam2", "cam3"))
    assert given.camera_names == ("cam10", "cam2", "cam3")
    assert given.camera_of_rows.tolist() == ["cam10", "cam2", "cam2", "cam10"]


def test_csv_columns_in_any_order_quoted_blank_lines_crlf(tmp_path: Path) -> None:
    path = tmp_path / "d.csv"
    path.write_bytes(
        b'y,x,camera,frame,area,extra\r\n2,1,"side, left",0,3.5,z\r\n\r\n4,3,top,1,,q\r\n'
    )
    b = Blobs.from_csv(path)
    assert b.camera_names == ("side, left", "top")
    assert b.x.tolist() == [1.0, 3.0] and b.y.tolist() == [2.0, 4.0]
    assert b.area[0] == np.float32(3.5) and np.isnan(b.area[1])
    out = b.to_csv(tmp_path / "out.csv")
    assert_same(Blobs.from_csv(out), b)


def test_csv_round_trip_all_columns_gzip(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 500
    xu = np.where(rng.random(n) < 0.1, np.nan, rng.uniform(0, 640, n))
    b = Blobs(
        frame=rng.integers(0, 50, n),
        camera=rng.integers(0, 3, n),
        x=rng.uniform(0, 640, n),
        y=rng.uniform(0, 480, n),
        xu=xu,
        yu=np.where(np.isnan(xu), np.nan, rng.uniform(0, 480, n)),
        area=rng.uniform(1, 50, n).astype(np.float32),
        count=rng.integers(1, 3, n),
        flags=rng.integers(0, 16, n),
        camera_names=("cam1", "cam2", "cam10"),
    )
    path = b.to_csv(
        tmp_path / "all.csv.gz",
        columns=("frame", "camera", "x", "y", "area", "xu", "yu", "count", "flags"),
    )
    assert gzip.decompress(path.read_bytes()).startswith(
        b"frame,camera,x,y,area,xu,yu,count,flags\n"
    )
    c = Blobs.from_csv(path, camera_names=b.camera_names)
    assert_same(c, b)  # bit-exact, NaN included
    assert [p.name for p in tmp_path.iterdir()] == ["all.csv.gz"]
    with pytest.raises(ValueError, match="unknown"):
        b.to_csv(tmp_path / "x.csv", columns=("frame", "camera", "x", "y", "speed"))
    with pytest.raises(ValueError, match="must include"):
        b.to_csv(tmp_path / "x.csv", columns=("frame", "x", "y"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("frame,camera,x\n0,a,1\n", "line 1: header lacks column 'y'"),
        ("frame,camera,x,y,x\n", "repeated column"),
        ("", "empty file"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,1\n", "line 3: expected 4 fields, got 3"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,1,2,5\n", "line 3: expected 4 fields, got 5"),
        ("frame,camera,x,y\n0,a,1,2\n\n1,a,abc,2\n", "line 4, column 'x': 'abc' is not a number"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,,2\n", "line 3, column 'x': empty"),
        (
            "frame,camera,x,y\n0,a,1,2\n1.5,a,1,2\n",
            "line 3, column 'frame': '1.5' is not an integer",
        ),
        ("frame,camera,x,y\n0,a,1,2\n-1,a,1,2\n", "line 3, column 'frame': negative"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,1,nan\n", "line 3, column 'y': 'nan' is not finite"),
        ("frame,camera,x,y\n0,a,1,2\n1, ,1,2\n", "line 3, column 'camera': empty camera name"),
        ("frame,camera,x,y,area\n0,a,1,2,-3\n", "line 2, column 'area': negative"),
        ("frame,camera,x,y,flags\n0,a,1,2,0\n0,a,1,2,64\n", "line 3, column 'flags': invalid"),
        ('frame,camera,x,y\n0,"a,b",1,2\n1,a,1\n', "line 3: expected 4 fields, got 3"),
    ],
)
def test_bad_csv_rows(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path / "bad.csv", text)
    with pytest.raises(DataFileError, match=message) as info:
        Blobs.from_csv(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_csv_unknown_camera_names_row(tmp_path: Path) -> None:
    path = write(tmp_path / "d.csv", "frame,camera,x,y\n0,cam1,1,2\n0,cam3,1,2\n")
    with pytest.raises(DataFileError, match="line 3, column 'camera': camera 'cam3' is not in"):
        Blobs.from_csv(path, camera_names=("cam1", "cam2"))
    with pytest.raises(DataFileError, match="file not found"):
        Blobs.from_csv(tmp_path / "none.csv")


# ---------------------------------------------------------------------------- undistortion


class FakeCamera:
    """Ideal pixels by OpenCV, independent of opticap.model.camera."""

    def __init__(self, K: np.ndarray, dist: np.ndarray) -> None:
        self.K, self.dist = K, dist

    def undistort_px(self, xy_px: np.ndarray) -> np.ndarray:
        pts = np.asarray(xy_px, dtype=np.float64).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
        return cv2.undistortPoints(pts, self.K, self.dist, None, self.K, criteria=crit).reshape(
            -1, 2
        )


def test_with_undistortion_matches_cameras_by_name() -> None:
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    shift = {"cam1": 0.0, "cam2": 100.0, "cam10": -50.0}
    rig = {
        name: FakeCamera(K + np.array([[0, 0, s], [0, 0, 0], [0, 0, 0]]), np.zeros(5))
        for name, s in shift.items()
    }
    b = small().with_undistortion(rig)
    # With no distortion, undistorted = K' K^-1 x: only the principal point differs (by 0 here).
    np.testing.assert_allclose(b.xu, b.x, atol=1e-9)
    np.testing.assert_allclose(b.yu, b.y, atol=1e-9)
    dist = np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    rig2 = {name: FakeCamera(K, dist * (1 + i)) for i, name in enumerate(["cam10", "cam2", "cam1"])}
    u = small().with_undistortion(rig2)
    for name, cam in rig2.items():
        rows = u.camera_of_rows == name
        np.testing.assert_allclose(u.xy_ideal_px[rows], cam.undistort_px(u.xy_px[rows]), atol=1e-9)
    assert not np.allclose(u.xu, u.x)


def test_with_undistortion_names_missing_camera() -> None:
    rig = {"cam1": FakeCamera(np.eye(3), np.zeros(5))}
    with pytest.raises(OpticapError, match="camera 'cam2' of the blobs is not in the rig"):
        small().with_undistortion(rig)
    # Cameras without rows need not be in the rig.
    only_cam1 = small().for_camera("cam1").with_undistortion(rig)
    assert np.all(np.isfinite(only_cam1.xu))


# ---------------------------------------------------------------------------- real data

needs_bts = pytest.mark.skipif(
    not (BTS / "detections.csv.gz").is_file(), reason=f"real BTS data not found in {BTS}"
)


@pytest.fixture(scope="module")
def bts_blobs() -> tuple[Blobs, float]:
    if not (BTS / "detections.csv.gz").is_file():
        pytest.skip(f"real BTS data not found in {BTS}")
    start = time.process_time()  # CPU time: robust to other jobs on the machine
    blobs = Blobs.from_csv(BTS / "detections.csv.gz")
    return blobs, time.process_time() - start


@needs_bts
def test_bts_detections_load_fast_with_right_counts(bts_blobs: tuple[Blobs, float]) -> None:
    blobs, seconds = bts_blobs
    assert seconds < 2.0, f"loading took {seconds:.2f} s of CPU"
    assert len(blobs) == 203_944
    assert blobs.camera_names == tuple(f"cam{i}" for i in range(1, 8))
    assert len(blobs.frames) == 1686 and blobs.frames[0] == 0 and blobs.frames[-1] == 1685
    assert blobs.counts_per_camera()["cam3"] == 33_320
    assert 0 <= blobs.x.min() and blobs.x.max() < 512 and 0 <= blobs.y.min() and blobs.y.max() < 384
    # Per-frame access over the whole take visits every row once.
    assert sum(len(t) for _, t in blobs.iter_frames()) == len(blobs)


@needs_bts
def test_bts_undistortion_with_the_real_rig(bts_blobs: tuple[Blobs, float]) -> None:
    from scipy.spatial import cKDTree

    from opticap.io.rigfile import load_rig

    blobs = bts_blobs[0]
    rig = load_rig(BTS / "calibration.toml")
    u = blobs.with_undistortion(rig)
    assert np.all(np.isfinite(u.xu))
    vendor = np.load(BTS / "vendor3d.npz")["xyz_m"]  # (tracks, frames, 3)
    for name in rig.names:
        cam = rig[name]
        rows = u.camera_of_rows == name
        # Against OpenCV's own undistortion with this camera's K and distortion.
        ref = FakeCamera(cam.K, cam.dist).undistort_px(u.xy_px[rows][::50])
        np.testing.assert_allclose(u.xy_ideal_px[rows][::50], ref, atol=1e-6)
        # The vendor's 3D markers, projected without distortion, land on undistorted blobs.
        mine = u.for_camera(name)
        near = []
        for f in range(0, 1686, 25):
            P = vendor[:, f][np.isfinite(vendor[:, f, 0])]
            q = mine.xy_ideal_px[mine.frame_rows(f)]
            if len(P) and len(q):
                d, _ = cKDTree(q).query(cam.project_ideal(P))
                near.append(d)
        d = np.concatenate(near)
        assert np.median(d[d < 3.0]) < 0.5, name  # px
        assert np.mean(d < 1.0) > 0.4, name


def test_csv_read_in_blocks_is_the_same_table(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A long take's file is parsed a block of lines at a time (its text and fields
    never all held); blocks of 3 lines give the table one block does, and errors
    name the file's own line."""
    import opticap.model.blobs_csv as blobs_csv

    text = "frame,camera,x,y,area\n" + "".join(
        f"{f},cam{1 + (k % 3) * 5},{10.0 + k},{20.5 + f},{4 + k % 2}\n"
        for f in range(4)
        for k in range(5)
    )
    path = tmp_path / "take.csv.gz"
    path.write_bytes(gzip.compress(text.encode()))
    whole = Blobs.from_csv(path)
    monkeypatch.setattr(blobs_csv, "CSV_BLOCK_LINES", 3)
    parts = Blobs.from_csv(path)
    assert parts.camera_names == whole.camera_names == ("cam1", "cam6", "cam11")
    for name in ("frame", "camera", "x", "y", "area"):
        assert np.array_equal(getattr(parts, name), getattr(whole, name))
    bad = tmp_path / "bad.csv"
    bad.write_text(text.replace("2,cam6,11.0", "2,cam6,eleven"))
    with pytest.raises(DataFileError, match="line 13, column 'x'"):  # in the fifth block
        Blobs.from_csv(bad)
    with pytest.raises(DataFileError, match="line 3, column 'camera'"):  # cam6's first line
        Blobs.from_csv(path, camera_names=("cam1", "cam11"))


def test_csv_broken_gzip_and_non_utf8_are_one_clear_error(tmp_path: Path) -> None:
    broken = tmp_path / "broken.csv.gz"
    broken.write_bytes(gzip.compress(b"frame,camera,x,y\n" + b"0,cam1,1,2\n" * 2000)[:-30])
    with pytest.raises(DataFileError, match="broken gzip file"):
        Blobs.from_csv(broken)
    latin = tmp_path / "latin.csv"
    latin.write_bytes("frame,camera,x,y\n0,cäm1,1,2\n".encode("latin-1"))
    with pytest.raises(DataFileError, match="not UTF-8"):
        Blobs.from_csv(latin)


def test_csv_streamed_as_whole_frames(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """iter_csv gives a long file as tables of whole frames in order (a frame split
    across blocks waits for the next), the same rows as the whole file; a file of
    several blocks out of frame order, or with a camera the order lacks, is one
    clear error naming its line."""
    import opticap.model.blobs_csv as blobs_csv

    text = "frame,camera,x,y,area\n" + "".join(
        f"{f},cam{1 + (k % 3) * 5},{10.0 + k},{20.5 + f},{4 + k % 2}\n"
        for f in range(6)
        for k in range(5)
    )
    path = tmp_path / "take.csv.gz"
    path.write_bytes(gzip.compress(text.encode()))
    whole = Blobs.from_csv(path)
    order = ("cam1", "cam6", "cam11")
    monkeypatch.setattr(blobs_csv, "CSV_BLOCK_LINES", 7)  # frames cut across blocks
    chunks = list(Blobs.iter_csv(path, order))
    assert len(chunks) > 2
    for a, b in itertools.pairwise(chunks):
        assert a.frame.max() < b.frame.min()  # whole frames, in order
    joined = Blobs.concat(chunks, camera_names=order)
    for name in ("frame", "camera", "x", "y", "area"):
        assert np.array_equal(getattr(joined, name), getattr(whole, name))
    lines = text.splitlines(keepends=True)
    shuffled = tmp_path / "shuffled.csv"
    shuffled.write_text(lines[0] + "".join(lines[21:]) + "".join(lines[1:21]))
    with pytest.raises(DataFileError, match=r"shuffled.csv: line 12: frame 0 after frame 5"):
        list(Blobs.iter_csv(shuffled, order))
    monkeypatch.setattr(blobs_csv, "CSV_BLOCK_LINES", 500)  # one block: any order
    assert len(Blobs.concat(Blobs.iter_csv(shuffled, order), camera_names=order)) == len(whole)
    with pytest.raises(DataFileError, match="line 3, column 'camera': camera 'cam6'"):
        list(Blobs.iter_csv(path, ("cam1", "cam11")))
    monkeypatch.setattr(blobs_csv, "CSV_BLOCK_LINES", 7)
    read: list[tuple[int, int]] = []
    scan = Blobs.scan_csv(path, lambda stage, done, size: read.append((done, size)))
    assert (scan.n_rows, scan.first_frame, scan.last_frame, scan.streamable) == (30, 0, 5, True)
    assert scan.camera_names == order and len(read) == 5  # one report a block
    assert all(0 < d <= s == path.stat().st_size for d, s in read)
    assert not Blobs.scan_csv(shuffled).streamable


def test_csv_lines_split_from_large_reads(tmp_path: Path) -> None:
    """Lines come from megabyte reads, split: \\n and \\r\\n ends, a line cut between
    two reads, no final line end, a BOM, blank lines; the same table as line by line."""
    rows = [
        f"{f},cam{1 + k % 2},{100.0 + k * 0.125},{200.5 - f}"
        for f in range(30000)
        for k in range(3)
    ]
    text = (
        "\ufeffframe,camera,x,y\r\n" + "\r\n".join(rows[:40000]) + "\n\n" + "\n".join(rows[40000:])
    )
    path = tmp_path / "t.csv"
    path.write_text(text, encoding="utf-8", newline="")
    assert path.stat().st_size > 1 << 21  # more than two reads
    b = Blobs.from_csv(path)
    assert len(b) == len(rows) and b.camera_names == ("cam1", "cam2")
    last = b.for_frame(29999)
    assert sorted(last.x.tolist()) == [100.0, 100.125, 100.25] and last.y[0] == 200.5 - 29999
