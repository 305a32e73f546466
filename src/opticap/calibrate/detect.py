"""Calibration-board corners in images: chessboards and ChArUco boards.

A detection (:class:`BoardDetection`) carries the corners' ids, their
distorted pixel positions and their board-frame positions, so that views can
be matched by id and fed to :func:`cv2.calibrateCamera` as they are. The
board frame is :mod:`opticap.synth.boards`' (OpenCV's): ``z = 0`` on the
board, ``x`` to the right and ``y`` down the printed pattern, metres.

Chessboards and the half-turn
-----------------------------
``findChessboardCorners`` orders a ``cols x rows`` grid row by row, but it may
start from either end: a board turned by a half turn gives the same grid in
reverse. :func:`detect_board` makes the ids follow the physical board:

1. *Handedness*: the printed face is seen from the front, so board ``x``
   (along a row) and board ``y`` (down the columns) must turn clockwise in the
   image (``y`` down). A grid that runs the other way is mirrored row by row.
2. *Colour*: :class:`~opticap.synth.boards.ChessboardSpec` puts a black square
   at the upper left of the origin corner, and the square whose upper-left
   inner corner is ``(i, j)`` is black when ``i + j`` is even. When the board
   has an even number of squares one way and an odd number the other (inner
   corners odd x even, e.g. 9x6), a half turn swaps black and white of every
   square, so the mean grey level of the "black" and "white" interior squares
   tells the two apart. A grid whose "black" squares are brighter is reversed
   (``orientation="colour-flipped"``, else ``"colour"``).
3. A board whose squares are odd x odd or even x even looks the same after a
   half turn: the ids are kept as OpenCV gives them and ``orientation`` is
   ``"ambiguous"``; a square grid (``cols == rows``) is ambiguous by a quarter
   turn as well. The extrinsics stage must not trust such ids across cameras.

ChArUco corners carry their ids from the markers, so they are never ambiguous
(``orientation="ids"``). Inverted boards (white markers on black, caliscope's
``inverted = true``) are found with ``DetectorParameters.detectInvertedMarker``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from opticap.calibrate.boards import BoardSpec, CharucoSpec, ChessboardSpec
from opticap.calibrate.errors import CalibrationError
from opticap.errors import FrameSourceError
from opticap.io.image_folder import read_image
from opticap.model.arrays import F8, I8, U1
from opticap.progress import ProgressCallback

__all__ = [
    "BoardDetection",
    "DetectionSettings",
    "FolderDetections",
    "Orientation",
    "detect_board",
    "detect_folder",
    "list_images",
]

logger = logging.getLogger(__name__)

#: How the ids of a detection were tied to the physical board.
Orientation = Literal["ids", "colour", "colour-flipped", "ambiguous"]

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
_VIDEO_SUFFIXES = {".mp4", ".mkv", ".avi", ".mov", ".webm", ".m4v"}
#: Contrast (grey levels) between the "white" and "black" interior squares
#: below which the colour test is not trusted.
_MIN_COLOUR_CONTRAST = 10.0


@dataclass(frozen=True)
class DetectionSettings:
    """How corners are found.

    Attributes
    ----------
    chessboard_method : {"classic", "sb"}
        ``"classic"``: ``cv2.findChessboardCorners`` (adaptive threshold,
        normalise, fast check) and ``cv2.cornerSubPix``, OpenCV's published
        calibration procedure. ``"sb"``: ``cv2.findChessboardCornersSB``
        (accurate, no sub-pixel step needed), falling back to ``"classic"``.
    subpix_window : int
        Half size of ``cornerSubPix``'s search window, pixels (OpenCV's sample:
        5, a window of 11 x 11). Also used to refine ChArUco corners.
    subpix_iterations : int
        ``cornerSubPix`` criteria: at most this many iterations ...
    subpix_epsilon_px : float
        ... or until a step is shorter than this, pixels.
    charuco_min_corners : int
        A ChArUco view with fewer corners is reported as "no board".
    legacy_charuco : bool
        OpenCV's pattern before 4.6 (``CharucoBoard.setLegacyPattern``); it
        differs only for boards with an even number of rows.
    """

    chessboard_method: Literal["classic", "sb"] = "classic"
    subpix_window: int = 5
    subpix_iterations: int = 30
    subpix_epsilon_px: float = 0.1
    charuco_min_corners: int = 4
    legacy_charuco: bool = False

    def __post_init__(self) -> None:
        if self.chessboard_method not in ("classic", "sb"):
            raise CalibrationError(
                f"chessboard_method must be 'classic' or 'sb', got {self.chessboard_method!r}"
            )
        if int(self.subpix_window) != self.subpix_window or self.subpix_window < 1:
            raise CalibrationError(
                f"subpix_window must be a positive integer, got {self.subpix_window!r}"
            )
        if int(self.charuco_min_corners) != self.charuco_min_corners or not (
            self.charuco_min_corners >= 4
        ):
            raise CalibrationError(
                f"charuco_min_corners must be an integer >= 4, got {self.charuco_min_corners!r}"
            )


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """The corners of one board found in one image.

    Attributes
    ----------
    ids : (N,) int64
        Corner ids, ascending (chessboard: ``j * columns + i``; ChArUco: OpenCV's).
    xy_px : (N, 2) float64
        Distorted pixel positions (centre of the top-left pixel at (0, 0)).
    object_points : (N, 3) float64
        The same corners in the board frame, metres (``z = 0``).
    image_size : (int, int)
        Width and height of the image, pixels.
    source : str
        Where the image came from: a file path, or ``"<video>#<frame index>"``.
    board : {"chessboard", "charuco"}
    orientation : {"ids", "colour", "colour-flipped", "ambiguous"}
        How the ids were tied to the physical board (module docstring).
    """

    ids: I8
    xy_px: F8
    object_points: F8
    image_size: tuple[int, int]
    source: str
    board: str
    orientation: Orientation

    @property
    def n_corners(self) -> int:
        """Number of corners found."""
        return int(self.ids.size)

    @property
    def points_board(self) -> F8:
        """``object_points`` under the name :class:`~opticap.synth.boards.BoardTruth` uses."""
        return self.object_points


@dataclass(frozen=True, eq=False)
class FolderDetections:
    """Detections of one camera's calibration images.

    Attributes
    ----------
    detections : list of BoardDetection
        One per image that shows the board, in image order.
    no_board : list of str
        The sources (files or ``video#frame``) where no board was found.
    camera : str
        The camera's name (may be empty).
    """

    detections: list[BoardDetection]
    no_board: list[str] = field(default_factory=list)
    camera: str = ""


# ---------------------------------------------------------------------- one image
def _grey(image: U1) -> U1:
    if image.ndim == 3 and image.shape[2] == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
    if image.ndim == 2:
        return np.ascontiguousarray(image, dtype=np.uint8)
    raise CalibrationError(f"expected an (H, W) or (H, W, 3) uint8 image, got shape {image.shape}")


def _subpix_criteria(settings: DetectionSettings) -> tuple[int, int, float]:
    return (
        cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT,
        int(settings.subpix_iterations),
        float(settings.subpix_epsilon_px),
    )


def _find_chessboard(grey: U1, pattern: tuple[int, int], settings: DetectionSettings) -> F8 | None:
    """(cols * rows, 2) corners in OpenCV's order, or None."""
    if settings.chessboard_method == "sb":
        found, corners = cv2.findChessboardCornersSB(
            grey, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        )
        if found:
            return np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    found, corners = cv2.findChessboardCorners(grey, pattern)
    if not found:
        return None
    w = int(settings.subpix_window)
    refined = cv2.cornerSubPix(
        grey, np.asarray(corners, np.float32), (w, w), (-1, -1), _subpix_criteria(settings)
    )
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)


def _handedness(grid: F8) -> float:
    """Mean z of (row direction) x (column direction) over a (rows, cols, 2) grid; > 0 clockwise."""
    dx = grid[:-1, 1:] - grid[:-1, :-1]
    dy = grid[1:, :-1] - grid[:-1, :-1]
    return float(np.mean(dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]))


