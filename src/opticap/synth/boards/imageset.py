"""The calibration image set of a rig: board images per camera, with their truth files.

:func:`write_calibration_images` writes per camera
``intrinsics/<cam>/chessboard_000.png ...`` and ``charuco_000.png ...``, the
floor board ``world/<cam>.png`` (and optionally the upright board,
``world_upright/<cam>.png``), with ``truth.npz``, ``truth.toml`` and the true
rig ``rig_truth.toml`` beside them; :func:`load_calibration_truth` reads the
truth back. The layout is documented in ``docs/formats.md``.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from opticap.calibrate.boards import BoardSpec, CharucoSpec, ChessboardSpec, spec_from_dict
from opticap.errors import DataFileError, SceneError
from opticap.fileio import load_npz, save_npz, toml_text, write_bytes
from opticap.io.rigfile import save_rig
from opticap.model.arrays import F8, U1
from opticap.model.camera import Camera
from opticap.model.rig import Rig
from opticap.progress import ProgressCallback
from opticap.synth.boards.poses import floor_board_pose, random_board_poses, upright_board_pose
from opticap.synth.boards.raycast import BoardRenderSettings, render_board
from opticap.synth.boards.view import BoardTruth, board_pose_in_camera

__all__ = ["BOARD_SETS", "CalibrationImages", "load_calibration_truth", "write_calibration_images"]

logger = logging.getLogger(__name__)

#: The image sets that :func:`write_calibration_images` writes, in order.
BOARD_SETS = ("chessboard", "charuco", "world", "upright")

_TRUTH_KIND = "board-truth"
_TRUTH_VERSION = 1


def _plain(values: Mapping[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


def _encode_png(image: U1, path: Path) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise DataFileError("OpenCV could not encode the image as PNG", path)
    return bytes(buf.tobytes())


def _write_file(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataFileError(f"cannot create the folder: {exc.strerror or exc}", path) from None
    write_bytes(path, data)


def _child_seed(seed: int, camera_name: str, purpose: str) -> int:
    """A seed for one camera and purpose, independent of the rig's camera order."""
    words = [int(seed), zlib.crc32(camera_name.encode()), zlib.crc32(purpose.encode())]
    return int(np.random.SeedSequence(words).generate_state(1, dtype=np.uint64)[0])


@dataclass(frozen=True)
class CalibrationImages:
    """What :func:`write_calibration_images` wrote.

    Attributes
    ----------
    folder : Path
    truth_npz, truth_toml, rig_toml : Path
    files : mapping of set name (see :data:`BOARD_SETS`) to its image paths,
        relative to ``folder`` (POSIX separators), in the row order of the truth.
    """

    folder: Path
    truth_npz: Path
    truth_toml: Path
    rig_toml: Path
    files: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass
class _SetRows:
    spec: BoardSpec
    cameras: list[str] = field(default_factory=list)
    views: list[int] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    truths: list[BoardTruth] = field(default_factory=list)


