"""The one shape of progress report every long step of the library takes.

``progress(stage, done, total)``: ``done`` of ``total`` units of work of the
step named ``stage`` are finished (frames, images, files, bytes); ``total`` is 0
where the step cannot count its work, and ``stage`` then says what happened.
Library code only calls it; the command line draws the bars
(:mod:`opticap.cli`).

Examples
--------
>>> seen = []
>>> report: ProgressCallback = lambda stage, done, total: seen.append((stage, done, total))
>>> report("track", 10, 100)
>>> seen
[('track', 10, 100)]
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["ProgressCallback"]

#: ``progress(stage, done, total)``; ``total`` 0 where the work cannot be counted.
ProgressCallback = Callable[[str, int, int], None]
