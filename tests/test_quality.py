"""Quality figures (opticap.outputs.quality): reprojection matching, marker figures, warnings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from opticap.errors import OpticapError
from opticap.model.blobs import Blobs
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs.quality import QualitySettings, assess, cameras_seen, reproject
from opticap.synth.rigs import ring_rig

N_FRAMES = 6


def _scene() -> tuple[Rig, Trajectories]:
    rig = ring_rig(4, (720, 480), focal_px=700.0, seed=0)
    t = np.arange(N_FRAMES)[:, None] / 10.0
    base = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 1.2], [-0.3, 0.25, 0.8]])
    pos = base[None] + np.stack([0.2 * t, 0.1 * t, 0.0 * t], axis=-1)
    traj = Trajectories.from_positions(pos, ["A", "B", "C"], 10.0, labelled=True)
    return rig, traj


def _blobs(
    rig: Rig,
    traj: Trajectories,
    noise_px: float = 0.1,
    offset: dict[tuple[int, int, str], tuple[float, float]] | None = None,
    drop: set[tuple[int, int, str]] | None = None,
    extra_per_frame: dict[str, int] | None = None,
    shift: dict[str, float] | None = None,
    seed: int = 0,
) -> tuple[Blobs, np.ndarray]:
    """True projections plus noise; returns the blobs and the (F, M, C, 2) noise added."""
    rng = np.random.default_rng(seed)
    f_n, m_n = traj.n_frames, traj.n_markers
    noise = rng.normal(0.0, noise_px, (f_n, m_n, len(rig), 2))
    frames, cams, xs, ys = [], [], [], []
    for c, cam in enumerate(rig.cameras):
        xy = cam.project(traj.positions.reshape(-1, 3)).reshape(f_n, m_n, 2)
        for f in range(f_n):
            for m in range(m_n):
                key = (f, m, cam.name)
                if drop and key in drop:
                    continue
                d = noise[f, m, c] + np.array((offset or {}).get(key, (0.0, 0.0)))
                d[0] += (shift or {}).get(cam.name, 0.0)
                noise[f, m, c] = d
                frames.append(f)
                cams.append(cam.name)
                xs.append(xy[f, m, 0] + d[0])
                ys.append(xy[f, m, 1] + d[1])
            for k in range((extra_per_frame or {}).get(cam.name, 0)):
                frames.append(f)
                cams.append(cam.name)
                xs.append(20.0 + 30.0 * k)
                ys.append(15.0)
    # Camera order of the table differs from the rig's: identity is by name.
    names = tuple(reversed(rig.names))
    blobs = Blobs.from_camera_names(frame=frames, camera=cams, x=xs, y=ys, camera_names=names)
    return blobs, noise


def test_reproject_residuals_missing_blob_and_gate() -> None:
    rig, traj = _scene()
    drop = {(2, 1, "cam2")}
    offset = {(3, 2, "cam1"): (4.0, 0.0)}
    blobs, noise = _blobs(rig, traj, drop=drop, offset=offset)
    rep = reproject(traj, rig, blobs, gate_px=3.0)
    assert rep.camera_names == rig.names
    assert rep.projected_px.shape == (N_FRAMES, 3, 4, 2)
    assert rep.blob_row.dtype == np.int64
    expected = np.hypot(noise[..., 0], noise[..., 1])
    ok = rep.blob_row >= 0
    np.testing.assert_allclose(rep.residual_px[ok], expected[ok], atol=1e-9)
    c1, c2 = rig.index("cam1"), rig.index("cam2")
    assert rep.blob_row[2, 1, c2] == -1 and np.isnan(rep.residual_px[2, 1, c2])
    assert rep.blob_row[3, 2, c1] == -1  # 4 px away: outside the 3 px gate
    assert int(ok.sum()) == N_FRAMES * 3 * 4 - 2
    # Each matched row is a blob of that frame and camera (by name).
    f, m, c = np.nonzero(ok)
    rows = rep.blob_row[f, m, c]
    assert np.array_equal(blobs.frame[rows], f)
    assert list(blobs.camera_of_rows[rows]) == [rig.names[k] for k in c]
    wide = reproject(traj, rig, blobs, gate_px=5.0)
    assert wide.blob_row[3, 2, c1] >= 0
    assert wide.residual_px[3, 2, c1] == pytest.approx(expected[3, 2, c1])
    assert np.array_equal(cameras_seen(rep), ok)
    assert rep.n_blobs.sum() == len(blobs)


def test_reproject_a_chunk_of_frames_at_a_time_is_the_same(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Frames are matched a chunk at a time (a long take's queries never all held):
    chunks of 3 frames give what one chunk gives, shared blobs included."""
    import opticap.outputs.reprojection as reprojection_module

    rig, traj = _scene()
    blobs, _ = _blobs(rig, traj, drop={(2, 1, "cam2"), (0, 1, "cam3")})
    whole = reproject(traj, rig, blobs, gate_px=1e4)
    monkeypatch.setattr(reprojection_module, "_REPROJECT_FRAMES", 3)
    parts = reproject(traj, rig, blobs, gate_px=1e4)
    assert np.array_equal(parts.blob_row, whole.blob_row)
    np.testing.assert_array_equal(parts.residual_px, whole.residual_px)
    assert (whole.blob_row >= 0).sum() == whole.blob_row.size - 2


