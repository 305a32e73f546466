"""Trajectories: markers over time, dense ``(frames, markers)`` arrays.

A :class:`Trajectories` holds the position of each marker (or, before
labelling, each track) in each frame of a contiguous frame range, with a
per-sample :class:`Status`. Row ``i`` of every array is take frame
``first_frame + i``; column ``j`` is marker ``marker_ids[j]``.

Arrays
------
===========  ============  ==================================================
name         dtype, shape  meaning
===========  ============  ==================================================
positions    f8 (F, M, 3)  world frame, metres; NaN exactly where MISSING
status       u1 (F, M)     :class:`Status` of each sample
residual_px  f8 (F, M)     reprojection residual of the measurement, px; NaN
residual_mm  f8 (F, M)     3D residual of the measurement (rays to point), mm; NaN
n_cameras    i2 (F, M)     cameras that saw the marker; 0 where not measured
labelled     bool (M,)     whether ``marker_ids[j]`` is a real marker name
===========  ============  ==================================================

Scalars: ``frame_rate`` (Hz), ``first_frame`` (take frame number of row 0),
``marker_ids`` (unique; marker names once labelled, ``"T0001"``-style track ids
before), ``metadata`` (JSON-serialisable dict).

The object is immutable (read-only arrays); operations return new objects.
Frame arguments (:meth:`Trajectories.slice_frames`,
:meth:`Trajectories.segments`) are take frame numbers, half-open ``[start, stop)``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import DataFileError
from opticap.fileio import (
    TEXT_CHUNK_FRAMES,
    csv_text,
    format_floats,
    load_npz,
    npz_column,
    npz_names,
    save_npz,
    write_text_chunks,
)
from opticap.model.arrays import B1, F8, I2, I8, U1
from opticap.model.table import build_from_file, check_metadata, check_names, replaced

__all__ = ["TRAJECTORIES_FORMAT_VERSION", "Status", "Trajectories", "track_id"]


#: Version of the NPZ layout that :meth:`Trajectories.save` writes and
#: :meth:`Trajectories.load` reads.
TRAJECTORIES_FORMAT_VERSION = 1


class Status(enum.IntEnum):
    """Where a trajectory sample came from; stored as ``uint8``.

    ``MISSING``
        No position (NaN).
    ``MEASURED``
        Triangulated from blobs in this frame.
    ``PREDICTED``
        Coasted through an occlusion by the tracker's motion model.
    ``FILLED_SPLINE``
        Gap filled by spline interpolation after tracking.
    ``FILLED_RIGID``
        Gap filled from markers of the same rigid segment.
    """

    MISSING = 0
    MEASURED = 1
    PREDICTED = 2
    FILLED_SPLINE = 3
    FILLED_RIGID = 4


_STATUS_NAMES = np.array([s.name for s in Status])
_N_STATUS = len(Status)


def _length_scale(units: str) -> float:
    if units not in ("m", "mm"):
        raise ValueError(f"units: expected 'm' or 'mm', got {units!r}")
    return 1000.0 if units == "mm" else 1.0


def track_id(number: int) -> str:
    """The id of an unlabelled track: ``track_id(1) == "T0001"``."""
    return f"T{int(number):04d}"


def _array(name: str, value: ArrayLike, dtype: Any, shape: tuple[int, ...]) -> NDArray[Any]:
    arr = np.asarray(value)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if arr.size:
        kind = np.dtype(dtype).kind
        if kind in "iub" and arr.dtype.kind not in "iub":
            if arr.dtype.kind != "f" or not np.all(arr == np.round(arr)):
                raise ValueError(f"{name}: expected integers, got dtype {arr.dtype}")
        elif kind == "f" and arr.dtype.kind not in "iuf":
            raise ValueError(f"{name}: expected numbers, got dtype {arr.dtype}")
        if kind in "iu":
            info = np.iinfo(dtype)
            if arr.min() < info.min or arr.max() > info.max:
                raise ValueError(f"{name}: values do not fit {np.dtype(dtype).name}")
    if arr.dtype == np.dtype(dtype) and _frozen(arr):
        return arr  # another table's column: nothing can change it, so shared (a long take's)
    out = np.array(arr, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def _frozen(arr: NDArray[Any]) -> bool:
    """Whether no array in ``arr``'s chain of bases can be written."""
    a: Any = arr
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return not isinstance(a, bytearray | memoryview)


