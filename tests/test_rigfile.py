"""Rig files: round trips, the real vendor and caliscope calibrations, and bad files."""

from __future__ import annotations

import gzip
import io
import logging
import os
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from opticap.errors import OpticapError, RigFileError
from opticap.io.rigfile import RIG_FORMAT_VERSION, import_caliscope, load_rig, save_rig
from opticap.model.camera import Camera
from opticap.model.rig import Rig, WorldFrame

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BTS = SHARED / "bts-gait9-7cam-ir"
CALISCOPE = SHARED / "charuco-4cam-caliscope" / "post_optimization"
CHARUCO = CALISCOPE / "calibration" / "extrinsic" / "CHARUCO"


def need(*paths: Path) -> None:
    for path in paths:
        if not path.exists():
            pytest.skip(f"real data not found: {path}")


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera rotation and translation of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


FISHEYE = ("cam_3", "cam_11")


def twelve_camera_rig(seed: int = 0) -> Rig:
    """cam_1..cam_12 on a ring (so sorted names would put cam_10 before cam_2); two fisheye."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(1, 13):
        angle = 2 * np.pi * i / 12 + rng.uniform(-0.1, 0.1)
        eye = [4.0 * np.cos(angle), 4.0 * np.sin(angle), rng.uniform(2.0, 3.0)]
        R, t = look_at(eye, [*rng.uniform(-0.3, 0.3, 2), 1.0])
        f = rng.uniform(550.0, 900.0)
        K = np.array([[f, 0.0, rng.uniform(630, 650)], [0.0, f, rng.uniform(350, 370)], [0, 0, 1]])
        name = f"cam_{i}"
        if name in FISHEYE:
            dist = np.array([0.05, -0.01, 0.002, -0.0005]) * rng.uniform(0.5, 1.5)
            cams.append(Camera(name, (1280, 720), K, dist, R, t, model="fisheye"))
        else:
            dist = np.array([-0.28, 0.09, 0.0012, -0.0008, -0.012]) * rng.uniform(0.5, 1.5)
            cams.append(Camera(name, (1280, 720), K, dist, R, t))
    world = WorldFrame(definition="floor", up=(0.0, 0.0, 1.0), origin="L-frame corner, x along")
    return Rig(cams, world, {"calibration": {"rms_px": 0.21, "frames": 240, "board": "charuco"}})


def scene_points(n: int = 500, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], size=(n, 3))


# ---------------------------------------------------------------------- round trip
@pytest.fixture
def saved(tmp_path):
    rig = twelve_camera_rig()
    path = save_rig(rig, tmp_path / "calibration.toml")
    return rig, path


def test_round_trip_keeps_names_order_and_projections(saved):
    rig, path = saved
    back = load_rig(path)
    assert back.names == rig.names == tuple(f"cam_{i}" for i in range(1, 13))
    X = scene_points()
    ours, theirs = rig.project(X), back.project(X)
    assert np.array_equal(np.isnan(ours), np.isnan(theirs))
    assert np.nanmax(np.abs(ours - theirs)) < 1e-12
    for before in rig:
        after = back[before.name]
        assert after.model == before.model and after.size == before.size
        np.testing.assert_array_equal(after.K, before.K)
        np.testing.assert_array_equal(after.dist, before.dist)
        np.testing.assert_array_equal(after.t_cam_from_world, before.t_cam_from_world)
        np.testing.assert_allclose(after.R_cam_from_world, before.R_cam_from_world, atol=1e-15)


def test_fisheye_cameras_round_trip(saved):
    rig, path = saved
    back = load_rig(path)
    assert [c.name for c in back if c.model == "fisheye"] == list(FISHEYE)
    X = scene_points(seed=2)
    for name in FISHEYE:
        cam = back[name]
        assert cam.dist.shape == (4,)
        ours = cam.project(X)
        front = cam.world_to_cam(X)[:, 2] > 0
        cv, _ = cv2.fisheye.projectPoints(
            X[front].reshape(-1, 1, 3), cam.rvec, cam.t_cam_from_world, cam.K, cam.dist
        )
        assert np.max(np.abs(ours[front] - cv.reshape(-1, 2))) < 1e-9
        assert np.max(np.abs(ours - rig[name].project(X))[front]) < 1e-12


def test_world_definition_and_calibration_metadata_round_trip(saved, tmp_path):
    rig, path = saved
    back = load_rig(path)
    assert back.world == rig.world
    assert back.metadata["calibration"] == {"rms_px": 0.21, "frames": 240, "board": "charuco"}
    vendor = Rig(rig.cameras[:2], WorldFrame("vendor", (0.0, 1.0, 0.0), origin="lab, y up"))
    again = load_rig(save_rig(vendor, tmp_path / "vendor.toml"))
    assert again.world == WorldFrame("vendor", (0.0, 1.0, 0.0), "m", "lab, y up")
    # the wrappers in opticap.model.rig are the same functions
    assert load_rig(save_rig(vendor, tmp_path / "v2.toml")).world == again.world


def test_file_layout_is_aniposelib_tables_plus_metadata(saved):
    rig, path = saved
    doc = tomllib.loads(path.read_text())
    camera_keys = [k for k in doc if k != "metadata"]
    assert set(doc) == {*camera_keys, "metadata"}
    assert all(isinstance(doc[k], dict) for k in doc)
    # aniposelib's order is sorted keys: it must be the rig order, with cam_10 after cam_9
    assert [doc[k]["name"] for k in sorted(camera_keys)] == list(rig.names)
    assert sorted(camera_keys) == camera_keys
    for key in camera_keys:
        table = doc[key]
        assert set(table) == {
            "name",
            "size",
            "matrix",
            "distortions",
            "rotation",
            "translation",
            "fisheye",
        }
        assert len(table["rotation"]) == 3  # Rodrigues, world to camera
        cam = rig[table["name"]]
        assert table["fisheye"] == (cam.model == "fisheye")
        np.testing.assert_allclose(table["translation"], cam.t_cam_from_world, rtol=0, atol=0)
    meta = doc["metadata"]
    assert meta["format"] == "opticap-rig"
    assert meta["version"] == RIG_FORMAT_VERSION
    assert meta["units"] == "m"
    assert meta["cameras"] == list(rig.names)
    assert meta["world"]["definition"] == "floor"


def test_save_is_atomic_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    rig = twelve_camera_rig()
    path = save_rig(rig, tmp_path / "calibration.toml")
    before = path.read_bytes()
    save_rig(rig.subset(["cam_2", "cam_1"]), path)  # overwriting works
    assert load_rig(path).names == ("cam_2", "cam_1")
    path.write_bytes(before)

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_rig(rig.subset(["cam_5"]), path)
    assert path.read_bytes() == before, "an interrupted save changed the file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.toml"]


def test_save_creates_missing_folders(tmp_path):
    path = save_rig(twelve_camera_rig(), tmp_path / "a" / "b" / "rig.toml")
    assert load_rig(path).names[0] == "cam_1"


# ---------------------------------------------------------------------- files of other tools
CAMERA_TABLE = """
[{key}]
name = "{name}"
size = [720, 480]
matrix = [[600.0, 0.0, 360.0], [0.0, 601.0, 240.0], [0.0, 0.0, 1.0]]
distortions = {dist}
rotation = {rotation}
translation = {translation}
"""


def camera_table(
    key: str = "cam_0",
    name: str = "a",
    dist: str = "[-0.2, 0.05, 0.001, -0.001, 0.0]",
    rotation: str = "[0.1, -0.2, 0.05]",
    translation: str = "[0.1, -0.2, 3.0]",
) -> str:
    return CAMERA_TABLE.format(
        key=key, name=name, dist=dist, rotation=rotation, translation=translation
    )


def test_aniposelib_file_without_metadata_keeps_file_order(tmp_path):
    text = "".join(
        camera_table(key=f"cam_{i}", name=name) for i, name in enumerate(["z", "b", "m"])
    )
    path = tmp_path / "calibration.toml"
    path.write_text(text)
    rig = load_rig(path)
    assert rig.names == ("z", "b", "m")
    assert rig.world.definition == "unknown"
    cam = rig["b"]
    np.testing.assert_allclose(cam.t_cam_from_world, [0.1, -0.2, 3.0])
    X = scene_points(50) * 0.3  # about 3 m in front of the camera
    cv, _ = cv2.projectPoints(X, np.array([0.1, -0.2, 0.05]), cam.t_cam_from_world, cam.K, cam.dist)
    assert np.max(np.abs(cam.project(X) - cv.reshape(-1, 2))) < 1e-9


def test_short_distortions_are_padded_and_rotation_matrix_accepted(tmp_path):
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in R)
    path = tmp_path / "calibration.toml"
    path.write_text(
        camera_table(name="two", dist="[-0.2, 0.05]", rotation=f"[{rows}]")
        + camera_table(key="cam_1", name="four", dist="[-0.2, 0.05, 0.001, -0.001]")
    )
    rig = load_rig(path)
    np.testing.assert_array_equal(rig["two"].dist, [-0.2, 0.05, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(rig["four"].dist, [-0.2, 0.05, 0.001, -0.001, 0.0])
    np.testing.assert_allclose(
        rig["two"].R_cam_from_world, rig["four"].R_cam_from_world, atol=1e-15
    )


def test_units_from_metadata_or_argument(tmp_path, caplog):
    path = tmp_path / "mm.toml"
    path.write_text(camera_table(translation="[100.0, -200.0, 3000.0]"))
    with caplog.at_level(logging.WARNING, logger="opticap.io.rigfile"):
        in_file_units = load_rig(path)
    assert "units='mm'" in caplog.text  # a 3 km camera: probably millimetres
    np.testing.assert_allclose(load_rig(path, units="mm")["a"].t_cam_from_world, [0.1, -0.2, 3.0])
    path.write_text(
        camera_table(translation="[100.0, -200.0, 3000.0]") + '[metadata]\nunits = "mm"\n'
    )
    np.testing.assert_allclose(load_rig(path)["a"].t_cam_from_world, [0.1, -0.2, 3.0])
    assert in_file_units["a"].t_cam_from_world[2] == 3000.0


# ---------------------------------------------------------------------- the real files
def read_detections(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``frame, camera, x, y`` rows: (M,) int frames, (M,) str cameras, (M, 2) px."""
    with gzip.open(path, "rt") as f:
        text = f.read()
    assert text.splitlines()[0] == "frame,camera,x,y"
    numbers = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, usecols=(0, 2, 3))
    cameras = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, usecols=(1,), dtype=str)
    return numbers[:, 0].astype(int), cameras, numbers[:, 1:]


