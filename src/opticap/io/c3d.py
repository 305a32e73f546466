"""Marker motion, and reading it from C3D files.

:class:`MarkerMotion` is the marker trajectories of one take: named markers,
positions in metres, NaN where a marker was not seen. :func:`read_c3d` reads
it from a C3D file with `ezc3d <https://github.com/pyomeca/ezc3d>`_, after
checking the file's structure itself, so that a bad file gives one
:class:`~opticap.errors.DataFileError` line and never another exception or a
crash of the C++ reader.

What :func:`read_c3d` does beyond ezc3d:

- **Structure check first.** The 512-byte header and every record of the
  parameter section are walked in pure Python (names, offsets, types,
  dimensions, sizes) before ezc3d sees the file; a file that breaks the
  layout is refused. ezc3d 1.7 segfaults (kills the process) on some
  corrupted parameter sections and on analog channels without ANALOG:SCALE
  or ANALOG:OFFSET (the old Motion Analysis ``MACsample.c3d`` once
  byte-swapped); this check refuses those. No file in ``shared/data`` crashes
  ezc3d as it is on disk.
- **Big-endian (SGI/MIPS) files**, which ezc3d refuses, are byte-swapped into
  an Intel copy in the temporary folder and read from there.
- **Files without a parameter section** (PhaseSpace's sample) are read from
  the header alone: unnamed markers ``*0``, ``*1``, ..., units assumed mm.
- **Truncated files** (fewer frames than the header announces) are refused;
  ezc3d would silently return the frames it found.
- **Units**: POINT:UNITS ``mm``, ``cm``, ``dm`` or ``m`` is converted to
  metres; an absent or empty value is taken as mm (the C3D default), with a
  warning in the log; anything else is refused.
- **Invalid samples** become NaN: a negative residual, an all-zero sample
  (how many writers mark a gap), or a non-finite coordinate.
- **Labels** are stripped of surrounding whitespace; an empty label becomes
  ``*{index}`` (0-based marker index, the C3D habit for unlabelled points), and
  the second, third ... occurrence of a label ``X`` become ``X_2``, ``X_3`` ...
  (skipping any name already taken).
"""

from __future__ import annotations

import logging
import math
import os
import struct
import tempfile
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import DataFileError, OpticapError

__all__ = ["MarkerMotion", "read_c3d", "unique_marker_names"]

logger = logging.getLogger(__name__)

#: Metres per unit, for the POINT:UNITS values that are accepted.
METRES_PER_UNIT: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}

_PROCESSOR_INTEL = 84
_PROCESSOR_DEC = 85
_PROCESSOR_MIPS = 86
_PROCESSOR_NAMES = {_PROCESSOR_INTEL: "Intel", _PROCESSOR_DEC: "DEC", _PROCESSOR_MIPS: "MIPS"}
_BLOCK = 512
_PARAMETER_KEY = 0x50


# --------------------------------------------------------------------------- MarkerMotion


def _readonly_float64(value: ArrayLike) -> NDArray[np.float64]:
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
    points_world: NDArray[np.float64]
    rate_hz: float
    first_frame: int = 0
    source_units: str | None = None
    residuals_m: NDArray[np.float64] | None = field(default=None)
    camera_masks: NDArray[np.uint8] | None = field(default=None)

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
    def times_s(self) -> NDArray[np.float64]:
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

    def marker(self, name: str) -> NDArray[np.float64]:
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


# --------------------------------------------------------------------------- the file's layout


class _BadC3D(Exception):
    """Internal: the file breaks the C3D layout (turned into a DataFileError)."""


@dataclass(frozen=True)
class _Header:
    parameter_block: int
    processor: int
    n_parameter_blocks: int
    n_points: int
    n_analog_per_frame: int
    first_frame: int
    last_frame: int
    scale: float
    data_block: int
    rate_hz: float

    @property
    def n_frames(self) -> int:
        return max(self.last_frame - self.first_frame + 1, 0)


