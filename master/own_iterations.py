"""The iterations the master computes itself: its own swarm's, and the sub-swarms no worker holds.

The master swarm's iteration ``t`` (eq 3-5) reads p^S_g, the best of the
sub-swarms' bests after ``t``; the runner computes it as soon as every
sub-swarm's trail reaches ``t`` (:mod:`master.barrier`), as one span over
every iteration that has become due, after re-evaluating the reported bests
that make p^S_g (those of the reports the spot check drew,
:mod:`master.reevaluation`). A span runs in a thread of its own (one at a
time, in order), beside the loop that takes the next reports in: the span is
one compiled call that releases the GIL, so with many workers the master's
intake of a report interval's reports overlaps its swarm's span over the
interval before, where one after the other they made the master the wall of
weak scaling (docs/scaling.md, "The master's own swarm beside its intake").
The thread wakes the loop (``MasterServer.wake``) when its span is done.
Where the master also runs a sub-swarm itself (``--local auto`` on fewer cores
than swarms: the cores are full), the span is computed in the loop, as a
second thread there only competed for them (docs/benchmarks.md). A sub-swarm with no worker (kept by
``master_subswarms``, or left after a loss with no worker to take it) runs
here one report interval at a time, so that the master's own swarm and the
messages are served in between. The numbers are those of
``trackers.stages.run_stage``, bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from hmcpso_dist.optim.swarm import best_of_states, lowest_cost_index, sanitize_costs
from hmcpso_dist.trackers.stages import Span, advance_master_span, init_state, subswarm_iterations
from master.reevaluation import BestReevaluator
from master.stage_state import ReportedState, StageState, TrailBest
from master.timings import RunnerStats


class OwnIterations:
    """Computes the master's share of a stage (see the module docstring).

    Parameters
    ----------
    seed : int
    report_every : int
        Iterations of a sub-swarm the master runs at a time.
    stats : RunnerStats
        Where the seconds go: ``master_s`` (what the loop does here), and ``eval_s`` for the master
        swarm's spans.
    reevaluator : BestReevaluator
    wake : callable, optional
        Called from the span's thread when a span is done, to end the loop's wait for traffic
        (``MasterServer.wake``).
    """

    def __init__(self, seed: int, report_every: int, stats: RunnerStats, reevaluator: BestReevaluator,
                 wake: Callable[[], None] | None = None):
        self.seed = seed
        self.report_every = report_every
        self.stats = stats
        self.reevaluator = reevaluator
        self.wake = wake
        self._thread: ThreadPoolExecutor | None = None  # made at the first span
        self._running: _RunningSpan | None = None

    @property
    def busy(self) -> bool:
        """A span of the master's swarm is under way (its next one waits for it)."""
        return self._running is not None

    def master_span(self, stage: StageState, first: int, last: int, pose_fitness, in_thread: bool = True) -> None:
        """Start the master's iterations ``first .. last``: its initialisation, computed here, or one
        span (eq 3-5) from p^S_g after each of them, once the bests that make p^S_g are verified,
        computed in the span's thread (:meth:`collect` takes it in), or here when not ``in_thread``.

        ``pose_fitness``: full poses ``(n, n_dof)`` -> costs ``(n,)``, the frame's.
        """
        if self._running is not None:
            raise RuntimeError("the master's previous span is still under way")
        started = time.perf_counter()
        plan = stage.plan
        if first == 0:
            stage.master_state, n = init_state(plan, plan.master_id, self.seed, stage.fitness)
            stage.evaluations += n
            stage.barrier.master_computed(0)
            self.stats.master_s += time.perf_counter() - started
            return
        reports = [stage.pending.pop(t) for t in range(first, last + 1)]  # the sub-swarms' bests after t
        costs = np.empty(len(reports))
        positions = np.empty((len(reports), plan.dimensions))
        winners = []
        for k, bests in enumerate(reports):
            costs[k], positions[k] = best_of_states(bests)
            winner = int(lowest_cost_index(sanitize_costs([b.best_cost for b in bests])))  # = best_of_states's pick
            if bests[winner].drawn:  # the spot check's sample; the stage's winner is checked at its end
                winners.append((winner, costs[k], positions[k], bests[winner].by))
        if not self.reevaluator.verify_bests(stage, winners):
            for t, bests in zip(range(first, last + 1), reports):
                stage.pending[t] = bests  # not consumed: the stage starts again
            self.stats.master_s += time.perf_counter() - started
            return
        if not in_thread:
            span, seconds = _timed_span(plan, stage.master_state, first, costs, positions, self.seed, pose_fitness)
            self.stats.eval_s += seconds  # a span is the fitness, nearly all of it
            self._take(stage, first, last, span)
            self.stats.master_s += time.perf_counter() - started
            return
        if self._thread is None:
            self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="master-swarm")
        future = self._thread.submit(_timed_span, plan, stage.master_state, first, costs, positions, self.seed,
                                     pose_fitness)
        if self.wake is not None:
            future.add_done_callback(lambda _: self.wake())
        self._running = _RunningSpan(future, stage, first, last)
        self.stats.master_s += time.perf_counter() - started

    def collect(self, stage: StageState, wait: bool = False) -> bool:
        """Take in the span under way once it is done (``wait``: wait for it); True when one was.

        A span of a stage that has since started again (a fault) is dropped: the stage begins anew
        from its plan.
        """
        running = self._running
        if running is None or not (wait or running.future.done()):
            return False
        self._running = None
        span, seconds = running.future.result()  # an error in the span is raised here, in the loop
        self.stats.eval_s += seconds  # a span is the fitness, nearly all of it; the runner counts its
        # seconds as the master's work while the loop waits for traffic (master.runner._traffic)
        if running.stage is stage and not stage.restart:
            self._take(stage, running.first, running.last, span)
        return True

    @staticmethod
    def _take(stage: StageState, first: int, last: int, span: Span) -> None:
        stage.master_state = span.state
        stage.evaluations += span.evaluations
        stage.barrier.master_computed(first, last)

    def close(self) -> None:
        """Wait for a span under way and end the span's thread."""
        if self._running is not None:
            self._running.future.exception()
            self._running = None
        if self._thread is not None:
            self._thread.shutdown(wait=True)
            self._thread = None

    def advance_unowned(self, stage: StageState, owners: Mapping[int, bytes | None], pose_fitness) -> bool:
        """One report interval of each sub-swarm that no worker owns and that owes iterations
        (its initialisation alone first); True when any ran."""
        barrier, plan = stage.barrier, stage.plan
        worked = False
        for s in range(plan.n_subswarms):
            if owners.get(s) is not None or not barrier.owes(s):
                continue
            started = time.perf_counter()
            first = barrier.reported[s] + 1
            last = 0 if first == 0 else min(first + self.report_every - 1, barrier.released)
            state = stage.states[s].state() if first > 0 else None
            span = subswarm_iterations(plan, s, state, first, last, self.seed, pose_fitness, stage.fitness)
            stage.hold_state(s, ReportedState.computed(span.state, last),
                             [TrailBest(float(c), p) for c, p in zip(span.best_costs, span.best_positions)])
            barrier.record(s, first, last)
            stage.evaluations += span.evaluations
            self.stats.master_s += time.perf_counter() - started
            worked = True
        return worked


@dataclass(frozen=True, eq=False)
class _RunningSpan:
    """The master's span under way: its future ``(Span, seconds)`` and what it covers."""

    future: Future
    stage: StageState
    first: int
    last: int


def _timed_span(plan, state, first, costs, positions, seed, pose_fitness) -> tuple[Span, float]:
    """:func:`advance_master_span` and its wall seconds (run in the span's thread)."""
    started = time.perf_counter()
    span = advance_master_span(plan, state, first, costs, positions, seed, pose_fitness)
    return span, time.perf_counter() - started