@pytest.fixture(scope="module")
def bts():
    need(BTS / "calibration.toml", BTS / "vendor3d.npz", BTS / "detections.csv.gz")
    vendor = np.load(BTS / "vendor3d.npz")
    return (
        load_rig(BTS / "calibration.toml"),
        vendor["xyz_m"],
        read_detections(BTS / "detections.csv.gz"),
    )


def nearest_centroid_px(cam: Camera, xyz_m, detections, detected_by: str | None = None):
    """Distance, px, from each vendor point projected into the image to the nearest
    2D centroid of the same frame (of camera ``detected_by``, default the same camera)."""
    from scipy.spatial import cKDTree

    frames, cameras, xy = detections
    mine = cameras == (detected_by or cam.name)
    # frames 1e4 px apart: the nearest centroid is always one of the same frame
    tree = cKDTree(np.column_stack([xy[mine], frames[mine] * 1e4]))
    frame_of = np.broadcast_to(np.arange(xyz_m.shape[1]), xyz_m.shape[:2]).reshape(-1)
    points = xyz_m.reshape(-1, 3)
    seen = np.all(np.isfinite(points), axis=1)
    xy_px = cam.project(points[seen])
    inside = cam.in_image(xy_px)
    distance, _ = tree.query(np.column_stack([xy_px[inside], frame_of[seen][inside] * 1e4]))
    return distance


