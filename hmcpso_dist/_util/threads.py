"""Independent work in a few threads: the cameras of a frame, the sub-swarms of a stage, the
calibration's candidates. OpenCV, numpy and the compiled kernels release the GIL in their loops,
so a small pool uses the cores that are free.

The results come back in the items' order whatever the threads' timing, so a caller's output
does not depend on how many threads ran it.

The threads are kept for the process's life, not started for each call: a thread that runs
OpenCV and exits leaves about 0.5 kB behind (OpenCV's per-thread state), so a pool a call,
several a frame, grew a long run's memory without end (docs/benchmarks.md, "hmcpso bench
soak"). A call made from inside one of these threads uses the pools one level deeper, so
no thread ever waits for work queued behind itself.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, wait
from typing import TypeVar

__all__ = ["map_in_threads", "thread_count", "usable_cores"]

T = TypeVar("T")
R = TypeVar("R")


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def thread_count(threads: int | None, items: int) -> int:
    """How many threads run ``items`` jobs: ``threads`` (None: one per usable core), at most one per job.

    Parameters
    ----------
    threads : int or None
        1 runs serially (in the caller's thread).
    items : int
    """
    wanted = usable_cores() if threads is None else int(threads)
    if wanted < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    return max(1, min(wanted, items))


def map_in_threads(function: Callable[[T], R], items: Iterable[T], threads: int | None = None) -> list[R]:
    """``[function(item) for item in items]``, run in up to ``threads`` threads (see :func:`thread_count`).

    An exception in any call is raised here, after every call has finished.
    """
    items = list(items)
    count = thread_count(threads, len(items))
    if count == 1:
        return [function(item) for item in items]
    futures = [_pool(getattr(_where, "depth", 0), count).submit(function, item) for item in items]
    wait(futures)
    return [future.result() for future in futures]


_where = threading.local()  # .depth: 1 + the depth of the pool the current thread belongs to
_pools: dict[tuple[int, int], ThreadPoolExecutor] = {}
_pools_lock = threading.Lock()


def _pool(depth: int, count: int) -> ThreadPoolExecutor:
    # One pool per nesting depth and size, made on first use and kept: its threads start once.
    with _pools_lock:
        pool = _pools.get((depth, count))
        if pool is None:
            pool = _pools[depth, count] = ThreadPoolExecutor(
                count, thread_name_prefix=f"hmcpso-threads-{depth}", initializer=_enter, initargs=(depth + 1,))
        return pool


def _enter(depth: int) -> None:
    _where.depth = depth
