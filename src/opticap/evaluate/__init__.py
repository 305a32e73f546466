"""Scores of found 3D points or trajectories against ground truth.

One matching rule everywhere (:func:`match_frame`): in each frame, found
positions are assigned one-to-one to true marker positions by
``scipy.optimize.linear_sum_assignment`` on Euclidean distance, where pairs
farther apart than the gate (:attr:`EvalSettings.gate_mm`) are forbidden. The
assignment therefore makes as many gated matches as possible and, among those,
minimises the total distance; pairs beyond the gate are never matches.

Which true markers count:

- a true marker that is NaN in a frame is not expected there (and cannot be matched);
- with an ``expected`` mask ``(F, M) bool`` (for example "seen by >= 2 cameras"),
  a finite true marker that is not expected can still be matched, but such a
  match is counted as ``extra`` (neither a hit nor a false point), and the
  marker is not a miss when nothing matches it.

Definitions (counts over marker-frames):

- completeness = matched expected / expected;
- false = found positions matched to no true marker; false rate = false / found;
- position errors in mm over every match (hits and extras), in the world frame
  and after the best rigid alignment (Kabsch, no scale) of all matched found
  positions of the take onto their true positions;
- identity swap (trajectories): a found track, matched to true marker A in some
  frame, is next matched (in a later frame, gaps allowed) to a different true
  marker B. Two tracks that exchange markers make two swap events, one per track;
- fragment: a true marker's matched found track changes to another track
  (a swap of two tracks also makes one fragment per true marker involved).

The scores are frozen dataclasses with ``as_dict()`` (JSON-friendly, NaN as
``None``) and ``summary()`` (a plain-text table). Nothing here prints.

The package, by step: :mod:`~opticap.evaluate.records` (settings, scores and
their summaries), :mod:`~opticap.evaluate.matching` (the matching rule),
:mod:`~opticap.evaluate.alignment` (Kabsch), :mod:`~opticap.evaluate.points`,
:mod:`~opticap.evaluate.trajectories` and :mod:`~opticap.evaluate.identity`
(swaps, fragments, labels of tracks), :mod:`~opticap.evaluate.grouping`
(correspondence) and :mod:`~opticap.evaluate.labels` (labelling).
"""

from __future__ import annotations

from opticap.evaluate.alignment import rigid_align
from opticap.evaluate.grouping import evaluate_grouping
from opticap.evaluate.labels import evaluate_labels, label_breaks
from opticap.evaluate.matching import match_frame
from opticap.evaluate.points import evaluate_points
from opticap.evaluate.records import (
    ErrorStats,
    EvalSettings,
    FrameCounts,
    GroupingScore,
    LabelScore,
    MatchCounts,
    PointScore,
    RigidAlignment,
    StatusScore,
    SwapEvent,
    TrackIdentity,
    TrackScore,
)
from opticap.evaluate.trajectories import evaluate_trajectories

__all__ = [
    "ErrorStats",
    "EvalSettings",
    "FrameCounts",
    "GroupingScore",
    "LabelScore",
    "MatchCounts",
    "PointScore",
    "RigidAlignment",
    "StatusScore",
    "SwapEvent",
    "TrackIdentity",
    "TrackScore",
    "evaluate_grouping",
    "evaluate_labels",
    "evaluate_points",
    "evaluate_trajectories",
    "label_breaks",
    "match_frame",
    "rigid_align",
]
