"""The command line's shared parts: the Typer apps, the consoles, logging, progress
bars, ``--json`` printing, and loading the tables commands take.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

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
from rich.text import Text

from opticap._version import __version__
from opticap.errors import OpticapError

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


def progress_bar(quiet: bool) -> Progress:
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


#: ``--quiet``/``-q`` of the commands that draw progress bars.
QuietFlag = Annotated[bool, typer.Option("--quiet", "-q")]


#: A take folder, the argument of the commands that read a take's videos.
TakeFolderArgument = Annotated[
    Path, typer.Argument(help="Take folder: one video or image folder per camera.")
]


#: ``--rig`` of the commands that need a calibrated rig.
RigOption = Annotated[Path, typer.Option(help="Rig file (calibration.toml).")]


#: ``--rig`` of the commands that undistort blob centres when given one.
UndistortRigOption = Annotated[
    Path | None, typer.Option(help="Rig file: also undistort the centres.")
]


def progress_task(progress: Progress, description: str) -> Callable[[str, int, int], None]:
    """A new task on ``progress`` and the library progress callback that advances it.

    The callback takes ``(stage, done, total)``, the library's progress arguments;
    the stage is not shown (the task's description says what runs).
    """
    task = progress.add_task(description, total=None)

    def report(stage: str, done: int, total: int) -> None:
        progress.update(task, completed=done, total=total)

    return report


def print_json(record: dict[str, Any]) -> None:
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


def load_blobs(path: Path, camera_names: tuple[str, ...] | None = None) -> Any:
    from opticap.model.blobs import Blobs

    if path.suffix.lower() == ".npz":
        return Blobs.load(path)
    return Blobs.from_csv(path, camera_names=camera_names)


def blobs_for_rig(blobs_path: Path, rig_path: Path) -> tuple[Any, Any]:
    """The take's blobs, undistorted with the rig; cameras checked against it."""
    from opticap.io.rigfile import load_rig

    the_rig = load_rig(rig_path)
    blobs = load_blobs(blobs_path, the_rig.names)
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


TrajectoriesArgument = Annotated[
    Path, typer.Argument(help="Trajectories: .npz from track or label, or a C3D or TRC file.")
]


def optional_rig(rig: Path | None) -> Any:
    from opticap.io.rigfile import load_rig

    return load_rig(rig) if rig is not None else None


def optional_blobs(blobs_path: Path | None, the_rig: Any, what: str) -> Any:
    if blobs_path is None:
        return None
    if the_rig is None:
        raise OpticapError(f"--blobs needs --rig (to project the markers for {what})")
    blobs = load_blobs(blobs_path, the_rig.names)
    missing = [n for n in blobs.camera_names if n not in the_rig]
    if missing:
        raise OpticapError(
            f"cameras {', '.join(missing)} are not in the rig ({', '.join(the_rig.names)})",
            blobs_path,
        )
    return blobs
