"""Marker sets: the named markers of a subject, their reference pose and body segments.

A marker set is what labelling matches tracked 3D markers against (Vicon's
labelling skeleton, OptiTrack's markerset, Qualisys' AIM model). It is a TOML
file (see ``docs/formats.md``, "Marker sets (TOML)") with

- ``[markerset]``: ``name``, ``units`` (``"mm"`` or ``"m"``), optional
  ``version`` (:data:`MARKERSET_FORMAT_VERSION`, default 1), ``description``,
  ``tolerance_mm`` (default 5) and ``pairs`` (left, right);
- ``[reference]``: every marker's position in a standing reference pose, in the
  body frame (x forward, y to the subject's left, z up, floor at z = 0, origin
  between the feet); its order is the marker order;
- ``[[segments]]``: groups of markers that move together, rigid or near-rigid,
  optionally with their own ``positions`` in the segment frame;
- ``[[joints]]``: a parent and a child segment.

:func:`parse_markerset` validates everything once and raises
:class:`~opticap.errors.MarkerSetError` with one line naming the file and the
marker or segment at fault. Inside, lengths are metres. Five sets ship with
opticap (:data:`BUILTIN_MARKERSETS`); :func:`markerset` takes a builtin name or
a file path.

Examples
--------
>>> ms = markerset("seed10")
>>> ms.markers[:3]
('head', 'chest', 'l_shoulder')
>>> ms.mirror("l_elbow")
'r_elbow'
>>> parse_markerset(ms.to_toml(), "copy").markers == ms.markers
True
"""

from __future__ import annotations

import functools
import json
import math
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.errors import MarkerSetError
from opticap.model.arrays import F8, IP

__all__ = [
    "BUILTIN_MARKERSETS",
    "MARKERSET_FORMAT_VERSION",
    "SEED10_FROM_CMU41",
    "Joint",
    "MarkerSet",
    "Segment",
    "builtin_markerset",
    "load_markerset",
    "markerset",
    "parse_markerset",
]


#: Names of the marker sets shipped in ``opticap/data/markersets``.
BUILTIN_MARKERSETS: tuple[str, ...] = ("seed10", "cmu41", "pig_lower", "pig_full", "davis")

#: Each seed10 marker is the mean of these CMU 41-marker-set markers.
SEED10_FROM_CMU41: dict[str, tuple[str, ...]] = {
    "head": ("LFHD", "RFHD", "LBHD", "RBHD"),
    "chest": ("CLAV", "STRN"),
    "l_shoulder": ("LSHO",),
    "r_shoulder": ("RSHO",),
    "l_elbow": ("LELB",),
    "r_elbow": ("RELB",),
    "l_wrist": ("LWRA", "LWRB"),
    "r_wrist": ("RWRA", "RWRB"),
    "l_hip": ("LFWT", "LBWT"),
    "r_hip": ("RFWT", "RBWT"),
}

_BUILTIN_PACKAGE_DIR = "data/markersets"
_UNITS_TO_M = {"mm": 1e-3, "m": 1.0}
_DEFAULT_TOLERANCE_MM = 5.0
#: ``[markerset] version`` of the layout; optional on read (the shipped sets and
#: hand-written files leave it out: version 1).
MARKERSET_FORMAT_VERSION = 1
_MARKERSET_KEYS = {"name", "version", "description", "units", "tolerance_mm", "pairs"}
_SEGMENT_KEYS = {"name", "markers", "rigid", "positions"}
_JOINT_KEYS = {"name", "parent", "child"}
_TOP_KEYS = {"markerset", "reference", "segments", "joints"}


