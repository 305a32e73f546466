"""Marker motion for synthetic takes: real human motion and procedural motions.

Everything here is in opticap's world frame: right-handed, metres, **z up**,
the floor at z = 0.

- :func:`cmu_excerpt` is a packaged window of CMU subject 1, trial 1 (41
  markers at 120 Hz); :func:`place_in_volume` moves it to the capture volume.
- :func:`resample` and :class:`MotionSampler` give positions at camera frame
  times, or at any time (motion blur), by a cubic spline through the valid
  samples of each marker: gaps of up to ``max_gap_s`` (0.1 s) are bridged,
  longer gaps stay NaN, and nothing is extrapolated.
- :func:`rigidify` makes each body segment of three or more markers exactly
  rigid (constant intra-segment distances) while staying close to the
  recording.
- :func:`body_capsules` gives occluder capsules along the limbs, torso and
  head, which never contain a marker.
- :func:`static_grid`, :func:`rigid_body_spin`, :func:`random_smooth` and
  :func:`orbit` are procedural motions for unit tests.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from opticap.io.c3d import MarkerMotion
from opticap.labelling.rigid import kabsch
from opticap.model.arrays import B1, F8, IP

__all__ = [
    "CMU_CAPSULE_RADII_M",
    "CMU_EXCERPT_FILE",
    "CMU_SEGMENTS",
    "R_WORLD_FROM_CMU_C3D",
    "BodyCapsules",
    "MotionSampler",
    "SegmentFit",
    "body_capsules",
    "cmu_excerpt",
    "orbit",
    "place_in_volume",
    "random_smooth",
    "resample",
    "rigid_body_spin",
    "rigidify",
    "static_grid",
]

logger = logging.getLogger(__name__)


#: Name of the packaged CMU excerpt in ``opticap/data``.
CMU_EXCERPT_FILE = "cmu_01_01_excerpt.npz"

#: Rotation from the CMU C3D lab frame to opticap's world frame. The CMU C3D
#: files (Vicon) are already z up with the floor at z = 0 (toe markers at
#: 40-80 mm, head markers at 1.6-1.7 m), so this is the identity. (The CMU
#: ASF/AMC and BVH exports are y up; the C3D files are not.)
R_WORLD_FROM_CMU_C3D: F8 = np.eye(3)
R_WORLD_FROM_CMU_C3D.setflags(write=False)

#: Body segments of the CMU 41-marker set, each marker in one segment only.
#: Thighs, shanks and hands have fewer than three markers: :func:`rigidify`
#: leaves them as recorded. The wrist markers belong to the forearm (they sit
#: on the distal radius and ulna), so the hand is the finger marker alone.
CMU_SEGMENTS: dict[str, tuple[str, ...]] = {
    "head": ("LFHD", "RFHD", "LBHD", "RBHD"),
    "thorax": ("C7", "T10", "CLAV", "STRN", "RBAC"),
    "pelvis": ("LFWT", "RFWT", "LBWT", "RBWT"),
    "l_upper_arm": ("LSHO", "LUPA", "LELB"),
    "r_upper_arm": ("RSHO", "RUPA", "RELB"),
    "l_forearm": ("LFRM", "LWRA", "LWRB"),
    "r_forearm": ("RFRM", "RWRA", "RWRB"),
    "l_hand": ("LFIN",),
    "r_hand": ("RFIN",),
    "l_thigh": ("LTHI", "LKNE"),
    "r_thigh": ("RTHI", "RKNE"),
    "l_shank": ("LSHN", "LANK"),
    "r_shank": ("RSHN", "RANK"),
    "l_foot": ("LHEE", "LTOE", "LMT5"),
    "r_foot": ("RHEE", "RTOE", "RMT5"),
}

#: Largest radius of each occluder capsule of :func:`body_capsules`, metres
#: (typical adult); the radius actually used is smaller where a marker is close.
CMU_CAPSULE_RADII_M: dict[str, float] = {
    "head": 0.10,
    "torso": 0.15,
    "l_upper_arm": 0.05,
    "r_upper_arm": 0.05,
    "l_forearm": 0.04,
    "r_forearm": 0.04,
    "l_thigh": 0.07,
    "r_thigh": 0.07,
    "l_shank": 0.05,
    "r_shank": 0.05,
}

#: The CMU markers :func:`body_capsules` needs.
CMU_BODY_MARKERS: tuple[str, ...] = (
    *("LFWT", "RFWT", "LBWT", "RBWT", "C7", "T10", "CLAV", "STRN"),
    *("LFHD", "RFHD", "LBHD", "RBHD"),
    *(f"{s}{m}" for s in "LR" for m in ("SHO", "ELB", "WRA", "WRB", "KNE", "ANK")),
)

_TIME_TOL_S = 1e-9

# From a lateral skin marker to the joint centre: half the joint's width plus
# a marker radius (adult elbow ~7 cm, knee ~10 cm, ankle ~7 cm wide).
_ELBOW_DEPTH_M = 0.045
_KNEE_DEPTH_M = 0.057
_ANKLE_DEPTH_M = 0.042
# From the acromion marker down the trunk to the shoulder joint centre.
_SHOULDER_DROP_M = 0.05


# --------------------------------------------------------------------------- the CMU excerpt


@functools.cache
def cmu_excerpt() -> MarkerMotion:
    """The packaged excerpt of CMU subject 1, trial 1, in opticap's world frame.

    Returns
    -------
    MarkerMotion
        41 markers (the CMU set without ``RBAC-1``) at 120 Hz, about 8 s,
        positions in metres, z up, floor at z = 0, as recorded (not centred:
        see :func:`place_in_volume`), NaN where the recording has a gap.
        ``first_frame`` is the frame number in ``01_01.c3d``. How the window
        was chosen: ``tools/make_cmu_excerpt.py`` and
        ``opticap/data/CMU_ACKNOWLEDGEMENT.txt``.
    """
    resource = resources.files("opticap").joinpath("data", CMU_EXCERPT_FILE)
    with resource.open("rb") as stream, np.load(stream, allow_pickle=False) as npz:
        points_mm = np.asarray(npz["points_mm"], dtype=np.float64)
        names = tuple(str(n) for n in npz["names"])
        rate_hz = float(npz["rate_hz"])
        first_frame = int(npz["first_frame"])
    points_world = points_mm @ R_WORLD_FROM_CMU_C3D.T * 1e-3
    return MarkerMotion(
        names=names,
        points_world=points_world,
        rate_hz=rate_hz,
        first_frame=first_frame,
        source_units="mm",
    )


def place_in_volume(
    motion: MarkerMotion,
    centre_xy: Sequence[float] = (0.0, 0.0),
    *,
    centre_on: Literal["box", "mean"] = "box",
    floor: Literal["recorded", "markers"] = "recorded",
    marker_radius_m: float = 0.007,
) -> MarkerMotion:
    """Translate a motion horizontally onto the centre of the capture volume.

    Parameters
    ----------
    motion : MarkerMotion
        Motion in a z-up frame, metres.
    centre_xy : (2,) float, metres
        Where the motion's horizontal centre goes.
    centre_on : {"box", "mean"}
        ``"box"`` (default): the centre of the horizontal bounding box of all
        valid samples of all markers, so that a motion that fits an ``s x s``
        square fits the square of side ``s`` around ``centre_xy`` (the CMU
        excerpt: 2 m); ``"mean"``: their mean horizontal position (for the
        excerpt 0.17 m off the box centre, as the performer lingers at one end).
    floor : {"recorded", "markers"}
        ``"recorded"`` keeps z as recorded (right for recordings whose floor is
        z = 0, as the CMU C3D files); ``"markers"`` shifts z so that the 1st
        percentile over frames of the lowest marker's height is
        ``marker_radius_m`` (a marker resting on the floor), for recordings
        with another floor height.
    marker_radius_m : float, metres
        Used by ``floor="markers"`` only.

    Returns
    -------
    MarkerMotion
        The translated motion (residuals kept).
    """
    centre = np.asarray(centre_xy, dtype=np.float64)
    if centre.shape != (2,) or not np.isfinite(centre).all():
        raise ValueError(f"centre_xy: expected 2 finite numbers, got {centre_xy!r}")
    points = motion.points_world
    valid = np.isfinite(points).all(axis=-1)
    if not valid.any():
        raise ValueError("motion: no valid sample to place")
    xy = points[valid][:, :2]
    if centre_on == "mean":
        current = xy.mean(axis=0)
    elif centre_on == "box":
        current = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    else:
        raise ValueError(f"centre_on: expected 'mean' or 'box', got {centre_on!r}")
    shift = np.zeros(3)
    shift[:2] = centre - current
    if floor == "markers":
        with np.errstate(all="ignore"):
            lowest = np.nanmin(np.where(valid, points[..., 2], np.nan), axis=1)
        lowest = lowest[np.isfinite(lowest)]
        shift[2] = marker_radius_m - float(np.percentile(lowest, 1.0))
    elif floor != "recorded":
        raise ValueError(f"floor: expected 'recorded' or 'markers', got {floor!r}")
    return MarkerMotion(
        names=motion.names,
        points_world=points + shift,
        rate_hz=motion.rate_hz,
        first_frame=motion.first_frame,
        source_units=motion.source_units,
        residuals_m=motion.residuals_m,
    )


# --------------------------------------------------------------------------- resampling


@dataclass(frozen=True, eq=False)
class _Piece:
    """One cubic spline over a run of valid samples, for a group of markers."""

    markers: IP
    t0_s: float
    t1_s: float
    spline: CubicSpline | None  # None: a single sample, held at t0 only
    single: F8  # (K, 3) the single sample when spline is None


class MotionSampler:
    """Marker positions at arbitrary times, by a cubic spline per marker.

    Parameters
    ----------
    motion : MarkerMotion
        The source motion.
    max_gap_s : float, default 0.1
        Gaps (runs of missing samples) lasting at most this long are bridged by
        the spline; a gap of ``n`` missing samples lasts ``n / rate_hz``.
        Inside a longer gap, and before the first or after the last valid
        sample of a marker, positions are NaN (no invented motion).

    Notes
    -----
    The spline is scipy's ``CubicSpline`` (not-a-knot ends) through the valid
    samples of one run; it passes through every sample, so at a sample time it
    returns the sample. A run of two samples is a straight line, of three a
    parabola; a single valid sample is returned only at its own time. Markers
    with the same gaps share one vector-valued spline.
    """

    def __init__(self, motion: MarkerMotion, *, max_gap_s: float = 0.1) -> None:
        if not (math.isfinite(max_gap_s) and max_gap_s >= 0):
            raise ValueError(f"max_gap_s: expected a finite value >= 0, got {max_gap_s!r}")
        self.names = motion.names
        self.rate_hz = motion.rate_hz
        self.max_gap_s = float(max_gap_s)
        self._pieces = self._fit(motion)

    def _fit(self, motion: MarkerMotion) -> list[_Piece]:
        points = motion.points_world
        times = motion.times_s
        valid = np.asarray(np.isfinite(points).all(axis=-1), dtype=bool)  # (F, M)
        max_missing = math.floor(self.max_gap_s * motion.rate_hz + 1e-6)
        groups: dict[bytes, list[int]] = {}
        for m in range(motion.n_markers):
            groups.setdefault(np.packbits(valid[:, m]).tobytes(), []).append(m)
        pieces = []
        for members in groups.values():
            markers = np.asarray(members, dtype=np.intp)
            (indices,) = np.nonzero(valid[:, markers[0]])
            if indices.size == 0:
                continue
            breaks = np.nonzero(np.diff(indices) - 1 > max_missing)[0] + 1
            for run in np.split(indices, breaks):
                values = points[run][:, markers, :]  # (n, K, 3)
                t_run = times[run]
                if run.size == 1:
                    pieces.append(_Piece(markers, t_run[0], t_run[0], None, values[0]))
                    continue
                spline = CubicSpline(t_run, values.reshape(run.size, -1), axis=0)
                pieces.append(_Piece(markers, t_run[0], t_run[-1], spline, values[0]))
        return pieces

    def at(self, times_s: ArrayLike) -> F8:
        """Positions at ``times_s``.

        Parameters
        ----------
        times_s : (T,) float, seconds since the source's first sample

        Returns
        -------
        (T, M, 3) float64, metres, NaN where the marker is unknown at that time.
        """
        t = np.asarray(times_s, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"times_s: expected shape (T,), got {t.shape}")
        out = np.full((t.size, len(self.names), 3), np.nan)
        for piece in self._pieces:
            inside = (t >= piece.t0_s - _TIME_TOL_S) & (t <= piece.t1_s + _TIME_TOL_S)
            if not inside.any():
                continue
            rows = np.nonzero(inside)[0]
            if piece.spline is None:
                out[np.ix_(rows, piece.markers)] = piece.single
                continue
            tq = np.clip(t[rows], piece.t0_s, piece.t1_s)
            values = piece.spline(tq).reshape(rows.size, piece.markers.size, 3)
            out[np.ix_(rows, piece.markers)] = values
        return out


def resample(
    motion: MarkerMotion,
    rate_hz: float,
    times_s: ArrayLike | None = None,
    *,
    max_gap_s: float = 0.1,
) -> MarkerMotion:
    """Resample a motion to another rate (for example a camera's 25 fps).

    Parameters
    ----------
    motion : MarkerMotion
        The source.
    rate_hz : float
        The new rate.
    times_s : (T,) float, seconds since the source's first sample, optional
        Sample times, evenly spaced by ``1 / rate_hz`` (a camera that starts
        later than the source); by default ``0, 1/rate_hz, ...`` up to the
        source's last sample.
    max_gap_s : float
        See :class:`MotionSampler`.

    Returns
    -------
    MarkerMotion
        ``first_frame`` 0, no residuals; NaN inside long gaps.
    """
    rate = float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate_hz: expected a finite rate > 0, got {rate_hz!r}")
    if times_s is None:
        count = math.floor(motion.duration_s * rate + 1e-6) + 1 if motion.n_frames else 0
        t = np.arange(count, dtype=np.float64) / rate
    else:
        t = np.asarray(times_s, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"times_s: expected shape (T,), got {t.shape}")
        if t.size > 1 and not np.allclose(np.diff(t), 1.0 / rate, rtol=0, atol=1e-9):
            raise ValueError(f"times_s: expected times evenly spaced by 1 / rate_hz = {1 / rate} s")
    return MarkerMotion(
        names=motion.names,
        points_world=MotionSampler(motion, max_gap_s=max_gap_s).at(t),
        rate_hz=rate,
        first_frame=0,
        source_units=motion.source_units,
    )


# --------------------------------------------------------------------------- rigid segments


@dataclass(frozen=True, eq=False)
class SegmentFit:
    """How :func:`rigidify` treated one body segment.

    Attributes
    ----------
    name : str
        Segment name.
    markers : tuple of str, length K
        Its markers.
    rigid : bool
        Whether the segment was made rigid (False: left as recorded).
    reason : str
        Why it was left as recorded ("" when rigid).
    shape_local : (K, 3) float64, metres, segment frame
        Reference shape, centroid at the origin; NaN when not rigid.
    R_world_from_segment : (F, 3, 3) float64
        Rotation per frame; NaN in frames with fewer than 3 valid markers.
    t_world_from_segment : (F, 3) float64, metres
        Translation per frame (the posed centroid); NaN likewise.
    rms_change_m : float, metres
        RMS distance between the recorded and the rigid markers, over the
        samples valid in both; NaN when not rigid.
    max_change_m : float, metres
        Largest such distance.
    n_unposed_frames : int
        Frames with fewer than 3 valid markers, whose markers became NaN.
    """

    name: str
    markers: tuple[str, ...]
    rigid: bool
    reason: str
    shape_local: F8
    R_world_from_segment: F8
    t_world_from_segment: F8
    rms_change_m: float
    max_change_m: float
    n_unposed_frames: int


def _fit_segment(points: F8, n_iterations: int) -> tuple[F8, F8, F8, B1] | str:
    valid = np.asarray(np.isfinite(points).all(axis=-1), dtype=bool)  # (F, K)
    complete = np.nonzero(valid.all(axis=1))[0]
    if complete.size == 0:
        return "no frame sees all its markers"
    posed = valid.sum(axis=1) >= 3
    weights = (valid & posed[:, None]).astype(np.float64)
    shape = points[complete[0]] - points[complete[0]].mean(axis=0)
    for _ in range(n_iterations):
        rotation, translation, _ = kabsch(shape, points, weights)
        local = np.einsum("fji,fkj->fki", rotation, points - translation[:, None])
        local[weights == 0] = np.nan
        shape = np.nanmean(local, axis=0)
        shape = shape - shape.mean(axis=0)
    rotation, translation, _ = kabsch(shape, points, weights)
    rotation[~posed] = np.nan
    translation[~posed] = np.nan
    return shape, rotation, translation, posed


def rigidify(
    motion: MarkerMotion,
    segments: Mapping[str, Sequence[str]] = CMU_SEGMENTS,
    *,
    n_iterations: int = 3,
    fill_missing: bool = False,
) -> tuple[MarkerMotion, list[SegmentFit]]:
    """Make each body segment of three or more markers an exactly rigid body.

    For each segment, a reference shape is estimated (start: the first frame
    that sees all its markers; then ``n_iterations`` times: pose every frame by
    Kabsch without scale, bring the markers into the segment frame and average
    them), then every frame's pose is fitted to the recorded markers and the
    markers are replaced by the reference shape in that pose. Distances within
    a segment are then constant (to floating-point rounding).

    Parameters
    ----------
    motion : MarkerMotion
        The recording, metres.
    segments : mapping of segment name to marker names
        Each marker in one segment at most (markers in none stay as recorded).
        Default: :data:`CMU_SEGMENTS`.
    n_iterations : int, default 3
        Reference-shape refinements.
    fill_missing : bool, default False
        If True, a marker missing in a frame whose pose is known (>= 3 valid
        markers of its segment) is put where the rigid body says; if False it
        stays NaN.

    Returns
    -------
    motion : MarkerMotion
        The rigidified motion (no residuals). In frames where a rigid segment
        has fewer than 3 valid markers, its markers are NaN.
    fits : list of SegmentFit
        One per segment, in the order of ``segments``; segments of fewer than 3
        markers (or with no frame that sees them all) are ``rigid=False`` and
        left as recorded.
    """
    if n_iterations < 0:
        raise ValueError(f"n_iterations: expected >= 0, got {n_iterations}")
    seen: dict[str, str] = {}
    for segment, markers in segments.items():
        for marker in markers:
            if marker not in motion.names:
                raise ValueError(f"segments: marker {marker!r} of {segment!r} is not in the motion")
            if marker in seen:
                raise ValueError(
                    f"segments: marker {marker!r} is in both {seen[marker]!r} and {segment!r}"
                )
            seen[marker] = segment
    out = np.array(motion.points_world)
    fits = []
    n_frames = motion.n_frames
    for segment, markers in segments.items():
        names = tuple(markers)
        index = np.asarray([motion.index(m) for m in names], dtype=np.intp)
        recorded = motion.points_world[:, index, :]
        result = "fewer than 3 markers" if len(names) < 3 else _fit_segment(recorded, n_iterations)
        if isinstance(result, str):
            logger.info("segment %s left as recorded: %s", segment, result)
            fits.append(
                SegmentFit(
                    name=segment,
                    markers=names,
                    rigid=False,
                    reason=result,
                    shape_local=np.full((len(names), 3), np.nan),
                    R_world_from_segment=np.full((n_frames, 3, 3), np.nan),
                    t_world_from_segment=np.full((n_frames, 3), np.nan),
                    rms_change_m=float("nan"),
                    max_change_m=float("nan"),
                    n_unposed_frames=0,
                )
            )
            continue
        shape, rotation, translation, posed = result
        rigid = np.einsum("fij,kj->fki", rotation, shape) + translation[:, None]
        valid = np.isfinite(recorded).all(axis=-1)
        if not fill_missing:
            rigid[~valid] = np.nan
        both = valid & posed[:, None]
        change = np.linalg.norm(rigid[both] - recorded[both], axis=-1)
        out[:, index, :] = rigid
        fits.append(
            SegmentFit(
                name=segment,
                markers=names,
                rigid=True,
                reason="",
                shape_local=shape,
                R_world_from_segment=rotation,
                t_world_from_segment=translation,
                rms_change_m=float(np.sqrt(np.mean(change**2))) if change.size else 0.0,
                max_change_m=float(change.max()) if change.size else 0.0,
                n_unposed_frames=int((~posed).sum()),
            )
        )
    rigid_motion = MarkerMotion(
        names=motion.names,
        points_world=out,
        rate_hz=motion.rate_hz,
        first_frame=motion.first_frame,
        source_units=motion.source_units,
    )
    return rigid_motion, fits


# --------------------------------------------------------------------------- occluder capsules


@dataclass(frozen=True, eq=False)
class BodyCapsules:
    """Occluder capsules (cylinders with hemispherical ends) along a body.

    Attributes
    ----------
    names : tuple of str, length K
        Capsule names (keys of :data:`CMU_CAPSULE_RADII_M`).
    endpoints_world : (F, K, 2, 3) or (K, 2, 3) float64, metres
        The two ends of each capsule's axis (equal for a sphere); NaN where a
        marker it needs is missing (the renderer skips those).
    radii_m : (F, K) or (K,) float64, metres
        Radius per frame, NaN with the endpoints; may be 0.
    """

    names: tuple[str, ...]
    endpoints_world: F8
    radii_m: F8


def _unit(v: F8) -> F8:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _medial_step(lateral: F8, axis: F8, depth_m: float) -> F8:
    """Step of ``depth_m`` against ``lateral``, made perpendicular to the unit ``axis``.

    The step is shortened smoothly (to 0) when ``lateral`` comes within 30
    degrees of the axis, where the perpendicular direction is ill-defined.
    """
    perpendicular = lateral - np.sum(lateral * axis, axis=-1, keepdims=True) * axis
    norm = np.linalg.norm(perpendicular, axis=-1, keepdims=True)
    return -depth_m * perpendicular / np.maximum(norm, 0.5)


def _segment_distance(points: F8, a: F8, b: F8) -> F8:
    """Distance from points (F, M, 3) to segments a, b (F, K, 3): (F, K, M)."""
    ab = b - a  # (F, K, 3)
    ap = points[:, None, :, :] - a[:, :, None, :]  # (F, K, M, 3)
    denom = np.sum(ab * ab, axis=-1)[..., None]  # (F, K, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(denom > 0, np.sum(ap * ab[:, :, None, :], axis=-1) / denom, 0.0)
    s = np.clip(s, 0.0, 1.0)
    closest = a[:, :, None, :] + s[..., None] * ab[:, :, None, :]
    return np.linalg.norm(points[:, None, :, :] - closest, axis=-1)


def _cmu_axes(get: Callable[[str], F8]) -> dict[str, tuple[F8, F8]]:
    """Capsule axis endpoints (F, 3) from CMU markers."""
    pelvis = (get("LFWT") + get("RFWT") + get("LBWT") + get("RBWT")) / 4.0
    thorax = (get("C7") + get("T10") + get("CLAV") + get("STRN")) / 4.0
    head = (get("LFHD") + get("RFHD") + get("LBHD") + get("RBHD")) / 4.0
    up = _unit(thorax - pelvis)
    # Pelvis frame (x anterior, y left, z up) and Harrington's hip joint centres.
    asis_mid = 0.5 * (get("LFWT") + get("RFWT"))
    psis_mid = 0.5 * (get("LBWT") + get("RBWT"))
    width = np.linalg.norm(get("LFWT") - get("RFWT"), axis=-1, keepdims=True)
    depth = np.linalg.norm(asis_mid - psis_mid, axis=-1, keepdims=True)
    left_pelvis = _unit(get("LFWT") - get("RFWT"))
    back_to_front = asis_mid - psis_mid
    anterior = _unit(
        back_to_front - np.sum(back_to_front * left_pelvis, axis=-1, keepdims=True) * left_pelvis
    )
    superior = np.cross(anterior, left_pelvis)
    left_shoulders = _unit(get("LSHO") - get("RSHO"))
    axes = {"head": (head, head), "torso": (pelvis, thorax)}
    for side, sign in (("l", 1.0), ("r", -1.0)):
        s = side.upper()
        hip = (
            asis_mid
            + (-0.24 * depth - 0.0099) * anterior
            + sign * (0.33 * width + 0.0073) * left_pelvis
            + (-0.30 * width - 0.0109) * superior
        )
        shoulder = get(f"{s}SHO") - _SHOULDER_DROP_M * up
        lateral_arm = sign * left_shoulders
        lateral_leg = sign * left_pelvis
        humerus = _unit(get(f"{s}ELB") - shoulder)
        elbow = get(f"{s}ELB") + _medial_step(lateral_arm, humerus, _ELBOW_DEPTH_M)
        wrist = 0.5 * (get(f"{s}WRA") + get(f"{s}WRB"))
        femur = _unit(get(f"{s}KNE") - hip)
        knee = get(f"{s}KNE") + _medial_step(lateral_leg, femur, _KNEE_DEPTH_M)
        tibia = _unit(get(f"{s}ANK") - knee)
        ankle = get(f"{s}ANK") + _medial_step(lateral_leg, tibia, _ANKLE_DEPTH_M)
        axes[f"{side}_upper_arm"] = (shoulder, elbow)
        axes[f"{side}_forearm"] = (elbow, wrist)
        axes[f"{side}_thigh"] = (hip, knee)
        axes[f"{side}_shank"] = (knee, ankle)
    return axes


def body_capsules(
    points_world: ArrayLike,
    names: Sequence[str],
    *,
    marker_radius_m: float = 0.007,
    margin_m: float = 0.003,
    radii_m: Mapping[str, float] = CMU_CAPSULE_RADII_M,
) -> BodyCapsules:
    """Occluder capsules along the limbs, torso and head of a CMU-marked body.

    Axes: head, a sphere at the centre of the four head markers; torso, from
    the centre of the four waist markers to the centre of C7, T10, CLAV and
    STRN; upper arm, shoulder (the shoulder marker 5 cm down the trunk) to
    elbow; forearm, elbow to the midpoint of the wrist markers; thigh, hip
    (Harrington's regression from the waist markers) to knee; shank, knee to
    ankle. Elbow, knee and ankle are the lateral marker moved medially by
    4.5, 5.7 and 4.2 cm (half the joint's width plus a marker radius), along
    the body's left-right axis (shoulders for the arm, pelvis for the leg)
    made perpendicular to the limb.

    The radius of each capsule in each frame is its nominal radius
    (``radii_m``), made smaller where needed so that every marker of the body
    (its own and the others, e.g. a hand near the hip) stays outside:
    ``radius <= distance(marker centre, axis) - marker_radius_m - margin_m``,
    and at least 0. So no capsule ever hides a marker by containing it.

    Parameters
    ----------
    points_world : (F, M, 3) or (M, 3) float, metres
        Marker positions, NaN where missing.
    names : sequence of str, length M
        Marker names (the CMU set: LFWT, RFWT, LBWT, RBWT, C7, T10, CLAV,
        STRN, LFHD ..., LSHO, LELB, LWRA, LWRB, LKNE, LANK and their R twins).
    marker_radius_m, margin_m : float, metres
    radii_m : mapping of capsule name to nominal radius, metres
        Which capsules to make (default :data:`CMU_CAPSULE_RADII_M`, all ten).

    Returns
    -------
    BodyCapsules
        Endpoints (F, K, 2, 3) and radii (F, K), or (K, 2, 3) and (K,) for a
        single frame; NaN for a capsule whose markers are missing.
    """
    points = np.asarray(points_world, dtype=np.float64)
    single = points.ndim == 2
    if single:
        points = points[None]
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points_world: expected shape (F, M, 3) or (M, 3), got {points.shape}")
    names = tuple(names)
    if len(names) != points.shape[1]:
        raise ValueError(f"names: {len(names)} names for {points.shape[1]} markers")
    index = {n: i for i, n in enumerate(names)}

    def get(name: str) -> F8:
        if name not in index:
            raise ValueError(f"names: marker {name!r} is needed for the body capsules")
        return points[:, index[name], :]

    axes = _cmu_axes(get)
    unknown = sorted(set(radii_m) - set(axes))
    if unknown:
        raise ValueError(f"radii_m: unknown capsules {unknown}; known: {sorted(axes)}")
    capsule_names = tuple(radii_m)
    a = np.stack([axes[n][0] for n in capsule_names], axis=1)  # (F, K, 3)
    b = np.stack([axes[n][1] for n in capsule_names], axis=1)
    distance = _segment_distance(points, a, b)  # (F, K, M); NaN for missing markers
    with np.errstate(invalid="ignore"):
        nearest = np.min(np.where(np.isnan(distance), np.inf, distance), axis=-1)
    nominal = np.asarray([radii_m[n] for n in capsule_names], dtype=np.float64)
    radius = np.clip(np.minimum(nominal, nearest - marker_radius_m - margin_m), 0.0, None)
    missing = ~(np.isfinite(a).all(axis=-1) & np.isfinite(b).all(axis=-1))
    radius[missing] = np.nan
    endpoints = np.stack([a, b], axis=2)
    endpoints[missing] = np.nan
    if single:
        return BodyCapsules(capsule_names, endpoints[0], radius[0])
    return BodyCapsules(capsule_names, endpoints, radius)


# --------------------------------------------------------------------------- procedural motions


def _check_positive(**values: float) -> None:
    for key, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{key}: expected a finite value > 0, got {value!r}")


def _frame_count(duration_s: float, rate_hz: float) -> int:
    return math.floor(duration_s * rate_hz + 1e-6) + 1


def static_grid(
    n: int, spacing_m: float, z_m: float, *, n_frames: int = 10, rate_hz: float = 25.0
) -> MarkerMotion:
    """An ``n x n`` grid of still markers in the horizontal plane ``z = z_m``, centred on z axis.

    Marker ``grid_{row}_{col}`` sits at ``x = (col - (n-1)/2) * spacing_m``,
    ``y = (row - (n-1)/2) * spacing_m``.
    """
    if n < 1 or n_frames < 1:
        raise ValueError(f"n and n_frames: expected >= 1, got {n}, {n_frames}")
    _check_positive(spacing_m=spacing_m, rate_hz=rate_hz)
    offsets = (np.arange(n) - (n - 1) / 2.0) * spacing_m
    yy, xx = np.meshgrid(offsets, offsets, indexing="ij")
    grid = np.stack([xx.ravel(), yy.ravel(), np.full(n * n, float(z_m))], axis=-1)
    names = tuple(f"grid_{r:02d}_{c:02d}" for r in range(n) for c in range(n))
    return MarkerMotion(names, np.broadcast_to(grid, (n_frames, n * n, 3)), rate_hz)


def rigid_body_spin(
    n_markers: int = 4,
    *,
    radius_m: float = 0.08,
    duration_s: float = 4.0,
    rate_hz: float = 100.0,
    spin_hz: float = 0.5,
    travel_m: float = 0.5,
    centre_world: Sequence[float] = (0.0, 0.0, 1.0),
    seed: int = 0,
) -> MarkerMotion:
    """A few markers on a rigid body that spins and travels smoothly.

    The markers sit at random points (seeded) between ``radius_m / 2`` and
    ``radius_m`` from the body's origin, at least ``radius_m / 2`` apart. The
    body turns at ``spin_hz`` turns per second about a random axis and its
    origin follows a smooth figure-of-eight of width ``travel_m`` around
    ``centre_world``. Markers ``rb_0``, ``rb_1``, ...
    """
    if n_markers < 1:
        raise ValueError(f"n_markers: expected >= 1, got {n_markers}")
    _check_positive(radius_m=radius_m, duration_s=duration_s, rate_hz=rate_hz)
    rng = np.random.default_rng(seed)
    body = np.empty((0, 3))
    for _ in range(10_000):
        if len(body) == n_markers:
            break
        direction = rng.normal(size=3)
        candidate = direction / np.linalg.norm(direction) * rng.uniform(0.5, 1.0) * radius_m
        if len(body) == 0 or np.linalg.norm(body - candidate, axis=1).min() >= radius_m / 2:
            body = np.vstack([body, candidate])
    else:
        raise ValueError(f"n_markers: cannot place {n_markers} markers {radius_m / 2} m apart")
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    start = Rotation.random(random_state=rng)
    t = np.arange(_frame_count(duration_s, rate_hz)) / rate_hz
    spin = Rotation.from_rotvec(np.outer(2 * np.pi * spin_hz * t, axis))
    rotation = (spin * start).as_matrix()  # (F, 3, 3)
    phase = 2 * np.pi * t / duration_s
    path = np.stack(
        [0.5 * np.sin(phase), 0.25 * np.sin(2 * phase), 0.1 * np.sin(3 * phase)], axis=-1
    )
    origin = np.asarray(centre_world, dtype=np.float64) + travel_m * path
    points = np.einsum("fij,kj->fki", rotation, body) + origin[:, None, :]
    return MarkerMotion(tuple(f"rb_{k}" for k in range(n_markers)), points, rate_hz)


def random_smooth(
    n_markers: int,
    duration_s: float,
    rate_hz: float,
    seed: int,
    extent_m: float = 2.0,
    speed_m_s: float = 0.5,
    *,
    centre_world: Sequence[float] = (0.0, 0.0, 1.0),
) -> MarkerMotion:
    """Smooth random paths that stay inside a cube.

    Each coordinate of each marker is a sum of four sinusoids with random
    (seeded) phases, amplitudes summing to ``extent_m / 2`` and frequencies
    scaled so that the marker's RMS speed is ``speed_m_s``; so every marker
    stays within the cube of side ``extent_m`` around ``centre_world`` and
    moves smoothly (infinitely differentiable). Markers may pass close to
    each other. Markers ``rs_0``, ``rs_1``, ...
    """
    if n_markers < 1:
        raise ValueError(f"n_markers: expected >= 1, got {n_markers}")
    _check_positive(duration_s=duration_s, rate_hz=rate_hz, extent_m=extent_m, speed_m_s=speed_m_s)
    rng = np.random.default_rng(seed)
    n_terms = 4
    amplitude = rng.dirichlet(np.ones(n_terms), size=(n_markers, 3)) * (extent_m / 2)  # (M,3,K)
    relative_frequency = rng.uniform(0.5, 1.5, size=(n_markers, 3, n_terms))
    phase = rng.uniform(0, 2 * np.pi, size=(n_markers, 3, n_terms))
    # Mean square speed of sum a_k sin(w_k t + p): sum (a_k w_k)^2 / 2 over terms and axes.
    unit_ms = np.sum((amplitude * 2 * np.pi * relative_frequency) ** 2, axis=(1, 2)) / 2
    base_hz = speed_m_s / np.sqrt(unit_ms)  # (M,)
    frequency = relative_frequency * base_hz[:, None, None]
    t = np.arange(_frame_count(duration_s, rate_hz)) / rate_hz
    angle = 2 * np.pi * frequency[None] * t[:, None, None, None] + phase[None]
    points = np.sum(amplitude[None] * np.sin(angle), axis=-1)
    points = points + np.asarray(centre_world, dtype=np.float64)
    return MarkerMotion(tuple(f"rs_{k}" for k in range(n_markers)), points, rate_hz)


def orbit(
    n_markers: int = 3,
    *,
    radius_m: float = 0.5,
    period_s: float = 4.0,
    height_m: float = 1.0,
    duration_s: float = 4.0,
    rate_hz: float = 100.0,
    centre_xy: Sequence[float] = (0.0, 0.0),
) -> MarkerMotion:
    """Markers evenly spaced on a horizontal circle, going round it anticlockwise (seen from above).

    Marker ``orbit_k`` starts at angle ``2 pi k / n_markers`` from +x and
    turns once every ``period_s``. Markers ``orbit_0``, ``orbit_1``, ...
    """
    if n_markers < 1:
        raise ValueError(f"n_markers: expected >= 1, got {n_markers}")
    _check_positive(radius_m=radius_m, period_s=period_s, duration_s=duration_s, rate_hz=rate_hz)
    t = np.arange(_frame_count(duration_s, rate_hz)) / rate_hz
    angle = 2 * np.pi * (t[:, None] / period_s + np.arange(n_markers)[None] / n_markers)
    cx, cy = (float(c) for c in centre_xy)
    points = np.stack(
        [
            cx + radius_m * np.cos(angle),
            cy + radius_m * np.sin(angle),
            np.full(angle.shape, float(height_m)),
        ],
        axis=-1,
    )
    return MarkerMotion(tuple(f"orbit_{k}" for k in range(n_markers)), points, rate_hz)
