"""A calibration wand waved through the capture volume, rendered by every camera.

The wand carries three collinear markers at known, unequal distances from its
end (so its ends can be told apart), as commercial wands do. Its centre
follows a smooth path that sweeps the volume (sums of seeded sinusoids) and
its direction turns smoothly, so every camera sees it at many places and
angles.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from opticap.model.arrays import F8
from opticap.model.rig import Rig
from opticap.synth.render import RenderSettings
from opticap.synth.scene import Scene

__all__ = ["WandMotion", "write_wand_take"]

#: Marker positions along the wand from its end, metres (a 500 mm wand).
WAND_OFFSETS_M = (0.0, 0.18, 0.5)


@dataclass(frozen=True)
class WandMotion:
    """Positions of the wand's markers at any time.

    Parameters
    ----------
    offsets_m : tuple of float
        Marker positions along the wand, metres.
    extent_m : (3,) float
        Half-size of the box the wand centre sweeps (x, y, z), metres.
    centre_m : (3,) float
        Centre of that box.
    seed : int
    """

    offsets_m: tuple[float, ...] = WAND_OFFSETS_M
    extent_m: tuple[float, float, float] = (0.9, 0.9, 0.6)
    centre_m: tuple[float, float, float] = (0.0, 0.0, 1.1)
    seed: int = 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"wand{i + 1}" for i in range(len(self.offsets_m)))

    def _terms(self) -> tuple[F8, ...]:
        rng = np.random.default_rng(self.seed)
        freq = rng.uniform(0.05, 0.35, (5, 3))  # Hz, per axis: slow sweeps
        phase = rng.uniform(0, 2 * np.pi, (5, 3))
        amp = rng.uniform(0.5, 1.0, (5, 3))
        amp /= amp.sum(axis=0, keepdims=True)
        ang_freq = rng.uniform(0.1, 0.4, (3, 2))
        ang_phase = rng.uniform(0, 2 * np.pi, (3, 2))
        return freq, phase, amp, ang_freq, ang_phase

    def at(self, times_s: ArrayLike) -> F8:
        """Marker centres ``(T, 3 markers, 3)`` in metres at the given times."""
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        freq, phase, amp, ang_freq, ang_phase = self._terms()
        wave = np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])
        centre = np.asarray(self.centre_m) + np.asarray(self.extent_m) * np.sum(
            amp[None] * wave, axis=1
        )
        angles = np.sum(np.sin(2 * np.pi * ang_freq[None] * t[:, None, None] + ang_phase[None]), 1)
        azimuth = np.pi * angles[:, 0]
        elevation = 0.6 * angles[:, 1] / 3.0 * np.pi / 2
        direction = np.stack(
            [
                np.cos(elevation) * np.cos(azimuth),
                np.cos(elevation) * np.sin(azimuth),
                np.sin(elevation),
            ],
            axis=1,
        )
        offsets = np.asarray(self.offsets_m) - 0.5 * (self.offsets_m[0] + self.offsets_m[-1])
        return np.asarray(centre[:, None, :] + offsets[None, :, None] * direction[:, None, :])


def write_wand_take(
    folder: str | Path, rig: Rig, scene: Scene, settings: RenderSettings, workers: int = 1
) -> dict[str, Any]:
    """Render the wand take: ``folder/videos/<camera>.mkv`` and ``folder/truth.npz``.

    The truth file holds ``marker_names``, ``offsets_m``, ``points_world``
    ``(F, 3, 3)`` metres at mid-exposure, and per camera ``xy_px`` ``(C, F, 3, 2)``
    and ``visible_fraction`` ``(C, F, 3)``.
    """
    from dataclasses import replace

    from opticap.fileio import save_npz
    from opticap.synth.jobs import frame_sample_times, render_camera, run_jobs

    folder = Path(folder)
    (folder / "videos").mkdir(parents=True, exist_ok=True)
    fps = scene.rig.fps
    n_frames = int(round(scene.calibration.wand_duration_s * fps))
    wand = WandMotion(seed=scene.seed + 101)
    wand_settings = replace(settings, occluders=False, distractors=0, interlaced=False)
    truth_times, sample_times = frame_sample_times(
        n_frames, fps, wand_settings.exposure_s, wand_settings.blur_samples, False
    )
    jobs = [
        {
            "scene": scene,
            "motion": wand,
            "camera": camera,
            "settings": wand_settings,
            "truth_times": truth_times,
            "sample_times": sample_times,
            "videos": [("lossless", folder / "videos" / f"{camera.name}.mkv")],
            "fps": fps,
            "crf": scene.video.crf,
            "lossless_codec": scene.video.lossless_codec,
            "seed": scene.seed * 1000 + 31 * i + 5,
        }
        for i, camera in enumerate(rig.cameras)
    ]
    results = {r["camera"]: r for r in run_jobs(render_camera, jobs, workers, None, "wand")}
    save_npz(
        folder / "truth.npz",
        "wand-truth",
        1,
        {
            "camera_names": np.array(rig.names),
            "marker_names": np.array(wand.names),
            "offsets_m": np.array(wand.offsets_m),
            "frame_times_s": truth_times,
            "points_world": wand.at(truth_times).reshape(n_frames, len(wand.names), 3),
            "xy_px": np.stack([results[n]["xy_px"] for n in rig.names]),
            "visible_fraction": np.stack([results[n]["visible_fraction"] for n in rig.names]),
        },
        {},
    )
    return {"frames": n_frames, "markers": list(wand.names), "offsets_m": list(wand.offsets_m)}
