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

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.board_bundle import (
    AdjustedViews,
    adjust_views,
    board_problem,
    pack_poses,
    unpack_poses,
)
from opticap.calibrate.board_pnp import board_poses_pnp, compose, invert, mean_rotation
from opticap.calibrate.camera_graph import (
    UsableViews,
    ViewsByCamera,
    build_camera_graph,
    camera_links,
    find_weak_cameras,
    spanning_tree,
    usable_views,
)
from opticap.calibrate.errors import CalibrationError
from opticap.calibrate.extrinsics_records import (
    BoardObservation,
    BoardPose,
    CameraLink,
    ExtrinsicsResult,
    ExtrinsicsSettings,
    Pose,
    RejectedView,
    ViewId,
    WorldChoice,
)
from opticap.model.arrays import F8
from opticap.model.camera import Camera
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD as R_WORLD_FROM_BOARD
from opticap.model.rig import Rig, WorldFrame
from opticap.progress import ProgressCallback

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


def _chained_poses(
    names: Sequence[str], tree: Sequence[tuple[str, str]], reference: str, views: UsableViews,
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
            R_cp, t_cp = compose(
                pc.R_cam_from_board,
                pc.t_cam_from_board,
                *invert(pp.R_cam_from_board, pp.t_cam_from_board),
            )
            Rs.append(R_cp)
            ts.append(t_cp)
            ws.append(float(min(vbc[parent][v], vbc[child][v])))
        R_cp = mean_rotation(Rs, ws)
        t_cp = np.average(np.array(ts), axis=0, weights=np.array(ws))
        cam_pose[child] = compose(R_cp, t_cp, *cam_pose[parent])
    view_pose: list[Pose] = []
    for v in views.order:
        Rs, ts, ws = [], [], []
        for n in names:
            if v in vbc[n]:
                p = poses[(n, v)]
                R_rb, t_rb = compose(*invert(*cam_pose[n]), p.R_cam_from_board, p.t_cam_from_board)
                Rs.append(R_rb)
                ts.append(t_rb)
                ws.append(float(vbc[n][v]))
        view_pose.append(
            (mean_rotation(Rs, ws), np.average(np.array(ts), axis=0, weights=np.array(ws)))
        )
    return cam_pose, view_pose


def _in_world(
    cams: Mapping[str, Camera], names: Sequence[str], views: UsableViews, adjusted: AdjustedViews,
    world_view: ViewId, origin: F8,
) -> tuple[list[Camera], dict[ViewId, Pose]]:  # fmt: skip
    """Stage 4: the cameras and every board pose in the world of the world view's board
    (``R_world_from_board = diag(1, -1, -1)``, its point ``origin`` at the world origin)."""
    Rc, tc, Rv, tv = unpack_poses(adjusted.problem, adjusted.x)
    w = views.order.index(world_view)
    R_wb = R_WORLD_FROM_BOARD.copy()
    t_wb = -R_wb @ origin
    R_w_ref, t_w_ref = compose(R_wb, t_wb, *invert(Rv[w], tv[w]))
    R_ref_w, t_ref_w = invert(R_w_ref, t_w_ref)
    posed = []
    for c, n in enumerate(names):
        R_cw, t_cw = compose(Rc[c], tc[c], R_ref_w, t_ref_w)
        U, _, Vt = np.linalg.svd(R_cw)
        posed.append(cams[n].replace(R_cam_from_world=U @ Vt, t_cam_from_world=t_cw))
    board_world = {v: compose(R_w_ref, t_w_ref, Rv[k], tv[k]) for k, v in enumerate(views.order)}
    return posed, board_world


def _calibration_record(
    world_view: ViewId, world_cams: Sequence[str], reference: str, rms: Mapping[str, float],
    n_views: Mapping[str, int], weak: Sequence[str], links: Sequence[CameraLink],
    views: UsableViews, adjusted: AdjustedViews,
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


#: The steps ``calibrate_extrinsics`` reports: board poses, initialisation, two bundle
#: adjustments, the world frame, done.
_STEPS = 5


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
    progress : ProgressCallback, optional
        ``progress(stage, step, 5)`` at each of its five steps (two bundle adjustments).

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

    def report(stage: str, step: int) -> None:
        if progress is not None:
            progress(stage, step, _STEPS)

    report("board poses", 0)
    views = usable_views(cams, obs_list, settings)
    graph = build_camera_graph(names, views, world_view, reference_camera)
    vbc, world_view, world_cams = graph.vbc, graph.world_view, graph.world_cams
    reference, tree, links = graph.reference, graph.tree, graph.links

    report("initialisation", 1)
    cam_pose, view_pose = _chained_poses(names, tree, reference, views, vbc)
    start = pack_poses(
        board_problem(cams, names, reference, views, set(views.poses)),
        [cam_pose[n] for n in names],
        view_pose,
    )
    adjusted = adjust_views(cams, names, reference, views, start, world_view, settings, report)

    report("world frame", 4)
    posed, board_world = _in_world(cams, names, views, adjusted, world_view, origin)
    kept_vbc = views.corners(names, adjusted.kept)
    weak = find_weak_cameras(names, kept_vbc, settings)
    rms = {n: adjusted.rms_final[c] for c, n in enumerate(names)}
    rms0 = {n: adjusted.rms_initial[c] for c, n in enumerate(names)}
    n_views = {n: len(kept_vbc[n]) for n in names}
    frame = _world_frame(world, world_view, world_cams, origin)
    metadata = _calibration_record(
        world_view, world_cams, reference, rms, n_views, weak, links, views, adjusted
    )
    report("done", _STEPS)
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


def _world_frame(world: WorldChoice, view: ViewId, cams: Sequence[str], origin: F8) -> WorldFrame:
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
