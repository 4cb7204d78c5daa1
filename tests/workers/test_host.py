"""workers/host.py: the socket-free sub-swarm host, driven with the run's real messages.

A tiny synthetic capture gives the frame's maps; every message is built by
``hmcpso_dist.wire.run_messages`` as the master builds it, sent through the codec and
validated against what the host expects, as the worker's loop does. The
reports' states must be those of ``init_state`` / ``advance_subswarm`` computed
here directly, bit for bit, on a model and cameras not taken from the welcome.
"""

from __future__ import annotations

import numpy as np
import pytest
from host_support import over_the_wire, tiny_run

from hmcpso_dist import wire
from hmcpso_dist.body.layouts import hierarchy_stages
from hmcpso_dist.likelihood.fitness import Fitness
from hmcpso_dist.optim.swarm import STATE_FIELDS
from hmcpso_dist.trackers.config import TrackerConfig
from hmcpso_dist.trackers.initialisation import truncated_pose
from hmcpso_dist.trackers.plans import make_plan
from hmcpso_dist.trackers.stages import advance_subswarm, init_state, stage_fitness
from hmcpso_dist.wire import run_messages
from hmcpso_dist.wire.map_codec import encode_frame_maps
from hmcpso_dist.wire.run_messages import TRAIL_COSTS, TRAIL_POSITIONS
from master.checks import report_rejection
from workers.host import SubswarmHost

RUN = "test-run"
CONFIG = TrackerConfig(seed=11, iterations=6, subswarms=3, particles=16)


@pytest.fixture(scope="module")
def frame(synthetic_capture):
    """The first frame of a tiny capture: the welcome's config, the maps, a stage plan, the fitness."""
    run = tiny_run(synthetic_capture.tiny(n_frames=1), CONFIG, 1)
    (prepared,) = run.prepared
    start = truncated_pose(run.model, run.cameras, prepared.silhouettes)
    own = hierarchy_stages(run.layout)[0]
    plan = make_plan(run.layout, prepared.frame, 0, "root", own, (), start, np.full(len(own), 0.05),
                     np.full(len(own), 0.2), n_subswarms=CONFIG.subswarms,
                     subswarm_particles=CONFIG.subswarm_particles, master_particles=CONFIG.master_particles,
                     iterations=CONFIG.iterations, g_max=CONFIG.iterations)
    fitness = stage_fitness(plan, Fitness(run.model, run.cameras, prepared.maps, kind=CONFIG.fitness))
    return {"config": run.config, "maps": prepared.maps, "plan": plan, "fitness": fitness}


def direct_states(frame, swarm: int) -> list:
    """``swarm``'s state after each iteration of the stage, computed in this process."""
    plan, fitness = frame["plan"], frame["fitness"]
    state, _ = init_state(plan, swarm, CONFIG.seed, fitness)
    states = [state]
    for t in range(1, plan.iterations):
        state, _ = advance_subswarm(plan, swarm, t, state, CONFIG.seed, fitness)
        states.append(state)
    return states


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def loaded_host(frame) -> SubswarmHost:
    """A host after the run's welcome and the frame's maps."""
    host = SubswarmHost()
    host.welcome(over_the_wire(run_messages.welcome(RUN, None, frame["config"]), host.expectations))
    description, arrays = encode_frame_maps(frame["maps"])
    replies = host.frame_maps(over_the_wire(run_messages.frame_message(RUN, frame["plan"].frame, description, arrays),
                                   host.expectations))
    assert [r.type for r in replies] == [wire.MessageType.HEARTBEAT]
    assert replies[0].meta["frame"] == frame["plan"].frame
    return host


def run_stage_message(host: SubswarmHost, message: wire.Message) -> list[wire.Message]:
    """The reports the host sends for a stage message, as the master receives them."""
    plan = message.meta["plan"]
    spec = {"report": run_messages.report_spec(plan["subswarm_particles"], len(message.arrays["dims"]))}
    expectations = wire.Expectations(spec, ids={"run": RUN, "frame": message.frame, "stage": message.stage})
    return [over_the_wire(r, expectations) for r in host.stage(over_the_wire(message, host.expectations))]


