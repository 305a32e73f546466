"""``opticap reconstruct``: the whole job on one or more takes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from opticap.cli._app import JsonFlag, app, out, print_json, progress_bar, progress_task
from opticap.errors import OpticapError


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
    with progress_bar(quiet or as_json) as bar:  # every take before any work
        for t in takes:
            scanned = progress_task(bar, f"{Path(t).name}: check (bytes)")
            checked.append(check_take(t, the_rig, the_settings, scanned))
    names = [c.name for c in checked]
    if len(set(names)) != len(names):
        raise OpticapError(f"two takes have the same name ({names}): rename one")
    rig_text = rig_to_toml(the_rig)
    summaries = []
    with progress_bar(quiet or as_json) as progress:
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
        print_json({"takes": summaries})
