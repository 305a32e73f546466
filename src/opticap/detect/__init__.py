"""Marker detection: blobs of colour or infrared markers in every frame, with sub-pixel centres.

Modules: :mod:`~opticap.detect.base` (the interface every detector implements
and the per-frame result), :mod:`~opticap.detect.colour` (the seed's YUV
thresholds), :mod:`~opticap.detect.bright` (bright blobs under IR light),
:mod:`~opticap.detect.filters` (area, shape, border, merged and split blobs),
:mod:`~opticap.detect.mask` (static masks), :mod:`~opticap.detect.run` (a whole
take into a Blobs table, both cores).
"""
