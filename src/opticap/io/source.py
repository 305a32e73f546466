"""What every frame source shares: the interface, frame rates, timing events, index checks."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Literal, Protocol, Self, runtime_checkable

import numpy as np

from opticap.errors import FrameSourceError
from opticap.io.frame import Frame

__all__ = ["FrameSource", "NothingToClose", "TimingEvent", "as_rate", "check_index", "check_range"]


def as_rate(
    value: Fraction | int | float | str, name: str = "rate", path: str | Path | None = None
) -> Fraction:
    """A frame rate as an exact fraction of frames per second.

    Parameters
    ----------
    value : Fraction, int, float or str
        ``25``, ``29.97``, ``Fraction(30000, 1001)`` or ``"30000/1001"``.
        A float is taken at its shortest decimal form (``29.97`` is ``2997/100``).
    name : str
        The argument's name, for the error message.
    path : str or Path, optional
        The file the rate belongs to, for the error message.

    Returns
    -------
    Fraction
        Frames per second, > 0.

    Raises
    ------
    FrameSourceError
        When the value is not a finite number > 0.

    Examples
    --------
    >>> as_rate("30000/1001"), as_rate(29.97), as_rate(120)
    (Fraction(30000, 1001), Fraction(2997, 100), Fraction(120, 1))
    """
    try:
        if isinstance(value, bool):
            raise TypeError
        if isinstance(value, float | np.floating):
            if not math.isfinite(value):
                raise ValueError
            rate = Fraction(repr(float(value)))
        elif isinstance(value, int | np.integer):
            rate = Fraction(int(value))
        else:
            rate = Fraction(value)
    except (TypeError, ValueError, ZeroDivisionError):
        raise FrameSourceError(
            f"{name} must be a number of frames per second, got {value!r}", path
        ) from None
    if rate <= 0:
        raise FrameSourceError(f"{name} must be > 0 frames per second, got {value!r}", path)
    return rate


@dataclass(frozen=True)
class TimingEvent:
    """A dropped or duplicated frame found from a video's presentation times.

    Attributes
    ----------
    kind : {"dropped", "duplicate"}
        ``"dropped"``: the step from the previous frame is more than 1.5 frame
        durations; ``"duplicate"``: the presentation time did not increase.
    index : int
        Source frame index of the frame after the gap, or of the duplicate.
    time_s : float
        Its presentation time, seconds.
    previous_time_s : float
        The presentation time of the frame before it, seconds.
    missing : int
        Frames missing in the gap (``round(step * rate) - 1``, at least 1); 0 for
        a duplicate.
    """

    kind: Literal["dropped", "duplicate"]
    index: int
    time_s: float
    previous_time_s: float
    missing: int


@runtime_checkable
class FrameSource(Protocol):
    """What every frame source offers (:class:`VideoSource`, :class:`ImageFolderSource`)."""

    @property
    def path(self) -> Path:
        """The video file or image folder."""
        ...

    @property
    def rate(self) -> Fraction:
        """Frames per second."""
        ...

    @property
    def frame_count(self) -> int:
        """Number of frames."""
        ...

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        ...

    @property
    def timing_events(self) -> list[TimingEvent]:
        """Dropped and duplicated frames seen in the latest iteration."""
        ...

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Frames ``start`` to ``stop - 1``, one at a time."""
        ...

    def read(self, index: int) -> Frame:
        """One frame by index."""
        ...

    def __iter__(self) -> Iterator[Frame]: ...


def check_range(start: int, stop: int | None, path: Path) -> None:
    if isinstance(start, bool) or not isinstance(start, int | np.integer) or start < 0:
        raise FrameSourceError(f"start must be a frame index >= 0, got {start!r}", path)
    if stop is not None and (
        isinstance(stop, bool) or not isinstance(stop, int | np.integer) or stop < start
    ):
        raise FrameSourceError(f"stop must be a frame index >= start ({start}), got {stop!r}", path)


def check_index(index: int, count: int, unit: str, path: Path) -> None:
    """An error unless ``index`` is an integer in ``0 .. count - 1`` (``count`` frames, say)."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer):
        raise FrameSourceError(f"frame index must be an integer, got {index!r}", path)
    if not 0 <= index < count:
        raise FrameSourceError(f"frame {index} is out of range ({count} {unit})", path)


class NothingToClose:
    """``close()`` and the context-manager methods of a source that holds nothing open."""

    def close(self) -> None:
        """Nothing to release (each read opens and closes its file); for symmetry."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
