"""A frame source that builds frame k+1's maps in a background thread while frame k is searched.

The master computes each frame's maps once (background subtraction, shadows,
edges: OpenCV work that releases the GIL) and sends them to the workers. With
:class:`PrefetchSource` that work overlaps the swarms' search of the previous
frame instead of stalling every worker between frames. Frames are still
prepared one at a time and in order, on one thread, so a map builder that keeps
state from frame to frame sees the same sequence as in ``hmcpso track``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout

from hmcpso_dist.errors import HmcpsoError

log = logging.getLogger("hmcpso.master")


class PrefetchSource:
    """Wraps a ``trackers.loop.FrameSource``: ``prepare(k)`` returns frame k and starts the next one.

    Parameters
    ----------
    source : FrameSource
        Anything with ``prepare(k) -> PreparedFrame`` and ``close()``.
    frames : sequence of int
        The frames the run will ask for, in order (the one after ``k`` is prefetched).
    timeout : float
        Longest wait for one frame's maps, seconds.

    Notes
    -----
    The ``maps_s`` of a returned frame is the time the caller waited for it
    (0 when it was ready), as ``FrameRecord.maps_s`` documents.
    """

    def __init__(self, source, frames: Sequence[int], timeout: float = 600.0):
        self.source = source
        self.frames = list(frames)
        self._next = {k: self.frames[i + 1] for i, k in enumerate(self.frames[:-1])}
        self.timeout = timeout
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hmcpso-prefetch")
        self._pending: dict[int, Future] = {}
        self.prefetched = 0

    def prepare(self, frame: int):
        future = self._pending.pop(frame, None)
        if future is None:
            future = self._executor.submit(self.source.prepare, frame)
        else:
            self.prefetched += 1
        started = time.perf_counter()
        try:
            prepared = future.result(timeout=self.timeout)
        except FutureTimeout:
            raise HmcpsoError(f"frame {frame}: its maps took longer than {self.timeout:.0f} s to build") from None
        waited = time.perf_counter() - started
        following = self._next.get(frame)
        if following is not None and following not in self._pending:
            self._pending[following] = self._executor.submit(self.source.prepare, following)
        return dataclasses.replace(prepared, maps_s=waited)

    def observe(self, frame: int, pose) -> None:
        """Forward a finished frame's pose to the wrapped source (it moves the capture volume)."""
        self.source.observe(frame, pose)

    def close(self) -> None:
        """Stop prefetching (a frame being built is finished, then dropped) and close the source."""
        for future in self._pending.values():
            future.cancel()
        self._pending.clear()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self.source.close()
