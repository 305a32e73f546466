"""A camera's frames as a folder of image files, in natural order of their names."""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from opticap.errors import FrameSourceError
from opticap.fileio import natural_key
from opticap.io.frame import Frame, cvt
from opticap.io.source import NothingToClose, TimingEvent, as_rate, check_index, check_range
from opticap.model.arrays import U1

__all__ = ["IMAGE_SUFFIXES", "ImageFolderSource", "decode_image", "read_image"]

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""Image file suffixes an image folder is read from (case does not matter)."""


def decode_image(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> NDArray[Any] | None:
    """An image file as OpenCV decodes it with ``imdecode`` ``flags``; None if OpenCV
    cannot decode it (or it is empty).

    The bytes are read by NumPy, so any path that the system can open works.

    Raises
    ------
    OSError
        If the file cannot be read.
    """
    encoded = np.fromfile(path, dtype=np.uint8)
    return cv2.imdecode(encoded, flags) if encoded.size else None


def read_image(path: Path, *, grey: bool = False) -> U1:
    """An image file as (H, W) grey or (H, W, 3) BGR uint8; alpha is dropped.

    With ``grey``, always (H, W): OpenCV's decoder turns the image grey (and 8-bit).
    """
    try:
        decoded = decode_image(path, cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED)
    except OSError as error:
        raise FrameSourceError(f"cannot read the image: {error}", path) from error
    if decoded is None:
        raise FrameSourceError("cannot decode the image", path)
    if decoded.dtype != np.uint8:
        raise FrameSourceError(
            f"the image is {decoded.dtype}; only 8-bit images are supported", path
        )
    image: U1 = np.asarray(decoded, dtype=np.uint8)
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            image = image[:, :, 0]
        elif channels == 4:
            image = cvt(image, cv2.COLOR_BGRA2BGR)
        elif channels != 3:
            raise FrameSourceError(f"the image has {channels} channels", path)
    return np.ascontiguousarray(image, dtype=np.uint8)


class ImageFolderSource(NothingToClose):
    """One camera's frames as a folder of image files.

    Parameters
    ----------
    folder : str or Path
        A folder of images (``.png .jpg .jpeg .bmp .tif .tiff``, any case),
        taken in natural order of their names (``frame_2`` before ``frame_10``).
        Hidden files (names starting with ``.``) are skipped.
    rate : Fraction, int, float or str
        Frames per second; frame ``k`` is at ``k / rate`` seconds.

    Attributes
    ----------
    path : Path
        The folder.
    files : tuple of Path
        The images, in frame order.
    rate : Fraction
    size : tuple of int
        (width, height) of the first image; every image must have it.
    pixel_format : str
        ``"bgr24"`` or ``"gray"``, of the first image.
    timing_events : list of TimingEvent
        Always empty (images carry no timestamps).

    Raises
    ------
    FrameSourceError
        When the folder is missing, holds no images, the rate is invalid, or
        the first image cannot be read. An image of another size than the first,
        or one that cannot be read, is an error naming it when it is reached.
    """

    def __init__(self, folder: str | Path, rate: Fraction | int | float | str) -> None:
        self.path = Path(folder)
        if not self.path.exists():
            raise FrameSourceError("no such image folder", self.path)
        if not self.path.is_dir():
            raise FrameSourceError("not a folder of images", self.path)
        self.rate: Fraction = as_rate(rate, "rate", self.path)
        self.files: tuple[Path, ...] = tuple(
            sorted(
                (
                    p
                    for p in self.path.iterdir()
                    if p.suffix.lower() in IMAGE_SUFFIXES
                    and not p.name.startswith(".")
                    and p.is_file()
                ),
                key=lambda p: natural_key(p.name),
            )
        )
        if not self.files:
            raise FrameSourceError(
                f"the folder has no images ({' '.join(IMAGE_SUFFIXES)})", self.path
            )
        first = read_image(self.files[0])
        self.size: tuple[int, int] = (int(first.shape[1]), int(first.shape[0]))
        self.pixel_format: str = "gray" if first.ndim == 2 else "bgr24"
        self.timing_events: list[TimingEvent] = []

    def __repr__(self) -> str:
        return (
            f"ImageFolderSource({str(self.path)!r}, rate={self.rate}, "
            f"{len(self.files)} images, size={self.size})"
        )

    @property
    def frame_count(self) -> int:
        """Number of images."""
        return len(self.files)

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Read images ``start`` to ``stop - 1`` (all by default), one at a time.

        Yields
        ------
        Frame
            ``time_s = index / rate``.

        Raises
        ------
        FrameSourceError
            For an image that cannot be read or has another size than the first.
        """
        check_range(start, stop, self.path)
        end = len(self.files) if stop is None else min(int(stop), len(self.files))
        return (self._frame(k) for k in range(int(start), end))

    def read(self, index: int) -> Frame:
        """Read one image by index.

        Raises
        ------
        FrameSourceError
            When ``index`` is not in ``0 .. frame_count - 1``, or for a bad image.
        """
        check_index(index, len(self.files), "images", self.path)
        return self._frame(int(index))

    def _frame(self, index: int) -> Frame:
        file = self.files[index]
        image = read_image(file)
        size = (int(image.shape[1]), int(image.shape[0]))
        if size != self.size:
            raise FrameSourceError(
                f"the image is {size[0]}x{size[1]} but the first image of the folder "
                f"({self.files[0].name}) is {self.size[0]}x{self.size[1]}",
                file,
            )
        return Frame(
            index=index,
            time_s=float(index / self.rate),
            width=size[0],
            height=size[1],
            pixel_format="gray" if image.ndim == 2 else "bgr24",
            chroma_subsampling=(1, 1),
            source_index=index,
            _data=image,
        )
