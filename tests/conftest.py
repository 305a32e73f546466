"""Fixtures shared by several test files."""

from __future__ import annotations

from pathlib import Path

import pytest

#: Frame rate of the shared rendered walk.
WALK_FPS = 25.0


@pytest.fixture(scope="session")
def rendered_walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1 s of the CMU walk (41 markers) rendered by ring-4 (720x480, 25 fps) with two
    skin-like distractors: a synthetic take folder (videos/, rig.toml, truth/)."""
    from opticap.synth.scene import scene_from_dict
    from opticap.synth.take import write_take

    folder = tmp_path_factory.mktemp("rendered") / "walk"
    scene = scene_from_dict(
        {
            "seed": 3,
            "rig": {"preset": "ring-4", "fps": WALK_FPS},
            "motion": {"source": "cmu", "duration_s": 1.0},
            "render": {"supersample": 2, "distractors": 2},
        }
    )
    write_take(scene, folder, workers=1)
    return folder
