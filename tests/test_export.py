"""Exports: C3D and TRC read back by ezc3d, py-c3d and opticap; CSV; the JSON record."""

from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from opticap.errors import DataFileError, OpticapError
from opticap.io.axes import rotation_to_up
from opticap.io.c3d import C3D_RESIDUAL_STEP_MM, c3d_camera_masks, read_c3d, write_c3d
from opticap.io.trc import read_trc, write_trc
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs.export import ExportSettings, export_formats, export_trajectories
from opticap.synth.motion import cmu_excerpt
from opticap.synth.rigs import ring_rig

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/data is absent")


def take(n_frames: int = 240, first_frame: int = 30) -> Trajectories:
    """Real motion (the packaged CMU excerpt) with gaps, coasted and filled samples."""
    motion = cmu_excerpt()
    pos = motion.points_world[:240].copy()
    rng = np.random.default_rng(3)
    f, m = pos.shape[:2]
    status = np.where(np.isnan(pos[..., 0]), Status.MISSING, Status.MEASURED).astype(np.uint8)
    status[40:50, 2] = Status.MISSING
    status[60:64, 3] = Status.PREDICTED
    status[80:90, 4] = Status.FILLED_SPLINE
    status[100:105, 5] = Status.FILLED_RIGID
    pos[status == Status.MISSING] = np.nan
    status[np.isnan(pos[..., 0])] = Status.MISSING
    measured = status == Status.MEASURED
    n_cameras = np.where(measured, rng.integers(2, 5, (f, m)), 0)
    n_cameras[120:125, 6] = 1  # one camera's ray
    residual_mm = np.where(measured, rng.uniform(0.02, 3.0, (f, m)), np.nan)
    residual_mm[130, 7] = 40.0  # beyond the byte: clipped to 12.75 mm
    residual_px = np.where(measured, rng.uniform(0.05, 1.0, (f, m)), np.nan)
    labelled = np.ones(m, dtype=bool)
    labelled[-1] = False
    ids = list(motion.names)
    ids[-1] = "T0042"
    return Trajectories(
        positions=pos,
        marker_ids=ids,
        status=status,
        frame_rate=motion.rate_hz,
        first_frame=first_frame,
        residual_px=residual_px,
        residual_mm=residual_mm,
        n_cameras=n_cameras,
        labelled=labelled,
        metadata={"stage": "label", "note": "test"},
    ).slice_frames(first_frame, first_frame + n_frames)


def read_with_py_c3d(path: Path) -> tuple[np.ndarray, list[str], float, int]:
    import c3d

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found in file."
        with path.open("rb") as f:
            reader = c3d.Reader(f)
            frames = np.array([points for _, points, _ in reader.read_frames()])
            labels = [s.strip() for s in reader.point_labels]
            return frames, labels, float(reader.point_rate), int(reader.first_frame)


