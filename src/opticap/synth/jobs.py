"""Rendering jobs: a camera's whole take rendered and written, one job a camera.

The synthetic takes (:mod:`opticap.synth.take`), the wand take
(:mod:`opticap.synth.wand`), the seed's board take and the tracking scenes all
render their cameras through :func:`render_camera`, run by :func:`run_jobs`
in worker processes. Frame ``k`` is exposed around ``k / fps``
(:func:`frame_sample_times`).
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from opticap.errors import SceneError
from opticap.model.arrays import B1, F8
from opticap.model.camera import Camera
from opticap.progress import ProgressCallback
from opticap.synth.render import CameraRenderer, RenderSettings, camera_style
from opticap.synth.scene import Scene

__all__ = [
    "ProgressCallback",
    "TakeMotion",
    "build_motion",
    "frame_sample_times",
    "render_camera",
    "run_jobs",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TakeMotion:
    """Marker motion ready for rendering.

    Attributes
    ----------
    names : tuple of str
        Marker names.
    at : callable
        ``at(times_s) -> (T, M, 3)`` marker centres, metres, NaN where unknown.
    capsules : callable or None
        ``capsules(points (T, M, 3)) -> (endpoints (T, K, 2, 3), radii (K,), skin (K,))``.
    """

    names: tuple[str, ...]
    at: Callable[[F8], F8]
    capsules: Callable[[F8], tuple[Any, Any, Any]] | None
    description: str


def build_motion(scene: Scene) -> TakeMotion:
    """The scene's marker motion, placed in the capture volume (z up, floor z = 0)."""
    from opticap.synth import motion as mo

    source = scene.motion.source
    start, duration = scene.motion.start_s, scene.motion.duration_s
    stop = start + duration
    rate = 120.0
    if source == "cmu" or source.lower().endswith(".c3d"):
        if source == "cmu":
            recorded = mo.cmu_excerpt()
        else:
            from opticap.io.c3d import read_c3d

            path = Path(source)
            if not path.is_absolute():
                path = Path(scene.base_dir) / path
            recorded = read_c3d(path)
        length = recorded.n_frames / recorded.rate_hz
        if stop > length + 1e-9:
            raise SceneError(
                f"[motion] start_s + duration_s = {stop:.2f} s is past the end of the "
                f"recording ({length:.2f} s)"
            )
        recorded = mo.place_in_volume(recorded.window(start, stop))
        if scene.motion.rigid_segments:
            recorded, _ = mo.rigidify(recorded, mo.CMU_SEGMENTS)
        sampler = mo.MotionSampler(recorded)
        names = recorded.names
        t0 = float(recorded.times_s[0])
        marker_radius = 0.5e-3 * scene.markers.diameter_mm

        def capsules(points: F8) -> tuple[Any, Any, Any]:
            body = mo.body_capsules(points, names, marker_radius_m=marker_radius)
            skin = np.array([name == "head" for name in body.names])
            return body.endpoints_world, body.radii_m, skin

        has_body = set(mo.CMU_BODY_MARKERS) <= set(names)
        if not has_body:
            logger.warning("%s: not the CMU marker set, so no body occluders are rendered", source)

        return TakeMotion(
            names,
            lambda t: sampler.at(np.asarray(t) + t0),
            capsules if has_body else None,
            f"{source} {start:.2f}-{stop:.2f} s",
        )
    n = scene.motion.n_markers
    seed = scene.seed
    if source == "random":
        procedural = mo.random_smooth(n, stop + 1.0, rate, seed=seed, extent_m=1.6)
    elif source == "grid":
        side = max(1, int(np.ceil(np.sqrt(n))))
        frames = int(np.ceil((stop + 1.0) * rate))
        procedural = mo.static_grid(side, 0.25, 1.0, n_frames=frames, rate_hz=rate)
    elif source == "spin":
        procedural = mo.rigid_body_spin(n, duration_s=stop + 1.0, rate_hz=rate, seed=seed)
    else:
        raise SceneError(
            f"[motion] source: expected cmu, random, grid, spin or a .c3d file, got {source!r}"
        )
    sampler = mo.MotionSampler(procedural)
    return TakeMotion(procedural.names, lambda t: sampler.at(np.asarray(t) + start), None, source)


def frame_sample_times(
    n_frames: int, fps: float, exposure_s: float, blur_samples: int, interlaced: bool
) -> tuple[F8, F8]:
    """Time samples of every frame.

    Returns
    -------
    truth_times : (F,) float64, mid-exposure time of each frame, seconds.
    sample_times : (F, S) float64, the instants rendered and averaged (per
        field in turn when interlaced).
    """
    truth = np.arange(n_frames) / fps
    k = blur_samples if exposure_s > 0 else 1
    within = (np.arange(k) + 0.5) / k - 0.5 if k > 1 else np.zeros(1)
    offsets = within * exposure_s
    if interlaced:
        field = 0.25 / fps
        offsets = np.concatenate([offsets - field, offsets + field])
    return truth, truth[:, None] + offsets[None, :]


