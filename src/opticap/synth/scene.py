"""The scene description of a synthetic take: a small TOML file, every default written down.

Example (every key optional; these are the defaults)::

    format = "opticap-scene"  # what the file is, and its layout version (SCENE_FORMAT_VERSION)
    version = 1
    seed = 0

    [rig]
    preset = "ring-4"        # seed-2cam, ring-4, ring-8, ring-4-hd, ring-8-hd
    # file = "rig.toml"      # or a rig file of your own (relative to the scene file)
    fps = 25.0

    [motion]
    source = "cmu"           # cmu (packaged excerpt), a .c3d path, random, grid, spin
    start_s = 0.0
    duration_s = 4.0
    rigid_segments = false   # refit body segments as rigid bodies (exact rigid truth)
    n_markers = 10           # for random and grid

    [markers]
    diameter_mm = 40.0

    [render]
    mode = "colour"          # colour or ir
    supersample = 4
    exposure_ms = 0.0        # motion blur; 0 = sharp
    blur_samples = 5
    interlaced = false
    noise_sigma = 2.0
    occluders = true
    distractors = 3
    skin = true
    # light_dir = [1.0, 0.0, 0.5]  # colour: towards a light, world (z up); absent: headlight
    ambient = 0.35           # with light_dir: the unlit side's brightness, 0..1
    background = "studio"    # studio, dark (colour: a dark room), cluttered (colour: wall clutter)

    [video]
    kinds = ["lossless"]     # lossless (.mkv), lossy (H.264 4:2:0, .mp4)
    crf = 20
    lossless_codec = "h264"  # h264 (qp 0, lossless, fast) or ffv1

    [calibration]
    boards = false           # chessboard and ChArUco views per camera, floor board
    views = 12
    wand = false             # a wand waved through the volume
    wand_duration_s = 6.0
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from opticap.errors import SceneError
from opticap.fileio import toml_text
from opticap.synth.render import RenderSettings
from opticap.synth.room import BACKGROUNDS

__all__ = [
    "SCENE_FORMAT_VERSION",
    "CalibrationScene",
    "MotionScene",
    "RenderScene",
    "RigScene",
    "Scene",
    "load_scene",
    "scene_toml",
]

#: ``format`` and ``version`` at the top of a scene file. Both optional on read: a file
#: without them (hand-written, or written before #24) is version 1.
SCENE_FORMAT = "opticap-scene"
SCENE_FORMAT_VERSION = 1


@dataclass(frozen=True)
class RigScene:
    preset: str = "ring-4"
    file: str = ""
    fps: float = 25.0


@dataclass(frozen=True)
class MotionScene:
    source: str = "cmu"
    start_s: float = 0.0
    duration_s: float = 4.0
    rigid_segments: bool = False
    n_markers: int = 10


@dataclass(frozen=True)
class MarkerScene:
    diameter_mm: float = 40.0


#: The renderer's defaults are the scene's.
_RENDER = RenderSettings()


@dataclass(frozen=True)
class RenderScene:
    """The ``[render]`` table: :class:`~opticap.synth.render.RenderSettings` with the
    exposure in milliseconds (the marker size is ``[markers]``).

    ``light_dir`` is a list of three numbers in the file, absent for the headlight
    (None: TOML has no null, so :func:`scene_toml` leaves it out).
    """

    mode: str = _RENDER.mode
    supersample: int = _RENDER.supersample
    exposure_ms: float = _RENDER.exposure_s * 1e3
    blur_samples: int = _RENDER.blur_samples
    interlaced: bool = _RENDER.interlaced
    noise_sigma: float = _RENDER.noise_sigma
    occluders: bool = _RENDER.occluders
    distractors: int = _RENDER.distractors
    skin: bool = _RENDER.skin
    light_dir: tuple[float, float, float] | None = _RENDER.light_dir
    ambient: float = _RENDER.ambient
    background: str = _RENDER.background


@dataclass(frozen=True)
class VideoScene:
    kinds: tuple[str, ...] = ("lossless",)
    crf: int = 20
    lossless_codec: str = "h264"


@dataclass(frozen=True)
class CalibrationScene:
    boards: bool = False
    views: int = 12
    wand: bool = False
    wand_duration_s: float = 6.0


@dataclass(frozen=True)
class Scene:
    """A whole synthetic take's description."""

    seed: int = 0
    rig: RigScene = field(default_factory=RigScene)
    motion: MotionScene = field(default_factory=MotionScene)
    markers: MarkerScene = field(default_factory=MarkerScene)
    render: RenderScene = field(default_factory=RenderScene)
    video: VideoScene = field(default_factory=VideoScene)
    calibration: CalibrationScene = field(default_factory=CalibrationScene)
    base_dir: str = "."

    def to_dict(self) -> dict[str, Any]:
        """The description as TOML-ready tables (without ``base_dir``)."""
        out = asdict(self)
        out.pop("base_dir")
        out["video"]["kinds"] = list(self.video.kinds)
        if self.render.light_dir is None:
            out["render"].pop("light_dir")
        else:
            out["render"]["light_dir"] = list(self.render.light_dir)
        return out

    def validate(self, where: str | Path = "scene") -> Scene:
        """Check values; raise :class:`SceneError` naming the table and key."""

        def bad(key: str, message: str) -> SceneError:
            return SceneError(f"[{key}]: {message}", where)

        if self.rig.fps <= 0:
            raise bad("rig.fps", f"must be positive, got {self.rig.fps}")
        if self.motion.duration_s <= 0:
            raise bad("motion.duration_s", f"must be positive, got {self.motion.duration_s}")
        if self.motion.start_s < 0:
            raise bad("motion.start_s", f"must be >= 0, got {self.motion.start_s}")
        if self.markers.diameter_mm <= 0:
            raise bad("markers.diameter_mm", f"must be positive, got {self.markers.diameter_mm}")
        if self.render.mode not in ("colour", "ir"):
            raise bad("render.mode", f"must be 'colour' or 'ir', got {self.render.mode!r}")
        if not 1 <= self.render.supersample <= 16:
            raise bad("render.supersample", "must be 1..16")
        if self.render.exposure_ms < 0 or self.render.exposure_ms * 1e-3 > 1 / self.rig.fps:
            raise bad("render.exposure_ms", "must be between 0 and one frame time")
        light = self.render.light_dir
        if light is not None and (len(light) != 3 or not all(map(math.isfinite, light))):
            raise bad(
                "render.light_dir", f"must be three finite numbers [x, y, z], got {list(light)!r}"
            )
        if light is not None and not any(light):
            raise bad("render.light_dir", "must not be zero (a direction towards the light)")
        if not 0 <= self.render.ambient <= 1:
            raise bad("render.ambient", f"must be between 0 and 1, got {self.render.ambient}")
        if self.render.background not in BACKGROUNDS:
            raise bad(
                "render.background",
                f"must be one of {list(BACKGROUNDS)}, got {self.render.background!r}",
            )
        kinds = set(self.video.kinds)
        if not kinds or not kinds <= {"lossless", "lossy"}:
            raise bad(
                "video.kinds",
                f"must be a list of 'lossless' and/or 'lossy', got {self.video.kinds!r}",
            )
        if self.video.lossless_codec not in ("h264", "ffv1"):
            raise bad("video.lossless_codec", "must be 'h264' or 'ffv1'")
        if not 0 <= self.video.crf <= 51:
            raise bad("video.crf", "must be 0..51")
        if self.motion.n_markers < 1:
            raise bad("motion.n_markers", "must be at least 1")
        if self.calibration.views < 6 and self.calibration.boards:
            raise bad("calibration.views", "need at least 6 board views per camera")
        return self


