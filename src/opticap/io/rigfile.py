"""Rig files: the ``calibration.toml`` layout of aniposelib, anipose, Pose2Sim and FreeMoCap.

Layout (see ``docs/formats.md``)::

    [cam_00]                      # one table per camera; keys zero-padded so that
    name = "left"                 # aniposelib's sorted-key order is the rig order
    size = [720, 480]             # width, height, px
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]      # (k1, k2, k3, k4) when fisheye = true
    rotation = [rx, ry, rz]       # Rodrigues vector, world -> camera
    translation = [tx, ty, tz]    # world -> camera, metres
    fisheye = false

    [metadata]                    # everything of opticap's own, which aniposelib skips
    format = "opticap-rig"
    version = 1
    units = "m"
    cameras = ["left", "right"]   # the rig order, by name
    [metadata.world]
    definition = "floor"
    up = [0.0, 0.0, 1.0]
    origin = "..."

aniposelib loads every top-level table except ``[metadata]`` as a camera, in
sorted key order (``cam_10`` before ``cam_2``); opticap reads the camera order
from ``metadata.cameras`` when present and otherwise keeps the order of the file.
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from opticap.errors import RigFileError
from opticap.fileio import toml_text, write_bytes
from opticap.model.camera import Camera, CameraModelError
from opticap.model.geometry import rotation_from_rodrigues
from opticap.model.rig import Rig, WorldFrame

__all__ = ["RIG_FORMAT_VERSION", "import_caliscope", "load_rig", "rig_to_toml", "save_rig"]

logger = logging.getLogger(__name__)

#: The rig file's layout version, in ``metadata.version``. Still 1 since arrays are
#: written on one line (#24): the keys and values are those of version 1, and every
#: TOML reader reads both layouts the same, older opticap included.
RIG_FORMAT_VERSION = 1
_UNIT_SCALE = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
_WORLD_DEFINITIONS = ("floor", "upright-board", "wand", "vendor", "synthetic", "unknown")


def _read_toml(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise RigFileError("file not found", path)
    if path.is_dir():
        raise RigFileError("is a folder, expected a TOML rig file", path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"not valid TOML: {exc}", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigFileError(f"cannot read: {exc}", path) from None


def _numbers(
    value: Any, shape: tuple[int, ...], path: Path, camera: str | None, field: str
) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise RigFileError(
            f"expected numbers of shape {list(shape)}, got {value!r}", path, camera, field
        ) from None
    if array.shape != shape:
        raise RigFileError(
            f"expected shape {list(shape)}, got {list(array.shape)}", path, camera, field
        )
    if not np.all(np.isfinite(array)):
        raise RigFileError("contains non-finite numbers", path, camera, field)
    return array


def _rotation(value: Any, path: Path, camera: str) -> np.ndarray:
    if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
        return _numbers(value, (3, 3), path, camera, "rotation")
    rvec = _numbers(value, (3,), path, camera, "rotation")
    return rotation_from_rodrigues(rvec)


def _camera_from_table(table: Mapping[str, Any], key: str, path: Path, scale: float) -> Camera:
    if not isinstance(table, Mapping):
        raise RigFileError("expected a table", path, key)
    label = str(table.get("name", key))
    for required in ("size", "matrix", "distortions", "rotation", "translation"):
        if required not in table:
            raise RigFileError("missing", path, label, required)
    name = table.get("name", key)
    if not isinstance(name, str) or not name.strip():
        raise RigFileError(f"expected a non-empty string, got {name!r}", path, key, "name")
    size = table["size"]
    if (
        not isinstance(size, list)
        or len(size) != 2
        or not all(
            isinstance(v, int | float)
            and not isinstance(v, bool)
            and 0 < v < 2**31
            and float(v).is_integer()
            for v in size
        )
    ):
        raise RigFileError(f"expected [width, height] in pixels, got {size!r}", path, name, "size")
    fisheye = table.get("fisheye", False)
    if not isinstance(fisheye, bool):
        raise RigFileError(f"expected true or false, got {fisheye!r}", path, name, "fisheye")
    n_dist = 4 if fisheye else 5
    dist_value = table["distortions"]
    dist_len = len(dist_value) if isinstance(dist_value, list) else -1
    if not fisheye and dist_len in (2, 4):
        dist_value = list(dist_value) + [0.0] * (5 - dist_len)
    dist = _numbers(dist_value, (n_dist,), path, name, "distortions")
    K = _numbers(table["matrix"], (3, 3), path, name, "matrix")
    R = _rotation(table["rotation"], path, name)
    t = _numbers(table["translation"], (3,), path, name, "translation") * scale
    try:
        return Camera(
            name=name,
            size=(int(size[0]), int(size[1])),
            K=K,
            dist=dist,
            R_cam_from_world=R,
            t_cam_from_world=t,
            model="fisheye" if fisheye else "opencv",
        )
    except CameraModelError as exc:
        raise RigFileError(exc.reason, path, name, exc.field) from None


def _world_from_metadata(meta: Mapping[str, Any], path: Path) -> WorldFrame:
    world = meta.get("world", {})
    if not isinstance(world, Mapping):
        raise RigFileError("expected a table", path, None, "metadata.world")
    definition = world.get("definition", "unknown")
    if definition not in _WORLD_DEFINITIONS:
        raise RigFileError(
            f"expected one of {list(_WORLD_DEFINITIONS)}, got {definition!r}",
            path,
            None,
            "metadata.world.definition",
        )
    up = _numbers(world.get("up", [0.0, 0.0, 1.0]), (3,), path, None, "metadata.world.up")
    norm = float(np.linalg.norm(up))
    if not math.isclose(norm, 1.0, rel_tol=1e-6):
        raise RigFileError(
            f"expected a unit vector, got length {norm:.6g}", path, None, "metadata.world.up"
        )
    return WorldFrame(
        definition=definition,
        up=(float(up[0]), float(up[1]), float(up[2])),
        units="m",
        origin=str(world.get("origin", "")),
    )


def load_rig(path: str | Path, units: str | None = None) -> Rig:
    """Read a rig from a ``calibration.toml`` file (aniposelib / anipose / Pose2Sim layout).

    Parameters
    ----------
    path : str or Path
        The file.
    units : {"m", "mm", "cm"}, optional
        Unit of the translations, for files from other tools that do not say
        (anipose files are often in mm). Default: ``metadata.units`` of the
        file, else metres.

    Returns
    -------
    Rig with translations in metres.

    Raises
    ------
    RigFileError
        One line naming the file, the camera and the field that is wrong.
    """
    path = Path(path)
    data = _read_toml(path)
    meta = data.get("metadata", {})
    if not isinstance(meta, Mapping):
        raise RigFileError("expected a table", path, None, "metadata")
    version = meta.get("version", RIG_FORMAT_VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or version > RIG_FORMAT_VERSION:
        raise RigFileError(
            f"rig format version {version!r} is newer than this opticap reads "
            f"({RIG_FORMAT_VERSION}); upgrade opticap",
            path,
            None,
            "metadata.version",
        )
    unit = units or meta.get("units", "m")
    if not isinstance(unit, str) or unit not in _UNIT_SCALE:
        raise RigFileError(
            f"expected one of {list(_UNIT_SCALE)}, got {unit!r}", path, None, "metadata.units"
        )
    tables = {k: v for k, v in data.items() if k != "metadata"}
    if not tables:
        raise RigFileError("no camera tables (expected [cam_0], [cam_1], ...)", path)
    cameras: dict[str, Camera] = {}
    for key, table in tables.items():
        if not isinstance(table, Mapping):
            raise RigFileError(
                f"top-level key {key!r} is not a camera table (only [metadata] may hold "
                "other data)",
                path,
            )
        cam = _camera_from_table(table, key, path, _UNIT_SCALE[unit])
        if cam.name in cameras:
            raise RigFileError(
                f"duplicate camera name (tables [{key}] and another)", path, cam.name, "name"
            )
        cameras[cam.name] = cam

    order = meta.get("cameras")
    if order is not None:
        if (
            not isinstance(order, list)
            or not all(isinstance(name, str) for name in order)
            or sorted(order) != sorted(cameras)
            or len(set(order)) != len(order)
        ):
            raise RigFileError(
                f"lists {order!r}, but the file's cameras are {sorted(cameras)}",
                path,
                None,
                "metadata.cameras",
            )
        ordered = [cameras[name] for name in order]
    else:
        ordered = list(cameras.values())

    if units is None and "units" not in meta:
        farthest = max(float(np.linalg.norm(c.center_world)) for c in ordered)
        if farthest > 100.0:
            logger.warning(
                "%s: camera centres up to %.0f units from the origin and no units given; "
                "if translations are in millimetres, load with units='mm'",
                path,
                farthest,
            )
    calibration = meta.get("calibration", {})
    extra = {"calibration": dict(calibration)} if isinstance(calibration, Mapping) else {}
    return Rig(ordered, _world_from_metadata(meta, path), extra)


def _camera_key(index: int, count: int) -> str:
    width = max(2, len(str(count - 1)))
    return f"cam_{index:0{width}d}"


def rig_to_toml(rig: Rig) -> str:
    """The rig file's text (see :func:`save_rig`)."""
    doc: dict[str, Any] = {}
    for i, cam in enumerate(rig.cameras):
        doc[_camera_key(i, len(rig))] = {
            "name": cam.name,
            "size": [cam.width, cam.height],
            "matrix": cam.K.tolist(),
            "distortions": cam.dist.tolist(),
            "rotation": cam.rvec.tolist(),
            "translation": cam.t_cam_from_world.tolist(),
            "fisheye": cam.model == "fisheye",
        }
    meta: dict[str, Any] = {
        "format": "opticap-rig",
        "version": RIG_FORMAT_VERSION,
        "units": "m",
        "cameras": list(rig.names),
        "adjusted": False,
        "world": {
            "definition": rig.world.definition,
            "up": list(rig.world.up),
            "origin": rig.world.origin,
        },
    }
    calibration = rig.metadata.get("calibration")
    if isinstance(calibration, Mapping) and calibration:
        meta["calibration"] = _toml_safe(calibration)
    doc["metadata"] = meta
    return toml_text(doc)


