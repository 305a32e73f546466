"""The room behind the markers in rendered images: walls, floor and clutter on the walls.

Each pixel's ray (world frame, z up) either meets the floor (``z = 0``, within 12 m)
or the wall behind; the wall's grey rises a little with the ray's elevation. The
backgrounds (:attr:`opticap.synth.render.RenderSettings.background`):

``studio``
    colour: grey walls ``0.62 + 0.08 dz`` (``dz`` the ray direction's z, unit
    vector) and a 0.45 floor with faint 0.5 m tiles (+-0.015); IR: a 0.04 room
    with a 0.07 floor.
``dark``
    colour: a dark room, walls ``0.20 + 0.03 dz`` and a 0.15 floor with tiles of
    +-0.006. IR: the studio's (the ring light, not the room light, lights an IR image).
``cluttered``
    colour: the studio with static shelves, posters and the like on the wall
    (:func:`random_clutter`): rectangles and ellipses of muted colours and greys,
    drawn where the wall shows (never on the floor). IR: the studio's.

Grey levels are linear 0..1 before the camera's gain, tint and vignetting.
"""

from __future__ import annotations

import cv2
import numpy as np

from opticap.model.arrays import F4, F8
from opticap.model.camera import Camera

__all__ = [
    "BACKGROUNDS",
    "CLUTTER_COLUMNS",
    "CLUTTER_MAX_CHROMA",
    "clutter_colours_bgr",
    "random_clutter",
    "room_background",
]

#: The backgrounds :func:`room_background` draws.
BACKGROUNDS = ("studio", "dark", "cluttered")

#: Colour mode: ``(wall grey, wall grey per unit of ray z, floor grey, floor tile contrast)``.
_GREYS = {
    "studio": (0.62, 0.08, 0.45, 0.015),
    "dark": (0.20, 0.03, 0.15, 0.006),
    "cluttered": (0.62, 0.08, 0.45, 0.015),
}

#: Largest chroma ``hypot(U, V)`` of a clutter colour in the seed's analog U, V
#: (``U = 0.492 (B - Y)``, ``V = 0.877 (R - Y)``). The colour detector's orange needs
#: ``U < -0.150`` and ``V > 0.150`` at once, a chroma of at least 0.212: clutter stays
#: 0.11 short of it before the camera's gain and tint (at most 1.15 and +-5 %) and noise.
CLUTTER_MAX_CHROMA = 0.10

#: Columns of a clutter table: ``shape`` (0 rectangle, 1 ellipse), centre ``cx, cy`` px,
#: half sizes ``ax, ay`` px, ``angle_deg``, colour ``b, g, r`` (0..1).
CLUTTER_COLUMNS = ("shape", "cx", "cy", "ax", "ay", "angle_deg", "b", "g", "r")


def random_clutter(rng: np.random.Generator, size: tuple[int, int]) -> F8:
    """Seeded wall clutter for an image of ``size = (width, height)`` px.

    18 to 29 shapes with centres anywhere in the image (those over the floor are
    not drawn, shapes straddling the floor line are cut there): wide low rectangles
    (shelves), upright ones (posters, doors), ellipses (clocks, lamp shades), from
    1.5 to 9 % of the width across. Colours: luma 0.22..0.75 and chroma up to
    :data:`CLUTTER_MAX_CHROMA` in any hue, one in three grey.

    Returns
    -------
    (Q, 9) float64
        Rows of :data:`CLUTTER_COLUMNS`.
    """
    w, h = size
    n = int(rng.integers(18, 30))
    shape = (rng.uniform(size=n) < 0.3).astype(np.float64)
    ax = rng.uniform(0.015, 0.09, n) * w
    ay = ax * rng.uniform(0.25, 2.0, n)
    angle = np.where(shape == 1, rng.uniform(0, 180, n), rng.uniform(-4, 4, n))
    luma = rng.uniform(0.22, 0.75, n)
    chroma = rng.uniform(0.0, CLUTTER_MAX_CHROMA, n) * (rng.uniform(size=n) >= 1 / 3)
    hue = rng.uniform(0, 2 * np.pi, n)
    bgr = clutter_colours_bgr(luma, chroma * np.cos(hue), chroma * np.sin(hue))
    cx = rng.uniform(0, w, n)
    cy = rng.uniform(0, h, n)
    return np.column_stack([shape, cx, cy, ax, ay, angle, bgr])


