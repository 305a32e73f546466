"""Labelling: names for tracked markers, from a marker set and a learned subject model.

The tracker (:mod:`opticap.tracking.track`) gives anonymous tracks that break at long
occlusions; this module names them. Three steps, all on MEASURED samples only
(never on the tracker's coasted predictions):

1. **Initialisation** (:func:`initialise`), without any labelled data. In a
   few frames of the first stretch of the take where most markers are seen,
   the marker set's reference pose is fitted to the tracked points: every up
   axis (or the one given) and 24 headings are tried, each refined by
   alternating an optimal assignment (``linear_sum_assignment``, with a
   distance cap so that extra points and hidden markers cost a constant) and
   a similarity fit (Umeyama: rotation, translation, one scale; proper
   rotations only, so a mirrored body does not fit its labels), then the fit
   is made articulated: every segment of three or more assigned markers is
   posed on its own and the assignment redone. A segment whose reference
   markers lie near a line (a shank's knee, wand and ankle) is posed with
   points along the body's left-right axis added, so that its flexion is free
   but its twist stays near the body's (its markers alone fit a medial ankle
   marker as well as the lateral one), and each of its markers may move to a
   nearby free point that fits the segment clearly better; a two-marker
   segment (a foot's ankle and toe) follows the body's orientation from the
   marker it shares. The distances from each track
   to each posed reference marker, averaged over the fitted frames, are
   assigned once more, globally, with the option of leaving a track
   unlabelled. Finally the labels are polished by exchanging pairs of names
   whenever that makes the intra-segment distances more constant over the
   window (against measurement noise for a rigid segment, a looser floor for
   a near-rigid one).

2. A **subject model** (:class:`SubjectModel`, :func:`learn_model`): the mean
   and spread of the distance between every two markers of a segment, and of
   any other two markers whose distance barely changes, learned from the
   initialised tracks over the first seconds (or from a static trial), as
   Qualisys AIM learns its model. Saved beside the take as TOML.

3. **Labelling through the take** (:func:`label`): names follow tracks. A
   labelled track whose distances to its labelled neighbours break the model
   for a while is split there (so a swap the tracker made is cut out instead
   of carried), and every unlabelled track or piece, in turn, is named from its
   distances to the labelled neighbours that are seen with it, among the names
   that are free while it is seen. A name is given only when it fits the model
   and clearly better than any other free name, and never to a piece that
   sits on a marker another piece already holds (the tracker's second track on
   one marker); otherwise the track stays unlabelled and is reported with the
   reason. Never forced.

The result is a :class:`~opticap.model.trajectories.Trajectories` with one column per
marker of the set (in the set's order, ``labelled`` True) followed by the
tracks that stayed unlabelled (their track ids, ``labelled`` False), and
``metadata["labelling"]``: the marker set, the initial fit, every named piece
(track, frames, how it was named, its cost and margin), every split, every
unlabelled track and why, and per marker the share of its measured samples
that agree with the model (``confidence``).

The steps live in modules of their own: :mod:`~opticap.labelling.settings`
(the settings and the error), :mod:`~opticap.labelling.pose` (the reference-pose
fit of one frame), :mod:`~opticap.labelling.initial` (step 1),
:mod:`~opticap.labelling.subject` (step 2 and its file),
:mod:`~opticap.labelling.pieces`, :mod:`~opticap.labelling.shapes`,
:mod:`~opticap.labelling.naming` and :mod:`~opticap.labelling.splits` (step 3);
this module runs them and assembles the result, and what users import from it
(:func:`label`, :class:`LabelSettings`, :class:`SubjectModel`, :func:`initialise`,
:func:`learn_model`, ...) is importable from here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from opticap.labelling.initial import InitialFit, initialise
from opticap.labelling.naming import name_pieces
from opticap.labelling.pieces import Piece, PieceState
from opticap.labelling.settings import LabellingError, LabelSettings, measured, quiet
from opticap.labelling.shapes import learn_shapes
from opticap.labelling.splits import split_breaks
from opticap.labelling.subject import (
    SUBJECT_MODEL_VERSION,
    SubjectModel,
    adjacent,
    learn_model,
    model_matrices,
)
from opticap.model.arrays import F8, IP
from opticap.model.markerset import MarkerSet
from opticap.model.trajectories import Status, Trajectories

__all__ = [
    "SUBJECT_MODEL_VERSION",
    "InitialFit",
    "LabelSettings",
    "LabellingError",
    "SubjectModel",
    "initialise",
    "label",
    "learn_model",
]


def label(
    traj: Trajectories,
    markerset: MarkerSet,
    settings: LabelSettings | None = None,
    *,
    model: SubjectModel | None = None,
    initial: InitialFit | None = None,
) -> tuple[Trajectories, SubjectModel]:
    """Name the tracks of a take.

    Parameters
    ----------
    traj : Trajectories
        Unlabelled tracks (track ids), as :func:`opticap.tracking.track.track_take` gives.
    markerset : MarkerSet
    settings : LabelSettings, optional
    model : SubjectModel, optional
        A model learned before (a static trial, an earlier take of the same
        subject); by default it is learned from the initialised tracks.
    initial : InitialFit, optional
        By default :func:`initialise` runs.

    Returns
    -------
    trajectories : Trajectories
        One column per marker of the set, then the unlabelled tracks; see the
        module documentation for ``metadata["labelling"]``.
    model : SubjectModel
        The model used (learned here unless given).
    """
    settings = settings or LabelSettings()
    if initial is None:
        initial = initialise(traj, markerset, settings)
    x = measured(traj)
    n_frames, k_count = x.shape[:2]
    n_markers = len(markerset.markers)
    name_index = {m: j for j, m in enumerate(markerset.markers)}

    state = PieceState(
        x=x,
        named=np.full((n_frames, n_markers, 3), np.nan),
        owner=np.full((n_frames, n_markers), -1, dtype=np.intp),
    )
    seen = np.isfinite(x[..., 0])
    # Pieces: runs of measured samples. A track that reappears after a gap of
    # split_gap_frames or more is a new piece, named again from its neighbours
    # (the tracker's re-identification is not trusted blindly).
    fitted = np.asarray(initial.frames, dtype=np.intp) - traj.first_frame
    for k in range(k_count):
        rows = np.flatnonzero(seen[:, k])
        if not rows.size:
            continue
        breaks = np.flatnonzero(np.diff(rows) > settings.split_gap_frames) + 1
        for run in np.split(rows, breaks):
            state.pieces.append(Piece(traj.marker_ids[k], k, int(run[0]), int(run[-1]) + 1))
    for idx, p in enumerate(state.pieces):
        track = traj.marker_ids[p.column]
        name = initial.names.get(track)
        # The initial fit names the pieces it saw.
        if name is None or not ((fitted >= p.start) & (fitted < p.stop)).any():
            continue
        state.give(idx, name_index[name])
        p.how = "initial fit"
        p.cost = initial.cost_m.get(track, math.nan)

    reference = markerset.reference_distances_m() * initial.scale
    same_segment = adjacent(markerset, joints=False)
    first = min((p.start for p in state.pieces), default=0)
    learn_rows = slice(
        first, min(first + max(1, round(settings.model_s * traj.frame_rate)), n_frames)
    )
    source = (
        f"take frames {traj.first_frame + learn_rows.start}-"
        f"{traj.first_frame + learn_rows.stop - 1}"
    )
    given = model is not None
    if model is None:
        # A first model from the initial names alone, to name the rest of the window.
        model = learn_model(state.named[learn_rows], markerset, settings, source=source)
    mean, std = model_matrices(model, reference, settings, same_segment)
    name_pieces(state, mean, std, (), settings, markerset.markers, before_row=learn_rows.stop)
    if not given:
        model = learn_model(state.named[learn_rows], markerset, settings, source=source)
        mean, std = model_matrices(model, reference, settings, same_segment)

    shapes = learn_shapes(
        state.named[learn_rows], markerset, np.asarray(markerset.reference_m) * initial.scale
    )
    splits: list[dict[str, Any]] = []
    for _ in range(4):
        name_pieces(state, mean, std, shapes, settings, markerset.markers)
        new_splits = split_breaks(state, mean, std, settings, traj.first_frame)
        splits += new_splits
        if not new_splits:
            break
    name_pieces(state, mean, std, shapes, settings, markerset.markers)
    out = _assemble(traj, state, markerset, mean, std, settings, initial, model, splits)
    return out, model


def _assemble(
    traj: Trajectories,
    state: PieceState,
    markerset: MarkerSet,
    mean: F8,
    std: F8,
    settings: LabelSettings,
    initial: InitialFit,
    model: SubjectModel,
    splits: list[dict[str, Any]],
) -> Trajectories:
    n_frames = traj.n_frames
    n_markers = len(markerset.markers)
    names = markerset.markers
    # Unlabelled pieces, grouped back by track: a column each.
    loose: dict[str, list[Piece]] = {}
    for p in state.pieces:
        if p.name < 0:
            loose.setdefault(p.track, []).append(p)
    loose_ids = sorted(loose)
    width = n_markers + len(loose_ids)
    pos = np.full((n_frames, width, 3), np.nan)
    status = np.zeros((n_frames, width), dtype=np.uint8)
    residual = np.full((n_frames, width), np.nan)
    residual_mm = np.full((n_frames, width), np.nan)
    cams = np.zeros((n_frames, width), dtype=np.int16)

    def put(rows: IP, dst: int, src: int, only_missing: bool) -> None:
        if only_missing:
            rows = rows[status[rows, dst] == Status.MISSING]
        pos[rows, dst] = traj.positions[rows, src]
        status[rows, dst] = traj.status[rows, src]
        residual[rows, dst] = traj.residual_px[rows, src]
        residual_mm[rows, dst] = traj.residual_mm[rows, src]
        cams[rows, dst] = traj.n_cameras[rows, src]

    # Measured samples first, then the tracker's coasted predictions where nothing measured.
    for i, p in enumerate(state.pieces):
        if p.name >= 0:
            rows = state.piece_rows(p)
            put(rows[state.owner[rows, p.name] == i], p.name, p.column, only_missing=False)
    for p in state.pieces:
        if p.name >= 0:
            rows = np.arange(p.start, p.stop)
            predicted = rows[traj.status[rows, p.column] == Status.PREDICTED]
            put(predicted, p.name, p.column, only_missing=True)
    for c, track in enumerate(loose_ids, start=n_markers):
        for p in loose[track]:
            put(np.arange(p.start, p.stop), c, p.column, only_missing=True)
    # Per marker: share of its measured samples consistent with the model.
    confidence: dict[str, float | None] = {}
    named = np.where(
        (status[:, :n_markers] == Status.MEASURED)[..., None], pos[:, :n_markers], np.nan
    )
    for j, name in enumerate(names):
        rows = np.flatnonzero(np.isfinite(named[:, j, 0]))
        if not rows.size:
            confidence[name] = None
            continue
        others = named[rows].copy()
        others[:, j] = np.nan
        d = np.linalg.norm(named[rows, j][:, None, :] - others, axis=-1)
        z = np.abs(d - mean[j][None]) / std[j][None]
        ok = np.isfinite(z)
        judged = ok.sum(axis=1) >= 1
        if not judged.any():
            confidence[name] = None
            continue
        with quiet():
            med = np.nanmedian(np.where(ok, z, np.nan), axis=1)
        confidence[name] = float(np.mean(med[judged] <= settings.accept_z))
    f0 = traj.first_frame
    record = {
        "markerset": markerset.name,
        "markerset_source": markerset.source,
        "initial_fit": {
            "frames": list(initial.frames),
            "named": len(initial.names),
            "rms_mm": None if math.isnan(initial.fit_rms_m) else 1000 * initial.fit_rms_m,
        },
        "model": {"source": model.source, "pairs": len(model.pairs)},
        "pieces": [
            {
                "track": p.track,
                "first_frame": f0 + p.start,
                "last_frame": f0 + p.stop - 1,
                "name": names[p.name] if p.name >= 0 else None,
                "how": p.how or None,
                "cost": None if math.isnan(p.cost) else p.cost,
                "margin": None if math.isnan(p.margin) or math.isinf(p.margin) else p.margin,
                "reason": p.reason or None,
            }
            for p in state.pieces
        ],
        "splits": [{**s, "name": names[s["name"]]} for s in splits],
        "unlabelled": [
            {
                "track": t,
                "samples": int(sum(len(state.piece_rows(p)) for p in loose[t])),
                "reason": "; ".join(sorted({p.reason or "no name" for p in loose[t]})),
            }
            for t in loose_ids
        ],
        "confidence": confidence,
    }
    return Trajectories(
        positions=pos,
        marker_ids=list(names) + loose_ids,
        status=status,
        frame_rate=traj.frame_rate,
        first_frame=traj.first_frame,
        residual_px=residual,
        residual_mm=residual_mm,
        n_cameras=cams,
        labelled=np.arange(width) < n_markers,
        metadata={**traj.metadata, "labelling": record},
    )
