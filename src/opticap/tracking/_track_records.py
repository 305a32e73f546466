"""The records the tracker's compiled steps take and return (:mod:`._track_kernels`):
the settings, the track state (one struct of arrays), a frame's points and blob
columns, the claims of points by tracks and the frame's update.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from numpy.typing import NDArray

from opticap.model.arrays import B1, F8, I2, I8


class RayGate(NamedTuple):
    """The gate of a single-camera update: ``px`` plus ``sigma`` times the track's
    uncertainty in px, at most ``max_px``."""

    px: float
    sigma: float
    max_px: float


class Settings(NamedTuple):
    """What the compiled frame update needs of the tracker and its settings."""

    measurement_var: float  # measurement_m squared, m^2
    centroid_px: float
    mean_focal: float  # px
    gate2: float  # gate_sigma squared
    gate_sigma: float
    max_gate_m: float
    reid_gate_m: float
    reid_ratio: float
    second_image_m: float
    anisotropic: bool
    single_camera: bool
    predict_px: float
    ray_gate_px: float
    confirm_frames: int
    confirm_two_frames: int
    max_coast: int
    speed_var: float  # initial_speed_m_s squared
    accel_var: float  # (initial_speed_m_s * frame_rate / 4) squared
    measured_status: int  # the samples' Status codes
    predicted_status: int
    neighbours: bool  # the gate's choices checked by the distances to the neighbours
    coasting_rivals: bool  # a point a coasting track explains far better is left to it


class TrackState(NamedTuple):
    """The active tracks, one row each (a struct of arrays).

    Fields
    ------
    ids : (T,) int64
    X : (T, k, 3) float64
        Kalman state: position (m), velocity (m/frame) and, with ``k == 3``,
        acceleration (m/frame^2).
    P : (T, k, k) float64
        State covariance (the same for x, y and z).
    last : (T,) int64
        Frame last measured.
    run : (T,) int64
        Frames measured in a row, up to ``last``.
    confirmed : (T,) bool
    wide : (T,) bool
        Seen by three or more cameras at least once.
    history : (T, H, 3) float64
        Each track's measured positions in the last H frames, frame ``f`` in
        slot ``f % H`` (NaN where it had no point): the distances to its
        neighbours that the assignment keeps.
    """

    ids: I8
    X: F8
    P: F8
    last: I8
    run: I8
    confirmed: B1
    wide: B1
    history: F8


class GatePairs(NamedTuple):
    """The (point, track) pairs a gate lets through, by point.

    Fields
    ------
    point, track : (E,) int64
        The point's index and the track's (in the group the gate was given).
    maha : (E,) float64
        Mahalanobis distance squared of the point from the track's prediction.
    """

    point: I8
    track: I8
    maha: F8


class OtherTracks(NamedTuple):
    """What the assignment of one group of tracks knows of the others.

    Fields
    ------
    anchors : (T, 3) float64
        By state row, the points the tracks claiming before this group took
        (NaN for the rest): neighbours placed.
    later : (L,) int64
        State rows of the tracks that claim after this group: rivals for its points.
    """

    anchors: F8
    later: I8


class FramePoints(NamedTuple):
    """A frame's match as the update takes it (fields of
    :class:`opticap.correspondence.match.FrameMatch`).

    Fields
    ------
    points : (K, 3) float64, world, metres
    residual_px, residual_mm, ray_angle_deg : (K,) float64
    n_cameras : (K,) int16
    used : (K, C) bool
        Cameras whose blob the point uses.
    unused_rows : (U,) int64
        Rows of the blob table that no point used.
    """

    points: F8
    residual_px: F8
    residual_mm: F8
    n_cameras: I2
    ray_angle_deg: F8
    used: B1
    unused_rows: I8


class BlobColumns(NamedTuple):
    """The blob table's columns that the single-camera updates read.

    Fields
    ------
    xu, yu : (N,) float64
        Ideal (undistorted) px.
    camera : (N,) int
        The table's camera codes.
    rig_index : (n_codes,) int64
        Each code's camera in rig order.
    """

    xu: F8
    yu: F8
    camera: NDArray[Any]
    rig_index: I8


class FrameUpdate(NamedTuple):
    """What :func:`frame_update` returns.

    Fields
    ------
    tracks : TrackState
        The tracks after the frame (lost ones gone, new ones added).
    samples : (n, N_SAMPLE_COLUMNS) float64
        The frame's samples.
    next_id : int
    newly_confirmed : (m,) int64
        Ids of the tracks confirmed in this frame.
    undecidable_new : (a,) int64
        Ids of the new tracks started at undecidable re-identifications.
    undecidable_candidates : (a, T') int64
        Each one's candidates' ids, the chosen first, -1 padded.
    """

    tracks: TrackState
    samples: F8
    next_id: int
    newly_confirmed: I8
    undecidable_new: I8
    undecidable_candidates: I8


#: Frames of each track's positions that the state keeps (``TrackState.history``):
#: the distances to its neighbours over them say which are steady.
HISTORY_FRAMES = 8

#: Sample columns: frame, track id, x, y, z, status, residual px, cameras, residual mm,
#: and for a single-camera update its ray's origin and direction.
N_SAMPLE_COLUMNS = 15


class Claims(NamedTuple):
    """Which track each of a frame's points went to (:func:`claim_points`).

    Fields
    ------
    point_track : (K,) int64
        Each point's track row, -1 for none.
    second : (K,) bool
        Points that are a second image of a claimed marker (they start no track).
    undecidable : (a,) int64
        Points whose re-identification was undecidable, and ``candidates`` (a, T)
        their candidate tracks' ids, the chosen first, -1 padded.
    cov : (K, 3, 3) float64
        Each point's covariance from its rays, m^2 (:func:`measurement_covariance`),
        and ``extra`` (K,) the variance it has besides in every direction.
    """

    point_track: I8
    second: B1
    undecidable: I8
    candidates: I8
    cov: F8
    extra: F8
