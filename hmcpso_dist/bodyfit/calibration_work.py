"""The calibration's parallel work, as pure functions of explicit inputs, and the in-process way to run it.

Two parts of the shape calibration (docs/body.md, "Calibration"; step 3 of
:mod:`hmcpso_dist.bodyfit.shape_fit`) are many independent pieces of work:

* **scoring candidate shapes** (step 3a): a candidate's cost is a short local
  pose search in every key frame with that shape, plus the prior
  (:func:`candidate_cost`); the candidates of one PSO iteration do not depend
  on each other;
* **searching the key frames** (step 3b): one regular H-MCPSO frame per key
  frame with the round's body (:func:`key_frame_search`); the key frames do
  not depend on each other.

Each piece reads only what it is given (the :class:`CalibrationContext`, the
key frames' maps, a :class:`CandidateBatch` or a key pose) and its random
streams are the seed's and the piece's own, so whoever computes it, a thread
here (:class:`InProcessWork`) or a worker process (``master.calibration``,
``workers.calibration``), gives the same numbers to the last bit, and the
body does not depend on who did the work.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.body.layouts import BodyLayout
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.body.shape import (
    SHAPE_NAMES,
    BodySpec,
    ShapeTables,
    base_shape,
    fitted_body,
    shape_bounds,
    shape_from_body,
)
from hmcpso_dist.bodyfit.settings import ShapeFitSettings
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.likelihood.reference import WORST_COST
from hmcpso_dist.optim import swarm
from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.trackers.loop import LocalRunner, search_frame

__all__ = ["CalibrationContext", "CandidateBatch", "InProcessWork", "RoundFitnesses", "SilhouetteCost",
           "candidate_cost", "follow_body", "key_frame_search", "refit", "shape_to_fit"]


def shape_to_fit(start: BodySpec, fixed: list[str] | None) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The starting shape vector, the parameters held fixed (sorted) and the indices of the free ones.

    ``fixed`` None holds what ``start`` gives by hand; a name that is no shape
    parameter is refused.
    """
    shape, given = shape_from_body(start)
    fixed = sorted(set(given if fixed is None else fixed))
    unknown = sorted(set(fixed) - set(SHAPE_NAMES))
    if unknown:
        raise HmcpsoError(f"unknown shape parameter {unknown[0]!r} (known: {', '.join(SHAPE_NAMES)})")
    free = np.array([i for i, name in enumerate(SHAPE_NAMES) if name not in fixed], dtype=np.int64)
    return shape, fixed, free


def follow_body(start: BodySpec) -> BodySpec:
    """The body the follow pass tracks with (step 1): ``start``'s shape vector as a body, every dimension
    ``start`` gives by hand kept exactly."""
    shape, _, _ = shape_to_fit(start, None)
    return fitted_body(start, shape, "calibration start")


