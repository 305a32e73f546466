"""The colour detector: the seed's YUV rule for orange balls, on the decoder's own planes.

The seed classified a pixel as orange when ``-0.436 < U < -0.150`` and
``0.150 < V < 0.436`` in analog YUV (``U = 0.436 (B - Y) / (1 - 0.114)``,
``V = 0.615 (R - Y) / (1 - 0.299)``, R, G, B in 0..1). Decoded video gives
BT.601 Cb/Cr planes instead, limited range (16..240, neutral 128) for video
and full range (0..255) for image files; the thresholds are converted once
into plane values (:func:`uv_to_plane`) and frames are never converted.

The binary image is ``inRange(Cb) & inRange(Cr)`` (and a Y range when one is
set) on the chroma planes at their own resolution: for 4:2:0 video the
detection runs on the half-size chroma planes (four times fewer pixels) and the
centre is computed there and mapped to full-resolution pixels with the chroma
siting (:attr:`ColourSettings.chroma_siting`). The centre's weight is the
chroma vector, background-subtracted (median of the ROI's outer ring),
projected on the blob's own mean chroma direction: linear in the marker's
coverage of each pixel, so edge pixels count by how much of them is marker.
It is linear in the light on the ball too: lit from one side, the centre moves
towards the light. ``centre="coverage"`` grows the binary into the ball's
shaded side (pixels of its colour direction whose chroma over luma is the
ball's) and weighs each pixel by the share of it the ball covers, from its
luma and chroma against the background's and the ball's lit core
(:func:`opticap.detect._component_kernels` ``_coverage``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import cv2
import numpy as np

from opticap.detect.base import FrameBlobs
from opticap.detect.filters import (
    FilterSettings,
    Luma,
    ThresholdDetector,
    check_centre_settings,
    settings_table,
    settings_values,
)
from opticap.io.frames import Frame
from opticap.model.arrays import B1, U1

__all__ = ["ColourDetector", "ColourSettings", "plane_range_of", "uv_to_plane"]


ChromaSiting = Literal["center", "left"]
CentreWeight = Literal["coverage", "chroma"]

#: ``(luma offset, luma span, Cb per unit U, Cr per unit V)`` of BT.601 limited and full range.
_LIMITED = (16.0, 219.0, 112.0 / 0.436, 112.0 / 0.615)
_FULL = (0.0, 255.0, 127.5 / 0.436, 127.5 / 0.615)


def uv_to_plane(value: float, component: Literal["y", "u", "v"], full_range: bool = False) -> float:
    """A value of the seed's analog Y (0..1), U or V scale as a BT.601 plane value.

    Limited range: ``Y = 16 + 219 Y'``, ``Cb = 128 + 112 U / 0.436``,
    ``Cr = 128 + 112 V / 0.615``; full range uses 255 and 127.5 instead.

    >>> round(uv_to_plane(-0.150, "u"), 2), round(uv_to_plane(0.150, "v"), 2)
    (89.47, 155.32)
    """
    offset, span, per_u, per_v = _FULL if full_range else _LIMITED
    if component == "y":
        return offset + span * value
    return 128.0 + (per_u if component == "u" else per_v) * value


def plane_range_of(
    analog: tuple[float, float], component: Literal["y", "u", "v"], full_range: bool = False
) -> tuple[int, int]:
    """Inclusive integer plane bounds for ``lo < value < hi`` in the analog scale (for inRange)."""
    lo = uv_to_plane(analog[0], component, full_range)
    hi = uv_to_plane(analog[1], component, full_range)
    return max(math.floor(lo) + 1, 0), min(math.ceil(hi) - 1, 255)


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be two numbers (low, high), got {value!r}") from None
    if not lo < hi:
        raise ValueError(f"{name} must have low < high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class ColourSettings:
    """Thresholds and centre settings of the colour detector (one camera's).

    Attributes
    ----------
    u_range, v_range : (low, high)
        Open ranges of analog U and V (the seed's scale, -0.436..0.436 and
        -0.615..0.615). Defaults: the seed's orange.
    y_range : (low, high)
        Open range of analog luma, 0..1; the default lets every luma through
        (the lighting sets a narrower one).
    pad_px : int
        ROI growth around a component's box, detection-plane pixels.
    reach_px : int
        Only pixels within this many detection-plane pixels of the blob's own
        weigh in its centre; -1: the whole ROI. Skin beside an orange ball has
        some of its colour without passing the thresholds, and over the whole
        ROI it pulled the centre towards it: 0.74 px on a rendered head marker
        beside the head, 0.26 px RMS over every isolated marker of a rendered
        walk (0.072 px with 1; 0.098 px with 0, which drops the ball's own rim).
        One more with ``interlaced``.
    saturate : float
        Fraction of the blob's peak weight where the weight is clipped; 1 (no
        clipping) measured best: the Lambert shading (0.7..1) biases less than
        clipping does (0.023 px RMS against 0.029 px at 0.7).
    interlaced : bool
        Close one-row gaps vertically before labelling (interlace combs).
    chroma_siting : {"center", "left"}
        Where 4:2:0 chroma samples sit: ``"center"`` between the four luma
        samples (what FFmpeg's swscale produces when opticap writes lossy video),
        ``"left"`` co-sited with the even luma column (MPEG-2 / H.264 cameras).
    centre : {"coverage", "chroma"}
        What weighs a pixel in the centre: the share of it the ball covers,
        from its luma and chroma against the background's and the ball's lit
        core (``"coverage"``), or its chroma above the background's
        (``"chroma"``, the seed's kind of weight). Chroma grows with the light
        on the ball: lit from one side, the ball's centre moved towards the
        light, by a third of its radius on small images; coverage does not
        depend on shading (the binary is grown into the ball's shaded side,
        :meth:`ColourDetector._grown`). Against a black background, or one of
        the marker's colour, coverage falls back to chroma. Not yet the
        default: on the demo's take (a dark body and skin beside the balls,
        blur) its centres are 0.118 px RMS against chroma's 0.089, and the
        grown binary makes blurred markers longer (a fast interlaced marker
        may look like two merged).
    filters : FilterSettings
    """

    kind: ClassVar[str] = "colour"

    u_range: tuple[float, float] = (-0.436, -0.150)
    v_range: tuple[float, float] = (0.150, 0.436)
    y_range: tuple[float, float] = (0.0, 1.0)
    pad_px: int = 2
    reach_px: int = 1
    saturate: float = 1.0
    interlaced: bool = False
    chroma_siting: ChromaSiting = "center"
    centre: CentreWeight = "chroma"
    filters: FilterSettings = field(default_factory=FilterSettings)

    def __post_init__(self) -> None:
        for name in ("u_range", "v_range", "y_range"):
            object.__setattr__(self, name, _pair(getattr(self, name), name))
        check_centre_settings(self.pad_px, self.reach_px, self.saturate)
        if self.chroma_siting not in ("center", "left"):
            raise ValueError(
                f"chroma_siting must be 'center' or 'left', got {self.chroma_siting!r}"
            )
        if self.centre not in ("coverage", "chroma"):
            raise ValueError(f"centre must be 'coverage' or 'chroma', got {self.centre!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain values for a TOML table, with ``kind = "colour"``."""
        return settings_table(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ColourSettings:
        """Settings from :meth:`to_dict`'s layout; unknown keys are an error."""
        values = settings_values(cls, values, "colour")
        return cls(**values)


#: ``centre="coverage"`` grows the thresholded binary into pixels of the thresholds'
#: colour direction within this angle (chroma plane, degrees) ...
GROW_ANGLE_DEG = 25.0
#: ... whose chroma is at least this share of their luma above black ...
GROW_RATIO = 0.45
#: ... and at least this many plane levels (sensor noise in dark pixels).
GROW_MIN_CHROMA = 6.0


def _is_full_range(frame: Frame) -> bool:
    """Whether a frame's YUV planes are full range (image files, JPEG-range video)."""
    fmt = frame.pixel_format
    return fmt in ("bgr24", "gray") or fmt.startswith("yuvj")


class ColourDetector(ThresholdDetector):
    """Finds orange markers by the seed's YUV rule on Y, Cb, Cr planes.

    Parameters
    ----------
    settings : ColourSettings

    Notes
    -----
    A detector keeps one camera's running median of blob areas; use one
    detector per camera and :meth:`reset` between takes.
    """

    settings: ColourSettings

    def __init__(self, settings: ColourSettings | None = None) -> None:
        super().__init__(ColourSettings() if settings is None else settings)
        self._bounds: dict[bool, tuple[tuple[int, int], ...]] = {}
        default = np.array([uv_to_plane(-0.293, "u") - 128, uv_to_plane(0.293, "v") - 128])
        self._direction = default / np.hypot(*default)

    def plane_bounds(self, full_range: bool = False) -> tuple[tuple[int, int], ...]:
        """Inclusive ``(Y, Cb, Cr)`` plane bounds used by ``cv2.inRange``."""
        if full_range not in self._bounds:
            s = self.settings
            self._bounds[full_range] = (
                plane_range_of(s.y_range, "y", full_range),
                plane_range_of(s.u_range, "u", full_range),
                plane_range_of(s.v_range, "v", full_range),
            )
        return self._bounds[full_range]

    def _grown(self, binary: U1, y: U1, u: U1, v: U1, black: float) -> U1:
        """The binary grown into the shaded side of its balls (``centre="coverage"``).

        A ball lit from one side keeps its colour on its dark side, at lower
        brightness: chroma over luma stays the ball's while chroma falls under
        the thresholds. Pixels of the thresholds' colour direction (within
        :data:`GROW_ANGLE_DEG`) whose chroma is at least :data:`GROW_RATIO` of
        their luma above black (grey walls: 0.02; the seed's orange: 0.65; skin
        much less; 0.3 took in the blur's tails, a mix of ball and wall) join
        the components they touch; those that touch none stay out.
        """
        h, w = binary.shape
        sy, sx = y.shape[0] // h, y.shape[1] // w
        luma = y[: h * sy, : w * sx].reshape(h, sy, w, sx).mean(axis=(1, 3), dtype=np.float32)
        luma -= np.float32(black)
        cb = u.astype(np.float32) - 128.0
        cr = v.astype(np.float32) - 128.0
        chroma = np.hypot(cb, cr)
        along = cb * np.float32(self._direction[0]) + cr * np.float32(self._direction[1])
        grow = (along >= np.float32(math.cos(math.radians(GROW_ANGLE_DEG))) * chroma) & (
            chroma >= np.maximum(np.float32(GROW_RATIO) * luma, np.float32(GROW_MIN_CHROMA))
        )
        if not grow.any():
            return binary
        joined = np.where(grow, np.uint8(255), binary)
        n, found = cv2.connectedComponents(joined, connectivity=8)
        labels = np.asarray(found, dtype=np.int64)
        seeded = np.zeros(int(n), bool)
        seeded[labels[binary > 0]] = True
        seeded[0] = False
        return np.where(seeded[labels], np.uint8(255), np.uint8(0))

    def detect(self, frame: Frame, mask: B1 | None = None) -> FrameBlobs:
        """Blobs of one decoded frame (its own YUV planes; no BGR conversion)."""
        y, u, v = frame.yuv(copy=False)  # read only, while the frame lives
        return self.detect_planes(y, u, v, mask, full_range=_is_full_range(frame))

    def detect_planes(
        self, y: U1, u: U1, v: U1, mask: B1 | None = None, *, full_range: bool = False
    ) -> FrameBlobs:
        """Blobs from Y, Cb, Cr planes.

        Parameters
        ----------
        y : (H, W) uint8
            Luma plane.
        u, v : (Hc, Wc) uint8
            Cb and Cr planes, full size (4:4:4) or subsampled (4:2:0, 4:2:2).
        mask : (H, W) bool, optional
            True where detections are ignored.
        full_range : bool
            Planes in full range (0..255, as ``cv2.COLOR_BGR2YCrCb``) rather
            than limited range (16..240).

        Returns
        -------
        FrameBlobs
            Centres in full-resolution distorted pixels.
        """
        for name, plane in (("y", y), ("u", u), ("v", v)):
            if not isinstance(plane, np.ndarray) or plane.ndim != 2 or plane.dtype != np.uint8:
                raise ValueError(
                    f"{name} must be a 2D uint8 plane, got {getattr(plane, 'shape', plane)}"
                )
        if u.shape != v.shape:
            raise ValueError(f"u and v planes differ in shape: {u.shape} and {v.shape}")
        height, width = y.shape
        sx = round(width / u.shape[1])
        sy = round(height / u.shape[0])
        if sx not in (1, 2) or sy not in (1, 2):
            raise ValueError(f"chroma planes {u.shape} do not match a luma plane {y.shape}")
        if mask is not None and mask.shape != y.shape:
            raise ValueError(f"mask must be {y.shape} like the luma plane, got {mask.shape}")
        s = self.settings
        (ylo, yhi), (ulo, uhi), (vlo, vhi) = self.plane_bounds(full_range)
        binary = cv2.inRange(u, ulo, uhi)
        cv2.bitwise_and(binary, cv2.inRange(v, vlo, vhi), dst=binary)
        if s.y_range != (0.0, 1.0):
            y_small = y if (sx, sy) == (1, 1) else np.ascontiguousarray(y[::sy, ::sx])
            cv2.bitwise_and(binary, cv2.inRange(y_small, ylo, yhi), dst=binary)
        black = (_FULL if full_range else _LIMITED)[0]  # the luma plane's black level
        if s.centre == "coverage":
            binary = self._grown(np.asarray(binary, dtype=np.uint8), y, u, v, black)
        if s.interlaced:
            binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, np.ones((3, 1), np.uint8))
        if sx == 1:
            ox = 0.0
        else:
            ox = 0.5 if s.chroma_siting == "center" else 0.0
        oy = 0.5 if sy == 2 else 0.0
        luma = (
            Luma(y, s.chroma_siting == "left" and sx == 2, black)
            if s.centre == "coverage"
            else None
        )
        return self.blobs_of(
            binary,
            (u, v),
            (width, height),
            mask,
            weight=s.centre,
            luma=luma,
            direction=(float(self._direction[0]), float(self._direction[1])),
            scale=(sx, sy),
            offset=(ox, oy),
            pad=s.pad_px,
            saturate=s.saturate,
            # An interlaced comb's outer rows lie one row beyond the closed binary.
            reach=s.reach_px + 1 if s.interlaced and s.reach_px >= 0 else s.reach_px,
        )
