"""CPU a process got and time it waited for a core, from the scheduler's own counters.

``/proc/PID/task/TID/schedstat`` holds, per thread, nanoseconds on a CPU and
nanoseconds runnable but waiting on a run queue. Summed over a process's
threads (ZeroMQ's I/O threads included) they separate compute from what
sharing the cores cost, at nanosecond resolution rather than ``/proc/PID/stat``'s
clock ticks.
"""

from __future__ import annotations

import os


def cpu_and_wait_s(pid: int) -> tuple[float, float]:
    """``(on-CPU seconds, run-queue seconds)`` of every live thread of ``pid``; ``(0, 0)`` when it is gone.

    A thread that has exited is no longer counted, so sample a process while it runs.
    """
    cpu = wait = 0
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0.0, 0.0
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/schedstat") as handle:
                on_cpu, queued, _ = handle.read().split()
        except (OSError, ValueError):
            continue
        cpu += int(on_cpu)
        wait += int(queued)
    return cpu / 1e9, wait / 1e9


def children(pid: int) -> list[int]:
    """Process ids of ``pid``'s live children (every thread's ``children`` list)."""
    found: list[int] = []
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return found
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as handle:
                found += [int(p) for p in handle.read().split()]
        except (OSError, ValueError):
            continue
    return found
