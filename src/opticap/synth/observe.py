"""A documented 2D observation model: true marker centroids corrupted the way detectors fail.

Rendering video for eight cameras is too slow for unit tests of correspondence
and tracking, and clean true centres are too kind to them. :func:`observe`
projects known 3D marker centres into every camera of a rig and corrupts them
as a real infrared detector would, in this order, per camera and frame:

1. **Projection.** Each marker's image is the sphere's outline (its tangent
   cone cut by the image plane), distorted by the camera's lens; its centroid
   and area are the outline's (closed form, within 0.002 px of
   :func:`opticap.synth.centroid.sphere_image_centroid`).
   A marker behind the camera, unknown (NaN) or whose centroid lies outside the
   image is not observed.
2. **Hiding and body occlusion.** A marker that the caller hides
   (``observe(..., hidden=)``, as if covered by a hand) is seen by no camera
   in those frames: it gives no blob, merges with nothing and hides nothing,
   whatever ``occlusion`` says. With ``occlusion=True``, a marker whose centre ray meets one
   of the body's occluder capsules (:func:`opticap.synth.motion.body_capsules`,
   intersected by :func:`opticap.synth.render.capsule_hit_depth`, the renderer's
   geometry) before the marker is hidden, wholly (a partly hidden marker whose
   centre ray is clear is seen whole).
3. **Merging.** Two markers whose image discs overlap (centre distance below
   the sum of their radii, ``radius = sqrt(area / pi)``; or below ``merge_px``
   when it is set) are one blob; chains of overlaps make one blob of three or
   more. With ``occlusion=True`` a nearer disc hides the part of a farther
   one it overlaps (circle-circle lens area); a marker with less than half its
   disc left (:data:`MIN_VISIBLE_FRACTION`) is hidden and adds nothing. The
   blob's centre is the mean of its markers' centroids weighted by their
   visible areas, its area their sum, ``count`` the number of markers that
   still show, and ``count >= 2`` sets :attr:`~opticap.model.blobs.BlobFlag.MERGED`.
4. **Drops.** Each blob is lost with probability ``drop_rate``, independently.
5. **Noise.** Gaussian, ``noise_px`` per axis, on every marker blob's centre
   (distorted pixels), then clipped to the image.
6. **False blobs.** A Poisson number (mean ``false_per_camera_frame``) of
   blobs uniform over the image, of radius 0.8 to 2.5 px, new every frame.
7. **Static reflections.** ``static_reflections`` blobs per camera at fixed
   positions (seeded, uniform over the image's central 90 %), radius 1.5 to
   3.5 px, in every frame, exactly in place (a lamp, a shiny screw).

A blob whose disc (or any merged member's disc) crosses the image border is
flagged :attr:`~opticap.model.blobs.BlobFlag.AT_BORDER`. False blobs and reflections
never merge with markers. Within one camera and frame, rows are in raster order
(by ``y``, then ``x``), as a detector reports them, so that row order says
nothing about marker identity. ``xu, yu`` are filled from the rig
(:meth:`opticap.model.blobs.Blobs.with_undistortion`).

The defaults of :class:`ObservationModel` are those of a good IR system; the
same text, with the defaults, is in ``docs/formats.md`` ("Observation model
for correspondence tests").

Examples
--------
>>> rig, obs = real_motion_take(4, 20)
>>> obs.blobs.camera_names == rig.names, obs.visible.shape
(True, (20, 4, 41))
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from opticap.errors import SceneError
from opticap.io.c3d import MarkerMotion
from opticap.model.arrays import B1, F8, I8
from opticap.model.blobs import BlobFlag, Blobs
from opticap.model.camera import Camera
from opticap.model.rig import Rig
from opticap.model.trajectories import Trajectories
from opticap.synth.motion import (
    CMU_BODY_MARKERS,
    BodyCapsules,
    MotionSampler,
    body_capsules,
    cmu_excerpt,
    place_in_volume,
)
from opticap.synth.render import capsule_hit_depth
from opticap.synth.rigs import ring_rig

__all__ = ["MIN_VISIBLE_FRACTION", "Observation", "ObservationModel", "observe", "real_motion_take"]

logger = logging.getLogger(__name__)


#: A marker partly hidden by a nearer marker still shows when at least this share
#: of its disc is uncovered (the rule of ``truth/blobs.npz`` of a rendered take).
MIN_VISIBLE_FRACTION = 0.5

#: Radii of false blobs and of static reflections, px (uniform between the two).
_FALSE_RADIUS_PX = (0.8, 2.5)
_REFLECTION_RADIUS_PX = (1.5, 3.5)


@dataclass(frozen=True)
class ObservationModel:
    """How true marker centres are corrupted into blobs (see the module docstring for the order).

    Attributes
    ----------
    noise_px : float, px
        Standard deviation of the Gaussian noise added to each marker blob's
        centre, per axis, in distorted pixels (a good IR system: 0.1-0.2 px).
    marker_diameter_m : float, metres
        Marker diameter; sets the image discs' sizes, hence areas and merging.
    drop_rate : float, 0 to < 1
        Probability that a blob that should be seen is lost (independently per
        blob, camera and frame).
    merge_px : float or None, px
        Markers whose centroids are closer than this merge into one blob.
        ``None`` (default): the disc overlap rule, closer than the sum of the
        two image radii (from the marker's diameter and depth).
    false_per_camera_frame : float
        Poisson mean of false blobs per camera and frame, uniform over the image.
    static_reflections : int
        Fixed false blobs per camera, present in every frame at the same place.
    occlusion : bool
        Whether the body's capsules hide markers behind them and nearer markers
        hide farther ones (see :data:`MIN_VISIBLE_FRACTION`).
    seed : int
        Seeds every random choice (noise, drops, false blobs, reflections).
    """

    noise_px: float = 0.15
    marker_diameter_m: float = 0.014
    drop_rate: float = 0.01
    merge_px: float | None = None
    false_per_camera_frame: float = 0.3
    static_reflections: int = 1
    occlusion: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, want: str) -> SceneError:
            return SceneError(
                f"ObservationModel.{name}: expected {want}, got {getattr(self, name)!r}"
            )

        if not (math.isfinite(self.noise_px) and self.noise_px >= 0):
            raise bad("noise_px", "a finite value >= 0 px")
        if not (math.isfinite(self.marker_diameter_m) and self.marker_diameter_m > 0):
            raise bad("marker_diameter_m", "a finite diameter > 0 m")
        if not (0.0 <= self.drop_rate < 1.0):
            raise bad("drop_rate", "a probability in [0, 1)")
        if self.merge_px is not None and not (math.isfinite(self.merge_px) and self.merge_px >= 0):
            raise bad("merge_px", "None or a finite distance >= 0 px")
        if not (math.isfinite(self.false_per_camera_frame) and self.false_per_camera_frame >= 0):
            raise bad("false_per_camera_frame", "a finite mean >= 0")
        if isinstance(self.static_reflections, bool) or not isinstance(
            self.static_reflections, int | np.integer
        ):
            raise bad("static_reflections", "an integer >= 0")
        if self.static_reflections < 0:
            raise bad("static_reflections", "an integer >= 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise bad("seed", "an integer")


@dataclass(frozen=True, eq=False)
class Observation:
    """What the cameras saw of a motion, with the truth of every blob.

    Attributes
    ----------
    blobs : Blobs
        Every blob, frames ``0 .. F-1``, ``camera_names`` the rig's; ``x, y``
        distorted and ``xu, yu`` ideal pixels; ``area`` px^2; ``count`` the true
        number of markers showing in the blob (1 for false blobs and
        reflections, as a detector would say); ``flags`` MERGED, AT_BORDER.
    marker : (N,) int64
        Per blob row, the true marker index (into ``truth.marker_ids``); -1 for
        false blobs and static reflections; for a merged blob, its marker with
        the largest visible area (usually the nearest).
    markers_of_blob : (N, K) int64
        Per blob row, all its markers, largest visible area first, padded with
        -1; ``K`` is the largest blob's count in the take (at least 1).
        Column 0 equals ``marker``.
    visible : (F, C, M) bool
        Marker ``m`` produced a blob (alone or merged) in camera ``c`` (rig
        order) at frame ``f``, after occlusion and drops.
    true_xy_px : (F, C, M, 2) float64, distorted px
        True image centroid of each marker alone (before occlusion, merging,
        drops and noise); NaN where unknown or not in front of the camera.
    truth : Trajectories
        True 3D marker centres, metres, world frame (labelled; MISSING where unknown).
    model : ObservationModel
        The model used.
    """

    blobs: Blobs
    marker: I8
    markers_of_blob: I8
    visible: B1
    true_xy_px: F8
    truth: Trajectories
    model: ObservationModel

    @property
    def n_views(self) -> I8:
        """(F, M) int64: number of cameras in which each marker produced a blob."""
        return np.asarray(self.visible.sum(axis=1), dtype=np.int64)


@dataclass(frozen=True, eq=False)
class _CameraBlobs:
    """One camera's blobs before assembly (unsorted)."""

    frame: I8
    x: F8
    y: F8
    area: F8
    count: I8
    flags: I8
    members: list[I8]  # ragged: column k of markers_of_blob, k = 0, 1, ...
    visible: B1  # (F, M)
    true_xy: F8  # (F, M, 2)


def _motion_arrays(
    motion: MarkerMotion | Trajectories | ArrayLike, fps: float | None, names: Sequence[str] | None
) -> tuple[F8, tuple[str, ...], float]:
    """Positions (F, M, 3), marker names and frame rate from any accepted motion."""
    if isinstance(motion, MarkerMotion):
        points = np.asarray(motion.points_world, dtype=np.float64)
        own_names, rate = motion.names, motion.rate_hz
    elif isinstance(motion, Trajectories):
        points = np.asarray(motion.positions, dtype=np.float64)
        own_names, rate = motion.marker_ids, motion.frame_rate
    else:
        points = np.asarray(motion, dtype=np.float64)
        if points.ndim != 3 or points.shape[2] != 3:
            raise SceneError(f"motion: expected shape (F, M, 3), got {points.shape}")
        own_names = tuple(f"m{k}" for k in range(points.shape[1]))
        rate = 100.0
    if names is not None:
        own_names = tuple(names)
        if len(own_names) != points.shape[1]:
            raise SceneError(f"names: {len(own_names)} names for {points.shape[1]} markers")
    if fps is not None:
        rate = float(fps)
    if not (math.isfinite(rate) and rate > 0):
        raise SceneError(f"fps: expected a finite rate > 0, got {rate!r}")
    if np.isinf(points).any():
        raise SceneError("motion: infinite coordinates (use NaN for unknown)")
    return points, own_names, rate


def _capsule_arrays(
    points: F8, names: tuple[str, ...], capsules: BodyCapsules | None, model: ObservationModel
) -> tuple[F8, F8] | None:
    """Capsule endpoints (F, K, 2, 3) and radii (F, K), or None for no body."""
    if not model.occlusion:
        return None
    n_frames = points.shape[0]
    if capsules is None:
        if not set(CMU_BODY_MARKERS) <= set(names):
            return None
        capsules = body_capsules(points, names, marker_radius_m=0.5 * model.marker_diameter_m)
    ends = np.asarray(capsules.endpoints_world, dtype=np.float64)
    radii = np.asarray(capsules.radii_m, dtype=np.float64)
    if ends.ndim == 3:
        ends = np.broadcast_to(ends, (n_frames, *ends.shape))
        radii = np.broadcast_to(radii, (n_frames, *radii.shape))
    if ends.shape[0] != n_frames or ends.shape[2:] != (2, 3) or radii.shape != ends.shape[:2]:
        raise SceneError(
            f"capsules: expected endpoints ({n_frames}, K, 2, 3) and radii ({n_frames}, K), "
            f"got {ends.shape} and {radii.shape}"
        )
    return ends, radii


def _lens_area(d: F8, r1: F8, r2: F8) -> F8:
    """Area of the intersection of two discs of radii r1, r2 with centres d apart."""
    d = np.maximum(d, 1e-12)
    with np.errstate(invalid="ignore"):
        a1 = np.arccos(np.clip((d * d + r1 * r1 - r2 * r2) / (2 * d * r1), -1.0, 1.0))
        a2 = np.arccos(np.clip((d * d + r2 * r2 - r1 * r1) / (2 * d * r2), -1.0, 1.0))
        k = (-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)
    partial = r1 * r1 * a1 + r2 * r2 * a2 - 0.5 * np.sqrt(np.maximum(k, 0.0))
    inner = np.pi * np.minimum(r1, r2) ** 2
    out = np.where(d >= r1 + r2, 0.0, np.where(d <= np.abs(r1 - r2), inner, partial))
    return np.asarray(out)


def _sphere_images(camera: Camera, centres_cam: F8, radius_m: float) -> tuple[F8, F8]:
    """Image centroid (distorted px) and area (px^2) of spheres, closed form.

    The outline in normalised coordinates is the conic ``x^T Q x = 0``,
    ``Q = c c^T - (|c|^2 - r^2) I``: its centre
    (:func:`opticap.synth.centroid.ellipse_centre_norm`) is distorted to pixels
    and its area is scaled by the lens's local area factor
    ``fx fy det(J)``. For 14 mm markers at 2-5 m this agrees with the outline
    integral of :func:`opticap.synth.centroid.sphere_image_centroid` to 0.002 px
    and 1e-5 of the area (``tests/test_observe.py``), at a fraction of the cost.
    """
    c = centres_cam
    k = np.sum(c * c, axis=1) - radius_m**2
    # A = c_xy c_xy^T - k I, b = c_z c_xy, Q_22 = c_z^2 - k.
    a00 = c[:, 0] ** 2 - k
    a11 = c[:, 1] ** 2 - k
    a01 = c[:, 0] * c[:, 1]
    det = a00 * a11 - a01 * a01
    bx, by = c[:, 2] * c[:, 0], c[:, 2] * c[:, 1]
    # Centre -A^-1 b, and the level k' = b^T A^-1 b - Q_22 of (x - x0)^T A (x - x0) = k'.
    ix = (a11 * bx - a01 * by) / det
    iy = (-a01 * bx + a00 * by) / det
    centre = np.column_stack([-ix, -iy])
    level = bx * ix + by * iy - (c[:, 2] ** 2 - k)
    area_norm = np.pi * np.abs(level) / np.sqrt(det)
    J = camera.distortion_jacobian(centre)
    jdet = np.abs(J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0])
    return camera.distort(centre), area_norm * camera.K[0, 0] * camera.K[1, 1] * jdet


