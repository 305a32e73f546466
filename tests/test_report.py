"""The quality report (opticap.outputs.report, opticap.outputs.plots) on a rendered take.

The acceptance test of issue #8: the report for a rendered take with a deliberately
bad camera names that camera, and no other; with the right rig no camera is named.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from opticap.io.rigfile import load_rig
from opticap.model.blobs import Blobs
from opticap.model.geometry import rotation_from_rodrigues
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs import plots
from opticap.outputs.quality import QualityWarning, reproject
from opticap.outputs.report import write_report

PNG = b"\x89PNG\r\n\x1a\n"
FPS = 25.0


@pytest.fixture(scope="module")
def rendered(rendered_walk: Path) -> tuple[Rig, Blobs]:
    """The shared rendered walk (tests/conftest.py), detected."""
    from opticap.detect.colour import ColourSettings
    from opticap.detect.run import detect_take

    rig = load_rig(rendered_walk / "rig.toml")
    blobs = detect_take(
        rendered_walk / "videos", dict.fromkeys(rig.names, ColourSettings()), workers=1
    )
    return rig, blobs


def turned(rig: Rig, name: str, degrees: float) -> Rig:
    """The rig with one camera turned about its own vertical axis (its centre kept)."""
    cam = rig[name]
    d = rotation_from_rodrigues(np.radians(degrees) * np.array([0.0, 1.0, 0.0]))
    return rig.replace_camera(
        cam.replace(
            R_cam_from_world=d @ cam.R_cam_from_world, t_cam_from_world=d @ cam.t_cam_from_world
        )
    )


def named_cameras(text: str, names: tuple[str, ...]) -> set[str]:
    return {n for n in names if re.search(rf"\b{re.escape(n)}\b", text)}


def camera_warnings(records: tuple[QualityWarning, ...]) -> list[QualityWarning]:
    return [w for w in records if w.camera is not None]


def _report(rig: Rig, blobs: Blobs, folder: Path) -> tuple[list[str], dict]:  # type: ignore[type-arg]
    from opticap.tracking.track import track_take

    blobs = blobs.with_undistortion(rig)
    tracks = track_take(blobs, rig, FPS)
    paths = write_report(folder, tracks, rig=rig, blobs=blobs, title="test take")
    data = json.loads(paths.json.read_text())
    return list(data["warnings"]), data


def test_report_with_the_right_rig_names_no_camera(rendered, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    rig, blobs = rendered
    warnings, data = _report(rig, blobs, tmp_path / "good")
    assert [w for w in warnings if named_cameras(w, rig.names)] == []
    assert [w for w in data["warning_records"] if w["camera"]] == []
    cams = {c["name"]: c for c in data["cameras"]}
    assert set(cams) == set(rig.names)
    for c in cams.values():
        assert c["residual_median_px"] < 0.3
        assert c["explained_fraction"] > 0.9
    html = (tmp_path / "good" / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3
    assert "<table>" in html
    md = (tmp_path / "good" / "report.md").read_text()
    for png in ("markers_xyz.png", "residuals.png", "coverage.png"):
        assert f"]({png})" in md
        assert (tmp_path / "good" / png).read_bytes().startswith(PNG)


def test_report_names_the_camera_that_was_turned(rendered, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """One camera turned by 1.5 degrees (18 px in its image) after the take was recorded."""
    rig, blobs = rendered
    bad = "cam3"
    warnings, data = _report(turned(rig, bad, 1.5), blobs, tmp_path / bad)
    naming = [w for w in warnings if named_cameras(w, rig.names)]
    assert naming, warnings
    for w in naming:
        assert named_cameras(w, rig.names) == {bad}, w
    kinds = {w["kind"] for w in data["warning_records"] if w["camera"] == bad}
    assert "camera_found" in kinds
    text = (tmp_path / bad / "report.html").read_text()
    assert text.index("Warnings") < text.index("Cameras")
    assert f"{bad} found a blob for only" in text


def _small_traj() -> Trajectories:
    t = np.arange(50) / 50.0
    pos = np.stack(
        [np.column_stack([np.sin(t + k), np.cos(t), 1 + 0.1 * k + 0 * t]) for k in range(3)], axis=1
    )
    pos[10:15, 1] = np.nan
    status = np.where(np.isnan(pos[..., 0]), Status.MISSING, Status.MEASURED).astype(np.uint8)
    status[20:24, 2] = Status.FILLED_SPLINE
    status[30:33, 0] = Status.PREDICTED
    return Trajectories.from_positions(pos, ["A", "B", "C"], 50.0, status, labelled=True)


def test_plots_are_deterministic_pngs(tmp_path: Path) -> None:
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    traj = _small_traj()
    cams = []
    for cam in rig.cameras:
        xy = cam.project(traj.positions[traj.present])
        cams.append(xy)
    f, _ = np.nonzero(traj.present)
    frames = np.concatenate([f] * len(rig))
    names = np.repeat(rig.names, len(f))
    xy = np.concatenate(cams) + np.random.default_rng(0).normal(0, 0.2, (len(frames), 2))
    blobs = Blobs.from_camera_names(
        frame=frames, camera=names, x=xy[:, 0], y=xy[:, 1], camera_names=rig.names
    )
    rep = reproject(traj, rig, blobs)
    for k in range(2):
        out = tmp_path / str(k)
        out.mkdir()
        paths = [
            plots.plot_marker_xyz(traj, out / "xyz.png"),
            plots.plot_residual_histograms(rep, out / "res.png"),
            plots.plot_coverage(rig, out / "cov.png", traj),
        ]
        for p in paths:
            assert p.parent == out and p.read_bytes().startswith(PNG)
            assert p.stat().st_size > 5000
    for name in ("xyz.png", "res.png", "cov.png"):
        assert (tmp_path / "0" / name).read_bytes() == (tmp_path / "1" / name).read_bytes()
    assert not list(tmp_path.rglob("*.tmp"))


def test_exports_of_the_rendered_take_read_back_everywhere(
    rendered: tuple[Rig, Blobs], tmp_path: Path
) -> None:
    """#8: our C3D and TRC of a rendered take, read by ezc3d, py-c3d and opticap."""
    import warnings

    import c3d
    import ezc3d

    from opticap.io.axes import rotation_to_up
    from opticap.io.c3d import c3d_camera_masks, read_c3d
    from opticap.io.trc import read_trc
    from opticap.outputs.export import ExportSettings, export_trajectories
    from opticap.outputs.quality import cameras_seen
    from opticap.tracking.track import track_take

    rig, blobs = rendered
    blobs = blobs.with_undistortion(rig)
    tracks = track_take(blobs, rig, FPS)
    seen = cameras_seen(reproject(tracks, rig, blobs))
    masks = c3d_camera_masks(seen)
    # Every track, the strays too (the exports leave those out by default).
    done = export_trajectories(
        tracks, tmp_path, name="walk", rig=rig, camera_masks=masks,
        settings=ExportSettings(strays="include"),
    )  # fmt: skip
    present = tracks.present
    measured = (tracks.status == Status.MEASURED) & (tracks.n_cameras >= 2)
    # Nearly every one of the 41 x 25 marker-frames (997 measured; 1013 before the colour
    # centre's reach_px, which finds more markers within 1 px: at 25 fps the tracks
    # swing by a few per cent with any change of the centres).
    assert measured.sum() > 950 and np.isfinite(tracks.residual_mm[measured]).all()

    ours = read_c3d(done.files["c3d"])
    assert ours.names == tracks.marker_ids and ours.rate_hz == FPS
    np.testing.assert_array_equal(np.isnan(ours.points_world[..., 0]), ~present)
    np.testing.assert_allclose(ours.points_world, tracks.positions, atol=2e-7)  # float32 of mm
    assert ours.camera_masks is not None
    np.testing.assert_array_equal(ours.camera_masks[measured], masks[measured])
    assert (ours.camera_masks[measured] > 0).mean() > 0.95  # cameras that saw them
    e = ezc3d.c3d(str(done.files["c3d"]))
    e_m = np.transpose(e["data"]["points"][:3], (2, 1, 0)) / 1000
    np.testing.assert_allclose(e_m[present], ours.points_world[present], rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with done.files["c3d"].open("rb") as f:
            frames = np.array([p for _, p, _ in c3d.Reader(f).read_frames()], dtype=np.float64)
    np.testing.assert_allclose(
        frames[..., :3][present] / 1000, ours.points_world[present], rtol=1e-12
    )
    np.testing.assert_array_equal(frames[..., 4][measured], masks[measured])
    assert ours.residuals_m is not None
    np.testing.assert_allclose(frames[..., 3][present], ours.residuals_m[present] * 1000, atol=1e-6)

    trc = read_trc(done.files["trc"])
    R = rotation_to_up(rig.world.up, "y")
    np.testing.assert_allclose(trc.points_world, tracks.positions @ R.T, atol=6e-9, equal_nan=True)


def test_output_commands_on_the_rendered_take(rendered: tuple[Rig, Blobs], tmp_path: Path) -> None:
    """opticap export, report and view from files; bad input is one line and writes nothing."""
    import subprocess
    import sys

    from opticap.io.rigfile import save_rig
    from opticap.tracking.track import track_take

    rig, blobs = rendered
    tracks = track_take(blobs.with_undistortion(rig), rig, FPS)
    tracks.save(tmp_path / "tracks.npz")
    blobs.save(tmp_path / "blobs.npz")
    save_rig(rig, tmp_path / "rig.toml")

    def opticap(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "opticap", *args],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            check=False,
        )

    def printed(run: subprocess.CompletedProcess[str]) -> dict[str, Any]:
        """What a command printed with ``--json``: one JSON object."""
        assert run.returncode == 0, run.stderr
        return dict(json.loads(run.stdout))

    common = ("--rig", "rig.toml", "--blobs", "blobs.npz")
    run = opticap("export", "tracks.npz", "--out", "out", "--name", "walk", *common, "--json")
    done = printed(run)
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["walk.c3d", "walk.csv", "walk.json", "walk.trc", "walk.wide.csv"]
    assert done["files"] == {
        "c3d": "out/walk.c3d", "trc": "out/walk.trc", "csv": "out/walk.csv",
        "csv-wide": "out/walk.wide.csv",
    }  # fmt: skip
    assert done["record"] == "out/walk.json" and done["markers"] == tracks.n_markers
    record = json.loads((tmp_path / "out" / "walk.json").read_text())
    # The take's first frames (25 fps, feet in swing) hold the tracker's swaps
    # that the geometry finds and flags: the only warning.
    warned = record["quality"]["warnings"]
    assert all("undecidable re-identification" in w for w in warned), warned
    assert record["c3d_camera_mask_cameras"] == list(rig.names)
    assert done["warnings"] == warned
    run = opticap("report", "tracks.npz", "--out", "report", *common, "--json")
    assert printed(run)["html"] == "report/report.html"
    assert (tmp_path / "report" / "report.html").stat().st_size > 10_000
    run = opticap("view", "out/walk.c3d", "--out", "view.html", "--rig", "rig.toml", "--json")
    assert printed(run)["wrote"] == "view.html"
    assert (tmp_path / "view.html").stat().st_size > 700_000
    # User errors: one line, exit 2, nothing written.
    for args, message in [
        (("export", "missing.npz", "--out", "bad"), "missing.npz: file not found"),
        (("export", "tracks.npz", "--out", "bad", "--formats", "fbx"), "expected some of"),
        (("export", "tracks.npz", "--out", "bad", "--blobs", "blobs.npz"), "--blobs needs --rig"),
        (("report", "tracks.npz", "--out", "bad", "--rig", "nope.toml"), "nope.toml"),
        (("view", "rig.toml", "--out", "bad/v.html"), "rig.toml"),
    ]:
        run = opticap(*args)
        assert run.returncode == 2, (args, run.stderr)
        assert message in run.stderr and "Traceback" not in run.stderr, (args, run.stderr)
        assert len(run.stderr.strip().splitlines()) <= 2, run.stderr  # one line, maybe wrapped
        assert not (tmp_path / "bad").exists(), args
