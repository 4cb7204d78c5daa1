"""CPU a process got and time it waited for a core, from the scheduler's own counters.

``/proc/PID/task/TID/schedstat`` holds, per thread, nanoseconds on a CPU and
nanoseconds runnable but waiting on a run queue. Summed over a process's
threads (ZeroMQ's I/O threads included) they separate compute from what
sharing the cores cost, at nanosecond resolution rather than ``/proc/PID/stat``'s
clock ticks.
"""

from __future__ import annotations

import os


class SchedClock:
    """CPU and run-queue seconds of processes, threads that have exited included.

    A thread's counters vanish with it, so the last ones read of every thread are
    kept: a process's figures never go down between two reads (sample it often
    enough to have read each thread before it exits; its main thread lives to the end).
    """

    def __init__(self):
        self.threads: dict[tuple[int, str], tuple[int, int]] = {}

    def read(self, pid: int) -> tuple[float, float]:
        """``(on-CPU seconds, run-queue seconds)`` of ``pid`` so far; its last figures once it has exited."""
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            tids = []
        for tid in tids:
            try:
                with open(f"/proc/{pid}/task/{tid}/schedstat") as handle:
                    on_cpu, queued, _ = handle.read().split()
            except (OSError, ValueError):
                continue
            self.threads[(pid, tid)] = (int(on_cpu), int(queued))
        mine = [v for (p, _), v in self.threads.items() if p == pid]
        return sum(c for c, _ in mine) / 1e9, sum(w for _, w in mine) / 1e9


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
