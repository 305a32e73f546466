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

A frame's prediction and update run compiled (:mod:`opticap.tracking._track_kernels`,
numba): with the matcher's steps, the loop takes about 0.3-0.4 ms a frame for
30 markers and 7 cameras (BTS, one core). The searches for points near
predictions and near each other look only within their radius in x (sorted
by x), and the assignment is solved per connected piece of its allowed
pairs, so that a frame's time grows about linearly with the markers.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from opticap._memory import release_freed_memory
from opticap.correspondence.match import FrameMatch, Matcher, MatchSettings, Predictions
from opticap.model.arrays import B1, F8, I2, I8, U1
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories, track_id
from opticap.progress import ProgressCallback
from opticap.settings import require_positive
from opticap.tracking._fast import flat_nonzero
from opticap.tracking._track_kernels import (
    HISTORY_FRAMES,
    BlobColumns,
    FramePoints,
    TrackState,
    frame_update,
    pin_to_rays,
    predict,
    release_one_of_two,
)
from opticap.tracking._track_kernels import Settings as KernelSettings
from opticap.tracking.rejoin import RejoinPlan, apply_plan, plan_rejoins
from opticap.tracking.tails import cut_short_ends, cut_wrong_edges

__all__ = ["Ambiguity", "TrackSettings", "Tracker", "track_take"]


