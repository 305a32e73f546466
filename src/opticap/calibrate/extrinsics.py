"""Extrinsics and the world frame from calibration boards seen by N cameras (the board method).

Each camera sees the board in some *views*; a view id names one board pose at
one instant, so the same view id in several cameras means those cameras saw
the same board pose at the same time. The method:

1. Per camera and view, the board pose by ``cv2.solvePnP`` (IPPE on the
   undistorted corners, refined by Levenberg-Marquardt); poses with too few
   corners, corners on a line, or a large reprojection error are rejected and
   reported.
2. A graph of cameras linked by shared views (edge weight: number of shared
   views, then number of shared corners). A disconnected graph is refused with
   a :class:`~opticap.calibrate.errors.CalibrationError` naming the groups.
3. Each camera is initialised through its best-connected chain from a
   reference camera (a maximum spanning tree of the graph).
4. One bundle adjustment of every board observation (camera poses and board
   poses; intrinsics fixed): Levenberg-Marquardt on the normal equations of
   the sparse Jacobian, with a robust loss (SciPy's loss definitions); views
   whose residual stays far above the rest are dropped, reported, and the fit
   redone.
5. The world from one board view (``world_view``): by default the board lying
   on the floor (``world="floor"``: z up, floor z = 0, board x along world +x,
   board y along world -y, i.e. ``R_world_from_board =
   opticap.synth.boards.R_WORLD_FROM_FLOOR_BOARD``), or the seed's upright board
   (``world="upright"``: x, y along the board, z from the board towards the
   cameras; the same matrix, with up along world +y).

The half-turn ambiguity of a board is resolved by the corner ids that come with
the observations (ChArUco ids; for a chessboard, the detector's resolution from
the colour of the corner square): a board turned by a half turn defines a world
turned with it, never a silently flipped one.

Conventions: ``x_cam = R_cam_from_world @ x_world + t_cam_from_world``, metres,
board frames as in ``docs/conventions.md`` ("Calibration boards").
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from numpy.typing import ArrayLike, NDArray

from opticap.calibrate.bundle import rotations_from_rodrigues
from opticap.calibrate.errors import CalibrationError
from opticap.model.camera import Camera, rodrigues
from opticap.model.geometry import rotation_from_rodrigues
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD as R_WORLD_FROM_BOARD
from opticap.model.rig import Rig, WorldFrame

__all__ = [
    "R_WORLD_FROM_BOARD",
    "BoardObservation",
    "BoardPose",
    "CameraLink",
    "ExtrinsicsResult",
    "ExtrinsicsSettings",
    "RejectedView",
    "board_poses_pnp",
    "calibrate_extrinsics",
    "camera_links",
    "spanning_tree",
]

logger = logging.getLogger(__name__)


#: Central-difference step of the Jacobian (radians and metres).
_JAC_STEP = 1e-7

ViewId = Hashable
WorldChoice = Literal["floor", "upright"]
ProgressCallback = Callable[[str, float], None]


# ---------------------------------------------------------------------- data types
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
    ids: NDArray[np.int64]
    xy_px: NDArray[np.float64]
    points_board: NDArray[np.float64]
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

    R_cam_from_board: NDArray[np.float64]
    t_cam_from_board: NDArray[np.float64]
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
    board_poses_world: Mapping[ViewId, tuple[NDArray[np.float64], NDArray[np.float64]]]
    rejected: tuple[RejectedView, ...] = field(default=())
    bundle_message: str = ""


# ---------------------------------------------------------------------- small geometry
def _mean_rotation(rotations: Sequence[NDArray[np.float64]], weights: Sequence[float]) -> Any:
    """Chordal L2 mean of rotations: the rotation nearest to their weighted sum."""
    M = np.sum([w * R for R, w in zip(rotations, weights, strict=True)], axis=0)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return U @ D @ Vt


def _compose(
    R_ab: NDArray[np.float64], t_ab: NDArray[np.float64], R_bc: NDArray[np.float64], t_bc: Any
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``T_a_from_c = T_a_from_b @ T_b_from_c``."""
    return R_ab @ R_bc, R_ab @ t_bc + t_ab


def _invert(R: NDArray[np.float64], t: NDArray[np.float64]) -> tuple[Any, Any]:
    return R.T, -R.T @ t


