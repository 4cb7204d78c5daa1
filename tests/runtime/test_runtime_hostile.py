"""Hostile input: a rogue peer floods the master during a run; a worker of another protocol version."""

from __future__ import annotations

import random
import re

import msgpack
import numpy as np
import pytest
import zmq
from runtime_support import (
    free_port,
    run_json,
)

from hmcpso_dist import wire
from hmcpso_dist.wire import run_messages

pytestmark = pytest.mark.slow  # real processes: outside the quick loop (pytest -m 'not slow')

N_MESSAGES = 1200


def _header(**fields) -> bytes:
    base = {"protocol": wire.PROTOCOL_VERSION, "type": "report", "arrays": []}
    base.update(fields)
    return msgpack.packb(base, use_bin_type=True)


def _report(run, frame=0, stage=0, iteration=1, swarm=0, n=5, d=6, dtype="<f8", shapes=None, nan=False,
            n_evals=5, version=wire.PROTOCOL_VERSION, cut=0, extra_meta=None):
    """A report-like multipart, optionally wrong in one way."""
    shapes = shapes or {"positions": (n, d), "velocities": (n, d), "pbest_positions": (n, d), "pbest_costs": (n,),
                        "trail_costs": (1,), "trail_positions": (1, d)}
    arrays, buffers = [], []
    for name, shape in shapes.items():
        a = np.zeros(shape, dtype=np.dtype(dtype) if dtype not in ("|O", ">f8", "<U4") else np.float64)
        if nan and name == "positions":
            a[0, 0] = np.nan
        arrays.append({"name": name, "dtype": dtype, "shape": list(shape)})
        buffers.append(a.tobytes()[: max(0, a.nbytes - cut)])
    meta = {"best_cost": 0.5, "n_evals": n_evals, **(extra_meta or {})}
    header = _header(protocol=version, run=run, frame=frame, stage=stage, iteration=iteration, swarm=swarm,
                     arrays=arrays, meta=meta)
    return [header, *buffers]


def hostile_messages(run: str, rng: random.Random, count: int) -> list[list[bytes]]:
    """``count`` multiparts, round robin over every way a message can be wrong."""
    makers = [
        lambda: [rng.randbytes(rng.randrange(1, 200))],  # random bytes
        lambda: [rng.randbytes(rng.randrange(1, 64)) for _ in range(rng.randrange(2, 6))],
        lambda: [_header()[: rng.randrange(1, 20)]],  # truncated header
        lambda: _report(run, cut=8),  # truncated buffers
        lambda: _report(run)[:-1],  # a buffer missing
        lambda: _report(run, version=wire.PROTOCOL_VERSION + 1),  # wrong protocol versions
        lambda: [_header(protocol=99, type="hello", meta={"name": "x", "versions": [99]})],
        lambda: _report(run, dtype="<f4"),  # wrong dtypes
        lambda: _report(run, dtype="|O"),
        lambda: _report(run, dtype=">f8"),
        lambda: _report(run, n=6),  # wrong shapes
        lambda: _report(run, shapes={"positions": (5, 6, 1), "velocities": (5, 6), "pbest_positions": (5, 6),
                                     "pbest_costs": (5,)}),
        lambda: [_header(type="evil")],  # unknown types
        lambda: [_header(type="welcome", meta={"config": {}})],  # a master-only type
        lambda: [_header(type="report", bogus=1)],
        lambda: [_header(type="task", run=run, task=1, meta={"kind": "score"})],  # another master-only type
        lambda: [_header(type="result", run=run, task=rng.randrange(1, 99), meta={"evaluations": 1})],  # no task out
        lambda: _report("not-this-run"),  # stale ids
        lambda: _report(run, frame=999),
        lambda: _report(run, stage=999),
        lambda: _report(run, iteration=rng.randrange(50, 99)),
        lambda: _report(run, swarm=rng.randrange(3)),  # a sub-swarm the rogue does not own
        lambda: _report(run, nan=True),
        lambda: _report(run, n_evals=999),
        lambda: _report(run, shapes={"positions": (40000, 1)}),  # oversize buffer (320 kB > the report limit)
        lambda: [_header(arrays=[{"name": "x", "dtype": "<f8", "shape": [10**9, 10**9]}])],  # oversize claim
        lambda: [_header()] + [b"x"] * 20,  # too many frames
        lambda: [_header(meta={"deep": [[[[[[[[[[1]]]]]]]]]]})],  # nesting over the limit
        lambda: [msgpack.packb({"protocol": wire.PROTOCOL_VERSION, "type": "heartbeat", "arrays": [],
                                "meta": {"e": msgpack.ExtType(1, b"x")}})],  # ext types
        lambda: [b"\xc1"],  # never-used msgpack byte
    ]
    return [makers[i % len(makers)]() for i in range(count)]


def test_rogue_flood_changes_nothing_and_is_counted(tiny_capture, tiny_poses, procs, tmp_path):
    port = free_port()
    endpoint = f"tcp://127.0.0.1:{port}"
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", 3, "--bind", endpoint, "--insecure")  # the rogue joins
    master.wait_for(r"frame 0: sub-swarm 0 on local", timeout=30)
    future = procs.test_worker("other_version_worker.py", wire.PROTOCOL_VERSION + 1, endpoint, name="future")

    context = zmq.Context()
    rogue = context.socket(zmq.DEALER)
    rogue.setsockopt(zmq.LINGER, 2000)
    rogue.setsockopt(zmq.IDENTITY, b"rogue-1")
    rogue.connect(endpoint)
    try:
        rogue.send_multipart(wire.encode(run_messages.hello("rogue")))  # joins as a standby: validation runs
        assert rogue.poll(10_000), "no welcome for the rogue"
        welcome = wire.decode(rogue.recv_multipart())
        assert welcome.type == "welcome"
        messages = hostile_messages(welcome.run, random.Random(1), N_MESSAGES)
        for parts in messages:
            rogue.send_multipart(parts)
        rogue.send_multipart([_header(), b"x" * (2 * 2**20)])  # over MAXMSGSIZE: libzmq cuts the rogue off
        assert master.wait() == 0, master.text()
    finally:
        rogue.close()
        context.term()
    assert (out / "poses.csv").read_bytes() == tiny_poses

    dropped = run_json(out)["distributed"]["dropped_messages"]
    for kind in ("malformed", "version", "limits", "schema", "stale", "sender"):
        assert dropped.get(kind, 0) > 0, dropped
    assert sum(dropped.values()) >= N_MESSAGES - 5, dropped  # every one of them, give or take the last few
    log = master.text()
    total = int(re.search(r"dropped (\d+) invalid message\(s\) during the run", log).group(1))
    assert total >= sum(dropped.values())
    assert re.search(r"worker rogue lost .*connection closed", log), "the oversize frame should cut the rogue off"

    # the other-version worker was told which versions, and said so
    ours, theirs = wire.PROTOCOL_VERSION, wire.PROTOCOL_VERSION + 1
    assert future.wait(20) == 3
    assert re.search(rf"rejected worker future: it speaks protocol version\(s\) \[?{theirs}\]?, the master speaks "
                     rf"{ours}", log)
    assert re.search(rf"rejected by the master: .*version {theirs}.*the master speaks .*{ours}.*this worker speaks "
                     rf"{theirs}", future.text()), future.text()
