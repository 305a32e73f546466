"""What a blob's ``flags`` say about it (:class:`BlobFlag`), one bit each."""

from __future__ import annotations

import enum

__all__ = ["KNOWN_BLOB_FLAGS", "BlobFlag"]


class BlobFlag(enum.IntFlag):
    """Bits of the ``flags`` column of :class:`Blobs`.

    ``MERGED``
        The blob is probably two or more markers seen as one (``count > 1``).
    ``SPLIT_JOINED``
        The blob was joined from pieces of one marker split apart (motion blur,
        interlacing).
    ``AT_BORDER``
        The blob touches the image border, so its centroid is biased.
    ``MASKED``
        Reserved: the blob lies in a masked image region (a known reflection).
    """

    MERGED = 1
    SPLIT_JOINED = 2
    AT_BORDER = 4
    MASKED = 8


KNOWN_BLOB_FLAGS = int(
    BlobFlag.MERGED | BlobFlag.SPLIT_JOINED | BlobFlag.AT_BORDER | BlobFlag.MASKED
)
