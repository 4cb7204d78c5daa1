"""Bounded records of what went wrong in a run: counts by kind, the first few details, throttled logs.

A peer decides how often a failure happens (a hello and a bye per millisecond
each lose a "worker"), so nothing here grows with what arrives: a
:class:`FailureLog` keeps a count per kind and the text of the first
``keep`` failures only, and logs the first ``log_first`` of each kind one by one,
then only counts them (:meth:`FailureLog.summary_line` says how many at the
end). run.json's ``distributed`` entry and each frame's journal record carry
these bounded views, so their size stays flat whatever a peer sends.

Pure bookkeeping: no socket, no clock.
"""

from __future__ import annotations

import logging
from collections import Counter

#: Details kept for run.json (the counts by kind are always complete).
KEEP_DETAILS = 20
#: Failures of one kind logged one by one before they are only counted.
LOG_FIRST = 10
#: Longest detail kept or logged (a reason may quote what a peer sent).
MAX_DETAIL = 300


class FailureLog:
    """Counts by kind plus the first details, with per-kind log throttling.

    Parameters
    ----------
    logger : logging.Logger
    keep : int
        Details kept (:attr:`first`).
    log_first : int
        Failures of one kind logged before the rest are only counted.
    """

    def __init__(self, logger: logging.Logger, keep: int = KEEP_DETAILS, log_first: int = LOG_FIRST):
        self.logger = logger
        self.keep = keep
        self.log_first = log_first
        self.counts: Counter = Counter()
        self.first: list[str] = []

    def __len__(self) -> int:
        return sum(self.counts.values())

    def record(self, kind: str, detail: str, level: int = logging.WARNING) -> str:
        """Count one failure of ``kind``; keep and log its (truncated) ``detail`` while under the bounds.

        Returns
        -------
        str
            The truncated detail (for a per-frame record).
        """
        detail = detail if len(detail) <= MAX_DETAIL else detail[:MAX_DETAIL - 3] + "..."
        self.counts[kind] += 1
        n = self.counts[kind]
        if len(self.first) < self.keep:
            self.first.append(detail)
        if n <= self.log_first:
            self.logger.log(level, "%s%s", detail,
                            f" (further '{kind}' failures are only counted)" if n == self.log_first else "")
        return detail

    def summary(self) -> dict:
        """``{"counts": {kind: n}, "first": [details]}`` (plain data for run.json)."""
        return {"counts": {k: int(v) for k, v in sorted(self.counts.items())}, "first": list(self.first)}

    def summary_line(self) -> str | None:
        """One line of the counts, or None when nothing failed."""
        if not self.counts:
            return None
        return ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))


class BoundedList:
    """The first ``keep`` items appended, and how many were appended in all (a frame's failures)."""

    def __init__(self, keep: int = 10):
        self.keep = keep
        self.items: list[str] = []
        self.total = 0

    def append(self, item: str) -> None:
        self.total += 1
        if len(self.items) < self.keep:
            self.items.append(item)

    def as_list(self) -> list[str]:
        """The kept items, plus a last line saying how many more there were."""
        more = self.total - len(self.items)
        return self.items + ([f"... and {more} more"] if more else [])
