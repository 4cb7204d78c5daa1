"""The master's worker pool: who has joined, and what to do with every message that arrives.

:class:`WorkerPool` turns the server's traffic into decisions: a valid
``hello`` of this protocol version joins (``welcome``); a hello of another
version is answered with a ``reject`` naming the versions the master speaks; a
closed connection, a ``bye`` or a repeated hello loses the worker; a ``report``
from a worker goes to the runner; anything else is dropped and counted by kind
(:meth:`master.server.MasterServer.drop`). Every decision is logged: joins,
losses, rejections, drops -- the first few of each kind one by one, the rest
counted (:mod:`master.failures`), so that no peer can grow the log or run.json.
Hellos are rate-limited (:class:`HelloLimiter`: one a second per identity,
``HELLO_RATE`` a second overall), the pool holds ``MAX_WORKERS`` at most, and
protocol versions are integers (``True`` and ``1.0`` are not version 1).

The rules of who is alive and who owns what are :mod:`master.registry`'s; the
barrier is :mod:`master.runner`'s, which hears of every loss through
``on_lost`` so that it can hand the lost worker's sub-swarms on.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable

from hmcpso_dist import wire
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.wire import Expectations, Message, MessageType, run_messages
from master.failures import FailureLog
from master.registry import Registry, WorkerInfo
from master.server import Incoming, MasterServer, show_identity

log = logging.getLogger("hmcpso.master")

POLL_MS = 50  # longest single wait for traffic; every wait loop re-checks its deadline
MAX_NAME = 128
ANSWER_EVERY_S = 1.0  # a peer that floods gets at most one answer (reject / bye) a second
_LOGGED_REJECTIONS = 20
_LOGGED_JOINS = 50  # joins logged one by one (info) before they are logged at debug level only
#: Hellos: at most one a second per identity, and HELLO_RATE a second over all identities (bursts
#: of HELLO_BURST), so a flood of hellos costs the master a bounded number of welcomes and losses.
HELLO_EVERY_S = 1.0
HELLO_RATE, HELLO_BURST = 20.0, 40
#: Workers in the pool at most; a hello beyond it is dropped (``capacity``).
MAX_WORKERS = 256
MAX_REASON = 200  # characters of a peer-supplied text quoted in a reason or log line

#: What a worker may send outside a stage (reports are checked by the runner's stage expectations).
BASE_SPECS = {
    "hello": {"meta": {"name": str, "versions": list}},
    "heartbeat": {},
    "bye": {},
}


class HelloLimiter:
    """Which hellos to take: one a second per identity, ``rate`` a second overall (a token bucket).

    Pure: the caller passes ``now`` (s, monotonic). The per-identity memory is bounded
    (the oldest entries are forgotten first).
    """

    def __init__(self, every_s: float = HELLO_EVERY_S, rate: float = HELLO_RATE, burst: int = HELLO_BURST,
                 remember: int = 4096):
        self.every_s, self.rate, self.burst, self.remember = every_s, rate, float(burst), remember
        self.tokens = float(burst)
        self.stamp: float | None = None
        self._last: OrderedDict[bytes, float] = OrderedDict()

    def allow(self, identity: bytes, now: float) -> tuple[bool, str]:
        """``(taken, why not)`` for a hello from ``identity`` at ``now``."""
        if self.stamp is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        last = self._last.get(identity)
        if last is not None and now - last < self.every_s:
            return False, f"hello again within {self.every_s:g} s"
        if self.tokens < 1.0:
            return False, f"over {self.rate:g} hellos a second overall"
        self.tokens -= 1.0
        self._last[identity] = now
        self._last.move_to_end(identity)
        while len(self._last) > self.remember:
            self._last.popitem(last=False)
        return True, ""


def int_versions(versions: list) -> list[int]:
    """The protocol versions of a hello that are integers (``True`` and ``1.0`` are not)."""
    return [v for v in versions if type(v) is int]


def quoted(value, limit: int = MAX_REASON) -> str:
    """``repr(value)`` cut to ``limit`` characters, for reasons and logs quoting what a peer sent."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


