"""The round trip a link really has: small TCP ping-pongs from a worker's side to an echo server.

:class:`EchoServer` runs in the experiment's process (root namespace,
loopback); :func:`main` runs where a worker runs (``ip netns exec NS python -m
hmcpso_dist.scaling.probe HOST PORT``) and prints the median round trip in
seconds. Through a :class:`~hmcpso_dist.scaling.relay.Relay` aimed at the echo
server, the difference between a delayed relay and an undelayed one is the
round trip the delay really adds.
"""

from __future__ import annotations

import json
import socket
import statistics
import sys
import threading
import time

PING = b"x" * 64  # about a report's header: the round trip of small messages


class EchoServer:
    """Echoes every byte back, on a free port (:attr:`port`) of ``host`` (loopback by default)."""

    def __init__(self, host: str = "127.0.0.1"):
        self.listener = socket.create_server((host, 0))
        self.port = self.listener.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            threading.Thread(target=self._echo, args=(conn,), daemon=True).start()

    @staticmethod
    def _echo(conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with conn:
            try:
                while data := conn.recv(4096):
                    conn.sendall(data)
            except OSError:
                pass

    def close(self) -> None:
        try:
            self.listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.listener.close()


def round_trips(host: str, port: int, count: int = 50) -> list[float]:
    """Seconds of ``count`` ping-pongs of 64 bytes over one TCP connection (after one unmeasured)."""
    with socket.create_connection((host, port), timeout=10) as sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        times = []
        for i in range(count + 1):
            started = time.perf_counter()
            sock.sendall(PING)
            got = 0
            while got < len(PING):
                data = sock.recv(4096)
                if not data:
                    raise ConnectionError(f"{host}:{port} closed the probe")
                got += len(data)
            if i:
                times.append(time.perf_counter() - started)
    return times


def main(argv: list[str]) -> int:
    host, port = argv[0], int(argv[1])
    count = int(argv[2]) if len(argv) > 2 else 50
    times = round_trips(host, port, count)
    print(json.dumps({"median_s": statistics.median(times), "min_s": min(times), "count": len(times)}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
