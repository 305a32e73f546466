"""``opticap detect``: run, preview and suggest thresholds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import typer

from opticap.cli._app import (
    JsonFlag,
    QuietFlag,
    TakeFolderArgument,
    UndistortRigOption,
    detect_app,
    optional_rig,
    out,
    print_json,
    progress_bar,
    progress_task,
)
from opticap.errors import OpticapError

DetectorSettingsOption = Annotated[Path | None, typer.Option(help="Detector settings (TOML).")]
FrameOption = Annotated[int, typer.Option(help="Which frame.")]
ShortKindOption = Annotated[str, typer.Option(help="colour or ir.")]


def _detector_settings(kind: str, settings: Path | None) -> dict[str, Any]:
    """Per-camera detector settings: ``{"*": default, name: settings}`` from a TOML file.

    The file holds one table of settings for every camera (``kind = "colour"`` or
    ``"bright"`` and the detector's keys), optionally with ``[cameras.<name>]``
    tables for cameras that differ.
    """
    import tomllib

    from opticap.detect.bright import BrightSettings, detector_settings_from_dict
    from opticap.detect.colour import ColourSettings

    if kind not in ("colour", "ir"):
        raise OpticapError(f"--kind: expected colour or ir, got {kind!r}")
    default: Any = ColourSettings() if kind == "colour" else BrightSettings()
    out: dict[str, Any] = {"*": default}
    if settings is None:
        return out
    try:
        with settings.open("rb") as f:
            table = tomllib.load(f)
    except FileNotFoundError:
        raise OpticapError("settings file not found", settings) from None
    except tomllib.TOMLDecodeError as exc:
        raise OpticapError(f"not valid TOML: {exc}", settings) from None
    cameras = table.pop("cameras", {})
    try:
        if table:
            out["*"] = detector_settings_from_dict(table)
        for name, values in cameras.items():
            out[name] = detector_settings_from_dict({**table, **values})
    except (ValueError, TypeError, KeyError) as exc:
        raise OpticapError(f"detector settings: {exc}", settings) from None
    return out


def _per_camera(settings: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    unknown = sorted(set(settings) - {"*", *names})
    if unknown:
        raise OpticapError(f"settings for cameras not in the take: {unknown}")
    return {name: settings.get(name, settings["*"]) for name in names}


@detect_app.command("run")
def detect_run(
    videos: TakeFolderArgument,
    out_path: Annotated[Path, typer.Option("--out", "-o", help="Blobs file to write (.npz).")],
    kind: Annotated[
        str, typer.Option(help="colour (orange markers) or ir (bright markers).")
    ] = "colour",
    settings: DetectorSettingsOption = None,
    rig: UndistortRigOption = None,
    masks: Annotated[
        Path | None, typer.Option(help="Folder of <camera>.png static masks (white = masked).")
    ] = None,
    auto_mask: Annotated[
        bool, typer.Option(help="Find static blobs first and mask them (saved as PNGs).")
    ] = False,
    skip_bad_frames: Annotated[
        bool, typer.Option(help="Mark unreadable frames missing instead of stopping.")
    ] = False,
    workers: Annotated[int, typer.Option(help="Processes.")] = 2,
    as_json: JsonFlag = False,
    quiet: QuietFlag = False,
) -> None:
    """Detect the markers in every frame of a take into a Blobs table."""
    from opticap.detect.mask import mask_from_blobs, save_mask_png
    from opticap.detect.run import detect_take
    from opticap.io.frames import SyncedTake

    take = SyncedTake.from_folder(videos)
    per_camera = _per_camera(_detector_settings(kind, settings), take.camera_names)
    the_rig = optional_rig(rig)
    if the_rig is not None:
        missing = [name for name in take.camera_names if name not in the_rig]
        if missing:
            raise OpticapError(f"cameras {missing} of the take are not in the rig", rig)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    mask_files: dict[str, Any] | None = None
    if masks is not None and not auto_mask:
        mask_files = {}
        for name in take.camera_names:
            if (masks / f"{name}.png").is_file():
                mask_files[name] = masks / f"{name}.png"
    policy: Literal["skip", "error"] = "skip" if skip_bad_frames else "error"
    mask_folder: Path | None = None
    with progress_bar(quiet or as_json) as progress:
        if auto_mask:
            sample = detect_take(
                take,
                per_camera,
                workers=workers,
                progress=progress_task(progress, "finding static blobs"),
                on_bad_frame=policy,
            )
            mask_folder = masks or out_path.with_name(out_path.stem + "-masks")
            mask_folder.mkdir(parents=True, exist_ok=True)
            mask_files = {}
            for name, source in zip(take.camera_names, take.sources.values(), strict=True):
                mask = mask_from_blobs(sample, name, source.size)
                save_mask_png(mask, mask_folder / f"{name}.png")
                mask_files[name] = mask_folder / f"{name}.png"
        blobs = detect_take(
            take,
            per_camera,
            masks=mask_files,
            rig=the_rig,
            workers=workers,
            progress=progress_task(progress, "detecting"),
            on_bad_frame=policy,
        )
    blobs.save(out_path)
    n_frames = len(take.frames)
    record: dict[str, Any] = {
        "wrote": out_path,
        "blobs": len(blobs),
        "frames": n_frames,
        "blobs_per_frame": {n: c / max(n_frames, 1) for n, c in blobs.counts_per_camera().items()},
        "static_masks": mask_folder,
    }
    if as_json:
        print_json(record)
        return
    if mask_folder is not None:
        out.print(f"static masks written to {mask_folder}/ (edit them and pass --masks)")
    out.print(
        f"wrote {out_path}: {record['blobs']} blobs in {n_frames} frames; per camera "
        + ", ".join(f"{n} {v:.1f}" for n, v in record["blobs_per_frame"].items())
        + " a frame"
    )


@detect_app.command("preview")
def detect_preview(
    videos: TakeFolderArgument,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Folder for one PNG per camera.")],
    frame: FrameOption = 0,
    kind: ShortKindOption = "colour",
    settings: DetectorSettingsOption = None,
    masks: Annotated[Path | None, typer.Option(help="Folder of <camera>.png static masks.")] = None,
    as_json: JsonFlag = False,
) -> None:
    """One frame per camera with the mask and the detections drawn, to tune thresholds."""
    import cv2

    from opticap.detect.bright import make_detector
    from opticap.detect.mask import load_mask_png
    from opticap.detect.run import preview
    from opticap.fileio import write_bytes
    from opticap.io.frames import SyncedTake

    take = SyncedTake.from_folder(videos)
    per_camera = _per_camera(_detector_settings(kind, settings), take.camera_names)
    out_dir.mkdir(parents=True, exist_ok=True)
    cameras: dict[str, dict[str, Any]] = {}
    for name, source in zip(take.camera_names, take.sources.values(), strict=True):
        image = source.read(frame)
        mask = None
        if masks is not None and (masks / f"{name}.png").is_file():
            mask = load_mask_png(masks / f"{name}.png", source.size)
        detector = make_detector(per_camera[name])
        drawn = preview(image, detector, mask)
        ok, png = cv2.imencode(".png", drawn)
        if not ok:
            raise OpticapError("cannot encode the preview", out_dir / f"{name}.png")
        write_bytes(out_dir / f"{name}.png", png.tobytes())
        cameras[name] = {
            "blobs": len(detector.detect(image, mask)),
            "image": out_dir / f"{name}.png",
        }
    if as_json:
        print_json({"frame": frame, "cameras": cameras})
        return
    for name, found in cameras.items():
        out.print(f"{name}: {found['blobs']} blobs in frame {frame} -> {found['image']}")


@detect_app.command("suggest")
def detect_suggest(
    video: Annotated[Path, typer.Argument(help="One camera's video, image folder or image.")],
    markers: Annotated[int, typer.Option(help="How many markers are visible in that frame.")],
    frame: FrameOption = 0,
    kind: ShortKindOption = "colour",
    as_json: JsonFlag = False,
) -> None:
    """Propose detector thresholds from a frame in which you know how many markers show."""
    import tomli_w

    from opticap.detect.run import read_frame, suggest_thresholds

    if kind not in ("colour", "ir"):
        raise OpticapError(f"--kind: expected colour or ir, got {kind!r}")
    image = read_frame(video, frame)
    found = suggest_thresholds(image, markers, "colour" if kind == "colour" else "bright")
    if as_json:
        print_json(
            {"video": video, "frame": frame, "markers": markers, "settings": found.to_dict()}
        )
        return
    out.print(f"# settings that find exactly {markers} markers in frame {frame} of {video}")
    out.print(tomli_w.dumps(found.to_dict()), highlight=False, markup=False)