def test_bts_calibration_loads(bts):
    rig, xyz_m, _ = bts
    assert rig.names == tuple(f"cam{i}" for i in range(1, 8))
    assert all(cam.size == (512, 384) and cam.model == "opencv" for cam in rig)
    assert xyz_m.shape == (30, 1686, 3)
    # the parsed cameras project as cv2 does with the file's raw numbers
    doc = tomllib.loads((BTS / "calibration.toml").read_text())
    X = xyz_m[:, ::50].reshape(-1, 3).astype(np.float64)
    X = X[np.all(np.isfinite(X), axis=1)]
    for table in (v for k, v in doc.items() if k != "metadata"):
        cv, _ = cv2.projectPoints(
            X,
            np.array(table["rotation"]),
            np.array(table["translation"]),
            np.array(table["matrix"]),
            np.array(table["distortions"]),
        )
        assert np.max(np.abs(rig[table["name"]].project(X) - cv.reshape(-1, 2))) < 1e-9


def test_bts_vendor_3d_reprojects_onto_the_detected_centroids(bts):
    """Median distance to the nearest centroid of the vendor points that found one within
    3 px; occluded markers find none (share 0.54 for cam5, 0.69-0.84 for the others)."""
    rig, xyz_m, detections = bts
    for cam in rig:
        distance = nearest_centroid_px(cam, xyz_m, detections)
        matched = distance < 3.0
        median = float(np.median(distance[matched]))
        assert median < 0.3, f"{cam.name}: median {median:.3f} px"
        assert matched.mean() > 0.45, f"{cam.name}: only {matched.mean():.0%} matched"
    # and identity matters: cam1's calibration against cam2's centroids matches nothing
    wrong = nearest_centroid_px(rig["cam1"], xyz_m, detections, detected_by="cam2")
    assert np.mean(wrong < 3.0) < 0.1