def _project_cam(camera: Camera, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
    """Camera-frame points to distorted pixels; points not in front are pushed to z = 1e-6."""
    z = np.maximum(points_cam[:, 2], 1e-6)
    return camera.distort(points_cam[:, :2] / z[:, None])


# ---------------------------------------------------------------------- single-camera poses
def _pose_one(
    camera: Camera, obs: BoardObservation, settings: ExtrinsicsSettings
) -> BoardPose | str:
    """The board pose of one observation, or why there is none."""
    if obs.ambiguous and not settings.accept_ambiguous:
        return (
            "board orientation ambiguous under a half turn (a chessboard of even x even "
            "or odd x odd squares?): use a ChArUco board or a chessboard with an odd "
            "number of squares one way and an even number the other"
        )
    xy_norm = camera.undistort(obs.xy_px)
    ok = np.all(np.isfinite(xy_norm), axis=1) & np.all(np.isfinite(obs.points_board), axis=1)
    n = int(np.count_nonzero(ok))
    if n < settings.min_corners:
        return f"{n} usable corners (fewer than {settings.min_corners})"
    pts = obs.points_board[ok]
    img = xy_norm[ok]
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 0 or sv[1] / sv[0] < settings.min_spread:
        return "corners on (nearly) one line"
    planar = sv[2] <= 1e-9 * max(sv[0], 1e-12) and np.max(np.abs(pts[:, 2])) < 1e-9
    obj = np.ascontiguousarray(pts, dtype=np.float64)
    im = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 1, 2)
    eye = np.eye(3)
    flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
    try:
        n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, im, eye, None, flags=flags)
    except cv2.error as exc:
        return f"solvePnP failed ({str(exc).strip().splitlines()[-1]})"
    best: BoardPose | None = None
    for k in range(int(n_sol)):
        rvec, tvec = cv2.solvePnPRefineLM(obj, im, eye, None, rvecs[k].copy(), tvecs[k].copy())
        R = rotation_from_rodrigues(np.asarray(rvec).reshape(3))
        t = np.asarray(tvec, dtype=np.float64).reshape(3)
        points_cam = pts @ R.T + t
        if np.any(points_cam[:, 2] <= 0):
            continue
        err = _project_cam(camera, points_cam) - obs.xy_px[ok]
        rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
        if best is None or rms < best.rms_px:
            best = BoardPose(R, t, rms)
    if best is None:
        return "no board pose in front of the camera"
    if not best.rms_px <= settings.max_pnp_rms_px:
        return (
            f"board pose reprojects with {best.rms_px:.2f} px RMS "
            f"(over {settings.max_pnp_rms_px:g} px)"
        )
    return best


def board_poses_pnp(
    intrinsics: Mapping[str, Camera],
    observations: Iterable[BoardObservation],
    settings: ExtrinsicsSettings | None = None,
) -> tuple[dict[tuple[str, ViewId], BoardPose], list[RejectedView]]:
    """Per camera and view, the board pose from its own corners (``cv2.solvePnP``).

    Parameters
    ----------
    intrinsics : mapping str -> Camera
        Each camera's intrinsics and distortion (its pose is not used).
    observations : iterable of BoardObservation
    settings : ExtrinsicsSettings, optional

    Returns
    -------
    poses : dict (camera name, view) -> BoardPose
        ``R_cam_from_board``, ``t_cam_from_board`` (metres) and reprojection RMS (px).
    rejected : list of RejectedView
        Observations without a usable pose, with the reason.
    """
    settings = settings if settings is not None else ExtrinsicsSettings()
    poses: dict[tuple[str, ViewId], BoardPose] = {}
    rejected: list[RejectedView] = []
    for obs in observations:
        result = _pose_one(intrinsics[obs.camera_name], obs, settings)
        if isinstance(result, str):
            rejected.append(RejectedView(obs.camera_name, obs.view, result))
        else:
            poses[(obs.camera_name, obs.view)] = result
    return poses, rejected


# ---------------------------------------------------------------------- the camera graph
def camera_links(
    names: Sequence[str], views_by_camera: Mapping[str, Mapping[ViewId, int]]
) -> list[CameraLink]:
    """Edges between cameras that saw the same views.

    Parameters
    ----------
    names : sequence of str
        Cameras in rig order (edges are ``(a, b)`` with ``a`` first).
    views_by_camera : mapping str -> (mapping view -> number of corners)

    Returns
    -------
    list of CameraLink, for every pair sharing at least one view, ``in_tree`` False.
    """
    links = []
    for i, a in enumerate(names):
        va = views_by_camera.get(a, {})
        for b in names[i + 1 :]:
            vb = views_by_camera.get(b, {})
            shared = [v for v in va if v in vb]
            if shared:
                corners = sum(min(va[v], vb[v]) for v in shared)
                links.append(CameraLink(a, b, len(shared), corners))
    return links


def _components(names: Sequence[str], links: Sequence[CameraLink]) -> list[list[str]]:
    """Connected groups of cameras, each in rig order, groups ordered by their first camera."""
    index = {n: i for i, n in enumerate(names)}
    a = [index[e.a] for e in links]
    b = [index[e.b] for e in links]
    graph = scipy.sparse.coo_matrix((np.ones(len(links)), (a, b)), shape=(len(names),) * 2)
    _, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    groups: dict[int, list[str]] = {}
    for n, k in zip(names, label.tolist(), strict=True):
        groups.setdefault(k, []).append(n)
    return list(groups.values())