_TABLES: dict[str, type] = {
    "rig": RigScene,
    "motion": MotionScene,
    "markers": MarkerScene,
    "render": RenderScene,
    "video": VideoScene,
    "calibration": CalibrationScene,
}


def _table(cls: type, values: Any, name: str, path: Path) -> Any:
    if not isinstance(values, Mapping):
        raise SceneError(f"[{name}] must be a table", path)
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise SceneError(f"[{name}]: unknown key(s) {unknown}; known: {sorted(known)}", path)
    default = cls()
    kwargs = {}
    for key, value in values.items():
        if getattr(default, key) is None:  # an optional list of numbers (render.light_dir)
            numbers = isinstance(value, list) and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value
            )
            if not numbers:
                raise SceneError(f"[{name}] {key}: expected a list of numbers, got {value!r}", path)
            kwargs[key] = tuple(float(v) for v in value)
            continue
        want = type(getattr(default, key))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if want is tuple and isinstance(value, list):
            value = tuple(value)
        if not isinstance(value, want) or (want is int and isinstance(value, bool)):
            raise SceneError(f"[{name}] {key}: expected {want.__name__}, got {value!r}", path)
        kwargs[key] = value
    return replace(default, **kwargs)


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene description."""
    path = Path(path)
    if not path.is_file():
        raise SceneError("scene file not found", path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"not valid TOML: {exc}", path) from None
    return scene_from_dict(data, path)


def scene_toml(scene: Scene) -> str:
    """The scene file's text: ``format``, ``version``, then every table, arrays on one line."""
    return toml_text({"format": SCENE_FORMAT, "version": SCENE_FORMAT_VERSION, **scene.to_dict()})


def scene_from_dict(data: Mapping[str, Any], path: str | Path = "scene") -> Scene:
    """A scene from parsed TOML tables (what :func:`load_scene` reads)."""
    path = Path(path)
    fmt = data.get("format", SCENE_FORMAT)
    if fmt != SCENE_FORMAT:
        raise SceneError(f"format = {fmt!r}: not an opticap scene file", path)
    version = data.get("version", SCENE_FORMAT_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise SceneError(f"version: expected a positive integer, got {version!r}", path)
    if version > SCENE_FORMAT_VERSION:
        raise SceneError(
            f"scene format version {version} is newer than this opticap reads "
            f"({SCENE_FORMAT_VERSION}); upgrade opticap",
            path,
        )
    data = {k: v for k, v in data.items() if k not in ("format", "version")}
    unknown = sorted(set(data) - set(_TABLES) - {"seed"})
    if unknown:
        raise SceneError(f"unknown table(s) {unknown}; known: ['seed', *{sorted(_TABLES)}]", path)
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise SceneError(f"seed: expected an integer, got {seed!r}", path)
    kwargs: dict[str, Any] = {"seed": seed, "base_dir": str(path.parent)}
    for name, cls in _TABLES.items():
        if name in data:
            kwargs[name] = _table(cls, data[name], name, path)
    return Scene(**kwargs).validate(path)