def read_csv(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")


def test_caliscope_import_reprojects_the_board_corners():
    need(CALISCOPE / "camera_array.toml", CHARUCO / "xyz_CHARUCO.csv", CHARUCO / "xy_CHARUCO.csv")
    path = CALISCOPE / "camera_array.toml"
    rig = import_caliscope(path)
    assert rig.names == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert rig.world.definition == "vendor"
    doc = tomllib.loads(path.read_text())
    for table in doc["cameras"].values():
        cam = rig[f"cam_{table['cam_id']}"]
        assert cam.size == (1280, 720)
        # caliscope stores x_cam = R X + t: the matrix is R_cam_from_world itself
        np.testing.assert_allclose(cam.R_cam_from_world, table["rotation"], atol=1e-12)
        np.testing.assert_array_equal(cam.t_cam_from_world, table["translation"])

    xyz = read_csv(CHARUCO / "xyz_CHARUCO.csv")
    xy = read_csv(CHARUCO / "xy_CHARUCO.csv")
    index = {
        (int(s), int(o), int(k)): i
        for i, (s, o, k) in enumerate(
            zip(xyz["sync_index"], xyz["object_id"], xyz["keypoint_id"], strict=True)
        )
    }
    points = np.column_stack([xyz["x_coord"], xyz["y_coord"], xyz["z_coord"]])
    for cam in rig:
        rows = xy[xy["cam_id"] == int(cam.name.removeprefix("cam_"))]
        which = np.array(
            [
                index.get((int(s), int(o), int(k)), -1)
                for s, o, k in zip(
                    rows["sync_index"], rows["object_id"], rows["keypoint_id"], strict=True
                )
            ]
        )
        assert len(rows) > 300 and np.all(which >= 0)
        observed_px = np.column_stack([rows["img_loc_x"], rows["img_loc_y"]])
        error = np.linalg.norm(cam.project(points[which]) - observed_px, axis=1)
        assert np.median(error) < 2.0, f"{cam.name}: median {np.median(error):.2f} px"


CALISCOPE_CAMERA = """
[cameras.{key}]
cam_id = {cam_id}
size = [1280, 720]
matrix = [[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]]
distortions = [-0.3, 0.05, 0.0, 0.0, 0.06]
ignore = {ignore}
{pose}
"""
CALISCOPE_POSE = """rotation = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
translation = [0.1, 0.2, 2.0]"""


def caliscope_camera(key: int, cam_id: int, ignore: bool = False, pose: str = CALISCOPE_POSE):
    return CALISCOPE_CAMERA.format(key=key, cam_id=cam_id, ignore=str(ignore).lower(), pose=pose)


def test_caliscope_ignored_cameras_are_left_out_and_ids_name_the_cameras(tmp_path):
    path = tmp_path / "camera_array.toml"
    path.write_text(
        caliscope_camera(0, 10)
        + caliscope_camera(1, 2, ignore=True, pose="")
        + caliscope_camera(2, 3)
    )
    rig = import_caliscope(path)
    assert rig.names == ("cam_10", "cam_3")
    X = np.array([[2.0, 0.0, 0.0]])  # world x is the camera's z (forward)
    np.testing.assert_allclose(rig["cam_10"].world_to_cam(X), [[0.1, 0.2, 4.0]])


@pytest.mark.parametrize(
    ("text", "camera", "field"),
    [
        ("", None, None),
        ("[cameras]\n", None, None),
        (caliscope_camera(0, 0, pose="translation = [0.0, 0.0, 1.0]"), "cam_0", "rotation"),
        (caliscope_camera(0, 1) + caliscope_camera(1, 1), None, None),
        ("[cameras]\n0 = 5\n", None, None),
    ],
    ids=["empty", "no-tables", "not-posed", "duplicate-id", "not-a-table"],
)
def test_bad_caliscope_files(tmp_path, text, camera, field):
    path = tmp_path / "camera_array.toml"
    path.write_text(text)
    with pytest.raises(RigFileError) as info:
        import_caliscope(path)
    check_message(info.value, path, camera, field)


# ---------------------------------------------------------------------- bad rig files
def check_message(error: RigFileError, path: Path, camera: str | None, field: str | None):
    message = str(error)
    assert isinstance(error, OpticapError)
    assert "\n" not in message, "one line"
    assert str(path) in message
    if camera is not None:
        assert f"camera {camera!r}" in message and error.camera == camera
    if field is not None:
        assert f"field {field!r}" in message and error.field == field


GOOD = camera_table()
BAD_FILES = {
    # name: (text, camera, field, words in the message)
    "missing-matrix": (
        "\n".join(line for line in GOOD.splitlines() if not line.startswith("matrix")),
        "a",
        "matrix",
        "missing",
    ),
    "matrix-2x3": (
        GOOD.replace(
            "[[600.0, 0.0, 360.0], [0.0, 601.0, 240.0], [0.0, 0.0, 1.0]]",
            "[[600.0, 0.0, 360.0], [0.0, 601.0, 240.0]]",
        ),
        "a",
        "matrix",
        "[3, 3]",
    ),
    "distortions-3": (camera_table(dist="[-0.2, 0.05, 0.001]"), "a", "distortions", "[5]"),
    "fisheye-distortions-5": (GOOD + "fisheye = true\n", "a", "distortions", "[4]"),
    "nan-translation": (camera_table(translation="[0.0, nan, 3.0]"), "a", "translation", "finite"),
    "inf-rotation": (camera_table(rotation="[inf, 0.0, 0.0]"), "a", "rotation", "finite"),
    "text-rotation": (camera_table(rotation='"identity"'), "a", "rotation", "numbers"),
    "scaled-rotation": (
        camera_table(rotation="[[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]]"),
        "a",
        "rotation",
        "not a rotation",
    ),
    "mirror-rotation": (
        camera_table(rotation="[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]"),
        "a",
        "rotation",
        "determinant",
    ),
    "skewed-matrix": (GOOD.replace("[[600.0, 0.0,", "[[600.0, 3.0,"), "a", "matrix", "skew"),
    "negative-focal": (GOOD.replace("[[600.0,", "[[-600.0,"), "a", "matrix", "positive"),
    "size-3": (GOOD.replace("[720, 480]", "[720, 480, 3]"), "a", "size", "width"),
    "size-zero": (GOOD.replace("[720, 480]", "[0, 480]"), "a", "size", "width"),
    "fisheye-not-bool": (GOOD + 'fisheye = "yes"\n', "a", "fisheye", "true or false"),
    "name-not-text": (GOOD.replace('name = "a"', "name = 7"), "cam_0", "name", "string"),
    "duplicate-names": (GOOD + camera_table(key="cam_1"), "a", "name", "duplicate"),
    "top-level-value": ('title = "lab"\n' + GOOD, None, None, "'title'"),
    "invalid-toml": (GOOD.replace("[cam_0]", "[cam_0"), None, None, "not valid TOML"),
    "duplicate-table": (GOOD + GOOD, None, None, "not valid TOML"),
    "empty": ("", None, None, "no camera tables"),
    "only-metadata": ('[metadata]\nformat = "opticap-rig"\n', None, None, "no camera tables"),
    "not-utf8": (b"\xff\xfe[cam_0]\n", None, None, "cannot read"),
    "metadata-cameras-missing": (
        GOOD + '[metadata]\ncameras = ["a", "b"]\n',
        None,
        "metadata.cameras",
        "'b'",
    ),
    "metadata-cameras-repeated": (
        GOOD + camera_table(key="cam_1", name="b") + '[metadata]\ncameras = ["a", "a", "b"]\n',
        None,
        "metadata.cameras",
        "lists",
    ),
    "metadata-cameras-not-list": (
        GOOD + '[metadata]\ncameras = "a"\n',
        None,
        "metadata.cameras",
        "lists",
    ),
    "version-too-new": (
        GOOD + f'[metadata]\nformat = "opticap-rig"\nversion = {RIG_FORMAT_VERSION + 1}\n',
        None,
        "metadata.version",
        "newer",
    ),
    "metadata-not-table": ("metadata = 3\n" + GOOD, None, "metadata", "table"),
    "unknown-units": (GOOD + '[metadata]\nunits = "inch"\n', None, "metadata.units", "inch"),
    "unknown-world": (
        GOOD + '[metadata.world]\ndefinition = "ceiling"\n',
        None,
        "metadata.world.definition",
        "ceiling",
    ),
    "up-not-unit": (
        GOOD + "[metadata.world]\nup = [0.0, 0.0, 2.0]\n",
        None,
        "metadata.world.up",
        "unit",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_rig_files_raise_rig_file_error_naming_file_camera_and_field(tmp_path, case):
    text, camera, field, words = BAD_FILES[case]
    path = tmp_path / f"{case}.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(RigFileError) as info:
        load_rig(path)
    check_message(info.value, path, camera, field)
    assert words in str(info.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(RigFileError, match="not found") as info:
        load_rig(tmp_path / "nope.toml")
    check_message(info.value, tmp_path / "nope.toml", None, None)
    with pytest.raises(RigFileError, match="folder"):
        load_rig(tmp_path)
    with pytest.raises(RigFileError, match="not found"):
        import_caliscope(tmp_path / "camera_array.toml")


# Bugs in src/opticap/io/rigfile.py: these fail until it is fixed (see the report).
@pytest.mark.parametrize(
    ("text", "camera", "field"),
    [
        # _rotation: np.shape() of a ragged list raises ValueError
        (camera_table(rotation="[[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]]"), "a", "rotation"),
        # load_rig: `unit not in _UNIT_SCALE` raises TypeError for a list
        (GOOD + '[metadata]\nunits = ["m"]\n', None, "metadata.units"),
        # load_rig: names compared as str(), then looked up as given: KeyError 1
        (
            GOOD.replace('name = "a"', 'name = "1"') + "[metadata]\ncameras = [1]\n",
            None,
            "metadata.cameras",
        ),
        # _camera_from_table: float(v) of an integer beyond float range: OverflowError
        (GOOD.replace("[720, 480]", f"[{10**400}, 480]"), "a", "size"),
        # _camera_from_table: True is an int, so `size = [true, 480]` loads as 1 px wide
        (GOOD.replace("[720, 480]", "[true, 480]"), "a", "size"),
    ],
    ids=["ragged-rotation", "units-not-text", "cameras-not-text", "size-overflow", "size-bool"],
)
def test_malformed_values_still_raise_rig_file_error(tmp_path, text, camera, field):
    path = tmp_path / "calibration.toml"
    path.write_text(text)
    with pytest.raises(RigFileError) as info:
        load_rig(path)
    check_message(info.value, path, camera, field)


# ---------------------------------------------------------------------- inline arrays (#24)
def assert_file_holds(path: Path, rig: Rig) -> None:
    """The file's numbers are the rig's, bit for bit (``repr``-exact)."""
    doc = tomllib.loads(path.read_text())
    tables = [doc[k] for k in doc if k != "metadata"]
    for cam, table in zip(rig, tables, strict=True):
        for key, value in (
            ("matrix", cam.K),
            ("distortions", cam.dist),
            ("rotation", cam.rvec),
            ("translation", cam.t_cam_from_world),
        ):
            assert np.array_equal(table[key], value), (cam.name, key)
            assert list(map(repr, np.ravel(table[key]).tolist())) == list(
                map(repr, value.ravel().tolist())
            )


def assert_same_cameras(back: Rig, rig: Rig) -> None:
    """Names, order, sizes, models and every array identical (``np.array_equal``)."""
    assert back.names == rig.names
    for before, after in zip(rig, back, strict=True):
        assert after.size == before.size and after.model == before.model
        assert np.array_equal(after.K, before.K)
        assert np.array_equal(after.dist, before.dist)
        assert np.array_equal(after.R_cam_from_world, before.R_cam_from_world)
        assert np.array_equal(after.t_cam_from_world, before.t_cam_from_world)


def test_a_twelve_camera_rig_file_has_one_line_per_value(tmp_path):
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(12, (1280, 720), focal_px=1000.0, seed=0)
    path = save_rig(rig, tmp_path / "calibration.toml")
    lines = path.read_text().splitlines()
    assert len(lines) <= 150  # 122 (tomli_w's layout: 535)
    assert sum(line.startswith("matrix = [[") and line.endswith("]]") for line in lines) == 12
    assert_file_holds(path, rig)
    back = load_rig(path)
    for before, after in zip(rig, back, strict=True):
        # the file holds the Rodrigues vector: R comes back to the last bits only
        np.testing.assert_allclose(after.R_cam_from_world, before.R_cam_from_world, atol=1e-15)
    # saving what was read changes no line but, in the last digits, the Rodrigues vectors
    # (the camera keeps R; rvec -> R -> rvec is exact to a few ulps only)
    again = save_rig(back, tmp_path / "again.toml").read_text().splitlines()
    changed = [a for a, b in zip(lines, again, strict=True) if a != b]
    assert all(line.startswith("rotation = ") for line in changed)


def test_the_old_multiline_layout_reads_the_same(saved, tmp_path):
    import tomli_w

    rig, path = saved
    doc = tomllib.loads(path.read_text())
    old = tmp_path / "old.toml"
    old.write_text(tomli_w.dumps(doc))  # what save_rig wrote before #24: one element a line
    assert len(old.read_text().splitlines()) > 500 >= 150 >= len(path.read_text().splitlines())
    assert tomllib.loads(old.read_text()) == doc  # compared by content
    assert_file_holds(old, rig)
    assert_same_cameras(load_rig(old), load_rig(path))
    assert load_rig(old).world == load_rig(path).world
    assert load_rig(old).metadata == load_rig(path).metadata


def test_calibration_metadata_lists_of_tables_stay_readable(tmp_path):
    rig = twelve_camera_rig()
    links = [
        {"a": a, "b": b, "n_views": 12, "n_corners": 480, "in_tree": a == "cam_1"}
        for a, b in zip(rig.names[:-1], rig.names[1:], strict=True)
    ]
    calibration = {
        "method": "board",
        "rms_px": {name: 0.2 + 0.01 * i for i, name in enumerate(rig.names)},
        "links": links,
        "floor": {"method": "board", "cameras": ["cam_1", "cam_2"], "fit_rms_mm": 0.4},
    }
    path = save_rig(Rig(rig.cameras, rig.world, {"calibration": calibration}), tmp_path / "c.toml")
    text = path.read_text()
    assert len(text.splitlines()) <= 150 + len(links)  # one line per link
    assert load_rig(path).metadata["calibration"] == calibration
