"""``opticap calibrate``: intrinsics, extrinsics, wand and floor."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from opticap.cli._app import (
    JsonFlag,
    QuietFlag,
    calibrate_app,
    console,
    load_blobs,
    out,
    print_json,
    progress_bar,
    progress_task,
)
from opticap.errors import OpticapError

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


#: The options of :class:`_BoardOptions`, in the order of ``--help``.
_BOARD_OPTIONS: dict[str, Any] = {
    "board": Annotated[str, typer.Option("--board", help="chessboard or charuco.")],
    "size": Annotated[str, typer.Option(help="Inner corners (chessboard) or squares (ChArUco).")],
    "square_mm": Annotated[float, typer.Option(help="Square side, mm.")],
    "marker_mm": Annotated[float | None, typer.Option(help="ChArUco marker side, mm.")],
    "dictionary": Annotated[str, typer.Option(help="ChArUco dictionary.")],
    "inverted": Annotated[bool, typer.Option(help="ChArUco board printed inverted.")],
}

RigOut = Annotated[Path, typer.Option("--out", "-o", help="Rig file to write.")]
IntrinsicsRig = Annotated[Path, typer.Option(help="Rig file with every camera's intrinsics.")]
FilePattern = Annotated[str, typer.Option(help="Which files of each folder (glob).")]
FrameStep = Annotated[int, typer.Option(help="Use every n-th image or video frame.")]


@dataclass(frozen=True)
class _BoardOptions:
    """A command's board options (``--board``, ``--size``, ``--square-mm``, ...).

    A command's default value of this type gives the options' defaults.
    """

    board: str
    size: str
    square_mm: float
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"
    inverted: bool = False

    def spec(self) -> Any:
        """The board description the options give (sizes like ``9x6``)."""
        from opticap.calibrate.boards import CharucoSpec, ChessboardSpec

        size, square_mm = self.size, self.square_mm
        try:
            cols, rows = (int(v) for v in size.lower().split("x"))
        except ValueError:
            raise OpticapError(f"--size: expected COLSxROWS such as 9x6, got {size!r}") from None
        try:
            if self.board == "chessboard":
                return ChessboardSpec(inner_corners=(cols, rows), square_m=square_mm * 1e-3)
            if self.board == "charuco":
                marker = self.marker_mm if self.marker_mm is not None else 0.75 * square_mm
                return CharucoSpec(
                    squares=(cols, rows),
                    square_m=square_mm * 1e-3,
                    marker_m=marker * 1e-3,
                    dictionary=self.dictionary,
                    inverted=self.inverted,
                )
        except (ValueError, TypeError) as exc:
            raise OpticapError(f"board: {exc}") from None
        raise OpticapError(f"--board: expected chessboard or charuco, got {self.board!r}")


#: The default boards: the small one of the intrinsics, the large one seen by every camera.
_INTRINSICS_BOARD = _BoardOptions("chessboard", "9x6", 40.0)
_WORLD_BOARD = _BoardOptions("charuco", "4x5", 200.0)


def _with_board_options(command: Callable[..., None]) -> Callable[..., None]:
    """Show a command's ``board_options: _BoardOptions`` parameter as the board options.

    The command line gets ``--board``, ``--size``, ``--square-mm``, ``--marker-mm``,
    ``--dictionary`` and ``--inverted`` in the parameter's place, with the
    parameter's default as their defaults; the command is called with their
    values gathered in one :class:`_BoardOptions`.
    """
    signature = inspect.signature(command, eval_str=True)
    parameters: list[inspect.Parameter] = []
    for parameter in signature.parameters.values():
        if parameter.name != "board_options":
            parameters.append(parameter)
            continue
        parameters.extend(
            inspect.Parameter(
                name,
                inspect.Parameter.POSITIONAL_OR_KEYWORD,
                default=getattr(parameter.default, name),
                annotation=option,
            )
            for name, option in _BOARD_OPTIONS.items()
        )

    @functools.wraps(command)
    def run(**values: Any) -> None:
        chosen = _BoardOptions(**{name: values.pop(name) for name in _BOARD_OPTIONS})
        command(board_options=chosen, **values)

    run.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
    run.__annotations__ = {p.name: p.annotation for p in parameters}
    return run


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
@_with_board_options
def calibrate_intrinsics_command(
    sources: Annotated[
        list[str],
        typer.Argument(help="NAME=FOLDER_OR_VIDEO per camera, or a folder of camera folders."),
    ],
    out_path: RigOut,
    board_options: _BoardOptions = _INTRINSICS_BOARD,
    pattern: FilePattern = "*",
    model: Annotated[str, typer.Option(help="opencv5, k1k2 or fisheye.")] = "opencv5",
    step: FrameStep = 1,
    as_json: JsonFlag = False,
    quiet: QuietFlag = False,
) -> None:
    """Intrinsics of every camera from board images (Zhang's method), with a coverage PNG each."""
    from opticap.calibrate.detect import detect_folder
    from opticap.calibrate.intrinsics import calibrate_intrinsics, write_coverage_png
    from opticap.io.rigfile import save_rig
    from opticap.model.camera import Camera
    from opticap.model.rig import Rig, WorldFrame

    if model not in ("opencv5", "k1k2", "fisheye"):
        raise OpticapError(f"--model: expected opencv5, k1k2 or fisheye, got {model!r}")
    spec = board_options.spec()
    cameras = _camera_sources(sources, pattern)
    results = {}
    with progress_bar(quiet or as_json) as progress:
        for name, where in cameras.items():
            report = progress_task(progress, f"{name}: finding the board")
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
        print_json(record)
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
@_with_board_options
def calibrate_extrinsics_command(
    sources: Annotated[
        list[str],
        typer.Argument(
            help="NAME=FOLDER_OR_VIDEO per camera, or a folder of camera folders; images "
            "with the same name (or video frames with the same number) are the same instant."
        ),
    ],
    intrinsics: IntrinsicsRig,
    out_path: RigOut,
    board_options: _BoardOptions = _WORLD_BOARD,
    pattern: FilePattern = "*",
    upright: Annotated[
        bool,
        typer.Option(help="The world board stands upright (the seed's): z towards the cameras."),
    ] = False,
    world_view: Annotated[
        str | None,
        typer.Option(help="The image name (or frame number) whose board defines the world."),
    ] = None,
    step: FrameStep = 1,
    as_json: JsonFlag = False,
    quiet: QuietFlag = False,
) -> None:
    """Camera poses and the world from boards seen by the cameras (the board method)."""
    from opticap.calibrate.detect import detect_folder
    from opticap.calibrate.extrinsics import BoardObservation, calibrate_extrinsics
    from opticap.io.rigfile import load_rig, save_rig

    rig = load_rig(intrinsics)
    spec = board_options.spec()
    observations = []
    with progress_bar(quiet or as_json) as progress:
        for name, where in _camera_sources(sources, pattern).items():
            if name not in rig:
                raise OpticapError(f"camera {name!r} is not in the intrinsics", intrinsics)
            report = progress_task(progress, f"{name}: finding the board")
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
        print_json(record)
        return
    _print_rig_summary(f"extrinsics written to {out_path}", record["cameras"])
    out.print(f"world from view {result.world_view!r}: {record['world_origin']}")
    if result.weak_cameras:
        out.print(f"weakly connected cameras: {', '.join(result.weak_cameras)}")
    if result.rejected:
        out.print(f"{len(result.rejected)} board views left out (see the rig file's metadata)")


@calibrate_app.command("wand")
def calibrate_wand_command(
    intrinsics: IntrinsicsRig,
    blobs: Annotated[
        Path, typer.Option(help="Blobs of the wand take (.npz, or CSV frame,camera,x,y).")
    ],
    out_path: RigOut,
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
    table = load_blobs(blobs, rig.names)
    settings = replace(
        WandSettings(),
        offsets_m=offsets,
        refine_intrinsics=("fx", "fy", "cx", "cy") if refine_intrinsics else (),
    )
    result = calibrate_wand(
        table, rig, settings, progress=lambda line, done, total: console.log(line)
    )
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
        print_json(record)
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
@_with_board_options
def calibrate_floor_command(
    rig_path: Annotated[Path, typer.Option("--rig", help="Calibrated rig (e.g. from the wand).")],
    out_path: RigOut,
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
    board_options: _BoardOptions = _WORLD_BOARD,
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
        result = floor_from_markers(rig, load_blobs(markers, rig.names), layout_m)
    else:
        if not images:
            raise OpticapError("give board images (NAME=IMAGE or a folder) or --markers")
        spec = board_options.spec()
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
        print_json(record)
        return
    _print_rig_summary(f"world set from the floor, written to {out_path}", record["cameras"])
    out.print(
        f"floor fit RMS {record['fit_rms_mm']:.2f} mm over {record['points']} points; "
        f"scale check {record['scale_ratio']:.5f}; origin: {record['world_origin']}"
    )
