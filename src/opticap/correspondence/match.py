"""Correspondence: which blobs of one frame are one marker, and where that marker is.

All markers look alike, so a blob carries nothing but its position. The only
evidence that blobs of different cameras are one marker is geometry: their
rays meet. :func:`match` takes one frame's blobs and returns groups of blobs,
one group per 3D point, each with its triangulated position and residuals.

The method, per frame:

1. **Predictions first** (when the tracker gives them): each predicted 3D
   position is projected into every camera and takes the nearest blob inside
   a gate that grows with the prediction's uncertainty. The group is
   triangulated, cameras that disagree are dropped, and the group is kept only
   if its point lies near the prediction.
2. **Epipolar candidates**: for every camera pair, every blob of one camera
   against every blob of the other; a pair is a candidate when each blob lies
   within ``epipolar_px`` of the other's epipolar line (symmetric distance,
   ideal pixels).
3. **Grown into groups**: each candidate pair is triangulated (mid-point),
   projected into every other camera, and the nearest blob there within
   ``reproject_px`` joins the group. The group is triangulated from all its
   rays (DLT, then Gauss-Newton on reprojection error) and a camera whose
   residual exceeds ``reject_px`` is left out rather than bending the point.
4. **Global assignment**: groups are taken greedily, predicted ones first,
   then by the number of cameras (more first) and by residual (lower first);
   each blob explains at most one point, except blobs known to be merged
   markers, which explain up to their marker count. A group that conflicts
   with one already taken loses the conflicting cameras and, if enough remain,
   goes back in the queue.
5. **Two-camera leftovers** (the two-camera rules): pairs seen by two cameras only
   are accepted when unambiguous. Where several blobs lie near one epipolar
   line, forced pairs are taken first (a blob with a single candidate), then
   for two-camera rigs the k-th blob along the line in one image is matched to
   the k-th along the line in the other (the two-camera ordering rule, applied to
   the angles of the rays from the baseline); with three or more cameras such
   an ambiguity is left unmatched by default, since a ghost point does more
   harm than a gap the tracker can bridge.
6. **Merged blobs**: leftover blobs are tried against blobs already used once
   that are larger than usual (flagged ``MERGED`` by the detector, or with an
   area well above the camera's median) on their epipolar line.

Points whose rays are nearly parallel (near a camera baseline, blobs at the
epipoles) carry :attr:`PointFlag.NEAR_BASELINE` and are taken last.

Each step runs compiled (:mod:`opticap.correspondence._match_kernels`, numba): a frame is a
handful of calls. The epipolar test is quadratic in the free blobs of a camera
pair (all of them in a take's first frames, before there are predictions; few
after); the searches for blobs near a point and for points near a blob look
only within the radius in x (each camera's blobs or points sorted by x), and
each assignment is solved per connected piece of its allowed pairs, so that
the rest grows with the candidate groups and with the pairs near each other.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from opticap.correspondence._match_kernels import (
    RULE_ORDER,
    RULE_RESIDUAL,
    RULE_SKIP,
    FrameResult,
    frame_blobs,
    match_frame_stages,
)
from opticap.correspondence._match_kernels import Settings as KernelSettings
from opticap.correspondence._records import BlobTable, FrameBlobs, RigArrays, TriArrays
from opticap.correspondence.triangulate import RigGeometry, Triangulation, triangulate_groups
from opticap.model.arrays import F8, I2, I8, U1
from opticap.model.blobs import BlobFlag, Blobs
from opticap.model.points import PointFlag, Points
from opticap.model.rig import Rig
from opticap.progress import ProgressCallback
from opticap.settings import require_positive

__all__ = ["FrameMatch", "MatchSettings", "Matcher", "Predictions", "match", "match_take"]


#: The loop's largest compiled functions, whose cache says whether it is warm
#: (:mod:`opticap._warmup`).
LARGEST_KERNELS = (match_frame_stages,)

AmbiguityRule = Literal["auto", "order", "residual", "skip"]


@dataclass(frozen=True)
class MatchSettings:
    """Parameters of :func:`match`. Pixels are ideal (undistorted) pixels.

    Attributes
    ----------
    epipolar_px : float
        A blob pair is a candidate when each lies this close to the other's
        epipolar line.
    reproject_px : float
        A camera joins a group when its nearest blob lies this close to the
        group's projected point.
    reject_px : float
        A camera whose reprojection residual exceeds this leaves the group;
        the upper bound of the gates that follow the noise.
    reject_sigma : float
        A camera whose residual exceeds this many times the median residual
        of the frame's cameras (in groups of three or more) leaves its group.
    min_cameras : int
        Fewest cameras for a point (2 or more).
    min_angle_deg : float
        Groups whose rays meet at a smaller angle are flagged ``NEAR_BASELINE``.
    predict_px : float
        Gate radius around a projected prediction, added to three times the
        prediction's projected uncertainty.
    predict_max_px : float
        The prediction gate never exceeds this: an uncertain prediction (a
        fast marker at a low frame rate, a long occlusion) leaves the blobs to
        geometry and its track to the tracker's own association.
    ambiguous : {"auto", "order", "residual", "skip"}
        Two-camera ambiguities (several blobs along one epipolar line): the
        two-camera ordering rule (``"order"``), the lowest residuals first
        (``"residual"``), left unmatched (``"skip"``), or ``"auto"``: order for
        a two-camera rig, residual otherwise.
    pair_px : float or None
        Largest residual of a point seen by two cameras only. None: 3.5 times
        the median residual of the frame's points seen by three or more
        cameras (at most ``reject_px``), so that the gate follows the rig's
        noise; ``reject_px`` where there are too few such points.
    merged_area_ratio : float
        Without a ``MERGED`` flag, a blob with an area this many times the
        camera's median in the frame may hold two markers.
    iterations : int
        Gauss-Newton steps after the linear triangulation.
    duplicate_m : float
        Two points closer than this (metres), from different cameras, are one
        marker whose blobs were split; they are joined.
    hide_px : float
        In one camera, a point whose projection lies this close to a nearer
        point's is hidden behind it there (markers in line with the camera):
        the blob shows the nearer marker, and the point behind takes a blob of
        that camera only where the blob may hold two markers (merged).
    size_tol : float
        A blob's size must agree with the marker's: each camera's blob gives
        the marker's diameter from its area and the point's depth, and in a
        point of three or more cameras, a camera whose estimate is more than
        this fraction off the median of the point's cameras (or four times the
        frame's median deviation, where sizes are noisier) leaves the solve
        (one at a time, the worst first, while two or more remain at a usable
        ray angle). Where the frame has ten or more blobs in points of three
        cameras or more, the reference is the frame's marker size instead (the
        median over those blobs, merged-looking ones left out; the markers are
        identical), and the gate at least four times their median deviation
        from it: of three blobs two cut by the body made the group's median
        a cut one, and the whole blob left (the rendered walk, 4 cameras: 0.93
        -> 0.81 mm; 8 cameras 0.73 -> 0.51 mm). Such a blob is cut by
        something in front of the marker (smaller) or holds a neighbour too
        (larger), and its centre is off by up to half the marker's image; it
        still counts as this point's blob. 0: off. Blobs of unknown area are
        not judged. 0.10 measured best on the rendered walk (4 cameras,
        lossless: 0.95 mm RMS, 1.01 mm with 0.15; 8 cameras 0.73 and 0.80;
        lossy video alike; before the frame's reference).
    deblend : bool
        A point that uses a blob of two merged markers, the other of which is
        a point of the frame too, takes its own image out of the blob (the
        blob's centre minus the other's projected image, each weighed by its
        apparent size) instead of the blob's centre.
    hold : bool
        A blob that lies on the projected prediction of a track that got no
        point this frame (its nearest free blob in that camera, within the
        prediction's gate) is held for that track: two such blobs of two
        different tracks make no two-camera point. Two tracked markers each
        seen by one camera only (a pelvis marker and its neighbour at the same
        height, ring cameras) otherwise pair into a consistent ghost far from
        both, which takes the blobs that should update each track along its
        ray, and lives long enough to become a track.
    contradict_views : int
        A point of two cameras that uses a merged blob goes when this many of
        the other cameras, which have it in front and well inside the image,
        show no blob where it projects (within ``reproject_px`` or the blob's
        radius) but two around it, on either side (within three radii of the
        merged blob, their mid-point within ``reproject_px`` of it). Two
        markers merged into one blob in two cameras make a
        consistent point between them, which cameras that see them apart
        contradict; tracked, it takes the markers' identities in turn (a foot's
        markers 51 mm apart under 40 mm balls, 8 cameras: 9 swaps in a 6 s
        take, none with the rule). A marker the body hides leaves its image
        empty too, without two neighbours either side of it; only merged points
        are judged. 0: off.
    """

    epipolar_px: float = 1.5
    reproject_px: float = 2.0
    reject_px: float = 1.5
    reject_sigma: float = 4.0
    min_cameras: int = 2
    min_angle_deg: float = 2.0
    predict_px: float = 3.0
    predict_max_px: float = 8.0
    ambiguous: AmbiguityRule = "auto"
    pair_px: float | None = None
    merged_area_ratio: float = 1.6
    iterations: int = 2
    duplicate_m: float = 0.006
    hide_px: float = 1.5
    size_tol: float = 0.10
    deblend: bool = True
    hold: bool = True
    contradict_views: int = 2

    def __post_init__(self) -> None:
        pixels = ("epipolar_px", "reproject_px", "reject_px", "predict_px", "predict_max_px")
        require_positive(self, (*pixels, "hide_px"), "a positive number of pixels")
        if self.min_cameras < 2:
            raise ValueError(f"min_cameras: expected 2 or more, got {self.min_cameras!r}")
        if not 0 <= self.min_angle_deg < 90:
            raise ValueError(f"min_angle_deg: expected 0 to 90, got {self.min_angle_deg!r}")
        if self.ambiguous not in ("auto", "order", "residual", "skip"):
            raise ValueError(
                f"ambiguous: expected 'auto', 'order', 'residual' or 'skip', got {self.ambiguous!r}"
            )
        if self.pair_px is not None and not (np.isfinite(self.pair_px) and self.pair_px > 0):
            raise ValueError(f"pair_px: expected a positive number or None, got {self.pair_px!r}")
        if self.merged_area_ratio <= 1:
            raise ValueError(f"merged_area_ratio: expected > 1, got {self.merged_area_ratio!r}")
        if self.iterations < 0:
            raise ValueError(f"iterations: expected >= 0, got {self.iterations!r}")
        if not (np.isfinite(self.size_tol) and self.size_tol >= 0):
            raise ValueError(f"size_tol: expected a fraction >= 0 (0: off), got {self.size_tol!r}")
        if isinstance(self.contradict_views, bool) or not (
            isinstance(self.contradict_views, int | np.integer) and self.contradict_views >= 0
        ):
            raise ValueError(
                f"contradict_views: expected a whole number >= 0 (0: off), "
                f"got {self.contradict_views!r}"
            )


@dataclass(frozen=True)
class Predictions:
    """Where the tracker expects markers in the frame being matched.

    Parameters
    ----------
    positions_world : (M, 3) float, metres
        Predicted positions; rows with NaN are ignored.
    sigma_m : (M,) float or float, metres
        One-sigma radius of each prediction's uncertainty (0 for none).
    """

    positions_world: F8
    sigma_m: F8

    def __init__(self, positions_world: ArrayLike, sigma_m: ArrayLike = 0.0) -> None:
        pos = np.asarray(positions_world, dtype=np.float64).reshape(-1, 3)
        sigma = np.broadcast_to(np.asarray(sigma_m, dtype=np.float64), (len(pos),)).copy()
        if np.any(~np.isfinite(sigma)) or np.any(sigma < 0):
            raise ValueError("sigma_m: expected finite values >= 0")
        object.__setattr__(self, "positions_world", pos)
        object.__setattr__(self, "sigma_m", sigma)

    @classmethod
    def _trusted(cls, positions_world: F8, sigma_m: F8) -> Predictions:
        """Predictions of (M, 3) float64 positions and (M,) finite sigmas >= 0, unchecked
        (the tracker's own, every frame)."""
        out = object.__new__(cls)
        object.__setattr__(out, "positions_world", positions_world)
        object.__setattr__(out, "sigma_m", sigma_m)
        return out

    def __len__(self) -> int:
        return len(self.positions_world)


@dataclass(frozen=True)
class FrameMatch:
    """The points one frame's blobs make.

    Attributes
    ----------
    frame : int
    camera_names : tuple of str
        Columns of ``blob_rows`` and ``per_camera_px``.
    points_world : (K, 3) float64, metres
    residual_px : (K,) float64, RMS reprojection residual over the used cameras, ideal px
    residual_mm : (K,) float64, RMS distance of the used rays from the point, mm
    per_camera_px : (K, C) float64, each used camera's residual, NaN where unused
    blob_rows : (K, C) int64, rows of the Blobs table given to :func:`match`, -1 where unused
    n_cameras : (K,) int16
    flags : (K,) uint8, :class:`PointFlag` bits
    prediction : (K,) int64, row of the :class:`Predictions` that found the point, -1 if none
    unused_rows : (U,) int64, blob rows that explain no point
    ray_angle_deg : (K,) float64, the largest angle between the point's rays, degrees
    """

    frame: int
    camera_names: tuple[str, ...]
    points_world: F8
    residual_px: F8
    residual_mm: F8
    per_camera_px: F8
    blob_rows: I8
    n_cameras: I2
    flags: U1
    prediction: I8
    unused_rows: I8 = field(default_factory=lambda: np.zeros(0, np.int64))
    ray_angle_deg: F8 = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.points_world)

    def to_points(self) -> Points:
        """The frame's points as a :class:`Points` table."""
        return Points(
            frame=np.full(len(self), self.frame, dtype=np.int64),
            points_world=self.points_world,
            camera_names=self.camera_names,
            residual_px=self.residual_px,
            residual_mm=self.residual_mm,
            blob_rows=self.blob_rows,
            flags=self.flags,
        )


class Matcher:
    """Correspondence for one rig: the geometry computed once, :meth:`match_frame` per frame.

    Parameters
    ----------
    rig : Rig
    settings : MatchSettings, optional
    """

    def __init__(self, rig: Rig, settings: MatchSettings | None = None) -> None:
        if not isinstance(rig, Rig):
            raise TypeError(f"rig: expected Rig, got {type(rig).__name__}")
        if len(rig) < 2:
            raise ValueError(f"rig: correspondence needs two or more cameras, got {len(rig)}")
        self.rig = rig
        self.settings = MatchSettings() if settings is None else settings
        self.geometry = RigGeometry.from_rig(rig)
        n = len(rig)
        self.pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
        names = rig.names
        self.F = {(a, b): rig.fundamental(names[a], names[b]) for a, b in self.pairs}
        self._pair_index = np.array(self.pairs, dtype=np.int64).reshape(-1, 2)
        self._pair_F = np.array([self.F[p] for p in self.pairs], dtype=np.float64).reshape(-1, 3, 3)
        mode = self.settings.ambiguous
        self.order_ambiguous = mode == "order" or (mode == "auto" and n == 2)
        self.skip_ambiguous = mode == "skip"
        self._rule = (
            RULE_SKIP
            if self.skip_ambiguous
            else RULE_ORDER
            if self.order_ambiguous
            else RULE_RESIDUAL
        )
        self._lut_key: tuple[str, ...] | None = None
        self._focal = np.ascontiguousarray(self.geometry.K[:, 0, 0])
        st = self.settings
        self._kernel_settings = KernelSettings(
            iterations=int(st.iterations),
            min_angle_deg=float(st.min_angle_deg),
            near_flag=_NEAR,
            reject_px=float(st.reject_px),
            reject_sigma=float(st.reject_sigma),
            has_pair_px=st.pair_px is not None,
            pair_px=float(st.pair_px) if st.pair_px is not None else 0.0,
            predict_px=float(st.predict_px),
            predict_max_px=float(st.predict_max_px),
            size_tol=float(st.size_tol),
            min_cameras=int(st.min_cameras),
            mean_focal=float(np.mean(self.geometry.K[:, 0, 0])),
            epipolar_px=float(st.epipolar_px),
            reproject_px=float(st.reproject_px),
            duplicate_m=float(st.duplicate_m),
            hide2_px2=float(st.hide_px) ** 2,
            deblend=bool(st.deblend),
            rule=self._rule,
            merged_flag=int(BlobFlag.MERGED),
            merged_area_ratio=float(st.merged_area_ratio),
            from_merged=_FROM_MERGED,
            predicted_aid=_PREDICTED_AID,
            hold=bool(st.hold),
            contradict_views=int(st.contradict_views),
        )
        self._lut = np.zeros(0, dtype=np.int64)
        geo = self.geometry
        self.arrays = RigArrays(
            P=geo.P, K=geo.K, R=geo.R, centres=geo.centres, focal=self._focal,
            ray_matrices=geo.ray_matrices, pair_index=self._pair_index, pair_F=self._pair_F,
            sizes=np.array([cam.size for cam in rig.cameras], dtype=np.float64).reshape(-1, 2),
        )  # fmt: skip

    # ------------------------------------------------------------------ frame set-up
    def camera_index(self, camera_names: tuple[str, ...]) -> I8:
        """Rig index of each of a blob table's cameras (the last table's kept)."""
        if self._lut_key != camera_names:
            names = self.rig.names
            lut = np.array([names.index(n) for n in camera_names], dtype=np.int64)
            self._lut_key, self._lut = camera_names, lut
        return self._lut

    def _frame(self, blobs: Blobs, rows: I8) -> FrameBlobs:
        """One frame's usable blobs, in local indices 0..N-1 sorted by camera."""
        table = BlobTable(
            blobs.camera, self.camera_index(blobs.camera_names), blobs.xu, blobs.yu,
            blobs.count, blobs.flags, blobs.area,
        )  # fmt: skip
        return frame_blobs(rows, table, self.arrays, self._kernel_settings)

    # ------------------------------------------------------------------ candidates
    def _triangulate(self, fr: FrameBlobs, groups: I8) -> Triangulation:
        return triangulate_groups(
            self.geometry,
            fr.xy,
            np.asarray(groups, dtype=np.int64).reshape(-1, len(self.rig)),
            iterations=self.settings.iterations,
            min_angle_deg=self.settings.min_angle_deg,
        )

    # ------------------------------------------------------------------ the frame
    def match_frame(
        self,
        blobs: Blobs,
        rows: ArrayLike | None = None,
        predictions: Predictions | None = None,
        frame: int | None = None,
    ) -> FrameMatch:
        """Match one frame's blobs (see :func:`match`); ``rows`` selects them from ``blobs``."""
        rows_a = (
            np.arange(len(blobs), dtype=np.int64)
            if rows is None
            else np.asarray(rows, dtype=np.int64).reshape(-1)
        )
        if frame is None:
            frame = int(blobs.frame[rows_a[0]]) if len(rows_a) else 0
        table = BlobTable(
            blobs.camera, self.camera_index(blobs.camera_names), blobs.xu, blobs.yu,
            blobs.count, blobs.flags, blobs.area,
        )  # fmt: skip
        if predictions is None:
            positions, sigma = _NO_POSITIONS, _NO_SIGMA
        else:
            positions, sigma = predictions.positions_world, predictions.sigma_m
        out = match_frame_stages(
            rows_a, table, positions, sigma, predictions is not None, self.arrays,
            self._kernel_settings,
        )  # fmt: skip
        return self._frame_match(frame, out)

    def _frame_match(self, frame: int, out: FrameResult) -> FrameMatch:
        """The frame's :class:`FrameMatch` from the compiled result."""
        tri = out.tri
        return FrameMatch(
            frame=frame,
            camera_names=self.rig.names,
            points_world=tri.points_world,
            residual_px=tri.residual_px,
            residual_mm=tri.residual_mm,
            per_camera_px=tri.per_camera_px,
            ray_angle_deg=tri.ray_angle_deg,
            blob_rows=out.blob_rows,
            n_cameras=tri.n_cameras,
            flags=tri.flags,
            prediction=out.prediction,
            unused_rows=out.unused_rows,
        )


#: Point flags, as the compiled steps take them.
_NEAR = int(PointFlag.NEAR_BASELINE)
_FROM_MERGED = int(PointFlag.FROM_MERGED)
_PREDICTED_AID = int(PointFlag.PREDICTED_AID)
#: No predictions (the compiled frame takes arrays either way).
_NO_POSITIONS = np.zeros((0, 3))
_NO_SIGMA = np.zeros(0)


def _arrays(tri: Triangulation) -> TriArrays:
    """A triangulation's arrays as the compiled steps carry them: writable copies (of
    the types the steps' own solves give)."""
    return TriArrays(**{k: np.array(getattr(tri, k)) for k in TriArrays._fields})


def _triangulation(arrays: TriArrays) -> Triangulation:
    """A :class:`Triangulation` of the compiled steps' arrays (:func:`_arrays`)."""
    return Triangulation(*arrays)


# --------------------------------------------------------------------------- public API


def match(
    blobs: Blobs,
    rig: Rig | Matcher,
    predictions: Predictions | ArrayLike | None = None,
    settings: MatchSettings | None = None,
) -> FrameMatch:
    """Group one frame's blobs into 3D points.

    Parameters
    ----------
    blobs : Blobs
        One frame's blobs, undistorted (``xu``, ``yu``; see
        :meth:`Blobs.with_undistortion`). Blobs with NaN ideal pixels are ignored.
    rig : Rig or Matcher
        The calibrated rig, or a :class:`Matcher` built for it once (faster per frame).
    predictions : Predictions or (M, 3) array, optional
        The tracker's predicted positions (and uncertainties) for this frame.
    settings : MatchSettings, optional
        Ignored when ``rig`` is a Matcher (it has its own).

    Returns
    -------
    FrameMatch
        One row per point; ``blob_rows`` index ``blobs``.

    Raises
    ------
    ValueError
        If ``blobs`` holds more than one frame or lacks undistorted positions.
    """
    if not isinstance(blobs, Blobs):
        raise TypeError(f"blobs: expected Blobs, got {type(blobs).__name__}")
    frames = blobs.frames
    if len(frames) > 1:
        raise ValueError(
            f"blobs: expected one frame, got {len(frames)} ({frames[0]}..{frames[-1]})"
        )
    matcher = rig if isinstance(rig, Matcher) else Matcher(rig, settings)
    _check_cameras(blobs, matcher.rig)
    if predictions is not None and not isinstance(predictions, Predictions):
        predictions = Predictions(predictions)
    frame = int(frames[0]) if len(frames) else 0
    return matcher.match_frame(blobs, predictions=predictions, frame=frame)


def _check_cameras(blobs: Blobs, rig: Rig) -> None:
    missing = [n for n in blobs.camera_names if n not in rig]
    if missing:
        raise ValueError(
            f"blobs: cameras {', '.join(missing)} are not in the rig ({', '.join(rig.names)})"
        )
    if len(blobs) and not np.isfinite(blobs.xu).any():
        raise ValueError("blobs: no undistorted positions (use Blobs.with_undistortion(rig))")


def match_take(
    blobs: Blobs,
    rig: Rig,
    settings: MatchSettings | None = None,
    progress: ProgressCallback | None = None,
) -> Points:
    """Match every frame of a take from geometry alone (no tracking).

    Parameters
    ----------
    blobs : Blobs
        The take's blobs; undistorted with ``rig`` here if they are not yet.
    rig : Rig
    settings : MatchSettings, optional
    progress : callable(done, total), optional

    Returns
    -------
    Points
        ``blob_rows`` index ``blobs`` (after undistortion, rows are unchanged).
    """
    if not np.isfinite(blobs.xu).any() and len(blobs):
        blobs = blobs.with_undistortion(rig)
    matcher = Matcher(rig, settings)
    _check_cameras(blobs, rig)
    out: list[Points] = []
    frames = blobs.frames
    all_rows = np.arange(len(blobs), dtype=np.int64)
    for k, (frame, rows) in enumerate(blobs.frame_slices()):
        m = matcher.match_frame(blobs, all_rows[rows], frame=frame)
        out.append(m.to_points())
        if progress is not None:
            progress("match", k + 1, len(frames))
    points = Points.concat(out, camera_names=rig.names) if out else Points.empty(rig.names)
    return points.replace(metadata={"stage": "match", "settings": asdict(matcher.settings)})
