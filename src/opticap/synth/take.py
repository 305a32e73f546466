"""Writing a synthetic take folder: videos, calibration imagery and ground truth.

Layout (``docs/formats.md``, "Synthetic take folder")::

    take/
      scene.toml                 the scene description, every default written down
      rig.toml                   the true rig (rig file layout)
      videos/<camera>.mkv        lossless videos (H.264 qp 0 or FFV1), when "lossless" is asked for
      videos-lossy/<camera>.mp4  H.264 4:2:0 videos, when "lossy" is asked for
      truth/trajectories.npz     true 3D marker positions per frame (Trajectories)
      truth/image_truth.npz      per camera, frame, marker: true centroid, area, visibility
      truth/blobs.npz            the true centroids of the visible markers as a Blobs table
      calibration/...            board images and the wand take, when asked for
      manifest.json              what was made, with timings

Frame ``k`` of every camera is exposed around the time ``k / fps`` (seconds
from the start of the motion window): the truth of frame ``k`` is the
marker position at that mid-exposure instant. With interlacing, the two fields
are at ``k / fps - 1 / (4 fps)`` and ``k / fps + 1 / (4 fps)``.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from numpy.typing import NDArray

from opticap.camera import Camera
from opticap.errors import SceneError
from opticap.fileio import save_npz, write_bytes
from opticap.rig import Rig
from opticap.rigfile import load_rig, save_rig
from opticap.synth.render import CameraRenderer, RenderSettings, camera_style
from opticap.synth.rigs import preset_rig
from opticap.synth.scene import Scene

__all__ = ["TakeMotion", "build_motion", "frame_sample_times", "write_take"]

logger = logging.getLogger(__name__)

ProgressCallback = Callable[[str, int, int], None]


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
    at: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    capsules: Callable[[NDArray[np.float64]], tuple[Any, Any, Any]] | None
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

        def capsules(points: NDArray[np.float64]) -> tuple[Any, Any, Any]:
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
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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


def _render_camera(job: dict[str, Any]) -> dict[str, Any]:
    """Render one camera's whole take and write its videos (runs in a worker process).

    A job may give its own ``motion`` (``names``, ``at`` and optionally
    ``capsules``, as :class:`TakeMotion`) and a ``hidden`` (F, M) bool mask of
    markers not drawn (and not in the truth) in those frames.
    """
    from opticap.video import VideoWriter

    scene: Scene = job["scene"]
    camera: Camera = job["camera"]
    given = job.get("motion")
    motion = (
        build_motion(scene)
        if given is None
        else TakeMotion(given.names, given.at, getattr(given, "capsules", None), "given")
    )
    hidden: NDArray[np.bool_] | None = job.get("hidden")
    settings: RenderSettings = job["settings"]
    truth_times: NDArray[np.float64] = job["truth_times"]
    sample_times: NDArray[np.float64] = job["sample_times"]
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


def render_settings(scene: Scene) -> RenderSettings:
    """The renderer's settings from a scene description."""
    r = scene.render
    return RenderSettings(
        mode=r.mode,  # type: ignore[arg-type]
        marker_diameter_m=scene.markers.diameter_mm * 1e-3,
        supersample=r.supersample,
        exposure_s=r.exposure_ms * 1e-3,
        blur_samples=r.blur_samples,
        interlaced=r.interlaced,
        noise_sigma=r.noise_sigma,
        occluders=r.occluders,
        distractors=r.distractors,
        skin=r.skin,
    )


def scene_rig(scene: Scene) -> Rig:
    """The scene's true rig: a preset or a rig file."""
    if scene.rig.file:
        path = Path(scene.rig.file)
        return load_rig(path if path.is_absolute() else Path(scene.base_dir) / path)
    try:
        return preset_rig(scene.rig.preset, seed=scene.seed)
    except ValueError as exc:
        raise SceneError(f"[rig] preset: {exc}") from None


