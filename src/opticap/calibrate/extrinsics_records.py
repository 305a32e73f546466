"""The records of the board calibration: observations, settings and results.

The inputs and outputs of :func:`opticap.calibrate.extrinsics.calibrate_extrinsics`
(see that module for the method). Conventions: ``x_cam = R_cam_from_world @ x_world +
t_cam_from_world``, metres.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from opticap.model.arrays import F8, I8
from opticap.model.rig import Rig

ViewId = Hashable


WorldChoice = Literal["floor", "upright"]


Pose = tuple[F8, F8]


@dataclass(frozen=True, eq=False)
class BoardObservation:
    """The corners of one board view seen by one camera.

    Attributes
    ----------
    camera_name : str
        The camera that saw the board.
    view : hashable (int or str)
        The board pose: the same ``view`` in several cameras is the same board
        pose at the same instant.
    ids : (N,) int64
        Corner ids (chessboard: ``j * columns + i``; ChArUco: OpenCV's ids).
    xy_px : (N, 2) float64
        Detected corners, distorted pixels (origin: centre of the top-left pixel).
    points_board : (N, 3) float64
        The same corners in the board frame, metres (``z = 0``).
    ambiguous : bool
        The detector could not tell the board from its half turn (a
        chessboard of even x even or odd x odd squares, or too little
        contrast): its ids may be those of the half-turned board. Such views
        are left out (reported) unless ``ExtrinsicsSettings.accept_ambiguous``.
    """

    camera_name: str
    view: ViewId
    ids: I8
    xy_px: F8
    points_board: F8
    ambiguous: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.camera_name, str) or not self.camera_name:
            raise ValueError(f"camera_name must be a non-empty string, got {self.camera_name!r}")
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        xy = np.asarray(self.xy_px, dtype=np.float64)
        pts = np.asarray(self.points_board, dtype=np.float64)
        n = ids.shape[0]
        if xy.shape != (n, 2) or pts.shape != (n, 3):
            raise ValueError(
                f"observation ({self.camera_name!r}, view {self.view!r}): expected ids (N,), "
                f"xy_px (N, 2), points_board (N, 3), got {ids.shape}, {xy.shape}, {pts.shape}"
            )
        if len(np.unique(ids)) != n:
            raise ValueError(
                f"observation ({self.camera_name!r}, view {self.view!r}): repeated corner ids"
            )
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "xy_px", xy)
        object.__setattr__(self, "points_board", pts)

    @property
    def n_corners(self) -> int:
        """Number of corners."""
        return int(self.ids.shape[0])

    @classmethod
    def from_detection(cls, camera_name: str, view: ViewId, detection: Any) -> BoardObservation:
        """From a detector's result with ``ids``, ``xy_px`` and ``object_points``.

        Works with :class:`opticap.calibrate.detect.BoardDetection`; its
        ``orientation`` ``"ambiguous"`` (a chessboard whose half turn looks the
        same) marks the observation ``ambiguous``.
        """
        return cls(
            camera_name,
            view,
            np.asarray(detection.ids),
            np.asarray(detection.xy_px),
            np.asarray(detection.object_points),
            ambiguous=getattr(detection, "orientation", "ids") == "ambiguous",
        )

    @classmethod
    def from_truth(cls, view: ViewId, truth: Any) -> BoardObservation:
        """The visible corners of a synthetic :class:`opticap.synth.boards.BoardTruth`."""
        visible = np.asarray(truth.visible, dtype=bool)
        return cls(
            truth.camera_name,
            view,
            np.asarray(truth.ids)[visible],
            np.asarray(truth.xy_px)[visible],
            np.asarray(truth.points_board)[visible],
        )


@dataclass(frozen=True)
class ExtrinsicsSettings:
    """Parameters of :func:`calibrate_extrinsics`.

    Attributes
    ----------
    min_corners : int
        Fewest corners for a board pose (at least 4).
    min_spread : float
        Smallest ratio of the second to the first singular value of the
        centred board points: rejects corners (nearly) on one line.
    max_pnp_rms_px : float
        Largest reprojection RMS of a single-camera board pose, px.
    weak_link_views : int
        A camera whose best link to the rest shares fewer views is reported
        weak (unless no camera has a better link, as with one board view seen
        by all).
    bundle : bool
        Run the bundle adjustment (``False``: the chain initialisation only).
    loss : str
        Robust loss of a corner's reprojection error, SciPy's definitions:
        ``"linear"``, ``"huber"``, ``"soft_l1"``, ``"cauchy"``.
    f_scale_px : float
        Residual scale of the robust loss, px.
    outlier_factor : float
        A view of a camera whose RMS after the bundle adjustment exceeds this
        many times the median view RMS (and ``outlier_min_px``) is dropped and
        the fit redone.
    outlier_min_px : float
        Views with an RMS below this are never dropped, px.
    max_iterations : int
        Most iterations of the bundle adjustment.
    accept_ambiguous : bool
        Use observations marked ``ambiguous`` as they are (only safe when every
        camera's detector orders the corners the same way, e.g. one camera).
    """

    min_corners: int = 6
    min_spread: float = 0.05
    max_pnp_rms_px: float = 3.0
    weak_link_views: int = 3
    bundle: bool = True
    loss: str = "soft_l1"
    f_scale_px: float = 1.0
    outlier_factor: float = 5.0
    outlier_min_px: float = 1.0
    max_iterations: int = 100
    accept_ambiguous: bool = False

    def __post_init__(self) -> None:
        if self.min_corners < 4:
            raise ValueError(f"min_corners must be at least 4, got {self.min_corners}")
        if self.loss not in ("linear", "huber", "soft_l1", "cauchy"):
            raise ValueError(f"unknown loss {self.loss!r}")
        for name in ("max_pnp_rms_px", "f_scale_px", "outlier_factor"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class RejectedView:
    """A (camera, view) observation left out, and why."""

    camera_name: str
    view: ViewId
    reason: str


@dataclass(frozen=True)
class CameraLink:
    """An edge of the camera graph: two cameras that saw the same board views.

    Attributes
    ----------
    a, b : str
        Camera names (``a`` before ``b`` in the rig order).
    n_views : int
        Board views both saw (with a usable pose).
    n_corners : int
        Sum over those views of the corners both saw.
    in_tree : bool
        Whether the link is on the maximum spanning tree used to initialise.
    """

    a: str
    b: str
    n_views: int
    n_corners: int
    in_tree: bool = False


@dataclass(frozen=True, eq=False)
class BoardPose:
    """A board view's pose in a camera (``x_cam = R @ x_board + t``) and its fit."""

    R_cam_from_board: F8
    t_cam_from_board: F8
    rms_px: float


@dataclass(frozen=True, eq=False)
class ExtrinsicsResult:
    """What :func:`calibrate_extrinsics` found.

    Attributes
    ----------
    rig : Rig
        The cameras posed in the world (``rig.world`` says how it was defined;
        ``rig.metadata["calibration"]`` holds the figures below, TOML-ready).
    rms_px : mapping str -> float
        Per camera reprojection RMS of its board corners after the fit, px
        (NaN for a camera without any kept view).
    rms_px_initial : mapping str -> float
        The same before the bundle adjustment (chain initialisation).
    n_views : mapping str -> int
        Views kept per camera.
    links : tuple of CameraLink
        The camera graph.
    tree : tuple of (str, str)
        ``(parent, child)`` edges of the spanning tree, from the reference camera.
    reference_camera : str
        The root of the tree.
    weak_cameras : tuple of str
        Cameras whose best link shares fewer than ``weak_link_views`` views
        (while another camera's best link shares more).
    world_view : hashable
        The view whose board defined the world.
    board_poses_world : mapping view -> (R_world_from_board (3, 3), t_world_from_board (3,))
        Every kept view's board pose in the world, metres.
    rejected : tuple of RejectedView
        Observations left out (bad pose, outlier after the fit).
    bundle_message : str
        How the bundle adjustment ended ("" without one).
    """

    rig: Rig
    rms_px: Mapping[str, float]
    rms_px_initial: Mapping[str, float]
    n_views: Mapping[str, int]
    links: tuple[CameraLink, ...]
    tree: tuple[tuple[str, str], ...]
    reference_camera: str
    weak_cameras: tuple[str, ...]
    world_view: ViewId
    board_poses_world: Mapping[ViewId, tuple[F8, F8]]
    rejected: tuple[RejectedView, ...] = field(default=())
    bundle_message: str = ""
