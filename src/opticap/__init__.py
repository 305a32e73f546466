"""opticap: passive optical motion capture with identical markers.

The package is laid out by pipeline stage (``docs/architecture.md``): the data
model (:mod:`opticap.model`: cameras, rigs, blobs, points, trajectories, marker
sets) and the files (:mod:`opticap.io`) are the ground floor; the stages
:mod:`opticap.calibrate`, :mod:`opticap.detect`, :mod:`opticap.correspondence`,
:mod:`opticap.tracking`, :mod:`opticap.labelling` and :mod:`opticap.outputs`
stand on them; :mod:`opticap.reconstruct`, :mod:`opticap.cli` and
:mod:`opticap.demo` run them, and :mod:`opticap.evaluate` scores them against
ground truth. The synthetic world with ground truth is :mod:`opticap.synth`.
Conventions (frames, units, pixel origin, and what "the seed" means) are in
``docs/conventions.md``; file formats in ``docs/formats.md``.

The entry points a Python user needs are importable from here
(``from opticap import Rig, track_take``), in :data:`__all__`; ``docs/api.md``
lists them. They are imported on first use (PEP 562), so ``import opticap``
stays cheap: it loads neither NumPy nor the compiled kernels.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from opticap._version import __version__

#: The curated entry points, in pipeline order: public name -> (module, name there).
#: Two differ from their home's name, which is also a module's (``opticap.labelling.label``,
#: ``opticap.reconstruct``): ``label_tracks`` and ``reconstruct_take``.
_ENTRY_POINTS: dict[str, tuple[str, str]] = {
    # the data model and the rig file
    "Camera": ("opticap.model.camera", "Camera"),
    "Rig": ("opticap.model.rig", "Rig"),
    "load_rig": ("opticap.io.rigfile", "load_rig"),
    "save_rig": ("opticap.io.rigfile", "save_rig"),
    "SyncedTake": ("opticap.io.frames", "SyncedTake"),
    "Blobs": ("opticap.model.blobs", "Blobs"),
    "Points": ("opticap.model.points", "Points"),
    "Trajectories": ("opticap.model.trajectories", "Trajectories"),
    "Status": ("opticap.model.trajectories", "Status"),
    # calibration
    "ChessboardSpec": ("opticap.calibrate.boards", "ChessboardSpec"),
    "CharucoSpec": ("opticap.calibrate.boards", "CharucoSpec"),
    "detect_folder": ("opticap.calibrate.detect", "detect_folder"),
    "calibrate_intrinsics": ("opticap.calibrate.intrinsics", "calibrate_intrinsics"),
    "calibrate_wand": ("opticap.calibrate.wand", "calibrate_wand"),
    # detection
    "ColourSettings": ("opticap.detect.colour", "ColourSettings"),
    "BrightSettings": ("opticap.detect.bright", "BrightSettings"),
    "detect_take": ("opticap.detect.run", "detect_take"),
    # correspondence, tracking, labelling
    "match_take": ("opticap.correspondence.match", "match_take"),
    "track_take": ("opticap.tracking.track", "track_take"),
    "fill_gaps": ("opticap.tracking.gapfill", "fill_gaps"),
    "GapFillSettings": ("opticap.tracking.gapfill", "GapFillSettings"),
    "builtin_markerset": ("opticap.model.markerset", "builtin_markerset"),
    "load_markerset": ("opticap.model.markerset", "load_markerset"),
    "label_tracks": ("opticap.labelling.label", "label"),
    "LabelSettings": ("opticap.labelling.label", "LabelSettings"),
    # outputs and files other tools open
    "export_trajectories": ("opticap.outputs.export", "export_trajectories"),
    "ExportSettings": ("opticap.outputs.export", "ExportSettings"),
    "load_trajectories": ("opticap.outputs.export", "load_trajectories"),
    "read_c3d": ("opticap.io.c3d", "read_c3d"),
    "write_c3d": ("opticap.io.c3d", "write_c3d"),
    "read_trc": ("opticap.io.trc", "read_trc"),
    "write_trc": ("opticap.io.trc", "write_trc"),
    "write_viewer": ("opticap.outputs.viewer", "write_viewer"),
    "write_report": ("opticap.outputs.report", "write_report"),
    # the whole job, as `opticap reconstruct` runs it
    "ReconstructSettings": ("opticap.reconstruct", "ReconstructSettings"),
    "load_settings": ("opticap.reconstruct", "load_settings"),
    "check_take": ("opticap.reconstruct", "check_take"),
    "reconstruct_take": ("opticap.reconstruct", "reconstruct"),
    # scoring against ground truth, and the synthetic world that has it
    "evaluate_trajectories": ("opticap.evaluate", "evaluate_trajectories"),
    "scene_from_dict": ("opticap.synth.scene", "scene_from_dict"),
    "write_take": ("opticap.synth.take", "write_take"),
}

__all__ = ["__version__", *_ENTRY_POINTS]

if TYPE_CHECKING:  # what type checkers and editors see; kept equal to _ENTRY_POINTS (a test)
    from opticap.calibrate.boards import CharucoSpec as CharucoSpec
    from opticap.calibrate.boards import ChessboardSpec as ChessboardSpec
    from opticap.calibrate.detect import detect_folder as detect_folder
    from opticap.calibrate.intrinsics import calibrate_intrinsics as calibrate_intrinsics
    from opticap.calibrate.wand import calibrate_wand as calibrate_wand
    from opticap.correspondence.match import match_take as match_take
    from opticap.detect.bright import BrightSettings as BrightSettings
    from opticap.detect.colour import ColourSettings as ColourSettings
    from opticap.detect.run import detect_take as detect_take
    from opticap.evaluate import evaluate_trajectories as evaluate_trajectories
    from opticap.io.c3d import read_c3d as read_c3d
    from opticap.io.c3d import write_c3d as write_c3d
    from opticap.io.frames import SyncedTake as SyncedTake
    from opticap.io.rigfile import load_rig as load_rig
    from opticap.io.rigfile import save_rig as save_rig
    from opticap.io.trc import read_trc as read_trc
    from opticap.io.trc import write_trc as write_trc
    from opticap.labelling.label import LabelSettings as LabelSettings
    from opticap.labelling.label import label as label_tracks  # noqa: F401 (in __all__)
    from opticap.model.blobs import Blobs as Blobs
    from opticap.model.camera import Camera as Camera
    from opticap.model.markerset import builtin_markerset as builtin_markerset
    from opticap.model.markerset import load_markerset as load_markerset
    from opticap.model.points import Points as Points
    from opticap.model.rig import Rig as Rig
    from opticap.model.trajectories import Status as Status
    from opticap.model.trajectories import Trajectories as Trajectories
    from opticap.outputs.export import ExportSettings as ExportSettings
    from opticap.outputs.export import export_trajectories as export_trajectories
    from opticap.outputs.export import load_trajectories as load_trajectories
    from opticap.outputs.report import write_report as write_report
    from opticap.outputs.viewer import write_viewer as write_viewer
    from opticap.reconstruct import ReconstructSettings as ReconstructSettings
    from opticap.reconstruct import check_take as check_take
    from opticap.reconstruct import load_settings as load_settings
    from opticap.reconstruct import reconstruct as reconstruct_take  # noqa: F401 (in __all__)
    from opticap.synth.scene import scene_from_dict as scene_from_dict
    from opticap.synth.take import write_take as write_take
    from opticap.tracking.gapfill import GapFillSettings as GapFillSettings
    from opticap.tracking.gapfill import fill_gaps as fill_gaps
    from opticap.tracking.track import track_take as track_take


def __getattr__(name: str) -> Any:
    """Import an entry point of :data:`__all__` on first use (PEP 562)."""
    try:
        module, attribute = _ENTRY_POINTS[name]
    except KeyError:
        raise AttributeError(f"module 'opticap' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_ENTRY_POINTS})
