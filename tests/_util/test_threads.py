"""_util.threads.map_in_threads: results in order, errors after every call, threads kept, calls nested."""

from __future__ import annotations

import ctypes
import threading
import time

import cv2
import numpy as np
import pytest

from hmcpso_dist._util.threads import map_in_threads


def test_results_come_back_in_order_whatever_the_timing():
    def slow_first(i):
        time.sleep(0.02 if i == 0 else 0.0)
        return i * i

    assert map_in_threads(slow_first, range(6), 3) == [0, 1, 4, 9, 16, 25]
    assert map_in_threads(slow_first, range(6), 1) == [0, 1, 4, 9, 16, 25]


def test_an_error_is_raised_after_every_call_has_finished():
    finished = []

    def fail_first(i):
        if i == 0:
            raise ValueError("camera 0")
        time.sleep(0.05)
        finished.append(i)
        return i

    with pytest.raises(ValueError, match="camera 0"):
        map_in_threads(fail_first, range(3), 3)
    assert sorted(finished) == [1, 2]


def test_the_threads_are_kept_between_calls():
    # A thread a call, several calls a frame, would start hundreds of thousands of threads in a
    # long run (and OpenCV leaves memory behind for each one that exits).
    seen = set()  # the Thread objects themselves (an OS thread id is reused once its thread exits)
    for _ in range(50):
        seen.update(map_in_threads(lambda _: threading.current_thread(), range(2), 2))
    assert len(seen) <= 2


def test_a_call_from_inside_a_pool_thread_does_not_wait_behind_itself():
    # Every outer thread waits for an inner call; with one pool for both this would deadlock.
    def outer(i):
        return sum(map_in_threads(lambda j: i * 10 + j, range(2), 2))

    done = []
    runner = threading.Thread(target=lambda: done.append(map_in_threads(outer, range(2), 2)), daemon=True)
    runner.start()
    runner.join(timeout=20)
    assert done == [[1, 21]]


def _heap_in_use() -> int:
    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                           "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = MallInfo2
    return libc.mallinfo2().uordblks


def test_opencv_in_the_threads_does_not_grow_the_heap():
    try:
        _heap_in_use()
    except (OSError, AttributeError):
        pytest.skip("glibc's mallinfo2 is not available here")
    image = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)

    def opencv(_):
        return cv2.boundingRect((cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) > 100).astype(np.uint8))

    for _ in range(200):  # the pools and OpenCV's per-thread state are made here
        map_in_threads(opencv, range(2), 2)
    before = _heap_in_use()
    for _ in range(2000):
        map_in_threads(opencv, range(2), 2)
    # A thread a call left about 0.5 kB each behind: 2 MB over these 4,000 threads.
    assert _heap_in_use() - before < 256 * 1024
