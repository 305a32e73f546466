"""The compiled assignment chooses what SciPy's linear_sum_assignment chooses."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from opticap.correspondence._assignment import assign_allowed, assign_min_cost


def test_the_same_pairs_as_scipy_on_random_and_tied_costs() -> None:
    rng = np.random.default_rng(4)
    n_tied = 0
    for trial in range(3000):
        n_rows, n_cols = int(rng.integers(0, 9)), int(rng.integers(0, 9))
        cost = rng.random((n_rows, n_cols)) * 10
        if trial % 3 == 0:  # few distinct values: many tied optima
            cost = np.round(cost / 5)
        if trial % 4 == 1:  # pairs not allowed, as the tracker marks them
            cost[rng.random(cost.shape) < 0.6] = 1e6
        want_r, want_c = linear_sum_assignment(cost)
        got_r, got_c = assign_min_cost(cost)
        assert got_r.tolist() == want_r.tolist() and got_c.tolist() == want_c.tolist()
        n_tied += trial % 3 == 0 and n_rows > 1 and n_cols > 1
    assert n_tied > 500


def test_a_constant_matrix_gives_the_identity() -> None:
    rows, cols = assign_min_cost(np.ones((4, 4)))
    assert rows.tolist() == [0, 1, 2, 3] and cols.tolist() == [0, 1, 2, 3]


def test_pieces_solved_apart_give_the_one_solves_allowed_pairs() -> None:
    """Sparse allowed pairs (a few per row, in clusters and chains): each connected
    piece solved apart gives the pairs SciPy's one solve gives, 1e6 elsewhere."""
    rng = np.random.default_rng(9)
    n_pieces = 0
    for _ in range(1500):
        n_rows, n_cols = int(rng.integers(0, 40)), int(rng.integers(0, 40))
        # Rows and columns on a line; a pair is allowed where they lie close.
        at_r, at_c = rng.uniform(0, 20, n_rows), rng.uniform(0, 20, n_cols)
        allowed = np.abs(at_r[:, None] - at_c[None, :]) < rng.uniform(0.1, 2.0)
        cost = np.where(allowed, rng.random((n_rows, n_cols)) * 10, 1e6)
        e_r, e_c = np.nonzero(allowed)
        got_r, got_c = assign_allowed(n_rows, n_cols, e_r, e_c, cost[e_r, e_c], 1e6)
        keep_r, keep_c = np.flatnonzero(allowed.any(axis=1)), np.flatnonzero(allowed.any(axis=0))
        sub = cost[np.ix_(keep_r, keep_c)]
        r, c = linear_sum_assignment(sub)
        good = sub[r, c] < 1e6
        assert got_r.tolist() == keep_r[r[good]].tolist()
        assert got_c.tolist() == keep_c[c[good]].tolist()
        if len(e_r):
            n_pieces += 1
    assert n_pieces > 1000
