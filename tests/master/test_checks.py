"""master/checks.py: the master's checks of a report, one rejection at a time.

Every report here is a real one: a sub-swarm state computed by ``init_state`` /
``advance_subswarm``, built by ``run_messages.report_message``, sent through the
codec and validated against ``run_messages.report_spec`` as the runner does;
each case then changes one thing of it.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmcpso_dist import wire
from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.trackers.stages import StagePlan, advance_subswarm, init_state
from hmcpso_dist.wire import run_messages
from hmcpso_dist.wire.run_messages import TRAIL_COSTS, TRAIL_POSITIONS
from master.checks import REJECTION_KINDS, report_rejection

SEED = 7
ME, OTHER = b"worker-me", b"worker-other"
OWNERS = {0: OTHER, 1: ME, 2: None}


def plan() -> StagePlan:
    d = 3
    return StagePlan(frame=4, stage=2, label="test", dims=[0, 1, 2], base_pose=np.zeros(8), center=np.zeros(d),
                     sigma=np.full(d, 0.2), bounds=Bounds(-np.ones(d), np.ones(d)), n_subswarms=3,
                     subswarm_particles=5, master_particles=5, iterations=6, g_max=6)


def fitness(positions: np.ndarray) -> np.ndarray:
    """Costs within the fitness's range [0, 2] (the check never evaluates: any such function will do)."""
    return np.sum(positions ** 2, axis=1) / positions.shape[1]


PLAN = plan()


def states(swarm: int, upto: int) -> list:
    state, _ = init_state(PLAN, swarm, SEED, fitness)
    out = [state]
    for t in range(1, upto + 1):
        state, _ = advance_subswarm(PLAN, swarm, t, state, SEED, fitness)
        out.append(state)
    return out


STATES = states(1, 5)


def over_the_wire(message: wire.Message) -> wire.Message:
    """``message`` as the master receives it: encoded, decoded, validated."""
    received = wire.decode([bytes(f) for f in wire.encode(message)])
    spec = {"report": run_messages.report_spec(PLAN.subswarm_particles, PLAN.dimensions)}
    return wire.validate(received, wire.Expectations(spec, ids={"run": "r1", "frame": 4, "stage": 2}))


def report(first: int = 1, last: int = 3, swarm: int = 1, n_evals: int | None = None, **arrays) -> wire.Message:
    """The report of sub-swarm ``swarm``'s iterations ``first .. last``, arrays replaced by ``arrays``."""
    trail = [(s.best_cost, s.best_position) for s in STATES[first:last + 1]]
    n = len(trail) * PLAN.subswarm_particles if n_evals is None else n_evals
    message = run_messages.report_message("r1", PLAN, swarm, last, STATES[last], trail, n, 0.01)
    message.arrays.update(arrays)
    return over_the_wire(message)


def check(message, sender=ME, reported=(2, 0, -1)):
    return report_rejection(PLAN, message, sender, OWNERS, list(reported))


def test_an_honest_report_is_taken():
    assert check(report(1, 3), reported=(2, 0, -1)) is None
    assert check(report(0, 0), reported=(2, -1, -1)) is None  # the initialisation
    assert check(report(4, 5), reported=(2, 3, -1)) is None  # the stage's last iteration


@pytest.mark.parametrize("sender, swarm", [(OTHER, 1), (ME, 0), (ME, 2), (ME, 3)],
                         ids=["not-the-owner", "another-workers-swarm", "the-masters-swarm", "no-such-swarm"])
def test_a_report_of_a_swarm_the_sender_does_not_own(sender, swarm):
    kind, detail = check(report(swarm=swarm), sender=sender, reported=(0, 0, 0, 0))
    assert kind == "sender" and f"sub-swarm {swarm}" in detail


def test_a_trail_whose_costs_and_positions_differ_in_length():
    trail = report().arrays[TRAIL_POSITIONS]
    kind, detail = check(report(**{TRAIL_POSITIONS: trail[:2]}))
    assert kind == "schema" and "trail of 3 costs and 2 positions" in detail
    kind, _ = check(report(**{TRAIL_COSTS: np.zeros(0), TRAIL_POSITIONS: np.zeros((0, 3))}))
    assert kind == "schema"


