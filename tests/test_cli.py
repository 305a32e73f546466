"""The command line, run as a user runs it: one clear line and exit 2 for user errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from opticap._version import __version__

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def opticap(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "opticap", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def as_json(result: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    """The one JSON object a command printed with ``--json`` (nothing else on stdout)."""
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert isinstance(record, dict) and record["opticap_version"] == __version__
    return record


def test_version_and_help() -> None:
    assert opticap("version").stdout.startswith("opticap ")
    for args in (("--version",), ("-q", "--version")):
        shown = opticap(*args)
        assert shown.returncode == 0 and shown.stdout.strip() == f"opticap {__version__}"
    assert as_json(opticap("version", "--json")) == {"opticap_version": __version__}
    result = opticap("--help")
    assert result.returncode == 0
    for command in ("synth", "demo", "rig", "blobs"):
        assert command in result.stdout


#: Commands without ``--json`` (none: every command reports in JSON on request).
NO_JSON: set[str] = set()


@pytest.mark.slow
def test_demo_reports_in_json(tmp_path: Path) -> None:
    """The demo (about a minute: render, calibrate, reconstruct, score) with ``--json``:
    one object with the take's manifest and the report's lines, the figures among them."""
    record = as_json(opticap("demo", "--out", str(tmp_path / "demo"), "--json"))
    assert record["reused"] is False and len(record["manifest"]["cameras"]) == 4
    report = "\n".join(record["report"])
    assert "0 identity swaps" in report and "41 of 41 markers named" in report
    assert (tmp_path / "demo" / "reconstruct" / "viewer.html").is_file()


def test_every_command_that_reports_has_json() -> None:
    import typer.main

    from opticap.cli import app

    def commands(group: Any, prefix: str = "") -> dict[str, Any]:
        found = {}
        for name, command in group.commands.items():
            if hasattr(command, "commands"):
                found.update(commands(command, f"{prefix}{name} "))
            else:
                found[prefix + name] = command
        return found

    every = commands(typer.main.get_command(app))
    assert len(every) >= 20 and NO_JSON <= set(every) and "demo" in every
    without = sorted(
        name
        for name, command in every.items()
        if not any("--json" in p.opts for p in command.params)
    )
    assert without == sorted(NO_JSON)


@pytest.fixture(scope="module")
def synthetic_take(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A 0.2 s two-camera IR take written by ``opticap synth --json``, and what it printed."""
    folder = tmp_path_factory.mktemp("synth")
    scene = folder / "scene.toml"
    scene.write_text(
        "[rig]\npreset = 'seed-2cam'\n[motion]\nsource = 'spin'\nduration_s = 0.2\n"
        "n_markers = 4\n[render]\nmode = 'ir'\n"
    )
    record = as_json(opticap("synth", str(scene), "--out", str(folder / "take"), "--json"))
    return folder / "take", record


def test_synth_writes_a_take(synthetic_take: tuple[Path, dict[str, Any]]) -> None:
    take, record = synthetic_take
    assert (take / "videos" / "left.mkv").is_file()
    assert (take / "truth" / "trajectories.npz").is_file()
    manifest = record["manifest"]
    assert record["folder"] == str(take)
    assert manifest["cameras"] == ["left", "right"] and len(manifest["markers"]) == 4
    assert manifest["size"] == [[720, 480], [720, 480]] and manifest["frames"] >= 1


def test_rig_and_blobs_commands_json(
    synthetic_take: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    from opticap.io.rigfile import load_rig

    take, _ = synthetic_take
    rig = load_rig(take / "rig.toml")
    shown = as_json(opticap("rig", "show", str(take / "rig.toml"), "--json"))
    assert list(shown["cameras"]) == list(rig.names)
    for cam in rig:
        figures = shown["cameras"][cam.name]
        assert figures["size"] == [cam.width, cam.height]
        assert figures["fx_px"] == cam.K[0, 0] and figures["dist"] == cam.dist.tolist()
        assert figures["centre_world_m"] == pytest.approx(cam.center_world, abs=1e-12)
    csv = tmp_path / "centroids.csv"
    csv.write_text("frame,camera,x,y\n0,left,100.0,200.0\n0,right,300.0,200.5\n1,left,101,201\n")
    imported = as_json(
        opticap(
            "blobs",
            "import",
            str(csv),
            str(tmp_path / "b.npz"),
            "--rig",
            str(take / "rig.toml"),
            "--json",
        )
    )
    assert imported["blobs"] == 3 and imported["frames"] == 2 and imported["undistorted"]
    assert imported["cameras"] == ["left", "right"] and (tmp_path / "b.npz").is_file()
    caliscope = tmp_path / "camera_array.toml"
    caliscope.write_text(
        "[cameras.0]\ncam_id = 0\nsize = [640, 480]\n"
        "matrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]\n"
        "distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\n"
        "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n"
        "translation = [0.0, 0.0, 0.0]\n"
    )
    converted = as_json(
        opticap("rig", "import-caliscope", str(caliscope), str(tmp_path / "r.toml"), "--json")
    )
    assert converted == {
        "opticap_version": __version__,
        "wrote": str(tmp_path / "r.toml"),
        "cameras": ["cam_0"],
    }


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("rig", "show", "no-such-rig.toml"), "no-such-rig.toml: file not found"),
        (("synth", "no-such-scene.toml"), "no-such-scene.toml: scene file not found"),
        (("blobs", "import", "missing.csv", "out.npz"), "missing.csv"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path: Path, args, needle) -> None:
    result = opticap(*args, cwd=tmp_path)
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert needle in lines[0]
    assert "Traceback" not in result.stderr


