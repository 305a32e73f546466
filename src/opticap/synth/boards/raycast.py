"""Rendering of board views by ray casting through the camera's lens model.

Every pixel is split into ``supersample x supersample`` sub-pixels; their
undistorted normalised coordinates are computed once per camera (Newton
inversion of the lens model on a coarse grid, then a bicubic spline, good to
about 1e-5 px). Per board pose the sub-pixels' rays are intersected with the
board plane (a homography of the normalised coordinates), the texture is
sampled bilinearly from a copy that was area-averaged to about the size of one
sub-pixel's footprint on the board (so that edges move continuously with the
pose instead of snapping to sub-pixels), and the sub-pixels are averaged into
pixels. Sub-pixels whose ray misses the sheet, or every sub-pixel when the
camera sees the back of the board, show the background: a mid-grey gradient. A
mild lighting gradient, optional Gaussian blur and Gaussian sensor noise
(seeded) follow.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.boards import BoardSpec, sheet_extent
from opticap.errors import SceneError
from opticap.model.arrays import B1, F4, F8, U1
from opticap.model.camera import Camera
from opticap.synth.boards.texture import TEXELS_PER_SQUARE, TEXTURE_WHITE, Texture, texture_for
from opticap.synth.boards.view import (
    BoardTruth,
    board_outline,
    board_truth,
    check_pose,
    faces_camera,
    image_r_max,
    project_cam,
)

__all__ = ["BoardRenderSettings", "render_board"]

logger = logging.getLogger(__name__)

#: Texel size over a sub-pixel's largest footprint on the board. At 1 the bilinear
#: texture is a continuous, symmetric one-texel filter (corners match an exact
#: area integral to 0.006 px); below 1 edges start to snap to sub-pixels.
_TEXEL_PER_FOOTPRINT = 1.0


@dataclass(frozen=True, eq=False)
class _RayGrid:
    """Normalised coordinates of every sub-pixel of one camera."""

    xy_norm: F4  # (H * S, W * S, 2), sub-pixel (row, col), x_norm and y_norm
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
    return _RayGrid(xy_norm, S, image_r_max(camera))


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
    grid: _RayGrid, M: F8, texture: Texture, box: tuple[int, int, int, int], front: B1 | None = None
) -> tuple[F4, F4]:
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
        borderValue=TEXTURE_WHITE,
    )
    # A ray hits the sheet when it lands inside the texture (texel centres are
    # at integer coordinates, the sheet's edges half a texel outside them).
    hits = cv2.inRange(maps, (-0.5, -0.5), (w - 0.5, h - 0.5))
    size = (x1 - x0, y1 - y0)
    board = cv2.resize(samples, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    board *= np.float32(1.0 / TEXTURE_WHITE)
    alpha = cv2.resize(hits, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    alpha *= np.float32(1.0 / 255.0)
    return board, alpha


def _pixel_box(outline_px: F8, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """Pixels that the (distorted) outline of the sheet encloses, as ``(x0, y0, x1, y1)``."""
    W, H = size
    x0 = max(int(np.floor(outline_px[:, 0].min())) - 1, 0)
    y0 = max(int(np.floor(outline_px[:, 1].min())) - 1, 0)
    x1 = min(int(np.ceil(outline_px[:, 0].max())) + 2, W)
    y1 = min(int(np.ceil(outline_px[:, 1].max())) + 2, H)
    return x0, y0, max(x0, x1), max(y0, y1)


def _texel_size(camera: Camera, spec: BoardSpec, G: F8, points_cam: F8, supersample: int) -> float:
    """Largest footprint on the board of one sub-pixel step over the visible sheet, metres."""
    xy = project_cam(camera, points_cam)
    ok = np.all(np.isfinite(xy), axis=1) & camera.in_image(xy, 2.0)
    if not np.any(ok):
        return spec.square_m / TEXELS_PER_SQUARE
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
        return spec.square_m / TEXELS_PER_SQUARE
    return float(np.max(sigma[:, 0])) / supersample


def render_board(
    camera: Camera,
    spec: BoardSpec,
    R_cam_from_board: ArrayLike,
    t_cam_from_board: ArrayLike,
    noise_sigma: float = 2.0,
    seed: int = 0,
    settings: BoardRenderSettings | None = None,
) -> tuple[U1, BoardTruth]:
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
    R, t = check_pose(R_cam_from_board, t_cam_from_board)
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
    if faces_camera(R, t):
        outline_cam = board_outline(spec) @ R.T + t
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
        texture = texture_for(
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
            box = _pixel_box(project_cam(camera, outline_cam), camera.size)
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
    board: F4,
    alpha: F4,
    size: tuple[int, int],
    settings: BoardRenderSettings,
    rng: np.random.Generator,
) -> F4:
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