def clutter_colours_bgr(luma: F8, u: F8, v: F8) -> F8:
    """``(N, 3)`` BGR 0..1 of analog luma, U and V (the colour detector's scale).

    ``R = Y + V / 0.877``, ``B = Y + U / 0.492``, ``G`` from ``Y = 0.299 R + 0.587 G +
    0.114 B``; within 0..1 for ``Y`` in 0.22..0.75 and chroma up to 0.10.
    """
    r = luma + v / 0.877
    b = luma + u / 0.492
    g = (luma - 0.299 * r - 0.114 * b) / 0.587
    return np.clip(np.column_stack([b, g, r]), 0.0, 1.0)


def room_background(
    camera: Camera, norm: F8, mode: str, background: str, clutter: F8 | None = None
) -> F4:
    """The room as the camera sees it, before lighting, distractors and noise.

    Parameters
    ----------
    camera : Camera
    norm : (H, W, 2) float64
        Normalised coordinates of each pixel centre (undistorted).
    mode : {"colour", "ir"}
    background : {"studio", "dark", "cluttered"}
    clutter : (Q, 9) float64, optional
        Wall clutter (:func:`random_clutter`), drawn for ``"cluttered"`` in colour mode.

    Returns
    -------
    (H, W, 1) float32 (IR) or (H, W, 3) float32 BGR (colour), 0..1
    """
    w, h = camera.size
    origins, dirs = camera.rays_from_norm(norm.reshape(-1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = -origins[:, 2] / dirs[:, 2]
    hits = np.isfinite(t_floor) & (t_floor > 0) & (t_floor < 12.0)
    floor_xy = origins[:, :2] + t_floor[:, None] * dirs[:, :2]
    if mode == "ir":
        value = np.where(hits, 0.07, 0.04).astype(np.float32)
        return value.reshape(h, w, 1)
    wall_grey, wall_slope, floor_grey, tile = _GREYS[background]
    wall = wall_grey + wall_slope * np.clip(dirs[:, 2], -1, 1)
    # Faint floor tiles, 0.5 m: texture without colour.
    tiles = tile * np.sign(
        np.sin(np.pi * floor_xy[:, 0] / 0.5) * np.sin(np.pi * floor_xy[:, 1] / 0.5)
    )
    floor = floor_grey + np.where(hits, tiles, 0.0)
    grey = np.where(hits, floor, wall).astype(np.float32)
    img = np.repeat(grey.reshape(h, w, 1), 3, axis=2)
    if background == "cluttered" and clutter is not None and len(clutter):
        _draw_clutter(img, (~hits).reshape(h, w).astype(np.float32), clutter)
    return img


def _draw_clutter(img: F4, wall: F4, clutter: F8) -> None:
    """Paint clutter shapes onto ``img`` (H, W, 3) in place, only where ``wall`` (H, W) is 1."""
    for shape, cx, cy, ax, ay, angle, b, g, r in clutter:
        mask = np.zeros(img.shape[:2], np.uint8)
        box = ((float(cx), float(cy)), (2 * float(ax), 2 * float(ay)), float(angle))
        if shape == 1:
            cv2.ellipse(mask, box, 255, -1, cv2.LINE_AA)
        else:
            corners = np.round(cv2.boxPoints(box) * 16).astype(np.int32)
            cv2.fillConvexPoly(mask, corners, 255, cv2.LINE_AA, 4)
        x, y, bw, bh = cv2.boundingRect(mask)
        if bw == 0 or bh == 0:
            continue
        a = mask[y : y + bh, x : x + bw].astype(np.float32) / 255.0
        a = (a * wall[y : y + bh, x : x + bw])[..., None]
        region = img[y : y + bh, x : x + bw]
        region *= 1 - a
        region += np.array([b, g, r], np.float32) * a
