"""Calibration: intrinsics from boards, extrinsics and the world frame, wand calibration.

Modules: :mod:`~opticap.calibrate.detect` (chessboard and ChArUco corners),
:mod:`~opticap.calibrate.intrinsics` (Zhang's method per camera),
:mod:`~opticap.calibrate.extrinsics` (the world from a board seen by the
cameras, a camera graph and bundle adjustment), :mod:`~opticap.calibrate.bundle`
(the bundle adjustment's pieces), :mod:`~opticap.calibrate.wand` (wand
calibration) and :mod:`~opticap.calibrate.floor` (the world from a floor board
or an L-frame after a wand calibration).
"""