def _readonly(array: ArrayLike, shape_tail: tuple[int, ...]) -> F8:
    out = np.array(array, dtype=np.float64)
    if out.ndim != 1 + len(shape_tail) or out.shape[1:] != shape_tail:
        raise ValueError(f"expected shape (N, {', '.join(map(str, shape_tail))}), got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Segment:
    """Markers that move together.

    Parameters
    ----------
    name : str
        Unique within its marker set.
    markers : tuple of str
        K >= 2 distinct marker names.
    rigid : bool
        True: the distances between its markers are constant (to the set's
        tolerance); False: near-rigid (skin, soft tissue or a joint between them).
    positions_m : (K, 3) float64 or None
        The markers in the segment's own frame, metres, in ``markers`` order
        (read-only), or None when the segment takes its shape from the
        reference pose.
    """

    name: str
    markers: tuple[str, ...]
    rigid: bool
    positions_m: F8 | None

    def __post_init__(self) -> None:
        object.__setattr__(self, "markers", tuple(self.markers))
        if self.positions_m is not None:
            object.__setattr__(self, "positions_m", _readonly(self.positions_m, (3,)))


@dataclass(frozen=True, eq=False)
class Joint:
    """A joint between two segments of a marker set (``parent`` and ``child`` are segment names)."""

    name: str
    parent: str
    child: str


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """A validated marker set; build it with :func:`parse_markerset` or :func:`markerset`.

    Parameters
    ----------
    name : str
        The set's name.
    description : str
        Free text ("" when none).
    markers : tuple of str
        M marker names, in reference order: index ``i`` everywhere is ``markers[i]``.
    reference_m : (M, 3) float64
        Reference pose, metres, body frame (x forward, y to the subject's left,
        z up, floor at z = 0, origin between the feet); read-only.
    segments : tuple of Segment
        Rigid and near-rigid groups; a marker may be in several or none.
    pairs : tuple of (str, str)
        (left, right) mirror pairs; a marker is in one pair at most.
    joints : tuple of Joint
        Parent and child segments.
    tolerance_m : float
        Consistency tolerance of distances, metres.
    source : str
        The file it was read from, or ``"builtin:<name>"``.
    """

    name: str
    description: str
    markers: tuple[str, ...]
    reference_m: F8
    segments: tuple[Segment, ...]
    pairs: tuple[tuple[str, str], ...]
    joints: tuple[Joint, ...]
    tolerance_m: float
    source: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "markers", tuple(self.markers))
        object.__setattr__(self, "reference_m", _readonly(self.reference_m, (3,)))
        object.__setattr__(self, "segments", tuple(self.segments))
        object.__setattr__(self, "pairs", tuple((a, b) for a, b in self.pairs))
        object.__setattr__(self, "joints", tuple(self.joints))
        object.__setattr__(self, "tolerance_m", float(self.tolerance_m))
        if self.reference_m.shape[0] != len(self.markers):
            raise MarkerSetError(
                f"{len(self.markers)} markers but {self.reference_m.shape[0]} reference positions",
                self.source,
            )
        object.__setattr__(self, "_index", {m: i for i, m in enumerate(self.markers)})
        mirror: dict[str, str] = {}
        for a, b in self.pairs:
            mirror[a], mirror[b] = b, a
        object.__setattr__(self, "_mirror", mirror)

    def __repr__(self) -> str:
        return (
            f"MarkerSet(name={self.name!r}, markers={len(self.markers)}, "
            f"segments={len(self.segments)}, source={self.source!r})"
        )

    def index(self, name: str) -> int:
        """Index of marker ``name`` in :attr:`markers`.

        Raises
        ------
        MarkerSetError
            When the set has no such marker (the message names the set).
        """
        index: dict[str, int] = self.__dict__["_index"]
        try:
            return index[name]
        except KeyError:
            raise MarkerSetError(
                f"no marker {name!r} in marker set {self.name!r}", self.source
            ) from None

    def mirror(self, name: str) -> str | None:
        """The other marker of ``name``'s (left, right) pair, or None when it is in no pair."""
        self.index(name)
        mirror: dict[str, str] = self.__dict__["_mirror"]
        return mirror.get(name)

    def segments_of(self, name: str) -> tuple[Segment, ...]:
        """The segments that contain marker ``name``, in file order (empty when none)."""
        self.index(name)
        return tuple(s for s in self.segments if name in s.markers)

    def segment_pairs(self, rigid: bool | None = None) -> IP:
        """Every pair of markers that share a segment.

        Parameters
        ----------
        rigid : bool, optional
            True: only the pairs of rigid segments; False: only those of
            near-rigid ones; None (default): all.

        Returns
        -------
        (P, 2) intp
            Unique marker-index pairs ``i < j``, sorted; ``(0, 2)`` when there is
            no segment.
        """
        index: dict[str, int] = self.__dict__["_index"]
        chunks = []
        for seg in self.segments:
            if rigid is not None and seg.rigid != rigid:
                continue
            idx = np.array([index[m] for m in seg.markers], dtype=np.intp)
            i, j = np.triu_indices(len(idx), k=1)
            chunks.append(np.sort(np.stack([idx[i], idx[j]], axis=1), axis=1))
        if not chunks:
            return np.empty((0, 2), dtype=np.intp)
        return np.unique(np.concatenate(chunks), axis=0).astype(np.intp)

    def reference_distances_m(self) -> F8:
        """(M, M) float64, metres: distances between the markers in the reference pose."""
        diff = self.reference_m[:, None, :] - self.reference_m[None, :, :]
        return np.asarray(np.linalg.norm(diff, axis=-1), dtype=np.float64)

    def to_toml(self) -> str:
        """The set as TOML text (millimetres) that :func:`parse_markerset` reads back."""
        out = [
            "[markerset]",
            f"name = {_q(self.name)}",
            f"version = {MARKERSET_FORMAT_VERSION}",
            f"description = {_q(self.description)}",
            'units = "mm"',
            f"tolerance_mm = {_num(self.tolerance_m * 1e3)}",
            "pairs = [" + ", ".join(f"[{_q(a)}, {_q(b)}]" for a, b in self.pairs) + "]",
            "",
            "[reference]",
        ]
        out += [
            f"{_q(m)} = {_vec(p * 1e3)}"
            for m, p in zip(self.markers, self.reference_m, strict=True)
        ]
        for seg in self.segments:
            out += [
                "",
                "[[segments]]",
                f"name = {_q(seg.name)}",
                "markers = [" + ", ".join(_q(m) for m in seg.markers) + "]",
                f"rigid = {'true' if seg.rigid else 'false'}",
            ]
            if seg.positions_m is not None:
                items = zip(seg.markers, seg.positions_m, strict=True)
                out.append(
                    "positions = { "
                    + ", ".join(f"{_q(m)} = {_vec(p * 1e3)}" for m, p in items)
                    + " }"
                )
        for joint in self.joints:
            out += [
                "",
                "[[joints]]",
                f"name = {_q(joint.name)}",
                f"parent = {_q(joint.parent)}",
                f"child = {_q(joint.child)}",
            ]
        return "\n".join(out) + "\n"


