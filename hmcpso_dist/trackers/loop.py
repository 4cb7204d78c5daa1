"""The frame loop: maps, search, propagation, journal, result folder.

``track`` runs any algorithm over a capture. Who runs a PSO stage is a
*stage runner*: :class:`LocalRunner` runs it in this process; the distributed
master passes its own runner, which sends the stage to the sub-swarm workers,
and its own frame source (``master.prefetch``), which builds the next frame's
maps in a child process while the swarms search. Everything else (the schedules, the propagation, the lost-track
rule, the journal) is this module's, so both runtimes take the same decisions.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import statistics
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from hmcpso_dist._util.interrupts import raise_if_pending
from hmcpso_dist.body.layouts import layout_by_name
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.errors import CaptureError, HmcpsoError
from hmcpso_dist.imaging.map_scales import DEFAULT_MAP_SCALE, MAP_SCALES
from hmcpso_dist.imaging.person_masks import DEFAULT_SILHOUETTES
from hmcpso_dist.likelihood.keypoint_term import DEFAULT_EVIDENCE, DEFAULT_KEYPOINT_WEIGHT
from hmcpso_dist.results.folder import FrameRecord, ResultFolder
from hmcpso_dist.trackers import particle_filters, schedules
from hmcpso_dist.trackers.config import PSO_FAMILY, TrackerConfig
from hmcpso_dist.trackers.initialisation import truncated_pose
from hmcpso_dist.trackers.stages import FrameEnd, StageOutcome, StagePlan, run_stage

log = logging.getLogger(__name__)


class LocalRunner:
    """Runs every stage in this process (the in-process tracker).

    Parameters
    ----------
    seed : int
    threads : int or None
        Sub-swarm spans of a stage run at once (``trackers.stages.run_stage``; None: one per usable
        core). The poses do not depend on it.
    """

    description = "in-process"

    def __init__(self, seed: int, threads: int | None = None):
        self.seed = seed
        self.threads = threads
        self._fitness = None

    def begin_frame(self, frame: int, maps, pose_fitness) -> None:
        self._fitness = pose_fitness

    def run_stage(self, plan: StagePlan) -> StageOutcome:
        """Run one stage over the frame's fitness (``trackers.stages.run_stage``)."""
        return run_stage(plan, self.seed, self._fitness, self.threads)

    def end_frame(self, frame: int) -> FrameEnd:
        """No workers, no failures, no runtime split: the frame ran here."""
        return FrameEnd([], [], {})


@dataclass
class PreparedFrame:
    """One frame's likelihood: the maps, the pose fitness, the seconds it took."""

    frame: int
    maps: object
    fitness: Callable[[np.ndarray], np.ndarray]
    silhouettes: Sequence[np.ndarray]
    maps_s: float


def prepared_frame(maps, model: BodyModel, cameras, fitness_kind: str, started: float,
                   evidence: str = DEFAULT_EVIDENCE, keypoint_weight: float = DEFAULT_KEYPOINT_WEIGHT) -> PreparedFrame:
    """A frame's maps with the pose fitness over them (its keypoints, if any, are ``maps.keypoints``);
    ``maps_s`` counts from ``started`` (``time.perf_counter()``)."""
    from hmcpso_dist.likelihood.fitness import Fitness

    fitness = Fitness(model, cameras, maps, kind=fitness_kind, evidence=evidence, keypoint_weight=keypoint_weight)
    return PreparedFrame(maps.frame, maps, fitness, maps.silhouettes, time.perf_counter() - started)


def observe_keypoints(keypoints, frame: int, pose: np.ndarray, model: BodyModel) -> None:
    """Tell a keypoints provider that follows the tracked body (``observe(frame, pose, model)``) a finished pose."""
    observe = getattr(keypoints, "observe", None)
    if observe is not None:
        observe(frame, pose, model)


def with_keypoints(maps, keypoints, frame: int):
    """``maps`` (FrameMaps) carrying ``keypoints.keypoints_for(frame)`` ((n_cams, K, 3) or None), checked;
    ``maps`` as it is without a provider or keypoints for the frame."""
    if keypoints is None:
        return maps
    points = keypoints.keypoints_for(frame)
    if points is None:
        return maps
    return dataclasses.replace(maps, keypoints=np.asarray(points, dtype=np.float64))