def _bounds_holding(shape: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """The shape bounds for ``height``, widened where needed to hold ``shape``.

    A hand-set value may lie outside the bounds: it is kept as given.
    """
    lower, upper = shape_bounds(height)
    for i in range(len(shape)):
        lower[i], upper[i] = min(lower[i], shape[i]), max(upper[i], shape[i])
    return lower, upper


@dataclass(eq=False)
class CalibrationContext:
    """What stays fixed while a body is fitted: the start, the budget, the tracker, the shape bounds and prior.

    Everything but the first five attributes is derived from them
    (:meth:`from_start`), so a worker that is given the same five derives the
    same arrays.

    Attributes
    ----------
    start : BodySpec
        The starting body (its height and the dimensions given by hand).
    fixed : list of str
        Shape parameters held fixed.
    settings : ShapeFitSettings
    config : TrackerConfig
        The tracker's settings and seed (the key-frame searches are its searches).
    cameras : list of Camera
    layout : BodyLayout
    shape0 : np.ndarray, (n_shape,)
        The starting shape vector.
    free : np.ndarray, (n_free,)
        Indices into :data:`~hmcpso_dist.body.shape.SHAPE_NAMES` of the parameters fitted.
    lower, upper : np.ndarray, (n_shape,)
        The shape bounds.
    average : np.ndarray, (n_shape,)
        The average body's shape, which the prior pulls towards.
    scale : np.ndarray, (n_shape,)
        Each parameter's range, the prior's normalisation.
    shape_tables : ShapeTables
        Shape vector -> the kinematic tables and radii the fitness reads.
    """

    start: BodySpec
    fixed: list
    settings: ShapeFitSettings
    config: object
    cameras: list
    layout: BodyLayout
    shape0: np.ndarray = field(repr=False)
    free: np.ndarray = field(repr=False)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    average: np.ndarray = field(repr=False)
    scale: np.ndarray = field(repr=False)
    shape_tables: ShapeTables = field(repr=False)

    @classmethod
    def from_start(cls, start: BodySpec, fixed: list[str] | None, settings: ShapeFitSettings, config, cameras,
                   layout: BodyLayout) -> CalibrationContext:
        """The context of a calibration from ``start`` holding ``fixed`` (None: what ``start`` gives by hand)."""
        shape, fixed, free = shape_to_fit(start, fixed)
        lower, upper = _bounds_holding(shape, start.height)
        model = fitted_body(start, shape, "calibration start").model(layout)
        return cls(start=start, fixed=fixed, settings=settings, config=config, cameras=list(cameras), layout=layout,
                   shape0=shape, free=free, lower=lower, upper=upper, average=base_shape(start.height),
                   scale=np.maximum(upper - lower, 1e-9), shape_tables=ShapeTables(start.height, model))

    def model_of(self, shape: np.ndarray) -> BodyModel:
        """The body model of a shape vector ``(n_shape,)`` (``fitted_body(start, shape)``)."""
        return fitted_body(self.start, shape).model(self.layout)

    def key_frame_fitness(self, model: BodyModel, maps):
        """The tracker's fitness of ``model`` on one key frame's ``maps``, at the calibration's density."""
        from hmcpso_dist.likelihood.fitness import Fitness

        return Fitness(model, self.cameras, maps, kind=self.config.fitness, density=self.settings.density)


@dataclass(frozen=True, eq=False)
class CandidateBatch:
    """Candidate shapes of one region to score: one call of the shape PSO's objective.

    Attributes
    ----------
    round_shape : np.ndarray, (n_shape,)
        The shape of the round's body, whose model the key frames' fitnesses are built on.
    shape : np.ndarray, (n_shape,)
        The current shape vector; a candidate replaces its ``shape_dims``.
    shape_dims : np.ndarray, (n_region_shape,) int
    pose_dims : np.ndarray, (n_region_pose,) int
        The region's pose DOFs, searched again for every candidate.
    key_poses : np.ndarray, (n_key, n_dof)
        The key frames' poses when the region's search began.
    positions : np.ndarray, (n, n_region_shape)
        The candidates.
    """

    round_shape: np.ndarray
    shape: np.ndarray
    shape_dims: np.ndarray
    pose_dims: np.ndarray
    key_poses: np.ndarray
    positions: np.ndarray

    def shape_of(self, position: np.ndarray) -> np.ndarray:
        """(n_shape,) the shape vector of one candidate ``(n_region_shape,)``."""
        shape = self.shape.copy()
        shape[self.shape_dims] = position
        return shape

    def part(self, rows) -> CandidateBatch:
        """The same batch with only the candidates ``rows`` (a worker's share)."""
        return CandidateBatch(self.round_shape, self.shape, self.shape_dims, self.pose_dims, self.key_poses,
                              self.positions[np.asarray(rows, dtype=np.int64)])


def refit(context: CalibrationContext, fitnesses, shape: np.ndarray, pose_dims: np.ndarray,
          key_poses: np.ndarray) -> tuple[float, np.ndarray, int]:
    """Mean silhouette cost over the key frames of ``shape`` after a local search of ``pose_dims``.

    Fixed poses would hold the shape where the starting body left it: a pose
    found for the average body fits the average body best, so every shape
    change looks worse (measured: lengths stayed within 1 mm of the average
    however far the truth was). So each candidate's key frames get a short
    local search over the region's pose DOFs (the same random streams for every
    candidate, so candidates differ by their shape, not their luck).

    Parameters
    ----------
    context : CalibrationContext
    fitnesses : sequence of Fitness
        One per key frame, on the round's body.
    shape : np.ndarray, (n_shape,)
    pose_dims : np.ndarray, (n_region_pose,) int
    key_poses : np.ndarray, (n_key, n_dof)
        The poses searched around (the region's window is centred on them).

    Returns
    -------
    cost : float
    poses : np.ndarray, (n_key, n_dof)
        The key poses with the searched DOFs replaced.
    evaluations : int
    """
    st, layout = context.settings, context.layout
    tables, radii = context.shape_tables.arrays(shape)
    step = np.where(layout.is_translation[pose_dims], st.inner_window_translation, st.inner_window_angle)
    sigma = 0.3 * step
    total, poses, evaluations = 0.0, key_poses.copy(), 0
    for j, fitness in enumerate(fitnesses):
        base = key_poses[j]

        def cost(positions, fitness=fitness, base=base):
            full = np.repeat(base[None], len(positions), axis=0)
            full[:, pose_dims] = positions
            c, terms = fitness.evaluate_body(full, tables, radii)
            return np.where(c < WORST_COST, 0.5 * (terms[:, 2] + terms[:, 3]), c)

        rng = lambda t, j=j: np.random.default_rng(np.random.SeedSequence([context.config.seed, 0x5A4F, j, t]))  # noqa: E731
        bounds = Bounds(layout.lower[pose_dims], layout.upper[pose_dims]).narrowed(base[pose_dims], step)
        state, _ = swarm.init_swarm(base[pose_dims], sigma, st.inner_particles, bounds, rng(0), cost,
                                    keep_center=True)
        for t in range(1, st.inner_iterations):
            omega = swarm.omega_for_iteration(t, g_max=st.inner_iterations)
            state, _ = swarm.subswarm_step(state, omega, rng(t), bounds, cost)
        best = state.best_index
        total += float(state.pbest_costs[best])
        poses[j, pose_dims] = state.pbest_positions[best]
        evaluations += st.inner_particles * st.inner_iterations
    return total / len(fitnesses), poses, evaluations


def candidate_cost(context: CalibrationContext, fitnesses, batch: CandidateBatch, row: int) -> tuple[float, int]:
    """The shape PSO's cost of candidate ``row`` of ``batch``: :func:`refit`'s plus the prior's pull
    towards the average body; and the evaluations it spent."""
    shape = batch.shape_of(batch.positions[row])
    deviation = (shape - context.average) / context.scale
    cost, _, evaluations = refit(context, fitnesses, shape, batch.pose_dims, batch.key_poses)
    return cost + context.settings.prior_weight * float(np.mean(deviation**2)), evaluations


class SilhouetteCost:
    """A pose fitness of the bidirectional silhouette term alone (the shape step's objective).

    The pose step must minimise what the shape step minimises: with the edge
    term in, the key poses drift to where outlines meet texture edges, and the
    shape then follows the poses instead of the silhouettes.
    """

    def __init__(self, fitness):
        self.fitness = fitness

    def __call__(self, poses: np.ndarray) -> np.ndarray:
        costs, terms, valid = self.fitness.evaluate(poses)
        return np.where(valid, 0.5 * (terms[:, 2] + terms[:, 3]), costs)


@dataclass
class _Prepared:
    """A key frame's maps and fitness, as ``search_frame`` takes a prepared frame."""

    frame: int
    maps: object
    fitness: object
    silhouettes: tuple = ()
    maps_s: float = 0.0


def key_frame_search(context: CalibrationContext, model: BodyModel, frame: int, maps,
                     pose: np.ndarray) -> tuple[np.ndarray, float, int]:
    """Step 3b for one key frame: ``pose_passes`` regular searches with body ``model`` from ``pose``.

    Parameters
    ----------
    context : CalibrationContext
    model : BodyModel
        The round's body.
    frame : int
        The key frame's capture index (its searches' random streams are the seed's and the frame's).
    maps : FrameMaps
    pose : np.ndarray, (n_dof,)

    Returns
    -------
    pose : np.ndarray, (n_dof,)
    cost : float
        Its silhouette cost (what the master re-evaluates of a worker's search).
    evaluations : int
    """
    # One thread: the key frames are searched in threads of their own (InProcessWork), one per core.
    runner, evaluations, cost = LocalRunner(context.config.seed, threads=1), 0, float("nan")
    for _ in range(context.settings.pose_passes):
        fitness = SilhouetteCost(context.key_frame_fitness(model, maps))
        runner.begin_frame(frame, maps, fitness)
        outcome = search_frame(context.config, model, context.cameras, _Prepared(frame, maps, fitness), pose,
                               runner, None)
        evaluations += outcome.evaluations
        pose, cost = outcome.pose, float(outcome.cost)
    return pose, cost, evaluations


class RoundFitnesses:
    """The key frames' fitnesses on one round's body, built once a round and shared by its work.

    Parameters
    ----------
    context : CalibrationContext
    maps : sequence of FrameMaps
        The key frames' maps, in key-frame order; each is flattened for the fitness once
        (``FitnessMaps.from_frame_maps``, as a ``Fitness`` of them would, every time).

    Attributes
    ----------
    maps : list of FitnessMaps
    """

    def __init__(self, context: CalibrationContext, maps):
        from hmcpso_dist.likelihood.inputs import FitnessMaps

        self.context = context
        self.maps = [m if isinstance(m, FitnessMaps) else FitnessMaps.from_frame_maps(m) for m in maps]
        self._key: bytes | None = None
        self._model: BodyModel | None = None
        self._fitnesses: list = []
        self._lock = threading.Lock()

    def of(self, round_shape: np.ndarray) -> tuple[BodyModel, list]:
        """``(model, fitnesses)`` of the round whose body has shape ``round_shape`` ``(n_shape,)``."""
        key = np.ascontiguousarray(round_shape, dtype=np.float64).tobytes()
        with self._lock:
            if key != self._key:
                model = self.context.model_of(round_shape)
                self._fitnesses = [self.context.key_frame_fitness(model, fm) for fm in self.maps]
                self._model, self._key = model, key
            return self._model, self._fitnesses


class InProcessWork:
    """The calibration's work in this process: candidates and key frames in threads where cores are free.

    The compiled kernel releases the GIL; the same numbers, in order, whatever the threads.

    Parameters
    ----------
    context : CalibrationContext
    frames : list of int
        The key frames' capture indices.
    rounds : RoundFitnesses
        Their maps and the round's fitnesses over them.
    threads : int or None
        At once (None: one per usable core).
    """

    def __init__(self, context: CalibrationContext, frames, rounds: RoundFitnesses, threads: int | None = None):
        self.context = context
        self.frames = list(frames)
        self.rounds = rounds
        self.threads = threads

    def score(self, batch: CandidateBatch) -> tuple[np.ndarray, int]:
        """The candidates' costs ``(n,)`` and the evaluations spent."""
        _, fitnesses = self.rounds.of(batch.round_shape)
        scored = map_in_threads(lambda row: candidate_cost(self.context, fitnesses, batch, row),
                                range(len(batch.positions)), self.threads)
        return np.array([cost for cost, _ in scored]), sum(evaluations for _, evaluations in scored)

    def search(self, round_shape: np.ndarray, key_poses: np.ndarray) -> tuple[np.ndarray, int]:
        """Every key frame searched with the round's body from ``key_poses`` ``(n_key, n_dof)``: the new
        poses ``(n_key, n_dof)`` and the evaluations spent."""
        searched = map_in_threads(lambda j: self.search_key(round_shape, j, key_poses[j]), range(len(self.frames)),
                                  self.threads)
        return np.array([pose for pose, _, _ in searched]), sum(evaluations for _, _, evaluations in searched)

    def search_key(self, round_shape: np.ndarray, key: int, pose: np.ndarray) -> tuple[np.ndarray, float, int]:
        """Key frame ``key`` searched with the round's body from ``pose`` ``(n_dof,)``
        (:func:`key_frame_search`: the pose, its cost, the evaluations): one piece of :meth:`search`."""
        model, _ = self.rounds.of(round_shape)
        return key_frame_search(self.context, model, self.frames[key], self.rounds.maps[key], pose)

    def close(self) -> None:
        """Nothing to let go of here (the master's tells its workers)."""
