"""A take in 3D: one self-contained HTML file, opened from disk in any browser.

:func:`write_viewer` writes a single ``.html`` file that needs no server and no
network: three.js and its OrbitControls (a minified bundle shipped in
``opticap/data/viewer/vendor``, built by ``tools/viewer/build.sh``), the viewer's own
script and the take's data are all inlined. The page shows the markers as
spheres coloured by :class:`~opticap.model.trajectories.Status` (with a legend and
labels: marker names, or track ids before labelling), trails of the last half
second, the marker set's segments as lines, the rig's cameras as frusta, a
floor grid, and a time slider with play/pause and a frame and time read-out;
the mouse orbits, pans and zooms.

The data travel as JSON (:func:`viewer_data`): positions as base64 of
little-endian float32 metres, ``(F, M, 3)`` row-major with NaN where a marker is
missing, and statuses as base64 of ``(F, M)`` uint8. A take longer than
``max_frames`` is decimated to every ``k``-th frame, and the page says so.

The page exposes ``window.opticapViewer`` for tests and scripts:
``setFrame(i)`` (draws before it returns), ``frame()``, ``nFrames``,
``project(i)`` (marker ``i``'s centre in CSS pixels of the canvas, or null),
``markerColour(i)`` (sRGB 0-255, or null when missing), ``projectWorld(xyz)``
and ``ready``.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import math
import os
import re
import shutil
from collections.abc import Mapping
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import OpticapError
from opticap.fileio import write_text
from opticap.model.markerset import MarkerSet
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories

__all__ = [
    "DEFAULT_MAX_FRAMES",
    "HEADLESS_CHROMIUM_ARGS",
    "STATUS_COLOURS",
    "TRAIL_S",
    "VIEWER_FORMAT_VERSION",
    "find_chromium",
    "viewer_data",
    "viewer_html",
    "write_viewer",
]

logger = logging.getLogger(__name__)

#: Version of the JSON that the page reads (``viewer_data()["version"]``).
VIEWER_FORMAT_VERSION = 1

#: Takes longer than this many frames are shown decimated.
DEFAULT_MAX_FRAMES = 20_000

#: Length of the trail behind each marker, seconds.
TRAIL_S = 0.5

#: Colour of each drawn status, sRGB 0-255 (MISSING is not drawn).
STATUS_COLOURS: dict[Status, tuple[int, int, int]] = {
    Status.MEASURED: (70, 210, 90),
    Status.PREDICTED: (255, 185, 30),
    Status.FILLED_SPLINE: (70, 150, 255),
    Status.FILLED_RIGID: (235, 80, 225),
}

#: Other colours of the page, sRGB 0-255.
_COLOURS: dict[str, tuple[int, int, int]] = {
    "background": (24, 26, 32),
    "grid": (52, 56, 66),
    "grid_centre": (84, 90, 104),
    "segment": (190, 190, 200),
    "camera": (150, 160, 190),
}

_DATA_DIR = "data/viewer"
_PLACEHOLDER = re.compile(r"__OPTICAP_(TITLE|THREE|DATA|APP)__")


#: Chromium flags that give WebGL headless on the CPU (SwiftShader), as root and offline:
#: what the viewer's test and ``benchmarks/demo_run.py`` open the page with.
HEADLESS_CHROMIUM_ARGS = (
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
)


def find_chromium() -> str | None:
    """A Chromium to open the viewer headless: ``$OPTICAP_CHROMIUM``, else the first of
    ``chromium``, ``chromium-browser``, ``google-chrome`` on the PATH; None if there is none."""
    env = os.environ.get("OPTICAP_CHROMIUM")
    if env:
        return env
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _b64(array: NDArray[Any]) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _check_max_frames(max_frames: int | None) -> int:
    if max_frames is None:
        return DEFAULT_MAX_FRAMES
    if isinstance(max_frames, bool) or not isinstance(max_frames, int | np.integer):
        raise OpticapError(f"max_frames: expected a positive integer, got {max_frames!r}")
    if max_frames < 1:
        raise OpticapError(f"max_frames: expected a positive integer, got {max_frames}")
    return int(max_frames)


def _up_vector(up: ArrayLike | None, rig: Rig | None) -> list[float]:
    if up is not None:
        value: Any = up
    elif rig is not None:
        value = rig.world.up
    else:
        value = (0.0, 0.0, 1.0)
    try:
        vec = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise OpticapError(f"up: expected 3 numbers, got {value!r}") from None
    norm = float(np.linalg.norm(vec)) if vec.shape == (3,) else math.nan
    if not (math.isfinite(norm) and norm > 0):
        raise OpticapError(f"up: expected a non-zero vector of 3 finite numbers, got {value!r}")
    return [round(float(x), 9) for x in vec / norm]


def _segment_pairs(traj: Trajectories, markerset: MarkerSet) -> list[list[int]]:
    """Lines to draw: within each segment, a minimum spanning tree of the reference pose.

    Only markers that are columns of ``traj`` (by name) take part; returns sorted
    unique ``[i, j]`` column pairs, ``i < j``.
    """
    from scipy.sparse.csgraph import minimum_spanning_tree

    column = {name: j for j, name in enumerate(traj.marker_ids)}
    edges: set[tuple[int, int]] = set()
    for seg in markerset.segments:
        names = [m for m in seg.markers if m in column]
        if len(names) < 2:
            continue
        ref = markerset.reference_m[[markerset.index(m) for m in names]]
        dist = np.linalg.norm(ref[:, None, :] - ref[None, :, :], axis=-1)
        # csgraph reads 0 as "no edge": coincident reference markers get a tiny length
        tree = minimum_spanning_tree(np.triu(dist + 1e-9, k=1)).tocoo()
        cols = np.array([column[m] for m in names])
        for a, b in zip(cols[tree.row].tolist(), cols[tree.col].tolist(), strict=True):
            edges.add((min(a, b), max(a, b)))
    if markerset.segments and not edges:
        logger.warning(
            "marker set %r: none of its segments has two markers among the trajectories' ids; "
            "no segment lines drawn",
            markerset.name,
        )
    return [list(e) for e in sorted(edges)]


def _camera_entries(rig: Rig) -> list[dict[str, Any]]:
    """Per camera: name, centre (world, m) and the four image corners' ray directions.

    A corner's direction is scaled to unit depth along the optical axis (``z_cam = 1``),
    in the world frame; corners are top-left, top-right, bottom-right, bottom-left of
    the distorted image (pixel edges), through the ideal pinhole where the lens model
    cannot be inverted.
    """
    out = []
    for cam in rig.cameras:
        w, h = cam.size
        corners_px = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
        xy_norm = cam.undistort(corners_px)
        ideal = cam.norm_from_ideal_px(corners_px)
        xy_norm = np.where(np.isfinite(xy_norm), xy_norm, ideal)
        d_cam = np.column_stack([xy_norm, np.ones(4)])
        d_world = d_cam @ cam.R_cam_from_world  # rows: R.T @ d
        out.append(
            {
                "name": cam.name,
                "centre": np.round(cam.center_world, 6).tolist(),
                "corner_dirs": np.round(d_world, 6).tolist(),
            }
        )
    return out


def viewer_data(
    traj: Trajectories,
    *,
    rig: Rig | None = None,
    markerset: MarkerSet | None = None,
    title: str | None = None,
    max_frames: int | None = None,
    up: ArrayLike | None = None,
) -> dict[str, Any]:
    """The JSON-serialisable data that the viewer page reads.

    Parameters
    ----------
    traj : Trajectories
        The take; at least one frame.
    rig : Rig, optional
        Cameras to draw as frusta; its world's ``up`` is the default ``up``.
    markerset : MarkerSet, optional
        Segments to draw as lines (a minimum spanning tree of each segment's
        markers in the reference pose), matched to ``traj.marker_ids`` by name.
    title : str, optional
        Default: ``traj.metadata["name"]`` or ``"opticap take"``.
    max_frames : int, optional
        At most this many frames are kept (default :data:`DEFAULT_MAX_FRAMES`):
        a longer take keeps every ``ceil(F / max_frames)``-th frame.
    up : (3,) float, optional
        World "up" for the grid and the orbit; default the rig's, else z up.

    Returns
    -------
    dict
        ``version``, ``title``, ``frame_rate`` (Hz), ``first_frame``, ``frame_step``
        (displayed row ``i`` is take frame ``first_frame + i * frame_step``),
        ``n_frames`` (displayed), ``n_frames_total``, ``marker_ids``,
        ``labelled``, ``positions_f32`` (base64 of ``(n_frames, M, 3)`` float32
        little-endian, metres, NaN where missing), ``status_u8`` (base64 of
        ``(n_frames, M)`` uint8 Status values), ``status_names``,
        ``status_colours`` (name to sRGB 0-255), ``legend``, ``colours``,
        ``segments`` (``[i, j]`` column pairs), ``markerset``, ``cameras``
        (``name``, ``centre``, ``corner_dirs``), ``up``, ``trail_frames``
        (displayed frames in :data:`TRAIL_S`), ``note`` (text about decimation,
        or None).

    Raises
    ------
    OpticapError
        ``traj``, ``rig`` or ``markerset`` of the wrong type, ``traj`` without
        frames, ``max_frames`` not a positive integer, a bad ``up``.
    """
    if not isinstance(traj, Trajectories):
        raise OpticapError(f"traj: expected Trajectories, got {type(traj).__name__}")
    if rig is not None and not isinstance(rig, Rig):
        raise OpticapError(f"rig: expected a Rig or None, got {type(rig).__name__}")
    if markerset is not None and not isinstance(markerset, MarkerSet):
        raise OpticapError(
            f"markerset: expected a MarkerSet or None, got {type(markerset).__name__}"
        )
    if traj.n_frames == 0:
        raise OpticapError("traj: no frames to show")
    limit = _check_max_frames(max_frames)
    up_vec = _up_vector(up, rig)

    total = traj.n_frames
    step = -(-total // limit)  # ceil
    rows = np.arange(0, total, step)
    positions = traj.positions[rows].astype("<f4")
    status = traj.status[rows].astype(np.uint8)
    note = None
    if step > 1:
        note = (
            f"Long take: showing one frame in {step} ({len(rows)} of {total} frames; "
            f"max_frames={limit})."
        )
    if title is None:
        name = traj.metadata.get("name")
        title = name if isinstance(name, str) and name else "opticap take"
    trail_frames = int(round(TRAIL_S * traj.frame_rate / step))
    return {
        "format": "opticap-viewer",
        "version": VIEWER_FORMAT_VERSION,
        "title": str(title),
        "frame_rate": traj.frame_rate,
        "first_frame": traj.first_frame,
        "frame_step": int(step),
        "n_frames": len(rows),
        "n_frames_total": total,
        "marker_ids": list(traj.marker_ids),
        "labelled": traj.labelled.tolist(),
        "positions_f32": _b64(positions),
        "status_u8": _b64(status),
        "status_names": [s.name for s in Status],
        "status_colours": {s.name: list(c) for s, c in STATUS_COLOURS.items()},
        "legend": [s.name for s in STATUS_COLOURS],
        "colours": {k: list(c) for k, c in _COLOURS.items()},
        "segments": [] if markerset is None else _segment_pairs(traj, markerset),
        "markerset": None if markerset is None else markerset.name,
        "cameras": [] if rig is None else _camera_entries(rig),
        "up": up_vec,
        "trail_frames": trail_frames,
        "note": note,
    }


@cache
def _asset(name: str) -> str:
    return (resources.files("opticap") / _DATA_DIR / name).read_text("utf-8")


def _script_safe(text: str, what: str) -> str:
    """Text to inline in a ``<script>``: no ``</script`` or ``<!--`` inside."""
    if re.search(r"</script|<!--", text, flags=re.IGNORECASE):
        raise OpticapError(f"{what}: cannot be inlined in an HTML <script> element")
    return text


def viewer_html(data: Mapping[str, Any]) -> str:
    """The viewer page for :func:`viewer_data`'s ``data``, as one HTML string."""
    # In JSON, "<" only occurs inside strings, where \\u003c reads back the same.
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    parts = {
        "TITLE": html.escape(str(data.get("title", "opticap take"))),
        "THREE": _script_safe(_asset("vendor/three-bundle.min.js"), "three-bundle.min.js"),
        "DATA": payload,
        "APP": _script_safe(_asset("viewer.js"), "viewer.js"),
    }
    return _PLACEHOLDER.sub(lambda m: parts[m.group(1)], _asset("template.html"))