def _q(text: str) -> str:
    # A JSON string is a valid TOML basic string.
    return json.dumps(text)


def _num(value: float) -> str:
    return repr(float(value))


def _vec(values: F8) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


# --------------------------------------------------------------------------- reading


def load_markerset(path: str | Path) -> MarkerSet:
    """Read and validate a marker-set TOML file.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    MarkerSet
        With ``source`` the path as given.

    Raises
    ------
    MarkerSetError
        The file is missing, unreadable or invalid; the message names it.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MarkerSetError("no such marker-set file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MarkerSetError(f"cannot read marker-set file: {exc}", path) from None
    return parse_markerset(text, str(path))


def builtin_markerset(name: str) -> MarkerSet:
    """One of the marker sets shipped with opticap (:data:`BUILTIN_MARKERSETS`).

    Raises
    ------
    MarkerSetError
        ``name`` is not a builtin set; the message lists them.
    """
    if name not in BUILTIN_MARKERSETS:
        raise MarkerSetError(
            f"no builtin marker set {name!r}; builtin sets: {', '.join(BUILTIN_MARKERSETS)}"
        )
    return _builtin(name)


@functools.cache
def _builtin(name: str) -> MarkerSet:
    text = (resources.files("opticap") / _BUILTIN_PACKAGE_DIR / f"{name}.toml").read_text("utf-8")
    return parse_markerset(text, f"builtin:{name}")


def markerset(name_or_path: str | Path) -> MarkerSet:
    """A builtin marker set by name, or else a marker-set file by path.

    Raises
    ------
    MarkerSetError
        Neither a builtin name nor a readable, valid file.
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_MARKERSETS:
        return builtin_markerset(name_or_path)
    path = Path(name_or_path)
    if not path.exists() and path.suffix == "":
        raise MarkerSetError(
            f"neither a builtin marker set ({', '.join(BUILTIN_MARKERSETS)}) nor a file", path
        )
    return load_markerset(path)


