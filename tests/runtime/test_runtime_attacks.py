"""Nothing a peer or a long run can do stops the master, stalls it, grows it, or changes a pose.

Real processes on loopback, each bounded in messages and time. Four attacks,
one regression test each (the first three share one run): a reject quoting a
huge versions list, peers that never read, hello-and-bye churn, and hellos
queued before the master binds. Then a flood
that combines them with the 20-odd kinds of :mod:`test_runtime_hostile`, and a
forged best that only the master's re-evaluation can see.
"""

from __future__ import annotations

import random
import re
import time
from pathlib import Path

import pytest
import zmq
from runtime_support import (
    REPO,
    Proc,
    free_port,
    journal_records,
    run_json,
)
from test_runtime_hostile import hostile_messages

from hmcpso_dist import wire
from hmcpso_dist.wire import run_messages
from master.pool import HELLO_BURST, HELLO_RATE

pytestmark = pytest.mark.slow  # real processes / whole tracks: outside the quick loop

FORGER = str(REPO / "tests" / "forging_worker.py")
PAUSER = str(REPO / "tests" / "pausing_worker.py")


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def dealer(context: zmq.Context, endpoint: str, identity: bytes, *, reads: bool = True) -> zmq.Socket:
    """A raw DEALER; ``reads=False``: a peer that never reads (tiny receive queue and buffer)."""
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.IDENTITY, identity)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SNDHWM, 100_000)
    if not reads:
        sock.setsockopt(zmq.RCVHWM, 1)
        sock.setsockopt(zmq.RCVBUF, 4096)
    sock.connect(endpoint)
    return sock


def hello(name: str, versions) -> list[bytes]:
    return wire.encode(run_messages.hello(name, versions=versions))


def reply(sock: zmq.Socket, timeout_ms: int = 10_000) -> wire.Message:
    assert sock.poll(timeout_ms), "no reply from the master"
    return wire.decode(sock.recv_multipart())


def paused_run(procs, capture, out, endpoint: str, resume: Path, n_local: int) -> tuple[Proc, Proc]:
    """A master with ``n_local`` local workers and a ``pausing_worker.py`` that holds one sub-swarm's
    stage until ``resume`` exists: the run lasts until the test creates the file, however fast it goes.

    The pausing worker is queued before the bind, so it is among the first to join; if the local
    workers still come first, it is the first free worker when a sub-swarm of the least loaded one
    goes back at the next frame (``registry.assign_frame``). The master waits for it without limit
    (``--stall-timeout``), since the connection's heartbeats go on."""
    paused = Proc([PAUSER, str(resume), "--master", endpoint, "--name", "paused", "--master-timeout", "120"],
                  procs._log("paused"))
    procs.all.append(paused)
    master = procs.master(capture, out, "--local", n_local, "--bind", endpoint, "--insecure",
                          "--stall-timeout", 3600)
    paused.wait_for(r"pausing worker: waiting for", timeout=120)
    assert master.popen.poll() is None, master.text()[-3000:]
    return master, paused


def forger(procs, endpoint: str, mode: str, name: str, master_timeout: float = 60) -> Proc:
    proc = Proc([FORGER, mode, "--master", endpoint, "--name", name, "--master-timeout", str(master_timeout)],
                procs._log(name))
    procs.all.append(proc)
    return proc


