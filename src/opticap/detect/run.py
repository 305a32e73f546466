"""A whole take through the detectors into one Blobs table, on several cores.

:func:`detect_take` decodes and detects every camera of a take. With
``workers > 1`` the cameras are split into groups, one process per group; each
process opens its own cameras' files, decodes and detects them frame by frame
and sends back compact arrays (no images cross process boundaries). The
processes are forked from a server that has loaded the detectors once
(:func:`worker_context`), so they start in milliseconds. The result
is the same whatever the number of workers: rows sorted by (frame, camera,
detection order), cameras in take order.

Bad input: a missing camera file, a video that cannot be opened, a frame that
cannot be decoded or read, a video that ends early. With ``on_bad_frame="error"``
(default) the first one raises one :class:`opticap.errors.FrameSourceError`
naming the file, the camera and the frame. With ``on_bad_frame="skip"`` the
frame (or the rest of the camera, or the whole camera) is recorded as missing
in ``blobs.metadata["detect"]["missing"]`` (see :func:`missing_frames`), a
warning is logged and the run goes on.

The tuning aids :func:`preview`, :func:`read_frame` and :func:`suggest_thresholds`
live in :mod:`opticap.detect.tuning` and are re-exported here.
"""

from __future__ import annotations

import copy
import logging
import multiprocessing
import queue
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, is_dataclass
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from opticap.detect.base import Detector, FrameBlobs
from opticap.detect.bright import BrightDetector, BrightSettings, make_detector
from opticap.detect.colour import ColourDetector, ColourSettings
from opticap.detect.mask import load_mask_png
from opticap.detect.tuning import preview, read_frame, suggest_thresholds
from opticap.errors import FrameSourceError, OpticapError
from opticap.fileio import natural_key
from opticap.io.frames import VIDEO_SUFFIXES, FrameSource, SyncedTake, open_source
from opticap.model.arrays import B1, F4, F8, I8, U1
from opticap.model.blobs import Blobs
from opticap.progress import ProgressCallback

if TYPE_CHECKING:
    from opticap.model.rig import Rig

__all__ = [
    "BadFramePolicy",
    "ProgressCallback",
    "detect_take",
    "missing_frames",
    "preview",
    "read_frame",
    "suggest_thresholds",
    "warm_up",
    "worker_context",
]

logger = logging.getLogger(__name__)

#: ``progress(stage, done, total)``: stage ``"detect"``, camera-frames done and in all.
BadFramePolicy = Literal["error", "skip"]

#: After this many unreadable frames in one camera the rest of it is given up.
MAX_BAD_FRAMES_PER_CAMERA = 50
_PROGRESS_EVERY = 25


# ----------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class _CameraJob:
    """Everything a worker needs for one camera (picklable)."""

    name: str
    index: int
    source: FrameSource | None  # None: the camera's file is missing (skip mode)
    path: str
    offset: int
    detector: Detector
    mask: B1 | None


@dataclass(frozen=True)
class _CameraResult:
    index: int
    frame: I8
    x: F8
    y: F8
    area: F4
    count: U1
    flags: U1
    missing: list[int]
    reasons: list[str]


_progress_queue: Any = None
_stop_event: Any = None


class _Stopped(Exception):
    """Another worker failed: this one stops early (its result is thrown away)."""


def _init_worker(progress_queue: Any, stop_event: Any) -> None:
    global _progress_queue, _stop_event
    _progress_queue = progress_queue
    _stop_event = stop_event
    cv2.setNumThreads(1)


def _bad(job: _CameraJob, take_frame: int, reason: str, path: Path | None) -> FrameSourceError:
    where = f"camera {job.name!r}, frame {take_frame + job.offset}"
    if job.offset:
        where += f" (take frame {take_frame})"
    return FrameSourceError(f"{where}: {reason}", path if path is not None else job.path)


