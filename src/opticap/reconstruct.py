"""The whole job: from a rig and a take to labelled trajectories and everything a user opens.

:func:`reconstruct` runs, for one take, the stages the library offers one by
one, with the settings of one :class:`ReconstructSettings` (a TOML file, every
default written down by :func:`default_settings_toml`):

1. **detect** (videos only): :func:`opticap.detect.run.detect_take`;
2. **track**: :func:`opticap.tracking.track.track_take`, the matcher in the loop;
3. **fill**: :func:`opticap.tracking.gapfill.fill_gaps` (gaps up to ``fill.max_gap_s``);
4. **label** (with a marker set): :func:`opticap.labelling.label.label`, then
   optionally :func:`opticap.labelling.rigid.fill_rigid`;
5. **outputs**: C3D, TRC, CSV and the JSON record
   (:func:`opticap.outputs.export.export_trajectories`), the viewer, the report and
   the overlay videos.

A take is a folder of videos (or image folders), one per camera (a synthetic
take folder's ``videos/`` is found by itself), or a 2D-centroid file of
another system (``frame,camera,x,y`` CSV, plain or gzip, or an opticap
``.blobs.npz``). Everything a user can get wrong (:func:`check_take`) is
checked before any long work starts and is one :class:`~opticap.errors.OpticapError`
line.

Stage results (blobs, tracks) are cached in ``<out>/cache/`` under a key made
of opticap's version and source files, the inputs' contents, the rig and the settings of that
stage and those before it: changed tracking settings re-track without decoding
the videos again, and a cache made from other inputs or settings is never used.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from opticap._memory import release_freed_memory
from opticap._version import __version__
from opticap._warmup import build_in_child
from opticap.correspondence.match import MatchSettings
from opticap.errors import OpticapError
from opticap.fileio import json_safe, toml_text, write_text
from opticap.io.axes import UP_DIRECTIONS
from opticap.labelling.label import LabelSettings
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.model.trajectories import Trajectories
from opticap.outputs.export import ExportSettings, export_trajectories
from opticap.progress import ProgressCallback
from opticap.tracking.gapfill import GapFillSettings
from opticap.tracking.track import TrackSettings

__all__ = [
    "SETTINGS_FORMAT_VERSION",
    "SUMMARY_FORMAT_VERSION",
    "ReconstructSettings",
    "TakeInput",
    "TakeResult",
    "check_take",
    "default_settings_toml",
    "load_settings",
    "reconstruct",
    "settings_from_dict",
    "settings_toml",
]


#: Suffixes of 2D-centroid files.
CENTROID_SUFFIXES = (".csv", ".csv.gz", ".npz")
#: Frames of a take held in memory at a time by the quality step.
_STREAM_FRAMES = 2000

#: A streamed centroid file's freed block memory is given back every this many blocks
#: (100,000 lines each; see :mod:`opticap._memory`).
_BLOCKS_PER_RELEASE = 10

_VIDEO_SUFFIXES = (".mkv", ".mp4", ".avi", ".mov")

#: Top-level ``format`` and ``version`` of a settings file. A file without them (written
#: before #24) is version 1 too: the sections and keys did not change.
SETTINGS_FORMAT = "opticap-settings"
SETTINGS_FORMAT_VERSION = 1
#: ``format`` and ``version`` of ``summary.json``.
SUMMARY_FORMAT = "opticap-summary"
SUMMARY_FORMAT_VERSION = 1


# ---------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class TakeSettings:
    """``[take]``: ``rate_hz`` (0: the videos' own rate; required for a centroid file),
    ``start`` and ``stop`` (take frames, half-open; ``stop = 0``: to the end), ``up``
    (the world's up axis, x, -x, ... z; "": the rig's, z up when it says nothing),
    ``[take.offsets]`` (``cam2 = 3``: camera frame ``k + 3`` was taken with take frame
    ``k``, from a clap or a flash; videos only)."""

    rate_hz: float = 0.0
    start: int = 0
    stop: int = 0
    up: str = ""
    offsets: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class DetectSection:
    """``[detect]``: ``kind`` ("colour" or "bright") and the detector's keys
    (``opticap.detect.colour.ColourSettings``, ``opticap.detect.bright.BrightSettings``);
    ``[detect.cameras.<name>]`` tables override keys for one camera. ``workers``
    processes decode and detect; ``masks`` a folder of ``<camera>.png`` static masks
    (white = ignored; ``opticap detect run --auto-mask`` makes them)."""

    kind: str = "colour"
    workers: int = 2
    masks: str = ""
    values: dict[str, Any] = field(default_factory=dict)
    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)

    def per_camera(self, names: tuple[str, ...]) -> dict[str, Any]:
        from opticap.detect.bright import detector_settings_from_dict

        unknown = sorted(set(self.cameras) - set(names))
        if unknown:
            raise OpticapError(f"[detect.cameras]: cameras {unknown} are not in the take")
        base = {"kind": self.kind, **self.values}
        try:
            return {
                n: detector_settings_from_dict(_deep_merge(base, self.cameras.get(n, {})))
                for n in names
            }
        except (ValueError, TypeError, KeyError) as exc:
            raise OpticapError(f"[detect]: {exc}") from None


@dataclass(frozen=True)
class FillSection:
    """``[fill]``: spline gap filling after tracking (``max_gap_s = 0``: none)."""

    max_gap_s: float = 0.1
    method: str = "spline"


@dataclass(frozen=True)
class LabelSection:
    """``[label]``: ``markerset`` (a shipped name or a TOML file; "" to leave the tracks
    unlabelled), ``up`` ("auto": found from the take; "": the take's up),
    ``rigid_fill`` (fill gaps from segments of 4+ markers)."""

    markerset: str = ""
    up: str = ""
    rigid_fill: bool = False


@dataclass(frozen=True)
class OutputSection:
    """``[outputs]``: which of the viewer, the report and the overlay videos to write."""

    viewer: bool = True
    report: bool = True
    overlays: bool = True
    overlay_scale: float = 1.0


@dataclass(frozen=True)
class ReconstructSettings:
    """Every setting of a reconstruction, by TOML section."""

    take: TakeSettings = field(default_factory=TakeSettings)
    detect: DetectSection = field(default_factory=DetectSection)
    match: MatchSettings = field(default_factory=MatchSettings)
    track: TrackSettings = field(default_factory=TrackSettings)
    fill: FillSection = field(default_factory=FillSection)
    label: LabelSection = field(default_factory=LabelSection)
    export: ExportSettings = field(default_factory=ExportSettings)
    outputs: OutputSection = field(default_factory=OutputSection)

    def to_dict(self) -> dict[str, Any]:
        """Plain TOML-able values (what :func:`settings_from_dict` reads back)."""
        out: dict[str, Any] = {}
        for section in fields(self):
            value = getattr(self, section.name)
            if section.name == "detect":
                table: dict[str, Any] = {
                    "kind": value.kind, "workers": value.workers, "masks": value.masks,
                }  # fmt: skip
                table.update(_deep_merge(_detector_defaults(value.kind), value.values))
                if value.cameras:
                    table["cameras"] = {k: dict(v) for k, v in value.cameras.items()}
            else:
                table = {k: v for k, v in asdict(value).items() if v is not None}
                table = {k: list(v) if isinstance(v, tuple) else v for k, v in table.items()}
            out[section.name] = table
        return out


def _deep_merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _detector_defaults(kind: str) -> dict[str, Any]:
    from opticap.detect.bright import BrightSettings
    from opticap.detect.colour import ColourSettings

    settings: Any = BrightSettings() if kind == "bright" else ColourSettings()
    values = dict(settings.to_dict())
    values.pop("kind", None)
    return {k: v for k, v in values.items() if v is not None}


def _section(cls: Any, name: str, table: Mapping[str, Any], source: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise OpticapError(f"{source}: [{name}] has no setting {unknown[0]!r}")
    values: dict[str, Any] = {}
    defaults = cls()
    for key, value in table.items():
        default = getattr(defaults, key)
        if isinstance(default, bool) != isinstance(value, bool) or (
            isinstance(default, int | float)
            and not isinstance(default, bool)
            and not isinstance(value, int | float)
        ):
            raise OpticapError(
                f"{source}: [{name}] {key} = {value!r}: expected a {type(default).__name__}"
            )
        if isinstance(default, str) and not isinstance(value, str):
            raise OpticapError(f"{source}: [{name}] {key} = {value!r}: expected a string")
        if isinstance(default, float) and isinstance(value, int):
            value = float(value)
        if isinstance(default, tuple):
            value = tuple(value)
        values[key] = value
    try:
        return dataclasses.replace(defaults, **values)
    except (ValueError, TypeError) as exc:
        raise OpticapError(f"{source}: [{name}] {exc}") from None


def settings_from_dict(table: Mapping[str, Any], source: str = "settings") -> ReconstructSettings:
    """Settings from the tables of a settings file; unknown sections or keys are errors.

    The top-level ``format`` (``"opticap-settings"``) and ``version`` are optional; a
    version newer than :data:`SETTINGS_FORMAT_VERSION` is an error.
    """
    table = dict(table)
    fmt = table.pop("format", SETTINGS_FORMAT)
    if fmt != SETTINGS_FORMAT:
        raise OpticapError(f"{source}: format = {fmt!r}: not an opticap settings file")
    version = table.pop("version", SETTINGS_FORMAT_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise OpticapError(f"{source}: version = {version!r}: expected a positive integer")
    if version > SETTINGS_FORMAT_VERSION:
        raise OpticapError(
            f"{source}: settings format version {version} is newer than this opticap reads "
            f"({SETTINGS_FORMAT_VERSION}); upgrade opticap"
        )
    sections = {f.name for f in fields(ReconstructSettings)}
    unknown = sorted(set(table) - sections)
    if unknown:
        raise OpticapError(f"{source}: no section [{unknown[0]}] (sections: {sorted(sections)})")
    kwargs: dict[str, Any] = {}
    for name in sections & set(table):
        value = table[name]
        if not isinstance(value, Mapping):
            raise OpticapError(f"{source}: [{name}] must be a table")
        if name == "detect":
            value = dict(value)
            kind = value.pop("kind", "colour")
            workers = value.pop("workers", 2)
            masks = value.pop("masks", "")
            if not isinstance(masks, str):
                raise OpticapError(f"{source}: [detect] masks = {masks!r}: a folder name")
            cameras = value.pop("cameras", {})
            if kind not in ("colour", "bright"):
                raise OpticapError(f"{source}: [detect] kind = {kind!r}: colour or bright")
            if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
                raise OpticapError(f"{source}: [detect] workers = {workers!r}: a count >= 1")
            defaults = _detector_defaults(kind)
            odd = sorted(set(value) - set(defaults))
            odd += sorted(
                f"filters.{k}" for k in set(value.get("filters", {})) - set(defaults["filters"])
            )
            if odd:
                raise OpticapError(f"{source}: [detect] has no setting {odd[0]!r} for {kind}")
            section = DetectSection(
                kind, workers, masks, dict(value), {k: dict(v) for k, v in cameras.items()}
            )
            section.per_camera(tuple(section.cameras))  # every value checked now
            kwargs[name] = section
        else:
            cls = {f.name: f.default_factory for f in fields(ReconstructSettings)}[name]
            kwargs[name] = _section(cls, name, value, source)
    settings = ReconstructSettings(**kwargs)
    if settings.label.up not in ("", "auto"):
        raise OpticapError(f"{source}: [label] up = {settings.label.up!r}: '' or 'auto'")
    if settings.take.up and settings.take.up not in UP_DIRECTIONS:
        raise OpticapError(
            f"{source}: [take] up = {settings.take.up!r}: one of {', '.join(UP_DIRECTIONS)}"
        )
    if settings.fill.method not in ("spline", "woltring"):
        raise OpticapError(f"{source}: [fill] method = {settings.fill.method!r}")
    return settings


def load_settings(
    path: str | Path | None, overrides: Mapping[str, Any] | None = None
) -> ReconstructSettings:
    """Settings from a TOML file (``None``: the defaults) with ``section.key`` overrides."""
    table: dict[str, Any] = {}
    source = "settings"
    if path is not None:
        path = Path(path)
        source = str(path)
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise OpticapError(f"{path}: settings file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise OpticapError(f"{path}: cannot read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise OpticapError(f"{path}: not valid TOML: {exc}") from None
    for key, value in (overrides or {}).items():
        parts = key.split(".")
        if len(parts) < 2 or not all(parts):
            raise OpticapError(f"--set {key}: expected section.key=value")
        node = table
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise OpticapError(f"--set {key}: {part!r} is not a table")
        node[parts[-1]] = value
    return settings_from_dict(table, source)


def settings_toml(settings: ReconstructSettings) -> str:
    """The settings as a settings file's text: ``format`` and ``version`` first, then
    one table per section, every array on one line (:func:`opticap.fileio.toml_text`)."""
    doc = {"format": SETTINGS_FORMAT, "version": SETTINGS_FORMAT_VERSION, **settings.to_dict()}
    return toml_text(doc)


def default_settings_toml() -> str:
    """Every setting with its default, as a TOML file to edit."""
    head = (
        "# opticap reconstruct settings: every setting, with its default.\n"
        "# Sections: take, detect, match, track, fill, label, export, outputs;\n"
        "# docs/formats.md describes each. Any key may be overridden with\n"
        "# --set section.key=value.\n\n"
    )
    return head + settings_toml(ReconstructSettings())


# ---------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class TakeInput:
    """A take, checked: ``kind`` "videos" (``folder``) or "centroids" (``path``)."""

    path: Path
    kind: str
    name: str
    camera_names: tuple[str, ...]
    rate_hz: float
    frames: range
    #: A centroid CSV file that reconstruct reads a block at a time, never whole.
    streamed: bool = False
    #: Blobs of a centroid take (all its frames).
    n_blobs: int = 0


def _videos_folder(path: Path) -> Path:
    if (path / "videos").is_dir() and not any(
        p.suffix.lower() in _VIDEO_SUFFIXES for p in path.iterdir()
    ):
        return path / "videos"
    return path


def _synced(folder: Path, settings: ReconstructSettings, start: int, stop: int | None) -> Any:
    from opticap.io.frames import SyncedTake

    return SyncedTake.from_folder(
        folder, rate=settings.take.rate_hz or None, offsets=settings.take.offsets or None,
        start=start, stop=stop,
    )  # fmt: skip


def _mask_files(settings: ReconstructSettings, names: tuple[str, ...]) -> dict[str, Path]:
    if not settings.detect.masks:
        return {}
    folder = Path(settings.detect.masks)
    return {n: folder / f"{n}.png" for n in names if (folder / f"{n}.png").is_file()}


def _is_centroids(path: Path) -> bool:
    name = path.name.lower()
    return path.is_file() and name.endswith(CENTROID_SUFFIXES)


def _take_name(path: Path) -> str:
    name = path.name
    for suffix in (".blobs.npz", ".csv.gz", ".csv", ".npz"):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return name


def _load_centroids(path: Path, camera_names: tuple[str, ...]) -> Blobs:
    """A centroid file whole; a CSV file's cameras in ``camera_names`` order (the rig's:
    a camera that saw nothing is still one of the take's)."""
    if path.name.lower().endswith(".npz"):
        return Blobs.load(path)
    return Blobs.from_csv(path, camera_names=camera_names)


def check_take(
    path: str | Path,
    rig: Rig,
    settings: ReconstructSettings,
    progress: ProgressCallback | None = None,
) -> TakeInput:
    """Check a take against the rig before any long work; one clear error line if wrong.

    Raises
    ------
    OpticapError
        A missing path; a folder without videos (an empty take); a camera of the
        take that the rig lacks; a video whose image size differs from the rig's;
        a centroid file without a frame rate, or without blobs; fewer than two cameras.

    ``progress("scan", bytes read, file size)`` follows the scan of a centroid CSV file.
    """

    path = Path(path)
    if not path.exists():
        raise OpticapError(f"{path}: take not found")
    start, stop = settings.take.start, settings.take.stop or None
    streamed, n_rows = False, 0
    if _is_centroids(path):
        if path.name.lower().endswith(".npz"):
            blobs = Blobs.load(path)
            n_rows, names = len(blobs), tuple(blobs.camera_names)
            lo, hi = (int(blobs.frame.min()), int(blobs.frame.max())) if n_rows else (-1, -1)
        else:  # read quickly here; streamed by reconstruct, where it can be (never held)
            scan = Blobs.scan_csv(path, progress)
            n_rows, names, streamed = scan.n_rows, scan.camera_names, scan.streamable
            lo, hi = scan.first_frame, scan.last_frame
        if n_rows == 0:
            raise OpticapError(f"{path}: the take is empty (no blobs)")
        missing = [n for n in names if n not in rig]
        if missing:
            raise OpticapError(
                f"{path}: camera {missing[0]!r} of the take is not in the rig "
                f"({', '.join(rig.names)})"
            )
        if settings.take.rate_hz <= 0:
            raise OpticapError(
                f"{path}: a 2D-centroid file has no frame rate: give --rate or [take] rate_hz"
            )
        hi += 1
        frames = range(max(lo, start), min(hi, stop) if stop else hi)
        if not frames:
            raise OpticapError(f"{path}: no frames in [take] start..stop ({start}..{stop})")
        kind = "centroids"
        rate = settings.take.rate_hz
    elif path.is_dir():
        folder = _videos_folder(path)
        if settings.detect.masks and not Path(settings.detect.masks).is_dir():
            raise OpticapError(f"{settings.detect.masks}: [detect] masks folder not found")
        try:
            take = _synced(folder, settings, start, stop)
        except OpticapError as exc:
            text = str(exc)
            if "no camera video" in text.lower() or "needs at least one camera" in text:
                raise OpticapError(
                    f"{path}: the take is empty (no videos or image folders)"
                ) from None
            raise
        missing = [n for n in take.camera_names if n not in rig]
        if missing:
            raise OpticapError(
                f"{path}: camera {missing[0]!r} of the take is not in the rig "
                f"({', '.join(rig.names)})"
            )
        for name in take.camera_names:
            size = tuple(take.sources[name].size)
            if size != tuple(rig[name].size):
                raise OpticapError(
                    f"{take.sources[name].path}: image size {size[0]}x{size[1]} differs from "
                    f"the rig's {rig[name].size[0]}x{rig[name].size[1]} for camera {name!r}"
                )
        if not take.frames:
            raise OpticapError(f"{path}: the take is empty (no frames where every camera has one)")
        names = take.camera_names
        kind = "videos"
        rate = settings.take.rate_hz or float(take.rate)
        frames = take.frames
    else:
        raise OpticapError(
            f"{path}: not a take (a folder of videos, or a {', '.join(CENTROID_SUFFIXES)} file)"
        )
    if len(names) < 2:
        raise OpticapError(f"{path}: one camera ({names[0]}); correspondence needs two or more")
    return TakeInput(
        path, kind, _take_name(path), tuple(names), float(rate), frames, streamed, n_rows
    )


# ---------------------------------------------------------------------------- caching


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _input_fingerprint(take: TakeInput) -> list[Any]:
    if take.kind == "centroids":
        return [[take.path.name, _file_digest(take.path)]]
    folder = _videos_folder(take.path)
    out: list[Any] = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.name.startswith("."):
            out.append([str(p.relative_to(folder)), _file_digest(p)])
    return out


@functools.cache
def _code_fingerprint() -> str:
    """SHA-256 of opticap's own source files: a cache made by other code is not used."""
    h = hashlib.sha256(__version__.encode())
    package = Path(__file__).resolve().parent
    for path in sorted(package.rglob("*.py")):
        h.update(str(path.relative_to(package)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _key(*parts: Any) -> str:
    text = json.dumps(json_safe(parts), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _cached(path: Path, key: str, loader: Callable[[Path], Any]) -> Any | None:
    if not path.is_file():
        return None
    try:
        value = loader(path)
    except OpticapError:
        return None
    return value if value.metadata.get("cache_key") == key else None


# ---------------------------------------------------------------------------- the job


@dataclass
class TakeResult:
    """What :func:`reconstruct` made of one take."""

    take: str
    folder: Path
    trajectories: Trajectories
    files: dict[str, str] = field(default_factory=dict)
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    quality: dict[str, Any] | None = None

    def summary(self) -> dict[str, Any]:
        """A JSON-able summary: per-stage timings and counts, files, quality figures."""
        traj = self.trajectories
        return json_safe(
            {
                "take": self.take,
                "folder": str(self.folder),
                "frames": traj.n_frames,
                "frame_rate": traj.frame_rate,
                "columns": traj.n_markers,
                "labelled": int(traj.labelled.sum()),
                "samples": traj.count_by_status(),
                "stages": self.stages,
                "files": self.files,
                "warnings": (self.quality or {}).get("warnings", []),
                "quality": self.quality,
            }
        )


def _with_up(rig: Rig, settings: ReconstructSettings) -> Rig:
    """The rig, its world's up replaced by ``[take] up`` when that is set."""
    if not settings.take.up:
        return rig
    return Rig(
        rig.cameras,
        dataclasses.replace(rig.world, up=UP_DIRECTIONS[settings.take.up]),
        rig.metadata,
    )


@contextlib.contextmanager
def _timed(stages: dict[str, dict[str, Any]], name: str) -> Iterator[dict[str, Any]]:
    """Time the block as stage ``name`` of ``stages``: ``{"seconds": ..., **figures}``,
    with the figures the block puts in the dict it is given."""
    t0 = time.perf_counter()
    figures: dict[str, Any] = {}
    yield figures
    stages[name] = {"seconds": time.perf_counter() - t0, **figures}


@dataclass
class _Run:
    """One take's reconstruction under way: what the stages share."""

    take: TakeInput
    rig: Rig
    out: Path
    settings: ReconstructSettings
    use_cache: bool
    report: ProgressCallback
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def cache(self) -> Path:
        return self.out / "cache"

    def cached(self, name: str, key: str, loader: Callable[[Path], Any]) -> Any | None:
        return _cached(self.cache / name, key, loader) if self.use_cache else None


def _blob_stage(
    run: _Run, input_key: list[Any], rig_key: str
) -> tuple[Blobs | None, Callable[[], Iterator[Blobs]], str]:
    """Stage 1: the take's blobs (detected, imported, or from the cache). A centroid CSV
    file is streamed instead: read a block at a time by each step that needs it
    (tracking, the reprojection), so that a long take is never held nor copied to the
    cache. Returns the blobs (None when streamed), a source of them in chunks of
    frames, and the stage's cache key."""
    from opticap.detect.run import detect_take

    take, rig, settings = run.take, run.rig, run.settings
    frames = [take.frames.start, take.frames.stop]
    detect_key = _key(_code_fingerprint(), "blobs", input_key, frames, rig_key,
                      settings.to_dict()["detect"] if take.kind == "videos" else None)  # fmt: skip
    t0 = time.perf_counter()
    if take.streamed:
        path, names = take.path, tuple(rig.names)  # a camera may have seen nothing
        lo, hi = take.frames.start, take.frames.stop

        def streamed() -> Iterator[Blobs]:
            for k, b in enumerate(Blobs.iter_csv(path, names)):
                if len(b) and int(b.frame[0]) >= hi:
                    break  # [take] stop: the rest of the file is not read
                if len(b) and int(b.frame[-1]) >= lo:
                    yield b.for_frames(lo, hi).with_undistortion(rig)
                if k % _BLOCKS_PER_RELEASE == _BLOCKS_PER_RELEASE - 1:
                    release_freed_memory()  # the blocks' freed columns

        run.stages["load"] = {"seconds": time.perf_counter() - t0, "cached": False,
                              "blobs": take.n_blobs, "streamed": True}  # fmt: skip
        return None, streamed, detect_key
    blobs: Blobs | None = run.cached("blobs.npz", detect_key, Blobs.load)
    cached = blobs is not None
    if blobs is None:
        if take.kind == "videos":
            synced = _synced(_videos_folder(take.path), settings, take.frames.start,
                             take.frames.stop)  # fmt: skip
            detectors = settings.detect.per_camera(take.camera_names)
            blobs = detect_take(
                synced, detectors, rig=rig, workers=settings.detect.workers,
                masks=_mask_files(settings, take.camera_names) or None,
                progress=lambda stage, done, total: run.report("detect", done, total),
            )  # fmt: skip
        else:
            blobs = _load_centroids(take.path, tuple(rig.names))
            blobs = blobs.for_frames(take.frames.start, take.frames.stop).with_undistortion(rig)
        blobs = blobs.replace(metadata={**blobs.metadata, "cache_key": detect_key})
        blobs.save(run.cache / "blobs.npz")
    whole = blobs.with_undistortion(rig)
    run.stages["detect" if take.kind == "videos" else "load"] = {
        "seconds": time.perf_counter() - t0, "cached": cached, "blobs": len(whole),
    }  # fmt: skip

    def chunks() -> Iterator[Blobs]:
        for a in range(take.frames.start, take.frames.stop, _STREAM_FRAMES):
            yield whole.for_frames(a, a + _STREAM_FRAMES)

    return whole, chunks, detect_key


def _track_stage(
    run: _Run, blobs: Blobs | None, stream: Callable[[], Iterator[Blobs]], detect_key: str
) -> Trajectories:
    """Stage 2: the tracks (or the cache's)."""
    from opticap.tracking.track import track_take

    settings, take = run.settings, run.take
    t0 = time.perf_counter()
    track_key = _key(detect_key, "tracks", take.rate_hz, asdict(settings.track),
                     asdict(settings.match))  # fmt: skip
    tracks = run.cached("tracks.npz", track_key, Trajectories.load)
    cached = tracks is not None
    if tracks is None:
        build_in_child()  # the compiler's memory is then the child's, not this job's
        tracks = track_take(
            blobs if blobs is not None else stream(), run.rig, take.rate_hz, settings.track,
            settings.match, progress=run.report,
            n_frames=len(take.frames),
        )  # fmt: skip
        tracks = tracks.replace(metadata={**tracks.metadata, "cache_key": track_key})
        tracks.save(run.cache / "tracks.npz")
        release_freed_memory()
    run.stages["track"] = {
        "seconds": time.perf_counter() - t0, "cached": cached, "tracks": tracks.n_markers,
        "frames_per_s": tracks.n_frames / max(time.perf_counter() - t0, 1e-9),
    }  # fmt: skip
    return tracks


def _label_stage(run: _Run, traj: Trajectories) -> Trajectories:
    """Stage 3, 4: gaps filled, then the tracks named from the marker set (the subject
    model saved beside), and rigid segments' gaps filled."""
    from opticap.tracking.gapfill import fill_gaps

    settings = run.settings
    if settings.fill.max_gap_s > 0:
        with _timed(run.stages, "fill") as figures:
            traj = fill_gaps(
                traj,
                GapFillSettings(max_gap_s=settings.fill.max_gap_s, method=settings.fill.method),  # type: ignore[arg-type]
                consume=True,  # saved in the cache already; held once
            )
            figures["samples_filled"] = traj.metadata["gap_fill"]["samples_filled"]
    if settings.label.markerset:
        from opticap.labelling.label import label
        from opticap.model.markerset import markerset as load_set

        with _timed(run.stages, "label") as figures:
            the_set = load_set(settings.label.markerset)
            run.report("label", 0, 1)
            up = None if settings.label.up == "auto" else tuple(float(v) for v in run.rig.world.up)
            traj, model = label(traj, the_set, LabelSettings(up=up))  # type: ignore[arg-type]
            model.save(run.out / "subject.toml")
            if settings.label.rigid_fill:
                from opticap.labelling.rigid import fill_rigid

                segments = {s.name: s.markers for s in the_set.segments if len(s.markers) >= 4}
                traj = fill_rigid(traj, segments)
            record = traj.metadata["labelling"]
            figures.update(
                markerset=the_set.name,
                named=sum(1 for c in record["confidence"].values() if c is not None),
                markers=len(the_set.markers),
                unlabelled_tracks=len(record["unlabelled"]),
                splits=len(record["splits"]),
            )
        run.report("label", 1, 1)
    return traj


def _output_stage(
    run: _Run, traj: Trajectories, blobs: Blobs | None, stream: Callable[[], Iterator[Blobs]]
) -> tuple[dict[str, str], Any]:
    """Stage 5: the reprojection and quality, the exports, the settings used, the
    viewer, the report and the overlays. Returns the files written and the quality."""
    from opticap.io.c3d import c3d_camera_masks
    from opticap.outputs.quality import assess, cameras_seen, summarise_reprojection

    take, rig, settings, out, report = run.take, run.rig, run.settings, run.out, run.report
    with _timed(run.stages, "export"):
        # Reduced a chunk of frames at a time: a long take's reprojection is never held.
        rep = summarise_reprojection(traj, rig, stream(), progress=report)
        quality = assess(traj, rig, reprojection=rep)
        write_text(out / "settings.toml", settings_toml(settings))
        done = export_trajectories(
            traj, out, name=take.name, rig=rig, settings=settings.export,
            camera_masks=c3d_camera_masks(cameras_seen(rep)), quality=quality.as_dict(),
            run_settings=settings.to_dict(),
            progress=report,
        )  # fmt: skip
        files = {k: str(v) for k, v in done.files.items()}
        files["record"] = str(done.record)
        files["trajectories"] = str(out / "trajectories.npz")
        files["settings"] = str(out / "settings.toml")
    release_freed_memory()
    if settings.outputs.viewer:
        from opticap.model.markerset import markerset as load_set
        from opticap.outputs.viewer import write_viewer

        with _timed(run.stages, "viewer"):
            view_set = load_set(settings.label.markerset) if settings.label.markerset else None
            files["viewer"] = str(write_viewer(out / "viewer.html", traj, rig=rig,
                                               markerset=view_set, title=take.name))  # fmt: skip
    if settings.outputs.report:
        from opticap.outputs.report import write_report

        with _timed(run.stages, "report"):
            paths = write_report(out / "report", traj, rig=rig, quality=quality,
                                 reprojection=rep, title=take.name)  # fmt: skip
            files["report"] = str(paths.html)
    if settings.outputs.overlays and take.kind == "videos":
        from opticap.outputs.overlay import write_overlays

        with _timed(run.stages, "overlays"):
            synced = _synced(_videos_folder(take.path), settings, take.frames.start,
                             take.frames.stop)  # fmt: skip
            overlays = write_overlays(
                out / "overlays", synced, rig, blobs=blobs, traj=traj,
                scale=settings.outputs.overlay_scale,
                progress=report,
            )  # fmt: skip
            files.update({f"overlay {k}": str(v) for k, v in overlays.items()})
    return files, quality


def reconstruct(
    take: TakeInput,
    rig: Rig,
    out: str | Path,
    settings: ReconstructSettings,
    *,
    rig_text: str = "",
    use_cache: bool = True,
    progress: ProgressCallback | None = None,
) -> TakeResult:
    """Reconstruct one checked take (:func:`check_take`) into the folder ``out``.

    Writes ``out/<name>.c3d|.trc|.csv|.wide.csv|.json``, ``trajectories.npz``,
    ``viewer.html``, ``report/``, ``overlays/`` (videos only), ``settings.toml``
    (the settings used) and ``summary.json``; ``cache/`` holds the stage results.
    The stages: blobs, tracks, gaps filled and names, outputs; each one's time and
    figures are in the result's ``stages``.
    """
    out = Path(out)
    rig = _with_up(rig, settings)
    run = _Run(take, rig, out, settings, use_cache, progress or (lambda stage, done, total: None))
    run.cache.mkdir(parents=True, exist_ok=True)
    input_key = _input_fingerprint(take)
    input_key += [
        [str(p), _file_digest(p)] for p in _mask_files(settings, take.camera_names).values()
    ]
    input_key.append(settings.take.offsets)
    if not rig_text:
        from opticap.io.rigfile import rig_to_toml

        rig_text = rig_to_toml(rig)
    rig_key = hashlib.sha256(rig_text.encode()).hexdigest()

    blobs, stream, detect_key = _blob_stage(run, input_key, rig_key)
    traj = _label_stage(run, _track_stage(run, blobs, stream, detect_key))
    traj = traj.replace(metadata={k: v for k, v in traj.metadata.items() if k != "cache_key"})
    traj.save(out / "trajectories.npz")
    release_freed_memory()
    files, quality = _output_stage(run, traj, blobs, stream)
    result = TakeResult(take.name, out, traj, files, run.stages, quality.as_dict())
    record = {"format": SUMMARY_FORMAT, "version": SUMMARY_FORMAT_VERSION, **result.summary()}
    text = json.dumps(record, indent=1, allow_nan=False)
    write_text(out / "summary.json", text + "\n")
    return result
