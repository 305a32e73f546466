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
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from opticap.errors import SceneError
from opticap.fileio import save_npz, write_bytes
from opticap.io.rigfile import load_rig, save_rig
from opticap.model.rig import Rig
from opticap.synth.jobs import (
    ProgressCallback,
    TakeMotion,
    build_motion,
    frame_sample_times,
    render_camera,
    run_jobs,
)
from opticap.synth.render import RenderSettings
from opticap.synth.rigs import preset_rig
from opticap.synth.scene import Scene, scene_toml

__all__ = ["TakeMotion", "build_motion", "frame_sample_times", "write_take"]


def render_settings(scene: Scene) -> RenderSettings:
    """The renderer's settings from a scene description."""
    values = asdict(scene.render)
    exposure_ms = values.pop("exposure_ms")
    return RenderSettings(
        **values, exposure_s=exposure_ms * 1e-3, marker_diameter_m=scene.markers.diameter_mm * 1e-3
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
    from opticap.model.trajectories import Trajectories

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
    write_bytes(out / "scene.toml", scene_toml(scene).encode())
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
    results = run_jobs(render_camera, jobs, n_workers, progress, "render")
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
    from opticap.model.blobs import Blobs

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
