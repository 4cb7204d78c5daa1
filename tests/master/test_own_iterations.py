"""master/own_iterations.py: the master's own swarm computes its spans in a thread beside the intake.

The spans are those of ``trackers.stages.advance_master_span`` called in line, bit for bit; the
loop can take reports in while one runs, is woken when it ends, and a span of a stage that started
again is dropped. The runtime's identity tests (tests/runtime) hold the poses of whole runs equal.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np
import pytest

from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.optim.swarm import best_of_states
from hmcpso_dist.trackers.stages import StagePlan, advance_master_span, advance_subswarm, init_state, stage_fitness
from master.barrier import StageBarrier
from master.own_iterations import OwnIterations
from master.reevaluation import BestReevaluator
from master.stage_state import ReportedState, StageState, TrailBest
from master.timings import RunnerStats

SEED = 5


def _plan() -> StagePlan:
    d = 3
    return StagePlan(frame=0, stage=0, label="test", dims=[0, 1, 2], base_pose=np.zeros(4), center=np.zeros(d),
                     sigma=np.full(d, 0.2), bounds=Bounds(-np.ones(d), np.ones(d)), n_subswarms=2,
                     subswarm_particles=3, master_particles=4, iterations=6, g_max=6)


class SlowFitness:
    """Full poses -> costs, the squared distance from a point; ``hold`` keeps a call waiting, so a
    test can see the loop go on while the span runs."""

    def __init__(self):
        self.hold = threading.Event()
        self.hold.set()
        self.threads: set[str] = set()

    def __call__(self, poses):
        self.threads.add(threading.current_thread().name)
        self.hold.wait(10)
        return np.sum((np.asarray(poses) - 0.3) ** 2, axis=1)


def _reported_stage(plan, fitness) -> StageState:
    """A stage whose two sub-swarms have reported every iteration (computed here, honestly)."""
    stage = StageState(plan, StageBarrier(plan.n_subswarms, plan.iterations, True), None,
                       stage_fitness(plan, fitness), [None] * plan.n_subswarms)
    for s in range(plan.n_subswarms):
        state, _ = init_state(plan, s, SEED, stage.fitness)
        trail = [TrailBest(state.best_cost, state.best_position, b"w")]
        for t in range(1, plan.iterations):
            state, _ = advance_subswarm(plan, s, t, state, SEED, stage.fitness)
            trail.append(TrailBest(state.best_cost, state.best_position, b"w"))
        stage.hold_state(s, ReportedState(state.pack(), plan.iterations - 1, b"w"), trail)
        stage.barrier.record(s, 0, plan.iterations - 1)
    return stage


def _own(wakes=None) -> OwnIterations:
    reevaluator = BestReevaluator(False, Counter(), lambda by, detail: None)
    return OwnIterations(SEED, 2, RunnerStats(), reevaluator, None if wakes is None else (lambda: wakes.append(1)))


def test_a_span_runs_in_its_thread_and_gives_the_numbers_computed_in_line():
    plan, fitness = _plan(), SlowFitness()
    stage, wakes = _reported_stage(plan, fitness), []
    own = _own(wakes)
    own.master_span(stage, 0, 0, fitness)  # the initialisation, in line
    start = stage.master_state
    p_costs, p_positions = zip(*(best_of_states(stage.pending[t]) for t in range(1, plan.iterations)))
    fitness.hold.clear()
    own.master_span(stage, 1, plan.iterations - 1, fitness)
    assert own.busy and not own.collect(stage)  # under way: the loop goes on meanwhile
    with pytest.raises(RuntimeError):
        own.master_span(stage, 1, 1, fitness)  # one span at a time
    fitness.hold.set()
    assert own.collect(stage, wait=True) and not own.busy
    assert wakes == [1] and any(name.startswith("master-swarm") for name in fitness.threads)
    expected = advance_master_span(plan, start, 1, np.array(p_costs), np.array(p_positions), SEED, fitness)
    for name in ("positions", "velocities", "pbest_positions", "pbest_costs"):
        assert np.array_equal(getattr(stage.master_state, name), getattr(expected.state, name)), name
    assert stage.barrier.master_done == plan.iterations - 1 and stage.barrier.done
    own.close()


def test_a_span_of_a_stage_that_started_again_is_dropped():
    plan, fitness = _plan(), SlowFitness()
    stage = _reported_stage(plan, fitness)
    own = _own()
    own.master_span(stage, 0, 0, fitness)
    start = stage.master_state
    fitness.hold.clear()
    own.master_span(stage, 1, 3, fitness)
    stage.restart = True  # a fault while it ran
    fitness.hold.set()
    assert own.collect(stage, wait=True)
    assert stage.master_state is start and stage.barrier.master_done == 0
    own.close()


def test_the_servers_wake_ends_a_poll_from_another_thread():
    from master.server import MasterServer

    server = MasterServer("tcp://127.0.0.1:0", keys=None)
    try:
        threading.Timer(0.2, server.wake).start()
        started = time.monotonic()
        messages, closed = server.poll(5000)
        assert time.monotonic() - started < 2.0 and messages == [] and closed == []
        started = time.monotonic()
        server.poll(300)  # the wake was drained: the next poll waits its time
        assert time.monotonic() - started >= 0.25
    finally:
        server.close()
    server.wake()  # after close: nothing, no error


def test_where_the_master_runs_a_sub_swarm_too_its_span_is_computed_in_the_loop():
    plan, fitness = _plan(), SlowFitness()
    threaded, in_line = _reported_stage(plan, fitness), _reported_stage(plan, fitness)
    for stage, in_thread in ((threaded, True), (in_line, False)):
        own = _own()
        own.master_span(stage, 0, 0, fitness)
        fitness.threads.clear()
        own.master_span(stage, 1, plan.iterations - 1, fitness, in_thread)
        assert own.busy is in_thread
        own.collect(stage, wait=True)
        assert stage.barrier.done and (threading.current_thread().name in fitness.threads) is not in_thread
        own.close()
    for name in ("positions", "velocities", "pbest_positions", "pbest_costs"):
        assert np.array_equal(getattr(threaded.master_state, name), getattr(in_line.master_state, name)), name
    assert threaded.evaluations == in_line.evaluations