#: The loop's largest compiled functions, whose cache says whether it is warm
#: (:mod:`opticap._warmup`).
LARGEST_KERNELS = (frame_update, predict)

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
    rejoin_s : float
        After the take (and the stitching): every return after a gap is
        re-decided by the take's own geometry, the distances to the markers
        still seen (:mod:`opticap.tracking.rejoin`): it continues a track
        that ended up to this many seconds before it, stays on the
        tracker's, or, where its partners contradict the tracker's choice
        and nothing else fits clearly, starts a track of its own (recorded
        as undecidable). 0: off.
    neighbours : bool
        Where the gate leaves a choice (a point that fits two tracks, a track
        two points, or a point that a coasting track could take back), a pair
        is left out when the point would break the track's distances to its
        steady neighbours (the tracks whose distance to it stayed nearly
        constant over the last eight frames: most of them off by three
        standard deviations or more) while they fit a rival (the same track
        with another point, the point with another track). The track coasts
        rather than take another marker's point. Off: by motion alone.
    coasting_rivals : bool
        A point far out in the gate of a track measured in the last frame (two
        standard deviations or more) that a coasting track's prediction
        explains nine times better (in Mahalanobis distance) is left to the
        coasting track: where a marker's own point is missing, its track takes
        the point of a neighbour that was hidden for a frame or two, by motion
        alone, unless the neighbour's own track is asked too. Off: the tracks
        measured in the last frame choose first, whatever the coasting ones
        predict.
    cut_short_ends : bool
        A track's last run of two-camera frames shorter than three frames (the
        fewest a new track starts from), at the end of a track that ran longer
        before it, is cut with the samples that led to it
        (:mod:`opticap.tracking.tails`): a lost track's last catch, often a
        merged blob's midpoint or another marker's point. The count is the
        record's ``short_ends_cut``.
    cut_wrong_edges : bool
        The first and last frames of a run of two-camera samples whose
        distances to the run's steady partners next to them do not fit are cut
        (:func:`opticap.tracking.tails.cut_wrong_edges`): a track that started
        at rest on a fast limb took a neighbour's point before its own, or a
        track about to lose its marker took a neighbour's. The count is the
        record's ``wrong_edges_cut``.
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
    rejoin_s: float = 60.0
    neighbours: bool = True
    coasting_rivals: bool = True
    cut_short_ends: bool = True
    cut_wrong_edges: bool = True

    def __post_init__(self) -> None:
        if self.model not in ("velocity", "acceleration"):
            raise ValueError(f"model: expected 'velocity' or 'acceleration', got {self.model!r}")
        noises = ("noise_m_s2", "noise_m_s3", "measurement_m", "centroid_px", "initial_speed_m_s")
        gates = ("gate_sigma", "max_gate_m", "reid_gate_m", "coast_s", "ray_gate_px", "stitch_m")
        require_positive(self, (*noises, *gates))
        for name, unit in (
            ("confirm_s", "seconds"),
            ("confirm_two_s", "seconds"),
            ("warm_start_s", "seconds"),
            ("stitch_s", "seconds"),
            ("ray_pin_s", "seconds"),
            ("rejoin_s", "seconds"),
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


def _one_track_a_marker(points: F8, point_track: I8, run: I8, within_m: float) -> None:
    """Two tracks that took points within ``within_m`` of each other hold one marker:
    the track with the shorter current run of measured frames lets its point go
    (``point_track`` changed in place; the point is then a second image)."""
    release_one_of_two(np.ascontiguousarray(points), point_track, run, float(within_m))


def motion_matrices(model: MotionModel, dt: float, noise: float) -> tuple[F8, F8]:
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
    ids: I8 = field(default_factory=lambda: np.zeros(0, np.int64))
    X: F8 = field(default_factory=lambda: np.zeros((0, 2, 3)))
    P: F8 = field(default_factory=lambda: np.zeros((0, 2, 2)))
    last: I8 = field(default_factory=lambda: np.zeros(0, np.int64))
    run: I8 = field(default_factory=lambda: np.zeros(0, np.int64))
    confirmed: B1 = field(default_factory=lambda: np.zeros(0, bool))
    wide: B1 = field(default_factory=lambda: np.zeros(0, bool))  # 3+ cameras once
    # The last HISTORY_FRAMES frames' measured positions (TrackState.history).
    history: F8 = field(default_factory=lambda: np.zeros((0, HISTORY_FRAMES, 3)))

    def __post_init__(self) -> None:
        self.X = np.zeros((0, self.k, 3))
        self.P = np.zeros((0, self.k, self.k))

    def __len__(self) -> int:
        return len(self.ids)

    def keep(self, mask: B1) -> None:
        self.ids, self.X, self.P = self.ids[mask], self.X[mask], self.P[mask]
        self.last, self.run, self.confirmed = self.last[mask], self.run[mask], self.confirmed[mask]
        self.wide, self.history = self.wide[mask], self.history[mask]

    def add(self, ids: I8, X: F8, P: F8, frame: int) -> None:
        n = len(ids)
        self.ids = np.concatenate([self.ids, ids])
        self.X = np.concatenate([self.X, X])
        self.P = np.concatenate([self.P, P])
        self.last = np.concatenate([self.last, np.full(n, frame, np.int64)])
        self.run = np.concatenate([self.run, np.ones(n, np.int64)])
        self.confirmed = np.concatenate([self.confirmed, np.zeros(n, bool)])
        self.wide = np.concatenate([self.wide, np.zeros(n, bool)])
        self.history = np.concatenate([self.history, np.full((n, HISTORY_FRAMES, 3), np.nan)])


#: Frames of samples the tracker gathers before packing them (:class:`_Samples`).
_PACK_FRAMES = 1000
#: Packs moved into the table between two returns of freed memory to the system.
_PACKS_PER_TRIM = 20


class _Samples:
    """The tracker's samples, packed a thousand frames at a time.

    Rows come a frame at a time as (n, 15) float64 (frame, track id, x, y, z,
    status, residual px, cameras, residual mm, and for a single-camera update
    its ray's origin and direction: ``_track_kernels.frame_update``); each
    pack keeps frame and track id as int32, position, residuals and camera
    count, and the ray of the few single-camera samples alone: a long take's
    samples take 51 bytes each instead of 120.
    """

    def __init__(self) -> None:
        self._open: list[F8] = []
        self._open_frames = 0
        self.packs: list[dict[str, NDArray[Any]]] = []

    def append(self, rows: F8) -> None:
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
        self._confirmed_log: list[I8] = []
        self.tracks = _Tracks(self.k)
        self.next_id = 1
        # Samples, appended per frame: (frame, track id, x, y, z, status, residual_px,
        # n_cameras, residual_mm, and a single-camera sample's ray)
        self._rows = _Samples()
        self.ambiguities: list[Ambiguity] = []
        ms = self.matcher.settings
        self._kernel_settings = KernelSettings(
            measurement_var=self.R,
            centroid_px=float(s.centroid_px),
            mean_focal=float(np.mean(self.matcher.geometry.K[:, 0, 0])),
            gate2=float(s.gate_sigma**2),
            gate_sigma=float(s.gate_sigma),
            max_gate_m=float(s.max_gate_m),
            reid_gate_m=float(s.reid_gate_m),
            reid_ratio=float(s.reid_ratio),
            second_image_m=float(s.second_image_m),
            anisotropic=bool(s.anisotropic),
            single_camera=bool(s.single_camera),
            predict_px=float(ms.predict_px),
            ray_gate_px=float(s.ray_gate_px),
            confirm_frames=int(self.confirm_frames),
            confirm_two_frames=int(self.confirm_two_frames),
            max_coast=int(self.max_coast),
            speed_var=float(s.initial_speed_m_s**2),
            accel_var=float((s.initial_speed_m_s * self.frame_rate / 4) ** 2),
            measured_status=int(Status.MEASURED),
            predicted_status=int(Status.PREDICTED),
            neighbours=bool(s.neighbours),
            coasting_rivals=bool(s.coasting_rivals),
        )

    # ------------------------------------------------------------------ Kalman steps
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
    def step(self, blobs: Blobs, rows: I8, frame: int) -> FrameMatch:
        """Process one frame's blobs (``rows`` of ``blobs``); returns the frame's match."""
        t = self.tracks
        t.X, t.P, pred, sigma = predict(t.X, t.P, self.F, self.Q, t.confirmed)
        m = self.matcher.match_frame(
            blobs,
            rows,
            predictions=Predictions._trusted(pred, sigma) if len(pred) else None,
            frame=frame,
        )
        # Gated global assignment of the points to the tracks (Mahalanobis distance from
        # each prediction); the matcher's predictions picked the blobs, this picks identities.
        state = TrackState(t.ids, t.X, t.P, t.last, t.run, t.confirmed, t.wide, t.history)
        points = FramePoints(
            m.points_world, m.residual_px, m.residual_mm, m.n_cameras, m.ray_angle_deg,
            m.blob_rows >= 0, m.unused_rows,
        )  # fmt: skip
        columns = BlobColumns(
            blobs.xu, blobs.yu, blobs.camera, self.matcher.camera_index(blobs.camera_names)
        )
        out = frame_update(
            state, points, columns, self.matcher.arrays, self._kernel_settings, frame, self.next_id
        )
        t.ids, t.X, t.P, t.last, t.run, t.confirmed, t.wide, t.history = out.tracks
        self.next_id = out.next_id
        if len(out.newly_confirmed):
            self._confirmed_log.append(out.newly_confirmed)
        for new_id, cands in zip(
            out.undecidable_new.tolist(), out.undecidable_candidates.tolist(), strict=True
        ):
            candidates = tuple(track_id(c) for c in cands if c >= 0)
            self.ambiguities.append(Ambiguity(frame, track_id(new_id), candidates))
        if len(out.samples):
            self._rows.append(out.samples)
        return m

    # ------------------------------------------------------------------ the result
    def _rejoin(
        self, table: list[NDArray[Any]], ids: I8, first_frame: int
    ) -> tuple[list[str], list[dict[str, Any]], list[dict[str, Any]]]:
        """The take's returns re-decided by its geometry (:mod:`.rejoin`): the
        table's (pos, status, residual_px, residual_mm, n_cameras) arrays
        re-arranged in place, and the tracks' names, the joins and the
        ambiguities."""
        names = [track_id(int(i)) for i in ids]
        ambiguities = [a.as_dict() for a in self.ambiguities]
        if not (self.settings.rejoin_s > 0 and len(ids)):
            return names, [], ambiguities
        pos, st, ncam = table[0], table[1], table[4]
        good = (st == Status.MEASURED) & (ncam >= 2)
        confirm = (good & (ncam >= 3), self.confirm_frames, self.confirm_two_frames)
        present = st != Status.MISSING
        plan = plan_rejoins(pos, good, present, self.frame_rate, self.settings.rejoin_s, confirm)
        del pos, st, ncam, good, confirm, present
        rejoined: list[dict[str, Any]] = []
        if plan.changed or plan.undecidable:
            names, rejoined, ambiguities = _rejoin_records(
                plan, names, ambiguities, first_frame, self.next_id
            )
        if plan.changed:
            apply_plan(plan, table)
        return names, rejoined, ambiguities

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
        ray_at: list[I8] = []
        ray_of: list[F8] = []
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
            pin_to_rays(pos, ncam, np.concatenate(ray_at), np.concatenate(ray_of), reach)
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
            del column  # no reference left beside the table's own
            ids_sorted = ids_sorted[keep]
        table: list[NDArray[Any]] = [pos, st, res, res_mm, ncam]
        del pos, st, res, res_mm, ncam  # _rejoin replaces them one at a time
        edges_cut = cut_wrong_edges(table, self.frame_rate) if self.settings.cut_wrong_edges else 0
        names, rejoined, ambiguities = self._rejoin(table, ids_sorted, first_frame)
        cut_ends = cut_short_ends(table) if self.settings.cut_short_ends else 0
        pos, st, res, res_mm, ncam = table
        del table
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
                "ambiguities": ambiguities,
                "stitched": stitched,
                "rejoined": rejoined,
                "short_ends_cut": cut_ends,
                "wrong_edges_cut": edges_cut,
            },
        )