@pytest.mark.parametrize("first, last, reported, expected", [
    (1, 3, (0, 1, -1), "2..5"),  # a repeat of iteration 1
    (1, 3, (0, -1, -1), "0..5"),  # the initialisation skipped
    (2, 3, (0, 0, -1), "1..5"),  # a gap
])
def test_a_report_that_is_not_the_next_one_is_stale(first, last, reported, expected):
    kind, detail = check(report(first, last), reported=reported)
    assert kind == "stale" and detail.endswith(f"expected {expected}")


def test_a_report_past_the_stage_is_stale():
    message = report(4, 5)
    message.iteration = 6  # its ids say iteration 6 of a stage of 0..5
    kind, detail = check(message, reported=(0, 4, -1))
    assert kind == "stale" and "iterations 5..6" in detail


def test_an_evaluation_count_that_is_not_the_trails():
    kind, detail = check(report(1, 3, n_evals=3 * PLAN.subswarm_particles + 1))
    assert kind == "schema" and "n_evals 16, expected 15" in detail


@pytest.mark.parametrize("name, bad", [("pbest_costs", np.nan), ("pbest_costs", -np.inf), (TRAIL_COSTS, -np.inf),
                                       (TRAIL_COSTS, np.nan)])
def test_nan_or_minus_infinity_costs(name, bad):
    costs = report().arrays[name].copy()
    costs[0] = bad
    kind, detail = check(report(**{name: costs}))
    assert kind == "schema" and "NaN or -inf" in detail


def test_a_trail_that_does_not_end_at_the_states_best():
    trail = report().arrays[TRAIL_COSTS].copy()
    trail[-1] = np.nextafter(trail[-1], 3.0)  # one ulp off
    kind, detail = check(report(**{TRAIL_COSTS: trail}))
    assert kind == "schema" and "does not end at its state's best" in detail


def test_a_position_outside_the_bounds_is_a_fault():
    positions = report().arrays["positions"].copy()
    positions[2, 1] = 1.5
    kind, detail = check(report(positions=positions))
    assert kind == "fault" and "positions[2, 1] = 1.5 outside the stage's bounds" in detail
    assert "sub-swarm 1 iteration 3" in detail


def test_a_cost_below_the_fitness_range_is_a_fault():
    """A best cost of -1 with a trail that agrees: well formed, consistent, and a lie."""
    message = report()
    costs = message.arrays["pbest_costs"].copy()
    costs[int(costs.argmin())] = -1.0
    trail = message.arrays[TRAIL_COSTS].copy()
    trail[-1] = -1.0
    kind, detail = check(report(pbest_costs=costs, **{TRAIL_COSTS: trail}))
    assert kind == "fault" and "-1.0 outside" in detail


def test_every_kind_is_a_known_one():
    assert set(REJECTION_KINDS) == {"sender", "schema", "stale", "fault"}
    assert set(REJECTION_KINDS) - {"fault"} <= set(wire.ERROR_KINDS) | {"sender"}


@pytest.mark.parametrize("name", ["positions", "velocities", "pbest_positions", TRAIL_POSITIONS])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_positions_or_velocities_that_are_not_finite(name, bad):
    """The validation leaves values to these checks (one compiled pass for an honest report): a NaN or
    an infinity anywhere in the state or the trail is refused, with bounds that would hold any number too."""
    values = report().arrays[name].copy()
    values[-1, 0] = bad
    kind, detail = check(report(**{name: values}))
    assert kind == "schema" and f"non-finite {name}" in detail
    unbounded = StagePlan(**{**PLAN.__dict__, "bounds": Bounds(np.full(3, -np.inf), np.full(3, np.inf))})
    assert report_rejection(unbounded, report(**{name: values}), ME, OWNERS, [2, 0, -1])[0] == "schema"


def test_a_velocity_beyond_vmax_is_a_fault():
    velocities = report().arrays["velocities"].copy()
    velocities[1, 2] = 2 * PLAN.bounds.vmax[2]
    kind, detail = check(report(velocities=velocities))
    assert kind == "fault" and "beyond the stage's vmax" in detail
