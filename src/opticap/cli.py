"""The ``opticap`` command line.

Only this module prints, sets up logging handlers and draws progress bars; the
library logs through ``logging`` and reports progress through callbacks. A
user error (:class:`opticap.errors.OpticapError`) is printed as one line and
the command exits with status 2, never with a traceback.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from rich.console import Console
from rich.logging import RichHandler
from rich.progress import (
    BarColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from opticap._version import __version__
from opticap.errors import OpticapError
from opticap.io.axes import UP_DIRECTIONS

app = typer.Typer(
    name="opticap",
    help="Passive optical motion capture with identical markers.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
rig_app = typer.Typer(help="Inspect and convert rig (calibration) files.", no_args_is_help=True)
blobs_app = typer.Typer(help="Import and export 2D blob tables.", no_args_is_help=True)
calibrate_app = typer.Typer(
    help="Calibrate cameras: intrinsics from boards, then extrinsics, wand and floor.",
    no_args_is_help=True,
)
app.add_typer(rig_app, name="rig")
app.add_typer(blobs_app, name="blobs")
app.add_typer(calibrate_app, name="calibrate")
detect_app = typer.Typer(
    help="Find the markers in every frame: run, preview and suggest thresholds.",
    no_args_is_help=True,
)
app.add_typer(detect_app, name="detect")

console = Console(stderr=True)
out = Console()


def _setup_logging(verbose: bool, quiet: bool) -> None:
    level = logging.DEBUG if verbose else logging.ERROR if quiet else logging.WARNING
    logging.basicConfig(
        level=level,
        format="%(message)s",
        handlers=[RichHandler(console=console, show_path=False, show_time=False)],
        force=True,
    )


class _RateColumn(ProgressColumn):
    """Items a second (frames, for the stages that report frames)."""

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:,.1f}/s" if speed else "", style="progress.data.speed")


def _progress(quiet: bool) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        _RateColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=quiet or not console.is_terminal,
    )


#: ``--json`` of every command that reports: one JSON object on stdout instead of the text.
JsonFlag = Annotated[
    bool,
    typer.Option("--json", help="Print one JSON object (the same figures) instead of the text."),
]


def _print_json(record: dict[str, Any]) -> None:
    """The one JSON object of a command's ``--json``: its record, with the version."""
    import json

    from opticap.fileio import json_safe

    print(json.dumps(json_safe({"opticap_version": __version__, **record}), indent=1))


def _show_version(value: bool) -> None:
    if value:
        out.print(f"opticap {__version__}", highlight=False)
        raise typer.Exit()


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log more.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Only errors.")] = False,
    show_version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_show_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    _setup_logging(verbose, quiet)


@app.command()
def version(as_json: JsonFlag = False) -> None:
    """Print the version."""
    if as_json:
        _print_json({})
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Render a synthetic take with ground truth from a scene description."""
    from opticap.synth.scene import Scene, load_scene

    description = load_scene(scene) if scene is not None else Scene().validate()
    manifest = _write_take_with_progress(description, out_dir, workers, quiet or as_json)
    if as_json:
        _print_json({"folder": out_dir, "manifest": manifest})
    elif not quiet:
        _print_manifest(manifest, out_dir)


def _write_take_with_progress(scene: Any, out_dir: Path, workers: int, quiet: bool) -> Any:
    from opticap.synth.take import write_take

    with _progress(quiet) as progress:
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Render the built-in example take (real CMU motion, 4 cameras) and report what it made."""
    from opticap.demo import run_demo

    with _progress(quiet) as progress:
        task = progress.add_task("demo", total=None)

        def report(stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total, description=stage)

        summary = run_demo(out_dir, progress=report)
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
        _print_json(record)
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
        _print_json(record)
        return
    out.print(f"wrote {output} ({len(record['cameras'])} cameras)")