def source_options(config: TrackerConfig, keypoints=None) -> dict:
    """The keyword arguments of :class:`FrameSource` (and ``master.prefetch.ProcessFrameSource``) that
    ``config`` sets: the evidence and how the maps are built, with the run's 2D ``keypoints``."""
    return {"keypoints": keypoints, "evidence": config.evidence, "keypoint_weight": config.keypoint_weight,
            "silhouettes": config.silhouettes, "map_scale": config.map_scale}


class FrameSource:
    """Builds each frame's maps and fitness from a capture (in order, on demand).

    The capture volume that bounds the silhouettes (maps.py) follows the
    subject: frame ``k``'s box stands around the tracked root of frame ``k - 2``.
    Two frames back, not one, because the distributed master builds frame
    ``k + 1``'s maps while frame ``k`` is searched; with this rule both
    runtimes build identical maps. A frame without a tracked root two frames
    back (the first two) *locates* the subject first: silhouettes inside a box
    ``LOCATE_SCALE`` times as wide as the calibration's default one, the ray
    centroid of those (as the initialisation's truncated pose), and the
    default-sized box around that. The default box alone (below the point
    nearest all optical axes) cut off the legs of a subject who starts a walk
    or jog at the side of the room, and the initialisation then failed.

    Parameters
    ----------
    capture : Capture
    model : BodyModel
    fitness_kind : str
        ``"bis_e"`` or ``"s_e"``.
    keypoints : object, optional
        The 2D keypoints' provider: ``keypoints_for(frame_index) -> np.ndarray (n_cams, K, 3) | None``
        (:mod:`hmcpso_dist.likelihood.keypoint_term`); each frame's maps carry them.
    evidence : str
        ``TrackerConfig.evidence``.
    keypoint_weight : float
        ``TrackerConfig.keypoint_weight``.
    silhouettes : str
        ``TrackerConfig.silhouettes``: other than "subtracted", the capture's person masks
        (:func:`capture_masks`) make each view's silhouette where the frame has one
        (:mod:`hmcpso_dist.imaging.person_masks`).
    map_scale : str
        ``TrackerConfig.map_scale``: the subtraction's working resolution
        (:mod:`hmcpso_dist.imaging.working_scale`).
    threads : int or None
        Cameras decoded and built at once each frame (None: one per usable core); the
        background is learned on every core whatever this says (nothing else runs yet).
        The maps do not depend on it.
    ahead_of : sequence of int, optional
        The frames the run will ask for, in order (increasing, as the trackers ask): the
        one after each is built in a thread while it is searched (after :meth:`prepare` of
        it). The search is the compiled kernel, which releases the GIL, and the maps are
        mostly OpenCV, which does too, so the two share the cores. The maps are those built
        on demand, byte for byte: the next frame's volume needs the root of the frame before
        this one, known by then, and its keypoints (which may follow this frame's body) are
        attached when it is asked for. A frame asked for that was not built ahead is built
        then; one built ahead and not asked for is dropped. None: every frame is built when
        asked for.
    """

    #: How many frames back the volume's centre comes from.
    VOLUME_LAG = 2
    #: Horizontal size of the box that locates the subject, relative to the default box.
    LOCATE_SCALE = 2.0

    def __init__(self, capture: Capture, model: BodyModel, fitness_kind: str, keypoints=None,
                 evidence: str = DEFAULT_EVIDENCE, keypoint_weight: float = DEFAULT_KEYPOINT_WEIGHT,
                 silhouettes: str = DEFAULT_SILHOUETTES, map_scale: str = DEFAULT_MAP_SCALE,
                 threads: int | None = None, ahead_of: Sequence[int] | None = None):
        from hmcpso_dist.imaging.maps import MapBuilder, MapParams  # OpenCV-heavy: imported when a run starts

        self.capture = capture
        self.model = model
        self.fitness_kind = fitness_kind
        self.keypoints = keypoints
        self.evidence = evidence
        self.keypoint_weight = keypoint_weight
        self.silhouettes = silhouettes
        self.masks = capture_masks(capture, silhouettes)
        self.threads = threads
        self.builder = MapBuilder.from_capture(
            capture, params=MapParams(silhouettes=silhouettes, work_volume_px=MAP_SCALES[map_scale]))
        self.builder.threads = threads
        self.default_volume = self.builder.volume
        self._roots: dict[int, np.ndarray] = {}
        self._fitness = None
        self._following = {} if ahead_of is None else {k: n for k, n in zip(ahead_of, list(ahead_of)[1:])}
        self._ahead_pool = ThreadPoolExecutor(1, thread_name_prefix="hmcpso-maps-ahead") if ahead_of else None
        self._ahead: tuple[int, Future] | None = None  # the frame being built ahead, and its maps to come
        # Off the critical path OpenCV's pool buys little wall time for much CPU (AHEAD_OPENCV_THREADS):
        # one thread for OpenCV while frames are built ahead, given back at close (the background,
        # learned above before anything else runs, kept the pool). The maps do not depend on it.
        self._opencv_threads = _single_threaded_opencv() if ahead_of else None

    def observe(self, frame: int, pose: np.ndarray) -> None:
        """Record a finished frame's pose (its root centres later frames' capture volume; the keypoints'
        provider, if it follows the body, picks the next frame's subject by it)."""
        observe_keypoints(self.keypoints, frame, pose, self.model)
        self._roots[frame] = np.asarray(pose[:3], dtype=np.float64).copy()
        for old in [k for k in self._roots if k < frame - self.VOLUME_LAG]:  # only the last few are read
            del self._roots[old]

    def volume_for(self, frame: int, images, root: np.ndarray | None = None):
        """The capture volume of ``frame``'s maps: around ``root``, the tracked root two frames
        back (``images``, the frame's, locate the subject when it is None)."""
        from hmcpso_dist.imaging.volume import CaptureVolume

        half = self.default_volume.half_extents
        if root is not None:
            return CaptureVolume.around(root, half)
        wide = (half[0] * self.LOCATE_SCALE, half[1] * self.LOCATE_SCALE, half[2])
        self.builder.set_volume(CaptureVolume.around(self.default_volume.centre, wide))
        maps = self.builder.build(frame, images, self._masks_of(frame))
        located = truncated_pose(self.model, self.capture.cameras, maps.silhouettes)
        return CaptureVolume.around(located[:3], half)

    def build(self, frame: int):
        """``frame``'s FrameMaps: decode its images, place the capture volume, build the maps
        (with the frame's keypoints, when there is a provider); one built ahead is taken as it is."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] == frame:
            maps = ahead[1].result()
        else:
            if ahead is not None:
                ahead[1].result()  # not wanted after all; the builder is ours again once it is done
            maps = self._maps(frame, self._roots.get(frame - self.VOLUME_LAG))
        following = self._following.get(frame)  # its volume's root, two frames before it, is known now
        if following is not None and following - self.VOLUME_LAG < frame:
            self._ahead = (following, self._ahead_pool.submit(self._maps, following,
                                                              self._roots.get(following - self.VOLUME_LAG)))
        return with_keypoints(maps, self.keypoints, frame)

    def _maps(self, frame: int, root: np.ndarray | None):
        """``frame``'s FrameMaps without keypoints, its volume around ``root`` (None: located)."""
        images = self.capture.frame(frame, self.threads)
        self.builder.set_volume(self.volume_for(frame, images, root))
        return self.builder.build(frame, images, self._masks_of(frame))

    def _masks_of(self, frame: int) -> list | None:
        return None if self.masks is None else self.masks.frame(frame)

    def prepare(self, frame: int) -> PreparedFrame:
        started = time.perf_counter()
        return prepared_frame(self.build(frame), self.model, self.capture.cameras, self.fitness_kind, started,
                              self.evidence, self.keypoint_weight)

    def close(self) -> None:
        """Wait for a frame being built ahead, then drop it."""
        if self._ahead_pool is not None:
            self._ahead_pool.shutdown(wait=True, cancel_futures=True)
            self._ahead = None
        if self._opencv_threads is not None:
            import cv2

            cv2.setNumThreads(self._opencv_threads)
            self._opencv_threads = None


