"""Calibration boards: chessboards and ChArUco boards, their geometry and their files.

Board frame
-----------
OpenCV's: the board lies in its ``z = 0`` plane, ``x`` runs to the right and
``y`` down the printed pattern (as in ``CharucoBoard.generateImage``), so ``z``
points *into* the printed face; a camera sees the pattern when it is on the
board's ``-z`` side. Metres.

* :class:`ChessboardSpec`: origin at the first inner corner; inner corner
  ``(i, j)`` (column ``i``, row ``j``) is at ``(i, j, 0) * square_m`` and has
  id ``j * columns + i`` (the ``objp = mgrid`` layout that OpenCV's calibration
  samples use). The square to the upper left of the origin is black.
* :class:`CharucoSpec`: origin at the outer top-left corner of the squares
  (OpenCV's board frame); ChArUco corner ``id`` is at
  ``CharucoBoard.getChessboardCorners()[id]``, so detections can be compared
  by id.

Every board has a white margin (paper) around its squares, ``margin_squares``
squares wide. The synthetic world renders these boards
(:mod:`opticap.synth.boards`); calibration detects them
(:mod:`opticap.calibrate.detect`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import cv2
import numpy as np

from opticap.errors import SceneError
from opticap.model.arrays import B1, F4, F8, I8

__all__ = [
    "BoardSpec",
    "CharucoSpec",
    "ChessboardSpec",
    "on_sheet",
    "sheet_extent",
    "spec_from_dict",
]


def _check_positive(value: float, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{name} must be a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise SceneError(f"{name} must be a positive number, got {value!r}")
    return v


def _check_margin(value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < 0:
        raise SceneError(f"margin_squares must be a number >= 0, got {value!r}")
    return v


def _check_pair(value: Sequence[int], name: str, minimum: int) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in value)
    except (TypeError, ValueError):
        raise SceneError(f"{name} must be two integers, got {value!r}") from None
    if (a, b) != tuple(value) or a < minimum or b < minimum:
        raise SceneError(f"{name} must be two integers >= {minimum}, got {value!r}")
    return a, b


@dataclass(frozen=True)
class ChessboardSpec:
    """A plain chessboard, OpenCV's ``findChessboardCorners`` target.

    Parameters
    ----------
    inner_corners : (int, int)
        Inner corners along x (columns) and y (rows): OpenCV's ``patternSize``.
        The board has one more square than inner corners each way.
    square_m : float
        Side of a square, metres (the seed's board: 40 mm).
    margin_squares : float
        Width of the white paper margin around the squares, in squares.
    """

    inner_corners: tuple[int, int] = (9, 6)
    square_m: float = 0.04
    margin_squares: float = 1.0

    kind: ClassVar[str] = "chessboard"

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "inner_corners", _check_pair(self.inner_corners, "inner_corners", 2)
        )
        object.__setattr__(self, "square_m", _check_positive(self.square_m, "square_m"))
        object.__setattr__(self, "margin_squares", _check_margin(self.margin_squares))

    @property
    def squares(self) -> tuple[int, int]:
        """Number of squares along x and y."""
        return self.inner_corners[0] + 1, self.inner_corners[1] + 1

    @property
    def n_corners(self) -> int:
        """Number of inner corners."""
        return self.inner_corners[0] * self.inner_corners[1]

    def ids(self) -> I8:
        """(N,) int64 corner ids, ``0 .. N - 1`` in :meth:`object_points` order."""
        return np.arange(self.n_corners, dtype=np.int64)

    def object_points(self) -> F8:
        """(N, 3) float64 inner corners in the board frame, metres, id order.

        Corner ``(i, j)`` is at ``(i * square_m, j * square_m, 0)``, id
        ``j * columns + i`` (x fastest), as ``findChessboardCorners`` returns
        them for an upright, unrotated view.
        """
        cols, rows = self.inner_corners
        j, i = np.mgrid[0:rows, 0:cols]
        pts = np.zeros((cols * rows, 3))
        pts[:, 0] = i.ravel() * self.square_m
        pts[:, 1] = j.ravel() * self.square_m
        return pts

    def squares_extent(self) -> tuple[float, float, float, float]:
        """``(u_min, v_min, u_max, v_max)`` of the squares in the board frame, metres."""
        cols, rows = self.inner_corners
        s = self.square_m
        return -s, -s, cols * s, rows * s

    def pattern(self, texels_per_square: int) -> F4:
        n_u, n_v = self.squares
        T = texels_per_square
        iu = np.arange(n_u * T) // T
        iv = np.arange(n_v * T) // T
        black = (iu[None, :] + iv[:, None]) % 2 == 0
        return np.where(black, 0.0, 1.0).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """The spec as TOML-ready values (``kind`` included)."""
        return {"kind": self.kind, **_plain(asdict(self))}


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board (``cv2.aruco.CharucoBoard``).

    Parameters
    ----------
    squares : (int, int)
        Squares along x (columns) and y (rows), OpenCV's ``size``.
    square_m, marker_m : float
        Side of a chessboard square and of an ArUco marker, metres.
    dictionary : str
        Name of an OpenCV predefined dictionary, e.g. ``"DICT_4X4_50"``.
    inverted : bool
        Swap black and white inside the squares area (caliscope's ``inverted``
        boards); the paper margin stays white. Detect these with
        ``DetectorParameters.detectInvertedMarker = True``.
    margin_squares : float
        Width of the white paper margin around the squares, in squares.
    """

    squares: tuple[int, int] = (5, 7)
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"
    inverted: bool = False
    margin_squares: float = 1.0

    kind: ClassVar[str] = "charuco"

    def __post_init__(self) -> None:
        object.__setattr__(self, "squares", _check_pair(self.squares, "squares", 2))
        object.__setattr__(self, "square_m", _check_positive(self.square_m, "square_m"))
        object.__setattr__(self, "marker_m", _check_positive(self.marker_m, "marker_m"))
        if self.marker_m >= self.square_m:
            raise SceneError(
                f"marker_m ({self.marker_m}) must be smaller than square_m ({self.square_m})"
            )
        object.__setattr__(self, "margin_squares", _check_margin(self.margin_squares))
        object.__setattr__(self, "inverted", bool(self.inverted))
        code = getattr(cv2.aruco, str(self.dictionary), None)
        if not str(self.dictionary).startswith("DICT_") or not isinstance(code, int):
            raise SceneError(f"unknown ArUco dictionary {self.dictionary!r}")
        n_markers = (self.squares[0] * self.squares[1]) // 2
        size = len(cv2.aruco.getPredefinedDictionary(code).bytesList)
        if n_markers > size:
            raise SceneError(
                f"a {self.squares[0]}x{self.squares[1]} ChArUco board needs {n_markers} markers, "
                f"{self.dictionary} has {size}"
            )

    @property
    def n_corners(self) -> int:
        """Number of ChArUco (inner chessboard) corners."""
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    def board(self) -> cv2.aruco.CharucoBoard:
        """A new ``cv2.aruco.CharucoBoard`` with this geometry (OpenCV's current pattern)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, dictionary)

    def ids(self) -> I8:
        """(N,) int64 ChArUco corner ids, ``0 .. N - 1`` in :meth:`object_points` order."""
        return np.arange(self.n_corners, dtype=np.int64)

    def object_points(self) -> F8:
        """(N, 3) float64 ChArUco corners in the board frame, metres; row ``id`` is corner ``id``.

        The same as ``CharucoBoard.getChessboardCorners()``: corner ``id`` is at
        ``((id % (cols - 1) + 1) * square_m, (id // (cols - 1) + 1) * square_m, 0)``.
        """
        return np.asarray(self.board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def squares_extent(self) -> tuple[float, float, float, float]:
        """``(u_min, v_min, u_max, v_max)`` of the squares in the board frame, metres."""
        return 0.0, 0.0, self.squares[0] * self.square_m, self.squares[1] * self.square_m

    def pattern(self, texels_per_square: int) -> F4:
        T = texels_per_square
        image = self.board().generateImage(
            (self.squares[0] * T, self.squares[1] * T), marginSize=0, borderBits=1
        )
        pattern = image.astype(np.float32) / np.float32(255.0)
        if self.inverted:
            pattern = np.float32(1.0) - pattern
        return pattern

    def to_dict(self) -> dict[str, Any]:
        """The spec as TOML-ready values (``kind`` included)."""
        return {"kind": self.kind, **_plain(asdict(self))}


BoardSpec = ChessboardSpec | CharucoSpec


def spec_from_dict(values: Mapping[str, Any]) -> BoardSpec:
    """A board spec from :meth:`ChessboardSpec.to_dict` / :meth:`CharucoSpec.to_dict` values."""
    data = dict(values)
    kind = data.pop("kind", None)
    try:
        if kind == "chessboard":
            data["inner_corners"] = tuple(data["inner_corners"])
            return ChessboardSpec(**data)
        if kind == "charuco":
            data["squares"] = tuple(data["squares"])
            return CharucoSpec(**data)
    except (KeyError, TypeError, ValueError) as exc:
        raise SceneError(f"bad {kind} board description {values!r}: {exc}") from None
    raise SceneError(f"unknown board kind {kind!r} (expected 'chessboard' or 'charuco')")


def _plain(values: Mapping[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


def sheet_extent(spec: BoardSpec) -> tuple[float, float, float, float]:
    """``(u_min, v_min, u_max, v_max)`` of the sheet (squares plus margin), board frame, m."""
    u0, v0, u1, v1 = spec.squares_extent()
    m = spec.margin_squares * spec.square_m
    return u0 - m, v0 - m, u1 + m, v1 + m


def on_sheet(spec: BoardSpec, uv: F8) -> B1:
    """Which board-frame points ``uv`` (N, 2), metres, lie on the sheet."""
    u0, v0, u1, v1 = sheet_extent(spec)
    with np.errstate(invalid="ignore"):
        return np.asarray((uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1))
