"""The bundle adjustment of the board calibration: every camera pose and board pose.

The problem flattened corner by corner (:class:`BoardProblem`), packing and unpacking
of the parameters, pixel residuals, the sparse Jacobian by central differences, a
robust loss (SciPy's definitions), Levenberg-Marquardt on the normal equations with
a Schur complement of the board-pose blocks, and the driver that drops views out of
step with the fit (:func:`adjust_views`). Intrinsics are held fixed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from opticap.calibrate.board_pnp import project_cam
from opticap.calibrate.bundle import rotations_from_rodrigues
from opticap.calibrate.camera_graph import UsableViews, camera_links, connected_groups
from opticap.calibrate.extrinsics_records import ExtrinsicsSettings, RejectedView, ViewId
from opticap.model.arrays import F8, IP
from opticap.model.camera import Camera, rodrigues

logger = logging.getLogger(__name__)


#: Central-difference step of the Jacobian (radians and metres).
_JAC_STEP = 1e-7


@dataclass(frozen=True, eq=False)
class BoardProblem:
    """Flattened observations of the bundle adjustment (row r: one corner)."""

    cameras: tuple[Camera, ...]
    ref: int
    n_views: int
    cam_idx: IP
    view_idx: IP
    points_board: F8
    xy_px: F8

    @property
    def n_cam_params(self) -> int:
        return 6 * (len(self.cameras) - 1)

    def cam_slot(self, c: int) -> int:
        """Index of camera ``c`` among the free cameras (-1 for the reference)."""
        if c == self.ref:
            return -1
        return c if c < self.ref else c - 1


def pack_poses(
    problem: BoardProblem, cam_poses: Sequence[tuple[F8, F8]], view_poses: Sequence[tuple[F8, F8]]
) -> F8:
    parts: list[F8] = []
    for c, (R, t) in enumerate(cam_poses):
        if c != problem.ref:
            parts += [rodrigues(R), t]
    for R, t in view_poses:
        parts += [rodrigues(R), t]
    return np.concatenate(parts) if parts else np.zeros(0)


def unpack_poses(problem: BoardProblem, x: F8) -> tuple[F8, F8, F8, F8]:
    """Camera rotations (C, 3, 3), translations (C, 3); view rotations (V, 3, 3), translations."""
    n_cam = len(problem.cameras)
    free = x[: problem.n_cam_params].reshape(-1, 6)
    rc = np.zeros((n_cam, 3))
    tc = np.zeros((n_cam, 3))
    mask = np.arange(n_cam) != problem.ref
    rc[mask] = free[:, :3]
    tc[mask] = free[:, 3:]
    views = x[problem.n_cam_params :].reshape(-1, 6)
    return (
        rotations_from_rodrigues(rc),
        tc,
        rotations_from_rodrigues(views[:, :3]),
        views[:, 3:].copy(),
    )


def _residuals(problem: BoardProblem, x: F8) -> F8:
    """(2 N,) pixel residuals, projected minus observed, corner by corner."""
    Rc, tc, Rv, tv = unpack_poses(problem, x)
    v, c = problem.view_idx, problem.cam_idx
    X_ref = np.einsum("nij,nj->ni", Rv[v], problem.points_board) + tv[v]
    X_cam = np.einsum("nij,nj->ni", Rc[c], X_ref) + tc[c]
    projected = np.empty_like(problem.xy_px)
    for k, cam in enumerate(problem.cameras):
        rows = c == k
        if np.any(rows):
            projected[rows] = project_cam(cam, X_cam[rows])
    return np.asarray((projected - problem.xy_px).reshape(-1))


def _jacobian(problem: BoardProblem, x: F8) -> scipy.sparse.csr_matrix:
    """The residual Jacobian by central differences, 24 residual evaluations in all.

    Each residual depends on one camera and one view, so the k-th parameter of
    every camera (of every view) can be perturbed at once.
    """
    n = problem.cam_idx.shape[0]
    rows_obs = np.repeat(np.arange(n), 2)
    rows = np.arange(2 * n)
    slots = np.array([problem.cam_slot(int(c)) for c in range(len(problem.cameras))])
    slot = slots[problem.cam_idx][rows_obs]
    free = slot >= 0
    view = problem.view_idx[rows_obs]
    r_list, c_list, d_list = [], [], []
    n_free = len(problem.cameras) - 1
    for k in range(6):
        for is_cam in (True, False):
            if is_cam:
                if n_free == 0:
                    continue
                cols = 6 * np.arange(n_free) + k
            else:
                cols = problem.n_cam_params + 6 * np.arange(problem.n_views) + k
            step = np.zeros_like(x)
            step[cols] = _JAC_STEP
            diff = (_residuals(problem, x + step) - _residuals(problem, x - step)) / (2 * _JAC_STEP)
            if is_cam:
                r_list.append(rows[free])
                c_list.append(6 * slot[free] + k)
                d_list.append(diff[free])
            else:
                r_list.append(rows)
                c_list.append(problem.n_cam_params + 6 * view + k)
                d_list.append(diff)
    n_params = problem.n_cam_params + 6 * problem.n_views
    return scipy.sparse.csr_matrix(
        (np.concatenate(d_list), (np.concatenate(r_list), np.concatenate(c_list))),
        shape=(2 * n, n_params),
    )


def _robust_weights(squared: F8, loss: str) -> F8:
    """``rho'(s)`` of a robust loss at ``s = |r|^2 / f^2`` (SciPy's definitions)."""
    if loss == "linear":
        return np.ones_like(squared)
    if loss == "soft_l1":
        return np.asarray(1.0 / np.sqrt(1.0 + squared))
    if loss == "huber":
        return np.asarray(np.where(squared <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(squared, 1.0))))
    return np.asarray(1.0 / (1.0 + squared))  # cauchy


def _robust_cost(residuals: F8, settings: ExtrinsicsSettings) -> float:
    """``0.5 f^2 sum rho(|r_i|^2 / f^2)`` over corners ``i`` (both pixel axes together)."""
    f2 = settings.f_scale_px**2
    s = np.sum(residuals.reshape(-1, 2) ** 2, axis=1) / f2
    if settings.loss == "linear":
        rho = s
    elif settings.loss == "soft_l1":
        rho = 2.0 * (np.sqrt(1.0 + s) - 1.0)
    elif settings.loss == "huber":
        rho = np.where(s <= 1.0, s, 2.0 * np.sqrt(s) - 1.0)
    else:
        rho = np.log1p(s)
    return float(0.5 * f2 * np.sum(rho))


def _solve_schur(M: F8, g: F8, n_cam: int, n_views: int) -> F8:
    """Solve ``M x = g`` through the Schur complement of the block-diagonal view part.

    ``M`` is ``[[A_cc, A_cv], [A_vc, A_vv]]`` with ``A_vv`` made of ``n_views``
    independent 6 x 6 blocks (a board pose touches no other board pose), so
    only the small camera system ``6 (C - 1)`` is solved densely.
    """
    blocks = M[n_cam:, n_cam:].reshape(n_views, 6, n_views, 6)
    A_vv = blocks[np.arange(n_views), :, np.arange(n_views), :]
    inv_vv = np.linalg.inv(A_vv)
    g_v = g[n_cam:].reshape(n_views, 6)
    if n_cam == 0:
        return np.asarray(np.einsum("kij,kj->ki", inv_vv, g_v).reshape(-1))
    A_cv = M[:n_cam, n_cam:].reshape(n_cam, n_views, 6)
    W = np.einsum("ckj,kji->cki", A_cv, inv_vv)  # A_cv A_vv^-1, per view
    S = M[:n_cam, :n_cam] - np.einsum("cki,dki->cd", W, A_cv)
    rhs = g[:n_cam] - np.einsum("cki,ki->c", W, g_v)
    x_c = np.linalg.solve(S, rhs)
    x_v = np.einsum("kij,kj->ki", inv_vv, g_v - np.einsum("cki,c->ki", A_cv, x_c))
    return np.concatenate([x_c, x_v.reshape(-1)])


def _levenberg_marquardt(
    problem: BoardProblem, x0: F8, settings: ExtrinsicsSettings
) -> tuple[F8, str]:
    """Minimise the robust reprojection cost: Levenberg-Marquardt on the normal equations.

    Each corner's two residuals are weighted by ``rho'`` of the robust loss
    (iteratively reweighted least squares); the damped normal equations
    ``(J^T W J + lambda diag) dx = -J^T W r`` are small (6 parameters per
    camera and per view) and solved directly. (SciPy's ``least_squares`` with
    a dense trust-region step does an SVD of the whole Jacobian every
    iteration, slow on a busy machine; its LSMR step needs 5-10 times the
    evaluations here.)
    """
    x = x0.copy()
    r = _residuals(problem, x)
    cost = _robust_cost(r, settings)
    lam = 1e-3
    f2 = settings.f_scale_px**2
    evaluations = 1
    for iteration in range(settings.max_iterations):
        J = _jacobian(problem, x)
        evaluations += 24
        w = _robust_weights(np.sum(r.reshape(-1, 2) ** 2, axis=1) / f2, settings.loss)
        W = scipy.sparse.diags(np.repeat(w, 2))
        JW = (W @ J).tocsr()
        A = np.asarray((J.T @ JW).toarray())
        g = np.asarray(JW.T @ r).reshape(-1)
        diag = np.diag(A).copy()
        floor = 1e-12 * max(float(diag.max()) if diag.size else 1.0, 1e-300)
        improved = False
        while lam < 1e12:
            M = A + np.diag(lam * np.maximum(diag, floor) + floor)
            try:
                step = -_solve_schur(M, g, problem.n_cam_params, problem.n_views)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            x_new = x + step
            r_new = _residuals(problem, x_new)
            evaluations += 1
            cost_new = _robust_cost(r_new, settings)
            if cost_new < cost:
                small_step = np.linalg.norm(step) <= 1e-12 * (np.linalg.norm(x) + 1e-12)
                converged = cost - cost_new <= 1e-12 * cost or small_step
                x, r, cost = x_new, r_new, cost_new
                lam = max(lam / 3.0, 1e-12)
                improved = True
                if converged:
                    return x, (
                        f"converged after {iteration + 1} iterations "
                        f"({evaluations} evaluations), cost {cost:.6g}"
                    )
                break
            lam *= 4.0
        if not improved:
            return x, (
                f"converged after {iteration + 1} iterations ({evaluations} evaluations): "
                f"no step lowers the cost {cost:.6g}"
            )
    return x, f"stopped after {settings.max_iterations} iterations, cost {cost:.6g}"


def _per_observation_rms(problem: BoardProblem, residuals: F8) -> dict[tuple[int, int], float]:
    sq = np.sum(residuals.reshape(-1, 2) ** 2, axis=1)
    out: dict[tuple[int, int], float] = {}
    keys = problem.cam_idx * max(problem.n_views, 1) + problem.view_idx
    for key in np.unique(keys):
        rows = keys == key
        c, v = divmod(int(key), max(problem.n_views, 1))
        out[(c, v)] = float(np.sqrt(np.mean(sq[rows])))
    return out


def _per_camera_rms(problem: BoardProblem, residuals: F8) -> list[float]:
    sq = np.sum(residuals.reshape(-1, 2) ** 2, axis=1)
    out = []
    for k in range(len(problem.cameras)):
        rows = problem.cam_idx == k
        out.append(float(np.sqrt(np.mean(sq[rows]))) if np.any(rows) else math.nan)
    return out


def board_problem(
    cams: Mapping[str, Camera], names: Sequence[str], reference: str, views: UsableViews,
    keys: set[tuple[str, ViewId]],
) -> BoardProblem:  # fmt: skip
    """The bundle adjustment's corners of the views ``keys``, camera by camera."""
    cam_rows, view_rows, pts_rows, xy_rows = [], [], [], []
    v_index = {v: k for k, v in enumerate(views.order)}
    for c, n in enumerate(names):
        for v in views.order:
            if (n, v) in keys:
                o = views.by_key[(n, v)]
                cam_rows.append(np.full(o.n_corners, c, dtype=np.intp))
                view_rows.append(np.full(o.n_corners, v_index[v], dtype=np.intp))
                pts_rows.append(o.points_board)
                xy_rows.append(o.xy_px)
    return BoardProblem(
        tuple(cams[n] for n in names),
        list(names).index(reference),
        len(views.order),
        np.concatenate(cam_rows),
        np.concatenate(view_rows),
        np.concatenate(pts_rows),
        np.concatenate(xy_rows),
    )


