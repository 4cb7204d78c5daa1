"""The subject's 2D keypoints in each frame, for the likelihood, and a start pose from them.

A capture's detections (:class:`~hmcpso_dist.evidence.capture_keypoints.CaptureKeypoints`)
hold everyone each camera saw. The tracker fits one person, so every frame is
reduced to one ``(n_cams, K, 3)`` array, per camera one person or none:

* with ``follow_body`` (the default; ``--no-follow-subject`` turns it off), once the tracker has a pose of
  the frame before (:meth:`SubjectKeypoints.observe`), the person whose
  keypoints lie nearest the tracked body's keypoint markers projected into
  that camera, if within :data:`GATE_FRACTION` of the image diagonal (median
  over the keypoints), else nobody: a detector that sees one
  person an image (MediaPipe Pose) gives the other walker's keypoints when that
  one is the plainer, and they must not pull the subject. Where no camera's
  detection passes, the tracked body is more likely lost than every camera
  wrong, and the choice falls back to the next rule;
* otherwise (at the first frame, when nothing passed, or without ``follow_body``) the combination most
  consistent across the cameras (:func:`~hmcpso_dist.evidence.triangulation.associate`,
  as Pose2Sim's person association does), in which a camera that saw only someone
  else gives nobody.

Both runtimes, and a resumed run, tell the provider the same finished poses in
the same order before each frame's keypoints are asked for, so a frame's
evidence is the same whichever process builds it.

Following the body is the default: a render with a second walker crossing
the subject gave 42.3 mm following the body and 50.9 mm without
(docs/keypoints.md, "A second person in view"; 141 and 116 mm before a camera
that disagrees could give nobody), and the real balancing capture and a
render with one person gave the same poses, byte for byte, either way. The gate
takes a camera's view with its labels as given or left/right swapped, as the
keypoint term does (without that, following cost the real capture 0.9 mm).

:func:`start_pose_from_keypoints` triangulates one frame's keypoints and fits
the body's pose to them (:func:`~hmcpso_dist.body.marker_fit.poses_from_keypoints`):
a start for the search at the first frame and after a loss that costs no
image evaluation (docs/method.md, "Initialisation from keypoints").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmcpso_dist.body.marker_fit import poses_from_keypoints
from hmcpso_dist.body.markers import KEYPOINT_MARKERS, marker_positions
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.capture.camera import Camera
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.evidence.capture_keypoints import CaptureKeypoints
from hmcpso_dist.evidence.triangulation import associate, person_distances_px, triangulate_points

__all__ = ["SubjectKeypoints", "open_subject_keypoints", "triangulate_subject", "start_pose_from_keypoints",
           "MIN_START_KEYPOINTS"]

#: Fewest keypoints triangulated in a frame for a start pose to be fitted to them.
MIN_START_KEYPOINTS = 8
#: A camera's person is the subject only within this fraction of the image diagonal of the tracked
#: body's projected keypoints (median over the keypoints seen): about 0.6 m beside the subject at
#: 3.5 m from a HumanEva-like camera, far more than a tracked body is off or moves in a frame.
GATE_FRACTION = 0.1
#: Keypoints below this confidence do not count towards a person's distance from the tracked body.
GATE_MIN_CONFIDENCE = 0.3


class SubjectKeypoints:
    """``keypoints_for(frame)``: the subject's detections in every camera, ``(n_cams, K, 3)``.

    Parameters
    ----------
    detections : CaptureKeypoints
        The capture's keypoint files.
    cameras : sequence of Camera
        The capture's cameras, in the order of ``detections``' folders.
    follow_body : bool
        Pick each camera's person by the tracked body of the frame before (module docstring; the default).

    Attributes
    ----------
    frames_with_keypoints : int
        Frames asked for in which some camera had a detection.
    """

    def __init__(self, detections: CaptureKeypoints, cameras: Sequence[Camera], follow_body: bool = True):
        self.detections = detections
        self.cameras = list(cameras)
        self.follow_body = follow_body
        self.frames_with_keypoints = 0
        self.frames_gated = 0
        self._tracked: tuple[int, np.ndarray] | None = None  # (frame, (K, 3) keypoint markers)

    def observe(self, frame: int, pose: np.ndarray, model: BodyModel) -> None:
        """A finished frame's pose: with ``follow_body``, the next frame's people are gated by this body."""
        if not self.follow_body:
            return
        self._tracked = (int(frame), marker_positions(model, np.asarray(pose, dtype=np.float64)[None], "keypoints")[0])

    def _gated_choice(self, frame: int, people: list[np.ndarray]) -> list[int | None] | None:
        """Per camera the person nearest the tracked body of ``frame - 1`` within the gate; None without one."""
        if self._tracked is None or self._tracked[0] != frame - 1:
            return None
        points = self._tracked[1]
        choice: list[int | None] = []
        for camera, group in zip(self.cameras, people):
            if group.shape[0] == 0:
                choice.append(None)
                continue
            uv, _ = camera.project(points)
            median = person_distances_px(group, uv, GATE_MIN_CONFIDENCE)
            best = int(np.argmin(median))
            gate = GATE_FRACTION * float(np.hypot(*camera.size))
            choice.append(best if median[best] <= gate else None)
        return choice if any(c is not None for c in choice) else None

    def describe(self, frames: range | None = None) -> dict:
        """run.json's ``keypoints``: the folder, the layout, the files missing per camera (over
        ``frames``, default the capture's), whether the body was followed and in how many frames."""
        missing = self.detections.missing if frames is None else self.detections.missing_in(frames)
        layout = self.detections.layout
        return {"folder": str(self.detections.folder), "layout": None if layout is None else layout.name,
                "missing_files": {camera.name: int(n) for camera, n in zip(self.cameras, missing)},
                "follow_subject": self.follow_body, "frames_gated": self.frames_gated}

    def keypoints_for(self, frame: int) -> np.ndarray | None:
        """The subject's keypoints of ``frame``: x, y (px), confidence; confidence 0 where not seen.

        Returns
        -------
        np.ndarray, (n_cams, K, 3), or None
            None when no camera has a detection of this frame.
        """
        chosen = self._subject(frame)
        return None if chosen is None else chosen[0]

    def every_camera_for(self, frame: int) -> np.ndarray | None:
        """:meth:`keypoints_for`, and where it left a camera out that saw someone, that camera's
        likeliest person (its confidences' sum): what a camera's detector gave, for a check that
        scores each camera against its own detections (the held-out camera).

        Returns
        -------
        np.ndarray, (n_cams, K, 3), or None
        """
        chosen = self._subject(frame)
        if chosen is None:
            return None
        out, people = chosen
        for c, group in enumerate(people):
            if group.shape[0] and not (out[c, :, 2] > 0).any():
                likeliest = int(np.argmax(np.nansum(np.where(group[..., 2] > 0, group[..., 2], 0.0), axis=1)))
                out[c] = _as_evidence(group[likeliest][None])[0]
        return out

    def _subject(self, frame: int) -> tuple[np.ndarray, list[np.ndarray]] | None:
        """``(keypoints_for(frame), the frame's detections per camera)``, the files read once; None
        when no camera has a detection."""
        people = self.detections.frame(frame)
        if all(group.shape[0] == 0 for group in people):
            return None
        choice = self._gated_choice(frame, people)
        if choice is None:
            choice, _ = associate(self.cameras, people)
        else:
            self.frames_gated += 1
        out = np.zeros((len(self.cameras), len(KEYPOINT_MARKERS), 3))
        for c, person in enumerate(choice):
            if person is not None:
                out[c] = people[c][person]
        self.frames_with_keypoints += 1
        return _as_evidence(out), people


