"""Static masks: found from a first detection pass, saved and edited as PNG."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from opticap.detect.bright import BrightSettings
from opticap.detect.mask import find_static_mask, load_mask_png, mask_from_blobs, save_mask_png
from opticap.detect.run import detect_take
from opticap.errors import DataFileError
from opticap.io.frames import SyncedTake
from opticap.model.blobs import Blobs
from opticap.synth.scene import scene_from_dict
from opticap.synth.take import write_take


@pytest.fixture(scope="module")
def ir_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("irmask") / "take"
    scene = scene_from_dict(
        {
            "seed": 4,
            "rig": {"preset": "seed-2cam"},
            "motion": {"source": "random", "duration_s": 0.4, "n_markers": 6},
            "markers": {"diameter_mm": 25.0},
            "render": {"mode": "ir", "noise_sigma": 1.0, "distractors": 3},
        }
    )
    write_take(scene, folder, workers=1)
    return folder


def _truth(take: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    image = np.load(take / "truth" / "image_truth.npz")
    return image["xy_px"], image["visible_fraction"]


def test_static_reflections_are_masked_and_markers_kept(ir_take: Path, tmp_path: Path) -> None:
    take = SyncedTake.from_folder(ir_take / "videos")
    first = detect_take(take, dict.fromkeys(take.camera_names, BrightSettings()), workers=1)
    xy_true, visible = _truth(ir_take)
    for c, name in enumerate(take.camera_names):
        size = take.sources[name].size
        mask = mask_from_blobs(first, name, size, frames=take.frames)
        # Three reflections per camera: three separate discs.
        n_discs = cv2.connectedComponents(mask.astype(np.uint8))[0] - 1
        assert n_discs == 3, name
        # Discs of radius 8 px around static places at most a tolerance (1.5 px) wide.
        assert 3 * np.pi * 8**2 < mask.sum() < 3 * np.pi * 10**2
        # No marker centre (visible in any frame) lies in the mask.
        seen = xy_true[c][visible[c] > 0.5]
        ij = np.round(seen).astype(int)
        assert not mask[ij[:, 1], ij[:, 0]].any()
        # Every first-pass blob that is not a marker is inside the mask.
        rows = first.camera == c
        bx, by, bf = first.x[rows], first.y[rows], first.frame[rows]
        near_marker = np.zeros(len(bx), bool)
        for f in np.unique(bf):
            sel = bf == f
            d = np.hypot(
                bx[sel, None] - xy_true[c, f, :, 0][None], by[sel, None] - xy_true[c, f, :, 1][None]
            )
            near_marker[sel] = np.nanmin(d, axis=1) < 2.0
        inside = mask[np.round(by).astype(int), np.round(bx).astype(int)]
        assert np.all(inside | near_marker)
        assert np.all(inside != near_marker)
        masks = {name: mask}
        path = save_mask_png(mask, tmp_path / f"{name}.png")
        assert np.array_equal(load_mask_png(path, size), mask)
        masks[name] = mask
    # The second pass with the masks: only the markers are left.
    masks = {n: load_mask_png(tmp_path / f"{n}.png") for n in take.camera_names}
    second = detect_take(
        take, dict.fromkeys(take.camera_names, BrightSettings()), masks=masks, workers=1
    )
    n_visible = int((visible > 0.5).sum())
    assert len(second) == n_visible


def test_static_rule_fraction_and_moving_blobs() -> None:
    rng = np.random.default_rng(3)
    frames = []
    for k in range(20):
        moving = rng.uniform(20, 180, size=(4, 2))
        static = [[50.3, 60.7]] if k < 16 else []  # there in 16 of 20 frames = 0.8
        jitter = rng.normal(0, 0.3, size=(1, 2))
        frames.append(
            np.concatenate([moving, np.asarray(static).reshape(-1, 2) + jitter[: len(static)]])
        )
    mask = find_static_mask(frames, (200, 150), min_fraction=0.8, radius_px=5.0)
    assert mask[61, 50] and mask[61, 55] and not mask[61, 57]
    assert cv2.connectedComponents(mask.astype(np.uint8))[0] - 1 == 1
    assert not find_static_mask(frames, (200, 150), min_fraction=0.85).any()
    # A marker that stands still for the whole take is masked too (documented caveat).
    still = [np.array([[100.0, 100.0]])] * 10
    assert find_static_mask(still, (200, 150))[100, 100]
    # No frames, empty frames: nothing masked, shape kept.
    assert find_static_mask([], (200, 150)).shape == (150, 200)
    assert not find_static_mask([np.empty((0, 2))] * 5, (200, 150)).any()
    with pytest.raises(ValueError, match="min_fraction"):
        find_static_mask(frames, (200, 150), min_fraction=0.0)
    with pytest.raises(ValueError, match=r"expected shape \(N, 2\)"):
        find_static_mask([np.zeros((3, 3))], (200, 150))


def test_mask_from_blobs_counts_frames_without_blobs() -> None:
    blobs = Blobs(
        frame=[0, 1, 2, 3],
        camera=[0, 0, 0, 0],
        x=[10.0, 10.1, 9.9, 10.0],
        y=[20.0, 20.0, 20.1, 19.9],
        camera_names=("a",),
    )
    assert mask_from_blobs(blobs, "a", (64, 48))[20, 10]
    # The same blobs among ten detected frames are only 40 %: not static.
    assert not mask_from_blobs(blobs, "a", (64, 48), frames=range(10)).any()
    with pytest.raises(ValueError, match="'b'"):
        mask_from_blobs(blobs, "b", (64, 48))


def test_mask_png_edited_in_a_paint_program(tmp_path: Path) -> None:
    mask = np.zeros((48, 64), bool)
    mask[10:20, 30:40] = True
    path = save_mask_png(mask, tmp_path / "cam.png")
    assert not list(tmp_path.glob("*.tmp"))
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None
    assert image.dtype == np.uint8 and image.ndim == 2 and set(np.unique(image)) == {0, 255}
    # Saved again as RGBA with a painted region (a paint program's habit).
    rgba = np.zeros((48, 64, 4), np.uint8)
    rgba[..., 3] = 255
    rgba[mask] = (255, 255, 255, 255)
    rgba[30:35, 5:10] = (250, 250, 250, 255)
    cv2.imwrite(str(tmp_path / "edited.png"), rgba)
    edited = load_mask_png(tmp_path / "edited.png", (64, 48))
    assert edited[10:20, 30:40].all() and edited[30:35, 5:10].all()
    assert edited.sum() == mask.sum() + 25
    with pytest.raises(DataFileError, match=r"edited\.png: the mask is 64x48 px .* 720x480"):
        load_mask_png(tmp_path / "edited.png", (720, 480))
    with pytest.raises(DataFileError, match="no such mask image"):
        load_mask_png(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(DataFileError, match=r"junk\.png: not an image"):
        load_mask_png(tmp_path / "junk.png")
    with pytest.raises(ValueError, match="bool"):
        save_mask_png(mask.astype(np.uint8), tmp_path / "x.png")