def _square_contrast(grey: U1, grid: F8) -> float:
    """Mean grey of the interior squares expected white minus those expected black.

    The square whose upper-left inner corner is grid ``[j, i]`` is expected
    black when ``i + j`` is even. Each square is sampled in a small patch
    around the mean of its four corners.
    """
    centres = 0.25 * (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, :-1] + grid[1:, 1:])
    side = np.linalg.norm(grid[:-1, 1:] - grid[:-1, :-1], axis=-1)
    j, i = np.mgrid[0 : centres.shape[0], 0 : centres.shape[1]]
    h, w = grey.shape
    values = np.full(centres.shape[:2], np.nan)
    for (r, c), xy in np.ndenumerate(centres[..., 0]):
        x, y = float(xy), float(centres[r, c, 1])
        half = max(1, int(0.2 * side[r, c]))
        x0, x1 = int(round(x)) - half, int(round(x)) + half + 1
        y0, y1 = int(round(y)) - half, int(round(y)) + half + 1
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            continue
        values[r, c] = float(np.mean(grey[y0:y1, x0:x1]))
    black = (i + j) % 2 == 0
    ok = np.isfinite(values)
    if not np.any(ok & black) or not np.any(ok & ~black):
        return 0.0
    return float(np.mean(values[ok & ~black]) - np.mean(values[ok & black]))


