"""The Blobs table: every 2D detection of a take, one row per blob.

A :class:`Blobs` table is columnar (one NumPy array per column) and sorted by
``(frame, camera index, detection order)``. Camera identity travels with the
table as ``camera_names``; the ``camera`` column indexes into it. Rows are
addressed by their position in the take's table: :class:`opticap.model.points.Points`
refers to the blobs that made each 3D point by these row numbers.

Columns
-------
========  ==========  =====================================================
name      dtype       meaning
========  ==========  =====================================================
frame     int64       take frame number, >= 0
camera    int16       index into ``camera_names``
x, y      float64     centroid, distorted pixels (centre of the top-left
                      pixel is (0, 0)), finite
xu, yu    float64     the same point in *ideal* pixels (undistorted pinhole
                      with the same K); NaN until :meth:`Blobs.with_undistortion`
area      float32     px^2; NaN if unknown
count     uint8       estimated number of markers in the blob (1 normally)
flags     uint8       :class:`BlobFlag` bit mask
========  ==========  =====================================================

The table is immutable: its arrays are read-only, and every operation returns
a new table. Files: NPZ (:meth:`Blobs.save`, :meth:`Blobs.load`) and CSV
(:meth:`Blobs.from_csv`, :meth:`Blobs.to_csv`); layouts in ``docs/formats.md``.

This module also holds the pieces that :mod:`opticap.model.points` and
:mod:`opticap.model.trajectories` share: :class:`FrameIndex`, :func:`opticap.fileio.natural_key`
and the NPZ reading and writing with a format version.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import DataFileError, OpticapError
from opticap.fileio import csv_text, format_floats, natural_key, write_text
from opticap.model.arrays import F4, F8, I2, I8, IP, U1
from opticap.model.blob_flags import BlobFlag
from opticap.model.blobs_csv import (
    CSV_BLOCK_LINES,
    CSV_COLUMNS,
    CSV_DEFAULT,
    CSV_REQUIRED,
    CsvReader,
    CsvScan,
)
from opticap.model.table import (
    FrameIndex,
    FrameTable,
    as_float_column,
    as_int_column,
    build_from_file,
    check_flags,
    check_metadata,
    check_names,
    check_non_negative,
    frame_camera_sorted,
    frame_column,
    readonly,
)
from opticap.progress import ProgressCallback

if TYPE_CHECKING:
    from opticap.model.rig import Rig

__all__ = ["BLOBS_FORMAT_VERSION", "CSV_COLUMNS", "BlobFlag", "Blobs", "CsvScan", "FrameIndex"]

logger = logging.getLogger(__name__)

#: Version of the NPZ layout that :meth:`Blobs.save` writes and the newest that
#: :meth:`Blobs.load` reads.
BLOBS_FORMAT_VERSION = 1


class _CameraLike(Protocol):
    def undistort_px(self, xy_px: F8) -> F8: ...


# ---------------------------------------------------------------------------- Blobs


class Blobs(FrameTable):
    """2D detections of a take: one row per blob, sorted by (frame, camera, detection order).

    Parameters
    ----------
    frame : (N,) int
        Take frame number of each blob, >= 0.
    camera : (N,) int
        Index into ``camera_names``.
    x, y : (N,) float
        Centroid in distorted pixels, finite.
    camera_names : sequence of str
        Unique camera names; identity of the ``camera`` indices.
    xu, yu : (N,) float, optional
        Centroid in ideal pixels; default NaN (not computed).
    area : (N,) float, optional
        px^2, NaN if unknown (the default).
    count : (N,) int, optional
        Estimated markers per blob, 0..255; default 1.
    flags : (N,) int, optional
        :class:`BlobFlag` bits; default 0.
    metadata : mapping, optional
        JSON-serialisable facts about the table (source file, detector settings).

    Rows that are not in (frame, camera) order are sorted stably, so rows of
    one camera in one frame keep the order given (the detection order).

    Raises
    ------
    ValueError, TypeError
        Naming the column at fault: unequal lengths, non-finite ``x``/``y``,
        a camera index out of range, unknown flag bits.

    Examples
    --------
    >>> b = Blobs(frame=[0, 0, 1], camera=[1, 0, 0], x=[10.0, 20.0, 30.0],
    ...           y=[5.0, 6.0, 7.0], camera_names=("cam1", "cam2"))
    >>> b.camera.tolist(), b.x.tolist()
    ([0, 1, 0], [20.0, 10.0, 30.0])
    >>> b.for_camera("cam2").x.tolist()
    [10.0]
    >>> [(f, len(rows)) for f, rows in b.iter_frames()]
    [(0, 2), (1, 1)]
    """

    _COLUMNS = ("frame", "camera", "x", "y", "xu", "yu", "area", "count", "flags")
    _KIND = "blobs"
    _FORMAT_VERSION = BLOBS_FORMAT_VERSION
    _CAMERA_COLUMN = "camera"

    frame: I8
    camera: I2
    x: F8
    y: F8
    xu: F8
    yu: F8
    area: F4
    count: U1
    flags: U1

    def __init__(
        self,
        *,
        frame: ArrayLike,
        camera: ArrayLike,
        x: ArrayLike,
        y: ArrayLike,
        camera_names: Sequence[str],
        xu: ArrayLike | None = None,
        yu: ArrayLike | None = None,
        area: ArrayLike | None = None,
        count: ArrayLike | None = None,
        flags: ArrayLike | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        names = check_names(camera_names, "camera_names")
        if len(names) > np.iinfo(np.int16).max:
            raise ValueError(f"camera_names: at most {np.iinfo(np.int16).max} cameras")
        frame_a = frame_column(frame)
        n = len(frame_a)
        camera_a = as_int_column("camera", camera, np.int16, n)
        if n and (camera_a.min() < 0 or camera_a.max() >= len(names)):
            bad = int(np.flatnonzero((camera_a < 0) | (camera_a >= len(names)))[0])
            raise ValueError(
                f"column 'camera': row {bad} has index {camera_a[bad]}, but there are "
                f"{len(names)} camera_names"
            )
        nan = np.full(n, np.nan)
        values: dict[str, Any] = {
            "frame": frame_a,
            "camera": camera_a,
            "x": as_float_column("x", x, np.float64, n, finite=True),
            "y": as_float_column("y", y, np.float64, n, finite=True),
            "xu": as_float_column("xu", nan if xu is None else xu, np.float64, n),
            "yu": as_float_column("yu", nan if yu is None else yu, np.float64, n),
            "area": as_float_column("area", nan if area is None else area, np.float32, n),
            "count": as_int_column(
                "count", np.ones(n, np.uint8) if count is None else count, np.uint8, n
            ),
            "flags": as_int_column(
                "flags", np.zeros(n, np.uint8) if flags is None else flags, np.uint8, n
            ),
            "camera_names": names,
            "metadata": check_metadata(metadata),
        }
        if np.any(np.isnan(values["xu"]) != np.isnan(values["yu"])):
            bad = int(np.flatnonzero(np.isnan(values["xu"]) != np.isnan(values["yu"]))[0])
            raise ValueError(f"column 'yu': row {bad} is NaN where 'xu' is not (or the reverse)")
        check_non_negative("area", values["area"])
        check_flags(values["flags"], BlobFlag)
        for key, value in self._in_order(values).items():
            object.__setattr__(self, key, value)

    @classmethod
    def _sort_order(cls, values: Mapping[str, NDArray[Any]]) -> IP | None:
        """Rows in (frame, camera) order, stably: rows of one camera in one frame keep
        the detection order."""
        frame, camera = values["frame"], values["camera"]
        return None if frame_camera_sorted(frame, camera) else np.lexsort((camera, frame))

    def _remap_cameras(self, index: Sequence[int], n_cameras: int) -> I2:
        remap = np.array(index, dtype=np.int16)
        return remap[self.camera] if len(self) else self.camera

    # ------------------------------------------------------------------ construction

    @classmethod
    def empty(cls, camera_names: Sequence[str], metadata: Mapping[str, Any] | None = None) -> Blobs:
        """A table with no rows (every column of length 0, dtypes kept)."""
        return cls(
            frame=np.zeros(0, np.int64),
            camera=np.zeros(0, np.int16),
            x=np.zeros(0),
            y=np.zeros(0),
            camera_names=camera_names,
            metadata=metadata,
        )

    @classmethod
    def from_camera_names(
        cls,
        *,
        frame: ArrayLike,
        camera: Sequence[str] | NDArray[np.str_],
        x: ArrayLike,
        y: ArrayLike,
        camera_names: Sequence[str] | None = None,
        **columns: Any,
    ) -> Blobs:
        """Build from a per-row array of camera *names* instead of indices.

        ``camera_names`` fixes the order (a row naming another camera is an
        error); by default the names seen, in natural sort order. Other columns
        as in :class:`Blobs`.
        """
        names_row = np.asarray(camera, dtype=str)
        seen, inverse = np.unique(names_row, return_inverse=True)
        if camera_names is None:
            order = check_names(sorted(seen.tolist(), key=natural_key), "camera_names")
        else:
            order = check_names(camera_names, "camera_names")
        lut = {name: i for i, name in enumerate(order)}
        missing = [s for s in seen.tolist() if s not in lut]
        if missing:
            row = int(np.flatnonzero(names_row == missing[0])[0])
            raise ValueError(
                f"column 'camera': row {row} names {missing[0]!r}, "
                f"not in camera_names {list(order)}"
            )
        index = np.array([lut[s] for s in seen.tolist()], dtype=np.int16)
        return cls(frame=frame, camera=index[inverse], x=x, y=y, camera_names=order, **columns)

    @classmethod
    def concat(cls, tables: Iterable[Blobs], camera_names: Sequence[str] | None = None) -> Blobs:
        """Join tables into one, matching cameras by name.

        Parameters
        ----------
        tables : iterable of Blobs
            At least one table (or give ``camera_names``).
        camera_names : sequence of str, optional
            Camera order of the result; must hold every camera of the tables.
            Default: the names in order of first appearance.

        The result is sorted by (frame, camera); rows of one camera and frame
        keep their order across the tables. Metadata is the first table's.
        """
        return cls._concat(tables, camera_names)

    # ------------------------------------------------------------------ access

    def for_camera(self, name: str) -> Blobs:
        """The rows of one camera; ``camera_names`` is kept whole, so indices stay valid."""
        return self._take(self.camera == self.camera_index(name))

    def rows_for(self, frame: int, name: str) -> slice:
        """The row range of one camera in one frame (empty slice if it has no blobs)."""
        rows = self.frame_rows(frame)
        ci = self.camera_index(name)
        cams = self.camera[rows]
        lo = rows.start + int(np.searchsorted(cams, ci, side="left"))
        hi = rows.start + int(np.searchsorted(cams, ci, side="right"))
        return slice(lo, hi)

    @property
    def xy_px(self) -> F8:
        """(N, 2) float64: distorted pixel centroids (a new array)."""
        return np.column_stack([self.x, self.y])

    @property
    def xy_ideal_px(self) -> F8:
        """(N, 2) float64: ideal (undistorted) pixel centroids, NaN where not computed."""
        return np.column_stack([self.xu, self.yu])

    @property
    def camera_of_rows(self) -> NDArray[np.str_]:
        """(N,) str: the camera name of each row."""
        return (
            np.asarray(self.camera_names, dtype=str)[self.camera]
            if len(self)
            else np.zeros(0, dtype=str)
        )

    def counts_per_camera(self) -> dict[str, int]:
        """Number of blobs per camera name (every name, zero included)."""
        counts = np.bincount(self.camera, minlength=len(self.camera_names))
        return {name: int(c) for name, c in zip(self.camera_names, counts, strict=True)}

    # ------------------------------------------------------------------ undistortion

    def with_undistortion(self, rig: Rig | Mapping[str, _CameraLike]) -> Blobs:
        """A new table with ``xu, yu`` filled by each camera's ``undistort_px``.

        Parameters
        ----------
        rig : Rig
            Cameras are matched by name (``rig[name]``), never by position.
            Only cameras that have rows need to be in the rig.

        Returns
        -------
        Blobs with ``xu, yu`` in ideal pixels (NaN where the camera model
        cannot invert the distortion).

        Raises
        ------
        OpticapError
            If a camera with blobs is not in the rig (the message names it).
        """
        present = np.flatnonzero(np.bincount(self.camera, minlength=len(self.camera_names)))
        missing = [self.camera_names[i] for i in present if self.camera_names[i] not in rig]
        if missing:
            rig_names = list(getattr(rig, "names", ())) or list(rig)
            raise OpticapError(
                f"camera {missing[0]!r} of the blobs is not in the rig "
                f"(blob cameras missing: {missing}; rig cameras: {rig_names})"
            )
        xu = np.full(len(self), np.nan)
        yu = np.full(len(self), np.nan)
        for ci in present.tolist():
            name = self.camera_names[ci]
            rows = np.flatnonzero(self.camera == ci)
            xy = np.column_stack([self.x[rows], self.y[rows]])
            out = np.asarray(rig[name].undistort_px(xy), dtype=np.float64)
            if out.shape != xy.shape:
                raise ValueError(
                    f"camera {name!r}: undistort_px returned shape {out.shape}, expected {xy.shape}"
                )
            xu[rows], yu[rows] = out[:, 0], out[:, 1]
            bad = int(np.count_nonzero(~np.isfinite(out).all(axis=1)))
            if bad:
                logger.warning(
                    "camera %s: %d of %d blobs could not be undistorted (NaN)", name, bad, len(rows)
                )
        nan = ~np.isfinite(xu) | ~np.isfinite(yu)
        xu[nan] = np.nan
        yu[nan] = np.nan
        values = self._values()
        values["xu"] = readonly(xu)
        values["yu"] = readonly(yu)
        return self._trusted(**values)

    # ------------------------------------------------------------------ CSV

    @classmethod
    def from_csv(cls, path: str | Path, camera_names: Sequence[str] | None = None) -> Blobs:
        """Read 2D centroids from a CSV file ``frame,camera,x,y[,area,xu,yu,count,flags]``.

        Parameters
        ----------
        path : str or Path
            Plain or gzip-compressed (``.csv.gz``) UTF-8 CSV with a header row.
            ``camera`` holds camera *names*; ``x, y`` distorted pixels. Columns
            may come in any order; unknown columns are ignored (with a warning).
            Empty ``area``, ``xu``, ``yu`` fields are NaN.
        camera_names : sequence of str, optional
            Camera order of the table; a row naming another camera is an error.
            Default: the names seen, in natural sort order (``cam2`` before ``cam10``).

        Returns
        -------
        Blobs sorted by (frame, camera); rows of one camera in one frame keep
        the file's order. ``metadata["source"]`` is the file name.

        Raises
        ------
        DataFileError
            With the file, line number and column of the first bad field: a
            missing or extra field, a non-number, a negative or non-integer
            frame, NaN or infinite coordinates, an unknown camera.
        """
        path = Path(path)
        reader = CsvReader(path)
        blocks = list(reader.blocks())
        keys = reader.keys
        if blocks:
            data = {k: np.concatenate([b[k] for b in blocks]) for k in keys}
        else:
            data = {k: np.zeros(0, np.int64 if k in ("frame", "camera") else np.float64)
                    for k in keys}  # fmt: skip
        del blocks
        codes = data.pop("camera")
        order = reader.camera_order(camera_names)
        lut = reader.camera_lut(order)
        camera = lut[codes] if len(codes) else np.zeros(0, np.int16)
        meta = {"source": path.name}
        return build_from_file(cls, path, camera=camera, camera_names=order, metadata=meta, **data)

    @classmethod
    def iter_csv(cls, path: str | Path, camera_names: Sequence[str]) -> Iterator[Blobs]:
        """Read a centroid CSV file (see :meth:`from_csv`) as tables of whole frames, in order.

        A long take is never held: each table holds the frames of about one
        block of :data:`CSV_BLOCK_LINES` lines (the rows of a block's last
        frame wait for the next block, in case the frame goes on there).

        Parameters
        ----------
        camera_names : sequence of str
            Camera order of every table; a row naming another camera is an error.

        Raises
        ------
        DataFileError
            As :meth:`from_csv`; also a frame that comes after a later frame's
            block: a file longer than one block must be sorted by frame.
        """
        path = Path(path)
        order = check_names(camera_names, "camera_names")
        reader = CsvReader(path)
        meta = {"source": path.name}
        carry: dict[str, NDArray[Any]] | None = None
        done = -1  # every frame up to this one has been given out
        for data in reader.blocks():
            frame = data["frame"]
            if len(frame) and int(frame.min()) <= done:
                i = int(np.flatnonzero(frame <= done)[0])
                raise DataFileError(
                    f"line {reader.line_of(i)}: frame {frame[i]} after frame {done + 1}: a "
                    f"file longer than {CSV_BLOCK_LINES:,} lines is read a block at a time "
                    "and must be sorted by frame",
                    path,
                )
            data["camera"] = reader.camera_lut(order)[data["camera"]]
            if carry is not None:
                data = {k: np.concatenate([carry[k], data[k]]) for k in data}
            if not len(data["frame"]):
                continue
            last = int(data["frame"].max())
            out = data["frame"] < last
            carry = {k: v[~out] for k, v in data.items()}
            if out.any():
                yield cls(camera_names=order, metadata=meta, **{k: v[out] for k, v in data.items()})
            done = last - 1
        if carry is not None and len(carry["frame"]):
            yield cls(camera_names=order, metadata=meta, **carry)

    @staticmethod
    def scan_csv(path: str | Path, progress: ProgressCallback | None = None) -> CsvScan:
        """What a centroid CSV file holds, read quickly (frames and cameras only);
        ``progress("scan", bytes read, file size)`` after each block.

        Raises
        ------
        DataFileError
            As :meth:`from_csv`, for the header, the frame and camera fields.
        """
        path = Path(path)
        reader = CsvReader(path, progress)
        rows, lo, hi, in_order = 0, -1, -1, True
        for data in reader.blocks(scan=True):
            frame = data["frame"]
            if not len(frame):
                continue
            if hi >= 0 and int(frame.min()) < hi:
                in_order = False
            lo = int(frame.min()) if lo < 0 else min(lo, int(frame.min()))
            hi = max(hi, int(frame.max()))
            rows += len(frame)
        return CsvScan(reader.camera_order(None), rows, lo, hi, in_order)

    def to_csv(self, path: str | Path, columns: Sequence[str] = CSV_DEFAULT) -> Path:
        """Write the table as CSV (gzip-compressed if the name ends in ``.gz``), atomically.

        Parameters
        ----------
        columns : sequence of str
            Any of :data:`CSV_COLUMNS`; must include ``frame, camera, x, y``.
            Default ``frame, camera, x, y, area``. ``camera`` is written as the
            camera name; NaN floats as empty fields; floats with the shortest
            text that reads back to the same value.
        """
        columns = tuple(columns)
        bad = [c for c in columns if c not in CSV_COLUMNS]
        if bad:
            raise ValueError(f"columns: unknown {bad}; choose from {list(CSV_COLUMNS)}")
        lacking = [c for c in CSV_REQUIRED if c not in columns]
        if lacking:
            raise ValueError(f"columns: must include {list(CSV_REQUIRED)}, lacks {lacking}")
        out: list[list[str]] = []
        for c in columns:
            if c == "camera":
                out.append(self.camera_of_rows.tolist())
            elif c in ("frame", "count", "flags"):
                out.append(getattr(self, c).astype(str).tolist())
            else:
                out.append(format_floats(getattr(self, c)))
        return write_text(path, csv_text(columns, out))
