"""The detector interface and the blobs of one frame.

A detector turns one decoded frame of one camera into :class:`FrameBlobs`:
columnar arrays of blob centres (distorted pixels, sub-pixel), areas, the
estimated number of markers in each blob and :class:`opticap.model.blobs.BlobFlag`
flags. Which detector a camera uses is a setting (:class:`DetectorSettings`),
so colour and infrared cameras can share a take. Whole takes are assembled into
a :class:`opticap.model.blobs.Blobs` table by :mod:`opticap.detect.run`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from opticap.io.frames import Frame
from opticap.model.arrays import B1, F4, F8, U1

__all__ = ["Detector", "FrameBlobs"]


@dataclass(frozen=True)
class FrameBlobs:
    """Blobs found in one frame of one camera.

    Attributes
    ----------
    x, y : (N,) float64
        Sub-pixel centres, distorted pixels (centre of the top-left pixel is (0, 0)).
    area : (N,) float32
        Blob area, px^2 (pixels above threshold, after joining split pieces).
    count : (N,) uint8
        Estimated number of markers in the blob (1, or more for merged blobs).
    flags : (N,) uint8
        :class:`opticap.model.blobs.BlobFlag` bits (MERGED, SPLIT_JOINED, AT_BORDER, MASKED).
    """

    x: F8
    y: F8
    area: F4
    count: U1
    flags: U1

    @staticmethod
    def empty() -> FrameBlobs:
        return FrameBlobs(
            np.empty(0),
            np.empty(0),
            np.empty(0, np.float32),
            np.empty(0, np.uint8),
            np.empty(0, np.uint8),
        )

    def __len__(self) -> int:
        return len(self.x)


@runtime_checkable
class Detector(Protocol):
    """Anything that finds marker blobs in a frame."""

    def detect(self, frame: Frame, mask: B1 | None = None) -> FrameBlobs:
        """Blobs of one frame; ``mask`` (H, W) True where detections are ignored (static mask)."""
        ...
