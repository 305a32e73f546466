"""Scenes for the tracker's acceptance: a marker hidden from every camera, markers crossing.

Issue #6 asks for "the seed's occlusion test, rendered: a marker hidden from
every camera for 9, 21 and 32 frames at 25 fps while the body moves,
re-identified correctly each time (the seed failed at 32); with two
neighbouring markers hidden together for 32 frames, no swap" and "two markers
crossing close to each other: no swap". This module builds those scenes at two
levels:

- **2D observations** (:func:`seed_occlusion_scene`, :func:`crossing_scene`):
  the packaged CMU motion seen by a ring of 720x480 cameras
  (:func:`opticap.synth.rigs.ring_rig`, as ``preset_rig("ring-4")``) through
  :func:`opticap.synth.observe.observe`, with its ``hidden`` mask for the
  deliberate hiding. Fast (a fraction of a second), for unit tests.
- **Video** (:func:`render_track_scene`): the same truth rendered through the
  real renderer (a hidden marker is simply not drawn in its frames), lossless,
  for the full pipeline, detection included.

How the hidden marker is chosen
-------------------------------
The seed's tracker failed after 32 frames because the marker "moved off the
predicted path", so the scene hides a marker that moves a lot while hidden:
among the wrist and knee markers (:data:`SINGLE_CANDIDATES`), over every
window of the excerpt, the marker and window whose **displacement** from the
last frame it is seen before the gap to the first frame it is seen again is
largest, provided it is seen by two or more cameras in those two frames and in
at least 90 % of the ``margin_frames`` before and after (body occlusion as the
model has it, no drops). With ``together=True`` two **neighbouring** markers
are hidden for the same frames: the pair (any two markers staying within
:data:`NEIGHBOUR_MAX_M` of each other over the whole excerpt) whose smaller
displacement is largest. The final observation (with the model's drops) must
still show the hidden markers in two or more cameras just before and just
after the gap; otherwise the next best choice is taken.

The crossing scene
------------------
Two extra markers (``CROSS_A``, ``CROSS_B``) move at walking speeds (1.0 to
1.5 m/s, seeded) on horizontal straight lines at an angle of 45 to 135 degrees,
both riding the same vertical bob (4 cm, about 1.8 Hz) so that their paths are
curved; their relative motion is then a straight line, so the closest approach
is exactly ``min_distance_m`` at the middle frame, the offset between them
perpendicular to their relative velocity (in a seeded direction). The CMU body
markers walk around them; the crossing point is the point of a small grid in
the volume farthest from the body (at least 0.2 m from every body marker over
the take) where both markers are seen by two or more cameras for 10 frames
either side of the crossing.

Examples
--------
>>> scene = seed_occlusion_scene(9)
>>> (event,) = scene.events
>>> scene.hidden.sum(axis=0)[event.marker], scene.observation.visible.shape
(np.int64(9), (49, 4, 41))
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from opticap.errors import SceneError
from opticap.model.arrays import B1, F8, I8
from opticap.model.rig import Rig
from opticap.progress import ProgressCallback
from opticap.synth.motion import (
    CMU_BODY_MARKERS,
    MotionSampler,
    body_capsules,
    cmu_excerpt,
    place_in_volume,
)
from opticap.synth.observe import Observation, ObservationModel, observe
from opticap.synth.rigs import ring_rig

if TYPE_CHECKING:
    from opticap.synth.render import RenderSettings

__all__ = [
    "CROSSING_MARKERS",
    "NEIGHBOUR_MAX_M",
    "SCENE_MODEL",
    "SINGLE_CANDIDATES",
    "CrossingEvent",
    "HiddenEvent",
    "TrackScene",
    "crossing_scene",
    "render_track_scene",
    "seed_occlusion_scene",
]

logger = logging.getLogger(__name__)


#: Markers the single-marker occlusion scene may hide (wrists and knees).
SINGLE_CANDIDATES: tuple[str, ...] = ("LWRA", "LWRB", "RWRA", "RWRB", "LKNE", "RKNE")
#: Two markers are neighbours when they stay closer than this over the whole excerpt, metres.
NEIGHBOUR_MAX_M = 0.15
#: Names of the two extra markers of :func:`crossing_scene`.
CROSSING_MARKERS: tuple[str, str] = ("CROSS_A", "CROSS_B")

#: The scenes' default observation model: a good IR system (``ObservationModel()``) with
#: 25 mm markers, 5 px across at 3.5 m in the 720x480 cameras, which the bright detector
#: finds in the rendered video (14 mm markers, 2.8 px, it misses about one in ten).
SCENE_MODEL = ObservationModel(marker_diameter_m=0.025)
#: Image size of the scenes' cameras (the seed's).
IMAGE_SIZE = (720, 480)
#: Share of the margin frames in which a hidden marker must be seen by >= 2 cameras.
_MARGIN_SEEN_SHARE = 0.9
#: Frames either side of the crossing in which both markers must be seen by >= 2 cameras.
_CROSSING_SEEN_FRAMES = 10
#: Smallest distance from the crossing markers to any body marker, metres.
_CROSSING_CLEARANCE_M = 0.2
#: Largest number of (marker, window) choices tried against the final observation.
_MAX_TRIES = 50


class HiddenEvent(NamedTuple):
    """One deliberate hiding: ``marker`` (index into ``truth.marker_ids``) hidden from every
    camera in frames ``first_frame .. first_frame + n_frames - 1``."""

    marker: int
    first_frame: int
    n_frames: int


class CrossingEvent(NamedTuple):
    """Markers ``marker_a`` and ``marker_b`` closest, ``distance_m`` apart, at ``frame``."""

    marker_a: int
    marker_b: int
    frame: int
    distance_m: float


@dataclass(frozen=True, eq=False)
class TrackScene:
    """A tracking test scene: rig, observation with truth, the deliberate hiding, what happens.

    Attributes
    ----------
    rig : Rig
        The true rig (720x480 ring).
    observation : Observation
        Blobs and truth (``truth.positions`` (F, M, 3) metres, ``truth.marker_ids``,
        ``truth.frame_rate``).
    hidden : (F, M) bool
        Markers hidden from every camera on purpose (all False for the crossing scene).
    description : str
        One line: motion window, cameras, what is hidden or crossing.
    events : tuple of HiddenEvent or CrossingEvent
        One :class:`HiddenEvent` per hidden marker, or the :class:`CrossingEvent`.
    """

    rig: Rig
    observation: Observation
    hidden: B1
    description: str
    events: tuple[HiddenEvent | CrossingEvent, ...]

    @property
    def marker_names(self) -> tuple[str, ...]:
        """The M marker names (``truth.marker_ids``)."""
        return self.observation.truth.marker_ids

    @property
    def fps(self) -> float:
        """Camera frame rate, Hz."""
        return float(self.observation.truth.frame_rate)

    @property
    def hidden_events(self) -> tuple[HiddenEvent, ...]:
        """The :class:`HiddenEvent` entries of ``events``."""
        return tuple(e for e in self.events if isinstance(e, HiddenEvent))

    @property
    def crossing_events(self) -> tuple[CrossingEvent, ...]:
        """The :class:`CrossingEvent` entries of ``events``."""
        return tuple(e for e in self.events if isinstance(e, CrossingEvent))

    @property
    def n_frames(self) -> int:
        """Number of frames F."""
        return int(self.hidden.shape[0])

    def displacement_mm(self, event: HiddenEvent) -> tuple[float, float]:
        """How far a hidden marker moves while hidden, mm.

        Returns
        -------
        chord_mm : float
            From the last frame before the gap to the first frame after it
            (NaN where the gap touches the scene's start or end).
        path_mm : float
            Length of its path over the same frames (frame to frame).
        """
        a, b = event.first_frame - 1, event.first_frame + event.n_frames
        if a < 0 or b >= self.n_frames:
            return math.nan, math.nan
        p = self.observation.truth.positions[a : b + 1, event.marker]
        chord = float(np.linalg.norm(p[-1] - p[0]))
        path = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
        return 1e3 * chord, 1e3 * path


# ----------------------------------------------------------------------------- shared pieces


def _check_cameras(n_cameras: int) -> None:
    if isinstance(n_cameras, bool) or not isinstance(n_cameras, int | np.integer):
        raise SceneError(f"n_cameras: expected an integer 2 to 16, got {n_cameras!r}")
    if not 2 <= n_cameras <= 16:
        raise SceneError(f"n_cameras: expected 2 to 16, got {n_cameras}")


def _check_fps(fps: float) -> None:
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise SceneError(f"fps: expected a finite rate > 0 Hz, got {fps!r}")


def _check_model(model: ObservationModel) -> None:
    if not isinstance(model, ObservationModel):
        raise SceneError(f"model: expected an ObservationModel, got {type(model).__name__}")


def _cmu_at(fps: float) -> tuple[F8, tuple[str, ...]]:
    """The packaged CMU excerpt, centred in the volume, sampled at ``fps`` from 0 s: (F, 41, 3)."""
    recorded = place_in_volume(cmu_excerpt())
    n_frames = math.floor(recorded.duration_s * fps + 1e-6) + 1
    points = MotionSampler(recorded).at(np.arange(n_frames) / fps)
    return np.asarray(points, dtype=np.float64), recorded.names


def _clean(model: ObservationModel) -> ObservationModel:
    """The model's geometry (sizes, occlusion) without any random corruption."""
    return dataclasses.replace(
        model, noise_px=0.0, drop_rate=0.0, false_per_camera_frame=0.0, static_reflections=0
    )


def _rig(n_cameras: int, seed: int) -> Rig:
    return ring_rig(n_cameras, IMAGE_SIZE, seed=seed)


# ----------------------------------------------------------------------------- occlusion


def _neighbour_pairs(points: F8) -> list[tuple[int, int]]:
    """Pairs of markers that stay within :data:`NEIGHBOUR_MAX_M` over all frames."""
    gap = np.linalg.norm(points[:, :, None, :] - points[:, None, :, :], axis=-1)
    with np.errstate(invalid="ignore"):
        widest = np.where(np.isnan(gap).any(axis=0), np.inf, gap.max(axis=0))
    a, b = np.nonzero(np.triu(widest < NEIGHBOUR_MAX_M, k=1))
    return [(int(i), int(j)) for i, j in zip(a, b, strict=True)]


def seed_occlusion_scene(
    n_hidden_frames: int,
    *,
    n_cameras: int = 4,
    fps: float = 25.0,
    seed: int = 0,
    together: bool = False,
    model: ObservationModel = SCENE_MODEL,
    margin_frames: int = 20,
) -> TrackScene:
    """The seed's occlusion test: a moving marker (or two neighbours) hidden from every camera.

    The packaged CMU motion (:func:`~opticap.synth.motion.cmu_excerpt`, 41
    markers, 8 s) at ``fps``, a window of ``margin_frames + n_hidden_frames +
    margin_frames`` frames, observed by a ring of ``n_cameras`` 720x480
    cameras (``ring_rig(n_cameras, (720, 480), seed=seed)``) with body
    occlusion and ``model``'s corruptions; the chosen marker (or pair) is
    hidden from every camera in the middle ``n_hidden_frames`` (see the
    module notes for how marker and window are chosen).

    Parameters
    ----------
    n_hidden_frames : int
        Frames hidden, >= 1 (the seed's test: 9, 21 and 32 at 25 fps).
    n_cameras : int
        2 to 16.
    fps : float, Hz
        Camera frame rate (the seed's: 25).
    seed : int
        Seeds the rig (lens distortion, principal points, pose jitter);
        ``model.seed`` seeds the corruptions.
    together : bool
        Hide two neighbouring markers (< 15 cm apart throughout) for the same frames.
    model : ObservationModel
        Corruptions of the 2D observation (default :data:`SCENE_MODEL`: a good IR
        system with 25 mm markers).
    margin_frames : int
        Frames before and after the hiding, >= 1.

    Returns
    -------
    TrackScene
        ``events``: one :class:`HiddenEvent` per hidden marker, all with
        ``first_frame = margin_frames``.

    Raises
    ------
    SceneError
        Bad arguments, a window longer than the excerpt, or no marker that
        the rig sees well enough before and after the gap.
    """
    for name, value, low in (
        ("n_hidden_frames", n_hidden_frames, 1),
        ("margin_frames", margin_frames, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise SceneError(f"{name}: expected an integer >= {low}, got {value!r}")
    _check_cameras(n_cameras)
    _check_fps(fps)
    _check_model(model)
    points, names = _cmu_at(fps)
    n_all = points.shape[0]
    length = 2 * margin_frames + n_hidden_frames
    if length > n_all:
        raise SceneError(
            f"n_hidden_frames + 2 * margin_frames = {length} frames: the CMU excerpt has "
            f"{n_all} at {fps:g} fps"
        )
    rig = _rig(n_cameras, seed)
    views = observe(points, rig, _clean(model), fps=fps, names=names).n_views  # (F, M)
    starts, score, groups = _window_scores(
        points, views, names, together, margin_frames, n_hidden_frames
    )
    chosen = None
    for flat in np.argsort(-score, axis=None, kind="stable")[:_MAX_TRIES]:  # best first
        g, s = np.unravel_index(flat, score.shape)
        if score[g, s] < 0:
            break
        markers, start = groups[int(g)], int(starts[s])
        hidden = np.zeros((length, len(names)), dtype=bool)
        hidden[margin_frames : margin_frames + n_hidden_frames, list(markers)] = True
        obs = observe(
            points[start : start + length], rig, model, fps=fps, names=names, hidden=hidden
        )
        around = obs.n_views[[margin_frames - 1, margin_frames + n_hidden_frames]]
        if (around[:, list(markers)] >= 2).all():
            chosen = markers, start, hidden, obs
            break
    if chosen is None:
        raise SceneError(
            f"no marker of the CMU excerpt is seen by two cameras around a {n_hidden_frames}-frame "
            f"gap with {n_cameras} cameras"
        )
    markers, start, hidden, obs = chosen
    events = tuple(HiddenEvent(int(m), margin_frames, n_hidden_frames) for m in markers)
    scene = TrackScene(rig, obs, _frozen(hidden), "", events)
    moved = ", ".join(f"{names[e.marker]} {scene.displacement_mm(e)[0]:.0f} mm" for e in events)
    t0, t1 = start / fps, (start + length - 1) / fps
    description = (
        f"CMU 01_01 excerpt {t0:.2f}-{t1:.2f} s at {fps:g} fps, {n_cameras} cameras "
        f"{IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}: {' and '.join(names[m] for m in markers)} hidden "
        f"from every camera in frames {margin_frames}-{margin_frames + n_hidden_frames - 1} "
        f"({n_hidden_frames} frames), moving {moved} (last seen to seen again)"
    )
    logger.debug("seed_occlusion_scene: %s", description)
    return dataclasses.replace(scene, description=description)


def _window_scores(
    points: F8,
    views: I8,
    names: tuple[str, ...],
    together: bool,
    margin_frames: int,
    n_hidden_frames: int,
) -> tuple[I8, F8, list[tuple[int, ...]]]:
    """Every window start, and per candidate group and start how far it moves while hidden.

    Returns the starts ``(S,)``, the scores ``(G, S)`` (the group's smallest chord from
    last seen to seen again, metres; -1 where the clean observation does not see it
    well around the gap) and the ``G`` candidate groups of marker indices.
    """
    length = 2 * margin_frames + n_hidden_frames
    # Every window start s: last seen before the gap a = s + margin - 1, first after b.
    starts = np.arange(points.shape[0] - length + 1)
    a = starts + margin_frames - 1
    b = a + n_hidden_frames + 1
    seen = views >= 2
    chord = np.linalg.norm(points[b] - points[a], axis=-1)  # (S, M)
    seen_cum = np.concatenate([np.zeros((1, seen.shape[1])), np.cumsum(seen, axis=0)])
    before = seen_cum[a + 1] - seen_cum[starts]
    after = seen_cum[starts + length] - seen_cum[b]
    need = _MARGIN_SEEN_SHARE * margin_frames
    ok = seen[a] & seen[b] & (before >= need) & (after >= need) & np.isfinite(chord)

    groups: list[tuple[int, ...]]
    if together:
        groups = list(_neighbour_pairs(points))
    else:
        groups = [(names.index(n),) for n in SINGLE_CANDIDATES if n in names]
    if not groups:
        raise SceneError("no candidate markers to hide in the CMU excerpt")
    cols = [list(g) for g in groups]
    score = np.stack([np.where(ok[:, c].all(axis=1), chord[:, c].min(axis=1), -1.0) for c in cols])
    return starts, score, groups


def _frozen(array: NDArray[Any]) -> NDArray[Any]:
    array.setflags(write=False)
    return array


# ----------------------------------------------------------------------------- crossing


def _crossing_paths(rng: np.random.Generator, times_s: F8, min_distance_m: float) -> tuple[F8, F8]:
    """Offsets from the crossing point of the two markers, (F, 2, 3), and the common bob (F,)."""
    speeds = rng.uniform(1.0, 1.5, 2)
    heading = rng.uniform(0.0, 2 * np.pi)
    turn = rng.uniform(np.pi / 4, 3 * np.pi / 4) * rng.choice([-1.0, 1.0])
    angles = np.array([heading, heading + turn])
    velocity = np.column_stack([speeds * np.cos(angles), speeds * np.sin(angles), np.zeros(2)])
    relative = velocity[0] - velocity[1]
    across = np.cross(relative, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    other = np.cross(relative, across)
    other /= np.linalg.norm(other)
    phi = rng.uniform(0.0, 2 * np.pi)
    offset = min_distance_m * (np.cos(phi) * across + np.sin(phi) * other)  # A - B at t = 0
    bob = 0.04 * np.sin(2 * np.pi * rng.uniform(1.6, 2.0) * times_s + rng.uniform(0, 2 * np.pi))
    paths = times_s[:, None, None] * velocity[None]
    paths[:, 0] += 0.5 * offset
    paths[:, 1] -= 0.5 * offset
    paths[..., 2] += bob[:, None]
    return paths, bob


def crossing_scene(
    *,
    n_cameras: int = 4,
    fps: float = 100.0,
    min_distance_m: float = 0.03,
    seed: int = 0,
    duration_s: float = 1.0,
    model: ObservationModel = SCENE_MODEL,
) -> TrackScene:
    """Two markers whose paths cross ``min_distance_m`` apart, among the CMU body markers.

    See the module notes for the paths. Markers are the 41 CMU markers, then
    :data:`CROSSING_MARKERS`; the crossing is at the middle frame.

    Parameters
    ----------
    n_cameras : int
        2 to 16 (ring of 720x480 cameras, seeded by ``seed``).
    fps : float, Hz
    min_distance_m : float, metres
        Closest approach of the two markers' centres, from the marker
        diameter (25 mm by default: the spheres touch) to 0.5 m. The default,
        30 mm, leaves 5 mm between the balls: 6 px between centres of 5 px
        discs at 3.5 m, so they merge in the cameras that see them along a
        line of sight within about 55 degrees of their offset.
    seed : int
        Seeds the rig, the body window and the paths; ``model.seed`` the corruptions.
    duration_s : float, seconds
        Length of the scene (0.2 to 4 s); the crossing is in its middle.
    model : ObservationModel
        Default :data:`SCENE_MODEL`.

    Returns
    -------
    TrackScene
        ``hidden`` all False; ``events`` one :class:`CrossingEvent`.

    Raises
    ------
    SceneError
        Bad arguments, or no crossing point where both markers are seen well.
    """
    _check_cameras(n_cameras)
    _check_fps(fps)
    _check_model(model)
    diameter = float(model.marker_diameter_m)
    if not (math.isfinite(min_distance_m) and diameter <= min_distance_m <= 0.5):
        raise SceneError(
            f"min_distance_m: expected {diameter:g} m (the marker diameter: closer, the "
            f"spheres would overlap) to 0.5 m, got {min_distance_m!r}"
        )
    if not (math.isfinite(duration_s) and 0.2 <= duration_s <= 4.0):
        raise SceneError(f"duration_s: expected 0.2 to 4 s, got {duration_s!r}")
    rng = np.random.default_rng(seed)
    body_all, body_names = _cmu_at(fps)
    n_frames = int(round(duration_s * fps)) + 1
    if n_frames > body_all.shape[0]:
        raise SceneError(f"duration_s: {duration_s:g} s is longer than the CMU excerpt")
    start = int(rng.integers(0, body_all.shape[0] - n_frames + 1))
    body = body_all[start : start + n_frames]
    middle = n_frames // 2
    times = (np.arange(n_frames) - middle) / fps
    paths, _ = _crossing_paths(rng, times, float(min_distance_m))
    names = (*body_names, *CROSSING_MARKERS)
    rig = _rig(n_cameras, seed)
    pair = [len(body_names), len(body_names) + 1]

    # Crossing points on a grid in the volume, farthest from the body first.
    g = np.linspace(-0.6, 0.6, 7)
    gx, gy, gz = np.meshgrid(g, g, np.array([1.0, 1.2]), indexing="ij")
    centres = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])  # (G, 3)
    marks = centres[:, None, None, :] + paths[None]  # (G, F, 2, 3)
    gap = np.linalg.norm(marks[:, :, :, None, :] - body[None, :, None, :, :], axis=-1)
    clearance = np.nanmin(gap, axis=(1, 2, 3))
    around = slice(max(middle - _CROSSING_SEEN_FRAMES, 0), middle + _CROSSING_SEEN_FRAMES + 1)
    obs = None
    for k in np.argsort(-clearance, kind="stable"):
        if clearance[k] < _CROSSING_CLEARANCE_M:
            break
        points = np.concatenate([body, marks[k]], axis=1)
        clean = observe(points, rig, _clean(model), fps=fps, names=names)
        if not (clean.n_views[around][:, pair] >= 2).all():
            continue
        candidate = observe(points, rig, model, fps=fps, names=names)
        if (candidate.n_views[around][:, pair] >= 2).all():
            obs, centre = candidate, centres[k]
            break
    if obs is None:
        raise SceneError(
            f"no crossing point in the volume where both markers are seen by two of the "
            f"{n_cameras} cameras (seed {seed})"
        )
    truth = obs.truth.positions
    distance = float(np.linalg.norm(truth[middle, pair[0]] - truth[middle, pair[1]]))
    speed = np.linalg.norm(np.diff(truth[:, pair], axis=0), axis=-1).mean(axis=0) * fps
    t0 = start / fps
    description = (
        f"CMU 01_01 excerpt {t0:.2f}-{t0 + (n_frames - 1) / fps:.2f} s at {fps:g} fps, "
        f"{n_cameras} cameras {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}, with {CROSSING_MARKERS[0]} and "
        f"{CROSSING_MARKERS[1]} ({speed[0]:.2f} and {speed[1]:.2f} m/s) crossing "
        f"{1e3 * distance:.1f} mm apart at frame {middle} near ({centre[0]:+.2f}, "
        f"{centre[1]:+.2f}, {centre[2]:.2f}) m"
    )
    hidden = _frozen(np.zeros((n_frames, len(names)), dtype=bool))
    event = CrossingEvent(pair[0], pair[1], middle, distance)
    logger.debug("crossing_scene: %s", description)
    return TrackScene(rig, obs, hidden, description, (event,))


# ----------------------------------------------------------------------------- rendering


@dataclass(frozen=True, eq=False)
class _BodyCapsules:
    """Picklable ``capsules(points)`` for the renderer: the CMU body's occluders."""

    names: tuple[str, ...]
    marker_radius_m: float

    def __call__(self, points: F8) -> tuple[F8, F8, B1]:
        body = body_capsules(points, self.names, marker_radius_m=self.marker_radius_m)
        skin = np.array([name == "head" for name in body.names])
        return body.endpoints_world, body.radii_m, skin


@dataclass(frozen=True, eq=False)
class _FrameMotion:
    """The scene's truth as a renderer motion: frame ``k`` at time ``k / fps`` (no blur)."""

    names: tuple[str, ...]
    positions: F8  # (F, M, 3)
    fps: float
    capsules: _BodyCapsules | None

    def at(self, times_s: F8) -> F8:
        frame = np.rint(np.asarray(times_s, dtype=np.float64) * self.fps).astype(np.int64)
        return np.asarray(self.positions[np.clip(frame, 0, len(self.positions) - 1)])


def render_track_scene(
    scene: TrackScene,
    folder: str | Path,
    *,
    mode: Literal["ir", "colour"] = "ir",
    noise_sigma: float = 2.0,
    reflections: int = 1,
    workers: int = 2,
    lossless_codec: str = "h264",
    progress: ProgressCallback | None = None,
) -> Path:
    """Render a scene to lossless video, for the full pipeline (detection, then tracking).

    Each camera of ``scene.rig`` gets ``folder/videos/<camera>.mkv`` at the
    scene's frame rate (720x480), frame ``k`` the truth of frame ``k``
    (sharp: no motion blur, so that the mask is exact per frame); markers of
    ``scene.observation.model``'s diameter, the CMU body's capsules as
    occluders (drawn in colour mode, invisible in IR), a marker of
    ``scene.hidden`` simply not drawn in its frames (it neither shows nor
    hides anything; the body it belongs to still does). Also written:
    ``rig.toml`` (the true rig), ``truth/trajectories.npz`` (true positions
    of every marker, hidden ones included), ``truth/image_truth.npz`` (per
    camera, frame and marker: the renderer's true centroid ``xy_px``,
    ``area_px`` and ``visible_fraction``, NaN / 0 where hidden; plus
    ``hidden``) and ``manifest.json`` (description, events, timings).

    Run time (2-core development machine, shared): about 0.1 s per camera
    and frame, render and encode; the 32-frame occlusion scene (72 frames,
    4 cameras) takes 21 s on two processes, the crossing scene (101 frames)
    22 s; a 10-frame, 3-camera scene 3.5 s in one process. Detection with
    :func:`opticap.detect.run.detect_take` and
    :class:`~opticap.detect.bright.BrightSettings` (IR) then takes 8-11 s and
    finds 97 % of the markers at least 90 % visible within 1 px of the
    renderer's truth (the rest merged with a neighbour).

    Parameters
    ----------
    scene : TrackScene
    folder : path
        Created if missing; its files are replaced.
    mode : {"ir", "colour"}
        Retroreflective markers on black (default), or the seed's orange balls.
    noise_sigma : float
        Sensor noise, grey levels.
    reflections : int
        Static reflections (IR) or orange room objects (colour) per camera.
    workers : int
        Processes rendering cameras in parallel (spawned: a script calling
        this with ``workers > 1`` needs the ``if __name__ == "__main__":`` guard).
    lossless_codec : {"h264", "ffv1"}
    progress : callable, optional
        ``progress("render", done, total)`` per camera.

    Returns
    -------
    Path
        ``folder`` (videos in ``folder / "videos"``).
    """
    from opticap.synth.jobs import frame_sample_times, render_camera, run_jobs
    from opticap.synth.scene import Scene

    if not isinstance(scene, TrackScene):
        raise SceneError(f"scene: expected a TrackScene, got {type(scene).__name__}")
    t_begin = time.perf_counter()
    out = Path(folder)
    (out / "videos").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(exist_ok=True)
    truth = scene.observation.truth
    diameter = float(scene.observation.model.marker_diameter_m)
    settings = _render_settings(mode, diameter, noise_sigma, reflections)
    names = truth.marker_ids
    body = _BodyCapsules(names, 0.5 * diameter) if set(CMU_BODY_MARKERS) <= set(names) else None
    motion = _FrameMotion(names, np.asarray(truth.positions), scene.fps, body)
    truth_times, sample_times = frame_sample_times(scene.n_frames, scene.fps, 0.0, 1, False)
    seed = int(scene.observation.model.seed)
    jobs = [
        {
            "scene": Scene(seed=seed),
            "motion": motion,
            "hidden": np.asarray(scene.hidden, dtype=bool),
            "camera": camera,
            "settings": settings,
            "truth_times": truth_times,
            "sample_times": sample_times,
            "videos": [("lossless", out / "videos" / f"{camera.name}.mkv")],
            "fps": scene.fps,
            "crf": 0,
            "lossless_codec": lossless_codec,
            "seed": seed * 1000 + 17 * i,
        }
        for i, camera in enumerate(scene.rig.cameras)
    ]
    results = run_jobs(
        render_camera, jobs, max(1, min(int(workers), len(jobs))), progress, "render"
    )
    by_name = {r["camera"]: r for r in results}
    _write_scene_files(out, scene, by_name, truth_times, mode, diameter, t_begin)
    return out


def _render_settings(
    mode: Literal["ir", "colour"], diameter: float, noise_sigma: float, reflections: int
) -> RenderSettings:
    """The renderer's settings of a scene: sharp frames, the body as occluder."""
    from opticap.synth.render import RenderSettings

    try:
        return RenderSettings(
            mode=mode,
            marker_diameter_m=diameter,
            exposure_s=0.0,
            noise_sigma=float(noise_sigma),
            occluders=True,
            distractors=int(reflections),
        )
    except ValueError as exc:
        raise SceneError(f"render settings: {exc}") from None


def _write_scene_files(
    out: Path,
    scene: TrackScene,
    by_name: dict[str, dict[str, Any]],
    truth_times: F8,
    mode: str,
    diameter: float,
    t_begin: float,
) -> None:
    """``rig.toml``, ``truth/trajectories.npz``, ``truth/image_truth.npz`` and ``manifest.json``."""
    from opticap.fileio import save_npz, write_bytes
    from opticap.io.rigfile import save_rig

    truth = scene.observation.truth
    names = truth.marker_ids
    rig_names = scene.rig.names
    save_rig(scene.rig, out / "rig.toml")
    truth.save(out / "truth" / "trajectories.npz")
    image_truth: dict[str, NDArray[Any]] = {
        "camera_names": np.array(rig_names),
        "marker_names": np.array(names),
        "frame_times_s": truth_times,
        "xy_px": np.stack([by_name[n]["xy_px"] for n in rig_names]),
        "area_px": np.stack([by_name[n]["area_px"] for n in rig_names]),
        "visible_fraction": np.stack([by_name[n]["visible_fraction"] for n in rig_names]),
        "marker_diameter_m": np.array(diameter),
        "hidden": np.asarray(scene.hidden, dtype=bool),
    }
    save_npz(out / "truth" / "image_truth.npz", "image-truth", 1, image_truth, {})
    manifest = {
        "opticap_track_scene": 1,
        "description": scene.description,
        "events": [{**e._asdict(), "kind": type(e).__name__} for e in scene.events],
        "cameras": list(rig_names),
        "markers": list(names),
        "frames": scene.n_frames,
        "fps": scene.fps,
        "mode": mode,
        "marker_diameter_m": diameter,
        "render_seconds_per_camera": {n: round(by_name[n]["seconds"], 3) for n in rig_names},
        "seconds": round(time.perf_counter() - t_begin, 3),
    }
    write_bytes(out / "manifest.json", (json.dumps(manifest, indent=2) + "\n").encode())
    logger.info(
        "render_track_scene: %d frames x %d cameras in %.1f s",
        scene.n_frames,
        len(rig_names),
        manifest["seconds"],
    )