def write_take(
    scene: Scene,
    out_dir: str | Path,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Render a synthetic take into ``out_dir`` (see the module docstring for the layout).

    Parameters
    ----------
    scene : Scene
    out_dir : path
        Created if missing; files in it are replaced.
    workers : int, optional
        Processes rendering cameras in parallel; default: the CPU count, at most
        the number of cameras.
    progress : callable, optional
        ``progress(stage, done, total)``.

    Returns
    -------
    The manifest (also written to ``manifest.json``).
    """
    from opticap.trajectories import Trajectories

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_begin = time.perf_counter()
    rig = scene_rig(scene)
    settings = render_settings(scene)
    motion = build_motion(scene)
    fps = scene.rig.fps
    n_frames = int(round(scene.motion.duration_s * fps))
    truth_times, sample_times = frame_sample_times(
        n_frames, fps, settings.exposure_s, settings.blur_samples, settings.interlaced
    )
    write_bytes(out / "scene.toml", tomli_w.dumps(scene.to_dict()).encode())
    save_rig(rig, out / "rig.toml")

    folders = {"lossless": ("videos", ".mkv"), "lossy": ("videos-lossy", ".mp4")}
    jobs = []
    for i, camera in enumerate(rig.cameras):
        videos = []
        for kind in scene.video.kinds:
            folder, suffix = folders[kind]
            (out / folder).mkdir(exist_ok=True)
            videos.append((kind, out / folder / f"{camera.name}{suffix}"))
        jobs.append(
            {
                "scene": scene,
                "camera": camera,
                "settings": settings,
                "truth_times": truth_times,
                "sample_times": sample_times,
                "videos": videos,
                "fps": fps,
                "crf": scene.video.crf,
                "lossless_codec": scene.video.lossless_codec,
                "seed": scene.seed * 1000 + 17 * i,
            }
        )
    n_workers = workers or min(len(jobs), os.cpu_count() or 1)
    results = _run_jobs(_render_camera, jobs, n_workers, progress, "render")
    by_name = {r["camera"]: r for r in results}

    positions = motion.at(truth_times)
    truth = Trajectories.from_positions(positions, motion.names, fps, labelled=True)
    (out / "truth").mkdir(exist_ok=True)
    truth.save(out / "truth" / "trajectories.npz")
    image_truth: dict[str, NDArray[Any]] = {
        "camera_names": np.array(rig.names),
        "marker_names": np.array(motion.names),
        "frame_times_s": truth_times,
        "xy_px": np.stack([by_name[n]["xy_px"] for n in rig.names]),
        "area_px": np.stack([by_name[n]["area_px"] for n in rig.names]),
        "visible_fraction": np.stack([by_name[n]["visible_fraction"] for n in rig.names]),
        "marker_diameter_m": np.array(settings.marker_diameter_m),
    }
    save_npz(out / "truth" / "image_truth.npz", "image-truth", 1, image_truth, {})
    true_blobs(image_truth).save(out / "truth" / "blobs.npz")

    calibration: dict[str, Any] = {}
    if scene.calibration.boards:
        from opticap.synth.boards import write_calibration_images

        write_calibration_images(
            out / "calibration", rig, n_views=scene.calibration.views, seed=scene.seed
        )
        calibration["boards"] = "calibration/"
    if scene.calibration.wand:
        from opticap.synth.wand import write_wand_take

        calibration["wand"] = write_wand_take(
            out / "calibration" / "wand", rig, scene, settings, workers=n_workers
        )

    manifest = {
        "opticap_synthetic_take": 1,
        "cameras": list(rig.names),
        "markers": list(motion.names),
        "motion": motion.description,
        "frames": n_frames,
        "fps": fps,
        "size": [list(c.size) for c in rig.cameras],
        "videos": {k: folders[k][0] for k in scene.video.kinds},
        "calibration": calibration,
        "render_seconds_per_camera": {n: round(by_name[n]["seconds"], 3) for n in rig.names},
        "seconds": round(time.perf_counter() - t_begin, 3),
        "workers": n_workers,
    }
    write_bytes(out / "manifest.json", (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest


def true_blobs(image_truth: dict[str, Any], min_fraction: float = 0.5) -> Any:
    """A Blobs table of the true centroids of markers at least ``min_fraction`` visible.

    Rows are in frame, camera order; the ``count`` column is 1 and ``area`` is
    the analytic image area. Useful to test correspondence and tracking
    without the detector.
    """
    from opticap.blobs import Blobs

    xy = image_truth["xy_px"]
    fraction = image_truth["visible_fraction"]
    cams, frames, markers = np.nonzero(fraction >= min_fraction)
    order = np.lexsort((markers, cams, frames))
    cams, frames, markers = cams[order], frames[order], markers[order]
    return Blobs(
        frame=frames.astype(np.int64),
        camera=cams.astype(np.int16),
        x=xy[cams, frames, markers, 0],
        y=xy[cams, frames, markers, 1],
        area=image_truth["area_px"][cams, frames, markers].astype(np.float32),
        camera_names=tuple(str(n) for n in image_truth["camera_names"]),
    )


def _run_jobs(
    func: Callable[[dict[str, Any]], dict[str, Any]],
    jobs: list[dict[str, Any]],
    workers: int,
    progress: ProgressCallback | None,
    stage: str,
) -> list[dict[str, Any]]:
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