def _as_evidence(people: np.ndarray) -> np.ndarray:
    """``(..., K, 3)`` detections with confidence 0 where a position is not finite, and x = y = 0 there."""
    out = np.array(people, dtype=np.float64)
    out[..., 2] = np.where(np.isfinite(out[..., :2]).all(axis=-1), np.nan_to_num(out[..., 2]), 0.0)
    out[..., :2] = np.where(out[..., 2:] > 0, out[..., :2], 0.0)
    return out


def open_subject_keypoints(capture, evidence: str = "auto", follow_body: bool = True) -> SubjectKeypoints | None:
    """The subject keypoints of an open :class:`~hmcpso_dist.capture.reader.Capture` for a run of ``evidence``.

    None for ``silhouettes`` (the paper's likelihood reads no keypoints), or
    when the capture has no ``pose/`` (or ``pose-sync/``) folder.
    """
    if evidence == "silhouettes":
        return None
    detections = CaptureKeypoints.open(capture.path, [c.name for c in capture.cameras], capture.n_frames)
    return None if detections is None else SubjectKeypoints(detections, capture.cameras, follow_body)


def _triangulated(cameras: Sequence[Camera], keypoints: np.ndarray) -> np.ndarray:
    """``(..., n_cams, K, 3)`` subject keypoints -> ``(..., K, 3)`` world points, NaN where not triangulated."""
    seen = np.where(keypoints[..., 2:] > 0, keypoints, np.nan)
    lead = seen.shape[:-3]
    flat = np.moveaxis(seen, -3, -2).reshape(-1, len(cameras), 3)
    return triangulate_points(cameras, flat).points.reshape(*lead, seen.shape[-2], 3)


def triangulate_subject(subject: SubjectKeypoints, frames: Sequence[int]) -> np.ndarray:
    """The subject's keypoints triangulated over ``frames`` (a frame without detections: all NaN).

    Returns
    -------
    np.ndarray, (len(frames), K, 3)
        World metres.
    """
    empty = np.zeros((len(subject.cameras), len(KEYPOINT_MARKERS), 3))
    stacked = np.stack([k if (k := subject.keypoints_for(f)) is not None else empty for f in frames])
    return _triangulated(subject.cameras, stacked)


def start_pose_from_keypoints(model: BodyModel, cameras: Sequence[Camera], keypoints: np.ndarray | None
                              ) -> np.ndarray | None:
    """The body's pose fitted to one frame's triangulated keypoints, or None if too few were seen.

    Parameters
    ----------
    model : BodyModel
        The tracked body.
    cameras : sequence of Camera
        ``n_cams`` cameras.
    keypoints : np.ndarray, (n_cams, K, 3), or None
        The frame's subject keypoints (:meth:`SubjectKeypoints.keypoints_for`).

    Returns
    -------
    np.ndarray, (n_dof,), or None
        Within the joint limits; None when fewer than :data:`MIN_START_KEYPOINTS`
        keypoints triangulate.
    """
    if keypoints is None:
        return None
    points = _triangulated(cameras, keypoints)
    if np.isfinite(points).all(axis=1).sum() < MIN_START_KEYPOINTS:
        return None
    try:
        return poses_from_keypoints(model, points[None])[0]
    except HmcpsoError:  # no hips and no shoulders among the points
        return None
