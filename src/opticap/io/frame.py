"""One decoded frame of one camera, and its conversions (BGR, grey, YUV planes).

A :class:`Frame` holds what a source decoded (a PyAV frame, or an image as an
array) and converts it on request: :meth:`Frame.bgr`, :meth:`Frame.grey` (the
luma plane itself) and :meth:`Frame.yuv` (the decoder's planes, no colour
conversion).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import av
import cv2
import numpy as np
from av.video.reformatter import ColorRange, Interpolation

from opticap.model.arrays import U1

__all__ = ["Frame", "cvt", "subsampling_of"]

# swscale's default YUV -> RGB path is off by up to 3 levels for 4:2:0 input;
# these flags make it round correctly (about 7x slower at 720p).
_ACCURATE_SWSCALE = (
    Interpolation.BILINEAR | Interpolation.ACCURATE_RND | Interpolation.FULL_CHR_H_INT
)

# AVColorSpace values that mean the BT.601 matrix: unspecified, BT470BG, SMPTE170M.
_BT601_COLORSPACES = frozenset({2, 5, 6})

# 8-bit planar YUV formats whose planes yuv() hands out as they are.
_PLANAR_YUV8 = frozenset(
    {
        "yuv420p",
        "yuvj420p",
        "yuv422p",
        "yuvj422p",
        "yuv444p",
        "yuvj444p",
        "yuv440p",
        "yuvj440p",
        "yuv411p",
        "yuv410p",
    }
)


def _plane_array(plane: av.video.plane.VideoPlane, copy: bool = True) -> U1:
    """One 8-bit plane as a ``(height, width)`` array, row padding stripped.

    A copy, or (``copy=False``) a view of the decoder's buffer, which the view
    keeps alive (rows ``line_size`` apart: not C-contiguous where padded).
    """
    rows, line = plane.height, plane.line_size
    data = np.frombuffer(memoryview(plane), dtype=np.uint8, count=rows * line)
    view = data.reshape(rows, line)[:, : plane.width]
    return view.copy() if copy else view


def cvt(image: U1, code: int) -> U1:
    """``cv2.cvtColor`` typed for uint8 images."""
    return np.asarray(cv2.cvtColor(image, code), dtype=np.uint8)


def subsampling_of(fmt: av.VideoFormat) -> tuple[int, int]:
    """(horizontal, vertical) chroma subsampling of a pixel format: (2, 2) for 4:2:0."""
    probe = 1024
    return probe // fmt.chroma_width(probe), probe // fmt.chroma_height(probe)


# -------------------------------------------------------------------------- Frame
@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded frame of one camera.

    Attributes
    ----------
    index : int
        0-based frame number: in the source, or in the take (after the camera's
        offset) when it comes from a :class:`SyncedTake`.
    time_s : float
        Presentation time in seconds, from the container's pts where there is
        one, else ``index / rate``.
    width, height : int
        Pixels.
    pixel_format : str
        The decoder's pixel format (FFmpeg name, e.g. ``"yuv420p"``); for an
        image file ``"bgr24"`` or ``"gray"``.
    chroma_subsampling : tuple of int
        (horizontal, vertical) chroma subsampling of :meth:`yuv`: (2, 2) for
        4:2:0, (2, 1) for 4:2:2, (1, 1) for 4:4:4.
    source_index : int
        0-based frame number in the file or folder, whatever the offsets.
    """

    index: int
    time_s: float
    width: int
    height: int
    pixel_format: str
    chroma_subsampling: tuple[int, int]
    source_index: int
    _data: av.VideoFrame | U1 = field(repr=False)

    def bgr(self) -> U1:
        """The frame as BGR.

        Returns
        -------
        (H, W, 3) uint8
            A new array. 8-bit 4:2:0 BT.601 limited-range video (most H.264,
            untagged included) is converted by OpenCV (``COLOR_YUV2BGR_I420``,
            about 0.6 ms at 1280x720); anything else by FFmpeg's swscale with
            accurate rounding, using the colour space and range the stream is
            tagged with (about 10 ms at 1280x720). :meth:`grey` is cheaper still.
        """
        data = self._data
        if isinstance(data, np.ndarray):
            if data.ndim == 2:
                return cvt(data, cv2.COLOR_GRAY2BGR)
            return data.copy()
        if (
            data.format.name == "yuv420p"
            and data.colorspace in _BT601_COLORSPACES
            and data.color_range != ColorRange.JPEG
            and data.width % 2 == 0
            and data.height % 2 == 0
        ):
            # OpenCV's I420 conversion is BT.601 limited range, unbiased and fast.
            planes = [_plane_array(plane).ravel() for plane in data.planes[:3]]
            i420 = np.concatenate(planes).reshape(data.height * 3 // 2, data.width)
            return cvt(i420, cv2.COLOR_YUV2BGR_I420)
        converted = data.to_ndarray(format="bgr24", interpolation=_ACCURATE_SWSCALE)
        return np.ascontiguousarray(converted, dtype=np.uint8)

    def grey(self, copy: bool = True) -> U1:
        """The luma plane, straight from the decoder without colour conversion.

        Parameters
        ----------
        copy : bool
            False: for 8-bit planar video, a view of the decoded frame's
            buffer instead of a copy (about 0.1 ms saved at 720x480), which
            the view keeps alive; not to be written to. Other sources are
            copied regardless.

        Returns
        -------
        (H, W) uint8
            A new array. For limited-range ("MPEG", most H.264) video the values
            are coded luma, 16 (black) to 235 (white); for ``gray`` and
            full-range video 0 to 255. Formats without a luma plane (RGB video,
            colour images) are converted with ``cv2.cvtColor(..., COLOR_BGR2GRAY)``
            (BT.601 weights); high bit-depth or packed video with swscale.
        """
        data = self._data
        if isinstance(data, np.ndarray):
            if data.ndim == 2:
                return data.copy()
            return cvt(data, cv2.COLOR_BGR2GRAY)
        fmt = data.format
        first = fmt.components[0]
        if not fmt.is_rgb and fmt.is_planar and first.is_luma and first.bits == 8:
            return _plane_array(data.planes[0], copy)
        if fmt.is_rgb:
            return cvt(self.bgr(), cv2.COLOR_BGR2GRAY)
        return _plane_array(data.reformat(format="gray").planes[0])

    def yuv(self, copy: bool = True) -> tuple[U1, U1, U1]:
        """The Y, U (Cb) and V (Cr) planes.

        Parameters
        ----------
        copy : bool
            False: for 8-bit planar YUV video, views of the decoded frame's
            buffers instead of copies (about 0.3 ms saved at 720x480), which
            the views keep alive; not to be written to. Other sources are
            copied regardless.

        Returns
        -------
        y : (H, W) uint8
        u, v : (ceil(H / sy), ceil(W / sx)) uint8
            ``(sx, sy) = chroma_subsampling``: half size for 4:2:0.

        Notes
        -----
        For 8-bit planar YUV video (``yuv420p``, ``yuv444p``, ...) these are
        the decoder's planes as they are, padding stripped. ``gray`` video
        gives its luma with full-size chroma planes of 128. Other formats (RGB,
        NV12, high bit depth) are converted by swscale to 8-bit planar YUV of
        the same subsampling. For image files the planes come from
        ``cv2.cvtColor(bgr, COLOR_BGR2YCrCb)``: BT.601 full range ("JPEG"),
        4:4:4; grey images give chroma planes of 128.
        """
        data = self._data
        if isinstance(data, np.ndarray):
            if data.ndim == 2:
                neutral = np.full_like(data, 128)
                return data.copy(), neutral, neutral.copy()
            ycrcb = cvt(data, cv2.COLOR_BGR2YCrCb)
            return (
                np.ascontiguousarray(ycrcb[:, :, 0]),
                np.ascontiguousarray(ycrcb[:, :, 2]),
                np.ascontiguousarray(ycrcb[:, :, 1]),
            )
        name = data.format.name
        if name == "gray":
            luma = _plane_array(data.planes[0], copy)
            neutral = np.full_like(luma, 128)
            return luma, neutral, neutral.copy()
        if name not in _PLANAR_YUV8:
            target = {(2, 2): "yuv420p", (2, 1): "yuv422p"}.get(self.chroma_subsampling, "yuv444p")
            data = data.reformat(format=target)
        y, u, v = (_plane_array(plane, copy) for plane in data.planes[:3])
        return y, u, v