def write_calibration_images(
    folder: str | Path,
    rig: Rig,
    n_views: int = 15,
    *,
    chessboard: ChessboardSpec | None = None,
    charuco: CharucoSpec | None = None,
    world_board: BoardSpec | None = None,
    upright: bool = False,
    upright_board: BoardSpec | None = None,
    noise_sigma: float = 2.0,
    seed: int = 0,
    settings: BoardRenderSettings | None = None,
    progress: ProgressCallback | None = None,
) -> CalibrationImages:
    """Render and write a calibration image set for every camera of a rig.

    Writes (layout in ``docs/formats.md``)::

        folder/intrinsics/<cam>/chessboard_000.png ...   n_views random views each
        folder/intrinsics/<cam>/charuco_000.png ...
        folder/world/<cam>.png                           the floor board, every camera
        folder/world_upright/<cam>.png                   with upright=True
        folder/truth.npz                                 ground truth (opticap NPZ)
        folder/truth.toml                                the same specs and world poses, to read
        folder/rig_truth.toml                            the rig itself (rig file)

    Every file goes to a temporary name in its folder and is then renamed.

    Parameters
    ----------
    folder : path
    rig : Rig
    n_views : int
        Views per camera of each of the two intrinsic boards.
    chessboard, charuco : specs, optional
        Default ``ChessboardSpec()`` and ``CharucoSpec()``.
    world_board : spec, optional
        The floor board; default a ChArUco board of 4 x 5 squares of 200 mm
        (150 mm markers; a 1.2 x 1.4 m sheet with its margin), which
        OpenCV's detector reads whole in 720 x 480 cameras 3.5 m away.
    upright, upright_board :
        Also write the upright (seed's) board, default the same as world_board.
    noise_sigma : float
        Sensor noise, grey levels.
    seed : int
        Every view's pose and noise derive from it and the camera's name, so
        the same seed gives the same bytes.
    settings : BoardRenderSettings, optional
    progress : callable, optional
        Called as ``progress("board images", done, total)`` after each image.

    Raises
    ------
    SceneError
        When a camera cannot see the floor (or upright) board whole.
    DataFileError
        When a file cannot be written.
    """
    folder = Path(folder)
    if int(n_views) != n_views or n_views < 0:
        raise SceneError(f"n_views must be a non-negative integer, got {n_views!r}")
    chessboard = chessboard if chessboard is not None else ChessboardSpec()
    charuco = charuco if charuco is not None else CharucoSpec()
    if world_board is None:
        world_board = CharucoSpec(squares=(4, 5), square_m=0.2, marker_m=0.15)
    upright_spec = upright_board if upright_board is not None else world_board
    settings = settings if settings is not None else BoardRenderSettings()

    world_poses = {"world": floor_board_pose(rig, world_board)}
    if upright:
        world_poses["upright"] = upright_board_pose(rig, upright_spec)
    sets: dict[str, _SetRows] = {
        "chessboard": _SetRows(chessboard),
        "charuco": _SetRows(charuco),
        "world": _SetRows(world_board),
    }
    if upright:
        sets["upright"] = _SetRows(upright_spec)
    total = len(rig) * (2 * int(n_views) + len(world_poses))
    done = 0
    for cam in rig:
        jobs = _camera_views(cam, sets, world_poses, int(n_views), seed)
        for name, k, rel, R, t in jobs:
            rows = sets[name]
            image, truth = render_board(
                cam,
                rows.spec,
                R,
                t,
                noise_sigma,
                _child_seed(seed, cam.name, f"{name}/{k}"),
                settings,
            )
            _write_file(folder / rel, _encode_png(image, folder / rel))
            rows.cameras.append(cam.name)
            rows.views.append(k)
            rows.files.append(rel)
            rows.truths.append(truth)
            done += 1
            if progress is not None:
                progress("board images", done, total)
        logger.info("camera %r: %d board images written", cam.name, len(jobs))

    meta: dict[str, Any] = {
        "seed": int(seed),
        "noise_sigma": float(noise_sigma),
        "n_views": int(n_views),
        "cameras": list(rig.names),
        "settings": _plain(asdict(settings)),
        "boards": {name: rows.spec.to_dict() for name, rows in sets.items()},
        "world_poses": {
            name: {"R_world_from_board": R.tolist(), "t_world_from_board": t.tolist()}
            for name, (R, t) in world_poses.items()
        },
    }
    return _write_truth(folder, rig, sets, world_poses, meta)


#: One view to render: set name, view number, file (relative), R and t of the board in the camera.
_View = tuple[str, int, str, F8, F8]
_Pose = tuple[F8, F8]
#: The world boards' folders, per set name.
_WORLD_FOLDERS = {"world": "world", "upright": "world_upright"}


