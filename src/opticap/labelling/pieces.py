"""Pieces of tracks and the names they hold, shared by the naming and the splits.

A :class:`Piece` is a run of a track's measured samples (a track that is not
seen for a while, or that is split, becomes several); :class:`PieceState`
holds the pieces with the positions of every named marker per frame and which
piece holds it; :func:`distance_z` gives the normalised distance errors of a
track's samples against the subject model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from opticap.model.arrays import F8, IP

__all__ = ["Piece", "PieceState", "distance_z"]


@dataclass
class Piece:
    """A track, or part of one after a split: measured rows of one column."""

    track: str
    column: int
    start: int  # row, inclusive
    stop: int  # row, exclusive
    name: int = -1
    how: str = ""
    cost: float = math.nan
    margin: float = math.nan
    reason: str = ""
    refused: set[int] = field(default_factory=set)  # names it broke from its start


@dataclass
class PieceState:
    x: F8  # (F, K, 3) measured positions
    pieces: list[Piece] = field(default_factory=list)
    named: F8 = field(default_factory=lambda: np.zeros((0, 0, 3)))  # (F, M, 3)
    owner: IP = field(default_factory=lambda: np.zeros((0, 0), dtype=np.intp))

    def piece_rows(self, p: Piece) -> IP:
        rows = np.arange(p.start, p.stop)
        return rows[np.isfinite(self.x[rows, p.column, 0])]

    def give(self, idx: int, name: int) -> None:
        p = self.pieces[idx]
        rows = self.piece_rows(p)
        rows = rows[self.owner[rows, name] < 0]
        p.name = name
        self.named[rows, name] = self.x[rows, p.column]
        self.owner[rows, name] = idx

    def take_back(self, idx: int) -> None:
        p = self.pieces[idx]
        rows = self.piece_rows(p)
        mine = self.owner[rows, p.name] == idx
        self.named[rows[mine], p.name] = np.nan
        self.owner[rows[mine], p.name] = -1
        p.name = -1


def distance_z(points: F8, named: F8, mean: F8, std: F8, z_cap: float) -> F8:
    """Normalised distance errors: (n, M candidate names, M neighbours); NaN where no evidence.

    ``points`` (n, 3): one track over n frames; ``named`` (n, M, 3) the named
    markers in those frames; ``mean``/``std`` (M, M) the model.
    """
    d = np.linalg.norm(points[:, None, :] - named, axis=-1)  # (n, M)
    z = np.abs(d[:, None, :] - mean[None]) / std[None]
    return np.minimum(z, z_cap)
