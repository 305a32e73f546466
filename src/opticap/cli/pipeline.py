"""Commands of the pipeline's stages: ``match``, ``track``, ``label``, ``poses``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from opticap.cli._app import JsonFlag, RigOption, app, blobs_for_rig, out, print_json
from opticap.errors import OpticapError
from opticap.io.axes import UP_DIRECTIONS

BlobsArgument = Annotated[Path, typer.Argument(help="Blobs of a take (.npz, or CSV).")]
TrajectoriesCsvFlag = Annotated[
    bool, typer.Option(help="Also write the trajectories as CSV beside it.")
]


@app.command("match")
def match_command(
    blobs_path: BlobsArgument,
    rig: RigOption,
    output: Annotated[Path, typer.Option("--out", help="Points file to write (.npz).")],
    csv: Annotated[bool, typer.Option(help="Also write the points as CSV beside it.")] = False,
    as_json: JsonFlag = False,
) -> None:
    """Find the 3D points of every frame from geometry alone (no tracking)."""
    import numpy as np

    from opticap.correspondence.match import match_take

    blobs, the_rig = blobs_for_rig(blobs_path, rig)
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
        print_json(record)
        return
    out.print(
        f"wrote {output}: {record['points']} points in {record['frames']} frames, "
        f"median residual {record['median_residual_px']:.3f} px"
    )


@app.command("track")
def track_command(
    blobs_path: BlobsArgument,
    rig: RigOption,
    rate: Annotated[float, typer.Option(help="Frame rate of the take, Hz.")],
    output: Annotated[Path, typer.Option("--out", help="Trajectories file to write (.npz).")],
    fill_gaps_s: Annotated[
        float, typer.Option(help="Fill gaps up to this long by cubic spline, s (0: none).")
    ] = 0.0,
    csv: TrajectoriesCsvFlag = False,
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
    blobs, the_rig = blobs_for_rig(blobs_path, rig)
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
        print_json(record)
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
    csv: TrajectoriesCsvFlag = False,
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
        print_json(record)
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
        print_json({"folder": output, "segments": segments})
        return
    for name, done in segments.items():
        if "skipped" in done:
            out.print(f"{name}: skipped ({done['skipped']})")
            continue
        out.print(
            f"wrote {done['wrote']}: posed in {done['posed_frames']} of {done['frames']} frames, "
            f"median residual {done['median_residual_mm']:.2f} mm"
        )
