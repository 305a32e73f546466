"""Files written safely and read with clear errors: atomic writes, opticap NPZ, text and CSV.

Every file opticap writes goes through :func:`write_atomic`: a temporary name
in the same folder, then a rename, so an interrupted run never leaves a
half-written file. NPZ files carry their kind (``opticap_format``), a format
version and JSON metadata, and are read back with errors that name the file
and the column. TOML files are written by :func:`toml_text`, every array on one line.
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import io
import json
import math
import os
import re
import secrets
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from opticap.errors import DataFileError

__all__ = [
    "csv_text",
    "format_floats",
    "json_safe",
    "load_npz",
    "natural_key",
    "npz_column",
    "npz_names",
    "open_text",
    "save_npz",
    "toml_text",
    "write_atomic",
    "write_bytes",
    "write_text",
]


def json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def json_safe(value: Any) -> Any:
    """``value`` with plain JSON types only: NaN and infinities become None, arrays lists.

    Mappings get str keys; tuples become lists; NumPy scalars Python numbers;
    paths strings; anything else its ``str``.
    """
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def write_atomic(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file through a temporary name in the same folder and a rename.

    ``write`` gets the open binary file. An interrupted write leaves the old file
    (or none), never a half-written one.

    Raises
    ------
    DataFileError
        If the folder does not exist or is not writable.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise DataFileError(f"cannot write: {exc.strerror or exc}", path) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return path


def save_npz(
    path: str | Path,
    kind: str,
    version: int,
    arrays: Mapping[str, NDArray[Any]],
    metadata: Mapping[str, Any],
    *,
    compress: bool = True,
) -> Path:
    """Write an opticap NPZ file: ``arrays`` plus its kind, format version and metadata.

    ``metadata`` is stored as a JSON string. Written atomically (:func:`write_atomic`).
    """
    payload: dict[str, Any] = {
        "opticap_format": np.array(kind),
        "format_version": np.array(version, dtype=np.int64),
        "metadata": np.array(json.dumps(dict(metadata), default=json_default)),
    }
    payload.update(arrays)
    saver = np.savez_compressed if compress else np.savez

    def _write(f: IO[bytes]) -> None:
        saver(f, **payload)  # every entry is numeric or str: nothing is pickled

    return write_atomic(path, _write)


def load_npz(
    path: str | Path, kind: str, max_version: int
) -> tuple[dict[str, NDArray[Any]], int, dict[str, Any]]:
    """Read an opticap NPZ file of the given ``kind``; returns ``(arrays, version, metadata)``.

    Raises
    ------
    DataFileError
        If the file is missing, not an NPZ archive, not an opticap file of this
        kind, of a newer format version, or its metadata is not JSON.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError("file not found" if not path.exists() else "not a file", path)
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as exc:  # ValueError, OSError, EOFError, zipfile.BadZipFile, ...
        raise DataFileError(
            f"not an opticap {kind} file (not an NPZ archive: {exc})", path
        ) from None
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise DataFileError(f"not an opticap {kind} file (a single .npy array)", path)
    arrays: dict[str, NDArray[Any]] = {}
    with npz:
        for key in npz.files:
            try:
                arrays[key] = npz[key]
            except Exception as exc:  # object arrays, truncated members
                raise DataFileError(f"column {key!r}: cannot be read ({exc})", path) from None
    fmt = arrays.pop("opticap_format", None)
    if fmt is None or fmt.shape != () or fmt.dtype.kind != "U":
        raise DataFileError(f"not an opticap {kind} file (no 'opticap_format' entry)", path)
    if str(fmt[()]) != kind:
        raise DataFileError(f"is an opticap {str(fmt[()])!r} file, not a {kind} file", path)
    ver = arrays.pop("format_version", None)
    if ver is None or ver.shape != () or ver.dtype.kind not in "iu":
        raise DataFileError("column 'format_version': missing or not an integer", path)
    version = int(ver[()])
    if version > max_version:
        raise DataFileError(
            f"{kind} format version {version} is newer than this opticap reads "
            f"({max_version}); upgrade opticap",
            path,
        )
    if version < 1:
        raise DataFileError(f"column 'format_version': invalid version {version}", path)
    meta_arr = arrays.pop("metadata", None)
    metadata: dict[str, Any] = {}
    if meta_arr is not None:
        try:
            loaded = json.loads(str(meta_arr[()]))
        except (ValueError, IndexError):
            raise DataFileError("column 'metadata': not a JSON string", path) from None
        if not isinstance(loaded, dict):
            raise DataFileError("column 'metadata': not a JSON object", path)
        metadata = loaded
    return arrays, version, metadata


