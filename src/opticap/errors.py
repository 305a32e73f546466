"""Errors that opticap raises for bad input.

Every error a user can cause is an :class:`OpticapError` (or a subclass). Its
message is one line that names the file and what is wrong, so that the command
line can print it as is and exit non-zero, without a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class OpticapError(Exception):
    """A user-facing error: bad input, a missing file, an impossible setting.

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    path : str or Path, optional
        The file the problem is in; it is put in front of the message.
    """

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.reason = message
        super().__init__(message if path is None else f"{path}: {message}")

    def __reduce__(self) -> tuple[Any, ...]:
        # Errors raised in worker processes keep their attributes when pickled back.
        return (_rebuild, (type(self), str(self), self.__dict__.copy()))


def _rebuild(cls: type[OpticapError], text: str, state: dict[str, Any]) -> OpticapError:
    error = cls.__new__(cls)
    Exception.__init__(error, text)
    error.__dict__.update(state)
    return error


class RigFileError(OpticapError):
    """A rig (calibration) file that cannot be read, with the camera and field at fault."""

    def __init__(
        self,
        message: str,
        path: str | Path | None = None,
        camera: str | None = None,
        field: str | None = None,
    ) -> None:
        self.camera = camera
        self.field = field
        where = []
        if camera is not None:
            where.append(f"camera {camera!r}")
        if field is not None:
            where.append(f"field {field!r}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message, path)


class DataFileError(OpticapError):
    """A data file (blobs, points, trajectories, C3D, video) that cannot be read."""


class FrameSourceError(OpticapError):
    """Videos or image folders that cannot be read together as one synchronized take."""


class SceneError(OpticapError):
    """A synthetic scene description that is invalid."""


class MarkerSetError(OpticapError):
    """A marker-set file that cannot be read, with the marker or segment at fault."""