def _rejoin_records(
    plan: RejoinPlan,
    names: list[str],
    ambiguities: list[dict[str, Any]],
    first_frame: int,
    next_id: int,
) -> tuple[list[str], list[dict[str, Any]], list[dict[str, Any]]]:
    """The names of the plan's chains (a tracker column's own; new ids for the
    chains begun at a contradicted return), its joins and its contradicted
    returns dropped (the samples a track lost), and the ambiguities: the
    tracker's with the names they now have (those the plan resolved, a new
    track it joined to another, dropped) and the plan's undecidable returns."""
    chain_names = names + [track_id(next_id + i) for i in range(plan.n_chains - len(names))]
    used = set(np.unique(plan.chain[plan.chain >= 0]).tolist())
    first_piece = {int(plan.pieces.column[p]): int(p) for p in np.flatnonzero(plan.pieces.prev < 0)}
    # Where a tracker column's first samples went.
    now = {
        names[c]: chain_names[int(plan.chain[p])]
        for c, p in first_piece.items()
        if plan.chain[p] >= 0
    }
    joined_columns = {names[c] for _, _, c in plan.joined}
    kept = []
    for a in ambiguities:
        if a["new_track"] in joined_columns:
            continue  # the geometry decided it
        cands = [now.get(c, c) for c in a["candidates"]]
        kept.append(
            {**a, "new_track": now.get(a["new_track"], a["new_track"]), "candidates": cands}
        )
    for t, x, chains in plan.undecidable:
        kept.append(
            {
                "frame": t + first_frame,
                "new_track": chain_names[x],
                "candidates": [chain_names[c] for c in chains],
                "by": "geometry",
            }
        )
    rejoined = [
        {"frame": t + first_frame, "track": chain_names[x], "joined": names[c]}
        for t, x, c in plan.joined
    ] + [
        {"frame": t + first_frame, "track": chain_names[x], "dropped_samples": n}
        for t, x, n in plan.dropped
    ]
    return [chain_names[x] for x in sorted(used)], rejoined, kept


#: :func:`_drop_columns` moves about this many values at a time.
_DROP_BLOCK_VALUES = 1 << 22


def _drop_columns(a: NDArray[Any], keep: B1) -> None:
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


def _ends(pos: F8, good: B1, k: int, at_end: bool, n: int = 5) -> tuple[int, F8, F8] | None:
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
    pos: F8, st: U1, ncam: I2, frame_rate: float, settings: TrackSettings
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


def track_take(
    blobs: Blobs | Iterable[Blobs],
    rig: Rig,
    frame_rate: float,
    settings: TrackSettings | None = None,
    match_settings: MatchSettings | None = None,
    progress: ProgressCallback | None = None,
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
                progress("track", f - first + 1, total)
        stop = int(b.frame[-1]) + 1
    return tracker.result(first, stop - first)
