"""The Points table: per-frame 3D points that correspondence and triangulation found.

One row per point, sorted by frame (stable: points of one frame keep the order
they were given). Identity of the cameras travels with the table as
``camera_names``; ``blob_rows[:, c]`` is the row in the take's
:class:`opticap.model.blobs.Blobs` table of the blob that camera ``camera_names[c]``
contributed, or -1.

Columns
-------
============  ==========  =====================================================
name          dtype       meaning
============  ==========  =====================================================
frame         int64       take frame number, >= 0
points_world  (N, 3) f8   position in the world frame, metres, finite
residual_px   float64     RMS reprojection residual over the contributing
                          cameras, px; NaN if unknown
residual_mm   float64     3D consistency, e.g. mean distance of the rays from
                          the point, mm; NaN if unknown
n_cameras     int16       number of contributing cameras
blob_rows     (N, C) i8   per camera of ``camera_names``: Blobs row, -1 if none
flags         uint8       :class:`PointFlag` bit mask
============  ==========  =====================================================

The table is immutable (read-only arrays); operations return new tables.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.fileio import csv_text, format_floats, write_text
from opticap.model.arrays import F8, I2, I8, U1
from opticap.model.table import (
    FrameTable,
    as_float_column,
    as_int_column,
    check_flags,
    check_metadata,
    check_names,
    check_non_negative,
    frame_column,
    readonly,
)

if TYPE_CHECKING:
    from opticap.model.blobs import Blobs

__all__ = ["POINTS_CSV_COLUMNS", "POINTS_FORMAT_VERSION", "PointFlag", "Points"]


#: Version of the NPZ layout that :meth:`Points.save` writes and :meth:`Points.load` reads.
POINTS_FORMAT_VERSION = 1

#: Columns :meth:`Points.to_csv` can write (x, y, z in metres).
POINTS_CSV_COLUMNS = ("frame", "x", "y", "z", "residual_px", "residual_mm", "n_cameras", "flags")
_CSV_DEFAULT = ("frame", "x", "y", "z", "residual_px", "n_cameras")


class PointFlag(enum.IntFlag):
    """Bits of the ``flags`` column of :class:`Points`.

    ``NEAR_BASELINE``
        The rays were almost parallel (the point lies near a camera baseline),
        so its depth is poorly determined.
    ``FROM_MERGED``
        At least one contributing blob was a merged blob (shared with another point).
    ``PREDICTED_AID``
        Reserved: the tracker's prediction helped to choose the blobs.
    """

    NEAR_BASELINE = 1
    FROM_MERGED = 2
    PREDICTED_AID = 4


class Points(FrameTable):
    """3D points of a take, one row per point, sorted by frame.

    Parameters
    ----------
    frame : (N,) int
        Take frame number, >= 0.
    points_world : (N, 3) float
        World position, metres, finite.
    camera_names : sequence of str
        Unique names; the columns of ``blob_rows``.
    residual_px, residual_mm : (N,) float, optional
        Default NaN (unknown). Never negative.
    n_cameras : (N,) int, optional
        Default: the number of cameras with ``blob_rows >= 0``. Where a row
        records blob rows, ``n_cameras`` must equal their number.
    blob_rows : (N, C) int, optional
        Rows of the take's Blobs table, -1 where a camera did not contribute;
        default all -1.
    flags : (N,) int, optional
        :class:`PointFlag` bits; default 0.
    metadata : mapping, optional
        JSON-serialisable facts (source, settings of the stage that made them).

    Examples
    --------
    >>> p = Points(frame=[3, 1], points_world=[[0, 0, 1], [0, 0, 2]],
    ...            camera_names=("a", "b"), blob_rows=[[4, 5], [0, -1]])
    >>> p.frame.tolist(), p.n_cameras.tolist()
    ([1, 3], [1, 2])
    >>> p.for_frame(3).points_world.tolist()
    [[0.0, 0.0, 1.0]]
    """

    _COLUMNS = (
        "frame",
        "points_world",
        "residual_px",
        "residual_mm",
        "n_cameras",
        "blob_rows",
        "flags",
    )
    _KIND = "points"
    _FORMAT_VERSION = POINTS_FORMAT_VERSION
    _CAMERA_COLUMN = "blob_rows"

    frame: I8
    points_world: F8
    residual_px: F8
    residual_mm: F8
    n_cameras: I2
    blob_rows: I8
    flags: U1

    def __init__(
        self,
        *,
        frame: ArrayLike,
        points_world: ArrayLike,
        camera_names: Sequence[str],
        residual_px: ArrayLike | None = None,
        residual_mm: ArrayLike | None = None,
        n_cameras: ArrayLike | None = None,
        blob_rows: ArrayLike | None = None,
        flags: ArrayLike | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        names = check_names(camera_names, "camera_names")
        frame_a = frame_column(frame)
        n = len(frame_a)
        pts = np.asarray(points_world)
        if pts.size == 0 and n == 0:
            pts = np.zeros((0, 3))
        points = as_float_column("points_world", pts, np.float64, n, (3,), finite=True)
        nan = np.full(n, np.nan)
        res_px = as_float_column(
            "residual_px", nan if residual_px is None else residual_px, np.float64, n
        )
        res_mm = as_float_column(
            "residual_mm", nan if residual_mm is None else residual_mm, np.float64, n
        )
        check_non_negative("residual_px", res_px)
        check_non_negative("residual_mm", res_mm)
        if blob_rows is None:
            rows = readonly(np.full((n, len(names)), -1, dtype=np.int64))
        else:
            br = np.asarray(blob_rows)
            if br.size == 0 and n == 0:
                br = np.zeros((0, len(names)), dtype=np.int64)
            if br.ndim != 2 or br.shape != (n, len(names)):
                raise ValueError(
                    f"column 'blob_rows': expected shape ({n}, {len(names)}) (rows, cameras), "
                    f"got {br.shape}"
                )
            rows = as_int_column("blob_rows", br, np.int64, n, ndim=2)
            if np.any(rows < -1):
                bad = int(np.flatnonzero((rows < -1).any(axis=1))[0])
                raise ValueError(f"column 'blob_rows': row {bad} holds a value below -1")
        recorded = np.count_nonzero(rows >= 0, axis=1)
        if n_cameras is None:
            ncam = readonly(recorded.astype(np.int16))
        else:
            ncam = as_int_column("n_cameras", n_cameras, np.int16, n)
            check_non_negative("n_cameras", ncam)
            wrong = (recorded > 0) & (ncam != recorded)
            if np.any(wrong):
                bad = int(np.flatnonzero(wrong)[0])
                raise ValueError(
                    f"column 'n_cameras': row {bad} says {ncam[bad]} cameras but "
                    f"'blob_rows' records {recorded[bad]}"
                )
        flags_a = as_int_column(
            "flags", np.zeros(n, np.uint8) if flags is None else flags, np.uint8, n
        )
        check_flags(flags_a, PointFlag)
        values: dict[str, Any] = {
            "frame": frame_a,
            "points_world": points,
            "residual_px": res_px,
            "residual_mm": res_mm,
            "n_cameras": ncam,
            "blob_rows": rows,
            "flags": flags_a,
        }
        values = self._in_order(values)
        values["camera_names"] = names
        values["metadata"] = check_metadata(metadata)
        for key, value in values.items():
            object.__setattr__(self, key, value)

    # ------------------------------------------------------------------ construction

    @classmethod
    def empty(
        cls, camera_names: Sequence[str], metadata: Mapping[str, Any] | None = None
    ) -> Points:
        """A table with no rows (``points_world`` of shape (0, 3), ``blob_rows`` (0, C))."""
        return cls(
            frame=np.zeros(0, np.int64),
            points_world=np.zeros((0, 3)),
            camera_names=camera_names,
            metadata=metadata,
        )

    @classmethod
    def concat(cls, tables: Iterable[Points], camera_names: Sequence[str] | None = None) -> Points:
        """Join tables, matching ``blob_rows`` columns by camera name.

        ``blob_rows`` values are kept as they are: join only points that refer to
        the same Blobs table (for example chunks of one take). Cameras a table
        lacks get -1. Default camera order: names in order of first appearance.
        Metadata is the first table's. The result is sorted by frame (stable).
        """
        return cls._concat(tables, camera_names)

    def _remap_cameras(self, index: Sequence[int], n_cameras: int) -> I8:
        rows = np.full((len(self), n_cameras), -1, dtype=np.int64)
        rows[:, index] = self.blob_rows
        return rows

    def replace(self, **changes: Any) -> Points:
        """A copy with some columns or attributes replaced (validated again); new
        ``blob_rows`` without new ``n_cameras`` recount ``n_cameras``."""
        if "blob_rows" in changes and "n_cameras" not in changes:
            changes["n_cameras"] = None
        return super().replace(**changes)

    # ------------------------------------------------------------------ access

    def blob_rows_of(self, name: str) -> I8:
        """(N,) int64: the Blobs row each point took from camera ``name``, -1 where none."""
        return self.blob_rows[:, self.camera_index(name)]

    def check_blob_rows(self, blobs: Blobs) -> None:
        """Check that ``blob_rows`` point at blobs of the same frame and camera in ``blobs``.

        Raises
        ------
        ValueError
            Naming the first point and camera at fault.
        """
        for c, name in enumerate(self.camera_names):
            rows = self.blob_rows[:, c]
            used = np.flatnonzero(rows >= 0)
            if not len(used):
                continue
            if name not in blobs.camera_names:
                raise ValueError(f"camera {name!r} of the points is not in the blobs")
            r = rows[used]
            if r.max() >= len(blobs):
                i = int(used[np.argmax(r)])
                raise ValueError(
                    f"point {i}, camera {name!r}: blob row {rows[i]} beyond the {len(blobs)} blobs"
                )
            wrong_frame = blobs.frame[r] != self.frame[used]
            wrong_cam = blobs.camera[r] != blobs.camera_names.index(name)
            bad = wrong_frame | wrong_cam
            if np.any(bad):
                i = int(used[np.flatnonzero(bad)[0]])
                what = "frame" if wrong_frame[np.flatnonzero(bad)[0]] else "camera"
                raise ValueError(
                    f"point {i}, camera {name!r}: blob row {rows[i]} belongs to another {what}"
                )

    # ------------------------------------------------------------------ files

    def to_csv(self, path: str | Path, columns: Sequence[str] = _CSV_DEFAULT) -> Path:
        """Write ``frame,x,y,z,residual_px,n_cameras`` (x, y, z in metres) as CSV, atomically.

        ``columns`` may be any of :data:`POINTS_CSV_COLUMNS`; gzip-compressed
        when the name ends in ``.gz``; NaN written as an empty field.
        """
        columns = tuple(columns)
        bad = [c for c in columns if c not in POINTS_CSV_COLUMNS]
        if bad:
            raise ValueError(f"columns: unknown {bad}; choose from {list(POINTS_CSV_COLUMNS)}")
        out: list[list[str]] = []
        for c in columns:
            if c in ("x", "y", "z"):
                out.append(format_floats(self.points_world[:, "xyz".index(c)]))
            elif c in ("frame", "n_cameras", "flags"):
                out.append(getattr(self, c).astype(str).tolist())
            else:
                out.append(format_floats(getattr(self, c)))
        return write_text(path, csv_text(columns, out))