def parse_markerset(text: str, source: str) -> MarkerSet:
    """Parse and validate marker-set TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        Where it came from (a path, ``"builtin:cmu41"``); put in front of every
        error message and kept as :attr:`MarkerSet.source`.

    Returns
    -------
    MarkerSet

    Raises
    ------
    MarkerSetError
        One line naming ``source`` and the key, marker or segment at fault: not
        TOML, a missing or unknown key, a wrong type, units other than mm or m,
        a position that is not 3 finite numbers, a duplicate or unknown marker,
        a bad pair, segment or joint, or segment positions whose distances
        contradict another rigid segment or the reference pose beyond the
        tolerance.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        duplicate = _duplicate_reference_key(text)
        if duplicate is not None:
            raise MarkerSetError(f"[reference]: duplicate marker {duplicate!r}", source) from None
        raise MarkerSetError(f"not valid TOML: {exc}", source) from None
    return _Parser(source).build(doc)


def _duplicate_reference_key(text: str) -> str | None:
    """The first marker named twice in the ``[reference]`` table, or None (best effort)."""
    seen: set[str] = set()
    in_reference = False
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("["):
            in_reference = line.split("#", 1)[0].strip() == "[reference]"
            continue
        if not in_reference or "=" not in line or line.startswith("#"):
            continue
        key = line.split("=", 1)[0].strip()
        if len(key) >= 2 and key[0] == key[-1] and key[0] in "\"'":
            key = key[1:-1]
        if key in seen:
            return key
        seen.add(key)
    return None


class _Parser:
    """Validation of a parsed TOML document, one error per problem, naming ``source``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, message: str) -> MarkerSetError:
        return MarkerSetError(message, self.source)

    # -- typed getters

    def table(self, doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
        if key not in doc:
            raise self.fail(f"{where}missing required table [{key}]")
        value = doc[key]
        if not isinstance(value, dict):
            raise self.fail(f"{where}[{key}] must be a table")
        return value

    def string(
        self, table: Mapping[str, Any], key: str, where: str, default: str | None = None
    ) -> str:
        if key not in table:
            if default is None:
                raise self.fail(f"{where}missing required key {key!r}")
            return default
        value = table[key]
        if not isinstance(value, str) or (default is None and not value):
            raise self.fail(f"{where}{key!r} must be a non-empty string, got {value!r}")
        return value

    def number(self, value: Any, what: str) -> float:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise self.fail(f"{what} must be a finite number, got {value!r}")
        return float(value)

    def point(self, value: Any, what: str) -> list[float]:
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(f"{what} must be 3 finite numbers [x, y, z], got {value!r}")
        return [self.number(v, what) for v in value]

    def unknown_keys(self, table: Mapping[str, Any], allowed: set[str], where: str) -> None:
        extra = sorted(set(table) - allowed)
        if extra:
            raise self.fail(
                f"{where}unknown key {extra[0]!r} (allowed: {', '.join(sorted(allowed))})"
            )

    # -- the document

    def build(self, doc: dict[str, Any]) -> MarkerSet:
        head = self.table(doc, "markerset", "")
        self.table(doc, "reference", "")
        self.unknown_keys(doc, _TOP_KEYS, "top level: ")
        self.unknown_keys(head, _MARKERSET_KEYS, "[markerset]: ")
        name = self.string(head, "name", "[markerset]: ")
        version = head.get("version", MARKERSET_FORMAT_VERSION)
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise self.fail(f"[markerset]: version must be a positive integer, got {version!r}")
        if version > MARKERSET_FORMAT_VERSION:
            raise self.fail(
                f"[markerset]: format version {version} is newer than this opticap reads "
                f"({MARKERSET_FORMAT_VERSION}); upgrade opticap"
            )
        description = self.string(head, "description", "[markerset]: ", default="")
        units = self.string(head, "units", "[markerset]: ")
        if units not in _UNITS_TO_M:
            raise self.fail(f"[markerset]: units must be 'mm' or 'm', got {units!r}")
        scale = _UNITS_TO_M[units]
        tol_mm = self.number(
            head.get("tolerance_mm", _DEFAULT_TOLERANCE_MM), "[markerset]: tolerance_mm"
        )
        if tol_mm <= 0:
            raise self.fail(f"[markerset]: tolerance_mm must be > 0, got {tol_mm!r}")

        reference = self.table(doc, "reference", "")
        if not reference:
            raise self.fail("[reference] names no marker")
        markers = tuple(reference)
        for m in markers:
            if not m.strip():
                raise self.fail("[reference]: empty marker name")
        ref_m = np.array([self.point(reference[m], f"marker {m!r}") for m in markers]) * scale
        known = set(markers)

        pairs = self.pairs(head.get("pairs", []), known)
        segments = self.segments(doc.get("segments", []), known, scale)
        joints = self.joints(doc.get("joints", []), {s.name for s in segments})
        ms = MarkerSet(
            name=name,
            description=description,
            markers=markers,
            reference_m=ref_m,
            segments=segments,
            pairs=pairs,
            joints=joints,
            tolerance_m=tol_mm * 1e-3,
            source=self.source,
        )
        self.check_distances(ms)
        return ms

    def names(self, value: Any, what: str) -> list[str]:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(f"{what} must be a list of marker names, got {value!r}")
        return value

    def pairs(self, value: Any, known: set[str]) -> tuple[tuple[str, str], ...]:
        if not isinstance(value, list):
            raise self.fail(f"[markerset]: 'pairs' must be a list of [left, right], got {value!r}")
        out: list[tuple[str, str]] = []
        used: dict[str, tuple[str, str]] = {}
        for item in value:
            pair = self.names(item, "pair")
            if len(pair) != 2:
                raise self.fail(f"pair {pair!r} must be [left, right]")
            a, b = pair
            if a == b:
                raise self.fail(f"pair {pair!r}: marker {a!r} paired with itself")
            for m in (a, b):
                if m not in known:
                    raise self.fail(f"pair {pair!r}: unknown marker {m!r}")
                if m in used:
                    raise self.fail(
                        f"pair {pair!r}: marker {m!r} is already in pair {list(used[m])!r}"
                    )
                used[m] = (a, b)
            out.append((a, b))
        return tuple(out)

    def named_tables(
        self, value: Any, kind: str, allowed: set[str]
    ) -> Iterator[tuple[str, str, dict[str, Any]]]:
        """The tables of an array of tables ``[[<kind>s]]``, each with a unique ``name``
        and no key but ``allowed``: yields ``(name, where, table)``, ``where`` the start
        of the messages about the table."""
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(f"'{kind}s' must be an array of tables [[{kind}s]]")
        seen: set[str] = set()
        for k, table in enumerate(value):
            name = self.string(table, "name", f"{kind} #{k + 1}: ")
            where = f"{kind} {name!r}: "
            if name in seen:
                raise self.fail(f"{where}duplicate {kind} name")
            seen.add(name)
            self.unknown_keys(table, allowed, where)
            yield name, where, table

    def segments(self, value: Any, known: set[str], scale: float) -> tuple[Segment, ...]:
        out: list[Segment] = []
        for name, where, table in self.named_tables(value, "segment", _SEGMENT_KEYS):
            if "markers" not in table:
                raise self.fail(f"{where}missing required key 'markers'")
            members = self.names(table["markers"], f"{where}'markers'")
            for m in members:
                if m not in known:
                    raise self.fail(f"{where}unknown marker {m!r}")
            if len(set(members)) != len(members):
                dup = next(m for m in members if members.count(m) > 1)
                raise self.fail(f"{where}marker {dup!r} listed twice")
            if len(members) < 2:
                raise self.fail(f"{where}needs at least 2 markers, has {len(members)}")
            rigid = table.get("rigid", True)
            if not isinstance(rigid, bool):
                raise self.fail(f"{where}'rigid' must be true or false, got {rigid!r}")
            positions = None
            if "positions" in table:
                raw = table["positions"]
                if not isinstance(raw, dict):
                    raise self.fail(f"{where}'positions' must be a table of marker = [x, y, z]")
                for m in raw:
                    if m not in members:
                        raise self.fail(
                            f"{where}positions: unknown marker {m!r} (not in the segment)"
                        )
                missing = [m for m in members if m not in raw]
                if missing:
                    raise self.fail(f"{where}positions: marker {missing[0]!r} has no position")
                positions = (
                    np.array([self.point(raw[m], f"{where}position of {m!r}") for m in members])
                    * scale
                )
            out.append(
                Segment(name=name, markers=tuple(members), rigid=rigid, positions_m=positions)
            )
        return tuple(out)

    def joints(self, value: Any, segment_names: set[str]) -> tuple[Joint, ...]:
        out: list[Joint] = []
        for name, where, table in self.named_tables(value, "joint", _JOINT_KEYS):
            parent = self.string(table, "parent", where)
            child = self.string(table, "child", where)
            for seg in (parent, child):
                if seg not in segment_names:
                    raise self.fail(f"{where}unknown segment {seg!r}")
            if parent == child:
                raise self.fail(f"{where}parent and child are the same segment {parent!r}")
            out.append(Joint(name=name, parent=parent, child=child))
        return tuple(out)

    def check_distances(self, ms: MarkerSet) -> None:
        """Segment positions against earlier rigid segments' positions, then the reference pose."""
        ref_d = ms.reference_distances_m()
        tol = ms.tolerance_m
        # (i, j) -> (segment name, distance) from the first rigid segment with positions.
        claimed: dict[tuple[int, int], tuple[str, float]] = {}
        for seg in ms.segments:
            if seg.positions_m is None:
                continue
            idx = np.array([ms.index(m) for m in seg.markers])
            d = np.linalg.norm(seg.positions_m[:, None] - seg.positions_m[None], axis=-1)
            a, b = np.triu_indices(len(idx), k=1)
            for p, q in zip(a.tolist(), b.tolist(), strict=True):
                key = (int(min(idx[p], idx[q])), int(max(idx[p], idx[q])))
                pair = f"{seg.markers[p]}-{seg.markers[q]}"
                dist = float(d[p, q])
                if seg.rigid and key in claimed:
                    other, other_d = claimed[key]
                    if abs(dist - other_d) > tol:
                        raise self.fail(
                            f"segment {seg.name!r}: distance {pair} {dist * 1e3:.1f} mm "
                            f"contradicts segment {other!r} ({other_d * 1e3:.1f} mm)"
                        )
                if abs(dist - ref_d[key]) > tol:
                    raise self.fail(
                        f"segment {seg.name!r}: distance {pair} {dist * 1e3:.1f} mm "
                        f"contradicts the reference pose ({ref_d[key] * 1e3:.1f} mm)"
                    )
                if seg.rigid:
                    claimed.setdefault(key, (seg.name, dist))
