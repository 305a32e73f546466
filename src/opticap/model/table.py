"""Columnar tables sorted by frame: the skeleton that :class:`~opticap.model.blobs.Blobs` and
:class:`~opticap.model.points.Points` declare their columns on, and the checks their
constructors share.

A table lists its row-aligned arrays in ``_COLUMNS`` (first axis = rows) and its
other attributes in ``_ATTRIBUTES``; :class:`FrameTable` gives it row ranges per
frame, selection, slicing by frame, joining, replacing, NPZ files and
immutability. Columns are read-only arrays; building a table validates them once
(:func:`frame_column`, :func:`as_int_column`, :func:`as_float_column`,
:func:`check_non_negative`, :func:`check_flags`, :func:`check_names`,
:func:`check_metadata`).
"""

from __future__ import annotations

import enum
import functools
import json
import operator
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, Self, TypeVar

import numpy as np
from numpy.typing import ArrayLike, DTypeLike, NDArray

from opticap.errors import DataFileError
from opticap.fileio import json_default, load_npz, npz_column, npz_names, save_npz
from opticap.model.arrays import I8, IP

__all__ = [
    "FrameIndex",
    "FrameTable",
    "as_float_column",
    "as_int_column",
    "build_from_file",
    "check_flags",
    "check_metadata",
    "check_names",
    "check_non_negative",
    "frame_camera_sorted",
    "frame_column",
    "readonly",
    "replaced",
]

_T = TypeVar("_T")


class FrameIndex:
    """Row ranges of each frame in a table sorted by frame.

    Built once in O(rows); looking up a frame is a binary search and iterating
    all frames is O(frames).

    Parameters
    ----------
    frame : (N,) int64
        The frame column, sorted ascending.

    Attributes
    ----------
    frames : (K,) int64
        The frame numbers that have rows, ascending.
    starts, stops : (K,) int64
        Rows ``starts[k]:stops[k]`` belong to ``frames[k]``.
    """

    def __init__(self, frame: I8) -> None:
        frame = np.asarray(frame, dtype=np.int64)
        if frame.ndim != 1:
            raise ValueError(f"frame: expected a 1-D array, got shape {frame.shape}")
        if len(frame) > 1 and np.any(frame[1:] < frame[:-1]):
            raise ValueError("frame: must be sorted ascending")
        change = np.flatnonzero(frame[1:] != frame[:-1]) + 1
        starts = (
            np.concatenate([[0], change]).astype(np.int64) if len(frame) else np.zeros(0, np.int64)
        )
        stops = np.concatenate([change, [len(frame)]]).astype(np.int64) if len(frame) else starts
        self._frame = frame
        self.frames: I8 = frame[starts]
        self.starts: I8 = starts
        self.stops: I8 = stops
        for a in (self.frames, self.starts, self.stops):
            a.setflags(write=False)

    def __len__(self) -> int:
        return len(self.frames)

    def __contains__(self, frame: object) -> bool:
        if not isinstance(frame, int | np.integer):
            return False
        i = int(np.searchsorted(self.frames, frame))
        return i < len(self.frames) and int(self.frames[i]) == int(frame)

    def rows(self, frame: int) -> slice:
        """The rows of one frame (an empty slice at the right place if it has none)."""
        lo = int(np.searchsorted(self._frame, frame, side="left"))
        hi = int(np.searchsorted(self._frame, frame, side="right"))
        return slice(lo, hi)

    def rows_between(self, start: int, stop: int) -> slice:
        """The rows of frames ``start <= frame < stop``."""
        lo = int(np.searchsorted(self._frame, start, side="left"))
        hi = int(np.searchsorted(self._frame, stop, side="left"))
        return slice(lo, max(lo, hi))

    def __iter__(self) -> Iterator[tuple[int, slice]]:
        """Yield ``(frame, rows)`` for every frame that has rows, ascending."""
        for f, a, b in zip(
            self.frames.tolist(), self.starts.tolist(), self.stops.tolist(), strict=True
        ):
            yield f, slice(a, b)


def check_metadata(metadata: Mapping[str, Any] | None) -> dict[str, Any]:
    """A plain-JSON copy of a metadata mapping (NumPy scalars and arrays become numbers, lists)."""
    if metadata is None:
        return {}
    if not isinstance(metadata, Mapping):
        raise TypeError(f"metadata: expected a mapping, got {type(metadata).__name__}")
    for key in metadata:
        if not isinstance(key, str):
            raise TypeError(f"metadata: keys must be strings, got {key!r}")
    try:
        out: dict[str, Any] = json.loads(json.dumps(dict(metadata), default=json_default))
    except (TypeError, ValueError) as exc:
        raise TypeError(f"metadata: must be JSON-serialisable: {exc}") from None
    return out


