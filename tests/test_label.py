"""Labelling: names for tracks from a marker set, without labelled data.

Fast tests label the CMU walk's true positions presented as anonymous tracks
(shuffled, with measurement noise); the slow ones go through the observation
model and the tracker, with body occluders, as a user's take would.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from opticap.cli import main
from opticap.evaluate import evaluate_labels, label_breaks
from opticap.io.rigfile import load_rig
from opticap.labelling.label import (
    LabellingError,
    LabelSettings,
    SubjectModel,
    initialise,
    label,
    learn_model,
)
from opticap.model.blobs import Blobs
from opticap.model.markerset import SEED10_FROM_CMU41, builtin_markerset
from opticap.model.trajectories import Status, Trajectories, track_id
from opticap.synth.motion import MotionSampler, cmu_excerpt, place_in_volume
from opticap.synth.observe import real_motion_take
from opticap.tracking.track import track_take

Z_UP = LabelSettings(up=(0.0, 0.0, 1.0))
CMU41 = builtin_markerset("cmu41")


def _walk(n_frames: int = 400, seed: int = 0) -> tuple[np.ndarray, tuple[str, ...]]:
    recorded = place_in_volume(cmu_excerpt())
    points = MotionSampler(recorded).at(np.arange(n_frames) / 100.0)
    rng = np.random.default_rng(seed)
    return points + rng.normal(0.0, 0.0003, points.shape), recorded.names


def _as_tracks(points: np.ndarray, seed: int = 1) -> tuple[Trajectories, np.ndarray]:
    """Anonymous tracks of (F, M, 3) points, in a shuffled order."""
    perm = np.random.default_rng(seed).permutation(points.shape[1])
    ids = [track_id(k + 1) for k in range(points.shape[1])]
    return Trajectories.from_positions(points[:, perm], ids, 100.0), perm


def _mirror_name(name: str) -> str:
    pair = CMU41.mirror(name)
    return pair if pair is not None else name


# --------------------------------------------------------------------------- fast


def test_every_track_of_the_walk_is_named_right_without_labelled_data() -> None:
    points, names = _walk()
    tracks, _ = _as_tracks(points)
    out, model = label(tracks, CMU41, Z_UP)
    truth = Trajectories.from_positions(points, list(names), 100.0)
    score = evaluate_labels(out, truth)
    assert score.n_wrong == 0
    assert score.n_unlabelled == 0
    assert score.agreement == 1.0
    assert out.marker_ids[: len(CMU41.markers)] == CMU41.markers
    assert out.labelled.sum() == len(CMU41.markers)
    record = out.metadata["labelling"]
    assert record["markerset"] == "cmu41"
    assert min(v for v in record["confidence"].values() if v is not None) > 0.9
    assert len(model.pairs) > 60


def test_the_up_axis_is_found_when_not_given() -> None:
    points, names = _walk(200)
    # The same walk in a y-up lab frame.
    y_up = points[..., [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    tracks, _ = _as_tracks(y_up)
    out, _ = label(tracks, CMU41, LabelSettings(up=None))
    truth = Trajectories.from_positions(y_up, list(names), 100.0)
    assert evaluate_labels(out, truth).n_wrong == 0
    assert evaluate_labels(out, truth).agreement == 1.0


def test_left_and_right_follow_the_geometry_a_mirrored_body_gets_mirrored_names() -> None:
    points, names = _walk(300)
    tracks, _ = _as_tracks(points)
    mirrored = points * np.array([1.0, -1.0, 1.0])
    m_tracks, _ = _as_tracks(mirrored)
    fit = initialise(tracks, CMU41, Z_UP)
    m_fit = initialise(m_tracks, CMU41, Z_UP)
    # The reference does not fit a mirror image as well as the body itself ...
    assert m_fit.fit_rms_m > 1.1 * fit.fit_rms_m
    # ... and a marker on the subject's right is named a right marker: the
    # mirrored body's left markers get the right-hand names, never a silent
    # left/right-symmetric fit.
    out, _ = label(m_tracks, CMU41, Z_UP)
    swapped = Trajectories.from_positions(mirrored, [_mirror_name(n) for n in names], 100.0)
    assert evaluate_labels(out, swapped).n_wrong == 0


def test_a_track_that_swaps_markers_is_split_and_both_parts_named_right() -> None:
    # After the first 3 s, from which the subject model is learned (a swap
    # inside that stretch would be learned as the subject's spread).
    points, names = _walk(600)
    i, j = names.index("LWRA"), names.index("LTHI")
    swapped = points.copy()
    swapped[400:, [i, j]] = points[400:, [j, i]]  # one track jumps from wrist to thigh
    tracks = Trajectories.from_positions(
        swapped, [track_id(k + 1) for k in range(len(names))], 100.0
    )
    out, _ = label(tracks, CMU41, Z_UP)
    truth = Trajectories.from_positions(points, list(names), 100.0)
    score = evaluate_labels(out, truth)
    assert score.n_wrong == 0
    assert score.n_unlabelled == 0
    splits = out.metadata["labelling"]["splits"]
    # Both tracks are cut where they swapped (a cut found later on one of
    # them is moved back to where its error began, and its partner cut too).
    assert min(s["frame"] for s in splits) == 400
    assert {s["name"] for s in splits} == {"LWRA", "LTHI"}
    assert {s["track"] for s in splits if s["frame"] == 400} == {track_id(i + 1), track_id(j + 1)}


def test_a_track_that_fits_no_marker_stays_unlabelled_and_is_reported() -> None:
    points, names = _walk(300)
    ghost = np.full((300, 1, 3), np.nan)
    ghost[50:150, 0] = points[50:150, names.index("LANK")] + [0.0, 0.0, 0.9]
    tracks = Trajectories.from_positions(
        np.concatenate([points, ghost], axis=1),
        [track_id(k + 1) for k in range(len(names) + 1)],
        100.0,
    )
    out, _ = label(tracks, CMU41, Z_UP)
    truth = Trajectories.from_positions(points, list(names), 100.0)
    assert evaluate_labels(out, truth).n_wrong == 0
    unlabelled = out.metadata["labelling"]["unlabelled"]
    assert [u["track"] for u in unlabelled] == [track_id(len(names) + 1)]
    assert unlabelled[0]["reason"]
    column = out.marker_ids.index(track_id(len(names) + 1))
    assert not out.labelled[column]
    assert np.isfinite(out.positions[50:150, column]).all()


def test_subject_model_saves_loads_and_is_used(tmp_path) -> None:  # type: ignore[no-untyped-def]
    points, names = _walk(300)
    named = points[:, [names.index(m) for m in CMU41.markers]]
    model = learn_model(named, CMU41, source="test")
    path = model.save(tmp_path / "subject.toml")
    back = SubjectModel.load(path, CMU41)
    assert np.array_equal(back.pairs, model.pairs)
    np.testing.assert_allclose(back.mean_m, model.mean_m, atol=1e-6)
    np.testing.assert_allclose(back.std_m, model.std_m, atol=1e-6)
    tracks, _ = _as_tracks(points)
    out, used = label(tracks, CMU41, Z_UP, model=back)
    assert used is back
    assert out.metadata["labelling"]["model"]["source"] == "test"
    truth = Trajectories.from_positions(points, list(names), 100.0)
    assert evaluate_labels(out, truth).n_wrong == 0


def test_bad_subject_model_files_are_one_line_errors(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.toml"
    bad.write_text("version = 1\nmarkerset = 'davis'\n")
    with pytest.raises(LabellingError, match=r"bad.toml: model is for marker set 'davis'"):
        SubjectModel.load(bad, CMU41)
    bad.write_text("version = 1\nmarkerset = 'cmu41'\n[[pair]]\na = 'LFHD'\nb = 'NOPE'\n")
    with pytest.raises(LabellingError, match=r"pair 1: unknown or missing 'NOPE'"):
        SubjectModel.load(bad, CMU41)
    bad.write_text("not toml [")
    with pytest.raises(LabellingError, match="not TOML"):
        SubjectModel.load(bad, CMU41)


def test_nothing_to_fit_is_a_clear_error() -> None:
    tracks = Trajectories.from_positions(np.zeros((10, 2, 3)), ["T0001", "T0002"], 100.0)
    with pytest.raises(LabellingError, match="four tracks"):
        label(tracks, CMU41, Z_UP)


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="accept_z"):
        LabelSettings(accept_z=0)
    with pytest.raises(ValueError, match="up"):
        LabelSettings(up=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="relabel_frames"):
        LabelSettings(relabel_frames=0)


def test_label_command(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    points, _ = _walk(200)
    tracks, _ = _as_tracks(points)
    src = tracks.save(tmp_path / "tracks.npz")
    out = tmp_path / "labelled.npz"
    model = tmp_path / "subject.toml"
    main(
        [
            "label",
            str(src),
            "--markerset",
            "cmu41",
            "--out",
            str(out),
            "--save-model",
            str(model),
            "--rigid-fill",
        ]
    )
    printed = " ".join(capsys.readouterr().out.split())
    assert "41 of 41 markers of 'cmu41' named" in printed
    labelled = Trajectories.load(out)
    assert labelled.marker_ids[:41] == CMU41.markers
    assert model.exists()
    main(["label", str(src), "--markerset", "cmu41", "--out", str(out), "--json"])
    record = json.loads(capsys.readouterr().out)
    assert record["named"] == record["markers"] == 41 and record["markerset"] == "cmu41"
    assert record["wrote"] == str(out) and record["model"] is None and record["csv"] is None
    with pytest.raises(SystemExit) as exc:
        main(["label", str(src), "--markerset", "nosuchset", "--out", str(out)])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    err = " ".join((captured.out + captured.err).split())
    assert "nosuchset" in err and "error" in err
    with pytest.raises(SystemExit):
        main(["label", str(src), "--markerset", "cmu41", "--out", str(out), "--up", "w"])
    captured = capsys.readouterr()
    assert "--up" in captured.out + captured.err


# --------------------------------------------------------------------------- through the tracker

ARM = ("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN")


@pytest.mark.slow
def test_whole_arm_hidden_50_100_250_frames_comes_back_with_its_names() -> None:
    """The issue's test: 4 cameras, body occluders, tracker, then labelling."""
    names = cmu_excerpt().names
    n_frames = 796
    events = [("L", 100, 50), ("R", 220, 100), ("L", 420, 250)]
    hidden = np.zeros((n_frames, len(names)), dtype=bool)
    for side, start, n in events:
        for m in ARM:
            hidden[start : start + n, names.index(side + m)] = True
    rig, obs = real_motion_take(4, n_frames, seed=1, hidden=hidden)
    tracks = track_take(obs.blobs, rig, 100.0)
    out, _ = label(tracks, CMU41, Z_UP)
    score = evaluate_labels(out, obs.truth)
    assert score.n_wrong == 0
    assert score.n_unlabelled <= 0.01 * score.n_named
    for side, start, n in events:
        back = start + n
        for m in ARM:
            j = out.marker_ids.index(side + m)
            seen = obs.n_views[back : back + 30, names.index(side + m)] >= 2
            named = out.status[back : back + 30, j] == Status.MEASURED
            assert named[seen].mean() >= 0.9, (side + m, start, n)


