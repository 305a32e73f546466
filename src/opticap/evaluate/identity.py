"""Identity scores of found tracks: swaps, fragments, label checks and each track's marker.

- identity swap: a found track, matched to true marker A in some frame, is next
  matched (in a later frame, gaps allowed) to a different true marker B;
- fragment: a true marker's matched found track changes to another track;
- label check: of the matches where both the track and the true marker are
  named, those whose names differ.

The inputs are the match grids of :func:`opticap.evaluate.evaluate_trajectories`:
``truth_of_found`` ``(R, K) int64``, the true marker matched by each found
sample (-1 none), over the R frames both cover.
"""

from __future__ import annotations

import math

import numpy as np

from opticap.evaluate.records import SwapEvent, TrackIdentity
from opticap.model.arrays import I8
from opticap.model.trajectories import Trajectories

__all__ = ["changes", "fragments_per_marker", "label_checks", "swaps", "track_identities"]


def changes(seq: I8) -> I8:
    """Positions ``p`` (into ``seq``) where ``seq[p] != seq[p - 1]``."""
    return np.flatnonzero(seq[1:] != seq[:-1]) + 1


def swaps(
    truth_of_found: I8, found: Trajectories, truth: Trajectories, first_frame: int
) -> tuple[dict[str, int], list[SwapEvent]]:
    """Swaps per found track (by id) and every swap event, sorted by frame and track.

    ``first_frame`` is the take frame of row 0 of ``truth_of_found``.
    """
    matched = truth_of_found >= 0
    swaps_per_track: dict[str, int] = {}
    events: list[SwapEvent] = []
    for k, fid in enumerate(found.marker_ids):
        rows_k = np.flatnonzero(matched[:, k])
        seq = truth_of_found[rows_k, k]
        ch = changes(seq)
        swaps_per_track[fid] = len(ch)
        events += [
            SwapEvent(
                frame=int(rows_k[p] + first_frame),
                found_id=fid,
                from_truth=truth.marker_ids[int(seq[p - 1])],
                to_truth=truth.marker_ids[int(seq[p])],
            )
            for p in ch.tolist()
        ]
    events.sort(key=lambda e: (e.frame, e.found_id))
    return swaps_per_track, events


def fragments_per_marker(truth_of_found: I8, truth: Trajectories) -> dict[str, int]:
    """Per true marker (by id), how often its matched found track changes."""
    rr, kk = np.nonzero(truth_of_found >= 0)
    found_of_truth = np.full((truth_of_found.shape[0], truth.n_markers), -1, dtype=np.int64)
    found_of_truth[rr, truth_of_found[rr, kk]] = kk
    fragments: dict[str, int] = {}
    for jt, tid in enumerate(truth.marker_ids):
        seq = found_of_truth[:, jt]
        fragments[tid] = len(changes(seq[seq >= 0]))
    return fragments


def label_checks(found: Trajectories, truth: Trajectories, kk: I8, jj: I8) -> tuple[int, int, int]:
    """``(checked, wrong, unnamed)`` of the matches of found column ``kk`` to true ``jj``.

    Checked: both the track and the true marker are named; wrong: of those,
    the names differ; unnamed: the true marker is named and the track is not.
    """
    f_lab = found.labelled[kk]
    t_lab = truth.labelled[jj]
    both = f_lab & t_lab
    f_names = (
        np.asarray(found.marker_ids, dtype=object)[kk] if len(kk) else np.zeros(0, dtype=object)
    )
    t_names = (
        np.asarray(truth.marker_ids, dtype=object)[jj] if len(jj) else np.zeros(0, dtype=object)
    )
    n_checked = int(np.count_nonzero(both))
    n_wrong = int(np.count_nonzero(both & (f_names != t_names)))
    return n_checked, n_wrong, int(np.count_nonzero(~f_lab & t_lab))


def track_identities(
    truth_of_found: I8, found: Trajectories, truth: Trajectories
) -> tuple[TrackIdentity, ...]:
    """The true marker each found track matches most, with its share of the track's matches."""
    matched = truth_of_found >= 0
    identities = []
    for k, fid in enumerate(found.marker_ids):
        seq = truth_of_found[matched[:, k], k]
        if len(seq):
            counts = np.bincount(seq, minlength=truth.n_markers)
            best = int(np.argmax(counts))
            identities.append(
                TrackIdentity(fid, truth.marker_ids[best], len(seq), float(counts[best] / len(seq)))
            )
        else:
            identities.append(TrackIdentity(fid, None, 0, math.nan))
    return tuple(identities)
