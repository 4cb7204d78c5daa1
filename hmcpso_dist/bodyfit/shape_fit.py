"""Shape calibration: fit the subject's body to the capture itself (docs/body.md).

Joint centres cannot be seen in a silhouette; only how the segments move about
them shows where they are. So the body is fitted over *key frames* in which the
joints bend, against the same silhouette and edge likelihood the tracker uses:

1. **Follow.** Track the calibration window (the first ``window`` frames) with
   the starting body (the height-scaled average, or what the user fixed).
2. **Key frames.** Pick ``key_frames`` frames spread over the window by
   farthest-point sampling of their joint angles (frames whose cost says the
   track was lost are left out), so that every joint is seen bent and straight.
3. **Alternate**, ``rounds`` times:

   a. *shape step*, region by region (:data:`REGIONS`: trunk, legs, arms): a
      small PSO (eq 1-2, :mod:`hmcpso_dist.optim.swarm`) over that region's shape
      parameters of :data:`~hmcpso_dist.body.shape.SHAPE_PARAMETERS`; each
      candidate shape is scored after a short local PSO over the region's pose
      DOFs in every key frame, plus a weak pull towards the average body
      (adult anthropometry, normalised by each parameter's range);
   b. *pose step*: each key frame's pose searched again with the new body
      (one regular H-MCPSO frame from its last pose, ``pose_passes`` times).

   Both steps score the bidirectional silhouette term alone, at sample
   density ``density`` (docs/body.md says why: the edge term and sparse
   interior samples both bias the shape).

The body that comes out is a :class:`~hmcpso_dist.body.shape.BodySpec`; the
caller tracks the whole clip with it. Everything is seeded from the
configuration's seed and runs in one process, so the in-process tracker and
the distributed master (which calibrates before its workers start) get the
same body to the last bit. The budget is fixed by the settings and recorded.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.body.layouts import BodyLayout, layout_by_name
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
from hmcpso_dist.bodyfit.key_frames import KeyFrames, follow_window
from hmcpso_dist.bodyfit.keypoint_body import body_from_keypoints
from hmcpso_dist.bodyfit.keypoint_offsets import estimate_keypoint_offsets
from hmcpso_dist.bodyfit.settings import ShapeFitSettings
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.likelihood.reference import WORST_COST
from hmcpso_dist.optim import swarm
from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.trackers.loop import LocalRunner, search_frame

__all__ = ["ShapeFit", "fit_shape", "start_body", "resolve_body"]

log = logging.getLogger(__name__)



@dataclass
class ShapeFit:
    """What the calibration found and what it cost.

    Attributes
    ----------
    body : BodySpec
    shape : np.ndarray, (26,)
        The fitted shape vector (:data:`SHAPE_NAMES` order).
    key_frames : list[int]
    cost_per_round : list[float]
        Mean key-frame cost after each round's pose step (index 0: before the first round).
    evaluations : int
        Fitness evaluations, the follow pass included.
    wall_s : float
    settings : ShapeFitSettings
    fixed : list[str]
        Parameters the user fixed (not fitted).
    key_poses : np.ndarray, (n_key, n_dof)
        The key frames' poses with the fitted body.
    """

    @property
    def first_pose(self) -> np.ndarray:
        """(n_dof,) the calibration window's first frame, posed with the fitted body."""
        return self.key_poses[0]

    body: BodySpec
    shape: np.ndarray
    key_frames: list[int]
    cost_per_round: list[float]
    evaluations: int
    wall_s: float
    settings: ShapeFitSettings
    fixed: list[str] = field(default_factory=list)
    key_poses: np.ndarray | None = None

    def to_dict(self) -> dict:
        """run.json's ``calibration`` entry."""
        return {
            "shape": dict(zip(SHAPE_NAMES, (float(v) for v in self.shape))),
            "key_frames": [int(k) for k in self.key_frames],
            "cost_per_round": [float(c) for c in self.cost_per_round],
            "evaluations": int(self.evaluations),
            "wall_s": float(self.wall_s),
            "settings": self.settings.to_dict(),
            "fixed": list(self.fixed),
        }