def _ieee_float(raw: bytes, processor: int) -> float:
    if processor == _PROCESSOR_DEC:
        # DEC F-float: the two 16-bit halves swapped and an exponent bias 2 higher.
        value = struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
    else:
        value = struct.unpack(">f" if processor == _PROCESSOR_MIPS else "<f", raw)[0]
    return float(value)


def _parse_header(buf: bytes) -> _Header:
    if len(buf) < _BLOCK:
        raise _BadC3D(f"file is {len(buf)} bytes, shorter than the 512-byte C3D header")
    parameter_block = buf[0]
    if buf[1] != _PARAMETER_KEY:
        raise _BadC3D(f"not a C3D file (header key byte is {buf[1]:#04x}, expected 0x50)")
    if parameter_block < 2:
        raise _BadC3D(f"header points to parameter block {parameter_block} (expected >= 2)")
    start = (parameter_block - 1) * _BLOCK
    if len(buf) < start + 4:
        raise _BadC3D("file ends before the parameter section")
    n_blocks = buf[start + 2]
    processor = buf[start + 3]
    if n_blocks == 0:
        # No parameters: nothing names the processor. Assume Intel, as the writers
        # of such files (PhaseSpace) do.
        processor = _PROCESSOR_INTEL
    if processor not in _PROCESSOR_NAMES:
        raise _BadC3D(f"unknown processor type {processor} (expected 84, 85 or 86)")
    end = ">" if processor == _PROCESSOR_MIPS else "<"
    n_points, n_analog, first, last = struct.unpack(end + "4H", buf[2:10])
    (data_block,) = struct.unpack(end + "H", buf[16:18])
    return _Header(
        parameter_block=parameter_block,
        processor=processor,
        n_parameter_blocks=n_blocks,
        n_points=n_points,
        n_analog_per_frame=n_analog,
        first_frame=first,
        last_frame=last,
        scale=_ieee_float(buf[12:16], processor),
        data_block=data_block,
        rate_hz=_ieee_float(buf[20:24], processor),
    )


@dataclass(frozen=True)
class _Parameter:
    group_id: int
    name: str
    type_code: int
    dims: tuple[int, ...]
    data_offset: int  # absolute byte offset of the data in the file


@dataclass(frozen=True)
class _ParameterSection:
    groups: dict[int, str]  # group name by id
    parameters: list[_Parameter]
    offset_positions: list[int]  # absolute byte offset of every record's int16 "next" offset