#: OpenCV's threads while a FrameSource builds frames ahead beside the search. With a core free, the
#: real capture's maps (4 x 1088x1920, one frame) took 80 ms of CPU for 47 ms of wall time on
#: OpenCV's pool of two threads and 53 ms of CPU for 50 ms on one, the same maps byte for byte
#: (docs/benchmarks.md, "Two cores"). The frame built ahead is wanted only when the search ends, so
#: the 2 ms are not waited for; the pool's threads spin on the free core, which is what the 27 ms were.
AHEAD_OPENCV_THREADS = 1


def _single_threaded_opencv() -> int:
    """Set OpenCV's pool to :data:`AHEAD_OPENCV_THREADS`; returns the number it had."""
    import cv2

    previous = cv2.getNumThreads()
    cv2.setNumThreads(AHEAD_OPENCV_THREADS)
    return previous


def capture_masks(capture: Capture, silhouettes: str):
    """The capture's person masks (``CaptureMasks``) when ``silhouettes`` uses them, else None.

    Raises
    ------
    CaptureError
        ``silhouettes`` asks for masks and the capture has no ``masks/`` folder, or it is malformed.
    """
    if silhouettes == "subtracted":
        return None
    from hmcpso_dist.evidence.masks import CaptureMasks

    masks = CaptureMasks.open(capture.path, [cam.name for cam in capture.cameras],
                              sizes=[tuple(int(v) for v in cam.size) for cam in capture.cameras])
    if masks is None:
        raise CaptureError(f"{capture.path}: silhouettes {silhouettes!r} need person masks "
                           "(masks/camXX/NNNNNN.png, e.g. from hmcpso detect), and this capture has no masks/ folder")
    return masks


