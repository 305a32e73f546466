"""A rig: an ordered set of named, calibrated cameras in one world frame.

Cameras are identified by name, never by list position. The order of a rig is
the order in which its cameras were given (and the order recorded in a rig
file's ``[metadata]``), and is only used for display and for column order in
tables that carry ``camera_names`` with them.

Epipolar geometry is in *ideal* pixels (see :mod:`opticap.model.camera`): undistort
first. ``rig.fundamental(a, b)`` is the matrix ``F_b_from_a`` with
``x_b^T F x_a = 0`` for homogeneous ideal pixels ``x_a`` of camera ``a`` and
``x_b`` of camera ``b`` of the same world point, so ``F @ x_a`` is the
epipolar line of ``x_a`` in camera ``b``. This is the seed's
``F = A2^-T [t]x R A1^-1`` with ``(R, t)`` the pose of camera ``b`` relative to
camera ``a`` (``x_b = R x_a + t`` in camera coordinates).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8
from opticap.model.camera import Camera
from opticap.model.geometry import skew

__all__ = ["R_WORLD_FROM_FLOOR_BOARD", "Rig", "WorldFrame"]

#: Orientation of a calibration board lying face up on the floor: board x along world
#: +x, board y along world -y, board z (into the printed face) down into the floor.
#: (OpenCV's board frame has y down the pattern; see docs/conventions.md.)
R_WORLD_FROM_FLOOR_BOARD: F8 = np.diag([1.0, -1.0, -1.0])
R_WORLD_FROM_FLOOR_BOARD.setflags(write=False)

WorldDefinition = Literal["floor", "upright-board", "wand", "vendor", "synthetic", "unknown"]


@dataclass(frozen=True)
class WorldFrame:
    """How the world frame of a rig was defined (recorded in the rig file).

    Attributes
    ----------
    definition : str
        ``"floor"`` (a board or wand L-frame on the floor: z up, floor z = 0;
        opticap's default), ``"upright-board"`` (the seed's: x, y along an upright
        board, z from the board towards the cameras), ``"wand"``, ``"vendor"``
        (taken over from another system), ``"synthetic"`` (a generated rig),
        ``"unknown"``.
    up : (3,) float
        Unit vector of "up" in world coordinates, ``(0, 0, 1)`` for z up.
    units : str
        Length unit of translations; always ``"m"`` inside opticap.
    origin : str
        Free text: where the origin is and which way the axes point.
    """

    definition: WorldDefinition = "unknown"
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    units: str = "m"
    origin: str = ""


@dataclass(frozen=True, eq=False)
class Rig:
    """Named cameras sharing one world frame.

    Parameters
    ----------
    cameras : iterable of Camera
        In the rig's order; names must be unique.
    world : WorldFrame
        How the world frame was defined.
    metadata : mapping
        Anything else worth keeping with the calibration (residuals, source).
    """

    cameras: tuple[Camera, ...]
    world: WorldFrame = field(default_factory=WorldFrame)
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __init__(
        self,
        cameras: Iterable[Camera],
        world: WorldFrame | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        cams = tuple(cameras)
        seen: set[str] = set()
        for cam in cams:
            if not isinstance(cam, Camera):
                raise TypeError(f"Rig takes Camera objects, got {type(cam).__name__}")
            if cam.name in seen:
                raise ValueError(f"duplicate camera name {cam.name!r}")
            seen.add(cam.name)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "world", world if world is not None else WorldFrame())
        object.__setattr__(self, "metadata", dict(metadata or {}))
        object.__setattr__(self, "_index", {cam.name: i for i, cam in enumerate(cams)})

    # ------------------------------------------------------------------ container
    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(cam.name for cam in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __contains__(self, name: object) -> bool:
        return name in self._index  # type: ignore[attr-defined]

    def __getitem__(self, name: str) -> Camera:
        try:
            return self.cameras[self._index[name]]  # type: ignore[attr-defined]
        except KeyError:
            raise KeyError(f"no camera {name!r} in the rig (cameras: {list(self.names)})") from None

    def index(self, name: str) -> int:
        """Position of a camera in the rig's order."""
        self[name]
        return int(self._index[name])  # type: ignore[attr-defined]

    def subset(self, names: Iterable[str]) -> Rig:
        """A rig of the named cameras, in the order given."""
        return Rig([self[n] for n in names], self.world, self.metadata)

    def replace_camera(self, camera: Camera) -> Rig:
        """A rig with the camera of the same name replaced."""
        self[camera.name]
        return Rig(
            [camera if c.name == camera.name else c for c in self.cameras],
            self.world,
            self.metadata,
        )

    # ------------------------------------------------------------------ epipolar geometry
    def relative_pose(self, a: str, b: str) -> tuple[F8, F8]:
        """Pose of camera ``b`` relative to camera ``a``: ``x_b = R @ x_a + t`` (camera frames)."""
        ca, cb = self[a], self[b]
        R = cb.R_cam_from_world @ ca.R_cam_from_world.T
        t = cb.t_cam_from_world - R @ ca.t_cam_from_world
        return R, t

    def essential(self, a: str, b: str) -> F8:
        """Essential matrix ``E_b_from_a = [t]x R`` on normalised coordinates."""
        R, t = self.relative_pose(a, b)
        return skew(t) @ R

    def fundamental(self, a: str, b: str) -> F8:
        """Fundamental matrix ``F_b_from_a`` on ideal pixels: ``x_b^T F x_a = 0``.

        ``F = K_b^-T [t]x R K_a^-1``, scaled to unit Frobenius norm.
        """
        ca, cb = self[a], self[b]
        F = np.linalg.inv(cb.K).T @ self.essential(a, b) @ np.linalg.inv(ca.K)
        return np.asarray(F / np.linalg.norm(F))

    def epipolar_lines(self, a: str, b: str, xy_ideal_px_a: ArrayLike) -> F8:
        """Epipolar lines in camera ``b`` of ideal pixels of camera ``a``.

        Returns
        -------
        lines : (N, 3) float64, ``(l0, l1, l2)`` with ``l0^2 + l1^2 = 1``, so that
            ``l0 * x + l1 * y + l2`` is the signed distance in pixels of an ideal
            pixel ``(x, y)`` of camera ``b`` from the line.
        """
        xy = np.asarray(xy_ideal_px_a, dtype=np.float64).reshape(-1, 2)
        h = np.column_stack([xy, np.ones(len(xy))])
        lines = h @ self.fundamental(a, b).T
        norm = np.hypot(lines[:, 0], lines[:, 1])
        return np.asarray(lines / norm[:, None])

    def epipole(self, a: str, b: str) -> F8:
        """(2,) where camera ``a``'s centre appears in camera ``b``, ideal pixels.

        Coordinates are huge (or infinite) when the centre lies nearly in camera
        ``b``'s focal plane, as for parallel cameras.
        """
        C_a = self[a].center_world
        X = self[b].R_cam_from_world @ C_a + self[b].t_cam_from_world
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = X[:2] / X[2]
        return self[b].ideal_px(xy)[0]

    def project(self, points_world: ArrayLike) -> F8:
        """Project world points into every camera: ``(C, N, 2)`` distorted pixels, rig order."""
        return np.stack([cam.project(points_world) for cam in self.cameras])

    def __repr__(self) -> str:
        return f"Rig({len(self)} cameras: {', '.join(self.names)}; world={self.world.definition})"
