"""`hmcpso bench intake`: what taking one report in costs the master, layer by layer.

The master takes every report of every worker in (docs/protocol.md, "What the
master checks"), so this is the per-report work ``m`` of the scaling model
(docs/scaling.md, "The model"). A real report is built as a worker builds it
(a sub-swarm state computed by ``init_state`` and ``advance_subswarm`` on a
fitness of its positions, ``run_messages.report_message``, the wire's bytes),
then each layer is timed alone, in this process, over many repetitions:

* ``decode_us``: ``wire.decode`` of the received frames;
* ``validate_us``: ``wire.validate`` against ``run_messages.report_spec``;
* ``checks_us``: ``master.checks.report_rejection`` (the compiled pass of an honest report);
* ``intake_us``: the three in a row.

Each figure is the median over ``--rounds`` rounds of the mean over
``--repeat`` calls (microseconds); the rounds interleave the layers, so
machine load drifts on all alike.
"""

from __future__ import annotations

import json
import statistics
import time

import click
import numpy as np

__all__ = ["command", "measure"]


def _report_frames(particles: int, dimensions: int, covered: int) -> tuple[list[bytes], object]:
    """The wire frames of a real report and the stage plan it belongs to."""
    from hmcpso_dist import wire
    from hmcpso_dist.optim.bounds import Bounds
    from hmcpso_dist.trackers.stages import StagePlan, advance_subswarm, init_state
    from hmcpso_dist.wire import run_messages

    d = dimensions
    plan = StagePlan(frame=3, stage=2, label="bench", dims=list(range(d)), base_pose=np.zeros(d), center=np.zeros(d),
                     sigma=np.full(d, 0.2), bounds=Bounds(-np.ones(d), np.ones(d)), n_subswarms=3,
                     subswarm_particles=particles, master_particles=particles, iterations=covered + 1,
                     g_max=covered + 1)

    def fitness(positions):
        return np.sum(positions**2, axis=1) / positions.shape[1]

    state, _ = init_state(plan, 1, 0, fitness)
    trail = []
    for t in range(1, covered + 1):
        state, _ = advance_subswarm(plan, 1, t, state, 0, fitness)
        trail.append((state.best_cost, state.best_position))
    message = run_messages.report_message("bench", plan, 1, covered, state, trail, covered * particles, 0.01)
    return [bytes(part) for part in wire.encode(message)], plan


def measure(particles: int = 5, dimensions: int = 12, covered: int = 10, rounds: int = 7,
            repeat: int = 2000) -> dict:
    """The figures of the module docstring, as a dict."""
    from hmcpso_dist import wire
    from hmcpso_dist.wire import run_messages
    from master.checks import report_rejection
    from master.pool import BASE_SPECS

    frames, plan = _report_frames(particles, dimensions, covered)
    expectations = wire.Expectations({**BASE_SPECS, "report": run_messages.report_spec(particles, dimensions)},
                                     ids={"run": "bench", "frame": plan.frame, "stage": plan.stage})
    owners, reported = {0: b"other", 1: b"me", 2: None}, [-1, 0, -1]
    decoded = wire.validate(wire.decode(frames), expectations)
    if report_rejection(plan, decoded, b"me", owners, reported) is not None:  # also compiles the checks
        raise RuntimeError("the benchmark's report was refused")

    def intake():
        message = wire.validate(wire.decode(frames), expectations)
        return report_rejection(plan, message, b"me", owners, reported)

    layers = {"decode_us": lambda: wire.decode(frames), "validate_us": lambda: wire.validate(decoded, expectations),
              "checks_us": lambda: report_rejection(plan, decoded, b"me", owners, reported), "intake_us": intake}
    samples: dict[str, list[float]] = {name: [] for name in layers}
    for _ in range(rounds):
        for name, call in layers.items():
            started = time.perf_counter()
            for _ in range(repeat):
                call()
            samples[name].append((time.perf_counter() - started) / repeat * 1e6)
    figures = {name: round(statistics.median(values), 2) for name, values in samples.items()}
    return {"particles": particles, "dimensions": dimensions, "trail": covered,
            "report_bytes": sum(len(f) for f in frames), **figures}


@click.command("intake")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object of the figures.")
@click.option("--particles", type=click.IntRange(min=1), default=5, show_default=True, help="A sub-swarm's particles.")
@click.option("--dimensions", type=click.IntRange(min=1), default=12, show_default=True,
              help="The stage's DOFs (the paper's largest stage has 12).")
@click.option("--trail", "covered", type=click.IntRange(min=1), default=10, show_default=True,
              help="Iterations a report covers (--report-every).")
@click.option("--rounds", type=click.IntRange(min=1), default=7, show_default=True)
@click.option("--repeat", type=click.IntRange(min=1), default=2000, show_default=True)
def command(as_json, particles, dimensions, covered, rounds, repeat):
    """What taking one report in costs the master: decoding, validation, checks (microseconds)."""
    figures = measure(particles, dimensions, covered, rounds, repeat)
    if as_json:
        click.echo(json.dumps(figures))
        return
    click.echo(f"one report of {particles} particles x {dimensions} DOFs, a trail of {covered} "
               f"({figures['report_bytes']} bytes), medians of {rounds} rounds:")
    for name in ("decode_us", "validate_us", "checks_us", "intake_us"):
        click.echo(f"  {name[:-3]:<9} {figures[name]:8.1f} us")
