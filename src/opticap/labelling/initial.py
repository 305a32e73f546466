"""Initialisation: names for tracks from the marker set's reference pose alone.

:func:`initialise` picks the first stretch of the take where most markers are
measured, fits the reference pose (:class:`opticap.labelling.pose.Fitter`) in a
few of its frames, keeps the frames it fits best, assigns tracks to names
globally from their mean distances to the posed markers (with the option of
leaving a track unlabelled), places the markers of small segments again from
the track that took their shared marker, and polishes the names by exchanges
that make the segments' distances more constant. What it found is an
:class:`InitialFit`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from opticap.labelling.pose import Fitter, FramePose
from opticap.labelling.settings import LabellingError, LabelSettings, measured, quiet
from opticap.model.arrays import B1, F8, IP
from opticap.model.markerset import MarkerSet
from opticap.model.trajectories import Trajectories

__all__ = ["InitialFit", "initialise"]

logger = logging.getLogger(__name__)


def _window(seen: B1, frames: int) -> tuple[int, int]:
    """The first window of ``frames`` rows where the mean count of seen tracks is highest
    (within 5 % of the best)."""
    counts = seen.sum(axis=1).astype(np.float64)
    n = len(counts)
    frames = max(1, min(frames, n))
    csum = np.concatenate([[0.0], np.cumsum(counts)])
    means = (csum[frames:] - csum[:-frames]) / frames
    target = 0.95 * means.max()
    start = int(np.flatnonzero(means >= target)[0])
    return start, start + frames


@dataclass(frozen=True, eq=False)
class InitialFit:
    """What :func:`initialise` found.

    Attributes
    ----------
    names : dict of str to str
        Track id to marker name, for the tracks it named.
    frames : tuple of int
        Take frames that were fitted.
    cost_m : dict of str to float
        Per named track, its mean distance to its posed reference marker.
    fit_rms_m : float
        RMS distance of the named tracks to their posed reference markers.
    unlabelled : tuple of str
        Tracks seen in the window that got no name.
    scale : float
        Size of the subject against the reference pose (median over the frames).
    """

    names: dict[str, str]
    frames: tuple[int, ...]
    cost_m: dict[str, float]
    fit_rms_m: float
    unlabelled: tuple[str, ...]
    scale: float = 1.0


def _rigidity_polish(
    names_of: IP, x: F8, pairs: IP, floors: F8, fit: F8, max_passes: int = 5
) -> IP:
    """Exchange names between tracks while that makes segment distances more constant.

    ``names_of`` (K,) marker index per track, -1 unlabelled; ``x`` (W, K, 3)
    measured positions over the window; ``pairs`` (P, 2) marker-index pairs in
    a common segment, with ``floors`` (P,) the spread each may have as a
    matter of course (measurement noise for a rigid segment's pair, more for a
    near-rigid one's); ``fit`` (K, M) each track's mean distance to each posed
    reference marker. The objective is, over every segment pair whose two
    names are held, the variance of the distance over the window against the
    pair's floor. Two named
    tracks may exchange names, or an unnamed track seen in the window may take
    a track's name (which leaves that one unnamed); either must halve the
    objective's terms it changes and cost the reference fit less than 5 cm.
    """
    names_of = names_of.copy()
    n_markers = int(pairs.max()) + 1 if len(pairs) else 0
    if not len(pairs):
        return names_of
    # Only named tracks and tracks seen in the window take part in an exchange:
    # work on those columns alone (a long fragmented take has hundreds of others).
    window_seen = np.isfinite(x[..., 0]).sum(axis=0) >= 5
    involved = np.flatnonzero((names_of >= 0) | window_seen)
    if involved.size < len(names_of):
        polished = names_of.copy()
        polished[involved] = _rigidity_polish(
            names_of[involved], x[:, involved], pairs, floors, fit[involved], max_passes
        )
        return polished
    partners: list[list[tuple[int, float]]] = [[] for _ in range(n_markers)]
    for (a, b), floor in zip(pairs.tolist(), floors.tolist(), strict=True):
        partners[a].append((b, floor))
        partners[b].append((a, floor))
    k_count = x.shape[1]
    # Distance series between every two tracks, and their spread.
    d = np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=-1)  # (W, K, K)
    with np.errstate(invalid="ignore"), quiet():
        both = np.isfinite(d).sum(axis=0)
        spread = np.where(both >= 5, np.nanstd(d, axis=0), 0.05)
    spread = np.nan_to_num(spread, nan=0.05)

    def track_of() -> IP:
        t = np.full(n_markers, -1, dtype=np.intp)
        held = names_of >= 0
        t[names_of[held]] = np.flatnonzero(held)
        return t

    def local(marker: int, track: int, holder: IP) -> float:
        total = 0.0
        for p, floor in partners[marker]:
            other = holder[p]
            if other >= 0 and other != track:
                total += max(float(spread[track, other]), floor) ** 2 / floor**2
        return total

    for _ in range(max_passes):
        changed = False
        for i in range(k_count):
            for j in range(k_count):
                a, b = int(names_of[i]), int(names_of[j])
                if i == j or a < 0 or (b >= 0 and j < i) or (b < 0 and not window_seen[j]):
                    continue
                holder = track_of()
                if b >= 0:
                    # Two named tracks exchange names.
                    before = local(a, i, holder) + local(b, j, holder)
                    holder[a], holder[b] = j, i
                    after = local(a, j, holder) + local(b, i, holder)
                    worse_fit = fit[i, b] + fit[j, a] - fit[i, a] - fit[j, b]
                else:
                    # An unnamed track takes the name.
                    before = local(a, i, holder)
                    holder[a] = j
                    after = local(a, j, holder)
                    worse_fit = fit[j, a] - fit[i, a]
                if after < 0.5 * before and worse_fit < 0.05:
                    logger.debug("polish: track %d takes name %d from track %d", j, a, i)
                    names_of[i], names_of[j] = b, a
                    changed = True
        if not changed:
            break
    return names_of


#: One fitted frame: the pose, the frame's row and the track columns seen in it.
_Fitted = tuple[FramePose, int, IP]


def initialise(
    traj: Trajectories, markerset: MarkerSet, settings: LabelSettings | None = None
) -> InitialFit:
    """Name tracks from the marker set's reference pose alone (no labelled data).

    Parameters
    ----------
    traj : Trajectories
        Unlabelled tracks (:func:`opticap.tracking.track.track_take`).
    markerset : MarkerSet
    settings : LabelSettings, optional

    Returns
    -------
    InitialFit

    Raises
    ------
    LabellingError
        When no frame sees at least four tracks.
    """
    settings = settings or LabelSettings()
    x = measured(traj)
    seen = np.isfinite(x[..., 0])
    n_markers = len(markerset.markers)
    w0, w1 = _window(seen, round(settings.init_window_s * traj.frame_rate))
    pick = _fitted_frames(seen, w0, w1, markerset, settings)
    fitter = Fitter(markerset, settings)
    kept = _best_frames(fitter, x, seen, pick)
    cap = settings.fit_cap_m
    # Each track's mean distance to each posed reference marker.
    mean = _mean_distance(x, kept, n_markers, lambda pose, _: pose.predicted, cap)
    # Each name's allowance: how far a track may be and still take it.
    allowance = np.full(n_markers, settings.unlabelled_cost_m)
    for _, others in fitter.small:
        allowance[others] *= 1.5
    names_of = _assign(mean, allowance)
    if _small_segments_again(x, kept, fitter, names_of, mean, cap):
        names_of = _assign(mean, allowance)
    pairs, floors = _pair_floors(markerset, settings)
    names_of = _rigidity_polish(names_of, x[w0:w1], pairs, floors, mean)
    return _initial_fit(traj, markerset, names_of, mean, seen[w0:w1], kept)


def _fitted_frames(seen: B1, w0: int, w1: int, markerset: MarkerSet, settings: LabelSettings) -> IP:
    """The rows to fit: evenly spread over the window ``[w0, w1)``, among its well-seen rows.

    Raises :class:`LabellingError` when no row of the window sees four tracks.
    """
    counts = seen[w0:w1].sum(axis=1)
    if counts.size == 0 or counts.max() < 4:
        raise LabellingError(
            f"no frame sees four tracks or more; the marker set {markerset.name!r} cannot be fitted"
        )
    good = np.flatnonzero(counts >= min(0.9 * counts.max(), 0.8 * len(markerset.markers))) + w0
    spread = np.linspace(0, len(good) - 1, min(settings.init_frames, len(good)))
    return np.unique(good[spread.round().astype(np.intp)])


def _best_frames(fitter: Fitter, x: F8, seen: B1, pick: IP) -> list[_Fitted]:
    """The reference fitted in each picked row of ``x`` (F, K, 3); the rows it fits best.

    Rows whose fit costs more than the median (an odd pose, a jump) are left out.
    """
    poses = []
    for f in pick.tolist():
        cols = np.flatnonzero(seen[f])
        poses.append((fitter.fit(x[f, cols]), f, cols))
    frame_costs = np.array([p.cost for p, _, _ in poses])
    keep = frame_costs <= np.median(frame_costs)
    return [pk for pk, k in zip(poses, keep, strict=True) if k]


def _mean_distance(
    x: F8, kept: list[_Fitted], n: int, posed_in: Callable[[FramePose, int], F8 | None], cap: float
) -> F8:
    """(K, n): each track's mean distance to the n points ``posed_in(pose, row)`` gives.

    Over the kept rows the track is seen in (a track that ends or starts inside
    the window is judged where it is), each distance capped at ``cap``; tracks
    seen in fewer than 2 get ``cap``. ``posed_in`` None: the row is skipped.
    """
    k_count = x.shape[1]
    total = np.zeros((k_count, n))
    count = np.zeros(k_count)
    for pose, f, cols in kept:
        posed = posed_in(pose, f)
        if posed is None:
            continue
        total[cols] += np.minimum(np.linalg.norm(x[f, cols, None, :] - posed[None], axis=-1), cap)
        count[cols] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[:, None] >= min(2, len(kept)), total / count[:, None], cap)


def _assign(mean: F8, allowance: F8) -> IP:
    """Tracks to names globally, or to "unlabelled" at a fixed cost.

    ``mean`` (K, M) each track's mean distance to each posed marker,
    ``allowance`` (M,) how far a track may be and still take the name.
    Returns (K,) the marker index per track, -1 unlabelled.
    """
    k_count, n_markers = mean.shape
    dummy = np.ones((k_count, k_count))
    rows, cols = linear_sum_assignment(np.hstack([mean / allowance, dummy]))
    names_of = np.full(k_count, -1, dtype=np.intp)
    named = cols < n_markers
    names_of[rows[named]] = cols[named]
    return names_of


def _small_segments_again(
    x: F8, kept: list[_Fitted], fitter: Fitter, names_of: IP, mean: F8, cap: float
) -> bool:
    """A small segment's markers again, from the track that took its shared marker.

    A frame whose fit put the ankle on a wrong point puts the toe off too; the
    assignment over the frames has settled the ankle. The columns of ``mean``
    (K, M) for those markers are replaced in place; returns whether any were.
    """
    ref = fitter.reference
    redo = False
    for anchor, others in fitter.small:
        holder = np.flatnonzero(names_of == anchor)
        if not holder.size:
            continue

        def from_holder(
            pose: FramePose, f: int, k: int = int(holder[0]), off: F8 = ref[others] - ref[anchor]
        ) -> F8 | None:
            at = x[f, k]
            return at + pose.scale * off @ pose.rotation.T if np.isfinite(at[0]) else None

        mean[:, others] = _mean_distance(x, kept, len(others), from_holder, cap)
        redo = True
    return redo


def _pair_floors(markerset: MarkerSet, settings: LabelSettings) -> tuple[IP, F8]:
    """The segment pairs (P, 2) and the spread (P,) each may have as a matter of course.

    Pairs of a rigid segment may vary by the measurement noise, pairs of a
    near-rigid one (skin, a joint between them) by as much as the model allows.
    """
    pairs = markerset.segment_pairs()
    rigid = {tuple(p) for p in markerset.segment_pairs(rigid=True).tolist()}
    floors = np.array(
        [
            settings.std_floor_m if tuple(p) in rigid else settings.model_max_std_m
            for p in pairs.tolist()
        ]
    )
    return pairs, floors


def _initial_fit(
    traj: Trajectories,
    markerset: MarkerSet,
    names_of: IP,
    mean: F8,
    seen_in_window: B1,
    kept: list[_Fitted],
) -> InitialFit:
    """The :class:`InitialFit` of the names ``names_of`` (K,), logged."""
    ids = traj.marker_ids
    names = {ids[k]: markerset.markers[int(j)] for k, j in enumerate(names_of) if j >= 0}
    costs = {ids[k]: float(mean[k, j]) for k, j in enumerate(names_of) if j >= 0}
    window_seen = np.flatnonzero(seen_in_window.any(axis=0))
    unlabelled = tuple(ids[k] for k in window_seen if names_of[k] < 0)
    rms = float(np.sqrt(np.mean(np.square(list(costs.values()))))) if costs else math.nan
    frames = tuple(int(f) + traj.first_frame for _, f, _ in kept)
    logger.info(
        "initial fit: %d of %d markers named in %d frames, RMS %.1f mm",
        len(names),
        len(markerset.markers),
        len(frames),
        1000 * rms,
    )
    scale = float(np.median([p.scale for p, _, _ in kept]))
    return InitialFit(
        names=names, frames=frames, cost_m=costs, fit_rms_m=rms, unlabelled=unlabelled, scale=scale
    )
