"""The calibration's key frames: follow a window of the capture, then pick the frames where the joints bend.

Steps 1-2 of the shape calibration (:mod:`hmcpso_dist.bodyfit.shape_fit`, docs/body.md):
track the first ``window`` frames with the starting body, then choose
``key_frames`` of them by farthest-point sampling of their joint angles, leaving
out frames whose cost says the track was lost, so that every joint is seen bent
and straight.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hmcpso_dist._util.interrupts import raise_if_pending
from hmcpso_dist.body.layouts import layout_by_name
from hmcpso_dist.trackers.loop import FrameSource, LocalRunner, reference_cost, search_frame, source_options

if TYPE_CHECKING:
    from hmcpso_dist.body.shape import BodySpec
    from hmcpso_dist.bodyfit.settings import ShapeFitSettings

__all__ = ["KeyFrames", "WindowTrack", "choose_key_frames", "follow_window", "track_window"]

# The limb and trunk angles whose spread makes a frame informative (not the root).
_ANGLE_PREFIXES = ("torso_", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_hip", "r_hip", "l_knee", "r_knee")


def choose_key_frames(poses: np.ndarray, costs: np.ndarray, dof_names, n: int) -> np.ndarray:
    """Frames spread over the joint-angle space (farthest-point sampling).

    Parameters
    ----------
    poses : np.ndarray, (n_frames, n_dof)
    costs : np.ndarray, (n_frames,)
        Frames costing over 1.5 times the median are not chosen (a lost track).
    dof_names : sequence of str
    n : int

    Returns
    -------
    np.ndarray, (min(n, usable),) int
        Row indices into ``poses``, in ascending order. Row 0 is always among
        them: the track starts from its calibrated pose (``shape_fit.ShapeFit.first_pose``).
    """
    costs = np.asarray(costs, dtype=np.float64)
    usable = np.union1d([0], np.flatnonzero(costs <= 1.5 * np.median(costs)))
    cols = [i for i, name in enumerate(dof_names) if name.startswith(_ANGLE_PREFIXES)]
    angles = np.asarray(poses, dtype=np.float64)[usable][:, cols]
    # Start from the first frame; then always the frame farthest from those chosen.
    chosen = [0]
    distance = np.linalg.norm(angles - angles[0], axis=1)
    while len(chosen) < min(n, len(usable)):
        k = int(np.argmax(distance))
        chosen.append(k)
        distance = np.minimum(distance, np.linalg.norm(angles - angles[k], axis=1))
    return np.sort(usable[chosen])


@dataclass
class KeyFrames:
    """The key frames a shape is fitted on.

    Attributes
    ----------
    frames : list[int]
        Capture frame indices.
    poses : np.ndarray, (n_key, n_dof)
        Their poses from the follow pass.
    maps : list of FrameMaps
        Their likelihood maps.
    evaluations : int
        What the follow pass cost.
    """

    frames: list[int]
    poses: np.ndarray
    maps: list
    evaluations: int


def follow_window(capture, config, start: BodySpec, frames: range, settings: ShapeFitSettings,
                  say: Callable[[str], None] = lambda message: None, runner=None) -> KeyFrames:
    """Track the calibration window with ``start`` and choose its key frames (steps 1-2).

    ``runner``: who runs the stages (:func:`track_window`); the master's runs them on its workers.
    """
    layout = layout_by_name(capture.model_name)
    window = settings.followed_of(frames)
    say(f"calibration: following {len(window)} frames with the starting body")
    followed = track_window(capture, config, start.model(layout), window, keep_maps=True, runner=runner)
    rows = choose_key_frames(followed.poses, followed.costs, layout.dof_names, settings.key_frames)
    say(f"calibration: key frames {[window[r] for r in rows]}")
    return KeyFrames([window[r] for r in rows], followed.poses[rows], [followed.maps[r] for r in rows],
                     followed.evaluations)


@dataclass
class WindowTrack:
    """A window of frames tracked in one process (:func:`track_window`).

    Attributes
    ----------
    poses : np.ndarray, (n_frames, n_dof)
    costs : np.ndarray, (n_frames,)
    maps : list
        Each frame's FrameMaps (empty unless asked to keep them).
    evaluations : int
    """

    poses: np.ndarray
    costs: np.ndarray
    maps: list
    evaluations: int


def track_window(capture, config, model, window: range, *, keypoints=None, start_pose: np.ndarray | None = None,
                 keep_maps: bool = False, runner=None) -> WindowTrack:
    """Track ``window`` with ``model``, from ``start_pose`` (None: initialised as usual).

    Without ``keypoints`` the frames are scored by the silhouettes alone, as the shape calibration
    scores them; with a keypoints provider, by ``config``'s evidence and keypoint weight. The maps
    are built in this process; the stages are run by ``runner`` (default: a ``LocalRunner`` of the
    seed; the master passes its ``DistributedRunner``, whose workers must then score the same
    evidence, and gets the same poses).
    """
    options = source_options(config, keypoints)
    if keypoints is None:
        options["evidence"] = "silhouettes"  # (the weight then counts for nothing)
    source = FrameSource(capture, model, config.fitness, **options, ahead_of=window)
    runner = runner if runner is not None else LocalRunner(config.seed)
    poses, costs, maps, records = [], [], [], []
    evaluations = 0
    pose = start_pose
    try:
        for k in window:
            raise_if_pending()  # a stop signal whose exception a C callback swallowed (hmcpso_dist._util.interrupts)
            prepared = source.prepare(k)
            runner.begin_frame(k, prepared.maps, prepared.fitness)
            outcome = search_frame(config, model, capture.cameras, prepared, pose, runner,
                                   reference_cost(records, config.lost_history))
            runner.end_frame(k)
            pose = model.wrap_yaw(outcome.pose[None])[0]
            source.observe(k, pose)
            records.append(_Cost(outcome.cost, outcome.lost, outcome.initialised))
            evaluations += outcome.evaluations
            poses.append(pose)
            costs.append(outcome.cost)
            if keep_maps:  # the frame's maps as built (a FitnessMaps is derived from them exactly)
                maps.append(prepared.maps)
    finally:
        source.close()
    return WindowTrack(np.array(poses), np.array(costs), maps, evaluations)


@dataclass
class _Cost:
    """The part of a frame record that the lost-track rule reads."""

    cost: float
    lost: bool
    initialised: bool
