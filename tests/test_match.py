"""Correspondence and triangulation of identical markers (opticap.correspondence.match).

Every test runs on true centroids corrupted by a documented model (Gaussian
centroid noise, false blobs, merged blobs, drops: :mod:`opticap.synth.observe`
or the small frame builder below), or on real data, never on clean centres alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.correspondence.match import Matcher, MatchSettings, Predictions, match, match_take
from opticap.model.blobs import BlobFlag, Blobs
from opticap.model.camera import Camera
from opticap.model.points import PointFlag
from opticap.model.rig import Rig
from opticap.synth.rigs import look_at, seed_rig

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
BTS = SHARED / "bts-gait9-7cam-ir"
NOISE_PX = 0.15


def frame_blobs(
    rig: Rig,
    points_world: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    noise_px: float = NOISE_PX,
    extra: dict[str, list[tuple[float, float]]] | None = None,
    merge: dict[str, tuple[int, int]] | None = None,
    hide: dict[str, list[int]] | None = None,
) -> tuple[Blobs, NDArray[np.int64]]:
    """One frame's blobs of ``points_world`` in every camera, rows shuffled per camera.

    ``extra`` adds false blobs (distorted px) per camera, ``merge`` joins two
    markers into one MERGED blob (count 2) in a camera, ``hide`` drops markers
    in a camera. Returns the blobs (undistorted with ``rig``) and, per row, the
    true marker (-1 false, -2 merged).
    """
    cam_names: list[str] = []
    xs: list[float] = []
    ys: list[float] = []
    marker: list[int] = []
    counts: list[int] = []
    flags: list[int] = []
    for cam in rig.cameras:
        xy = cam.project(points_world) + rng.normal(0.0, noise_px, (len(points_world), 2))
        rows = [(float(x), float(y), m, 1, 0) for m, (x, y) in enumerate(xy)]
        hidden = set((hide or {}).get(cam.name, []))
        if merge and cam.name in merge:
            a, b = merge[cam.name]
            hidden |= {a, b}
            mx, my = (xy[a] + xy[b]) / 2
            rows.append((float(mx), float(my), -2, 2, int(BlobFlag.MERGED)))
        rows = [r for r in rows if r[2] not in hidden]
        rows += [(x, y, -1, 1, 0) for x, y in (extra or {}).get(cam.name, [])]
        for k in rng.permutation(len(rows)):
            x, y, m, count, flag = rows[k]
            cam_names.append(cam.name)
            xs.append(x)
            ys.append(y)
            marker.append(m)
            counts.append(count)
            flags.append(flag)
    blobs = Blobs.from_camera_names(
        frame=np.zeros(len(xs), dtype=np.int64),
        camera=cam_names,
        x=xs,
        y=ys,
        camera_names=rig.names,
        count=counts,
        flags=flags,
    ).with_undistortion(rig)
    return blobs, np.array(marker, dtype=np.int64)


def markers_of_points(m, marker: NDArray[np.int64]) -> list[set[int]]:  # type: ignore[no-untyped-def]
    """The true markers behind each point's blobs."""
    return [set(marker[r[r >= 0]].tolist()) for r in m.blob_rows]


def seed_markers(rng: np.random.Generator, n: int = 10) -> NDArray[np.float64]:
    """Markers on a performer in the seed's volume (around (0, 0, 1), within 0.5 m)."""
    return np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.4, 0.4, (n, 3))


# --------------------------------------------------------------------------- the seed's tests


def test_seed_two_cameras_all_markers_visible() -> None:
    rig = seed_rig()
    rng = np.random.default_rng(1)
    points = seed_markers(rng)
    blobs, marker = frame_blobs(rig, points, rng)
    m = match(blobs, rig)
    assert len(m) == 10
    assert all(len(s) == 1 and -1 not in s for s in markers_of_points(m, marker))
    truth = points[[next(iter(s)) for s in markers_of_points(m, marker)]]
    err_mm = np.linalg.norm(m.points_world - truth, axis=1) * 1000
    assert err_mm.max() < 5.0
    assert np.all(m.n_cameras == 2) and np.all(m.prediction == -1)


