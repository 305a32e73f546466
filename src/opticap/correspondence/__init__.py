"""Correspondence: which blob of each camera is which marker, and where it is in 3D.

:mod:`~opticap.correspondence.match` (epipolar candidates, groups across cameras,
the two-camera ordering rule, predictions from the tracker) and
:mod:`~opticap.correspondence.triangulate` (mid-point and refined
triangulation). Their compiled steps sit beside them (``_match_kernels``, with
``_assignment`` and ``_windows``); ``_records`` holds the records they take.
"""
