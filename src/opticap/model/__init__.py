"""The data model every stage stands on: cameras and rigs, the tables the stages pass on.

:mod:`~opticap.model.camera` (a camera: intrinsics, distortion, pose),
:mod:`~opticap.model.rig` (named cameras in one world frame, epipolar geometry),
:mod:`~opticap.model.blobs` (2D detections), :mod:`~opticap.model.points`
(per-frame 3D points), :mod:`~opticap.model.trajectories` (tracks and labelled
markers with a status per sample), :mod:`~opticap.model.markerset` (marker
sets), :mod:`~opticap.model.table` (the frame-sorted columnar table they share)
and :mod:`~opticap.model.geometry` (rotations, cross products, lens polynomials).
"""
