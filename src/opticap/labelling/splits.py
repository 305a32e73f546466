"""Splits: labelled pieces cut where their distances break the subject model.

:func:`split_breaks` finds, in every named piece, the first run of samples
whose distances to the named neighbours break the model; a piece broken from
its start loses its name, any other is cut there (the tail unnamed), and the
track it swapped with, if any, is cut at the same frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from opticap.labelling.pieces import Piece, PieceState, distance_z
from opticap.labelling.settings import LabelSettings, quiet
from opticap.model.arrays import F8, IP

__all__ = ["split_breaks"]


def split_breaks(
    state: PieceState, mean: F8, std: F8, settings: LabelSettings, first_frame: int
) -> list[dict[str, Any]]:
    """Split labelled pieces where their distances break the model; returns the splits."""
    splits = []
    for idx in range(len(state.pieces)):
        p = state.pieces[idx]
        if p.name < 0:
            continue
        rows = state.piece_rows(p)
        if rows.size < settings.split_frames:
            continue
        points = state.x[rows, p.column]
        named = state.named[rows].copy()
        named[:, p.name] = np.nan
        d = np.linalg.norm(points[:, None, :] - named, axis=-1)  # (n, M)
        z = np.abs(d - mean[p.name][None]) / std[p.name][None]
        ok = np.isfinite(z)
        enough = ok.sum(axis=1) >= 2
        with quiet():
            med = np.nanmedian(np.where(ok, z, np.nan), axis=1)
        bad = enough & (med > settings.split_z)
        # First run of split_frames inconsistent samples in a row (among judged samples).
        judged = np.flatnonzero(enough)
        if judged.size < settings.split_frames:
            continue
        b = bad[judged].astype(np.int64)
        run = np.convolve(b, np.ones(settings.split_frames, dtype=np.int64), mode="valid")
        hits = np.flatnonzero(run == settings.split_frames)
        if not hits.size:
            continue
        # The break began where the error last rose above what the model accepts.
        k = int(hits[0])
        while k > 0 and med[judged[k - 1]] > settings.accept_z:
            k -= 1
        at = int(rows[judged[k]])
        if at <= p.start:
            # Broken from its first sample: the name itself is wrong.
            name = p.name
            state.take_back(idx)
            p.refused.add(name)
            p.how = ""
            p.reason = "broke the model from its start"
            splits.append(
                {"track": p.track, "frame": first_frame + at, "name": name, "whole": True}
            )
            continue
        name = p.name
        _cut(state, idx, at)
        splits.append({"track": p.track, "frame": first_frame + at, "name": name, "whole": False})
        # The track it swapped with, if any, is cut at the same frame: the one
        # whose samples fit this name from there on, and whose name fits this
        # track's samples, far better than as they were.
        window = np.arange(at, min(at + settings.relabel_frames, state.x.shape[0]))
        mine = state.x[window, p.column]
        for other in range(len(state.pieces)):
            q = state.pieces[other]
            if other == idx or q.name < 0 or not (q.start < at < q.stop):
                continue
            theirs = state.x[window, q.column]
            as_was = _fit_error(mine, name, window, state, mean, std, q.name, settings)
            as_was += _fit_error(theirs, q.name, window, state, mean, std, name, settings)
            swapped = _fit_error(mine, q.name, window, state, mean, std, q.name, settings)
            swapped += _fit_error(theirs, name, window, state, mean, std, name, settings)
            if swapped < 0.25 * as_was:
                splits.append(
                    {"track": q.track, "frame": first_frame + at, "name": q.name, "whole": False}
                )
                _cut(state, other, at)
    return splits


def _cut(state: PieceState, idx: int, at: int) -> None:
    """Split piece ``idx`` at row ``at``: the head keeps its name, the tail is unnamed."""
    p = state.pieces[idx]
    name = p.name
    state.take_back(idx)
    tail = Piece(p.track, p.column, at, p.stop)
    p.stop = at
    state.give(idx, name)
    state.pieces.append(tail)


def _fit_error(
    points: F8,
    name: int,
    rows: IP,
    state: PieceState,
    mean: F8,
    std: F8,
    skip: int,
    settings: LabelSettings,
) -> float:
    """Mean squared normalised distance error of ``points`` (over ``rows``) as ``name``,
    against the named markers but ``name`` and ``skip``; 0 without evidence."""
    named = state.named[rows].copy()
    named[:, [name, skip]] = np.nan
    z = distance_z(points, named, mean, std, settings.z_cap)[:, name, :]
    ok = np.isfinite(z)
    return float((z[ok] ** 2).mean()) if ok.any() else 0.0
