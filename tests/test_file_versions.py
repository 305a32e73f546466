"""Every file opticap writes says what it is and its format version (#24); TOML files are
written with every array on one line and read back bit for bit; older layouts still read."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from opticap.errors import MarkerSetError, OpticapError, SceneError
from opticap.fileio import toml_text
from opticap.io.rigfile import RIG_FORMAT_VERSION, save_rig
from opticap.labelling.label import SUBJECT_MODEL_VERSION, SubjectModel
from opticap.model.blobs import Blobs
from opticap.model.markerset import MARKERSET_FORMAT_VERSION, markerset, parse_markerset
from opticap.model.points import Points
from opticap.model.trajectories import Trajectories
from opticap.outputs.export import EXPORT_RECORD_VERSION, export_trajectories
from opticap.outputs.report import QUALITY_FORMAT_VERSION, write_report
from opticap.reconstruct import (
    SETTINGS_FORMAT_VERSION,
    ReconstructSettings,
    default_settings_toml,
    load_settings,
    settings_toml,
)
from opticap.synth.rigs import ring_rig
from opticap.synth.scene import SCENE_FORMAT_VERSION, Scene, load_scene, scene_toml


# ---------------------------------------------------------------------- toml_text
def test_toml_text_floats_read_back_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    values = [
        *rng.normal(0, 1e3, 200).tolist(),
        *(10.0 ** rng.uniform(-320, 308, 100)).tolist(),
        0.1,
        -0.0,
        5e-324,
        1e16,
        1.7976931348623157e308,
        math.inf,
        -math.inf,
    ]
    back = tomllib.loads(toml_text({"t": {"v": values, "m": [values[:3], values[3:6]]}}))
    assert list(map(repr, back["t"]["v"])) == list(map(repr, values))
    assert back["t"]["m"] == [values[:3], values[3:6]]
    assert math.isnan(tomllib.loads(toml_text({"x": [math.nan]}))["x"][0])


def test_toml_text_reads_back_as_the_document_and_writes_arrays_on_one_line() -> None:
    doc = {
        "seed": 3,
        "odd key": {"s": 'quote " backslash \\ newline \n tab \t bell \x07 del \x7f é', "e": []},
        "a": {
            "matrix": [[1.5, 0.0, 2.0], [0.0, 1.5, 3.0], [0.0, 0.0, 1.0]],
            "flags": [True, False],
            "names": ["x", "y"],
            "empty": {},
            "links": [{"a": "cam1", "b": "cam2", "n": 3}, {"a": "cam2", "b": "cam3", "n": 4}],
            "poses": [{"R": [[1.0, 0.0], [0.0, 1.0]]}, {"R": [[0.0, 1.0], [1.0, 0.0]]}],
            "sub": {"deep": {"k": -1}},
        },
    }
    text = toml_text(doc)
    assert tomllib.loads(text) == doc
    lines = text.splitlines()
    assert "matrix = [[1.5, 0.0, 2.0], [0.0, 1.5, 3.0], [0.0, 0.0, 1.0]]" in lines
    assert '    { a = "cam1", b = "cam2", n = 3 },' in lines  # small tables: one a line
    assert lines.count("[[a.poses]]") == 2  # tables holding arrays: [[...]] of their own
    assert '["odd key"]' in lines and "[a.empty]" in lines
    # the same document as tomli_w lays it out: 4 times the lines, the same content
    assert tomllib.loads(tomli_w.dumps(doc)) == tomllib.loads(text)


def test_toml_text_refuses_values_toml_cannot_hold() -> None:
    with pytest.raises(TypeError, match="NoneType"):
        toml_text({"a": {"x": None}})


# ---------------------------------------------------------------------- every file's version
def small_trajectories() -> Trajectories:
    t = np.linspace(0, 1, 25)
    positions = np.stack([np.c_[t, 0 * t, 1 + 0 * t], np.c_[0 * t, t, 1 + 0 * t]], axis=1)
    return Trajectories.from_positions(positions, ["m1", "m2"], 25.0)


def test_rig_file_version(tmp_path: Path) -> None:
    path = save_rig(ring_rig(4, (640, 480), focal_px=500.0, seed=1), tmp_path / "rig.toml")
    meta = tomllib.loads(path.read_text())["metadata"]
    assert (meta["format"], meta["version"]) == ("opticap-rig", RIG_FORMAT_VERSION)
    assert RIG_FORMAT_VERSION == 1  # the inline layout kept version 1 (docs/formats.md)


def test_npz_tables_carry_their_kind_and_version(tmp_path: Path) -> None:
    names = ["cam1", "cam2"]
    files = {
        "blobs": Blobs.empty(names).save(tmp_path / "a.blobs.npz"),
        "points": Points.empty(names).save(tmp_path / "a.points.npz"),
        "trajectories": small_trajectories().save(tmp_path / "a.traj.npz"),
    }
    for kind, path in files.items():
        with np.load(path, allow_pickle=False) as npz:
            assert str(npz["opticap_format"]) == kind
            assert int(npz["format_version"]) == 1


def test_settings_file_version_and_layout(tmp_path: Path) -> None:
    settings = ReconstructSettings()
    table = tomllib.loads(settings_toml(settings))
    assert (table["format"], table["version"]) == ("opticap-settings", SETTINGS_FORMAT_VERSION)
    assert tomllib.loads(default_settings_toml()) == table
    assert "u_range = [-0.436, -0.15]" in default_settings_toml().splitlines()
    path = tmp_path / "settings.toml"
    path.write_text(settings_toml(settings))
    assert load_settings(path).to_dict() == settings.to_dict()
    # a settings file written before #24: tomli_w's layout, no format or version
    old = tmp_path / "old.toml"
    old.write_text(tomli_w.dumps(settings.to_dict()))
    assert load_settings(old).to_dict() == settings.to_dict()
    newer = tmp_path / "newer.toml"
    newer.write_text(f"version = {SETTINGS_FORMAT_VERSION + 1}\n")
    with pytest.raises(OpticapError, match=r"newer\.toml: settings format version 2 is newer"):
        load_settings(newer)
    other = tmp_path / "other.toml"
    other.write_text('format = "opticap-rig"\n')
    with pytest.raises(OpticapError, match="not an opticap settings file"):
        load_settings(other)


def test_scene_file_version(tmp_path: Path) -> None:
    text = scene_toml(Scene(seed=5))
    table = tomllib.loads(text)
    assert (table["format"], table["version"]) == ("opticap-scene", SCENE_FORMAT_VERSION)
    path = tmp_path / "scene.toml"
    path.write_text(text)
    assert load_scene(path).to_dict() == Scene(seed=5).to_dict()
    old = tmp_path / "old.toml"
    old.write_text(tomli_w.dumps(Scene(seed=5).to_dict()))  # before #24: no format, version
    assert load_scene(old).to_dict() == Scene(seed=5).to_dict()
    old.write_text("version = 2\n")
    with pytest.raises(SceneError, match="scene format version 2 is newer"):
        load_scene(old)


def test_marker_set_version() -> None:
    ms = markerset("seed10")  # the shipped files leave the version out: version 1
    text = ms.to_toml()
    assert tomllib.loads(text)["markerset"]["version"] == MARKERSET_FORMAT_VERSION == 1
    assert parse_markerset(text, "copy.toml").markers == ms.markers
    with pytest.raises(MarkerSetError, match="format version 2 is newer"):
        parse_markerset(text.replace("version = 1", "version = 2"), "newer.toml")


def test_subject_model_version(tmp_path: Path) -> None:
    model = SubjectModel(
        "seed10", ("a", "b"), np.array([[0, 1]]), np.array([0.3]), np.array([0.01]),
        np.array([10]), "test",
    )  # fmt: skip
    path = model.save(tmp_path / "model.toml")
    assert tomllib.loads(path.read_text())["version"] == SUBJECT_MODEL_VERSION == 1


def test_export_record_and_quality_json_versions(tmp_path: Path) -> None:
    traj = small_trajectories()
    done = export_trajectories(traj, tmp_path / "out", name="walk")
    record = json.loads(done.record.read_text())
    assert (record["format"], record["version"]) == ("opticap-export", EXPORT_RECORD_VERSION)
    paths = write_report(tmp_path / "report", traj)
    quality = json.loads(paths.json.read_text())
    assert (quality["format"], quality["version"]) == ("opticap-quality", QUALITY_FORMAT_VERSION)
