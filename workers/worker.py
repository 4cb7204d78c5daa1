"""`hmcpso-worker`'s loop: the link to the master and the sub-swarms it hosts, in one thread.

A :class:`Worker` ties two parts together:

* its link (:class:`workers.link.MasterLink`): one DEALER to the master's
  ROUTER, CURVE keys, reconnects, ZMTP heartbeats run by libzmq's I/O thread
  (so a long computation here never delays them), a socket monitor, and the
  ``master_timeout`` after which a worker without a connection exits;
* its host (:class:`workers.host.SubswarmHost`): the welcome's settings, the
  frame's fitness and the sub-swarms of the current stage, which turns each
  message of the master into the messages to send back.

The loop says ``hello`` with the protocol versions it speaks (again whenever
the connection comes back, or the master says it forgot this worker), then
decodes and validates every message against what the host expects now
(:func:`hmcpso_dist.wire.decode`, :func:`hmcpso_dist.wire.validate`).
``welcome``, ``frame``, ``stage`` and ``task`` go to the host, whose replies (a heartbeat
when a frame's maps are ready; the reports of a stage, each sent as soon as it
is computed) go to the master; ``reject`` and ``bye`` end the loop with the
reason. A message that fails a check is dropped (the first few logged).

Exit status: 0 run finished / master gone; 1 never reached the master;
3 refused (protocol version, CURVE key).
"""

from __future__ import annotations

import logging
import sys

from hmcpso_dist import wire
from hmcpso_dist.wire import Message, MessageType, run_messages
from workers.host import SubswarmHost
from workers.link import EXIT_OK, EXIT_REFUSED, EXIT_UNREACHABLE, MasterLink, WorkerExit, make_identity

__all__ = ["EXIT_OK", "EXIT_REFUSED", "EXIT_UNREACHABLE", "Worker", "WorkerExit", "make_identity"]

log = logging.getLogger("hmcpso.worker")

POLL_MS = 100
LOGGED_DROPS = 10  # dropped messages logged one by one; the rest only counted


class Worker:
    """One sub-swarm worker process.

    Parameters
    ----------
    master : str
        ``tcp://HOST:PORT`` of the master.
    name : str, optional
        Shown in the master's log (default: the identity).
    keys : str or Path, optional
        Key folder: CURVE with ``NAME.key_secret`` and ``master.key``.
    key_name : str
        Which ``*.key_secret`` of the folder is this worker's.
    master_timeout : float
        Seconds without a connection to the master before exiting.
    heartbeat_timeout : float
        ZMTP heartbeat timeout of the connection, seconds.
    context : zmq.Context, optional

    Attributes
    ----------
    host_class : type
        The :class:`SubswarmHost` (sub)class this worker runs its sub-swarms with.
    versions : tuple of int
        The protocol versions this worker speaks, named in its hello and when it is refused.
    """

    host_class = SubswarmHost
    versions = wire.SUPPORTED_VERSIONS

    def __init__(self, master: str, name: str | None = None, *, keys=None, key_name: str = "worker",
                 master_timeout: float = 30.0, heartbeat_timeout: float = 2.0, context=None):
        self.identity = make_identity()
        self.name = name or self.identity.decode()
        self.link = MasterLink(master, self.identity, keys=keys, key_name=key_name, master_timeout=master_timeout,
                               heartbeat_timeout=heartbeat_timeout, context=context)
        self.host = self.host_class()
        self.welcomed = False
        self.dropped = 0

    # ------------------------------------------------------------------ loop

    def serve(self) -> int:
        """Serve until told to stop; returns the exit status."""
        link = self.link
        log.info("worker %s connecting to %s (%s)", self.name, link.master,
                 "CURVE" if link.curve else "no encryption")
        link.connect()
        link.send(self._hello_frames())
        try:
            while True:
                if link.poll(POLL_MS):  # a master restarted or that dropped us: join again
                    self.welcomed = False
                    link.send(self._hello_frames())
                for frames in link.received():
                    self._handle(frames)
                link.check_master()
        except WorkerExit as stop:
            if stop.code == EXIT_OK:
                log.log(stop.level, "worker %s: %s", self.name, stop.reason)
            else:  # always shown, whatever the log level
                print(f"hmcpso-worker {self.name}: error: {stop.reason}", file=sys.stderr, flush=True)
            return stop.code
        finally:
            self.close()

    def close(self) -> None:
        self.link.close()

    def leave(self, reason: str) -> None:
        """Say bye to the master (on SIGTERM / Ctrl-C)."""
        if self.link.connected:
            self.link.send(wire.encode(run_messages.bye(reason)))

    def _speaks(self) -> str:
        return ", ".join(str(v) for v in self.versions)

    def _hello_frames(self) -> list:
        return wire.encode(run_messages.hello(self.name, versions=self.versions))

    # ------------------------------------------------------------------ messages

    def _drop(self, detail: str) -> None:
        self.dropped += 1
        if self.dropped <= LOGGED_DROPS:
            log.warning("dropped a message from the master: %s", detail)

    def _handle(self, frames) -> None:
        try:
            message = wire.decode(frames)
        except wire.UnsupportedVersion as exc:
            if exc.message_type == "reject":
                raise WorkerExit(EXIT_REFUSED, f"rejected by the master: it speaks protocol version "
                                               f"{exc.received}, this worker speaks "
                                               f"{self._speaks()}") from None
            self._drop(exc.detail)
            return
        except wire.ProtocolError as exc:
            self._drop(exc.detail)
            return
        try:
            wire.validate(message, self.host.expectations)
        except wire.ProtocolError as exc:
            self._drop(exc.detail)
            return
        try:
            for reply in self._answer(message):
                self.link.send(wire.encode(reply))
        except (KeyError, TypeError, ValueError) as exc:  # inconsistent content from the master
            self._drop(f"{message.type.value}: {exc}"[:300])

    def _answer(self, message: Message):
        """The messages to send in answer to a validated ``message`` (an iterable: a stage's
        reports are computed one after the other as they are sent)."""
        kind = message.type
        if kind == MessageType.WELCOME:
            self.host.welcome(message)
            self.welcomed = True
            return ()
        if kind == MessageType.FRAME:
            return self.host.frame_maps(message)
        if kind == MessageType.STAGE:
            return self.host.stage(message)
        if kind == MessageType.TASK:
            return self.host.task(message)
        if kind == MessageType.REJECT:
            versions = ", ".join(str(v) for v in message.meta["versions"])
            raise WorkerExit(EXIT_REFUSED, f"rejected by the master: {message.meta['reason']} (the master "
                                           f"speaks protocol version(s) {versions}; this worker speaks "
                                           f"{self._speaks()})")
        if kind == MessageType.BYE:
            return self._on_bye(message)
        return ()  # a heartbeat: nothing to answer

    def _on_bye(self, message: Message) -> tuple:
        reason = message.meta.get("reason", "")
        if self.welcomed and "hello" in str(reason):
            self.welcomed = False  # the master forgot us (e.g. declared us lost): join again
            log.warning("the master says: %s; saying hello again", reason)
            self.link.send(self._hello_frames())
            return ()
        raise WorkerExit(EXIT_OK, f"the master said bye: {reason}")
