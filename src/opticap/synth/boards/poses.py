"""Board poses: random hand-held views for the intrinsics, the floor board, the upright board.

:func:`random_board_poses` places varied views of a board whole in one camera's
image, covering it; :func:`floor_board_pose` and :func:`upright_board_pose`
place one board in the rig's world where every camera sees it whole, at
:func:`volume_centre` by default.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from opticap.calibrate.boards import BoardSpec, sheet_extent
from opticap.errors import SceneError
from opticap.model.arrays import F8
from opticap.model.camera import Camera
from opticap.model.rig import R_WORLD_FROM_FLOOR_BOARD, Rig
from opticap.synth.boards.view import (
    board_outline,
    board_pose_in_camera,
    image_r_max,
    project_cam,
    squares_centre,
    whole_board_problem,
)

__all__ = ["floor_board_pose", "random_board_poses", "upright_board_pose", "volume_centre"]


def _rotation_about(axis: F8, angle: float) -> F8:
    from opticap.model.geometry import rotation_from_rodrigues

    n = np.linalg.norm(axis)
    return rotation_from_rodrigues(axis / n * angle) if n > 0 else np.eye(3)


def _squares_area_fraction(camera: Camera, spec: BoardSpec, R: F8, t: F8) -> float:
    """Fraction of the image area inside the squares' (projected) outline; inf when cut off."""
    px = project_cam(camera, board_outline(spec, 16, sheet=False) @ R.T + t)
    if not np.all(np.isfinite(px)):
        return math.inf
    x, y = px[:, 0], px[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    return area / (camera.width * camera.height)


def random_board_poses(
    camera: Camera,
    spec: BoardSpec,
    n: int = 15,
    seed: int = 0,
    *,
    max_tilt_deg: float = 50.0,
    fill: tuple[float, float] = (0.15, 0.60),
    max_roll_deg: float = 30.0,
    margin_px: float = 8.0,
    max_view_angle_deg: float = 65.0,
) -> list[tuple[F8, F8]]:
    """Board poses for an intrinsic calibration: varied, whole in the image, covering it.

    Each view draws a tilt, a roll and a size, and then places the sheet's
    bounding box in the image by an anchor ``a`` in ``[-1, 1]^2``: ``-1`` puts
    the box against the left (top) image border, ``+1`` against the right
    (bottom) one, with ``margin_px`` to spare. The first views take the anchors
    of the four image corners, then the four edge midpoints and the centre
    (shuffled with the seed when ``n < 9``, corners first), the rest random
    ones; so a set of 9 or more views reaches every part of the image.

    Parameters
    ----------
    camera : Camera
        Intrinsics and distortion (its world pose is not used).
    spec : ChessboardSpec or CharucoSpec
    n : int
        Number of poses.
    seed : int
        The same seed gives the same poses.
    max_tilt_deg : float
        Angle between the board's normal and the optical axis, uniform in
        ``[0, max_tilt_deg]``, about a random axis.
    fill : (float, float)
        Range of the fraction of the image area that the squares cover, drawn
        uniformly (measured with the board facing the camera in the image
        centre); a board that cannot fit is moved back until it does.
    max_roll_deg : float
        Rotation about the optical axis, uniform in ``[-max_roll_deg,
        max_roll_deg]``, around a quarter turn for a board whose long side
        does not lie along the image's long side.
    margin_px : float
        Distance of the sheet (squares and margin) from the image border, pixels.
    max_view_angle_deg : float
        Largest angle between the board's normal and the ray to its centre.

    Returns
    -------
    list of ``(R_cam_from_board (3, 3) float64, t_cam_from_board (3,) float64 metres)``.

    Raises
    ------
    SceneError
        For bad arguments, or when no pose fits the image.
    """
    if int(n) != n or n < 0:
        raise SceneError(f"n must be a non-negative integer, got {n!r}")
    lo, hi = (float(v) for v in fill)
    if not 0 < lo <= hi < 1:
        raise SceneError(f"fill must be 0 < low <= high < 1, got {fill!r}")
    if not 0 <= max_tilt_deg < 85:
        raise SceneError(f"max_tilt_deg must be in [0, 85), got {max_tilt_deg!r}")
    margin = float(margin_px)
    W, H = camera.size
    if not 0 <= margin < min(W, H) / 4:
        raise SceneError(f"margin_px must be in [0, {min(W, H) / 4}), got {margin_px!r}")
    rng = np.random.default_rng(seed)
    fixed: list[tuple[float, float]] = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    fixed += [(0, -1), (1, 0), (0, 1), (-1, 0), (0, 0)]
    fixed += [(-0.5, -0.5), (0.5, 0.5), (0.5, -0.5), (-0.5, 0.5)]
    anchors = [np.array(a, dtype=float) for a in fixed]
    if n < 9:
        order = np.concatenate([rng.permutation(4), 4 + rng.permutation(5)])
        anchors = [anchors[i] for i in order]
    # Hold a board the way the image is: a portrait board turned a quarter in a
    # landscape image (and the other way round) fills more of it.
    u0, v0, u1, v1 = sheet_extent(spec)
    base_roll = math.pi / 2 if (u1 - u0 > v1 - v0) != (W > H) and W != H else 0.0
    placer = _BoardPlacer(camera, spec, margin, math.radians(max_view_angle_deg))
    poses: list[tuple[F8, F8]] = []
    for k in range(int(n)):
        anchor = anchors[k] if k < len(anchors) else rng.uniform(-1.0, 1.0, 2)
        pose = None
        for _attempt in range(50):
            tilt = math.radians(rng.uniform(0.0, max_tilt_deg))
            phi = rng.uniform(0.0, 2 * math.pi)
            # Boards in an image corner are held nearly square to it, so that
            # their corners, and not just their bounding box, reach it.
            in_corner = bool(np.all(np.abs(anchor) == 1))
            max_roll = max_roll_deg / 3 if in_corner else max_roll_deg
            roll = base_roll + math.radians(rng.uniform(-max_roll, max_roll))
            R = _rotation_about(np.array([0.0, 0.0, 1.0]), roll) @ _rotation_about(
                np.array([math.cos(phi), math.sin(phi), 0.0]), tilt
            )
            # Smaller boards reach further into the corners of a distorted image.
            pose = placer.place(R, anchor, rng.uniform(lo, (lo + hi) / 2 if in_corner else hi))
            if pose is not None:
                break
        if pose is None:
            raise SceneError(
                f"camera {camera.name!r}: found no pose of the {spec.kind} that fits the image "
                f"(fill {fill}, tilt up to {max_tilt_deg} degrees, margin {margin_px} px)"
            )
        poses.append(pose)
    return poses


class _BoardPlacer:
    """Puts a board of a given orientation and size at a place in one camera's image."""

    def __init__(self, camera: Camera, spec: BoardSpec, margin_px: float, max_view: float):
        self.camera = camera
        self.spec = spec
        self.margin = margin_px
        self.cos_max_view = math.cos(max_view)
        self.r_max = image_r_max(camera)
        self.centre_board = squares_centre(spec)
        self.outline = board_outline(spec, 16, sheet=False)
        W, H = camera.size
        self.centre_px = np.array([(W - 1) / 2, (H - 1) / 2])
        # Borders the sheet's box may touch (in_image with a negative margin).
        self.low = np.array([-0.5, -0.5]) + margin_px + 0.25
        self.high = np.array([W - 0.5, H - 0.5]) - margin_px - 0.25

    def pose_at(self, R: F8, px: F8, distance: float) -> tuple[F8, F8]:
        """The board's centre on the ray of pixel ``px``, ``distance`` metres away."""
        xy = self.camera.undistort(px)[0]
        ray = np.array([xy[0], xy[1], 1.0])
        ray /= np.linalg.norm(ray)
        return R, ray * distance - R @ self.centre_board

    def place(self, R: F8, anchor: F8, frac: float) -> tuple[F8, F8] | None:
        """A pose of orientation ``R`` at the anchor, sized to ``frac`` (or smaller to fit)."""
        # The size is set facing the camera in the image centre (area ~ 1 / distance^2).
        facing = _rotation_about(np.array([0.0, 0.0, 1.0]), math.atan2(R[1, 0], R[0, 0]))
        distance = 1.0
        for _ in range(4):
            area = _squares_area_fraction(
                self.camera, self.spec, *self.pose_at(facing, self.centre_px, distance)
            )
            if not math.isfinite(area) or area <= 0:
                return None
            distance *= math.sqrt(area / frac)
        for _ in range(40):
            pose = self._slide(R, anchor, distance)
            if pose is not None:
                return pose
            distance *= 1.08
        return None

    def _slide(self, R: F8, anchor: F8, distance: float) -> tuple[F8, F8] | None:
        """Move the board at a fixed distance until its box sits where the anchor says."""
        px = self.centre_px.copy()
        for _ in range(20):
            R_, t = self.pose_at(R, px, distance)
            outline_cam = self.outline @ R_.T + t
            if np.any(outline_cam[:, 2] <= 0):
                return None
            outline_px = project_cam(self.camera, outline_cam)
            box_lo, box_hi = outline_px.min(axis=0), outline_px.max(axis=0)
            free_lo, free_hi = self.low, self.high - (box_hi - box_lo)
            if np.any(free_hi < free_lo):
                return None
            wanted = free_lo + (anchor + 1) / 2 * (free_hi - free_lo)
            shift = wanted - box_lo
            px = np.clip(px + shift, -0.5, self.centre_px * 2 + 0.5)
            if np.max(np.abs(shift)) < 0.05:
                break
        R_, t = self.pose_at(R, px, distance)
        ray = t + R_ @ self.centre_board
        if float(R_[:, 2] @ ray) / float(np.linalg.norm(ray)) < self.cos_max_view:
            return None
        if whole_board_problem(self.camera, self.spec, R_, t, self.margin, self.r_max):
            return None
        return R_, t


def volume_centre(rig: Rig) -> F8:
    """(3,) float64 world point nearest (least squares) to every camera's optical axis, metres.

    For a single camera, or axes that are all parallel, the point on the first
    camera's axis at the mean distance of the cameras from the world origin.
    """
    if len(rig) == 0:
        raise SceneError("the rig has no cameras")
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in rig:
        d = cam.R_cam_from_world[2]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center_world
    if len(rig) >= 2 and np.linalg.cond(A) < 1e8:
        return np.asarray(np.linalg.solve(A, b))
    cam = rig.cameras[0]
    dist = float(np.mean([np.linalg.norm(c.center_world) for c in rig]))
    return np.asarray(cam.center_world + dist * cam.R_cam_from_world[2])


def _check_rig_sees(
    rig: Rig,
    spec: BoardSpec,
    R_world_from_board: F8,
    t_world_from_board: F8,
    margin_px: float,
    what: str,
) -> None:
    problems = []
    for cam in rig:
        R, t = board_pose_in_camera(cam, R_world_from_board, t_world_from_board)
        problem = whole_board_problem(cam, spec, R, t, margin_px, image_r_max(cam))
        if problem is not None:
            problems.append(f"camera {cam.name!r} {problem}")
    if problems:
        centre = R_world_from_board @ squares_centre(spec) + t_world_from_board
        raise SceneError(
            f"the {what} ({spec.kind}, centre at ({centre[0]:.3f}, {centre[1]:.3f}, "
            f"{centre[2]:.3f}) m) is not seen whole: " + "; ".join(problems)
        )


def _centre_or_volume(
    rig: Rig, centre_world: ArrayLike | None, shapes: tuple[tuple[int], ...], want: str
) -> F8:
    """``centre_world`` checked against ``shapes``, or :func:`volume_centre` when None."""
    if centre_world is None:
        return volume_centre(rig)
    centre = np.asarray(centre_world, dtype=np.float64).reshape(-1)
    if centre.shape not in shapes or not np.all(np.isfinite(centre)):
        raise SceneError(f"centre_world must be {want}, got {centre_world!r}")
    return centre


def floor_board_pose(
    rig: Rig, spec: BoardSpec, centre_world: ArrayLike | None = None, margin_px: float = 2.0
) -> tuple[F8, F8]:
    """The board lying face up on the floor (z = 0) at the centre of the volume.

    Orientation :data:`R_WORLD_FROM_FLOOR_BOARD`: board x along world +x,
    board y along world -y, board z down into the floor (OpenCV's board frame
    has y down the pattern and z into the printed face, so a face-up board
    cannot have y along +y). The centre of the squares is at ``centre_world``
    (default: :func:`volume_centre` of the rig, dropped onto the floor); the
    board's origin (chessboard: first inner corner; ChArUco: outer corner of
    square (0, 0)) is therefore at ``centre + (-w / 2, +h / 2, 0)``, with
    ``(w, h) = ((C - 1) * s, (R - 1) * s)`` for a chessboard of ``C x R``
    inner corners and ``(X * s, Y * s)`` for a ChArUco board of ``X x Y``
    squares; the corners run from there towards +x and -y.

    Raises
    ------
    SceneError
        When a camera does not see the whole sheet (squares and margin), face
        on, ``margin_px`` inside its image; the message names the cameras.

    Returns
    -------
    R_world_from_board : (3, 3) float64
    t_world_from_board : (3,) float64, metres (the origin corner, z = 0)
    """
    centre = _centre_or_volume(rig, centre_world, ((2,), (3,)), "(x, y) or (x, y, z)")
    centre = np.array([centre[0], centre[1], 0.0])
    R = np.array(R_WORLD_FROM_FLOOR_BOARD)
    t = centre - R @ squares_centre(spec)
    _check_rig_sees(rig, spec, R, t, margin_px, "floor board")
    return R, t


def upright_board_pose(
    rig: Rig, spec: BoardSpec, centre_world: ArrayLike | None = None, margin_px: float = 2.0
) -> tuple[F8, F8]:
    """The board standing vertically, face towards the cameras (the seed's world board).

    The seed defines its world from such a board: x and y along the board
    edges, z from the board towards the cameras. Here the board stands in the
    rig's (z-up) world with its face turned to the mean horizontal direction of
    the cameras: board x horizontal, board y straight down (world -z), board
    z horizontal, away from the cameras. The centre of the squares is at
    ``centre_world`` (default: :func:`volume_centre`), lifted if needed so
    that the sheet's lower edge is not below the floor. The seed's world axes
    are then ``(x_board, -y_board, -z_board)``.

    Raises
    ------
    SceneError
        When a camera does not see the whole sheet face on (e.g. cameras all
        around the board, as in a ring); the message names the cameras.

    Returns
    -------
    R_world_from_board : (3, 3) float64
    t_world_from_board : (3,) float64, metres
    """
    centre = _centre_or_volume(rig, centre_world, ((3,),), "(x, y, z)")
    towards = np.mean([cam.center_world - centre for cam in rig], axis=0)
    towards[2] = 0.0
    if np.linalg.norm(towards) < 1e-9:
        raise SceneError(
            "the cameras surround the volume centre evenly, so no single upright "
            "board faces them all"
        )
    towards /= np.linalg.norm(towards)
    z_board = -towards
    y_board = np.array([0.0, 0.0, -1.0])
    x_board = np.cross(y_board, z_board)
    R = np.column_stack([x_board, y_board, z_board])
    v1 = sheet_extent(spec)[3]
    c = squares_centre(spec)
    # Board y points down, so the sheet's lower edge is at v1.
    lowest = centre[2] - (v1 - c[1])
    if lowest < 0:
        centre = centre + np.array([0.0, 0.0, -lowest])
    t = centre - R @ c
    _check_rig_sees(rig, spec, R, t, margin_px, "upright board")
    return R, t