def test_bad_rig_file_names_camera_and_field(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(
        "[cam_0]\nname = 'a'\nsize = [640, 480]\nmatrix = [[1.0, 0.0], [0.0, 1.0]]\n"
        "distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\nrotation = [0.0, 0.0, 0.0]\n"
        "translation = [0.0, 0.0, 1.0]\n"
    )
    result = opticap("rig", "show", str(rig))
    assert result.returncode == 2
    assert "camera 'a'" in result.stderr and "'matrix'" in result.stderr


def test_rig_show_and_blobs_import_on_real_bts_data(tmp_path: Path) -> None:
    folder = SHARED / "bts-gait9-7cam-ir"
    if not (folder / "calibration.toml").is_file():
        pytest.skip("../shared/data/bts-gait9-7cam-ir is absent")
    shown = opticap("rig", "show", str(folder / "calibration.toml"))
    assert shown.returncode == 0 and "cam7" in shown.stdout
    result = opticap(
        "blobs",
        "import",
        str(folder / "detections.csv.gz"),
        str(tmp_path / "blobs.npz"),
        "--rig",
        str(folder / "calibration.toml"),
    )
    assert result.returncode == 0, result.stderr
    assert "203944 blobs, 7 cameras, 1686 frames" in result.stdout


def test_errors_survive_pickling_with_their_attributes() -> None:
    import pickle

    from opticap.errors import RigFileError

    error = RigFileError("expected shape [3, 3]", "rig.toml", "cam1", "matrix")
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is RigFileError and str(back) == str(error)
    assert (back.path, back.camera, back.field, back.reason) == (
        error.path,
        error.camera,
        error.field,
        error.reason,
    )


def test_match_and_track_commands(tmp_path: Path) -> None:
    from opticap.io.rigfile import save_rig
    from opticap.model.rig import Rig
    from opticap.model.trajectories import Trajectories
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 30, seed=0)
    blobs = tmp_path / "blobs.npz"
    obs.blobs.save(blobs)
    save_rig(rig, tmp_path / "rig.toml")
    matched = opticap(
        "match", str(blobs), "--rig", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "p.npz")
    )
    assert matched.returncode == 0, matched.stderr
    assert "points in 30 frames" in matched.stdout and (tmp_path / "p.npz").is_file()
    from opticap.model.points import Points

    figures = as_json(
        opticap(
            "match", str(blobs), "--rig", str(tmp_path / "rig.toml"),
            "--out", str(tmp_path / "p.npz"), "--json",
        )
    )  # fmt: skip
    points = Points.load(tmp_path / "p.npz")
    assert figures["frames"] == 30 and figures["points"] == len(points) and figures["csv"] is None
    assert 0 < figures["median_residual_px"] < 1
    tracked = as_json(
        opticap(
            "track", str(blobs), "--rig", str(tmp_path / "rig.toml"), "--rate", "100",
            "--out", str(tmp_path / "t.npz"), "--csv", "--json",
        )
    )  # fmt: skip
    tracks = Trajectories.load(tmp_path / "t.npz")
    assert 38 <= tracks.n_markers <= 45 and (tmp_path / "t.csv").is_file()
    assert tracked["tracks"] == tracks.n_markers and tracked["frames"] == 30
    assert tracked["samples"] == tracks.count_by_status()
    assert tracked["csv"] == str(tmp_path / "t.csv")
    # Bad input: one clear line, exit 2, nothing written.
    save_rig(Rig(list(rig.cameras[:3])), tmp_path / "three.toml")
    bad = opticap(
        "track", str(blobs), "--rig", str(tmp_path / "three.toml"), "--rate", "100",
        "--out", str(tmp_path / "bad.npz"),
    )  # fmt: skip
    assert bad.returncode == 2 and "not in the rig" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad.npz").exists()
    rate = opticap(
        "track", str(blobs), "--rig", str(tmp_path / "rig.toml"), "--rate", "0",
        "--out", str(tmp_path / "bad.npz"),
    )  # fmt: skip
    assert rate.returncode == 2 and "--rate" in rate.stderr