#: The shape step's regions: the shape parameters fitted together, and the pose
#: DOFs (by name prefix) that are searched again for every candidate shape.
REGIONS: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...] = (
    ("trunk", ("pelvis_length", "torso_length", "head_length", "pelvis_depth", "pelvis_width", "torso_depth",
               "torso_width", "head_radius"),
     ("root_t", "pelvis_", "torso_", "head_")),
    ("legs", ("thigh_length", "calf_length", "foot_length", "hip_width", "hip_drop", "hip_forward", "thigh_radius",
              "calf_radius", "foot_radius"),
     ("root_t", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle")),
    ("arms", ("upper_arm_length", "forearm_length", "hand_length", "shoulder_width", "shoulder_drop",
              "shoulder_forward", "upper_arm_radius", "forearm_radius", "hand_radius"),
     ("l_clavicle", "l_shoulder", "l_elbow", "l_wrist", "r_clavicle", "r_shoulder", "r_elbow", "r_wrist")),
)


class _RegionObjective:
    """Cost of candidate shapes of one region, each with the key poses searched again.

    Fixed poses would hold the shape where the starting body left it: a pose
    found for the average body fits the average body best, so every shape
    change looks worse (measured: lengths stayed within 1 mm of the average
    however far the truth was). So each candidate's key frames get a short
    local search over the region's pose DOFs (the same random streams for every
    candidate, so candidates differ by their shape, not their luck).
    """

    def __init__(self, shape_tables, fitnesses, poses, layout, shape, shape_dims, pose_dims, settings, seed,
                 average, scale, threads=None):
        self.shape_tables = shape_tables
        self.fitnesses = fitnesses
        self.poses = poses
        self.shape = shape
        self.shape_dims = np.asarray(shape_dims, dtype=np.int64)
        self.pose_dims = np.asarray(pose_dims, dtype=np.int64)
        self.settings = settings
        self.seed = seed
        self.average = average
        self.scale = scale
        step = np.where(layout.is_translation[self.pose_dims], settings.inner_window_translation,
                        settings.inner_window_angle)
        self.pose_bounds = [Bounds(layout.lower[self.pose_dims], layout.upper[self.pose_dims])
                            .narrowed(p[self.pose_dims], step) for p in poses]
        self.pose_sigma = 0.3 * step
        self.evaluations = 0
        self.threads = threads  # candidates scored at once (None: one per usable core)

    def shape_of(self, position: np.ndarray) -> np.ndarray:
        shape = self.shape.copy()
        shape[self.shape_dims] = position
        return shape

    def refit(self, shape: np.ndarray) -> tuple[float, np.ndarray]:
        """Mean silhouette cost over the key frames after the local pose search, and the poses."""
        cost, poses, evaluations = self._refit(shape)
        self.evaluations += evaluations
        return cost, poses

    def _refit(self, shape: np.ndarray) -> tuple[float, np.ndarray, int]:
        """:meth:`refit` and the evaluations it spent, touching no state (candidates run in threads)."""
        tables, radii = self.shape_tables.arrays(shape)
        st = self.settings
        total, poses, evaluations = 0.0, self.poses.copy(), 0
        for j, fitness in enumerate(self.fitnesses):
            base = self.poses[j]

            def cost(positions, fitness=fitness, base=base):
                full = np.repeat(base[None], len(positions), axis=0)
                full[:, self.pose_dims] = positions
                c, terms = fitness.evaluate_body(full, tables, radii)
                return np.where(c < WORST_COST, 0.5 * (terms[:, 2] + terms[:, 3]), c)

            rng = lambda t, j=j: np.random.default_rng(np.random.SeedSequence([self.seed, 0x5A4F, j, t]))  # noqa: E731
            bounds = self.pose_bounds[j]
            state, _ = swarm.init_swarm(base[self.pose_dims], self.pose_sigma, st.inner_particles, bounds, rng(0),
                                        cost, keep_center=True)
            for t in range(1, st.inner_iterations):
                omega = swarm.omega_for_iteration(t, g_max=st.inner_iterations)
                state, _ = swarm.subswarm_step(state, omega, rng(t), bounds, cost)
            best = state.best_index
            total += float(state.pbest_costs[best])
            poses[j, self.pose_dims] = state.pbest_positions[best]
            evaluations += st.inner_particles * st.inner_iterations
        return total / len(self.fitnesses), poses, evaluations

    def __call__(self, positions: np.ndarray) -> np.ndarray:
        """The candidates' costs, (n,) for positions (n, n_region_shape): each candidate in a thread of
        its own where cores are free (the compiled kernel releases the GIL); the same costs, in
        order, whatever the threads."""
        def one(position: np.ndarray) -> tuple[float, int]:
            shape = self.shape_of(position)
            deviation = (shape - self.average) / self.scale
            cost, _, evaluations = self._refit(shape)
            return cost + self.settings.prior_weight * float(np.mean(deviation**2)), evaluations

        scored = map_in_threads(one, positions, self.threads)
        self.evaluations += sum(evaluations for _, evaluations in scored)
        return np.array([cost for cost, _ in scored])


def _region_step(objective: _RegionObjective, lower, upper, settings: ShapeFitSettings, seed: int,
                 tag: int) -> np.ndarray:
    """A small PSO over one region's shape parameters; returns the best shape vector."""
    dims = objective.shape_dims
    bounds = Bounds(lower[dims], upper[dims])
    centre = objective.shape[dims]
    sigma = 0.12 * (upper[dims] - lower[dims])
    rng = lambda t: np.random.default_rng(np.random.SeedSequence([seed, 0x5A4E, tag, t]))  # noqa: E731
    state, _ = swarm.init_swarm(centre, sigma, settings.particles, bounds, rng(0), objective, keep_center=True)
    for t in range(1, settings.iterations):
        omega = swarm.omega_for_iteration(t, g_max=settings.iterations)
        state, _ = swarm.subswarm_step(state, omega, rng(t), bounds, objective)
    return objective.shape_of(state.best_position)


def fit_shape(capture, config, start: BodySpec, *, frames: range | None = None,
              settings: ShapeFitSettings | None = None, fixed: list[str] | None = None,
              progress: Callable[[str], None] | None = None, keys: KeyFrames | None = None,
              threads: int | None = None) -> ShapeFit:
    """Calibrate the subject's body on ``capture`` (module docstring).

    Parameters
    ----------
    capture : Capture
    config : TrackerConfig
        The tracker's settings and seed (its search runs the key frames).
    start : BodySpec
        The starting body: the height and any dimensions the user fixed.
    frames : range, optional
        The frames to be tracked; the calibration window is their start.
    settings : ShapeFitSettings, optional
    fixed : list of str, optional
        Shape parameters not to fit (default: those ``start`` gives by hand).
    progress : callable, optional
        ``progress(message)`` at each step.
    keys : KeyFrames, optional
        Key frames already followed (from :func:`follow_window` with the same
        ``start``); skips steps 1-2.
    threads : int or None
        Candidate shapes (step 3a) and key frames (step 3b) searched at once (None: one per usable
        core; the compiled kernel releases the GIL). The body does not depend on it.

    Returns
    -------
    ShapeFit
    """
    settings = settings or ShapeFitSettings()
    started = time.perf_counter()
    say = progress or (lambda message: None)
    layout = layout_by_name(capture.model_name)
    shape, fixed, free = _shape_to_fit(start, fixed)
    lower, upper = _bounds_holding(shape, start.height)

    frames = frames if frames is not None else range(capture.start, capture.stop)
    body = fitted_body(start, shape, "calibration start")
    model = body.model(layout)
    keys = keys or follow_window(capture, config, body, frames, settings, say)
    evaluations = keys.evaluations
    key_poses = keys.poses.copy()
    fit = _Calibration(capture=capture, config=config, settings=settings, layout=layout, key_frames=keys.frames,
                       key_maps=keys.maps, free=free, lower=lower, upper=upper, average=base_shape(start.height),
                       scale=np.maximum(upper - lower, 1e-9), shape_tables=ShapeTables(start.height, model),
                       threads=threads)
    history = [_key_frame_cost(fit, model, key_poses)]
    for round_ in range(settings.rounds):
        shape, key_poses, spent = _shape_step(fit, model, shape, key_poses, round_)
        evaluations += spent
        body = fitted_body(start, shape)
        model = body.model(layout)
        evaluations += _pose_step(fit, model, key_poses, config.seed)
        history.append(_key_frame_cost(fit, model, key_poses))
        say(f"calibration: round {round_ + 1}/{settings.rounds}, key-frame cost {history[-1]:.4f}")
    return ShapeFit(body=body, shape=shape, key_frames=fit.key_frames, cost_per_round=history,
                    evaluations=evaluations, wall_s=time.perf_counter() - started, settings=settings,
                    fixed=fixed, key_poses=key_poses)


def _shape_to_fit(start: BodySpec, fixed: list[str] | None) -> tuple[np.ndarray, list[str], np.ndarray]:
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


def _bounds_holding(shape: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """The shape bounds for ``height``, widened where needed to hold ``shape``.

    A hand-set value may lie outside the bounds: it is kept as given.
    """
    lower, upper = shape_bounds(height)
    for i in range(len(shape)):
        lower[i], upper[i] = min(lower[i], shape[i]), max(upper[i], shape[i])
    return lower, upper


@dataclass(frozen=True, eq=False)
class _Calibration:
    """What stays fixed while a body is fitted: the capture, the key frames, the shape bounds and prior.

    Attributes
    ----------
    key_frames : list[int]
        Capture frame indices of the key frames.
    key_maps : list of FitnessMaps
        Their likelihood maps.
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
    threads : int or None
        Candidates and key frames searched at once (:func:`fit_shape`).
    """

    capture: object
    config: object
    settings: ShapeFitSettings
    layout: BodyLayout
    key_frames: list
    key_maps: list
    free: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    average: np.ndarray
    scale: np.ndarray
    shape_tables: ShapeTables
    threads: int | None = None

    def key_frame_fitness(self, model: BodyModel, maps):
        """The tracker's fitness of ``model`` on one key frame's ``maps``, at the calibration's density."""
        from hmcpso_dist.likelihood.fitness import Fitness

        return Fitness(model, self.capture.cameras, maps, kind=self.config.fitness, density=self.settings.density)


def _key_frame_cost(fit: _Calibration, model: BodyModel, poses: np.ndarray) -> float:
    """Mean silhouette cost of ``poses`` ``(n_key, n_dof)`` over the key frames, with body ``model``."""
    return float(np.mean([_SilhouetteCost(fit.key_frame_fitness(model, fm))(poses[j : j + 1])[0]
                          for j, fm in enumerate(fit.key_maps)]))


def _shape_step(fit: _Calibration, model: BodyModel, shape: np.ndarray, key_poses: np.ndarray,
                round_: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Step 3a: each region's free shape parameters fitted in turn (module docstring).

    Returns
    -------
    shape : np.ndarray, (n_shape,)
        The new shape vector.
    key_poses : np.ndarray, (n_key, n_dof)
        The key poses after the last region's local pose search.
    evaluations : int
        Pose evaluations spent.
    """
    fitnesses = [fit.key_frame_fitness(model, fm) for fm in fit.key_maps]
    if fitnesses[0].backend != "numba":
        raise HmcpsoError("shape calibration needs the compiled fitness kernel (numba); give --body instead")
    evaluations = 0
    for r, (_region, shape_names, pose_prefixes) in enumerate(REGIONS):
        shape_dims = [SHAPE_NAMES.index(n) for n in shape_names if SHAPE_NAMES.index(n) in set(fit.free.tolist())]
        if not shape_dims:
            continue
        pose_dims = [i for i, dof in enumerate(fit.layout.dof_names) if dof.startswith(pose_prefixes)]
        objective = _RegionObjective(fit.shape_tables, fitnesses, key_poses, fit.layout, shape, shape_dims,
                                     pose_dims, fit.settings, fit.config.seed, fit.average, fit.scale, fit.threads)
        shape = _region_step(objective, fit.lower, fit.upper, fit.settings, fit.config.seed, 16 * round_ + r)
        _, key_poses = objective.refit(shape)
        evaluations += objective.evaluations
    return shape, key_poses, evaluations


def _pose_step(fit: _Calibration, model: BodyModel, key_poses: np.ndarray, seed: int) -> int:
    """Step 3b: each key frame's pose searched again with body ``model``, ``pose_passes`` times.

    ``key_poses`` ``(n_key, n_dof)`` is updated in place; returns the pose
    evaluations spent. The key frames are independent (a search reads its own
    frame's maps and last pose, its random streams are the seed's and the
    frame's), so each runs in a thread of its own where cores are free: the
    same poses whatever the threads.
    """
    def one(j: int) -> tuple[np.ndarray, int]:
        k, fm = fit.key_frames[j], fit.key_maps[j]
        runner, pose, evaluations = LocalRunner(seed), key_poses[j], 0
        for _ in range(fit.settings.pose_passes):
            fitness = _SilhouetteCost(fit.key_frame_fitness(model, fm))
            runner.begin_frame(k, fm, fitness)
            outcome = search_frame(fit.config, model, fit.capture.cameras, _Prepared(k, fm, fitness), pose, runner,
                                   None)
            evaluations += outcome.evaluations
            pose = outcome.pose
        return pose, evaluations

    searched = map_in_threads(one, range(len(fit.key_frames)), fit.threads)
    for j, (pose, _) in enumerate(searched):
        key_poses[j] = pose
    return sum(evaluations for _, evaluations in searched)


class _SilhouetteCost:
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


def start_body(capture) -> BodySpec:
    """The body a capture states: ``capture.toml``'s ``[body]`` table, else its ``subject_height``.

    Raises
    ------
    HmcpsoError
        A ``[body]`` table that is not a valid body (the message names capture.toml).
    """
    table = (capture.settings or {}).get("body")
    if table is None:
        return BodySpec(capture.subject_height, source="subject_height")
    return BodySpec.from_mapping(table, f"{capture.path / 'capture.toml'} [body]", capture.subject_height)


def resolve_body(capture, config, out, *, body_path=None, calibrate: bool = True, frames: range | None = None,
                 resume: bool = False, settings: ShapeFitSettings | None = None,
                 progress: Callable[[str], None] | None = None, keypoints=None, shape_search: bool = True,
                 definitions=None) -> tuple[BodySpec, dict | None, np.ndarray | None]:
    """The body to track ``capture`` with, as ``hmcpso track`` and ``hmcpso-master`` choose it.

    In order: a resumed result's own body (``OUT/journal/body.toml``); the
    ``--body`` file; the capture's stated body, calibrated unless ``calibrate``
    is False (the dimensions it states by hand stay fixed). With ``keypoints``
    (:class:`~hmcpso_dist.evidence.subject_keypoints.SubjectKeypoints`) the
    calibration takes the bone lengths and widths from the keypoints
    triangulated over the calibration window
    (:func:`~hmcpso_dist.bodyfit.keypoint_body.body_from_keypoints`), and the
    shape search (:func:`fit_shape`, when ``shape_search``) fits only the rest:
    the flesh, the trunk and the head. With ``definitions`` (the subject
    keypoints again, ``--keypoint-offsets``), whatever body that gives then
    gets the detector's keypoint definition offsets
    (:func:`~hmcpso_dist.bodyfit.keypoint_offsets.estimate_keypoint_offsets`);
    a resumed result's or a ``--body`` file's body is used as it is.

    Returns
    -------
    body : BodySpec
    calibration : dict or None
        run.json's ``calibration`` entry when a calibration ran.
    start_pose : np.ndarray or None
        (n_dof,) the first frame's calibrated pose, where tracking starts; None
        when no calibration ran (the first frame is then initialised as usual).
        Starting there matters: a second automatic initialisation with the new
        body found another, worse solution on the real capture (185 mm at
        frame 0 against 97 mm from the calibration's own).
    """
    from pathlib import Path

    journaled = Path(out) / "journal" / "body.toml"
    if resume and journaled.is_file():
        return BodySpec.load(journaled), None, None
    if body_path is not None:
        return BodySpec.load(body_path), None, None
    body, record, first_pose = _calibrated(capture, config, start_body(capture), calibrate=calibrate, frames=frames,
                                           settings=settings, progress=progress, keypoints=keypoints,
                                           shape_search=shape_search)
    if definitions is not None:
        settings = settings or ShapeFitSettings()
        frames = frames if frames is not None else range(capture.start, capture.stop)
        body, offsets = estimate_keypoint_offsets(capture, config, body, definitions, frames, settings, first_pose,
                                                  progress or (lambda message: None))
        record = dict(record or {}, keypoint_offsets=offsets)
    return body, record, first_pose


def _calibrated(capture, config, start: BodySpec, *, calibrate, frames, settings, progress, keypoints, shape_search
                ) -> tuple[BodySpec, dict | None, np.ndarray | None]:
    """The capture's stated body, calibrated as :func:`resolve_body` says."""
    if not calibrate or config.algorithm not in ("hmcpso", "pso", "mcpso", "hpso"):
        return start, None, None
    from_keypoints = None
    if keypoints is not None:
        start, from_keypoints = _bones_from_keypoints(capture, keypoints, start, frames, settings or ShapeFitSettings())
        if progress:
            progress(f"bone lengths from keypoints over {from_keypoints['frames']} frames")
    if not shape_search:
        return start, {"from_keypoints": from_keypoints, "shape_search": False}, None
    fit = fit_shape(capture, config, start, frames=frames, settings=settings, progress=progress)
    record = fit.to_dict()
    if from_keypoints is not None:
        record["from_keypoints"] = from_keypoints
    return fit.body, record, fit.first_pose


def _bones_from_keypoints(capture, keypoints, start: BodySpec, frames: range | None,
                          settings: ShapeFitSettings) -> tuple[BodySpec, dict]:
    """``start`` with the bones the keypoints measure over the calibration window, and run.json's record of it."""
    from hmcpso_dist.evidence.subject_keypoints import triangulate_subject

    frames = frames if frames is not None else range(capture.start, capture.stop)
    window = settings.window_of(frames)
    started = time.perf_counter()
    body, lengths = body_from_keypoints(triangulate_subject(keypoints, window), start)
    return body, {"frames": len(window), "lengths_m": lengths, "seconds": time.perf_counter() - started}
