"""The records and constants the matcher's compiled stages share (:mod:`._match_kernels`): the
settings, the frame's gates and marker size, and what each stage returns.
"""

from __future__ import annotations

from typing import NamedTuple

from opticap.correspondence._records import TriArrays
from opticap.model.arrays import B1, F8, I8


class Settings(NamedTuple):
    """What the compiled stages need of :class:`opticap.correspondence.match.MatchSettings`, the rig
    and the flags; built once by the Matcher. Pixels are ideal px."""

    iterations: int
    min_angle_deg: float
    near_flag: int  # PointFlag.NEAR_BASELINE
    reject_px: float
    reject_sigma: float
    has_pair_px: bool
    pair_px: float
    predict_px: float
    predict_max_px: float
    size_tol: float
    min_cameras: int
    mean_focal: float  # px
    epipolar_px: float
    reproject_px: float
    duplicate_m: float
    hide2_px2: float  # hide_px squared
    deblend: bool
    rule: int  # the two-camera ambiguity rule, RULE_RESIDUAL, RULE_ORDER or RULE_SKIP
    merged_flag: int  # BlobFlag.MERGED
    merged_area_ratio: float
    from_merged: int  # PointFlag.FROM_MERGED
    predicted_aid: int  # PointFlag.PREDICTED_AID
    hold: bool  # blobs held for predictions not met
    contradict_views: int  # a merged two-camera point this many empty views contradict goes; 0: off


class Gates(NamedTuple):
    """The frame's residual gates, ideal px (:func:`find_gates`)."""

    found: bool
    camera_px: float  # a camera's residual in a group
    pair_px: float  # a two-camera point's residual


class SizeRef(NamedTuple):
    """The frame's marker size (:func:`size_reference`): ``found`` with ten or more
    blobs to judge by."""

    found: bool
    size: float  # the median of depth * sqrt(area) / focal (metres, up to a constant)
    spread: float  # the median |log| deviation of the blobs' sizes from it


class Taken(NamedTuple):
    """What :func:`predicted_stage` gives: the groups taken, their predictions, and the
    gates and marker size it found."""

    groups: I8  # (K, C) blobs, -1 for none
    prediction: I8  # (K,) the prediction of each
    gates: Gates
    size_ref: SizeRef


class Grown(NamedTuple):
    """What :func:`geometry_stage` gives: the groups taken and their predictions (-1),
    the refined groups that passed and the epipolar pairs (for the two-camera step),
    the gates and the marker size."""

    groups: I8  # (K, C)
    prediction: I8  # (K,)
    candidates: I8  # (G, C)
    seed_pairs: I8  # (Q, 2) blob pairs
    gates: Gates
    size_ref: SizeRef


class FrameResult(NamedTuple):
    """The frame's points (:func:`assemble`)."""

    blob_rows: I8  # (K, C) rows of the blob table, -1 for none
    prediction: I8  # (K,) -1 for none
    tri: TriArrays
    unused_rows: I8  # (U,) rows given that no point explains


class Candidates(NamedTuple):
    """Groups competing in :func:`greedy_groups`, one row each."""

    groups: I8  # (G, C) blobs, -1 for none
    prediction: I8  # (G,) -1 for none
    n_used: I8  # (G,) cameras
    near: B1  # (G,) near a baseline
    fit: F8  # (G,) how near its prediction (0 for none)
    residual_px: F8  # (G,)
    per_camera_px: F8  # (G, C) finite


class PolishPoints(NamedTuple):
    """The frame's points as :func:`polish` takes them."""

    xy: F8  # (C, P, 2) projections, ideal px
    depth: F8  # (C, P) metres
    valid: B1  # (P,)
    front: B1  # (P, C) seen by two other cameras: may hide one behind it
    groups: I8  # (P, C) blobs, -1 for none


class CameraPoints(NamedTuple):
    """The frame's points as one camera sees them (:func:`polish_edges`)."""

    xy: F8  # (P, 2) projections, ideal px
    depth: F8  # (P,) metres
    ok: B1  # (P,) valid and in front
    front: B1  # (P,)
    current: I8  # (P,) each point's blob in this camera, -1 for none
