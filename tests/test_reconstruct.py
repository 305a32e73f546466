"""opticap reconstruct: the library's result, caching, settings, user errors."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from opticap.cli import main
from opticap.io.rigfile import load_rig, save_rig
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.model.trajectories import Trajectories
from opticap.reconstruct import ReconstructSettings, default_settings_toml, load_settings

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BTS = SHARED / "bts-gait9-7cam-ir"
FPS = 25.0


@pytest.fixture(scope="module")
def take(rendered_walk: Path) -> Path:
    """The shared rendered walk (tests/conftest.py): 1 s, four 720x480 cameras."""
    return rendered_walk


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    try:
        main(list(args))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def library(take: Path, rig: Rig, settings: ReconstructSettings) -> Trajectories:
    """The same job through the library calls the other tests use."""
    from opticap.detect.run import detect_take
    from opticap.labelling.label import LabelSettings, label
    from opticap.model.markerset import builtin_markerset
    from opticap.tracking.gapfill import GapFillSettings, fill_gaps
    from opticap.tracking.track import track_take

    detectors = settings.detect.per_camera(rig.names)
    blobs = detect_take(take / "videos", detectors, rig=rig, workers=2)
    tracks = track_take(blobs.with_undistortion(rig), rig, FPS)
    filled = fill_gaps(tracks, GapFillSettings(max_gap_s=0.1))
    labelled, _ = label(filled, builtin_markerset("cmu41"), LabelSettings(up=(0.0, 0.0, 1.0)))
    return labelled


def assert_same(a: Trajectories, b: Trajectories) -> None:
    assert a.marker_ids == b.marker_ids
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.residual_mm, b.residual_mm)


def test_reconstruct_gives_the_library_result_and_caches(
    take: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "reconstruct", str(take), "--rig", str(take / "rig.toml"), "--out", str(out),
        "--markerset", "cmu41", "--json", "--set", "outputs.overlays=false",
    )  # fmt: skip
    assert code == 0, err
    summary = json.loads(stdout)["takes"][0]
    folder = out / "walk"
    assert summary["take"] == "walk" and summary["stages"]["detect"]["cached"] is False
    assert {"detect", "track", "fill", "label", "export", "viewer", "report"} <= set(
        summary["stages"]
    )
    for name in ("walk.c3d", "walk.trc", "walk.csv", "walk.wide.csv", "walk.json",
                 "viewer.html", "report/report.html", "settings.toml", "summary.json",
                 "trajectories.npz", "subject.toml"):  # fmt: skip
        assert (folder / name).is_file(), name
    for name, fmt in (
        ("summary.json", "opticap-summary"),
        ("report/quality.json", "opticap-quality"),
    ):
        record = json.loads((folder / name).read_text())
        assert (record["format"], record["version"]) == (fmt, 1), name
    written = tomllib.loads((folder / "settings.toml").read_text())
    assert (written["format"], written["version"]) == ("opticap-settings", 1)
    ours = Trajectories.load(folder / "trajectories.npz")
    settings = load_settings(folder / "settings.toml")
    assert settings.label.markerset == "cmu41" and settings.outputs.overlays is False
    assert_same(ours, library(take, load_rig(take / "rig.toml"), settings))
    assert ours.labelled.sum() >= 35

    # Again: nothing recomputed; a tracking setting changed: blobs reused, tracks not.
    code, stdout, err = run(
        capsys, "reconstruct", str(take), "--rig", str(take / "rig.toml"), "--out", str(out),
        "--markerset", "cmu41", "--json", "--set", "outputs.overlays=false",
        "--set", "outputs.report=false",
    )  # fmt: skip
    stages = json.loads(stdout)["takes"][0]["stages"]
    assert code == 0 and stages["detect"]["cached"] and stages["track"]["cached"]
    assert_same(Trajectories.load(folder / "trajectories.npz"), ours)
    code, stdout, _ = run(
        capsys, "reconstruct", str(take), "--rig", str(take / "rig.toml"), "--out", str(out),
        "--json", "--set", "outputs.overlays=false", "--set", "track.noise_m_s2=8",
        "--set", "outputs.report=false", "--set", "outputs.viewer=false",
    )  # fmt: skip
    stages = json.loads(stdout)["takes"][0]["stages"]
    assert stages["detect"]["cached"] and not stages["track"]["cached"]
    # Other detection settings: the cached blobs are not used.
    code, stdout, _ = run(
        capsys, "reconstruct", str(take), "--rig", str(take / "rig.toml"), "--out", str(out),
        "--json", "--set", "outputs.overlays=false", "--set", "detect.filters.min_area_px=4.0",
        "--set", "outputs.report=false", "--set", "outputs.viewer=false",
    )  # fmt: skip
    assert code == 0
    assert not json.loads(stdout)["takes"][0]["stages"]["detect"]["cached"]


def test_settings_file_holds_every_default(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(capsys, "reconstruct", "--write-settings", str(tmp_path / "s.toml"))
    assert code == 0, err
    table = tomllib.loads((tmp_path / "s.toml").read_text())
    assert set(table) == {
        "format", "version", "take", "detect", "match", "track", "fill", "label", "export",
        "outputs",
    }  # fmt: skip
    assert (table["format"], table["version"]) == ("opticap-settings", 1)
    assert table["track"]["noise_m_s2"] == 20.0 and table["detect"]["kind"] == "colour"
    assert load_settings(tmp_path / "s.toml").to_dict() == ReconstructSettings().to_dict()
    assert default_settings_toml().count("[") >= 8
    (tmp_path / "bad.toml").write_text("[track]\nnoise = 3\n")
    with pytest.raises(Exception, match=r"bad\.toml: \[track\] has no setting 'noise'"):
        load_settings(tmp_path / "bad.toml")
    with pytest.raises(Exception, match="expected a float"):
        load_settings(None, {"track.noise_m_s2": "loud"})
    with pytest.raises(Exception, match=r"no section \[tracking\]"):
        load_settings(None, {"tracking.x": 1})


def test_user_errors_are_one_line_and_write_nothing(
    take: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rig = load_rig(take / "rig.toml")
    save_rig(rig.subset(rig.names[:3]), tmp_path / "three.toml")
    cam = rig[rig.names[0]]
    resized = rig.replace_camera(cam.replace(size=(640, 480)))
    save_rig(resized, tmp_path / "resized.toml")
    (tmp_path / "empty").mkdir()
    Blobs.empty(["cam1", "cam2"]).to_csv(tmp_path / "none.csv")
    out = tmp_path / "out"
    cases = [
        ((str(take), "--rig", str(tmp_path / "three.toml")), "of the take is not in the rig"),
        ((str(take), "--rig", str(tmp_path / "resized.toml")), "differs from the rig's 640x480"),
        ((str(tmp_path / "missing"), "--rig", str(take / "rig.toml")), "missing: take not found"),
        ((str(tmp_path / "empty"), "--rig", str(take / "rig.toml")), "the take is empty"),
        ((str(tmp_path / "none.csv"), "--rig", str(take / "rig.toml")), "the take is empty"),
        ((str(take), "--rig", str(tmp_path / "nope.toml")), "nope.toml"),
        ((str(take), "--rig", str(take / "rig.toml"), "--set", "track.x=1"), "no setting 'x'"),
    ]
    for args, message in cases:
        code, _, err = run(capsys, "reconstruct", *args, "--out", str(out))
        assert code == 2, (args, err)
        assert message in err and "Traceback" not in err, (args, err)
        assert len(err.strip().splitlines()) <= 3, err  # one line (the console may wrap it)
        assert not out.exists(), args


@pytest.mark.skipif(not BTS.is_dir(), reason="../shared/data is absent")
def test_reconstruct_of_the_bts_centroids_gives_the_library_result(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The real BTS 2D-centroid file (first 300 frames at 250 Hz) through reconstruct."""
    from opticap.tracking.gapfill import GapFillSettings, fill_gaps
    from opticap.tracking.track import track_take

    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "reconstruct", str(BTS / "detections.csv.gz"), "--rig",
        str(BTS / "calibration.toml"), "--out", str(out), "--rate", "250", "--json",
        "--set", "take.stop=300", "--set", "take.up=y", "--set", "outputs.report=false",
    )  # fmt: skip
    assert code == 0, err
    summary = json.loads(stdout)["takes"][0]
    assert summary["take"] == "detections" and summary["frames"] == 300
    assert "load" in summary["stages"] and "overlays" not in summary["stages"]
    ours = Trajectories.load(out / "detections" / "trajectories.npz")
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").for_frames(0, 300).with_undistortion(rig)
    expected = fill_gaps(track_take(blobs, rig, 250.0), GapFillSettings(max_gap_s=0.1))
    assert_same(ours, expected)
    record = json.loads((out / "detections" / "detections.json").read_text())
    assert record["axes"]["world_up"] == [0.0, 1.0, 0.0]  # the BTS lab is y up