def test_c3d_round_trip_through_ezc3d_py_c3d_and_opticap(tmp_path: Path) -> None:
    traj = take()
    seen = np.zeros((*traj.status.shape, 9), dtype=bool)
    seen[..., [0, 2, 8]] = traj.status[..., None] == Status.MEASURED
    masks = c3d_camera_masks(seen)
    path = write_c3d(tmp_path / "take.c3d", traj, camera_masks=masks)
    assert [p.name for p in tmp_path.iterdir()] == ["take.c3d"]  # no temporary left
    present = traj.present
    truth_mm = np.where(present[..., None], traj.positions * 1000, np.nan)
    measured = (traj.status == Status.MEASURED) & (traj.n_cameras >= 2)

    # opticap's reader: float32 precision, gaps NaN, residuals in 0.05 mm steps.
    ours = read_c3d(path)
    assert ours.names == traj.marker_ids
    assert ours.rate_hz == traj.frame_rate and ours.first_frame == traj.first_frame + 1
    assert ours.source_units == "mm"
    np.testing.assert_array_equal(np.isnan(ours.points_world[..., 0]), ~present)
    np.testing.assert_allclose(ours.points_world * 1000, truth_mm, rtol=0, atol=2e-4)
    assert ours.residuals_m is not None and ours.camera_masks is not None
    res_mm = ours.residuals_m * 1000
    expected = np.clip(np.rint(traj.residual_mm / C3D_RESIDUAL_STEP_MM), 1, 255) * 0.05
    np.testing.assert_allclose(res_mm[measured], expected[measured], atol=1e-6)
    inside = measured & (traj.residual_mm >= 0.05) & (traj.residual_mm < 12)
    assert np.all(np.abs(res_mm - traj.residual_mm)[inside] <= 0.0251)  # half a step
    assert res_mm[130, 7] == pytest.approx(12.75)
    # Coasted, filled and one-ray samples are the standard's "modified" points.
    assert np.all(res_mm[present & ~measured] == 0)
    assert np.all(ours.camera_masks[measured] == 0b101) and np.all(
        ours.camera_masks[~measured] == 0
    )

    # ezc3d: the same positions, NaN where invalid, labels, rate and units.
    e = ezc3d.c3d(str(path))
    e_mm = np.transpose(e["data"]["points"][:3], (2, 1, 0))
    np.testing.assert_allclose(e_mm[present], ours.points_world[present] * 1000, rtol=1e-12)
    assert e["parameters"]["POINT"]["LABELS"]["value"] == list(traj.marker_ids)
    assert e["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert e["parameters"]["POINT"]["RATE"]["value"][0] == traj.frame_rate
    assert e["parameters"]["MANUFACTURER"]["SOFTWARE"]["value"] == ["opticap"]

    # py-c3d: the same positions, residuals and camera masks, by the standard.
    frames, labels, rate, first = read_with_py_c3d(path)
    assert labels == list(traj.marker_ids) and rate == traj.frame_rate
    assert first == traj.first_frame + 1 and frames.shape == (traj.n_frames, traj.n_markers, 5)
    np.testing.assert_allclose(
        frames[..., :3][present], ours.points_world[present] * 1000, rtol=1e-12
    )
    np.testing.assert_array_equal(frames[..., 3] < 0, ~present)
    np.testing.assert_allclose(frames[..., 3][present], res_mm[present], atol=1e-6)
    np.testing.assert_array_equal(frames[..., 4][measured], 0b101)
    assert np.all(frames[..., :3][~present] == 0)  # the standard's invalid point


def test_c3d_axes_and_many_markers(tmp_path: Path) -> None:
    traj = take(n_frames=5)
    y_up = read_c3d(write_c3d(tmp_path / "y.c3d", traj, up="y"))
    np.testing.assert_allclose(
        y_up.points_world, traj.positions @ rotation_to_up((0, 0, 1), "y").T, atol=1e-6
    )
    e = ezc3d.c3d(str(tmp_path / "y.c3d"))
    assert e["parameters"]["POINT"]["Y_SCREEN"]["value"] == ["+Y"]
    # More than 255 markers: the labels go on in POINT:LABELS2.
    pos = np.random.default_rng(0).normal(size=(3, 300, 3))
    wide = Trajectories.from_positions(pos, [f"T{k:04d}" for k in range(300)], 100.0)
    back = read_c3d(write_c3d(tmp_path / "wide.c3d", wide))
    assert back.names == wide.marker_ids
    assert "LABELS2" in ezc3d.c3d(str(tmp_path / "wide.c3d"))["parameters"]["POINT"]
    np.testing.assert_allclose(back.points_world, pos, atol=1e-6)


def test_trc_layout_of_the_real_exports_and_round_trip(tmp_path: Path) -> None:
    traj = take()
    path = write_trc(tmp_path / "take.trc", traj)
    lines = path.read_text().split("\n")
    fields = [line.split("\t") for line in lines[:6]]
    assert fields[0][:3] == ["PathFileType", "4", "(X/Y/Z)"] and fields[0][3] == "take.trc"
    assert fields[1] == [
        "DataRate", "CameraRate", "NumFrames", "NumMarkers",
        "Units", "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames",
    ]  # fmt: skip
    assert fields[2] == ["120.00", "120.00", "240", "41", "mm", "120.00", "31", "240"]
    assert fields[3][:3] == ["Frame#", "Time", traj.marker_ids[0]] and fields[3][3:5] == ["", ""]
    assert fields[3][2::3] == list(traj.marker_ids)
    assert fields[4][:5] == ["", "", "X1", "Y1", "Z1"] and fields[4][-1] == "Z41"
    assert lines[5] == ""
    row = lines[6].split("\t")
    assert row[0] == "31" and float(row[1]) == pytest.approx(30 / 120) and len(row) == 2 + 3 * 41
    back = read_trc(path)
    assert back.names == traj.marker_ids and back.first_frame == 31 and back.rate_hz == 120
    R = rotation_to_up((0, 0, 1), "y")
    np.testing.assert_allclose(back.points_world, traj.positions @ R.T, atol=6e-9, equal_nan=True)
    # z up and metres on request.
    z = read_trc(write_trc(tmp_path / "z.trc", traj, up="z", units="m"))
    np.testing.assert_allclose(z.points_world, traj.positions, atol=6e-9, equal_nan=True)


@needs_shared
@pytest.mark.parametrize(
    ("relative", "markers", "frames", "rate"),
    [
        ("MOTEK/T.trc", 41, 89, 30.0),
        ("MOTEK/ballet_reduced.trc", 41, 100, 30.0),
        ("SprintCalib.trc", 70, 337, 250.0),  # 65 named, 5 unnamed columns in the rows
        ("Gait.trc", 105, 487, 100.0),  # header: 66 markers; 33 names; rows up to 105
    ],
)
def test_real_trc_files_are_read(relative: str, markers: int, frames: int, rate: float) -> None:
    motion = read_trc(SHARED / "trc" / relative)
    assert (motion.n_markers, motion.n_frames, motion.rate_hz) == (markers, frames, rate)
    assert motion.first_frame == 1 and motion.source_units == "mm"
    assert np.isfinite(motion.points_world).any()


@needs_shared
def test_our_trc_has_the_layout_of_a_real_export(tmp_path: Path) -> None:
    """The MOTEK T-pose, read and written again, has the same header and numbers."""
    real_path = SHARED / "trc" / "MOTEK" / "T.trc"
    real = read_trc(real_path)
    traj = Trajectories.from_positions(real.points_world, real.names, real.rate_hz, labelled=True)
    ours = write_trc(tmp_path / "T.trc", traj, up="z")  # the file's own axes kept
    theirs_lines = real_path.read_text().splitlines()
    ours_lines = ours.read_text().splitlines()
    for k in (1, 3, 4):
        assert ours_lines[k].split("\t") == theirs_lines[k].rstrip("\t").split("\t")[: len(
            ours_lines[k].split("\t")
        )]  # fmt: skip
    assert ours_lines[2].split("\t")[:5] == theirs_lines[2].split("\t")[:5]
    again = read_trc(ours)
    np.testing.assert_allclose(again.points_world, real.points_world, atol=6e-9, equal_nan=True)


def test_trc_errors_name_the_file_and_line(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="not a TRC file"):
        read_trc(tmp_path.joinpath("a.trc")) if tmp_path.joinpath("a.trc").write_text(
            "hello\n"
        ) else None
    bad = write_trc(tmp_path / "b.trc", take(n_frames=3)).read_text().replace("\t-", "\tx", 1)
    (tmp_path / "b.trc").write_text(bad)
    with pytest.raises(DataFileError, match=r"b\.trc: line \d+: field \d+ 'x"):
        read_trc(tmp_path / "b.trc")
    with pytest.raises(DataFileError, match="file not found"):
        read_trc(tmp_path / "missing.trc")


def test_csv_long_and_wide(tmp_path: Path) -> None:
    traj = take(n_frames=20)
    long_path = traj.to_csv(tmp_path / "t.csv", units="mm")
    rows = list(csv.reader(long_path.read_text().splitlines()))
    assert rows[0] == [
        "frame", "time_s", "marker", "x", "y", "z",
        "residual_px", "residual_mm", "n_cameras", "status",
    ]  # fmt: skip
    assert len(rows) - 1 == int(traj.present.sum())
    first = rows[1]
    assert float(first[3]) == traj.positions[0, 0, 0] * 1000
    assert float(first[7]) == traj.residual_mm[0, 0] and first[9] == "MEASURED"
    wide = list(csv.reader(traj.to_wide_csv(tmp_path / "w.csv").read_text().splitlines()))
    first_id = traj.marker_ids[0]
    assert wide[0][:5] == ["frame", "time_s", f"{first_id}_x", f"{first_id}_y", f"{first_id}_z"]
    assert len(wide) == 1 + traj.n_frames and len(wide[1]) == 2 + 3 * traj.n_markers
    values = np.array([[float(v) if v else np.nan for v in r[2:]] for r in wide[1:]])
    np.testing.assert_array_equal(values.reshape(traj.positions.shape), traj.positions)
    with pytest.raises(ValueError, match="units"):
        traj.to_wide_csv(tmp_path / "x.csv", units="inch")


def test_text_exports_are_written_a_chunk_of_frames_at_a_time(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A long take's CSV and TRC text is never built whole: chunks of 7 frames
    give the bytes one chunk gives (gzip included)."""
    import opticap.fileio as fileio_module
    import opticap.model.trajectories as traj_module

    traj = take(40)
    names = ("t.csv", "t.wide.csv", "t.trc", "t.csv.gz")

    def write(folder: Path) -> list[bytes]:
        folder.mkdir()
        traj.to_csv(folder / names[0])
        traj.to_wide_csv(folder / names[1])
        write_trc(folder / names[2], traj)
        traj.to_csv(folder / names[3], include_missing=True)
        return [(folder / n).read_bytes() for n in names]

    whole = write(tmp_path / "whole")
    for module in (fileio_module, traj_module):
        monkeypatch.setattr(module, "TEXT_CHUNK_FRAMES", 7)
    assert write(tmp_path / "chunked") == whole
    assert whole[0].count(b"\n") > 40  # more than one chunk's lines


def test_export_writes_every_format_and_a_json_record(tmp_path: Path) -> None:
    traj = take(n_frames=100)
    rig: Rig = ring_rig(4)
    first = export_trajectories(
        traj, tmp_path / "a", name="walk", rig=rig, quality={"rms": float("nan"), "n": 3},
        run_settings={"track": {"noise_m_s2": 20.0}},
    )  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "walk.c3d", "walk.csv", "walk.json", "walk.trc", "walk.wide.csv",
    ]  # fmt: skip
    record = json.loads(first.record.read_text())  # type: ignore[union-attr]
    assert record["files"] == {
        "c3d": "walk.c3d", "trc": "walk.trc", "csv": "walk.csv", "csv-wide": "walk.wide.csv",
    }  # fmt: skip
    assert record["units"]["c3d"] == "mm" and record["axes"]["trc_up"] == "y"
    assert record["rig"]["metadata"]["cameras"] == list(rig.names)
    assert record["c3d_camera_mask_cameras"] == list(rig.names[:7])
    assert record["quality"] == {"rms": None, "n": 3}
    assert record["settings"]["track"]["noise_m_s2"] == 20.0
    assert record["markers"][4]["filled_spline"] == 10 and record["metadata"]["note"] == "test"
    # Deterministic: the same inputs give the same bytes.
    second = export_trajectories(
        traj, tmp_path / "b", name="walk", rig=rig, quality={"rms": float("nan"), "n": 3},
        run_settings={"track": {"noise_m_s2": 20.0}},
    )  # fmt: skip
    for fmt, path in first.files.items():
        assert path.read_bytes() == second.files[fmt].read_bytes(), fmt
    assert first.record.read_bytes() == second.record.read_bytes()  # type: ignore[union-attr]
    only = export_trajectories(traj, tmp_path / "c", settings=ExportSettings(formats=("trc",)))
    assert set(only.files) == {"trc"}
    assert export_formats("c3d, csv") == ("c3d", "csv")


def test_export_refuses_bad_input_and_writes_nothing(tmp_path: Path) -> None:
    empty = Trajectories.empty(["A"], 100.0)
    with pytest.raises(OpticapError, match="nothing to export"):
        export_trajectories(empty, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(OpticapError, match="expected some of"):
        ExportSettings(formats=("fbx",))
    with pytest.raises(OpticapError, match="not one of x, y, z"):
        ExportSettings(c3d_up="w")
    with pytest.raises(OpticapError, match="plain file stem"):
        export_trajectories(take(n_frames=2), tmp_path / "out", name="../x")
    with pytest.raises(OpticapError, match="nothing to write"):
        write_c3d(tmp_path / "e.c3d", empty)
    assert not (tmp_path / "e.c3d").exists()


def test_c3d_write_interrupted_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import opticap.io.c3d as module

    writer_class = module._c3d_writer_class()

    def broken(self: object, handle: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(writer_class, "_write_frames", broken)
    monkeypatch.setattr(module, "_c3d_writer_class", lambda: writer_class)
    with pytest.raises(KeyboardInterrupt):
        write_c3d(tmp_path / "t.c3d", take(n_frames=3))
    assert list(tmp_path.iterdir()) == []
