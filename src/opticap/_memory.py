"""Giving freed memory back to the system between the stages of a long take.

NumPy's arrays under glibc's mmap threshold (dynamic, up to 32 MB) come from the
C heap; when they are freed, the heap keeps their pages, held by the process,
unless something at its top is freed or they are trimmed. A long take churns
many such arrays (a block's columns, a frame range's temporaries), so its
resident memory grows with freed pages nobody uses. :func:`release_freed_memory`
hands them back (glibc's ``malloc_trim``; elsewhere it does nothing).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None where the C library has none."""
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> None:
    """Give the C heap's free pages back to the system (glibc; elsewhere nothing)."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
