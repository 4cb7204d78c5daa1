"""`hmcpso bench barrier`: the round trip of one barrier, 1 to 4 real worker processes on loopback.

One round is what the master does every iteration of a stage: encode one
``step`` and send it to each of k workers over a ROUTER, then receive, decode and
validate k ``report`` messages of a sub-swarm's full state (5 particles by the
largest H-MCPSO stage's dimensions, the size of a real report). The workers are
separate processes (this module run as ``python -m hmcpso_dist.bench.barrier
--serve ENDPOINT``) that decode each step and answer with an encoded report,
exactly the codec work of a real worker, without the fitness evaluation.

The wire and the codec are :mod:`hmcpso_dist.protocol`'s; the sockets are set up
as the runtime's are (ROUTER_MANDATORY, ZMTP heartbeats, poll-then-drain).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

import click
import numpy as np

from hmcpso_dist.bench.report import emit

PARTICLES = 5
POLL_MS = 50


def report_dimensions() -> int:
    """The largest stage of H-MCPSO's hierarchy: own DOFs plus soft-partition parents (ALGORITHM.md §9)."""
    from hmcpso_dist.body import LAYOUT_34, hierarchy_stages, soft_parent_dims

    return max(len(own) + len(parents) for own, parents in zip(hierarchy_stages(LAYOUT_34),
                                                               soft_parent_dims(LAYOUT_34)))


def _state_arrays(n: int, d: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {"positions": rng.random((n, d)), "velocities": rng.random((n, d)),
            "pbest_positions": rng.random((n, d)), "pbest_costs": rng.random(n)}


def serve(endpoint: str, n: int, d: int, raw: bool = False) -> None:
    """An echo worker: answer every ``step`` with a report-sized ``report``; stop at ``bye``.

    ``raw``: answer with the same report bytes every time, decoding nothing (transport only).
    """
    import zmq

    from hmcpso_dist import protocol

    context = zmq.Context()
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.HEARTBEAT_IVL, 500)
    sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, 1500)
    sock.connect(endpoint)
    sock.send_multipart(protocol.encode(protocol.hello("bench")))
    state = _state_arrays(n, d)
    expect = protocol.Expectations({"step": {"match": ("run",)}, "bye": {}}, ids={"run": "bench"})
    canned = [bytes(f) for f in protocol.encode(protocol.report("bench", 0, 0, 1, 0, state, 0.5, n))]
    while sock.poll(30_000):
        frames = sock.recv_multipart(copy=False)
        if raw:
            if frames[0].bytes == b"bye":
                break
            sock.send_multipart(canned)
            continue
        message = protocol.validate(protocol.decode(frames), expect)
        if message.type == "bye":
            break
        sock.send_multipart(protocol.encode(protocol.report(
            "bench", message.frame, message.stage, message.iteration, 0, state, 0.5, n)))
    sock.close()
    context.term()


def measure(k: int, rounds: int, warmup: int, n: int, d: int, raw: bool = False) -> list[float]:
    """Round-trip times (s) of ``rounds`` barriers with ``k`` echo workers (``raw``: bytes only, no codec)."""
    import zmq

    from hmcpso_dist import protocol
    from hmcpso_dist.protocol import ArraySpec

    context = zmq.Context()
    router = context.socket(zmq.ROUTER)
    router.setsockopt(zmq.ROUTER_MANDATORY, 1)
    router.setsockopt(zmq.LINGER, 0)
    router.setsockopt(zmq.HEARTBEAT_IVL, 500)
    router.setsockopt(zmq.HEARTBEAT_TIMEOUT, 1500)
    router.bind("tcp://127.0.0.1:*")
    endpoint = router.getsockopt_string(zmq.LAST_ENDPOINT)
    workers = [subprocess.Popen([sys.executable, "-m", "hmcpso_dist.bench.barrier", "--serve", endpoint,
                                 str(n), str(d), "raw" if raw else "codec"], stdin=subprocess.DEVNULL) for _ in range(k)]
    shapes = {"positions": (n, d), "velocities": (n, d), "pbest_positions": (n, d), "pbest_costs": (n,)}
    expect = protocol.Expectations({
        "hello": {"meta": {"name": str}},
        "report": {"arrays": {k_: ArraySpec("<f8", s, finite=k_ != "pbest_costs") for k_, s in shapes.items()},
                   "match": ("run", "frame", "stage", "iteration"), "meta": {"best_cost": float, "n_evals": int}},
    }, ids={"run": "bench", "frame": 0, "stage": 0, "iteration": 0})
    poller = zmq.Poller()
    poller.register(router, zmq.POLLIN)
    try:
        identities = []
        deadline = time.monotonic() + 60
        while len(identities) < k:
            if time.monotonic() > deadline:
                raise click.ClickException(f"only {len(identities)} of {k} bench workers connected in 60 s")
            if router.poll(100):
                identity, *frames = router.recv_multipart()
                protocol.validate(protocol.decode(frames), expect)
                identities.append(identity)
        times = []
        for r in range(warmup + rounds):
            t = r + 1
            started = time.perf_counter()
            step = [b"step"] if raw else protocol.encode(protocol.step("bench", 0, 0, t))
            for i, identity in enumerate(identities):
                router.send(identity, zmq.SNDMORE)
                router.send_multipart(step)
            at_t = expect.at(iteration=t)
            got = 0
            while got < k:
                if not poller.poll(POLL_MS * 100):
                    raise click.ClickException(f"a bench worker stopped answering at round {r}")
                while got < k:
                    try:
                        identity, *frames = router.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    if not raw:
                        protocol.validate(protocol.decode(frames), at_t)
                    got += 1
            if r >= warmup:
                times.append(time.perf_counter() - started)
        bye = [b"bye"] if raw else protocol.encode(protocol.bye("bench over"))
        for identity in identities:
            router.send(identity, zmq.SNDMORE)
            router.send_multipart(bye)
        return times
    finally:
        for worker in workers:
            try:
                worker.wait(timeout=10)
            except subprocess.TimeoutExpired:
                worker.kill()
        router.close()
        context.term()


@click.command("barrier")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object of the figures.")
@click.option("--rounds", type=click.IntRange(min=10), default=3000, show_default=True,
              help="Timed barriers per worker count.")
@click.option("--warmup", type=click.IntRange(min=0), default=300, show_default=True)
@click.option("--max-workers", type=click.IntRange(1, 8), default=4, show_default=True)
@click.option("--transport/--no-transport", default=True, show_default=True,
              help="Also time the bare transport (the same bytes, no encoding, decoding or validation): "
                   "keys barrier_raw_*.")
def command(as_json: bool, rounds: int, warmup: int, max_workers: int, transport: bool) -> None:
    """Median and p99 round trip of one barrier (step out, reports back), 1 to 4 workers, microseconds.

    ``barrier_*`` keys time the runtime's path: encode the step, decode and validate every
    report; ``barrier_raw_*`` the same exchange of bytes without the codec.
    """
    d = report_dimensions()
    figures: dict[str, float] = {}
    for raw in (False, True) if transport else (False,):
        tag = "_raw" if raw else ""
        for k in range(1, max_workers + 1):
            times = measure(k, rounds, warmup, PARTICLES, d, raw)
            figures[f"barrier{tag}_median_us_{k}_workers"] = statistics.median(times) * 1e6
            figures[f"barrier{tag}_p99_us_{k}_workers"] = float(np.percentile(times, 99)) * 1e6
    emit(figures, as_json, f"barrier round trip, loopback TCP, report of {PARTICLES} x {d}, {rounds} rounds",
         units={key: "us" for key in figures})


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--serve":
        serve(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "raw")
    else:
        command()