def npz_column(arrays: Mapping[str, NDArray[Any]], name: str, path: str | Path) -> NDArray[Any]:
    """One entry of a loaded NPZ file; a missing one is a :class:`DataFileError`."""
    try:
        return arrays[name]
    except KeyError:
        raise DataFileError(f"column {name!r}: missing", path) from None


def npz_names(arrays: Mapping[str, NDArray[Any]], name: str, path: str | Path) -> tuple[str, ...]:
    """A 1-D string entry of a loaded NPZ file as a tuple of names."""
    arr = npz_column(arrays, name, path)
    if arr.ndim != 1 or (arr.size and arr.dtype.kind != "U"):
        raise DataFileError(f"column {name!r}: expected a 1-D array of strings", path)
    return tuple(str(s) for s in arr.tolist())


def open_text(path: str | Path) -> str:
    """Read a text file, gunzipping it if it is gzip-compressed (by content, not name)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataFileError("file not found", path) from None
    except OSError as exc:
        raise DataFileError(f"cannot read: {exc.strerror or exc}", path) from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise DataFileError(f"broken gzip file: {exc}", path) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataFileError(f"not UTF-8 text (byte {exc.start})", path) from None


def write_text(path: str | Path, text: str) -> Path:
    """Write text atomically; gzip-compressed when the name ends in ``.gz``."""
    path = Path(path)
    data = text.encode("utf-8")
    if path.suffix == ".gz":
        data = gzip.compress(data, compresslevel=1, mtime=0)  # fast; files are for interchange

    def _write(f: IO[bytes]) -> None:
        f.write(data)

    return write_atomic(path, _write)


def write_text_chunks(path: str | Path, chunks: Iterable[str]) -> Path:
    """Write text given in pieces atomically, never holding it whole (a long take's
    exports); gzip-compressed when the name ends in ``.gz`` (the bytes
    :func:`write_text` writes for the joined text)."""
    path = Path(path)

    def _write(f: IO[bytes]) -> None:
        if path.suffix == ".gz":
            with gzip.GzipFile(filename="", mode="wb", fileobj=f, compresslevel=1, mtime=0) as gz:
                for chunk in chunks:
                    gz.write(chunk.encode("utf-8"))
        else:
            for chunk in chunks:
                f.write(chunk.encode("utf-8"))

    return write_atomic(path, _write)


#: Frames of a table written at a time by the text exports.
TEXT_CHUNK_FRAMES = 500


def format_floats(values: NDArray[Any], nan_as: str = "") -> list[str]:
    """Shortest text of each float that reads back to the same value; NaN written as ``nan_as``.

    float32 values get float32's shortest text (``0.1``, not ``0.10000000149011612``).
    """
    values = np.asarray(values)
    text: list[str] = (
        list(map(repr, values.tolist()))
        if values.dtype == np.float64
        else values.astype(str).tolist()
    )
    nan = np.isnan(values)
    if np.any(nan):
        for i in np.flatnonzero(nan).tolist():
            text[i] = nan_as
    return text


def csv_text(header: Sequence[str], columns: Sequence[Sequence[str]]) -> str:
    """CSV text (``\\n`` line ends, minimal quoting) of a header and columns of strings."""
    special = (",", '"', "\n", "\r")
    needs_quotes = any(c in field for field in header for c in special) or any(
        c in field
        for col in columns
        if col and not _numeric_text(col)
        for field in set(col)
        for c in special
    )
    if not needs_quotes:
        body = "\n".join(map(",".join, zip(*columns, strict=True)))
        return ",".join(header) + "\n" + (body + "\n" if body else "")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(zip(*columns, strict=True))
    return buf.getvalue()


def _numeric_text(col: Sequence[str]) -> bool:
    """Whether a column's first field looks like a number (such columns are never quoted)."""
    first = col[0]
    return bool(first) and (first[0].isdigit() or first[0] in "+-." or first in ("nan", "inf"))


# ---------------------------------------------------------------------------- the table base


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write bytes atomically (see :func:`write_atomic`)."""

    def _write(f: IO[bytes]) -> None:
        f.write(data)

    return write_atomic(path, _write)


def natural_key(name: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key that orders numbers in names by value: ``cam_2`` before ``cam_10``.

    Examples
    --------
    >>> sorted(["frame_10.png", "frame_2.png", "Frame_1.png"], key=natural_key)
    ['Frame_1.png', 'frame_2.png', 'frame_10.png']
    """
    parts = re.split(r"(\d+)", name)
    key: list[tuple[int, int | str]] = []
    for i, part in enumerate(parts):
        key.append((1, int(part)) if i % 2 else (0, part.casefold()))
    key.append((0, name))  # break ties (case, leading zeros) deterministically
    return tuple(key)


