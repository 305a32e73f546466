"""The subject model and its file: distances between a subject's markers, learned.

:class:`SubjectModel` holds the mean and spread of the distance between every
two markers of a segment (and of steady pairs across a joint), saved as TOML
(:meth:`SubjectModel.save`, :meth:`SubjectModel.load`, layout version
:data:`SUBJECT_MODEL_VERSION`); :func:`learn_model` learns one from labelled
positions; :func:`model_matrices` gives the (M, M) matrices the naming judges
by, with near pairs of one segment the model lacks taken from the reference
pose; :func:`adjacent` says which markers share a segment or a joint.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opticap.fileio import write_text
from opticap.labelling.settings import LabellingError, LabelSettings, quiet
from opticap.model.arrays import B1, F8, I8, IP
from opticap.model.markerset import MarkerSet

__all__ = ["SUBJECT_MODEL_VERSION", "SubjectModel", "adjacent", "learn_model", "model_matrices"]


#: Version of the subject-model TOML layout.
SUBJECT_MODEL_VERSION = 1


@dataclass(frozen=True, eq=False)
class SubjectModel:
    """Distances between markers of one subject: mean and spread, learned.

    Attributes
    ----------
    markerset : str
        Name of the marker set.
    markers : tuple of str, length M
    pairs : (P, 2) int
        Marker-index pairs of the model (i < j).
    mean_m, std_m : (P,) float
        Mean and standard deviation of each pair's distance, metres.
    n_samples : (P,) int
        Frames each pair was learned from.
    source : str
        Where it was learned ("take frames a-b", "static trial ...").
    """

    markerset: str
    markers: tuple[str, ...]
    pairs: IP
    mean_m: F8
    std_m: F8
    n_samples: I8
    source: str = ""

    def matrices(self, settings: LabelSettings) -> tuple[F8, F8]:
        """(M, M) mean and effective spread (NaN off the model), symmetric."""
        m = len(self.markers)
        mean = np.full((m, m), np.nan)
        std = np.full((m, m), np.nan)
        eff = np.maximum(self.std_m, settings.std_floor_m) * settings.std_scale
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        mean[i, j] = mean[j, i] = self.mean_m
        std[i, j] = std[j, i] = eff
        return mean, std

    def save(self, path: str | Path) -> Path:
        """Write the model as TOML (atomically)."""
        lines = [
            f"version = {SUBJECT_MODEL_VERSION}",
            f"markerset = {_toml_str(self.markerset)}",
            f"source = {_toml_str(self.source)}",
            "",
        ]
        for (i, j), mu, sd, n in zip(
            self.pairs.tolist(), self.mean_m, self.std_m, self.n_samples, strict=True
        ):
            lines += [
                "[[pair]]",
                f"a = {_toml_str(self.markers[i])}",
                f"b = {_toml_str(self.markers[j])}",
                f"mean_mm = {1000 * mu:.3f}",
                f"std_mm = {1000 * sd:.3f}",
                f"n = {int(n)}",
                "",
            ]
        return write_text(path, "\n".join(lines))

    @classmethod
    def load(cls, path: str | Path, markerset: MarkerSet) -> SubjectModel:
        """Read a model saved by :meth:`save` for ``markerset``."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise LabellingError(f"cannot read the subject model: {exc}", path) from None
        except tomllib.TOMLDecodeError as exc:
            raise LabellingError(f"not TOML: {exc}", path) from None
        if data.get("version") != SUBJECT_MODEL_VERSION:
            raise LabellingError(f"expected version = {SUBJECT_MODEL_VERSION}", path)
        if data.get("markerset") != markerset.name:
            raise LabellingError(
                f"model is for marker set {data.get('markerset')!r}, not {markerset.name!r}", path
            )
        index = {m: k for k, m in enumerate(markerset.markers)}
        pairs, mean, std, count = [], [], [], []
        for k, p in enumerate(data.get("pair", [])):
            try:
                a, b = index[p["a"]], index[p["b"]]
                mu, sd, n = float(p["mean_mm"]), float(p["std_mm"]), int(p["n"])
            except KeyError as exc:
                raise LabellingError(f"pair {k + 1}: unknown or missing {exc}", path) from None
            except (TypeError, ValueError):
                raise LabellingError(
                    f"pair {k + 1}: mean_mm, std_mm, n must be numbers", path
                ) from None
            if not (math.isfinite(mu) and mu > 0 and math.isfinite(sd) and sd >= 0):
                raise LabellingError(f"pair {k + 1}: needs mean_mm > 0 and std_mm >= 0", path)
            pairs.append(sorted((a, b)))
            mean.append(mu / 1000)
            std.append(sd / 1000)
            count.append(n)
        return cls(
            markerset=markerset.name,
            markers=markerset.markers,
            pairs=np.asarray(pairs, dtype=np.intp).reshape(-1, 2),
            mean_m=np.asarray(mean),
            std_m=np.asarray(std),
            n_samples=np.asarray(count, dtype=np.int64),
            source=str(data.get("source", "")),
        )


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def adjacent(markerset: MarkerSet, *, joints: bool = True) -> B1:
    """(M, M): markers in one segment or (``joints``) in two segments joined by a joint.

    A hand that rests by the thigh keeps its distance to it for a while; such
    a pair is no part of a subject model.
    """
    m = len(markerset.markers)
    members = {s.name: [markerset.index(x) for x in s.markers] for s in markerset.segments}
    out = np.zeros((m, m), dtype=bool)
    groups = list(members.values())
    if joints:
        groups += [members[j.parent] + members[j.child] for j in markerset.joints]
    for group in groups:
        idx = np.asarray(group, dtype=np.intp)
        out[np.ix_(idx, idx)] = True
    return out


