"""Commands for takes and files: ``version``, ``synth``, ``demo``, ``rig``, ``blobs import``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from opticap._version import __version__
from opticap.cli._app import (
    JsonFlag,
    QuietFlag,
    UndistortRigOption,
    app,
    blobs_app,
    optional_rig,
    out,
    print_json,
    progress_bar,
    rig_app,
)


@app.command()
def version(as_json: JsonFlag = False) -> None:
    """Print the version."""
    if as_json:
        print_json({})
        return
    out.print(f"opticap {__version__}", highlight=False)


@app.command()
def synth(
    scene: Annotated[
        Path | None, typer.Argument(help="Scene description (TOML); defaults when left out.")
    ] = None,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Take folder to write.")] = Path(
        "synthetic-take"
    ),
    workers: Annotated[int, typer.Option(help="Processes (0: one per core).")] = 0,
    as_json: JsonFlag = False,
    quiet: QuietFlag = False,
) -> None:
    """Render a synthetic take with ground truth from a scene description."""
    from opticap.synth.scene import Scene, load_scene

    description = load_scene(scene) if scene is not None else Scene().validate()
    manifest = _write_take_with_progress(description, out_dir, workers, quiet or as_json)
    if as_json:
        print_json({"folder": out_dir, "manifest": manifest})
    elif not quiet:
        _print_manifest(manifest, out_dir)


def _write_take_with_progress(scene: Any, out_dir: Path, workers: int, quiet: bool) -> Any:
    from opticap.synth.take import write_take

    with progress_bar(quiet) as progress:
        task = progress.add_task("rendering cameras", total=None)

        def report(stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total, description=f"{stage} cameras")

        return write_take(scene, out_dir, workers=workers or None, progress=report)


def _print_manifest(manifest: dict[str, Any], out_dir: Path) -> None:
    table = Table(title=f"synthetic take in {out_dir}")
    table.add_column("what")
    table.add_column("value")
    table.add_row("cameras", ", ".join(manifest["cameras"]))
    table.add_row("image size", ", ".join(f"{w}x{h}" for w, h in manifest["size"]))
    table.add_row("frames", f"{manifest['frames']} at {manifest['fps']:g} fps")
    table.add_row("markers", f"{len(manifest['markers'])}")
    table.add_row("motion", manifest["motion"])
    table.add_row("videos", ", ".join(f"{k}: {v}/" for k, v in manifest["videos"].items()))
    if manifest["calibration"]:
        table.add_row("calibration", ", ".join(manifest["calibration"]))
    table.add_row("rendered in", f"{manifest['seconds']:.1f} s ({manifest['workers']} processes)")
    out.print(table)


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Folder for everything.")] = Path(
        "opticap-demo"
    ),
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Render the built-in example take (real CMU motion, 4 cameras) and report what it made."""
    from opticap.demo import run_demo

    with progress_bar(quiet or as_json) as progress:
        task = progress.add_task("demo", total=None)

        def report(stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total, description=stage)

        summary = run_demo(out_dir, progress=report)
    if as_json:
        print_json(
            {
                "folder": out_dir,
                "reused": summary["reused"],
                "manifest": summary["manifest"],
                "report": summary["text"].splitlines(),
            }
        )
        return
    _print_manifest(summary["manifest"], out_dir / "take")
    out.print(summary["text"])


@rig_app.command("show")
def rig_show(
    path: Annotated[Path, typer.Argument(help="Rig file (calibration.toml).")],
    as_json: JsonFlag = False,
) -> None:
    """List a rig's cameras: size, focal length, distortion, position."""
    from opticap.io.rigfile import load_rig

    rig = load_rig(path)
    record: dict[str, Any] = {
        "rig": path,
        "world": rig.world.definition,
        "cameras": {
            cam.name: {
                "size": [cam.width, cam.height],
                "model": cam.model,
                "fx_px": cam.K[0, 0],
                "fy_px": cam.K[1, 1],
                "dist": cam.dist,
                "centre_world_m": cam.center_world,
            }
            for cam in rig
        },
    }
    if as_json:
        print_json(record)
        return
    table = Table(title=f"{path}: {len(rig)} cameras, world: {rig.world.definition}")
    for col in ("camera", "size", "fx, fy (px)", "k1, k2", "centre (m)"):
        table.add_column(col)
    for name, cam in record["cameras"].items():
        c = cam["centre_world_m"]
        table.add_row(
            name,
            "x".join(str(v) for v in cam["size"]),
            f"{cam['fx_px']:.1f}, {cam['fy_px']:.1f}",
            f"{cam['dist'][0]:+.4f}, {cam['dist'][1]:+.4f}",
            f"{c[0]:+.3f}, {c[1]:+.3f}, {c[2]:+.3f}",
        )
    out.print(table)


@rig_app.command("import-caliscope")
def rig_import_caliscope(
    path: Annotated[Path, typer.Argument(help="caliscope camera_array.toml")],
    output: Annotated[Path, typer.Argument(help="Rig file to write.")],
    as_json: JsonFlag = False,
) -> None:
    """Convert caliscope's camera_array.toml into an opticap rig file."""
    from opticap.io.rigfile import import_caliscope, save_rig

    rig = import_caliscope(path)
    save_rig(rig, output)
    record: dict[str, Any] = {"wrote": output, "cameras": list(rig.names)}
    if as_json:
        print_json(record)
        return
    out.print(f"wrote {output} ({len(record['cameras'])} cameras)")


@blobs_app.command("import")
def blobs_import(
    csv_path: Annotated[Path, typer.Argument(help="CSV with frame,camera,x,y[,area].")],
    output: Annotated[Path, typer.Argument(help="Blobs file to write (.npz).")],
    rig: UndistortRigOption = None,
    as_json: JsonFlag = False,
) -> None:
    """Import 2D centroids from another system into a Blobs table."""
    from opticap.model.blobs import Blobs

    the_rig = optional_rig(rig)
    blobs = Blobs.from_csv(csv_path, camera_names=the_rig.names if the_rig else None)
    if the_rig is not None:
        blobs = blobs.with_undistortion(the_rig)
    blobs.save(output)
    record: dict[str, Any] = {
        "wrote": output,
        "blobs": len(blobs),
        "cameras": list(blobs.camera_names),
        "frames": len(blobs.frames),
        "undistorted": the_rig is not None,
    }
    if as_json:
        print_json(record)
        return
    out.print(
        f"wrote {output}: {record['blobs']} blobs, {len(record['cameras'])} cameras, "
        f"{record['frames']} frames"
    )
