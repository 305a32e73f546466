"""Rendering of camera images of spherical markers, with body occluders, noise and blur.

Markers are ray cast through each camera's real lens model: every pixel of a
marker's bounding box is split into ``supersample x supersample`` sub-pixels,
each sub-pixel's ray (normalised coordinates from the undistortion of the pixel
centre plus the local inverse Jacobian of the distortion) is intersected with
the marker sphere, with every other marker and with the body's capsules whose
screen boxes overlap; the sub-pixel belongs to the marker when the marker's
surface is the nearest hit. So markers hide each other and disappear behind the
body in depth order, and the truth of which marker is visible comes from the
same depth test.

Two looks:

``colour``
    the seed's orange balls, Lambert-shaded (a headlight, or a light from one
    side: :attr:`RenderSettings.light_dir`), on a grey room with a floor (or a
    dark or cluttered room: :attr:`RenderSettings.background`,
    :mod:`opticap.synth.room`); the body is dark clothing with skin-coloured head
    and hands (distractors of similar colour); static orange-ish room objects.
``ir``
    retroreflective markers under infrared light: uniformly bright discs on a
    dark background, a few static reflections; the body is invisible but
    still hides markers.

Per-camera lighting differences (gain, tint, vignetting), sensor noise, motion
blur (several time samples over the exposure; the truth is the position at
mid-exposure) and interlacing (even rows from one field time, odd rows from the
next) are settings.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from opticap.model.arrays import B1, F4, F8, I8, U1
from opticap.model.camera import Camera
from opticap.synth.centroid import outline_norm, sphere_image_centroid
from opticap.synth.room import BACKGROUNDS, CLUTTER_COLUMNS, random_clutter, room_background

__all__ = [
    "CameraRenderer",
    "CameraStyle",
    "FrameTruth",
    "RenderSettings",
    "camera_style",
    "capsule_hit_depth",
    "sphere_hit_depth",
]

RenderMode = Literal["colour", "ir"]

#: Linear RGB-ish colours in 0..1, BGR order (OpenCV's).
ORANGE_BGR = (0.12, 0.47, 0.96)
SKIN_BGR = (0.55, 0.67, 0.87)
CLOTH_BGR = (0.16, 0.14, 0.13)
ROOM_ORANGE_BGR = (0.20, 0.45, 0.80)


@dataclass(frozen=True)
class RenderSettings:
    """How images are rendered.

    Attributes
    ----------
    mode : {"colour", "ir"}
    marker_diameter_m : float
        Marker diameter (the seed's orange balls: 40 mm; IR markers 10-25 mm).
    supersample : int
        Sub-pixels per pixel side for anti-aliasing and coverage.
    exposure_s : float
        Shutter time; 0 renders a sharp instant. With motion blur the truth is
        the marker position at mid-exposure.
    blur_samples : int
        Time samples over the exposure when ``exposure_s > 0``.
    interlaced : bool
        Even rows from the first field, odd rows from the second, half a frame later.
    noise_sigma : float
        Standard deviation of the sensor noise, grey levels (0..255).
    occluders : bool
        Whether the body hides markers (and is drawn).
    distractors : int
        Colour mode: static orange-ish room objects per camera. IR mode: static reflections.
    skin : bool
        Colour mode: draw head and hands in skin colour.
    light_dir : (x, y, z) float or None
        Colour mode: the direction towards the light, world frame (z up; any
        length but zero, normalised here): marker shading is then
        ``ambient + (1 - ambient) max(0, n . light)`` with ``n`` the ball's outward
        normal (world frame), so a ball's brightness centre moves towards the
        light. None: a headlight at the camera, ``0.7 + 0.3 n . v`` (``v`` towards
        the camera), symmetric about the ball's centre. IR mode ignores it:
        retroreflective markers send the camera's own ring light back to it.
    ambient : float
        The unlit side's share of the full brightness with ``light_dir``, 0..1.
    background : {"studio", "dark", "cluttered"}
        The room behind the markers (:mod:`opticap.synth.room`): grey studio
        walls and floor, a dark room, or the studio with seeded muted-colour
        shelves and posters on the wall (from :func:`camera_style`'s seed; never
        the markers' orange). IR mode draws the studio's for all three.
    """

    mode: RenderMode = "colour"
    marker_diameter_m: float = 0.04
    supersample: int = 4
    exposure_s: float = 0.0
    blur_samples: int = 5
    interlaced: bool = False
    noise_sigma: float = 2.0
    occluders: bool = True
    distractors: int = 3
    skin: bool = True
    light_dir: tuple[float, float, float] | None = None
    ambient: float = 0.35
    background: str = "studio"

    def __post_init__(self) -> None:
        if self.mode not in ("colour", "ir"):
            raise ValueError(f"mode must be 'colour' or 'ir', got {self.mode!r}")
        if not 1 <= self.supersample <= 16:
            raise ValueError(f"supersample must be 1..16, got {self.supersample}")
        if self.marker_diameter_m <= 0:
            raise ValueError("marker_diameter_m must be positive")
        if self.exposure_s < 0 or self.blur_samples < 1 or self.noise_sigma < 0:
            raise ValueError("exposure_s, noise_sigma must be >= 0 and blur_samples >= 1")
        if self.light_dir is not None:
            object.__setattr__(self, "light_dir", _light_direction(self.light_dir))
        if not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"ambient must be between 0 and 1, got {self.ambient!r}")
        if self.background not in BACKGROUNDS:
            raise ValueError(f"background must be one of {BACKGROUNDS}, got {self.background!r}")

    @property
    def light_unit(self) -> F8 | None:
        """(3,) unit vector towards the light, world frame; None for the headlight."""
        if self.light_dir is None:
            return None
        light = np.array(self.light_dir, dtype=np.float64)
        light /= np.max(np.abs(light))  # no underflow in the norm of a tiny vector
        return np.asarray(light / np.linalg.norm(light))


def _light_direction(value: object) -> tuple[float, float, float]:
    """``light_dir`` as three floats; ValueError unless three finite numbers, not all zero."""
    try:
        if isinstance(value, str):
            raise TypeError
        x, y, z = (float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ValueError(
            f"light_dir must be three numbers (x, y, z) or None, got {value!r}"
        ) from None
    if not all(np.isfinite((x, y, z))):
        raise ValueError(f"light_dir must be finite, got {value!r}")
    if x == y == z == 0.0:
        raise ValueError("light_dir must not be zero (it is a direction towards the light)")
    return x, y, z


@dataclass(frozen=True)
class CameraStyle:
    """Per-camera look: lighting and static distractors (image space).

    Attributes
    ----------
    gain : float
        Overall brightness factor.
    tint_bgr : (3,) float
        Per-channel factor (white balance differences).
    vignetting : float
        Relative darkening at the image corners.
    patches : (P, 6) float
        Static ellipses ``(cx, cy, ax, ay, angle_deg, intensity)`` px: room objects
        (colour) or reflections (IR).
    clutter : (Q, 9) float
        Shapes on the wall for the ``"cluttered"`` background (colour mode), rows of
        :data:`opticap.synth.room.CLUTTER_COLUMNS`; :func:`camera_style` fills it,
        the default has none (a cluttered room then shows bare studio walls).
    """

    gain: float = 1.0
    tint_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vignetting: float = 0.15
    patches: F8 = field(default_factory=lambda: np.empty((0, 6)))
    clutter: F8 = field(default_factory=lambda: np.empty((0, len(CLUTTER_COLUMNS))))


def camera_style(camera: Camera, settings: RenderSettings, seed: int) -> CameraStyle:
    """A random but seeded per-camera style.

    The wall clutter of a ``"cluttered"`` background comes from a stream of its own,
    ``default_rng((seed, 1))``: the same for any number of distractors, and the
    other values the same as for the other backgrounds.
    """
    rng = np.random.default_rng(seed)
    w, h = camera.size
    n = settings.distractors
    if settings.mode == "ir":
        radius = rng.uniform(1.5, 3.5, n)
        patches = np.column_stack(
            [
                rng.uniform(0.05 * w, 0.95 * w, n),
                rng.uniform(0.05 * h, 0.95 * h, n),
                radius,
                radius * rng.uniform(0.7, 1.0, n),
                rng.uniform(0, 180, n),
                rng.uniform(0.75, 1.0, n),
            ]
        )
    else:
        # Room objects: larger than a marker, near the image border (furniture, a poster).
        side = rng.integers(0, 4, n)
        cx = np.where(side % 2 == 0, rng.uniform(0.05, 0.2, n), rng.uniform(0.8, 0.95, n)) * w
        cy = np.where(side < 2, rng.uniform(0.1, 0.3, n), rng.uniform(0.7, 0.9, n)) * h
        ax = rng.uniform(0.02, 0.05, n) * w
        patches = np.column_stack(
            [cx, cy, ax, ax * rng.uniform(0.4, 1.0, n), rng.uniform(0, 180, n), np.ones(n)]
        )
    clutter = np.empty((0, len(CLUTTER_COLUMNS)))
    if settings.mode == "colour" and settings.background == "cluttered":
        clutter = random_clutter(np.random.default_rng((seed, 1)), camera.size)
    return CameraStyle(
        gain=float(rng.uniform(0.85, 1.15)),
        tint_bgr=tuple(float(v) for v in rng.uniform(0.95, 1.05, 3)),  # type: ignore[arg-type]
        vignetting=float(rng.uniform(0.05, 0.25)),
        patches=patches,
        clutter=clutter,
    )


@dataclass(frozen=True)
class FrameTruth:
    """What one camera saw of the markers in one frame (at the truth time).

    Attributes
    ----------
    xy_px : (M, 2) float64
        Analytic centroid of each marker's image (distorted px), NaN when the
        sphere is not in front of the camera or its position is unknown.
    area_px : (M,) float64
        Analytic image area of each marker, px^2.
    visible_fraction : (M,) float64
        Share of the marker's image area that is drawn: inside the image and
        not hidden by another marker or the body (0 to 1).
    """

    xy_px: F8
    area_px: F8
    visible_fraction: F8


# ---------------------------------------------------------------------------- ray casting
def sphere_hit_depth(d: F8, centres: F8, radius: float | F8) -> F8:
    """Depth (camera z) of the first hit of rays with spheres; inf on a miss.

    Parameters
    ----------
    d : (N, 3) float64
        Ray directions ``(x_norm, y_norm, 1)`` from the camera centre, camera frame.
    centres : (N, 3) float64
        Sphere centre for each ray, camera frame, metres.
    radius : float or (N,) float64
    """
    sx, sy = d[:, 0] / d[:, 2], d[:, 1] / d[:, 2]
    a = sx * sx + sy * sy + 1.0
    cc = np.einsum("ij,ij->i", centres, centres) - np.asarray(radius) ** 2
    return _sphere_depth_xy(sx, sy, a, centres, cc)


def _sphere_depth_xy(sx: F8, sy: F8, a: F8, centres: F8, cc: F8) -> F8:
    """:func:`sphere_hit_depth` for rays ``(sx, sy, 1)``.

    ``a = |d|^2`` per ray and ``cc = |c|^2 - r^2`` per sphere are precomputed.
    """
    b = sx * centres[:, 0] + sy * centres[:, 1] + centres[:, 2]
    disc = b * b - a * cc
    with np.errstate(invalid="ignore"):
        t = (b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def capsule_hit_depth(d: F8, pa: F8, pb: F8, radius: F8) -> F8:
    """Depth (camera z) of the first hit of rays with capsules; inf on a miss.

    Rays start at the camera centre with direction ``d`` ``(N, 3)`` (z = 1);
    capsule ``n`` runs from ``pa[n]`` to ``pb[n]`` with radius ``radius[n]``,
    camera frame, metres. (The closed-form ray-capsule intersection: the
    cylinder's side, then the nearer end cap.)
    """
    norm = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
    rx, ry, rz = d[:, 0] / norm, d[:, 1] / norm, d[:, 2] / norm
    ax, ay, az = pa[:, 0], pa[:, 1], pa[:, 2]
    bax, bay, baz = pb[:, 0] - ax, pb[:, 1] - ay, pb[:, 2] - az
    # oa = origin - pa = -pa
    baba = bax * bax + bay * bay + baz * baz
    bard = bax * rx + bay * ry + baz * rz
    baoa = -(bax * ax + bay * ay + baz * az)
    rdoa = -(rx * ax + ry * ay + rz * az)
    oaoa = ax * ax + ay * ay + az * az
    r2 = radius * radius
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r2 * baba
    h = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(h)) / a
        y = baoa + t_side * bard
        side = (h >= 0) & (y > 0) & (y < baba) & (t_side > 0)
        # End caps: the sphere at the nearer end along the axis (oc = origin - end).
        first = y <= 0
        ex = np.where(first, ax, pb[:, 0])
        ey = np.where(first, ay, pb[:, 1])
        ez = np.where(first, az, pb[:, 2])
        bc = -(rx * ex + ry * ey + rz * ez)
        cc = ex * ex + ey * ey + ez * ez - r2
        hc = bc * bc - cc
        t_cap = -bc - np.sqrt(hc)
        cap = ~side & (h >= 0) & (hc > 0) & (t_cap > 0)
    t = np.where(side, t_side, np.where(cap, t_cap, np.inf))
    # t is along the unit ray; depth is its z component.
    return np.asarray(t * rz)


def _capsule_may_hide(centres: F8, radius: float, pa: F8, pb: F8, rc: F8) -> B1:
    """Whether capsules ``(pa, pb, rc)`` can hide any part of spheres at ``centres`` (camera frame).

    Conservative: False only when no ray through the sphere can meet the
    capsule before the sphere. Uses the closest approach of the segment to the
    sphere's centre ray and the widest the cone of rays through the sphere gets.
    """
    dist = np.linalg.norm(centres, axis=1)
    u = centres / dist[:, None]
    # Closest points between the ray t*u (t >= 0) and the segment pa + s (pb - pa).
    e = pb - pa
    ee = np.einsum("ij,ij->i", e, e)
    ue = np.einsum("ij,ij->i", u, e)
    up = np.einsum("ij,ij->i", u, pa)
    ep = np.einsum("ij,ij->i", e, pa)
    denom = ee - ue * ue
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(denom > 1e-12, (ue * up - ep) / denom, 0.0)
    s = np.clip(s, 0.0, 1.0)
    for _ in range(2):
        q = pa + s[:, None] * e
        t = np.maximum(np.einsum("ij,ij->i", u, q), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.clip(
                np.where(ee > 0, (np.einsum("ij,ij->i", e, t[:, None] * u - pa)) / ee, 0), 0, 1
            )
    q = pa + s[:, None] * e
    t = np.maximum(np.einsum("ij,ij->i", u, q), 0.0)
    gap = np.linalg.norm(q - t[:, None] * u, axis=1)
    # Cone half-width at distance t (sin a = r / dist), generously rounded up.
    spread = t * radius / np.sqrt(np.maximum(dist**2 - radius**2, 1e-12)) * 1.05 + 1e-4
    near_enough = gap <= rc + spread
    in_front = np.minimum(pa[:, 2], pb[:, 2]) - rc < centres[:, 2] + radius
    return np.asarray(near_enough & in_front)


def _ranges(starts: I8, counts: I8) -> I8:
    """Concatenation of ``arange(s, s + c)`` for each pair, vectorised."""
    total = int(counts.sum())
    if total == 0:
        return np.empty(0, dtype=np.int64)
    offsets = np.repeat(np.cumsum(counts) - counts, counts)
    return np.asarray(np.arange(total) - offsets + np.repeat(starts, counts))


@functools.cache
def _subpixel_offsets(per_side: int) -> F8:
    """(per_side^2, 2) sub-pixel centres relative to the pixel centre, pixels."""
    off = (np.arange(per_side) + 0.5) / per_side - 0.5
    ox, oy = np.meshgrid(off, off)
    grid = np.column_stack([ox.ravel(), oy.ravel()])
    grid.setflags(write=False)
    return grid


@functools.lru_cache(maxsize=8)
def _pixel_grid(camera: Camera) -> tuple[F8, F8]:
    """Normalised coordinates of every pixel centre and the inverse pixel Jacobian.

    Returns ``(H, W, 2)`` normalised coordinates and ``(H, W, 2, 2)``
    d(normalised) / d(pixel), cached per camera (read-only).
    """
    w, h = camera.size
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    norm = camera.undistort(np.column_stack([gx.ravel(), gy.ravel()]))
    # Pixels the lens model cannot invert (far corners of strong fisheyes) show background.
    valid = np.all(np.isfinite(norm), axis=1)
    norm[~valid] = 1e6
    J = camera.distortion_jacobian(norm)
    a, b = J[:, 0, 0] * camera.K[0, 0], J[:, 0, 1] * camera.K[0, 0]
    c, d = J[:, 1, 0] * camera.K[1, 1], J[:, 1, 1] * camera.K[1, 1]
    det = a * d - b * c
    det[~valid | (det == 0)] = np.inf
    jinv = np.stack([d / det, -b / det, -c / det, a / det], axis=1).reshape(h, w, 2, 2)
    norm = norm.reshape(h, w, 2)
    norm.setflags(write=False)
    jinv.setflags(write=False)
    return norm, jinv


#: Markers' indices, their image boxes' pixel bounds ``x0, y0, x1, y1`` and centres (camera).
_Boxes = tuple[I8, I8, I8, I8, I8, F8]


# ---------------------------------------------------------------------------- renderer
class CameraRenderer:
    """Renders one camera's frames.

    Parameters
    ----------
    camera : Camera
    settings : RenderSettings
    style : CameraStyle
    seed : int
        Seeds the sensor noise.
    """

    def __init__(
        self, camera: Camera, settings: RenderSettings, style: CameraStyle, seed: int = 0
    ) -> None:
        self.camera = camera
        self.settings = settings
        self.style = style
        self.radius = 0.5 * settings.marker_diameter_m
        self._rng = np.random.default_rng(seed)
        self._norm, self._jinv = _pixel_grid(camera)
        w, h = camera.size
        self._offsets = _subpixel_offsets(settings.supersample)
        light = settings.light_unit
        #: The unit vector towards the light, camera frame; None for the headlight.
        self._light_cam = None if light is None else camera.R_cam_from_world @ light
        self._background = self._make_background()
        self._vignette = self._make_vignette()
        bank = 4
        self._noise = (
            self._rng.standard_normal((bank, h, w, self.channels)).astype(np.float32)
            * settings.noise_sigma
        )

    @property
    def channels(self) -> int:
        return 1 if self.settings.mode == "ir" else 3

    # ---------------------------------------------------------------- static layers
    def _make_background(self) -> F4:
        w, h = self.camera.size
        s = self.settings
        img = room_background(self.camera, self._norm, s.mode, s.background, self.style.clutter)
        # Static distractors: orange-ish room objects (colour) or reflections (IR).
        for cx, cy, ax, ay, ang, value in self.style.patches:
            mask = np.zeros((h, w), np.uint8)
            box = ((float(cx), float(cy)), (2 * float(ax), 2 * float(ay)), float(ang))
            cv2.ellipse(mask, box, 255, -1, cv2.LINE_AA)
            a = (mask.astype(np.float32) / 255.0)[..., None]
            colour = (
                np.float32(value)
                if self.settings.mode == "ir"
                else np.array(ROOM_ORANGE_BGR, np.float32)
            )
            img = img * (1 - a) + colour * a
        return np.ascontiguousarray(img, dtype=np.float32)

    def _make_vignette(self) -> F4:
        w, h = self.camera.size
        gx, gy = np.meshgrid(np.linspace(-1, 1, w), np.linspace(-1, 1, h))
        r2 = (gx**2 + gy**2) / 2.0
        v = 1.0 - self.style.vignetting * r2
        gain = self.style.gain * np.array(self.style.tint_bgr[: self.channels])
        return (v[..., None] * gain * 255.0).astype(np.float32)

    # ---------------------------------------------------------------- body
    def _draw_body(self, img: F4, capsules_world: F8, radii: F8, skin: B1) -> None:
        """Paint capsules (dark cloth, or skin) onto the image, in place."""
        cam = self.camera
        h, w = img.shape[:2]
        fx = cam.K[0, 0]
        masks = {False: np.zeros((h, w), np.uint8), True: np.zeros((h, w), np.uint8)}
        steps = np.linspace(0.0, 1.0, 7)
        for (pa, pb), r, is_skin in zip(capsules_world, radii, skin, strict=True):
            if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))) or not r > 0:
                continue
            axis = pa[None, :] + steps[:, None] * (pb - pa)[None, :]
            z = cam.world_to_cam(axis)[:, 2]
            if np.any(z <= r + 0.05):
                continue
            xy = cam.project(axis)
            rad = fx * r / z
            mask = masks[bool(is_skin) and self.settings.skin]
            for k in range(len(steps)):
                cv2.circle(
                    mask,
                    (int(round(xy[k, 0] * 16)), int(round(xy[k, 1] * 16))),
                    int(round(rad[k] * 16)),
                    255,
                    -1,
                    cv2.LINE_AA,
                    4,
                )
            for k in range(len(steps) - 1):
                dvec = xy[k + 1] - xy[k]
                length = float(np.hypot(*dvec))
                if length < 1e-6:
                    continue
                n = np.array([-dvec[1], dvec[0]]) / length
                quad = np.array(
                    [
                        xy[k] + n * rad[k],
                        xy[k + 1] + n * rad[k + 1],
                        xy[k + 1] - n * rad[k + 1],
                        xy[k] - n * rad[k],
                    ]
                )
                cv2.fillConvexPoly(mask, np.round(quad * 16).astype(np.int32), 255, cv2.LINE_AA, 4)
        colours = {False: CLOTH_BGR, True: SKIN_BGR}
        for key, mask in masks.items():
            x, y, bw, bh = cv2.boundingRect(mask)
            if bw == 0 or bh == 0:
                continue
            a = (mask[y : y + bh, x : x + bw].astype(np.float32) / 255.0)[..., None]
            if self.settings.mode == "ir":
                colour = np.array([0.03], np.float32)
            else:
                colour = np.array(colours[key], np.float32)
            region = img[y : y + bh, x : x + bw]
            region *= 1 - a
            region += colour * a

    # ---------------------------------------------------------------- markers
    def _marker_layer(
        self, markers_world: F8, capsules_world: F8, radii: F8, offsets: F8 | None = None
    ) -> tuple[I8, F8, F8, F8]:
        """Coverage and shaded intensity of all markers at one instant.

        Pixels of a marker's box are classified by their centre ray's angle to
        the marker: wholly outside its silhouette (skipped), wholly inside
        (coverage 1, one shading ray) or on the edge (supersampled). Markers
        that another marker or a capsule may hide are supersampled everywhere,
        with every sub-pixel ray depth-tested against those occluders.

        Returns
        -------
        flat : (P,) int64 flat pixel indices touched (may repeat)
        cover : (P,) float64 coverage of those pixels (0..1)
        bright : (P,) float64 premultiplied brightness (0..1)
        drawn_area : (M,) float64 drawn area per marker, px^2
        """
        r = self.radius
        drawn = np.zeros(len(markers_world), np.float64)
        empty = (np.empty(0, np.int64), np.empty(0), np.empty(0), drawn)
        boxes = self._marker_boxes(markers_world)
        if boxes is None:
            return empty
        idx, x0, y0, x1, y1, c = boxes
        dist2 = np.sum(c * c, axis=1)
        cc = dist2 - r * r

        # Occluder candidates: other markers whose boxes overlap and may be in front,
        # and body capsules that may come between the marker and the camera.
        overlap = (
            (x0[:, None] <= x1[None, :])
            & (x0[None, :] <= x1[:, None])
            & (y0[:, None] <= y1[None, :])
            & (y0[None, :] <= y1[:, None])
            & (c[None, :, 2] < c[:, None, 2] + 2 * r)
        )
        np.fill_diagonal(overlap, False)
        pi, pj = np.nonzero(overlap)
        ci, ck, ends_cam, rad = self._capsule_pairs(x0, y0, x1, y1, c, capsules_world, radii)
        full = np.zeros(idx.size, bool)
        full[pi] = True
        full[ci] = True

        # Pixels of every marker's box, concatenated, classified by their centre ray.
        bw, bh = x1 - x0 + 1, y1 - y0 + 1
        npx = bw * bh
        owner = np.repeat(np.arange(idx.size), npx)
        local = np.arange(int(npx.sum())) - np.repeat(np.cumsum(npx) - npx, npx)
        px = x0[owner] + local % bw[owner]
        py = y0[owner] + local // bw[owner]
        base = self._norm[py, px]
        jinv = self._jinv[py, px]
        bx, by = base[:, 0], base[:, 1]
        co = c[owner]
        dd = bx * bx + by * by + 1.0
        with np.errstate(invalid="ignore"):
            cos_t = (bx * co[:, 0] + by * co[:, 1] + co[:, 2]) / np.sqrt(dd * dist2[owner])
        theta = np.arccos(np.clip(cos_t, -1.0, 1.0))
        alpha = np.arcsin(r / np.sqrt(dist2))[owner]
        # A pixel spans at most this angle from its centre (the norm step bounds the angle).
        half = 0.75 * np.sum(np.abs(jinv), axis=(1, 2)) + 1e-9
        out = ~(theta <= alpha + half)
        interior = (theta < alpha - half) & ~full[owner]
        edge = np.flatnonzero(~out & ~interior)
        core = np.flatnonzero(interior)

        # Interior pixels: covered wholly, one shading ray each.
        if self.settings.mode == "ir":
            core_value = np.ones(core.size)
        else:
            core_value = self._shade(bx[core], by[core], dd[core], co[core], cc[owner[core]], r)

        # Edge pixels (and every pixel of markers that may be hidden): sub-pixel rays.
        ox, oy = (self._offsets if offsets is None else offsets).T
        j = jinv[edge]
        sx = (bx[edge, None] + j[:, 0, 0:1] * ox + j[:, 0, 1:2] * oy).ravel()
        sy = (by[edge, None] + j[:, 1, 0:1] * ox + j[:, 1, 1:2] * oy).ravel()
        cover, bright = self._edge_coverage(
            sx, sy, owner[edge], len(ox), c, cc, (pi, pj), (ci, ck, ends_cam, rad)
        )
        flat_all = py * self.camera.size[0] + px
        flat = np.concatenate([flat_all[core], flat_all[edge]])
        cover = np.concatenate([np.ones(core.size), cover])
        bright = np.concatenate([core_value, bright])
        pixel_owner = np.concatenate([owner[core], owner[edge]])
        drawn[idx] = np.bincount(pixel_owner, weights=cover, minlength=idx.size)
        touched = cover > 0
        return flat[touched], cover[touched], bright[touched], drawn

    def _marker_boxes(self, markers_world: F8) -> _Boxes | None:
        """Markers in front of the camera whose image box meets the image, with their boxes.

        Returns the markers' indices, the boxes' clipped pixel bounds ``x0, y0, x1, y1``
        (inclusive) and the markers' centres in the camera frame ``(n, 3)``; None for none.
        """
        cam = self.camera
        w, h = cam.size
        r = self.radius
        centres = cam.world_to_cam(markers_world)
        ok = np.all(np.isfinite(centres), axis=1) & (centres[:, 2] > r + 1e-3)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return None
        outline = cam.distort(outline_norm(centres[idx], r * 1.02, 24).reshape(-1, 2))
        outline = outline.reshape(idx.size, 24, 2)
        with np.errstate(invalid="ignore"):
            lo = np.floor(np.min(outline, axis=1) - 1.0)
            hi = np.ceil(np.max(outline, axis=1) + 1.0)
            inside = (
                np.all(np.isfinite(outline), axis=(1, 2))
                & (hi[:, 0] >= 0)
                & (lo[:, 0] <= w - 1)
                & (hi[:, 1] >= 0)
                & (lo[:, 1] <= h - 1)
            )
        idx, lo, hi = idx[inside], lo[inside], hi[inside]
        if idx.size == 0:
            return None
        x0 = np.clip(lo[:, 0], 0, w - 1).astype(np.int64)
        y0 = np.clip(lo[:, 1], 0, h - 1).astype(np.int64)
        x1 = np.clip(hi[:, 0], 0, w - 1).astype(np.int64)
        y1 = np.clip(hi[:, 1], 0, h - 1).astype(np.int64)
        return idx, x0, y0, x1, y1, centres[idx]

    def _edge_coverage(
        self,
        sx: F8,
        sy: F8,
        pixel_owner: I8,
        ss2: int,
        c: F8,
        cc: F8,
        marker_pairs: tuple[I8, I8],
        capsule_pairs: tuple[I8, I8, F8, F8],
    ) -> tuple[F8, F8]:
        """Coverage and brightness of edge pixels from their ``ss2`` sub-pixel rays each.

        ``(sx, sy, 1)`` are the rays, ``ss2`` consecutive ones per pixel of marker
        ``pixel_owner``; a ray counts where it hits its own marker (centres ``c``,
        ``cc = |c|^2 - r^2``) before any of the markers and capsules paired with it.
        """
        pi, pj = marker_pairs
        ci, ck, ends_cam, rad = capsule_pairs
        n_pixels = len(pixel_owner)
        sub_owner = np.repeat(pixel_owner, ss2)
        a = sx * sx + sy * sy + 1.0
        b = sx * c[sub_owner, 0] + sy * c[sub_owner, 1] + c[sub_owner, 2]
        disc = b * b - a * cc[sub_owner]
        keep = np.flatnonzero(disc >= 0)
        sx, sy, a, b, disc = sx[keep], sy[keep], a[keep], b[keep], disc[keep]
        sub_owner = sub_owner[keep]
        sub_pixel = keep // ss2
        t_own = (b - np.sqrt(disc)) / a
        nearest = t_own.copy()
        # Hit sub-pixels are grouped by marker: where each marker's run starts.
        counts = np.bincount(sub_owner, minlength=len(c))
        starts = np.cumsum(counts) - counts
        if pi.size:
            rows = _ranges(starts[pi], counts[pi])
            other = np.repeat(pj, counts[pi])
            t_other = _sphere_depth_xy(sx[rows], sy[rows], a[rows], c[other], cc[other])
            np.minimum.at(nearest, rows, t_other)
        if ci.size:
            rows = _ranges(starts[ci], counts[ci])
            cap = np.repeat(ck, counts[ci])
            d = np.column_stack([sx[rows], sy[rows], np.ones(len(rows))])
            t_cap = capsule_hit_depth(d, ends_cam[cap, 0], ends_cam[cap, 1], rad[cap])
            np.minimum.at(nearest, rows, t_cap)
        visible = t_own <= nearest
        if self.settings.mode == "ir":
            value = visible.astype(np.float64)
        else:
            value = self._shade(sx, sy, a, c[sub_owner], cc[sub_owner], self.radius) * visible
        cover = np.bincount(sub_pixel, weights=visible, minlength=n_pixels) / ss2
        bright = np.bincount(sub_pixel, weights=value, minlength=n_pixels) / ss2
        return cover, bright

    def _shade(self, sx: F8, sy: F8, a: F8, centres: F8, cc: F8, r: float) -> F8:
        """Lambert shading of rays ``(sx, sy, 1)`` hitting spheres (camera frame).

        The headlight's ``0.7 + 0.3 n.v`` (``v`` towards the camera), or with a
        light direction ``ambient + (1 - ambient) max(0, n.l)``; ``n`` is the
        sphere's outward normal at the hit, ``l`` the light direction in the
        camera frame (``n_world . l_world = n_cam . (R_cam_from_world l_world)``).
        """
        b = sx * centres[:, 0] + sy * centres[:, 1] + centres[:, 2]
        t = (b - np.sqrt(np.maximum(b * b - a * cc, 0.0))) / a
        nx = (t * sx - centres[:, 0]) / r
        ny = (t * sy - centres[:, 1]) / r
        nz = (t - centres[:, 2]) / r
        if self._light_cam is None:
            cos = np.clip(-(nx * sx + ny * sy + nz) / np.sqrt(a), 0.0, 1.0)
            return np.asarray(0.7 + 0.3 * cos)
        lx, ly, lz = self._light_cam
        lit = np.maximum(nx * lx + ny * ly + nz * lz, 0.0)
        ambient = self.settings.ambient
        return np.asarray(ambient + (1.0 - ambient) * lit)

    def _capsule_pairs(
        self, x0: I8, y0: I8, x1: I8, y1: I8, centres: F8, capsules_world: F8, radii: F8
    ) -> tuple[I8, I8, F8, F8]:
        """(marker, capsule) pairs where the capsule may hide part of the marker.

        Returns marker indices, capsule indices, the capsules' end points in the
        camera frame ``(K, 2, 3)`` and their radii ``(K,)``.
        """
        none = np.empty(0, np.int64)
        if not self.settings.occluders or len(capsules_world) == 0:
            return none, none, np.empty((0, 2, 3)), np.empty(0)
        cam = self.camera
        with np.errstate(invalid="ignore"):
            valid = np.all(np.isfinite(capsules_world), axis=(1, 2)) & (radii > 0)
        caps = capsules_world[valid]
        rad = radii[valid]
        if len(caps) == 0:
            return none, none, np.empty((0, 2, 3)), np.empty(0)
        ends_cam = cam.world_to_cam(caps.reshape(-1, 3)).reshape(-1, 2, 3)
        zmin = ends_cam[:, :, 2].min(axis=1) - rad
        # Screen boxes of capsules; a capsule reaching behind the camera covers everything.
        proj = cam.project(caps.reshape(-1, 3)).reshape(-1, 2, 2)
        pad = cam.K[0, 0] * rad / np.maximum(zmin, 1e-3) * 1.5 + 2
        with np.errstate(invalid="ignore"):
            cx0 = np.min(proj[:, :, 0], axis=1) - pad
            cx1 = np.max(proj[:, :, 0], axis=1) + pad
            cy0 = np.min(proj[:, :, 1], axis=1) - pad
            cy1 = np.max(proj[:, :, 1], axis=1) + pad
        everywhere = (zmin <= 0.05) | ~np.all(np.isfinite(proj), axis=(1, 2))
        cx0[everywhere], cy0[everywhere] = -np.inf, -np.inf
        cx1[everywhere], cy1[everywhere] = np.inf, np.inf
        overlap = (
            (x0[:, None] <= cx1[None, :])
            & (cx0[None, :] <= x1[:, None])
            & (y0[:, None] <= cy1[None, :])
            & (cy0[None, :] <= y1[:, None])
        )
        pi, pk = np.nonzero(overlap)
        if pi.size:
            # Exact cull: the capsule must come within reach of the marker's cone of
            # rays, nearer than the marker.
            keep = _capsule_may_hide(
                centres[pi], self.radius, ends_cam[pk, 0], ends_cam[pk, 1], rad[pk]
            )
            pi, pk = pi[keep], pk[keep]
        return pi, pk, ends_cam, rad

    # ---------------------------------------------------------------- frames
    def render(
        self,
        markers_world: F8,
        capsules_world: F8 | None = None,
        capsule_radii: F8 | None = None,
        capsule_skin: B1 | None = None,
        truth_world: F8 | None = None,
    ) -> tuple[U1, FrameTruth]:
        """Render one frame.

        Parameters
        ----------
        markers_world : (S, M, 3) float64
            Marker centres at S time samples (the exposure's samples; for an
            interlaced frame the first half are field one's, the second half
            field two's), metres, NaN for unknown markers (not drawn).
        capsules_world : (S, K, 2, 3) float64, optional
            Body capsule end points at the same samples.
        capsule_radii : (K,) or (S, K) float64
            Radii, fixed or per time sample; NaN or 0 capsules are skipped.
        capsule_skin : (K,) bool
            Which capsules are skin (head, hands) rather than cloth.
        truth_world : (M, 3) float64, optional
            Marker centres at the truth time (mid-exposure); default the
            middle sample.

        Returns
        -------
        image : (H, W, 3) uint8 BGR (colour) or (H, W) uint8 (IR)
        truth : FrameTruth
        """
        markers_world = np.asarray(markers_world, dtype=np.float64)
        if markers_world.ndim == 2:
            markers_world = markers_world[None]
        s, m = markers_world.shape[:2]
        if capsules_world is None or capsule_radii is None:
            capsules_world = np.empty((s, 0, 2, 3))
            capsule_radii = np.empty(0)
        radii = np.asarray(capsule_radii, dtype=np.float64)
        if radii.ndim == 1:
            radii = np.broadcast_to(radii, (s, len(radii)))
        if capsule_skin is None:
            capsule_skin = np.zeros(radii.shape[1], bool)
        cam = self.camera
        w, h = cam.size
        fields = 2 if self.settings.interlaced else 1
        per_field = s // fields
        out = np.empty((h, w, self.channels), np.float32)
        drawn_total = np.zeros(m)
        for f in range(fields):
            samples = range(f * per_field, (f + 1) * per_field)
            img = self._background.copy()
            mid = samples[len(samples) // 2]
            if self.settings.occluders and capsules_world.shape[1]:
                self._draw_body(img, capsules_world[mid], radii[mid], capsule_skin)
            alpha = np.zeros(h * w)
            shade = np.zeros(h * w)
            # Time samples anti-alias too: with n of them, n times fewer sub-pixels each
            # keep the same number of samples per pixel (at least 2 x 2).
            per_side = self.settings.supersample
            if len(samples) > 1:
                per_side = max(2, int(np.ceil(per_side / np.sqrt(len(samples)))))
            offsets = _subpixel_offsets(per_side)
            for k in samples:
                flat, cover, bright, drawn = self._marker_layer(
                    markers_world[k], capsules_world[k], radii[k], offsets
                )
                np.add.at(alpha, flat, cover)
                np.add.at(shade, flat, bright)
                drawn_total += drawn
            touched = np.flatnonzero(alpha)
            a = (alpha[touched] / len(samples)).astype(np.float32)[:, None]
            sh = (shade[touched] / len(samples)).astype(np.float32)[:, None]
            colour = (
                np.ones(1, np.float32)
                if self.settings.mode == "ir"
                else np.array(ORANGE_BGR, np.float32)
            )
            pixels = img.reshape(h * w, -1)
            pixels[touched] = pixels[touched] * (1 - a) + sh * colour
            if fields == 1:
                out = img
            else:
                out[f::2] = img[f::2]
        drawn_total /= s
        img = out
        img *= self._vignette
        img += self._noise[int(self._rng.integers(len(self._noise)))]
        np.clip(img, 0.0, 255.0, out=img)
        image = np.rint(img).astype(np.uint8)
        if self.channels == 1:
            image = image[..., 0]
        if truth_world is None:
            truth_world = markers_world[s // 2]
        xy, area = sphere_image_centroid(cam, truth_world, self.settings.marker_diameter_m, 256)
        with np.errstate(invalid="ignore", divide="ignore"):
            fraction = np.where(area > 0, np.clip(drawn_total / area, 0.0, 1.0), 0.0)
        fraction = np.nan_to_num(fraction, nan=0.0)
        return image, FrameTruth(xy_px=xy, area_px=area, visible_fraction=fraction)