def _walk_parameters(buf: bytes, header: _Header) -> _ParameterSection:
    """Walk the parameter section record by record, refusing any layout break.

    Returns the groups, the parameters and where the records' offsets are.
    The section may run past the number of blocks it declares (PhoeniX files
    do); it must end before the data section and the end of the file.
    """
    start = (header.parameter_block - 1) * _BLOCK
    end = ">" if header.processor == _PROCESSOR_MIPS else "<"
    limit = len(buf)
    if header.data_block > header.parameter_block:
        limit = min(limit, (header.data_block - 1) * _BLOCK)
    groups: dict[int, str] = {}
    parameters: list[_Parameter] = []
    offset_positions: list[int] = []
    pos = start + 4
    while True:
        if pos + 2 > limit:
            raise _BadC3D(f"parameter section runs past byte {limit} without an end record")
        n_chars = struct.unpack("b", buf[pos : pos + 1])[0]
        group_id = struct.unpack("b", buf[pos + 1 : pos + 2])[0]
        if n_chars == 0 or group_id == 0:
            break
        name_end = pos + 2 + abs(n_chars)
        raw_name = buf[pos + 2 : name_end]
        if name_end + 2 > limit:
            raise _BadC3D(f"parameter record at byte {pos} runs past the parameter section")
        try:
            name = raw_name.decode("ascii")
        except UnicodeDecodeError:
            raise _BadC3D(f"parameter record at byte {pos} has a non-ASCII name") from None
        if not name.isprintable():
            raise _BadC3D(f"parameter record at byte {pos} has an unprintable name")
        (offset,) = struct.unpack(end + "h", buf[name_end : name_end + 2])
        offset_positions.append(name_end)
        q = name_end + 2
        if group_id < 0:
            if q + 1 > limit:
                raise _BadC3D(f"group {name!r} runs past the parameter section")
            q += 1 + buf[q]
            if -group_id in groups:
                raise _BadC3D(
                    f"group id {-group_id} is used twice ({groups[-group_id]!r}, {name!r})"
                )
            groups[-group_id] = name.upper()
        else:
            if q + 2 > limit:
                raise _BadC3D(f"parameter {name!r} runs past the parameter section")
            type_code = struct.unpack("b", buf[q : q + 1])[0]
            n_dims = buf[q + 1]
            if type_code not in (-1, 1, 2, 4):
                raise _BadC3D(f"parameter {name!r} has an unknown data type {type_code}")
            if n_dims > 7:
                raise _BadC3D(f"parameter {name!r} has {n_dims} dimensions (at most 7)")
            dims = tuple(buf[q + 2 : q + 2 + n_dims])
            q += 2 + n_dims
            data_offset = q
            q += abs(type_code) * math.prod(dims)
            if q + 1 > limit:
                raise _BadC3D(f"parameter {name!r} runs past the parameter section")
            q += 1 + buf[q]
            parameters.append(_Parameter(group_id, name.upper(), type_code, dims, data_offset))
        if q > limit:
            raise _BadC3D(f"record {name!r} runs past the parameter section")
        if offset == 0:
            break
        following = name_end + offset
        if following < q:
            raise _BadC3D(f"record {name!r} overruns the next record (a byte missing or extra?)")
        if following >= limit:
            break
        pos = following
    for parameter in parameters:
        if parameter.group_id not in groups:
            raise _BadC3D(
                f"parameter {parameter.name!r} belongs to no group ({parameter.group_id})"
            )
    section = _ParameterSection(groups, parameters, offset_positions)
    _check_analog(buf, header, section)
    return section


def _check_analog(buf: bytes, header: _Header, section: _ParameterSection) -> None:
    """Refuse analog channels without ANALOG:SCALE or ANALOG:OFFSET (ezc3d 1.7 segfaults)."""
    names = {(section.groups[p.group_id], p.name) for p in section.parameters}
    used = 0
    for parameter in section.parameters:
        if (section.groups[parameter.group_id], parameter.name) == ("ANALOG", "USED"):
            offset = parameter.data_offset
            if math.prod(parameter.dims) < 1:
                continue
            if parameter.type_code == 2:
                end = ">" if header.processor == _PROCESSOR_MIPS else "<"
                (used,) = struct.unpack(end + "h", buf[offset : offset + 2])
            elif parameter.type_code == 4:
                value = _ieee_float(buf[offset : offset + 4], header.processor)
                used = int(value) if math.isfinite(value) else 1
            elif parameter.type_code == 1:
                used = buf[offset]
    if used > 0 or (("ANALOG", "USED") not in names and header.n_analog_per_frame > 0):
        for required in ("SCALE", "OFFSET"):
            if ("ANALOG", required) not in names:
                raise _BadC3D(f"analog channels but no ANALOG:{required} parameter")