def test_seed_two_cameras_one_false_blob() -> None:
    rig = seed_rig()
    rng = np.random.default_rng(2)
    points = seed_markers(rng)
    blobs, marker = frame_blobs(rig, points, rng, extra={"right": [(150.0, 300.0)]})
    m = match(blobs, rig)
    sets = markers_of_points(m, marker)
    assert len(m) == 10 and all(len(s) == 1 and -1 not in s for s in sets)
    assert sorted(next(iter(s)) for s in sets) == list(range(10))
    false_row = int(np.flatnonzero(marker == -1)[0])
    assert false_row in m.unused_rows


def epipolar_plane_markers(rig: Rig, n: int = 6) -> NDArray[np.float64]:
    """``n`` markers in one epipolar plane of the two cameras, spread across the volume."""
    c1, c2 = (cam.center_world for cam in rig.cameras)
    x0 = np.array([0.0, 0.0, 1.0])
    base = (c2 - c1) / np.linalg.norm(c2 - c1)
    towards = x0 - c1 - base * ((x0 - c1) @ base)
    towards /= np.linalg.norm(towards)
    mid = (c1 + c2) / 2
    lateral = np.linspace(-0.5, 0.5, n)
    depth = np.linalg.norm(x0 - mid) + np.array([0.0, 0.12, -0.08, 0.05, -0.1, 0.09])[:n]
    return np.asarray(mid + lateral[:, None] * base + depth[:, None] * towards)


def test_seed_two_cameras_several_blobs_on_one_epipolar_line() -> None:
    rig = seed_rig()
    rng = np.random.default_rng(3)
    points = epipolar_plane_markers(rig)
    blobs, marker = frame_blobs(rig, points, rng)
    # Every pair passes the epipolar gate: geometry alone cannot tell them apart.
    lines = rig.epipolar_lines("left", "right", blobs.for_camera("left").xy_ideal_px)
    right = blobs.for_camera("right").xy_ideal_px
    dist = np.abs(lines[:, :2] @ right.T + lines[:, 2:])
    assert np.all(dist < MatchSettings().epipolar_px)
    m = match(blobs, rig)
    sets = markers_of_points(m, marker)
    assert len(m) == 6 and all(len(s) == 1 for s in sets), sets  # 6/6, as the seed
    # Without the ordering rule the ambiguity is left unmatched.
    assert len(match(blobs, rig, settings=MatchSettings(ambiguous="skip"))) == 0


def test_seed_two_cameras_merged_blob_is_matched_twice() -> None:
    rig = seed_rig()
    rng = np.random.default_rng(4)
    points = seed_markers(rng, 8)
    points[1] = points[0] + [0.012, 0.0, 0.004]  # two markers close together
    blobs, marker = frame_blobs(rig, points, rng, merge={"right": (0, 1)}, noise_px=0.05)
    m = match(blobs, rig, settings=MatchSettings(epipolar_px=4.0, reject_px=3.0))
    merged_row = int(np.flatnonzero(marker == -2)[0])
    users = [k for k in range(len(m)) if merged_row in m.blob_rows[k]]
    assert len(users) == 2
    assert np.all(m.flags[users] & PointFlag.FROM_MERGED)
    left_markers = {
        int(marker[r]) for k in users for r in m.blob_rows[k] if r >= 0 and r != merged_row
    }
    assert left_markers == {0, 1}
    assert len(m) == 8


def test_marker_hidden_behind_another_leaves_the_blob_to_the_nearer() -> None:
    """Two markers in line with one camera: its one blob shows the nearer marker.

    Both points project onto that blob within the noise, so its distance alone picks
    either; the point behind must leave it (a point made of two markers' blobs).
    """
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (1280, 1024), focal_px=1000.0, distortion=False, seed=0)
    rng = np.random.default_rng(8)
    centre = rig.cameras[0].center_world
    wrong = 0
    for _ in range(20):
        points = seed_markers(rng, 6) + np.array([0.0, 0.0, -0.2])
        ray = points[0] - centre
        points[1] = points[0] + 0.08 * ray / np.linalg.norm(ray)  # 8 cm behind, in line
        blobs, marker = frame_blobs(rig, points, rng, hide={rig.names[0]: [1]}, noise_px=0.1)
        m = match(blobs, rig)
        by_marker = {}
        for k, sets in enumerate(markers_of_points(m, marker)):
            assert len(sets) == 1, f"point {k} mixes markers {sets}"
            by_marker[sets.pop()] = k
        front_row = int(np.flatnonzero((marker == 0) & (blobs.camera == 0))[0])
        wrong += front_row not in m.blob_rows[by_marker[0]]
        assert 1 in by_marker  # the hidden marker still has its point, from three cameras
    assert wrong == 0


