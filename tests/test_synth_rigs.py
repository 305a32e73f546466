"""Synthetic rigs: the presets cover the capture volume as the issue describes."""

from __future__ import annotations

import numpy as np
import pytest

from opticap.synth.boards import CharucoSpec, floor_board_pose
from opticap.synth.rigs import preset_rig, ring_rig

PRESETS = ["seed-2cam", "ring-4", "ring-8", "ring-4-hd", "ring-8-hd"]


def volume_points(n: int = 2000, seed: int = 0) -> np.ndarray:
    """Marker positions of a performer within 2 x 2 m, from the floor to 1.9 m."""
    return np.random.default_rng(seed).uniform([-1.0, -1.0, 0.05], [1.0, 1.0, 1.9], (n, 3))


@pytest.mark.parametrize("preset", PRESETS)
def test_presets_see_the_volume_with_big_enough_markers(preset: str) -> None:
    rig = preset_rig(preset, seed=3)
    assert rig.world.definition == "synthetic"
    X = volume_points()
    seen_by = np.zeros(len(X), int)
    for cam in rig:
        seen_by += cam.in_image(cam.project(X), margin=-5)
        dist = np.linalg.norm(X - cam.center_world, axis=1)
        # A 40 mm marker 4 m away is at least 7 px across at 720x480 (more at 1280x1024).
        diameter_px = cam.K[0, 0] * 0.04 / dist
        assert np.all(diameter_px[dist <= 4.0] >= 7.0)
        assert np.all(np.linalg.norm(cam.dist[:2]) > 0)  # realistic distortion
    assert np.mean(seen_by >= 2) > 0.9


@pytest.mark.parametrize("preset", PRESETS[1:])
def test_ring_cameras_are_3_to_4_m_from_the_volume_centre(preset: str) -> None:
    rig = preset_rig(preset)
    centre = np.array([0.0, 0.0, 0.9])
    for cam in rig:
        assert 3.0 <= np.linalg.norm(cam.center_world - centre) <= 4.0


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("preset", PRESETS)
def test_every_camera_sees_the_default_floor_board_whole(preset: str, seed: int) -> None:
    floor_board_pose(
        preset_rig(preset, seed=seed), CharucoSpec(squares=(4, 5), square_m=0.2, marker_m=0.15)
    )


def test_ring_sizes_and_names() -> None:
    for n in (2, 3, 16):
        rig = ring_rig(n)
        assert len(rig) == n and rig.names[-1] == f"cam{n}"
    with pytest.raises(ValueError):
        ring_rig(1)
    with pytest.raises(ValueError):
        preset_rig("ring-5")
