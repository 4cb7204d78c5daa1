"""Frame schedules of the PSO family: which stages a frame runs, in what order.

A schedule is a generator: it yields a :class:`~hmcpso_dist.trackers.stages.StagePlan`,
receives that stage's :class:`~hmcpso_dist.trackers.stages.StageOutcome` back
(``generator.send``), and finally returns a :class:`FrameOutcome`. It holds no
fitness and no swarm: whoever drives it runs each stage, in this process
(:func:`drive` with :func:`~hmcpso_dist.trackers.stages.run_stage`) or across
worker processes (the distributed master drives the very same generator), so
both runtimes take the same decisions from the same numbers.

Schedules (docs/method.md §9-13):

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


#: Limb starts of the initialisation's first wide pass (§10 PROPOSAL "truncated pose",
#: extended): ``(x, y, z, hinge)`` of the shoulder and elbow / hip and knee, radians, left-side
#: convention (the right side mirrors x and z, body.py). A stage from the neutral pose with
#: spread 0.25 rad finds neither a jogger's elbows (about 1.6 rad) nor a balancing subject's
#: abducted arms (about 1.5 rad) and raised thigh (hip 0.9, knee 1.1); see TrackerConfig.
INIT_ARM_TEMPLATES = (
    (0.0, 0.3, 0.0, 1.0),   # hanging slightly forward, elbow bent: walking and jogging swing
    (1.4, 0.0, 0.0, 0.3),   # abducted to the side: balancing
    (0.0, 1.2, 0.0, 0.6),   # raised forward
)
INIT_LEG_TEMPLATES = (
    (0.0, 0.2, 0.0, 0.6),   # slightly forward, knee bent: stance and swing
    (0.1, 0.9, 0.0, 1.1),   # thigh raised: standing on the other leg, high knee
    (0.0, -0.15, 0.0, 0.9),  # behind, knee bent: push-off
)
_ARM_JOINTS = ("shoulder_x", "shoulder_y", "shoulder_z", "elbow_y")
_LEG_JOINTS = ("hip_x", "hip_y", "hip_z", "knee_y")

#: DOFs (name suffixes) held near their start during the initialisation's wide passes: the
#: axial twists, clavicles and wrists. Left free, they let limbs make up for a wrong heading
#: (a hip or shoulder turned about its axis hides a pelvis yaw off by 0.2-0.5 rad) and the
#: wrong heading then survives every later pass. Freed again in the refinement pass.
INIT_SECONDARY_DOFS = ("clavicle_x", "clavicle_y", "shoulder_z", "wrist_y", "hip_z", "torso_z")


def _limb_templates(layout: BodyLayout, stage: int) -> list[dict[int, float]]:
    """The template starts of hierarchy stage ``stage`` (2-5: L arm, R arm, L leg, R leg) as
    ``{dof index: value}``; DOFs the layout lacks are left out."""
    side = "l_" if stage in (2, 4) else "r_"
    joints, templates = (_ARM_JOINTS, INIT_ARM_TEMPLATES) if stage in (2, 3) else (_LEG_JOINTS, INIT_LEG_TEMPLATES)
    out = []
    for template in templates:
        values = {}
        for joint, value in zip(joints, template):
            name = side + joint
            if name in layout.dof_names:
                values[layout.index(name)] = -value if side == "r_" and not joint.endswith("_y") else value
        out.append(values)
    return out


def _swapped_legs(layout: BodyLayout, pose: np.ndarray) -> np.ndarray:
    """``pose`` with the left and right leg angles exchanged (x and z mirrored, body.py)."""
    out = pose.copy()
    for name in layout.dof_names:
        if name.startswith("l_") and name.replace("l_", "r_", 1) in layout.dof_names \
                and name[2:].startswith(("hip", "knee", "ankle")):
            left, right = layout.index(name), layout.index("r_" + name[2:])
            sign = 1.0 if name.endswith("_y") else -1.0
            out[left], out[right] = sign * pose[right], sign * pose[left]
    return out


def _secondary(layout: BodyLayout, dims) -> np.ndarray:
    """Mask over ``dims`` of the :data:`INIT_SECONDARY_DOFS`."""
    return np.array([layout.dof_names[i].endswith(INIT_SECONDARY_DOFS) for i in dims], dtype=bool)


def _initialisation_pass(config: TrackerConfig, layout: BodyLayout, frame: int, best: np.ndarray,
                         stage_ids: Iterator[int], tally: _Tally, prefix: str, *, sigma_t: float, sigma_a: float,
                         window_t: float, window_a: float, templates: bool, restrict: bool,
                         yaw_window: float | None = None):
    """Six stages as :func:`_hierarchical_pass`, for the initialisation.

    ``templates``: each limb stage runs once from every limb template (limb
    spread ``init_template_sigma``) and keeps the best of those and the pose
    it started from; then a both-legs stage starts from the legs exchanged
    (spread ``init_sigma_angle``) and is kept when better: the first leg
    fitted sometimes takes the other's image leg. ``restrict``: the
    :data:`INIT_SECONDARY_DOFS` start within ``init_secondary_sigma`` and stay
    within ``init_secondary_window`` of their current value. ``yaw_window``:
    half-width of the pelvis yaw (default ``window_a``). Returns ``(pose, cost)``.
    """
    cost = math.inf
    stages = hierarchy_stages(layout)
    parents = soft_parent_dims(layout)
    sizes = dict(n_subswarms=config.subswarms, subswarm_particles=config.subswarm_particles,
                 master_particles=config.master_particles, iterations=config.iterations, g_max=config.iterations)

    def limits(own, sig_a):
        sigma, window = _sigma_and_window(layout, own, sigma_t, sig_a, window_t, window_a)
        secondary = _secondary(layout, own) if restrict else np.zeros(len(own), dtype=bool)
        window = np.where(secondary, np.minimum(window, config.init_secondary_window), window)
        sigma = np.where(secondary, np.minimum(sigma, config.init_secondary_sigma), sigma)
        return sigma, window, secondary

    yaw_index = layout.index("pelvis_z")
    for k, own in enumerate(stages):
        sigma, window, secondary = limits(own, sigma_a)
        if yaw_window is not None and yaw_index in own:
            window[own.index(yaw_index)] = min(window[own.index(yaw_index)], yaw_window)
        starts = [("", best, sigma)]
        stage_best = None
        if templates and k >= 2:
            limb_sigma = np.where(secondary, sigma, config.init_template_sigma)
            starts = []
            for n, values in enumerate(_limb_templates(layout, k)):
                start = best.copy()
                for i, value in values.items():
                    start[i] = value
                starts.append((f"/t{n}", start, limb_sigma))
            stage_best = (best, cost)  # the pose the stage started from (scored by the stage before)
        for suffix, start, start_sigma in starts:
            plan = make_plan(layout, frame, next(stage_ids), prefix + STAGE_LABELS[k] + suffix, own, parents[k],
                             start, start_sigma, window, **sizes)
            outcome = yield plan
            tally.add(plan, outcome)
            if stage_best is None or outcome.best_cost < stage_best[1]:
                stage_best = (outcome.best_pose, outcome.best_cost)
        best, cost = stage_best
    if templates:
        legs = stages[4] + stages[5]
        sigma, window, _ = limits(legs, sigma_a)
        plan = make_plan(layout, frame, next(stage_ids), prefix + "legs_swapped", legs, parents[4],
                         _swapped_legs(layout, best), sigma, window, **sizes)
        outcome = yield plan
        tally.add(plan, outcome)
        if outcome.best_cost < cost:
            best, cost = outcome.best_pose, outcome.best_cost
    return best, cost


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def initialisation_budget(config: TrackerConfig, layout: BodyLayout) -> int:
    """The most evaluations :func:`initialisation` spends (fewer when a kept heading's mirror
    lies next to another kept heading)."""
    per_stage = config.particles * config.iterations
    template_pass = 2 + sum(len(_limb_templates(layout, k)) for k in range(2, 6)) + 1
    hypotheses = min(config.init_keep, config.init_yaws) * (2 if config.init_mirror else 1)
    total = config.init_yaws * per_stage
    if config.init_passes > 0:
        survivors = min(config.init_survivors, hypotheses)
        total += hypotheses * template_pass * per_stage
        total += (config.init_passes - 1 + config.init_refine_passes) * survivors * 6 * per_stage
    return config.init_restarts * total


def initialisation(config: TrackerConfig, layout: BodyLayout, frame: int, truncated_pose: np.ndarray,
                   stage_ids: Iterator[int], tally: _Tally, prefix: str = "init"):
    """Automatic initialisation (§10, Fig 4 of [P]): ``init_restarts`` independent rounds of
    :func:`initialisation_round` (their stage ids differ, so do their random numbers); the
    lowest cost wins.

    A round that fails ends in a pose whose cost is above the true pose's (a
    search failure, not a likelihood one), and the failures of two rounds are
    nearly independent: restarts buy more than a wider round of the same budget
    (see TrackerConfig). Returns ``(pose, cost)``.
    """
    best = None
    for r in range(config.init_restarts):
        pose, cost = yield from initialisation_round(config, layout, frame, truncated_pose, stage_ids, tally,
                                                     prefix if r == 0 else f"{prefix}{r}")
        if best is None or cost < best[1]:
            best = (pose, cost)
    return best


def initialisation_round(config: TrackerConfig, layout: BodyLayout, frame: int, truncated_pose: np.ndarray,
                         stage_ids: Iterator[int], tally: _Tally, prefix: str = "init"):
    """One round of the automatic initialisation: a bounded search from a truncated pose.

    1. Heading scan: ``init_yaws`` headings evenly spread over a full turn from
       the truncated pose's yaw, each a root-only stage with a wide spread
       (``init_sigma_*``, yaw within +-pi/init_yaws of its heading).
    2. Hypotheses: the ``init_keep`` best headings and, with ``init_mirror``,
       each one turned by pi (pelvis tilts negated). With the limbs still neutral
       a root-only stage hardly tells front from back (a neutral body is nearly
       symmetric), so the mirror of the true heading often scores best; the
       limbs decide it, once fitted.
    3. ``init_passes`` wide hierarchical passes (``init_sigma_*``,
       ``init_window_*``, the :data:`INIT_SECONDARY_DOFS` held near their start):
       every hypothesis gets the first, in which each limb stage starts from
       every limb template (:data:`INIT_ARM_TEMPLATES`, :data:`INIT_LEG_TEMPLATES`)
       and the legs are also tried exchanged; the ``init_survivors`` best get
       each further one (successive halving: the cost decides the heading).
    4. ``init_refine_passes`` narrower passes (``init_refine_*``, every DOF free)
       on the best hypothesis.

    Budget: at most :func:`initialisation_budget` / ``init_restarts`` evaluations
    (55 200 at the defaults), recorded per frame as extra evaluations.

    Returns
    -------
    pose : numpy.ndarray, shape (n_dof,)
    cost : float
    """
    yaw_index = layout.index("pelvis_z")
    tilt = [layout.index(name) for name in ("pelvis_x", "pelvis_y")]
    root_dims = hierarchy_stages(layout)[0]
    sizes = dict(n_subswarms=config.subswarms, subswarm_particles=config.subswarm_particles,
                 master_particles=config.master_particles, iterations=config.iterations, g_max=config.iterations)
    scanned = []
    for j in range(config.init_yaws):
        start = np.array(truncated_pose, dtype=np.float64)
        # wrapped: the yaw limits are +-2 pi, and a recovery starts from any yaw in [-pi, pi)
        start[yaw_index] = _wrap(truncated_pose[yaw_index] + 2.0 * math.pi * j / config.init_yaws)
        sigma, window = _sigma_and_window(layout, root_dims, config.init_sigma_translation, config.init_sigma_angle,
                                          config.init_window_translation, config.init_window_angle)
        yaw_position = root_dims.index(yaw_index)
        window[yaw_position] = min(window[yaw_position], math.pi / config.init_yaws)
        plan = make_plan(layout, frame, next(stage_ids), f"{prefix}/yaw{j}", root_dims, (), start, sigma, window,
                         **sizes)
        outcome = yield plan
        tally.add(plan, outcome)
        scanned.append((outcome.best_cost, j, outcome.best_pose))
    scanned.sort(key=lambda item: (item[0], item[1]))
    hypotheses: list[tuple[str, np.ndarray]] = []

    def add(label: str, pose: np.ndarray) -> bool:
        """Add a hypothesis unless one already heads within pi / init_yaws of it."""
        if any(abs(_wrap(h[1][yaw_index] - pose[yaw_index])) < math.pi / config.init_yaws for h in hypotheses):
            return False
        hypotheses.append((label, pose))
        return True

    kept = 0
    for _, j, pose in scanned:
        if kept == config.init_keep:
            break
        if add(f"yaw{j}", pose):  # a heading next to a kept one's mirror is that mirror: skipped
            kept += 1
            if config.init_mirror:
                mirrored = pose.copy()
                mirrored[yaw_index] = _wrap(pose[yaw_index] + math.pi)
                mirrored[tilt] = -pose[tilt]
                add(f"yaw{j}m", mirrored)
    if config.init_passes == 0:
        best_cost, _, best_pose = scanned[0]
        return best_pose, best_cost

    def each_hypothesis(pool, name, **settings):
        """One :func:`_initialisation_pass` per ``(cost, order, label, pose)`` of ``pool``."""
        results = []
        for _, n, label, pose in pool:
            pose, cost = yield from _initialisation_pass(config, layout, frame, pose, stage_ids, tally,
                                                         f"{prefix}/{label}/{name}/", **settings)
            results.append((cost, n, label, pose))
        return results

    wide = dict(sigma_t=config.init_sigma_translation, sigma_a=config.init_sigma_angle,
                window_t=config.init_window_translation, window_a=config.init_window_angle,
                restrict=True, yaw_window=math.pi / config.init_yaws)
    narrow = dict(sigma_t=config.init_refine_sigma_translation, sigma_a=config.init_refine_sigma_angle,
                  window_t=config.init_refine_window_translation, window_a=config.init_refine_window_angle,
                  templates=False, restrict=False)
    pool = [(math.inf, n, label, pose) for n, (label, pose) in enumerate(hypotheses)]
    for r in range(config.init_passes):
        if r > 0:
            pool = _survivors(pool, config.init_survivors, yaw_index)
        pool = yield from each_hypothesis(pool, f"pass{r}", templates=r == 0, **wide)
    pool = _survivors(pool, config.init_survivors, yaw_index)
    for p in range(config.init_refine_passes):
        pool = yield from each_hypothesis(pool, f"refine{p}", **narrow)
    best_cost, _, _, best_pose = min(pool, key=lambda item: (item[0], item[1]))
    return best_pose, best_cost


def _survivors(pool: list, n: int, yaw_index: int) -> list:
    """The ``n`` best of ``(cost, order, label, pose)`` hypotheses, the best one facing the other way
    (more than pi/2 from the best) among them: front and back are told apart by the limbs'
    fit, which the later passes make more reliable than the first."""
    ranked = sorted(pool, key=lambda item: (item[0], item[1]))
    chosen = ranked[:1]
    opposite = [h for h in ranked[1:] if abs(_wrap(h[3][yaw_index] - ranked[0][3][yaw_index])) > math.pi / 2]
    if n > 1 and opposite:
        chosen.append(opposite[0])
    chosen += [h for h in ranked[1:] if all(h is not c for c in chosen)][: n - len(chosen)]
    return sorted(chosen, key=lambda item: item[1])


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