def reference_cost(records: Sequence[FrameRecord], history: int) -> float | None:
    """The median cost of the last ``history`` frames that were tracked normally."""
    costs = [r.cost for r in records if not (r.lost or r.initialised) and np.isfinite(r.cost)][-history:]
    return statistics.median(costs) if costs else None


def search_frame(config: TrackerConfig, model: BodyModel, cameras, prepared: PreparedFrame,
                 start_pose: np.ndarray | None, runner, reference: float | None) -> schedules.FrameOutcome:
    """Search one frame with ``config.algorithm``.

    Every algorithm starts the first frame (``start_pose is None``) with the
    same automatic initialisation, so that a comparison measures tracking, not
    initialisation; H-MCPSO also runs it again when the track is lost. When
    the evidence includes keypoints and the frame has them, the start is
    instead the body fitted to the frame's triangulated keypoints
    (:func:`~hmcpso_dist.evidence.subject_keypoints.start_pose_from_keypoints`,
    no image evaluation), and so is a lost track's new start (docs/method.md,
    "Initialisation from keypoints"); where too few keypoints triangulate, the
    automatic initialisation runs as before.
    """
    layout = model.layout
    frame = prepared.frame
    initialise = start_pose is None
    keypoint_start = _keypoint_start(config, model, cameras, prepared)
    from_keypoints = keypoint_start() if initialise and keypoint_start is not None else None
    if from_keypoints is not None:
        start_pose = from_keypoints
    elif initialise:
        start_pose = truncated_pose(model, cameras, prepared.silhouettes)
    search = initialise and from_keypoints is None  # the image search, when nothing better starts the frame
    if config.algorithm == "hmcpso":
        outcome = schedules.drive(schedules.hmcpso_schedule(config, layout, frame, start_pose, initialise=search,
                                                            reference_cost=reference, recovery_start=keypoint_start),
                                  runner.run_stage)
        outcome.initialised = initialise
        return outcome
    extra = 0
    if search:
        init = schedules.drive(schedules.initialisation_schedule(config, layout, frame, start_pose), runner.run_stage)
        start_pose, extra = init.pose, init.evaluations
    if config.algorithm in ("pso", "mcpso"):
        outcome = schedules.drive(schedules.flat_schedule(config, layout, frame, start_pose,
                                                          multi_swarm=config.algorithm == "mcpso"), runner.run_stage)
    elif config.algorithm == "hpso":
        outcome = schedules.drive(schedules.hpso_schedule(config, layout, frame, start_pose), runner.run_stage)
    elif config.algorithm == "apf":
        outcome = particle_filters.apf_frame(config, layout, frame, start_pose, prepared.fitness)
    else:
        outcome = particle_filters.pf_frame(config, layout, frame, start_pose, prepared.fitness)
    outcome.evaluations += extra
    outcome.extra_evaluations += extra
    outcome.initialised = initialise
    return outcome