@blobs_app.command("import")
def blobs_import(
    csv_path: Annotated[Path, typer.Argument(help="CSV with frame,camera,x,y[,area].")],
    output: Annotated[Path, typer.Argument(help="Blobs file to write (.npz).")],
    rig: Annotated[Path | None, typer.Option(help="Rig file: also undistort the centres.")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Import 2D centroids from another system into a Blobs table."""
    from opticap.io.rigfile import load_rig
    from opticap.model.blobs import Blobs

    the_rig = load_rig(rig) if rig is not None else None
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
        _print_json(record)
        return
    out.print(
        f"wrote {output}: {record['blobs']} blobs, {len(record['cameras'])} cameras, "
        f"{record['frames']} frames"
    )


_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

BoardKind = Annotated[str, typer.Option("--board", help="chessboard or charuco.")]


def _board_spec(
    board: str,
    size: str,
    square_mm: float,
    marker_mm: float | None,
    dictionary: str,
    inverted: bool,
) -> Any:
    """A board description from command-line options (sizes like ``9x6``)."""
    from opticap.calibrate.boards import CharucoSpec, ChessboardSpec

    try:
        cols, rows = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise OpticapError(f"--size: expected COLSxROWS such as 9x6, got {size!r}") from None
    try:
        if board == "chessboard":
            return ChessboardSpec(inner_corners=(cols, rows), square_m=square_mm * 1e-3)
        if board == "charuco":
            marker = marker_mm if marker_mm is not None else 0.75 * square_mm
            return CharucoSpec(
                squares=(cols, rows),
                square_m=square_mm * 1e-3,
                marker_m=marker * 1e-3,
                dictionary=dictionary,
                inverted=inverted,
            )
    except (ValueError, TypeError) as exc:
        raise OpticapError(f"board: {exc}") from None
    raise OpticapError(f"--board: expected chessboard or charuco, got {board!r}")


def _camera_sources(sources: list[str], pattern: str) -> dict[str, Any]:
    """``NAME=PATH`` pairs, or one folder holding a sub-folder per camera."""
    from opticap.fileio import natural_key

    out: dict[str, Any] = {}
    for item in sources:
        if "=" in item:
            name, _, where = item.partition("=")
            path = Path(where)
            if not path.exists():
                raise OpticapError("not found", path)
            out[name] = (
                sorted(path.glob(pattern), key=lambda p: natural_key(p.name))
                if (path.is_dir() and pattern != "*")
                else path
            )
            continue
        folder = Path(item)
        if not folder.is_dir():
            raise OpticapError("expected NAME=PATH or a folder of camera folders", folder)
        subfolders = sorted(
            (p for p in folder.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name)
        )
        if not subfolders:
            raise OpticapError("has no camera sub-folders", folder)
        for sub in subfolders:
            out[sub.name] = (
                sorted(sub.glob(pattern), key=lambda p: natural_key(p.name))
                if pattern != "*"
                else sub
            )
    for name, files in out.items():
        if isinstance(files, list) and not files:
            raise OpticapError(f"camera {name!r}: no file matches {pattern!r}")
    return out


@calibrate_app.command("intrinsics")
def calibrate_intrinsics_command(
    sources: Annotated[
        list[str],
        typer.Argument(help="NAME=FOLDER_OR_VIDEO per camera, or a folder of camera folders."),
    ],
    out_path: Annotated[Path, typer.Option("--out", "-o", help="Rig file to write.")],
    board: BoardKind = "chessboard",
    size: Annotated[
        str, typer.Option(help="Inner corners (chessboard) or squares (ChArUco).")
    ] = "9x6",
    square_mm: Annotated[float, typer.Option(help="Square side, mm.")] = 40.0,
    marker_mm: Annotated[float | None, typer.Option(help="ChArUco marker side, mm.")] = None,
    dictionary: Annotated[str, typer.Option(help="ChArUco dictionary.")] = "DICT_4X4_50",
    inverted: Annotated[bool, typer.Option(help="ChArUco board printed inverted.")] = False,
    pattern: Annotated[str, typer.Option(help="Which files of each folder (glob).")] = "*",
    model: Annotated[str, typer.Option(help="opencv5, k1k2 or fisheye.")] = "opencv5",
    step: Annotated[int, typer.Option(help="Use every n-th image or video frame.")] = 1,
    as_json: JsonFlag = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Intrinsics of every camera from board images (Zhang's method), with a coverage PNG each."""
    from opticap.calibrate.detect import detect_folder
    from opticap.calibrate.intrinsics import calibrate_intrinsics, write_coverage_png
    from opticap.io.rigfile import save_rig
    from opticap.model.camera import Camera
    from opticap.model.rig import Rig, WorldFrame

    if model not in ("opencv5", "k1k2", "fisheye"):
        raise OpticapError(f"--model: expected opencv5, k1k2 or fisheye, got {model!r}")
    spec = _board_spec(board, size, square_mm, marker_mm, dictionary, inverted)
    cameras = _camera_sources(sources, pattern)
    results = {}
    with _progress(quiet or as_json) as progress:
        for name, where in cameras.items():
            task = progress.add_task(f"{name}: finding the board", total=None)

            def report(done: int, total: int, task: Any = task) -> None:
                progress.update(task, completed=done, total=total)

            found = detect_folder(where, spec, camera=name, step=step, progress=report)
            results[name] = calibrate_intrinsics(found, model=model, camera=name)  # type: ignore[arg-type]
    report_dir = out_path.with_name(out_path.stem + "-coverage")
    report_dir.mkdir(parents=True, exist_ok=True)
    rig_cameras = []
    for name, result in results.items():
        write_coverage_png(result, report_dir / f"{name}.png")
        cam = result.to_camera(name)
        rig_cameras.append(Camera(name, cam.size, cam.K, cam.dist, model=cam.model))
    rig = Rig(
        rig_cameras,
        WorldFrame(definition="unknown", origin="not posed: intrinsics only"),
        {
            "calibration": {
                "stage": "intrinsics",
                "posed": False,
                "cameras": {name: r.to_metadata() for name, r in results.items()},
            }
        },
    )
    save_rig(rig, out_path)
    record: dict[str, Any] = {
        "wrote": out_path,
        "coverage_images": report_dir,
        "cameras": {
            name: {
                "views": len(r.sources),
                "dropped": len(r.dropped),
                "rms_px": r.rms_px,
                "fx_px": r.K[0, 0],
                "fx_std_px": r.std.get("fx", float("nan")),
                "fy_px": r.K[1, 1],
                "cx_px": r.K[0, 2],
                "cy_px": r.K[1, 2],
                "dist": r.dist,
                "coverage": r.coverage.fraction,
                "corner_cells_covered": int(r.coverage.corners.sum()),
            }
            for name, r in results.items()
        },
    }
    if as_json:
        _print_json(record)
        return
    table = Table(title=f"intrinsics written to {out_path}")
    for col in ("camera", "views", "dropped", "RMS px", "fx ± std", "cx, cy", "k1", "coverage"):
        table.add_column(col)
    for name, r in record["cameras"].items():
        table.add_row(
            name,
            str(r["views"]),
            str(r["dropped"]),
            f"{r['rms_px']:.3f}",
            f"{r['fx_px']:.1f} ± {r['fx_std_px']:.2f}",
            f"{r['cx_px']:.1f}, {r['cy_px']:.1f}",
            f"{r['dist'][0]:+.4f}",
            f"{100 * r['coverage']:.0f} %, corners {r['corner_cells_covered']}/4",
        )
    out.print(table)
    out.print(f"corner coverage images: {report_dir}/")


def _load_blobs(path: Path, camera_names: tuple[str, ...] | None = None) -> Any:
    from opticap.model.blobs import Blobs

    if path.suffix.lower() == ".npz":
        return Blobs.load(path)
    return Blobs.from_csv(path, camera_names=camera_names)


def _posed_cameras(rig: Any, rms: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    """Each posed camera's centre (m) and reprojection RMS (px), for the calibrate reports."""
    return {
        cam.name: {
            "centre_world_m": cam.center_world,
            "reprojection_rms_px": rms.get(cam.name, float("nan")),
        }
        for cam in rig
    }


def _print_rig_summary(title: str, cameras: Mapping[str, Mapping[str, Any]]) -> None:
    table = Table(title=title)
    for col in ("camera", "centre (m)", "reprojection RMS px"):
        table.add_column(col)
    for name, cam in cameras.items():
        c = cam["centre_world_m"]
        table.add_row(
            name, f"{c[0]:+.4f}, {c[1]:+.4f}, {c[2]:+.4f}", f"{cam['reprojection_rms_px']:.3f}"
        )
    out.print(table)


@calibrate_app.command("extrinsics")
def calibrate_extrinsics_command(
    sources: Annotated[
        list[str],
        typer.Argument(
            help="NAME=FOLDER_OR_VIDEO per camera, or a folder of camera folders; images "
            "with the same name (or video frames with the same number) are the same instant."
        ),
    ],
    intrinsics: Annotated[Path, typer.Option(help="Rig file with every camera's intrinsics.")],
    out_path: Annotated[Path, typer.Option("--out", "-o", help="Rig file to write.")],
    board: BoardKind = "charuco",
    size: Annotated[
        str, typer.Option(help="Inner corners (chessboard) or squares (ChArUco).")
    ] = "4x5",
    square_mm: Annotated[float, typer.Option(help="Square side, mm.")] = 200.0,
    marker_mm: Annotated[float | None, typer.Option(help="ChArUco marker side, mm.")] = None,
    dictionary: Annotated[str, typer.Option(help="ChArUco dictionary.")] = "DICT_4X4_50",
    inverted: Annotated[bool, typer.Option(help="ChArUco board printed inverted.")] = False,
    pattern: Annotated[str, typer.Option(help="Which files of each folder (glob).")] = "*",
    upright: Annotated[
        bool,
        typer.Option(help="The world board stands upright (the seed's): z towards the cameras."),
    ] = False,
    world_view: Annotated[
        str | None,
        typer.Option(help="The image name (or frame number) whose board defines the world."),
    ] = None,
    step: Annotated[int, typer.Option(help="Use every n-th image or video frame.")] = 1,
    as_json: JsonFlag = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Camera poses and the world from boards seen by the cameras (the board method)."""
    from opticap.calibrate.detect import detect_folder
    from opticap.calibrate.extrinsics import BoardObservation, calibrate_extrinsics
    from opticap.io.rigfile import load_rig, save_rig

    rig = load_rig(intrinsics)
    spec = _board_spec(board, size, square_mm, marker_mm, dictionary, inverted)
    observations = []
    with _progress(quiet or as_json) as progress:
        for name, where in _camera_sources(sources, pattern).items():
            if name not in rig:
                raise OpticapError(f"camera {name!r} is not in the intrinsics", intrinsics)
            task = progress.add_task(f"{name}: finding the board", total=None)

            def report(done: int, total: int, task: Any = task) -> None:
                progress.update(task, completed=done, total=total)

            single = isinstance(where, Path) and where.suffix.lower() in _IMAGE_SUFFIXES
            found = detect_folder(
                [where] if single else where, spec, camera=name, step=step, progress=report
            )
            for detection in found.detections:
                source = detection.source
                if single:
                    view = "image"  # one image per camera: all taken at the same instant
                elif "#" in source:
                    view = source.rpartition("#")[2]
                else:
                    view = Path(source).stem
                observations.append(BoardObservation.from_detection(name, view, detection))
    result = calibrate_extrinsics(
        rig, observations, world="upright" if upright else "floor", world_view=world_view
    )
    save_rig(result.rig, out_path)
    record: dict[str, Any] = {
        "wrote": out_path,
        "cameras": _posed_cameras(result.rig, result.rms_px),
        "world_view": result.world_view,
        "world_origin": result.rig.world.origin,
        "weak_cameras": list(result.weak_cameras),
        "views_left_out": len(result.rejected),
    }
    if as_json:
        _print_json(record)
        return
    _print_rig_summary(f"extrinsics written to {out_path}", record["cameras"])
    out.print(f"world from view {result.world_view!r}: {record['world_origin']}")
    if result.weak_cameras:
        out.print(f"weakly connected cameras: {', '.join(result.weak_cameras)}")
    if result.rejected:
        out.print(f"{len(result.rejected)} board views left out (see the rig file's metadata)")


@calibrate_app.command("wand")
def calibrate_wand_command(
    intrinsics: Annotated[Path, typer.Option(help="Rig file with every camera's intrinsics.")],
    blobs: Annotated[
        Path, typer.Option(help="Blobs of the wand take (.npz, or CSV frame,camera,x,y).")
    ],
    out_path: Annotated[Path, typer.Option("--out", "-o", help="Rig file to write.")],
    offsets_mm: Annotated[
        str, typer.Option(help="Marker positions along the wand, mm, from one end.")
    ] = "0,180,500",
    refine_intrinsics: Annotated[
        bool, typer.Option(help="Also refine fx, fy, cx, cy in the bundle adjustment.")
    ] = False,
    as_json: JsonFlag = False,
) -> None:
    """Camera poses from a wand waved through the volume; scale from the wand length."""
    from dataclasses import replace

    from opticap.calibrate.wand import WandSettings, calibrate_wand
    from opticap.io.rigfile import load_rig, save_rig

    try:
        offsets = tuple(float(v) * 1e-3 for v in offsets_mm.split(","))
    except ValueError:
        raise OpticapError(
            f"--offsets-mm: expected numbers like 0,180,500, got {offsets_mm!r}"
        ) from None
    if len(offsets) != 3:
        raise OpticapError("--offsets-mm: a wand of three markers is needed (ends told apart)")
    rig = load_rig(intrinsics)
    table = _load_blobs(blobs, rig.names)
    settings = replace(
        WandSettings(),
        offsets_m=offsets,
        refine_intrinsics=("fx", "fy", "cx", "cy") if refine_intrinsics else (),
    )
    result = calibrate_wand(table, rig, settings, progress=lambda line: console.log(line))
    save_rig(result.rig, out_path)
    record: dict[str, Any] = {
        "wrote": out_path,
        "cameras": _posed_cameras(result.rig, result.reprojection_rms_px),
        "wand_length_error_mean_mm": result.wand_length_error_mean_mm,
        "wand_length_error_rms_mm": result.wand_length_error_rms_mm,
        "frames_used": len(result.frames_used),
        "weak_cameras": list(result.weak_cameras),
    }
    if as_json:
        _print_json(record)
        return
    _print_rig_summary(f"wand calibration written to {out_path}", record["cameras"])
    out.print(
        f"wand length error: mean {record['wand_length_error_mean_mm']:.3f} mm, "
        f"RMS {record['wand_length_error_rms_mm']:.3f} mm over {record['frames_used']} frames"
    )
    if result.weak_cameras:
        out.print(f"weakly connected cameras: {', '.join(result.weak_cameras)}")
    out.print("the world is the first camera's frame until `opticap calibrate floor` sets it")


@calibrate_app.command("floor")
def calibrate_floor_command(
    rig_path: Annotated[Path, typer.Option("--rig", help="Calibrated rig (e.g. from the wand).")],
    out_path: Annotated[Path, typer.Option("--out", "-o", help="Rig file to write.")],
    images: Annotated[
        list[str] | None,
        typer.Argument(help="Board images: NAME=IMAGE per camera, or a folder of <camera>.png."),
    ] = None,
    markers: Annotated[
        Path | None, typer.Option(help="Blobs of markers lying on the floor (an L-frame).")
    ] = None,
    layout: Annotated[
        str | None, typer.Option(help="Floor marker layout, m: 'x,y,z;x,y,z;...' (with --markers).")
    ] = None,
    board: BoardKind = "charuco",
    size: Annotated[
        str, typer.Option(help="Inner corners (chessboard) or squares (ChArUco).")
    ] = "4x5",
    square_mm: Annotated[float, typer.Option(help="Square side, mm.")] = 200.0,
    marker_mm: Annotated[float | None, typer.Option(help="ChArUco marker side, mm.")] = None,
    dictionary: Annotated[str, typer.Option(help="ChArUco dictionary.")] = "DICT_4X4_50",
    inverted: Annotated[bool, typer.Option(help="ChArUco board printed inverted.")] = False,
    as_json: JsonFlag = False,
) -> None:
    """Set the world (z up, floor z = 0) from a board on the floor or floor markers."""
    import cv2
    import numpy as np

    from opticap.calibrate.detect import detect_board
    from opticap.calibrate.floor import floor_from_board, floor_from_markers
    from opticap.io.rigfile import load_rig, save_rig

    rig = load_rig(rig_path)
    if markers is not None:
        if layout is None:
            raise OpticapError("--markers needs --layout 'x,y,z;x,y,z;...' (metres)")
        try:
            layout_m = np.array([[float(v) for v in p.split(",")] for p in layout.split(";")])
        except ValueError:
            raise OpticapError(f"--layout: expected 'x,y,z;x,y,z;...', got {layout!r}") from None
        result = floor_from_markers(rig, _load_blobs(markers, rig.names), layout_m)
    else:
        if not images:
            raise OpticapError("give board images (NAME=IMAGE or a folder) or --markers")
        spec = _board_spec(board, size, square_mm, marker_mm, dictionary, inverted)
        files: dict[str, Path] = {}
        for item in images:
            if "=" in item:
                name, _, where = item.partition("=")
                files[name] = Path(where)
            else:
                folder = Path(item)
                for cam in rig:
                    hits = sorted(folder.glob(f"{cam.name}.*"))
                    if hits:
                        files[cam.name] = hits[0]
        detections = {}
        for name, path in files.items():
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise OpticapError("cannot read the image", path)
            found = detect_board(np.asarray(image, dtype=np.uint8), spec, source=str(path))
            if found is None:
                console.print(f"{path}: no board found (camera {name!r} left out)")
                continue
            detections[name] = (found.ids, found.xy_px)
        if len(detections) < 2:
            raise OpticapError("the floor board was found in fewer than two cameras")
        result = floor_from_board(rig, detections, spec.object_points())
    save_rig(result.rig, out_path)
    record: dict[str, Any] = {
        "wrote": out_path,
        "cameras": _posed_cameras(result.rig, result.reprojection_rms_px),
        "fit_rms_mm": result.fit_rms_mm,
        "points": result.n_points,
        "scale_ratio": result.scale_ratio,
        "world_origin": result.rig.world.origin,
    }
    if as_json:
        _print_json(record)
        return
    _print_rig_summary(f"world set from the floor, written to {out_path}", record["cameras"])
    out.print(
        f"floor fit RMS {record['fit_rms_mm']:.2f} mm over {record['points']} points; "
        f"scale check {record['scale_ratio']:.5f}; origin: {record['world_origin']}"
    )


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
    videos: Annotated[
        Path, typer.Argument(help="Take folder: one video or image folder per camera.")
    ],
    out_path: Annotated[Path, typer.Option("--out", "-o", help="Blobs file to write (.npz).")],
    kind: Annotated[
        str, typer.Option(help="colour (orange markers) or ir (bright markers).")
    ] = "colour",
    settings: Annotated[Path | None, typer.Option(help="Detector settings (TOML).")] = None,
    rig: Annotated[Path | None, typer.Option(help="Rig file: also undistort the centres.")] = None,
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Detect the markers in every frame of a take into a Blobs table."""
    from opticap.detect.mask import mask_from_blobs, save_mask_png
    from opticap.detect.run import detect_take
    from opticap.io.frames import SyncedTake
    from opticap.io.rigfile import load_rig

    take = SyncedTake.from_folder(videos)
    per_camera = _per_camera(_detector_settings(kind, settings), take.camera_names)
    the_rig = load_rig(rig) if rig is not None else None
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
    with _progress(quiet or as_json) as progress:
        if auto_mask:
            task = progress.add_task("finding static blobs", total=None)

            def first(stage: str, done: int, total: int) -> None:
                progress.update(task, completed=done, total=total)

            sample = detect_take(
                take, per_camera, workers=workers, progress=first, on_bad_frame=policy
            )
            mask_folder = masks or out_path.with_name(out_path.stem + "-masks")
            mask_folder.mkdir(parents=True, exist_ok=True)
            mask_files = {}
            for name, source in zip(take.camera_names, take.sources.values(), strict=True):
                mask = mask_from_blobs(sample, name, source.size)
                save_mask_png(mask, mask_folder / f"{name}.png")
                mask_files[name] = mask_folder / f"{name}.png"
        task = progress.add_task("detecting", total=None)

        def report(stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        blobs = detect_take(
            take,
            per_camera,
            masks=mask_files,
            rig=the_rig,
            workers=workers,
            progress=report,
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
        _print_json(record)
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
    videos: Annotated[
        Path, typer.Argument(help="Take folder: one video or image folder per camera.")
    ],
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Folder for one PNG per camera.")],
    frame: Annotated[int, typer.Option(help="Which frame.")] = 0,
    kind: Annotated[str, typer.Option(help="colour or ir.")] = "colour",
    settings: Annotated[Path | None, typer.Option(help="Detector settings (TOML).")] = None,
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
        _print_json({"frame": frame, "cameras": cameras})
        return
    for name, found in cameras.items():
        out.print(f"{name}: {found['blobs']} blobs in frame {frame} -> {found['image']}")


@detect_app.command("suggest")
def detect_suggest(
    video: Annotated[Path, typer.Argument(help="One camera's video, image folder or image.")],
    markers: Annotated[int, typer.Option(help="How many markers are visible in that frame.")],
    frame: Annotated[int, typer.Option(help="Which frame.")] = 0,
    kind: Annotated[str, typer.Option(help="colour or ir.")] = "colour",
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
        _print_json(
            {"video": video, "frame": frame, "markers": markers, "settings": found.to_dict()}
        )
        return
    out.print(f"# settings that find exactly {markers} markers in frame {frame} of {video}")
    out.print(tomli_w.dumps(found.to_dict()), highlight=False, markup=False)


def _blobs_for_rig(blobs_path: Path, rig_path: Path) -> tuple[Any, Any]:
    """The take's blobs, undistorted with the rig; cameras checked against it."""
    from opticap.io.rigfile import load_rig

    the_rig = load_rig(rig_path)
    blobs = _load_blobs(blobs_path, the_rig.names)
    missing = [n for n in blobs.camera_names if n not in the_rig]
    if missing:
        raise OpticapError(
            f"cameras {', '.join(missing)} are not in the rig {rig_path} "
            f"({', '.join(the_rig.names)})",
            blobs_path,
        )
    if len(the_rig) < 2:
        raise OpticapError("correspondence needs two or more cameras", rig_path)
    return blobs.with_undistortion(the_rig), the_rig


@app.command("match")
def match_command(
    blobs_path: Annotated[Path, typer.Argument(help="Blobs of a take (.npz, or CSV).")],
    rig: Annotated[Path, typer.Option(help="Rig file (calibration.toml).")],
    output: Annotated[Path, typer.Option("--out", help="Points file to write (.npz).")],
    csv: Annotated[bool, typer.Option(help="Also write the points as CSV beside it.")] = False,
    as_json: JsonFlag = False,
) -> None:
    """Find the 3D points of every frame from geometry alone (no tracking)."""
    import numpy as np

    from opticap.correspondence.match import match_take

    blobs, the_rig = _blobs_for_rig(blobs_path, rig)
    points = match_take(blobs, the_rig)
    points.save(output)
    if csv:
        points.to_csv(output.with_suffix(".csv"))
    record: dict[str, Any] = {
        "wrote": output,
        "csv": output.with_suffix(".csv") if csv else None,
        "points": len(points),
        "frames": len(blobs.frames),
        "median_residual_px": np.nanmedian(points.residual_px) if len(points) else float("nan"),
    }
    if as_json:
        _print_json(record)
        return
    out.print(
        f"wrote {output}: {record['points']} points in {record['frames']} frames, "
        f"median residual {record['median_residual_px']:.3f} px"
    )


@app.command("track")
def track_command(
    blobs_path: Annotated[Path, typer.Argument(help="Blobs of a take (.npz, or CSV).")],
    rig: Annotated[Path, typer.Option(help="Rig file (calibration.toml).")],
    rate: Annotated[float, typer.Option(help="Frame rate of the take, Hz.")],
    output: Annotated[Path, typer.Option("--out", help="Trajectories file to write (.npz).")],
    fill_gaps_s: Annotated[
        float, typer.Option(help="Fill gaps up to this long by cubic spline, s (0: none).")
    ] = 0.0,
    csv: Annotated[
        bool, typer.Option(help="Also write the trajectories as CSV beside it.")
    ] = False,
    as_json: JsonFlag = False,
) -> None:
    """Track every marker of a take: blobs in, unlabelled trajectories out."""
    import numpy as np

    from opticap.tracking.gapfill import GapFillSettings, fill_gaps
    from opticap.tracking.track import track_take

    if not (np.isfinite(rate) and rate > 0):
        raise OpticapError(f"--rate: expected a positive number of Hz, got {rate!r}")
    if not (np.isfinite(fill_gaps_s) and fill_gaps_s >= 0):
        raise OpticapError(f"--fill-gaps-s: expected >= 0 seconds, got {fill_gaps_s!r}")
    blobs, the_rig = _blobs_for_rig(blobs_path, rig)
    tracks = track_take(blobs, the_rig, rate)
    if fill_gaps_s > 0:
        tracks = fill_gaps(tracks, GapFillSettings(max_gap_s=fill_gaps_s))
    tracks.save(output)
    if csv:
        tracks.to_csv(output.with_suffix(".csv"))
    record: dict[str, Any] = {
        "wrote": output,
        "csv": output.with_suffix(".csv") if csv else None,
        "tracks": tracks.n_markers,
        "frames": tracks.n_frames,
        "samples": tracks.count_by_status(),
        "undecidable_reidentifications": len(tracks.metadata.get("ambiguities", [])),
    }
    if as_json:
        _print_json(record)
        return
    out.print(
        f"wrote {output}: {record['tracks']} tracks over {record['frames']} frames; "
        + ", ".join(
            f"{k.lower()} {v}" for k, v in record["samples"].items() if v and k != "MISSING"
        )
        + f"; {record['undecidable_reidentifications']} undecidable re-identifications"
    )


@app.command("label")
def label_command(
    tracks_path: Annotated[Path, typer.Argument(help="Tracked trajectories (.npz from track).")],
    markerset: Annotated[
        str, typer.Option(help="Marker set: a shipped name (cmu41, davis, ...) or a TOML file.")
    ],
    output: Annotated[Path, typer.Option("--out", help="Labelled trajectories to write (.npz).")],
    up: Annotated[
        str, typer.Option(help="World up axis (x, -x, y, -y, z, -z) or 'auto' to find it.")
    ] = "z",
    model: Annotated[
        Path | None,
        typer.Option(help="Subject model to use (TOML written by --save-model), else learned."),
    ] = None,
    save_model: Annotated[
        Path | None, typer.Option(help="Write the subject model learned from this take here.")
    ] = None,
    rigid_fill: Annotated[
        bool, typer.Option(help="Fill gaps from the markers of the same rigid segment.")
    ] = False,
    csv: Annotated[
        bool, typer.Option(help="Also write the trajectories as CSV beside it.")
    ] = False,
    as_json: JsonFlag = False,
) -> None:
    """Name the tracks of a take from a marker set (automatic, no labelled data needed)."""
    from opticap.labelling.label import LabelSettings, SubjectModel, label
    from opticap.model.markerset import markerset as load_set
    from opticap.model.trajectories import Trajectories

    if up not in UP_DIRECTIONS and up != "auto":
        raise OpticapError(f"--up: expected one of {', '.join(UP_DIRECTIONS)} or auto, got {up!r}")
    the_set = load_set(markerset)
    tracks = Trajectories.load(tracks_path)
    subject = SubjectModel.load(model, the_set) if model is not None else None
    settings = LabelSettings(up=None if up == "auto" else UP_DIRECTIONS[up])
    labelled, learned = label(tracks, the_set, settings, model=subject)
    if rigid_fill:
        from opticap.labelling.rigid import fill_rigid

        segments = {s.name: s.markers for s in the_set.segments if len(s.markers) >= 4}
        labelled = fill_rigid(labelled, segments)
    labelled.save(output)
    if csv:
        labelled.to_csv(output.with_suffix(".csv"))
    if save_model is not None:
        learned.save(save_model)
    labelling = labelled.metadata["labelling"]
    record: dict[str, Any] = {
        "wrote": output,
        "csv": output.with_suffix(".csv") if csv else None,
        "model": save_model,
        "markerset": the_set.name,
        "markers": len(the_set.markers),
        "named": sum(1 for c in labelling["confidence"].values() if c is not None),
        "unlabelled_tracks": len(labelling["unlabelled"]),
        "splits": len(labelling["splits"]),
    }
    if as_json:
        _print_json(record)
        return
    out.print(
        f"wrote {output}: {record['named']} of {record['markers']} markers of "
        f"{the_set.name!r} named; {record['unlabelled_tracks']} tracks left unlabelled; "
        f"{record['splits']} splits"
    )


@app.command("poses")
def poses_command(
    labelled_path: Annotated[Path, typer.Argument(help="Labelled trajectories (.npz from label).")],
    markerset: Annotated[
        str, typer.Option(help="Marker set: a shipped name or a TOML file (a prop's, too).")
    ],
    output: Annotated[Path, typer.Option("--out", help="Folder for one CSV per rigid body.")],
    segment: Annotated[
        list[str] | None,
        typer.Option(help="Segments to pose (repeatable); default every rigid one of 3+ markers."),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """6-DoF poses of rigid segments (or a prop) per frame: position, quaternion, residual."""
    import numpy as np

    from opticap.labelling.rigid import RigidBody, RigidBodyError, rigid_poses
    from opticap.model.markerset import markerset as load_set
    from opticap.model.trajectories import Trajectories

    the_set = load_set(markerset)
    labelled = Trajectories.load(labelled_path)
    by_name = {s.name: s for s in the_set.segments}
    unknown = [n for n in segment or [] if n not in by_name]
    if unknown:
        raise OpticapError(
            f"--segment: {', '.join(unknown)} not in marker set {the_set.name!r} "
            f"({', '.join(by_name)})"
        )
    chosen = (
        [by_name[n] for n in segment]
        if segment
        else [s for s in the_set.segments if s.rigid and len(s.markers) >= 3]
    )
    if not chosen:
        raise OpticapError(f"marker set {the_set.name!r} has no rigid segment of 3+ markers")
    output.mkdir(parents=True, exist_ok=True)
    segments: dict[str, dict[str, Any]] = {}
    for seg in chosen:
        try:
            if seg.positions_m is not None:
                body = RigidBody(seg.name, seg.markers, np.asarray(seg.positions_m))
            else:
                body = RigidBody.from_trajectories(labelled, seg.markers, name=seg.name)
        except RigidBodyError as exc:
            segments[seg.name] = {"skipped": str(exc)}
            continue
        poses = rigid_poses(labelled, body)
        valid = poses.valid
        segments[seg.name] = {
            "wrote": poses.to_csv(output / f"{seg.name}.csv"),
            "posed_frames": int(valid.sum()),
            "frames": len(valid),
            "median_residual_mm": (
                np.nanmedian(poses.rms_residual_m[valid]) * 1000 if valid.any() else float("nan")
            ),
        }
    if as_json:
        _print_json({"folder": output, "segments": segments})
        return
    for name, done in segments.items():
        if "skipped" in done:
            out.print(f"{name}: skipped ({done['skipped']})")
            continue
        out.print(
            f"wrote {done['wrote']}: posed in {done['posed_frames']} of {done['frames']} frames, "
            f"median residual {done['median_residual_mm']:.2f} mm"
        )


# ---------------------------------------------------------------------------- outputs (#8)


_TrajectoriesArgument = Annotated[
    Path, typer.Argument(help="Trajectories: .npz from track or label, or a C3D or TRC file.")
]


def _optional_rig(rig: Path | None) -> Any:
    from opticap.io.rigfile import load_rig

    return load_rig(rig) if rig is not None else None


def _optional_blobs(blobs_path: Path | None, the_rig: Any, what: str) -> Any:
    if blobs_path is None:
        return None
    if the_rig is None:
        raise OpticapError(f"--blobs needs --rig (to project the markers for {what})")
    blobs = _load_blobs(blobs_path, the_rig.names)
    missing = [n for n in blobs.camera_names if n not in the_rig]
    if missing:
        raise OpticapError(
            f"cameras {', '.join(missing)} are not in the rig ({', '.join(the_rig.names)})",
            blobs_path,
        )
    return blobs


@app.command("export")
def export_command(
    traj_path: _TrajectoriesArgument,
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
    the_rig = _optional_rig(rig)
    the_blobs = _optional_blobs(blobs, the_rig, "camera masks")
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
        _print_json(record)
        return
    for fmt, path in done.files.items():
        out.print(f"wrote {path} ({fmt})")
    out.print(f"wrote {done.record} (what was written, units, axes, rig, settings)")


@app.command("view")
def view_command(
    traj_path: _TrajectoriesArgument,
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
        output, traj, rig=_optional_rig(rig), markerset=the_set,
        title=title or traj_path.stem, max_frames=max_frames,
    )  # fmt: skip
    if as_json:
        _print_json({"wrote": path, "markers": traj.n_markers, "frames": traj.n_frames})
        return
    out.print(f"wrote {path}: open it in a browser")


@app.command("report")
def report_command(
    traj_path: _TrajectoriesArgument,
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
    the_rig = _optional_rig(rig)
    the_blobs = _optional_blobs(blobs, the_rig, "the residuals")
    if the_blobs is not None:
        the_blobs = the_blobs.with_undistortion(the_rig)
    from opticap.outputs.quality import assess

    quality = assess(traj, the_rig, the_blobs)
    paths = write_report(
        output, traj, rig=the_rig, blobs=the_blobs, quality=quality,
        title=title or traj_path.stem,
    )  # fmt: skip
    if as_json:
        _print_json(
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
    videos: Annotated[
        Path, typer.Argument(help="Take folder: one video or image folder per camera.")
    ],
    rig: Annotated[Path, typer.Option(help="Rig file (calibration.toml).")],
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Write one video per camera with its blobs and the reprojected markers drawn on it."""
    from opticap.io.frames import SyncedTake
    from opticap.outputs.export import load_trajectories
    from opticap.outputs.overlay import write_overlays

    the_rig = _optional_rig(rig)
    the_blobs = _optional_blobs(blobs, the_rig, "the overlay")
    traj = load_trajectories(traj_path) if traj_path is not None else None
    take = SyncedTake.from_folder(videos)
    with _progress(quiet or as_json) as progress:
        task = progress.add_task("drawing overlays", total=None)

        def report(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        paths = write_overlays(
            output, take, the_rig, blobs=the_blobs, traj=traj, cameras=camera, scale=scale,
            progress=report,
        )  # fmt: skip
    if as_json:
        _print_json({"files": paths})
        return
    for name, path in paths.items():
        out.print(f"wrote {path} ({name})")


@app.command("reconstruct")
def reconstruct_command(
    takes: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Takes: folders of videos (one per camera) or 2D-centroid files (.csv[.gz])."
        ),
    ] = None,
    rig: Annotated[Path | None, typer.Option(help="Rig file (calibration.toml).")] = None,
    output: Annotated[
        Path | None, typer.Option("--out", help="Folder; each take gets <out>/<take name>/.")
    ] = None,
    settings: Annotated[
        Path | None, typer.Option(help="Settings (TOML); see --write-settings.")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a setting: section.key=value (repeatable)."),
    ] = None,
    markerset: Annotated[
        str | None, typer.Option(help="Marker set to label with (same as --set label.markerset=).")
    ] = None,
    rate: Annotated[
        float | None, typer.Option(help="Frame rate, Hz (needed for 2D-centroid files).")
    ] = None,
    no_cache: Annotated[
        bool, typer.Option("--no-cache", help="Recompute every stage (ignore cache/).")
    ] = False,
    write_settings: Annotated[
        Path | None, typer.Option(help="Write every setting with its default here, and stop.")
    ] = None,
    as_json: JsonFlag = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress, no summary.")] = False,
) -> None:
    """The whole job: rig + takes -> labelled C3D/TRC/CSV, viewer, report, overlays."""
    import time
    import tomllib

    from opticap.fileio import write_text
    from opticap.io.rigfile import load_rig, rig_to_toml
    from opticap.reconstruct import check_take, default_settings_toml, load_settings
    from opticap.reconstruct import reconstruct as run

    if write_settings is not None:
        write_text(write_settings, default_settings_toml())
        out.print(f"wrote {write_settings}: every setting with its default")
        return
    if not takes:
        raise OpticapError("no take given (a folder of videos or a 2D-centroid file)")
    if rig is None or output is None:
        raise OpticapError("--rig and --out are required")
    overrides: dict[str, Any] = {}
    for item in set_ or []:
        key, sep, text = item.partition("=")
        if not sep:
            raise OpticapError(f"--set {item!r}: expected section.key=value")
        try:
            overrides[key.strip()] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            overrides[key.strip()] = text
    if markerset is not None:
        overrides["label.markerset"] = markerset
    if rate is not None:
        overrides["take.rate_hz"] = float(rate)
    the_settings = load_settings(settings, overrides)
    the_rig = load_rig(rig)
    checked = []
    with _progress(quiet or as_json) as bar:  # every take before any work
        for t in takes:
            task = bar.add_task(f"{Path(t).name}: check (bytes)", total=None)

            def scanned(done: int, total: int, task: Any = task) -> None:
                bar.update(task, completed=done, total=total)

            checked.append(check_take(t, the_rig, the_settings, scanned))
    names = [c.name for c in checked]
    if len(set(names)) != len(names):
        raise OpticapError(f"two takes have the same name ({names}): rename one")
    rig_text = rig_to_toml(the_rig)
    summaries = []
    with _progress(quiet or as_json) as progress:
        for take in checked:
            tasks: dict[str, Any] = {}

            def report(
                stage: str, done: int, total: int, name: str = take.name, tasks: Any = tasks
            ) -> None:
                if stage not in tasks:
                    tasks[stage] = progress.add_task(f"{name}: {stage}", total=None)
                progress.update(tasks[stage], completed=done, total=total or None)

            t0 = time.perf_counter()
            result = run(
                take, the_rig, output / take.name, the_settings, rig_text=rig_text,
                use_cache=not no_cache, progress=report,
            )  # fmt: skip
            summary = result.summary()
            summary["seconds"] = time.perf_counter() - t0
            summaries.append(summary)
            if not quiet and not as_json:
                label = result.stages.get("label")
                named = f", {label['named']}/{label['markers']} named" if label else ""
                out.print(
                    f"{take.name}: {summary['frames']} frames, {summary['columns']} trajectories"
                    f"{named}; {len(summary['warnings'])} warnings; {summary['seconds']:.1f} s; "
                    f"open {result.files.get('viewer') or result.files['record']}"
                )
                for warning in summary["warnings"][:5]:
                    out.print(f"  warning: {warning}")
    if as_json:
        _print_json({"takes": summaries})


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``opticap`` console script."""
    try:
        app(args=argv, standalone_mode=False)
    except OpticapError as exc:
        console.print(f"[bold red]opticap: error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except KeyboardInterrupt:
        console.print("opticap: interrupted")
        sys.exit(130)
    except (typer.Exit, SystemExit) as exc:
        code = exc.exit_code if isinstance(exc, typer.Exit) else exc.code
        sys.exit(code)
    except Exception as exc:
        # Usage errors of click (vendored by recent typer as typer._click): shown, exit 2.
        if type(exc).__name__ in _USAGE_ERRORS and hasattr(exc, "show"):
            exc.show()
            sys.exit(getattr(exc, "exit_code", 2))
        raise


_USAGE_ERRORS = {"UsageError", "BadParameter", "MissingParameter", "NoSuchOption",
                 "BadOptionUsage", "BadArgumentUsage", "ClickException", "FileError"}  # fmt: skip


if __name__ == "__main__":
    main()
