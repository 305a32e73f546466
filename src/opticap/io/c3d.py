"""C3D files: marker motion read from them, trajectories written to them.

Reading is :mod:`opticap.io.c3d_read` (:func:`read_c3d`, which checks the file's
structure before ezc3d sees it); :class:`MarkerMotion` is
:mod:`opticap.io.marker_motion`. This module writes trajectories
(:func:`write_c3d`, with py-c3d) and re-exports the others, so
``from opticap.io.c3d import MarkerMotion, read_c3d, write_c3d`` keeps working.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from opticap.errors import OpticapError
from opticap.io.c3d_read import read_c3d
from opticap.io.marker_motion import METRES_PER_UNIT, MarkerMotion, unique_marker_names
from opticap.model.arrays import F4, F8, U1

__all__ = [
    "C3D_RESIDUAL_STEP_MM",
    "METRES_PER_UNIT",
    "MarkerMotion",
    "c3d_camera_masks",
    "read_c3d",
    "unique_marker_names",
    "write_c3d",
]


#: POINT:SCALE of the files opticap writes: float data, residuals in steps of 0.05 mm
#: (the residual is one byte: 0.05 to 12.75 mm).
C3D_RESIDUAL_STEP_MM = 0.05
_LABELS_PER_PARAMETER = 255  # a C3D parameter dimension is one byte


def _c3d_writer_class() -> Any:
    """py-c3d's Writer with the frame section written from one NumPy array.

    py-c3d writes the header and the parameter section (the part of the format
    with the most rules). Its frame writer loops over frames in Python and leaves
    the coordinates of an invalid sample at their last valid value; this one
    writes prepared float32 blocks of frames (invalid samples as zeros with word
    -1, as the standard asks), a block at a time.
    """
    import c3d  # lazy: only exports need it

    class _Writer(c3d.Writer):
        blocks: Callable[[], Iterator[F4]]

        def _write_frames(self, handle: Any) -> None:
            for block in self.blocks():  # a chunk of frames at a time
                handle.write(np.ascontiguousarray(block, dtype="<f4").tobytes())
            self._pad_block(handle)

    return _Writer


#: Frames of the point block :func:`write_c3d` builds at a time.
_BLOCK_FRAMES = 2000


def c3d_camera_masks(cameras_seen: ArrayLike) -> U1:
    """C3D camera masks (F, M) of a (F, M, C) "camera saw this sample" array.

    Bit ``k`` is camera ``k`` of the rig's order; the format has room for the
    first 7 cameras only, so cameras beyond the seventh are not recorded.
    """
    seen = np.asarray(cameras_seen, dtype=bool)
    if seen.ndim != 3:
        raise ValueError(f"cameras_seen: expected shape (F, M, C), got {seen.shape}")
    masks = np.zeros(seen.shape[:2], dtype=np.uint8)
    for k in range(min(seen.shape[2], 7)):
        masks |= seen[:, :, k].astype(np.uint8) << k
    return masks


def write_c3d(
    path: str | os.PathLike[str],
    traj: Any,
    *,
    up: str = "z",
    world_up: ArrayLike = (0.0, 0.0, 1.0),
    camera_masks: ArrayLike | None = None,
) -> Path:
    """Write trajectories as a C3D file (Intel, float, mm), atomically.

    Parameters
    ----------
    path : path-like
        The file to write; replaced only once complete.
    traj : Trajectories
        What to write: every column, named by ``marker_ids``.
    up : {"z", "y", "x"}, default "z"
        The file's up axis: the world is turned so that ``world_up`` points
        along it (:func:`opticap.io.axes.rotation_to_up`); POINT:X_SCREEN and
        POINT:Y_SCREEN tell viewers which way is up.
    world_up : (3,) float
        Up in the trajectories' world (``rig.world.up``).
    camera_masks : (F, M) uint8, optional
        Cameras (bits 0 to 6, the rig's first 7) that measured each sample;
        see :func:`c3d_camera_masks`. Zero when not given.

    Returns
    -------
    Path

    Notes
    -----
    Samples: MISSING is invalid (fourth word -1, coordinates 0). MEASURED by
    two cameras or more stores ``residual_mm`` in steps of
    :data:`C3D_RESIDUAL_STEP_MM` (at least one step, at most 255) and the
    camera mask. Other samples (coasted, filled, one camera's ray) are stored
    as the standard's "modified" points: residual 0 and no cameras. Units mm;
    POINT:RATE the frame rate; the header's first frame is
    ``traj.first_frame + 1`` (C3D frames count from 1). Labels beyond 255
    markers continue in POINT:LABELS2, LABELS3 ...; MANUFACTURER names
    opticap and its version.

    Raises
    ------
    OpticapError
        For trajectories without frames or markers, or an unknown axis.
    DataFileError
        If the file cannot be written.
    """
    from opticap._version import __version__
    from opticap.fileio import write_atomic
    from opticap.io.axes import rotation_to_up

    path = Path(path)
    f, m = traj.status.shape
    if f == 0 or m == 0:
        raise OpticapError(f"{path}: nothing to write ({f} frames, {m} markers)")
    R = rotation_to_up(world_up, up)
    step = C3D_RESIDUAL_STEP_MM
    given = None if camera_masks is None else np.asarray(camera_masks)
    if given is not None and given.shape != (f, m):
        raise ValueError(f"camera_masks: expected shape {(f, m)}, got {given.shape}")

    def blocks() -> Iterator[F4]:
        """The frame section, a chunk of frames at a time (:func:`_point_blocks`)."""
        return _point_blocks(traj, R, given)

    writer = _c3d_writer_class()(point_rate=float(traj.frame_rate), point_scale=-step)
    writer.blocks = blocks
    _add_labels(writer, list(traj.marker_ids), traj.labelled.tolist())
    writer.point_group.add_str("UNITS", "Units of the point data.", "mm", 2)
    screen_y = {"z": "+Z", "y": "+Y", "x": "+X"}[up]
    screen_x = "+Y" if up == "x" else "+X"
    writer.set_screen_axis(X=screen_x, Y=screen_y)
    maker = writer.add_group(
        writer.numeric_key_next, "MANUFACTURER", "Software that wrote the file"
    )
    maker.add_str("COMPANY", "Company", "opticap", 7)
    maker.add_str("SOFTWARE", "Software", "opticap", 7)
    maker.add_str("VERSION_LABEL", "Software version", __version__, len(__version__))
    points0 = np.zeros((m, 5), dtype=np.float32)
    writer._frames = [(points0, np.zeros((0, 0), dtype=np.float32))] * f
    writer.set_start_frame(int(traj.first_frame) + 1)

    def _write(handle: Any) -> None:
        with warnings.catch_warnings():
            # py-c3d warns that a file without analog channels has none.
            warnings.filterwarnings("ignore", "No analog data found", UserWarning)
            writer.write(handle)

    return write_atomic(path, _write)


def _point_blocks(traj: Any, R: F8, given: NDArray[Any] | None) -> Iterator[F4]:
    """The frame section, a chunk of frames at a time (a long take's is never whole).

    ``(b - a, M, 4)`` float32 blocks: x, y, z in mm (the world turned by ``R``) and
    the fourth word (camera mask << 8 | residual byte, -1 where missing).
    """
    from opticap.model.trajectories import Status

    step = C3D_RESIDUAL_STEP_MM
    f, m = traj.status.shape
    for a in range(0, f, _BLOCK_FRAMES):
        b = min(a + _BLOCK_FRAMES, f)
        st, res_mm = traj.status[a:b], traj.residual_mm[a:b]
        present = st != Status.MISSING
        xyz_mm = np.where(present[..., None], (traj.positions[a:b] @ R.T) * 1000.0, 0.0)
        measured = (st == Status.MEASURED) & (traj.n_cameras[a:b] >= 2)
        with np.errstate(invalid="ignore"):
            res_byte = np.clip(np.rint(res_mm / step), 1, 255)
        res_byte = np.where(measured & np.isfinite(res_mm), res_byte, 0).astype(np.int64)
        if given is None:
            masks = np.zeros((b - a, m), dtype=np.int64)
        else:
            masks = np.where(measured, given[a:b].astype(np.int64) & 0x7F, 0)
        block = np.empty((b - a, m, 4), dtype=np.float32)
        block[:, :, :3] = xyz_mm
        block[:, :, 3] = np.where(present, (masks << 8) | res_byte, -1)
        yield block


def _add_labels(writer: Any, ids: list[str], labelled: list[bool]) -> None:
    """POINT:LABELS and POINT:DESCRIPTIONS, continued in LABELS2, ... past 255 markers."""
    m = len(ids)
    width = max(len(i) for i in ids)
    descriptions = ["marker" if lab else "unlabelled track" for lab in labelled]
    for k in range(0, m, _LABELS_PER_PARAMETER):
        suffix = "" if k == 0 else str(k // _LABELS_PER_PARAMETER + 1)
        chunk = ids[k : k + _LABELS_PER_PARAMETER]
        writer.point_group.add_str(
            "LABELS" + suffix,
            "Point labels.",
            "".join(i.ljust(width) for i in chunk),
            width,
            len(chunk),
        )
        text = descriptions[k : k + _LABELS_PER_PARAMETER]
        dwidth = max(len(t) for t in text)
        writer.point_group.add_str(
            "DESCRIPTIONS" + suffix,
            "Point descriptions.",
            "".join(t.ljust(dwidth) for t in text),
            dwidth,
            len(text),
        )
