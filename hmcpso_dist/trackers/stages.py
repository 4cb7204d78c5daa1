"""One optimisation run (a hierarchy stage) as pure data and pure functions.

A :class:`StagePlan` says everything a sub-swarm needs to run its part of a
stage: which DOFs move, the pose the other DOFs stay at, where the swarms start,
their bounds, sizes and ids. It packs into plain arrays and scalars, so the
distributed master sends it to the workers as it is; the in-process tracker and
the workers then call the very same :func:`init_state`,
:func:`advance_subswarm_span` and :func:`advance_master_span` (runs of
updates in one compiled loop; :func:`advance_subswarm` and
:func:`advance_master` are one update each, the reference), and the poses
agree bit for bit (docs/architecture.md, "Determinism").

Swarm ids (``swarm_draws``): sub-swarms are ``0 .. n_subswarms - 1``, the master is
``n_subswarms``. A plan with ``master_particles == 0`` is a plain (multi-)swarm
PSO without a master (PSO, HPSO).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.optim import random_streams, swarm
from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.optim.swarm import SwarmState

PoseFitness = Callable[[np.ndarray], np.ndarray]  # poses (n, n_dof) -> costs (n,)


@dataclass(frozen=True, eq=False)
class StagePlan:
    """One optimisation run over a subset of the DOFs (docs/method.md §9-10).

    Attributes
    ----------
    frame : int
        Frame id of the random streams (``swarm_draws``) (the capture's frame index).
    stage : int
        Stage id of the random streams: unique within a frame (initialisation and
        recovery passes continue the count after the six regular stages).
    label : str
        What this stage is, for logs and run.json (e.g. ``"l_arm"``).
    dims : numpy.ndarray, shape (d,), int64
        The DOF indices a particle holds: the stage's own plus, under soft
        partitioning, its parents (§9).
    base_pose : numpy.ndarray, shape (n_dof,)
        The current best pose; every other DOF stays at its value here.
    center, sigma : numpy.ndarray, shape (d,)
        The swarms start at ``N(center, sigma)`` (§10 step 1).
    bounds : Bounds
        Limits of the ``d`` dimensions (joint limits, the per-frame search
        window and the soft-partition clamp already intersected).
    n_subswarms, subswarm_particles, master_particles : int
        Swarm sizes; ``master_particles == 0`` means no master swarm.
    iterations : int
        Iterations including the initial evaluation (A6: iteration 0 counts).
    g_max : int
        Inertia schedule length (eq 6-7).
    """

    frame: int
    stage: int
    label: str
    dims: np.ndarray
    base_pose: np.ndarray
    center: np.ndarray
    sigma: np.ndarray
    bounds: Bounds
    n_subswarms: int
    subswarm_particles: int
    master_particles: int
    iterations: int
    g_max: int

    def __post_init__(self) -> None:
        dims = np.array(self.dims, dtype=np.int64)
        base = np.array(self.base_pose, dtype=np.float64)
        d = dims.shape[0]
        for name in ("center", "sigma"):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != (d,):
                raise ValueError(f"{name} has shape {value.shape}, expected ({d},)")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if dims.ndim != 1 or d == 0 or np.any(dims < 0) or np.any(dims >= base.shape[0]):
            raise ValueError(f"dims {dims} do not index a pose of {base.shape[0]} DOFs")
        if len(np.unique(dims)) != d:
            raise ValueError(f"dims {dims} repeat a DOF")
        if self.bounds.dimensions != d:
            raise ValueError(f"bounds have {self.bounds.dimensions} dimensions, the plan {d}")
        if self.n_subswarms < 1 or self.subswarm_particles < 1 or self.master_particles < 0:
            raise ValueError("a stage needs at least one sub-swarm of one particle")
        if self.iterations < 1 or self.g_max < 1:
            raise ValueError("a stage needs iterations >= 1 and g_max >= 1")
        dims.setflags(write=False)
        base.setflags(write=False)
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "base_pose", base)

    @property
    def dimensions(self) -> int:
        return int(self.dims.shape[0])

    @property
    def has_master(self) -> bool:
        return self.master_particles > 0

    @property
    def master_id(self) -> int:
        """The master swarm's id for its random stream: one past the last sub-swarm."""
        return self.n_subswarms

    def swarm_size(self, swarm_id: int) -> int:
        """Particles in swarm ``swarm_id`` (the master is ``n_subswarms``)."""
        if 0 <= swarm_id < self.n_subswarms:
            return self.subswarm_particles
        if swarm_id == self.master_id and self.has_master:
            return self.master_particles
        raise ValueError(f"no swarm {swarm_id} in a stage of {self.n_subswarms} sub-swarms")

    @property
    def evaluations(self) -> int:
        """Fitness evaluations this stage costs: every particle, every iteration."""
        return (self.n_subswarms * self.subswarm_particles + self.master_particles) * self.iterations

    def embed(self, positions: np.ndarray) -> np.ndarray:
        """Full poses for stage positions.

        Parameters
        ----------
        positions : numpy.ndarray, shape (n, d)

        Returns
        -------
        numpy.ndarray, shape (n, n_dof)
            ``base_pose`` with the plan's ``dims`` replaced.
        """
        poses = np.repeat(self.base_pose[None, :], positions.shape[0], axis=0)
        poses[:, self.dims] = positions
        return poses

    def pack(self) -> tuple[dict, dict[str, np.ndarray]]:
        """``(meta, arrays)`` for the wire: scalars in ``meta``, arrays by name."""
        meta = {
            "frame": int(self.frame),
            "stage": int(self.stage),
            "label": self.label,
            "n_subswarms": int(self.n_subswarms),
            "subswarm_particles": int(self.subswarm_particles),
            "master_particles": int(self.master_particles),
            "iterations": int(self.iterations),
            "g_max": int(self.g_max),
        }
        arrays = {
            "dims": self.dims,
            "base_pose": self.base_pose,
            "center": self.center,
            "sigma": self.sigma,
            **{f"bounds_{key}": value for key, value in self.bounds.pack().items()},
        }
        return meta, arrays

    @classmethod
    def unpack(cls, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> StagePlan:
        """Rebuild a plan from :meth:`pack`'s output; raises ValueError when inconsistent."""
        bounds = Bounds(arrays["bounds_lower"], arrays["bounds_upper"], arrays["bounds_vmax"])
        return cls(
            frame=int(meta["frame"]),
            stage=int(meta["stage"]),
            label=str(meta["label"]),
            dims=arrays["dims"],
            base_pose=arrays["base_pose"],
            center=arrays["center"],
            sigma=arrays["sigma"],
            bounds=bounds,
            n_subswarms=int(meta["n_subswarms"]),
            subswarm_particles=int(meta["subswarm_particles"]),
            master_particles=int(meta["master_particles"]),
            iterations=int(meta["iterations"]),
            g_max=int(meta["g_max"]),
        )


@dataclass(frozen=True)
class StageOutcome:
    """The result of one stage (A13: the best over every swarm's pbest).

    Attributes
    ----------
    best_cost : float
    best_position : numpy.ndarray, shape (d,)
    best_pose : numpy.ndarray, shape (n_dof,)
        ``plan.base_pose`` with ``best_position`` embedded.
    evaluations : int
    """

    best_cost: float
    best_position: np.ndarray
    best_pose: np.ndarray
    evaluations: int


@dataclass(frozen=True)
class FrameEnd:
    """What a runner says of a finished frame (``runner.end_frame(frame)``).

    Attributes
    ----------
    workers : list of str
        Workers that ran the frame's sub-swarms ("master" for those the master ran).
    failures : list of str
        Failures seen during the frame (lost workers, reassignments).
    runtime : dict
        The distributed runner's split of the frame: seconds waiting for reports,
        of the master's own work and evaluations, each worker's evaluations as it
        reported them, and the maps' bytes sent to each worker (docs/formats.md,
        journal). Empty in process.
    """

    workers: list
    failures: list
    runtime: dict


def stage_fitness(plan: StagePlan, pose_fitness: PoseFitness) -> swarm.Fitness:
    """The fitness of stage positions ``(n, d) -> (n,)``: full poses scored by ``pose_fitness``."""

    def fitness(positions: np.ndarray) -> np.ndarray:
        return pose_fitness(plan.embed(positions))

    return fitness


#: Uniform draws per particle component in one update: r1, r2 (eq 1); r1, r2, r3 (eq 3).
SUBSWARM_DRAWS, MASTER_DRAWS = 2, 3


@functools.lru_cache(maxsize=256)
def _draws(seed: int, frame: int, stage: int, swarm_id: int, n: int, d: int, iterations: int,
           per_update: int) -> tuple[np.ndarray, np.ndarray]:
    generator = random_streams.stage_generator(seed, frame, stage, swarm_id)
    normal = generator.standard_normal((n, d))
    uniform = generator.random((max(iterations - 1, 0), per_update, n, d))
    normal.setflags(write=False)
    uniform.setflags(write=False)
    return normal, uniform


def swarm_draws(plan: StagePlan, swarm_id: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Every random number swarm ``swarm_id`` draws in the stage, from one generator.

    ``random_streams.stage_generator(seed, frame, stage, swarm_id)`` draws, in this
    order, the initialisation's ``standard_normal((n, d))`` and then
    ``random((iterations - 1, k, n, d))``: ``r1 .. rk`` of update ``t`` at
    ``[t - 1]`` (k = 2 for a sub-swarm, eq 1; 3 for the master, eq 3). A pure
    function of the ids and sizes, memoised: a stage asks for each update's
    draws, and a SeedSequence per update cost more than the update's own
    arithmetic (docs/method.md, "Random streams").

    Returns
    -------
    normal : numpy.ndarray, (n, d), read-only
    uniform : numpy.ndarray, (iterations - 1, k, n, d), read-only
    """
    per_update = MASTER_DRAWS if plan.has_master and swarm_id == plan.master_id else SUBSWARM_DRAWS
    return _draws(int(seed), int(plan.frame), int(plan.stage), int(swarm_id), plan.swarm_size(swarm_id),
                  plan.dimensions, int(plan.iterations), per_update)


def _rng(plan: StagePlan, seed: int, swarm_id: int, iteration: int) -> random_streams.Draws:
    normal, uniform = swarm_draws(plan, swarm_id, seed)
    return random_streams.Draws(normal if iteration == 0 else uniform[iteration - 1])


def init_state(plan: StagePlan, swarm_id: int, seed: int, fitness: swarm.Fitness) -> tuple[SwarmState, int]:
    """Iteration 0 of swarm ``swarm_id``: particles drawn around ``plan.center`` (§10 step 1).

    The master swarm keeps ``plan.center`` itself as its first particle, so a
    stage never ends worse than the pose it started from (a deliberate
    departure from [P], where the start pose is only the mean of the draw: with
    sigma 0.01 the difference is small, but without it errors can creep from
    stage to stage).

    Returns
    -------
    state : SwarmState
    n_evaluations : int
    """
    return swarm.init_swarm(
        plan.center,
        plan.sigma,
        plan.swarm_size(swarm_id),
        plan.bounds,
        _rng(plan, seed, swarm_id, 0),
        fitness,
        keep_center=_keeps_center(plan, swarm_id),
    )


def _keeps_center(plan: StagePlan, swarm_id: int) -> bool:
    """The elite swarm: the master, or swarm 0 of a plan without a master."""
    return swarm_id == (plan.master_id if plan.has_master else 0)


def advance_subswarm(plan: StagePlan, swarm_id: int, iteration: int, state: SwarmState, seed: int,
                     fitness: swarm.Fitness) -> tuple[SwarmState, int]:
    """Update ``iteration`` (>= 1) of sub-swarm ``swarm_id`` (eq 1-2, inertia eq 6-7)."""
    omega = swarm.omega_for_iteration(iteration, plan.g_max)
    return swarm.subswarm_step(state, omega, _rng(plan, seed, swarm_id, iteration), plan.bounds, fitness)


def advance_master(plan: StagePlan, iteration: int, state: SwarmState, subswarm_best_cost: float,
                   subswarm_best_position: np.ndarray, seed: int, fitness: swarm.Fitness) -> tuple[SwarmState, int]:
    """Update ``iteration`` (>= 1) of the master swarm (eq 3-5), given p^S_g after that iteration."""
    omega = swarm.omega_for_iteration(iteration, plan.g_max)
    return swarm.master_step(state, subswarm_best_position, subswarm_best_cost, omega,
                             _rng(plan, seed, plan.master_id, iteration), plan.bounds, fitness)


def outcome_of(plan: StagePlan, states: Sequence[SwarmState], evaluations: int) -> StageOutcome:
    """The stage's result from its final states, given in swarm-id order (A13)."""
    cost, position = swarm.best_of_states(states)
    return StageOutcome(float(cost), position, plan.embed(position[None, :])[0], evaluations)


@dataclass(frozen=True, eq=False)
class Span:
    """Consecutive updates of one swarm: where it ended and its best after each update.

    Attributes
    ----------
    state : SwarmState
        After the span's last update.
    best_costs : numpy.ndarray, (m,)
        The swarm's best cost after each of the ``m`` updates (the *trail*
        a worker reports: all that the master's eq 3-5 read of a sub-swarm).
    best_positions : numpy.ndarray, (m, d)
    evaluations : int
    """

    state: SwarmState
    best_costs: np.ndarray
    best_positions: np.ndarray
    evaluations: int


def _compiled(pose_fitness) -> tuple | None:
    """The compiled fitness's arguments when ``pose_fitness`` offers them, else None (a Python fitness)."""
    arguments = getattr(pose_fitness, "compiled_arguments", None)
    return arguments() if arguments is not None else None


def _omegas(plan: StagePlan) -> np.ndarray:
    """``omega_for_iteration(t, g_max)`` at ``[t]`` for every update of the stage (read-only)."""
    return _omega_table(int(plan.iterations), int(plan.g_max))


@functools.lru_cache(maxsize=64)
def _omega_table(iterations: int, g_max: int) -> np.ndarray:
    omegas = np.zeros(iterations)
    for t in range(1, iterations):
        omegas[t] = swarm.omega_for_iteration(t, g_max)
    omegas.setflags(write=False)
    return omegas


def _span_arrays(state: SwarmState):
    return (np.array(state.positions), np.array(state.velocities), np.array(state.pbest_positions),
            np.array(state.pbest_costs))


def _span_by_steps(state: SwarmState, m: int, d: int, step) -> Span:
    """A span as ``m`` numpy steps, ``step(k, state) -> (state, evaluations)`` (a Python fitness)."""
    costs, positions, evaluations = np.empty(m), np.empty((m, d)), 0
    for k in range(m):
        state, n = step(k, state)
        costs[k], positions[k] = state.best_cost, state.best_position
        evaluations += n
    return Span(state, costs, positions, evaluations)


def _finish_span(pose_fitness, ok: bool, x, v, p, pc, costs, positions) -> Span:
    if not ok:
        raise ValueError("positions or velocities hold a non-finite value")
    pose_fitness.count(x.shape[0] * costs.shape[0])  # the compiled Fitness: a thread may share it
    return Span(SwarmState._trusted(x, v, p, pc), costs, positions, x.shape[0] * costs.shape[0])


def advance_subswarm_span(plan: StagePlan, swarm_id: int, state: SwarmState, first: int, last: int, seed: int,
                          pose_fitness: PoseFitness) -> Span:
    """Updates ``first .. last`` (``1 <= first <= last < iterations``) of sub-swarm ``swarm_id``.

    The same numbers as calling :func:`advance_subswarm` for each update in
    turn (tests/trackers/test_spans.py), in one compiled loop when ``pose_fitness`` is
    the compiled :class:`~hmcpso_dist.likelihood.fitness.Fitness` (its per-update Python
    would otherwise cost about as much as the kernel), else by those calls.

    Parameters
    ----------
    plan : StagePlan
    swarm_id : int
    state : SwarmState
        After update ``first - 1`` (or the initialisation).
    first, last : int
    seed : int
    pose_fitness : callable
        Full poses (n, n_dof) -> costs (n,), as given to :func:`stage_fitness`.

    Returns
    -------
    Span
    """
    if not 1 <= first <= last < plan.iterations:
        raise ValueError(f"updates {first}..{last} outside 1..{plan.iterations - 1}")
    arguments = _compiled(pose_fitness)
    m = last - first + 1
    if arguments is None:
        fitness = stage_fitness(plan, pose_fitness)
        return _span_by_steps(state, m, plan.dimensions,
                              lambda k, s: advance_subswarm(plan, swarm_id, first + k, s, seed, fitness))
    from hmcpso_dist.likelihood.span_kernel import subswarm_span

    x, v, p, pc = _span_arrays(state)
    costs, positions = np.empty(m), np.empty((m, plan.dimensions))
    bounds = plan.bounds
    ok = subswarm_span(x, v, p, pc, swarm_draws(plan, swarm_id, seed)[1], _omegas(plan), first, last,
                       swarm.PHI1, swarm.PHI2, bounds.lower, bounds.upper, bounds.vmax, plan.base_pose, plan.dims,
                       arguments, costs, positions)
    return _finish_span(pose_fitness, ok, x, v, p, pc, costs, positions)


def subswarm_iterations(plan: StagePlan, swarm_id: int, state: SwarmState | None, first: int, last: int,
                        seed: int, pose_fitness: PoseFitness, init_fitness: swarm.Fitness | None = None) -> Span:
    """Iterations ``first .. last`` of sub-swarm ``swarm_id`` as one span: its initialisation
    (:func:`init_state`) when ``first == 0``, else :func:`advance_subswarm_span`.

    Parameters
    ----------
    plan : StagePlan
    swarm_id : int
    state : SwarmState or None
        After iteration ``first - 1``; not read when ``first == 0``.
    first, last : int
        ``0, 0`` for the initialisation alone, else ``1 <= first <= last < plan.iterations``.
    seed : int
    pose_fitness : callable
        Full poses (n, n_dof) -> costs (n,).
    init_fitness : callable, optional
        Stage positions (n, d) -> costs (n,) for the initialisation (default
        ``stage_fitness(plan, pose_fitness)``; a caller passes a timed one to time it).

    Returns
    -------
    Span
        Of ``last - first + 1`` updates; the initialisation's holds its one best.
    """
    if first != 0:
        return advance_subswarm_span(plan, swarm_id, state, first, last, seed, pose_fitness)
    if last != 0:
        raise ValueError(f"the initialisation is iteration 0 alone, not 0..{last}")
    state, n = init_state(plan, swarm_id, seed, init_fitness or stage_fitness(plan, pose_fitness))
    return Span(state, np.array([state.best_cost]), np.array([state.best_position]), n)


def advance_master_span(plan: StagePlan, state: SwarmState, first: int, subswarm_costs: np.ndarray,
                        subswarm_positions: np.ndarray, seed: int, pose_fitness: PoseFitness) -> Span:
    """Updates ``first .. first + m - 1`` of the master swarm, given p^S_g after each of them.

    Parameters
    ----------
    subswarm_costs : numpy.ndarray, (m,)
        Gbest_S after each update (:func:`subswarm_bests`).
    subswarm_positions : numpy.ndarray, (m, d)
        p^S_g after each update.

    Everything else as :func:`advance_subswarm_span`, of whose loop this is the
    master's (eq 3-5) counterpart.
    """
    subswarm_costs = np.asarray(subswarm_costs, dtype=np.float64)
    subswarm_positions = np.asarray(subswarm_positions, dtype=np.float64)
    m = subswarm_costs.shape[0]
    if not plan.has_master or not 1 <= first <= first + m - 1 < plan.iterations:
        raise ValueError(f"master updates {first}..{first + m - 1} outside 1..{plan.iterations - 1}")
    if subswarm_positions.shape != (m, plan.dimensions) or not np.isfinite(subswarm_positions).all():
        raise ValueError(f"subswarm_positions must be finite with shape ({m}, {plan.dimensions})")
    arguments = _compiled(pose_fitness)
    if arguments is None:
        fitness = stage_fitness(plan, pose_fitness)
        return _span_by_steps(state, m, plan.dimensions,
                              lambda k, s: advance_master(plan, first + k, s, float(subswarm_costs[k]),
                                                          subswarm_positions[k], seed, fitness))
    from hmcpso_dist.likelihood.span_kernel import master_span

    x, v, p, pc = _span_arrays(state)
    costs, positions = np.empty(m), np.empty((m, plan.dimensions))
    bounds = plan.bounds
    ok = master_span(x, v, p, pc, swarm_draws(plan, plan.master_id, seed)[1], _omegas(plan), first,
                     np.ascontiguousarray(subswarm_costs), np.ascontiguousarray(subswarm_positions), swarm.PHI1,
                     swarm.PHI2, swarm.PHI3, bounds.lower, bounds.upper, bounds.vmax, plan.base_pose, plan.dims,
                     arguments, costs, positions)
    return _finish_span(pose_fitness, ok, x, v, p, pc, costs, positions)


def subswarm_bests(trails: Sequence[Span]) -> tuple[np.ndarray, np.ndarray]:
    """p^S_g after each update from the sub-swarms' trails over the same updates (§7).

    Parameters
    ----------
    trails : sequence of Span
        One per sub-swarm, in swarm-id order, covering the same updates.

    Returns
    -------
    costs : numpy.ndarray, (m,)
    positions : numpy.ndarray, (m, d)
        Per update, the best of the sub-swarms' bests; ties go to the lowest
        swarm id (``swarm.lowest_cost_index``, as ``swarm.best_of_reports``).
    """
    costs = swarm.sanitize_costs(np.stack([t.best_costs for t in trails]))  # (k, m)
    winners = swarm.lowest_cost_index(costs, axis=0)  # per update: ties to the lowest id
    columns = np.arange(costs.shape[1])
    positions = np.stack([t.best_positions for t in trails])  # (k, m, d)
    return costs[winners, columns], positions[winners, columns]


def initial_states(plan: StagePlan, seed: int, fitness: swarm.Fitness) -> tuple[list[SwarmState], int]:
    """Iteration 0 of every swarm of the stage (:func:`init_state`), in swarm-id order, the master last.

    Returns
    -------
    states : list of SwarmState
        ``n_subswarms`` states, then the master's when the plan has one.
    evaluations : int
    """
    states: list[SwarmState] = []
    evaluations = 0
    for swarm_id in range(plan.n_subswarms + (1 if plan.has_master else 0)):
        state, n = init_state(plan, swarm_id, seed, fitness)
        states.append(state)
        evaluations += n
    return states, evaluations


def run_stage(plan: StagePlan, seed: int, pose_fitness: PoseFitness, threads: int = 1) -> StageOutcome:
    """Run one stage in this process (Algorithm 1 of [P]).

    A sub-swarm never reads the master within a stage (eq 1-2), so each
    sub-swarm runs all its updates as one span, and then the master runs its
    own from the sub-swarms' trails (p^S_g after each update). The numbers are
    those of the update-by-update order of [P] (every sub-swarm's update t,
    then the master's update t), which tests/trackers/test_spans.py keeps as the
    reference; the distributed runtime computes the same spans on workers.

    ``threads``: sub-swarm spans run at once (1: one after the other; None: one
    per usable core). The outcome does not depend on it: a span reads only its
    own sub-swarm's state and random streams, and the compiled span releases
    the GIL, so the sub-swarms use the cores a worker per sub-swarm would.
    """
    states, evaluations = initial_states(plan, seed, stage_fitness(plan, pose_fitness))
    last = plan.iterations - 1
    if last >= 1:
        trails = map_in_threads(lambda s: advance_subswarm_span(plan, s, states[s], 1, last, seed, pose_fitness),
                                range(plan.n_subswarms), threads)
        states[: plan.n_subswarms] = [t.state for t in trails]
        evaluations += sum(t.evaluations for t in trails)
        if plan.has_master:
            costs, positions = subswarm_bests(trails)
            master = advance_master_span(plan, states[-1], 1, costs, positions, seed, pose_fitness)
            states[-1] = master.state
            evaluations += master.evaluations
    return outcome_of(plan, states, evaluations)


def run_stage_by_update(plan: StagePlan, seed: int, pose_fitness: PoseFitness) -> StageOutcome:
    """:func:`run_stage` in [P]'s order, one update of every swarm at a time (the reference the
    spans are tested against)."""
    fitness = stage_fitness(plan, pose_fitness)
    states, evaluations = initial_states(plan, seed, fitness)
    for iteration in range(1, plan.iterations):
        for swarm_id in range(plan.n_subswarms):
            states[swarm_id], n = advance_subswarm(plan, swarm_id, iteration, states[swarm_id], seed, fitness)
            evaluations += n
        if plan.has_master:
            cost, position = swarm.best_of_states(states[: plan.n_subswarms])
            states[-1], n = advance_master(plan, iteration, states[-1], cost, position, seed, fitness)
            evaluations += n
    return outcome_of(plan, states, evaluations)