def _toml_safe(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, np.ndarray):
        return _toml_safe(value.tolist())
    if isinstance(value, list | tuple):
        return [_toml_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_rig(rig: Rig, path: str | Path) -> Path:
    """Write a rig file in the aniposelib layout, opticap's own data under ``[metadata]``.

    Every array is on one line (:func:`opticap.fileio.toml_text`): a camera is nine
    lines, and floats read back bit for bit.

    The file is written to a temporary name and renamed, so an interrupted
    write never leaves a half-written rig.
    """
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_bytes(path, rig_to_toml(rig).encode())


def import_caliscope(path: str | Path) -> Rig:
    """Read caliscope's ``camera_array.toml`` (rotation matrices, ``x_cam = R X + t``, metres).

    Cameras marked ``ignore = true`` are left out. Names are ``cam_<cam_id>``.
    """
    path = Path(path)
    data = _read_toml(path)
    tables = data.get("cameras")
    if not isinstance(tables, Mapping) or not tables:
        raise RigFileError("no [cameras.N] tables: not a caliscope camera_array.toml", path)
    cameras = []
    for key, table in tables.items():
        if not isinstance(table, Mapping):
            raise RigFileError("expected a table", path, f"cameras.{key}")
        if table.get("ignore", False):
            continue
        cam_id = table.get("cam_id", key)
        entry = dict(table)
        entry["name"] = f"cam_{cam_id}"
        for required in ("rotation", "translation"):
            if required not in entry:
                raise RigFileError(
                    "missing (camera not posed by caliscope?)", path, entry["name"], required
                )
        cameras.append(_camera_from_table(entry, str(key), path, 1.0))
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise RigFileError(f"duplicate cam_id in {names}", path)
    return Rig(
        cameras,
        WorldFrame(definition="vendor", origin="caliscope's world frame"),
        {"calibration": {"source": f"caliscope {path.name}"}},
    )
