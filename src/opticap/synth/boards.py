"""Synthetic calibration imagery: chessboards and ChArUco boards seen by the cameras.

Planar targets are rendered *exactly* through each camera's lens model, so
that the Calibration stage can be tested against known intrinsics, poses and
corner pixels.

The boards themselves (their frame, corners and ids) are defined in
:mod:`opticap.calibrate.boards`, where calibration finds them; this module only
renders them.

Rendering
---------
Ray casting: every pixel is split into ``supersample x supersample``
sub-pixels; their undistorted normalised coordinates are computed once per
camera (Newton inversion of the lens model on a coarse grid, then a bicubic
spline, good to about 1e-5 px). Per board pose the sub-pixels' rays are
intersected with the board plane (a homography of the normalised coordinates),
the texture is sampled bilinearly from a copy that was area-averaged to about
the size of one sub-pixel's footprint on the board (so that edges move
continuously with the pose instead of snapping to sub-pixels), and the
sub-pixels are averaged into pixels. Sub-pixels whose ray misses the sheet, or
every sub-pixel when the camera sees the back of the board, show the
background: a mid-grey gradient. A mild lighting gradient, optional Gaussian
blur and Gaussian sensor noise (seeded) follow.

The truth of a view (:class:`BoardTruth`) is the corners' projections through
:meth:`opticap.model.camera.Camera.project` (distorted pixels), with ids and which of
them are inside the image.

Files
-----
:func:`write_calibration_images` writes per camera
``intrinsics/<cam>/chessboard_000.png ...`` and ``charuco_000.png ...``, the
floor board ``world/<cam>.png`` (and optionally the upright board,
``world_upright/<cam>.png``), with ``truth.npz``, ``truth.toml`` and the true
rig ``rig_truth.toml`` beside them. The layout is documented in
``docs/formats.md``.
"""

from __future__ import annotations

import functools
import logging
import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.calibrate.boards import (
    BoardSpec,
    CharucoSpec,
    ChessboardSpec,
    on_sheet,
    sheet_extent,
    spec_from_dict,
)
from opticap.errors import DataFileError, SceneError
from opticap.fileio import load_npz, save_npz, toml_text, write_bytes
from opticap.io.rigfile import save_rig
from opticap.model.camera import Camera
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD, Rig

__all__ = [
    "BOARD_SETS",
    "R_WORLD_FROM_FLOOR_BOARD",
    "BoardRenderSettings",
    "BoardSpec",
    "BoardTruth",
    "CalibrationImages",
    "CharucoSpec",
    "ChessboardSpec",
    "board_pose_in_camera",
    "board_texture",
    "board_truth",
    "floor_board_pose",
    "load_calibration_truth",
    "random_board_poses",
    "render_board",
    "sees_board_whole",
    "spec_from_dict",
    "upright_board_pose",
    "volume_centre",
    "write_calibration_images",
]

logger = logging.getLogger(__name__)


#: The image sets that :func:`write_calibration_images` writes, in order.
BOARD_SETS = ("chessboard", "charuco", "world", "upright")

#: Texels per board square of the finest texture (a power of two, so that
#: halvings keep square edges on texel edges).
_TEXELS_PER_SQUARE = 256
_OUTLINE_SAMPLES_PER_EDGE = 64
#: Textures are uint16, paper white at full scale.
_TEXTURE_WHITE = 65535
#: Texel size over a sub-pixel's largest footprint on the board. At 1 the bilinear
#: texture is a continuous, symmetric one-texel filter (corners match an exact
#: area integral to 0.006 px); below 1 edges start to snap to sub-pixels.
_TEXEL_PER_FOOTPRINT = 1.0
_TRUTH_KIND = "board-truth"
_TRUTH_VERSION = 1


