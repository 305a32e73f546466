"""Reading marker motion from C3D files.

:func:`read_c3d` reads a :class:`~opticap.io.marker_motion.MarkerMotion` from a C3D
file with `ezc3d <https://github.com/pyomeca/ezc3d>`_, after checking the file's
structure itself, so that a bad file gives one :class:`~opticap.errors.DataFileError`
line and never another exception or a crash of the C++ reader.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from opticap.errors import DataFileError, OpticapError
from opticap.io.marker_motion import METRES_PER_UNIT, MarkerMotion, unique_marker_names
from opticap.model.arrays import F8, I8, U1

__all__ = ["read_c3d"]

logger = logging.getLogger(__name__)


_PROCESSOR_INTEL = 84
_PROCESSOR_DEC = 85
_PROCESSOR_MIPS = 86
_PROCESSOR_NAMES = {_PROCESSOR_INTEL: "Intel", _PROCESSOR_DEC: "DEC", _PROCESSOR_MIPS: "MIPS"}
_BLOCK = 512
_PARAMETER_KEY = 0x50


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


def _fourth_words(buf: bytes, header: _Header, n_points: int, n_frames: int) -> I8:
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


def _residuals_and_masks(words: I8, scale: float) -> tuple[F8, U1]:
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


def _invalid_to_nan(points: F8, residuals: F8) -> tuple[F8, F8]:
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