def _detect_camera(
    job: _CameraJob, frames: range, policy: BadFramePolicy, tick: Callable[[int], None]
) -> _CameraResult:
    """Decode and detect one camera over the take frames ``frames``."""
    parts: list[tuple[int, FrameBlobs]] = []
    missing: list[int] = []
    reasons: list[str] = []
    k = frames.start
    since_tick = 0

    def give_up(error: FrameSourceError) -> None:
        nonlocal k
        if policy == "error":
            raise error
        logger.warning("%s; take frames %d..%d marked missing", error, k, frames.stop - 1)
        missing.extend(range(k, frames.stop))
        reasons.append(str(error))
        tick(frames.stop - k)
        k = frames.stop

    source = job.source
    if source is None:
        give_up(_bad(job, k, "no readable video file for this camera", Path(job.path)))
    bad_count = 0
    while source is not None and k < frames.stop:
        failure: FrameSourceError | None = None
        try:
            for frame in source.iter_frames(k + job.offset, frames.stop + job.offset):
                if job.mask is not None and job.mask.shape != (frame.height, frame.width):
                    raise OpticapError(
                        f"camera {job.name!r}: the mask is {job.mask.shape[1]}x"
                        f"{job.mask.shape[0]} px but the frames are {frame.width}x{frame.height}",
                        job.path,
                    )
                parts.append((k, job.detector.detect(frame, job.mask)))
                k += 1
                since_tick += 1
                if since_tick >= _PROGRESS_EVERY:
                    tick(since_tick)
                    since_tick = 0
                    if _stop_event is not None and _stop_event.is_set():
                        raise _Stopped
                if k >= frames.stop:
                    break
        except FrameSourceError as error:
            failure = _bad(job, k, error.reason, error.path)
            if policy == "error":
                raise failure from error
        if failure is None:
            if k < frames.stop:
                expected = frames.stop + job.offset
                give_up(
                    _bad(
                        job,
                        k,
                        f"the video ends here, before the {expected} frames expected (truncated?)",
                        None,
                    )
                )
            continue
        logger.warning("%s; frame marked missing", failure)
        missing.append(k)
        reasons.append(str(failure))
        k += 1
        since_tick += 1
        bad_count += 1
        if bad_count >= MAX_BAD_FRAMES_PER_CAMERA and k < frames.stop:
            give_up(_bad(job, k, f"{bad_count} unreadable frames; giving up", None))
    if since_tick:
        tick(since_tick)
    return _pack(job.index, parts, missing, reasons)


def _pack(
    index: int, parts: list[tuple[int, FrameBlobs]], missing: list[int], reasons: list[str]
) -> _CameraResult:
    n = [len(fb) for _, fb in parts]
    frame = np.repeat(np.array([f for f, _ in parts], np.int64), n)

    def cat(name: str, dtype: Any) -> NDArray[Any]:
        if not parts:
            return np.zeros(0, dtype)
        return np.concatenate([np.asarray(getattr(fb, name), dtype) for _, fb in parts])

    return _CameraResult(
        index,
        frame,
        cat("x", np.float64),
        cat("y", np.float64),
        cat("area", np.float32),
        cat("count", np.uint8),
        cat("flags", np.uint8),
        missing,
        reasons,
    )


def _run_group(
    jobs: Sequence[_CameraJob], frames: range, policy: BadFramePolicy
) -> list[_CameraResult]:
    """Worker entry: the cameras of one group, one after the other."""

    def tick(n: int) -> None:
        if _progress_queue is not None:
            _progress_queue.put(n)

    return [_detect_camera(job, frames, policy, tick) for job in jobs]