def test_attacks_1_to_3_end_stall_or_grow_nothing(tiny_capture, tiny_poses, procs, tmp_path):
    """1: a reject quoting a 6,000-character versions list; True / 1.0 as versions.
    2: four peers that never read, 2,600 hellos each. 3: hello+bye pairs from 20 identities."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    out = tmp_path / "out"
    resume = tmp_path / "resume"
    master, paused = paused_run(procs, tiny_capture, out, endpoint, resume, n_local=2)
    context = zmq.Context()
    try:
        # 1. the message that ended the run (exit 2, "meta.reason: string of 6063 characters")
        probe = dealer(context, endpoint, b"probe")
        probe.send_multipart(hello("probe", ["A" * 3000, "B" * 3000]))
        answer = reply(probe)
        assert answer.type == "reject" and len(answer.meta["reason"]) < 400, answer
        for versions in ([True], [1.0]):  # not the integer 1
            time.sleep(1.1)  # one hello a second per identity
            probe.send_multipart(hello("probe", versions))
            assert reply(probe).type == "reject", versions

        # 2. peers that never read: each hello asked for a 2 kB welcome
        silent = [dealer(context, endpoint, f"silent-{i}".encode(), reads=False) for i in range(4)]
        frames = hello("silent", [1])
        started = time.monotonic()
        for _ in range(2600):
            for sock in silent:
                sock.send_multipart(frames)
        flood_s = time.monotonic() - started

        # 3. hello+bye pairs: each was a permanent "worker ... lost" entry and two log lines
        churn = [dealer(context, endpoint, f"churn-{i}".encode()) for i in range(20)]
        bye = wire.encode(run_messages.bye("churn"))
        for _ in range(150):
            for sock in churn:
                sock.send_multipart(hello("churn", [1]))
                sock.send_multipart(bye)
        # the master answers a hello sent after everything else: it is still serving peers
        time.sleep(1.1)
        probe.send_multipart(hello("probe", [True]))
        assert reply(probe).type == "reject"
        resume.touch()
        assert master.wait() == 0, master.text()[-3000:]
        assert paused.wait(60) == 0, paused.text()[-3000:]
    finally:
        context.destroy(linger=0)
    assert (out / "poses.csv").read_bytes() == tiny_poses
    info = run_json(out)["distributed"]
    log = master.text()
    assert "Traceback" not in log and "error:" not in log
    assert info["dropped_messages"].get("rate", 0) >= 4 * 2600 - 200, info["dropped_messages"]
    assert len(info["failures"]) <= 20 and sum(info["failure_counts"].values()) < 1000, info["failure_counts"]
    assert (out / "run.json").stat().st_size < 100_000
    assert len(log) < 200_000, f"the log grew to {len(log)} characters"
    assert all(len(f["failures"]) <= 11 for f in journal_records(out))
    print(f"\nattacks 1-3: flood of {4 * 2600} hellos sent in {flood_s:.1f} s; drops {info['dropped_messages']}; "
          f"failed sends {info['failed_sends']}; failures {info['failure_counts']}; "
          f"run.json {(out / 'run.json').stat().st_size} B; log {len(log)} chars")


def test_attack_4_hijack_before_bind_is_locked_out_of_local_runs(tiny_capture, tiny_poses, procs, tmp_path):
    """Hellos queued before the master binds must not take the sub-swarms: a --local run is CURVE."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    # alive when the master binds (a few seconds from now); they give up 15 s after they start
    hijackers = [forger(procs, endpoint, "negative", f"hijack{i}", master_timeout=15) for i in range(2)]
    for hijacker in hijackers:
        hijacker.wait_for(r"connecting to")
    time.sleep(0.3)  # their hellos wait in their queues for the master to bind
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", 3, "--bind", endpoint)
    assert master.wait() == 0, master.text()[-3000:]
    assert (out / "poses.csv").read_bytes() == tiny_poses
    assert not re.search(r"worker hijack\d|on hijack", master.text())
    assert all(set(f["workers"]) <= {"local-0", "local-1", "local-2"} for f in journal_records(out))
    for h in hijackers:  # a plain socket gets no reply from a CURVE master: it gives up
        assert h.wait(90) != 0