def render_camera(job: dict[str, Any]) -> dict[str, Any]:
    """Render one camera's whole take and write its videos (runs in a worker process).

    A job may give its own ``motion`` (``names``, ``at`` and optionally
    ``capsules``, as :class:`TakeMotion`) and a ``hidden`` (F, M) bool mask of
    markers not drawn (and not in the truth) in those frames.
    """
    from opticap.io.video import VideoWriter

    scene: Scene = job["scene"]
    camera: Camera = job["camera"]
    given = job.get("motion")
    motion = (
        build_motion(scene)
        if given is None
        else TakeMotion(given.names, given.at, getattr(given, "capsules", None), "given")
    )
    hidden: B1 | None = job.get("hidden")
    settings: RenderSettings = job["settings"]
    truth_times: F8 = job["truth_times"]
    sample_times: F8 = job["sample_times"]
    style = camera_style(camera, settings, seed=job["seed"])
    renderer = CameraRenderer(camera, settings, style, seed=job["seed"] + 1)
    n_frames, n_samples = sample_times.shape
    m = len(motion.names)
    xy = np.full((n_frames, m, 2), np.nan)
    area = np.zeros((n_frames, m))
    fraction = np.zeros((n_frames, m))
    grey = settings.mode == "ir"
    writers = []
    try:
        for kind, path in job["videos"]:
            writer = VideoWriter(
                path,
                fps=job["fps"],
                size=camera.size,
                kind=kind,
                crf=job["crf"],
                grey=grey,
                lossless_codec=job.get("lossless_codec", "h264"),
            )
            writers.append(writer)
        chunk = 50
        t_start = time.perf_counter()
        for c0 in range(0, n_frames, chunk):
            c1 = min(n_frames, c0 + chunk)
            points = motion.at(sample_times[c0:c1].ravel()).reshape(c1 - c0, n_samples, m, 3)
            truth_points = motion.at(truth_times[c0:c1])
            # Exposure instants the motion does not cover (before its first sample, at
            # the take's first frame) hold the marker where it is at the frame's time:
            # else it is drawn in only part of the exposure, faint.
            points = np.where(
                np.isnan(points) & ~np.isnan(truth_points[:, None]), truth_points[:, None], points
            )
            caps = radii = skin = None
            if motion.capsules is not None and settings.occluders:
                ends, radii, skin = motion.capsules(points.reshape(-1, m, 3))
                caps = np.asarray(ends).reshape(c1 - c0, n_samples, -1, 2, 3)
                radii = np.asarray(radii).reshape(c1 - c0, n_samples, -1)
            if hidden is not None:  # after the capsules: a covered marker still shapes the body
                points = np.where(hidden[c0:c1, None, :, None], np.nan, points)
                truth_points = np.where(hidden[c0:c1, :, None], np.nan, truth_points)
            for i in range(c1 - c0):
                image, truth = renderer.render(
                    points[i],
                    None if caps is None else caps[i],
                    None if radii is None else radii[i],
                    None if skin is None else np.asarray(skin, dtype=bool),
                    truth_points[i],
                )
                for writer in writers:
                    writer.write(image)
                xy[c0 + i] = truth.xy_px
                area[c0 + i] = truth.area_px
                fraction[c0 + i] = truth.visible_fraction
        for writer in writers:
            writer.close()
    except BaseException:
        for writer in writers:
            writer.__exit__(RuntimeError, RuntimeError("aborted"), None)
        raise
    return {
        "camera": camera.name,
        "xy_px": xy,
        "area_px": area,
        "visible_fraction": fraction,
        "seconds": time.perf_counter() - t_start,
    }


def run_jobs(
    func: Callable[[dict[str, Any]], dict[str, Any]],
    jobs: list[dict[str, Any]],
    workers: int,
    progress: ProgressCallback | None,
    stage: str,
) -> list[dict[str, Any]]:
    """``func`` of every job, in order: in this process for one worker or one job,
    else in ``workers`` spawned processes; ``progress(stage, done, total)`` after each."""
    results = []
    if progress:
        progress(stage, 0, len(jobs))
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            results.append(func(job))
            if progress:
                progress(stage, len(results), len(jobs))
        return results
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        for result in pool.map(func, jobs):
            results.append(result)
            if progress:
                progress(stage, len(results), len(jobs))
    return results
