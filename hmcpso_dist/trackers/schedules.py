"""Frame schedules of the PSO family: which stages a frame runs, in what order.

A schedule is a generator: it yields a :class:`~hmcpso_dist.trackers.stages.StagePlan`,
receives that stage's :class:`~hmcpso_dist.trackers.stages.StageOutcome` back
(``generator.send``), and finally returns a :class:`FrameOutcome`. It holds no
fitness and no swarm: whoever drives it runs each stage, in this process
(:func:`drive` with :func:`~hmcpso_dist.trackers.stages.run_stage`) or across
worker processes (the distributed master drives the very same generator), so
both runtimes take the same decisions from the same numbers.

Schedules (ALGORITHM.md §9-11):

* H-MCPSO: 6 hierarchical stages, soft partitioning, 3 x 5 + 5 particles, 30
  iterations: 3600 evaluations a frame. The first frame runs the automatic
  initialisation first; a frame whose cost says the track is lost is searched
  again with it (recovery).
* MCPSO and PSO: one stage over all 34 DOFs, 180 iterations (g_max 180).
* HPSO: 6 stages, hard partitioning, one swarm of 10, 60 iterations (g_max 60).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist.body import (
    SOFT_SIGMA_ANGLE,
    SOFT_SIGMA_TRANSLATION,
    BodyLayout,
    hierarchy_stages,
    soft_parent_dims,
)
from hmcpso_dist.swarm import Bounds
from hmcpso_dist.trackers.config import TrackerConfig
from hmcpso_dist.trackers.stages import StageOutcome, StagePlan

STAGE_LABELS = ("root", "torso_head", "l_arm", "r_arm", "l_leg", "r_leg")

Schedule = Generator[StagePlan, StageOutcome, "FrameOutcome"]


@dataclass
class FrameOutcome:
    """What a frame's search found.

    Attributes
    ----------
    pose : numpy.ndarray, shape (n_dof,)
    cost : float
        Fitness of ``pose``.
    evaluations : int
        All fitness evaluations of the frame.
    extra_evaluations : int
        Of those, the ones spent on initialisation or recovery (beyond the regular budget).
    initialised, lost : bool
        The frame ran the automatic initialisation / was found lost and searched again.
    stage_costs : list of (str, float)
        The best cost after each stage, by label.
    """

    pose: np.ndarray
    cost: float
    evaluations: int = 0
    extra_evaluations: int = 0
    initialised: bool = False
    lost: bool = False
    stage_costs: list = field(default_factory=list)


@dataclass
class _Tally:
    evaluations: int = 0
    stage_costs: list = field(default_factory=list)

    def add(self, plan: StagePlan, outcome: StageOutcome) -> None:
        self.evaluations += outcome.evaluations
        self.stage_costs.append((plan.label, float(outcome.best_cost)))


def _sigma_and_window(layout: BodyLayout, dims, sigma_t: float, sigma_a: float, window_t: float, window_a: float):
    translation = layout.is_translation[np.asarray(dims, dtype=np.intp)]
    return np.where(translation, sigma_t, sigma_a), np.where(translation, window_t, window_a)


def make_plan(layout: BodyLayout, frame: int, stage_id: int, label: str, own_dims, parent_dims, best: np.ndarray,
              sigma: np.ndarray, window: np.ndarray, *, n_subswarms: int, subswarm_particles: int,
              master_particles: int, iterations: int, g_max: int) -> StagePlan:
    """A stage over ``parent_dims + own_dims`` around ``best``.

    Parameters
    ----------
    own_dims, parent_dims : sequence of int
        The stage's DOFs and its soft-partition parents (§9), which start from
        ``N(best, sigma_soft)`` and stay within ``best +- 3 sigma_soft``.
    best : numpy.ndarray, shape (n_dof,)
    sigma, window : numpy.ndarray, shape (len(own_dims),)
        Start spread and search half-width of the own DOFs.
    """
    parent_dims = tuple(parent_dims)
    own_dims = tuple(own_dims)
    dims = np.array(parent_dims + own_dims, dtype=np.int64)
    soft = np.where(layout.is_translation[list(parent_dims)], SOFT_SIGMA_TRANSLATION, SOFT_SIGMA_ANGLE) \
        if parent_dims else np.zeros(0)
    full_sigma = np.concatenate([soft, sigma])
    half_width = np.concatenate([3.0 * soft, window])
    center = best[dims]
    bounds = Bounds(layout.lower[dims], layout.upper[dims]).narrowed(center, half_width)
    return StagePlan(
        frame=frame, stage=stage_id, label=label, dims=dims, base_pose=best, center=bounds.clip(center),
        sigma=full_sigma, bounds=bounds, n_subswarms=n_subswarms, subswarm_particles=subswarm_particles,
        master_particles=master_particles, iterations=iterations, g_max=g_max,
    )


def _hierarchical_pass(config: TrackerConfig, layout: BodyLayout, frame: int, best: np.ndarray,
                       stage_ids: Iterator[int], tally: _Tally, *, sigma_t: float, sigma_a: float,
                       root_sigma_t: float, window_t: float, window_a: float, prefix: str = ""):
    """Six H-MCPSO stages (§9, soft partitioning). Returns ``(pose, cost)``."""
    cost = math.inf
    parents = soft_parent_dims(layout)
    for k, own in enumerate(hierarchy_stages(layout)):
        sigma, window = _sigma_and_window(layout, own, root_sigma_t if k == 0 else sigma_t, sigma_a,
                                          window_t, window_a)
        plan = make_plan(layout, frame, next(stage_ids), prefix + STAGE_LABELS[k], own, parents[k], best, sigma,
                         window, n_subswarms=config.subswarms, subswarm_particles=config.subswarm_particles,
                         master_particles=config.master_particles, iterations=config.iterations,
                         g_max=config.iterations)
        outcome = yield plan
        tally.add(plan, outcome)
        best, cost = outcome.best_pose, outcome.best_cost
    return best, cost


def _regular_pass(config, layout, frame, best, stage_ids, tally, prefix=""):
    return (yield from _hierarchical_pass(
        config, layout, frame, best, stage_ids, tally, sigma_t=config.sigma_translation, sigma_a=config.sigma_angle,
        root_sigma_t=config.sigma_root_translation, window_t=config.window_translation,
        window_a=config.window_angle, prefix=prefix))


def initialisation(config: TrackerConfig, layout: BodyLayout, frame: int, truncated_pose: np.ndarray,
                   stage_ids: Iterator[int], tally: _Tally, prefix: str = "init"):
    """Automatic initialisation (§10, Fig 4 of [P]): a bounded search from a truncated pose.

    1. ``init_yaws`` heading hypotheses, evenly spread over a full turn from
       the truncated pose's yaw, each a root-only stage with a wide spread.
    2. The ``init_keep`` best headings each get ``init_passes`` wide
       hierarchical passes; the best result wins.

    Budget: ``init_yaws * 600 + init_keep * init_passes * 3600`` evaluations at
    the paper's sizes, recorded per frame as extra evaluations.

    Returns
    -------
    pose : numpy.ndarray, shape (n_dof,)
    cost : float
    """
    yaw_index = layout.index("pelvis_z")
    root_dims = hierarchy_stages(layout)[0]
    candidates = []
    for j in range(config.init_yaws):
        start = np.array(truncated_pose, dtype=np.float64)
        start[yaw_index] = truncated_pose[yaw_index] + 2.0 * math.pi * j / config.init_yaws
        sigma, window = _sigma_and_window(layout, root_dims, config.init_sigma_translation, config.init_sigma_angle,
                                          config.init_window_translation, config.init_window_angle)
        yaw_position = root_dims.index(yaw_index)
        window[yaw_position] = min(window[yaw_position], math.pi / config.init_yaws)
        plan = make_plan(layout, frame, next(stage_ids), f"{prefix}/yaw{j}", root_dims, (), start, sigma, window,
                         n_subswarms=config.subswarms, subswarm_particles=config.subswarm_particles,
                         master_particles=config.master_particles, iterations=config.iterations,
                         g_max=config.iterations)
        outcome = yield plan
        tally.add(plan, outcome)
        candidates.append((outcome.best_cost, j, outcome.best_pose))
    candidates.sort(key=lambda item: (item[0], item[1]))
    best_pose, best_cost = candidates[0][2], candidates[0][0]
    for _, j, pose in candidates[: config.init_keep]:
        cost = math.inf
        for p in range(config.init_passes):
            pose, cost = yield from _hierarchical_pass(
                config, layout, frame, pose, stage_ids, tally, sigma_t=config.init_sigma_translation,
                sigma_a=config.init_sigma_angle, root_sigma_t=config.init_sigma_translation,
                window_t=config.init_window_translation, window_a=config.init_window_angle,
                prefix=f"{prefix}/yaw{j}/pass{p}/")
        if cost < best_cost:
            best_pose, best_cost = pose, cost
    return best_pose, best_cost


def hmcpso_schedule(config: TrackerConfig, layout: BodyLayout, frame: int, start_pose: np.ndarray, *,
                    initialise: bool = False, reference_cost: float | None = None) -> Schedule:
    """One frame of H-MCPSO (§9-10).

    Parameters
    ----------
    start_pose : numpy.ndarray, shape (n_dof,)
        The previous frame's best (§10 propagation), or the truncated pose when
        ``initialise``.
    initialise : bool
        Run the automatic initialisation before the regular pass (first frame).
    reference_cost : float or None
        Median cost of recent frames; when this frame's cost exceeds
        ``lost_factor`` times it (and ``lost_min_cost``), the track is lost and
        the frame is searched again with the initialisation around the current
        root; the better pose is kept.
    """
    stage_ids = itertools.count()
    tally = _Tally()
    best = np.asarray(start_pose, dtype=np.float64)
    if initialise:
        best, _ = yield from initialisation(config, layout, frame, best, stage_ids, tally)
    pose, cost = yield from _regular_pass(config, layout, frame, best, stage_ids, tally)
    lost = (not initialise and reference_cost is not None
            and cost > max(config.lost_min_cost, config.lost_factor * reference_cost))
    if lost:
        again, _ = yield from initialisation(config, layout, frame, pose, stage_ids, tally, prefix="recover")
        again, again_cost = yield from _regular_pass(config, layout, frame, again, stage_ids, tally, "recover/")
        if again_cost < cost:
            pose, cost = again, again_cost
    regular = config.evaluations_per_frame
    return FrameOutcome(pose=pose, cost=float(cost), evaluations=tally.evaluations,
                        extra_evaluations=tally.evaluations - regular, initialised=initialise, lost=lost,
                        stage_costs=tally.stage_costs)


def initialisation_schedule(config: TrackerConfig, layout: BodyLayout, frame: int,
                            truncated_pose: np.ndarray) -> Schedule:
    """The automatic initialisation alone (the baselines' first frame starts from its pose)."""
    tally = _Tally()
    pose, cost = yield from initialisation(config, layout, frame, truncated_pose, itertools.count(), tally)
    return FrameOutcome(pose=pose, cost=float(cost), evaluations=tally.evaluations,
                        extra_evaluations=tally.evaluations, initialised=True, stage_costs=tally.stage_costs)


def flat_schedule(config: TrackerConfig, layout: BodyLayout, frame: int, start_pose: np.ndarray, *,
                  multi_swarm: bool) -> Schedule:
    """One frame of PSO (``multi_swarm=False``: one swarm of ``particles``) or
    MCPSO (3 x 5 + 5) over all DOFs at once, ``6 * iterations`` iterations (§11: 180)."""
    tally = _Tally()
    n_dof = layout.n_dof
    all_dims = tuple(range(n_dof))
    sigma, window = _sigma_and_window(layout, all_dims, config.sigma_translation, config.sigma_angle,
                                      config.window_translation, config.window_angle)
    iterations = 6 * config.iterations
    if multi_swarm:
        sizes = dict(n_subswarms=config.subswarms, subswarm_particles=config.subswarm_particles,
                     master_particles=config.master_particles)
    else:
        sizes = dict(n_subswarms=1, subswarm_particles=config.particles, master_particles=0)
    plan = make_plan(layout, frame, 0, "mcpso" if multi_swarm else "pso", all_dims, (), start_pose, sigma, window,
                     iterations=iterations, g_max=iterations, **sizes)
    outcome = yield plan
    tally.add(plan, outcome)
    return FrameOutcome(pose=outcome.best_pose, cost=outcome.best_cost, evaluations=tally.evaluations,
                        stage_costs=tally.stage_costs)


def hpso_schedule(config: TrackerConfig, layout: BodyLayout, frame: int, start_pose: np.ndarray) -> Schedule:
    """One frame of HPSO (§11): 6 stages, hard partitioning, one swarm of ``particles // 2``
    (10) for ``2 * iterations`` (60) iterations, g_max 60."""
    tally = _Tally()
    best = np.asarray(start_pose, dtype=np.float64)
    particles = config.particles // 2
    iterations = (6 * config.iterations * config.particles) // (6 * particles)
    for k, own in enumerate(hierarchy_stages(layout)):
        sigma, window = _sigma_and_window(layout, own, config.sigma_root_translation if k == 0
                                          else config.sigma_translation, config.sigma_angle,
                                          config.window_translation, config.window_angle)
        plan = make_plan(layout, frame, k, f"hpso/{STAGE_LABELS[k]}", own, (), best, sigma, window,
                         n_subswarms=1, subswarm_particles=particles, master_particles=0, iterations=iterations,
                         g_max=iterations)
        outcome = yield plan
        tally.add(plan, outcome)
        best = outcome.best_pose
    return FrameOutcome(pose=best, cost=tally.stage_costs[-1][1], evaluations=tally.evaluations,
                        stage_costs=tally.stage_costs)


def drive(schedule: Schedule, run_stage) -> FrameOutcome:
    """Run a schedule to its end: ``run_stage(plan) -> StageOutcome`` for every plan it yields."""
    try:
        plan = next(schedule)
        while True:
            plan = schedule.send(run_stage(plan))
    except StopIteration as stop:
        return stop.value