def learn_model(
    positions: F8, markerset: MarkerSet, settings: LabelSettings | None = None, source: str = ""
) -> SubjectModel:
    """Learn a subject model from labelled positions ``(F, M, 3)`` in the set's order.

    Every pair of markers in a common segment enters the model (at least 5
    frames with both seen); so does a pair across a joint (markers of two
    joined segments) whose distance varies less than
    ``settings.model_max_std_m`` and is shorter than
    ``settings.model_max_distance_m``.
    """
    settings = settings or LabelSettings()
    x = np.asarray(positions, dtype=np.float64)
    m = len(markerset.markers)
    if x.ndim != 3 or x.shape[1:] != (m, 3):
        raise ValueError(f"positions: expected shape (F, {m}, 3), got {x.shape}")
    d = np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=-1)
    n = np.isfinite(d).sum(axis=0)
    with np.errstate(invalid="ignore"), quiet():
        mean = np.nanmean(np.where(n >= 5, d, np.nan), axis=0)
        std = np.nanstd(np.where(n >= 5, d, np.nan), axis=0)
    steady = (std < settings.model_max_std_m) & (mean < settings.model_max_distance_m)
    in_segment = adjacent(markerset, joints=False)
    use = (in_segment | (steady & adjacent(markerset))) & (n >= 5)
    use &= np.isfinite(mean)
    i, j = np.nonzero(np.triu(use, 1))
    return SubjectModel(
        markerset=markerset.name,
        markers=markerset.markers,
        pairs=np.stack([i, j], axis=1).astype(np.intp),
        mean_m=mean[i, j],
        std_m=std[i, j],
        n_samples=n[i, j].astype(np.int64),
        source=source,
    )


def model_matrices(
    model: SubjectModel, reference: F8, settings: LabelSettings, same_segment: B1
) -> tuple[F8, F8]:
    """The model's (M, M) mean and spread, with near pairs of one segment that it
    lacks taken from the reference pose."""
    mean, std = model.matrices(settings)
    near = (reference < settings.reference_pairs_m) & np.isnan(mean) & same_segment
    np.fill_diagonal(near, False)
    mean = np.where(near, reference, mean)
    std = np.where(near, settings.reference_std * reference + 0.015, std)
    return mean, std