def write_viewer(
    path: str | Path,
    traj: Trajectories,
    *,
    rig: Rig | None = None,
    markerset: MarkerSet | None = None,
    title: str | None = None,
    max_frames: int | None = None,
    up: ArrayLike | None = None,
) -> Path:
    """Write the take as one self-contained HTML viewer (no server, works offline).

    Parameters
    ----------
    path : str or Path
        The ``.html`` file; written atomically.
    traj, rig, markerset, title, max_frames, up
        As in :func:`viewer_data`.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OpticapError
        A bad argument (see :func:`viewer_data`); :class:`~opticap.errors.DataFileError`
        when the file cannot be written.

    Examples
    --------
    >>> import tempfile
    >>> pos = np.zeros((3, 1, 3))
    >>> t = Trajectories.from_positions(pos, ["T0001"], frame_rate=100.0)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = write_viewer(Path(d) / "take.html", t, title="demo")
    ...     "<title>demo</title>" in p.read_text()
    True
    """
    if Path(path).suffix.lower() not in (".html", ".htm"):
        raise OpticapError(f"{path}: the viewer is an HTML file: give a name ending in .html")
    data = viewer_data(
        traj, rig=rig, markerset=markerset, title=title, max_frames=max_frames, up=up
    )
    text = viewer_html(data)
    out = write_text(path, text)
    logger.info(
        "wrote viewer %s: %d markers, %d of %d frames, %.1f MB",
        out,
        len(data["marker_ids"]),
        data["n_frames"],
        data["n_frames_total"],
        len(text) / 1e6,
    )
    return out
