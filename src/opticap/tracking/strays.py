"""Tracks that are no marker of the subject: ghosts and static strays.

A track can be real and still be no marker of the subject: a reflection or a
lamp that sits still (*static*), or a *ghost*, a 3D point made of blobs of
different markers that happen to meet, which may live for a second where the
markers move alike. Left in an export, a user takes them for markers. Marked
here, by what they are unlike:

- **static**: measured for ``STATIC_MIN_S`` or more and never farther than
  ``STATIC_M`` from where it sits (95 % of its samples), and farther than
  ``AWAY_M`` from every other track (a marker on a still foot, or on a
  subject standing still, has its neighbours beside it).
- **ghost**: in a rig of three cameras or more, shorter than ``GHOST_MAX_S``
  of measured samples, most of them (``GHOST_PAIR_SHARE``) from two cameras, and with no
  *partner*: no other track whose distance to it stays steady (spread under
  ``rigid_m`` plus ``rigid_share`` of it, as in :mod:`opticap.tracking.rejoin`)
  over ``MIN_TOGETHER`` frames or more measured together, within
  ``PARTNER_MAX_M`` of it. A real marker seen
  by two cameras for a moment keeps its distance to its segment's others.
- **ghost**, too, in any rig: measured for less than ``SHORT_S`` (however many
  cameras saw it) and with no partner (together over all its frames, up to
  ``MIN_TOGETHER``). A track that hops from marker to
  marker of a fast limb (a new track at rest takes the marker behind its own,
  then the next) keeps no distance; a real marker's short track beside its
  segment keeps one. The wide test bed's 28 observation takes
  (``benchmarks/generalise.py --no-pixels``): swaps 213 -> 208, unflagged
  185 -> 180 (ballet with 4 cameras at 25 fps 7 -> 2), found at most 0.2
  points lower.

Only unlabelled tracks are judged: a track a marker set named is the subject's.
The exports leave strays out by default (``ExportSettings.strays``); the
record lists them with their reason.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from opticap.model.arrays import B1, F8
from opticap.model.trajectories import Status, Trajectories
from opticap.tracking.rejoin import partners

__all__ = ["Stray", "find_strays"]

#: A static stray is measured this long or more, seconds ...
STATIC_MIN_S = 0.5
#: ... within this distance of where it sits (95 % of its samples), metres ...
STATIC_M = 0.01
#: ... and it is this far from every other track (its median distance).
AWAY_M = 0.3
#: A ghost is shorter than this, seconds of measured samples ...
GHOST_MAX_S = 1.0
#: ... with this share of its samples from two cameras (where the rig has more) ...
GHOST_PAIR_SHARE = 0.8
#: ... and no partner over this many frames measured together.
MIN_TOGETHER = 5
#: A track measured for less than this, seconds, in any rig, with no partner.
SHORT_S = 0.2


@dataclass(frozen=True)
class Stray:
    """A track judged no marker of the subject."""

    track: str
    kind: str  # "ghost" or "static"
    samples: int
    why: str

    def as_dict(self) -> dict[str, object]:
        return {"track": self.track, "kind": self.kind, "samples": self.samples, "why": self.why}


def _spread(d: F8) -> F8:
    """Per column of ``d`` (frames, columns; NaN where not together): 1.4826
    median absolute deviations."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(d, axis=0)
        return np.asarray(1.4826 * np.nanmedian(np.abs(d - median), axis=0))


def _has_partner(
    traj: Trajectories, measured: B1, j: int, together_frames: int = MIN_TOGETHER
) -> bool:
    rows = np.flatnonzero(measured[:, j])
    p = traj.positions[rows, j]
    d = np.linalg.norm(traj.positions[rows] - p[:, None, :], axis=-1)
    d[~measured[rows]] = np.nan
    d[:, j] = np.nan
    together = np.isfinite(d).sum(axis=0) >= together_frames
    if not together.any():
        return False
    d = d[:, together]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(d, axis=0)
    steady = partners(median, _spread(d))
    return bool(steady.any())


def find_strays(traj: Trajectories, n_cameras: int) -> list[Stray]:
    """The unlabelled tracks of ``traj`` that are ghosts or static strays (see
    the module); ``n_cameras``: the rig's."""
    measured = (traj.status == Status.MEASURED) & np.isfinite(traj.positions[..., 0])
    counts = measured.sum(axis=0)
    if traj.n_markers == 0 or not counts.any():
        return []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        home = np.nanmedian(np.where(measured[..., None], traj.positions, np.nan), axis=0)
        reach = np.nanpercentile(
            np.where(measured, np.linalg.norm(traj.positions - home, axis=-1), np.nan), 95, axis=0
        )
    still = np.nan_to_num(reach, nan=np.inf) <= STATIC_M
    out: list[Stray] = []
    for j, name in enumerate(traj.marker_ids):
        n = int(counts[j])
        if traj.labelled[j] or n == 0:
            continue
        if still[j] and n >= STATIC_MIN_S * traj.frame_rate:
            rows = np.flatnonzero(measured[:, j])
            others = np.arange(traj.n_markers) != j
            d = np.linalg.norm(traj.positions[rows][:, others] - home[j], axis=-1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                nearest = float(np.nanmin(np.nanmedian(d, axis=0), initial=np.inf))
            if nearest > AWAY_M:
                why = (
                    f"within {1e3 * reach[j]:.0f} mm for {n / traj.frame_rate:.1f} s, "
                    f"{nearest:.2f} m from the nearest other track"
                )
                out.append(Stray(name, "static", n, why))
                continue
        short = n < SHORT_S * traj.frame_rate  # a partner over all its frames, up to 5
        if short and not _has_partner(traj, measured, j, min(n, MIN_TOGETHER)):
            why = f"{n} samples ({n / traj.frame_rate:.2f} s), no steady neighbour"
            out.append(Stray(name, "ghost", n, why))
            continue
        if n >= GHOST_MAX_S * traj.frame_rate:
            continue
        pair = traj.n_cameras[measured[:, j], j] <= 2
        if n_cameras <= 2 or pair.mean() < GHOST_PAIR_SHARE:
            continue  # two cameras see every point as a pair: nothing tells a ghost
        if not _has_partner(traj, measured, j):
            why = f"{n} samples, {100 * pair.mean():.0f} % from two cameras, no steady neighbour"
            out.append(Stray(name, "ghost", n, why))
    return out
