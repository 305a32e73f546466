"""The built-in example: a synthetic 4-camera take of real human motion (CMU 01_01).

The demo renders the take (videos, calibration imagery, wand, ground truth),
calibrates every camera's intrinsics from the rendered chessboard images, the
poses from the wand take and the world from the floor board (never from the
true rig; the floor board alone is reported beside it), detects the markers,
tracks them with the matcher in the loop, and reports each step against the
truth; the later stages plug in here as they land. A second run reuses the rendered take when its
scene is unchanged.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from opticap.fileio import toml_text
from opticap.progress import ProgressCallback
from opticap.synth.scene import (
    CalibrationScene,
    MotionScene,
    RenderScene,
    RigScene,
    Scene,
    VideoScene,
)
from opticap.synth.take import write_take

__all__ = ["DEMO_SCENE", "run_demo"]

#: The demo's scene: 4 cameras at 720x480, 50 fps, 2 s of the packaged CMU excerpt
#: (100 frames; at 25 fps the walk's markers move about as far in a frame as their
#: neighbours are apart: 4 s at 25 fps gave 5 identity swaps, these 2 s at 50 fps
#: none), a 4 ms exposure as the guide asks (8 ms until 2026-12-17: 1.12 mm aligned
#: RMS, 1.06 now).
DEMO_SCENE = Scene(
    seed=7,
    rig=RigScene(preset="ring-4", fps=50.0),
    motion=MotionScene(source="cmu", start_s=0.0, duration_s=2.0),
    render=RenderScene(mode="colour", exposure_ms=4.0, blur_samples=3),
    video=VideoScene(kinds=("lossless", "lossy")),
    calibration=CalibrationScene(boards=True, views=12, wand=True, wand_duration_s=4.0),
)


def _same_scene(take: Path, scene: Scene) -> bool:
    try:
        with (take / "scene.toml").open("rb") as f:
            stored = tomllib.load(f)
        manifest = json.loads((take / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    # a take rendered before scene files carried format and version (#24) is the same scene
    stored = {k: v for k, v in stored.items() if k not in ("format", "version")}
    expected = tomllib.loads(toml_text(scene.to_dict()))
    return bool(stored == expected and manifest.get("opticap_synthetic_take") == 1)


def _calibrate_intrinsics(take: Path, progress: ProgressCallback | None) -> list[str]:
    """Intrinsics from the rendered chessboards, compared with the true rig."""
    from opticap.calibrate.boards import ChessboardSpec
    from opticap.calibrate.detect import detect_folder
    from opticap.calibrate.intrinsics import calibrate_intrinsics
    from opticap.fileio import natural_key
    from opticap.io.rigfile import load_rig, save_rig

    true_rig = load_rig(take / "rig.toml")
    spec = ChessboardSpec()  # what write_calibration_images renders: 9x6 inner corners, 40 mm
    lines = [
        "intrinsics from the rendered chessboards, against the rig the take was rendered with:"
    ]
    cameras = []
    for k, cam in enumerate(true_rig):
        if progress:
            progress("calibrating intrinsics", k, len(true_rig))
        folder = take / "calibration" / "intrinsics" / cam.name
        files = sorted(folder.glob("chessboard_*.png"), key=lambda p: natural_key(p.name))
        result = calibrate_intrinsics(detect_folder(files, spec, camera=cam.name), camera=cam.name)
        found = result.to_camera(cam.name)
        cameras.append(found.replace(R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3)))
        focal = 100 * (found.K[0, 0] / cam.K[0, 0] - 1)
        centre = float(np.hypot(*(found.K[:2, 2] - cam.K[:2, 2])))
        lines.append(
            f"  {cam.name}: RMS {result.rms_px:.3f} px over {len(result.sources)} views, "
            f"focal {focal:+.3f} %, principal point off by {centre:.2f} px, "
            f"k1 {found.dist[0]:+.4f} (true {cam.dist[0]:+.4f})"
        )
    from opticap.model.rig import Rig, WorldFrame

    intrinsics = Rig(cameras, WorldFrame(origin="not posed: intrinsics only"))
    save_rig(intrinsics, take.parent / "intrinsics.toml")
    return lines + _calibrate_extrinsics(take, intrinsics, true_rig)


def _calibrate_extrinsics(take: Path, intrinsics: Any, true_rig: Any) -> list[str]:
    """Poses and the world from the floor board seen by every camera, against the truth."""
    import cv2

    from opticap.calibrate.detect import detect_board
    from opticap.calibrate.extrinsics import BoardObservation, calibrate_extrinsics
    from opticap.calibrate.floor import floor_from_board
    from opticap.io.rigfile import save_rig
    from opticap.synth.boards import load_calibration_truth

    specs, _, meta = load_calibration_truth(take / "calibration")
    spec = specs["world"]
    observations = []
    for cam in intrinsics:
        image = cv2.imread(str(take / "calibration" / "world" / f"{cam.name}.png"), 0)
        found = detect_board(np.asarray(image, dtype=np.uint8), spec, source=cam.name)
        if found is not None:
            observations.append(BoardObservation.from_detection(cam.name, "floor", found))
    result = calibrate_extrinsics(intrinsics, observations, world="floor")
    save_rig(result.rig, take.parent / "rig-board.toml")
    # The world's origin is the board's origin corner; the true rig's is the volume
    # centre: shift the truth by where the board lay (the axes are the same).
    t_board = np.asarray(meta["world_poses"]["world"]["t_world_from_board"])
    lines = ["extrinsics from the floor board alone (one view per camera), against the truth:"]
    lines += _pose_lines(result.rig, true_rig, t_board, result.rms_px)
    # The guide's way: poses from the wand (a bundle adjustment over its frames, the
    # scale from its length), the world from the same floor board.
    wand = _calibrate_wand(take, intrinsics)
    floor = floor_from_board(
        wand.rig, {o.camera_name: (o.ids, o.xy_px) for o in observations}, spec.object_points()
    )
    save_rig(floor.rig, take.parent / "rig.toml")
    lines.append(
        f"extrinsics from the wand ({len(wand.frames_used)} frames, wand length error "
        f"{wand.wand_length_error_rms_mm:.2f} mm RMS), world from the floor board, against "
        "the truth (reconstruct uses this rig):"
    )
    return lines + _pose_lines(floor.rig, true_rig, t_board, wand.reprojection_rms_px)


def _calibrate_wand(take: Path, intrinsics: Any) -> Any:
    """The wand take's blobs (the colour detector) and the wand calibration."""
    from opticap.calibrate.wand import WandSettings, calibrate_wand
    from opticap.detect.colour import ColourSettings
    from opticap.detect.run import detect_take

    with np.load(take / "calibration" / "wand" / "truth.npz") as npz:
        a, b, c = (float(v) for v in npz["offsets_m"])  # the wand as built (measured)
    videos = take / "calibration" / "wand" / "videos"
    blobs = detect_take(videos, dict.fromkeys(intrinsics.names, ColourSettings()), rig=intrinsics)
    return calibrate_wand(blobs, intrinsics, WandSettings(offsets_m=(a, b, c)))


