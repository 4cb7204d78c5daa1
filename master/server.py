"""The master's transport: one ROUTER socket, its monitor, CURVE authentication, decoding.

:class:`MasterServer` binds the ROUTER (``ROUTER_MANDATORY``, ``ROUTER_HANDOVER``,
``MAXMSGSIZE``, non-blocking sends), receives and decodes every message
(:func:`hmcpso_dist.wire.decode`: anything that fails is counted by kind and
logged, never raised), and reports connection losses. It knows nothing of
swarms: :mod:`master.pool` and :mod:`master.runner` decide what a message means.

Sending never blocks the master's one thread and never raises: a peer whose
queue is full (it does not read) fails the send at once, as does a gone peer or
a message that fails the protocol's outgoing check (e.g. a reason quoting what
a peer sent); each is counted by kind (:attr:`MasterServer.send_failures`) and
the caller drops the peer or the message.

Liveness (docs/protocol.md, "Heartbeats and liveness"): the ROUTER runs libzmq's
ZMTP heartbeats (``ZMQ_HEARTBEAT_IVL/TIMEOUT/TTL``). They are sent and answered
by libzmq's own I/O thread, so no Python computation -- a master step, a numba
compilation, the GIL -- ever delays them. A peer that stops answering (hung
host, cut network, stopped process) is disconnected after the timeout; a killed
process's connection closes at once. The socket monitor reports either as
``EVENT_DISCONNECTED`` with the connection's file descriptor, and each received
message carries the descriptor it came on (``ZMQ_SRCFD``), which is how the
registry maps a disconnect back to a worker.

Security (docs/protocol.md, "CURVE keys"): binding anything but a loopback address needs
CURVE keys (:func:`hmcpso_dist.commands.keys.master_keys`) or an explicit
``insecure=True``. With keys, a :class:`zmq.auth.thread.ThreadAuthenticator`
admits only the public keys of the allow-list and logs every refusal.
"""

from __future__ import annotations

import logging
import os
import time
from collections import Counter
from dataclasses import dataclass
from urllib.parse import urlsplit

import msgpack
import zmq
from zmq.utils.monitor import recv_monitor_message

from hmcpso_dist import wire
from hmcpso_dist.errors import HmcpsoError

log = logging.getLogger("hmcpso.master")

DEFAULT_PORT = 5750
DEFAULT_BIND = f"tcp://127.0.0.1:{DEFAULT_PORT}"
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})

#: What the master accepts from a worker: reports are a few kB, hellos smaller.
RECV_LIMITS = wire.Limits(max_header_bytes=16 * 1024, max_buffers=8, max_buffer_bytes=256 * 1024,
                              max_message_bytes=1024 * 1024)
#: libzmq drops (and disconnects) a peer sending one frame larger than this.
MAX_FRAME_BYTES = 1024 * 1024
#: Messages queued for one peer before a send to it fails (``EAGAIN``): sends never block the
#: master's loop, a peer that does not read is dropped instead (``send_failures``).
SEND_HWM = 1000
#: Messages queued from one peer before libzmq stops reading its connection (back-pressure on
#: the peer): a flood waits in the flooder's queues, not in the master's memory. A worker has a
#: few reports in flight at most.
RECV_HWM = 64
ZAP_DOMAIN = "hmcpso"
#: Messages handled per poll at most, so a flood cannot starve the barrier's own bookkeeping.
MAX_BATCH = 256
#: Drops of one kind logged one by one before they are only counted.
LOG_DROPS = 10

_MONITOR_EVENTS = (zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
                   | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)

#: Kinds of dropped messages: the protocol's, plus ``sender`` (from a peer that has not
#: joined, or about a sub-swarm it does not own), ``rate`` (a hello over the rate limits) and
#: ``capacity`` (a hello while the pool is full).
DROP_KINDS = (*wire.ERROR_KINDS, "sender", "rate", "capacity")