def test_a_cut_blob_leaves_the_solve_by_its_size() -> None:
    """A marker partly behind the body shows a smaller blob whose centre is off.

    Each marker is cut in one of four cameras: its blob there keeps 60 % of the
    area and its centre moves 1 px. The other cameras' blobs agree on the marker's
    size (area over depth); the cut one leaves the solve, still counted as the
    point's (not unused), and the point is as good as its three clean cameras.
    """
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    rng = np.random.default_rng(12)
    points = seed_markers(rng, 12)
    blobs, marker = frame_blobs(rig, points, rng, noise_px=0.05)
    cam = np.array([rig.index(n) for n in blobs.camera_of_rows])
    depth = np.array(
        [
            np.linalg.norm(points[k] - rig.cameras[c].center_world)
            for k, c in zip(marker, cam, strict=True)
        ]
    )
    area = np.pi * (700.0 * 0.007 / depth) ** 2 * 4.0  # a 14 mm marker, 2x its pixels
    cut = cam == marker % 4
    angle = rng.uniform(0, 2 * np.pi, int(cut.sum()))
    x, y = blobs.x.copy(), blobs.y.copy()
    x[cut] += np.cos(angle)
    y[cut] += np.sin(angle)
    area[cut] *= 0.6
    blobs = blobs.replace(x=x, y=y, xu=x, yu=y, area=area.astype(np.float32))
    errors = {}
    for tol in (0.15, 0.0):
        m = match(blobs, rig, settings=MatchSettings(size_tol=tol))
        sets = markers_of_points(m, marker)
        assert len(m) == 12 and all(len(s) == 1 for s in sets)
        k = np.array([s.pop() for s in sets])
        errors[tol] = np.linalg.norm(m.points_world - points[k], axis=1) * 1000
        if tol:
            assert not np.isin(np.flatnonzero(cut), m.blob_rows).any()  # out of every solve
            assert not np.isin(np.flatnonzero(cut), m.unused_rows).any()  # but explained
            assert np.all(m.n_cameras == 3)
    assert errors[0.15].max() < 0.6  # mm (measured 0.43; 2.7 with the cut blobs)
    assert np.median(errors[0.0]) > 3 * np.median(errors[0.15])  # measured 7.7x


