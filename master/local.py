"""`hmcpso-master --local N`: N worker processes on this machine, started and stopped with the run.

Each is ``python -m workers.cli --master ENDPOINT`` (the same program as
``hmcpso-worker``), so a local run exercises exactly the code of a cluster run,
over loopback TCP. They are stopped at the end: the master's ``bye`` makes them
exit; one that has not exited after a grace period is terminated, then killed.
If the master itself dies, they notice the closed connection and exit after
their ``--master-timeout``.

``--local`` owns its workers, so one that exits before the run starts (while
the master waits for them to join) is started again, up to
:data:`MAX_RESTARTS` times; a worker that keeps failing is given up, and the
run goes on with those that joined, as it does for a worker lost mid-run.
Which worker runs which sub-swarm never changes a pose (docs/architecture.md,
"Determinism"), so the poses are the same either way.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time

log = logging.getLogger("hmcpso.master")

#: The local workers' niceness. The master's own swarm trails every sub-swarm (its update t
#: needs theirs) and its last updates end the stage, while the workers finish early and wait;
#: when the processes outnumber the cores, the master must not wait for a core behind them.
WORKER_NICENESS = 5

#: Times one local worker is started again after exiting before the run starts.
MAX_RESTARTS = 2

#: Variables a local worker must not inherit from the master's environment (another role's settings).
_NOT_INHERITED = ("HMCPSO_NAME", "HMCPSO_MASTER", "HMCPSO_KEY_NAME")


def auto_split(n_subswarms: int, cores: int) -> tuple[int, int]:
    """``--local auto``: ``(workers, sub-swarms the master runs itself)`` for ``cores`` cores.

    A stage is ``n_subswarms + 1`` equal swarms of work (the master's own
    swarm too) that end together. With a core for the master and one for each
    sub-swarm's worker, each runs one. With fewer cores there are no more
    processes than cores: with more, a report waits milliseconds for its
    sender's or the master's turn on a core at every step of a stage
    (docs/benchmarks.md, "Two cores"), so the master runs a share of the
    sub-swarms beside its own swarm and ``cores - 1`` workers run the rest.
    On 2 cores and 3 sub-swarms: one worker with two, the master with one and
    its own.
    """
    if n_subswarms < 1 or cores < 1:
        raise ValueError("auto_split needs at least one sub-swarm and one core")
    if cores > n_subswarms:
        return n_subswarms, 0
    if cores == 1:
        return 1, 0
    per_process = -(-(n_subswarms + 1) // cores)  # ceil: the swarms over the processes
    kept = min(per_process - 1, n_subswarms - 1)
    return cores - 1, kept


class LocalWorkers:
    """Start ``n`` local workers connected to ``endpoint``.

    Parameters
    ----------
    n : int
    endpoint : str
        The master's bound endpoint (``tcp://127.0.0.1:PORT``).
    keys : str or Path, optional
        Key folder (the workers use its ``worker.key_secret`` and ``master.key``).
    master_timeout : float
        Seconds a worker waits for a lost master before it exits.
    quiet : bool
        Workers log warnings only.
    """

    def __init__(self, n: int, endpoint: str, *, keys=None, master_timeout: float = 5.0, quiet: bool = True,
                 heartbeat_timeout: float = 2.0):
        self._env = {k: v for k, v in os.environ.items() if k not in _NOT_INHERITED}
        self._args = []
        for i in range(n):
            args = [sys.executable, "-m", "workers.cli", "--master", endpoint, "--name", f"local-{i}",
                    "--master-timeout", str(master_timeout), "--heartbeat-timeout", str(heartbeat_timeout)]
            if keys is not None:
                args += ["--keys", str(keys)]
            if quiet:
                args.append("-q")
            self._args.append(args)
        self.restarts = [0] * n
        self.given_up: set[int] = set()
        self.processes: list[subprocess.Popen] = [self._start(i) for i in range(n)]

    def _start(self, slot: int) -> subprocess.Popen:
        process = subprocess.Popen(self._args[slot], env=self._env, stdin=subprocess.DEVNULL)
        try:
            os.setpriority(os.PRIO_PROCESS, process.pid, WORKER_NICENESS)
        except (AttributeError, OSError):  # not on this platform, or not allowed: only slower
            pass
        log.info("started local worker local-%d (pid %d)", slot, process.pid)
        return process

    def restart_exited(self) -> int:
        """Start again each worker that has exited, at most :data:`MAX_RESTARTS` times each.

        Called while the master waits for its workers to join (``WorkerPool.wait_for``).

        Returns
        -------
        int
            How many workers are given up (exited more often than they may be restarted).
        """
        for slot, process in enumerate(self.processes):
            if slot in self.given_up or process.poll() is None:
                continue
            if self.restarts[slot] >= MAX_RESTARTS:
                log.warning("local worker local-%d exited %d times before the run started (status %s); "
                            "going on without it", slot, self.restarts[slot] + 1, process.returncode)
                self.given_up.add(slot)
                continue
            self.restarts[slot] += 1
            log.warning("local worker local-%d exited before the run started (status %s); starting it again",
                        slot, process.returncode)
            self.processes[slot] = self._start(slot)
        return len(self.given_up)

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.processes]

    def stop(self, grace: float = 5.0) -> None:
        """Wait up to ``grace`` s for the workers to exit (after the master's bye), then terminate/kill."""
        deadline = time.monotonic() + grace
        for process in self.processes:
            try:
                process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.terminate()
        for process in self.processes:
            try:
                process.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                log.warning("local worker pid %d did not stop; killing it", process.pid)
                process.kill()
                process.wait(timeout=2.0)
        bad = [(p.pid, p.returncode) for p in self.processes if p.returncode not in (0, None)]
        for pid, code in bad:
            log.debug("local worker pid %d exited with %s", pid, code)