def _pose_lines(rig: Any, true_rig: Any, t_board: Any, rms_px: Mapping[str, float]) -> list[str]:
    """Each camera's pose against the true one (the truth shifted by the board's place)."""
    lines = []
    for cam in true_rig:
        found_cam = rig[cam.name]
        centre_mm = 1e3 * np.linalg.norm(found_cam.center_world - (cam.center_world - t_board))
        dR = found_cam.R_cam_from_world @ cam.R_cam_from_world.T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
        lines.append(
            f"  {cam.name}: centre off by {centre_mm:.1f} mm, rotation by {angle:.3f} deg, "
            f"reprojection {rms_px[cam.name]:.2f} px"
        )
    return lines


def _detection_lines(take: Path, blobs: Any) -> list[str]:
    """Score the blobs that reconstruct detected in the lossless videos against the truth."""
    from scipy.spatial import cKDTree

    from opticap.model.blobs import BlobFlag

    truth = np.load(take / "truth" / "image_truth.npz")

    found = expected = stray = 0
    merged = int(np.count_nonzero(blobs.flags & BlobFlag.MERGED))
    errors: list[float] = []
    for c, name in enumerate(blobs.camera_names):
        for f in range(truth["xy_px"].shape[1]):
            rows = blobs.rows_for(f, name)
            xy = np.column_stack([blobs.x[rows], blobs.y[rows]])
            seen = truth["visible_fraction"][c, f] >= 0.95
            markers = truth["xy_px"][c, f][seen]
            expected += len(markers)
            if len(xy) == 0 or len(markers) == 0:
                continue
            distance, _ = cKDTree(xy).query(markers)
            errors.extend(distance[distance < 1.0])
            found += int(np.sum(distance < 1.0))
            near = truth["xy_px"][c, f][truth["visible_fraction"][c, f] > 0.05]
            gap, _ = cKDTree(near).query(xy)
            single = (blobs.flags[rows] & BlobFlag.MERGED) == 0
            stray += int(np.sum((gap > 3.0) & single))
    rms = float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan")
    return [
        f"detection (colour, seed's thresholds) of {len(blobs)} blobs: "
        f"{100 * found / max(expected, 1):.1f} % of fully visible markers found within 1 px, "
        f"centre RMS {rms:.3f} px ({DEMO_SCENE.render.exposure_ms:g} ms motion blur); "
        f"{merged} blobs flagged as merged "
        f"markers, {stray} other blobs more than 3 px from any marker"
    ]