def _orient_chessboard(grey: U1, corners: F8, spec: ChessboardSpec) -> tuple[F8, Orientation]:
    """Corners re-ordered so that id ``j * cols + i`` is physical corner ``(i, j)``."""
    cols, rows = spec.inner_corners
    grid = corners.reshape(rows, cols, 2)
    if _handedness(grid) < 0:
        grid = grid[:, ::-1]
    n_u, n_v = spec.squares
    if (n_u + n_v) % 2 == 0:
        return grid.reshape(-1, 2), "ambiguous"
    contrast = _square_contrast(grey, grid)
    if abs(contrast) < _MIN_COLOUR_CONTRAST:
        return grid.reshape(-1, 2), "ambiguous"
    if contrast < 0:
        return grid[::-1, ::-1].reshape(-1, 2), "colour-flipped"
    return grid.reshape(-1, 2), "colour"


def _charuco_detector(spec: CharucoSpec, settings: DetectionSettings) -> cv2.aruco.CharucoDetector:
    board = spec.board()
    board.setLegacyPattern(bool(settings.legacy_charuco))
    params = cv2.aruco.DetectorParameters()
    params.detectInvertedMarker = bool(spec.inverted)
    charuco = cv2.aruco.CharucoParameters()
    return cv2.aruco.CharucoDetector(board, charuco, params)


def detect_board(
    image: U1, spec: BoardSpec, source: str = "", settings: DetectionSettings | None = None
) -> BoardDetection | None:
    """Find a board's corners in one image.

    Parameters
    ----------
    image : (H, W) uint8 grey or (H, W, 3) uint8 BGR
    spec : ChessboardSpec or CharucoSpec
        The board; ``inner_corners`` (chessboard) counts inner corners, not squares.
    source : str
        Recorded in the detection (a file name).
    settings : DetectionSettings, optional

    Returns
    -------
    BoardDetection, or None when the board is not in the image (a chessboard
    must be whole; a ChArUco board needs ``settings.charuco_min_corners``).
    """
    settings = settings if settings is not None else DetectionSettings()
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise CalibrationError(f"expected a uint8 image, got {image.dtype}")
    grey = _grey(image)
    h, w = grey.shape
    if isinstance(spec, ChessboardSpec):
        corners = _find_chessboard(grey, spec.inner_corners, settings)
        if corners is None:
            return None
        xy_px, orientation = _orient_chessboard(grey, corners, spec)
        return BoardDetection(
            spec.ids(), xy_px, spec.object_points(), (w, h), source, spec.kind, orientation
        )
    if isinstance(spec, CharucoSpec):
        detector = _charuco_detector(spec, settings)
        found_xy, found_ids, _, _ = detector.detectBoard(grey)
        if found_ids is None or len(found_ids) < settings.charuco_min_corners:
            return None
        ids_ = np.asarray(found_ids, dtype=np.int64).reshape(-1)
        xy = np.asarray(found_xy, dtype=np.float64).reshape(-1, 2)
        order = np.argsort(ids_, kind="stable")
        ids_, xy = ids_[order], xy[order]
        return BoardDetection(
            ids_, xy, spec.object_points()[ids_], (w, h), source, spec.kind, "ids"
        )
    raise CalibrationError(f"expected a ChessboardSpec or CharucoSpec, got {type(spec).__name__}")


# ---------------------------------------------------------------------- many images
def list_images(folder: str | Path) -> list[Path]:
    """Image files of a folder in natural order of their names (``frame_2`` before ``frame_10``)."""
    path = Path(folder)
    if not path.is_dir():
        raise FrameSourceError("no such image folder", path)

    def key(p: Path) -> list[tuple[int, int | str]]:
        return [(0, int(t)) if t.isdigit() else (1, t) for t in re.split(r"(\d+)", p.name) if t]

    files = [
        p
        for p in path.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in _IMAGE_SUFFIXES
    ]
    return sorted(files, key=key)


