"""Board textures: the printed sheet as a texel pyramid, and its reflectance at board points.

The finest texture has :data:`TEXELS_PER_SQUARE` texels per board square (a power
of two, so that halvings keep square edges on texel edges); the renderer
(:mod:`opticap.synth.boards.raycast`) samples a copy area-averaged to about one
sub-pixel's footprint on the board (:func:`texture_for`). Textures are uint16,
paper white at :data:`TEXTURE_WHITE`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.boards import BoardSpec, ChessboardSpec, on_sheet
from opticap.model.arrays import F8, U2

__all__ = ["TEXELS_PER_SQUARE", "TEXTURE_WHITE", "Texture", "board_texture", "texture_for"]

#: Texels per board square of the finest texture (a power of two, so that
#: halvings keep square edges on texel edges).
TEXELS_PER_SQUARE = 256
#: Textures are uint16, paper white at full scale.
TEXTURE_WHITE = 65535


def _chessboard_value(u: F8, v: F8, square_m: float, n_u: int, n_v: int) -> F8:
    """Point samples of a chessboard whose squares start at (0, 0): 0 black, 1 white."""
    iu = np.floor(u / square_m)
    iv = np.floor(v / square_m)
    inside = (iu >= 0) & (iu < n_u) & (iv >= 0) & (iv < n_v)
    black = inside & ((iu + iv) % 2 == 0)
    return np.where(black, 0.0, 1.0)


def board_texture(spec: BoardSpec, uv_board: ArrayLike) -> F8:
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
    value[sheet] = texels / TEXTURE_WHITE
    return value


@dataclass(frozen=True, eq=False)
class Texture:
    """A board texture: ``image[row, col]`` covers board ``(u0 + col * du, v0 + row * dv)`` on."""

    image: U2
    u0: float
    v0: float
    du: float
    dv: float


@functools.lru_cache(maxsize=4)
def _pyramid(spec: BoardSpec) -> tuple[Texture, ...]:
    """The sheet texture at 256 texels per square and its area-averaged halvings."""
    T = TEXELS_PER_SQUARE
    pattern = spec.pattern(T)
    pad = round(spec.margin_squares * T)
    image = np.asarray(np.rint(pattern * TEXTURE_WHITE), dtype=np.uint16)
    image = np.asarray(
        cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=TEXTURE_WHITE),
        dtype=np.uint16,
    )
    u_min, v_min, _, _ = spec.squares_extent()
    texel = spec.square_m / T
    levels = [Texture(image, u_min - pad * texel, v_min - pad * texel, texel, texel)]
    while min(levels[-1].image.shape) >= 32 and levels[-1].du * 2 <= spec.square_m / 4:
        prev = levels[-1]
        h, w = prev.image.shape
        half = np.asarray(
            cv2.resize(prev.image, (w // 2, h // 2), interpolation=cv2.INTER_AREA), dtype=np.uint16
        )
        levels.append(
            Texture(half, prev.u0, prev.v0, prev.du * w / (w // 2), prev.dv * h / (h // 2))
        )
    for level in levels:
        level.image.setflags(write=False)
    return tuple(levels)


def texture_for(spec: BoardSpec, texel_m: float) -> Texture:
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
    return Texture(image, level.u0, level.v0, level.du * w / new_w, level.dv * h / new_h)