def _truth_in_calibrated_world(take: Path) -> Any:
    """The true trajectories in the calibrated world, which is the floor board's:
    the truth shifted by where the board lay."""
    from opticap.model.trajectories import Trajectories
    from opticap.synth.boards import load_calibration_truth

    _, _, meta = load_calibration_truth(take / "calibration")
    t_board = np.asarray(meta["world_poses"]["world"]["t_world_from_board"])
    truth = Trajectories.load(take / "truth" / "trajectories.npz")
    return truth.replace(positions=truth.positions - t_board)


def _tracking_lines(take: Path, tracks: Any, n_cameras: int) -> list[str]:
    """Score the tracks against the true trajectories."""
    from opticap.evaluate import evaluate_trajectories

    truth = _truth_in_calibrated_world(take)
    image = np.load(take / "truth" / "image_truth.npz")
    seen_twice = (image["visible_fraction"] >= 0.5).sum(axis=0) >= 2  # (F, M)
    score = evaluate_trajectories(tracks, truth, expected=seen_twice[: truth.n_frames])
    n_amb = len(tracks.metadata["ambiguities"])
    return [
        f"tracking ({n_cameras} cameras, {tracks.frame_rate:g} fps): {tracks.n_markers} tracks "
        f"for {truth.n_markers} markers; {100 * score.completeness:.2f} % of the marker-frames "
        f"seen by >= 2 cameras found within 15 mm; {score.n_swaps} identity swaps, "
        f"{score.n_fragments} fragments, {n_amb} undecidable re-identifications",
        f"  error {score.error_world.rms_mm:.2f} mm RMS in the calibrated world "
        f"({score.error_aligned.rms_mm:.2f} mm after rigid alignment to the truth)",
    ]


