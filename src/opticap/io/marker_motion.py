"""Marker motion: the named marker trajectories of one take.

:class:`MarkerMotion` holds named markers, positions in metres, NaN where a marker
was not seen; :func:`unique_marker_names` makes labels into unique, non-empty names.
Read from C3D by :func:`opticap.io.c3d.read_c3d`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8, U1

__all__ = ["METRES_PER_UNIT", "MarkerMotion", "unique_marker_names"]


#: Metres per unit, for the POINT:UNITS values that are accepted.
METRES_PER_UNIT: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}


def _readonly_float64(value: ArrayLike) -> F8:
    array = np.array(value, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class MarkerMotion:
    """Trajectories of named markers, sampled at a constant rate.

    Parameters
    ----------
    names : tuple of str, length M
        Marker names, unique, in the order of the second axis of
        ``points_world``.
    points_world : (F, M, 3) float64, metres, world frame
        Marker positions; NaN where a marker is missing. Stored as a read-only
        copy. For data read from a C3D file the frame is the file's lab frame.
    rate_hz : float
        Sampling rate, > 0.
    first_frame : int, default 0
        Frame number of the first sample in the source's numbering (for C3D
        files the header's first frame, 1-based by C3D convention).
    source_units : str, optional
        Length unit the source stored (``"mm"`` for most C3D files); ``None``
        for synthetic motion.
    residuals_m : (F, M) float64, metres, optional
        Per-sample residual the capture system reported (C3D), NaN where the
        sample is invalid; ``None`` when there is none (synthetic motion,
        resampled motion).
    camera_masks : (F, M) uint8, optional
        C3D camera contribution of each sample: bit ``k`` set when camera
        ``k + 1`` of the capture system measured it (7 cameras at most; 0 for
        a sample its writer filled or modified, and for invalid samples);
        ``None`` when there is none.

    Notes
    -----
    Times are relative to the first sample: ``times_s[i] = i / rate_hz``.
    :meth:`window` restarts them at 0 and advances ``first_frame``.
    """

    names: tuple[str, ...]
    points_world: F8
    rate_hz: float
    first_frame: int = 0
    source_units: str | None = None
    residuals_m: F8 | None = field(default=None)
    camera_masks: U1 | None = field(default=None)

    def __post_init__(self) -> None:
        names = tuple(self.names)
        for name in names:
            if not isinstance(name, str) or not name:
                raise ValueError(f"names: every marker name must be a non-empty str, got {name!r}")
        if len(set(names)) != len(names):
            duplicates = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"names: marker names must be unique, duplicated: {duplicates}")
        points = _readonly_float64(self.points_world)
        if points.ndim != 3 or points.shape[2] != 3:
            raise ValueError(f"points_world: expected shape (F, M, 3), got {points.shape}")
        if points.shape[1] != len(names):
            raise ValueError(
                f"points_world: {points.shape[1]} markers on axis 1 but {len(names)} names"
            )
        if np.isinf(points).any():
            raise ValueError("points_world: infinite coordinates (use NaN for missing)")
        rate = float(self.rate_hz)
        if not math.isfinite(rate) or rate <= 0.0:
            raise ValueError(f"rate_hz: expected a finite rate > 0, got {self.rate_hz!r}")
        if isinstance(self.first_frame, bool) or int(self.first_frame) != self.first_frame:
            raise ValueError(f"first_frame: expected an int, got {self.first_frame!r}")
        residuals = None
        if self.residuals_m is not None:
            residuals = _readonly_float64(self.residuals_m)
            if residuals.shape != points.shape[:2]:
                raise ValueError(
                    f"residuals_m: expected shape {points.shape[:2]}, got {residuals.shape}"
                )
        masks = None
        if self.camera_masks is not None:
            masks = np.array(self.camera_masks, dtype=np.uint8, copy=True)
            if masks.shape != points.shape[:2]:
                raise ValueError(
                    f"camera_masks: expected shape {points.shape[:2]}, got {masks.shape}"
                )
            masks.setflags(write=False)
        object.__setattr__(self, "camera_masks", masks)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "points_world", points)
        object.__setattr__(self, "rate_hz", rate)
        object.__setattr__(self, "first_frame", int(self.first_frame))
        object.__setattr__(self, "residuals_m", residuals)

    @property
    def n_frames(self) -> int:
        """Number of samples F."""
        return int(self.points_world.shape[0])

    @property
    def n_markers(self) -> int:
        """Number of markers M."""
        return len(self.names)

    @property
    def times_s(self) -> F8:
        """(F,) float64, seconds since the first sample."""
        return np.arange(self.n_frames, dtype=np.float64) / self.rate_hz

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, seconds (0 for one sample or none)."""
        return max(self.n_frames - 1, 0) / self.rate_hz

    def index(self, name: str) -> int:
        """Position of marker ``name`` on the marker axis; ``KeyError`` if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no marker {name!r}; markers are {list(self.names)}") from None

    def marker(self, name: str) -> F8:
        """Trajectory of one marker: (F, 3) float64, metres, NaN where missing (read-only)."""
        return self.points_world[:, self.index(name), :]

    def _take(self, indices: Sequence[int]) -> MarkerMotion:
        idx = np.asarray(indices, dtype=np.intp)
        residuals = None if self.residuals_m is None else self.residuals_m[:, idx]
        masks = None if self.camera_masks is None else self.camera_masks[:, idx]
        return MarkerMotion(
            names=tuple(self.names[i] for i in idx),
            points_world=self.points_world[:, idx, :],
            rate_hz=self.rate_hz,
            first_frame=self.first_frame,
            source_units=self.source_units,
            residuals_m=residuals,
            camera_masks=masks,
        )

    def select(self, names: Iterable[str]) -> MarkerMotion:
        """The motion of the markers ``names``, in that order (``KeyError`` for an unknown one)."""
        wanted = list(names)
        if len(set(wanted)) != len(wanted):
            raise ValueError(f"names: selected names must be unique, got {wanted}")
        return self._take([self.index(n) for n in wanted])

    def drop(self, names: Iterable[str]) -> MarkerMotion:
        """The motion without the markers ``names`` (``KeyError`` for an unknown one)."""
        dropped = {self.names[self.index(n)] for n in names}
        return self._take([i for i, n in enumerate(self.names) if n not in dropped])

    def window(self, start_s: float, stop_s: float) -> MarkerMotion:
        """The samples with ``start_s <= times_s < stop_s``.

        The result's times restart at 0 and its ``first_frame`` moves on by the
        number of samples skipped. A window outside the motion is empty
        (``(0, M, 3)``).
        """
        if not (math.isfinite(start_s) and math.isfinite(stop_s)) or stop_s < start_s:
            raise ValueError(f"window: expected finite start_s <= stop_s, got {start_s}, {stop_s}")
        # A small tolerance so that window(k / rate, ...) includes sample k.
        eps = 1e-9 / self.rate_hz
        first = max(math.ceil(start_s * self.rate_hz - eps * self.rate_hz), 0)
        stop = min(math.ceil(stop_s * self.rate_hz - eps * self.rate_hz), self.n_frames)
        stop = max(stop, first)
        residuals = None if self.residuals_m is None else self.residuals_m[first:stop]
        masks = None if self.camera_masks is None else self.camera_masks[first:stop]
        return MarkerMotion(
            names=self.names,
            points_world=self.points_world[first:stop],
            rate_hz=self.rate_hz,
            first_frame=self.first_frame + first,
            source_units=self.source_units,
            residuals_m=residuals,
            camera_masks=masks,
        )

    def __repr__(self) -> str:
        return (
            f"MarkerMotion({self.n_markers} markers, {self.n_frames} frames at {self.rate_hz:g} Hz,"
            f" first_frame={self.first_frame})"
        )


def unique_marker_names(labels: Sequence[str]) -> tuple[str, ...]:
    """Make marker labels into unique, non-empty names.

    Labels are stripped of surrounding whitespace. An empty label at index
    ``i`` becomes ``"*i"``; the second and later occurrences of a label ``X``
    become ``X_2``, ``X_3``, ... (skipping any name already taken).

    Examples
    --------
    >>> unique_marker_names(["RKNE", " RKNE ", "", "LKNE"])
    ('RKNE', 'RKNE_2', '*2', 'LKNE')
    """
    stripped = [str(label).strip() for label in labels]
    base = [label if label else f"*{i}" for i, label in enumerate(stripped)]
    taken: set[str] = set()
    counts: dict[str, int] = {}
    names = []
    for name in base:
        if name in taken:
            k = counts.get(name, 1)
            while True:
                k += 1
                candidate = f"{name}_{k}"
                if candidate not in taken and candidate not in base:
                    break
            counts[name] = k
            name = candidate
        taken.add(name)
        names.append(name)
    return tuple(names)
