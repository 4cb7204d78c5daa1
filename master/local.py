"""`hmcpso-master --local N`: N worker processes on this machine, started and stopped with the run.

Each is ``python -m workers.cli --master ENDPOINT`` (the same program as
``hmcpso-worker``), so a local run exercises exactly the code of a cluster run,
over loopback TCP. They are stopped at the end: the master's ``bye`` makes them
exit; one that has not exited after a grace period is terminated, then killed.
If the master itself dies, they notice the closed connection and exit after
their ``--master-timeout``.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time

log = logging.getLogger("hmcpso.master")

#: Variables a local worker must not inherit from the master's environment (another role's settings).
_NOT_INHERITED = ("HMCPSO_NAME", "HMCPSO_MASTER", "HMCPSO_KEY_NAME")


def available_cores() -> int:
    """The cores this process may run on (its affinity mask, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def auto_workers(n_subswarms: int, cores: int) -> int:
    """``--local auto``: how many workers suit ``cores`` cores for ``n_subswarms`` sub-swarms.

    One sub-swarm a worker, as long as there are two cores or more: the
    sub-swarms of a stage are equal work, so equal processes finish together
    under the kernel's fair share, while a worker holding two sub-swarms would
    be the slowest at half a core (docs/benchmarks.md measures 2 and 3 workers on
    2 cores). On one core, one worker: more would only take turns.
    """
    if n_subswarms < 1 or cores < 1:
        raise ValueError("auto_workers needs at least one sub-swarm and one core")
    return 1 if cores == 1 else n_subswarms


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
        env = {k: v for k, v in os.environ.items() if k not in _NOT_INHERITED}
        self.processes: list[subprocess.Popen] = []
        for i in range(n):
            args = [sys.executable, "-m", "workers.cli", "--master", endpoint, "--name", f"local-{i}",
                    "--master-timeout", str(master_timeout), "--heartbeat-timeout", str(heartbeat_timeout)]
            if keys is not None:
                args += ["--keys", str(keys)]
            if quiet:
                args.append("-q")
            process = subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL)
            self.processes.append(process)
            log.info("started local worker local-%d (pid %d)", i, process.pid)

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