class WorkerPool:
    """The live workers of one run and the handling of their messages.

    Parameters
    ----------
    server : MasterServer
    run_id : str
    welcome_config : dict
        Plain data for every ``welcome`` (settings, cameras, body).
    on_report : callable(WorkerInfo, Message, now)
        Called with every report from a joined worker.
    on_lost : callable(WorkerInfo, reason, kind)
        Called once per lost worker, after it left the registry (``kind``: see :meth:`lose`).

    Attributes
    ----------
    on_result : callable(WorkerInfo, Message, now) or None
        Called with every calibration ``result`` from a joined worker while a calibration hands out
        tasks (``master.calibration``); None: results are dropped as stale.
    """

    def __init__(self, server: MasterServer, run_id: str, welcome_config: dict,
                 on_report: Callable[[WorkerInfo, Message, float], None],
                 on_lost: Callable[[WorkerInfo, str, str], None]):
        self.server = server
        self.run_id = run_id
        self.welcome_config = welcome_config
        self.on_report = on_report
        self.on_lost = on_lost
        self.on_result: Callable[[WorkerInfo, Message, float], None] | None = None
        self.registry = Registry()
        self.expectations = Expectations(BASE_SPECS)
        self.started = False  # the first frame went out: a new worker gets work at the next one
        self.joined = self.lost = self.rejected = 0
        self._answered: dict[bytes, float] = {}
        self.hellos = HelloLimiter()
        #: Every loss and fault of the run: counts by kind, the first details (run.json), throttled logs.
        self.failures = FailureLog(log)

    def __len__(self) -> int:
        return len(self.registry)

    @property
    def workers(self) -> list[WorkerInfo]:
        return self.registry.workers

    def name(self, identity: bytes | None) -> str:
        """A worker's name for logs; ``"the master"`` for None."""
        info = self.registry.get(identity) if identity is not None else None
        return info.name if info else "the master"

    # ------------------------------------------------------------------ traffic

    def handle_traffic(self, timeout_ms: float) -> None:
        """Handle whatever arrived, waiting up to ``timeout_ms`` for it: joins, losses, reports."""
        messages, closed = self.server.poll(timeout_ms)
        for fd in closed:
            info = self.registry.disconnected(fd)
            if info is not None:
                self.lose(info, "connection closed or heartbeat timed out")
        now = time.monotonic()
        for incoming in messages:
            self._handle(incoming, now)

    def wait_for(self, want: int, timeout: float, given_up: Callable[[], int] | None = None) -> None:
        """Block until ``want`` workers have joined; raise after ``timeout`` s.

        ``given_up`` (the run's own ``--local`` workers: ``LocalWorkers.restart_exited``) is asked at
        every poll how many of the ``want`` will never come; the wait then ends once the others have
        joined, and fails at once if none is left to wait for.
        """
        if want <= 0:
            return
        deadline = time.monotonic() + timeout
        if len(self.registry) < want:
            log.info("waiting up to %.0f s for %d worker(s) on %s", timeout, want, self.server.endpoint)
        while True:
            expected = want - (given_up() if given_up is not None else 0)
            if expected <= 0:
                raise HmcpsoError(f"no local worker could start: all {want} exited before joining "
                                  f"{self.server.endpoint} (run hmcpso-worker by hand to see why)")
            if len(self.registry) >= expected:
                break
            if time.monotonic() > deadline:
                raise HmcpsoError(f"only {len(self.registry)} of {want} workers joined {self.server.endpoint} "
                                  f"within {timeout:.0f} s (--join-timeout)")
            self.handle_traffic(POLL_MS)

    def _handle(self, incoming: Incoming, now: float) -> None:
        identity = incoming.identity
        if incoming.message is None:  # another protocol version
            error = incoming.version_error
            self.server.drop("version", identity, error.detail)
            if error.message_type == "hello" and self._may_answer(identity, now):
                self._reject_version(identity, error.received, incoming.name)
            return
        message = incoming.message
        mtype = message.type
        if mtype == MessageType.HELLO:
            self._hello(incoming, now)
            return
        info = self.registry.get(identity)
        if info is None:
            self.server.drop("sender", identity, f"{mtype.value} from a peer that has not joined")
            if mtype in (MessageType.REPORT, MessageType.HEARTBEAT) and self._may_answer(identity, now):
                self.server.send(identity, run_messages.bye("not registered with this run: say hello to rejoin"))
            return
        if incoming.fd is not None and info.fd != incoming.fd:
            info.fd = incoming.fd  # ROUTER_HANDOVER: the worker came back on a new connection
        if mtype == MessageType.REPORT:
            self.on_report(info, message, now)
            return
        if mtype == MessageType.RESULT:
            if self.on_result is None:
                self.server.drop("stale", identity, f"result of task {message.task} outside the calibration")
            else:
                self.on_result(info, message, now)
            return
        if not self.server.accepts(message, self.expectations, identity):
            return
        self.registry.seen(identity, now)
        if mtype == MessageType.HEARTBEAT:
            info.note_loaded(message.meta.get("frame"), now)
            return
        if mtype == MessageType.BYE:
            reason = message.meta.get("reason")
            said = reason[:MAX_REASON] if isinstance(reason, str) and reason.isprintable() else "no reason"
            self.lose(info, f"left ({said})", "left")

    def _hello(self, incoming: Incoming, now: float) -> None:
        identity, message = incoming.identity, incoming.message
        if not self.server.accepts(message, self.expectations, identity):
            return
        name, versions = message.meta["name"], message.meta["versions"]
        if not 0 < len(name) <= MAX_NAME or not name.isprintable():
            self.server.drop("schema", identity, "hello with an unusable name")
            return
        taken, why = self.hellos.allow(identity, now)
        if not taken:
            self.server.drop("rate", identity, why)
            return
        if wire.PROTOCOL_VERSION not in int_versions(versions):
            self._reject_version(identity, versions, name)
            return
        previous = self.registry.get(identity)
        if previous is None and len(self.registry) >= MAX_WORKERS:
            self.server.drop("capacity", identity, f"hello while {MAX_WORKERS} workers are in the pool")
            return
        if previous is not None:
            self.lose(previous, "said hello again (restarted or reconnected)", "rehello")
        info = self.registry.join(identity, name, incoming.fd, now)
        self.joined += 1
        if not self.server.send(identity, run_messages.welcome(self.run_id, None, self.welcome_config)):
            self.lose(info, "could not be sent its welcome", "send")
            return
        log.log(logging.INFO if self.joined <= _LOGGED_JOINS else logging.DEBUG,
                "worker %s joined from %s (%d alive); it gets work at the %s frame%s", info.label,
                incoming.peer or "?", len(self.registry), "next" if self.started else "first",
                "; further joins are logged at debug level" if self.joined == _LOGGED_JOINS else "")

    def _may_answer(self, identity: bytes, now: float) -> bool:
        if now - self._answered.get(identity, -1e9) < ANSWER_EVERY_S:
            return False
        if len(self._answered) > 1024:
            self._answered.clear()
        self._answered[identity] = now
        return True

    def _reject_version(self, identity: bytes, theirs, name: str | None) -> None:
        speaks = ", ".join(str(v) for v in wire.SUPPORTED_VERSIONS)
        theirs = quoted(theirs)  # a peer's list: any size, any content
        self.rejected += 1
        if self.rejected <= _LOGGED_REJECTIONS:
            log.warning("rejected worker %s: it speaks protocol version(s) %s, the master speaks %s",
                        name or show_identity(identity)[:MAX_NAME], theirs, speaks)
        self.server.send(identity, run_messages.reject(f"protocol version {theirs} is not supported; "
                                                   f"the master speaks {speaks}"))

    def rewelcome(self, run_id: str, welcome_config: dict) -> None:
        """A new run id and welcome (the calibrated body after the calibration's follow pass): every
        worker in the pool is welcomed again, and so is every worker that joins from now on."""
        self.run_id, self.welcome_config = run_id, welcome_config
        message = wire.encode(run_messages.welcome(run_id, None, welcome_config))
        for info in list(self.registry.workers):
            info.ready_frame = None
            if not self.server.send(info.identity, message):
                self.lose(info, "could not be sent its welcome", "send")

    # ------------------------------------------------------------------ losses

    def lose(self, info: WorkerInfo, reason: str, kind: str = "lost", bye: str | None = None) -> None:
        """Forget a worker (once) and tell the runner; ``kind`` classes the loss in :attr:`failures`
        (``lost``, ``left``, ``rehello``, ``stalled``, ``send``, ``fault``, ...). ``bye``: then tell the
        worker too, with this reason (it exits), once its sub-swarms have new owners."""
        if self.registry.remove(info.identity) is not None:
            self.lost += 1
            self.on_lost(info, reason, kind)
        if bye is not None:
            self.server.send(info.identity, run_messages.bye(bye))

    def check_stalls(self, owing: set[bytes], stall_timeout: float) -> None:
        """Lose the workers in ``owing`` that have been silent for ``stall_timeout`` s."""
        for info in self.registry.stalled(time.monotonic(), owing, stall_timeout):
            self.lose(info, f"owes a report and sent nothing for {stall_timeout:.0f} s (stalled)", "stalled",
                      bye="declared lost: stalled")

    def close(self, reason: str) -> None:
        """Say bye to every worker (they exit) and log the drop counts."""
        message = wire.encode(run_messages.bye(reason))
        for info in self.registry.workers:
            self.server.send(info.identity, message)
        drops = self.server.drop_summary()
        if drops:
            log.warning("dropped %d invalid message(s) during the run: %s", sum(drops.values()),
                        ", ".join(f"{k} {v}" for k, v in drops.items()))
        sends = self.server.send_failure_summary()
        if sends:
            log.warning("%d send(s) failed during the run: %s", sum(sends.values()),
                        ", ".join(f"{k} {v}" for k, v in sends.items()))
        line = self.failures.summary_line()
        if line:
            log.warning("%d worker failure(s) during the run: %s", len(self.failures), line)