def _first_true(mask: B1) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


class Trajectories:
    """Positions of M markers over F consecutive frames, with per-sample status.

    Parameters
    ----------
    positions : (F, M, 3) float
        World frame, metres; NaN (all three coordinates) exactly where
        ``status`` is MISSING.
    marker_ids : sequence of str
        M unique ids.
    status : (F, M) int
        :class:`Status` values.
    frame_rate : float
        Hz, > 0.
    first_frame : int
        Take frame number of row 0, >= 0.
    residual_px : (F, M) float, optional
        Reprojection residual of the measurement, pixels. Default NaN.
    residual_mm : (F, M) float, optional
        3D residual of the measurement (RMS distance of its rays from the
        point), millimetres; what C3D files store as a point's residual.
        Default NaN.
    n_cameras : (F, M) int, optional
        Default 0.
    labelled : (M,) bool, optional
        Default all False (track ids).
    metadata : mapping, optional
        JSON-serialisable facts.

    Raises
    ------
    ValueError
        Naming the array and, for a broken invariant, the first frame and marker.

    Examples
    --------
    >>> pos = np.zeros((4, 1, 3)); pos[2] = np.nan
    >>> t = Trajectories.from_positions(pos, ["T0001"], frame_rate=100.0, first_frame=10)
    >>> t.segments("T0001")
    [(10, 12), (13, 14)]
    >>> t.times_s.tolist()
    [0.1, 0.11, 0.12, 0.13]
    """

    positions: F8
    marker_ids: tuple[str, ...]
    status: U1
    residual_px: F8
    residual_mm: F8
    n_cameras: I2
    frame_rate: float
    first_frame: int
    labelled: B1
    metadata: dict[str, Any]

    def __init__(
        self,
        *,
        positions: ArrayLike,
        marker_ids: Sequence[str],
        status: ArrayLike,
        frame_rate: float,
        first_frame: int = 0,
        residual_px: ArrayLike | None = None,
        n_cameras: ArrayLike | None = None,
        labelled: ArrayLike | None = None,
        metadata: Mapping[str, Any] | None = None,
        residual_mm: ArrayLike | None = None,
    ) -> None:
        ids = check_names(marker_ids, "marker_ids")
        m = len(ids)
        pos = np.asarray(positions)
        if pos.ndim != 3 or pos.shape[1:] != (m, 3):
            raise ValueError(f"positions: expected shape (F, {m}, 3), got {pos.shape}")
        f = pos.shape[0]
        pos = _array("positions", pos, np.float64, (f, m, 3))
        if np.any(np.isinf(pos)):
            fr, j, _ = _first_true(np.isinf(pos))
            raise ValueError(f"positions: infinite at row {fr}, marker {ids[j]!r}")
        nan = np.isnan(pos)
        partial = nan.any(axis=2) & ~nan.all(axis=2)
        if np.any(partial):
            fr, j = _first_true(partial)
            raise ValueError(
                f"positions: only some coordinates are NaN at row {fr}, marker {ids[j]!r}"
            )
        st = _array("status", status, np.uint8, (f, m))
        if st.size and st.max() >= _N_STATUS:
            fr, j = _first_true(st >= _N_STATUS)
            raise ValueError(f"status: unknown value {st[fr, j]} at row {fr}, marker {ids[j]!r}")
        missing = nan[:, :, 0]
        wrong = missing != (st == Status.MISSING)
        if np.any(wrong):
            fr, j = _first_true(wrong)
            what = "NaN but not MISSING" if missing[fr, j] else "MISSING but not NaN"
            raise ValueError(f"positions: row {fr}, marker {ids[j]!r} is {what} (status)")
        residuals = {}
        for name, given in (("residual_px", residual_px), ("residual_mm", residual_mm)):
            res = _array(
                name, np.full((f, m), np.nan) if given is None else given, np.float64, (f, m)
            )
            if np.any(res < 0) or np.any(np.isinf(res)):
                fr, j = _first_true((res < 0) | np.isinf(res))
                raise ValueError(f"{name}: negative or infinite at row {fr}, marker {ids[j]!r}")
            residuals[name] = res
        ncam = _array(
            "n_cameras",
            np.zeros((f, m), np.int16) if n_cameras is None else n_cameras,
            np.int16,
            (f, m),
        )
        if np.any(ncam < 0):
            fr, j = _first_true(ncam < 0)
            raise ValueError(f"n_cameras: negative at row {fr}, marker {ids[j]!r}")
        lab_in = np.zeros(m, dtype=bool) if labelled is None else np.asarray(labelled)
        if lab_in.size and lab_in.dtype != np.bool_:
            raise ValueError(f"labelled: expected booleans, got dtype {lab_in.dtype}")
        lab = _array("labelled", lab_in, np.bool_, (m,))
        try:
            rate = float(frame_rate)
        except (TypeError, ValueError):
            raise ValueError(f"frame_rate: expected a number, got {frame_rate!r}") from None
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"frame_rate: must be a positive number of Hz, got {frame_rate!r}")
        if isinstance(first_frame, bool) or not isinstance(first_frame, int | np.integer):
            raise ValueError(f"first_frame: expected an integer, got {first_frame!r}")
        if first_frame < 0:
            raise ValueError(f"first_frame: must be >= 0, got {first_frame}")
        values: dict[str, Any] = {
            "positions": pos,
            "marker_ids": ids,
            "status": st,
            "residual_px": residuals["residual_px"],
            "residual_mm": residuals["residual_mm"],
            "n_cameras": ncam,
            "frame_rate": rate,
            "first_frame": int(first_frame),
            "labelled": lab,
            "metadata": check_metadata(metadata),
        }
        for key, value in values.items():
            object.__setattr__(self, key, value)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Trajectories is immutable; use replace()")

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_positions(
        cls,
        positions: ArrayLike,
        marker_ids: Sequence[str],
        frame_rate: float,
        status: ArrayLike | None = None,
        *,
        first_frame: int = 0,
        labelled: ArrayLike | bool | None = None,
        residual_px: ArrayLike | None = None,
        n_cameras: ArrayLike | None = None,
        metadata: Mapping[str, Any] | None = None,
        residual_mm: ArrayLike | None = None,
    ) -> Trajectories:
        """Build from positions; status MEASURED where finite, MISSING where NaN, by default.

        A sample with any NaN coordinate becomes all-NaN. ``labelled`` may be
        one bool for all markers.
        """
        pos = np.array(positions, dtype=np.float64, copy=True)
        if pos.ndim == 3 and pos.shape[2] == 3:
            pos[np.isnan(pos).any(axis=2)] = np.nan
        if status is not None:
            st = np.asarray(status)
        elif pos.ndim == 3:
            st = np.where(np.isnan(pos).any(axis=2), Status.MISSING, Status.MEASURED)
            st = st.astype(np.uint8)
        else:  # wrong shape: let the constructor name it
            st = np.zeros((0, 0), np.uint8)
        n = len(tuple(marker_ids))
        lab = np.full(n, labelled, dtype=bool) if isinstance(labelled, bool) else labelled
        return cls(
            positions=pos,
            marker_ids=marker_ids,
            status=st,
            frame_rate=frame_rate,
            first_frame=first_frame,
            residual_px=residual_px,
            residual_mm=residual_mm,
            n_cameras=n_cameras,
            labelled=lab,
            metadata=metadata,
        )

    @classmethod
    def empty(
        cls,
        marker_ids: Sequence[str],
        frame_rate: float,
        n_frames: int = 0,
        first_frame: int = 0,
        labelled: ArrayLike | bool | None = None,
    ) -> Trajectories:
        """``n_frames`` frames of ``marker_ids``, every sample MISSING."""
        m = len(tuple(marker_ids))
        return cls.from_positions(
            np.full((n_frames, m, 3), np.nan),
            marker_ids,
            frame_rate,
            first_frame=first_frame,
            labelled=labelled,
        )

    def replace(self, **changes: Any) -> Trajectories:
        """A copy with some arrays or attributes replaced (validated again)."""
        return Trajectories(**replaced(self._values(), changes))

    def _values(self) -> dict[str, Any]:
        return {
            "positions": self.positions,
            "marker_ids": self.marker_ids,
            "status": self.status,
            "frame_rate": self.frame_rate,
            "first_frame": self.first_frame,
            "residual_px": self.residual_px,
            "residual_mm": self.residual_mm,
            "n_cameras": self.n_cameras,
            "labelled": self.labelled,
            "metadata": self.metadata,
        }

    def _trusted(self, **changes: Any) -> Trajectories:
        """A copy with already-valid read-only arrays replaced, without validation."""
        obj = Trajectories.__new__(Trajectories)
        values = self._values()
        values.update(changes)
        for key, value in values.items():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(obj, key, value)
        return obj

    # ------------------------------------------------------------------ shape and time

    @property
    def n_frames(self) -> int:
        """F, the number of frames (rows)."""
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        """M, the number of markers (columns)."""
        return len(self.marker_ids)

    @property
    def frames(self) -> I8:
        """(F,) int64: take frame number of each row."""
        return np.arange(self.first_frame, self.first_frame + self.n_frames, dtype=np.int64)

    @property
    def times_s(self) -> F8:
        """(F,) float64: time of each row in seconds, ``frame / frame_rate`` (frame 0 at t = 0)."""
        return self.frames / self.frame_rate

    @property
    def present(self) -> B1:
        """(F, M) bool: where the status is not MISSING."""
        return np.asarray(self.status != Status.MISSING)

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        last = self.first_frame + self.n_frames - 1
        ids = ", ".join(self.marker_ids[:6]) + (", ..." if self.n_markers > 6 else "")
        return (
            f"Trajectories({self.n_markers} markers [{ids}], {self.n_frames} frames "
            f"{self.first_frame}..{last} at {self.frame_rate:g} Hz, "
            f"{int(np.count_nonzero(self.present))} samples)"
        )

    # ------------------------------------------------------------------ markers

    def index(self, marker: str) -> int:
        """Column of a marker id."""
        try:
            return self.marker_ids.index(marker)
        except ValueError:
            shown = list(self.marker_ids[:10]) + (["..."] if self.n_markers > 10 else [])
            raise KeyError(f"no marker {marker!r} (markers: {shown})") from None

    def marker(self, name: str) -> F8:
        """(F, 3) float64 positions of one marker, metres (a read-only view)."""
        return self.positions[:, self.index(name)]

    def select_markers(self, ids: Iterable[str]) -> Trajectories:
        """The named markers, in the order given."""
        ids = tuple(ids)
        cols = [self.index(i) for i in ids]
        if len(set(cols)) != len(cols):
            raise ValueError(f"select_markers: repeated ids in {list(ids)}")
        return self._trusted(
            positions=self.positions[:, cols],
            marker_ids=ids,
            status=self.status[:, cols],
            residual_px=self.residual_px[:, cols],
            residual_mm=self.residual_mm[:, cols],
            n_cameras=self.n_cameras[:, cols],
            labelled=self.labelled[cols],
        )

    def rename(self, mapping: Mapping[str, str], *, mark_labelled: bool = True) -> Trajectories:
        """Rename markers (``{old: new}``); renamed markers become ``labelled`` unless told not to.

        Raises
        ------
        KeyError
            If an old id is not a marker.
        ValueError
            If the new ids are not unique.
        """
        for old in mapping:
            self.index(old)
        ids = tuple(mapping.get(i, i) for i in self.marker_ids)
        ids = check_names(ids, "marker_ids after rename")
        lab = self.labelled.copy()
        if mark_labelled:
            for old in mapping:
                lab[self.index(old)] = True
        return self._trusted(marker_ids=ids, labelled=lab)

    def segments(self, marker: str) -> list[tuple[int, int]]:
        """Contiguous runs where the marker is not MISSING.

        Returns
        -------
        list of (start, stop)
            Take frame numbers, half-open; ``slice_frames(start, stop)`` gives a run.
        """
        present = self.status[:, self.index(marker)] != Status.MISSING
        edges = np.diff(np.concatenate([[0], present.astype(np.int8), [0]]))
        starts = np.flatnonzero(edges == 1) + self.first_frame
        stops = np.flatnonzero(edges == -1) + self.first_frame
        return list(zip(starts.tolist(), stops.tolist(), strict=True))

    def slice_frames(self, start: int | None = None, stop: int | None = None) -> Trajectories:
        """Frames ``start <= frame < stop`` (take frame numbers), clipped to the covered range."""
        lo = self.first_frame if start is None else int(start)
        hi = self.first_frame + self.n_frames if stop is None else int(stop)
        a = min(max(lo - self.first_frame, 0), self.n_frames)
        b = min(max(hi - self.first_frame, a), self.n_frames)
        return self._trusted(
            positions=self.positions[a:b],
            status=self.status[a:b],
            residual_px=self.residual_px[a:b],
            residual_mm=self.residual_mm[a:b],
            n_cameras=self.n_cameras[a:b],
            first_frame=self.first_frame + a,
        )

    def row_of_frame(self, frame: int) -> int:
        """Row of a take frame number (``frame - first_frame``); out of range is an IndexError."""
        row = int(frame) - self.first_frame
        if not 0 <= row < self.n_frames:
            raise IndexError(
                f"frame {frame} outside {self.first_frame}..{self.first_frame + self.n_frames - 1}"
            )
        return row

    def count_by_status(self) -> dict[str, int]:
        """Number of samples of each status, by status name."""
        counts = np.bincount(self.status.ravel(), minlength=_N_STATUS)
        return {s.name: int(counts[s]) for s in Status}

    # ------------------------------------------------------------------ files

    def save(self, path: str | Path, *, compress: bool = True) -> Path:
        """Write to an NPZ file (atomically); returns the path.

        Layout (format version :data:`TRAJECTORIES_FORMAT_VERSION`):
        ``opticap_format = "trajectories"``, ``format_version``, ``metadata``
        (JSON string), ``positions``, ``status``, ``residual_px``, ``residual_mm``,
        ``n_cameras``,
        ``marker_ids`` (M,) str, ``labelled`` (M,) bool, ``frame_rate`` () f8,
        ``first_frame`` () i8.
        """
        arrays: dict[str, NDArray[Any]] = {
            "positions": self.positions,
            "status": self.status,
            "residual_px": self.residual_px,
            "residual_mm": self.residual_mm,
            "n_cameras": self.n_cameras,
            "marker_ids": np.asarray(self.marker_ids, dtype=str),
            "labelled": self.labelled,
            "frame_rate": np.array(self.frame_rate, dtype=np.float64),
            "first_frame": np.array(self.first_frame, dtype=np.int64),
        }
        return save_npz(
            path,
            "trajectories",
            TRAJECTORIES_FORMAT_VERSION,
            arrays,
            self.metadata,
            compress=compress,
        )

    @classmethod
    def load(cls, path: str | Path) -> Trajectories:
        """Read a file written by :meth:`save`.

        Raises
        ------
        DataFileError
            Naming the file and, where one is at fault, the array.
        """
        arrays, _version, metadata = load_npz(path, "trajectories", TRAJECTORIES_FORMAT_VERSION)
        ids = npz_names(arrays, "marker_ids", path)
        values: dict[str, Any] = {
            key: npz_column(arrays, key, path)
            for key in ("positions", "status", "residual_px", "n_cameras", "labelled")
        }
        if "residual_mm" in arrays:  # absent from files written before it existed
            values["residual_mm"] = npz_column(arrays, "residual_mm", path)
        for key in ("frame_rate", "first_frame"):
            v = npz_column(arrays, key, path)
            if v.shape != () or v.dtype.kind not in ("f" if key == "frame_rate" else "iu"):
                raise DataFileError(
                    f"column {key!r}: expected a single number, got {v.dtype} {v.shape}", path
                )
            values[key] = v[()].item()
        return build_from_file(cls, path, **values, marker_ids=ids, metadata=metadata)

    def to_csv(self, path: str | Path, *, include_missing: bool = False, units: str = "m") -> Path:
        """Write the tidy long CSV, one line per sample, atomically.

        Columns ``frame,time_s,marker,x,y,z,residual_px,residual_mm,n_cameras,status``:
        frame-major, markers in column order; x, y, z in ``units`` (``"m"`` or
        ``"mm"``); ``status`` the :class:`Status` name; NaN an empty field.
        MISSING samples are left out unless ``include_missing``. Gzip-compressed
        when the name ends in ``.gz``.
        """
        scale = _length_scale(units)
        header = (
            "frame", "time_s", "marker", "x", "y", "z",
            "residual_px", "residual_mm", "n_cameras", "status",
        )  # fmt: skip
        ids = np.asarray(self.marker_ids, dtype=str)

        def chunks() -> Iterator[str]:
            yield ",".join(header) + "\n"
            for a in range(0, self.n_frames, TEXT_CHUNK_FRAMES):
                lo = self.first_frame + a
                part = self.slice_frames(lo, lo + TEXT_CHUNK_FRAMES)
                f, m = part.status.shape
                keep = np.ones((f, m), dtype=bool) if include_missing else part.present
                rows, cols = np.nonzero(keep)
                if not len(rows):
                    continue
                frames = rows + part.first_frame
                xyz = part.positions[rows, cols] * scale
                columns = [
                    frames.astype(str).tolist(),
                    format_floats(frames / self.frame_rate),
                    ids[cols].tolist(),
                    format_floats(xyz[:, 0]),
                    format_floats(xyz[:, 1]),
                    format_floats(xyz[:, 2]),
                    format_floats(part.residual_px[rows, cols]),
                    format_floats(part.residual_mm[rows, cols]),
                    part.n_cameras[rows, cols].astype(str).tolist(),
                    _STATUS_NAMES[part.status[rows, cols]].tolist(),
                ]
                yield csv_text(header, columns).split("\n", 1)[1]

        return write_text_chunks(path, chunks())

    def to_wide_csv(self, path: str | Path, *, units: str = "m") -> Path:
        """Write the wide CSV, one line per frame, atomically.

        Columns ``frame,time_s`` then ``<id>_x,<id>_y,<id>_z`` per marker in
        column order, in ``units`` (``"m"`` or ``"mm"``); a MISSING sample is
        three empty fields. Gzip-compressed when the name ends in ``.gz``.
        """
        scale = _length_scale(units)
        header = ["frame", "time_s"] + [f"{i}_{a}" for i in self.marker_ids for a in "xyz"]

        def chunks() -> Iterator[str]:
            yield csv_text(header, [[] for _ in header])
            for a in range(0, self.n_frames, TEXT_CHUNK_FRAMES):
                lo = self.first_frame + a
                part = self.slice_frames(lo, lo + TEXT_CHUNK_FRAMES)
                xyz = (part.positions * scale).reshape(part.n_frames, 3 * part.n_markers)
                columns = [part.frames.astype(str).tolist(), format_floats(part.times_s)]
                columns += [format_floats(xyz[:, k]) for k in range(xyz.shape[1])]
                yield csv_text(header, columns).split("\n", 1)[1]

        return write_text_chunks(path, chunks())