def worker_context() -> multiprocessing.context.BaseContext:
    """The multiprocessing context of the detection workers.

    Where the platform has it, a fork server that has imported OpenCV, PyAV,
    numba and opticap's detectors and loaded their compiled kernels
    (:func:`warm_up`) once: each worker is then forked from it ready to decode,
    instead of paying about 2.5 s of imports and kernel loading per process as
    a spawned one does. The server starts on the first call (in the
    background) and serves every later :func:`detect_take` of this process.
    Elsewhere (Windows), plain ``spawn``.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["opticap.detect._preload"])  # no effect once started
    return context


def warm_up() -> None:
    """Run both detectors on tiny frames, so that their compiled kernels are loaded.

    Loading them from numba's cache takes about a second in a fresh process;
    the fork server of :func:`detect_take` does it once for all its workers.
    (The kernels see contiguous planes only: ``collect_candidates`` makes them so.)
    """
    y = np.full((24, 48), 60, np.uint8)
    u = np.full((12, 24), 128, np.uint8)
    v = np.full((12, 24), 128, np.uint8)
    cv2.circle(y, (16, 12), 3, 230, -1)
    cv2.circle(u, (8, 6), 2, 70, -1)
    cv2.circle(v, (8, 6), 2, 200, -1)
    ColourDetector(ColourSettings()).detect_planes(y, u, v)
    BrightDetector(BrightSettings()).detect_grey(y)


# --------------------------------------------------------------------- public API
def _as_detector(value: Any, camera: str) -> Detector:
    """A fresh, reset copy of a detector, or a detector made from settings."""
    if isinstance(value, ColourSettings | BrightSettings):
        return make_detector(value)
    if isinstance(value, Detector):
        detector: Detector = copy.deepcopy(value)  # one per camera: detectors keep history
        reset = getattr(detector, "reset", None)
        if callable(reset):
            reset()
        return detector
    raise TypeError(
        f"detectors[{camera!r}]: expected a detector (with detect(frame, mask)) or "
        f"ColourSettings / BrightSettings, got {type(value).__name__}"
    )


def _describe(detector: Detector) -> Any:
    settings = getattr(detector, "settings", None)
    to_dict = getattr(settings, "to_dict", None)
    if callable(to_dict):
        return {"detector": type(detector).__name__, **to_dict()}
    if is_dataclass(settings) and not isinstance(settings, type):
        return {"kind": type(detector).__name__, **asdict(settings)}
    return {"kind": type(detector).__name__}


def _open_folder(
    folder: Path,
    names: Sequence[str],
    policy: BadFramePolicy,
    rate: Fraction | int | float | str | None,
) -> tuple[dict[str, FrameSource | None], dict[str, str]]:
    """One source per camera of a folder (``<camera>.<video suffix>`` or ``<camera>/``)."""
    if not folder.is_dir():
        raise FrameSourceError("no such folder of videos", folder)
    sources: dict[str, FrameSource | None] = {}
    paths: dict[str, str] = {}
    for name in names:
        found = [folder / f"{name}{s}" for s in VIDEO_SUFFIXES if (folder / f"{name}{s}").is_file()]
        if (folder / name).is_dir():
            found.append(folder / name)
        if len(found) > 1:
            raise FrameSourceError(
                f"camera {name!r} has more than one candidate: {', '.join(p.name for p in found)}",
                folder,
            )
        if not found:
            path = folder / f"{name}.mkv"
            error = FrameSourceError(f"camera {name!r}: no video file or image folder", folder)
            if policy == "error":
                raise error
            logger.warning("%s; every frame of the camera marked missing", error)
            sources[name], paths[name] = None, str(path)
            continue
        try:
            sources[name] = open_source(found[0], rate)
        except FrameSourceError as error:
            if policy == "error":
                raise FrameSourceError(f"camera {name!r}: {error.reason}", found[0]) from error
            logger.warning("%s; every frame of the camera marked missing", error)
            sources[name] = None
        paths[name] = str(found[0])
    return sources, paths


def detect_take(
    take: SyncedTake | str | Path,
    detectors: Mapping[str, Any] | Any,
    masks: Mapping[str, B1 | str | Path] | None = None,
    rig: Rig | None = None,
    workers: int = 2,
    progress: ProgressCallback | None = None,
    on_bad_frame: BadFramePolicy = "error",
    start: int = 0,
    stop: int | None = None,
    rate: Fraction | int | float | str | None = None,
) -> Blobs:
    """Detect the blobs of every frame of every camera of a take.

    Parameters
    ----------
    take : SyncedTake, or str or Path of a folder
        A folder holds ``<camera>.mkv|.mp4|.avi|.mov`` or ``<camera>/`` image
        folders; its cameras are the names of ``detectors``, in natural order
        (``cam2`` before ``cam10``). A :class:`SyncedTake` keeps its camera
        order, offsets and frame range.
    detectors : mapping of camera name to Detector or detector settings, or one for all
        Settings (:class:`~opticap.detect.colour.ColourSettings`,
        :class:`~opticap.detect.bright.BrightSettings`) are turned into
        detectors by :func:`opticap.detect.bright.make_detector`. Each camera
        gets its own copy of its detector, reset (``reset()`` where it has one:
        detectors keep a running area history), so the result does not depend
        on ``workers``; the caller's detectors are not changed. Detectors must
        be picklable when ``workers > 1``.
    masks : mapping of camera name to (H, W) bool array or mask PNG path, optional
        Static masks (True / white = ignored), see :mod:`opticap.detect.mask`.
    rig : Rig, optional
        When given, ``xu, yu`` are filled (cameras matched by name).
    workers : int
        Processes; the cameras are split into ``min(workers, cameras)`` groups
        in take order (camera ``i`` goes to group ``i % groups``). 1 runs in
        this process.
    progress : callable, optional
        ``progress("detect", done, total)`` in camera-frames, now and then.
    on_bad_frame : {"error", "skip"}
        See the module notes.
    start, stop : int
        Take frames ``start .. stop - 1`` (default: the whole take).
    rate : Fraction, int, float or str, optional
        For a folder: frames per second of image-folder cameras (and instead
        of the videos' own rates). Unused for a :class:`SyncedTake`.

    Returns
    -------
    Blobs
        Rows sorted by (frame, camera, detection order), ``camera_names`` in
        take order, ``xu, yu`` NaN unless ``rig`` is given. ``metadata["detect"]``
        holds ``frames`` ([start, stop) of the take), ``missing`` ({camera:
        [[first, stop), ...]} half-open ranges of take frames not detected),
        ``reasons`` (why, one line each) and ``detectors`` (each camera's
        detector kind and settings).

    Raises
    ------
    FrameSourceError
        Naming the file, camera and frame (``on_bad_frame="error"``).
    """
    if on_bad_frame not in ("error", "skip"):
        raise ValueError(f"on_bad_frame: expected 'error' or 'skip', got {on_bad_frame!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    one_for_all = not isinstance(detectors, Mapping)
    opened = _open_take(take, detectors, one_for_all, on_bad_frame, rate)
    names = opened.names
    if not one_for_all:
        unknown = [n for n in detectors if n not in names]
        if unknown:
            raise ValueError(f"detectors: camera(s) {unknown} are not in the take {names}")
        lacking = [n for n in names if n not in detectors]
        if lacking:
            raise ValueError(f"detectors: no detector for camera(s) {lacking}")
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ValueError(f"start: expected a frame number >= 0, got {start!r}")
    lo = max(opened.frames.start, start)
    hi = opened.frames.stop if stop is None else min(opened.frames.stop, int(stop))
    frames = range(lo, max(lo, hi))
    mask_arrays = _mask_arrays(names, masks, opened.sources)
    jobs = [
        _CameraJob(
            name=name,
            index=i,
            source=opened.sources[name],
            path=opened.paths[name],
            offset=opened.offsets[name],
            detector=_as_detector(detectors if one_for_all else detectors[name], name),
            mask=mask_arrays[name],
        )
        for i, name in enumerate(names)
    ]
    results = _run_jobs(jobs, frames, workers, on_bad_frame, progress)
    return _assemble(names, jobs, results, frames, opened.source_label, rig)


@dataclass(frozen=True)
class _OpenedTake:
    """A take's cameras opened (:func:`_open_take`): their sources, files, offsets, frames."""

    names: list[str]
    sources: dict[str, FrameSource | None]
    paths: dict[str, str]
    offsets: dict[str, int]
    frames: range
    source_label: str


def _open_take(
    take: SyncedTake | str | Path,
    detectors: Mapping[str, Any] | Any,
    one_for_all: bool,
    on_bad_frame: BadFramePolicy,
    rate: Fraction | int | float | str | None,
) -> _OpenedTake:
    """The cameras of a :class:`SyncedTake`, or those of a folder named by ``detectors``
    (a camera with fewer frames than the longest raises, or is logged when skipping)."""
    offsets: dict[str, int]
    paths: dict[str, str]
    if isinstance(take, SyncedTake):
        names = list(take.camera_names)
        sources: dict[str, FrameSource | None] = dict(take.sources)
        paths = {name: str(take.sources[name].path) for name in names}
        offsets = dict(take.offsets)
        frames = take.frames
        source_label = str(Path(paths[names[0]]).parent) if names else ""
    else:
        folder = Path(take)
        if one_for_all:
            raise ValueError(
                "detectors: give a mapping of camera name to detector for a folder of videos"
            )
        names = sorted(detectors, key=natural_key)
        sources, paths = _open_folder(folder, names, on_bad_frame, rate)
        offsets = dict.fromkeys(names, 0)
        counts = [s.frame_count for s in sources.values() if s is not None]
        frames = range(0, max(counts, default=0))
        source_label = str(folder)
        short = {n: s.frame_count for n, s in sources.items() if s is not None}
        longest = max(short.values(), default=0)
        for name, count in short.items():
            if count < longest:
                message = (
                    f"camera {name!r} has {count} frames, fewer than the {longest} of the"
                    f" longest camera: frames {count}..{longest - 1} are missing"
                )
                if on_bad_frame == "error":
                    raise FrameSourceError(message + " (truncated?)", paths[name])
                logger.warning("%s: %s; the rest is marked missing", paths[name], message)
    return _OpenedTake(names, sources, paths, offsets, frames, source_label)


def _mask_arrays(
    names: Sequence[str],
    masks: Mapping[str, B1 | str | Path] | None,
    sources: Mapping[str, FrameSource | None],
) -> dict[str, B1 | None]:
    """Each camera's static mask: an array as given (checked), a PNG loaded, or None."""
    mask_arrays: dict[str, B1 | None] = {}
    for name in names:
        given = None if masks is None else masks.get(name)
        if given is None or isinstance(given, np.ndarray):
            if given is not None and (given.ndim != 2 or given.dtype != np.bool_):
                raise ValueError(
                    f"masks[{name!r}]: expected an (H, W) bool array, got {given.dtype} "
                    f"{given.shape}"
                )
            mask_arrays[name] = given
        else:
            source = sources[name]
            size = source.size if source is not None else None
            mask_arrays[name] = load_mask_png(given, size)
    if masks is not None:
        unknown = [n for n in masks if n not in names]
        if unknown:
            raise ValueError(f"masks: camera(s) {unknown} are not in the take {names}")
    return mask_arrays


def _run_jobs(
    jobs: Sequence[_CameraJob],
    frames: range,
    workers: int,
    on_bad_frame: BadFramePolicy,
    progress: ProgressCallback | None,
) -> list[_CameraResult]:
    """Every camera's detections: in this process for one group, else in ``workers``
    processes (camera ``i`` in group ``i % groups``); the time taken is logged."""
    total = len(frames) * len(jobs)
    n_groups = max(1, min(workers, len(jobs)))
    groups = [list(jobs[g::n_groups]) for g in range(n_groups)]
    t0 = time.perf_counter()
    if progress:
        progress("detect", 0, total)
    if n_groups == 1:
        done = 0

        def tick(n: int) -> None:
            nonlocal done
            done += n
            if progress:
                progress("detect", done, total)

        results = [_detect_camera(job, frames, on_bad_frame, tick) for job in jobs]
    else:
        results = _run_parallel(groups, frames, on_bad_frame, progress, total)
    elapsed = time.perf_counter() - t0
    logger.info(
        "detected %d camera-frames in %.2f s (%.0f frames/s, %d process(es))",
        total,
        elapsed,
        total / elapsed if elapsed > 0 else float("nan"),
        n_groups,
    )
    return results


def _run_parallel(
    groups: list[list[_CameraJob]],
    frames: range,
    policy: BadFramePolicy,
    progress: ProgressCallback | None,
    total: int,
) -> list[_CameraResult]:
    context = worker_context()
    progress_queue = context.Queue() if progress else None
    stop_event = context.Event()
    done = 0
    results: list[_CameraResult] = []
    with ProcessPoolExecutor(
        max_workers=len(groups),
        mp_context=context,
        initializer=_init_worker,
        initargs=(progress_queue, stop_event),
    ) as pool:
        futures = [pool.submit(_run_group, group, frames, policy) for group in groups]
        pending: set[Future[list[_CameraResult]]] = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                if progress_queue is not None and progress is not None:
                    while True:
                        try:
                            done += progress_queue.get_nowait()
                        except queue.Empty:
                            break
                    progress("detect", min(done, total), total)
                if any(f.exception() is not None for f in finished):
                    break
        finally:
            # On an error (or an interrupt) tell the other workers to stop at their next
            # progress point, then raise the error of the first group that has one.
            stop_event.set()
            for future in pending:
                future.cancel()
        errors = [f.exception() for f in futures if f.done() and not f.cancelled()]
        real = [e for e in errors if e is not None and not isinstance(e, _Stopped)]
        if real:
            raise real[0]
        for future in futures:
            results.extend(future.result())
    if progress:
        progress("detect", total, total)
    return results


def _ranges(frames: Sequence[int]) -> list[list[int]]:
    """Sorted frame numbers as half-open ``[first, stop)`` runs."""
    out: list[list[int]] = []
    for f in sorted(set(frames)):
        if out and out[-1][1] == f:
            out[-1][1] = f + 1
        else:
            out.append([f, f + 1])
    return out


def _assemble(
    names: Sequence[str],
    jobs: Sequence[_CameraJob],
    results: Sequence[_CameraResult],
    frames: range,
    source_label: str,
    rig: Rig | None,
) -> Blobs:
    results = sorted(results, key=lambda r: r.index)
    frame = np.concatenate([r.frame for r in results] or [np.zeros(0, np.int64)])
    camera = np.concatenate(
        [np.full(len(r.frame), r.index, np.int16) for r in results] or [np.zeros(0, np.int16)]
    )
    order = np.lexsort((camera, frame))  # stable: detection order kept within (frame, camera)

    def col(name: str, dtype: Any) -> NDArray[Any]:
        parts = [getattr(r, name) for r in results]
        return np.concatenate(parts or [np.zeros(0, dtype)]).astype(dtype)[order]

    missing = {names[r.index]: _ranges(r.missing) for r in results if r.missing}
    reasons = [line for r in results for line in r.reasons]
    metadata = {
        "source": source_label,
        "detect": {
            "frames": [frames.start, frames.stop],
            "missing": missing,
            "reasons": reasons,
            "detectors": {job.name: _describe(job.detector) for job in jobs},
            "masked": [job.name for job in jobs if job.mask is not None],
        },
    }
    blobs = Blobs(
        frame=frame[order],
        camera=camera[order],
        x=col("x", np.float64),
        y=col("y", np.float64),
        area=col("area", np.float32),
        count=col("count", np.uint8),
        flags=col("flags", np.uint8),
        camera_names=tuple(names),
        metadata=metadata,
    )
    if rig is not None and len(blobs):
        blobs = blobs.with_undistortion(rig)
    return blobs


def missing_frames(blobs: Blobs) -> dict[str, I8]:
    """The take frames that :func:`detect_take` could not detect, per camera.

    Returns
    -------
    dict of str to (K,) int64
        Camera name -> sorted take frame numbers recorded as missing; every
        camera of the table has an entry (empty when none are missing).
    """
    recorded = blobs.metadata.get("detect", {}).get("missing", {})
    out: dict[str, I8] = {}
    for name in blobs.camera_names:
        runs = recorded.get(name, [])
        parts = [np.arange(a, b, dtype=np.int64) for a, b in runs]
        out[name] = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    return out