def test_a_streamed_take_gives_the_same_figures() -> None:
    """A long take's reprojection is reduced a table of frames at a time (its dense
    arrays never held): the figures and warnings of the whole reprojection, the
    residual median within half a histogram bin; the camera masks the same."""
    from opticap.outputs.quality import RESIDUAL_BIN_PX, summarise, summarise_reprojection

    rig, traj = _scene()
    blobs, _ = _blobs(
        rig, traj, drop={(2, 1, "cam2"), (0, 1, "cam3")}, extra_per_frame={"cam2": 3},
        shift={"cam4": 1.2},
    )  # fmt: skip
    traj = traj.slice_frames(1, N_FRAMES)  # the blobs' first frame lies outside
    chunks = [blobs.for_frames(a, a + 1) for a in range(N_FRAMES)]
    chunks[3] = blobs.for_frames(0, 0)  # a frame without blobs
    streamed = summarise_reprojection(traj, rig, iter(chunks))
    kept = Blobs.concat(chunks, camera_names=blobs.camera_names)
    whole = reproject(traj, rig, kept)
    direct = summarise(whole, traj.present)
    for name in ("matched", "n_blobs", "n_explained", "n_in_image", "n_in_view", "n_seen",
                 "residual_hist"):  # fmt: skip
        assert np.array_equal(getattr(streamed, name), getattr(direct, name)), name
    np.testing.assert_allclose(streamed.residual_sq_sum, direct.residual_sq_sum)
    a, b = assess(traj, rig, reprojection=whole), assess(traj, rig, reprojection=streamed)
    assert a.warnings == b.warnings and a.warnings  # cam4's shift is named
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        assert abs(ca.residual_median_px - cb.residual_median_px) <= RESIDUAL_BIN_PX
        assert abs(ca.residual_p95_px - cb.residual_p95_px) <= RESIDUAL_BIN_PX
        assert ca.residual_rms_px == pytest.approx(cb.residual_rms_px, rel=1e-9)
        assert (ca.blobs, ca.matched, ca.in_image, ca.marker_seen) == (
            cb.blobs, cb.matched, cb.in_image, cb.marker_seen)  # fmt: skip
    assert np.array_equal(cameras_seen(streamed), cameras_seen(whole))


def test_reproject_one_blob_for_two_markers_goes_to_the_nearer() -> None:
    rig, traj = _scene()
    # Marker B's blob in cam3 frame 0 dropped; with a gate that takes in every blob the
    # markers must still not share one, and each keeps its own (the nearest).
    blobs, _ = _blobs(rig, traj, noise_px=0.0, drop={(0, 1, "cam3")})
    rep = reproject(traj, rig, blobs, gate_px=1e4)  # every blob is near every marker
    c3 = rig.index("cam3")
    rows = rep.blob_row[0, :, c3]
    assert len(set(rows[rows >= 0].tolist())) == int((rows >= 0).sum()) == 2
    assert rep.residual_px[0, 0, c3] == pytest.approx(0.0, abs=1e-9)
    assert rep.residual_px[0, 2, c3] == pytest.approx(0.0, abs=1e-9)


def test_reproject_cameras_must_match_by_name() -> None:
    rig, traj = _scene()
    blobs, _ = _blobs(rig, traj)
    with pytest.raises(OpticapError, match="cam4"):
        reproject(traj, rig.subset(["cam1", "cam2", "cam3"]), blobs)


