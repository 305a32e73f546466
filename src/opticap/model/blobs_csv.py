"""Reading centroid CSV files a block at a time, for :meth:`opticap.model.blobs.Blobs.from_csv`,
:meth:`~opticap.model.blobs.Blobs.iter_csv` and :meth:`~opticap.model.blobs.Blobs.scan_csv`.

The columns (:data:`CSV_COLUMNS`: ``frame, camera, x, y`` required), how a file
is checked (numbers, frames, cameras; one clear error naming the file and the
line), and the blocks it is read in (:data:`CSV_BLOCK_LINES` lines), so that a
long take's file is never held whole.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import gzip
import io
import itertools
import logging
import zlib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

from opticap.errors import DataFileError
from opticap.fileio import natural_key
from opticap.model.arrays import I2
from opticap.model.blob_flags import KNOWN_BLOB_FLAGS
from opticap.model.table import check_names
from opticap.progress import ProgressCallback

__all__ = ["CSV_BLOCK_LINES", "CSV_COLUMNS", "CSV_DEFAULT", "CSV_REQUIRED", "CsvReader", "CsvScan"]

logger = logging.getLogger(__name__)

#: Columns that :meth:`Blobs.from_csv` reads and :meth:`Blobs.to_csv` can write.
CSV_COLUMNS = ("frame", "camera", "x", "y", "area", "xu", "yu", "count", "flags")
CSV_REQUIRED = ("frame", "camera", "x", "y")
CSV_DEFAULT = ("frame", "camera", "x", "y", "area")


#: Data lines parsed at a time by :meth:`Blobs.from_csv`.
CSV_BLOCK_LINES = 100_000
_CSV_OPTIONAL = ("area", "xu", "yu", "count", "flags")


@dataclasses.dataclass(frozen=True)
class CsvScan:
    """A centroid CSV file at a glance (:meth:`Blobs.scan_csv`).

    Attributes
    ----------
    camera_names : tuple of str
        The cameras named, in natural order.
    n_rows : int
    first_frame, last_frame : int
        -1 for a file without rows.
    streamable : bool
        Whether :meth:`Blobs.iter_csv` can read it (each block's frames after
        every earlier block's).
    """

    camera_names: tuple[str, ...]
    n_rows: int
    first_frame: int
    last_frame: int
    streamable: bool


class CsvReader:
    """The checked blocks of a centroid CSV file (:meth:`Blobs.from_csv`), in file order.

    Each block is a dict of columns; its ``camera`` column holds codes of the
    camera fields as written (:attr:`raw_code`), turned into a table's camera
    indices by :meth:`camera_lut`.
    """

    def __init__(self, path: Path, progress: ProgressCallback | None = None) -> None:
        self.path = path
        self.progress = progress  # (bytes of the file read, its size) after each block
        self.header: list[str] = []
        self.raw_code: dict[str, int] = {}  # camera field as written -> code
        self.raw_line: dict[str, int] = {}  # ... and the first file line holding it
        self.line_of: Callable[[int], int] = lambda i: i + 2

    @property
    def keys(self) -> list[str]:
        """The columns of every block."""
        header = self.header
        keys = ["frame", "x", "y", "camera", *(k for k in _CSV_OPTIONAL if k in header)]
        if "xu" in header or "yu" in header:
            keys = [*keys, *(k for k in ("xu", "yu") if k not in keys)]
        return keys

    def blocks(self, scan: bool = False) -> Iterator[dict[str, NDArray[Any]]]:
        """The blocks in file order; with ``scan``, only their frame and camera columns
        (the other fields unread and unchecked)."""
        path = self.path
        with _csv_lines(path) as (lines, tell):
            size = path.stat().st_size
            first = next(lines, None)
            if first is None or not first.strip():
                raise DataFileError("empty file (expected a header line frame,camera,x,y)", path)
            header = [h.strip() for h in next(csv.reader([first]))]
            for name in CSV_REQUIRED:
                if name not in header:
                    raise DataFileError(
                        f"line 1: header lacks column {name!r} (header: {','.join(header)})", path
                    )
            dup = sorted({h for h in header if header.count(h) > 1})
            if dup:
                raise DataFileError(f"line 1: repeated column(s) {dup} in the header", path)
            unknown = [h for h in header if h not in CSV_COLUMNS]
            if unknown:
                logger.warning("%s: ignoring unknown column(s) %s", path, unknown)
            self.header = header
            # Blocks of lines, so that a long take's text and fields are never all
            # held at once: only the arrays they become.
            line_no = 2
            while block := list(itertools.islice(lines, CSV_BLOCK_LINES)):
                columns, self.line_of = _split_csv(block, len(header), path, line_no)
                line_no += len(block)
                col = {name: columns[i] for i, name in enumerate(header)}
                data = _parse_csv_block(col, self.line_of, path, scan)
                raw = col["camera"]
                for v in dict.fromkeys(raw):
                    if v not in self.raw_code:
                        self.raw_code[v] = len(self.raw_code)
                        self.raw_line[v] = self.line_of(raw.index(v))
                data["camera"] = np.fromiter(
                    map(self.raw_code.__getitem__, raw), np.int64, len(raw)
                )
                if self.progress is not None:
                    self.progress("scan", tell(), size)
                yield data if scan else {k: data[k] for k in self.keys}

    def _names(self) -> dict[str, str]:
        stripped = {s: s.strip() for s in self.raw_code}
        for s, name in stripped.items():
            if not name:
                raise DataFileError(
                    f"line {self.raw_line[s]}, column 'camera': empty camera name", self.path
                )
        return stripped

    def camera_order(self, camera_names: Sequence[str] | None) -> tuple[str, ...]:
        """``camera_names`` checked, or the names seen so far in natural order."""
        if camera_names is None:
            return tuple(sorted(set(self._names().values()), key=natural_key))
        return check_names(camera_names, "camera_names")

    def camera_lut(self, order: Sequence[str]) -> I2:
        """Camera index in ``order`` of each raw code seen so far; a camera not in
        ``order`` is a :class:`DataFileError` naming its first line."""
        index = {name: i for i, name in enumerate(order)}
        stripped = self._names()
        for s, name in stripped.items():
            if name not in index:
                raise DataFileError(
                    f"line {self.raw_line[s]}, column 'camera': camera {name!r} is not in "
                    f"camera_names {list(order)}",
                    self.path,
                )
        return np.array([index[stripped[s]] for s in self.raw_code], dtype=np.int16)


@contextlib.contextmanager
def _csv_lines(path: Path) -> Iterator[tuple[Iterator[str], Callable[[], int]]]:
    """The file's lines without their ends, gunzipped when it is gzip (by content), and
    a function giving the bytes of the file read so far; a missing, unreadable, broken
    or non-UTF-8 file is a :class:`DataFileError`."""
    try:
        raw = path.open("rb")
    except FileNotFoundError:
        raise DataFileError("file not found", path) from None
    except OSError as exc:
        raise DataFileError(f"cannot read: {exc.strerror or exc}", path) from None
    try:
        with raw:
            gz = raw.read(2) == b"\x1f\x8b"
            raw.seek(0)
            binary: Any = gzip.GzipFile(fileobj=raw, mode="rb") if gz else raw
            with io.TextIOWrapper(binary, encoding="utf-8-sig", newline="") as f:
                yield _read_lines(f), raw.tell
    except UnicodeDecodeError as exc:
        raise DataFileError(f"not UTF-8 text (byte {exc.start})", path) from None
    except (EOFError, gzip.BadGzipFile, zlib.error) as exc:
        raise DataFileError(f"broken gzip file: {exc}", path) from None
    except OSError as exc:
        raise DataFileError(f"cannot read: {exc.strerror or exc}", path) from None


def _read_lines(f: IO[str]) -> Iterator[str]:
    """The lines of a text file opened with ``newline=""``, without their ``\n`` or
    ``\r\n`` ends: split from megabyte reads (a line at a time through the text
    layer cost more than parsing them)."""
    rest = ""
    while chunk := f.read(1 << 20):
        chunk = rest + chunk
        cut = chunk.rfind("\n")
        if cut < 0:
            rest = chunk
            continue
        body, rest = chunk[:cut], chunk[cut + 1 :]
        if "\r" in body:
            yield from [line.rstrip("\r") for line in body.split("\n")]
        else:
            yield from body.split("\n")
    if rest:
        yield rest.rstrip("\r")


def _parse_csv_block(
    col: dict[str, list[str]], line_of: Callable[[int], int], path: Path, scan: bool = False
) -> dict[str, NDArray[Any]]:
    """The numeric columns of one block of CSV rows, checked (see :meth:`Blobs.from_csv`);
    with ``scan``, the frame column only."""
    n = len(col["frame"])

    def parse(
        name: str,
        conv: Callable[[str], Any],
        dtype: DTypeLike,
        kind: str,
        empty_is_nan: bool = False,
    ) -> NDArray[Any]:
        values = col[name]
        if empty_is_nan and "" in values:
            values = ["nan" if not v else v for v in values]
        try:
            return np.fromiter(map(conv, values), dtype=dtype, count=n)
        except (ValueError, OverflowError, TypeError):
            pass
        for i, v in enumerate(values):
            try:
                np.array(conv(v), dtype=dtype)
            except (ValueError, OverflowError, TypeError):
                what = "empty" if not v.strip() else f"{v!r} is not {kind}"
                raise DataFileError(f"line {line_of(i)}, column {name!r}: {what}", path) from None
        raise DataFileError(f"column {name!r}: cannot be read", path)  # pragma: no cover

    frame = parse("frame", int, np.int64, "an integer")
    if n and frame.min() < 0:
        i = int(np.flatnonzero(frame < 0)[0])
        raise DataFileError(f"line {line_of(i)}, column 'frame': negative frame {frame[i]}", path)
    data: dict[str, NDArray[Any]] = {"frame": frame}
    if scan:
        return data
    for name in ("x", "y"):
        v = parse(name, float, np.float64, "a number")
        if not np.all(np.isfinite(v)):
            i = int(np.flatnonzero(~np.isfinite(v))[0])
            raise DataFileError(
                f"line {line_of(i)}, column {name!r}: {col[name][i]!r} is not finite", path
            )
        data[name] = v
    for name in ("area", "xu", "yu"):
        if name in col:
            v = parse(name, float, np.float64, "a number", empty_is_nan=True)
            if np.any(np.isinf(v)):
                i = int(np.flatnonzero(np.isinf(v))[0])
                raise DataFileError(f"line {line_of(i)}, column {name!r}: infinite", path)
            data[name] = v
    if "area" in data and np.any(data["area"] < 0):
        i = int(np.flatnonzero(data["area"] < 0)[0])
        raise DataFileError(f"line {line_of(i)}, column 'area': negative area", path)
    for name, top in (("count", 255), ("flags", KNOWN_BLOB_FLAGS)):
        if name in col:
            v = parse(name, int, np.int64, "an integer")
            bad = (v < 0) | (v > top) if name == "count" else (v < 0) | ((v & ~top) != 0)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise DataFileError(
                    f"line {line_of(i)}, column {name!r}: invalid value {v[i]}", path
                )
            data[name] = v
    if "xu" in data or "yu" in data:
        xu = data.setdefault("xu", np.full(n, np.nan))
        yu = data.setdefault("yu", np.full(n, np.nan))
        if np.any(np.isnan(xu) != np.isnan(yu)):
            i = int(np.flatnonzero(np.isnan(xu) != np.isnan(yu))[0])
            raise DataFileError(
                f"line {line_of(i)}, column 'yu': xu and yu must both be given or both empty", path
            )
    return data


def _split_csv(
    body: list[str], n_cols: int, path: Path, first_line: int = 2
) -> tuple[list[list[str]], Callable[[int], int]]:
    """Split data lines (file lines ``first_line``...) into columns of strings.

    Returns the columns and a function from data row number to file line number.
    Blank lines are skipped. Fast path: plain ``str.split`` when no field is quoted.
    """
    line_numbers: list[int] | None = None
    if "" in body:
        keep = [i for i, s in enumerate(body) if s]
        line_numbers = [i + first_line for i in keep]
        body = [body[i] for i in keep]

    def line_of(i: int) -> int:
        return line_numbers[i] if line_numbers is not None else i + first_line

    if not body:
        return [[] for _ in range(n_cols)], line_of
    joined = ",".join(body)
    if '"' not in joined:
        fields = joined.split(",")
        if len(fields) == n_cols * len(body):
            # An equal total does not prove that every line has n_cols fields: count per line.
            counts = list(map(str.count, body, itertools.repeat(",", len(body))))
            if counts.count(n_cols - 1) == len(counts):
                return [fields[k::n_cols] for k in range(n_cols)], line_of
        for i, s in enumerate(body):
            got = s.count(",") + 1
            if got != n_cols:
                raise DataFileError(f"line {line_of(i)}: expected {n_cols} fields, got {got}", path)
    rows = list(csv.reader(body))
    for i, r in enumerate(rows):
        if len(r) != n_cols:
            raise DataFileError(f"line {line_of(i)}: expected {n_cols} fields, got {len(r)}", path)
    return [list(c) for c in zip(*rows, strict=True)], line_of