def _swap_to_intel(buf: bytes, header: _Header, section: _ParameterSection) -> bytes:
    """A copy of a big-endian (MIPS) C3D file with every number in Intel byte order."""
    out = bytearray(buf)

    def swap(offset: int, size: int, count: int) -> None:
        stop = offset + size * count
        chunk = np.frombuffer(buf, dtype=np.uint8, count=stop - offset, offset=offset)
        out[offset:stop] = chunk.reshape(count, size)[:, ::-1].tobytes()

    # Header (1-based 16-bit words): word 1 is two bytes; words 2-6 int16,
    # 7-8 float, 9-10 int16, 11-12 float, 148-151 int16, 153-188 event times (float).
    swap(2, 2, 5)
    swap(12, 4, 1)
    swap(16, 2, 2)
    swap(20, 4, 1)
    swap(294, 2, 4)
    swap(304, 4, 18)
    out[(header.parameter_block - 1) * _BLOCK + 3] = _PROCESSOR_INTEL
    for position in section.offset_positions:
        swap(position, 2, 1)
    for parameter in section.parameters:
        if parameter.type_code in (2, 4):
            swap(parameter.data_offset, parameter.type_code, math.prod(parameter.dims))
    # The data section: all float32 (scale < 0) or all int16, frame after frame;
    # what follows the last frame (padding) is left alone.
    data_start = (header.data_block - 1) * _BLOCK
    size = 4 if header.scale < 0 else 2
    words = 4 * header.n_points + header.n_analog_per_frame
    count = min(header.n_frames * words, max(len(buf) - data_start, 0) // size)
    if count:
        swap(data_start, size, count)
    return bytes(out)


# --------------------------------------------------------------------------- reading


def _fourth_words(buf: bytes, header: _Header, n_points: int, n_frames: int) -> NDArray[np.int64]:
    """The fourth word (camera mask and residual) of every point sample, as an integer.

    ``buf`` is the file, or its Intel copy for a MIPS file. Float data hold the
    word as a float32 of the integer value (DEC F-float in DEC files); integer
    data as an int16. Raises :class:`_BadC3D` when the data section is short.
    """
    is_float = header.scale < 0
    size = 4 if is_float else 2
    words = 4 * header.n_points + header.n_analog_per_frame
    start = (header.data_block - 1) * _BLOCK
    if words < 4 * n_points or len(buf) < start + n_frames * words * size:
        raise _BadC3D("the data section is shorter than its frames")
    if is_float and header.processor == _PROCESSOR_DEC:
        raw16 = np.frombuffer(buf, dtype="<u2", count=n_frames * words * 2, offset=start)
        halves = raw16.reshape(n_frames, words, 2)[:, 3 : 4 * n_points : 4, ::-1]
        values = np.ascontiguousarray(halves).view("<f4")[..., 0] / 4.0
    else:
        dtype = "<f4" if is_float else "<i2"
        raw = np.frombuffer(buf, dtype=dtype, count=n_frames * words, offset=start)
        values = raw.reshape(n_frames, words)[:, 3 : 4 * n_points : 4]
    values = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(values) & (np.abs(values) < 2**15)
    return np.where(ok, np.rint(np.where(ok, values, -1.0)), -1.0).astype(np.int64)


def _residuals_and_masks(
    words: NDArray[np.int64], scale: float
) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """C3D residuals (point units; NaN where invalid) and camera masks of fourth words.

    The C3D standard: a negative word marks an invalid sample; otherwise the
    high byte holds the mask of the cameras (1 to 7) that measured the point
    and the low byte the residual divided by ``|POINT:SCALE|``.
    """
    invalid = words < 0
    w = np.where(invalid, 0, words)
    residuals = np.where(invalid, np.nan, (w & 0xFF) * abs(scale))
    masks = ((w >> 8) & 0x7F).astype(np.uint8)
    return residuals, masks


def _strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    return [str(v) for v in np.asarray(value, dtype=object).ravel().tolist()]


def _invalid_to_nan(
    points: NDArray[np.float64], residuals: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    invalid = (
        (residuals < 0)
        | ~np.isfinite(points).all(axis=-1)
        | (points == 0).all(axis=-1)
        | ~np.isfinite(residuals)
    )
    points = points.copy()
    residuals = residuals.copy()
    points[invalid] = np.nan
    residuals[invalid] = np.nan
    return points, residuals


def _read_without_parameters(buf: bytes, header: _Header, path: Path) -> MarkerMotion:
    """Read a C3D file that has no parameter section, from its header alone."""
    if header.data_block < 2:
        raise _BadC3D(f"header points to data block {header.data_block}")
    if not (math.isfinite(header.rate_hz) and header.rate_hz > 0):
        raise _BadC3D(f"header frame rate {header.rate_hz} is not a rate")
    n_points = header.n_points
    is_float = header.scale < 0
    size = 4 if is_float else 2
    words = 4 * n_points + header.n_analog_per_frame
    n_frames = header.n_frames
    start = (header.data_block - 1) * _BLOCK
    needed = start + n_frames * words * size
    if len(buf) < needed:
        raise _BadC3D(
            f"truncated: the header announces {n_frames} frames ({needed} bytes),"
            f" the file has {len(buf)} bytes"
        )
    dtype = "<f4" if is_float else "<i2"
    raw = np.frombuffer(buf, dtype=dtype, count=n_frames * words, offset=start)
    frames = raw.reshape(n_frames, words)[:, : 4 * n_points].reshape(n_frames, n_points, 4)
    frames = frames.astype(np.float64)
    scale = 1.0 if is_float else header.scale
    points = frames[..., :3] * scale
    residuals, masks = _residuals_and_masks(_fourth_words(buf, header, n_points, n_frames), 1.0)
    residuals = residuals * abs(header.scale)
    logger.warning("%s: no parameter section; markers unnamed, units assumed mm", path)
    points, residuals = _invalid_to_nan(points, np.nan_to_num(residuals, nan=-1.0))
    return MarkerMotion(
        names=unique_marker_names([""] * n_points),
        points_world=points * METRES_PER_UNIT["mm"],
        rate_hz=header.rate_hz,
        first_frame=header.first_frame,
        source_units="mm",
        residuals_m=residuals * METRES_PER_UNIT["mm"],
        camera_masks=np.where(np.isnan(residuals), 0, masks).astype(np.uint8),
    )


def _ezc3d_read(path: Path) -> Any:
    import ezc3d  # lazy: the C++ extension takes a moment to load

    return ezc3d.c3d(str(path))


def _from_ezc3d(content: Any, header: _Header, path: Path, buf: bytes) -> MarkerMotion:
    parameters = content["parameters"]
    if "POINT" not in parameters:
        raise _BadC3D("no POINT group")
    point = parameters["POINT"]
    points_raw = np.asarray(content["data"]["points"], dtype=np.float64)
    if points_raw.ndim != 3 or points_raw.shape[0] < 3:
        raise _BadC3D(f"unexpected point data of shape {points_raw.shape}")
    n_markers, n_frames = points_raw.shape[1], points_raw.shape[2]
    if n_frames < header.n_frames:
        raise _BadC3D(
            f"truncated: the header announces {header.n_frames} frames, the file holds {n_frames}"
        )
    if n_frames > header.n_frames and header.last_frame < 0xFFFF:
        # The header's 16-bit last frame caps at 65535; below that it is the truth,
        # and ezc3d, following a wrong POINT:FRAMES, may read padding as frames.
        logger.warning(
            "%s: %d frames read, the header announces %d; keeping those",
            path,
            n_frames,
            header.n_frames,
        )
        n_frames = header.n_frames
        points_raw = points_raw[:, :, :n_frames]
    # The residual and camera mask are decoded here, by the standard: ezc3d 1.7
    # swaps the two bytes of float-stored data (pyomeca/ezc3d#386).
    scale = float(np.ravel(point["SCALE"]["value"])[0]) if "SCALE" in point else header.scale
    if not math.isfinite(scale) or scale == 0:
        scale = header.scale
    try:
        words = _fourth_words(buf, header, n_markers, n_frames)
        residuals, masks = _residuals_and_masks(words, scale)
    except _BadC3D:
        logger.warning("%s: residuals and camera masks not decoded (short data section)", path)
        residuals = np.zeros((n_frames, n_markers))
        masks = np.zeros((n_frames, n_markers), dtype=np.uint8)
    rate = float(np.ravel(point["RATE"]["value"])[0]) if "RATE" in point else float("nan")
    if not (math.isfinite(rate) and rate > 0):
        rate = header.rate_hz
    if not (math.isfinite(rate) and rate > 0):
        raise _BadC3D(f"no valid POINT:RATE ({rate})")
    units_values = _strings(point["UNITS"]["value"]) if "UNITS" in point else []
    units = units_values[0].strip() if units_values else ""
    if not units:
        logger.warning("%s: POINT:UNITS is absent or empty; assuming mm", path)
        units = "mm"
    if units.lower() not in METRES_PER_UNIT:
        raise _BadC3D(f"POINT:UNITS {units!r} is not one of {sorted(METRES_PER_UNIT)}")
    metres = METRES_PER_UNIT[units.lower()]
    labels: list[str] = []
    for key in ["LABELS", *(f"LABELS{k}" for k in range(2, 100))]:
        if key not in point:
            break
        labels.extend(_strings(point[key]["value"]))
    labels = (labels + [""] * n_markers)[:n_markers]
    points = np.transpose(points_raw[:3], (2, 1, 0))
    points, residuals = _invalid_to_nan(points, np.nan_to_num(residuals, nan=-1.0))
    return MarkerMotion(
        names=unique_marker_names(labels),
        points_world=points * metres,
        rate_hz=rate,
        first_frame=header.first_frame,
        source_units=units,
        residuals_m=residuals * metres,
        camera_masks=np.where(np.isnan(residuals), 0, masks).astype(np.uint8),
    )


def read_c3d(path: str | os.PathLike[str]) -> MarkerMotion:
    """Read the 3D marker trajectories of a C3D file.

    Parameters
    ----------
    path : str or path-like
        The C3D file (Intel, DEC or SGI/MIPS; integer or float data).

    Returns
    -------
    MarkerMotion
        ``points_world`` (F, M, 3) float64 in metres in the file's lab frame,
        NaN where a sample is invalid (negative residual, all-zero, not
        finite); unique marker names (see :func:`unique_marker_names`);
        ``rate_hz`` from POINT:RATE (the header's rate if absent);
        ``first_frame`` from the header (1-based); ``source_units`` the
        file's POINT:UNITS; ``residuals_m`` (F, M) in metres, NaN where invalid.
        Analog channels, events and force plates are not read.

    Raises
    ------
    DataFileError
        ``"<path>: cannot read C3D: <reason>"`` for a file that is missing,
        unreadable, not C3D, malformed, truncated, or that ezc3d refuses.
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise DataFileError(f"cannot read C3D: {exc.strerror or exc}", path) from exc
    try:
        header = _parse_header(buf)
        if header.n_parameter_blocks == 0:
            return _read_without_parameters(buf, header, path)
        section = _walk_parameters(buf, header)
        if header.processor == _PROCESSOR_MIPS:
            swapped = _swap_to_intel(buf, header, section)
            intel = _parse_header(swapped)
            fd, tmp_name = tempfile.mkstemp(suffix=".c3d", prefix="opticap-intel-")
            try:
                with os.fdopen(fd, "wb") as tmp:
                    tmp.write(swapped)
                content = _ezc3d_read(Path(tmp_name))
            finally:
                os.unlink(tmp_name)
        else:
            swapped, intel = buf, header
            content = _ezc3d_read(path)
        motion = _from_ezc3d(content, intel, path, swapped)
    except OpticapError:
        raise
    except _BadC3D as exc:
        raise DataFileError(f"cannot read C3D: {exc}", path) from None
    except Exception as exc:  # ezc3d raises RuntimeError, ValueError, OSError, IndexError ...
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise DataFileError(f"cannot read C3D: {reason}", path) from exc
    logger.debug("%s: %r", path, motion)
    return motion


# --------------------------------------------------------------------------- writing

#: POINT:SCALE of the files opticap writes: float data, residuals in steps of 0.05 mm
#: (the residual is one byte: 0.05 to 12.75 mm).
C3D_RESIDUAL_STEP_MM = 0.05
_LABELS_PER_PARAMETER = 255  # a C3D parameter dimension is one byte


def _c3d_writer_class() -> Any:
    """py-c3d's Writer with the frame section written from one NumPy array.

    py-c3d writes the header and the parameter section (the part of the format
    with the most rules). Its frame writer loops over frames in Python and leaves
    the coordinates of an invalid sample at their last valid value; this one
    writes prepared float32 blocks of frames (invalid samples as zeros with word
    -1, as the standard asks), a block at a time.
    """
    import c3d  # lazy: only exports need it

    class _Writer(c3d.Writer):
        blocks: Callable[[], Iterator[NDArray[np.float32]]]

        def _write_frames(self, handle: Any) -> None:
            for block in self.blocks():  # a chunk of frames at a time
                handle.write(np.ascontiguousarray(block, dtype="<f4").tobytes())
            self._pad_block(handle)

    return _Writer


#: Frames of the point block :func:`write_c3d` builds at a time.
_BLOCK_FRAMES = 2000


def c3d_camera_masks(cameras_seen: ArrayLike) -> NDArray[np.uint8]:
    """C3D camera masks (F, M) of a (F, M, C) "camera saw this sample" array.

    Bit ``k`` is camera ``k`` of the rig's order; the format has room for the
    first 7 cameras only, so cameras beyond the seventh are not recorded.
    """
    seen = np.asarray(cameras_seen, dtype=bool)
    if seen.ndim != 3:
        raise ValueError(f"cameras_seen: expected shape (F, M, C), got {seen.shape}")
    masks = np.zeros(seen.shape[:2], dtype=np.uint8)
    for k in range(min(seen.shape[2], 7)):
        masks |= seen[:, :, k].astype(np.uint8) << k
    return masks


def write_c3d(
    path: str | os.PathLike[str],
    traj: Any,
    *,
    up: str = "z",
    world_up: ArrayLike = (0.0, 0.0, 1.0),
    camera_masks: ArrayLike | None = None,
) -> Path:
    """Write trajectories as a C3D file (Intel, float, mm), atomically.

    Parameters
    ----------
    path : path-like
        The file to write; replaced only once complete.
    traj : Trajectories
        What to write: every column, named by ``marker_ids``.
    up : {"z", "y", "x"}, default "z"
        The file's up axis: the world is turned so that ``world_up`` points
        along it (:func:`opticap.io.axes.rotation_to_up`); POINT:X_SCREEN and
        POINT:Y_SCREEN tell viewers which way is up.
    world_up : (3,) float
        Up in the trajectories' world (``rig.world.up``).
    camera_masks : (F, M) uint8, optional
        Cameras (bits 0 to 6, the rig's first 7) that measured each sample;
        see :func:`c3d_camera_masks`. Zero when not given.

    Returns
    -------
    Path

    Notes
    -----
    Samples: MISSING is invalid (fourth word -1, coordinates 0). MEASURED by
    two cameras or more stores ``residual_mm`` in steps of
    :data:`C3D_RESIDUAL_STEP_MM` (at least one step, at most 255) and the
    camera mask. Other samples (coasted, filled, one camera's ray) are stored
    as the standard's "modified" points: residual 0 and no cameras. Units mm;
    POINT:RATE the frame rate; the header's first frame is
    ``traj.first_frame + 1`` (C3D frames count from 1). Labels beyond 255
    markers continue in POINT:LABELS2, LABELS3 ...; MANUFACTURER names
    opticap and its version.

    Raises
    ------
    OpticapError
        For trajectories without frames or markers, or an unknown axis.
    DataFileError
        If the file cannot be written.
    """
    from opticap._version import __version__
    from opticap.fileio import write_atomic
    from opticap.io.axes import rotation_to_up
    from opticap.model.trajectories import Status

    path = Path(path)
    f, m = traj.status.shape
    if f == 0 or m == 0:
        raise OpticapError(f"{path}: nothing to write ({f} frames, {m} markers)")
    R = rotation_to_up(world_up, up)
    step = C3D_RESIDUAL_STEP_MM
    given = None if camera_masks is None else np.asarray(camera_masks)
    if given is not None and given.shape != (f, m):
        raise ValueError(f"camera_masks: expected shape {(f, m)}, got {given.shape}")

    def blocks() -> Iterator[NDArray[np.float32]]:
        """The frame section, a chunk of frames at a time (a long take's is never whole)."""
        for a in range(0, f, _BLOCK_FRAMES):
            b = min(a + _BLOCK_FRAMES, f)
            st, res_mm = traj.status[a:b], traj.residual_mm[a:b]
            present = st != Status.MISSING
            xyz_mm = np.where(present[..., None], (traj.positions[a:b] @ R.T) * 1000.0, 0.0)
            measured = (st == Status.MEASURED) & (traj.n_cameras[a:b] >= 2)
            with np.errstate(invalid="ignore"):
                res_byte = np.clip(np.rint(res_mm / step), 1, 255)
            res_byte = np.where(measured & np.isfinite(res_mm), res_byte, 0).astype(np.int64)
            if given is None:
                masks = np.zeros((b - a, m), dtype=np.int64)
            else:
                masks = np.where(measured, given[a:b].astype(np.int64) & 0x7F, 0)
            block = np.empty((b - a, m, 4), dtype=np.float32)
            block[:, :, :3] = xyz_mm
            block[:, :, 3] = np.where(present, (masks << 8) | res_byte, -1)
            yield block

    writer = _c3d_writer_class()(point_rate=float(traj.frame_rate), point_scale=-step)
    writer.blocks = blocks
    ids = list(traj.marker_ids)
    width = max(len(i) for i in ids)
    descriptions = ["marker" if lab else "unlabelled track" for lab in traj.labelled.tolist()]
    for k in range(0, m, _LABELS_PER_PARAMETER):
        suffix = "" if k == 0 else str(k // _LABELS_PER_PARAMETER + 1)
        chunk = ids[k : k + _LABELS_PER_PARAMETER]
        writer.point_group.add_str(
            "LABELS" + suffix,
            "Point labels.",
            "".join(i.ljust(width) for i in chunk),
            width,
            len(chunk),
        )
        text = descriptions[k : k + _LABELS_PER_PARAMETER]
        dwidth = max(len(t) for t in text)
        writer.point_group.add_str(
            "DESCRIPTIONS" + suffix,
            "Point descriptions.",
            "".join(t.ljust(dwidth) for t in text),
            dwidth,
            len(text),
        )
    writer.point_group.add_str("UNITS", "Units of the point data.", "mm", 2)
    screen_y = {"z": "+Z", "y": "+Y", "x": "+X"}[up]
    screen_x = "+Y" if up == "x" else "+X"
    writer.set_screen_axis(X=screen_x, Y=screen_y)
    maker = writer.add_group(
        writer.numeric_key_next, "MANUFACTURER", "Software that wrote the file"
    )
    maker.add_str("COMPANY", "Company", "opticap", 7)
    maker.add_str("SOFTWARE", "Software", "opticap", 7)
    maker.add_str("VERSION_LABEL", "Software version", __version__, len(__version__))
    points0 = np.zeros((m, 5), dtype=np.float32)
    writer._frames = [(points0, np.zeros((0, 0), dtype=np.float32))] * f
    writer.set_start_frame(int(traj.first_frame) + 1)

    def _write(handle: Any) -> None:
        with warnings.catch_warnings():
            # py-c3d warns that a file without analog channels has none.
            warnings.filterwarnings("ignore", "No analog data found", UserWarning)
            writer.write(handle)

    return write_atomic(path, _write)
