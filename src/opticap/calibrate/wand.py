"""Wand calibration: camera poses from a wand of three collinear markers waved through the volume.

Steps (:func:`calibrate_wand`):

1. per camera and frame, frames with exactly three blobs whose ideal pixels are
   collinear are kept; the middle blob is the one between the other two, and
   the ends are told apart by the ratio of their distances to the middle one
   (the wand's markers sit at unequal distances, ``WandSettings.offsets_m``);
   ambiguous ratios are skipped (:func:`identify_wand`);
2. per camera pair with enough common frames, the essential matrix of the
   matched normalised points (``cv2.findEssentialMat``, RANSAC under a fixed
   seed) and ``cv2.recoverPose`` give the relative pose; its scale comes from
   the wand length;
3. the cameras are chained into one frame (that of the best-connected
   camera) along a maximum spanning tree of the camera graph (edge weight:
   frames that agree with the pair's pose); a disconnected graph is refused;
4. one bundle adjustment of all cameras with the rigid wand model (each
   frame's markers from a centre and a direction, so the wand length is exact
   in the model), robust loss, outlier observations dropped and the
   adjustment redone; intrinsics optionally refined;
5. the wand length residual is measured by triangulating each frame's end
   markers with the final rig (not taken from the model).

The world of the result is the reference camera's frame
(``WorldFrame(definition="wand")``); :mod:`opticap.calibrate.floor` sets the
floor afterwards.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike

from opticap.calibrate.bundle import BundleResult, CameraBlock, Observations, adjust
from opticap.calibrate.errors import CalibrationError
from opticap.model.arrays import B1, F8, I8
from opticap.model.blobs import Blobs
from opticap.model.camera import Camera
from opticap.model.rig import Rig, WorldFrame
from opticap.progress import ProgressCallback

__all__ = [
    "WandCalibration",
    "WandPoints",
    "WandSettings",
    "calibrate_wand",
    "identify_wand",
    "triangulate_norm",
    "triangulate_px",
    "wand_observations",
]

logger = logging.getLogger(__name__)

#: Marker positions along the default wand from its end, metres (as
#: :data:`opticap.synth.wand.WAND_OFFSETS_M`).
DEFAULT_OFFSETS_M = (0.0, 0.18, 0.5)


@dataclass(frozen=True)
class WandSettings:
    """Parameters of a wand calibration.

    Attributes
    ----------
    offsets_m : tuple of 3 float
        Marker positions along the wand, metres, increasing; the middle one must
        not be halfway (the ends are told apart by the distance ratio).
    collinear_tol_px : float
        Largest distance of the middle blob from the line through the end blobs,
        ideal px.
    min_length_px : float
        Shortest image length of the wand (ends), px; shorter views are skipped.
    ratio_margin : float
        Ends are named only when the image distance ratio is at least this
        factor closer to the wand's ratio than to its inverse (>= 1).
    min_pair_frames : int
        Fewest common frames for a camera pair to be used.
    ransac_threshold_px : float
        RANSAC threshold of the essential matrix, px (converted with the focal length).
    seed : int
        Seeds OpenCV's RANSAC.
    refine_intrinsics : tuple of str
        Intrinsics refined in the bundle adjustment (e.g. ``("fx", "fy", "cx",
        "cy", "k1", "k2")``); default none.
    loss : str
        Robust loss of the bundle adjustment.
    f_scale_px : float
        Where the robust loss starts, px.
    outlier_px : float
        Observations whose error is above ``max(outlier_px, 5 x robust sigma)``
        after the first adjustment are dropped before the second.
    max_frames : int or None
        Use at most this many frames (evenly spaced; deterministic).
    """

    offsets_m: tuple[float, float, float] = DEFAULT_OFFSETS_M
    collinear_tol_px: float = 2.0
    min_length_px: float = 15.0
    ratio_margin: float = 1.15
    min_pair_frames: int = 12
    ransac_threshold_px: float = 1.0
    seed: int = 0
    refine_intrinsics: tuple[str, ...] = ()
    loss: str = "huber"
    f_scale_px: float = 1.0
    outlier_px: float = 2.0
    max_frames: int | None = None

    def __post_init__(self) -> None:
        o = tuple(float(v) for v in self.offsets_m)
        if len(o) != 3 or not (o[0] < o[1] < o[2]):
            raise ValueError(f"offsets_m: expected 3 increasing positions, got {self.offsets_m}")
        q = (o[1] - o[0]) / (o[2] - o[1])
        if abs(np.log(q)) < 2 * np.log(max(self.ratio_margin, 1.0)) + 1e-9:
            raise ValueError(
                f"offsets_m: the middle marker is too close to halfway ({o}) to tell the "
                f"ends apart with ratio_margin {self.ratio_margin}"
            )
        object.__setattr__(self, "offsets_m", o)
        object.__setattr__(self, "refine_intrinsics", tuple(self.refine_intrinsics))

    @property
    def length_m(self) -> float:
        """Distance between the end markers, metres."""
        return self.offsets_m[2] - self.offsets_m[0]


# ---------------------------------------------------------------------- identification
def identify_wand(xy_ideal_px: ArrayLike, settings: WandSettings = WandSettings()) -> I8 | None:
    """Which blob is which wand marker, in one camera and frame.

    Parameters
    ----------
    xy_ideal_px : (3, 2) float
        Blob centres in ideal (undistorted) pixels.
    settings : WandSettings

    Returns
    -------
    (3,) int64 blob index of markers 0, 1, 2 (in ``offsets_m`` order), or None
    when the blobs are not collinear, too short or ambiguous.
    """
    p = np.asarray(xy_ideal_px, dtype=np.float64).reshape(-1, 2)
    if p.shape != (3, 2) or not np.all(np.isfinite(p)):
        return None
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    pairs = ((0, 1, 2), (0, 2, 1), (1, 2, 0))
    a, b, m = max(pairs, key=lambda abm: d[abm[0], abm[1]])
    length = d[a, b]
    if length < settings.min_length_px:
        return None
    u = (p[b] - p[a]) / length
    off_line = abs(float(u[0] * (p[m] - p[a])[1] - u[1] * (p[m] - p[a])[0]))
    if off_line > settings.collinear_tol_px:
        return None
    if d[b, m] <= 0:
        return None
    o = settings.offsets_m
    q = (o[1] - o[0]) / (o[2] - o[1])
    r = d[a, m] / d[b, m]
    # log distance to q and to 1/q; the wand's end 0 is nearer the middle when q < 1
    to_q, to_inv = abs(np.log(r / q)), abs(np.log(r * q))
    margin = np.log(settings.ratio_margin)
    if to_q + margin < to_inv:
        return np.array([a, m, b], dtype=np.int64)
    if to_inv + margin < to_q:
        return np.array([b, m, a], dtype=np.int64)
    return None


def wand_observations(
    blobs: Blobs, cameras: Mapping[str, Camera], settings: WandSettings = WandSettings()
) -> tuple[I8, F8]:
    """Identified wand markers per camera and frame.

    Parameters
    ----------
    blobs : Blobs
        The wand take's blobs; frames of a camera without exactly three blobs,
        or whose blobs are not a wand, are skipped.
    cameras : mapping of camera name to Camera
        Intrinsics of every camera in ``blobs.camera_names``.
    settings : WandSettings

    Returns
    -------
    frames : (F,) int64, the take frames that have blobs
    xy_px : (C, F, 3, 2) float64, distorted pixels of markers 0, 1, 2 in
        ``blobs.camera_names`` order, NaN where not identified.
    """
    names = blobs.camera_names
    frames = np.unique(blobs.frame).astype(np.int64)
    xy = np.full((len(names), len(frames), 3, 2), np.nan)
    if not len(blobs):
        return frames, xy
    frame_pos = np.searchsorted(frames, blobs.frame)
    key = frame_pos * len(names) + blobs.camera.astype(np.int64)
    order = np.argsort(key, kind="stable")
    keys, starts, counts = np.unique(key[order], return_index=True, return_counts=True)
    for ci, name in enumerate(names):
        cam = cameras[name]
        sel = (keys % len(names) == ci) & (counts == 3)
        if not np.any(sel):
            continue
        rows = order[(starts[sel][:, None] + np.arange(3)[None]).reshape(-1)]
        px = np.column_stack([blobs.x[rows], blobs.y[rows]]).reshape(-1, 3, 2)
        ideal = cam.undistort_px(px.reshape(-1, 2)).reshape(-1, 3, 2)
        fpos = keys[sel] // len(names)
        for k in range(len(px)):
            idx = identify_wand(ideal[k], settings)
            if idx is not None:
                xy[ci, fpos[k]] = px[k][idx]
    return frames, xy


# ---------------------------------------------------------------------- geometry helpers
def triangulate_norm(xy_norm: F8, R_cam_from_world: F8, t_cam_from_world: F8) -> F8:
    """Linear (DLT) triangulation from normalised coordinates of several cameras.

    Parameters
    ----------
    xy_norm : (C, N, 2) float
        NaN where a camera does not see a point.
    R_cam_from_world : (C, 3, 3) float
    t_cam_from_world : (C, 3) float, metres

    Returns
    -------
    (N, 3) float64 world points, metres; NaN where fewer than two cameras see one.
    """
    N = xy_norm.shape[1]
    P = np.concatenate([R_cam_from_world, t_cam_from_world[:, :, None]], axis=2)  # (C, 3, 4)
    seen = np.all(np.isfinite(xy_norm), axis=2)  # (C, N)
    x = np.where(seen[..., None], xy_norm, 0.0)
    rows_x = x[:, :, 0:1] * P[:, None, 2, :] - P[:, None, 0, :]  # (C, N, 4)
    rows_y = x[:, :, 1:2] * P[:, None, 2, :] - P[:, None, 1, :]
    A = np.concatenate([rows_x, rows_y], axis=0) * np.concatenate([seen, seen])[..., None]
    A = np.transpose(A, (1, 0, 2))  # (N, 2C, 4)
    out = np.full((N, 3), np.nan)
    ok = seen.sum(axis=0) >= 2
    if np.any(ok):
        _, _, vt = np.linalg.svd(A[ok])
        X = vt[:, -1, :]
        out[ok] = X[:, :3] / X[:, 3:4]
    return out


def triangulate_px(cameras: Sequence[Camera], xy_px: F8) -> F8:
    """Linear (DLT) triangulation from distorted pixels of several posed cameras.

    Parameters
    ----------
    cameras : sequence of C Camera
    xy_px : (C, ..., 2) float
        Distorted pixels, NaN where a camera does not see a point; the middle
        axes are flattened into N points.

    Returns
    -------
    (N, 3) float64 world points, metres; NaN where fewer than two cameras see one.
    """
    norm = np.stack([cam.undistort(xy_px[i].reshape(-1, 2)) for i, cam in enumerate(cameras)])
    R = np.stack([cam.R_cam_from_world for cam in cameras])
    t = np.stack([cam.t_cam_from_world for cam in cameras])
    return triangulate_norm(norm, R, t)


def _compose(R_b_from_a: F8, t_b_from_a: F8, R_a: F8, t_a: F8) -> tuple[F8, F8]:
    return R_b_from_a @ R_a, R_b_from_a @ t_a + t_b_from_a


@dataclass(frozen=True)
class _PairPose:
    a: int
    b: int
    R_b_from_a: F8
    t_b_from_a: F8
    n_frames: int
    n_inlier_frames: int


def _pair_pose(
    norm: F8, a: int, b: int, focal_px: float, settings: WandSettings
) -> _PairPose | None:
    both = np.all(np.isfinite(norm[a]), axis=(1, 2)) & np.all(np.isfinite(norm[b]), axis=(1, 2))
    n = int(both.sum())
    if n < settings.min_pair_frames:
        return None
    pa = norm[a, both].reshape(-1, 2)
    pb = norm[b, both].reshape(-1, 2)
    cv2.setRNGSeed(int(settings.seed))
    E, mask = cv2.findEssentialMat(
        pa,
        pb,
        cameraMatrix=np.eye(3),
        method=cv2.RANSAC,
        prob=0.9999,
        threshold=settings.ransac_threshold_px / focal_px,
        maxIters=2000,
    )
    if E is None or E.shape != (3, 3):
        return None
    _, R, t, mask = cv2.recoverPose(E, pa, pb, cameraMatrix=np.eye(3), mask=mask)
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    inlier = np.asarray(mask).reshape(-1, 3) > 0
    frame_ok = np.all(inlier, axis=1)
    if frame_ok.sum() < max(3, settings.min_pair_frames // 2):
        return None
    X = triangulate_norm(
        np.stack([norm[a, both][frame_ok], norm[b, both][frame_ok]]).reshape(2, -1, 2),
        np.stack([np.eye(3), R]),
        np.stack([np.zeros(3), t]),
    ).reshape(-1, 3, 3)
    lengths = np.linalg.norm(X[:, 2] - X[:, 0], axis=1)
    lengths = lengths[np.isfinite(lengths) & (lengths > 0)]
    if not len(lengths):
        return None
    scale = settings.length_m / float(np.median(lengths))
    return _PairPose(a, b, R, t * scale, n, int(frame_ok.sum()))


def _spanning_tree(
    n: int, pairs: Sequence[_PairPose], names: Sequence[str]
) -> tuple[int, list[tuple[int, _PairPose]]]:
    """Root and (child, pair) edges of a maximum spanning tree (Prim), deterministic."""
    weight = np.zeros((n, n))
    by_pair: dict[tuple[int, int], _PairPose] = {}
    for p in pairs:
        weight[p.a, p.b] = weight[p.b, p.a] = p.n_inlier_frames
        by_pair[(p.a, p.b)] = p
    root = int(np.argmax(weight.sum(axis=1)))
    in_tree = {root}
    edges: list[tuple[int, _PairPose]] = []
    while len(in_tree) < n:
        best: tuple[float, int, int] | None = None
        for i in sorted(in_tree):
            for j in range(n):
                if j in in_tree or weight[i, j] <= 0:
                    continue
                if best is None or weight[i, j] > best[0]:
                    best = (weight[i, j], i, j)
        if best is None:
            reached = sorted(names[i] for i in in_tree)
            rest = sorted(names[i] for i in range(n) if i not in in_tree)
            raise CalibrationError(
                f"wand calibration: the camera graph is disconnected: {rest} share no "
                f"(or too few) wand frames with {reached}"
            )
        _, i, j = best
        edges.append((j, by_pair[(min(i, j), max(i, j))]))
        in_tree.add(j)
    return root, edges


# ---------------------------------------------------------------------- the wand model
@dataclass(frozen=True, eq=False)
class WandPoints:
    """The rigid wand as a bundle-adjustment point model.

    Per frame five parameters: the centre ``c`` (3, metres; halfway between
    the end markers) and a direction change ``(a, b)`` in the plane normal to
    the frame's reference direction ``d0``, ``d = normalise(d0 + a e1 + b e2)``.
    Marker ``k`` of frame ``f`` is point ``3 f + k`` at ``c + s_k d`` with
    ``s_k = offsets[k] - (offsets[0] + offsets[2]) / 2``.

    Parameters
    ----------
    offsets_m : (3,) float
    directions : (F, 3) float, unit reference directions
    """

    offsets_m: F8
    directions: F8
    _basis: F8 = field(init=False, repr=False)

    def __post_init__(self) -> None:
        o = np.asarray(self.offsets_m, dtype=np.float64).reshape(-1)
        d = np.asarray(self.directions, dtype=np.float64).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e1 = np.cross(d, helper)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(d, e1)
        object.__setattr__(self, "offsets_m", o)
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "_basis", np.stack([e1, e2], axis=1))

    @property
    def n_frames(self) -> int:
        return len(self.directions)

    @property
    def n_params(self) -> int:
        return 5 * self.n_frames

    @property
    def n_points(self) -> int:
        return 3 * self.n_frames

    def pack(self, centres_world: ArrayLike) -> F8:
        """Parameters for the given centres ``(F, 3)`` and the reference directions."""
        c = np.asarray(centres_world, dtype=np.float64).reshape(-1, 3)
        return np.column_stack([c, np.zeros((len(c), 2))]).reshape(-1)

    def points(self, params: F8) -> F8:
        p = np.asarray(params, dtype=np.float64).reshape(self.n_frames, 5)
        d = self.directions + p[:, 3:4] * self._basis[:, 0] + p[:, 4:5] * self._basis[:, 1]
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        s = self.offsets_m - 0.5 * (self.offsets_m[0] + self.offsets_m[-1])
        X = p[:, None, :3] + s[None, :, None] * d[:, None, :]
        return np.asarray(X.reshape(-1, 3))

    def sparsity(self) -> scipy.sparse.csr_matrix:
        rows = np.repeat(np.arange(self.n_points), 5)
        frame = np.repeat(np.arange(self.n_frames), 3)
        cols = (5 * frame[:, None] + np.arange(5)[None]).reshape(-1)
        return scipy.sparse.csr_matrix(
            (np.ones(len(rows)), (rows, cols)), shape=(self.n_points, self.n_params)
        )


# ---------------------------------------------------------------------- result and driver
@dataclass(frozen=True, eq=False)
class WandCalibration:
    """The result of :func:`calibrate_wand`.

    Attributes
    ----------
    rig : Rig
        Calibrated cameras in the wand frame (the reference camera's frame,
        metres); ``rig.world.definition == "wand"``; the figures below are in
        ``rig.metadata["calibration"]``.
    reference_camera : str
        The camera whose frame is the world.
    frames_used : (F,) int64
        Take frames in the final adjustment.
    frames_per_camera : dict of str to int
    reprojection_rms_px : dict of str to float
        Per camera, after the final adjustment (inlier observations).
    wand_length_error_mean_mm, wand_length_error_rms_mm : float
        Signed mean and RMS of (triangulated end-to-end distance - wand length)
        over the frames used, triangulated with the final rig, mm.
    pairs : tuple of (str, str, int)
        Camera pairs with a relative pose and their agreeing frames.
    tree : tuple of (str, str)
        The chain used to initialise the cameras (parent, child).
    weak_cameras : tuple of str
        Cameras initialised through a pair with few frames (< 3 x min_pair_frames).
    outliers : int
        Observations dropped after the first adjustment.
    bundle : BundleResult
        The final adjustment.
    """

    rig: Rig
    reference_camera: str
    frames_used: I8
    frames_per_camera: dict[str, int]
    reprojection_rms_px: dict[str, float]
    wand_length_error_mean_mm: float
    wand_length_error_rms_mm: float
    pairs: tuple[tuple[str, str, int], ...]
    tree: tuple[tuple[str, str], ...]
    weak_cameras: tuple[str, ...]
    outliers: int
    bundle: BundleResult


def _as_cameras(intrinsics: Rig | Mapping[str, Camera], names: Sequence[str]) -> list[Camera]:
    if isinstance(intrinsics, Rig):
        lookup: Mapping[str, Camera] = {cam.name: cam for cam in intrinsics.cameras}
    else:
        lookup = intrinsics
    missing = [n for n in names if n not in lookup]
    if missing:
        raise CalibrationError(f"wand calibration: no intrinsics for camera(s) {missing}")
    return [lookup[n] for n in names]


def wand_length_errors_mm(cameras: Sequence[Camera], xy_px: F8, length_m: float) -> F8:
    """Per frame, triangulated end-to-end distance minus the wand length, mm.

    Parameters
    ----------
    cameras : sequence of C Camera
    xy_px : (C, F, 3, 2) float, NaN where not seen
    length_m : float

    Returns
    -------
    (F,) float64 mm, NaN where fewer than two cameras see the frame.
    """
    X = triangulate_px(cameras, xy_px).reshape(xy_px.shape[1], 3, 3)
    return np.asarray((np.linalg.norm(X[:, 2] - X[:, 0], axis=1) - length_m) * 1e3)


def _observations_of(xy_px: F8) -> Observations:
    seen = np.all(np.isfinite(xy_px), axis=3)  # (C, F, 3)
    cam, frame, marker = np.nonzero(seen)
    return Observations(cam, 3 * frame + marker, xy_px[cam, frame, marker])


def calibrate_wand(
    blobs: Blobs,
    intrinsics: Rig | Mapping[str, Camera],
    settings: WandSettings = WandSettings(),
    progress: ProgressCallback | None = None,
) -> WandCalibration:
    """Calibrate camera poses (and optionally intrinsics) from a wand take.

    Parameters
    ----------
    blobs : Blobs
        Blobs of the wand take (only the wand's markers, possibly a few strays:
        frames of a camera without exactly three collinear blobs are skipped).
    intrinsics : Rig or mapping of camera name to Camera
        Intrinsics of every camera in ``blobs.camera_names`` (poses ignored).
    settings : WandSettings
    progress : callable, optional
        Called with one-line messages.

    Returns
    -------
    WandCalibration

    Raises
    ------
    CalibrationError
        Intrinsics missing for a camera, a camera without wand frames, a
        disconnected camera graph (naming the cameras), too few frames.
    """
    names = tuple(blobs.camera_names)
    if len(names) < 2:
        raise CalibrationError(f"wand calibration needs at least two cameras, got {list(names)}")
    cams = _as_cameras(intrinsics, names)
    frames, xy = _identified_wand(blobs, names, cams, settings, progress)
    pairs = _pair_poses(cams, xy, names, settings)
    root, edges = _spanning_tree(len(cams), pairs, names)
    cams0, tree, weak = _chained_cameras(cams, edges, root, names, settings)
    # frames seen by at least two cameras; initial wand per frame by triangulation
    result, xy_used, frames_used, n_out = _adjust_wand(cams0, xy, frames, root, settings, progress)
    return _wand_calibration(
        names, root, result, xy_used, frames_used, n_out, pairs, tree, weak, settings
    )


def _identified_wand(
    blobs: Blobs,
    names: Sequence[str],
    cams: Sequence[Camera],
    settings: WandSettings,
    progress: ProgressCallback | None,
) -> tuple[I8, F8]:
    """The wand's frames and its markers' pixels (:func:`wand_observations`), thinned to
    ``max_frames``; refuses a camera that never saw it."""
    frames, xy = wand_observations(blobs, dict(zip(names, cams, strict=True)), settings)
    if settings.max_frames is not None and len(frames) > settings.max_frames:
        keep = np.unique(np.linspace(0, len(frames) - 1, int(settings.max_frames)).round())
        frames, xy = frames[keep.astype(int)], xy[:, keep.astype(int)]
    per_camera = np.all(np.isfinite(xy), axis=(2, 3)).sum(axis=1)
    empty = [n for n, k in zip(names, per_camera, strict=True) if k == 0]
    if empty:
        raise CalibrationError(
            f"wand calibration: no frame with a recognisable wand in camera(s) {empty}"
        )
    logger.info(
        "wand frames per camera: %s",
        ", ".join(f"{n} {k}" for n, k in zip(names, per_camera, strict=True)),
    )
    if progress is not None:
        progress(f"wand identified in {int(per_camera.sum())} camera frames", 0, 0)

    return frames, xy


def _pair_poses(
    cams: Sequence[Camera], xy: F8, names: Sequence[str], settings: WandSettings
) -> list[_PairPose]:
    """The relative pose of every pair of cameras that saw the wand together enough."""
    # normalised coordinates of every identified marker
    norm = np.stack(
        [cam.undistort(xy[i].reshape(-1, 2)).reshape(xy.shape[1:]) for i, cam in enumerate(cams)]
    )
    focal = float(np.mean([0.5 * (cam.K[0, 0] + cam.K[1, 1]) for cam in cams]))
    pairs: list[_PairPose] = []
    for a in range(len(cams)):
        for b in range(a + 1, len(cams)):
            pose = _pair_pose(norm, a, b, focal, settings)
            if pose is not None:
                pairs.append(pose)
                logger.debug(
                    "pair %s-%s: %d frames, %d agree",
                    names[a],
                    names[b],
                    pose.n_frames,
                    pose.n_inlier_frames,
                )
    return pairs


def _chained_cameras(
    cams: Sequence[Camera],
    edges: Sequence[tuple[int, _PairPose]],
    root: int,
    names: Sequence[str],
    settings: WandSettings,
) -> tuple[list[Camera], list[tuple[str, str]], list[str]]:
    """The cameras posed by chaining the pair poses along the tree from ``root``; the
    tree as (parent, child) names and the weakly connected cameras."""
    R_init = {root: np.eye(3)}
    t_init = {root: np.zeros(3)}
    tree: list[tuple[str, str]] = []
    weak: list[str] = []
    for child, pair in edges:
        if pair.b == child:
            parent = pair.a
            R_rel, t_rel = pair.R_b_from_a, pair.t_b_from_a
        else:
            parent = pair.b
            R_rel = pair.R_b_from_a.T
            t_rel = -pair.R_b_from_a.T @ pair.t_b_from_a
        R_init[child], t_init[child] = _compose(R_rel, t_rel, R_init[parent], t_init[parent])
        tree.append((names[parent], names[child]))
        if pair.n_inlier_frames < 3 * settings.min_pair_frames:
            weak.append(names[child])
    if weak:
        logger.warning("weakly connected camera(s): %s", weak)
    cams0 = [
        cam.replace(R_cam_from_world=R_init[i], t_cam_from_world=t_init[i])
        for i, cam in enumerate(cams)
    ]

    return cams0, tree, weak


def _wand_calibration(
    names: Sequence[str],
    root: int,
    result: BundleResult,
    xy_used: F8,
    frames_used: I8,
    n_out: int,
    pairs: Sequence[_PairPose],
    tree: Sequence[tuple[str, str]],
    weak: Sequence[str],
    settings: WandSettings,
) -> WandCalibration:
    """The result: the rig in the reference camera's frame, its calibration record and
    the wand length errors."""
    errors = wand_length_errors_mm(result.cameras, xy_used, settings.length_m)
    errors = errors[np.isfinite(errors)]
    mean_mm = float(np.mean(errors)) if len(errors) else float("nan")
    rms_mm = float(np.sqrt(np.mean(errors**2))) if len(errors) else float("nan")
    frames_per_camera = {
        n: int(k)
        for n, k in zip(
            names, np.any(np.isfinite(xy_used[..., 0]), axis=2).sum(axis=1), strict=True
        )
    }
    calibration: dict[str, Any] = {
        "method": "wand",
        "reference_camera": names[root],
        "wand_offsets_m": list(settings.offsets_m),
        "wand_length_error_mean_mm": mean_mm,
        "wand_length_error_rms_mm": rms_mm,
        "frames_used": int(len(frames_used)),
        "frames_per_camera": frames_per_camera,
        "reprojection_rms_px": dict(result.rms_px),
        "outlier_observations": int(n_out),
        "bundle_status": int(result.status),
        "weak_cameras": list(weak),
        "refined_intrinsics": list(settings.refine_intrinsics),
    }
    rig = Rig(
        result.cameras,
        world=WorldFrame(
            definition="wand",
            up=(0.0, 0.0, 1.0),
            origin=f"camera {names[root]!r} centre, its axes (wand calibration; floor not set)",
        ),
        metadata={"calibration": calibration},
    )
    logger.info(
        "wand calibration: %d frames, wand length error mean %.3f mm, RMS %.3f mm",
        len(frames_used),
        mean_mm,
        rms_mm,
    )
    return WandCalibration(
        rig=rig,
        reference_camera=names[root],
        frames_used=frames_used,
        frames_per_camera=frames_per_camera,
        reprojection_rms_px=dict(result.rms_px),
        wand_length_error_mean_mm=mean_mm,
        wand_length_error_rms_mm=rms_mm,
        pairs=tuple((names[p.a], names[p.b], p.n_inlier_frames) for p in pairs),
        tree=tuple(tree),
        weak_cameras=tuple(weak),
        outliers=int(n_out),
        bundle=result,
    )


def _initial_wand(cams: Sequence[Camera], xy: F8, settings: WandSettings) -> tuple[F8, F8, B1]:
    """Centres (F, 3), directions (F, 3) and which frames are usable (two cameras, finite)."""
    X = triangulate_px(cams, xy).reshape(xy.shape[1], 3, 3)
    direction = X[:, 2] - X[:, 0]
    length = np.linalg.norm(direction, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = direction / length[:, None]
        ok = np.all(np.isfinite(X), axis=(1, 2)) & (
            np.abs(length - settings.length_m) < 0.5 * settings.length_m
        )
    centre = 0.5 * (X[:, 0] + X[:, 2])
    return centre, direction, ok


def _adjust_wand(
    cams0: Sequence[Camera],
    xy: F8,
    frames: I8,
    root: int,
    settings: WandSettings,
    progress: ProgressCallback | None,
) -> tuple[BundleResult, F8, I8, int]:
    n_cams = len(cams0)
    block = CameraBlock(
        n_cams, fixed=tuple(i == root for i in range(n_cams)), intrinsics=settings.refine_intrinsics
    )
    cams = list(cams0)
    xy_now = xy.copy()
    n_out = 0
    keep_frames = np.arange(xy.shape[1])
    for round_ in (0, 1):
        centre, direction, ok = _initial_wand(cams, xy_now, settings)
        if ok.sum() < 3:
            raise CalibrationError(
                f"wand calibration: only {int(ok.sum())} frames are seen by two cameras "
                "with a plausible wand length"
            )
        keep_frames = keep_frames[ok]
        xy_now = xy_now[:, ok]
        model = WandPoints(np.asarray(settings.offsets_m), direction[ok])
        obs = _observations_of(xy_now)
        result = adjust(
            cams,
            model,
            model.pack(centre[ok]),
            obs,
            block,
            loss=settings.loss,
            f_scale_px=settings.f_scale_px,
            progress=progress,
        )
        cams = list(result.cameras)
        if round_ == 1:
            return result, xy_now, frames[keep_frames], n_out
        err = result.error_px
        sigma = 1.4826 * float(np.median(err))
        threshold = max(settings.outlier_px, 5.0 * sigma)
        bad = err > threshold
        n_out = int(bad.sum())
        if n_out:
            cam_i = obs.camera[bad]
            frame_i = obs.point[bad] // 3
            # one bad marker makes the camera's whole frame suspect (a wrong identification)
            xy_now[cam_i, frame_i] = np.nan
            logger.info("wand: %d observations above %.2f px dropped", n_out, threshold)
    raise AssertionError("unreachable")  # pragma: no cover
