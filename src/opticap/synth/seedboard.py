"""The seed's accuracy scene: 12 markers on a board's corners, seen by the seed's two cameras.

The seed measured its triangulation on 12 markers placed on the corners of a
chessboard, 40 mm apart along x and y, in the world that the same upright
chessboard (40 mm squares) had defined: mean error 2.165 mm, max 3.37 mm.
:func:`seed_board_take` rebuilds that test end to end with opticap's own
stages, so that a triangulation test is one call away:

1. the true rig is :func:`opticap.synth.rigs.seed_rig` (two 720x480 cameras,
   1.2 m apart, 3.5 m in front of the volume centre, two-term radial
   distortion);
2. calibration images are rendered through the true lenses: hand-held
   chessboard views per camera
   (:func:`opticap.synth.boards.write_calibration_images`) and the seed's
   upright chessboard :data:`SEED_BOARD` (9 x 6 inner corners, 40 mm squares),
   facing the cameras (:func:`opticap.synth.boards.upright_board_pose`), seen
   by both;
3. the Calibration stage finds each camera's intrinsics from its chessboard
   views (Zhang, the seed's ``k1, k2`` model) and both poses and the world from
   the upright board (the board method, ``world="upright"``): x, y along the
   board, y up, z from the board towards the cameras, origin on the board
   corner under the lower-left marker;
4. 12 still markers of 15 mm diameter are rendered (colour, lossless video,
   no body, no distractors) with their centres on the board's inner corners
   ``(i, j)``, ``i`` in :data:`MARKER_COLUMNS`, ``j`` in :data:`MARKER_ROWS`
   (a 4 x 3 grid, 40 mm apart), where the seed glued its half balls (a half
   ball's centre lies on the board's face), the board itself taken away;
5. the colour detector (the seed's YUV thresholds) finds the blobs, which
   are undistorted with the *calibrated* rig.

Where the board stands
----------------------
The seed does not say how far its board stood. By default it stands 2 m from
the cameras (:data:`BOARD_DISTANCE_M`, on the line from the cameras to the
volume centre), where a 40 mm square is 14 px wide and a 15 mm marker 5 px:
close enough for the seed's 720x480 cameras to find the chessboard. At the
volume centre (``board_distance_m=None``, 3.5 m: 8 px squares, 3 px markers,
a depth error of about 14 mm per pixel of disparity) the same test gives
about 0.6-0.7 mm (seed 0 and 1), dominated by the upright board's corners.

Frames
------
``markers_world`` is in the world the upright board defines, the frame the
calibrated rig claims to be in: the true board's frame (x, y along it, y up,
z towards the cameras) with its origin on the lower-left marker. The
calibrated rig's world differs from it only by the calibration's error in the
board pose, so the error of a triangulated marker against
``markers_world`` is the seed's error: calibration and measurement together.
The true rig is kept in its own synthetic world (z up, floor z = 0);
``R_world_from_true, t_world_from_true`` maps that world into the board's
(:attr:`SeedBoardTake.true_rig_in_world` applies it).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.boards import ChessboardSpec
from opticap.errors import OpticapError
from opticap.model.arrays import F8
from opticap.model.blobs import Blobs
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD, Rig
from opticap.progress import ProgressCallback

if TYPE_CHECKING:
    from opticap.calibrate.extrinsics import ExtrinsicsResult

__all__ = [
    "BOARD_DISTANCE_M",
    "MARKER_COLUMNS",
    "MARKER_DIAMETER_M",
    "MARKER_ROWS",
    "SEED_BOARD",
    "SEED_MAX_ERROR_MM",
    "SEED_MEAN_ERROR_MM",
    "SeedBoardTake",
    "StaticMarkers",
    "board_centre",
    "seed_board_take",
    "seed_table",
]

logger = logging.getLogger(__name__)

#: The seed's chessboard: 9 x 6 inner corners, 40 mm squares (intrinsics and world).
SEED_BOARD = ChessboardSpec(inner_corners=(9, 6), square_m=0.04)
#: Marker diameter of the accuracy test, metres.
MARKER_DIAMETER_M = 0.015
#: Inner-corner columns ``i`` and rows ``j`` of :data:`SEED_BOARD` that carry a marker.
MARKER_COLUMNS = (3, 4, 5, 6)
MARKER_ROWS = (1, 2, 3)
#: Default distance of the upright board from the cameras, metres (module notes).
BOARD_DISTANCE_M = 2.0
#: The seed's own result on this test, mm (mean, max).
SEED_MEAN_ERROR_MM = 2.165
SEED_MAX_ERROR_MM = 3.37

_FPS = 25.0
_SEED_ORIGIN_BOARD = np.array(
    [MARKER_COLUMNS[0] * SEED_BOARD.square_m, MARKER_ROWS[-1] * SEED_BOARD.square_m, 0.0]
)


@dataclass(frozen=True, eq=False)
class StaticMarkers:
    """Markers that do not move (a picklable motion for the renderer).

    Attributes
    ----------
    names : tuple of str
    points_world : (M, 3) float64
        Marker centres, metres, in the rig's world.
    """

    names: tuple[str, ...]
    points_world: F8

    def at(self, times_s: ArrayLike) -> F8:
        """``(T, M, 3)`` float64 marker centres at the given times, metres."""
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        return np.repeat(self.points_world[None], t.size, axis=0)


@dataclass(frozen=True, eq=False)
class SeedBoardTake:
    """The rendered, calibrated and detected seed accuracy scene.

    Attributes
    ----------
    folder : Path
        Where the take was written (``calibration/``, ``videos/``, rig files,
        ``blobs.npz``).
    rig : Rig
        The rig found by the Calibration stage from the rendered images (world:
        the upright board's), never the true one.
    true_rig : Rig
        The rig the images were rendered with, in its own synthetic world (z up).
    blobs : Blobs
        The colour detector's blobs of every frame, ``xu, yu`` undistorted with
        ``rig`` (ideal pixels of the calibrated cameras).
    markers_world : (12, 3) float64
        True marker centres in the board's world (see the module notes), metres.
    marker_names : tuple of str
        ``m01 .. m12``, row by row from the origin (x fastest).
    markers_true_world : (12, 3) float64
        The same centres in the true rig's world, metres.
    R_world_from_true : (3, 3) float64
    t_world_from_true : (3,) float64
        ``x_world = R @ x_true + t``: the true rig's world into the board's, metres.
    truth_xy_px : (C, F, 12, 2) float64
        The renderer's true image centroids of the markers, distorted pixels,
        cameras in ``true_rig`` order.
    n_frames : int
    intrinsics_rms_px : mapping str -> float
        Reprojection RMS of each camera's chessboard views, px.
    intrinsics_views : mapping str -> int
        Chessboard views used per camera.
    extrinsics_rms_px : mapping str -> float
        Reprojection RMS of the upright board's corners after the board method, px.
    timings_s : mapping str -> float
        Seconds per step: ``render_calibration``, ``render_video``,
        ``intrinsics``, ``extrinsics``, ``detect`` and ``total``.
    """

    folder: Path
    rig: Rig
    true_rig: Rig
    blobs: Blobs
    markers_world: F8
    marker_names: tuple[str, ...]
    markers_true_world: F8
    R_world_from_true: F8
    t_world_from_true: F8
    truth_xy_px: F8
    n_frames: int
    intrinsics_rms_px: Mapping[str, float]
    intrinsics_views: Mapping[str, int]
    extrinsics_rms_px: Mapping[str, float]
    timings_s: Mapping[str, float]

    @property
    def true_rig_in_world(self) -> Rig:
        """The true rig expressed in the board's world (compare it with ``rig``)."""
        R_tw = self.R_world_from_true.T
        t_tw = -R_tw @ self.t_world_from_true
        cameras = [
            c.replace(
                R_cam_from_world=c.R_cam_from_world @ R_tw,
                t_cam_from_world=c.R_cam_from_world @ t_tw + c.t_cam_from_world,
            )
            for c in self.true_rig
        ]
        return Rig(cameras, self.rig.world, self.true_rig.metadata)


def _marker_grid() -> tuple[tuple[str, ...], F8, F8]:
    """Names, board-frame points and board-world points of the 12 markers, metres."""
    s = SEED_BOARD.square_m
    rows = MARKER_ROWS[::-1]  # from the bottom row up: world y grows upwards
    jj, ii = np.meshgrid(np.array(rows), np.array(MARKER_COLUMNS), indexing="ij")
    points_board = np.column_stack([ii.ravel() * s, jj.ravel() * s, np.zeros(ii.size)])
    points_world = (points_board - _SEED_ORIGIN_BOARD) @ R_WORLD_FROM_FLOOR_BOARD.T
    names = tuple(f"m{k + 1:02d}" for k in range(len(points_board)))
    return names, points_board, points_world


def board_centre(rig: Rig, distance_m: float | None) -> F8:
    """(3,) float64 where the upright board's squares are centred, in the rig's world, metres.

    On the line from the mean camera centre to :func:`~opticap.synth.boards.volume_centre`,
    ``distance_m`` from the cameras; ``None``: the volume centre itself.
    """
    from opticap.synth.boards import volume_centre

    target = volume_centre(rig)
    if distance_m is None:
        return target
    eye = np.mean([c.center_world for c in rig], axis=0)
    direction = (target - eye) / np.linalg.norm(target - eye)
    return np.asarray(eye + float(distance_m) * direction)


def _render_markers(
    folder: Path, true_rig: Rig, motion: StaticMarkers, n_frames: int, seed: int, workers: int
) -> F8:
    """Lossless colour videos ``folder/<cam>.mkv`` of the still markers; true centroids back."""
    from opticap.synth.jobs import frame_sample_times, render_camera, run_jobs
    from opticap.synth.render import RenderSettings
    from opticap.synth.scene import MarkerScene, RenderScene, RigScene, Scene, VideoScene

    settings = RenderSettings(
        mode="colour",
        marker_diameter_m=MARKER_DIAMETER_M,
        exposure_s=0.0,
        occluders=False,
        distractors=0,
        skin=False,
    )
    scene = Scene(
        seed=seed,
        rig=RigScene(preset="seed-2cam", fps=_FPS),
        markers=MarkerScene(diameter_mm=1e3 * MARKER_DIAMETER_M),
        render=RenderScene(occluders=False, distractors=0, skin=False),
        video=VideoScene(kinds=("lossless",)),
    )
    truth_times, sample_times = frame_sample_times(n_frames, _FPS, 0.0, 1, False)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [
        {
            "scene": scene,
            "motion": motion,
            "camera": camera,
            "settings": settings,
            "truth_times": truth_times,
            "sample_times": sample_times,
            "videos": [("lossless", folder / f"{camera.name}.mkv")],
            "fps": _FPS,
            "crf": scene.video.crf,
            "lossless_codec": "h264",
            "seed": seed * 1000 + 17 * i,
        }
        for i, camera in enumerate(true_rig.cameras)
    ]
    results = {r["camera"]: r for r in run_jobs(render_camera, jobs, workers, None, "render")}
    return np.stack([results[name]["xy_px"] for name in true_rig.names])


def seed_board_take(
    folder: str | Path,
    seed: int = 0,
    *,
    n_frames: int = 10,
    n_views: int = 10,
    board_distance_m: float | None = BOARD_DISTANCE_M,
    workers: int = 2,
    progress: ProgressCallback | None = None,
) -> SeedBoardTake:
    """Render the seed's accuracy scene, calibrate it with our stages and detect its markers.

    Parameters
    ----------
    folder : path
        Created if missing; the take is written there (nothing is cached).
    seed : int
        Seeds the rig's lenses, the board views and the sensor noise.
    n_frames : int
        Frames of the (still) markers' video, 25 fps.
    n_views : int
        Hand-held chessboard views per camera for the intrinsics (at least 6).
    board_distance_m : float or None
        How far from the cameras the upright board (and the markers) stand,
        metres; ``None``: at the volume centre, 3.5 m (module notes).
    workers : int
        Processes for rendering and detection (spawned: a script calling this
        with ``workers > 1`` needs the ``if __name__ == "__main__":`` guard).
    progress : callable, optional
        ``progress(step, done, total)`` after each step.

    Returns
    -------
    SeedBoardTake

    Raises
    ------
    SceneError
        Bad ``n_frames``, ``n_views`` or ``board_distance_m``, or a board
        that a camera does not see whole.
    CalibrationError
        When a board is not found or a fit fails.
    """
    from opticap.detect.colour import ColourSettings
    from opticap.detect.run import detect_take
    from opticap.errors import SceneError
    from opticap.io.rigfile import save_rig
    from opticap.synth.rigs import seed_rig

    if int(n_frames) != n_frames or n_frames < 1:
        raise SceneError(f"n_frames must be a positive integer, got {n_frames!r}")
    if int(n_views) != n_views or n_views < 6:
        raise SceneError(f"n_views must be an integer >= 6, got {n_views!r}")
    if board_distance_m is not None and not (
        np.isfinite(board_distance_m) and board_distance_m > 0
    ):
        raise SceneError(f"board_distance_m must be a positive number, got {board_distance_m!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    clock = _StepClock(progress)

    true_rig = seed_rig(seed=seed)
    save_rig(true_rig, folder / "rig-true.toml")

    # 1. calibration imagery through the true lenses: hand-held views, then the upright board
    calibration = folder / "calibration"
    R_wb, t_wb = _render_calibration(calibration, true_rig, int(n_views), board_distance_m, seed)
    clock.done("render_calibration")

    # 2. intrinsics per camera from its chessboard views (the seed's k1, k2)
    intrinsics, intrinsics_rms, intrinsics_views = _calibrate_intrinsics(calibration, true_rig)
    clock.done("intrinsics")

    # 3. poses and the world from the upright board seen by both cameras
    extrinsics = _calibrate_upright(calibration, intrinsics)
    rig = extrinsics.rig
    save_rig(rig, folder / "rig-board.toml")
    clock.done("extrinsics")

    # 4. the markers on the true board's corners, rendered
    names, points_board, points_world = _marker_grid()
    points_true = points_board @ R_wb.T + t_wb
    truth_xy = _render_markers(
        folder / "videos", true_rig, StaticMarkers(names, points_true), int(n_frames), seed, workers
    )
    clock.done("render_video")

    # 5. the seed's colour detector, undistorted with the calibrated rig
    blobs = detect_take(
        folder / "videos", dict.fromkeys(true_rig.names, ColourSettings()), workers=workers
    ).with_undistortion(rig)
    blobs.save(folder / "blobs.npz")
    clock.done("detect")
    clock.timings["total"] = time.perf_counter() - clock.begin

    # board world from the true world: x_w = R_WFB (R_wb^T (x_true - t_wb) - origin)
    R_world_from_true = R_WORLD_FROM_FLOOR_BOARD @ R_wb.T
    t_world_from_true = -R_WORLD_FROM_FLOOR_BOARD @ (R_wb.T @ t_wb + _SEED_ORIGIN_BOARD)
    return SeedBoardTake(
        folder=folder,
        rig=rig,
        true_rig=true_rig,
        blobs=blobs,
        markers_world=points_world,
        marker_names=names,
        markers_true_world=points_true,
        R_world_from_true=R_world_from_true,
        t_world_from_true=t_world_from_true,
        truth_xy_px=truth_xy,
        n_frames=int(n_frames),
        intrinsics_rms_px=intrinsics_rms,
        intrinsics_views=intrinsics_views,
        extrinsics_rms_px=dict(extrinsics.rms_px),
        timings_s=clock.timings,
    )


#: The steps of :func:`seed_board_take`, in order (``progress``'s step names).
_STEPS = ("render_calibration", "intrinsics", "extrinsics", "render_video", "detect")


class _StepClock:
    """Seconds per step of :func:`seed_board_take`, logged and reported to ``progress``."""

    def __init__(self, progress: ProgressCallback | None) -> None:
        self.progress = progress
        self.timings: dict[str, float] = {}
        self.begin = self.clock = time.perf_counter()

    def done(self, step: str) -> None:
        now = time.perf_counter()
        self.timings[step] = now - self.clock
        self.clock = now
        logger.info("seed board take: %s in %.2f s", step, self.timings[step])
        if self.progress is not None:
            self.progress(step, _STEPS.index(step) + 1, len(_STEPS))


def _render_calibration(
    calibration: Path, true_rig: Rig, n_views: int, board_distance_m: float | None, seed: int
) -> tuple[F8, F8]:
    """Write the board images through the true lenses; the upright board's world pose back."""
    import cv2

    from opticap.errors import DataFileError
    from opticap.synth.boards import (
        board_pose_in_camera,
        render_board,
        upright_board_pose,
        write_calibration_images,
    )

    write_calibration_images(
        calibration, true_rig, n_views=n_views, chessboard=SEED_BOARD, seed=seed
    )
    R_wb, t_wb = upright_board_pose(
        true_rig, SEED_BOARD, centre_world=board_centre(true_rig, board_distance_m)
    )
    (calibration / "world_upright").mkdir(exist_ok=True)
    for i, cam in enumerate(true_rig):
        R_cb, t_cb = board_pose_in_camera(cam, R_wb, t_wb)
        image, _ = render_board(cam, SEED_BOARD, R_cb, t_cb, seed=seed * 1000 + 500 + i)
        path = calibration / "world_upright" / f"{cam.name}.png"
        if not cv2.imwrite(str(path), image):
            raise DataFileError("could not write the image", path)
    return R_wb, t_wb


def _calibrate_intrinsics(
    calibration: Path, true_rig: Rig
) -> tuple[Rig, dict[str, float], dict[str, int]]:
    """Each camera's intrinsics (k1, k2) from its chessboard views: the rig, RMS px and views."""
    from opticap.calibrate.detect import detect_folder
    from opticap.calibrate.intrinsics import calibrate_intrinsics
    from opticap.fileio import natural_key
    from opticap.model.rig import WorldFrame

    intrinsic_cameras = []
    intrinsics_rms: dict[str, float] = {}
    intrinsics_views: dict[str, int] = {}
    for cam in true_rig:
        files = sorted(
            (calibration / "intrinsics" / cam.name).glob("chessboard_*.png"),
            key=lambda p: natural_key(p.name),
        )
        result = calibrate_intrinsics(
            detect_folder(files, SEED_BOARD, camera=cam.name), camera=cam.name, model="k1k2"
        )
        intrinsic_cameras.append(result.to_camera(cam.name))
        intrinsics_rms[cam.name] = float(result.rms_px)
        intrinsics_views[cam.name] = len(result.sources)
    intrinsics = Rig(intrinsic_cameras, WorldFrame(origin="not posed: intrinsics only"))
    return intrinsics, intrinsics_rms, intrinsics_views


def _calibrate_upright(calibration: Path, intrinsics: Rig) -> ExtrinsicsResult:
    """Poses and the world from the upright board's image in every camera."""
    import cv2

    from opticap.calibrate.detect import detect_board
    from opticap.calibrate.errors import CalibrationError
    from opticap.calibrate.extrinsics import BoardObservation, calibrate_extrinsics
    from opticap.errors import DataFileError

    observations = []
    for cam in intrinsics:
        path = calibration / "world_upright" / f"{cam.name}.png"
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise DataFileError("could not read the image", path)
        found = detect_board(np.asarray(grey, dtype=np.uint8), SEED_BOARD, source=cam.name)
        if found is None:
            raise CalibrationError(f"camera {cam.name!r}: the upright chessboard was not found")
        observations.append(BoardObservation.from_detection(cam.name, "upright", found))
    return calibrate_extrinsics(
        intrinsics, observations, world="upright", origin_board=_SEED_ORIGIN_BOARD
    )


def _check_points(value: Any, name: str, n: int | None) -> F8:
    try:
        points = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise OpticapError(f"{name} must be an (N, 3) array of numbers") from None
    if points.ndim != 2 or points.shape[1] != 3 or (n is not None and points.shape[0] != n):
        want = "(N, 3)" if n is None else f"({n}, 3)"
        raise OpticapError(f"{name} must have shape {want}, got {points.shape}")
    return points


def seed_table(
    found_world: ArrayLike, truth_world: ArrayLike, names: tuple[str, ...] | None = None
) -> str:
    """The seed's accuracy table: per marker the true and measured position and the error.

    Parameters
    ----------
    found_world : (N, 3) float, metres
        Measured marker centres in the board's world; NaN where not found.
    truth_world : (N, 3) float, metres
        True centres, same order.
    names : tuple of str, optional
        Marker names; default ``1 .. N``.

    Returns
    -------
    str
        A Markdown table in mm (true x, y, z; measured x, y, z; error), then
        the mean and max error over the markers found, and how many were.

    Raises
    ------
    OpticapError
        When the arrays do not have matching (N, 3) shapes.

    Examples
    --------
    >>> print(seed_table([[0.0, 0.0, 0.001]], [[0.0, 0.0, 0.0]]).splitlines()[2])
    | 1 | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 1.00 | 1.000 |
    """
    truth = _check_points(truth_world, "truth_world", None)
    found = _check_points(found_world, "found_world", truth.shape[0])
    labels = names if names is not None else tuple(str(k + 1) for k in range(len(truth)))
    if len(labels) != len(truth):
        raise OpticapError(f"names must have {len(truth)} entries, got {len(labels)}")
    error_mm = 1e3 * np.linalg.norm(found - truth, axis=1)
    lines = [
        "| marker | true x | true y | true z | measured x | measured y | measured z | error |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label, t, f, e in zip(labels, 1e3 * truth, 1e3 * found, error_mm, strict=True):
        measured = " | ".join(f"{v:.2f}" for v in f) if np.isfinite(e) else "- | - | -"
        error = f"{e:.3f}" if np.isfinite(e) else "not found"
        lines.append(f"| {label} | {t[0]:.2f} | {t[1]:.2f} | {t[2]:.2f} | {measured} | {error} |")
    ok = np.isfinite(error_mm)
    if ok.any():
        lines.append("")
        lines.append(
            f"mean error {np.mean(error_mm[ok]):.3f} mm, max {np.max(error_mm[ok]):.3f} mm "
            f"over {int(ok.sum())} of {len(truth)} markers (mm, the board's world)"
        )
    else:
        lines.append("")
        lines.append(f"no marker found of {len(truth)}")
    return "\n".join(lines)
