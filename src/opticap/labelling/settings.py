"""Labelling settings and error, and the small helpers every labelling step shares.

:class:`LabelSettings` (how tracks are named, validated once here),
:class:`LabellingError` (labelling that cannot start), :func:`measured` (the
MEASURED samples the labelling works on) and :func:`quiet` (NaN reductions
without numpy's empty-slice warnings). The steps themselves: :mod:`.pose`,
:mod:`.initial`, :mod:`.subject`, :mod:`.naming`, :mod:`.splits`, and
:mod:`.label` that runs them.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from opticap.errors import OpticapError
from opticap.model.arrays import F8
from opticap.model.trajectories import Status, Trajectories

__all__ = ["LabelSettings", "LabellingError", "measured", "quiet"]


class LabellingError(OpticapError):
    """Labelling that cannot start: no frames where the marker set is seen, a bad model file."""


@dataclass(frozen=True)
class LabelSettings:
    """How tracks are named.

    Attributes
    ----------
    up : (3,) float or None, default None
        World up direction; None tries the six axis directions (the body's
        up is then found by the fit).
    init_window_s : float, default 2.0
        Length of the stretch of the take the initial fit uses: the first
        stretch in which the most markers are measured.
    init_frames : int, default 10
        Frames of that stretch that are fitted (evenly spread).
    headings : int, default 24
        Headings tried about the up axis in each fitted frame.
    fit_cap_m : float, default 0.15
        Assignment cap of the reference fit: a reference marker farther than
        this from every point counts as unseen.
    unlabelled_cost_m : float, default 0.08
        Mean distance above which a track is left unlabelled by the initial fit
        (half as much again for a marker of a segment too small to be posed on
        its own, such as a foot's toe marker: its place follows the body's
        orientation, not the joint's angle).
    model_s : float, default 3.0
        Seconds from the start of the initial labels over which the subject
        model is learned.
    model_max_std_m : float, default 0.012
        Pairs of markers of two segments joined by a joint join the model when
        their distance varies less than this.
    model_max_distance_m : float, default 0.6
        ... and when they are closer than this.
    std_floor_m : float, default 0.003
        Smallest spread the model uses (measurement noise).
    std_scale : float, default 1.5
        Spreads are multiplied by this (a learned spread is an estimate from
        a few seconds).
    reference_pairs_m : float, default 0.5
        Two markers of one segment closer than this in the (scaled) reference
        pose that the model has not learned together are judged by their
        reference distance ...
    reference_std : float, default 0.15
        ... with a spread of this share of it plus 1.5 cm.
    split_gap_frames : int, default 1
        A track that is not measured for more than this many frames is named
        again where it reappears (from its neighbours), as a new piece.
    relabel_frames : int, default 30
        Measured frames at the start of an unlabelled track that name it.
    min_evidence : int, default 4
        Fewest (frame, neighbour) distances a name must be judged on.
    accept_z : float, default 3.0
        RMS normalised distance error a name must stay under.
    margin : float, default 4.0
        Mean squared normalised error by which the best name must beat the
        second best.
    split_z : float, default 6.0
        Median normalised distance error to the neighbours above which a
        labelled track's sample is inconsistent ...
    split_frames : int, default 5
        ... and this many inconsistent measured samples in a row split the track.
    z_cap : float, default 10.0
        Normalised errors are capped at this (one bad neighbour does not
        dominate).
    """

    up: tuple[float, float, float] | None = None
    init_window_s: float = 2.0
    init_frames: int = 10
    headings: int = 24
    fit_cap_m: float = 0.15
    unlabelled_cost_m: float = 0.08
    model_s: float = 3.0
    model_max_std_m: float = 0.012
    model_max_distance_m: float = 0.6
    std_floor_m: float = 0.003
    std_scale: float = 1.5
    reference_pairs_m: float = 0.5
    reference_std: float = 0.15
    split_gap_frames: int = 1
    relabel_frames: int = 30
    min_evidence: int = 4
    accept_z: float = 3.0
    margin: float = 4.0
    split_z: float = 6.0
    split_frames: int = 5
    z_cap: float = 10.0

    def __post_init__(self) -> None:
        positive = {
            "init_window_s": self.init_window_s,
            "fit_cap_m": self.fit_cap_m,
            "unlabelled_cost_m": self.unlabelled_cost_m,
            "model_s": self.model_s,
            "model_max_std_m": self.model_max_std_m,
            "model_max_distance_m": self.model_max_distance_m,
            "std_floor_m": self.std_floor_m,
            "std_scale": self.std_scale,
            "accept_z": self.accept_z,
            "split_z": self.split_z,
            "z_cap": self.z_cap,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a number > 0, got {value}")
        if self.margin < 0:
            raise ValueError(f"margin: expected >= 0, got {self.margin}")
        for name, count in {
            "init_frames": self.init_frames,
            "headings": self.headings,
            "relabel_frames": self.relabel_frames,
            "min_evidence": self.min_evidence,
            "split_frames": self.split_frames,
            "split_gap_frames": self.split_gap_frames,
        }.items():
            if count < 1:
                raise ValueError(f"{name}: expected >= 1, got {count}")
        if self.up is not None:
            up = np.asarray(self.up, dtype=np.float64)
            if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
                raise ValueError(f"up: expected a non-zero 3-vector, got {self.up}")


def measured(traj: Trajectories) -> F8:
    """(F, K, 3) positions of MEASURED samples, NaN elsewhere."""
    return np.where((traj.status == Status.MEASURED)[..., None], traj.positions, np.nan)


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """Silence numpy's 'mean of empty slice' warnings inside a block."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield
