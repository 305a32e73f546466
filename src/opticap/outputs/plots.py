"""PNG figures of a take: marker coordinates over time, residual histograms, coverage.

Every function renders with Matplotlib's Agg canvas on its own ``Figure`` (no
pyplot, no global state, nothing shown), writes the PNG atomically
(:func:`opticap.fileio.write_bytes`) and returns its path. The PNG carries no
date or software version, so the same input gives the same bytes.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from opticap.fileio import write_bytes
from opticap.model.arrays import F8, I8
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs.quality import RESIDUAL_BIN_PX, Quality, Reprojection, ReprojectionSummary

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from opticap.model.rig import Rig

__all__ = ["plot_coverage", "plot_marker_xyz", "plot_residual_histograms"]

_DPI = 100
#: Most markers drawn by :func:`plot_marker_xyz` in one figure.
MAX_MARKERS_PER_FIGURE = 60
#: Most frames drawn by a plot; a longer take is drawn every ``k``-th frame.
MAX_PLOT_FRAMES = 20_000


def _frame_step(n_frames: int) -> int:
    return max(1, math.ceil(n_frames / MAX_PLOT_FRAMES))


def _figure(width_in: float, height_in: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path, *, tight: bool = True) -> Path:
    buf = io.BytesIO()
    # No metadata: no date, no Matplotlib version, so the bytes are reproducible.
    fig.savefig(
        buf,
        format="png",
        dpi=_DPI,
        bbox_inches="tight" if tight else None,
        pad_inches=0.1,
        metadata={"Software": None},
    )
    fig.clear()
    return write_bytes(path, buf.getvalue())


def plot_marker_xyz(
    traj: Trajectories, path: str | Path, markers: Sequence[str] | None = None
) -> Path:
    """x, y, z of each marker over time, one small panel per marker.

    Measured samples are lines (a gap is a break in the line); predicted samples
    are grey dots, filled samples (spline or rigid) orange dots; x, y, z are blue,
    green and red. Metres against seconds. A take of more than
    :data:`MAX_PLOT_FRAMES` frames is drawn every ``k``-th frame.

    Parameters
    ----------
    traj : Trajectories
    path : str or Path
        The PNG to write.
    markers : sequence of str, optional
        Marker ids to draw, in that order; default every marker (at most
        :data:`MAX_MARKERS_PER_FIGURE`, the first ones).

    Returns
    -------
    Path
    """
    ids = list(traj.marker_ids if markers is None else markers)[:MAX_MARKERS_PER_FIGURE]
    cols = [traj.index(i) for i in ids]
    n = max(len(ids), 1)
    ncol = 1 if n <= 4 else (2 if n <= 16 else 3)
    nrow = math.ceil(n / ncol)
    fig = _figure(5.0 * ncol, 1.6 * nrow + 0.8)
    step = _frame_step(traj.n_frames)  # a long take: every step-th frame
    t = traj.times_s[::step]
    colours = ("tab:blue", "tab:green", "tab:red")
    handles: list[Any] = []
    from matplotlib.ticker import FixedLocator, MaxNLocator

    x_ticks = FixedLocator(MaxNLocator(6).tick_values(float(t[0]), float(t[-1])) if len(t) else [])
    for k, (mid, j) in enumerate(zip(ids, cols, strict=True)):
        ax = fig.add_subplot(nrow, ncol, k + 1)
        ax.xaxis.set_major_locator(x_ticks)
        ax.yaxis.set_major_locator(MaxNLocator(3))
        st = traj.status[::step, j]
        pos = traj.positions[::step, j]
        measured = np.where((st == Status.MEASURED)[:, None], pos, np.nan)
        predicted = st == Status.PREDICTED
        filled = (st == Status.FILLED_SPLINE) | (st == Status.FILLED_RIGID)
        for a in range(3):
            (line,) = ax.plot(t, measured[:, a], color=colours[a], lw=0.9)
            if k == 0:
                handles.append(line)
            if predicted.any():
                ax.plot(t[predicted], pos[predicted, a], ".", color="0.5", ms=2.5)
            if filled.any():
                ax.plot(t[filled], pos[filled, a], ".", color="tab:orange", ms=2.5)
        ax.set_title(mid, fontsize=8, loc="left", pad=2)
        ax.tick_params(labelsize=6)
        if len(t) > 1:
            ax.set_xlim(float(t[0]), float(t[-1]))
        if k >= n - ncol:
            ax.set_xlabel("time (s)", fontsize=7)
        else:
            ax.tick_params(labelbottom=False)
        if k % ncol == 0:
            ax.set_ylabel("m", fontsize=7)
    from matplotlib.lines import Line2D

    legend = [
        *handles,
        Line2D([], [], ls="", marker=".", color="0.5"),
        Line2D([], [], ls="", marker=".", color="tab:orange"),
    ]
    if ids:
        fig.legend(
            legend,
            ["x", "y", "z", "predicted", "filled"],
            loc="upper center",
            ncol=5,
            fontsize=7,
            frameon=False,
        )
    fig.subplots_adjust(
        top=1 - 0.5 / fig.get_figheight(),
        bottom=0.5 / fig.get_figheight(),
        left=0.06,
        right=0.98,
        hspace=0.45,
        wspace=0.15,
    )
    return _save(fig, path, tight=False)


def plot_residual_histograms(
    source: Reprojection | ReprojectionSummary | Quality, path: str | Path
) -> Path:
    """Per-camera histograms of the reprojection residuals, px.

    Parameters
    ----------
    source : Reprojection, ReprojectionSummary or Quality
        A :class:`~opticap.outputs.quality.Reprojection` or its summary gives full
        histograms; a :class:`~opticap.outputs.quality.Quality` (figures only) gives a
        bar chart of each camera's median, 95th percentile and RMS.
    path : str or Path

    Returns
    -------
    Path
    """
    if isinstance(source, Quality):
        return _residual_summary(source, path)
    names = list(source.camera_names)
    gate = source.gate_px
    bins = np.linspace(0.0, gate, 31)
    if isinstance(source, Reprojection):
        res = source.residual_px
        values = [res[:, :, c][np.isfinite(res[:, :, c])] for c in range(res.shape[2])]
        counts = [np.histogram(v, bins=bins)[0] for v in values]
        medians = [float(np.median(v)) if len(v) else math.nan for v in values]
    else:
        fine = source.residual_hist
        centres = (np.arange(fine.shape[1]) + 0.5) * RESIDUAL_BIN_PX
        counts = [np.histogram(centres, bins=bins, weights=fine[c])[0] for c in range(len(names))]
        medians = [source.residual_stat(c, "median") for c in range(len(names))]
    n = max(len(names), 1)
    ncol = min(n, 4)
    nrow = math.ceil(n / ncol)
    fig = _figure(3.0 * ncol, 2.2 * nrow + 0.3)
    for k, (name, h, med) in enumerate(zip(names, counts, medians, strict=True)):
        ax = fig.add_subplot(nrow, ncol, k + 1)
        ax.stairs(h, bins, fill=True, color="tab:blue")
        total = int(np.sum(h))
        if total:
            ax.axvline(med, color="tab:red", lw=1)
            ax.set_title(f"{name}: median {med:.2f} px (n={total})", fontsize=8)
        else:
            ax.set_title(f"{name}: no matches", fontsize=8)
        ax.set_xlabel("residual (px)", fontsize=7)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    return _save(fig, path)


def _residual_summary(quality: Quality, path: str | Path) -> Path:
    names = [c.name for c in quality.cameras]
    fig = _figure(max(3.0, 0.9 * len(names) + 1.5), 2.6)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(names))
    for k, (what, colour) in enumerate(
        (("residual_median_px", "tab:blue"), ("residual_p95_px", "tab:orange"))
    ):
        vals = [getattr(c, what) for c in quality.cameras]
        ax.bar(x + (k - 0.5) * 0.35, vals, 0.35, color=colour, label=what[9:-3])
    ax.set_xticks(x, names, fontsize=7)
    ax.set_ylabel("residual (px)", fontsize=7)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    return _save(fig, path)


def _coverage_grid(rig: Rig, height_m: float, half_m: float, n: int) -> tuple[F8, F8, I8]:
    xs = np.linspace(-half_m, half_m, n)
    gx, gy = np.meshgrid(xs, xs)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, height_m)])
    count = np.zeros(gx.size, np.int64)
    for cam in rig.cameras:
        # The lens polynomial folds points far outside the field of view back into
        # the image: require the undistorted projection near the image too.
        ideal = cam.project_ideal(pts)
        count += cam.in_image(cam.project(pts)) & cam.in_image(ideal, margin=0.25 * max(cam.size))
    return gx, gy, count.reshape(gx.shape)


def plot_coverage(rig: Rig, path: str | Path, traj: Trajectories | None = None) -> Path:
    """Top view of the capture volume: how many cameras see each place.

    One heat map per height (0.1 m, 1.0 m and 1.7 m above the floor, or the
    markers' median height and 0.3 m below and above it when ``traj`` is given):
    the number of cameras whose image holds a point there (the world is taken as
    z up). Cameras are drawn as triangles with their viewing direction and name;
    with ``traj``, the markers' footprint (every present sample, x and y) is
    overlaid in white.

    Parameters
    ----------
    rig : Rig
    path : str or Path
    traj : Trajectories, optional

    Returns
    -------
    Path
    """
    from matplotlib.colors import BoundaryNorm

    centres = np.array([cam.center_world for cam in rig.cameras])
    half = float(np.max(np.abs(centres[:, :2]))) * 1.1 if len(centres) else 3.0
    half = max(half, 1.0)
    footprint: F8 | None = None
    if traj is not None:
        step = _frame_step(traj.n_frames)  # a long take: every step-th frame
        footprint = traj.positions[::step][traj.present[::step]]
    if footprint is not None and len(footprint):
        mid = float(np.median(footprint[:, 2]))
        heights = [max(mid - 0.3, 0.0), mid, mid + 0.3]
    else:
        heights = [0.1, 1.0, 1.7]
    n_cam = len(rig)
    fig = _figure(4.0 * len(heights) + 0.8, 4.3)
    cmap_levels = np.arange(-0.5, n_cam + 1.0)
    norm = BoundaryNorm(cmap_levels, 256)
    mesh = None
    for k, h in enumerate(heights):
        ax = fig.add_subplot(1, len(heights), k + 1)
        gx, gy, count = _coverage_grid(rig, h, half, 121)
        mesh = ax.pcolormesh(gx, gy, count, cmap="viridis", norm=norm, shading="auto")
        if footprint is not None:
            ax.plot(footprint[:, 0], footprint[:, 1], ",", color="white", alpha=0.5)
        for cam in rig.cameras:
            c = cam.center_world
            axis = cam.R_cam_from_world[2]  # optical axis in the world
            d = axis[:2] / max(float(np.hypot(*axis[:2])), 1e-9)
            ax.plot(c[0], c[1], marker="^", color="tab:red", ms=6, clip_on=False)
            ax.annotate(
                "",
                xy=(c[0] + 0.4 * d[0], c[1] + 0.4 * d[1]),
                xytext=(c[0], c[1]),
                arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1},
                annotation_clip=False,
            )
            ax.text(c[0], c[1], f" {cam.name}", fontsize=7, color="tab:red", clip_on=False)
        lim = max(half, float(np.max(np.abs(centres[:, :2]))) + 0.3) if len(centres) else half
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_title(f"z = {h:.2f} m", fontsize=8)
        ax.set_xlabel("x (m)", fontsize=7)
        if k == 0:
            ax.set_ylabel("y (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    if mesh is not None:
        bar = fig.colorbar(mesh, ax=fig.axes, ticks=np.arange(n_cam + 1), shrink=0.8)
        bar.set_label("cameras that see it", fontsize=7)
        bar.ax.tick_params(labelsize=6)
    return _save(fig, path)
