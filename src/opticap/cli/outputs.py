"""Commands that write outputs: ``export``, ``view``, ``report``, ``overlay``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from opticap.cli._app import (
    JsonFlag,
    QuietFlag,
    RigOption,
    TakeFolderArgument,
    TrajectoriesArgument,
    app,
    optional_blobs,
    optional_rig,
    out,
    print_json,
    progress_bar,
    progress_task,
)


@app.command("export")
def export_command(
    traj_path: TrajectoriesArgument,
    output: Annotated[Path, typer.Option("--out", help="Folder to write the files into.")],
    name: Annotated[str, typer.Option(help="Stem of the files.")] = "take",
    formats: Annotated[
        str, typer.Option(help="Comma-separated: c3d, trc, csv, csv-wide.")
    ] = "c3d,trc,csv,csv-wide",
    rig: Annotated[
        Path | None, typer.Option(help="Rig file: its up axis, recorded in the JSON.")
    ] = None,
    blobs: Annotated[
        Path | None,
        typer.Option(help="Blobs of the take (with --rig): C3D camera masks and quality figures."),
    ] = None,
    c3d_up: Annotated[str, typer.Option(help="Up axis of the C3D file: z, y or x.")] = "z",
    trc_up: Annotated[str, typer.Option(help="Up axis of the TRC file (OpenSim: y).")] = "y",
    trc_units: Annotated[str, typer.Option(help="Units of the TRC file: mm or m.")] = "mm",
    csv_units: Annotated[str, typer.Option(help="Units of the CSV files: m or mm.")] = "m",
    as_json: JsonFlag = False,
) -> None:
    """Write trajectories as C3D, TRC and CSV, with a JSON record beside them."""
    from opticap.outputs.export import (
        ExportSettings,
        export_formats,
        export_trajectories,
        load_trajectories,
    )

    settings = ExportSettings(
        formats=export_formats(formats),
        c3d_up=c3d_up,
        trc_up=trc_up,
        trc_units=trc_units,
        csv_units=csv_units,
    )
    traj = load_trajectories(traj_path)
    the_rig = optional_rig(rig)
    the_blobs = optional_blobs(blobs, the_rig, "camera masks")
    masks = quality = None
    if the_blobs is not None:
        from opticap.io.c3d import c3d_camera_masks
        from opticap.outputs.quality import assess, cameras_seen, reproject

        rep = reproject(traj, the_rig, the_blobs.with_undistortion(the_rig))
        masks = c3d_camera_masks(cameras_seen(rep))
        quality = assess(traj, the_rig, the_blobs, reprojection=rep).as_dict()
    done = export_trajectories(
        traj, output, name=name, rig=the_rig, settings=settings, camera_masks=masks,
        quality=quality,
    )  # fmt: skip
    record: dict[str, Any] = {
        "files": done.files,
        "record": done.record,
        "markers": traj.n_markers,
        "frames": traj.n_frames,
        "warnings": (quality or {}).get("warnings", []),
    }
    if as_json:
        print_json(record)
        return
    for fmt, path in done.files.items():
        out.print(f"wrote {path} ({fmt})")
    out.print(f"wrote {done.record} (what was written, units, axes, rig, settings)")


@app.command("view")
def view_command(
    traj_path: TrajectoriesArgument,
    output: Annotated[Path, typer.Option("--out", help="HTML file to write.")],
    rig: Annotated[Path | None, typer.Option(help="Rig file: draws the cameras.")] = None,
    markerset: Annotated[
        str | None, typer.Option(help="Marker set (shipped name or TOML): draws the segments.")
    ] = None,
    title: Annotated[str | None, typer.Option(help="Title of the page.")] = None,
    max_frames: Annotated[
        int | None, typer.Option(help="Keep at most this many frames (evenly spaced).")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Write an interactive 3D viewer of a take: one HTML file that works offline."""
    from opticap.model.markerset import markerset as load_set
    from opticap.outputs.export import load_trajectories
    from opticap.outputs.viewer import write_viewer

    traj = load_trajectories(traj_path)
    the_set = load_set(markerset) if markerset is not None else None
    path = write_viewer(
        output, traj, rig=optional_rig(rig), markerset=the_set,
        title=title or traj_path.stem, max_frames=max_frames,
    )  # fmt: skip
    if as_json:
        print_json({"wrote": path, "markers": traj.n_markers, "frames": traj.n_frames})
        return
    out.print(f"wrote {path}: open it in a browser")


@app.command("report")
def report_command(
    traj_path: TrajectoriesArgument,
    output: Annotated[Path, typer.Option("--out", help="Folder for the report and its plots.")],
    rig: Annotated[Path | None, typer.Option(help="Rig file: per-camera figures.")] = None,
    blobs: Annotated[
        Path | None, typer.Option(help="Blobs of the take (with --rig): residuals, detections.")
    ] = None,
    title: Annotated[str | None, typer.Option(help="Title of the report.")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Write the quality report of a take (HTML with plots, Markdown, JSON)."""
    from opticap.outputs.export import load_trajectories
    from opticap.outputs.report import write_report

    traj = load_trajectories(traj_path)
    the_rig = optional_rig(rig)
    the_blobs = optional_blobs(blobs, the_rig, "the residuals")
    if the_blobs is not None:
        the_blobs = the_blobs.with_undistortion(the_rig)
    from opticap.outputs.quality import assess

    quality = assess(traj, the_rig, the_blobs)
    paths = write_report(
        output, traj, rig=the_rig, blobs=the_blobs, quality=quality,
        title=title or traj_path.stem,
    )  # fmt: skip
    if as_json:
        print_json(
            {
                "html": paths.html,
                "markdown": paths.markdown,
                "json": paths.json,
                "warnings": list(quality.warnings),
            }
        )
        return
    out.print(f"wrote {paths.html} (open it) and {paths.markdown}")
    for warning in quality.warnings:
        out.print(f"  warning: {warning}")


@app.command("overlay")
def overlay_command(
    videos: TakeFolderArgument,
    rig: RigOption,
    output: Annotated[Path, typer.Option("--out", help="Folder for overlay-<camera>.mp4.")],
    traj_path: Annotated[
        Path | None, typer.Option("--traj", help="Trajectories to reproject (.npz, C3D, TRC).")
    ] = None,
    blobs: Annotated[Path | None, typer.Option(help="Blobs of the take (.npz or CSV).")] = None,
    camera: Annotated[
        list[str] | None, typer.Option(help="Cameras to write (repeatable); default all.")
    ] = None,
    scale: Annotated[float, typer.Option(help="Output size / camera image size.")] = 1.0,
    as_json: JsonFlag = False,
    quiet: QuietFlag = False,
) -> None:
    """Write one video per camera with its blobs and the reprojected markers drawn on it."""
    from opticap.io.frames import SyncedTake
    from opticap.outputs.export import load_trajectories
    from opticap.outputs.overlay import write_overlays

    the_rig = optional_rig(rig)
    the_blobs = optional_blobs(blobs, the_rig, "the overlay")
    traj = load_trajectories(traj_path) if traj_path is not None else None
    take = SyncedTake.from_folder(videos)
    with progress_bar(quiet or as_json) as progress:
        paths = write_overlays(
            output, take, the_rig, blobs=the_blobs, traj=traj, cameras=camera, scale=scale,
            progress=progress_task(progress, "drawing overlays"),
        )  # fmt: skip
    if as_json:
        print_json({"files": paths})
        return
    for name, path in paths.items():
        out.print(f"wrote {path} ({name})")