def parse_endpoint(endpoint: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> ``(host, port)``; port 0 or ``*`` means any free port (0).

    Raises
    ------
    HmcpsoError
        For anything but a tcp endpoint with a host and a port.
    """
    try:
        parts = urlsplit(endpoint)
        host, port_text = parts.hostname, endpoint.rsplit(":", 1)[1]
        port = 0 if port_text == "*" else int(port_text)
    except (ValueError, IndexError):
        host, port = None, -1
    if parts.scheme != "tcp" or not host or not 0 <= port <= 65535 or parts.path not in ("", "/"):
        raise HmcpsoError(f"{endpoint!r}: expected tcp://HOST:PORT, e.g. {DEFAULT_BIND}")
    return host, port


def show_identity(identity: bytes | None) -> str:
    """A routing identity for a log line: as text when it is printable ASCII, else hex."""
    if not identity:
        return "?"
    text = identity.decode("ascii", "replace")
    return text if text.isprintable() and "\ufffd" not in text else identity.hex()


def _peek_name(header: bytes) -> str | None:
    """The ``meta.name`` of a header this side cannot decode (another protocol version), for logs only.

    The header's size was checked by ``decode`` already; the unpacker is bounded and
    nothing but a short printable string is kept.
    """
    try:
        data = msgpack.unpackb(header, max_str_len=4096, max_bin_len=0, max_array_len=64, max_map_len=64,
                               max_ext_len=0, strict_map_key=True)
        name = data.get("meta", {}).get("name")
    except Exception:  # any malformed header: there is simply no name to show
        return None
    return name if isinstance(name, str) and 0 < len(name) <= 128 and name.isprintable() else None


def is_loopback(endpoint: str) -> bool:
    """True when the endpoint binds only this machine's loopback interface."""
    host, _ = parse_endpoint(endpoint)
    return host in LOOPBACK_HOSTS or host.startswith("127.")


@dataclass
class Incoming:
    """A decoded message and where it came from.

    ``message`` is None when the peer speaks another protocol version; then
    ``version_error`` says which (the runner answers with a ``reject``).
    """

    identity: bytes
    message: wire.Message | None
    fd: int | None
    version_error: wire.UnsupportedVersion | None = None
    head: zmq.Frame | None = None
    name: str | None = None  # the name in a hello of another protocol version, for the logs

    @property
    def peer(self) -> str | None:
        """The sender's IP address (from the connection's metadata), when known."""
        try:
            return self.head.get("Peer-Address") if self.head is not None else None
        except zmq.ZMQError:
            return None


class AllowList:
    """The CURVE credentials provider: only the allow-listed public keys may connect."""

    def __init__(self, allowed: set[bytes]):
        self.allowed = set(allowed)
        self.refused = 0

    def callback(self, domain: str, key: bytes) -> bool:
        ok = key in self.allowed
        if not ok:
            self.refused += 1
            log.warning("refused a connection: CURVE public key %s is not in the allow-list",
                        key.decode("ascii", "replace"))
        return ok


class MasterServer:
    """The bound ROUTER and its bookkeeping.

    Parameters
    ----------
    bind : str
        ``tcp://HOST:PORT`` (port 0 picks a free one; see :attr:`endpoint`).
    keys : str or Path, optional
        A key folder of ``hmcpso keys generate``: CURVE with its allow-list.
    insecure : bool
        Allow a non-loopback bind without keys (logged as a warning).
    heartbeat_timeout : float
        Seconds after which a silent connection is dropped (a lost worker is
        reported within this time: pings every quarter of it, timeout at three quarters).
    context : zmq.Context, optional
    """

    def __init__(self, bind: str = DEFAULT_BIND, *, keys=None, insecure: bool = False,
                 heartbeat_timeout: float = 2.0, context: zmq.Context | None = None):
        host, port = parse_endpoint(bind)
        if not heartbeat_timeout > 0:
            raise HmcpsoError(f"--heartbeat-timeout {heartbeat_timeout}: must be positive")
        loopback = is_loopback(bind)
        if not loopback and keys is None:
            if not insecure:
                raise HmcpsoError(f"binding {bind} (not loopback) needs CURVE keys: pass --keys DIR "
                                  "(made by `hmcpso keys generate DIR`) or --insecure")
            log.warning("binding %s WITHOUT encryption or authentication (--insecure): anyone who can "
                        "reach it can join or disturb the run", bind)
        self.heartbeat_timeout = float(heartbeat_timeout)
        self.context = context or zmq.Context.instance()
        self.drops: Counter = Counter()
        #: Seconds :meth:`poll` spent blocked, waiting for traffic (the rest of it receives and decodes).
        self.poll_blocked_s = 0.0
        #: Sends that failed, by kind: ``full`` (the peer's queue is full: it does not read),
        #: ``gone`` (no such peer), ``outgoing`` (the message failed the protocol's outgoing check).
        self.send_failures: Counter = Counter()
        self.curve = keys is not None
        self.auth = None
        self.allow_list = None
        self.sock = self.context.socket(zmq.ROUTER)
        try:
            self._configure(keys)
            address = f"tcp://{host}:{'*' if port == 0 else port}"
            try:
                self.sock.bind(address)
            except zmq.ZMQError as exc:
                raise HmcpsoError(f"cannot bind {bind}: {exc.strerror}") from None
            self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
            self.monitor = self.sock.get_monitor_socket(_MONITOR_EVENTS)
        except BaseException:
            self.close()
            raise
        self.poller = zmq.Poller()
        self.poller.register(self.sock, zmq.POLLIN)
        self.poller.register(self.monitor, zmq.POLLIN)
        # A pipe that ends a poll from another thread: the master's own swarm computes its spans
        # in a thread beside the intake (master.own_iterations) and wakes the loop when one is done.
        self._wake_read, self._wake_write = os.pipe()
        os.set_blocking(self._wake_read, False)
        os.set_blocking(self._wake_write, False)
        self.poller.register(self._wake_read, zmq.POLLIN)
        log.info("listening on %s (%s)", self.endpoint, "CURVE" if self.curve else "no encryption")

    def _configure(self, keys) -> None:
        s = self.sock
        s.setsockopt(zmq.ROUTER_MANDATORY, 1)  # a send to a gone peer fails instead of vanishing
        s.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a reconnecting worker takes its identity back
        s.setsockopt(zmq.MAXMSGSIZE, MAX_FRAME_BYTES)
        s.setsockopt(zmq.SNDHWM, SEND_HWM)
        s.setsockopt(zmq.RCVHWM, RECV_HWM)
        s.setsockopt(zmq.SNDTIMEO, 0)  # never wait for a peer's queue: a full one fails the send at once
        s.setsockopt(zmq.LINGER, 500)
        timeout_ms = max(1, int(self.heartbeat_timeout * 1000))
        s.setsockopt(zmq.HEARTBEAT_IVL, max(1, timeout_ms // 4))
        s.setsockopt(zmq.HEARTBEAT_TIMEOUT, max(1, timeout_ms * 3 // 4))
        s.setsockopt(zmq.HEARTBEAT_TTL, min(65_500, max(100, timeout_ms * 3)))  # the workers' view of us
        if keys is not None:
            from zmq.auth.thread import ThreadAuthenticator

            from hmcpso_dist.commands.keys import master_keys

            public, secret, allowed = master_keys(keys)
            self.auth = ThreadAuthenticator(self.context, log=logging.getLogger("hmcpso.master.auth"))
            self.auth.start()
            self.allow_list = AllowList(allowed)
            self.auth.configure_curve_callback(ZAP_DOMAIN, credentials_provider=self.allow_list)
            s.curve_server = True
            s.curve_publickey = public
            s.curve_secretkey = secret
            s.zap_domain = ZAP_DOMAIN.encode()
            log.info("CURVE on: %d worker key(s) allowed from %s", len(allowed), keys)

    # ------------------------------------------------------------------ receiving

    def drop(self, kind: str, identity: bytes | None, detail: str) -> None:
        """Count (and log, the first few of each kind) a message that is not accepted."""
        self.drops[kind] += 1
        n = self.drops[kind]
        if n <= LOG_DROPS:
            who = show_identity(identity)[:128]
            log.warning("dropped a message (%s) from %s: %s%s", kind, who, str(detail)[:300],
                        "; further drops of this kind are only counted" if n == LOG_DROPS else "")

    def accepts(self, message, expectations, identity: bytes | None) -> bool:
        """Whether ``message`` passes :func:`wire.validate` against ``expectations``;
        when not, it is counted and logged by kind as dropped (:meth:`drop`)."""
        try:
            wire.validate(message, expectations)
        except wire.ProtocolError as exc:
            self.drop(exc.kind, identity, exc.detail)
            return False
        return True

    def drop_summary(self) -> dict[str, int]:
        """Dropped messages by kind (only kinds seen)."""
        return {k: int(v) for k, v in sorted(self.drops.items()) if v}

    def poll(self, timeout_ms: float) -> tuple[list[Incoming], list[int]]:
        """Wait up to ``timeout_ms`` for traffic; returns ``(messages, disconnected fds)``.

        Monitor events are read before messages, so that a disconnect of a
        descriptor is seen before a message of a new connection that reuses it.
        """
        started = time.perf_counter()
        events = dict(self.poller.poll(timeout_ms))
        self.poll_blocked_s += time.perf_counter() - started
        if self._wake_read in events:
            self._drain_wakes()
        closed = self._monitor_events() if events else []
        messages: list[Incoming] = []
        if self.sock in events:
            for _ in range(MAX_BATCH):
                try:
                    incoming = self._receive()
                except zmq.Again:
                    break
                if incoming is not None:
                    messages.append(incoming)
        return messages, closed

    def wake(self) -> None:
        """End the poll under way, or the next one, at once; safe from any thread."""
        fd = self._wake_write
        if fd is None:
            return  # closed
        try:
            os.write(fd, b"w")
        except BlockingIOError:
            pass  # a wake is pending already (the pipe is full)

    def _drain_wakes(self) -> None:
        try:
            while os.read(self._wake_read, 4096):
                pass
        except BlockingIOError:
            pass

    def _monitor_events(self) -> list[int]:
        closed = []
        for _ in range(MAX_BATCH):
            try:
                event = recv_monitor_message(self.monitor, zmq.NOBLOCK)
            except zmq.Again:
                break
            kind, value = event["event"], int(event["value"])
            if kind == zmq.EVENT_DISCONNECTED:
                closed.append(value)
            elif kind == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                log.warning("refused a worker at the handshake: authentication failed (status %d; "
                            "is its public key in the allow-list?)", value)
            elif kind in (zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL, zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL):
                log.warning("refused a connection at the handshake (%s): %s", "protocol error"
                            if kind == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL else "failed",
                            "a peer without the master's CURVE key?" if self.curve else "not a ZeroMQ peer?")
        return closed

    def _receive(self) -> Incoming | None:
        # The identity frame as a zmq.Frame: it carries the connection's descriptor and peer
        # address; the rest (small: reports, hellos) as bytes, which is cheaper than Frames.
        head = self.sock.recv(zmq.NOBLOCK, copy=False)
        identity = head.bytes
        parts = self.sock.recv_multipart(zmq.NOBLOCK) if head.more else []
        if len(parts) > RECV_LIMITS.max_buffers + 1:
            self.drop("limits", identity, f"{len(parts)} frames, over the limit")
            return None
        try:
            fd = head.get(zmq.SRCFD)
        except zmq.ZMQError:
            fd = None
        try:
            message = wire.decode(parts, RECV_LIMITS)
        except wire.UnsupportedVersion as exc:  # the runner counts it and may reject
            return Incoming(identity, None, fd, exc, head, _peek_name(parts[0]))
        except wire.ProtocolError as exc:
            self.drop(exc.kind, identity, exc.detail)
            return None
        return Incoming(identity, message, fd, None, head)

    # ------------------------------------------------------------------ sending

    def send(self, identity: bytes, frames, copy: bool = True) -> bool:
        """Send ``[identity, *frames]``; False when the peer is gone, not reading, or the message
        cannot be encoded. Never blocks and never raises for any of these (each is counted in
        :attr:`send_failures` by kind): the caller drops the peer or the message.

        ``frames`` is :func:`wire.encode`'s output (or a :class:`wire.Message`);
        pass ``copy=False`` for big buffers (a frame's maps), which are then sent zero-copy.
        """
        if isinstance(frames, wire.Message):
            try:
                frames = wire.encode(frames)
            except (wire.ProtocolError, ValueError, TypeError) as exc:  # content built from a peer's
                self._send_failed("outgoing", identity, f"{frames.type.value} not sent: {exc}")
                return False
        try:
            self.sock.send_multipart([identity, *frames], flags=zmq.NOBLOCK, copy=copy)
            return True
        except zmq.Again:  # ROUTER_MANDATORY and the peer's queue is at SNDHWM: it does not read
            self._send_failed("full", identity, "its queue is full (it does not read)")
        except zmq.ZMQError as exc:  # EHOSTUNREACH: gone (ROUTER_MANDATORY)
            self._send_failed("gone", identity, exc.strerror)
        return False

    def _send_failed(self, kind: str, identity: bytes | None, detail: str) -> None:
        self.send_failures[kind] += 1
        n = self.send_failures[kind]
        if n <= LOG_DROPS:
            log.log(logging.DEBUG if kind == "gone" else logging.WARNING, "send to %s failed (%s): %s%s",
                    show_identity(identity)[:128], kind, str(detail)[:300],
                    "; further failures of this kind are only counted" if n == LOG_DROPS else "")

    def send_failure_summary(self) -> dict[str, int]:
        """Failed sends by kind (only kinds seen)."""
        return {k: int(v) for k, v in sorted(self.send_failures.items()) if v}

    def close(self) -> None:
        """Close the sockets and stop the authenticator (idempotent)."""
        for name in ("monitor", "sock"):
            sock = getattr(self, name, None)
            if sock is not None and not sock.closed:
                if name == "sock":
                    try:
                        self.sock.disable_monitor()
                    except zmq.ZMQError:
                        pass
                sock.close(linger=500 if name == "sock" else 0)
        if self.auth is not None:
            self.auth.stop()
            self.auth = None
        for name in ("_wake_read", "_wake_write"):
            fd = getattr(self, name, None)
            if fd is not None:
                os.close(fd)
                setattr(self, name, None)
