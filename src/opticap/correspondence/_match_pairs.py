"""Compiled two-camera rules of the matcher (:mod:`._match_kernels`): blobs left that pair
across two cameras only, resolved by the exhaustive best matching, the two-camera
two-camera ordering rule or skipped, as the settings ask.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from opticap.model.arrays import F8, I8


@numba.njit(cache=True, nogil=True, inline="always")
def held_apart(held: I8, a: int, b: int) -> bool:  # pragma: no cover
    """Whether blobs ``a`` and ``b`` are held for two different predictions."""
    return held[a] >= 0 and held[b] >= 0 and held[a] != held[b]


@numba.njit(cache=True, nogil=True)
def pair_groups(a: I8, b: I8, camera: I8, n_cam: int) -> I8:  # pragma: no cover - compiled
    """(K, C) groups of the blob pairs ``a``, ``b``."""
    out = np.full((len(a), n_cam), -1, np.int64)
    for k in range(len(a)):
        out[k, camera[a[k]]] = a[k]
        out[k, camera[b[k]]] = b[k]
    return out


#: Residual (px) below which two pairings fit equally well, for the ordering rule
#: (squared as Python squares it).
ORDER_FLOOR2_PX = 0.1**2


#: Components with more candidate pairs than this are matched greedily, not exhaustively.
EXHAUSTIVE_EDGES = 12


#: Two-camera ambiguity rules (``MatchSettings.ambiguous`` as the compiled steps take it).
RULE_RESIDUAL, RULE_ORDER, RULE_SKIP = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def best_matching(ea: I8, eb: I8, cost: F8, n_nodes: int) -> I8:  # pragma: no cover - compiled
    """The most pairs with no blob twice, then the lowest total ``cost``: the chosen
    edges' indices, cheapest first.

    Exhaustive for small components (the usual case: a few blobs sharing
    candidates), including a pair before leaving it out; greedy, lowest cost
    first, for larger ones.
    """
    m = len(ea)
    order = np.argsort(cost, kind="mergesort")
    used = np.zeros(n_nodes, np.bool_)
    if m > EXHAUSTIVE_EDGES:
        out = np.empty(m, np.int64)
        n = 0
        for k in order:
            if not used[ea[k]] and not used[eb[k]]:
                used[ea[k]] = used[eb[k]] = True
                out[n] = k
                n += 1
        return out[:n]
    # Depth-first over the edges in cost order: phase 0 entering, 1 after the branch
    # that includes the edge, 2 after the one that leaves it out.
    phase = np.zeros(m + 1, np.int64)
    total = np.zeros(m + 1)
    chosen = np.zeros(m, np.bool_)
    best = np.zeros(m, np.bool_)
    best_n, best_total = 0, 0.0
    n_chosen = 0
    k = 0
    while True:
        if phase[k] == 0:
            if n_chosen + (m - k) < best_n or k == m:
                if k == m and not n_chosen + (m - k) < best_n:
                    if n_chosen > best_n or (n_chosen == best_n and total[k] < best_total):
                        best_n, best_total = n_chosen, total[k]
                        best[:] = chosen
                if k == 0:
                    break
                k -= 1
                continue
            phase[k] = 1
            a, b = ea[order[k]], eb[order[k]]
            if not used[a] and not used[b]:
                used[a] = used[b] = True
                chosen[k] = True
                n_chosen += 1
                total[k + 1] = total[k] + cost[order[k]]
                phase[k + 1] = 0
                k += 1
                continue
        if phase[k] == 1:
            if chosen[k]:
                used[ea[order[k]]] = used[eb[order[k]]] = False
                chosen[k] = False
                n_chosen -= 1
            phase[k] = 2
            total[k + 1] = total[k]
            phase[k + 1] = 0
            k += 1
            continue
        if k == 0:
            break
        k -= 1
    return order[np.flatnonzero(best)]


@numba.njit(cache=True, nogil=True)
def _ordered(
    ea: I8, eb: I8, rays: F8, centres: F8, ca: int, cb: int
) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """The two-camera ordering rule: the k-th blob along the epipolar line in one image
    with the k-th in the other (by the angle of its ray from the baseline), where
    that pair is a candidate; none where the counts differ."""
    a_nodes = np.unique(ea)
    b_nodes = np.unique(eb)
    none = np.zeros(0, np.int64)
    if len(a_nodes) != len(b_nodes):
        return none, none
    b0, b1, b2 = (
        centres[cb, 0] - centres[ca, 0],
        centres[cb, 1] - centres[ca, 1],
        centres[cb, 2] - centres[ca, 2],
    )
    norm = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    b0, b1, b2 = b0 / norm, b1 / norm, b2 / norm
    alpha = np.empty(len(a_nodes))
    for q in range(len(a_nodes)):
        r = rays[a_nodes[q]]
        alpha[q] = np.arccos(min(max((r[0] * b0 + r[1] * b1) + r[2] * b2, -1.0), 1.0))
    beta = np.empty(len(b_nodes))
    for q in range(len(b_nodes)):
        r = rays[b_nodes[q]]
        beta[q] = np.arccos(min(max((r[0] * b0 + r[1] * b1) + r[2] * b2, -1.0), 1.0))
    a_sorted = a_nodes[np.argsort(alpha)]
    b_sorted = b_nodes[np.argsort(beta)]
    out_a = np.empty(len(a_sorted), np.int64)
    out_b = np.empty(len(a_sorted), np.int64)
    n = 0
    for q in range(len(a_sorted)):
        for e in range(len(ea)):
            if ea[e] == a_sorted[q] and eb[e] == b_sorted[q]:
                out_a[n], out_b[n] = a_sorted[q], b_sorted[q]
                n += 1
                break
    return out_a[:n], out_b[:n]


@numba.njit(cache=True, nogil=True)
def resolve_component(
    ea: I8, eb: I8, res: F8, camera: I8, rays: F8, centres: F8, rule: int, n_nodes: int
) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """The pairs of one ambiguous component (blobs sharing candidates), in order.

    ``RULE_SKIP``: only pairs whose blobs have no other candidate.
    ``RULE_RESIDUAL``: :func:`best_matching` on the residuals. ``RULE_ORDER``
    (the two-camera rules): a blob with a single candidate takes it (the lowest
    residual first), then for the rest the ordering rule (:func:`_ordered`),
    where its pairs fit about as well as the best-fitting ones (within 3 sigma
    of the best fit, at least ``ORDER_FLOOR2_PX`` a pair), else the best fit.
    """
    m = len(ea)
    out_a = np.empty(m, np.int64)
    out_b = np.empty(m, np.int64)
    n = 0
    count = np.zeros(n_nodes, np.int64)
    if rule == RULE_SKIP:
        for e in range(m):
            count[ea[e]] += 1
            count[eb[e]] += 1
        for e in range(m):
            if count[ea[e]] == 1 and count[eb[e]] == 1:
                out_a[n], out_b[n] = ea[e], eb[e]
                n += 1
        return out_a[:n], out_b[:n]
    if rule == RULE_RESIDUAL:
        best = best_matching(ea, eb, res, n_nodes)
        return ea[best], eb[best]
    alive = np.ones(m, np.bool_)
    while alive.any():
        count[:] = 0
        for e in range(m):
            if alive[e]:
                count[ea[e]] += 1
                count[eb[e]] += 1
        k, low = -1, np.inf
        for e in range(m):
            if alive[e] and (count[ea[e]] == 1 or count[eb[e]] == 1):
                if k < 0 or res[e] < low:
                    k, low = e, res[e]
        if k < 0:
            break
        a, b = ea[k], eb[k]
        out_a[n], out_b[n] = a, b
        n += 1
        for e in range(m):
            if ea[e] == a or ea[e] == b or eb[e] == a or eb[e] == b:
                alive[e] = False
    rest = np.flatnonzero(alive)
    if len(rest) == 0:
        return out_a[:n], out_b[:n]
    ra, rb, rres = ea[rest], eb[rest], res[rest]
    best = best_matching(ra, rb, rres, n_nodes)
    one_pair = True
    for e in range(len(rest)):
        if camera[ra[e]] != camera[ra[0]] or camera[rb[e]] != camera[rb[0]]:
            one_pair = False
    oa, ob = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if one_pair:
        oa, ob = _ordered(ra, rb, rays, centres, camera[ra[0]], camera[rb[0]])
    best_cost = 0.0
    for e in best:
        best_cost += math.pow(rres[e], 2.0)
    take_ordered = False
    if len(oa) == len(best):
        ordered_cost = 0.0
        for q in range(len(oa)):
            for e in range(len(rest)):
                if ra[e] == oa[q] and rb[e] == ob[q]:
                    ordered_cost += math.pow(rres[e], 2.0)
                    break
        tol = len(best) * ORDER_FLOOR2_PX + 9.0 * best_cost  # 3 sigma of the best fit
        take_ordered = ordered_cost <= best_cost + tol
    if take_ordered:
        for q in range(len(oa)):
            out_a[n], out_b[n] = oa[q], ob[q]
            n += 1
    else:
        for e in best:
            out_a[n], out_b[n] = ra[e], rb[e]
            n += 1
    return out_a[:n], out_b[:n]


@numba.njit(cache=True, nogil=True)
def resolve_pairs(
    ea: I8, eb: I8, res: F8, camera: I8, rays: F8, centres: F8, rule: int, n_nodes: int
) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """Candidate pairs ``ea``, ``eb`` resolved: per connected component of blobs (in
    the order of their lowest blob), a lone pair is taken, an ambiguous one is
    :func:`resolve_component`'s."""
    m = len(ea)
    root = np.arange(n_nodes)
    for e in range(m):  # union-find, the lowest blob as each component's root
        a, b = ea[e], eb[e]
        while root[a] != a:
            a = root[a]
        while root[b] != b:
            b = root[b]
        if a != b:
            root[max(a, b)] = min(a, b)
    comp = np.empty(m, np.int64)
    for e in range(m):
        a = ea[e]
        while root[a] != a:
            a = root[a]
        comp[e] = a
    out_a = np.empty(m, np.int64)
    out_b = np.empty(m, np.int64)
    n = 0
    for c in np.unique(comp):
        members = np.flatnonzero(comp == c)
        if len(members) == 1:
            out_a[n], out_b[n] = ea[members[0]], eb[members[0]]
            n += 1
            continue
        pa, pb = resolve_component(
            ea[members], eb[members], res[members], camera, rays, centres, rule, n_nodes
        )
        for q in range(len(pa)):
            out_a[n], out_b[n] = pa[q], pb[q]
            n += 1
    return out_a[:n], out_b[:n]
