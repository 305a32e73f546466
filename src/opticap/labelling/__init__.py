"""Labelling: names for the tracks from a marker set, and rigid segments.

:mod:`~opticap.labelling.label` runs the naming (:func:`~opticap.labelling.label.label`)
and re-exports what it needs from its steps: :mod:`~opticap.labelling.settings`
(the settings and the error), :mod:`~opticap.labelling.pose` (the reference-pose
fit of one frame), :mod:`~opticap.labelling.initial` (names from the reference
pose alone), :mod:`~opticap.labelling.subject` (the subject model and its file),
:mod:`~opticap.labelling.pieces`, :mod:`~opticap.labelling.shapes`,
:mod:`~opticap.labelling.naming` and :mod:`~opticap.labelling.splits` (naming
the take's pieces, splitting the ones that break the model).
:mod:`~opticap.labelling.kabsch` is the one Kabsch / Umeyama fit, and
:mod:`~opticap.labelling.rigid` the rigid bodies (shapes, poses, gaps filled
from a segment's other markers).
"""
