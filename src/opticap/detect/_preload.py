"""Imported once by :func:`opticap.detect.run.detect_take`'s fork server.

Workers forked from that server start with OpenCV, PyAV, numba and the
detectors' compiled kernels already loaded (about 2.5 s a process otherwise).
"""

from opticap.detect.run import warm_up

warm_up()
