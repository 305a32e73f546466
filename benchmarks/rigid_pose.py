"""Benchmark: 6-DoF poses of a rendered 4-marker prop through the whole chain (issue #7).

Run: ``.venv/bin/python benchmarks/rigid_pose.py [--seconds 4] [--fps 50] [--prop both]``
(``--prop`` ``large``, ``small`` or ``both``; ``--model`` also runs the
observation model instead of rendered video; ``--workers 2``).

The prop (:data:`PROP_LAYOUT_M`) is four 16 mm markers 10-17 cm apart, one
raised 7 cm off the plane of the other three, all six distances different (as
OptiTrack / Vicon rigid bodies are built, so that the markers can be told
apart). It spins at 0.5 turns per second about a tilted axis while its centre
follows a figure-of-eight 1 m wide around (0, 0, 1) m. The "small" prop is the
same layout scaled by 0.3 (markers 23-40 mm from the centre, 3-5 cm apart: as
``rigid_body_spin(4)``, smaller than any real prop).

Chain: the prop is rendered (IR mode, sharp, sensor noise, two static
reflections per camera) by the 4 cameras of ``ring_rig(4)`` at 720x480 into
lossless videos; :func:`opticap.detect.run.detect_take` (bright blobs) finds
the markers; :func:`opticap.tracking.track.track_take` tracks them with the true rig.
Each track is labelled with the true marker it is nearest to most often
(labelling is not under test); :meth:`RigidBody.from_trajectories` learns the
shape from the MEASURED samples and :func:`opticap.labelling.rigid.rigid_poses` poses it
in every frame. The true pose of the learned body frame in frame ``f`` is the
Kabsch fit of the learned shape onto the true markers, which is the true pose
composed with one fixed alignment of the learned and true body frames (Kabsch
is equivariant). Prints a markdown table of orientation error (degrees) and
origin error (mm): RMS, p95, max, over the frames with a pose.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from opticap.detect.bright import BrightSettings
from opticap.detect.run import detect_take
from opticap.labelling.rigid import RigidBody, RigidPoses, kabsch, rigid_poses
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories
from opticap.synth.jobs import frame_sample_times, render_camera, run_jobs
from opticap.synth.observe import ObservationModel, observe
from opticap.synth.render import RenderSettings
from opticap.synth.rigs import ring_rig
from opticap.synth.scene import Scene
from opticap.tracking.track import track_take

FloatArray = NDArray[np.float64]

#: The prop's markers in its own frame, metres (centred below): three near a
#: plane and one raised; distances 10.1, 12.4, 12.8, 13.9, 16.0, 17.0 cm.
PROP_LAYOUT_M = np.array([[0.0, 0.0, 0.0], [0.16, 0.0, 0.0], [0.05, 0.13, 0.0], [0.10, 0.04, 0.07]])
PROP_LAYOUT_M = PROP_LAYOUT_M - PROP_LAYOUT_M.mean(axis=0)
PROP_NAMES = ("p0", "p1", "p2", "p3")
#: A marker 16 mm across (real props use 9.5-19 mm): about 3 px at 3.5 m in 720x480.
MARKER_DIAMETER_M = 0.016


@dataclass(frozen=True)
class PropMotion:
    """A rigid prop that spins and travels smoothly (picklable, for the renderer's workers).

    Pose at time ``t``: ``R(t) = Rot(axis, 2 pi spin_hz t) @ R0`` and the origin
    on a figure-of-eight of width ``travel_m`` (period ``period_s``) around
    ``centre_world``; axis and ``R0`` from ``seed``.
    """

    layout_m: FloatArray = field(default_factory=lambda: PROP_LAYOUT_M)
    names: tuple[str, ...] = PROP_NAMES
    spin_hz: float = 0.5
    travel_m: float = 1.0
    period_s: float = 8.0
    centre_world: tuple[float, float, float] = (0.0, 0.0, 1.0)
    seed: int = 0

    def pose(self, times_s: NDArray[np.float64]) -> tuple[FloatArray, FloatArray]:
        """``R_world_from_body`` (T, 3, 3) and ``t_world_from_body`` (T, 3) at the times."""
        rng = np.random.default_rng(self.seed)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        start = Rotation.random(random_state=rng)
        t = np.asarray(times_s, dtype=np.float64).ravel()
        spin = Rotation.from_rotvec(np.outer(2 * np.pi * self.spin_hz * t, axis))
        phase = 2 * np.pi * t / self.period_s
        path = np.stack(
            [0.5 * np.sin(phase), 0.25 * np.sin(2 * phase), 0.1 * np.sin(3 * phase)], axis=-1
        )
        return (spin * start).as_matrix(), np.asarray(self.centre_world) + self.travel_m * path

    def at(self, times_s: NDArray[np.float64]) -> FloatArray:
        """(T, K, 3) marker centres at the times, metres."""
        rotation, origin = self.pose(times_s)
        return np.einsum("fij,kj->fki", rotation, self.layout_m) + origin[:, None]


def prop_motion(size: str = "large", seed: int = 0) -> PropMotion:
    """The benchmark's prop: ``"large"`` (:data:`PROP_LAYOUT_M`) or ``"small"`` (0.3 times)."""
    scale = {"large": 1.0, "small": 0.3}[size]
    return PropMotion(layout_m=scale * PROP_LAYOUT_M, seed=seed)


def render_prop(
    motion: PropMotion,
    rig: Rig,
    folder: Path,
    n_frames: int,
    fps: float,
    *,
    workers: int = 1,
    noise_sigma: float = 2.0,
    reflections: int = 2,
    seed: int = 0,
) -> Path:
    """Render the prop into ``folder / <camera>.mkv`` (IR, lossless); returns ``folder``."""
    settings = RenderSettings(
        mode="ir",
        marker_diameter_m=MARKER_DIAMETER_M,
        exposure_s=0.0,
        noise_sigma=noise_sigma,
        occluders=False,
        distractors=reflections,
    )
    truth_times, sample_times = frame_sample_times(n_frames, fps, 0.0, 1, False)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [
        {
            "scene": Scene(seed=seed),
            "motion": motion,
            "camera": camera,
            "settings": settings,
            "truth_times": truth_times,
            "sample_times": sample_times,
            "videos": [("lossless", folder / f"{camera.name}.mkv")],
            "fps": fps,
            "crf": 0,
            "lossless_codec": "h264",
            "seed": seed * 1000 + 17 * i,
        }
        for i, camera in enumerate(rig.cameras)
    ]
    run_jobs(render_camera, jobs, max(1, min(workers, len(jobs))), None, "render")
    return folder


def label_by_truth(tracks: Trajectories, truth: FloatArray, names: Sequence[str]) -> Trajectories:
    """Tracks renamed to the true marker each is nearest to most often (MEASURED samples).

    Returns labelled trajectories with one column per true marker, MEASURED
    samples only; where two tracks claim a marker in a frame, the one nearer
    to the marker's other samples' track (the longer track) wins.
    """
    f, k = truth.shape[:2]
    pos = np.full((f, k, 3), np.nan)
    status = np.zeros((f, k), dtype=np.uint8)
    residual = np.full((f, k), np.nan)
    ncam = np.zeros((f, k), dtype=np.int16)
    rows = np.arange(tracks.n_frames) + tracks.first_frame
    inside = (rows >= 0) & (rows < f)
    measured = tracks.status == Status.MEASURED
    length = measured.sum(axis=0)
    for j in np.argsort(length):  # longest last, so it wins a shared marker
        ok = measured[:, j] & inside
        if not ok.any():
            continue
        d = np.linalg.norm(tracks.positions[ok, j, None] - truth[rows[ok]], axis=-1)
        label = int(np.bincount(np.nanargmin(d, axis=1), minlength=k).argmax())
        r = rows[ok]
        pos[r, label] = tracks.positions[ok, j]
        status[r, label] = Status.MEASURED
        residual[r, label] = tracks.residual_px[ok, j]
        ncam[r, label] = tracks.n_cameras[ok, j]
    return Trajectories(
        positions=pos,
        marker_ids=list(names),
        status=status,
        frame_rate=tracks.frame_rate,
        first_frame=0,
        residual_px=residual,
        n_cameras=ncam,
    )


def pose_errors(poses: RigidPoses, truth: FloatArray) -> dict[str, Any]:
    """Orientation (deg) and origin (mm) errors of the poses against the true markers (F, K, 3)."""
    r_true, t_true, _ = kabsch(poses.body.shape_m, truth)
    ok = poses.valid & np.isfinite(t_true).all(axis=1)
    rel = np.einsum("fji,fjk->fik", r_true[ok], poses.R_world_from_body[ok])
    ang = np.degrees(np.linalg.norm(Rotation.from_matrix(rel).as_rotvec(), axis=1))
    pos = 1e3 * np.linalg.norm(poses.t_world_from_body[ok] - t_true[ok], axis=1)

    def summary(e: FloatArray) -> dict[str, float]:
        return {
            "rms": float(np.sqrt(np.mean(e**2))),
            "p95": float(np.percentile(e, 95)),
            "max": float(e.max()),
        }

    return {
        "deg": summary(ang),
        "mm": summary(pos),
        "posed": float(ok.mean()),
        "three_marker_frames": int(np.count_nonzero(poses.n_markers[ok] == 3)),
        "angle_deg": ang,
        "origin_mm": pos,
    }


def chain_rendered(
    motion: PropMotion, rig: Rig, n_frames: int, fps: float, folder: Path, workers: int = 1
) -> tuple[Trajectories, dict[str, float]]:
    """Render, detect and track; the tracks and the seconds each step took."""
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    render_prop(motion, rig, folder, n_frames, fps, workers=workers)
    seconds["render"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    blobs = detect_take(
        folder, dict.fromkeys(rig.names, BrightSettings()), rig=rig, workers=max(1, workers)
    )
    seconds["detect"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracks = track_take(blobs, rig, fps)
    seconds["track"] = time.perf_counter() - t0
    return tracks, seconds


def chain_observed(
    motion: PropMotion, rig: Rig, n_frames: int, fps: float, seed: int = 0
) -> tuple[Trajectories, Blobs]:
    """The observation model's blobs of the prop, tracked; the tracks and the blobs."""
    truth = motion.at(np.arange(n_frames) / fps)
    model = ObservationModel(marker_diameter_m=MARKER_DIAMETER_M, seed=seed)
    obs = observe(truth, rig, model, fps=fps, names=motion.names)
    return track_take(obs.blobs, rig, fps), obs.blobs


def measure(
    tracks: Trajectories, motion: PropMotion, n_frames: int, fps: float, **pose_kw: Any
) -> dict[str, Any]:
    """Label, learn the shape, pose and score."""
    truth = motion.at(np.arange(n_frames) / fps)
    traj = label_by_truth(tracks, truth, motion.names)
    body = RigidBody.from_trajectories(traj, motion.names, "prop")
    poses = rigid_poses(traj, body, **pose_kw)
    return pose_errors(poses, truth)


#: rigid_poses settings compared: the defaults, and a plain Kabsch fit of every marker.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "plain": {"weighting": "equal", "outlier_factor": None},
}


def row(label: str, e: dict[str, Any]) -> str:
    d, m = e["deg"], e["mm"]
    return (
        f"| {label} | {d['rms']:.3f} | {d['p95']:.3f} | {d['max']:.3f} | "
        f"{m['rms']:.3f} | {m['p95']:.3f} | {m['max']:.3f} | {100 * e['posed']:.1f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--fps", type=float, default=50.0)
    parser.add_argument("--prop", choices=("large", "small", "both"), default="both")
    parser.add_argument("--model", action="store_true", help="also the observation model")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    rig = ring_rig(4, (720, 480), seed=0)
    n_frames = int(round(args.seconds * args.fps))
    sizes = ("large", "small") if args.prop == "both" else (args.prop,)
    print(
        f"{args.seconds:g} s at {args.fps:g} fps ({n_frames} frames), ring_rig(4) 720x480, "
        f"{1e3 * MARKER_DIAMETER_M:g} mm markers\n"
    )
    print("| chain | deg RMS | deg p95 | deg max | mm RMS | mm p95 | mm max | posed % |")
    print("|---|---|---|---|---|---|---|---|")
    for size in sizes:
        motion = prop_motion(size)
        with tempfile.TemporaryDirectory() as tmp:
            tracks, seconds = chain_rendered(
                motion, rig, n_frames, args.fps, Path(tmp), workers=args.workers
            )
        for label, kw in VARIANTS.items():
            e = measure(tracks, motion, n_frames, args.fps, **kw)
            print(row(f"{size} prop, rendered, {label}", e))
        timing = ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items())
        print(f"<!-- {size}: {timing}; {tracks.n_markers} tracks -->")
        if args.model:
            tracks_m, _ = chain_observed(motion, rig, n_frames, args.fps)
            for label, kw in VARIANTS.items():
                e = measure(tracks_m, motion, n_frames, args.fps, **kw)
                print(row(f"{size} prop, observation model, {label}", e))


if __name__ == "__main__":
    main()
