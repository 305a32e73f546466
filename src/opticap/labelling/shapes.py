"""Segment shapes: each segment's learned shape, fitted to one frame's unlabelled points.

:func:`learn_shapes` learns each segment's shape (with the parent's marker that
anchors it) from the first named seconds; :func:`reidentify_frame` fits the
shapes with free names to the unlabelled pieces seen in one frame and proposes
names for them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from opticap.labelling.kabsch import kabsch
from opticap.labelling.pieces import PieceState
from opticap.labelling.pose import similarity
from opticap.labelling.rigid import learn_shape
from opticap.model.arrays import F8, IP
from opticap.model.markerset import MarkerSet

__all__ = ["SegmentShape", "learn_shapes", "reidentify_frame"]


@dataclass(frozen=True, eq=False)
class SegmentShape:
    """A segment's learned shape, with the parent's marker that anchors it."""

    points: IP  # marker indices: the segment's markers, then the anchor if any
    n_own: int  # how many of ``points`` are the segment's own markers
    parent: int  # index of the parent's shape in the list, -1 for a root
    shape: F8  # (len(points), 3) metres, centred
    learned: bool  # from the subject (oriented as in the reference frame), else the reference pose


def learn_shapes(named: F8, markerset: MarkerSet, reference: F8) -> list[SegmentShape]:
    """Each segment's shape (plus its anchor) from named positions ``(W, M, 3)``.

    Shapes start from one common frame (the one that sees most markers), so
    that the rotation from a parent's pose to its child's is near the identity
    in a typical pose and half a turn for a flipped one.
    """
    members = {
        sg.name: np.asarray([markerset.index(m) for m in sg.markers], dtype=np.intp)
        for sg in markerset.segments
    }
    parent_of = {j.child: j.parent for j in markerset.joints}
    order = [n for n in members if n not in parent_of] + [
        j.child for j in markerset.joints if j.child in members
    ]
    seen_count = np.isfinite(named[..., 0]).sum(axis=1)
    f_ref = int(np.argmax(seen_count)) if len(seen_count) else 0
    shapes: list[SegmentShape] = []
    position: dict[str, int] = {}
    for name in order:
        if name in position:
            continue
        own = members[name]
        parent = parent_of.get(name)
        points = own
        if parent is not None:
            pool = members[parent][~np.isin(members[parent], own)]
            if pool.size:
                centre = reference[own].mean(axis=0)
                anchor = pool[np.argmin(np.linalg.norm(reference[pool] - centre, axis=1))]
                points = np.concatenate([own, [anchor]])
        if len(points) < 3:
            continue
        pts = named[:, points]
        complete = np.flatnonzero(np.isfinite(pts[..., 0]).all(axis=1))
        learned_shape = (
            learn_shape(
                pts[complete],
                np.ones((complete.size, len(points)), dtype=bool),
                start=int(np.argmin(np.abs(complete - f_ref))),
            )
            if complete.size >= 5
            else None
        )
        if isinstance(learned_shape, np.ndarray):
            shape = learned_shape
            learned = True
        else:
            shape = reference[points] - reference[points].mean(axis=0)
            learned = False
        position[name] = len(shapes)
        shapes.append(
            SegmentShape(
                points=points,
                n_own=len(own),
                parent=position.get(parent, -1) if parent is not None else -1,
                shape=shape,
                learned=learned,
            )
        )
    return shapes


def reidentify_frame(
    state: PieceState,
    row: int,
    open_pieces: Sequence[int],
    shapes: Sequence[SegmentShape],
    tolerance_m: float = 0.015,
    max_turn_deg: float = 100.0,
    n_candidates: int = 6,
) -> dict[int, int]:
    """Name unlabelled pieces seen in one frame by fitting segment shapes to them.

    Segments are taken parents first. A segment with free names and at least
    one named point (its own or its anchor) is fitted, rigidly with a proper
    rotation, to every way of giving its free names to the unlabelled pieces
    near it (or leaving them unseen); the best way is kept when its RMS
    residual is under ``tolerance_m`` and the second best costs at least twice
    as much. A learned segment whose parent is posed may not turn more than
    ``max_turn_deg`` from it (no flipped forearm). Returns piece -> marker.
    """
    named = state.named[row]
    owner = state.owner[row]
    # The open pieces this frame lies in (a track split in pieces has one here at most).
    pieces = [i for i in open_pieces if state.pieces[i].start <= row < state.pieces[i].stop]
    columns = np.array([state.pieces[i].column for i in pieces], dtype=np.intp)
    where = state.x[row, columns]
    seen_here = np.isfinite(where[:, 0])
    pieces = [i for i, ok in zip(pieces, seen_here.tolist(), strict=True) if ok]
    if not pieces:
        return {}
    where = where[seen_here]
    taken = np.zeros(len(pieces), dtype=bool)
    poses: dict[int, F8] = {}
    proposals: dict[int, int] = {}
    current = named.copy()
    min_cos = math.cos(math.radians(max_turn_deg))
    for k, sh in enumerate(shapes):
        if not sh.learned:
            continue
        have = np.isfinite(current[sh.points, 0])
        own = sh.points[: sh.n_own]
        free = own[~have[: sh.n_own] & (owner[own] < 0)]
        if have.sum() >= 3 and not free.size:
            rot, _, _ = similarity(sh.shape[have], current[sh.points[have]], (1.0, 1.0))
            poses[k] = rot
            continue
        if not free.size or not have.any() or len(free) > 4:
            continue
        fixed_rows = np.flatnonzero(have)
        fixed_points = current[sh.points[fixed_rows]]
        free_rows = np.flatnonzero(np.isin(sh.points, free))
        reach = float(
            np.linalg.norm(sh.shape[free_rows][:, None] - sh.shape[fixed_rows][None], axis=-1).max()
        )
        dist = np.linalg.norm(where[:, None] - fixed_points[None], axis=-1).min(axis=1)
        near = np.flatnonzero(~taken & (dist < reach + 0.05))
        near = near[np.argsort(dist[near])][:n_candidates]
        if not near.size:
            continue
        parent_rot = poses.get(sh.parent) if sh.learned else None
        choices = np.array(
            list(itertools.product(range(-1, len(near)), repeat=len(free_rows))), dtype=np.intp
        )
        picked_n = (choices >= 0).sum(axis=1)
        # No point twice; at least one point; three points in all.
        marked = np.where(choices >= 0, choices, -np.arange(1, choices.shape[1] + 1))
        distinct = (np.diff(np.sort(marked, axis=1), axis=1) != 0).all(axis=1)
        valid = distinct & (picked_n >= 1) & (picked_n + len(fixed_rows) >= 3)
        choices = choices[valid]
        if not len(choices):
            continue
        n_c, n_pts = len(choices), len(sh.points)
        obs = np.zeros((n_c, n_pts, 3))
        weight = np.zeros((n_c, n_pts))
        obs[:, fixed_rows] = fixed_points
        weight[:, fixed_rows] = 1.0
        for i, r in enumerate(free_rows):
            use = choices[:, i] >= 0
            obs[use, r] = where[near[choices[use, i]]]
            weight[use, r] = 1.0
        rot, trans, _ = kabsch(sh.shape, obs, weight)
        res = np.einsum("cij,kj->cki", rot, sh.shape) + trans[:, None] - obs
        sq = (weight * (res**2).sum(axis=-1)).sum(axis=1)
        ok = np.ones(n_c, dtype=bool)
        if parent_rot is not None:
            ok = (np.einsum("ji,cji->c", parent_rot, rot) - 1) / 2 >= min_cos
        unseen = len(free_rows) - (choices >= 0).sum(axis=1)
        cost = np.where(ok, sq + tolerance_m**2 * unseen, np.inf)
        order = np.argsort(cost)
        first = int(order[0])
        if not np.isfinite(cost[first]):
            continue
        n_used = int(weight[first].sum())
        if cost[first] > tolerance_m**2 * n_used:
            continue
        if n_c > 1 and cost[order[1]] < 2 * cost[first] + 0.25 * tolerance_m**2:
            continue
        choice = choices[first].tolist()
        rot = rot[first]
        poses[k] = rot
        for i, c in enumerate(choice):
            if c < 0:
                continue
            marker = int(sh.points[free_rows[i]])
            proposals[pieces[int(near[c])]] = marker
            taken[near[c]] = True
            current[marker] = where[near[c]]
    return proposals