@pytest.mark.skipif(not BTS.is_dir(), reason="../shared/data is absent")
def test_a_centroid_file_is_streamed_when_sorted_and_read_whole_when_not(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sorted centroid file of several blocks is streamed (never held); one out of
    frame order is read whole; both give the library's trajectories."""
    import opticap.model.blobs_csv as blobs_csv
    from opticap.reconstruct import check_take, reconstruct
    from opticap.tracking.track import track_take

    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").for_frames(0, 60)
    blobs.to_csv(tmp_path / "sorted.csv")
    lines = (tmp_path / "sorted.csv").read_text().splitlines(keepends=True)
    half = len(lines) // 2
    (tmp_path / "shuffled.csv").write_text(lines[0] + "".join(lines[half:] + lines[1:half]))
    monkeypatch.setattr(blobs_csv, "CSV_BLOCK_LINES", 1000)  # several blocks
    settings = load_settings(None, {"take.rate_hz": 250.0, "outputs.report": False,
                                    "outputs.viewer": False, "fill.max_gap_s": 0.0})  # fmt: skip
    expected = track_take(blobs.with_undistortion(rig), rig, 250.0)
    whole_read = Blobs.from_csv

    def never(*args: object, **kwargs: object) -> Blobs:
        raise AssertionError("a streamed take was read whole")

    for name, streamed in (("sorted", True), ("shuffled", False)):
        take = check_take(tmp_path / f"{name}.csv", rig, settings)
        assert take.streamed is streamed and take.n_blobs == len(blobs)
        monkeypatch.setattr(Blobs, "from_csv", never if streamed else whole_read)
        result = reconstruct(take, rig, tmp_path / name, settings, use_cache=False)
        assert_same(result.trajectories, expected)
        assert result.stages["load"].get("streamed", False) is streamed


def test_the_loops_compiled_functions_are_cached_for_the_job() -> None:
    """reconstruct builds them in a child where numba's cache is cold (the compiler's
    memory, about 500 MiB, is then never the job's); here they are cached."""
    from opticap._warmup import build_in_child, is_cached

    assert build_in_child() and is_cached()
