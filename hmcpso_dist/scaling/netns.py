"""Worker network namespaces joined to the root namespace by veth pairs, with an optional rate limit.

Each worker gets a namespace of its own (a separate network stack) and one veth
pair: the root end ``10.215.B.(4i+1)/30``, the namespace end ``10.215.B.(4i+2)/30``
with a random ``B``, addresses that exist only on these links. The relay
(``scaling.relay``) listens on the root ends, so a worker's traffic crosses
its own veth and nothing else. A rate limit is a ``tbf`` qdisc on both ends
of each link (this kernel has no ``netem``; the delay is the relay's job).

Names are ``hsc<pid>n<i>`` so that parallel runs (and tests/runtime/test_runtime_netns.py)
never collide; :meth:`Links.close` deletes every namespace it made, which
removes its veth pair with it.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
from dataclasses import dataclass, field


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here; the message says why."""


def unavailable_reason() -> str | None:
    """Why worker namespaces cannot be built on this machine, or None when they can."""
    if sys.platform != "linux":
        return "network namespaces exist only on Linux"
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    return None


def _run(*args: str) -> None:
    result = subprocess.run(list(args), capture_output=True, text=True, timeout=10)
    if result.returncode != 0:
        raise NetnsUnavailable(f"{' '.join(args)}: {result.stderr.strip() or 'exit ' + str(result.returncode)}")


def tbf_args(rate_bit_s: float) -> list[str]:
    """``tc`` arguments of a token bucket at ``rate_bit_s`` bit/s: a burst of 1 ms of traffic (at least
    64 KiB, so one timer tick's worth passes at any HZ) and a 50 ms queue."""
    burst = max(64 * 1024, int(rate_bit_s / 8 * 1e-3))
    return ["tbf", "rate", f"{int(rate_bit_s)}bit", "burst", str(burst), "latency", "50ms"]


@dataclass
class Links:
    """``count`` worker namespaces, each joined to the root namespace by its own veth pair.

    Use as a context manager: the namespaces are deleted on exit, whatever happened.

    Parameters
    ----------
    count : int
        Worker namespaces (at most 63: one /30 each in a /24).
    rate_bit_s : float, optional
        A ``tbf`` rate limit on both ends of every link (bit/s); None: no limit.
    """

    count: int
    rate_bit_s: float | None = None
    tag: str = field(default_factory=lambda: f"hsc{os.getpid() % 100000}r{random.randrange(100)}")
    net: str = field(default_factory=lambda: f"10.215.{random.randrange(1, 255)}")
    made: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not 1 <= self.count <= 63:
            raise ValueError("between 1 and 63 worker namespaces")

    def namespace(self, i: int) -> str:
        """Name of worker ``i``'s namespace."""
        return f"{self.tag}n{i}"

    def root_address(self, i: int) -> str:
        """The root namespace's address on worker ``i``'s link (where the relay listens for it)."""
        return f"{self.net}.{4 * i + 1}"

    def exec_prefix(self, i: int) -> tuple[str, ...]:
        """The command prefix that runs a program inside worker ``i``'s namespace."""
        return ("ip", "netns", "exec", self.namespace(i))

    def build(self) -> Links:
        """Make the namespaces, links, addresses and rate limits; on any failure undo what was made."""
        reason = unavailable_reason()
        if reason is None and self.rate_bit_s and shutil.which("tc") is None:
            reason = "`tc` (iproute2) is not installed, and a rate limit needs it"
        if reason:
            raise NetnsUnavailable(reason)
        self.net = self._free_net()
        try:
            for i in range(self.count):
                ns = self.namespace(i)
                _run("ip", "netns", "add", ns)
                self.made.append(ns)
                _run("ip", "-n", ns, "link", "set", "lo", "up")
                root_end, ns_end = f"{self.tag}r{i}", f"{self.tag}w{i}"
                _run("ip", "link", "add", root_end, "type", "veth", "peer", "name", ns_end, "netns", ns)
                _run("ip", "addr", "add", f"{self.root_address(i)}/30", "dev", root_end)
                _run("ip", "-n", ns, "addr", "add", f"{self.net}.{4 * i + 2}/30", "dev", ns_end)
                _run("ip", "link", "set", root_end, "up")
                _run("ip", "-n", ns, "link", "set", ns_end, "up")
                if self.rate_bit_s:
                    _run("tc", "qdisc", "add", "dev", root_end, "root", *tbf_args(self.rate_bit_s))
                    _run("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", ns_end, "root",
                         *tbf_args(self.rate_bit_s))
        except (NetnsUnavailable, subprocess.TimeoutExpired, OSError) as exc:
            self.close()
            raise NetnsUnavailable(str(exc)) from None
        return self

    def _free_net(self) -> str:
        """``self.net``, or another random ``10.215.B`` if an interface here already has an address in it
        (another experiment running beside this one)."""
        used = subprocess.run(["ip", "-o", "addr", "show"], capture_output=True, text=True, timeout=10).stdout
        net = self.net
        for _ in range(50):
            if f" {net}." not in used:
                return net
            net = f"10.215.{random.randrange(1, 255)}"
        raise NetnsUnavailable("no free 10.215.B.0/24 for the worker links")

    def close(self) -> None:
        """Delete every namespace made (its veth pair and qdiscs go with it)."""
        while self.made:
            ns = self.made.pop()
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)

    def __enter__(self) -> Links:
        return self.build()

    def __exit__(self, *exc) -> None:
        self.close()
