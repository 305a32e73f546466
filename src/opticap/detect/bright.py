"""The bright-blob detector for infrared cameras, and the choice of detector per camera.

Retroreflective markers under infrared light are bright discs on a dark
image. The grey (luma) plane is thresholded at a fixed level, or at an
automatic one (``background + auto_fraction * (255 - background)``, the
background the median of a sparse sample of the frame), its components found
(:func:`opticap.detect.filters.collect_candidates`), and each one's centre is the
centroid of the intensity above the local background (median of the ROI's
outer ring): linear in each pixel's marker coverage, so edge pixels count by
how much of them is marker (a sensor-saturated core stays flat and symmetric).

:data:`DetectorSettings` is either detector's settings; :func:`make_detector`
builds the detector a camera's settings ask for, and
:func:`detector_settings_from_dict` reads them from a TOML table (``kind =
"colour"`` or ``"bright"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import cv2
import numpy as np

from opticap.detect.base import FrameBlobs
from opticap.detect.colour import ColourDetector, ColourSettings
from opticap.detect.filters import (
    FilterSettings,
    ThresholdDetector,
    check_centre_settings,
    settings_table,
    settings_values,
)
from opticap.io.frames import Frame
from opticap.model.arrays import B1, U1

__all__ = [
    "BrightDetector",
    "BrightSettings",
    "DetectorSettings",
    "detector_settings_from_dict",
    "make_detector",
]


@dataclass(frozen=True)
class BrightSettings:
    """Threshold and centre settings of the bright-blob detector (one camera's).

    Attributes
    ----------
    threshold : int or None
        Grey level (0..255) a pixel must exceed; None for the automatic level.
    auto_fraction : float
        Automatic level: ``background + auto_fraction * (255 - background)``.
    pad_px : int
        ROI growth around a component's box, px.
    reach_px : int
        Only pixels within this many pixels of the blob's own weigh in its
        centre; -1: the whole ROI (see :class:`~opticap.detect.colour.ColourSettings`).
    saturate : float
        Fraction of the blob's peak (above background) where the weight is
        clipped; 1 (no clipping) measured best (0.019 px RMS against 0.024 px at 0.85).
    interlaced : bool
        Close one-row gaps vertically before labelling (interlace combs).
    filters : FilterSettings
    """

    kind: ClassVar[str] = "bright"

    threshold: int | None = 128
    auto_fraction: float = 0.4
    pad_px: int = 2
    reach_px: int = -1
    saturate: float = 1.0
    interlaced: bool = False
    filters: FilterSettings = field(default_factory=FilterSettings)

    def __post_init__(self) -> None:
        if self.threshold is not None and not 0 <= self.threshold < 255:
            raise ValueError(f"threshold must be 0..254 or None, got {self.threshold}")
        if not 0 < self.auto_fraction < 1:
            raise ValueError(f"auto_fraction must be in (0, 1), got {self.auto_fraction}")
        check_centre_settings(self.pad_px, self.reach_px, self.saturate)

    def to_dict(self) -> dict[str, Any]:
        """Plain values for a TOML table, with ``kind = "bright"``; no threshold means auto."""
        out = {key: value for key, value in settings_table(self).items() if value is not None}
        if self.threshold is None:
            out["threshold"] = "auto"
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> BrightSettings:
        """Settings from :meth:`to_dict`'s layout; unknown keys are an error."""
        values = settings_values(cls, values, "bright")
        if values.get("threshold") == "auto":
            values["threshold"] = None
        return cls(**values)


class BrightDetector(ThresholdDetector):
    """Finds bright blobs (IR markers) on the grey plane.

    Parameters
    ----------
    settings : BrightSettings

    Notes
    -----
    One detector per camera (it keeps the camera's running area median).
    """

    settings: BrightSettings

    def __init__(self, settings: BrightSettings | None = None) -> None:
        super().__init__(BrightSettings() if settings is None else settings)

    def level(self, grey: U1) -> int:
        """The grey level a pixel must exceed in this frame."""
        s = self.settings
        if s.threshold is not None:
            return s.threshold
        background = float(np.median(grey[::8, ::8]))
        return int(min(background + s.auto_fraction * (255.0 - background), 254))

    def detect(self, frame: Frame, mask: B1 | None = None) -> FrameBlobs:
        """Blobs of one decoded frame (its luma plane)."""
        return self.detect_grey(frame.grey(copy=False), mask)  # read only

    def detect_grey(self, grey: U1, mask: B1 | None = None) -> FrameBlobs:
        """Blobs of a grey image.

        Parameters
        ----------
        grey : (H, W) uint8
        mask : (H, W) bool, optional
            True where detections are ignored.

        Returns
        -------
        FrameBlobs
            Centres in distorted pixels.
        """
        if not isinstance(grey, np.ndarray) or grey.ndim != 2 or grey.dtype != np.uint8:
            raise ValueError(f"grey must be a 2D uint8 image, got {getattr(grey, 'shape', grey)}")
        if mask is not None and mask.shape != grey.shape:
            raise ValueError(f"mask must be {grey.shape} like the image, got {mask.shape}")
        s = self.settings
        _, binary = cv2.threshold(grey, self.level(grey), 255, cv2.THRESH_BINARY)
        if s.interlaced:
            binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, np.ones((3, 1), np.uint8))
        height, width = grey.shape
        return self.blobs_of(
            binary,
            (grey,),
            (width, height),
            mask,
            weight="intensity",
            pad=s.pad_px,
            reach=s.reach_px,
            saturate=s.saturate,
        )


#: One camera's detector settings: colour (the seed's YUV rule) or bright (IR).
DetectorSettings = ColourSettings | BrightSettings


def make_detector(settings: DetectorSettings) -> ColourDetector | BrightDetector:
    """The detector for one camera's settings (a new one per camera: it keeps state)."""
    if isinstance(settings, ColourSettings):
        return ColourDetector(settings)
    if isinstance(settings, BrightSettings):
        return BrightDetector(settings)
    raise TypeError(f"expected ColourSettings or BrightSettings, got {type(settings).__name__}")


def detector_settings_from_dict(values: dict[str, Any]) -> DetectorSettings:
    """Settings from a TOML table: ``kind = "colour"`` (the default) or ``"bright"``."""
    kind = values.get("kind", ColourSettings.kind)
    if kind == ColourSettings.kind:
        return ColourSettings.from_dict(values)
    if kind == BrightSettings.kind:
        return BrightSettings.from_dict(values)
    raise ValueError(f"detector kind must be 'colour' or 'bright', got {kind!r}")
