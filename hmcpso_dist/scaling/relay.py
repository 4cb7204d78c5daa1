"""A TCP relay that holds every chunk for a set time each way and counts the bytes of each link.

This kernel has no ``netem``, so a link's delay is emulated here: the relay
listens on one address per worker link (a veth's root end, or a loopback port
where there are no namespaces), connects each accepted connection to the
master, and forwards every chunk it reads after holding it ``delay_s / 2``
(so the round trip grows by ``delay_s``). Per link it counts the bytes that
went to the master (``up``) and to the worker (``down``), and when (:meth:`Relay.between`).

Threads, not an event loop: the selectors' timeouts are whole milliseconds
(``epoll_wait``), too coarse for a 0.1 ms round trip, while a thread's
``time.sleep`` wakes within tens of microseconds. Each connection has one
reader per direction and, with a delay, one writer that sends each chunk when
it falls due; sockets release the GIL while they wait.
"""

from __future__ import annotations

import bisect
import collections
import ctypes
import socket
import sys
import threading
import time

CHUNK = 1 << 16
PR_SET_TIMERSLACK = 29  # linux/prctl.h


class _Direction:
    """One direction of one relayed connection: read from ``source``, send to ``sink`` after ``hold_s``."""

    def __init__(self, source: socket.socket, sink: socket.socket, hold_s: float, count):
        self.source, self.sink, self.hold_s, self.count = source, sink, hold_s, count
        self.queue: collections.deque = collections.deque()
        self.ready = threading.Condition()
        self.reading = True

    def start(self) -> list[threading.Thread]:
        threads = [threading.Thread(target=self._read, daemon=True)]
        if self.hold_s > 0:
            threads.append(threading.Thread(target=self._write, daemon=True))
        for thread in threads:
            thread.start()
        return threads

    def _read(self) -> None:
        try:
            while True:
                data = self.source.recv(CHUNK)
                if not data:
                    break
                self.count(len(data))
                if self.hold_s > 0:
                    with self.ready:
                        self.queue.append((time.perf_counter() + self.hold_s, data))
                        self.ready.notify()
                else:
                    self.sink.sendall(data)
        except OSError:
            pass
        finally:
            with self.ready:
                self.reading = False
                self.ready.notify()
            if self.hold_s <= 0:
                _shut(self.sink)

    def _write(self) -> None:
        _precise_sleeps()
        try:
            while True:
                with self.ready:
                    while not self.queue and self.reading:
                        self.ready.wait()
                    if not self.queue:
                        break
                    due, data = self.queue.popleft()
                wait = due - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                self.sink.sendall(data)
        except OSError:
            pass
        finally:
            _shut(self.sink)


def _precise_sleeps() -> None:
    """Set this thread's timer slack to 1 ns (Linux ``PR_SET_TIMERSLACK``; by default the kernel may
    wake a sleeper 50 us late, which on a 0.1 ms round trip is a quarter of it); elsewhere nothing."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _shut(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_WR)
    except OSError:
        pass


class Relay:
    """Listens on one address per link and relays each connection to ``target``, delayed and counted.

    Parameters
    ----------
    listen : sequence of str
        One address per link (port chosen by the system; see :attr:`ports`).
    target : (str, int)
        Where every connection goes (the master's endpoint).
    delay_s : float
        Round trip added: each chunk is held ``delay_s / 2`` in each direction.
    """

    def __init__(self, listen, target: tuple[str, int], delay_s: float = 0.0):
        self.target, self.delay_s = target, float(delay_s)
        self.lock = threading.Lock()
        self.up = [0] * len(listen)  # bytes worker -> master, per link
        self.down = [0] * len(listen)  # bytes master -> worker, per link
        # per link, (wall time, bytes up, bytes down) of every chunk read: bytes per frame are split at
        # the journal records' modification times, which a poll of the journal could only approximate
        self.events: list[list[tuple[float, int, int]]] = [[] for _ in listen]
        self.sockets: list[socket.socket] = []
        self.listeners = []
        for address in listen:
            listener = socket.create_server((address, 0))
            self.listeners.append(listener)
        self.ports = [listener.getsockname()[1] for listener in self.listeners]
        self.closed = False
        for link, listener in enumerate(self.listeners):
            threading.Thread(target=self._accept, args=(link, listener), daemon=True).start()

    def counters(self) -> list[tuple[int, int]]:
        """``(up, down)`` bytes so far for each link: to the master, to the worker."""
        with self.lock:
            return list(zip(self.up, self.down))

    def between(self, edges: list[float]) -> list[list[tuple[int, int]]]:
        """Per link, ``(up, down)`` bytes read in each interval ``(edges[k-1], edges[k]]`` (wall-clock
        seconds, ``time.time()``; the first interval from the start); bytes after the last edge are left out."""
        with self.lock:
            events = [list(link) for link in self.events]
        out = []
        for link in events:
            sums = [[0, 0] for _ in edges]
            for stamp, up, down in link:
                k = bisect.bisect_left(edges, stamp)
                if k < len(edges):
                    sums[k][0] += up
                    sums[k][1] += down
            out.append([tuple(pair) for pair in sums])
        return out

    def _counter(self, totals: list[int], link: int):
        upward = totals is self.up

        def count(n: int) -> None:
            with self.lock:
                totals[link] += n
                self.events[link].append((time.time(), n if upward else 0, 0 if upward else n))
        return count

    def _accept(self, link: int, listener: socket.socket) -> None:
        while not self.closed:
            try:
                near, _ = listener.accept()
                far = socket.create_connection(self.target, timeout=10)
            except OSError:
                if self.closed:
                    return
                continue
            far.settimeout(None)
            for sock in (near, far):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self.lock:
                self.sockets += [near, far]
            hold = self.delay_s / 2
            _Direction(near, far, hold, self._counter(self.up, link)).start()
            _Direction(far, near, hold, self._counter(self.down, link)).start()

    def close(self) -> None:
        """Stop listening and drop every relayed connection."""
        self.closed = True
        with self.lock:
            sockets = self.listeners + self.sockets
        for sock in sockets:
            try:  # shutdown wakes a thread blocked in accept or recv; close alone would not
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def __enter__(self) -> Relay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
