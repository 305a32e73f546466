"""The linear sum assignment, compiled, for the per-frame loop's compiled steps.

The shortest augmenting path method of Crouse (On implementing 2D rectangular
assignment algorithms, IEEE Transactions on Aerospace and Electronic Systems
52(4), 2016, pp. 1685-1686), which :func:`scipy.optimize.linear_sum_assignment`
implements: rows are added one at a time, each by the cheapest path from it to
a free column (Dijkstra's search on reduced costs), then the duals are updated
and the path flipped. It makes SciPy's choices where optima tie (columns
searched from the last, a free column preferred at equal cost), so that the
compiled steps pick the same pairs as the NumPy code they replace;
``tests/test_assignment.py`` compares the two on random and tied matrices.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from opticap.model.arrays import B1, F8, I8

__all__ = ["assign_allowed", "assign_min_cost"]


class _Search(NamedTuple):
    """One cheapest-path search's working arrays, reused from row to row."""

    path: I8  # (n_cols,) the row each column was reached from
    dist: F8  # (n_cols,) reduced cost at which it was reached
    seen_row: B1  # (n_rows,) rows the search went through
    seen_col: B1  # (n_cols,) columns it settled


@numba.njit(cache=True, nogil=True)
def _cheapest_path(
    cost: F8, u: F8, v: F8, row: int, row_of_col: I8, search: _Search
) -> tuple[int, float]:  # pragma: no cover - compiled
    """From ``row``, the free column reached at the least reduced cost (duals ``u``,
    ``v``): (column, cost).

    ``search.path[j]`` is left holding the row each column was reached from; -1
    as the column if no column can be reached at a finite cost.
    """
    path, dist, seen_row, seen_col = search
    n_cols = cost.shape[1]
    todo = np.empty(n_cols, np.int64)
    for k in range(n_cols):
        todo[k] = n_cols - 1 - k
    n_todo = n_cols
    seen_row[:] = False
    seen_col[:] = False
    dist[:] = np.inf
    reached = 0.0
    i = row
    while True:
        seen_row[i] = True
        best_k, best = -1, np.inf
        for k in range(n_todo):
            j = todo[k]
            r = reached + cost[i, j] - u[i] - v[j]
            if r < dist[j]:
                path[j] = i
                dist[j] = r
            # Of equally cheap columns, one not yet assigned ends the search.
            if dist[j] < best or (dist[j] == best and row_of_col[j] == -1):
                best, best_k = dist[j], k
        reached = best
        if reached == np.inf:
            return -1, reached
        j = todo[best_k]
        seen_col[j] = True
        n_todo -= 1
        todo[best_k] = todo[n_todo]
        if row_of_col[j] == -1:
            return j, reached
        i = row_of_col[j]


@numba.njit(cache=True, nogil=True)
def assign_min_cost(cost_in: F8) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """``scipy.optimize.linear_sum_assignment(cost_in)``: (rows, columns) of the
    minimum-cost assignment of the smaller side, rows ascending.

    The costs must be finite (the callers give not-allowed pairs a large cost).
    """
    n_rows, n_cols = cost_in.shape
    if n_rows == 0 or n_cols == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    flip = n_cols < n_rows
    cost = np.ascontiguousarray(cost_in.T) if flip else cost_in.copy()
    if flip:
        n_rows, n_cols = n_cols, n_rows
    cost -= cost.min()
    u = np.zeros(n_rows)
    v = np.zeros(n_cols)
    dist = np.empty(n_cols)
    path = np.full(n_cols, -1, np.int64)
    col_of_row = np.full(n_rows, -1, np.int64)
    row_of_col = np.full(n_cols, -1, np.int64)
    seen_row = np.zeros(n_rows, np.bool_)
    seen_col = np.zeros(n_cols, np.bool_)
    search = _Search(path, dist, seen_row, seen_col)
    for row in range(n_rows):
        sink, reached = _cheapest_path(cost, u, v, row, row_of_col, search)
        if sink < 0:
            raise ValueError("cost matrix is infeasible")
        u[row] += reached
        for i in range(n_rows):
            if seen_row[i] and i != row:
                u[i] += reached - dist[col_of_row[i]]
        for j in range(n_cols):
            if seen_col[j]:
                v[j] -= reached - dist[j]
        j = sink
        while True:
            i = path[j]
            row_of_col[j] = i
            j, col_of_row[i] = col_of_row[i], j
            if i == row:
                break
    if flip:
        order = np.argsort(col_of_row)
        return col_of_row[order], order.astype(np.int64)
    return np.arange(n_rows), col_of_row


@numba.njit(cache=True, nogil=True)
def _root(parent: I8, a: int) -> int:  # pragma: no cover - compiled
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def assign_allowed(
    n_rows: int, n_cols: int, e_row: I8, e_col: I8, e_cost: F8, not_allowed: float
) -> tuple[I8, I8]:  # pragma: no cover - compiled
    """The allowed pairs that :func:`assign_min_cost` chooses on the dense matrix
    of ``n_rows`` x ``n_cols`` with the pairs' costs and ``not_allowed`` elsewhere
    (rows and columns without a pair left out): (rows, columns), by row.

    Where ``not_allowed`` exceeds the sum of any assignment's allowed costs,
    that solve takes as many allowed pairs as it can, then the cheapest; so
    does each connected piece of the pairs solved apart, and together they
    make the same optimum. Solved so: the work grows with the pieces' sizes,
    not with the whole matrix. A piece of one pair is that pair. Each pair
    (row, column) is given once.
    """
    n_pairs = len(e_row)
    parent = np.arange(n_rows + n_cols)
    for q in range(n_pairs):
        a, b = _root(parent, e_row[q]), _root(parent, n_rows + e_col[q])
        if a != b:
            parent[max(a, b)] = min(a, b)
    root = np.empty(n_pairs, np.int64)
    for q in range(n_pairs):
        root[q] = _root(parent, e_row[q])
    by_piece = np.argsort(root, kind="mergesort")
    rank = np.full(n_rows + n_cols, -1, np.int64)
    col_of_row = np.full(n_rows, -1, np.int64)
    lo = 0
    while lo < n_pairs:
        hi = lo
        while hi < n_pairs and root[by_piece[hi]] == root[by_piece[lo]]:
            hi += 1
        if hi - lo == 1:
            q = by_piece[lo]
            col_of_row[e_row[q]] = e_col[q]
            lo = hi
            continue
        # The piece's rows and columns in ascending order, as the one solve has them.
        rows = np.unique(e_row[by_piece[lo:hi]])
        cols = np.unique(e_col[by_piece[lo:hi]])
        for a in range(len(rows)):
            rank[rows[a]] = a
        for b in range(len(cols)):
            rank[n_rows + cols[b]] = b
        sub = np.full((len(rows), len(cols)), not_allowed)
        for i in range(lo, hi):
            q = by_piece[i]
            sub[rank[e_row[q]], rank[n_rows + e_col[q]]] = e_cost[q]
        r, k = assign_min_cost(sub)
        for i in range(len(r)):
            if sub[r[i], k[i]] < not_allowed:
                col_of_row[rows[r[i]]] = cols[k[i]]
        lo = hi
    chosen = np.flatnonzero(col_of_row >= 0)
    return chosen, col_of_row[chosen]