def _keypoint_start(config: TrackerConfig, model: BodyModel, cameras, prepared: PreparedFrame
                    ) -> Callable[[], np.ndarray | None] | None:
    """``() -> pose or None``: the body fitted to this frame's keypoints, computed when first asked;
    None when the evidence is silhouettes alone or the frame has no keypoints."""
    keypoints = getattr(prepared.maps, "keypoints", None)
    if config.evidence == "silhouettes" or keypoints is None:
        return None
    from hmcpso_dist.evidence.subject_keypoints import start_pose_from_keypoints

    return functools.cache(lambda: start_pose_from_keypoints(model, cameras, keypoints))


@dataclass
class TrackSummary:
    """What a run did: the result folder, its frame count and wall time; ``records`` reads the journal."""

    result: ResultFolder
    wall_s: float
    n_frames: int

    @property
    def records(self) -> list[FrameRecord]:
        """Every frame's record, read back from the journal (the run itself keeps none in memory)."""
        return self.result.journaled()


def track(capture: Capture, config: TrackerConfig, out, *, frames: range | None = None, runner=None,
          source: FrameSource | None = None, force: bool = False, resume: bool = False,
          progress: Callable[[FrameRecord, int, int], None] | None = None,
          run_record: dict | None = None, inject: dict[int, np.ndarray] | None = None,
          body: BodySpec | None = None, start_pose: np.ndarray | None = None, keypoints=None) -> TrackSummary:
    """Track ``frames`` of ``capture`` and write the result folder ``out``.

    Parameters
    ----------
    capture : Capture
    config : TrackerConfig
    out : str or Path
        RESULT folder (docs/formats.md).
    frames : range, optional
        Capture frame indices (default: the capture's range).
    runner : optional
        Stage runner (default :class:`LocalRunner`).
    source : FrameSource, optional
        Maps and fitness per frame (default: built from the capture, with ``keypoints``).
    force, resume : bool
        Replace an existing result / continue its journal.
    progress : callable, optional
        ``progress(record, done, total)`` after each frame.
    run_record : dict, optional
        Extra entries for run.json (command line, runtime, workers).
    inject : dict frame -> pose, optional
        Start those frames' search from the given (wrong) pose instead of the
        previous frame's best: the self-recovery experiment. Recorded in run.json.
    body : BodySpec, optional
        The subject's body (default: the average body at ``capture.subject_height``).
    start_pose : np.ndarray, (n_dof,), optional
        Where the first frame's search starts, instead of the automatic
        initialisation: the shape calibration's pose of that frame, found with
        this body (the calibration has initialised it already).

    Returns
    -------
    TrackSummary
    """
    layout = layout_by_name(capture.model_name)
    body = body or BodySpec(capture.subject_height, source="subject_height")
    model = body.model(layout)
    frames = frames if frames is not None else range(capture.start, capture.stop)
    if config.algorithm not in PSO_FAMILY and runner is not None and not isinstance(runner, LocalRunner):
        raise ValueError(f"{config.algorithm} runs in one process only")
    ResultFolder.check(out, force=force, resume=resume)  # refuse before the expensive FrameSource
    runner = runner or LocalRunner(config.seed)
    if source is None:
        _check_evidence(capture, config, keypoints)  # before the expensive FrameSource too
        source = FrameSource(capture, model, config.fitness, **source_options(config, keypoints), ahead_of=frames)
    else:
        _check_evidence(capture, config, getattr(source, "keypoints", None), source)
    result = ResultFolder(out, force=force, resume=resume)
    description = {"capture": str(capture.path), "config": config.to_dict(),
                   "frames": [frames.start, frames.stop, frames.step],
                   "body": BodySpec.from_model(model).to_dict()}
    result.check_run(description)
    result.keep_body(body)
    # Per-frame state lives in the journal; in memory only what later frames read: the last
    # pose and the costs of the last `lost_history` normally tracked frames (flat memory).
    recent: deque[FrameRecord] = deque(maxlen=config.lost_history)
    done: set[int] = set()
    pose = start_pose
    for record in (result.iter_journal() if resume else ()):
        source.observe(record.frame, record.pose_array)
        done.add(record.frame)
        _remember(recent, record)
        pose = record.pose_array
    if done and not done.issubset(set(frames)):
        raise ValueError(f"{result.journal}: journaled frames lie outside {frames}")
    n_done = len(done)
    scored_with: Counter[str] = Counter()
    started = time.perf_counter()
    for k in frames:
        if k in done:
            continue
        raise_if_pending()  # a stop signal whose exception a C callback swallowed (hmcpso_dist._util.interrupts)
        prepared = source.prepare(k)
        runner.begin_frame(k, prepared.maps, prepared.fitness)
        scored_with[getattr(prepared.fitness, "evidence", "silhouettes")] += 1
        if inject and k in inject:
            pose = np.asarray(inject[k], dtype=np.float64)
        t0 = time.perf_counter()
        outcome = search_frame(config, model, capture.cameras, prepared, pose, runner,
                               reference_cost(recent, config.lost_history))
        wall = time.perf_counter() - t0
        ended = runner.end_frame(k)
        pose = model.wrap_yaw(outcome.pose[None])[0]
        record = FrameRecord(frame=k, pose=pose.tolist(), cost=float(outcome.cost), evaluations=outcome.evaluations,
                             extra_evaluations=outcome.extra_evaluations, initialised=outcome.initialised,
                             lost=outcome.lost, wall_s=wall, maps_s=prepared.maps_s, workers=ended.workers,
                             failures=ended.failures, runtime=ended.runtime)
        result.record(record)
        _remember(recent, record)
        n_done += 1
        source.observe(k, pose)
        if progress:
            progress(record, n_done, len(frames))
    source.close()
    info = {**(run_record or {}), **description, "calibration_file": str(capture.calibration_source),
            "seed": config.seed, "algorithm": config.algorithm,
            "runtime": runner.description, "injected_frames": sorted(inject or {}),
            "evidence": {"requested": config.evidence, "keypoint_weight": config.keypoint_weight,
                         "frames_this_run": dict(sorted(scored_with.items()))},
            "keypoints": _describe_keypoints(keypoints if keypoints is not None else getattr(source, "keypoints", None),
                                             frames)}
    result.finish(model, result.iter_journal(), capture.fps, info)
    return TrackSummary(result, time.perf_counter() - started, n_done)


