"""Where a detector's keypoints sit on this body: definition offsets estimated over the calibration window.

A detector's hip point is not the hip joint centre: MediaPipe's hips, for one,
sit lower and closer together than another detector's on the same images
(docs/body.md, "Keypoint definitions"). The keypoint term compares each
detection with a point of the body, so a point of the wrong definition pulls
the joint to where the detector puts its point, against the silhouettes.

:func:`estimate_keypoint_offsets` measures the definitions on the recording
itself: the calibration window is tracked with the run's own evidence
(:func:`~hmcpso_dist.bodyfit.key_frames.track_window`), and each keypoint's offset is the median, over the
frames where it was triangulated, of the detection's 3D point less the body's
point, in the frame of the joint that point hangs off (the keypoint term's
anchor, :func:`~hmcpso_dist.likelihood.keypoint_term.keypoint_anchors`). The
median is robust to the frames where a detection slipped; an offset longer
than :data:`~hmcpso_dist.body.shape.MAX_KEYPOINT_OFFSET_M` is left out (a
wrong detection or a lost track, not a definition). The body then carries
them (``BODY.toml``'s ``[keypoint_offsets]``) and the keypoint term expects
each detection at its offset point, while the body's joints, and the markers
written to ``joints.trc``, stay where the body and the silhouettes put them.

The window is tracked once with the body as it is; the poses then balance the
silhouettes against detections of the old definition, so an offset is
measured only in part where the keypoints won that balance. Measured on the
real balancing capture, the effect is in docs/body.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from hmcpso_dist.body.layouts import layout_by_name
from hmcpso_dist.body.markers import KEYPOINT_MARKERS
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.body.shape import MAX_KEYPOINT_OFFSET_M, BodySpec
from hmcpso_dist.bodyfit.key_frames import track_window
from hmcpso_dist.bodyfit.keypoint_body import MIN_FRAMES
from hmcpso_dist.bodyfit.settings import ShapeFitSettings
from hmcpso_dist.likelihood.keypoint_term import keypoint_anchors, keypoint_points

__all__ = ["keypoint_offsets_from_poses", "estimate_keypoint_offsets"]


def keypoint_offsets_from_poses(model: BodyModel, poses: np.ndarray, points: np.ndarray,
                                min_frames: int = MIN_FRAMES) -> dict[str, list[float]]:
    """Each keypoint's median offset from ``model``'s point, in its anchor joint's frame.

    Parameters
    ----------
    model : BodyModel
        The tracked body; its own offsets, if any, are where the measurement starts from.
    poses : np.ndarray, (n_frames, n_dof)
        The tracked poses of the frames.
    points : np.ndarray, (n_frames, K, 3)
        The subject's keypoints triangulated in the same frames, world metres, NaN where not.
    min_frames : int
        A keypoint triangulated in fewer frames gets no offset.

    Returns
    -------
    dict
        Keypoint name -> ``[x, y, z]`` m (the body's offset plus the median residual), for the
        keypoints seen often enough whose offset is within ``MAX_KEYPOINT_OFFSET_M``.
    """
    joint, local = keypoint_anchors(model)
    poses = np.asarray(poses, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    predicted = keypoint_points(model, joint, local, poses)  # (n, K, 3)
    rotations = model.forward(poses).joint_rotations[:, joint]  # (n, K, 3, 3) joint frame -> world
    residual = np.einsum("nkji,nkj->nki", rotations, points - predicted)  # in the joint's frame
    offsets = {}
    for k, name in enumerate(KEYPOINT_MARKERS):
        seen = np.isfinite(residual[:, k]).all(axis=1)
        if seen.sum() < min_frames:
            continue
        base = np.asarray(model.keypoint_offsets.get(name, (0.0, 0.0, 0.0)))
        offset = base + np.median(residual[seen, k], axis=0)
        if np.linalg.norm(offset) <= MAX_KEYPOINT_OFFSET_M:
            offsets[name] = [float(x) for x in offset]
    return offsets


def estimate_keypoint_offsets(capture, config, body: BodySpec, keypoints, frames: range,
                              settings: ShapeFitSettings, start_pose: np.ndarray | None = None,
                              say: Callable[[str], None] = lambda message: None, runner=None
                              ) -> tuple[BodySpec, dict]:
    """``body`` with the keypoint definition offsets measured over the calibration window.

    Parameters
    ----------
    capture : Capture
    config : TrackerConfig
        The run's (its evidence must read keypoints for the window's poses to follow them).
    body : BodySpec
        The body the run tracks with.
    keypoints : SubjectKeypoints
    frames : range
        The frames to track; the window is ``settings.window_of(frames)``.
    settings : ShapeFitSettings
    start_pose : np.ndarray, (n_dof,), optional
        The first frame's pose from the calibration, where it ran.
    runner : optional
        Who runs the window's stages (:func:`~hmcpso_dist.bodyfit.key_frames.track_window`; the
        master's ``DistributedRunner``, its workers welcomed with ``body`` and ``config``); the
        same poses either way.

    Returns
    -------
    body : BodySpec
        ``body`` with ``keypoint_offsets``.
    record : dict
        For run.json: frames, the offsets (m), the seconds, who tracked the window (``tracked_by``).
    """
    from hmcpso_dist.evidence.subject_keypoints import triangulate_subject

    started = time.perf_counter()
    window = settings.window_of(frames)
    say(f"keypoint definitions: following {len(window)} frames")
    model = body.model(layout_by_name(capture.model_name))
    poses = track_window(capture, config, model, window, keypoints=keypoints, start_pose=start_pose,
                         runner=runner).poses
    offsets = keypoint_offsets_from_poses(model, poses, triangulate_subject(keypoints, window))
    fitted = BodySpec(body.height, body.segments, body.source, offsets)
    return fitted, {"frames": len(window), "offsets_m": offsets, "seconds": time.perf_counter() - started,
                    "tracked_by": runner.description if runner is not None else "in-process"}