def _labelling_lines(take: Path, labelled: Any, n_markers: int) -> list[str]:
    """Score the names (found without ground truth) against the truth."""
    from opticap.evaluate import evaluate_labels

    truth = _truth_in_calibrated_world(take)
    score = evaluate_labels(labelled, truth)
    record = labelled.metadata["labelling"]
    named = sum(1 for c in record["confidence"].values() if c is not None)
    return [
        f"labelling (cmu41 marker set, no ground truth used): {named} of "
        f"{n_markers} markers named; {100 * score.agreement:.2f} % of the named "
        f"samples on their true marker, {score.n_wrong} on another; "
        f"{len(record['unlabelled'])} tracks left unlabelled, {len(record['splits'])} splits"
    ]


def _reconstruct(take: Path, out: Path, progress: ProgressCallback | None) -> list[str]:
    """``opticap reconstruct`` of the take with the calibrated rig; each stage scored."""
    from opticap.io.rigfile import load_rig
    from opticap.model.blobs import Blobs
    from opticap.model.trajectories import Trajectories
    from opticap.outputs.overlay import write_overlays
    from opticap.reconstruct import check_take, reconstruct, settings_from_dict

    rig = load_rig(out / "rig.toml")
    settings = settings_from_dict(
        {"label": {"markerset": "cmu41"}, "outputs": {"overlays": False}}, "the demo"
    )
    checked = check_take(take, rig, settings)

    def report(stage: str, done: int, total: int) -> None:
        if progress:
            progress(stage, done, total)

    result = reconstruct(checked, rig, out / "reconstruct", settings, progress=report)
    folder = result.folder
    blobs = Blobs.load(folder / "cache" / "blobs.npz").with_undistortion(rig)
    tracks = Trajectories.load(folder / "cache" / "tracks.npz")
    first = rig.names[0]
    overlay = write_overlays(
        folder / "overlays", take / "videos-lossy", rig, blobs=blobs,
        traj=result.trajectories, cameras=[first],
    )[first]  # fmt: skip
    stages = result.stages
    timing = ", ".join(
        f"{name} {v['seconds']:.1f} s" + (" (cached)" if v.get("cached") else "")
        for name, v in stages.items()
    )
    warnings = (result.quality or {}).get("warnings", [])
    return [
        *_detection_lines(take, blobs),
        *_tracking_lines(take, tracks, len(rig)),
        *_labelling_lines(take, result.trajectories, stages["label"]["markers"]),
        f"timings: {timing}",
        "outputs: " + ", ".join(str(result.files[k]) for k in ("c3d", "trc", "csv", "record")),
        f"  report {result.files['report']} ({len(warnings)} warnings), overlay {overlay}",
        f"open first: {result.files['viewer']} (the 3D viewer; then the report)",
    ]


def run_demo(out_dir: str | Path, progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Render (or reuse) the demo take in ``out_dir/take`` and summarise it.

    Returns
    -------
    dict with ``manifest`` (the take's), ``reused`` (bool) and ``text`` (a
    plain-text summary for the command line).
    """
    out = Path(out_dir)
    take = out / "take"
    reused = _same_scene(take, DEMO_SCENE)
    if reused:
        manifest = json.loads((take / "manifest.json").read_text())
    else:
        manifest = write_take(DEMO_SCENE, take, progress=progress)
    calibration_lines = _calibrate_intrinsics(take, progress)
    reconstruct_lines = _reconstruct(take, out, progress)
    truth = np.load(take / "truth" / "image_truth.npz")
    visible = truth["visible_fraction"] >= 0.5
    in_two = (visible.sum(axis=0) >= 2).mean()
    per_camera = visible.mean(axis=(1, 2)) * visible.shape[2]
    lines = [
        ("reused the take rendered before" if reused else "rendered a new take") + f" in {take}",
        f"marker-frames seen by >= 2 cameras: {100 * in_two:.1f} %",
        "markers visible per frame by camera: "
        + ", ".join(
            f"{name} {n:.1f}" for name, n in zip(manifest["cameras"], per_camera, strict=True)
        ),
        *calibration_lines,
        *reconstruct_lines,
    ]
    return {"manifest": manifest, "reused": reused, "text": "\n".join(lines)}
