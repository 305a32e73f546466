"""The command line, run as a user runs it: one clear line and exit 2 for user errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def opticap(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "opticap", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_version_and_help() -> None:
    assert opticap("version").stdout.startswith("opticap ")
    result = opticap("--help")
    assert result.returncode == 0
    for command in ("synth", "demo", "rig", "blobs"):
        assert command in result.stdout


def test_synth_writes_a_take(tmp_path: Path) -> None:
    scene = tmp_path / "scene.toml"
    scene.write_text(
        "[rig]\npreset = 'seed-2cam'\n[motion]\nsource = 'spin'\nduration_s = 0.2\n"
        "n_markers = 4\n[render]\nmode = 'ir'\n"
    )
    result = opticap("synth", str(scene), "--out", str(tmp_path / "take"), "--quiet")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "take" / "videos" / "left.mkv").is_file()
    assert (tmp_path / "take" / "truth" / "trajectories.npz").is_file()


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
    from opticap.rig import Rig, save_rig
    from opticap.synth.observe import real_motion_take
    from opticap.trajectories import Trajectories

    rig, obs = real_motion_take(4, 30, seed=0)
    blobs = tmp_path / "blobs.npz"
    obs.blobs.save(blobs)
    save_rig(rig, tmp_path / "rig.toml")
    matched = opticap(
        "match", str(blobs), "--rig", str(tmp_path / "rig.toml"), "--out", str(tmp_path / "p.npz")
    )
    assert matched.returncode == 0, matched.stderr
    assert "points in 30 frames" in matched.stdout and (tmp_path / "p.npz").is_file()
    tracked = opticap(
        "track", str(blobs), "--rig", str(tmp_path / "rig.toml"), "--rate", "100",
        "--out", str(tmp_path / "t.npz"), "--csv",
    )  # fmt: skip
    assert tracked.returncode == 0, tracked.stderr
    tracks = Trajectories.load(tmp_path / "t.npz")
    assert 38 <= tracks.n_markers <= 45 and (tmp_path / "t.csv").is_file()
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
