"""Spans of swarm updates (one compiled loop) against the update-by-update numpy steps, bit for bit.

The fitness is the real one: maps built by the real ``MapBuilder`` from a
rendered walk, the compiled kernel (spans) and the numpy reference (the
steps' Python path). Each plan comes from the real H-MCPSO schedule, so the
soft-partition clamp and the joint limits bound the flight.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.formats.pose_csv import read_poses_csv
from hmcpso_dist.likelihood import fitness as fitness_module
from hmcpso_dist.likelihood.fitness import Fitness
from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.optim.random_streams import Draws, stage_generator
from hmcpso_dist.synth.writer import make_capture
from hmcpso_dist.trackers import schedules, stages
from hmcpso_dist.trackers.config import TrackerConfig
from hmcpso_dist.trackers.stages import StagePlan

pytestmark = pytest.mark.skipif(not fitness_module.numba_available(), reason="numba is not installed")

SEED = 11


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    """(model, cameras, maps of frame 1, true pose of frame 1)."""
    from hmcpso_dist.imaging.maps import MapBuilder

    path = make_capture(tmp_path_factory.mktemp("spans") / "walk", motion="walk", n_frames=2, seed=2,
                        n_cameras=3, size=(328, 245), write_masks=False)
    _, _, _, poses = read_poses_csv(path / "gt" / "poses.csv")
    with Capture.open(path) as capture:
        maps = MapBuilder.from_capture(capture).build(1, capture.frame(1))
        return BodyModel(height=capture.subject_height), capture.cameras, maps, poses[1]


def schedule_plans(model, start, fitness, iterations=8):
    """Every plan of one H-MCPSO frame (each stage run with the spans, as tracking does)."""
    config = TrackerConfig(iterations=iterations)
    plans = []
    schedule = schedules.hmcpso_schedule(config, model.layout, 1, start)
    plan = next(schedule)
    try:
        while True:
            plans.append(plan)
            plan = schedule.send(stages.run_stage(plan, SEED, fitness))
    except StopIteration:
        return plans


@pytest.fixture(scope="module")
def compiled(frame):
    model, cameras, maps, _ = frame
    fitness = Fitness(model, cameras, maps)
    assert fitness.compiled_arguments() is not None
    return fitness


def start_of(truth, model):
    start = truth.copy()
    start[0] += 0.04
    start[model.layout.index("l_elbow_y")] += 0.2
    start[model.layout.index("r_knee_y")] -= 0.15
    return start


def same_outcome(a, b) -> bool:
    return a.best_cost == b.best_cost and a.best_pose.tobytes() == b.best_pose.tobytes() \
        and a.evaluations == b.evaluations


def test_a_stage_in_spans_equals_the_update_by_update_order(frame, compiled):
    model, _, _, truth = frame
    plans = schedule_plans(model, start_of(truth, model), compiled)
    assert len(plans) == 6 and any(np.isfinite(p.bounds.lower).all() for p in plans)
    for plan in plans:
        spans = stages.run_stage(plan, SEED, compiled)
        steps = stages.run_stage_by_update(plan, SEED, compiled)
        assert same_outcome(spans, steps), plan.label


def test_sub_swarm_spans_in_threads_give_one_threads_stage(frame, compiled):
    """``run_stage(threads=)``, as ``hmcpso track`` runs its stages: the sub-swarms' spans at once,
    the same outcome and evaluation count as one after the other, over every stage of a frame."""
    model, _, _, truth = frame
    plans = schedule_plans(model, start_of(truth, model), compiled)
    assert any(plan.n_subswarms > 1 for plan in plans)
    for plan in plans:
        counted = compiled.evaluations
        one = stages.run_stage(plan, SEED, compiled, threads=1)
        in_turn = compiled.evaluations - counted
        several = stages.run_stage(plan, SEED, compiled, threads=3)
        assert same_outcome(one, several), plan.label
        assert compiled.evaluations - counted == 2 * in_turn == 2 * one.evaluations, plan.label


def test_the_compiled_spans_equal_the_numpy_steps_of_the_reference_fitness(frame, compiled):
    model, cameras, maps, truth = frame
    reference = Fitness(model, cameras, maps, backend="numpy")
    assert reference.compiled_arguments() is None  # so the spans take the Python steps
    plan = schedule_plans(model, start_of(truth, model), compiled, iterations=4)[3]  # a limb with soft parents
    assert same_outcome(stages.run_stage(plan, SEED, compiled), stages.run_stage(plan, SEED, reference))


def test_spans_cut_anywhere_give_the_same_states_and_trails(frame, compiled):
    model, _, _, truth = frame
    plan = schedule_plans(model, start_of(truth, model), compiled)[2]
    state, _ = stages.init_state(plan, 1, SEED, stages.stage_fitness(plan, compiled))
    whole = stages.advance_subswarm_span(plan, 1, state, 1, plan.iterations - 1, SEED, compiled)
    head = stages.advance_subswarm_span(plan, 1, state, 1, 2, SEED, compiled)
    tail = stages.advance_subswarm_span(plan, 1, head.state, 3, plan.iterations - 1, SEED, compiled)
    assert whole.state.same_as(tail.state)
    assert np.array_equal(whole.best_costs, np.concatenate([head.best_costs, tail.best_costs]))
    assert np.array_equal(whole.best_positions, np.concatenate([head.best_positions, tail.best_positions]))
    # the trail is the best after each update, as the steps give it
    step_state = state
    for t in range(1, plan.iterations):
        step_state, _ = stages.advance_subswarm(plan, 1, t, step_state, SEED, stages.stage_fitness(plan, compiled))
        assert whole.best_costs[t - 1] == step_state.best_cost
        assert np.array_equal(whole.best_positions[t - 1], step_state.best_position)


def test_the_master_span_cut_in_two_equals_one(frame, compiled):
    model, _, _, truth = frame
    plan = schedule_plans(model, start_of(truth, model), compiled)[1]
    fitness = stages.stage_fitness(plan, compiled)
    last = plan.iterations - 1
    trails = [stages.advance_subswarm_span(plan, s, stages.init_state(plan, s, SEED, fitness)[0], 1, last, SEED,
                                           compiled) for s in range(plan.n_subswarms)]
    costs, positions = stages.subswarm_bests(trails)
    master, _ = stages.init_state(plan, plan.master_id, SEED, fitness)
    whole = stages.advance_master_span(plan, master, 1, costs, positions, SEED, compiled)
    head = stages.advance_master_span(plan, master, 1, costs[:3], positions[:3], SEED, compiled)
    tail = stages.advance_master_span(plan, head.state, 4, costs[3:], positions[3:], SEED, compiled)
    assert whole.state.same_as(tail.state) and np.array_equal(whole.best_costs[3:], tail.best_costs)


def test_confinement_and_zero_width_limits_match_the_numpy_steps(frame, compiled):
    """Tight bounds (every particle hits them) and a DOF with lower == upper (vmax 0: the sign of
    a zero velocity follows numpy's minimum/maximum rule)."""
    model, _, _, truth = frame
    dims = np.array([0, 1, 2, model.layout.index("l_elbow_y"), model.layout.index("l_shoulder_z")])
    centre = truth[dims]
    lower, upper = centre - 0.01, centre + 0.01
    lower[3] = upper[3] = centre[3]
    plan = StagePlan(frame=1, stage=0, label="tight", dims=dims, base_pose=truth, center=centre,
                     sigma=np.full(5, 0.05), bounds=Bounds(lower, upper), n_subswarms=2, subswarm_particles=4,
                     master_particles=3, iterations=7, g_max=7)
    assert same_outcome(stages.run_stage(plan, SEED, compiled), stages.run_stage_by_update(plan, SEED, compiled))


def test_draws_are_one_stream_per_swarm_and_stage_laid_out_by_update(frame):
    model, _, _, truth = frame
    plan = StagePlan(frame=4, stage=2, label="x", dims=np.array([0, 1, 2]), base_pose=truth, center=truth[:3],
                     sigma=np.full(3, 0.01), bounds=Bounds(truth[:3] - 1, truth[:3] + 1), n_subswarms=2,
                     subswarm_particles=5, master_particles=4, iterations=6, g_max=6)
    normal, uniform = stages.swarm_draws(plan, 1, SEED)
    generator = stage_generator(SEED, 4, 2, 1)
    assert np.array_equal(normal, generator.standard_normal((5, 3)))
    assert np.array_equal(uniform, generator.random((5, 2, 5, 3)))
    _, master = stages.swarm_draws(plan, plan.master_id, SEED)
    assert master.shape == (5, 3, 4, 3)  # r1, r2, r3 of each update (eq 3)
    assert not uniform.flags.writeable
    other_swarm = stages.swarm_draws(plan, 0, SEED)[1]
    assert not np.array_equal(other_swarm, uniform)
    draws = Draws(uniform[0])
    assert np.array_equal(draws.random((5, 3)), uniform[0, 0]) and np.array_equal(draws.random((5, 3)), uniform[0, 1])
    with pytest.raises(ValueError, match="uniform draw 2"):
        draws.random((5, 3))  # a sub-swarm update draws two
    with pytest.raises(ValueError, match="normals of shape"):
        Draws(normal).standard_normal((4, 3))


def test_spans_refuse_updates_outside_the_stage(frame, compiled):
    model, _, _, truth = frame
    plan = schedule_plans(model, start_of(truth, model), compiled, iterations=4)[0]
    state, _ = stages.init_state(plan, 0, SEED, stages.stage_fitness(plan, compiled))
    for first, last in ((0, 2), (2, 1), (1, plan.iterations)):
        with pytest.raises(ValueError, match="outside"):
            stages.advance_subswarm_span(plan, 0, state, first, last, SEED, compiled)
    with pytest.raises(ValueError, match="finite"):
        stages.advance_master_span(plan, state, 1, [0.5], [[np.nan] * plan.dimensions], SEED, compiled)
