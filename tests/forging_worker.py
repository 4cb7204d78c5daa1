"""A worker that lies in its reports (a test program, never imported by the runtime).

``python tests/forging_worker.py MODE --master ENDPOINT --name NAME [hmcpso-worker options]``

It computes its sub-swarms honestly (the real ``Worker`` and ``SubswarmHost``) but reports a forged
best: each report's best personal-best cost, and the trail's last cost with it,
is replaced by

* ``negative``: -1.0 (outside the fitness's range, which the master's report checks reject);
* ``better``: half the true cost (inside the range, well formed: only the
  master's re-evaluation of the best can tell);
* ``steer``: half the true cost, but only in the reports that are neither a stage's first (its
  initialisation) nor its last: a lie that can steer the master's swarm (p^S_g) and that only the
  master's spot check can catch (``--spot-check``), since every stage's final bests are honest;
* ``final``: half the true cost in a stage's last report alone, which the outcome reads.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zmq  # noqa: E402

import workers.worker as worker_module  # noqa: E402
from hmcpso_dist.optim.swarm import SwarmState  # noqa: E402
from workers.cli import main  # noqa: E402
from workers.host import SubswarmHost  # noqa: E402

MODES = ("negative", "better", "steer", "final")


class ForgingHost(SubswarmHost):
    mode = "better"

    def _report(self, swarm, t, state, n, trail=None):
        last = t == self.plan.iterations - 1
        if (self.mode == "steer" and (t == 0 or last)) or (self.mode == "final" and not last):
            return super()._report(swarm, t, state, n, trail)  # an honest report
        trail = list(trail or [(state.best_cost, state.best_position)])
        arrays = state.pack()
        costs = arrays["pbest_costs"].copy()
        best = int(costs.argmin())
        forged = -1.0 if self.mode == "negative" else costs[best] * 0.5  # better, steer, final: half
        costs[best] = forged
        arrays["pbest_costs"] = costs
        trail[-1] = (forged, trail[-1][1])
        return super()._report(swarm, t, SwarmState.unpack(arrays), n, trail)


class EagerLink(worker_module.MasterLink):
    """Reconnects every 100 ms, where the runtime backs off to 1 s: a forger started before the master
    binds then joins at the bind, ahead of the master's own ``--local`` workers (which take a second
    to start), so the tests know it gets a sub-swarm in frame 0."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.sock.setsockopt(zmq.RECONNECT_IVL_MAX, 100)


class ForgingWorker(worker_module.Worker):
    host_class = ForgingHost


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in MODES:
        sys.exit(f"usage: forging_worker.py {{{'|'.join(MODES)}}} --master ENDPOINT ...")
    ForgingHost.mode = sys.argv[1]
    worker_module.Worker = ForgingWorker  # what workers.cli builds
    worker_module.MasterLink = EagerLink  # what the worker connects with
    main(sys.argv[2:])
