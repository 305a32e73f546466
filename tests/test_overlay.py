"""Tests for opticap.outputs.overlay: drawing one frame, and overlay videos per camera."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.errors import OpticapError
from opticap.io.frames import SyncedTake, VideoSource
from opticap.io.video import write_video
from opticap.model.blobs import BlobFlag, Blobs
from opticap.model.camera import Camera
from opticap.model.rig import Rig
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs.overlay import (
    BLOB_COLOUR,
    MERGED_COLOUR,
    STATUS_COLOURS,
    UNSEEN_COLOUR,
    OverlaySettings,
    draw_overlay,
    write_overlays,
)
from opticap.synth.rigs import ring_rig

W, H = 160, 120
FPS = 25
N_FRAMES = 6
GREY = 90
NO_HEADER = OverlaySettings(header=False)


def point_at(
    camera: Camera, xy_px: tuple[float, float], depth_m: float = 3.0
) -> NDArray[np.float64]:
    """The world point at ``depth_m`` along the ray through a pixel: it projects to that pixel."""
    origins, directions = camera.rays(np.array([xy_px]))
    return np.asarray(origins[0] + depth_m * directions[0])


def close_to(pixel: NDArray[np.uint8], colour: tuple[int, int, int], tol: int = 40) -> bool:
    return bool(np.all(np.abs(pixel.astype(int) - np.array(colour)) <= tol))


# ------------------------------------------------------------------ draw_overlay
@pytest.fixture
def camera() -> Camera:
    K = np.array([[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]])
    return Camera("cam1", (W, H), K, np.array([-0.1, 0.02, 0.0, 0.0, 0.0]))


def test_draw_overlay_colours_at_known_pixels(camera: Camera) -> None:
    image = np.full((H, W), GREY, dtype=np.uint8)
    seen_xy, predicted_xy, unseen_xy = (40.0, 30.0), (120.0, 30.0), (80.0, 90.0)
    positions = np.array([point_at(camera, xy) for xy in (seen_xy, predicted_xy, unseen_xy)])
    ids = ["SEEN", "PRED", "GONE"]
    status = [Status.MEASURED, Status.PREDICTED, Status.MEASURED]
    # blobs: one 1 px beside SEEN, one beside PRED, a merged one away from all; another
    # camera's blob on GONE that must not count for this camera
    blobs = Blobs(
        frame=[0, 0, 0, 0],
        camera=[0, 0, 0, 1],
        x=[41.0, 120.0, 80.0, 80.0],
        y=[30.0, 31.0, 45.0, 90.0],
        flags=[0, 0, int(BlobFlag.MERGED), 0],
        count=[1, 1, 2, 1],
        area=[np.pi * 8.5**2, np.nan, np.nan, np.nan],
        camera_names=("cam1", "cam2"),
    )
    out = draw_overlay(image, camera, blobs, positions, ids, status, settings=NO_HEADER)

    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert np.all(image == GREY)  # the input is not modified
    assert close_to(out[30, 40], STATUS_COLOURS[Status.MEASURED])
    assert close_to(out[30, 120], STATUS_COLOURS[Status.PREDICTED])
    assert close_to(out[90, 80], STATUS_COLOURS[Status.MEASURED])
    # GONE has no blob of this camera: a red ring of radius arm + 4 = 10 px around it
    assert close_to(out[90, 90], UNSEEN_COLOUR, tol=60)
    assert close_to(out[90, 70], UNSEEN_COLOUR, tol=60)
    # SEEN and PRED have a blob within 3 px: no red ring
    assert not np.any(np.all(out[15:46, 25:56] == UNSEEN_COLOUR, axis=2))
    # blob rings: plain cyan, radius 8.5 + 2.5 px; merged magenta, 5 px (area unknown)
    assert close_to(out[30, 52], BLOB_COLOUR, tol=70)
    assert close_to(out[45, 85], MERGED_COLOUR, tol=70)
    # far from everything, the image is untouched (grey to BGR)
    assert out[110, 5].tolist() == [GREY, GREY, GREY]

    # without blobs nothing is marked unseen
    bare = draw_overlay(image, camera, None, positions, ids, status, settings=NO_HEADER)
    assert close_to(bare[90, 90], (GREY, GREY, GREY), tol=0)
    assert close_to(bare[90, 80], STATUS_COLOURS[Status.MEASURED])


def test_draw_overlay_skips_missing_behind_and_far_markers(camera: Camera) -> None:
    image = np.full((H, W, 3), GREY, dtype=np.uint8)
    inside = point_at(camera, (80.0, 60.0))
    extra = np.array(
        [
            [np.nan, np.nan, np.nan],  # missing
            [0.0, 0.0, -2.0],  # behind the camera
            [30.0, 0.0, 1.0],  # far outside the view: must not fold back into it
            point_at(camera, (40.0, 40.0)),  # MISSING status: not drawn
        ]
    )
    positions = np.vstack([inside, extra])
    status = [Status.MEASURED, Status.MISSING, Status.MEASURED, Status.MEASURED, Status.MISSING]
    # a finite MISSING sample does not come from Trajectories, but draw_overlay must cope
    out = draw_overlay(image, camera, None, positions, list("ABCDE"), status, settings=NO_HEADER)
    only = draw_overlay(image, camera, None, inside[None], ["A"], None, settings=NO_HEADER)
    assert np.array_equal(out, only)
    assert close_to(out[60, 80], STATUS_COLOURS[Status.MEASURED])


def test_draw_overlay_scale_and_header(camera: Camera) -> None:
    image = np.full((H, W), GREY, dtype=np.uint8)
    position = point_at(camera, (40.0, 60.0))[None]
    out = draw_overlay(image, camera, None, position, ["M"], None, scale=2.0)
    assert out.shape == (2 * H, 2 * W, 3)
    # pixel centre x maps to (x + 0.5) * 2 - 0.5: 40 -> 80.5, between columns 80 and 81
    assert close_to(out[121, 80], STATUS_COLOURS[Status.MEASURED], tol=60)
    # the header strip is darkened behind its text
    assert out[2:12, -4].max() < GREY // 2
    assert np.all(out[-1, -1] == GREY)


def test_draw_overlay_rejects_bad_input(camera: Camera) -> None:
    with pytest.raises(OpticapError, match="expected \\(120, 160"):
        draw_overlay(np.zeros((100, 160), np.uint8), camera, None, None, None, None)
    with pytest.raises(OpticapError, match="ids has 1 entries for 2 positions"):
        draw_overlay(np.zeros((H, W), np.uint8), camera, None, np.zeros((2, 3)), ["a"], None)
    with pytest.raises(OpticapError, match="scale"):
        draw_overlay(np.zeros((H, W), np.uint8), camera, None, None, None, None, scale=0)


# ------------------------------------------------------------------ write_overlays
@pytest.fixture
def take(tmp_path: Path) -> tuple[Path, Rig, Blobs, Trajectories]:
    """Two cameras, 6 grey frames each; markers A (seen), B (predicted, seen), C (no blobs)."""
    rig = ring_rig(2, size=(W, H), radius_m=3.0, seed=4)
    rng = np.random.default_rng(0)
    base = np.array([[0.0, 0.0, 0.9], [0.25, 0.1, 1.1], [-0.2, -0.1, 0.6]])
    positions = (
        base[None]
        + 0.01 * np.arange(N_FRAMES)[:, None, None]
        + rng.normal(0, 0.002, (N_FRAMES, 3, 3))
    )
    status = np.tile([Status.MEASURED, Status.PREDICTED, Status.MEASURED], (N_FRAMES, 1))
    traj = Trajectories(
        positions=positions, marker_ids=["A", "B", "C"], status=status, frame_rate=FPS
    )
    rows = []
    for k in range(N_FRAMES):
        for c, name in enumerate(rig.names):
            xy = rig[name].project(positions[k, :2])  # A and B only
            assert np.all(rig[name].in_image(xy, margin=-20))
            for x, y in xy + 0.4:
                rows.append((k, c, x, y))
    frame, cam, x, y = (np.array(col) for col in zip(*rows, strict=True))
    blobs = Blobs(frame=frame, camera=cam, x=x, y=y, camera_names=rig.names)
    videos = tmp_path / "videos"
    videos.mkdir()
    for name in rig.names:
        frames = [np.full((H, W, 3), GREY + 5 * k, np.uint8) for k in range(N_FRAMES)]
        write_video(videos / f"{name}.mkv", frames, fps=FPS)
    return videos, rig, blobs, traj


def test_write_overlays_videos_have_frames_size_and_colours(
    tmp_path: Path, take: tuple[Path, Rig, Blobs, Trajectories]
) -> None:
    videos, rig, blobs, traj = take
    out = tmp_path / "out"
    calls: list[tuple[int, int]] = []
    written = write_overlays(
        out,
        SyncedTake.from_folder(videos),
        rig,
        blobs=blobs,
        traj=traj,
        scale=2.0,
        progress=lambda stage, done, total: calls.append((done, total)),
    )
    assert list(written) == list(rig.names)
    assert sorted(p.name for p in out.iterdir()) == ["overlay-cam1.mp4", "overlay-cam2.mp4"]
    assert calls[-1] == (2 * N_FRAMES, 2 * N_FRAMES) and len(calls) == 2 * N_FRAMES

    for name, path in written.items():
        camera = rig[name]
        with VideoSource(path) as video:
            assert video.frame_count == N_FRAMES
            assert video.size == (2 * W, 2 * H)
            assert video.rate == FPS
            assert video.pixel_format == "yuv420p"
            for k, frame in enumerate(video):
                bgr = frame.bgr().astype(int)
                xy = camera.project(traj.positions[k])
                for j, colour in enumerate(
                    [STATUS_COLOURS[Status.MEASURED], STATUS_COLOURS[Status.PREDICTED]]
                ):
                    u, v = np.rint((xy[j] + 0.5) * 2 - 0.5).astype(int)
                    patch = bgr[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(axis=0)
                    assert np.all(np.abs(patch - colour) < 70), (name, k, j, patch)
                # C has no blob: a red ring 10 px around its cross
                u, v = np.rint((xy[2] + 0.5) * 2 - 0.5).astype(int)
                ring = bgr[v - 12 : v + 13, u - 12 : u + 13].reshape(-1, 3)
                redness = ring[:, 2] - np.maximum(ring[:, 0], ring[:, 1])
                assert redness.max() > 120, (name, k)


def test_write_overlays_mapping_source_frames_and_one_camera(
    tmp_path: Path, take: tuple[Path, Rig, Blobs, Trajectories]
) -> None:
    videos, rig, _, traj = take
    sources = {name: VideoSource(videos / f"{name}.mkv") for name in rig.names}
    written = write_overlays(
        tmp_path / "out", sources, rig, traj=traj, cameras=["cam2"], frames=range(1, 6, 2)
    )
    assert list(written) == ["cam2"]
    with VideoSource(written["cam2"]) as video:
        assert video.frame_count == 3
        assert video.size == (W, H)
        assert video.rate == Fraction(FPS, 2)
        # frames 1, 3, 5 of the source: grey levels 95, 105, 115 away from the drawing
        levels = [int(np.median(f.grey()[H - 10 :, :10])) for f in video]
    assert np.allclose(levels, [GREY + 5, GREY + 15, GREY + 25], atol=3)


def test_camera_missing_from_source_is_an_error_and_writes_nothing(
    tmp_path: Path, take: tuple[Path, Rig, Blobs, Trajectories]
) -> None:
    videos, _, blobs, traj = take
    rig3 = ring_rig(3, size=(W, H), seed=4)
    out = tmp_path / "out"
    with pytest.raises(OpticapError) as error:
        write_overlays(out, SyncedTake.from_folder(videos), rig3, blobs=blobs, traj=traj)
    message = str(error.value)
    assert "'cam3'" in message and "\n" not in message
    assert not out.exists()


def test_other_user_errors_write_nothing(
    tmp_path: Path, take: tuple[Path, Rig, Blobs, Trajectories]
) -> None:
    videos, rig, _, _ = take
    out = tmp_path / "out"
    source = SyncedTake.from_folder(videos)
    with pytest.raises(OpticapError, match=r"not all in the take's frames 0\.\.5"):
        write_overlays(out, source, rig, frames=range(4, 8))
    with pytest.raises(OpticapError, match="'camX' not in the rig"):
        write_overlays(out, source, rig, cameras=["camX"])
    small = Rig([cam.replace(size=(W // 2, H // 2)) for cam in rig])
    with pytest.raises(OpticapError, match="the video is 160x120 but the rig's camera is 80x60"):
        write_overlays(out, source, small)
    assert not out.exists()