@pytest.mark.parametrize("mode", ["negative", "better"])
def test_forged_best_is_caught_and_the_poses_are_the_fault_free_ones(mode, tiny_capture, tiny_poses, procs, tmp_path):
    """``negative``: cost -1 (attack 4 over --insecure); ``better``: half the true cost, well formed,
    inside the fitness's range: only the master's re-evaluation of the best can tell."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    hijack = forger(procs, endpoint, mode, "hijack0")
    hijack.wait_for(r"connecting to")  # started (imports take seconds under load), its hello about to queue
    time.sleep(0.3)  # queued before the bind: it joins among the first and gets a sub-swarm
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", 3, "--bind", endpoint, "--insecure")
    assert master.wait() == 0, master.text()[-3000:]
    log = master.text()
    assert re.search(r"frame 0: .*sub-swarm \d on hijack0", log), log[-3000:]  # its forgery is read
    assert (out / "poses.csv").read_bytes() == tiny_poses
    info = run_json(out)["distributed"]
    assert info["failure_counts"].get("fault") == 1, info
    assert info["checks"]["faults"] >= 1 and info["checks"]["restarted_stages"] >= 1, info["checks"]
    if mode == "negative":
        assert re.search(r"worker hijack0 lost .*fault: .*-1\.0 outside \[0\.0, 4\.0\]", log), log[-3000:]
    else:
        assert info["checks"]["mismatches"] >= 1
        assert re.search(r"worker hijack0 lost .*fault: reported cost .*re-evaluated by the master", log)
    assert hijack.wait(30) == 0  # it was told bye
    assert all("hijack0" not in f["workers"] for f in journal_records(out)[1:])


def test_flood_of_every_kind_changes_nothing(tiny_capture, tiny_poses, procs, tmp_path):
    """10,400 hostile messages of every kind while a sub-swarm's stage waits for the test: every one
    refused and counted (but the hellos the limiter takes), the same poses, flat RSS, small run.json."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    clean = tmp_path / "clean"
    started = time.monotonic()
    # three local workers own the three sub-swarms: the rogue peers stay standbys (a joined peer that
    # owned a sub-swarm and went silent would cost the run --stall-timeout, by design)
    base = procs.master(tiny_capture, clean, "--local", 3, "--bind", f"tcp://127.0.0.1:{free_port()}", "--insecure")
    clean_rss = []
    while base.popen.poll() is None:
        clean_rss.append(rss_mb(base.pid))
        time.sleep(0.2)
    assert base.wait() == 0, base.text()[-3000:]
    clean_s = time.monotonic() - started
    clean_rss = [r for r in clean_rss if r == r]

    out = tmp_path / "out"
    resume = tmp_path / "resume"
    started = time.monotonic()
    master, paused = paused_run(procs, tiny_capture, out, endpoint, resume, n_local=2)
    context = zmq.Context()
    sent: dict[str, int] = {}
    rss = [rss_mb(master.pid)]
    try:
        rogue = dealer(context, endpoint, b"rogue-1")
        rogue.send_multipart(hello("rogue", [1]))
        run = reply(rogue).run
        kinds = {
            "hostile (20+ kinds)": lambda i: hostile_messages(run, random.Random(i), 1)[0],
            "long versions": lambda i: hello("p", ["A" * 3000, "B" * 3000]),
            "bool versions": lambda i: hello("p", [True]),
        }
        silent = [dealer(context, endpoint, f"silent-{i}".encode(), reads=False) for i in range(3)]
        churn = [dealer(context, endpoint, f"churn-{i}".encode()) for i in range(10)]
        bye = wire.encode(run_messages.bye("churn"))
        welcome_ask = hello("silent", [1])
        rng = random.Random(3)
        sending = time.monotonic()
        for i in range(1300):
            for kind, make in kinds.items():
                rogue.send_multipart(make(rng.randrange(1 << 30)))
                sent[kind] = sent.get(kind, 0) + 1
            for sock in silent:
                sock.send_multipart(welcome_ask)
            sent["hellos of non-readers"] = sent.get("hellos of non-readers", 0) + len(silent)
            sock = churn[i % len(churn)]
            sock.send_multipart(hello("churn", [1]))
            sock.send_multipart(bye)
            sent["hello+bye"] = sent.get("hello+bye", 0) + 2
            if i % 100 == 0:
                rss.append(rss_mb(master.pid))
        sending_s = time.monotonic() - sending
        assert master.popen.poll() is None, master.text()[-3000:]  # the flood ended nothing
        time.sleep(1.1)  # one hello a second per identity
        rogue.send_multipart(hello("rogue", [True]))
        assert reply(rogue).type == "reject"  # sent after the flood, answered: the master still serves
        resume.touch()
        while master.popen.poll() is None:
            rss.append(rss_mb(master.pid))
            time.sleep(0.2)
        assert master.wait() == 0, master.text()[-3000:]
        assert paused.wait(60) == 0, paused.text()[-3000:]
    finally:
        context.destroy(linger=0)
    flood_s = time.monotonic() - started
    rss = [r for r in rss if r == r]
    total = sum(sent.values())
    size = (out / "run.json").stat().st_size
    info = run_json(out)["distributed"]
    print(f"\nflood: {total} messages {sent}; drops {info['dropped_messages']}; failed sends "
          f"{info['failed_sends']}; failures {info['failure_counts']}; RSS min {min(rss):.1f} max {max(rss):.1f} MB "
          f"({len(rss)} samples; fault-free run: max {max(clean_rss):.1f} MB); run.json {size} B; wall {flood_s:.1f} s vs {clean_s:.1f} s fault-free")
    # every message but the hellos the limiter let through was refused and counted
    taken = HELLO_BURST + HELLO_RATE * (sending_s + 1.1)
    assert sum(info["dropped_messages"].values()) >= total - taken, (total, taken, info["dropped_messages"])
    assert (out / "poses.csv").read_bytes() == tiny_poses
    assert (clean / "poses.csv").read_bytes() == tiny_poses
    assert max(rss) - max(clean_rss) < 10, ([round(r) for r in rss], [round(r) for r in clean_rss])
    assert size < 100_000
    assert "Traceback" not in master.text()