def check_names(names: Iterable[str], what: str) -> tuple[str, ...]:
    if isinstance(names, str):
        raise TypeError(f"{what}: expected a sequence of names, got the string {names!r}")
    out = tuple(names)
    for name in out:
        if not isinstance(name, str) or not name:
            raise ValueError(f"{what}: names must be non-empty strings, got {name!r}")
    if len(set(out)) != len(out):
        dup = sorted({n for n in out if out.count(n) > 1})
        raise ValueError(f"{what}: names must be unique, repeated: {dup}")
    return out


def as_int_column(
    name: str, value: ArrayLike, dtype: DTypeLike, n: int | None, ndim: int = 1
) -> NDArray[Any]:
    """Validate and copy an integer column; floats are accepted if they hold whole numbers."""
    arr = np.asarray(value)
    if arr.ndim != ndim:
        raise ValueError(f"column {name!r}: expected {ndim} dimension(s), got shape {arr.shape}")
    if n is not None and len(arr) != n:
        raise ValueError(f"column {name!r}: has {len(arr)} rows, expected {n}")
    info = np.iinfo(dtype)
    if arr.size:
        if arr.dtype.kind == "f":
            if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
                raise ValueError(
                    f"column {name!r}: expected whole numbers, got non-integral values"
                )
        elif arr.dtype.kind not in "iu":
            raise ValueError(f"column {name!r}: expected integers, got dtype {arr.dtype}")
        lo, hi = arr.min(), arr.max()
        if lo < info.min or hi > info.max:
            raise ValueError(
                f"column {name!r}: values {lo}..{hi} do not fit {np.dtype(dtype).name}"
            )
    out = np.array(arr, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def as_float_column(
    name: str,
    value: ArrayLike,
    dtype: DTypeLike,
    n: int | None,
    shape_tail: tuple[int, ...] = (),
    *,
    finite: bool = False,
) -> NDArray[Any]:
    """Validate and copy a float column; NaN allowed (unless ``finite``), infinity never."""
    arr = np.asarray(value)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = ("N", *shape_tail)
        raise ValueError(f"column {name!r}: expected shape {want}, got {arr.shape}")
    if n is not None and len(arr) != n:
        raise ValueError(f"column {name!r}: has {len(arr)} rows, expected {n}")
    if arr.size and arr.dtype.kind not in "iuf":
        raise ValueError(f"column {name!r}: expected numbers, got dtype {arr.dtype}")
    out = np.array(arr, dtype=dtype, copy=True)
    if out.size:
        if finite and not np.all(np.isfinite(out)):
            bad = int(np.flatnonzero(~np.isfinite(out.reshape(len(out), -1)).all(axis=1))[0])
            raise ValueError(f"column {name!r}: row {bad} is not finite (NaN or infinite)")
        if np.any(np.isinf(out)):
            bad = int(np.flatnonzero(np.isinf(out.reshape(len(out), -1)).any(axis=1))[0])
            raise ValueError(f"column {name!r}: row {bad} is infinite")
    out.setflags(write=False)
    return out


def frame_column(value: ArrayLike) -> I8:
    """Validate and copy a ``frame`` column: (N,) whole numbers >= 0, as int64."""
    frame = as_int_column("frame", value, np.int64, None)
    if len(frame) and frame.min() < 0:
        bad = int(np.flatnonzero(frame < 0)[0])
        raise ValueError(f"column 'frame': row {bad} is negative ({frame[bad]})")
    return frame


def check_non_negative(name: str, column: NDArray[Any]) -> None:
    """Raise a ValueError naming the first row of ``column`` below zero (NaN passes)."""
    if np.any(column < 0):
        bad = int(np.flatnonzero(column < 0)[0])
        raise ValueError(f"column {name!r}: row {bad} is negative")


def check_flags(flags: NDArray[Any], known: type[enum.IntFlag]) -> None:
    """Raise a ValueError if a row of the ``flags`` column sets a bit that ``known`` lacks."""
    mask = int(functools.reduce(operator.or_, known))
    unknown = int(np.bitwise_or.reduce(flags)) & ~mask if len(flags) else 0
    if unknown:
        bits = ", ".join(str(int(flag)) for flag in known)
        raise ValueError(
            f"column 'flags': unknown bits 0x{unknown:02x} ({known.__name__} has {bits})"
        )


def replaced(values: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` updated by ``changes``, for a ``replace()``; a change of a field that is
    not in ``values`` is a TypeError."""
    unknown = set(changes) - set(values)
    if unknown:
        raise TypeError(f"replace: unknown field(s) {sorted(unknown)}")
    return {**values, **changes}


def build_from_file(build: Callable[..., _T], path: str | Path, /, **values: Any) -> _T:
    """``build(**values)`` for values read from ``path``: a ValueError or TypeError
    becomes a :class:`~opticap.errors.DataFileError` naming the file."""
    try:
        return build(**values)
    except (ValueError, TypeError) as exc:
        raise DataFileError(str(exc), path) from None


def readonly(a: NDArray[Any]) -> NDArray[Any]:
    a.setflags(write=False)
    return a


def frame_camera_sorted(frame: I8, camera: NDArray[Any]) -> bool:
    if len(frame) < 2:
        return True
    df = np.diff(frame)
    dc = np.diff(camera.astype(np.int64))
    return bool(np.all((df > 0) | ((df == 0) & (dc >= 0))))


class FrameTable:
    """Shared behaviour of columnar tables sorted by a ``frame`` column.

    Subclasses list their row-aligned arrays in ``_COLUMNS`` (first axis = rows)
    and their other attributes in ``_ATTRIBUTES``, name what their rows are in
    ``_KIND`` (the ``opticap_format`` of their NPZ files, and the noun of messages)
    with the NPZ layout's ``_FORMAT_VERSION``, name in ``_CAMERA_COLUMN`` the column
    that refers to ``camera_names`` by position, and give :meth:`empty`,
    :meth:`_remap_cameras` and (if they keep more than frame order) :meth:`_sort_order`.
    """

    _COLUMNS: ClassVar[tuple[str, ...]] = ()
    _ATTRIBUTES: ClassVar[tuple[str, ...]] = ("camera_names", "metadata")
    _KIND: ClassVar[str] = ""
    _FORMAT_VERSION: ClassVar[int] = 0
    _CAMERA_COLUMN: ClassVar[str] = ""
    frame: I8
    camera_names: tuple[str, ...]
    metadata: dict[str, Any]

    @classmethod
    def empty(cls, camera_names: Sequence[str], metadata: Mapping[str, Any] | None = None) -> Self:
        """A table with no rows (every column of length 0, dtypes kept)."""
        raise NotImplementedError  # pragma: no cover - every table has its own

    def _remap_cameras(self, index: Sequence[int], n_cameras: int) -> NDArray[Any]:
        """The ``_CAMERA_COLUMN`` for a camera order of ``n_cameras`` names in which
        camera ``c`` of this table is camera ``index[c]``."""
        raise NotImplementedError  # pragma: no cover - every table has its own

    @classmethod
    def _sort_order(cls, values: Mapping[str, NDArray[Any]]) -> IP | None:
        """The stable row order that sorts ``values`` by frame; None if they are sorted."""
        frame = values["frame"]
        if len(frame) > 1 and np.any(frame[1:] < frame[:-1]):
            return np.argsort(frame, kind="stable")
        return None

    @classmethod
    def _in_order(cls, values: dict[str, Any]) -> dict[str, Any]:
        """``values`` with the columns in the table's row order (:meth:`_sort_order`), read-only."""
        order = cls._sort_order(values)
        for key in cls._COLUMNS:
            values[key] = readonly(values[key] if order is None else values[key][order])
        return values

    @classmethod
    def _concat(cls, tables: Iterable[Self], camera_names: Sequence[str] | None) -> Self:
        """Join tables, matching cameras by name: what the tables' ``concat`` does."""
        tables = list(tables)
        for t in tables:
            if not isinstance(t, cls):
                raise TypeError(f"concat takes {cls.__name__} tables, got {type(t).__name__}")
        if camera_names is None:
            if not tables:
                raise ValueError("concat: no tables and no camera_names")
            seen: dict[str, None] = {}
            for t in tables:
                seen.update(dict.fromkeys(t.camera_names))
            names = tuple(seen)
        else:
            names = check_names(camera_names, "camera_names")
        if not tables:
            return cls.empty(names)
        lut = {name: i for i, name in enumerate(names)}
        remapped = []
        for t in tables:
            missing = [n for n in t.camera_names if n not in lut]
            if missing:
                raise ValueError(f"camera_names: lacks {missing[0]!r} of a table being joined")
            remapped.append(t._remap_cameras([lut[n] for n in t.camera_names], len(names)))
        values: dict[str, Any] = {
            key: np.concatenate([getattr(t, key) for t in tables])
            for key in cls._COLUMNS
            if key != cls._CAMERA_COLUMN
        }
        values[cls._CAMERA_COLUMN] = np.concatenate(remapped)
        values = cls._in_order(values)
        return cls._trusted(**values, camera_names=names, metadata=dict(tables[0].metadata))

    def replace(self, **changes: Any) -> Self:
        """A copy with some columns or attributes replaced (validated again)."""
        return type(self)(**replaced(self._values(), changes))

    def camera_index(self, name: str) -> int:
        """Index of a camera name in ``camera_names``."""
        try:
            return self.camera_names.index(name)
        except ValueError:
            raise ValueError(
                f"no camera {name!r} in the {self._KIND} (cameras: {list(self.camera_names)})"
            ) from None

    def save(self, path: str | Path, *, compress: bool = True) -> Path:
        """Write the table to an NPZ file (atomically); returns the path.

        Layout: ``opticap_format`` (the kind: ``"blobs"``, ``"points"``),
        ``format_version`` (:data:`~opticap.model.blobs.BLOBS_FORMAT_VERSION`,
        :data:`~opticap.model.points.POINTS_FORMAT_VERSION`), ``metadata`` (JSON
        string), ``camera_names`` (C,) str, and one array per column.
        """
        arrays = {key: getattr(self, key) for key in self._COLUMNS}
        arrays["camera_names"] = np.asarray(self.camera_names, dtype=str)
        return save_npz(
            path, self._KIND, self._FORMAT_VERSION, arrays, self.metadata, compress=compress
        )

    @classmethod
    def load(cls, path: str | Path) -> Self:
        """Read a table written by :meth:`save`.

        Raises
        ------
        DataFileError
            Naming the file and, where one is at fault, the column.
        """
        arrays, _version, metadata = load_npz(path, cls._KIND, cls._FORMAT_VERSION)
        names = npz_names(arrays, "camera_names", path)
        cols = {key: npz_column(arrays, key, path) for key in cls._COLUMNS}
        return build_from_file(cls, path, **cols, camera_names=names, metadata=metadata)

    @classmethod
    def _trusted(cls, **values: Any) -> Self:
        """Build without validation from read-only arrays that already satisfy the invariants."""
        obj = cls.__new__(cls)
        for key in (*cls._COLUMNS, *cls._ATTRIBUTES):
            object.__setattr__(obj, key, values[key])
        return obj

    def _values(self) -> dict[str, Any]:
        return {key: getattr(self, key) for key in (*self._COLUMNS, *self._ATTRIBUTES)}

    def _take(self, index: slice | NDArray[Any]) -> Self:
        values = self._values()
        for key in self._COLUMNS:
            values[key] = readonly(np.asarray(values[key][index]))
        return self._trusted(**values)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable; use replace() or select()")

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def n_rows(self) -> int:
        """Number of rows."""
        return len(self.frame)

    @cached_property
    def frame_index(self) -> FrameIndex:
        """Row ranges per frame, built once (O(rows))."""
        return FrameIndex(self.frame)

    @property
    def frames(self) -> I8:
        """(K,) int64: the frame numbers that have rows, ascending."""
        return self.frame_index.frames

    def frame_rows(self, frame: int) -> slice:
        """The row range of one frame (empty if the frame has no rows)."""
        return self.frame_index.rows(int(frame))

    def frame_slices(self) -> Iterator[tuple[int, slice]]:
        """Yield ``(frame, rows)`` for every frame with rows; O(rows) for the whole take."""
        return iter(self.frame_index)

    def for_frame(self, frame: int) -> Self:
        """The rows of one frame, as a table (views, no copy)."""
        return self._take(self.frame_rows(frame))

    def for_frames(self, start: int, stop: int) -> Self:
        """The rows of frames ``start <= frame < stop``."""
        return self._take(self.frame_index.rows_between(int(start), int(stop)))

    def iter_frames(self) -> Iterator[tuple[int, Self]]:
        """Yield ``(frame, table of that frame)`` for every frame with rows."""
        for f, rows in self.frame_index:
            yield f, self._take(rows)

    def select(self, mask: ArrayLike) -> Self:
        """The rows where ``mask`` is true.

        Parameters
        ----------
        mask : (N,) bool, or integer row numbers
            Row numbers are turned into a mask, so the result keeps the table's
            order and holds each row once.
        """
        m = np.asarray(mask)
        n = len(self)
        if m.dtype == np.bool_:
            if m.shape != (n,):
                raise ValueError(f"mask: expected shape ({n},), got {m.shape}")
            return self._take(m)
        if m.size == 0:
            return self._take(np.zeros(n, dtype=bool))
        if m.dtype.kind not in "iu" or m.ndim != 1:
            raise TypeError(
                f"mask: expected a boolean mask or 1-D row numbers, got {m.dtype} {m.shape}"
            )
        if m.min() < -n or m.max() >= n:
            raise IndexError(f"mask: row numbers must lie in [0, {n}), got {m.min()}..{m.max()}")
        keep = np.zeros(n, dtype=bool)
        keep[m] = True
        return self._take(keep)

    def __repr__(self) -> str:
        names = getattr(self, "camera_names", ())
        frames = self.frames
        span = f"frames {frames[0]}..{frames[-1]}" if len(frames) else "no frames"
        return (
            f"{type(self).__name__}({len(self)} rows, {len(frames)} frames, {span}, "
            f"cameras {list(names)})"
        )
