"""Synthetic take folders: layout, ground truth consistency, videos that decode to the truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from opticap.errors import SceneError
from opticap.io.frames import SyncedTake
from opticap.io.rigfile import load_rig
from opticap.model.blobs import Blobs
from opticap.model.trajectories import Trajectories
from opticap.synth.scene import RenderScene, Scene, load_scene, scene_from_dict, scene_toml
from opticap.synth.take import frame_sample_times, render_settings, write_take


def write_scene(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def ir_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("ir")
    scene = scene_from_dict(
        {
            "seed": 4,
            "rig": {"preset": "seed-2cam"},
            "motion": {"source": "random", "duration_s": 0.4, "n_markers": 6},
            "markers": {"diameter_mm": 25.0},
            "render": {"mode": "ir", "noise_sigma": 1.0, "distractors": 2},
            "video": {"kinds": ["lossless", "lossy"]},
        }
    )
    write_take(scene, folder / "take", workers=1)
    return folder / "take"


def test_take_layout_and_manifest(ir_take: Path) -> None:
    manifest = json.loads((ir_take / "manifest.json").read_text())
    assert manifest["cameras"] == ["left", "right"]
    assert manifest["frames"] == 10
    for name in manifest["cameras"]:
        assert (ir_take / "videos" / f"{name}.mkv").is_file()
        assert (ir_take / "videos-lossy" / f"{name}.mp4").is_file()
    rig = load_rig(ir_take / "rig.toml")
    assert rig.names == ("left", "right")
    assert load_scene(ir_take / "scene.toml").render.mode == "ir"
    assert not list(ir_take.rglob("*.tmp"))


def test_the_first_frame_of_a_blurred_take_draws_its_markers_whole(tmp_path: Path) -> None:
    """A take that starts at the recording's first sample: the first frame's
    exposure begins before it. Those instants hold the marker where the frame's
    time has it; before, they drew nothing and every marker of frame 0 came out
    at two thirds of its strength (visible fraction 0.67 with three samples)."""
    scene = scene_from_dict(
        {
            "seed": 2,
            "rig": {"preset": "seed-2cam", "fps": 25.0},
            "motion": {"source": "cmu", "duration_s": 0.12},
            "render": {"exposure_ms": 8.0, "blur_samples": 3, "occluders": False},
            "video": {"kinds": ["lossless"]},
        }
    )
    write_take(scene, tmp_path / "take", workers=1)
    fraction = np.load(tmp_path / "take" / "truth" / "image_truth.npz")["visible_fraction"]
    seen = fraction[:, 1] > 0.9  # (cameras, markers) fully in view at frame 1
    assert seen.sum() >= 10
    assert np.all(fraction[:, 0][seen] > 0.9)


def test_truth_is_consistent_with_the_rig(ir_take: Path) -> None:
    rig = load_rig(ir_take / "rig.toml")
    truth = Trajectories.load(ir_take / "truth" / "trajectories.npz")
    image = np.load(ir_take / "truth" / "image_truth.npz")
    assert truth.positions.shape == (10, 6, 3)
    assert bool(np.all(truth.labelled))
    for c, name in enumerate(rig.names):
        projected = rig[name].project(truth.positions.reshape(-1, 3)).reshape(10, 6, 2)
        # The analytic centroid of a sphere's image sits within a fraction of a
        # pixel of its projected centre (perspective and distortion shift it).
        diff = np.linalg.norm(image["xy_px"][c] - projected, axis=-1)
        assert np.nanmax(diff) < 0.2
    blobs = Blobs.load(ir_take / "truth" / "blobs.npz")
    visible = image["visible_fraction"] >= 0.5
    assert len(blobs) == int(visible.sum())


def centroid_errors(take_folder: Path, videos: str) -> np.ndarray:
    """Distances of thresholded intensity centroids in the decoded video from the truth, px."""
    image = np.load(take_folder / "truth" / "image_truth.npz")
    take = SyncedTake.from_folder(take_folder / videos)
    errors = []
    for k, frames in take:
        for c, name in enumerate(take.camera_names):
            grey = frames[name].grey().astype(float)
            for m in range(image["xy_px"].shape[2]):
                if image["visible_fraction"][c, k, m] < 0.999:
                    continue
                x, y = image["xy_px"][c, k, m]
                r = np.sqrt(image["area_px"][c, k, m] / np.pi) + 2
                x0, x1 = int(np.floor(x - r)), int(np.ceil(x + r))
                y0, y1 = int(np.floor(y - r)), int(np.ceil(y + r))
                if x0 < 0 or y0 < 0 or x1 >= grey.shape[1] or y1 >= grey.shape[0]:
                    continue
                win = grey[y0 : y1 + 1, x0 : x1 + 1]
                w = np.clip(win - np.median(grey), 0, None)
                w[w < 20] = 0
                yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
                errors.append(np.hypot((w * xx).sum() / w.sum() - x, (w * yy).sum() / w.sum() - y))
    return np.array(errors)


def test_videos_decode_to_the_true_centroids(ir_take: Path) -> None:
    """Accuracy of the rendered takes, lossless and lossy (a plain centroid, not the detector)."""
    lossless = centroid_errors(ir_take, "videos")
    lossy = centroid_errors(ir_take, "videos-lossy")
    assert len(lossless) > 40 and len(lossy) == len(lossless)
    assert np.median(lossless) < 0.05, f"lossless median {np.median(lossless):.3f} px"
    assert np.median(lossy) < 0.15, f"lossy median {np.median(lossy):.3f} px"


def test_wand_take(tmp_path: Path) -> None:
    scene = scene_from_dict(
        {
            "rig": {"preset": "ring-4"},
            "motion": {"source": "random", "duration_s": 0.2, "n_markers": 2},
            "calibration": {"wand": True, "wand_duration_s": 1.0},
        }
    )
    manifest = write_take(scene, tmp_path / "t", workers=1)
    assert manifest["calibration"]["wand"]["frames"] == 25
    wand = np.load(tmp_path / "t" / "calibration" / "wand" / "truth.npz")
    points = wand["points_world"]
    offsets = wand["offsets_m"]
    lengths = np.linalg.norm(points[:, 1:] - points[:, :1], axis=-1)
    assert np.allclose(lengths, offsets[1:] - offsets[0], atol=1e-12)
    # It sweeps the volume and every camera sees it most of the time.
    assert np.ptp(points[..., :2]) > 0.3
    assert (wand["visible_fraction"] >= 0.5).mean() > 0.8
    assert (tmp_path / "t" / "calibration" / "wand" / "videos" / "cam1.mkv").is_file()


def test_same_scene_same_take(ir_take: Path, tmp_path: Path) -> None:
    scene = load_scene(ir_take / "scene.toml")
    write_take(scene, tmp_path / "again", workers=1)
    a = np.load(ir_take / "truth" / "image_truth.npz")
    b = np.load(tmp_path / "again" / "truth" / "image_truth.npz")
    assert np.array_equal(a["xy_px"], b["xy_px"], equal_nan=True)
    assert np.array_equal(a["visible_fraction"], b["visible_fraction"])
    take_a = SyncedTake.from_folder(ir_take / "videos")
    take_b = SyncedTake.from_folder(tmp_path / "again" / "videos")
    for (_, fa), (_, fb) in zip(take_a, take_b, strict=True):
        assert np.array_equal(fa["left"].grey(), fb["left"].grey())


def test_cmu_take_with_body_occluders(tmp_path: Path) -> None:
    scene = scene_from_dict(
        {
            "seed": 1,
            "rig": {"preset": "ring-4"},
            "motion": {"source": "cmu", "start_s": 2.0, "duration_s": 0.2},
            "render": {"exposure_ms": 8.0, "blur_samples": 3},
        }
    )
    manifest = write_take(scene, tmp_path / "cmu", workers=2)
    assert manifest["frames"] == 5 and len(manifest["markers"]) == 41
    image = np.load(tmp_path / "cmu" / "truth" / "image_truth.npz")
    fraction = image["visible_fraction"]
    # Real takes: most markers seen by most cameras, some hidden by the body.
    assert 0.5 < (fraction >= 0.5).mean() < 0.98
    assert (fraction < 0.01).sum() > 0
    assert ((fraction >= 0.5).sum(axis=0) >= 2).mean() > 0.8


def test_sample_times_centre_on_the_truth() -> None:
    truth, samples = frame_sample_times(3, 25.0, 0.008, 4, interlaced=False)
    assert np.allclose(samples.mean(axis=1), truth)
    assert np.allclose(samples[:, -1] - samples[:, 0], 0.008 * 3 / 4)
    truth, samples = frame_sample_times(3, 25.0, 0.0, 1, interlaced=True)
    assert np.allclose(samples - truth[:, None], [[-0.01, 0.01]])


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[rig]\npreset = 'ring-5'\n", "preset"),
        ("[render]\nmode = 'uv'\n", "render.mode"),
        ("[motion]\nsource = 'cmu'\nduration_s = 60.0\n", "past the end"),
        ("[motion]\nspeed = 3\n", "unknown key"),
        ("[video]\nkinds = ['raw']\n", "video.kinds"),
        ("seed = 'x'\n", "seed"),
        ("[render\n", "not valid TOML"),
        ("[render]\nlight_dir = [0, 0, 0]\n", "render.light_dir"),
        ("[render]\nlight_dir = [1.0, 2.0]\n", "render.light_dir"),
        ("[render]\nlight_dir = [nan, 0.0, 1.0]\n", "render.light_dir"),
        ("[render]\nlight_dir = 'up'\n", "light_dir"),
        ("[render]\nambient = 1.5\n", "render.ambient"),
        ("[render]\nbackground = 'forest'\n", "render.background"),
    ],
)
def test_bad_scenes_name_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    path = write_scene(tmp_path / "scene.toml", text)
    with pytest.raises(SceneError) as info:
        write_take(load_scene(path), tmp_path / "out", workers=1)
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("light", [None, (1.0, -0.5, 2.0)])
def test_light_and_room_round_trip_through_the_scene_file(
    tmp_path: Path, light: tuple[float, float, float] | None
) -> None:
    scene = Scene(render=RenderScene(light_dir=light, ambient=0.2, background="cluttered"))
    text = scene_toml(scene)
    assert ("light_dir" in text) == (light is not None)
    again = load_scene(write_scene(tmp_path / "scene.toml", text))
    assert again.render == scene.render
    settings = render_settings(again)
    assert (settings.light_dir, settings.ambient, settings.background) == (light, 0.2, "cluttered")


def test_scene_files_without_light_and_room_keys_keep_the_headlight_studio(tmp_path: Path) -> None:
    path = write_scene(tmp_path / "scene.toml", "[render]\nmode = 'colour'\nnoise_sigma = 1.0\n")
    settings = render_settings(load_scene(path))
    assert (settings.light_dir, settings.ambient, settings.background) == (None, 0.35, "studio")
    integers = write_scene(tmp_path / "int.toml", "[render]\nlight_dir = [1, 0, 0]\n")
    assert load_scene(integers).render.light_dir == (1.0, 0.0, 0.0)
