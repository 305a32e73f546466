"""Exports that other tools open: C3D, TRC, long and wide CSV, with a JSON record beside them.

:func:`export_trajectories` writes one take's trajectories in every format
asked for, each through a temporary name and a rename, and then
``<name>.json``: what was written, in which units and axes, the rig, the
settings, the quality figures and the trajectories' metadata. The record
holds no clock time, so the same inputs give byte-identical files.

=========  =================================  ====================  ========
format     file                               axes (default)        units
=========  =================================  ====================  ========
c3d        ``<name>.c3d`` (Intel float)       z up                  mm
trc        ``<name>.trc`` (OpenSim)           y up                  mm
csv        ``<name>.csv``: one line a sample  the world's            m
csv-wide   ``<name>.wide.csv``: a line a      the world's            m
           frame
=========  =================================  ====================  ========
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap._version import __version__
from opticap.errors import OpticapError
from opticap.fileio import json_safe, write_text
from opticap.io.axes import UP_AXES, rotation_to_up
from opticap.io.c3d import MarkerMotion, write_c3d
from opticap.io.trc import write_trc
from opticap.model.rig import Rig
from opticap.model.trajectories import Trajectories
from opticap.progress import ProgressCallback
from opticap.tracking.strays import Stray, find_strays

__all__ = [
    "EXPORT_FORMATS",
    "ExportSettings",
    "Exported",
    "export_formats",
    "export_trajectories",
    "load_trajectories",
    "trajectories_from_motion",
]

#: The formats :func:`export_trajectories` writes, in the order it writes them.
EXPORT_FORMATS: tuple[str, ...] = ("c3d", "trc", "csv", "csv-wide")

#: Version of the ``<name>.json`` record's layout.
EXPORT_RECORD_VERSION = 1

_SUFFIX = {"c3d": ".c3d", "trc": ".trc", "csv": ".csv", "csv-wide": ".wide.csv"}


@dataclass(frozen=True)
class ExportSettings:
    """What :func:`export_trajectories` writes, and how.

    Attributes
    ----------
    formats : tuple of str
        Any of :data:`EXPORT_FORMATS`.
    c3d_up : {"z", "y", "x"}
        Up axis of the C3D file ("z": Vicon, Qualisys, Mokka, Visual3D).
    trc_up : {"y", "z", "x"}
        Up axis of the TRC file ("y": OpenSim).
    trc_units : {"mm", "m"}
    csv_units : {"m", "mm"}
        Units of both CSV files, which keep the world's axes.
    strays : {"leave_out", "include"}
        Unlabelled tracks that are no marker of the subject, ghosts and static
        strays (:func:`opticap.tracking.strays.find_strays`), are left out of
        the files, or written with the rest. The JSON record lists them either way.
    """

    formats: tuple[str, ...] = EXPORT_FORMATS
    c3d_up: str = "z"
    trc_up: str = "y"
    trc_units: str = "mm"
    csv_units: str = "m"
    strays: str = "leave_out"

    def __post_init__(self) -> None:
        formats = tuple(self.formats)
        unknown = [f for f in formats if f not in EXPORT_FORMATS]
        if unknown or not formats:
            raise OpticapError(
                f"export formats {list(formats)}: expected some of {', '.join(EXPORT_FORMATS)}"
            )
        object.__setattr__(self, "formats", tuple(dict.fromkeys(formats)))
        for name in ("c3d_up", "trc_up"):
            if getattr(self, name) not in UP_AXES:
                raise OpticapError(f"{name}: {getattr(self, name)!r} is not one of x, y, z")
        if self.strays not in ("leave_out", "include"):
            raise OpticapError(f"strays: {self.strays!r} is not 'leave_out' or 'include'")
        if self.trc_units not in ("mm", "m") or self.csv_units not in ("mm", "m"):
            raise OpticapError(f"units must be 'mm' or 'm' (trc {self.trc_units!r}, csv "
                               f"{self.csv_units!r})")  # fmt: skip


@dataclass(frozen=True)
class Exported:
    """What :func:`export_trajectories` wrote: ``files`` by format, and the JSON ``record``."""

    files: dict[str, Path] = field(default_factory=dict)
    record: Path | None = None


def _rig_record(rig: Rig) -> dict[str, Any]:
    from opticap.io.rigfile import rig_to_toml

    return tomllib.loads(rig_to_toml(rig))


def _marker_record(traj: Trajectories) -> list[dict[str, Any]]:
    present = traj.present
    counts = [np.bincount(traj.status[:, j], minlength=5) for j in range(traj.n_markers)]
    return [
        {
            "id": marker,
            "labelled": bool(traj.labelled[j]),
            "completeness": float(present[:, j].mean()) if traj.n_frames else 0.0,
            "measured": int(counts[j][1]),
            "predicted": int(counts[j][2]),
            "filled_spline": int(counts[j][3]),
            "filled_rigid": int(counts[j][4]),
        }
        for j, marker in enumerate(traj.marker_ids)
    ]


def export_trajectories(
    traj: Trajectories,
    folder: str | Path,
    *,
    name: str = "take",
    rig: Rig | None = None,
    settings: ExportSettings | None = None,
    camera_masks: ArrayLike | None = None,
    quality: Mapping[str, Any] | None = None,
    run_settings: Mapping[str, Any] | None = None,
    progress: ProgressCallback | None = None,
) -> Exported:
    """Write ``traj`` in the formats of ``settings`` into ``folder``, then ``<name>.json``.

    Parameters
    ----------
    traj : Trajectories
        Labelled or not; every column is written but the strays
        (``settings.strays``).
    folder : path
        Created if absent.
    name : str
        Stem of the files.
    rig : Rig, optional
        Its world's up sets the axes turn (z up when absent); recorded in the JSON.
    settings : ExportSettings, optional
    camera_masks : (F, M) uint8, optional
        C3D camera masks (:func:`opticap.io.c3d.c3d_camera_masks`): the rig's
        first 7 cameras.
    quality : mapping, optional
        Quality figures to record (``Quality.as_dict()``).
    run_settings : mapping, optional
        The settings of the run that made ``traj``, recorded as they are.
    progress : callable(done, total), optional
        Called with the files written so far, of all of them.

    Returns
    -------
    Exported

    Raises
    ------
    OpticapError
        Empty trajectories, a bad name or setting; ``DataFileError`` when a
        file cannot be written. Files already written stay (each one whole).
    """
    settings = settings or ExportSettings()
    if not name or any(c in name for c in "/\\\0") or name.startswith("."):
        raise OpticapError(f"export name {name!r}: expected a plain file stem")
    if traj.n_frames == 0 or traj.n_markers == 0:
        raise OpticapError(f"nothing to export: {traj.n_frames} frames, {traj.n_markers} markers")
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OpticapError(f"{folder}: cannot create the folder ({exc.strerror})") from None
    world_up = np.asarray(rig.world.up if rig is not None else (0.0, 0.0, 1.0), dtype=float)
    strays = find_strays(traj, len(rig.names) if rig is not None else 3)
    written, camera_masks = _without_strays(traj, strays, settings, camera_masks)
    files: dict[str, Path] = {}
    for k, fmt in enumerate(settings.formats):
        if progress is not None:
            progress("export", k, len(settings.formats) + 1)
        path = folder / f"{name}{_SUFFIX[fmt]}"
        if fmt == "c3d":
            files[fmt] = write_c3d(
                path, written, up=settings.c3d_up, world_up=world_up, camera_masks=camera_masks
            )
        elif fmt == "trc":
            files[fmt] = write_trc(
                path, written, up=settings.trc_up, world_up=world_up, units=settings.trc_units
            )
        elif fmt == "csv":
            files[fmt] = written.to_csv(path, units=settings.csv_units)
        else:
            files[fmt] = written.to_wide_csv(path, units=settings.csv_units)
    axes = {
        "world_up": world_up.tolist(),
        "c3d_up": settings.c3d_up,
        "c3d_rotation_from_world": rotation_to_up(world_up, settings.c3d_up).round(12).tolist(),
        "trc_up": settings.trc_up,
        "trc_rotation_from_world": rotation_to_up(world_up, settings.trc_up).round(12).tolist(),
        "csv": "world",
    }
    record: dict[str, Any] = {
        "format": "opticap-export",
        "version": EXPORT_RECORD_VERSION,
        "opticap_version": __version__,
        "files": {fmt: p.name for fmt, p in files.items()},
        "units": {
            "c3d": "mm",
            "trc": settings.trc_units,
            "csv": settings.csv_units,
            "residual_px": "px",
            "residual_mm": "mm",
        },
        "axes": axes,
        "frame_rate": traj.frame_rate,
        "first_frame": traj.first_frame,
        "n_frames": traj.n_frames,
        "duration_s": traj.n_frames / traj.frame_rate,
        "samples": traj.count_by_status(),
        "markers": _marker_record(traj),
        "strays": [s.as_dict() for s in strays],
        "strays_written": settings.strays == "include",
        "c3d_camera_mask_cameras": list(rig.names[:7]) if rig is not None else [],
        "rig": _rig_record(rig) if rig is not None else None,
        "export_settings": asdict(settings),
        "settings": dict(run_settings) if run_settings is not None else None,
        "quality": dict(quality) if quality is not None else None,
        "metadata": traj.metadata,
    }
    text = json.dumps(json_safe(record), indent=1, allow_nan=False)
    record_path = write_text(folder / f"{name}.json", text + "\n")
    if progress is not None:
        progress("export", len(settings.formats) + 1, len(settings.formats) + 1)
    return Exported(files=files, record=record_path)


def _without_strays(
    traj: Trajectories, strays: list[Stray], settings: ExportSettings, masks: ArrayLike | None
) -> tuple[Trajectories, ArrayLike | None]:
    """The columns to write, and their camera masks: the strays left out unless
    ``settings.strays`` includes them (or nothing else is left)."""
    if not strays or settings.strays == "include" or len(strays) >= traj.n_markers:
        return traj, masks
    gone = {s.track for s in strays}
    keep = np.array([m not in gone for m in traj.marker_ids])
    written = traj.select_markers([m for m, k in zip(traj.marker_ids, keep, strict=True) if k])
    return written, (np.asarray(masks)[:, keep] if masks is not None else None)


def export_formats(text: Sequence[str] | str) -> tuple[str, ...]:
    """Formats from a comma-separated list (``"c3d,trc"``) or a sequence; checked."""
    parts = text.split(",") if isinstance(text, str) else list(text)
    formats = tuple(p.strip() for p in parts if p.strip())
    return ExportSettings(formats=formats).formats


def trajectories_from_motion(motion: MarkerMotion) -> Trajectories:
    """Trajectories of marker motion read from a C3D or TRC file.

    Frames: the file's (1-based) frame ``k`` becomes take frame ``k - 1``.
    Every present sample is MEASURED (files do not say how a sample was
    made); ``residual_mm`` is the file's residual where it is positive;
    ``n_cameras`` the number of cameras in its C3D camera mask. Columns named
    ``*k`` (unnamed in the file) are not labelled; the others are.
    """
    pos = np.asarray(motion.points_world)
    residual_mm = None
    if motion.residuals_m is not None:
        r = np.asarray(motion.residuals_m) * 1000.0
        residual_mm = np.where(np.isfinite(pos[..., 0]) & (r > 0), r, np.nan)
    n_cameras = None
    if motion.camera_masks is not None:
        bits = np.unpackbits(np.asarray(motion.camera_masks)[..., None], axis=-1)
        n_cameras = bits.sum(axis=-1).astype(np.int16)
    return Trajectories.from_positions(
        pos,
        motion.names,
        motion.rate_hz,
        first_frame=max(int(motion.first_frame) - 1, 0),
        labelled=np.array([not n.startswith("*") for n in motion.names], dtype=bool),
        residual_mm=residual_mm,
        n_cameras=n_cameras,
        metadata={"source_units": motion.source_units},
    )


def load_trajectories(path: str | Path) -> Trajectories:
    """Trajectories from an opticap ``.npz`` file, a C3D or a TRC file (by suffix).

    Raises
    ------
    DataFileError
        Naming the file, for a missing or unreadable file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".c3d":
        from opticap.io.c3d import read_c3d

        return trajectories_from_motion(read_c3d(path))
    if suffix == ".trc":
        from opticap.io.trc import read_trc

        return trajectories_from_motion(read_trc(path))
    return Trajectories.load(path)