def _plain(values: Mapping[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


# ---------------------------------------------------------------------- board textures
def _chessboard_value(
    u: NDArray[np.float64], v: NDArray[np.float64], square_m: float, n_u: int, n_v: int
) -> NDArray[np.float64]:
    """Point samples of a chessboard whose squares start at (0, 0): 0 black, 1 white."""
    iu = np.floor(u / square_m)
    iv = np.floor(v / square_m)
    inside = (iu >= 0) & (iu < n_u) & (iv >= 0) & (iv < n_v)
    black = inside & ((iu + iv) % 2 == 0)
    return np.where(black, 0.0, 1.0)


def board_texture(spec: BoardSpec, uv_board: ArrayLike) -> NDArray[np.float64]:
    """Reflectance of the printed board at board points: 0 black, 1 white.

    A chessboard is point-sampled; a ChArUco board is looked up (nearest texel)
    in OpenCV's ``generateImage`` at 256 pixels per square, the finest texture
    that the renderer uses.

    Parameters
    ----------
    spec : ChessboardSpec or CharucoSpec
    uv_board : (N, 2) float
        Board-frame ``(x, y)``, metres.

    Returns
    -------
    (N,) float64 in ``[0, 1]``; NaN off the sheet (squares plus margin).
    """
    uv = np.asarray(uv_board, dtype=np.float64).reshape(-1, 2)
    if isinstance(spec, ChessboardSpec):
        u_min, v_min, _, _ = spec.squares_extent()
        n_u, n_v = spec.squares
        value = _chessboard_value(uv[:, 0] - u_min, uv[:, 1] - v_min, spec.square_m, n_u, n_v)
        return np.where(on_sheet(spec, uv), value, np.nan)
    level = _pyramid(spec)[0]
    rows, cols = level.image.shape
    with np.errstate(invalid="ignore"):
        col = np.clip(np.floor((uv[:, 0] - level.u0) / level.du), 0, cols - 1)
        row = np.clip(np.floor((uv[:, 1] - level.v0) / level.dv), 0, rows - 1)
    sheet = on_sheet(spec, uv)
    value = np.full(len(uv), np.nan)
    texels = level.image[row[sheet].astype(np.int64), col[sheet].astype(np.int64)]
    value[sheet] = texels / _TEXTURE_WHITE
    return value


def _board_centre(spec: BoardSpec) -> NDArray[np.float64]:
    u0, v0, u1, v1 = spec.squares_extent()
    return np.array([(u0 + u1) / 2, (v0 + v1) / 2, 0.0])


def _outline_board(
    spec: BoardSpec, per_edge: int = _OUTLINE_SAMPLES_PER_EDGE, sheet: bool = True
) -> NDArray[np.float64]:
    """(4 * per_edge, 3) points around the sheet's edge (or the squares'), board frame, metres."""
    u0, v0, u1, v1 = sheet_extent(spec) if sheet else spec.squares_extent()
    s = np.arange(per_edge) / per_edge
    edges = [
        np.column_stack([u0 + (u1 - u0) * s, np.full(per_edge, v0)]),
        np.column_stack([np.full(per_edge, u1), v0 + (v1 - v0) * s]),
        np.column_stack([u1 - (u1 - u0) * s, np.full(per_edge, v1)]),
        np.column_stack([np.full(per_edge, u0), v1 - (v1 - v0) * s]),
    ]
    uv = np.concatenate(edges)
    return np.column_stack([uv, np.zeros(len(uv))])


# ---------------------------------------------------------------------- textures
@dataclass(frozen=True, eq=False)
class _Texture:
    """A board texture: ``image[row, col]`` covers board ``(u0 + col * du, v0 + row * dv)`` on."""

    image: NDArray[np.uint16]
    u0: float
    v0: float
    du: float
    dv: float


@functools.lru_cache(maxsize=4)
def _pyramid(spec: BoardSpec) -> tuple[_Texture, ...]:
    """The sheet texture at 256 texels per square and its area-averaged halvings."""
    T = _TEXELS_PER_SQUARE
    pattern = spec.pattern(T)
    pad = round(spec.margin_squares * T)
    image = np.asarray(np.rint(pattern * _TEXTURE_WHITE), dtype=np.uint16)
    image = np.asarray(
        cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=_TEXTURE_WHITE),
        dtype=np.uint16,
    )
    u_min, v_min, _, _ = spec.squares_extent()
    texel = spec.square_m / T
    levels = [_Texture(image, u_min - pad * texel, v_min - pad * texel, texel, texel)]
    while min(levels[-1].image.shape) >= 32 and levels[-1].du * 2 <= spec.square_m / 4:
        prev = levels[-1]
        h, w = prev.image.shape
        half = np.asarray(
            cv2.resize(prev.image, (w // 2, h // 2), interpolation=cv2.INTER_AREA), dtype=np.uint16
        )
        levels.append(
            _Texture(half, prev.u0, prev.v0, prev.du * w / (w // 2), prev.dv * h / (h // 2))
        )
    for level in levels:
        level.image.setflags(write=False)
    return tuple(levels)


def _texture_for(spec: BoardSpec, texel_m: float) -> _Texture:
    """The sheet texture area-averaged to texels of ``texel_m`` (or the finest, 256 per square)."""
    levels = _pyramid(spec)
    finer = [lv for lv in levels if lv.du <= texel_m * (1 + 1e-9)]
    if not finer:
        return levels[0]
    level = finer[-1]
    if level.du >= texel_m * 0.98:
        return level
    h, w = level.image.shape
    new_w = max(2, round(w * level.du / texel_m))
    new_h = max(2, round(h * level.dv / texel_m))
    image = np.asarray(
        cv2.resize(level.image, (new_w, new_h), interpolation=cv2.INTER_AREA), dtype=np.uint16
    )
    return _Texture(image, level.u0, level.v0, level.du * w / new_w, level.dv * h / new_h)


# ---------------------------------------------------------------------- per-camera sub-pixel rays
@dataclass(frozen=True, eq=False)
class _RayGrid:
    """Normalised coordinates of every sub-pixel of one camera."""

    xy_norm: NDArray[np.float32]  # (H * S, W * S, 2), sub-pixel (row, col), x_norm and y_norm
    supersample: int
    r_max: float  # largest normalised radius of a pixel of the image (its corners)


def _camera_key(camera: Camera) -> tuple[Any, ...]:
    return (camera.model, camera.size, camera.K.tobytes(), camera.dist.tobytes())


_GRID_CACHE: dict[tuple[Any, ...], _RayGrid] = {}
_GRID_CACHE_SIZE = 2


def _ray_grid(camera: Camera, supersample: int) -> _RayGrid:
    key = (*_camera_key(camera), supersample)
    grid = _GRID_CACHE.get(key)
    if grid is None:
        grid = _make_ray_grid(camera, supersample)
        while len(_GRID_CACHE) >= _GRID_CACHE_SIZE:
            _GRID_CACHE.pop(next(iter(_GRID_CACHE)))
        _GRID_CACHE[key] = grid
    return grid


def _make_ray_grid(camera: Camera, supersample: int) -> _RayGrid:
    from scipy.interpolate import RectBivariateSpline

    W, H = camera.size
    S = supersample
    step = 8.0
    xs = np.arange(-step, W + 2 * step, step) - 0.5
    ys = np.arange(-step, H + 2 * step, step) - 0.5
    gx, gy = np.meshgrid(xs, ys)
    norm = camera.undistort(np.column_stack([gx.ravel(), gy.ravel()])).reshape(len(ys), len(xs), 2)
    if not np.all(np.isfinite(norm)):
        raise SceneError(
            f"camera {camera.name!r}: the lens model cannot be inverted over the whole image, "
            "so its pixels have no rays to render"
        )
    sub_x = (np.arange(W * S) + 0.5) / S - 0.5
    sub_y = (np.arange(H * S) + 0.5) / S - 0.5
    xy_norm = np.empty((H * S, W * S, 2), np.float32)
    xy_norm[..., 0] = RectBivariateSpline(ys, xs, norm[..., 0])(sub_y, sub_x)
    xy_norm[..., 1] = RectBivariateSpline(ys, xs, norm[..., 1])(sub_y, sub_x)
    xy_norm.setflags(write=False)
    logger.debug("sub-pixel rays for camera %r, %dx supersampling", camera.name, S)
    return _RayGrid(xy_norm, S, _image_r_max(camera))


def _image_r_max(camera: Camera) -> float:
    W, H = camera.size
    corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5]])
    r = np.hypot(*camera.undistort(corners).T)
    # Where the lens model cannot be inverted at the corners, no fold check is possible.
    return float(np.max(r)) if np.all(np.isfinite(r)) else math.inf


# ---------------------------------------------------------------------- poses and truth
def _check_pose(
    R: ArrayLike, t: ArrayLike, what: str = "R_cam_from_board"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    R_arr = np.asarray(R, dtype=np.float64)
    t_arr = np.asarray(t, dtype=np.float64).reshape(-1)
    if R_arr.shape != (3, 3) or t_arr.shape != (3,):
        raise SceneError(
            f"{what} must be (3, 3) with a (3,) translation, got {R_arr.shape} and {t_arr.shape}"
        )
    if not (np.all(np.isfinite(R_arr)) and np.all(np.isfinite(t_arr))):
        raise SceneError(f"{what} or its translation contains non-finite numbers")
    if np.max(np.abs(R_arr @ R_arr.T - np.eye(3))) > 1e-6 or np.linalg.det(R_arr) < 0:
        raise SceneError(f"{what} is not a rotation matrix")
    return R_arr, t_arr


def board_pose_in_camera(
    camera: Camera, R_world_from_board: ArrayLike, t_world_from_board: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A board's world pose as seen by a camera.

    Returns
    -------
    R_cam_from_board : (3, 3) float64
    t_cam_from_board : (3,) float64, metres
    """
    R_wb, t_wb = _check_pose(R_world_from_board, t_world_from_board, "R_world_from_board")
    R_cb = camera.R_cam_from_world @ R_wb
    t_cb = camera.R_cam_from_world @ t_wb + camera.t_cam_from_world
    return R_cb, t_cb


def _project_cam(camera: Camera, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
    """:meth:`Camera.project` of camera-frame points: distorted pixels, NaN behind the camera."""
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy_norm = points_cam[:, :2] / np.where(z > 0, z, np.nan)[:, None]
    return camera.distort(xy_norm)


def _faces_camera(
    R_cam_from_board: NDArray[np.float64], t_cam_from_board: NDArray[np.float64]
) -> bool:
    # The printed face is on the board's -z side: the camera centre (the origin of
    # the camera frame) must be there, i.e. n . (0 - t) < 0 with n the board z axis.
    return float(R_cam_from_board[:, 2] @ t_cam_from_board) > 0


def _visible_px(
    camera: Camera, points_cam: NDArray[np.float64], r_max: float, margin_px: float
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Projections and whether they are in the image (in front, no fold of the lens model)."""
    xy_px = _project_cam(camera, points_cam)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.hypot(points_cam[:, 0], points_cam[:, 1]) / points_cam[:, 2]
        ok = (points_cam[:, 2] > 0) & (r <= r_max * 1.02) & camera.in_image(xy_px, -margin_px)
    return xy_px, np.asarray(ok)


@dataclass(frozen=True, eq=False)
class BoardTruth:
    """Ground truth of one rendered board view.

    Attributes
    ----------
    camera_name : str
        The camera that took the view.
    board : {"chessboard", "charuco"}
        Which kind of board.
    ids : (N,) int64
        Corner ids (chessboard: ``j * columns + i``; ChArUco: OpenCV's ids).
    points_board : (N, 3) float64
        Corners in the board frame, metres.
    xy_px : (N, 2) float64
        True distorted pixel positions (``Camera.project``), whether or not in
        the image; NaN for corners behind the camera.
    visible : (N,) bool
        In front of the camera, on the board's printed side, inside the image
        (pixel centres 0 .. size - 1, plus half a pixel).
    R_cam_from_board : (3, 3) float64
    t_cam_from_board : (3,) float64, metres
    """

    camera_name: str
    board: str
    ids: NDArray[np.int64]
    points_board: NDArray[np.float64]
    xy_px: NDArray[np.float64]
    visible: NDArray[np.bool_]
    R_cam_from_board: NDArray[np.float64]
    t_cam_from_board: NDArray[np.float64]

    @property
    def n_visible(self) -> int:
        """How many corners are visible."""
        return int(np.count_nonzero(self.visible))


def board_truth(
    camera: Camera, spec: BoardSpec, R_cam_from_board: ArrayLike, t_cam_from_board: ArrayLike
) -> BoardTruth:
    """True corner pixels of a board pose, without rendering (see :class:`BoardTruth`)."""
    R, t = _check_pose(R_cam_from_board, t_cam_from_board)
    points_board = spec.object_points()
    points_cam = points_board @ R.T + t
    xy_px, visible = _visible_px(camera, points_cam, _image_r_max(camera), 0.0)
    if not _faces_camera(R, t):
        visible = np.zeros(len(points_board), dtype=bool)
    return BoardTruth(camera.name, spec.kind, spec.ids(), points_board, xy_px, visible, R, t.copy())


def _whole_board_problem(
    camera: Camera,
    spec: BoardSpec,
    R_cam_from_board: NDArray[np.float64],
    t_cam_from_board: NDArray[np.float64],
    margin_px: float,
    r_max: float,
) -> str | None:
    """Why the camera does not see all the squares (None when it does)."""
    if not _faces_camera(R_cam_from_board, t_cam_from_board):
        return "sees the back of the board"
    outline_cam = _outline_board(spec, sheet=False) @ R_cam_from_board.T + t_cam_from_board
    if np.any(outline_cam[:, 2] <= 0):
        return "has part of the board behind it"
    _, ok = _visible_px(camera, outline_cam, r_max, margin_px)
    if not np.all(ok):
        return (
            f"sees {100 * np.mean(~ok):.0f} % of the edge of the squares outside the image "
            f"(or closer than {margin_px:g} px to its border)"
        )
    return None


def sees_board_whole(
    camera: Camera,
    spec: BoardSpec,
    R_cam_from_board: ArrayLike,
    t_cam_from_board: ArrayLike,
    margin_px: float = 0.0,
) -> bool:
    """Whether all the board's squares are in the image, printed side towards the camera.

    ``margin_px`` keeps the squares that many pixels inside the image border
    (the white paper margin around them may be cut off by the border).
    """
    R, t = _check_pose(R_cam_from_board, t_cam_from_board)
    return _whole_board_problem(camera, spec, R, t, margin_px, _image_r_max(camera)) is None


# ---------------------------------------------------------------------- rendering
@dataclass(frozen=True)
class BoardRenderSettings:
    """How board images look (all intensities as fractions of full scale, 255).

    Attributes
    ----------
    supersample : int
        Sub-pixels per pixel along x and y (4: 16 rays per pixel).
    black, white : float
        Printed black and paper white under the mean lighting.
    background : (float, float)
        Range of the mid-grey background gradient (its direction is random).
    lighting : float
        Peak-to-peak relative gain of the lighting gradient across the image
        (0.15: from 0.925 to 1.075; the direction is random).
    blur_sigma_px : float
        Gaussian blur before the noise, pixels (0: none).
    color : bool
        ``(H, W, 3)`` BGR output (neutral grey, independent noise per channel)
        instead of ``(H, W)`` grey.
    """

    supersample: int = 4
    black: float = 0.10
    white: float = 0.85
    background: tuple[float, float] = (0.35, 0.60)
    lighting: float = 0.15
    blur_sigma_px: float = 0.0
    color: bool = False

    def __post_init__(self) -> None:
        if int(self.supersample) != self.supersample or not 1 <= self.supersample <= 8:
            raise SceneError(f"supersample must be an integer 1..8, got {self.supersample!r}")
        for name in ("black", "white", "lighting", "blur_sigma_px"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0:
                raise SceneError(f"{name} must be a number >= 0, got {getattr(self, name)!r}")
        if not self.black < self.white <= 1.0:
            raise SceneError(f"expected 0 <= black < white <= 1, got {self.black}, {self.white}")
        lo, hi = (float(v) for v in self.background)
        if not 0 <= lo <= hi <= 1:
            raise SceneError(f"background must be 0 <= low <= high <= 1, got {self.background!r}")
        object.__setattr__(self, "background", (lo, hi))


def _render_box(
    grid: _RayGrid,
    M: NDArray[np.float64],
    texture: _Texture,
    box: tuple[int, int, int, int],
    front: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Cast the sub-pixel rays of a pixel box onto the board.

    ``M`` maps homogeneous normalised coordinates to texel coordinates. Returns
    the pixels' mean reflectance (paper white where a ray misses the sheet) and
    the fraction of their rays that hit the sheet, both ``(y1 - y0, x1 - x0)``
    float32. ``front``, when given, marks the sub-pixels whose ray meets the
    board plane in front of the camera (the others miss).
    """
    x0, y0, x1, y1 = box
    S = grid.supersample
    rays = grid.xy_norm[y0 * S : y1 * S, x0 * S : x1 * S]
    maps = cv2.perspectiveTransform(rays, M)
    if front is not None:
        maps[~front[y0 * S : y1 * S, x0 * S : x1 * S]] = -1e6
    h, w = texture.image.shape
    samples = cv2.remap(
        texture.image,
        maps,
        None,
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=_TEXTURE_WHITE,
    )
    # A ray hits the sheet when it lands inside the texture (texel centres are
    # at integer coordinates, the sheet's edges half a texel outside them).
    hits = cv2.inRange(maps, (-0.5, -0.5), (w - 0.5, h - 0.5))
    size = (x1 - x0, y1 - y0)
    board = cv2.resize(samples, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    board *= np.float32(1.0 / _TEXTURE_WHITE)
    alpha = cv2.resize(hits, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    alpha *= np.float32(1.0 / 255.0)
    return board, alpha


def _pixel_box(outline_px: NDArray[np.float64], size: tuple[int, int]) -> tuple[int, int, int, int]:
    """Pixels that the (distorted) outline of the sheet encloses, as ``(x0, y0, x1, y1)``."""
    W, H = size
    x0 = max(int(np.floor(outline_px[:, 0].min())) - 1, 0)
    y0 = max(int(np.floor(outline_px[:, 1].min())) - 1, 0)
    x1 = min(int(np.ceil(outline_px[:, 0].max())) + 2, W)
    y1 = min(int(np.ceil(outline_px[:, 1].max())) + 2, H)
    return x0, y0, max(x0, x1), max(y0, y1)


def _texel_size(
    camera: Camera,
    spec: BoardSpec,
    G: NDArray[np.float64],
    points_cam: NDArray[np.float64],
    supersample: int,
) -> float:
    """Largest footprint on the board of one sub-pixel step over the visible sheet, metres."""
    xy = _project_cam(camera, points_cam)
    ok = np.all(np.isfinite(xy), axis=1) & camera.in_image(xy, 2.0)
    if not np.any(ok):
        return spec.square_m / _TEXELS_PER_SQUARE
    xy = xy[ok]
    h = 0.5
    probes = np.concatenate([xy, xy + np.array([h, 0.0]), xy + np.array([0.0, h])])
    norm = camera.undistort(probes)
    hom = np.column_stack([norm, np.ones(len(norm))]) @ G.T
    uv = hom[:, :2] / hom[:, 2:]
    n = len(xy)
    J = np.stack([(uv[n : 2 * n] - uv[:n]) / h, (uv[2 * n :] - uv[:n]) / h], axis=2)
    sigma = np.linalg.svd(J[np.all(np.isfinite(J), axis=(1, 2))], compute_uv=False)
    if sigma.size == 0:
        return spec.square_m / _TEXELS_PER_SQUARE
    return float(np.max(sigma[:, 0])) / supersample


def render_board(
    camera: Camera,
    spec: BoardSpec,
    R_cam_from_board: ArrayLike,
    t_cam_from_board: ArrayLike,
    noise_sigma: float = 2.0,
    seed: int = 0,
    settings: BoardRenderSettings | None = None,
) -> tuple[NDArray[np.uint8], BoardTruth]:
    """Render one view of a board through the camera's lens model.

    Parameters
    ----------
    camera : Camera
        Its intrinsics and distortion are used; its world pose is not (the board
        pose is given relative to the camera; see :func:`board_pose_in_camera`).
    spec : ChessboardSpec or CharucoSpec
    R_cam_from_board : (3, 3) float
        ``x_cam = R_cam_from_board @ x_board + t_cam_from_board``.
    t_cam_from_board : (3,) float, metres
    noise_sigma : float
        Standard deviation of the Gaussian sensor noise, grey levels (of 255).
    seed : int
        Seeds the noise and the directions of the lighting and background
        gradients; the same seed gives the same bytes.
    settings : BoardRenderSettings, optional

    Returns
    -------
    image : (H, W) uint8 grey, or (H, W, 3) uint8 BGR with ``settings.color``.
    truth : BoardTruth
    """
    settings = settings if settings is not None else BoardRenderSettings()
    R, t = _check_pose(R_cam_from_board, t_cam_from_board)
    sigma = float(noise_sigma)
    if not math.isfinite(sigma) or sigma < 0:
        raise SceneError(f"noise_sigma must be a number >= 0, got {noise_sigma!r}")
    rng = np.random.default_rng(seed)
    W, H = camera.size
    grid = _ray_grid(camera, int(settings.supersample))
    S = grid.supersample

    truth = board_truth(camera, spec, R, t)
    board = np.ones((H, W), np.float32)
    alpha = np.zeros((H, W), np.float32)
    if _faces_camera(R, t):
        outline_cam = _outline_board(spec) @ R.T + t
        # norm ~ H_norm_from_board @ (u, v, 1); its inverse maps rays to the board.
        G = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))
        fast = bool(np.all(outline_cam[:, 2] > 1e-6))
        if fast:
            with np.errstate(invalid="ignore", divide="ignore"):
                r = np.hypot(outline_cam[:, 0], outline_cam[:, 1]) / outline_cam[:, 2]
            # Beyond a fold of the lens model the outline is no polygon of the image.
            fast = bool(np.all(r <= grid.r_max * 1.5))
        u0, v0, u1, v1 = sheet_extent(spec)
        probe_uv = np.stack(np.meshgrid(np.linspace(u0, u1, 9), np.linspace(v0, v1, 9)), -1)
        probe_cam = np.column_stack([probe_uv.reshape(-1, 2), np.zeros(81)]) @ R.T + t
        probe_cam = probe_cam[probe_cam[:, 2] > 1e-6]
        texture = _texture_for(
            spec, _TEXEL_PER_FOOTPRINT * _texel_size(camera, spec, G, probe_cam, S)
        )
        A = np.array(
            [
                [1.0 / texture.du, 0.0, -texture.u0 / texture.du - 0.5],
                [0.0, 1.0 / texture.dv, -texture.v0 / texture.dv - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )
        M = A @ G
        if fast:
            # The whole sheet is in front of the camera, so only rays inside its
            # outline can hit it, and none hits the plane behind the camera there.
            box = _pixel_box(_project_cam(camera, outline_cam), camera.size)
            front = None
        else:
            box = (0, 0, W, H)
            g = [float(v) for v in G[2]]
            xy = grid.xy_norm
            front = xy[..., 0] * g[0] + xy[..., 1] * g[1] + g[2] > 0
        x0, y0, x1, y1 = box
        if x1 > x0 and y1 > y0:
            board_box, alpha_box = _render_box(grid, M, texture, box, front)
            board[y0:y1, x0:x1] = board_box
            alpha[y0:y1, x0:x1] = alpha_box
    image = _shade(board, alpha, camera.size, settings, rng)
    if settings.blur_sigma_px > 0:
        image = np.asarray(
            cv2.GaussianBlur(image, (0, 0), settings.blur_sigma_px), dtype=np.float32
        )
    channels = 3 if settings.color else 1
    if channels == 3:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if sigma > 0:
        image = image + rng.normal(0.0, sigma, image.shape).astype(np.float32)
    out = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return out, truth


def _shade(
    board: NDArray[np.float32],
    alpha: NDArray[np.float32],
    size: tuple[int, int],
    settings: BoardRenderSettings,
    rng: np.random.Generator,
) -> NDArray[np.float32]:
    """Grey levels (0..255, float32) of board reflectance over the background, lit."""
    W, H = size
    a_bg, a_light = (float(a) for a in rng.uniform(0.0, 2 * np.pi, size=2))
    # Python floats keep the arithmetic in float32. Ramps run from -0.5 to 0.5.
    x = (np.arange(W, dtype=np.float32) - (W - 1) / 2) / max(W, H)
    y = (np.arange(H, dtype=np.float32) - (H - 1) / 2) / max(W, H)
    lo, hi = settings.background
    ramp_bg = math.cos(a_bg) * x[None, :] + math.sin(a_bg) * y[:, None]
    background = (lo + hi) / 2 + (hi - lo) * ramp_bg
    ramp_light = math.cos(a_light) * x[None, :] + math.sin(a_light) * y[:, None]
    gain = 1.0 + settings.lighting * ramp_light
    paper = settings.black + (settings.white - settings.black) * board
    scene = alpha * paper + (1.0 - alpha) * background
    return np.asarray(scene * gain * 255.0, dtype=np.float32)


# ---------------------------------------------------------------------- pose generators
def _rotation_about(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    from opticap.model.geometry import rotation_from_rodrigues

    n = np.linalg.norm(axis)
    return rotation_from_rodrigues(axis / n * angle) if n > 0 else np.eye(3)


def _squares_area_fraction(
    camera: Camera, spec: BoardSpec, R: NDArray[np.float64], t: NDArray[np.float64]
) -> float:
    u0, v0, u1, v1 = spec.squares_extent()
    n = 16
    s = np.arange(n) / n
    uv = np.concatenate(
        [
            np.column_stack([u0 + (u1 - u0) * s, np.full(n, v0)]),
            np.column_stack([np.full(n, u1), v0 + (v1 - v0) * s]),
            np.column_stack([u1 - (u1 - u0) * s, np.full(n, v1)]),
            np.column_stack([np.full(n, u0), v1 - (v1 - v0) * s]),
        ]
    )
    px = _project_cam(camera, np.column_stack([uv, np.zeros(len(uv))]) @ R.T + t)
    if not np.all(np.isfinite(px)):
        return math.inf
    x, y = px[:, 0], px[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    return area / (camera.width * camera.height)


def random_board_poses(
    camera: Camera,
    spec: BoardSpec,
    n: int = 15,
    seed: int = 0,
    *,
    max_tilt_deg: float = 50.0,
    fill: tuple[float, float] = (0.15, 0.60),
    max_roll_deg: float = 30.0,
    margin_px: float = 8.0,
    max_view_angle_deg: float = 65.0,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Board poses for an intrinsic calibration: varied, whole in the image, covering it.

    Each view draws a tilt, a roll and a size, and then places the sheet's
    bounding box in the image by an anchor ``a`` in ``[-1, 1]^2``: ``-1`` puts
    the box against the left (top) image border, ``+1`` against the right
    (bottom) one, with ``margin_px`` to spare. The first views take the anchors
    of the four image corners, then the four edge midpoints and the centre
    (shuffled with the seed when ``n < 9``, corners first), the rest random
    ones; so a set of 9 or more views reaches every part of the image.

    Parameters
    ----------
    camera : Camera
        Intrinsics and distortion (its world pose is not used).
    spec : ChessboardSpec or CharucoSpec
    n : int
        Number of poses.
    seed : int
        The same seed gives the same poses.
    max_tilt_deg : float
        Angle between the board's normal and the optical axis, uniform in
        ``[0, max_tilt_deg]``, about a random axis.
    fill : (float, float)
        Range of the fraction of the image area that the squares cover, drawn
        uniformly (measured with the board facing the camera in the image
        centre); a board that cannot fit is moved back until it does.
    max_roll_deg : float
        Rotation about the optical axis, uniform in ``[-max_roll_deg,
        max_roll_deg]``, around a quarter turn for a board whose long side
        does not lie along the image's long side.
    margin_px : float
        Distance of the sheet (squares and margin) from the image border, pixels.
    max_view_angle_deg : float
        Largest angle between the board's normal and the ray to its centre.

    Returns
    -------
    list of ``(R_cam_from_board (3, 3) float64, t_cam_from_board (3,) float64 metres)``.

    Raises
    ------
    SceneError
        For bad arguments, or when no pose fits the image.
    """
    if int(n) != n or n < 0:
        raise SceneError(f"n must be a non-negative integer, got {n!r}")
    lo, hi = (float(v) for v in fill)
    if not 0 < lo <= hi < 1:
        raise SceneError(f"fill must be 0 < low <= high < 1, got {fill!r}")
    if not 0 <= max_tilt_deg < 85:
        raise SceneError(f"max_tilt_deg must be in [0, 85), got {max_tilt_deg!r}")
    margin = float(margin_px)
    W, H = camera.size
    if not 0 <= margin < min(W, H) / 4:
        raise SceneError(f"margin_px must be in [0, {min(W, H) / 4}), got {margin_px!r}")
    rng = np.random.default_rng(seed)
    fixed: list[tuple[float, float]] = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    fixed += [(0, -1), (1, 0), (0, 1), (-1, 0), (0, 0)]
    fixed += [(-0.5, -0.5), (0.5, 0.5), (0.5, -0.5), (-0.5, 0.5)]
    anchors = [np.array(a, dtype=float) for a in fixed]
    if n < 9:
        order = np.concatenate([rng.permutation(4), 4 + rng.permutation(5)])
        anchors = [anchors[i] for i in order]
    # Hold a board the way the image is: a portrait board turned a quarter in a
    # landscape image (and the other way round) fills more of it.
    u0, v0, u1, v1 = sheet_extent(spec)
    base_roll = math.pi / 2 if (u1 - u0 > v1 - v0) != (W > H) and W != H else 0.0
    placer = _BoardPlacer(camera, spec, margin, math.radians(max_view_angle_deg))
    poses: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    for k in range(int(n)):
        anchor = anchors[k] if k < len(anchors) else rng.uniform(-1.0, 1.0, 2)
        pose = None
        for _attempt in range(50):
            tilt = math.radians(rng.uniform(0.0, max_tilt_deg))
            phi = rng.uniform(0.0, 2 * math.pi)
            # Boards in an image corner are held nearly square to it, so that
            # their corners, and not just their bounding box, reach it.
            in_corner = bool(np.all(np.abs(anchor) == 1))
            max_roll = max_roll_deg / 3 if in_corner else max_roll_deg
            roll = base_roll + math.radians(rng.uniform(-max_roll, max_roll))
            R = _rotation_about(np.array([0.0, 0.0, 1.0]), roll) @ _rotation_about(
                np.array([math.cos(phi), math.sin(phi), 0.0]), tilt
            )
            # Smaller boards reach further into the corners of a distorted image.
            pose = placer.place(R, anchor, rng.uniform(lo, (lo + hi) / 2 if in_corner else hi))
            if pose is not None:
                break
        if pose is None:
            raise SceneError(
                f"camera {camera.name!r}: found no pose of the {spec.kind} that fits the image "
                f"(fill {fill}, tilt up to {max_tilt_deg} degrees, margin {margin_px} px)"
            )
        poses.append(pose)
    return poses


class _BoardPlacer:
    """Puts a board of a given orientation and size at a place in one camera's image."""

    def __init__(self, camera: Camera, spec: BoardSpec, margin_px: float, max_view: float):
        self.camera = camera
        self.spec = spec
        self.margin = margin_px
        self.cos_max_view = math.cos(max_view)
        self.r_max = _image_r_max(camera)
        self.centre_board = _board_centre(spec)
        self.outline = _outline_board(spec, 16, sheet=False)
        W, H = camera.size
        self.centre_px = np.array([(W - 1) / 2, (H - 1) / 2])
        # Borders the sheet's box may touch (in_image with a negative margin).
        self.low = np.array([-0.5, -0.5]) + margin_px + 0.25
        self.high = np.array([W - 0.5, H - 0.5]) - margin_px - 0.25

    def pose_at(
        self, R: NDArray[np.float64], px: NDArray[np.float64], distance: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The board's centre on the ray of pixel ``px``, ``distance`` metres away."""
        xy = self.camera.undistort(px)[0]
        ray = np.array([xy[0], xy[1], 1.0])
        ray /= np.linalg.norm(ray)
        return R, ray * distance - R @ self.centre_board

    def place(
        self, R: NDArray[np.float64], anchor: NDArray[np.float64], frac: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """A pose of orientation ``R`` at the anchor, sized to ``frac`` (or smaller to fit)."""
        # The size is set facing the camera in the image centre (area ~ 1 / distance^2).
        facing = _rotation_about(np.array([0.0, 0.0, 1.0]), math.atan2(R[1, 0], R[0, 0]))
        distance = 1.0
        for _ in range(4):
            area = _squares_area_fraction(
                self.camera, self.spec, *self.pose_at(facing, self.centre_px, distance)
            )
            if not math.isfinite(area) or area <= 0:
                return None
            distance *= math.sqrt(area / frac)
        for _ in range(40):
            pose = self._slide(R, anchor, distance)
            if pose is not None:
                return pose
            distance *= 1.08
        return None

    def _slide(
        self, R: NDArray[np.float64], anchor: NDArray[np.float64], distance: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Move the board at a fixed distance until its box sits where the anchor says."""
        px = self.centre_px.copy()
        for _ in range(20):
            R_, t = self.pose_at(R, px, distance)
            outline_cam = self.outline @ R_.T + t
            if np.any(outline_cam[:, 2] <= 0):
                return None
            outline_px = _project_cam(self.camera, outline_cam)
            box_lo, box_hi = outline_px.min(axis=0), outline_px.max(axis=0)
            free_lo, free_hi = self.low, self.high - (box_hi - box_lo)
            if np.any(free_hi < free_lo):
                return None
            wanted = free_lo + (anchor + 1) / 2 * (free_hi - free_lo)
            shift = wanted - box_lo
            px = np.clip(px + shift, -0.5, self.centre_px * 2 + 0.5)
            if np.max(np.abs(shift)) < 0.05:
                break
        R_, t = self.pose_at(R, px, distance)
        ray = t + R_ @ self.centre_board
        if float(R_[:, 2] @ ray) / float(np.linalg.norm(ray)) < self.cos_max_view:
            return None
        if _whole_board_problem(self.camera, self.spec, R_, t, self.margin, self.r_max):
            return None
        return R_, t


def volume_centre(rig: Rig) -> NDArray[np.float64]:
    """(3,) float64 world point nearest (least squares) to every camera's optical axis, metres.

    For a single camera, or axes that are all parallel, the point on the first
    camera's axis at the mean distance of the cameras from the world origin.
    """
    if len(rig) == 0:
        raise SceneError("the rig has no cameras")
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in rig:
        d = cam.R_cam_from_world[2]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center_world
    if len(rig) >= 2 and np.linalg.cond(A) < 1e8:
        return np.asarray(np.linalg.solve(A, b))
    cam = rig.cameras[0]
    dist = float(np.mean([np.linalg.norm(c.center_world) for c in rig]))
    return np.asarray(cam.center_world + dist * cam.R_cam_from_world[2])


def _check_rig_sees(
    rig: Rig,
    spec: BoardSpec,
    R_world_from_board: NDArray[np.float64],
    t_world_from_board: NDArray[np.float64],
    margin_px: float,
    what: str,
) -> None:
    problems = []
    for cam in rig:
        R, t = board_pose_in_camera(cam, R_world_from_board, t_world_from_board)
        problem = _whole_board_problem(cam, spec, R, t, margin_px, _image_r_max(cam))
        if problem is not None:
            problems.append(f"camera {cam.name!r} {problem}")
    if problems:
        centre = R_world_from_board @ _board_centre(spec) + t_world_from_board
        raise SceneError(
            f"the {what} ({spec.kind}, centre at ({centre[0]:.3f}, {centre[1]:.3f}, "
            f"{centre[2]:.3f}) m) is not seen whole: " + "; ".join(problems)
        )


def floor_board_pose(
    rig: Rig,
    spec: BoardSpec,
    centre_world: ArrayLike | None = None,
    margin_px: float = 2.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The board lying face up on the floor (z = 0) at the centre of the volume.

    Orientation :data:`R_WORLD_FROM_FLOOR_BOARD`: board x along world +x,
    board y along world -y, board z down into the floor (OpenCV's board frame
    has y down the pattern and z into the printed face, so a face-up board
    cannot have y along +y). The centre of the squares is at ``centre_world``
    (default: :func:`volume_centre` of the rig, dropped onto the floor); the
    board's origin (chessboard: first inner corner; ChArUco: outer corner of
    square (0, 0)) is therefore at ``centre + (-w / 2, +h / 2, 0)``, with
    ``(w, h) = ((C - 1) * s, (R - 1) * s)`` for a chessboard of ``C x R``
    inner corners and ``(X * s, Y * s)`` for a ChArUco board of ``X x Y``
    squares; the corners run from there towards +x and -y.

    Raises
    ------
    SceneError
        When a camera does not see the whole sheet (squares and margin), face
        on, ``margin_px`` inside its image; the message names the cameras.

    Returns
    -------
    R_world_from_board : (3, 3) float64
    t_world_from_board : (3,) float64, metres (the origin corner, z = 0)
    """
    if centre_world is None:
        centre = volume_centre(rig)
    else:
        centre = np.asarray(centre_world, dtype=np.float64).reshape(-1)
        if centre.shape not in ((2,), (3,)) or not np.all(np.isfinite(centre)):
            raise SceneError(f"centre_world must be (x, y) or (x, y, z), got {centre_world!r}")
    centre = np.array([centre[0], centre[1], 0.0])
    R = np.array(R_WORLD_FROM_FLOOR_BOARD)
    t = centre - R @ _board_centre(spec)
    _check_rig_sees(rig, spec, R, t, margin_px, "floor board")
    return R, t


def upright_board_pose(
    rig: Rig,
    spec: BoardSpec,
    centre_world: ArrayLike | None = None,
    margin_px: float = 2.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The board standing vertically, face towards the cameras (the seed's world board).

    The seed defines its world from such a board: x and y along the board
    edges, z from the board towards the cameras. Here the board stands in the
    rig's (z-up) world with its face turned to the mean horizontal direction of
    the cameras: board x horizontal, board y straight down (world -z), board
    z horizontal, away from the cameras. The centre of the squares is at
    ``centre_world`` (default: :func:`volume_centre`), lifted if needed so
    that the sheet's lower edge is not below the floor. The seed's world axes
    are then ``(x_board, -y_board, -z_board)``.

    Raises
    ------
    SceneError
        When a camera does not see the whole sheet face on (e.g. cameras all
        around the board, as in a ring); the message names the cameras.

    Returns
    -------
    R_world_from_board : (3, 3) float64
    t_world_from_board : (3,) float64, metres
    """
    if centre_world is None:
        centre = volume_centre(rig)
    else:
        centre = np.asarray(centre_world, dtype=np.float64).reshape(-1)
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise SceneError(f"centre_world must be (x, y, z), got {centre_world!r}")
    towards = np.mean([cam.center_world - centre for cam in rig], axis=0)
    towards[2] = 0.0
    if np.linalg.norm(towards) < 1e-9:
        raise SceneError(
            "the cameras surround the volume centre evenly, so no single upright "
            "board faces them all"
        )
    towards /= np.linalg.norm(towards)
    z_board = -towards
    y_board = np.array([0.0, 0.0, -1.0])
    x_board = np.cross(y_board, z_board)
    R = np.column_stack([x_board, y_board, z_board])
    v1 = sheet_extent(spec)[3]
    c = _board_centre(spec)
    # Board y points down, so the sheet's lower edge is at v1.
    lowest = centre[2] - (v1 - c[1])
    if lowest < 0:
        centre = centre + np.array([0.0, 0.0, -lowest])
    t = centre - R @ c
    _check_rig_sees(rig, spec, R, t, margin_px, "upright board")
    return R, t


# ---------------------------------------------------------------------- files
def _encode_png(image: NDArray[np.uint8], path: Path) -> bytes:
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
    progress: Callable[[int, int], None] | None = None,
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
        Called as ``progress(done, total)`` after each image.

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
    world_folders = {"world": "world", "upright": "world_upright"}
    total = len(rig) * (2 * int(n_views) + len(world_poses))
    done = 0
    for cam in rig:
        jobs: list[tuple[str, int, str, NDArray[np.float64], NDArray[np.float64]]] = []
        for name in ("chessboard", "charuco"):
            spec = sets[name].spec
            poses = random_board_poses(cam, spec, int(n_views), _child_seed(seed, cam.name, name))
            for k, (R, t) in enumerate(poses):
                jobs.append((name, k, f"intrinsics/{cam.name}/{name}_{k:03d}.png", R, t))
        for name, (R_wb, t_wb) in world_poses.items():
            R, t = board_pose_in_camera(cam, R_wb, t_wb)
            jobs.append((name, 0, f"{world_folders[name]}/{cam.name}.png", R, t))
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
                progress(done, total)
        logger.info("camera %r: %d board images written", cam.name, len(jobs))

    arrays: dict[str, NDArray[Any]] = {"camera_names": np.array(rig.names, dtype=str)}
    for name, rows in sets.items():
        arrays.update(_set_arrays(name, rows))
    for name, (R_wb, t_wb) in world_poses.items():
        arrays[f"{name}_R_world_from_board"] = R_wb
        arrays[f"{name}_t_world_from_board"] = t_wb
        arrays[f"{name}_points_world"] = sets[name].spec.object_points() @ R_wb.T + t_wb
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
