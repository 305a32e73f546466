"""The camera graph of the board calibration: cameras linked by the board views they share.

Edges weigh (shared views, shared corners); a disconnected graph is refused naming
the groups; the world view, the reference camera and the maximum spanning tree
from it are chosen here, and cameras with weak links are reported.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from opticap.calibrate.board_pnp import board_poses_pnp
from opticap.calibrate.errors import CalibrationError
from opticap.calibrate.extrinsics_records import (
    BoardObservation,
    BoardPose,
    CameraLink,
    ExtrinsicsSettings,
    RejectedView,
    ViewId,
)
from opticap.model.camera import Camera

logger = logging.getLogger(__name__)


def camera_links(
    names: Sequence[str], views_by_camera: Mapping[str, Mapping[ViewId, int]]
) -> list[CameraLink]:
    """Edges between cameras that saw the same views.

    Parameters
    ----------
    names : sequence of str
        Cameras in rig order (edges are ``(a, b)`` with ``a`` first).
    views_by_camera : mapping str -> (mapping view -> number of corners)

    Returns
    -------
    list of CameraLink, for every pair sharing at least one view, ``in_tree`` False.
    """
    links = []
    for i, a in enumerate(names):
        va = views_by_camera.get(a, {})
        for b in names[i + 1 :]:
            vb = views_by_camera.get(b, {})
            shared = [v for v in va if v in vb]
            if shared:
                corners = sum(min(va[v], vb[v]) for v in shared)
                links.append(CameraLink(a, b, len(shared), corners))
    return links


def connected_groups(names: Sequence[str], links: Sequence[CameraLink]) -> list[list[str]]:
    """Connected groups of cameras, each in rig order, groups ordered by their first camera."""
    index = {n: i for i, n in enumerate(names)}
    a = [index[e.a] for e in links]
    b = [index[e.b] for e in links]
    graph = scipy.sparse.coo_matrix((np.ones(len(links)), (a, b)), shape=(len(names),) * 2)
    _, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    groups: dict[int, list[str]] = {}
    for n, k in zip(names, label.tolist(), strict=True):
        groups.setdefault(k, []).append(n)
    return list(groups.values())


def spanning_tree(
    names: Sequence[str], links: Sequence[CameraLink], root: str
) -> list[tuple[str, str]]:
    """The maximum spanning tree of the camera graph, as ``(parent, child)`` from ``root``.

    Edges weigh ``(n_views, n_corners)``, compared in that order; ties keep the
    rig order, so the tree is deterministic. Only the root's group is spanned.
    """
    order = {n: i for i, n in enumerate(names)}
    ranked = sorted(links, key=lambda e: (-e.n_views, -e.n_corners, order[e.a], order[e.b]))
    parent = {n: n for n in names}

    def find(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    adjacency: dict[str, list[str]] = {n: [] for n in names}
    for link in ranked:
        ra, rb = find(link.a), find(link.b)
        if ra != rb:
            parent[rb] = ra
            adjacency[link.a].append(link.b)
            adjacency[link.b].append(link.a)
    edges: list[tuple[str, str]] = []
    seen = {root}
    queue = [root]
    while queue:
        node = queue.pop(0)
        for nb in sorted(adjacency[node], key=order.__getitem__):
            if nb not in seen:
                seen.add(nb)
                edges.append((node, nb))
                queue.append(nb)
    return edges


ViewsByCamera = dict[str, dict[ViewId, int]]


@dataclass(frozen=True, eq=False)
class UsableViews:
    """The board views with a usable single-camera pose (:func:`usable_views`)."""

    poses: dict[tuple[str, ViewId], BoardPose]
    rejected: list[RejectedView]
    by_key: dict[tuple[str, ViewId], BoardObservation]
    order: list[ViewId]  # views in the order first given

    def corners(self, names: Sequence[str], keys: Iterable[tuple[str, ViewId]]) -> ViewsByCamera:
        """Per camera, its views among ``keys`` (in their order) and their corner counts."""
        out: ViewsByCamera = {n: {} for n in names}
        for n, v in keys:
            out[n][v] = self.by_key[(n, v)].n_corners
        return out


def usable_views(
    cams: Mapping[str, Camera], obs_list: Sequence[BoardObservation], settings: ExtrinsicsSettings
) -> UsableViews:
    """Stage 1: every view's board pose in each camera alone; refuses a take without any."""
    poses, rejected = board_poses_pnp(cams, obs_list, settings)
    for r in rejected:
        logger.info("camera %r view %r left out: %s", r.camera_name, r.view, r.reason)
    by_key = {(o.camera_name, o.view): o for o in obs_list}
    order: list[ViewId] = []
    seen: set[ViewId] = set()
    for o in obs_list:
        if (o.camera_name, o.view) in poses and o.view not in seen:
            seen.add(o.view)
            order.append(o.view)
    if not order:
        example = (
            f" (e.g. camera {rejected[0].camera_name!r}: {rejected[0].reason})" if rejected else ""
        )
        raise CalibrationError("no usable board view in any camera" + example)
    return UsableViews(poses, rejected, by_key, order)


