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

from hmcpso_dist.body.layouts import layout_by_name
from hmcpso_dist.body.shape import SHAPE_NAMES, BodySpec, fitted_body
from hmcpso_dist.bodyfit.calibration_work import (
    CalibrationContext,
    CandidateBatch,
    InProcessWork,
    RoundFitnesses,
    SilhouetteCost,
    follow_body,
    refit,
)
from hmcpso_dist.bodyfit.key_frames import KeyFrames, follow_window
from hmcpso_dist.bodyfit.keypoint_body import body_from_keypoints
from hmcpso_dist.bodyfit.keypoint_offsets import estimate_keypoint_offsets
from hmcpso_dist.bodyfit.settings import ShapeFitSettings
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.optim import swarm
from hmcpso_dist.optim.bounds import Bounds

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


def _region_step(work, rounds: RoundFitnesses, context: CalibrationContext, round_shape: np.ndarray,
                 shape: np.ndarray, shape_dims: np.ndarray, pose_dims: np.ndarray, key_poses: np.ndarray,
                 tag: int) -> tuple[np.ndarray, np.ndarray, int]:
    """A small PSO over one region's shape parameters (eq 1-2), its candidates scored by ``work``.

    Returns
    -------
    shape : np.ndarray, (n_shape,)
        The best shape vector.
    key_poses : np.ndarray, (n_key, n_dof)
        The key poses after its local pose search (:func:`~hmcpso_dist.bodyfit.calibration_work.refit`).
    evaluations : int
    """
    settings, seed = context.settings, context.config.seed
    bounds = Bounds(context.lower[shape_dims], context.upper[shape_dims])
    sigma = 0.12 * (context.upper[shape_dims] - context.lower[shape_dims])
    spent = 0

    def objective(positions: np.ndarray) -> np.ndarray:
        nonlocal spent
        costs, evaluations = work.score(CandidateBatch(round_shape, shape, shape_dims, pose_dims, key_poses,
                                                       np.asarray(positions, dtype=np.float64)))
        spent += evaluations
        return costs

    rng = lambda t: np.random.default_rng(np.random.SeedSequence([seed, 0x5A4E, tag, t]))  # noqa: E731
    state, _ = swarm.init_swarm(shape[shape_dims], sigma, settings.particles, bounds, rng(0), objective,
                                keep_center=True)
    for t in range(1, settings.iterations):
        omega = swarm.omega_for_iteration(t, g_max=settings.iterations)
        state, _ = swarm.subswarm_step(state, omega, rng(t), bounds, objective)
    best = shape.copy()
    best[shape_dims] = state.best_position
    _, fitnesses = rounds.of(round_shape)
    _, key_poses, evaluations = refit(context, fitnesses, best, pose_dims, key_poses)
    return best, key_poses, spent + evaluations


