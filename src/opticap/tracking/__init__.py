"""Tracking: points over time, identities kept through occlusion, gaps filled.

:mod:`~opticap.tracking.track` (the Kalman tracker with the matcher in the loop;
its compiled steps in ``_track_kernels``) and :mod:`~opticap.tracking.gapfill`
(gaps filled from a track's own motion and its neighbours).
"""