def _disconnected_message(groups: Sequence[Sequence[str]]) -> str:
    listed = " and ".join("[" + ", ".join(g) + "]" for g in groups)
    hint = f"{groups[0][-1]!r} and {groups[1][0]!r}"
    return (
        f"the cameras fall into {len(groups)} groups that share no usable board view: "
        f"{listed}; record a board seen by cameras of different groups at the same time "
        f"(e.g. by {hint} together)"
    )


def _choose_world_view(
    view_order: Sequence[ViewId], views_by_camera: Mapping[str, Mapping[ViewId, int]]
) -> ViewId:
    """The view seen by the most cameras, then with the most corners, then the first."""
    best: tuple[int, int, int] | None = None
    chosen: ViewId = view_order[0]
    for k, view in enumerate(view_order):
        counts = [vc[view] for vc in views_by_camera.values() if view in vc]
        key = (len(counts), sum(counts), -k)
        if best is None or key > best:
            best, chosen = key, view
    return chosen


def _world_view(world_view: ViewId | None, views: UsableViews, vbc: ViewsByCamera) -> ViewId:
    """The view whose board defines the world: the one asked for, else the best seen."""
    if world_view is None:
        return _choose_world_view(views.order, vbc)
    if world_view not in views.order:
        why = [f"{r.camera_name}: {r.reason}" for r in views.rejected if r.view == world_view]
        raise CalibrationError(
            f"world view {world_view!r} has no usable board pose in any camera"
            + (f" ({'; '.join(why)})" if why else " (no camera saw it)")
        )
    return world_view


def _reference_camera(
    reference: str | None, world_cams: Sequence[str], links: Sequence[CameraLink],
    names: Sequence[str],
) -> str:  # fmt: skip
    """The spanning tree's root: the one asked for, else the best connected camera that
    saw the world view (most shared views, then corners, then rig order)."""
    if reference is not None:
        if reference not in names:
            raise ValueError(f"reference_camera {reference!r} is not among {list(names)}")
        return reference
    degree = {
        n: (
            sum(e.n_views for e in links if n in (e.a, e.b)),
            sum(e.n_corners for e in links if n in (e.a, e.b)),
        )
        for n in names
    }
    return max(world_cams, key=lambda n: (degree[n], -list(names).index(n)))


@dataclass(frozen=True, eq=False)
class CameraGraph:
    """The camera graph of the usable views (:func:`build_camera_graph`)."""

    vbc: ViewsByCamera
    world_view: ViewId
    world_cams: list[str]
    reference: str
    tree: list[tuple[str, str]]
    links: list[CameraLink]


def build_camera_graph(
    names: Sequence[str],
    views: UsableViews,
    world_view: ViewId | None,
    reference_camera: str | None,
) -> CameraGraph:
    """The cameras linked by the views they share (refused when not all connected), the
    world view, the reference camera and the maximum spanning tree from it."""
    vbc = views.corners(
        names, [(n, v) for v in views.order for n in names if (n, v) in views.poses]
    )
    links = camera_links(names, vbc)
    groups = connected_groups(names, links)
    if len(groups) > 1:
        raise CalibrationError(_disconnected_message(groups))
    world_view = _world_view(world_view, views, vbc)
    world_cams = [n for n in names if world_view in vbc[n]]
    logger.info("world from view %r, seen by %s", world_view, world_cams)
    reference = _reference_camera(reference_camera, world_cams, links, names)
    tree = spanning_tree(names, links, reference)
    tree_set = {frozenset(e) for e in tree}
    links = [
        CameraLink(e.a, e.b, e.n_views, e.n_corners, frozenset((e.a, e.b)) in tree_set)
        for e in links
    ]
    return CameraGraph(vbc, world_view, world_cams, reference, tree, links)


def find_weak_cameras(
    names: Sequence[str], kept_vbc: ViewsByCamera, settings: ExtrinsicsSettings
) -> tuple[str, ...]:
    """Cameras whose best link shares fewer views than asked while other cameras do
    better (a single board view seen by all cameras is the plain floor-board method)."""
    best_link = {n: 0 for n in names}
    for e in camera_links(names, kept_vbc):
        best_link[e.a] = max(best_link[e.a], e.n_views)
        best_link[e.b] = max(best_link[e.b], e.n_views)
    weak_below = min(settings.weak_link_views, max(best_link.values()))
    weak = tuple(n for n in names if len(names) > 1 and best_link[n] < weak_below)
    for n in weak:
        logger.warning(
            "camera %r is weakly connected: its best link shares %d board views "
            "(fewer than %d); record more views it shares with another camera",
            n,
            best_link[n],
            settings.weak_link_views,
        )
    return weak
