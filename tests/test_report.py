"""The quality report (opticap.report, opticap.plots) on a rendered take.

The acceptance test of issue #8: the report for a rendered take with a deliberately
bad camera names that camera, and no other; with the right rig no camera is named.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from opticap import plots
from opticap.blobs import Blobs
from opticap.camera import rotation_from_rodrigues
from opticap.quality import QualityWarning, reproject
from opticap.report import write_report
from opticap.rig import Rig
from opticap.rigfile import load_rig
from opticap.trajectories import Status, Trajectories

PNG = b"\x89PNG\r\n\x1a\n"
FPS = 25.0


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Rig, Blobs]:
    """1 s of the CMU walk (41 markers) rendered by ring-4 (720x480), detected."""
    from opticap.detect.colour import ColourSettings
    from opticap.detect.run import detect_take
    from opticap.synth.scene import scene_from_dict
    from opticap.synth.take import write_take

    take = tmp_path_factory.mktemp("quality") / "take"
    scene = scene_from_dict(
        {
            "seed": 3,
            "rig": {"preset": "ring-4", "fps": FPS},
            "motion": {"source": "cmu", "duration_s": 1.0},
            "render": {"supersample": 2, "distractors": 2},
        }
    )
    write_take(scene, take, workers=1)
    rig = load_rig(take / "rig.toml")
    blobs = detect_take(take / "videos", dict.fromkeys(rig.names, ColourSettings()), workers=1)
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
    from opticap.track import track_take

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