# ---------------------------------------------------------------------------- TOML text

#: An inline table longer than this, or one holding arrays or tables, is written as a
#: ``[[table]]`` of its own instead (tomli_w's rule; aniposelib's ``toml`` 0.10.2 cannot
#: read arrays of arrays inside inline tables).
_INLINE_TABLE_CHARS = 100
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_STRING_ESCAPES = {
    '"': '\\"',
    "\\": "\\\\",
    "\b": "\\b",
    "\t": "\\t",
    "\n": "\\n",
    "\f": "\\f",
    "\r": "\\r",
}


def toml_text(doc: Mapping[str, Any]) -> str:
    """``doc`` as TOML text with every array on one line.

    ``matrix = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]`` is one line, where
    tomli_w writes each element on a line of its own (a 12-camera rig file: 535 lines
    there, 122 here). Floats are written with ``repr``, which reads back to the same
    float bit for bit (``inf``, ``-inf`` and ``nan`` as TOML spells them). A list of
    tables is one inline table per line, or ``[[name]]`` tables where an inline one
    would hold arrays or be over 100 characters. Any TOML reader reads the text back to
    ``doc``, as it reads what tomli_w writes for the same ``doc``: only the layout differs.

    Parameters
    ----------
    doc : mapping of str to str, int, float, bool, list, tuple, mapping
        NumPy arrays and scalars are taken as lists and Python numbers. ``None`` has no
        TOML form and is a ``TypeError``.

    Examples
    --------
    >>> print(toml_text({"cam_0": {"name": "left", "size": [720, 480],
    ...                            "matrix": [[800.0, 0.0, 359.5], [0.0, 800.0, 239.5]]}}))
    [cam_0]
    name = "left"
    size = [720, 480]
    matrix = [[800.0, 0.0, 359.5], [0.0, 800.0, 239.5]]
    <BLANKLINE>
    """
    lines: list[str] = []
    _toml_table(doc, "", lines, in_array=False)
    return "\n".join(lines) + "\n"


def _toml_table(table: Mapping[str, Any], name: str, lines: list[str], *, in_array: bool) -> None:
    values: list[tuple[str, Any]] = []
    tables: list[tuple[str, Any]] = []
    for key, value in table.items():
        value = _toml_plain(value)
        if isinstance(value, Mapping) or _is_table_array(value):
            tables.append((str(key), value))
        else:
            values.append((str(key), value))
    if in_array or (name and (values or not tables)):
        if lines:
            lines.append("")
        lines.append(f"[[{name}]]" if in_array else f"[{name}]")
    lines.extend(f"{_toml_key(k)} = {_toml_value(v, top=True)}" for k, v in values)
    for key, value in tables:
        full = f"{name}.{_toml_key(key)}" if name else _toml_key(key)
        if isinstance(value, Mapping):
            _toml_table(value, full, lines, in_array=False)
        else:
            for item in value:
                _toml_table(item, full, lines, in_array=True)


def _toml_plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _is_table_array(value: Any) -> bool:
    """A non-empty list of tables that cannot all be inline tables on a line each."""
    if not isinstance(value, list | tuple) or not value:
        return False
    if not all(isinstance(item, Mapping) for item in value):
        return False
    return any(
        len(_toml_value(item)) > _INLINE_TABLE_CHARS
        or any(isinstance(_toml_plain(v), Mapping | list | tuple) for v in item.values())
        for item in value
    )


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_string(text: str) -> str:
    out = []
    for char in text:
        if char in _STRING_ESCAPES:
            out.append(_STRING_ESCAPES[char])
        elif char < " " or char == "\x7f":
            out.append(f"\\u{ord(char):04x}")
        else:
            out.append(char)
    return '"' + "".join(out) + '"'


def _toml_value(value: Any, *, top: bool = False) -> str:
    value = _toml_plain(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, Mapping):
        items = ", ".join(f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + items + " }" if items else "{}"
    if isinstance(value, list | tuple):
        if top and value and all(isinstance(item, Mapping) for item in value):
            # a list of small tables: one inline table per line
            return "[\n" + "".join(f"    {_toml_value(item)},\n" for item in value) + "]"
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"{type(value).__name__} has no TOML form")