def assert_report_is(report, state, trail_states, plan) -> None:
    for name in STATE_FIELDS:
        assert same_bits(report.arrays[name], getattr(state, name)), name
    assert same_bits(report.arrays[TRAIL_COSTS], np.array([s.best_cost for s in trail_states]))
    assert same_bits(report.arrays[TRAIL_POSITIONS], np.array([s.best_position for s in trail_states]))
    assert report.meta["n_evals"] == len(trail_states) * plan.subswarm_particles
    assert report.meta["best_cost"] == state.best_cost


def test_a_stage_streams_reports_equal_to_the_direct_computation(frame):
    host = loaded_host(frame)
    plan = frame["plan"]
    reports = run_stage_message(host, run_messages.stage_message(RUN, plan, [0, 2], report_every=2))
    # iteration 0 of each, then iteration by iteration over both: reports after 2, 4 and the last (5)
    assert [(r.swarm, r.iteration) for r in reports] == [(0, 0), (2, 0), (0, 2), (2, 2), (0, 4), (2, 4),
                                                        (0, 5), (2, 5)]
    expected = {s: direct_states(frame, s) for s in (0, 2)}
    covered = {0: [0], 2: [1, 2], 4: [3, 4], 5: [5]}  # the iterations each report's trail covers
    for report in reports:
        states = expected[report.swarm]
        assert_report_is(report, states[report.iteration], [states[t] for t in covered[report.iteration]], plan)
    # and the master takes every one of them, in order
    owners, reported = {0: b"me", 1: None, 2: b"me"}, [-1, -1, -1]
    for report in reports:
        assert report_rejection(plan, report, b"me", owners, reported) is None
        reported[report.swarm] = report.iteration
    assert reported == [plan.iterations - 1, -1, plan.iterations - 1]


@pytest.mark.parametrize("resume", [3, 0, run_messages.NO_RESUME])
def test_a_take_over_streams_on_from_the_given_iteration(frame, resume):
    """The new owner of sub-swarm 1 gets its state after ``resume`` (none: it starts it at 0)."""
    plan = frame["plan"]
    states = direct_states(frame, 1)
    host = loaded_host(frame)
    state = states[resume].pack() if resume != run_messages.NO_RESUME else None
    message = run_messages.stage_message(RUN, plan, [1], report_every=2, resume=(resume, state))
    reports = run_stage_message(host, message)
    start = resume + 1
    due = [t for t in range(max(start, 1), plan.iterations) if (t - max(start, 1) + 1) % 2 == 0
           or t == plan.iterations - 1]
    if resume == run_messages.NO_RESUME:
        due = [0, *due]
    assert [(r.swarm, r.iteration) for r in reports] == [(1, t) for t in due]
    first = start
    for report in reports:
        covered = [report.iteration] if report.iteration == 0 else list(range(first, report.iteration + 1))
        assert_report_is(report, states[report.iteration], [states[t] for t in covered], plan)
        first = report.iteration + 1


def test_a_stage_for_another_frame_or_before_the_maps_is_refused(frame):
    plan = frame["plan"]
    message = run_messages.stage_message(RUN, plan, [0], report_every=1)
    fresh = SubswarmHost()
    with pytest.raises(wire.StaleMessage):  # no run joined: nothing of a run matches
        over_the_wire(message, fresh.expectations)
    fresh.welcome(over_the_wire(run_messages.welcome(RUN, None, frame["config"]), fresh.expectations))
    with pytest.raises(wire.StaleMessage):  # a frame whose maps it does not hold
        over_the_wire(message, fresh.expectations)
    with pytest.raises(ValueError, match="before the frame's maps"):
        list(fresh.stage(over_the_wire(message)))
    host = loaded_host(frame)
    for bad in (0, plan.iterations + 1):
        with pytest.raises(ValueError, match="report_every"):
            list(host.stage(over_the_wire(run_messages.stage_message(RUN, plan, [0], report_every=bad), host.expectations)))
    with pytest.raises(ValueError, match="outside"):
        list(host.stage(over_the_wire(run_messages.stage_message(RUN, plan, [plan.n_subswarms], 1), host.expectations)))