def _describe_keypoints(provider, frames: range) -> dict | None:
    """run.json's ``keypoints``: what the provider says of itself (the capture's files: folder, layout,
    missing files, whether the body was followed), None without one or for one that says nothing."""
    describe = getattr(provider, "describe", None)
    return None if describe is None else describe(frames)


def _check_evidence(capture: Capture, config: TrackerConfig, keypoints, source=None) -> None:
    """Refuse a run whose frame source scores other evidence than ``config`` says (the workers read
    ``config``), or that asks for keypoints no provider gives."""
    if source is not None and (getattr(source, "evidence", config.evidence),
                               getattr(source, "keypoint_weight", config.keypoint_weight),
                               getattr(source, "silhouettes", config.silhouettes)) \
            != (config.evidence, config.keypoint_weight, config.silhouettes):
        raise ValueError("the frame source's evidence, keypoint weight or silhouettes differ from the tracker "
                         "settings'")
    if config.evidence in ("all", "keypoints") and keypoints is None:
        raise HmcpsoError(f"{capture.path}: evidence {config.evidence!r} needs 2D keypoints, and this run has none "
                          "(use --evidence silhouettes or auto)")


def _remember(recent: deque, record: FrameRecord) -> None:
    """Keep ``record`` among the recent frames :func:`reference_cost` reads (normal, finite cost)."""
    if not (record.lost or record.initialised) and np.isfinite(record.cost):
        recent.append(record)

