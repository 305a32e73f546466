"""The per-frame loop makes the choices it made before it was compiled.

``tests/data/loop_reference.npz`` holds what the NumPy loop (commit 97e2196)
gave on three short takes of the packaged CMU walk, 2, 4 and 8 cameras
(``tools/loop_reference.py`` writes it): every point's blobs from geometry
alone, and every track's statuses, camera counts and positions with the
tracker's predictions. The compiled loop must give the same groups and
statuses, and the same positions (the reference is float32; the covariance
now solved without an eigen-decomposition moves a coasting position by
1e-12 m at most).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "loop_reference.npz"


@pytest.fixture(scope="module")
def results() -> dict[str, np.ndarray]:
    spec = importlib.util.spec_from_file_location(
        "loop_reference", ROOT / "tools" / "loop_reference.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.loop_results()


@pytest.mark.parametrize("n_cameras", [2, 4, 8])
def test_the_loop_gives_what_the_numpy_loop_gave(results, n_cameras: int) -> None:  # type: ignore[no-untyped-def]
    with np.load(REFERENCE) as stored:
        want = dict(stored)
    key = f"c{n_cameras}"
    for name in ("match_frame", "match_rows", "track_status", "track_ncam"):
        assert np.array_equal(results[f"{key}_{name}"], want[f"{key}_{name}"]), name
    got, ref = results[f"{key}_track_xyz"], want[f"{key}_track_xyz"]
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    assert np.allclose(got, ref, rtol=0, atol=1e-6, equal_nan=True)
    assert np.count_nonzero(want[f"{key}_track_status"]) > 1000  # a real take, not an empty one