def test_marker_figures_completeness_and_gaps() -> None:
    pos = np.zeros((10, 2, 3))
    pos[2:5, 1] = np.nan
    pos[8, 1] = np.nan
    status = np.where(np.isnan(pos[..., 0]), Status.MISSING, Status.MEASURED).astype(np.uint8)
    status[6, 1] = Status.PREDICTED
    status[7, 0] = Status.FILLED_SPLINE
    status[9, 0] = Status.FILLED_RIGID
    traj = Trajectories.from_positions(pos, ["A", "B"], 10.0, status, labelled=True)
    q = assess(traj)
    a, b = q.marker("A"), q.marker("B")
    assert a.completeness == 1.0 and a.gaps == 0 and a.filled == 2 and a.fills == 2
    assert b.completeness == pytest.approx(0.6)
    assert (b.gaps, b.longest_gap_frames, b.longest_gap_s) == (2, 3, pytest.approx(0.3))
    assert (b.measured, b.predicted) == (5, 1)
    assert q.cameras == ()
    assert q.warnings == ("B is 60 % complete (2 gaps, longest 0.3 s)",)
    relaxed = assess(traj, settings=QualitySettings(min_completeness=0.5))
    assert relaxed.warnings == ()
    json.dumps(q.as_dict(), allow_nan=False)


def test_the_trackers_joins_are_events() -> None:
    traj = Trajectories.from_positions(np.zeros((5, 1, 3)), ["T0001"], 10.0)
    traj = traj.replace(metadata={"stitched": [{"track": "T0001", "joined": "T0007"}]})
    ev = assess(traj).events
    assert ev["n_stitched"] == 1 and ev["stitched"] == [{"track": "T0001", "joined": "T0007"}]
    rejoined = [
        {"frame": 40, "track": "T0001", "joined": "T0009"},
        {"frame": 52, "track": "T0001", "dropped_samples": 4},
    ]
    ev = assess(traj.replace(metadata={"rejoined": rejoined})).events
    assert ev["n_rejoined"] == 1 and ev["rejoined"] == rejoined


def test_the_samples_cut_from_tracks_ends_are_in_the_report() -> None:
    from opticap.outputs.report import _tables

    traj = Trajectories.from_positions(np.zeros((5, 1, 3)), ["T0001"], 10.0)
    q = assess(traj.replace(metadata={"short_ends_cut": 4, "wrong_edges_cut": 2}))
    assert (q.events["short_ends_cut"], q.events["wrong_edges_cut"]) == (4, 2)
    rows = dict((t, r) for t, _, r in _tables(q))["Identity events"]
    assert [r[2] for r in rows if r[0] == "cut"] == [
        "4 samples at tracks' ends (a lost track's short last return)",
        "2 samples at runs' edges (another marker's points)",
    ]
    assert assess(traj).events["wrong_edges_cut"] == 0


def test_a_camera_with_large_residuals_is_named() -> None:
    rig, traj = _scene()
    blobs, _ = _blobs(rig, traj, shift={"cam3": 1.5})
    q = assess(traj, rig, blobs, settings=QualitySettings(min_residuals=5))
    cam3 = q.camera("cam3")
    assert cam3.residual_median_px == pytest.approx(1.5, abs=0.15)
    assert q.camera("cam1").residual_median_px < 0.25
    kinds = [(w.kind, w.camera) for w in q.warning_records]
    assert kinds == [("camera_residual", "cam3")], q.warnings
    assert q.warnings[0].startswith("cam3: median residual 1.5 px")
    quiet = assess(traj, rig, blobs, settings=QualitySettings(min_residuals=5, residual_ratio=50))
    assert quiet.warnings == ()
    json.dumps(q.as_dict(), allow_nan=False)


def test_a_camera_with_many_unexplained_blobs_is_named() -> None:
    rig, traj = _scene()
    blobs, _ = _blobs(rig, traj, extra_per_frame={"cam2": 9})
    q = assess(traj, rig, blobs, settings=QualitySettings(min_residuals=5))
    assert q.camera("cam2").explained_fraction == pytest.approx(0.25)
    assert q.camera("cam1").explained_fraction == 1.0
    assert q.camera("cam2").blobs_per_frame_median == 12
    assert [(w.kind, w.camera) for w in q.warning_records] == [("camera_explained", "cam2")]
    assert "cam2 explains only 25 % of its blobs" in q.warnings[0]


def test_a_camera_that_finds_no_markers_is_named() -> None:
    rig, traj = _scene()
    drop = {(f, m, "cam4") for f in range(N_FRAMES) for m in range(3) if (f + m) % 4}
    blobs, _ = _blobs(rig, traj, drop=drop)
    q = assess(traj, rig, blobs, settings=QualitySettings(min_residuals=1))
    assert q.camera("cam4").found_fraction < 0.3
    assert [(w.kind, w.camera) for w in q.warning_records] == [("camera_found", "cam4")]
    assert q.camera("cam4").marker_seen["A"] == pytest.approx(2 / N_FRAMES)
