"""Labelling: names for the tracks from a marker set, and rigid segments.

:mod:`~opticap.labelling.label` (the subject model, the pose fit and the naming)
and :mod:`~opticap.labelling.rigid` (rigid bodies: Kabsch fits, shapes, poses,
gaps filled from a segment's other markers).
"""
