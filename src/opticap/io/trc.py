"""TRC files: marker trajectories as Motion Analysis wrote them and OpenSim reads them.

The layout, as in the real exports in ``shared/data/trc`` (Motion Analysis
Cortex, Kaydara FiLMBOX) and as OpenSim's ``TRCFileAdapter`` reads it: tab
separated; five header lines, an empty line, then one line per frame::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  ...
    120.00  120.00  480  41  mm  120.00  1  480
    Frame#  Time  LFHD  <tab>  <tab>  RFHD ...
    <tab>  <tab>  X1  Y1  Z1  X2  Y2  Z2 ...
    <empty line>
    1  0.000000  123.45678  ...

A missing sample is three empty fields. :func:`write_trc` writes mm with five
decimals (10 nm) and y up by default, OpenSim's convention;
:func:`read_trc` reads the files of other writers too (CRLF line ends, a
trailing tab, short rows, ``NaN`` fields, units mm, cm or m).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.errors import DataFileError, OpticapError
from opticap.io.c3d import METRES_PER_UNIT, MarkerMotion, unique_marker_names

__all__ = ["read_trc", "write_trc"]

logger = logging.getLogger(__name__)

_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)


def write_trc(
    path: str | os.PathLike[str],
    traj: Any,
    *,
    up: str = "y",
    world_up: ArrayLike = (0.0, 0.0, 1.0),
    units: str = "mm",
) -> Path:
    """Write trajectories as a TRC file, atomically.

    Parameters
    ----------
    path : path-like
    traj : Trajectories
        Every column is written, named by ``marker_ids``.
    up : {"y", "z", "x"}, default "y"
        The file's up axis (OpenSim's models are y up); see
        :func:`opticap.io.axes.rotation_to_up`.
    world_up : (3,) float
        Up in the trajectories' world (``rig.world.up``).
    units : {"mm", "m"}, default "mm"

    Notes
    -----
    ``Frame#`` counts from ``traj.first_frame + 1`` (TRC frames count from 1);
    ``Time`` is the take time, ``frame / frame_rate``. MISSING samples are
    empty fields; every other status is written as a position (TRC has no
    status: the CSV and C3D exports keep it).

    Raises
    ------
    OpticapError
        For trajectories without frames or markers, a marker id with a tab or
        a line break, or an unknown unit or axis.
    """
    from opticap.fileio import TEXT_CHUNK_FRAMES, write_text_chunks
    from opticap.io.axes import rotation_to_up

    path = Path(path)
    f, m = traj.status.shape
    if f == 0 or m == 0:
        raise OpticapError(f"{path}: nothing to write ({f} frames, {m} markers)")
    if units not in ("mm", "m"):
        raise OpticapError(f"{path}: TRC units {units!r} are not 'mm' or 'm'")
    bad = [i for i in traj.marker_ids if any(c in i for c in "\t\r\n")]
    if bad:
        raise OpticapError(f"{path}: marker id {bad[0]!r} holds a tab or a line break")
    R = rotation_to_up(world_up, up)
    scale = 1000.0 if units == "mm" else 1.0
    digits = 5 if units == "mm" else 8
    frames = traj.frames + 1
    rate = f"{traj.frame_rate:.2f}"
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(_KEYS),
        "\t".join([rate, rate, str(f), str(m), units, rate, str(int(frames[0])), str(f)]),
        "\t".join(["Frame#", "Time", *(f"{i}\t\t" for i in traj.marker_ids)]).rstrip("\t"),
        "\t".join(["", "", *(f"X{k}\tY{k}\tZ{k}" for k in range(1, m + 1))]),
        "",
    ]

    def chunks() -> Iterator[str]:
        yield "\n".join(lines) + "\n"
        for a in range(0, f, TEXT_CHUNK_FRAMES):  # a long take's text is never whole
            b = min(a + TEXT_CHUNK_FRAMES, f)
            xyz = ((traj.positions[a:b] @ R.T) * scale).reshape(b - a, 3 * m)
            text = np.char.mod(f"%.{digits}f", xyz)
            text[np.isnan(xyz)] = ""
            times = np.char.mod("%.6f", traj.times_s[a:b])
            rows = np.column_stack([frames[a:b].astype(str), times, text])
            yield "\n".join("\t".join(r) for r in rows.tolist()) + "\n"

    return write_text_chunks(path, chunks())


def _number(field: str, path: Path, line: int, what: str) -> float:
    try:
        return float(field)
    except ValueError:
        raise DataFileError(f"line {line}: {what} {field!r} is not a number", path) from None


def read_trc(path: str | os.PathLike[str]) -> MarkerMotion:
    """Read a TRC file's marker trajectories.

    Returns
    -------
    MarkerMotion
        Positions in metres in the file's axes, NaN where a field is empty or
        ``NaN``; ``rate_hz`` the DataRate; ``first_frame`` the first row's
        ``Frame#``; names made unique as for C3D
        (:func:`opticap.io.c3d.unique_marker_names`).

    Raises
    ------
    DataFileError
        ``"<path>: line N: ..."`` for a file that is missing, not a TRC file, or
        whose header and rows disagree.
    """
    from opticap.fileio import open_text

    path = Path(path)
    lines = open_text(path).splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise DataFileError("not a TRC file (line 1 does not start with PathFileType)", path)
    keys = [k.strip() for k in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    header = dict(zip(keys, values, strict=False))
    for key in ("DataRate", "NumMarkers", "Units"):
        if not header.get(key):
            raise DataFileError(f"line 2: no {key} in the header", path)
    rate = _number(header["DataRate"], path, 3, "DataRate")
    if not (math.isfinite(rate) and rate > 0):
        raise DataFileError(f"line 3: DataRate {rate} is not a rate", path)
    n_markers = int(_number(header["NumMarkers"], path, 3, "NumMarkers"))
    units = header["Units"].lower()
    if units not in METRES_PER_UNIT:
        raise DataFileError(f"line 3: Units {header['Units']!r} not one of mm, cm, dm, m", path)
    names_line = lines[3].split("\t")
    if len(names_line) < 2 or names_line[0].strip() != "Frame#":
        raise DataFileError("line 4: expected 'Frame#' and 'Time' before the marker names", path)
    listed = [n.strip() for n in names_line[2::3]]
    while listed and not listed[-1]:
        listed.pop()
    rows: list[list[str]] = []
    first_row = 5
    while first_row < len(lines) and not lines[first_row].strip():
        first_row += 1
    for line in lines[first_row:]:
        fields = line.split("\t")
        while fields and not fields[-1].strip():
            fields.pop()
        if fields:
            rows.append(fields)
    if not rows:
        raise DataFileError("no frames", path)
    widest = max(len(r) for r in rows)
    n_columns = max(n_markers, len(listed), math.ceil((widest - 2) / 3))
    if n_columns > n_markers:
        logger.warning(
            "%s: rows hold %d markers, the header says %d; the others are unnamed",
            path,
            n_columns,
            n_markers,
        )
    names = (listed + [""] * n_columns)[:n_columns]
    width = 2 + 3 * n_columns
    rows = [r + [""] * (width - len(r)) for r in rows]
    if not rows:
        raise DataFileError("no frames", path)
    table = np.array(rows, dtype=str)
    data = np.char.strip(table[:, 2:])
    empty = (data == "") | (np.char.lower(data) == "nan")
    try:
        numbers = np.where(empty, "nan", data).astype(np.float64)
        frames = table[:, 0].astype(np.float64)
    except ValueError:
        for r, row in enumerate(rows):
            for c, field in enumerate(row):
                if field.strip() and field.strip().lower() != "nan":
                    _number(field, path, first_row + 1 + r, f"field {c + 1}")
        raise DataFileError("unreadable numbers", path) from None
    points = numbers.reshape(len(rows), n_columns, 3) * METRES_PER_UNIT[units]
    points[np.isnan(points).any(axis=2)] = np.nan
    first = int(frames[0]) if np.isfinite(frames[0]) else 1
    return MarkerMotion(
        names=unique_marker_names(names),
        points_world=points,
        rate_hz=rate,
        first_frame=first,
        source_units=units,
    )
