"""opticap: passive optical motion capture with identical markers.

The package is organised by pipeline stage. The shared data model lives in
:mod:`opticap.camera` and :mod:`opticap.rig` (cameras and rigs),
:mod:`opticap.frames` (frame sources), :mod:`opticap.blobs`,
:mod:`opticap.points` and :mod:`opticap.trajectories` (what the stages pass on),
and :mod:`opticap.evaluate` (scores against ground truth). The synthetic world
with ground truth is :mod:`opticap.synth`. Conventions (frames, units, pixel
origin) are in ``docs/conventions.md``; file formats in ``docs/formats.md``.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