def test_cut_blobs_are_judged_by_the_frames_marker_size() -> None:
    """Three of twelve markers are hidden in one camera and cut in two of the
    other three (70 % and 60 % of the area left). Against the median of the
    point's own three blobs (a cut one), the whole blob looked furthest off and
    left the solve: 75 % of the rendered walk's error in two-camera points was
    such a point, made of two cut blobs while a whole one was there. The
    markers are identical: judged against the frame's marker size, a cut blob
    leaves and the whole one stays."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    kept = 0
    for trial in range(10):
        rng = np.random.default_rng(40 + trial)
        points = seed_markers(rng, 12)
        twice = np.array([0, 1, 2])
        hide = {rig.names[(k + 2) % 4]: [int(k)] for k in twice}
        blobs, marker = frame_blobs(rig, points, rng, noise_px=0.05, hide=hide)
        cam = np.array([rig.index(n) for n in blobs.camera_of_rows])
        depth = np.array(
            [
                np.linalg.norm(points[k] - rig.cameras[c].center_world)
                for k, c in zip(marker, cam, strict=True)
            ]
        )
        area = np.pi * (700.0 * 0.007 / depth) ** 2 * 4.0  # a 14 mm marker, 2x its pixels
        area[np.isin(marker, twice) & (cam == (marker + 3) % 4)] *= 0.7
        area[np.isin(marker, twice) & (cam == marker % 4)] *= 0.6
        whole = np.flatnonzero(np.isin(marker, twice) & (cam == (marker + 1) % 4))
        blobs = blobs.replace(area=area.astype(np.float32))
        m = match(blobs, rig, Predictions(points, 0.004))  # tracked markers
        assert len(m) == 12
        kept += int(np.isin(whole, m.blob_rows).sum())
    assert kept == 30  # every whole blob in its solve; 0 of 30 judged by the group's median


def test_a_blob_flagged_merged_of_one_markers_size_serves_one_point() -> None:
    """In camera 0 marker 1 lies behind marker 0, on its ray: one blob shows
    marker 0, and the detector (lossy video's coarse areas) flags it MERGED. A
    merged blob may serve two points, so marker 1's point took it too. At marker
    0's depth its size is one marker's (the frame's marker size): it holds one,
    and serves marker 0's point alone."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    rng = np.random.default_rng(21)
    points = seed_markers(rng, 12)
    c0 = rig.cameras[0].center_world
    ray = (points[0] - c0) / np.linalg.norm(points[0] - c0)
    points[1] = points[0] + 0.12 * ray  # behind marker 0 in camera 0
    blobs, marker = frame_blobs(rig, points, rng, noise_px=0.05, hide={rig.names[0]: [1]})
    cam = np.array([rig.index(n) for n in blobs.camera_of_rows])
    depth = np.array(
        [
            np.linalg.norm(points[k] - rig.cameras[c].center_world)
            for k, c in zip(marker, cam, strict=True)
        ]
    )
    area = np.pi * (700.0 * 0.007 / depth) ** 2 * 4.0  # a 14 mm marker, 2x its pixels
    front = int(np.flatnonzero((marker == 0) & (cam == 0))[0])
    flags, count = blobs.flags.copy(), blobs.count.copy()
    flags[front] |= int(BlobFlag.MERGED)
    count[front] = 2
    blobs = blobs.replace(area=area.astype(np.float32), flags=flags, count=count)
    m = match(blobs, rig, Predictions(points, 0.004))
    users = np.flatnonzero(m.blob_rows[:, 0] == front)
    assert len(users) == 1  # 2 when the flag is trusted
    assert markers_of_points(m, marker)[users[0]] == {0}


def test_of_two_merged_blobs_around_a_marker_both_leave_its_group() -> None:
    """A marker 12 mm from a neighbour: two of four cameras see the pair as one
    merged blob centred between them. The predicted group takes all four; the
    merged blobs must leave it first, not the camera with the largest residual
    (with two off-centre blobs the least-squares point lies between, and a right
    camera often shows it: 20 of these 40 frames were more than 1 mm off)."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    errors = []
    for trial in range(40):
        rng = np.random.default_rng(100 + trial)
        points = seed_markers(rng, 8)
        d = rng.normal(size=3)
        points[1] = points[0] + 0.012 * d / np.linalg.norm(d)
        merge = {rig.names[0]: (0, 1), rig.names[3]: (0, 1)}
        blobs, _ = frame_blobs(rig, points, rng, noise_px=0.05, merge=merge)
        m = match(blobs, rig, predictions=Predictions(points, 0.004))
        errors.append(np.linalg.norm(m.points_world - points[0], axis=1).min() * 1000)
    assert np.count_nonzero(np.array(errors) > 1.0) <= 2  # measured 1
    assert np.median(errors) < 0.6  # measured 0.38 mm (1.27 before)


def test_two_merged_images_of_one_pair_make_no_ghost_between_them() -> None:
    """Two markers 90 mm apart merged into one blob in two of four cameras (seen
    along the line between them), seen apart in a third, hidden in the fourth. The
    two merged blobs are images of the same two markers: they triangulate to a
    consistent point half-way between them, which is no marker (it made a track
    jump from one back-of-waist marker to the other in a rendered walk). Neither
    the leftover pairs nor the merged-blob pairs may make a point of them alone.
    (The predicted groups of the two markers fail: their merged blobs lie
    10 px off.)"""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    ghosts = found = 0
    for trial in range(40):
        rng = np.random.default_rng(300 + trial)
        points = seed_markers(rng, 8)
        d = rng.normal(size=3)
        points[1] = points[0] + 0.09 * d / np.linalg.norm(d)
        merge = {rig.names[0]: (0, 1), rig.names[2]: (0, 1)}
        blobs, marker = frame_blobs(
            rig, points, rng, noise_px=0.05, merge=merge, hide={rig.names[3]: [0, 1]}
        )
        m = match(blobs, rig, predictions=Predictions(points, 0.004))
        of = np.where(m.blob_rows >= 0, marker[np.maximum(m.blob_rows, 0)], -3)
        ghosts += int(np.count_nonzero(((of == -2) | (of == -3)).all(axis=1)))
        found += sum(len(s) == 1 for s in markers_of_points(m, marker))
    assert ghosts == 0  # 39 of 40 frames had one before
    assert found >= 40 * 6  # the other six markers, every time


def test_merge_ghosts_that_empty_views_contradict_go() -> None:
    """Two 40 mm markers 50 mm apart, turning, seen by eight cameras: where two
    cameras see them merged, those two merged blobs meet half-way between the
    markers, a point the cameras that see the pair apart contradict (nothing
    there). ``contradict_views`` drops such points and keeps every real one."""
    from opticap.synth.observe import ObservationModel, observe
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(8, (720, 480), seed=3)
    t = np.arange(40) / 50.0
    centre = np.stack([0.3 * np.sin(np.pi * t), 0.2 * t, 1.0 + 0.0 * t], axis=1)
    turn = 2 * np.pi * 0.4 * t
    half = 0.025 * np.stack([np.cos(turn), np.sin(turn), 0.0 * t], axis=1)
    truth = np.stack([centre + half, centre - half], axis=1)
    model = ObservationModel(
        marker_diameter_m=0.04, noise_px=0.1, drop_rate=0.0, false_per_camera_frame=0.0,
        static_reflections=0, seed=1,
    )  # fmt: skip
    obs = observe(truth, rig, model, fps=50.0)
    assert np.count_nonzero(obs.blobs.count >= 2) > 100  # merged often

    def ghosts_and_found(views: int) -> tuple[int, int, int]:
        p = match_take(obs.blobs, rig, MatchSettings(contradict_views=views))
        miss = np.linalg.norm(p.points_world[:, None, :] - truth[p.frame], axis=-1).min(axis=1)
        two = p.n_cameras == 2
        return (
            int(np.count_nonzero(miss > 0.015)),
            int(np.count_nonzero(miss <= 0.015)),
            int(np.count_nonzero((miss > 0.015) & two)),
        )

    ghosts_off, found_off, two_off = ghosts_and_found(0)
    ghosts_on, found_on, two_on = ghosts_and_found(2)
    assert two_off >= 20 and two_on <= two_off // 4  # 29 -> 5 two-camera ghosts
    assert ghosts_on < ghosts_off
    assert found_on == found_off == 80  # every real marker, every frame


def test_contradict_views_is_a_whole_number() -> None:
    with pytest.raises(ValueError, match="contradict_views"):
        MatchSettings(contradict_views=-1)
    with pytest.raises(ValueError, match="contradict_views"):
        MatchSettings(contradict_views=1.5)  # type: ignore[arg-type]


def test_blobs_held_for_two_tracks_make_no_ghost() -> None:
    """Two tracked markers, each seen by one camera only, whose two blobs lie on
    one epipolar line (the pelvis markers of a rendered walk, at one height, ring
    cameras): they triangulate to a consistent point far from both predictions,
    which took the blobs that should update each track along its ray and lived
    long enough to become a track. Held for their predictions, they make no
    point and stay unused for the tracker."""
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, distortion=False, seed=0)
    ghosts = {True: 0, False: 0}
    for trial in range(20):
        rng = np.random.default_rng(500 + trial)
        points = seed_markers(rng, 8)
        ghost = points[0].copy()
        for k, cam in ((0, rig.cameras[0]), (1, rig.cameras[1])):
            ray = ghost - cam.center_world
            points[k] = ghost + rng.uniform(0.12, 0.2) * ray / np.linalg.norm(ray)
        hide = {rig.names[0]: [1], rig.names[1]: [0], rig.names[2]: [0, 1], rig.names[3]: [0, 1]}
        blobs, marker = frame_blobs(rig, points, rng, noise_px=0.05, hide=hide)
        for hold in (True, False):
            m = match(blobs, rig, Predictions(points, 0.004), MatchSettings(hold=hold))
            made = [s == {0, 1} for s in markers_of_points(m, marker)]
            ghosts[hold] += sum(made)
            if hold:
                lone = np.flatnonzero((marker == 0) | (marker == 1))
                assert set(lone.tolist()) <= set(m.unused_rows.tolist())
    assert ghosts[False] >= 15  # the ghost, nearly every time
    assert ghosts[True] == 0


# --------------------------------------------------------------------------- degenerate input


def test_zero_blobs_and_one_camera_only() -> None:
    rig = seed_rig()
    empty = Blobs.empty(rig.names)
    m = match(empty, rig)
    assert len(m) == 0 and m.blob_rows.shape == (0, 2) and m.points_world.shape == (0, 3)
    rng = np.random.default_rng(5)
    blobs, _ = frame_blobs(rig, seed_markers(rng), rng, hide={"right": list(range(10))})
    m = match(blobs, rig)
    assert len(m) == 0 and len(m.unused_rows) == 10


def test_camera_with_nan_detections_is_ignored() -> None:
    from opticap.synth.rigs import ring_rig

    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    rng = np.random.default_rng(6)
    points = seed_markers(rng)
    blobs, marker = frame_blobs(rig, points, rng)
    bad = blobs.camera_of_rows == rig.names[0]
    xu, yu = blobs.xu.copy(), blobs.yu.copy()
    xu[bad] = yu[bad] = np.nan
    m = match(blobs.replace(xu=xu, yu=yu), rig)
    sets = markers_of_points(m, marker)
    assert len(m) == 10 and all(len(s) == 1 for s in sets)
    assert np.all(m.blob_rows[:, 0] == -1) and np.all(m.n_cameras == 3)
    assert set(np.flatnonzero(bad)) <= set(m.unused_rows.tolist())


def parallel_rig() -> Rig:
    """Two cameras, one 1 m behind the other on the same line of sight."""
    K = np.array([[700.0, 0, 359.5], [0, 700.0, 239.5], [0, 0, 1]])
    cams = []
    for name, y in (("front", -2.0), ("back", -3.0)):
        R, t = look_at([0.0, y, 1.0], [0.0, 0.0, 1.0])
        cams.append(Camera(name, (720, 480), K, np.zeros(5), R, t))
    return Rig(cams)


def test_blobs_at_the_epipole_give_no_unflagged_point() -> None:
    rig = parallel_rig()
    rng = np.random.default_rng(7)
    # A marker on the common optical axis (at both epipoles) and two off it.
    points = np.array([[0.0, 0.5, 1.0], [0.3, 0.4, 1.2], [-0.25, 0.6, 0.8]])
    blobs, marker = frame_blobs(rig, points, rng, noise_px=0.05)
    m = match(blobs, rig)
    sets = markers_of_points(m, marker)
    for k, s in enumerate(sets):
        if s == {0}:
            assert m.flags[k] & PointFlag.NEAR_BASELINE
        else:
            err = np.linalg.norm(m.points_world[k] - points[next(iter(s))]) * 1000
            assert len(s) == 1 and err < 20.0
    assert {1, 2} <= set().union(*sets)


def test_match_refuses_several_frames_and_foreign_cameras() -> None:
    rig = seed_rig()
    rng = np.random.default_rng(8)
    blobs, _ = frame_blobs(rig, seed_markers(rng), rng)
    two = Blobs.concat([blobs, blobs.replace(frame=np.ones(len(blobs), dtype=np.int64))])
    with pytest.raises(ValueError, match="one frame"):
        match(two, rig)
    with pytest.raises(ValueError, match="not in the rig"):
        match(blobs, Rig([rig["left"], rig["right"].replace(name="other")]))
    with pytest.raises(ValueError, match="epipolar_px"):
        MatchSettings(epipolar_px=0.0)
    with pytest.raises(ValueError, match="size_tol"):
        MatchSettings(size_tol=-0.1)


# --------------------------------------------------------------------------- N cameras


@pytest.fixture(scope="module", params=[4, 8], ids=["4cams", "8cams"])
def real_motion(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(request.param, 150, seed=1)
    return rig, obs, match_take(obs.blobs, rig)


def grouping_score(points, obs):  # type: ignore[no-untyped-def]
    """Share of marker-frames seen by >= 2 cameras that a point groups; points mixing markers."""
    from opticap.evaluate import evaluate_grouping

    g = evaluate_grouping(points.frame, points.blob_rows, obs.markers_of_blob, obs.n_views)
    return g.share, g.n_mixed, g.n_false


def test_real_motion_groups_markers(real_motion) -> None:  # type: ignore[no-untyped-def]
    rig, obs, points = real_motion
    share, mixed, from_false = grouping_score(points, obs)
    print(f"{len(rig)} cameras: {100 * share:.3f} % grouped, {mixed} mixed, {from_false} false")
    # Four cameras and a body hiding a quarter of the markers: many markers are seen by
    # two cameras only. Measured 99.918 % (4 cameras) and 100 % (8), no mixed point.
    # Without the hidden-behind rule 9 points mixed two markers in line with a camera;
    # without counting merged blobs as used by the points on them, 4 ghosts paired
    # a merged blob with another marker's.
    assert share >= 0.999 and mixed == 0
    assert from_false <= 0.003 * len(points)
    # Accuracy of the grouped points.
    truth = obs.truth.positions
    err = []
    for k in range(0, len(points), 7):
        rows = points.blob_rows[k][points.blob_rows[k] >= 0]
        m = obs.marker[rows[0]]
        if m >= 0 and np.all(obs.marker[rows] == m):
            err.append(np.linalg.norm(points.points_world[k] - truth[points.frame[k], m]))
    assert np.median(err) * 1000 < 1.0
    assert np.all(points.residual_px < MatchSettings().reject_px + 1e-9)


def test_predictions_lead_and_are_reported() -> None:
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 3, seed=2)
    matcher = Matcher(rig)
    rng = np.random.default_rng(9)
    f = 2
    truth = obs.truth.positions[f]
    seen = obs.n_views[f] >= 2
    pred = truth[seen] + rng.normal(0, 0.003, (int(seen.sum()), 3))
    rows = np.arange(len(obs.blobs))[obs.blobs.frame_rows(f)]
    m = matcher.match_frame(obs.blobs, rows, predictions=Predictions(pred, 0.005), frame=f)
    marker_ids = np.flatnonzero(seen)
    predicted = m.prediction >= 0
    assert predicted.mean() > 0.9
    assert np.all(m.flags[predicted] & PointFlag.PREDICTED_AID)
    for k in np.flatnonzero(predicted):
        rows_k = m.blob_rows[k][m.blob_rows[k] >= 0]
        assert set(obs.marker[rows_k].tolist()) == {marker_ids[m.prediction[k]]}
    # A prediction far from any marker finds nothing.
    far = matcher.match_frame(obs.blobs, rows, predictions=Predictions([[5.0, 5.0, 5.0]]), frame=f)
    assert np.all(far.prediction == -1)


def test_match_is_deterministic() -> None:
    from opticap.synth.observe import real_motion_take

    rig, obs = real_motion_take(4, 10, seed=3)
    a = match_take(obs.blobs, rig)
    b = match_take(obs.blobs, rig)
    np.testing.assert_array_equal(a.blob_rows, b.blob_rows)
    np.testing.assert_array_equal(a.points_world, b.points_world)


# --------------------------------------------------------------------------- real data


@pytest.mark.skipif(not (BTS / "detections.csv.gz").is_file(), reason=f"no BTS data in {BTS}")
def test_bts_real_take_geometry_alone() -> None:
    """The vendor's own 2D centroids, its calibration and its labelled 3D (every 8th frame)."""
    from opticap.evaluate import evaluate_points
    from opticap.io.rigfile import load_rig
    from opticap.model.trajectories import Trajectories

    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz")
    frames = np.arange(0, 1686, 8)
    blobs = blobs.select(np.isin(blobs.frame, frames)).with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        pos = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = [str(s) for s in npz["labels"]]
    truth = Trajectories.from_positions(pos, labels, 250.0)
    expected = np.zeros(pos.shape[:2], dtype=bool)
    expected[frames] = ~np.isnan(pos[frames, :, 0])
    points = match_take(blobs, rig)
    score = evaluate_points(points, truth, expected=expected)
    print(score.summary())
    assert score.completeness >= 0.98
    assert np.median(points.residual_px) <= 0.131  # the vendor's own median
    # Ghosts: where the vendor reconstructed every one of its 30 markers, any point of
    # ours that is not one of them is a ghost.
    full = frames[(~np.isnan(pos[frames, :, 0])).sum(axis=1) == 30]
    sub = points.select(np.isin(points.frame, full))
    in_full = evaluate_points(
        sub, truth, expected=np.isin(np.arange(1686), full)[:, None] & expected
    )
    assert in_full.false_rate < 0.01, in_full.summary()
