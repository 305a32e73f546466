"""Tracking: markers over time, with the matcher in the loop.

Per frame: every track predicts where its marker is; :meth:`Matcher.match_frame`
takes those predictions and picks the blobs near their projections first
(confirmed by triangulation), then finds the rest from geometry; the points
update their tracks. Points no track explains start new tracks, which count only
once they have been measured in ``confirm_frames`` frames in a row, so that a
ghost (a false 3D point that lives a frame or two) never becomes a trajectory.

The motion model is Kalman's, per axis and identical on the three axes: constant
velocity (default) or the seed's constant acceleration (state ``(x, v, a)``,
transition ``[[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]``), driven by white noise
whose discrete covariance follows from the frame rate. The filter's update takes
one variance per point for every direction, so one covariance matrix per track
serves all three axes; the gates that decide which point belongs to which track
use the point's full covariance from its rays (two rays meeting at a small angle
fix a point across them, poorly along them). A take's first frames are tracked
backwards first (``warm_start_s``), so that the forward pass starts with velocities.

A track that finds nothing coasts on its prediction (samples marked
``PREDICTED``) and is lost after ``coast_s`` seconds; its coasted samples after
the last measurement are dropped. A marker seen by one camera only still updates
its track along that camera's ray.

Re-identification: a point that appears where no measured track is claims the
coasting track whose prediction explains it best (Mahalanobis distance within
the gate). When two coasting tracks explain it nearly equally well, the choice
is undecidable: the point starts a new track and the ambiguity is recorded in
``metadata["ambiguities"]``. Identities never change silently.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from opticap._fast import flat_nonzero, nan_to_num, one_to_one
from opticap._memory import release_freed_memory
from opticap.blobs import Blobs
from opticap.match import FrameMatch, Matcher, MatchSettings, Predictions
from opticap.rig import Rig
from opticap.trajectories import Status, Trajectories, track_id

__all__ = ["Ambiguity", "TrackSettings", "Tracker", "track_take"]

logger = logging.getLogger(__name__)

MotionModel = Literal["velocity", "acceleration"]


@dataclass(frozen=True)
class TrackSettings:
    """Parameters of the tracker.

    Attributes
    ----------
    model : {"velocity", "acceleration"}
        Constant velocity, or the seed's constant acceleration.
    noise_m_s2 : float
        Velocity model: spectral density of the white acceleration, as a
        standard deviation over one second, m/s^2.
    noise_m_s3 : float
        Acceleration model: the same for the white jerk, m/s^3.
    measurement_m : float
        Standard deviation of a triangulated position beyond what its rays
        say (calibration, marker shape), metres.
    centroid_px : float
        Standard deviation of a blob centre, px: with the rays' angle and the
        distance to the cameras it sets each point's uncertainty.
    initial_speed_m_s : float
        Standard deviation of a new track's unknown velocity, m/s.
    gate_sigma : float
        A point may update a track when its Mahalanobis distance from the
        prediction is under this.
    max_gate_m : float
        ... and it lies within this many metres of the prediction (a track
        measured in the previous frame).
    reid_gate_m : float
        The same for a coasting track claiming a reappearing marker.
    coast_s : float
        A track unmeasured for longer than this is lost, seconds.
    confirm_s : float
        A new track counts once measured (by two cameras or more) in every
        frame for this long, seconds; at least three frames.
    confirm_two_s : float
        ... and for this long (at least ``confirm_s``) while no point of
        three cameras or more has measured it: a ghost, two cameras' blobs of
        different markers that happen to meet, is a two-camera point, and one
        may live several frames where the markers move alike. 0.05 s: on BTS
        (250 Hz) 36 tracks against 41 without it; 0.1 s gave 35 but the
        foot markers at the walk's start, seen by two cameras and dropping a
        frame now and then, got their tracks too late for the labelling's
        initial fit (the first 800 frames' labels 88.7 % against 97.9 %).
    reid_ratio : float
        A reappearing point is undecidable between two coasting tracks when
        the second's prediction lies less than this many times as far from it
        as the first's.
    single_camera : bool
        Update tracks from a blob seen by one camera only, along its ray.
    ray_gate_px : float
        ... when the blob lies within this many pixels of the projected
        prediction (and within the prediction's own gate).
    warm_start_s : float
        :func:`track_take` first tracks this long of the take's start
        backwards, and begins with the tracks that pass confirmed through its
        first frame, their velocities known: a track started from nothing has
        none for its first frames, and fast feet at a low frame rate move more
        in a frame than half the distance to a neighbouring marker. 0: off.
    second_image_m : float
        A point left over within this distance of a point a track measured in
        the previous frame has just taken is a second image of that marker
        (its blobs split into two groups, each a few millimetres off): it
        neither re-identifies a coasting track nor starts one. Of two such
        tracks whose points lie this close, the one measured the fewer frames
        in a row lets its point go: they hold one marker. Markers are never
        this close (a 20 mm gap is about the smallest between two real
        markers' centres). 0: off.
    ray_pin_s : float
        A sample of one camera's ray (``single_camera``) is known across the
        ray only; along it the forward filter guesses. When the track has
        samples of two cameras or more within this many seconds before and
        after it, the sample moves along its ray to the point nearest to
        where a polynomial through them puts the marker. 0: off.
    anisotropic : bool
        A point updates its track with its variance in the direction in which
        it moves the track (from its rays, as in the gate: a point of two
        nearly parallel rays is poorly known along them) where that is larger
        than its variance in general. A merged blob's centre 4 px off, with the
        opposite camera of a ring, made a point 26 mm off in depth; taken as
        known to a few millimetres it turned the track's velocity, and the
        single-camera updates that followed drifted along their ray (180 mm in
        five frames) onto a ghost.
    stitch_s, stitch_m : float
        After the take: a track that starts up to ``stitch_s`` seconds after
        another ended continues it when the lines through each one's samples
        nearest the gap, carried across, land within ``stitch_m`` metres (plus
        a quarter of the distance between the two ends) of the other's end,
        and no other track's end or start comes within ``reid_ratio`` times
        as close. Online the tracker sees only the side before the gap; here
        both. ``stitch_s`` 0: off.
    """

    model: MotionModel = "velocity"
    noise_m_s2: float = 20.0
    noise_m_s3: float = 50.0
    measurement_m: float = 0.0005
    centroid_px: float = 0.2
    initial_speed_m_s: float = 2.0
    gate_sigma: float = 4.0
    max_gate_m: float = 0.1
    reid_gate_m: float = 0.25
    coast_s: float = 1.5
    confirm_s: float = 0.04
    reid_ratio: float = 1.5
    single_camera: bool = True
    ray_gate_px: float = 5.0
    warm_start_s: float = 0.2
    second_image_m: float = 0.02
    ray_pin_s: float = 0.1
    confirm_two_s: float = 0.05
    anisotropic: bool = True
    stitch_s: float = 0.3
    stitch_m: float = 0.02

    def __post_init__(self) -> None:
        if self.model not in ("velocity", "acceleration"):
            raise ValueError(f"model: expected 'velocity' or 'acceleration', got {self.model!r}")
        for name in (
            "noise_m_s2",
            "noise_m_s3",
            "measurement_m",
            "centroid_px",
            "initial_speed_m_s",
            "gate_sigma",
            "max_gate_m",
            "reid_gate_m",
            "coast_s",
            "ray_gate_px",
            "stitch_m",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        for name, unit in (
            ("confirm_s", "seconds"),
            ("confirm_two_s", "seconds"),
            ("warm_start_s", "seconds"),
            ("stitch_s", "seconds"),
            ("ray_pin_s", "seconds"),
            ("second_image_m", "metres"),
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected >= 0 {unit}, got {value!r}")
        if not self.reid_ratio >= 1:
            raise ValueError(f"reid_ratio: expected >= 1, got {self.reid_ratio!r}")


@dataclass(frozen=True)
class Ambiguity:
    """A re-identification the tracker could not decide: a new track started instead."""

    frame: int
    new_track: str
    candidates: tuple[str, ...]

    def as_dict(self) -> dict[str, object]:
        return {
            "frame": self.frame,
            "new_track": self.new_track,
            "candidates": list(self.candidates),
        }


def _one_track_a_marker(
    points: NDArray[np.float64],
    point_track: NDArray[np.int64],
    run: NDArray[np.int64],
    within_m: float,
) -> None:
    """Two tracks that took points within ``within_m`` of each other hold one marker:
    the track with the shorter current run of measured frames lets its point go
    (``point_track`` changed in place; the point is then a second image)."""
    _release_one_of_two(np.ascontiguousarray(points), point_track, run, float(within_m))


@numba.njit(cache=True, nogil=True)
def _release_one_of_two(
    points: NDArray[np.float64],
    point_track: NDArray[np.int64],
    run: NDArray[np.int64],
    within_m: float,
) -> None:  # pragma: no cover - compiled
    """:func:`_one_track_a_marker`'s pass: claimed pairs in order (first point, then second)."""
    n = len(points)
    claimed = np.empty(n, np.int64)
    n_claimed = 0
    for i in range(n):
        if point_track[i] >= 0:
            claimed[n_claimed] = i
            n_claimed += 1
    close = np.zeros((n_claimed, n_claimed), np.bool_)  # as before any point lets go
    for a in range(n_claimed):
        i = claimed[a]
        for b in range(a + 1, n_claimed):
            j = claimed[b]
            dx = points[i, 0] - points[j, 0]
            dy = points[i, 1] - points[j, 1]
            dz = points[i, 2] - points[j, 2]
            close[a, b] = np.sqrt(dx * dx + dy * dy + dz * dz) < within_m
    for a in range(n_claimed):
        i = claimed[a]
        for b in range(a + 1, n_claimed):
            j = claimed[b]
            if not close[a, b] or point_track[i] < 0 or point_track[j] < 0:
                continue
            loser = i if run[point_track[i]] < run[point_track[j]] else j
            point_track[loser] = -1


def _second_images(
    points: NDArray[np.float64], point_track: NDArray[np.int64], within_m: float
) -> NDArray[np.bool_]:
    """Unclaimed points within ``within_m`` of a claimed one (the same marker again)."""
    out = np.zeros(len(points), dtype=bool)
    claimed = point_track >= 0
    free = flat_nonzero(~claimed)
    if not len(free) or not claimed.any():
        return out
    d = np.linalg.norm(points[free, None, :] - points[None, claimed, :], axis=-1)
    out[free] = nan_to_num(d, nan=np.inf).min(axis=1) < within_m
    return out


@numba.njit(cache=True, nogil=True)
def _gate_distances(
    z: NDArray[np.float64],
    pred: NDArray[np.float64],
    var_pred: NDArray[np.float64],
    lam: NDArray[np.float64],
    vec: NDArray[np.float64],
    limit_m: NDArray[np.float64],
    gate2: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:  # pragma: no cover
    """:meth:`Tracker._assign`'s gate: (n, T) squared distances of points ``z`` from
    predictions ``pred``, their Mahalanobis distances (the prediction's variance
    ``var_pred`` in every direction plus the point's principal variances ``lam``
    along its axes, the columns of ``vec``), and which pairs pass both the gate
    ``gate2`` and each track's distance limit ``limit_m``."""
    n, n_tracks = len(z), len(pred)
    d2 = np.empty((n, n_tracks))
    maha = np.empty((n, n_tracks))
    allowed = np.empty((n, n_tracks), np.bool_)
    for i in range(n):
        for j in range(n_tracks):
            dx = z[i, 0] - pred[j, 0]
            dy = z[i, 1] - pred[j, 1]
            dz = z[i, 2] - pred[j, 2]
            d2[i, j] = dx * dx + dy * dy + dz * dz
            m = 0.0
            for a in range(3):
                along = dx * vec[i, 0, a] + dy * vec[i, 1, a] + dz * vec[i, 2, a]
                m += along * along * (1.0 / (var_pred[j] + lam[i, a]))
            maha[i, j] = m
            allowed[i, j] = m <= gate2 and d2[i, j] <= limit_m[j] * limit_m[j]
    return d2, maha, allowed


_MAX_FLOAT = float(np.finfo(np.float64).max)


@numba.njit(cache=True, nogil=True)
def _ray_information(
    points: NDArray[np.float64],
    centres: NDArray[np.float64],
    focal: NDArray[np.float64],
    used: NDArray[np.bool_],
    centroid_px: float,
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """:meth:`Tracker._measurement_axes`' (K, 3, 3) information of each point: per
    used camera ``(focal / (centroid_px * distance))**2`` times the projector
    across the camera's ray (``I - u u^T``), plus the identity (a 1 m prior)."""
    n_points, n_cam = used.shape
    info = np.zeros((n_points, 3, 3))
    u = np.empty(3)
    for k in range(n_points):
        for c in range(n_cam):
            d0 = points[k, 0] - centres[c, 0]
            d1 = points[k, 1] - centres[c, 1]
            d2 = points[k, 2] - centres[c, 2]
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            w = (focal[c] / (centroid_px * dist)) ** 2 if used[k, c] else 0.0
            u[0], u[1], u[2] = d0 / dist, d1 / dist, d2 / dist
            for a in range(3):  # as nan_to_num
                if np.isnan(u[a]):
                    u[a] = 0.0
                elif np.isinf(u[a]):
                    u[a] = _MAX_FLOAT if u[a] > 0 else -_MAX_FLOAT
            for i in range(3):
                for j in range(3):
                    info[k, i, j] += w * ((1.0 if i == j else 0.0) - u[i] * u[j])
        for i in range(3):
            info[k, i, i] += 1.0
    return info


@numba.njit(cache=True, nogil=True)
def _single_blob_picks(
    cam: NDArray[np.int64],
    xu: NDArray[np.float64],
    yu: NDArray[np.float64],
    xy: NDArray[np.float64],
    depth: NDArray[np.float64],
    sigma_m: NDArray[np.float64],
    focal: NDArray[np.float64],
    gate_px: float,
    gate_sigma: float,
    ray_gate_px: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover
    """:meth:`Tracker._ray_updates`' choice of one free blob per unmeasured track.

    Camera by camera, each track (projected at ``xy`` (C, T, 2), ``depth`` (C, T))
    proposes its nearest blob in gate radii (``gate_px`` plus ``gate_sigma``
    times its uncertainty ``sigma_m`` in px, at most ``ray_gate_px``); a blob
    proposed by several tracks goes to the best score, and a track proposed
    several blobs keeps its best. Returns (track, blob, camera) in the order the
    choices were first made (the order of the dictionaries this replaced).
    """
    n_cam, n_tracks = depth.shape
    n = len(cam)
    score_b = np.full(n, np.inf)
    track_b = np.full(n, -1, np.int64)
    first = np.empty(n, np.int64)  # blobs in the order first proposed
    n_first = 0
    for c in range(n_cam):
        sel = np.flatnonzero(cam == c)
        if len(sel) == 0:
            continue
        ok = depth[c] > 0
        if not ok.any():
            continue
        radius = np.empty(n_tracks)
        for k in range(n_tracks):
            r = gate_px + gate_sigma * sigma_m[k] * focal[c] / (depth[c, k] if ok[k] else 1.0)
            radius[k] = min(r, ray_gate_px)
        for k in range(n_tracks):
            best_j, best_s = -1, np.inf
            for j in range(len(sel)):
                if ok[k]:
                    dx = xu[sel[j]] - xy[c, k, 0]
                    dy = yu[sel[j]] - xy[c, k, 1]
                    sc = np.sqrt(dx * dx + dy * dy) / radius[k]
                else:
                    sc = np.inf
                if np.isnan(sc):  # as argmin: the first NaN
                    best_j, best_s = j, sc
                    break
                if best_j < 0 or sc < best_s:
                    best_j, best_s = j, sc
            if best_s <= 1.0:
                b = sel[best_j]
                if track_b[b] < 0:
                    first[n_first] = b
                    n_first += 1
                    score_b[b], track_b[b] = best_s, k
                elif best_s < score_b[b]:
                    score_b[b], track_b[b] = best_s, k
    score_t = np.full(n_tracks, np.inf)
    blob_t = np.full(n_tracks, -1, np.int64)
    order = np.empty(n_tracks, np.int64)  # tracks in the order first chosen
    n_order = 0
    for q in range(n_first):
        b = first[q]
        k = track_b[b]
        if blob_t[k] < 0:
            order[n_order] = k
            n_order += 1
            score_t[k], blob_t[k] = score_b[b], b
        elif score_b[b] < score_t[k]:
            score_t[k], blob_t[k] = score_b[b], b
    ks = order[:n_order].copy()
    picks = blob_t[ks]
    return ks, picks, cam[picks]


def motion_matrices(
    model: MotionModel, dt: float, noise: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Transition ``F`` and process covariance ``Q`` (per axis) for a frame interval ``dt``.

    Continuous white noise on the highest derivative with spectral density ``noise**2``.
    """
    q = noise**2
    if model == "velocity":
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    else:
        F = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        Q = q * np.array(
            [
                [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                [dt**3 / 6, dt**2 / 2, dt],
            ]
        )
    return F, Q


@dataclass
class _Tracks:
    """The active tracks, as arrays (one row per track)."""

    k: int
    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    X: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2, 3)))
    P: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2, 2)))
    last: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    run: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    confirmed: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    wide: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))  # 3+ cameras once

    def __post_init__(self) -> None:
        self.X = np.zeros((0, self.k, 3))
        self.P = np.zeros((0, self.k, self.k))

    def __len__(self) -> int:
        return len(self.ids)

    def keep(self, mask: NDArray[np.bool_]) -> None:
        self.ids, self.X, self.P = self.ids[mask], self.X[mask], self.P[mask]
        self.last, self.run, self.confirmed = self.last[mask], self.run[mask], self.confirmed[mask]
        self.wide = self.wide[mask]

    def add(
        self, ids: NDArray[np.int64], X: NDArray[np.float64], P: NDArray[np.float64], frame: int
    ) -> None:
        n = len(ids)
        self.ids = np.concatenate([self.ids, ids])
        self.X = np.concatenate([self.X, X])
        self.P = np.concatenate([self.P, P])
        self.last = np.concatenate([self.last, np.full(n, frame, np.int64)])
        self.run = np.concatenate([self.run, np.ones(n, np.int64)])
        self.confirmed = np.concatenate([self.confirmed, np.zeros(n, bool)])
        self.wide = np.concatenate([self.wide, np.zeros(n, bool)])


#: Frames of samples the tracker gathers before packing them (:class:`_Samples`).
_PACK_FRAMES = 1000
#: Packs moved into the table between two returns of freed memory to the system.
_PACKS_PER_TRIM = 20


class _Samples:
    """The tracker's samples, packed a thousand frames at a time.

    Rows come a frame at a time as (n, 15) float64 (:func:`_samples`); each
    pack keeps frame and track id as int32, position, residuals and camera
    count, and the ray of the few single-camera samples alone: a long take's
    samples take 51 bytes each instead of 120.
    """

    def __init__(self) -> None:
        self._open: list[NDArray[np.float64]] = []
        self._open_frames = 0
        self.packs: list[dict[str, NDArray[Any]]] = []

    def append(self, rows: NDArray[np.float64]) -> None:
        self._open.append(rows)
        self._open_frames += 1
        if self._open_frames >= _PACK_FRAMES:
            self.pack()

    def pack(self) -> None:
        if not self._open:
            return
        rows = np.concatenate(self._open)
        self._open, self._open_frames = [], 0
        has_ray = flat_nonzero(np.isfinite(rows[:, 9]))
        self.packs.append(
            {
                "frame": rows[:, 0].astype(np.int32),
                "id": rows[:, 1].astype(np.int32),
                "xyz": rows[:, 2:5].copy(),
                "status": rows[:, 5].astype(np.uint8),
                "residual_px": rows[:, 6].copy(),
                "n_cameras": rows[:, 7].astype(np.int16),
                "residual_mm": rows[:, 8].copy(),
                "ray_row": has_ray.astype(np.int32),
                "ray": rows[has_ray, 9:15].copy(),
            }
        )


class Tracker:
    """The per-frame loop: predict, match with the predictions, update.

    Parameters
    ----------
    rig : Rig
    frame_rate : float, Hz
    settings : TrackSettings, optional
    match_settings : MatchSettings, optional
    """

    def __init__(
        self,
        rig: Rig,
        frame_rate: float,
        settings: TrackSettings | None = None,
        match_settings: MatchSettings | None = None,
    ) -> None:
        if not (np.isfinite(frame_rate) and frame_rate > 0):
            raise ValueError(f"frame_rate: expected a positive number of Hz, got {frame_rate!r}")
        self.settings = TrackSettings() if settings is None else settings
        self.matcher = Matcher(rig, match_settings)
        self.rig = rig
        self.frame_rate = float(frame_rate)
        s = self.settings
        noise = s.noise_m_s2 if s.model == "velocity" else s.noise_m_s3
        self.F, self.Q = motion_matrices(s.model, 1.0 / frame_rate, noise)
        self.k = self.F.shape[0]
        self.R = s.measurement_m**2
        self.max_coast = max(1, int(round(s.coast_s * frame_rate)))
        self.confirm_frames = max(3, int(round(s.confirm_s * frame_rate)))
        self.confirm_two_frames = max(self.confirm_frames, int(round(s.confirm_two_s * frame_rate)))
        self._confirmed_log: list[NDArray[np.int64]] = []
        self.tracks = _Tracks(self.k)
        self.next_id = 1
        # Samples, appended per frame: (frame, track id, x, y, z, status, residual_px,
        # n_cameras, residual_mm, and a single-camera sample's ray)
        self._rows = _Samples()
        self.ambiguities: list[Ambiguity] = []
        self._geo = self.matcher.geometry

    # ------------------------------------------------------------------ Kalman steps
    def _predict(self) -> None:
        t = self.tracks
        if not len(t):
            return
        t.X = np.einsum("ij,tjc->tic", self.F, t.X)
        t.P = self.F @ t.P @ self.F.T + self.Q

    def _update(
        self, idx: NDArray[np.int64], z: NDArray[np.float64], r: NDArray[np.float64]
    ) -> None:
        """Kalman update of tracks ``idx`` with positions ``z`` (K, 3) of variance ``r`` (K,)."""
        t = self.tracks
        P = t.P[idx]
        S = P[:, 0, 0] + r
        K = P[:, :, 0] / S[:, None]  # (K, k)
        innov = z - t.X[idx, 0, :]
        t.X[idx] += K[:, :, None] * innov[:, None, :]
        t.P[idx] = P - K[:, :, None] * K[:, None, :] * S[:, None, None]

    def _new_state(self, z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = len(z)
        X = np.zeros((n, self.k, 3))
        X[:, 0, :] = z
        P0 = np.zeros((self.k, self.k))
        P0[0, 0] = self.R
        P0[1, 1] = self.settings.initial_speed_m_s**2
        if self.k == 3:
            P0[2, 2] = (self.settings.initial_speed_m_s * self.frame_rate / 4) ** 2
        return X, np.broadcast_to(P0, (n, self.k, self.k)).copy()

    def start_from(self, backward: Tracker, frame: int) -> None:
        """Begin with the tracks a tracker run backwards carried confirmed through ``frame``.

        Their state is turned to forward time (velocity reversed; acceleration
        keeps its sign) and moved one frame back, so that this tracker's
        :meth:`step` of ``frame`` predicts it to ``frame``. They start confirmed,
        with new ids and no samples.
        """
        b = backward.tracks
        sel = flat_nonzero(b.confirmed & (b.last == frame))
        if not len(sel):
            return
        flip = np.ones(self.k)
        flip[1] = -1.0
        X = b.X[sel] * flip[None, :, None]
        P = b.P[sel] * np.outer(flip, flip)[None]
        back = np.linalg.inv(self.F)
        X = np.einsum("ij,tjc->tic", back, X)
        P = back @ P @ back.T
        n = len(sel)
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        t = self.tracks
        t.add(ids, X, P, frame - 1)
        t.run[-n:] = self.confirm_frames
        t.confirmed[-n:] = True
        t.wide[-n:] = True
        self._confirmed_log.append(ids)

    # ------------------------------------------------------------------ the frame
    def step(self, blobs: Blobs, rows: NDArray[np.int64], frame: int) -> FrameMatch:
        """Process one frame's blobs (``rows`` of ``blobs``); returns the frame's match."""
        s = self.settings
        t = self.tracks
        self._predict()
        confirmed = flat_nonzero(t.confirmed)
        pred = t.X[confirmed, 0, :]
        sigma = np.sqrt(t.P[confirmed, 0, 0])
        m = self.matcher.match_frame(
            blobs,
            rows,
            predictions=Predictions(pred, sigma) if len(confirmed) else None,
            frame=frame,
        )
        n_pts = len(m)
        # Gated global assignment of the points to the tracks (Mahalanobis distance from
        # each prediction); the matcher's predictions picked the blobs, this picks identities.
        # Tracks measured in the previous frame go first; coasting tracks may then claim
        # what is left (re-identification), where the choice is decidable.
        point_track = np.full(n_pts, -1, dtype=np.int64)  # row in self.tracks
        new_ambiguous: list[tuple[int, tuple[int, ...]]] = []
        r_all = self._measurement_variance(m, np.arange(n_pts))
        second = np.zeros(n_pts, dtype=bool)  # second images of a marker a track took
        axes = None
        if len(t) and n_pts:
            axes = self._measurement_axes(m)
            fresh = frame - t.last <= 1
            for first, group in ((True, flat_nonzero(fresh)), (False, flat_nonzero(~fresh))):
                free = flat_nonzero((point_track < 0) & ~second)
                if len(group) and len(free):
                    pt, ambiguous = self._assign(
                        group, m.points_world[free], (axes[0][free], axes[1][free]), frame
                    )
                    point_track[free] = pt
                    new_ambiguous += [(int(free[i]), c) for i, c in ambiguous]
                if first and s.second_image_m > 0:
                    _one_track_a_marker(m.points_world, point_track, t.run, s.second_image_m)
                    second = _second_images(m.points_world, point_track, s.second_image_m)

        # Updates.
        idx = flat_nonzero(point_track >= 0)
        tr = point_track[idx]
        r = r_all[idx]
        if axes is not None and len(idx) and s.anisotropic:
            innov = m.points_world[idx] - t.X[tr, 0, :]
            norm = np.linalg.norm(innov, axis=1)
            u = innov / np.where(norm > 0, norm, 1.0)[:, None]
            along = np.einsum("kj,kjl->kl", u, axes[1][idx])
            r_dir = np.einsum("kl,kl->k", along**2, axes[0][idx])
            r = np.where(norm > 0, np.maximum(r, r_dir), r)
        self._update(tr, m.points_world[idx], r)
        measured = np.zeros(len(t), dtype=bool)
        measured[tr] = True

        # Single-camera updates along rays for the confirmed tracks still unmeasured. They
        # refine the state but do not reset the loss clock: a track cannot live on one
        # camera's blobs alone for longer than it could coast.
        single_rows: list[tuple[int, int]] = []
        single_rays = np.zeros((0, 6))
        if s.single_camera:
            single_rows, single_rays = self._ray_updates(blobs, m, measured)

        # Record samples of existing tracks (measured and coasting).
        rec: list[NDArray[np.float64]] = []
        if len(idx):
            rec.append(
                _samples(
                    frame,
                    t.ids[tr],
                    m.points_world[idx],
                    Status.MEASURED,
                    m.residual_px[idx],
                    m.n_cameras[idx],
                    m.residual_mm[idx],
                )
            )
        if single_rows:
            ti = np.array([a for a, _ in single_rows], dtype=np.int64)
            rec.append(
                _samples(
                    frame,
                    t.ids[ti],
                    t.X[ti, 0, :],
                    Status.MEASURED,
                    np.full(len(ti), np.nan),
                    1,
                    ray=single_rays,
                )
            )
        t.last[measured] = frame
        t.run[measured] += 1
        t.run[~measured] = 0
        t.wide[tr] |= m.n_cameras[idx] >= 3
        newly = ~t.confirmed & (t.run >= self.confirm_frames)
        newly &= t.wide | (t.run >= self.confirm_two_frames)
        t.confirmed |= newly
        if newly.any():
            self._confirmed_log.append(t.ids[newly])
        single = np.zeros(len(t), dtype=bool)
        single[[a for a, _ in single_rows]] = True
        coasting = flat_nonzero(~measured & ~single & t.confirmed)
        if len(coasting):
            rec.append(
                _samples(
                    frame,
                    t.ids[coasting],
                    t.X[coasting, 0, :],
                    Status.PREDICTED,
                    np.full(len(coasting), np.nan),
                    0,
                )
            )
        # Tentative tracks that missed a frame die; confirmed ones are lost after coasting too long.
        alive = (measured | t.confirmed) & (frame - t.last <= self.max_coast)
        t.keep(alive)

        # New tracks from the points nobody claimed.
        new = flat_nonzero((point_track < 0) & ~second)
        if len(new):
            ids = np.arange(self.next_id, self.next_id + len(new), dtype=np.int64)
            self.next_id += len(new)
            X, P = self._new_state(m.points_world[new])
            t.add(ids, X, P, frame)
            rec.append(
                _samples(
                    frame,
                    ids,
                    m.points_world[new],
                    Status.MEASURED,
                    m.residual_px[new],
                    m.n_cameras[new],
                    m.residual_mm[new],
                )
            )
            for point, cands in new_ambiguous:
                k = int(flat_nonzero(new == point)[0])
                self.ambiguities.append(
                    Ambiguity(frame, track_id(int(ids[k])), tuple(track_id(c) for c in cands))
                )
        if rec:
            self._rows.append(np.concatenate(rec))
        return m

    def _measurement_variance(self, m: FrameMatch, idx: NDArray[np.int64]) -> NDArray[np.float64]:
        """Variance (m^2) of triangulated points: lateral noise over the rays' angle.

        A point from two nearly parallel rays is poorly known in depth; from many
        well-spread rays it is known to about the lateral noise.
        """
        if not len(idx):
            return np.zeros(0)
        geo = self._geo
        X = m.points_world[idx]
        depth = np.linalg.norm(X[:, None, :] - geo.centres[None, :, :], axis=2).mean(axis=1)
        lateral = self.settings.centroid_px * depth / float(np.mean(geo.K[:, 0, 0]))
        sin = np.maximum(np.sin(np.radians(m.ray_angle_deg[idx])), 0.05)
        n = np.maximum(m.n_cameras[idx].astype(np.float64) - 1.0, 1.0)
        spread = (lateral / sin) ** 2 / n
        return np.asarray(self.R + spread + (m.residual_mm[idx] / 1000.0) ** 2)

    def _measurement_axes(self, m: FrameMatch) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each point's covariance (m^2) as principal variances (K, 3) and axes (K, 3, 3).

        Every used camera's ray pins the point in the two directions across it,
        to ``centroid_px`` over the focal length times the distance; along the
        rays a point is known only as well as their spread allows (two nearly
        parallel rays: poorly in depth, well sideways). The inverse of the summed
        information, plus ``measurement_m`` and the point's own residual in every
        direction. Columns of the axes are the directions.
        """
        geo = self._geo
        info = _ray_information(
            m.points_world, geo.centres, geo.K[:, 0, 0].copy(), m.blob_rows >= 0,
            float(self.settings.centroid_px),
        )  # fmt: skip
        lam, vec = np.linalg.eigh(info)
        extra = self.R + (m.residual_mm / 1000.0) ** 2
        return 1.0 / lam + extra[:, None], vec

    def _assign(
        self,
        tracks: NDArray[np.int64],
        z: NDArray[np.float64],
        axes: tuple[NDArray[np.float64], NDArray[np.float64]],
        frame: int,
    ) -> tuple[NDArray[np.int64], list[tuple[int, tuple[int, ...]]]]:
        """Points ``z`` (n, 3) to rows of ``tracks``; -1 for none. Also the undecidable ones.

        The gate's covariance is the prediction's (the same in every direction)
        plus the point's (``axes``: principal variances and directions, as
        :meth:`_measurement_axes`): a point from nearly parallel rays may lie far
        from a prediction along them, not across them.
        """
        s = self.settings
        t = self.tracks
        lam, vec = axes
        coasting = frame - t.last[tracks] > 1
        limit = np.where(coasting, s.reid_gate_m, s.max_gate_m)
        d2_m, maha, allowed = _gate_distances(
            np.ascontiguousarray(z), t.X[tracks, 0, :], t.P[tracks, 0, 0], lam, vec, limit,
            float(s.gate_sigma**2),
        )  # fmt: skip
        out = np.full(len(z), -1, dtype=np.int64)
        ambiguous: list[tuple[int, tuple[int, ...]]] = []
        if not allowed.any():
            return out, ambiguous
        if one_to_one(allowed):
            # Each point fits one track at most and each track one point: the pairs are
            # the assignment, and no point has another candidate (nothing undecidable).
            i, j = allowed.nonzero()
            out[i] = tracks[j]
            return out, ambiguous
        big = 1e6
        cost = np.where(allowed, maha, big)
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
            if not allowed[i, j]:
                continue
            # Undecidable: another candidate track, unmeasured for a while too, nearly as good.
            others = flat_nonzero(allowed[i] & (np.arange(len(tracks)) != j))
            gap = frame - t.last[tracks[j]]
            if gap > 1 and len(others):
                dist = np.sqrt(d2_m[i])
                close = others[dist[others] < s.reid_ratio * dist[j]]
                close = close[frame - t.last[tracks[close]] > 1]
                if len(close):
                    ambiguous.append((i, tuple(int(t.ids[tracks[c]]) for c in [j, *close])))
                    continue
            out[i] = tracks[j]
        return out, ambiguous

    def _ray_updates(
        self, blobs: Blobs, m: FrameMatch, measured: NDArray[np.bool_]
    ) -> tuple[list[tuple[int, int]], NDArray[np.float64]]:
        """Update unmeasured confirmed tracks from single blobs near their projections.

        Returns (track row, blob row) per update, and (n, 6) each update's ray:
        camera centre and unit direction."""
        t = self.tracks
        cand = flat_nonzero(~measured & t.confirmed)
        unused = m.unused_rows
        if not len(cand) or not len(unused):
            return [], np.zeros((0, 6))
        xu, yu = blobs.xu[unused], blobs.yu[unused]
        finite = np.isfinite(xu)
        unused, xu, yu = unused[finite], xu[finite], yu[finite]
        cam_names = blobs.camera_names
        rig_index = np.array([self.rig.index(n) for n in cam_names])
        cam = rig_index[blobs.camera[unused]]
        geo = self._geo
        pred = t.X[cand, 0, :]
        xy, depth = geo.project(pred)  # (C, T, 2)
        sigma_m = np.sqrt(t.P[cand, 0, 0] + self.R)
        focal = geo.K[:, 0, 0].copy()
        ks, picks, cams = _single_blob_picks(
            cam, xu, yu, xy, depth, sigma_m, focal, float(self.matcher.settings.predict_px),
            float(self.settings.gate_sigma), float(self.settings.ray_gate_px),
        )  # fmt: skip
        chosen = zip(ks.tolist(), unused[picks].tolist(), cams.tolist(), strict=True)
        out: list[tuple[int, int]] = []
        rays: list[NDArray[np.float64]] = []
        for k, row, c in chosen:
            ti = int(cand[k])
            origin = geo.centres[c]
            ray = geo.rays(c, np.array([[blobs.xu[row], blobs.yu[row]]]))[0]
            x = t.X[ti, 0, :]
            z = origin + ray * float((x - origin) @ ray)
            lateral = (
                0.5 * float(np.linalg.norm(x - origin)) / float(focal[c])
            )  # 0.5 px at that depth
            self._update(np.array([ti]), z[None, :], np.array([max(self.R, lateral**2)]))
            out.append((ti, row))
            rays.append(np.concatenate([origin, ray]))
        return out, np.array(rays).reshape(-1, 6)

    # ------------------------------------------------------------------ the result
    def result(self, first_frame: int, n_frames: int) -> Trajectories:
        """The trajectories of every confirmed track, frames ``first_frame .. + n_frames``.

        The tracker's samples are consumed: each pack is freed once it is in
        the table, so a long take's samples and its table are never both held.
        """
        store = self._rows
        store.pack()
        packs = store.packs
        # Tracks that were ever confirmed (measured in confirm_frames frames in a row,
        # or confirm_two_frames where two cameras alone saw them).
        keep_ids = (
            np.unique(np.concatenate(self._confirmed_log))
            if self._confirmed_log
            else np.zeros(0, np.int64)
        )
        # Samples after a track's last measurement by two cameras or more are
        # extrapolations (coasted, or along one camera's ray) into nothing.
        last = np.full(self.next_id, -1, np.int64)
        for pk in packs:
            multi = (pk["status"] == Status.MEASURED) & (pk["n_cameras"] >= 2)
            np.maximum.at(last, pk["id"][multi], pk["frame"][multi])
        ids_sorted = keep_ids[last[keep_ids] >= 0]
        col_of = np.full(self.next_id, -1, np.int64)
        col_of[ids_sorted] = np.arange(len(ids_sorted))
        F, M = n_frames, len(ids_sorted)
        # Filled a pack's frames at a time (np.empty leaves the rest untouched).
        pos = np.empty((F, M, 3))
        st = np.empty((F, M), dtype=np.uint8)
        res = np.empty((F, M))
        res_mm = np.empty((F, M))
        ncam = np.empty((F, M), dtype=np.int16)
        ray_at: list[NDArray[np.int64]] = []
        ray_of: list[NDArray[np.float64]] = []
        done = 0

        def blank(stop: int) -> None:
            nonlocal done
            if stop > done:
                sl = slice(done, stop)
                pos[sl], st[sl], res[sl], res_mm[sl], ncam[sl] = np.nan, 0, np.nan, np.nan, 0
                done = stop

        n_moved = 0
        while packs:
            pk = packs.pop(0)
            frame = pk["frame"].astype(np.int64)
            tid = pk["id"].astype(np.int64)
            r = frame - first_frame
            c = col_of[tid]
            sel = (c >= 0) & (frame <= last[tid]) & (r >= 0) & (r < F)
            if len(r):
                blank(min(int(r.max()) + 1, F))
            r, c = r[sel], c[sel]
            pos[r, c] = pk["xyz"][sel]
            st[r, c] = pk["status"][sel]
            res[r, c] = pk["residual_px"][sel]
            res_mm[r, c] = pk["residual_mm"][sel]
            ncam[r, c] = pk["n_cameras"][sel]
            kept = sel[pk["ray_row"]]  # single-camera samples that are in the table
            on_ray = pk["ray_row"][kept]
            ray_at.append(np.column_stack([frame[on_ray] - first_frame, col_of[tid[on_ray]]]))
            ray_of.append(pk["ray"][kept])
            del pk
            n_moved += 1
            if n_moved % _PACKS_PER_TRIM == 0:
                release_freed_memory()  # the freed packs: not held beside the table
        blank(F)
        release_freed_memory()
        if self.settings.ray_pin_s > 0 and ray_at:
            reach = max(1, int(round(self.settings.ray_pin_s * self.frame_rate)))
            _pin_to_rays(pos, ncam, np.concatenate(ray_at), np.concatenate(ray_of), reach)
        stitched: list[dict[str, str]] = []
        if self.settings.stitch_s > 0:
            joins = _stitch(pos, st, ncam, self.frame_rate, self.settings)
            keep = np.ones(M, dtype=bool)
            for a, b in joins:
                put = st[:, b] != Status.MISSING
                pos[put, a], st[put, a], ncam[put, a] = pos[put, b], st[put, b], ncam[put, b]
                res[put, a], res_mm[put, a] = res[put, b], res_mm[put, b]
                keep[b] = False
                stitched.append(
                    {"track": track_id(int(ids_sorted[a])), "joined": track_id(int(ids_sorted[b]))}
                )
            # Joined columns dropped in place: a long take's table is not copied.
            for column in (pos, st, ncam, res, res_mm):
                _drop_columns(column, keep)
            ids_sorted = ids_sorted[keep]
        names = [track_id(int(i)) for i in ids_sorted]
        for column in (pos, st, res, res_mm, ncam):
            column.setflags(write=False)  # handed over, not copied
        return Trajectories(
            positions=pos,
            marker_ids=names,
            status=st,
            frame_rate=self.frame_rate,
            first_frame=first_frame,
            residual_px=res,
            residual_mm=res_mm,
            n_cameras=ncam,
            metadata={
                "stage": "track",
                "settings": asdict(self.settings),
                "match_settings": asdict(self.matcher.settings),
                "ambiguities": [a.as_dict() for a in self.ambiguities],
                "stitched": stitched,
            },
        )


#: :func:`_drop_columns` moves about this many values at a time.
_DROP_BLOCK_VALUES = 1 << 22


def _drop_columns(a: NDArray[Any], keep: NDArray[np.bool_]) -> None:
    """``a = a[:, keep]`` in place, for a (F, M, ...) array that owns its memory.

    The kept columns move forward in ``a``'s own buffer a block of frames at a
    time, and the buffer is then shrunk (``ndarray.resize``): a long take's
    table is never held twice.
    """
    if keep.all():
        return
    assert a.flags.owndata and a.flags.c_contiguous, "the table's own C-ordered buffer"
    n_frames, n_keep = a.shape[0], int(np.count_nonzero(keep))
    tail = a.shape[2:]
    per = n_keep * int(np.prod(tail, dtype=np.int64))  # values a frame, kept
    step = max(1, _DROP_BLOCK_VALUES // max(per, 1))
    flat = a.reshape(-1)  # a view: a is C-contiguous
    for lo in range(0, n_frames, step):
        hi = min(lo + step, n_frames)
        # The block is read (copied) before it is written: writes never pass reads.
        flat[lo * per : hi * per] = a[lo:hi, keep].reshape(-1)
    del flat
    a.resize((n_frames, n_keep, *tail), refcheck=False)


def _samples(
    frame: int,
    ids: NDArray[np.int64],
    xyz: NDArray[np.float64],
    status: Status,
    residual: NDArray[np.float64],
    ncam: NDArray[np.int16] | int,
    residual_mm: NDArray[np.float64] | float = np.nan,
    ray: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Sample rows: frame, track id, x, y, z, status, residual px, cameras,
    residual mm, and for a single-camera update its ray's origin and direction."""
    n = len(ids)
    out = np.empty((n, 15))
    out[:, 0] = frame
    out[:, 1] = ids
    out[:, 2:5] = xyz
    out[:, 5] = int(status)
    out[:, 6] = residual
    out[:, 7] = ncam
    out[:, 8] = residual_mm
    out[:, 9:15] = np.nan if ray is None else ray
    return out


def _ends(
    pos: NDArray[np.float64], good: NDArray[np.bool_], k: int, at_end: bool, n: int = 5
) -> tuple[int, NDArray[np.float64], NDArray[np.float64]] | None:
    """A track's last (or first) good frame, its position there and velocity (m a
    frame) from a line through its ``n`` good samples nearest that end (within
    ``3 n`` frames); None for a track with fewer than three."""
    rows = flat_nonzero(good[:, k])
    if len(rows) < 3:
        return None
    edge = int(rows[-1] if at_end else rows[0])
    near = rows[-n:] if at_end else rows[:n]
    near = near[np.abs(near - edge) <= 3 * n]
    if len(near) < 3:
        return edge, pos[edge, k], np.zeros(3)
    coef = np.polynomial.polynomial.polyfit(near - edge, pos[near, k], 1)
    return edge, coef[0], coef[1]


def _stitch(
    pos: NDArray[np.float64],
    st: NDArray[np.uint8],
    ncam: NDArray[np.int16],
    frame_rate: float,
    settings: TrackSettings,
) -> list[tuple[int, int]]:
    """Pairs (a, b) of columns where track b continues track a after a gap.

    With the whole take known, both sides of a gap are: a track that ends and
    one that starts up to ``stitch_s`` later join when each one's line
    through its samples nearest the gap, carried across it, lands within
    ``stitch_m`` (plus a quarter of the distance between them) of the other's
    end, and no other end or start comes within ``reid_ratio`` times as close
    (or as half ``stitch_m``, for a close fit).
    """
    good = (st == Status.MEASURED) & (ncam >= 2)
    n_cols = pos.shape[1]
    max_gap = max(1, int(round(settings.stitch_s * frame_rate)))
    ends = [_ends(pos, good, k, True) for k in range(n_cols)]
    starts = [_ends(pos, good, k, False) for k in range(n_cols)]
    a_s = [k for k in range(n_cols) if ends[k] is not None]
    b_s = [k for k in range(n_cols) if starts[k] is not None]
    cost = np.full((len(a_s), len(b_s)), np.inf)
    for i, a in enumerate(a_s):
        ea = ends[a]
        assert ea is not None
        for j, b in enumerate(b_s):
            sb = starts[b]
            assert sb is not None
            gap = sb[0] - ea[0]
            if a == b or not 0 < gap <= max_gap:
                continue
            forward = ea[1] + ea[2] * gap
            backward = sb[1] - sb[2] * gap
            miss = max(
                float(np.linalg.norm(forward - sb[1])), float(np.linalg.norm(backward - ea[1]))
            )
            if miss <= settings.stitch_m + 0.25 * float(np.linalg.norm(sb[1] - ea[1])):
                cost[i, j] = miss
    joins: list[tuple[int, int]] = []
    for i, j in zip(*np.nonzero(np.isfinite(cost)), strict=True):
        c = cost[i, j]
        rivals = np.concatenate([np.delete(cost[i], j), np.delete(cost[:, j], i)])
        if (rivals < settings.reid_ratio * max(float(c), 0.5 * settings.stitch_m)).any():
            continue
        joins.append((a_s[int(i)], b_s[int(j)]))
    # Chains (a -> b -> c) follow in order: each join moves b's samples into a's
    # column, so a later join from b must read a's column.
    where = {k: k for k in range(n_cols)}
    ordered: list[tuple[int, int]] = []
    end_frame = {a: e[0] for a, e in enumerate(ends) if e is not None}
    for a, b in sorted(joins, key=lambda ab: end_frame[ab[0]]):
        ordered.append((where[a], b))
        where[b] = where[a]
    return ordered


def _pin_to_rays(
    pos: NDArray[np.float64],
    ncam: NDArray[np.int16],
    at: NDArray[np.int64],
    rays: NDArray[np.float64],
    reach: int,
) -> None:
    """Single-camera samples moved along their ray to where the track's neighbours put them.

    Along its one ray a single-camera sample is only the forward filter's
    guess. Where the track has samples of two cameras or more within
    ``reach`` frames on both sides, a polynomial in time through up to three
    of them on each side (cubic with four or more, else a line) gives the
    position, and the sample takes the point of its ray nearest to it.
    ``at`` (n, 2) holds each single-camera sample's row and column, ``rays``
    (n, 6) its ray (origin, unit direction). ``pos`` is changed in place.
    """
    for k, (r, c) in enumerate(at.tolist()):
        lo = max(r - reach, 0)
        multi = flat_nonzero(ncam[lo : r + reach + 1, c] >= 2) + lo
        before, after = multi[multi < r][-3:], multi[multi > r][:3]
        if not len(before) or not len(after):
            continue
        t = np.concatenate([before, after])
        x = pos[t, c]
        deg = 3 if len(t) >= 4 else 1
        coef = np.polynomial.polynomial.polyfit(t - r, x, deg)
        near = coef[0]  # the polynomial at the sample's frame (t - r = 0)
        o, d = rays[k, :3], rays[k, 3:]
        pos[r, c] = o + d * float((near - o) @ d)


def track_take(
    blobs: Blobs | Iterable[Blobs],
    rig: Rig,
    frame_rate: float,
    settings: TrackSettings | None = None,
    match_settings: MatchSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    n_frames: int | None = None,
) -> Trajectories:
    """Track every marker of a take: blobs in, unlabelled trajectories out.

    Parameters
    ----------
    blobs : Blobs, or an iterable of Blobs
        The take's blobs (undistorted here with ``rig`` when they are not yet),
        or the take as tables of whole frames in frame order (a long take
        streamed, e.g. by :meth:`Blobs.iter_csv`): the same trajectories.
    rig : Rig
    frame_rate : float, Hz
    settings, match_settings : optional
    progress : callable(done, total), optional
        ``total`` is the take's frames; for a stream, ``n_frames`` (0 when not given).
    n_frames : int, optional
        A stream's frames, for ``progress``.

    Returns
    -------
    Trajectories
        One column per confirmed track (ids ``T0001``...), frames from the
        first to the last frame of ``blobs``; MEASURED and PREDICTED samples.
    """
    tracker = Tracker(rig, frame_rate, settings, match_settings)
    warm = int(round(tracker.settings.warm_start_s * frame_rate))
    if isinstance(blobs, Blobs):
        chunks: Iterator[Blobs] = iter([blobs])
        n_frames = int(blobs.frames[-1] - blobs.frames[0] + 1) if len(blobs) else 0
    else:
        chunks = iter(blobs)

    def undistorted(b: Blobs) -> Blobs:
        return b.with_undistortion(rig) if len(b) and not np.isfinite(b.xu).any() else b

    # The take's first frames (warm_start_s), for the backward pass.
    head: list[Blobs] = []
    ended = True
    for b in chunks:
        if len(b):
            head.append(undistorted(b))
            if int(head[-1].frame[-1]) - int(head[0].frame[0]) + 1 >= warm:
                ended = False
                break
    if not head:
        return tracker.result(0, 0)
    first = int(head[0].frame[0])
    start = Blobs.concat(head, camera_names=head[0].camera_names) if len(head) > 1 else head[0]
    del head
    span = int(start.frame[-1]) - first + 1
    warm = min(span, warm) if ended else warm
    total = n_frames or 0
    empty = np.zeros(0, dtype=np.int64)
    if warm > tracker.confirm_frames:
        backward = Tracker(rig, frame_rate, settings, match_settings)
        rows = np.arange(len(start), dtype=np.int64)
        slices = dict(start.frame_slices())
        for f in range(first + warm - 1, first - 1, -1):
            sl = slices.get(f)
            backward.step(start, rows[sl] if sl is not None else empty, f)
        tracker.start_from(backward, first)
    stop = first  # the next frame to track
    for b in itertools.chain([start], (undistorted(c) for c in chunks)):
        if not len(b):
            continue
        rows = np.arange(len(b), dtype=np.int64)
        slices = dict(b.frame_slices())
        for f in range(stop, int(b.frame[-1]) + 1):
            sl = slices.get(f)
            tracker.step(b, rows[sl] if sl is not None else empty, f)
            if progress is not None:
                progress(f - first + 1, total)
        stop = int(b.frame[-1]) + 1
    return tracker.result(first, stop - first)