def _image_stream(
    source: str | Path | Sequence[str | Path], step: int
) -> tuple[Callable[[], Iterator[tuple[str, U1]]], int, str]:
    """A re-iterable stream of (name, grey image), its length, and a description."""
    if isinstance(source, (str, Path)):
        path = Path(source)
        if path.is_file() and path.suffix.lower() in _VIDEO_SUFFIXES:
            from opticap.io.frames import VideoSource

            with VideoSource(path) as probe:
                n_frames = probe.frame_count

            def frames() -> Iterator[tuple[str, U1]]:
                with VideoSource(path) as video:
                    for frame in video.iter_frames():
                        if frame.source_index % step == 0:
                            yield f"{path}#{frame.source_index}", frame.grey()

            return frames, (n_frames + step - 1) // step, str(path)
        if path.is_dir():
            files = list_images(path)
            if not files:
                raise FrameSourceError("the folder holds no images", path)
        elif path.is_file():
            files = [path]
        else:
            raise FrameSourceError("no such image folder, image or video", path)
        where = str(path)
    else:
        files = [Path(p) for p in source]
        where = f"{len(files)} images"
    files = files[::step]

    def images() -> Iterator[tuple[str, U1]]:
        for p in files:
            yield str(p), read_image(p, grey=True)

    return images, len(files), where


def detect_folder(
    source: str | Path | Sequence[str | Path],
    spec: BoardSpec,
    settings: DetectionSettings | None = None,
    *,
    camera: str = "",
    step: int = 1,
    progress: ProgressCallback | None = None,
) -> FolderDetections:
    """Find the board in every image of a folder, a list of image files or a video.

    Parameters
    ----------
    source : folder, video file, or sequence of image files
        A folder's images are taken in natural order; a video's frames in order.
    spec : ChessboardSpec or CharucoSpec
    settings : DetectionSettings, optional
    camera : str
        The camera's name, for messages and the result.
    step : int
        Use every ``step``-th image or frame.
    progress : callable(done, total), optional

    Returns
    -------
    FolderDetections
        The detections and the sources without a board (logged, not an error).

    Raises
    ------
    CalibrationError
        When a chessboard is found in no image at all but would be with one
        inner corner fewer each way: the user probably gave the number of
        squares instead of the number of inner corners.
    FrameSourceError
        When the source is missing or an image cannot be read.
    """
    settings = settings if settings is not None else DetectionSettings()
    if int(step) != step or step < 1:
        raise CalibrationError(f"step must be a positive integer, got {step!r}")
    stream, total, where = _image_stream(source, int(step))
    detections: list[BoardDetection] = []
    no_board: list[str] = []
    n_images = 0
    for name, image in stream():
        n_images += 1
        found = detect_board(image, spec, name, settings)
        if found is None:
            no_board.append(name)
            logger.info("camera %r: no %s in %s", camera, spec.kind, name)
        else:
            detections.append(found)
        if progress is not None:
            progress("corners", n_images, max(total, n_images))
    if not detections and isinstance(spec, ChessboardSpec) and min(spec.inner_corners) > 2:
        _check_square_count(stream, spec, settings, where, camera)
    logger.info(
        "camera %r: %s found in %d of %d images of %s",
        camera,
        spec.kind,
        len(detections),
        n_images,
        where,
    )
    return FolderDetections(detections, no_board, camera)


def _check_square_count(
    stream: Callable[[], Iterator[tuple[str, U1]]],
    spec: ChessboardSpec,
    settings: DetectionSettings,
    where: str,
    camera: str,
) -> None:
    """Raise when the board is found with one inner corner fewer each way."""
    cols, rows = spec.inner_corners
    smaller = (cols - 1, rows - 1)
    for k, (name, image) in enumerate(stream()):
        if k >= 10:
            break
        if _find_chessboard(image, smaller, settings) is not None:
            who = f"camera {camera!r}: " if camera else ""
            raise CalibrationError(
                f"{who}no chessboard of {cols}x{rows} inner corners in any image of {where}, "
                f"but one of {smaller[0]}x{smaller[1]} inner corners is in {name}: inner_corners "
                f"counts the inner corners (squares minus one each way), not the squares"
            )