@pytest.mark.slow
def test_eight_cameras_every_track_named_right() -> None:
    rig, obs = real_motion_take(8, 400, seed=2)
    tracks = track_take(obs.blobs, rig, 100.0)
    out, _ = label(tracks, CMU41, Z_UP)
    score = evaluate_labels(out, obs.truth)
    assert score.n_wrong == 0
    assert score.n_unlabelled <= 0.01 * score.n_named
    assert score.agreement >= 0.999


@pytest.mark.slow
def test_seed_ten_markers_two_cameras_all_named() -> None:
    seed10 = builtin_markerset("seed10")
    rig, obs = real_motion_take(2, 400, seed=3, markers=SEED10_FROM_CMU41)
    tracks = track_take(obs.blobs, rig, 100.0)
    out, _ = label(tracks, seed10, Z_UP)
    score = evaluate_labels(out, obs.truth)
    assert score.n_wrong == 0
    named = [m for m, c in out.metadata["labelling"]["confidence"].items() if c is not None]
    assert sorted(named) == sorted(seed10.markers)
    assert score.n_unlabelled <= 0.01 * score.n_named


def test_poses_command_writes_one_csv_per_rigid_segment(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    points, names = _walk(200)
    named = Trajectories.from_positions(
        points[:, [names.index(m) for m in CMU41.markers]], list(CMU41.markers), 100.0
    )
    src = named.replace(labelled=np.ones(len(CMU41.markers), dtype=bool)).save(
        tmp_path / "labelled.npz"
    )
    main(["poses", str(src), "--markerset", "cmu41", "--out", str(tmp_path / "poses")])
    printed = " ".join(capsys.readouterr().out.split())
    rigid = [s.name for s in CMU41.segments if s.rigid and len(s.markers) >= 3]
    for name in rigid:
        assert (tmp_path / "poses" / f"{name}.csv").exists()
    assert "posed in 200 of 200 frames" in printed
    head = (tmp_path / "poses" / "head.csv").read_text().splitlines()
    assert head[0] == "frame,x,y,z,qx,qy,qz,qw,rms_residual_mm,n_markers"
    assert len(head) == 201
    main(["poses", str(src), "--markerset", "cmu41", "--out", str(tmp_path / "j"), "--json"])
    record = json.loads(capsys.readouterr().out)
    assert list(record["segments"]) == rigid
    head_pose = record["segments"]["head"]
    assert head_pose["posed_frames"] == head_pose["frames"] == 200
    assert head_pose["wrote"] == str(tmp_path / "j" / "head.csv")
    assert head_pose["median_residual_mm"] < 2.0
    with pytest.raises(SystemExit) as exc:
        main(
            ["poses", str(src), "--markerset", "cmu41", "--out", str(tmp_path), "--segment", "tail"]
        )
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert "tail" in captured.out + captured.err


# --------------------------------------------------------------------------- real


BTS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bts-gait9-7cam-ir"


@pytest.mark.skipif(not BTS.is_dir(), reason="needs ../shared/data/bts-gait9-7cam-ir")
def test_real_bts_davis_names_stay_off_the_extra_foot_markers() -> None:
    """The subject wears six unnamed foot markers (the vendor's ``Mk##``: medial
    malleolus, heel, first metatarsal) beside the Davis set's lateral ones. The
    shank's three markers lie near a line, so its shape alone fits a medial
    malleolus as well as the lateral one; held to the body's left-right axis,
    the fit names the lateral markers. Vendor's 3D used only to score."""
    rig = load_rig(BTS / "calibration.toml")
    blobs = Blobs.from_csv(BTS / "detections.csv.gz").with_undistortion(rig)
    with np.load(BTS / "vendor3d.npz") as npz:
        vendor = np.transpose(npz["xyz_m"], (1, 0, 2))
        labels = [str(s) for s in npz["labels"]]
    tracks = track_take(blobs, rig, 250.0)
    davis = builtin_markerset("davis")
    out, _ = label(tracks, davis, LabelSettings(up=(0.0, 1.0, 0.0)))
    named = [j for j, m in enumerate(labels) if not m.startswith("Mk")]
    truth = Trajectories.from_positions(vendor[:, named], [labels[j] for j in named], 250.0)
    score = evaluate_labels(out, truth)
    assert score.agreement > 0.95  # 85 % before the fit held slender segments
    # The vendor's own names trade places in places (left knee 1 / 2 in the
    # first second, c7 / r head back from frame 1366, l mall / l met for 156
    # frames): outside those samples, found from the vendor's 3D alone:
    kept = truth.positions.copy()
    kept[label_breaks(truth, davis)] = np.nan
    outside = evaluate_labels(out, Trajectories.from_positions(kept, truth.marker_ids, 250.0))
    assert outside.agreement >= 0.99, outside
    # Measured samples of named tracks that sit on one of the unnamed markers.
    on_extra = total = 0
    extra = vendor[:, [j for j, m in enumerate(labels) if m.startswith("Mk")]]
    for c in np.flatnonzero(out.labelled):
        p = np.where((out.status[:, c] == Status.MEASURED)[:, None], out.positions[:, c], np.nan)
        d = np.linalg.norm(p[:, None] - extra, axis=-1)
        total += int(np.isfinite(p[:, 0]).sum())
        on_extra += int((np.nan_to_num(d, nan=np.inf).min(axis=1) < 0.015).sum())
    assert on_extra < 0.005 * total, (on_extra, total)


def test_a_slender_segment_keeps_the_body_left_right_axis() -> None:
    """Three markers near a line leave their twist open; the fit takes it from the body."""
    from opticap.labelling.pose import segment_pose, similarity

    rng = np.random.default_rng(3)
    # A shank-like segment in the body frame: along z, one marker 1 cm off the line.
    source = np.array([[0.0, -0.15, 0.45], [0.0, -0.16, 0.28], [0.01, -0.15, 0.07]])
    flexion = np.deg2rad(35.0)  # a turn about the body's left-right (y) axis
    c, s = np.cos(flexion), np.sin(flexion)
    turn = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    target = source @ turn.T + rng.normal(0.0, 0.004, source.shape)
    r, _ = segment_pose(source, target, 1.0, np.array([0.0, 1.0, 0.0]))
    free, _, _ = similarity(source, target, (1.0, 1.0))

    def off_by_deg(rot: np.ndarray) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(rot.T @ turn) - 1) / 2, -1, 1))))

    assert off_by_deg(r) < 3.0
    assert off_by_deg(free) > 3 * off_by_deg(r)  # the markers alone get the twist wrong


def test_a_second_track_on_a_named_marker_stays_unlabelled_as_a_duplicate() -> None:
    """The tracker now and then follows one marker with two tracks for a while; the
    second must not take another (free) name from its neighbours."""
    points, names = _walk(300)
    rbhd = list(names).index("RBHD")
    twin = np.full((300, 1, 3), np.nan)
    twin[120:200, 0] = points[120:200, rbhd] + np.random.default_rng(5).normal(0, 0.001, (80, 3))
    keep = [j for j, m in enumerate(names) if m != "RUPA"]  # its name is free
    tracks, _ = _as_tracks(points[:, keep])
    with_twin = Trajectories.from_positions(
        np.concatenate([tracks.positions, twin], axis=1), [*tracks.marker_ids, "T0999"], 100.0
    )
    out, _ = label(with_twin, CMU41, Z_UP)
    pieces = [p for p in out.metadata["labelling"]["pieces"] if p["track"] == "T0999"]
    assert pieces and all(p["name"] is None for p in pieces)
    assert pieces[0]["reason"].startswith("duplicates RBHD"), pieces[0]["reason"]
    truth = Trajectories.from_positions(points, list(names), 100.0)
    assert evaluate_labels(out, truth).n_wrong == 0
