"""A worker that kills or stops itself at one iteration (a test program, never imported by the runtime).

``python tests/dying_worker.py FRAME:STAGE:ITERATION[:KILL|STOP] --master ENDPOINT [hmcpso-worker options]``

It runs the real ``Worker`` with a host that sends its own process SIGKILL
(default) or SIGSTOP when that iteration of one of its sub-swarms is due, that
is, before the report interval that holds it is computed (the reports before
it have been sent): how the failure tests lose a worker at a chosen point of a
stage.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import workers.worker as worker_module  # noqa: E402
from workers.cli import main  # noqa: E402
from workers.host import SubswarmHost  # noqa: E402

SIGNALS = {"KILL": signal.SIGKILL, "STOP": signal.SIGSTOP}


def parse_when(text: str) -> tuple[tuple[int, int, int], int]:
    """``"frame:stage:iteration[:KILL|STOP]"`` -> ``((frame, stage, iteration), signal)``."""
    fields = text.split(":")
    if len(fields) not in (3, 4):
        raise ValueError(f"{text!r}: expected FRAME:STAGE:ITERATION[:KILL|STOP], e.g. 0:2:3")
    return tuple(int(x) for x in fields[:3]), SIGNALS[(fields[3] if len(fields) == 4 else "KILL").upper()]


class DyingHost(SubswarmHost):
    when: tuple[tuple[int, int, int], int] | None = None

    def _iterations(self, swarm, first, last, state):
        self._maybe_die(first, last)  # before the report interval that holds the iteration
        return super()._iterations(swarm, first, last, state)

    def _maybe_die(self, iteration: int, last: int) -> None:
        when = type(self).when
        if when is not None and when[0][:2] == (self.plan.frame, self.plan.stage) \
                and iteration <= when[0][2] <= last:
            type(self).when = None  # once (a stopped worker that is continued goes on)
            print(f"dying worker: {signal.Signals(when[1]).name} at frame {self.plan.frame} stage "
                  f"{self.plan.stage} iteration {iteration}", file=sys.stderr, flush=True)
            os.kill(os.getpid(), when[1])


class DyingWorker(worker_module.Worker):
    host_class = DyingHost


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: dying_worker.py FRAME:STAGE:ITERATION[:KILL|STOP] --master ENDPOINT ...")
    DyingHost.when = parse_when(sys.argv[1])
    worker_module.Worker = DyingWorker  # what workers.cli builds
    main(sys.argv[2:])