@dataclass(frozen=True, eq=False)
class AdjustedViews:
    """What the bundle adjustment stage leaves (:func:`adjust_views`)."""

    problem: BoardProblem
    x: F8
    kept: set[tuple[str, ViewId]]
    message: str
    rms_initial: list[float]
    rms_final: list[float]


def adjust_views(
    cams: Mapping[str, Camera], names: Sequence[str], reference: str, views: UsableViews,
    start: F8, world_view: ViewId, settings: ExtrinsicsSettings,
    report: Callable[[str, int], None],
) -> AdjustedViews:  # fmt: skip
    """Stage 3: the bundle adjustment from ``start``; views far out of step with the fit
    (``outlier_factor`` times the median, at least ``outlier_min_px``) are dropped and
    the fit run once more, unless dropping them would disconnect the cameras or lose
    the world view or the reference. Dropped views join ``views.rejected``."""
    kept = set(views.poses)
    problem = board_problem(cams, names, reference, views, kept)
    rms_initial = _per_camera_rms(problem, _residuals(problem, start))
    x = start
    message = ""
    if settings.bundle:
        for attempt in range(2):
            report("bundle adjustment", 2 + attempt)  # steps 2, 3 of five
            x, message = _levenberg_marquardt(problem, x, settings)
            logger.info("bundle adjustment of %d corners: %s", problem.cam_idx.shape[0], message)
            per_obs = _per_observation_rms(problem, _residuals(problem, x))
            median = float(np.median(list(per_obs.values())))
            limit = max(settings.outlier_factor * median, settings.outlier_min_px)
            outliers = {(names[c], views.order[v]): r for (c, v), r in per_obs.items() if r > limit}
            if attempt == 1 or not outliers:
                break
            candidate = kept - set(outliers)
            if (
                len(connected_groups(names, camera_links(names, views.corners(names, candidate))))
                > 1
                or not any((n, world_view) in candidate for n in names)
                or reference not in {n for n, _ in candidate}
            ):
                logger.warning(
                    "%d outlier views kept: dropping them would disconnect the cameras",
                    len(outliers),
                )
                break
            for (n, v), view_rms in sorted(outliers.items(), key=lambda kv: names.index(kv[0][0])):
                views.rejected.append(
                    RejectedView(
                        n,
                        v,
                        f"{view_rms:.2f} px RMS after the bundle adjustment (limit {limit:.2f} px)",
                    )
                )
                logger.warning(
                    "camera %r view %r dropped: %.2f px RMS after the fit", n, v, view_rms
                )
            kept = candidate
            # Keep the current estimate of the parameters as the new start.
            problem = board_problem(cams, names, reference, views, kept)
    rms_final = _per_camera_rms(problem, _residuals(problem, x))
    return AdjustedViews(problem, x, kept, message, rms_initial, rms_final)