def _camera_views(
    cam: Camera,
    sets: Mapping[str, _SetRows],
    world_poses: Mapping[str, _Pose],
    n_views: int,
    seed: int,
) -> list[_View]:
    """One camera's views: random poses of the two intrinsic boards, then the world boards."""
    jobs: list[_View] = []
    for name in ("chessboard", "charuco"):
        spec = sets[name].spec
        poses = random_board_poses(cam, spec, n_views, _child_seed(seed, cam.name, name))
        for k, (R, t) in enumerate(poses):
            jobs.append((name, k, f"intrinsics/{cam.name}/{name}_{k:03d}.png", R, t))
    for name, (R_wb, t_wb) in world_poses.items():
        R, t = board_pose_in_camera(cam, R_wb, t_wb)
        jobs.append((name, 0, f"{_WORLD_FOLDERS[name]}/{cam.name}.png", R, t))
    return jobs


def _write_truth(
    folder: Path,
    rig: Rig,
    sets: Mapping[str, _SetRows],
    world_poses: Mapping[str, _Pose],
    meta: dict[str, Any],
) -> CalibrationImages:
    """Write ``truth.npz``, ``truth.toml`` and ``rig_truth.toml`` of the rendered sets."""
    arrays: dict[str, NDArray[Any]] = {"camera_names": np.array(rig.names, dtype=str)}
    for name, rows in sets.items():
        arrays.update(_set_arrays(name, rows))
    for name, (R_wb, t_wb) in world_poses.items():
        arrays[f"{name}_R_world_from_board"] = R_wb
        arrays[f"{name}_t_world_from_board"] = t_wb
        arrays[f"{name}_points_world"] = sets[name].spec.object_points() @ R_wb.T + t_wb
    folder.mkdir(parents=True, exist_ok=True)
    truth_npz = save_npz(folder / "truth.npz", _TRUTH_KIND, _TRUTH_VERSION, arrays, meta)
    toml_meta = {"format": _TRUTH_KIND, "version": _TRUTH_VERSION, **meta}
    truth_toml = folder / "truth.toml"
    _write_file(truth_toml, toml_text(toml_meta).encode())
    rig_toml = save_rig(rig, folder / "rig_truth.toml")
    return CalibrationImages(
        folder,
        truth_npz,
        truth_toml,
        Path(rig_toml),
        {name: tuple(rows.files) for name, rows in sets.items()},
    )


def _set_arrays(name: str, rows: _SetRows) -> dict[str, NDArray[Any]]:
    n = rows.spec.n_corners
    truths = rows.truths
    return {
        f"{name}_camera": np.array(rows.cameras, dtype=str).reshape(-1),
        f"{name}_view": np.array(rows.views, dtype=np.int64).reshape(-1),
        f"{name}_file": np.array(rows.files, dtype=str).reshape(-1),
        f"{name}_R_cam_from_board": np.array(
            [tr.R_cam_from_board for tr in truths], dtype=np.float64
        ).reshape(-1, 3, 3),
        f"{name}_t_cam_from_board": np.array(
            [tr.t_cam_from_board for tr in truths], dtype=np.float64
        ).reshape(-1, 3),
        f"{name}_xy_px": np.array([tr.xy_px for tr in truths], dtype=np.float64).reshape(-1, n, 2),
        f"{name}_visible": np.array([tr.visible for tr in truths], dtype=bool).reshape(-1, n),
        f"{name}_ids": rows.spec.ids(),
        f"{name}_points_board": rows.spec.object_points(),
    }


def load_calibration_truth(
    folder: str | Path,
) -> tuple[dict[str, BoardSpec], dict[str, NDArray[Any]], dict[str, Any]]:
    """Read ``truth.npz`` written by :func:`write_calibration_images`.

    Returns
    -------
    specs : dict of set name to board spec
    arrays : dict of the arrays in ``truth.npz`` (see ``docs/formats.md``)
    metadata : dict (seed, noise, settings, boards, world poses)

    Raises
    ------
    DataFileError
        When the file is missing, not a board-truth file, or its boards are bad.
    """
    path = Path(folder) / "truth.npz"
    arrays, _version, meta = load_npz(path, _TRUTH_KIND, _TRUTH_VERSION)
    try:
        specs = {name: spec_from_dict(values) for name, values in meta["boards"].items()}
    except (KeyError, AttributeError, TypeError, SceneError) as exc:
        raise DataFileError(f"metadata 'boards': {exc}", path) from None
    return specs, arrays, meta
