"""A worker that fails in the body calibration's tasks (a test program, never imported by the runtime).

``python tests/calibration_worker.py MODE --master ENDPOINT --name NAME [hmcpso-worker options]``

It runs the real ``Worker`` and computes its tasks honestly, but

* ``die``: kills itself (SIGKILL) when its third ``score`` task comes, before computing it;
* ``better``: halves the costs of every ``score`` result (well formed and inside the range: only the
  master's re-evaluation of a region's new best can tell);
* ``pose``: halves the cost of every ``search`` result;
* ``garbage``: answers every ``score`` task with a result of the wrong size;
* ``stray``: answers every ``score`` task honestly, and also with a result for a task it was never
  sent (another worker's id, or none at all).
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import workers.worker as worker_module  # noqa: E402
from hmcpso_dist.wire import calibration_messages  # noqa: E402
from workers.cli import main  # noqa: E402
from workers.host import SubswarmHost  # noqa: E402

MODES = ("die", "better", "pose", "garbage", "stray")


class FailingHost(SubswarmHost):
    mode = "better"
    scores = 0

    def task(self, message):
        kind = message.meta.get("kind")
        if kind == "score":
            type(self).scores += 1
            if self.mode == "die" and self.scores == 3:
                print("calibration worker: SIGKILL at its third score task", file=sys.stderr, flush=True)
                os.kill(os.getpid(), signal.SIGKILL)
        replies = super().task(message)
        if kind == "score" and self.mode in ("better", "garbage"):
            result = replies[0]
            costs = result.arrays["costs"]
            forged = np.concatenate([costs, costs]) if self.mode == "garbage" else costs * 0.5
            replies = [calibration_messages.score_result(result.run, result.task, forged,
                                                         result.meta["evaluations"])]
        if kind == "score" and self.mode == "stray":
            result = replies[0]
            for task in (result.task - 1, result.task + 10**6):  # the task before went to the other worker
                replies.append(calibration_messages.score_result(result.run, task, result.arrays["costs"] * 0.5,
                                                                 result.meta["evaluations"]))
        if kind == "search" and self.mode == "pose":
            result = replies[0]
            replies = [calibration_messages.search_result(result.run, result.task, result.arrays["pose"],
                                                          float(result.arrays["cost"][0]) * 0.5,
                                                          result.meta["evaluations"])]
        return replies


class FailingWorker(worker_module.Worker):
    host_class = FailingHost


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in MODES:
        sys.exit(f"usage: calibration_worker.py {{{'|'.join(MODES)}}} --master ENDPOINT ...")
    FailingHost.mode = sys.argv[1]
    worker_module.Worker = FailingWorker  # what workers.cli builds
    main(sys.argv[2:])
