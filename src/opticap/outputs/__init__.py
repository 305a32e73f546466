"""Outputs other tools and people read: files, the viewer, the report.

:mod:`~opticap.outputs.export` (C3D, TRC, CSV and the JSON record),
:mod:`~opticap.outputs.quality` (reprojection against the blobs, per-camera and
per-marker figures), :mod:`~opticap.outputs.report` and
:mod:`~opticap.outputs.plots` (the HTML and Markdown report, PNG plots),
:mod:`~opticap.outputs.overlay` (videos with the markers drawn on) and
:mod:`~opticap.outputs.viewer` (the 3D viewer in one HTML file).
"""