def spanning_tree(
    names: Sequence[str], links: Sequence[CameraLink], root: str
) -> list[tuple[str, str]]:
    """The maximum spanning tree of the camera graph, as ``(parent, child)`` from ``root``.

    Edges weigh ``(n_views, n_corners)``, compared in that order; ties keep the
    rig order, so the tree is deterministic. Only the root's group is spanned.
    """
    order = {n: i for i, n in enumerate(names)}
    ranked = sorted(links, key=lambda e: (-e.n_views, -e.n_corners, order[e.a], order[e.b]))
    parent = {n: n for n in names}

    def find(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    adjacency: dict[str, list[str]] = {n: [] for n in names}
    for link in ranked:
        ra, rb = find(link.a), find(link.b)
        if ra != rb:
            parent[rb] = ra
            adjacency[link.a].append(link.b)
            adjacency[link.b].append(link.a)
    edges: list[tuple[str, str]] = []
    seen = {root}
    queue = [root]
    while queue:
        node = queue.pop(0)
        for nb in sorted(adjacency[node], key=order.__getitem__):
            if nb not in seen:
                seen.add(nb)
                edges.append((node, nb))
                queue.append(nb)
    return edges


# ---------------------------------------------------------------------- bundle adjustment
@dataclass(frozen=True, eq=False)
class _Problem:
    """Flattened observations of the bundle adjustment (row r: one corner)."""

    cameras: tuple[Camera, ...]
    ref: int
    n_views: int
    cam_idx: NDArray[np.intp]
    view_idx: NDArray[np.intp]
    points_board: NDArray[np.float64]
    xy_px: NDArray[np.float64]

    @property
    def n_cam_params(self) -> int:
        return 6 * (len(self.cameras) - 1)

    def cam_slot(self, c: int) -> int:
        """Index of camera ``c`` among the free cameras (-1 for the reference)."""
        if c == self.ref:
            return -1
        return c if c < self.ref else c - 1


def _pack(
    problem: _Problem,
    cam_poses: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
    view_poses: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
) -> NDArray[np.float64]:
    parts: list[NDArray[np.float64]] = []
    for c, (R, t) in enumerate(cam_poses):
        if c != problem.ref:
            parts += [rodrigues(R), t]
    for R, t in view_poses:
        parts += [rodrigues(R), t]
    return np.concatenate(parts) if parts else np.zeros(0)


def _unpack(
    problem: _Problem, x: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Camera rotations (C, 3, 3), translations (C, 3); view rotations (V, 3, 3), translations."""
    n_cam = len(problem.cameras)
    free = x[: problem.n_cam_params].reshape(-1, 6)
    rc = np.zeros((n_cam, 3))
    tc = np.zeros((n_cam, 3))
    mask = np.arange(n_cam) != problem.ref
    rc[mask] = free[:, :3]
    tc[mask] = free[:, 3:]
    views = x[problem.n_cam_params :].reshape(-1, 6)
    return (
        rotations_from_rodrigues(rc),
        tc,
        rotations_from_rodrigues(views[:, :3]),
        views[:, 3:].copy(),
    )


def _residuals(problem: _Problem, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """(2 N,) pixel residuals, projected minus observed, corner by corner."""
    Rc, tc, Rv, tv = _unpack(problem, x)
    v, c = problem.view_idx, problem.cam_idx
    X_ref = np.einsum("nij,nj->ni", Rv[v], problem.points_board) + tv[v]
    X_cam = np.einsum("nij,nj->ni", Rc[c], X_ref) + tc[c]
    projected = np.empty_like(problem.xy_px)
    for k, cam in enumerate(problem.cameras):
        rows = c == k
        if np.any(rows):
            projected[rows] = _project_cam(cam, X_cam[rows])
    return np.asarray((projected - problem.xy_px).reshape(-1))


def _jacobian(problem: _Problem, x: NDArray[np.float64]) -> scipy.sparse.csr_matrix:
    """The residual Jacobian by central differences, 24 residual evaluations in all.

    Each residual depends on one camera and one view, so the k-th parameter of
    every camera (of every view) can be perturbed at once.
    """
    n = problem.cam_idx.shape[0]
    rows_obs = np.repeat(np.arange(n), 2)
    rows = np.arange(2 * n)
    slots = np.array([problem.cam_slot(int(c)) for c in range(len(problem.cameras))])
    slot = slots[problem.cam_idx][rows_obs]
    free = slot >= 0
    view = problem.view_idx[rows_obs]
    r_list, c_list, d_list = [], [], []
    n_free = len(problem.cameras) - 1
    for k in range(6):
        for is_cam in (True, False):
            if is_cam:
                if n_free == 0:
                    continue
                cols = 6 * np.arange(n_free) + k
            else:
                cols = problem.n_cam_params + 6 * np.arange(problem.n_views) + k
            step = np.zeros_like(x)
            step[cols] = _JAC_STEP
            diff = (_residuals(problem, x + step) - _residuals(problem, x - step)) / (2 * _JAC_STEP)
            if is_cam:
                r_list.append(rows[free])
                c_list.append(6 * slot[free] + k)
                d_list.append(diff[free])
            else:
                r_list.append(rows)
                c_list.append(problem.n_cam_params + 6 * view + k)
                d_list.append(diff)
    n_params = problem.n_cam_params + 6 * problem.n_views
    return scipy.sparse.csr_matrix(
        (np.concatenate(d_list), (np.concatenate(r_list), np.concatenate(c_list))),
        shape=(2 * n, n_params),
    )


def _robust_weights(squared: NDArray[np.float64], loss: str) -> NDArray[np.float64]:
    """``rho'(s)`` of a robust loss at ``s = |r|^2 / f^2`` (SciPy's definitions)."""
    if loss == "linear":
        return np.ones_like(squared)
    if loss == "soft_l1":
        return np.asarray(1.0 / np.sqrt(1.0 + squared))
    if loss == "huber":
        return np.asarray(np.where(squared <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(squared, 1.0))))
    return np.asarray(1.0 / (1.0 + squared))  # cauchy


def _robust_cost(residuals: NDArray[np.float64], settings: ExtrinsicsSettings) -> float:
    """``0.5 f^2 sum rho(|r_i|^2 / f^2)`` over corners ``i`` (both pixel axes together)."""
    f2 = settings.f_scale_px**2
    s = np.sum(residuals.reshape(-1, 2) ** 2, axis=1) / f2
    if settings.loss == "linear":
        rho = s
    elif settings.loss == "soft_l1":
        rho = 2.0 * (np.sqrt(1.0 + s) - 1.0)
    elif settings.loss == "huber":
        rho = np.where(s <= 1.0, s, 2.0 * np.sqrt(s) - 1.0)
    else:
        rho = np.log1p(s)
    return float(0.5 * f2 * np.sum(rho))


def _solve_schur(
    M: NDArray[np.float64], g: NDArray[np.float64], n_cam: int, n_views: int
) -> NDArray[np.float64]:
    """Solve ``M x = g`` through the Schur complement of the block-diagonal view part.

    ``M`` is ``[[A_cc, A_cv], [A_vc, A_vv]]`` with ``A_vv`` made of ``n_views``
    independent 6 x 6 blocks (a board pose touches no other board pose), so
    only the small camera system ``6 (C - 1)`` is solved densely.
    """
    blocks = M[n_cam:, n_cam:].reshape(n_views, 6, n_views, 6)
    A_vv = blocks[np.arange(n_views), :, np.arange(n_views), :]
    inv_vv = np.linalg.inv(A_vv)
    g_v = g[n_cam:].reshape(n_views, 6)
    if n_cam == 0:
        return np.asarray(np.einsum("kij,kj->ki", inv_vv, g_v).reshape(-1))
    A_cv = M[:n_cam, n_cam:].reshape(n_cam, n_views, 6)
    W = np.einsum("ckj,kji->cki", A_cv, inv_vv)  # A_cv A_vv^-1, per view
    S = M[:n_cam, :n_cam] - np.einsum("cki,dki->cd", W, A_cv)
    rhs = g[:n_cam] - np.einsum("cki,ki->c", W, g_v)
    x_c = np.linalg.solve(S, rhs)
    x_v = np.einsum("kij,kj->ki", inv_vv, g_v - np.einsum("cki,c->ki", A_cv, x_c))
    return np.concatenate([x_c, x_v.reshape(-1)])


def _levenberg_marquardt(
    problem: _Problem, x0: NDArray[np.float64], settings: ExtrinsicsSettings
) -> tuple[NDArray[np.float64], str]:
    """Minimise the robust reprojection cost: Levenberg-Marquardt on the normal equations.

    Each corner's two residuals are weighted by ``rho'`` of the robust loss
    (iteratively reweighted least squares); the damped normal equations
    ``(J^T W J + lambda diag) dx = -J^T W r`` are small (6 parameters per
    camera and per view) and solved directly. (SciPy's ``least_squares`` with
    a dense trust-region step does an SVD of the whole Jacobian every
    iteration, slow on a busy machine; its LSMR step needs 5-10 times the
    evaluations here.)
    """
    x = x0.copy()
    r = _residuals(problem, x)
    cost = _robust_cost(r, settings)
    lam = 1e-3
    f2 = settings.f_scale_px**2
    evaluations = 1
    for iteration in range(settings.max_iterations):
        J = _jacobian(problem, x)
        evaluations += 24
        w = _robust_weights(np.sum(r.reshape(-1, 2) ** 2, axis=1) / f2, settings.loss)
        W = scipy.sparse.diags(np.repeat(w, 2))
        JW = (W @ J).tocsr()
        A = np.asarray((J.T @ JW).toarray())
        g = np.asarray(JW.T @ r).reshape(-1)
        diag = np.diag(A).copy()
        floor = 1e-12 * max(float(diag.max()) if diag.size else 1.0, 1e-300)
        improved = False
        while lam < 1e12:
            M = A + np.diag(lam * np.maximum(diag, floor) + floor)
            try:
                step = -_solve_schur(M, g, problem.n_cam_params, problem.n_views)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            x_new = x + step
            r_new = _residuals(problem, x_new)
            evaluations += 1
            cost_new = _robust_cost(r_new, settings)
            if cost_new < cost:
                small_step = np.linalg.norm(step) <= 1e-12 * (np.linalg.norm(x) + 1e-12)
                converged = cost - cost_new <= 1e-12 * cost or small_step
                x, r, cost = x_new, r_new, cost_new
                lam = max(lam / 3.0, 1e-12)
                improved = True
                if converged:
                    return x, (
                        f"converged after {iteration + 1} iterations "
                        f"({evaluations} evaluations), cost {cost:.6g}"
                    )
                break
            lam *= 4.0
        if not improved:
            return x, (
                f"converged after {iteration + 1} iterations ({evaluations} evaluations): "
                f"no step lowers the cost {cost:.6g}"
            )
    return x, f"stopped after {settings.max_iterations} iterations, cost {cost:.6g}"


def _per_observation_rms(
    problem: _Problem, residuals: NDArray[np.float64]
) -> dict[tuple[int, int], float]:
    sq = np.sum(residuals.reshape(-1, 2) ** 2, axis=1)
    out: dict[tuple[int, int], float] = {}
    keys = problem.cam_idx * max(problem.n_views, 1) + problem.view_idx
    for key in np.unique(keys):
        rows = keys == key
        c, v = divmod(int(key), max(problem.n_views, 1))
        out[(c, v)] = float(np.sqrt(np.mean(sq[rows])))
    return out


def _per_camera_rms(problem: _Problem, residuals: NDArray[np.float64]) -> list[float]:
    sq = np.sum(residuals.reshape(-1, 2) ** 2, axis=1)
    out = []
    for k in range(len(problem.cameras)):
        rows = problem.cam_idx == k
        out.append(float(np.sqrt(np.mean(sq[rows]))) if np.any(rows) else math.nan)
    return out


# ---------------------------------------------------------------------- the driver
def _check_inputs(
    intrinsics: Mapping[str, Camera] | Rig, observations: Iterable[BoardObservation]
) -> tuple[dict[str, Camera], list[BoardObservation]]:
    if isinstance(intrinsics, Rig):
        cams = {cam.name: cam for cam in intrinsics}
    elif isinstance(intrinsics, Mapping):
        cams = {}
        for name, cam in intrinsics.items():
            if not isinstance(cam, Camera):
                raise TypeError(f"intrinsics[{name!r}] must be a Camera, got {type(cam).__name__}")
            if cam.name != name:
                raise ValueError(f"intrinsics[{name!r}] is camera {cam.name!r}: names differ")
            cams[name] = cam
    else:
        raise TypeError(f"intrinsics must be a Rig or a mapping of Camera, got {intrinsics!r}")
    if not cams:
        raise CalibrationError("no cameras given to calibrate")
    obs_list = list(observations)
    seen: set[tuple[str, ViewId]] = set()
    for obs in obs_list:
        if not isinstance(obs, BoardObservation):
            raise TypeError(f"observations must be BoardObservation, got {type(obs).__name__}")
        if obs.camera_name not in cams:
            raise CalibrationError(
                f"board observation of camera {obs.camera_name!r}, which has no intrinsics "
                f"(cameras: {list(cams)})"
            )
        key = (obs.camera_name, obs.view)
        if key in seen:
            raise CalibrationError(
                f"camera {obs.camera_name!r} has two observations of view {obs.view!r}"
            )
        seen.add(key)
    return cams, obs_list


def _disconnected_message(groups: Sequence[Sequence[str]]) -> str:
    listed = " and ".join("[" + ", ".join(g) + "]" for g in groups)
    hint = f"{groups[0][-1]!r} and {groups[1][0]!r}"
    return (
        f"the cameras fall into {len(groups)} groups that share no usable board view: "
        f"{listed}; record a board seen by cameras of different groups at the same time "
        f"(e.g. by {hint} together)"
    )


def _choose_world_view(
    view_order: Sequence[ViewId], views_by_camera: Mapping[str, Mapping[ViewId, int]]
) -> ViewId:
    """The view seen by the most cameras, then with the most corners, then the first."""
    best: tuple[int, int, int] | None = None
    chosen: ViewId = view_order[0]
    for k, view in enumerate(view_order):
        counts = [vc[view] for vc in views_by_camera.values() if view in vc]
        key = (len(counts), sum(counts), -k)
        if best is None or key > best:
            best, chosen = key, view
    return chosen


@dataclass(frozen=True, eq=False)
class _Views:
    """The board views with a usable single-camera pose (:func:`_usable_views`)."""

    poses: dict[tuple[str, ViewId], BoardPose]
    rejected: list[RejectedView]
    by_key: dict[tuple[str, ViewId], BoardObservation]
    order: list[ViewId]  # views in the order first given

    def corners(self, names: Sequence[str], keys: Iterable[tuple[str, ViewId]]) -> ViewsByCamera:
        """Per camera, its views among ``keys`` (in their order) and their corner counts."""
        out: ViewsByCamera = {n: {} for n in names}
        for n, v in keys:
            out[n][v] = self.by_key[(n, v)].n_corners
        return out


ViewsByCamera = dict[str, dict[ViewId, int]]


def _usable_views(
    cams: Mapping[str, Camera], obs_list: Sequence[BoardObservation], settings: ExtrinsicsSettings
) -> _Views:
    """Stage 1: every view's board pose in each camera alone; refuses a take without any."""
    poses, rejected = board_poses_pnp(cams, obs_list, settings)
    for r in rejected:
        logger.info("camera %r view %r left out: %s", r.camera_name, r.view, r.reason)
    by_key = {(o.camera_name, o.view): o for o in obs_list}
    order: list[ViewId] = []
    seen: set[ViewId] = set()
    for o in obs_list:
        if (o.camera_name, o.view) in poses and o.view not in seen:
            seen.add(o.view)
            order.append(o.view)
    if not order:
        example = (
            f" (e.g. camera {rejected[0].camera_name!r}: {rejected[0].reason})" if rejected else ""
        )
        raise CalibrationError("no usable board view in any camera" + example)
    return _Views(poses, rejected, by_key, order)


def _world_view(world_view: ViewId | None, views: _Views, vbc: ViewsByCamera) -> ViewId:
    """The view whose board defines the world: the one asked for, else the best seen."""
    if world_view is None:
        return _choose_world_view(views.order, vbc)
    if world_view not in views.order:
        why = [f"{r.camera_name}: {r.reason}" for r in views.rejected if r.view == world_view]
        raise CalibrationError(
            f"world view {world_view!r} has no usable board pose in any camera"
            + (f" ({'; '.join(why)})" if why else " (no camera saw it)")
        )
    return world_view


def _reference_camera(
    reference: str | None, world_cams: Sequence[str], links: Sequence[CameraLink],
    names: Sequence[str],
) -> str:  # fmt: skip
    """The spanning tree's root: the one asked for, else the best connected camera that
    saw the world view (most shared views, then corners, then rig order)."""
    if reference is not None:
        if reference not in names:
            raise ValueError(f"reference_camera {reference!r} is not among {list(names)}")
        return reference
    degree = {
        n: (
            sum(e.n_views for e in links if n in (e.a, e.b)),
            sum(e.n_corners for e in links if n in (e.a, e.b)),
        )
        for n in names
    }
    return max(world_cams, key=lambda n: (degree[n], -list(names).index(n)))


Pose = tuple[NDArray[np.float64], NDArray[np.float64]]


def _chained_poses(
    names: Sequence[str], tree: Sequence[tuple[str, str]], reference: str, views: _Views,
    vbc: ViewsByCamera,
) -> tuple[dict[str, Pose], list[Pose]]:  # fmt: skip
    """Stage 2: the cameras' poses chained along the tree (``T_cam_from_ref``, each child
    from the weighted mean of its parent's shared views), then every board view's pose
    in the reference frame (``T_ref_from_board``, the mean over the cameras that saw it)."""
    poses = views.poses
    cam_pose: dict[str, Pose] = {reference: (np.eye(3), np.zeros(3))}
    for parent, child in tree:
        shared = [v for v in vbc[parent] if v in vbc[child]]
        Rs, ts, ws = [], [], []
        for v in shared:
            pp, pc = poses[(parent, v)], poses[(child, v)]
            R_cp, t_cp = _compose(
                pc.R_cam_from_board,
                pc.t_cam_from_board,
                *_invert(pp.R_cam_from_board, pp.t_cam_from_board),
            )
            Rs.append(R_cp)
            ts.append(t_cp)
            ws.append(float(min(vbc[parent][v], vbc[child][v])))
        R_cp = _mean_rotation(Rs, ws)
        t_cp = np.average(np.array(ts), axis=0, weights=np.array(ws))
        cam_pose[child] = _compose(R_cp, t_cp, *cam_pose[parent])
    view_pose: list[Pose] = []
    for v in views.order:
        Rs, ts, ws = [], [], []
        for n in names:
            if v in vbc[n]:
                p = poses[(n, v)]
                R_rb, t_rb = _compose(
                    *_invert(*cam_pose[n]), p.R_cam_from_board, p.t_cam_from_board
                )
                Rs.append(R_rb)
                ts.append(t_rb)
                ws.append(float(vbc[n][v]))
        view_pose.append(
            (_mean_rotation(Rs, ws), np.average(np.array(ts), axis=0, weights=np.array(ws)))
        )
    return cam_pose, view_pose


def _problem(
    cams: Mapping[str, Camera], names: Sequence[str], reference: str, views: _Views,
    keys: set[tuple[str, ViewId]],
) -> _Problem:  # fmt: skip
    """The bundle adjustment's corners of the views ``keys``, camera by camera."""
    cam_rows, view_rows, pts_rows, xy_rows = [], [], [], []
    v_index = {v: k for k, v in enumerate(views.order)}
    for c, n in enumerate(names):
        for v in views.order:
            if (n, v) in keys:
                o = views.by_key[(n, v)]
                cam_rows.append(np.full(o.n_corners, c, dtype=np.intp))
                view_rows.append(np.full(o.n_corners, v_index[v], dtype=np.intp))
                pts_rows.append(o.points_board)
                xy_rows.append(o.xy_px)
    return _Problem(
        tuple(cams[n] for n in names),
        list(names).index(reference),
        len(views.order),
        np.concatenate(cam_rows),
        np.concatenate(view_rows),
        np.concatenate(pts_rows),
        np.concatenate(xy_rows),
    )


@dataclass(frozen=True, eq=False)
class _Adjusted:
    """What the bundle adjustment stage leaves (:func:`_adjust`)."""

    problem: _Problem
    x: NDArray[np.float64]
    kept: set[tuple[str, ViewId]]
    message: str
    rms_initial: list[float]
    rms_final: list[float]


def _adjust(
    cams: Mapping[str, Camera], names: Sequence[str], reference: str, views: _Views,
    start: NDArray[np.float64], world_view: ViewId, settings: ExtrinsicsSettings,
    report: Callable[[str, float], None],
) -> _Adjusted:  # fmt: skip
    """Stage 3: the bundle adjustment from ``start``; views far out of step with the fit
    (``outlier_factor`` times the median, at least ``outlier_min_px``) are dropped and
    the fit run once more, unless dropping them would disconnect the cameras or lose
    the world view or the reference. Dropped views join ``views.rejected``."""
    kept = set(views.poses)
    problem = _problem(cams, names, reference, views, kept)
    rms_initial = _per_camera_rms(problem, _residuals(problem, start))
    x = start
    message = ""
    if settings.bundle:
        for attempt in range(2):
            report("bundle adjustment", 0.4 + 0.3 * attempt)
            x, message = _levenberg_marquardt(problem, x, settings)
            logger.info("bundle adjustment of %d corners: %s", problem.cam_idx.shape[0], message)
            per_obs = _per_observation_rms(problem, _residuals(problem, x))
            median = float(np.median(list(per_obs.values())))
            limit = max(settings.outlier_factor * median, settings.outlier_min_px)
            outliers = {(names[c], views.order[v]): r for (c, v), r in per_obs.items() if r > limit}
            if attempt == 1 or not outliers:
                break
            candidate = kept - set(outliers)
            if (
                len(_components(names, camera_links(names, views.corners(names, candidate)))) > 1
                or not any((n, world_view) in candidate for n in names)
                or reference not in {n for n, _ in candidate}
            ):
                logger.warning(
                    "%d outlier views kept: dropping them would disconnect the cameras",
                    len(outliers),
                )
                break
            for (n, v), view_rms in sorted(outliers.items(), key=lambda kv: names.index(kv[0][0])):
                views.rejected.append(
                    RejectedView(
                        n,
                        v,
                        f"{view_rms:.2f} px RMS after the bundle adjustment (limit {limit:.2f} px)",
                    )
                )
                logger.warning(
                    "camera %r view %r dropped: %.2f px RMS after the fit", n, v, view_rms
                )
            kept = candidate
            # Keep the current estimate of the parameters as the new start.
            problem = _problem(cams, names, reference, views, kept)
    rms_final = _per_camera_rms(problem, _residuals(problem, x))
    return _Adjusted(problem, x, kept, message, rms_initial, rms_final)


def _in_world(
    cams: Mapping[str, Camera], names: Sequence[str], views: _Views, adjusted: _Adjusted,
    world_view: ViewId, origin: NDArray[np.float64],
) -> tuple[list[Camera], dict[ViewId, Pose]]:  # fmt: skip
    """Stage 4: the cameras and every board pose in the world of the world view's board
    (``R_world_from_board = diag(1, -1, -1)``, its point ``origin`` at the world origin)."""
    Rc, tc, Rv, tv = _unpack(adjusted.problem, adjusted.x)
    w = views.order.index(world_view)
    R_wb = R_WORLD_FROM_BOARD.copy()
    t_wb = -R_wb @ origin
    R_w_ref, t_w_ref = _compose(R_wb, t_wb, *_invert(Rv[w], tv[w]))
    R_ref_w, t_ref_w = _invert(R_w_ref, t_w_ref)
    posed = []
    for c, n in enumerate(names):
        R_cw, t_cw = _compose(Rc[c], tc[c], R_ref_w, t_ref_w)
        U, _, Vt = np.linalg.svd(R_cw)
        posed.append(cams[n].replace(R_cam_from_world=U @ Vt, t_cam_from_world=t_cw))
    board_world = {v: _compose(R_w_ref, t_w_ref, Rv[k], tv[k]) for k, v in enumerate(views.order)}
    return posed, board_world


def _weak_cameras(
    names: Sequence[str], kept_vbc: ViewsByCamera, settings: ExtrinsicsSettings
) -> tuple[str, ...]:
    """Cameras whose best link shares fewer views than asked while other cameras do
    better (a single board view seen by all cameras is the plain floor-board method)."""
    best_link = {n: 0 for n in names}
    for e in camera_links(names, kept_vbc):
        best_link[e.a] = max(best_link[e.a], e.n_views)
        best_link[e.b] = max(best_link[e.b], e.n_views)
    weak_below = min(settings.weak_link_views, max(best_link.values()))
    weak = tuple(n for n in names if len(names) > 1 and best_link[n] < weak_below)
    for n in weak:
        logger.warning(
            "camera %r is weakly connected: its best link shares %d board views "
            "(fewer than %d); record more views it shares with another camera",
            n,
            best_link[n],
            settings.weak_link_views,
        )
    return weak


@dataclass(frozen=True, eq=False)
class _Graph:
    """The camera graph of the usable views (:func:`_camera_graph`)."""

    vbc: ViewsByCamera
    world_view: ViewId
    world_cams: list[str]
    reference: str
    tree: list[tuple[str, str]]
    links: list[CameraLink]


def _camera_graph(
    names: Sequence[str], views: _Views, world_view: ViewId | None, reference_camera: str | None
) -> _Graph:
    """The cameras linked by the views they share (refused when not all connected), the
    world view, the reference camera and the maximum spanning tree from it."""
    vbc = views.corners(
        names, [(n, v) for v in views.order for n in names if (n, v) in views.poses]
    )
    links = camera_links(names, vbc)
    groups = _components(names, links)
    if len(groups) > 1:
        raise CalibrationError(_disconnected_message(groups))
    world_view = _world_view(world_view, views, vbc)
    world_cams = [n for n in names if world_view in vbc[n]]
    logger.info("world from view %r, seen by %s", world_view, world_cams)
    reference = _reference_camera(reference_camera, world_cams, links, names)
    tree = spanning_tree(names, links, reference)
    tree_set = {frozenset(e) for e in tree}
    links = [
        CameraLink(e.a, e.b, e.n_views, e.n_corners, frozenset((e.a, e.b)) in tree_set)
        for e in links
    ]
    return _Graph(vbc, world_view, world_cams, reference, tree, links)


def _calibration_record(
    world_view: ViewId, world_cams: Sequence[str], reference: str, rms: Mapping[str, float],
    n_views: Mapping[str, int], weak: Sequence[str], links: Sequence[CameraLink], views: _Views,
    adjusted: _Adjusted,
) -> dict[str, Any]:  # fmt: skip
    """The rig's ``metadata["calibration"]``: how the board calibration went."""
    return {
        "calibration": {
            "method": "board",
            "world_view": str(world_view),
            "world_view_cameras": list(world_cams),
            "reference_camera": reference,
            "rms_px": {n: float(v) for n, v in rms.items() if math.isfinite(v)},
            "n_views": dict(n_views),
            "weak_cameras": list(weak),
            "links": [
                {
                    "a": e.a,
                    "b": e.b,
                    "n_views": e.n_views,
                    "n_corners": e.n_corners,
                    "in_tree": e.in_tree,
                }
                for e in links
            ],
            "rejected_views": len(views.rejected),
            "bundle": adjusted.message,
        }
    }


def calibrate_extrinsics(
    intrinsics: Mapping[str, Camera] | Rig,
    observations: Iterable[BoardObservation],
    world: WorldChoice = "floor",
    world_view: ViewId | None = None,
    *,
    origin_board: ArrayLike = (0.0, 0.0, 0.0),
    reference_camera: str | None = None,
    settings: ExtrinsicsSettings | None = None,
    progress: ProgressCallback | None = None,
) -> ExtrinsicsResult:
    """Pose N cameras from board views, and define the world from one of them.

    In four stages: each view's board pose in each camera alone
    (:func:`board_poses_pnp`); the cameras chained along the maximum spanning
    tree of the camera graph (:func:`camera_links`, :func:`spanning_tree`); a
    bundle adjustment of every camera and board pose, with views out of step
    dropped; the world from the world view's board.

    Parameters
    ----------
    intrinsics : Rig or mapping str -> Camera
        Each camera's intrinsics and distortion (kept fixed); poses are ignored.
        The rig order of the result is this order.
    observations : iterable of BoardObservation
        Board corners per camera and view; the same view id in several cameras
        is the same board pose at the same instant.
    world : {"floor", "upright"}
        ``"floor"``: the world view's board lies face up on the floor: world z
        up, floor z = 0, world x along the board's x, world y along the board's
        -y. ``"upright"``: the seed's upright board: x, y along the board (y
        up, against the board's y), z from the board towards the cameras.
        Either way ``R_world_from_board = diag(1, -1, -1)``.
    world_view : hashable, optional
        The view whose board defines the world. Default: the view seen by the
        most cameras (then the most corners, then the first given).
    origin_board : (3,) float, metres
        The point of the world view's board (board frame) that becomes the
        world origin; default the board's origin (chessboard: first inner
        corner; ChArUco: outer corner of square (0, 0)). Pass the centre of the
        squares to match :func:`opticap.synth.boards.floor_board_pose`.
    reference_camera : str, optional
        The root of the spanning tree (its pose is held fixed in the bundle
        adjustment, which fixes the gauge). Default: of the cameras that saw the
        world view, the best connected.
    settings : ExtrinsicsSettings, optional
    progress : callable (stage: str, fraction: float), optional

    Returns
    -------
    ExtrinsicsResult

    Raises
    ------
    CalibrationError
        No usable board pose, the world view unusable, or cameras that share no
        view with the rest (the message names the groups of cameras).
    """
    settings = settings if settings is not None else ExtrinsicsSettings()
    if world not in ("floor", "upright"):
        raise ValueError(f"world must be 'floor' or 'upright', got {world!r}")
    origin = np.asarray(origin_board, dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise ValueError(f"origin_board must be a finite (3,) point, got {origin_board!r}")
    cams, obs_list = _check_inputs(intrinsics, observations)
    names = list(cams)

    def report(stage: str, fraction: float) -> None:
        if progress is not None:
            progress(stage, fraction)

    report("board poses", 0.0)
    views = _usable_views(cams, obs_list, settings)
    graph = _camera_graph(names, views, world_view, reference_camera)
    vbc, world_view, world_cams = graph.vbc, graph.world_view, graph.world_cams
    reference, tree, links = graph.reference, graph.tree, graph.links

    report("initialisation", 0.2)
    cam_pose, view_pose = _chained_poses(names, tree, reference, views, vbc)
    start = _pack(
        _problem(cams, names, reference, views, set(views.poses)),
        [cam_pose[n] for n in names],
        view_pose,
    )
    adjusted = _adjust(cams, names, reference, views, start, world_view, settings, report)

    report("world frame", 0.9)
    posed, board_world = _in_world(cams, names, views, adjusted, world_view, origin)
    kept_vbc = views.corners(names, adjusted.kept)
    weak = _weak_cameras(names, kept_vbc, settings)
    rms = {n: adjusted.rms_final[c] for c, n in enumerate(names)}
    rms0 = {n: adjusted.rms_initial[c] for c, n in enumerate(names)}
    n_views = {n: len(kept_vbc[n]) for n in names}
    frame = _world_frame(world, world_view, world_cams, origin)
    metadata = _calibration_record(
        world_view, world_cams, reference, rms, n_views, weak, links, views, adjusted
    )
    report("done", 1.0)
    return ExtrinsicsResult(
        rig=Rig(posed, frame, metadata),
        rms_px=rms,
        rms_px_initial=rms0,
        n_views=n_views,
        links=tuple(links),
        tree=tuple(tree),
        reference_camera=reference,
        weak_cameras=weak,
        world_view=world_view,
        board_poses_world=board_world,
        rejected=tuple(views.rejected),
        bundle_message=adjusted.message,
    )


def _world_frame(
    world: WorldChoice, view: ViewId, cams: Sequence[str], origin: NDArray[np.float64]
) -> WorldFrame:
    where = (
        f"the board of view {view!r} (seen by {', '.join(cams)}): origin at board point "
        f"({origin[0]:.4g}, {origin[1]:.4g}, {origin[2]:.4g}) m"
    )
    if world == "floor":
        return WorldFrame(
            definition="floor",
            up=(0.0, 0.0, 1.0),
            origin=where + "; floor z = 0, z up, x along the board's x, y along the board's -y",
        )
    return WorldFrame(
        definition="upright-board",
        up=(0.0, 1.0, 0.0),
        origin=where
        + "; x along the board's x, y up along the board's -y, z from the board to the cameras",
    )