def fit_shape(capture, config, start: BodySpec, *, frames: range | None = None,
              settings: ShapeFitSettings | None = None, fixed: list[str] | None = None,
              progress: Callable[[str], None] | None = None, keys: KeyFrames | None = None,
              threads: int | None = None, work: Callable | None = None) -> ShapeFit:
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
        Candidate shapes (step 3a) and key frames (step 3b) searched at once in this process (None: one
        per usable core; the compiled kernel releases the GIL). The body does not depend on it.
    work : callable, optional
        ``work(context, keys, rounds)`` -> who scores the candidates and searches the key frames
        (``score(batch)``, ``search(round_shape, key_poses)``, ``close()``; the default,
        :class:`~hmcpso_dist.bodyfit.calibration_work.InProcessWork`, in threads here; the master's
        hands them to its workers). The body does not depend on it.

    Returns
    -------
    ShapeFit
    """
    settings = settings or ShapeFitSettings()
    started = time.perf_counter()
    say = progress or (lambda message: None)
    layout = layout_by_name(capture.model_name)
    context = CalibrationContext.from_start(start, fixed, settings, config, capture.cameras, layout)
    shape = context.shape0

    frames = frames if frames is not None else range(capture.start, capture.stop)
    keys = keys or follow_window(capture, config, follow_body(start), frames, settings, say)
    evaluations = keys.evaluations
    key_poses = keys.poses.copy()
    rounds = RoundFitnesses(context, keys.maps)
    _, fitnesses = rounds.of(shape)
    if fitnesses[0].backend != "numba":
        raise HmcpsoError("shape calibration needs the compiled fitness kernel (numba); give --body instead")
    if work is None:
        helpers = InProcessWork(context, keys.frames, rounds, threads)
    else:
        helpers = work(context, keys, rounds)
    history = [_key_frame_cost(fitnesses, key_poses)]
    try:
        for round_ in range(settings.rounds):
            round_shape = shape
            for r, (_region, shape_names, pose_prefixes) in enumerate(REGIONS):
                free = set(context.free.tolist())
                shape_dims = np.array([SHAPE_NAMES.index(n) for n in shape_names if SHAPE_NAMES.index(n) in free],
                                      dtype=np.int64)
                if not len(shape_dims):
                    continue
                pose_dims = np.array([i for i, dof in enumerate(layout.dof_names) if dof.startswith(pose_prefixes)],
                                     dtype=np.int64)
                shape, key_poses, spent = _region_step(helpers, rounds, context, round_shape, shape, shape_dims,
                                                       pose_dims, key_poses, 16 * round_ + r)
                evaluations += spent
            key_poses, spent = helpers.search(shape, key_poses)
            evaluations += spent
            _, fitnesses = rounds.of(shape)
            history.append(_key_frame_cost(fitnesses, key_poses))
            say(f"calibration: round {round_ + 1}/{settings.rounds}, key-frame cost {history[-1]:.4f}")
    finally:
        helpers.close()
    return ShapeFit(body=fitted_body(start, shape), shape=shape, key_frames=keys.frames, cost_per_round=history,
                    evaluations=evaluations, wall_s=time.perf_counter() - started, settings=settings,
                    fixed=context.fixed, key_poses=key_poses)


def _key_frame_cost(fitnesses, poses: np.ndarray) -> float:
    """Mean silhouette cost of ``poses`` ``(n_key, n_dof)`` over the key frames' ``fitnesses``."""
    return float(np.mean([SilhouetteCost(fitness)(poses[j : j + 1])[0] for j, fitness in enumerate(fitnesses)]))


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
                 definitions=None, fit_with: Callable | None = None, window_runner: Callable | None = None
                 ) -> tuple[BodySpec, dict | None, np.ndarray | None]:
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
    a resumed result's or a ``--body`` file's body is used as it is. ``fit_with`` replaces
    :func:`fit_shape` (same arguments, same result: ``hmcpso-master`` fits over its workers,
    ``master.runtime.calibrate_over_workers``); ``window_runner(body, config)`` gives who runs the
    stages of the keypoint definitions' window (the master's runner over its workers; None: this
    process).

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
                                           shape_search=shape_search, fit_with=fit_with)
    if definitions is not None:
        settings = settings or ShapeFitSettings()
        frames = frames if frames is not None else range(capture.start, capture.stop)
        runner = window_runner(body, config) if window_runner is not None else None
        body, offsets = estimate_keypoint_offsets(capture, config, body, definitions, frames, settings, first_pose,
                                                  progress or (lambda message: None), runner=runner)
        record = dict(record or {}, keypoint_offsets=offsets)
    return body, record, first_pose


def _calibrated(capture, config, start: BodySpec, *, calibrate, frames, settings, progress, keypoints, shape_search,
                fit_with=None) -> tuple[BodySpec, dict | None, np.ndarray | None]:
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
    fit = (fit_with or fit_shape)(capture, config, start, frames=frames, settings=settings, progress=progress)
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
