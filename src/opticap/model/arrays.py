"""Short names for the NumPy array types that signatures use, after NumPy's type codes.

``F8`` is an array of float64 (NumPy's ``"f8"``), ``I8`` of int64, ``B1`` of bool, and so
on. One home for them keeps a compiled kernel's signature on a line or two, and the names
mean the same in every module:

>>> import numpy as np
>>> from opticap.model.arrays import F8
>>> F8.__args__[1] == np.dtype[np.float64]
True
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["B1", "F4", "F8", "I2", "I4", "I8", "IP", "U1", "U2"]

F8 = NDArray[np.float64]
F4 = NDArray[np.float32]
I8 = NDArray[np.int64]
I4 = NDArray[np.int32]
I2 = NDArray[np.int16]
IP = NDArray[np.intp]
U1 = NDArray[np.uint8]
U2 = NDArray[np.uint16]
B1 = NDArray[np.bool_]
