"""Worker liveness and sub-swarm ownership as pure rules: events in, decisions out.

Nothing here touches a socket or reads a clock: the server passes ``now``
(seconds, any monotonic origin) and connection events in, and asks who is lost
and who should own which sub-swarm. So the rules are tested without a socket
(as ipyparallel's heart monitor does).

Liveness has two sources (docs/protocol.md, "Heartbeats and liveness"):

* the connection: libzmq's ZMTP heartbeats (``ZMQ_HEARTBEAT_*``) drop a peer
  that stops answering pings, and the kernel closes the TCP connection of a
  killed process; the server's socket monitor reports either as a
  *disconnect* of a file descriptor, which :meth:`Registry.disconnected` maps
  back to the worker that said hello on it;
* progress: a worker that owes a report and has sent nothing for
  ``stall_timeout`` seconds is stalled (:meth:`Registry.stalled`), which
  catches a process that is connected but hung.

Ownership rules (:func:`assign_frame`, :func:`takeover_owner`): a sub-swarm keeps
its owner while the owner lives; an orphaned one goes first to an idle worker
(a standby), then to the live worker with the fewest sub-swarms, and only when
no worker is left to the master itself (owner ``None``). Ties go to the worker
that joined first, so the decisions are reproducible.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field


@dataclass
class WorkerInfo:
    """What the master knows of one worker.

    Attributes
    ----------
    identity : bytes
        The DEALER's routing identity (``hostname-pid-random``).
    name : str
        The name it gave in its hello.
    order : int
        Join order (0 for the first worker ever seen); breaks ties.
    fd : int or None
        File descriptor of its connection on the master (from the message
        metadata), to map a monitor disconnect back to it.
    last_seen : float
        When a message from it last arrived (s).
    ready_frame : int or None
        The frame whose maps it has been sent; it may own sub-swarms of that
        frame only (a worker that joins mid-frame waits for the next one).
    swarms : set of int
        Sub-swarms it owns now.
    frame_sent_at : float or None
        When it was last sent a frame's maps (s).
    ready_after_s : float or None
        Seconds from then to its heartbeat saying those maps are loaded (the
        transfer, its decoding and its fitness set-up); None until it comes.
    unanswered_frames : int
        Frames sent in a row after which nothing came from it (a peer that never reads).
    """

    identity: bytes
    name: str
    order: int
    fd: int | None
    last_seen: float
    ready_frame: int | None = None
    swarms: set = field(default_factory=set)
    frame_sent_at: float | None = None
    ready_after_s: float | None = None
    unanswered_frames: int = 0

    def note_loaded(self, frame, now: float) -> None:
        """Its heartbeat says ``frame``'s maps are loaded (``run_messages.frame_ready``): time it.

        Only the frame it was last sent, once: on the master's clock, so a worker can only
        misstate its own lateness, a timing figure that changes no pose.
        """
        if (type(frame) is int and frame == self.ready_frame and self.ready_after_s is None
                and self.frame_sent_at is not None):
            self.ready_after_s = max(0.0, now - self.frame_sent_at)

    @property
    def label(self) -> str:
        """``name (identity)`` for logs."""
        ident = self.identity.decode("ascii", "replace")
        return self.name if self.name == ident else f"{self.name} ({ident})"


class Registry:
    """The live workers, in join order."""

    def __init__(self):
        self._workers: dict[bytes, WorkerInfo] = {}
        self._joined = 0

    def __len__(self) -> int:
        return len(self._workers)

    def __contains__(self, identity: bytes) -> bool:
        return identity in self._workers

    def get(self, identity: bytes) -> WorkerInfo | None:
        return self._workers.get(identity)

    @property
    def workers(self) -> list[WorkerInfo]:
        """Live workers in join order."""
        return sorted(self._workers.values(), key=lambda w: w.order)

    def join(self, identity: bytes, name: str, fd: int | None, now: float) -> WorkerInfo:
        """Register a worker after a valid hello (a known identity re-joins as new, owning nothing)."""
        self._workers.pop(identity, None)
        info = WorkerInfo(identity, name, self._joined, fd, now)
        self._joined += 1
        self._workers[identity] = info
        return info

    def seen(self, identity: bytes, now: float, fd: int | None = None) -> None:
        """A valid message from ``identity`` arrived (on connection ``fd``, when known)."""
        info = self._workers.get(identity)
        if info is not None:
            info.last_seen = now
            if fd is not None:
                info.fd = fd

    def disconnected(self, fd: int) -> WorkerInfo | None:
        """The worker whose connection ``fd`` just closed, or None (not a worker's, or already gone)."""
        for info in self._workers.values():
            if info.fd == fd:
                return info
        return None

    def stalled(self, now: float, owing: Iterable[bytes], stall_timeout: float) -> list[WorkerInfo]:
        """Workers in ``owing`` (they owe a report) silent for longer than ``stall_timeout`` s."""
        out = []
        for identity in owing:
            info = self._workers.get(identity)
            if info is not None and now - info.last_seen > stall_timeout:
                out.append(info)
        return sorted(out, key=lambda w: w.order)

    def remove(self, identity: bytes) -> WorkerInfo | None:
        """Forget a lost or leaving worker; returns what it was (its ``swarms`` are now orphans)."""
        return self._workers.pop(identity, None)


def assign_frame(n_swarms: int, previous: Mapping[int, bytes | None], workers: Sequence[WorkerInfo]
                 ) -> dict[int, bytes | None]:
    """Owners of sub-swarms ``0 .. n_swarms-1`` for a new frame.

    Parameters
    ----------
    n_swarms : int
        Sub-swarms of the run.
    previous : mapping swarm -> identity or None
        Last frame's owners (None: the master ran it).
    workers : sequence of WorkerInfo
        Live workers that get this frame's maps, in join order.

    Returns
    -------
    dict swarm -> identity or None
        A swarm keeps a live previous owner unless that owner already keeps an
        earlier swarm (after a failure a survivor may have run two: one goes
        back to a free worker); the others go to free workers in join order,
        then to the least loaded worker, then to the master (None).
    """
    alive = {w.identity for w in workers}
    owners: dict[int, bytes | None] = {}
    load = {w.identity: 0 for w in workers}
    for s in range(n_swarms):
        owner = previous.get(s)
        if owner in alive and load[owner] == 0:
            owners[s] = owner
            load[owner] = 1
    for s in range(n_swarms):
        if s not in owners:
            owners[s] = _least_loaded(workers, load)
            if owners[s] is not None:
                load[owners[s]] += 1
    return owners


def takeover_owner(workers: Sequence[WorkerInfo], frame: int) -> bytes | None:
    """Who continues an orphaned sub-swarm mid-frame: a standby that has this frame's maps,
    else the live worker with this frame's maps owning the fewest sub-swarms, else the master (None)."""
    ready = [w for w in workers if w.ready_frame == frame]
    return _least_loaded(ready, {w.identity: len(w.swarms) for w in ready})


def _least_loaded(workers: Sequence[WorkerInfo], load: Mapping[bytes, int]) -> bytes | None:
    best = None
    for w in workers:  # join order: the first of equals wins
        if best is None or load[w.identity] < load[best]:
            best = w.identity
    return best