def _hidden_by_body(centres_cam: F8, candidate: B1, caps: tuple[F8, F8], camera: Camera) -> B1:
    """Whether each candidate marker's centre ray meets a capsule before the marker.

    Parameters
    ----------
    centres_cam : (F, M, 3) marker centres, camera frame, metres
    candidate : (F, M) bool, the markers to test (in front of the camera, in the image)
    caps : capsule endpoints (F, K, 2, 3), world frame, and radii (F, K), metres

    Returns
    -------
    (F, M) bool, True where a candidate is hidden.

    Notes
    -----
    (Marker, capsule) pairs of one frame are first culled in the normalised
    image plane, conservatively: a capsule from ``pa`` to ``pb`` (both ahead of
    the camera) projects within ``r (1 + max |q|) / (z_min - r)`` of the segment
    between its projected ends ``qa, qb``. The survivors go to
    :func:`opticap.synth.render.capsule_hit_depth`, the renderer's ray test.
    """
    ends, radii = caps
    hidden = np.zeros(candidate.shape, dtype=bool)
    if ends.shape[1] == 0 or not candidate.any():
        return hidden
    R, t = camera.R_cam_from_world, camera.t_cam_from_world
    ends_cam = (ends.reshape(-1, 3) @ R.T + t).reshape(ends.shape)  # (F, K, 2, 3)
    z = ends_cam[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        qx, qy = ends_cam[..., 0] / z, ends_cam[..., 1] / z  # (F, K, 2)
        zmin = z.min(axis=2)
        usable = np.isfinite(zmin) & (radii > 0)
        ahead = zmin > radii * 1.01
        qmax = np.sqrt(qx * qx + qy * qy).max(axis=2)
        reach = np.where(ahead, radii * (1.0 + qmax) / (zmin - radii), np.inf) + 1e-9
        zc = np.where(candidate, centres_cam[..., 2], np.nan)  # (F, M)
        ux = (centres_cam[..., 0] / zc)[:, :, None]  # (F, M, 1)
        uy = (centres_cam[..., 1] / zc)[:, :, None]
        ax, ay = qx[:, None, :, 0], qy[:, None, :, 0]  # (F, 1, K)
        ex, ey = qx[:, None, :, 1] - ax, qy[:, None, :, 1] - ay
        ee = ex * ex + ey * ey
        s = np.clip(((ux - ax) * ex + (uy - ay) * ey) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        gx, gy = ux - ax - s * ex, uy - ay - s * ey
        # A capsule reaching behind the camera (not ahead) is never culled.
        near = (gx * gx + gy * gy <= (reach * reach)[:, None, :]) | ~ahead[:, None, :]
        near &= usable[:, None, :] & ((zmin - radii)[:, None, :] < zc[:, :, None])
    f, m, k = np.nonzero(near)
    if f.size == 0:
        return hidden
    c = centres_cam[f, m]
    d = np.column_stack([c[:, 0] / c[:, 2], c[:, 1] / c[:, 2], np.ones(f.size)])
    depth = capsule_hit_depth(d, ends_cam[f, k, 0], ends_cam[f, k, 1], radii[f, k])
    behind = depth < c[:, 2]
    hidden[f[behind], m[behind]] = True
    return hidden


@dataclass(frozen=True, eq=False)
class _Seen:
    """The marker images one camera would see (steps 1 and 2), one row per (frame, marker)."""

    f_idx: I8
    m_idx: I8
    xy: F8  # (n, 2) distorted px
    area: F8  # (n,) px^2
    radius: F8  # (n,) px
    dist: F8  # (n,) metres from the camera centre
    true_xy: F8  # (F, M, 2), every marker in front, hidden or not


@dataclass(frozen=True, eq=False)
class _Groups:
    """Seen markers merged into blobs (step 3), with the self-occlusion of overlapping discs."""

    n: int
    shows: B1  # per seen marker: enough of its disc uncovered
    total: F8  # per group: visible area, px^2
    shown: B1  # per group: something shows
    gx: F8
    gy: F8
    count: I8
    border: B1
    frame: I8
    order: I8  # seen markers that show, by group, largest visible area first
    lab_sorted: I8  # their groups
    rank: I8  # their rank within the group


def _seen_markers(
    camera: Camera,
    points: F8,
    caps: tuple[F8, F8] | None,
    model: ObservationModel,
    hidden: B1 | None,
) -> _Seen:
    """Steps 1 and 2: project every known marker, then drop the hidden and the body-occluded."""
    n_frames, n_markers = points.shape[:2]
    r_m = 0.5 * model.marker_diameter_m
    # 1. Projection of every known marker in front of the camera.
    centres_cam = points @ camera.R_cam_from_world.T + camera.t_cam_from_world  # (F, M, 3)
    with np.errstate(invalid="ignore"):
        front = np.isfinite(centres_cam).all(axis=2) & (centres_cam[..., 2] > r_m * 1.01)
    f_idx, m_idx = np.nonzero(front)
    true_xy = np.full((n_frames, n_markers, 2), np.nan)
    xy, area = _sphere_images(camera, centres_cam[f_idx, m_idx], r_m)
    true_xy[f_idx, m_idx] = xy
    keep = camera.in_image(xy) & np.isfinite(xy).all(axis=1) & (area > 0)
    # 2. Deliberate hiding, then body occlusion by the centre ray.
    if hidden is not None:
        keep &= ~hidden[f_idx, m_idx]
    if caps is not None and keep.any():
        candidate = np.zeros((n_frames, n_markers), dtype=bool)
        candidate[f_idx[keep], m_idx[keep]] = True
        keep &= ~_hidden_by_body(centres_cam, candidate, caps, camera)[f_idx, m_idx]
    f_idx, m_idx, xy, area = f_idx[keep], m_idx[keep], xy[keep], area[keep]
    radius = np.sqrt(area / np.pi)
    dist = np.linalg.norm(centres_cam[f_idx, m_idx], axis=1)
    return _Seen(f_idx, m_idx, xy, area, radius, dist, true_xy)


def _merge(seen: _Seen, model: ObservationModel, size: tuple[int, int]) -> _Groups:
    """Step 3: pairs of the same frame whose discs overlap (or closer than merge_px) merge."""
    w, h = size
    xy, radius, area, f_idx = seen.xy, seen.radius, seen.area, seen.f_idx
    n = len(f_idx)
    reach = 2.0 * float(radius.max()) if n else 0.0
    if model.merge_px is not None:
        reach = max(reach, float(model.merge_px))
    spread = 10.0 * (max(w, h) + reach + 1.0)  # frames far apart in the tree
    tree = cKDTree(np.column_stack([xy, f_idx * spread]))
    pairs = tree.query_pairs(reach + 1e-9, output_type="ndarray") if n > 1 else np.empty((0, 2))
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    a, b = pairs[:, 0], pairs[:, 1]
    gap = np.linalg.norm(xy[a] - xy[b], axis=1)
    overlap = gap < radius[a] + radius[b]
    merge = overlap if model.merge_px is None else gap < model.merge_px
    graph = coo_matrix((np.ones(int(merge.sum())), (a[merge], b[merge])), shape=(n, n))
    n_groups, label = connected_components(graph, directed=False)
    # Self-occlusion: the nearer disc hides its overlap with the farther one.
    fraction = np.ones(n)
    if model.occlusion and overlap.any():
        oa, ob = a[overlap], b[overlap]
        lens = _lens_area(gap[overlap], radius[oa], radius[ob])
        far = np.where(seen.dist[oa] > seen.dist[ob], oa, ob)
        fraction -= np.bincount(far, weights=lens, minlength=n) / area
    shows = fraction >= MIN_VISIBLE_FRACTION
    weight = np.where(shows, area * np.clip(fraction, 0.0, 1.0), 0.0)
    total = np.asarray(np.bincount(label, weights=weight, minlength=n_groups), np.float64)
    # A group with nothing showing (a hidden marker that merge_px kept apart) is no blob.
    shown = total > 0
    safe = np.where(shown, total, 1.0)
    gx = np.bincount(label, weights=weight * xy[:, 0], minlength=n_groups) / safe
    gy = np.bincount(label, weights=weight * xy[:, 1], minlength=n_groups) / safe
    count = np.bincount(label, weights=shows, minlength=n_groups).astype(np.int64)
    crosses = shows & (
        (xy[:, 0] - radius < -0.5)
        | (xy[:, 0] + radius > w - 0.5)
        | (xy[:, 1] - radius < -0.5)
        | (xy[:, 1] + radius > h - 0.5)
    )
    border = np.bincount(label, weights=crosses, minlength=n_groups) > 0
    g_frame = np.zeros(n_groups, dtype=np.int64)
    g_frame[label] = f_idx
    # Members of each group, largest visible area first; hidden members are left out.
    order = np.lexsort((-weight, label))
    order = order[shows[order]]
    lab_sorted = label[order]
    starts = np.searchsorted(lab_sorted, np.arange(n_groups))
    rank = np.arange(len(order)) - starts[lab_sorted]
    return _Groups(
        n_groups, shows, total, shown, gx, gy, count, border, g_frame, order, lab_sorted, rank
    )


def _observe_camera(
    camera: Camera,
    points: F8,
    caps: tuple[F8, F8] | None,
    model: ObservationModel,
    rng: np.random.Generator,
    hidden: B1 | None = None,
) -> _CameraBlobs:
    """One camera's blobs: the model's steps in order (module notes), random draws in order."""
    n_frames, n_markers = points.shape[:2]
    w, h = camera.size
    # Static reflections are drawn first, so that they stay put whatever the motion.
    n_ref = int(model.static_reflections)
    ref_xy = np.column_stack(
        [rng.uniform(0.05 * w, 0.95 * w, n_ref) - 0.5, rng.uniform(0.05 * h, 0.95 * h, n_ref) - 0.5]
    )
    ref_area = np.pi * rng.uniform(*_REFLECTION_RADIUS_PX, n_ref) ** 2
    seen = _seen_markers(camera, points, caps, model, hidden)
    groups = _merge(seen, model, camera.size)
    n_groups, count, order, lab_sorted = groups.n, groups.count, groups.order, groups.lab_sorted

    # 4. Drops.
    kept = (rng.random(n_groups) >= model.drop_rate) & groups.shown
    visible = np.zeros((n_frames, n_markers), dtype=bool)
    member_kept = kept[lab_sorted]
    visible[seen.f_idx[order[member_kept]], seen.m_idx[order[member_kept]]] = True
    width = int(count.max()) if n_groups else 1
    members = []
    for k in range(max(width, 1)):
        col = np.full(n_groups, -1, dtype=np.int64)
        sel = groups.rank == k
        col[lab_sorted[sel]] = seen.m_idx[order[sel]]
        members.append(col[kept])
    # 5. Noise, then clip to the image.
    g = np.flatnonzero(kept)
    noise = rng.normal(0.0, model.noise_px, (len(g), 2))
    mx = np.clip(groups.gx[g] + noise[:, 0], -0.5, w - 0.5)
    my = np.clip(groups.gy[g] + noise[:, 1], -0.5, h - 0.5)
    flags = np.where(count[g] >= 2, int(BlobFlag.MERGED), 0) | np.where(
        groups.border[g], int(BlobFlag.AT_BORDER), 0
    )

    # 6. False blobs, 7. static reflections.
    n_false = rng.poisson(model.false_per_camera_frame, n_frames)
    false_frame = np.repeat(np.arange(n_frames, dtype=np.int64), n_false)
    k_false = len(false_frame)
    false_x = rng.uniform(-0.5, w - 0.5, k_false)
    false_y = rng.uniform(-0.5, h - 0.5, k_false)
    false_area = np.pi * rng.uniform(*_FALSE_RADIUS_PX, k_false) ** 2
    ref_frame = np.repeat(np.arange(n_frames, dtype=np.int64), n_ref)
    k_ref = len(ref_frame)
    extra = k_false + k_ref
    return _CameraBlobs(
        frame=np.concatenate([groups.frame[g], false_frame, ref_frame]),
        x=np.concatenate([mx, false_x, np.tile(ref_xy[:, 0], n_frames)]),
        y=np.concatenate([my, false_y, np.tile(ref_xy[:, 1], n_frames)]),
        area=np.concatenate([groups.total[g], false_area, np.tile(ref_area, n_frames)]),
        count=np.concatenate([count[g], np.ones(extra, np.int64)]),
        flags=np.concatenate([flags.astype(np.int64), np.zeros(extra, np.int64)]),
        members=[np.concatenate([col, np.full(extra, -1, np.int64)]) for col in members],
        visible=visible,
        true_xy=seen.true_xy,
    )


def observe(
    motion: MarkerMotion | Trajectories | ArrayLike,
    rig: Rig,
    model: ObservationModel = ObservationModel(),
    capsules: BodyCapsules | None = None,
    *,
    fps: float | None = None,
    names: Sequence[str] | None = None,
    hidden: ArrayLike | None = None,
) -> Observation:
    """Blobs that the rig's cameras would detect of a motion, corrupted by ``model``.

    Parameters
    ----------
    motion : MarkerMotion, Trajectories or (F, M, 3) float array
        True marker centres per camera frame, metres, world frame, NaN where
        unknown. Frame ``k`` of the motion is frame ``k`` of the blobs.
    rig : Rig
        The cameras (all synchronised, one frame per motion sample).
    model : ObservationModel
        The corruptions and the seed.
    capsules : BodyCapsules, optional
        Occluders; by default :func:`~opticap.synth.motion.body_capsules` of the
        motion when its markers are the CMU set, else none (markers then hide
        only each other). Ignored when ``model.occlusion`` is False.
    fps : float, optional
        Frame rate of the truth; default the motion's (100 Hz for an array).
    names : sequence of str, optional
        Marker names; default the motion's (``m0, m1, ...`` for an array).
    hidden : (F, M) bool array, optional
        Markers hidden from every camera in those frames (covered), applied
        with occlusion (step 2): no blob, no merging, no hiding of others;
        ``true_xy_px`` still holds their true centroids. ``None`` (default)
        or all False: nothing changes.

    Returns
    -------
    Observation

    Raises
    ------
    SceneError
        For a motion of the wrong shape, names that do not match, bad capsules,
        a ``hidden`` mask of the wrong shape.
    """
    if not isinstance(model, ObservationModel):
        raise SceneError(f"model: expected an ObservationModel, got {type(model).__name__}")
    points, marker_names, rate = _motion_arrays(motion, fps, names)
    caps = _capsule_arrays(points, marker_names, capsules, model)
    mask = None
    if hidden is not None:
        mask = np.asarray(hidden)
        if mask.shape != points.shape[:2] or mask.dtype != np.bool_:
            raise SceneError(
                f"hidden: expected a bool array of shape {points.shape[:2]}, "
                f"got {mask.dtype} {mask.shape}"
            )
    seeds = np.random.SeedSequence(int(model.seed)).spawn(len(rig))
    parts = [
        _observe_camera(cam, points, caps, model, np.random.default_rng(s), mask)
        for cam, s in zip(rig.cameras, seeds, strict=True)
    ]
    width = max(len(p.members) for p in parts) if parts else 1
    camera = np.concatenate([np.full(len(p.frame), i, dtype=np.int16) for i, p in enumerate(parts)])
    frame = np.concatenate([p.frame for p in parts])
    x = np.concatenate([p.x for p in parts])
    y = np.concatenate([p.y for p in parts])
    members = np.column_stack(
        [
            np.concatenate(
                [p.members[k] if k < len(p.members) else np.full(len(p.frame), -1) for p in parts]
            )
            for k in range(width)
        ]
    ).astype(np.int64)
    order = np.lexsort((x, y, camera, frame))  # raster order within each camera and frame
    blobs = Blobs(
        frame=frame[order],
        camera=camera[order],
        x=x[order],
        y=y[order],
        area=np.concatenate([p.area for p in parts])[order],
        count=np.concatenate([p.count for p in parts])[order],
        flags=np.concatenate([p.flags for p in parts])[order],
        camera_names=rig.names,
        metadata={"source": "opticap.synth.observe", "model": dataclasses.asdict(model)},
    ).with_undistortion(rig)
    members = members[order]
    members.setflags(write=False)
    marker = members[:, 0].copy()
    marker.setflags(write=False)
    visible = np.stack([p.visible for p in parts], axis=1)
    true_xy = np.stack([p.true_xy for p in parts], axis=1)
    visible.setflags(write=False)
    true_xy.setflags(write=False)
    truth = Trajectories.from_positions(
        points, marker_names, rate, labelled=True, metadata={"source": "opticap.synth.observe"}
    )
    logger.debug(
        "observe: %d frames, %d cameras, %d markers -> %d blobs",
        points.shape[0],
        len(rig),
        points.shape[1],
        len(blobs),
    )
    return Observation(blobs, marker, members, visible, true_xy, truth, model)


def real_motion_take(
    n_cameras: int,
    n_frames: int,
    seed: int = 0,
    model: ObservationModel = ObservationModel(),
    *,
    fps: float = 100.0,
    start_s: float = 0.0,
    size: tuple[int, int] = (1280, 1024),
    hidden: ArrayLike | None = None,
    markers: Mapping[str, Sequence[str]] | None = None,
) -> tuple[Rig, Observation]:
    """The packaged CMU walk seen by a ring of cameras, corrupted by ``model``.

    The CMU excerpt (:func:`~opticap.synth.motion.cmu_excerpt`, 41 markers,
    about 8 s) is placed at the volume's centre
    (:func:`~opticap.synth.motion.place_in_volume`), sampled at ``fps`` from
    ``start_s`` by its cubic spline, and observed by
    :func:`~opticap.synth.rigs.ring_rig` (``n_cameras`` on a 3.5 m ring, 2.5
    and 2.0 m high, realistic lens distortion) with the body's capsules as
    occluders.

    Parameters
    ----------
    n_cameras : int
        2 to 16 (4 and 8 are what the correspondence tests use).
    n_frames : int
        At most ``(duration - start_s) * fps + 1`` (796 at 100 Hz from 0 s).
    seed : int
        Seeds the rig (lens distortion, principal points, pose jitter);
        ``model.seed`` seeds the corruptions.
    model : ObservationModel
    fps : float, Hz
        Camera frame rate.
    start_s : float, seconds
        Where in the excerpt frame 0 is.
    size : (int, int), px
        Image width and height; the focal length follows
        :func:`~opticap.synth.rigs.preset_rig` (``0.8 * width`` for 5:4 images).
    hidden : (F, M) bool array, optional
        Markers covered in those frames (see :func:`observe`); M is the number
        of markers observed (41, or ``len(markers)``).
    markers : mapping of name to CMU marker names, optional
        Observe other markers than the CMU set: each is the mean of the CMU
        markers it names (for example
        :data:`opticap.model.markerset.SEED10_FROM_CMU41`); the body's capsules are
        then no occluders (markers hide only each other).

    Returns
    -------
    rig : Rig
    observation : Observation

    Raises
    ------
    SceneError
        When ``n_frames`` runs past the excerpt, or a camera sees less than 90 %
        of the marker-frames inside its image (a rig that misses the performer).
    """
    if not 2 <= n_cameras <= 16:
        raise SceneError(f"n_cameras: expected 2 to 16, got {n_cameras}")
    if not (math.isfinite(fps) and fps > 0) or not (math.isfinite(start_s) and start_s >= 0):
        raise SceneError(f"fps, start_s: expected fps > 0 and start_s >= 0, got {fps}, {start_s}")
    recorded = place_in_volume(cmu_excerpt())
    available = math.floor((recorded.duration_s - start_s) * fps + 1e-6) + 1
    if not 1 <= n_frames <= available:
        raise SceneError(
            f"n_frames: expected 1 to {max(available, 0)} ({fps:g} Hz from {start_s:g} s "
            f"of the {recorded.duration_s:.2f} s excerpt), got {n_frames}"
        )
    times = start_s + np.arange(n_frames) / fps
    points = MotionSampler(recorded).at(times)
    names = recorded.names
    if markers is not None:
        index = {n: k for k, n in enumerate(recorded.names)}
        unknown = [m for group in markers.values() for m in group if m not in index]
        if unknown or not all(markers.values()):
            raise SceneError(f"markers: unknown or empty CMU marker groups: {unknown}")
        points = np.stack(
            [points[:, [index[m] for m in group]].mean(axis=1) for group in markers.values()],
            axis=1,
        )
        names = tuple(markers)
    w, h = size
    focal = 0.98 * w if w / h > 1.4 else 0.8 * w
    rig = ring_rig(n_cameras, size, focal_px=focal, seed=seed)
    obs = observe(points, rig, model, fps=fps, names=names, hidden=hidden)
    known = max(int(np.isfinite(points).all(axis=-1).sum()), 1)
    for c, cam in enumerate(rig.cameras):
        share = float(cam.in_image(obs.true_xy_px[:, c].reshape(-1, 2)).sum() / known)
        if share < 0.9:
            raise SceneError(
                f"camera {cam.name!r} sees only {100 * share:.0f} % of the marker-frames "
                "inside its image: the rig misses the performer"
            )
    return rig, obs
