"""The wide test bed: every real motion in ../shared/data, on rigs unlike ours, tracked and scored.

    .venv/bin/python benchmarks/generalise.py                 # the whole bed
    .venv/bin/python benchmarks/generalise.py --list          # the plan only
    .venv/bin/python benchmarks/generalise.py --only dance    # takes whose name has it
    .venv/bin/python benchmarks/generalise.py --colour-centre coverage  # the detector's option
    .venv/bin/python benchmarks/generalise.py --no-pixels     # observation-model takes only
    .venv/bin/python benchmarks/generalise.py --out /tmp/bed  # rendered takes kept (reused)
    .venv/bin/python benchmarks/generalise.py --set track.neighbours=false  # a tracker setting

**Motions.** Every C3D and TRC file under ``../shared/data`` with at least 15
physical markers (:func:`catalogue`): opticap's own reader first, py-c3d where it
refuses (PhoeniX's ``Dance.c3d`` and ``golfswing.c3d``), files neither reads
left out (said on stderr), and one file a trial where the same trial is stored
several times (the byte-order fixtures, the TRC export of a C3D). A point is a
physical marker unless the file lists it as an analysis output (``POINT:ANGLES``,
``FORCES``, ``MOMENTS``, ``POWERS``, ``SCALARS``, ``REACTIONS``), it is a
Plug-in Gait model output (segment origins and axes such as ``LFEO``,
``PELA``, joint centres ``*HipCenter*``), it is unnamed (``*12``, ``#``), or it
lies within 5 mm of another marker (a copy). The up axis is found from the
motion itself (:func:`up_axis`): of the axes along which the lowest marker stays
steady (the floor), the one with the largest spread of the body in a frame, and
its sign so that the floor side is the steadier one.

**Placement.** A window of the take's length (6 s at most) where the performer
stays in the 4 x 3 m volume (its main horizontal direction along the 4 m side)
and the most samples are valid; the floor at the lowest marker's 1st percentile
(:func:`~opticap.synth.motion.place_in_volume`); resampled to the camera rate by
the synth's cubic spline (gaps over 0.1 s stay gaps).

**Rigs.** 2, 4 or 8 cameras on a ring 3-5 m from the volume's centre (8 and
4 evenly, 2 a quarter turn apart: opposite cameras would see along each
other's rays), at 1.5-2.5 m height (seeded), aimed at the performer (1 m high
at the centre), realistic lens distortion, the focal length chosen so that the
performer's whole window fits each image with a 5 % margin (a horizontal field
of view of 90 deg at the most: the lens distortion of a wider one folds over
at the corners). Every combination of cameras {2, 4, 8} x rate {25, 50, 100}
x markers {colour 40 mm balls, IR 14 mm} x image {720x480, 1280x720} is one
take (36), each motion in three cells at random (seeded). A colour ball is
40 mm unless the motion's closest markers are nearer than that (then 80 % of
their distance: balls do not intersect).

**Observation.** Most takes are 2D centroids from the synth's observation model
(:func:`~opticap.synth.observe.observe`: projected centres with detection noise,
drops, merges, occlusion, false blobs and static reflections; colour: 0.25 px
noise, 0.1 false blobs a camera-frame, 2 static orange objects; IR: the model's
defaults, 0.15 px, 0.3, 1). Eight are rendered as pixels
(:func:`~opticap.synth.take.write_take`, motion blur) and go through the
detectors (:func:`~opticap.detect.run.detect_take`: the seed's colour
thresholds, the bright-blob detector). They look like ours (the grey studio) and unlike
ours: a dark room, a cluttered one, and a light from one side (colour balls:
the lit side is brighter, the dark side 35 % of it). Body occluders are drawn only for the CMU
marker set (the synth's body model needs its markers); other sets' markers hide
only each other, so their geometric limit is higher than a real body's.

**Scores** (with the true rig: calibration is measured elsewhere), per take,
of the tracks an export holds (the strays, ghosts and static ones,
:func:`~opticap.tracking.strays.find_strays`, left out; ``strays`` counts them),
against the truth markers seen by two or more cameras (the *geometric limit*,
from the truth and the occluders; ``limit`` is its share of the valid truth):
``found`` (share of the limit within 15 mm), ``swaps`` (an output track that
carries two truth markers, :func:`~opticap.evaluate.evaluate_trajectories`),
``flagged`` (swaps at a frame where the tracker recorded an undecidable
re-identification of that track, within 2 frames), ``fragments`` per truth
marker, ``returns`` (a track measured again after one or more frames without a
measurement, plus the new tracks started at undecidable returns),
``undecidable`` (the tracker's undecidable returns, and their share of the
returns), ``ghosts`` (share of output samples within 15 mm of no truth marker),
``median_mm`` (error of the matched samples, the true world), ``fastest step``
(how far the fastest marker moves in a frame, its 99th percentile: a golf club's
head at 25-50 fps moves farther in a frame than any tracker can follow). Then the worst
takes and the table of every take as Markdown. One JSON line per take.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
import tomllib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.errors import OpticapError  # noqa: E402
from opticap.evaluate import evaluate_trajectories  # noqa: E402
from opticap.io.c3d import MarkerMotion, read_c3d  # noqa: E402
from opticap.io.rigfile import load_rig, save_rig  # noqa: E402
from opticap.io.trc import read_trc  # noqa: E402
from opticap.model.rig import Rig  # noqa: E402
from opticap.model.trajectories import Status, Trajectories  # noqa: E402
from opticap.reconstruct import load_settings  # noqa: E402
from opticap.synth.motion import CMU_BODY_MARKERS, MotionSampler, place_in_volume  # noqa: E402
from opticap.synth.observe import ObservationModel, observe  # noqa: E402
from opticap.synth.rigs import ring_rig  # noqa: E402
from opticap.tracking.strays import find_strays  # noqa: E402
from opticap.tracking.track import TrackSettings, track_take  # noqa: E402

DATA = ROOT.parent / "shared" / "data"

#: C3D POINT parameters that list analysis outputs stored as points.
ANALYSIS_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")

#: Plug-in Gait model outputs stored as points: segment origin / anterior / lateral /
#: proximal points, joint centres, and unnamed or placeholder points.
MODEL_OUTPUT = re.compile(
    r"^(?:[LR]?(?:PEL|FE|TI|FO|TO|HU|RA|HN|CL|HE|HED|TR|TRX)[OAPL]|.*Hip(?:Center|Centre).*"
    r")$"
)

#: Unnamed points (``*12``, ``#``, empty); dropped beside named markers (unlabelled
#: leftovers), kept where a file names none (PhaseSpace's sample).
UNNAMED = re.compile(r"^(?:\*\d+|#|point\d+|)$")

#: Files that hold a trial stored again elsewhere in the catalogue (kept: the first).
SAME_TRIAL = {
    "Eb015pr.c3d": "Eb015pi.c3d",
    "Eb015si.c3d": "Eb015pi.c3d",
    "Eb015sr.c3d": "Eb015pi.c3d",
    "Eb015vi.c3d": "Eb015pi.c3d",
    "Eb015vr.c3d": "Eb015pi.c3d",
    "Gait.trc": "Gait.c3d",
}

MIN_MARKERS = 15
VOLUME_XY_M = (4.0, 3.0)
MAX_SECONDS = 6.0
COPY_M = 0.012
MAX_FOV_DEG = 90.0


# ----------------------------------------------------------------------------- motions
def _analysis_names(path: Path) -> set[str]:
    """Names a C3D file lists as analysis outputs (angles, forces, ...)."""
    try:
        import ezc3d

        point = ezc3d.c3d(str(path), extract_forceplat_data=False)["parameters"]["POINT"]
    except Exception:  # a file ezc3d refuses has no groups to read
        return set()
    return {str(v).strip() for g in ANALYSIS_GROUPS if g in point for v in point[g]["value"] or []}


def _read_py_c3d(path: Path) -> MarkerMotion:
    """A C3D file through py-c3d (for files opticap's reader refuses)."""
    import c3d

    with warnings.catch_warnings(), path.open("rb") as handle:
        warnings.simplefilter("ignore")
        reader = c3d.Reader(handle)
        labels = [str(s).strip() for s in reader.point_labels]
        units_param = reader.get("POINT:UNITS")
        units = units_param.string_value.strip().lower() if units_param else "mm"
        rate = float(reader.point_rate)
        frames = [pts.copy() for _, pts, _ in reader.read_frames()]
    raw = np.stack(frames)  # (F, M, 5): x, y, z, residual, cameras
    xyz = np.where((raw[..., 3:4] >= 0), raw[..., :3], np.nan)
    scale = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[units]
    names = tuple(n if n else f"point{k}" for k, n in enumerate(labels))  # unique
    return MarkerMotion(names=names, points_world=xyz * scale, rate_hz=rate, source_units=units)


def read_motion(path: Path) -> tuple[MarkerMotion, str]:
    """The file's motion and the reader that read it."""
    if path.suffix.lower() == ".trc":
        return read_trc(path), "opticap"
    try:
        return read_c3d(path), "opticap"
    except OpticapError:
        return _read_py_c3d(path), "py-c3d"


def physical_markers(motion: MarkerMotion, path: Path) -> MarkerMotion:
    """The motion without analysis outputs, model outputs, unnamed points and copies."""
    outputs = _analysis_names(path) if path.suffix.lower() == ".c3d" else set()
    unnamed = [bool(UNNAMED.match(n)) for n in motion.names]
    keep = [
        n
        for n, blank in zip(motion.names, unnamed, strict=True)
        if n not in outputs and not MODEL_OUTPUT.match(n) and (all(unnamed) or not blank)
    ]
    if not keep:
        return motion.select([])
    m = motion.select(keep)
    points = m.points_world
    valid = np.isfinite(points).all(axis=-1)
    kept: list[int] = []
    for j in np.argsort(-valid.sum(axis=0), kind="stable").tolist():
        if not valid[:, j].any():
            continue
        copy = False
        for k in kept:
            both = valid[:, j] & valid[:, k]
            if (
                both.any()
                and np.median(np.linalg.norm(points[both, j] - points[both, k], axis=1)) < COPY_M
            ):
                copy = True
                break
        if not copy:
            kept.append(j)
    return m.select([m.names[j] for j in sorted(kept)])


def up_axis(points: np.ndarray, rate_hz: float) -> np.ndarray:
    """The motion's up direction (a signed unit axis), from the motion alone.

    The axis along which the body spreads most in a frame (its median over the
    take of the markers' highest less lowest coordinate: a person's height); up
    points away from the end whose extreme marker moves least (a foot standing
    on the floor is still; the head moves with the body), +axis when both are
    still (a static trial).
    """
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lo = np.nanmin(points, axis=1)
        hi = np.nanmax(points, axis=1)
        spread = np.nanmedian(hi - lo, axis=0)
    axis = int(np.nanargmax(spread))
    coordinate = np.where(np.isfinite(points).all(axis=-1), points[..., axis], np.nan)
    speed = np.linalg.norm(np.diff(points, axis=0), axis=-1) * rate_hz  # (F-1, M)

    def extreme_speed(pick: Any) -> float:
        rows = np.isfinite(coordinate[:-1]).any(axis=1)
        idx = pick(np.where(np.isfinite(coordinate[:-1][rows]), coordinate[:-1][rows], np.nan))
        v = speed[rows][np.arange(int(rows.sum())), idx]
        return float(np.nanmedian(v)) if np.isfinite(v).any() else 0.0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        v_low = extreme_speed(lambda c: np.nanargmin(c, axis=1))
        v_high = extreme_speed(lambda c: np.nanargmax(c, axis=1))
    up = np.zeros(3)
    up[axis] = -1.0 if v_high < 0.8 * v_low and v_low > 0.05 else 1.0
    return up


def _z_up(motion: MarkerMotion) -> tuple[MarkerMotion, str]:
    up = up_axis(motion.points_world, motion.rate_hz)
    name = ("-" if up.sum() < 0 else "+") + "xyz"[int(np.argmax(np.abs(up)))]
    # A proper rotation taking ``up`` to z, keeping the other axes' order.
    k = int(np.argmax(np.abs(up)))
    s = float(up[k])
    R = np.zeros((3, 3))
    R[2, k] = s
    a, b = [i for i in range(3) if i != k]
    R[0, a] = 1.0
    R[1, b] = 1.0
    if np.linalg.det(R) < 0:
        R[1, b] = -1.0
    return dataclasses.replace(motion, points_world=motion.points_world @ R.T), name


def _horizontal_frame(points: np.ndarray) -> np.ndarray:
    """Rotation about z putting the main horizontal direction of ``points`` along x."""
    xy = points[np.isfinite(points).all(axis=-1)][:, :2]
    xy = xy - xy.mean(axis=0)
    w, v = np.linalg.eigh(xy.T @ xy)
    d = v[:, int(np.argmax(w))]
    c, s = d[0], d[1]
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _extent(points: np.ndarray) -> np.ndarray:
    xyz = points[np.isfinite(points).all(axis=-1)]
    return xyz.max(axis=0) - xyz.min(axis=0) if len(xyz) else np.full(3, np.inf)


def choose_window(motion: MarkerMotion, seconds: float) -> tuple[float, float]:
    """Start and length (s) of the window that fits the volume with the most valid samples."""
    length = min(seconds, motion.duration_s)
    while True:
        best: tuple[float, float] | None = None
        n = max(int((motion.duration_s - length) / 0.25), 0) + 1
        for i in range(n):
            start = 0.25 * i
            w = motion.window(start, start + length)
            pts = w.points_world @ _horizontal_frame(w.points_world).T
            ext = _extent(pts)
            if ext[0] <= VOLUME_XY_M[0] - 0.4 and ext[1] <= VOLUME_XY_M[1] - 0.4:
                share = float(np.isfinite(pts).all(axis=-1).mean())
                if best is None or share > best[0] + 1e-9:
                    best = (share, start)
        if best is not None or length <= 1.0:
            return (best[1] if best else 0.0), length
        length = max(length / 2, 1.0)


@dataclass(frozen=True)
class Motion:
    """A motion of the catalogue, z up, in its window, placed in the volume."""

    key: str
    path: str
    reader: str
    up: str
    start_s: float
    motion: MarkerMotion
    min_distance_m: float

    @property
    def cmu(self) -> bool:
        return set(CMU_BODY_MARKERS) <= set(self.motion.names)


def _min_distance(points: np.ndarray) -> float:
    """The smallest, over marker pairs, median distance over frames."""
    F, M, _ = points.shape
    step = max(F // 60, 1)
    sub = points[::step]
    d = np.linalg.norm(sub[:, :, None] - sub[:, None, :], axis=-1)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        med = np.nanmedian(d, axis=0)
    med[np.arange(M), np.arange(M)] = np.inf
    return float(np.nanmin(med))


def catalogue(verbose: bool = True) -> list[Motion]:
    """Every real motion with at least 15 physical markers, ready to render."""
    files = sorted((DATA / "c3d").rglob("*.c3d")) + sorted((DATA / "trc").rglob("*.trc"))
    out: list[Motion] = []
    for path in files:
        if path.name in SAME_TRIAL:
            continue
        try:
            raw, reader = read_motion(path)
        except Exception as exc:
            if verbose:
                print(f"generalise: {path.name}: left out, neither reader: {exc}", file=sys.stderr)
            continue
        phys = physical_markers(raw, path)
        if phys.n_markers < MIN_MARKERS:
            if verbose:
                print(
                    f"generalise: {path.name}: left out, {phys.n_markers} physical markers",
                    file=sys.stderr,
                )
            continue
        zup, up = _z_up(phys)
        start, length = choose_window(zup, MAX_SECONDS)
        w = zup.window(start, start + length)
        w = dataclasses.replace(
            w, points_world=w.points_world @ _horizontal_frame(w.points_world).T
        )
        valid = np.isfinite(w.points_world).all(axis=-1)
        w = w.select([n for j, n in enumerate(w.names) if valid[:, j].mean() > 0.05])
        placed = place_in_volume(w, floor="markers")
        key = path.stem.lower()
        out.append(
            Motion(
                key, str(path.relative_to(DATA)), reader, up, start, placed,
                _min_distance(placed.points_world),
            )
        )  # fmt: skip
    return out


# ----------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class TakeSpec:
    """One take of the bed: a motion on a rig, observed or rendered."""

    name: str
    motion: str
    n_cameras: int
    fps: float
    markers: str  # "colour" (40 mm balls) or "ir" (14 mm)
    size: tuple[int, int]
    radius_m: float
    heights_m: tuple[float, float]
    pixels: bool
    look: str  # rendered takes: "studio", "dark", "cluttered", "side-lit"
    seed: int


CAMERAS = (2, 4, 8)
RATES = (25.0, 50.0, 100.0)
MARKERS = ("colour", "ir")
SIZES = ((720, 480), (1280, 720))

#: The cells rendered as pixels: (cameras, fps, markers, size) -> look. The
#: hardest cells (2 cameras at 25 fps; IR 14 mm at 720x480 with 8 cameras) are among them.
PIXEL_CELLS: dict[tuple[int, float, str, tuple[int, int]], str] = {
    (2, 25.0, "colour", (720, 480)): "studio",
    (8, 50.0, "ir", (720, 480)): "studio",
    (4, 50.0, "colour", (1280, 720)): "side-lit",
    (4, 100.0, "ir", (720, 480)): "studio",
    (8, 25.0, "colour", (720, 480)): "cluttered",
    (2, 50.0, "ir", (1280, 720)): "studio",
    (4, 25.0, "colour", (720, 480)): "dark",
    (2, 100.0, "colour", (720, 480)): "side-lit",
}


def plan(motions: list[Motion], seed: int = 0) -> list[TakeSpec]:
    """Every cell of cameras x rate x markers x image, the motions assigned in turn."""
    rng = np.random.default_rng(seed)
    specs: list[TakeSpec] = []
    if not motions:
        return specs
    cells = [(c, f, m, s) for c in CAMERAS for f in RATES for m in MARKERS for s in SIZES]
    # Every motion in the same number of cells (give or take one), at random.
    order = rng.permutation(len(cells))
    assigned = {int(cell): motions[k % len(motions)] for k, cell in enumerate(order)}
    for i, (c, f, m, s) in enumerate(cells):
        motion = assigned[i]
        h0 = float(rng.uniform(1.5, 2.5))
        h1 = float(rng.uniform(1.5, 2.5))
        look = PIXEL_CELLS.get((c, f, m, s))
        specs.append(
            TakeSpec(
                name=f"{motion.key}-{c}cam-{f:g}fps-{m}-{s[0]}x{s[1]}",
                motion=motion.key, n_cameras=c, fps=f, markers=m, size=s,
                radius_m=round(float(rng.uniform(3.0, 5.0)), 2),
                heights_m=(round(h0, 2), round(h1, 2)), pixels=look is not None,
                look=look or "", seed=1000 + i,
            )
        )  # fmt: skip
    return specs


# ----------------------------------------------------------------------------- rigs
def take_rig(spec: TakeSpec, points: np.ndarray) -> Rig:
    """The take's ring, its focal length fitting the performer's window in every image."""
    target = (0.0, 0.0, 1.0)
    xyz = points[np.isfinite(points).all(axis=-1)]
    lo, hi = np.percentile(xyz, 0.5, axis=0), np.percentile(xyz, 99.5, axis=0)
    box = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    w, h = spec.size
    unit = _ring(spec, target, 1.0)
    focal = math.inf
    for cam in unit.cameras:
        c = box @ cam.R_cam_from_world.T + cam.t_cam_from_world
        c = c[c[:, 2] > 0.1]
        focal = min(focal, 0.95 * (w / 2) / float(np.max(np.abs(c[:, 0] / c[:, 2]))))
        focal = min(focal, 0.95 * (h / 2) / float(np.max(np.abs(c[:, 1] / c[:, 2]))))
    focal = max(focal, (w / 2) / math.tan(math.radians(MAX_FOV_DEG / 2)))
    return _ring(spec, target, focal)


def _ring(spec: TakeSpec, target: tuple[float, float, float], focal: float) -> Rig:
    """Cameras evenly on the ring; two cameras stand a quarter turn apart (as a lab
    with two would put them: opposite cameras see along each other's rays)."""
    n = 4 if spec.n_cameras == 2 else spec.n_cameras
    rig = ring_rig(
        n, spec.size, spec.radius_m, spec.heights_m, target, focal_px=focal, seed=spec.seed
    )
    if spec.n_cameras == 2:
        rig = Rig(rig.cameras[:2], rig.world, rig.metadata)
    return rig


def ball_diameter_m(spec: TakeSpec, motion: Motion) -> float:
    if spec.markers == "ir":
        return 0.014
    return float(min(0.040, max(0.014, 0.8 * motion.min_distance_m)))


def observation_model(spec: TakeSpec, diameter_m: float) -> ObservationModel:
    if spec.markers == "ir":
        return ObservationModel(marker_diameter_m=diameter_m, seed=spec.seed)
    return ObservationModel(
        noise_px=0.25, marker_diameter_m=diameter_m, false_per_camera_frame=0.1,
        static_reflections=2, seed=spec.seed,
    )  # fmt: skip


# ----------------------------------------------------------------------------- a take
@dataclass(frozen=True, eq=False)
class TakeInput:
    """What a take gives the tracker and the scorer."""

    rig: Rig
    blobs: Any
    fps: float
    truth: Trajectories
    seen: np.ndarray  # (F, M) bool: the truth markers two or more cameras see
    diameter_m: float
    seconds_input: float  # rendering and detection (pixels) or observation


def _times(motion: Motion, fps: float) -> np.ndarray:
    n = int(math.floor(motion.motion.duration_s * fps + 1e-6)) + 1
    return np.arange(n) / fps


def observed_take(spec: TakeSpec, motion: Motion) -> TakeInput:
    """2D centroids of the take from the synth's observation model."""
    t0 = time.perf_counter()
    points = MotionSampler(motion.motion).at(_times(motion, spec.fps))
    rig = take_rig(spec, points)
    diameter = ball_diameter_m(spec, motion)
    obs = observe(
        points, rig, observation_model(spec, diameter), fps=spec.fps, names=motion.motion.names
    )
    seen = obs.n_views >= 2
    return TakeInput(rig, obs.blobs, spec.fps, obs.truth, seen, diameter, time.perf_counter() - t0)


def _render_settings(spec: TakeSpec) -> dict[str, Any]:
    render: dict[str, Any] = {
        "mode": "colour" if spec.markers == "colour" else "ir",
        "supersample": 2,
        "exposure_ms": 2.0 if spec.look != "side-lit" else 4.0,
        "blur_samples": 3,
        "distractors": 2,
    }
    if spec.look in ("dark", "cluttered"):
        render["background"] = spec.look
    if spec.look == "side-lit":
        render["light_dir"] = [1.0, 0.3, 0.4]
    return render


def rendered_take(
    spec: TakeSpec, motion: Motion, out: Path, colour_centre: str = "chroma"
) -> TakeInput:
    """The take rendered as pixels (kept in ``out``) and detected (``colour_centre``:
    :attr:`~opticap.detect.colour.ColourSettings.centre`)."""
    from opticap.detect.bright import BrightSettings
    from opticap.detect.colour import ColourSettings
    from opticap.detect.run import detect_take
    from opticap.io.c3d import write_c3d
    from opticap.synth.scene import scene_from_dict
    from opticap.synth.take import write_take

    folder = out / spec.name
    t0 = time.perf_counter()
    if not (folder / "take" / "manifest.json").is_file():
        folder.mkdir(parents=True, exist_ok=True)
        points = MotionSampler(motion.motion).at(_times(motion, spec.fps))
        save_rig(take_rig(spec, points), folder / "rig.toml")
        m = motion.motion
        write_c3d(
            folder / "motion.c3d", Trajectories.from_positions(m.points_world, m.names, m.rate_hz)
        )
        scene = {
            "seed": spec.seed,
            "rig": {"file": str(folder / "rig.toml"), "fps": spec.fps},
            "motion": {
                "source": str(folder / "motion.c3d"),
                "duration_s": round(m.duration_s - 0.02, 3),
            },
            "markers": {"diameter_mm": round(1e3 * ball_diameter_m(spec, motion), 2)},
            "render": _render_settings(spec),
            "video": {"kinds": ["lossless"]},
        }
        write_take(scene_from_dict(scene), folder / "take", workers=2)
    take = folder / "take"
    rig = load_rig(take / "rig.toml")
    detector = (
        ColourSettings(centre=colour_centre)  # type: ignore[arg-type]
        if spec.markers == "colour"
        else BrightSettings()
    )
    blobs = detect_take(take / "videos", dict.fromkeys(rig.names, detector), rig=rig, workers=2)
    truth = Trajectories.load(take / "truth" / "trajectories.npz")
    image = np.load(take / "truth" / "image_truth.npz")
    seen = (image["visible_fraction"] >= 0.5).sum(axis=0) >= 2
    diameter = ball_diameter_m(spec, motion)
    return TakeInput(
        rig, blobs, spec.fps, truth, seen[: truth.n_frames], diameter, time.perf_counter() - t0
    )


def _returns(tracks: Trajectories) -> int:
    """Measured samples that follow one or more frames without a measurement, in a track."""
    measured = tracks.status == Status.MEASURED
    started = np.maximum.accumulate(measured, axis=0)
    back = measured[1:] & ~measured[:-1] & started[:-1]
    return int(back.sum())


def fastest_step_mm(truth: Trajectories) -> float:
    """How far the fastest marker moves in a frame (its 99th percentile), mm."""
    step = np.linalg.norm(np.diff(truth.positions, axis=0), axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        per_marker = np.nanpercentile(step, 99, axis=0)
    return 1e3 * float(np.nanmax(per_marker)) if np.isfinite(per_marker).any() else math.nan


def score_take(
    spec: TakeSpec, take: TakeInput, settings: TrackSettings | None = None
) -> dict[str, Any]:
    """Track the take (``settings``: the tracker's defaults) and score it against its truth."""
    t0 = time.perf_counter()
    tracks = track_take(take.blobs, take.rig, take.fps, settings)
    seconds_track = time.perf_counter() - t0
    # What the exports hold: the strays (ghosts, static) are left out.
    strays = find_strays(tracks, spec.n_cameras)
    gone = {s.track for s in strays}
    if gone and len(gone) < tracks.n_markers:
        tracks = tracks.select_markers([m for m in tracks.marker_ids if m not in gone])
    truth = take.truth
    score = evaluate_trajectories(tracks, truth, expected=take.seen)
    ambiguities = tracks.metadata.get("ambiguities", [])
    flagged = 0
    for event in score.swap_events:
        for a in ambiguities:
            near = abs(int(a["frame"]) - int(event.frame)) <= 2
            if near and (a["new_track"] == event.found_id or event.found_id in a["candidates"]):
                flagged += 1
                break
    valid = np.isfinite(truth.positions).all(axis=-1)
    n_returns = _returns(tracks) + len(ambiguities)
    marker_seconds = float(valid.sum()) / take.fps
    return {
        "take": spec.name,
        "motion": spec.motion,
        "cameras": spec.n_cameras,
        "fps": spec.fps,
        "markers": spec.markers,
        "diameter_mm": round(1e3 * take.diameter_m, 1),
        "size": f"{spec.size[0]}x{spec.size[1]}",
        "input": f"pixels ({spec.look})" if spec.pixels else "observation model",
        "frames": truth.n_frames,
        "truth_markers": truth.n_markers,
        "tracks": tracks.n_markers,
        "strays": len(gone),
        "limit": round(float(take.seen.sum() / max(valid.sum(), 1)), 4),
        "found": round(float(score.completeness), 4),
        "swaps": int(score.n_swaps),
        "flagged": flagged,
        "unflagged": int(score.n_swaps) - flagged,
        "flagged_per_1000_marker_s": round(1000 * flagged / max(marker_seconds, 1e-9), 3),
        "fragments_per_marker": round(score.n_fragments / max(truth.n_markers, 1), 3),
        "returns": n_returns,
        "undecidable": len(ambiguities),
        "undecidable_share": round(len(ambiguities) / max(n_returns, 1), 4),
        "ghosts": round(float(score.false_rate), 5),
        "median_mm": round(float(score.error_world.median_mm), 3),
        "fastest_step_mm": round(fastest_step_mm(truth), 1),
        "seconds_input": round(take.seconds_input, 1),
        "seconds_track": round(seconds_track, 2),
    }


# ----------------------------------------------------------------------------- the report
COLUMNS = (
    ("take", "take"), ("input", "input"), ("limit", "limit"), ("found", "found"),
    ("swaps", "swaps"), ("flagged", "flagged"), ("fragments_per_marker", "frag/marker"),
    ("undecidable", "undecidable"), ("undecidable_share", "undec. share"),
    ("ghosts", "ghosts"), ("median_mm", "median mm"), ("fastest_step_mm", "fastest step mm"),
)  # fmt: skip


def markdown_table(rows: list[dict[str, Any]]) -> str:
    head = "| " + " | ".join(title for _, title in COLUMNS) + " |"
    rule = "|" + "|".join(" --- " for _ in COLUMNS) + "|"
    body = ["| " + " | ".join(str(r[key]) for key, _ in COLUMNS) + " |" for r in rows]
    return "\n".join([head, rule, *body])


def acceptance(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The issue's acceptance figures over the bed (takes of 10 s or less for fragments)."""

    def worst(key: str, pick: Any, where: Any = lambda r: True) -> Any:
        chosen = [r for r in rows if where(r)]
        return pick(chosen, key=lambda r: r[key])[key] if chosen else None

    return {
        "takes": len(rows),
        "pixel_takes": sum(r["input"].startswith("pixels") for r in rows),
        "unflagged_swaps_total": sum(r["unflagged"] for r in rows),
        "takes_with_unflagged_swaps": sum(r["unflagged"] > 0 for r in rows),
        "flagged_per_1000_marker_s_max": worst("flagged_per_1000_marker_s", max),
        "found_min_4plus": worst("found", min, lambda r: r["cameras"] >= 4),
        "found_min_2": worst("found", min, lambda r: r["cameras"] == 2),
        "fragments_per_marker_max": worst("fragments_per_marker", max),
        "undecidable_share_max": worst("undecidable_share", max),
        "ghosts_max": worst("ghosts", max),
        "median_mm_ir_720x480_max": worst(
            "median_mm", max, lambda r: r["markers"] == "ir" and r["size"] == "720x480"
        ),
    }


def run(
    specs: list[TakeSpec], motions: dict[str, Motion], out: Path, colour_centre: str = "chroma",
    settings: TrackSettings | None = None,
) -> Iterator[dict[str, Any]]:  # fmt: skip
    for spec in specs:
        motion = motions[spec.motion]
        if spec.pixels:
            take = rendered_take(spec, motion, out, colour_centre)
        else:
            take = observed_take(spec, motion)
        yield score_take(spec, take, settings)


def _track_settings(assignments: list[str]) -> TrackSettings | None:
    """The tracker's settings with ``track.KEY=VALUE`` overrides (TOML values)."""
    if not assignments:
        return None
    overrides: dict[str, Any] = {}
    for item in assignments:
        key, sep, value = item.partition("=")
        if not sep or not key.startswith("track."):
            raise ValueError(f"{item!r}: expected track.KEY=VALUE")
        try:
            overrides[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ValueError(f"{item!r}: {value.strip()!r} is not a TOML value") from None
    return load_settings(None, overrides).track


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--only", nargs="+", default=None, help="takes whose name contains one of these"
    )
    parser.add_argument(
        "--colour-centre", choices=("chroma", "coverage"), default="chroma",
        help="the colour detector's centre weight for the rendered takes",
    )  # fmt: skip
    parser.add_argument("--no-pixels", action="store_true", help="skip the rendered takes")
    parser.add_argument("--list", action="store_true", help="print the plan and stop")
    parser.add_argument("--seed", type=int, default=0, help="the plan's seed")
    parser.add_argument("--out", type=Path, default=Path("/tmp/opticap-generalise"))
    parser.add_argument(
        "--set", action="append", default=[], metavar="track.KEY=VALUE",
        help="a tracker setting as in a settings file (track.neighbours=false), repeatable",
    )  # fmt: skip
    args = parser.parse_args()
    try:
        settings = _track_settings(args.set)
    except (OpticapError, ValueError) as exc:
        print(f"generalise: --set: {exc}", file=sys.stderr)
        return 2
    warnings.filterwarnings("ignore", category=RuntimeWarning)  # NaN statistics of gappy motions
    if not DATA.is_dir():
        print(f"generalise: no shared data in {DATA}; nothing to do", file=sys.stderr)
        return 0
    motions = {m.key: m for m in catalogue()}
    specs = plan(list(motions.values()), args.seed)
    if args.only:
        specs = [s for s in specs if any(part in s.name for part in args.only)]
    if args.no_pixels:
        specs = [s for s in specs if not s.pixels]
    if args.list:
        for m in motions.values():
            print(json.dumps({
                "motion": m.key, "file": m.path, "reader": m.reader, "up": m.up,
                "window_s": [m.start_s, round(m.start_s + m.motion.duration_s, 2)],
                "markers": m.motion.n_markers, "rate_hz": round(m.motion.rate_hz, 2),
                "closest_mm": round(1e3 * m.min_distance_m, 1), "body_occluders": m.cmu,
            }))  # fmt: skip
        for s in specs:
            print(json.dumps(dataclasses.asdict(s)))
        return 0
    rows = []
    for row in run(specs, motions, args.out, args.colour_centre, settings):
        rows.append(row)
        print(json.dumps(row), flush=True)
    worst = sorted(rows, key=lambda r: (-r["unflagged"], r["found"]))[:5]
    print("\nworst takes (unflagged swaps, then found):")
    for r in worst:
        print(f"  {r['take']}: {r['unflagged']} unflagged swaps, found {r['found']}, {r['input']}")
    print("\n" + markdown_table(rows) + "\n")
    print(json.dumps({"acceptance": acceptance(rows)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
