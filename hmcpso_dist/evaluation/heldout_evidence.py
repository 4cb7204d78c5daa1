"""The held-out-camera check's 2D evidence: keypoint reprojection and learned-mask IoU.

When the capture holds 2D keypoints (``pose/``, :mod:`hmcpso_dist.evidence.capture_keypoints`),
the model's keypoint markers (:data:`~hmcpso_dist.body.markers.KEYPOINT_MARKERS`,
placed on the tracked body by :func:`~hmcpso_dist.body.markers.marker_positions`)
are projected into the camera left out and compared with that camera's
detections of the subject whose confidence is at least :data:`MIN_CONFIDENCE`:
the distance in pixels, per keypoint and frame. When it holds person masks
(``masks/``, :mod:`hmcpso_dist.evidence.masks`), the model's silhouette is
compared with the mask as well as with the tracker's own subtracted silhouette.

The re-track must not see the camera it is scored in: :func:`retrack_keypoints`
gives it the detections of the kept cameras only, and the subject is chosen
among those cameras alone (a held-out camera's detections cannot sway which
person the others' are taken from). Scoring, on the other hand, reads the
subject as the whole capture's detections choose it
(:class:`~hmcpso_dist.evidence.subject_keypoints.SubjectKeypoints` over every camera).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist.body.markers import KEYPOINT_MARKERS, marker_positions
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.capture.camera import Camera

__all__ = ["MIN_CONFIDENCE", "KeypointSubset", "retrack_keypoints", "CaptureEvidence", "keypoint_errors",
           "CameraScores", "reprojection_stats", "worst"]

#: Detections scored: confidence at least this (a detector's guess below it is not evidence).
MIN_CONFIDENCE = 0.5


class KeypointSubset:
    """A capture's detections as some of its cameras saw them (what a held-out re-track reads).

    Parameters
    ----------
    detections : hmcpso_dist.evidence.capture_keypoints.CaptureKeypoints
        Every camera's.
    keep : sequence of int
        Indices of the cameras kept, in the calibration's order.
    """

    def __init__(self, detections, keep: Sequence[int]):
        self._detections = detections
        self.keep = [int(i) for i in keep]
        self.camera_folders = [detections.camera_folders[i] for i in self.keep]

    def frame(self, k: int) -> list[np.ndarray]:
        """Frame ``k``'s detections of the kept cameras: per camera ``(n_people, K, 3)``."""
        every = self._detections.frame(k)
        return [every[i] for i in self.keep]

    def missing_in(self, frames: range) -> list[int]:
        """Per kept camera, how many of ``frames`` have no file."""
        every = self._detections.missing_in(frames)
        return [every[i] for i in self.keep]

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._detections, name)


def retrack_keypoints(capture, keep: Sequence[int], evidence: str):
    """The keypoints provider of a re-track with the cameras ``keep`` only.

    Parameters
    ----------
    capture : hmcpso_dist.capture.reader.Capture
        The whole capture.
    keep : sequence of int
        The cameras the re-track sees.
    evidence : str
        The re-track's ``TrackerConfig.evidence``.

    Returns
    -------
    hmcpso_dist.evidence.subject_keypoints.SubjectKeypoints or None
        ``keypoints_for(k) -> (len(keep), K, 3)``, chosen among the kept cameras'
        detections alone; None for ``silhouettes`` or a capture without ``pose/``
        (as :func:`~hmcpso_dist.evidence.subject_keypoints.open_subject_keypoints`).
    """
    from hmcpso_dist.evidence.capture_keypoints import CaptureKeypoints
    from hmcpso_dist.evidence.subject_keypoints import SubjectKeypoints

    if evidence == "silhouettes":
        return None
    detections = CaptureKeypoints.open(capture.path, [c.name for c in capture.cameras], capture.n_frames)
    if detections is None:
        return None
    return SubjectKeypoints(KeypointSubset(detections, keep), [capture.cameras[i] for i in keep])


class CaptureEvidence:
    """The 2D evidence the check scores against: the subject's keypoints and the person masks.

    Parameters
    ----------
    capture : hmcpso_dist.capture.reader.Capture

    Attributes
    ----------
    keypoints : SubjectKeypoints or None
        Over every camera; None without ``pose/``.
    masks : CaptureMasks or None
        None without ``masks/``.
    """

    def __init__(self, capture):
        from hmcpso_dist.evidence.masks import CaptureMasks
        from hmcpso_dist.evidence.subject_keypoints import open_subject_keypoints

        self.keypoints = open_subject_keypoints(capture, "auto")
        self.masks = CaptureMasks.open(capture.path, [c.name for c in capture.cameras],
                                       [c.size for c in capture.cameras])

    def describe(self) -> dict:
        """What was found, for the report: the folders (None where absent)."""
        return {"keypoints": None if self.keypoints is None else str(self.keypoints.detections.folder),
                "masks": None if self.masks is None else str(self.masks.folder),
                "min_confidence": MIN_CONFIDENCE}

    def frame(self, k: int, n_cams: int) -> tuple[np.ndarray | None, list]:
        """Frame ``k``: the subject's keypoints ``(n_cams, K, 3)`` or None, and per camera a mask or None."""
        # Each camera against its own detector's person, also where the cameras disagree with it.
        points = None if self.keypoints is None else self.keypoints.every_camera_for(k)
        masks = [None] * n_cams if self.masks is None else self.masks.frame(k)
        return points, masks


def keypoint_errors(model: BodyModel, camera: Camera, pose: np.ndarray, detected: np.ndarray | None,
                    min_confidence: float = MIN_CONFIDENCE) -> np.ndarray:
    """Pixel distance of each keypoint marker of ``pose``, projected into ``camera``, to its detection.

    Parameters
    ----------
    model : BodyModel
        The tracked body.
    camera : Camera
    pose : np.ndarray, (n_dof,)
    detected : np.ndarray, (K, 3), or None
        The camera's detections of the subject (x, y px, confidence) in
        :data:`KEYPOINT_MARKERS` order.
    min_confidence : float
        Detections below it are not scored.

    Returns
    -------
    np.ndarray, (K,)
        Pixels; NaN where not scored (no detection, too low a confidence, the
        marker behind the camera).
    """
    out = np.full(len(KEYPOINT_MARKERS), np.nan)
    if detected is None:
        return out
    detected = np.asarray(detected, dtype=np.float64)
    markers = marker_positions(model, np.asarray(pose, dtype=np.float64)[None], "keypoints")[0]
    uv, depth = camera.project(markers)
    scored = (detected[:, 2] >= min_confidence) & np.isfinite(detected[:, :2]).all(axis=1) & (depth > 0)
    out[scored] = np.linalg.norm(uv[scored] - detected[scored, :2], axis=1)
    return out


@dataclass
class CameraScores:
    """One held-out camera's figures per frame: the RESULT's model (``seen``) and the re-track's (``held``)."""

    seen_iou: list[float] = field(default_factory=list)
    held_iou: list[float] = field(default_factory=list)
    seen_mask_iou: list[float] = field(default_factory=list)
    held_mask_iou: list[float] = field(default_factory=list)
    seen_px: list[np.ndarray] = field(default_factory=list)
    held_px: list[np.ndarray] = field(default_factory=list)


def _figure(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None


def reprojection_stats(errors: Sequence[np.ndarray], per_keypoint: bool = True) -> dict:
    """Summary of per-frame keypoint errors.

    Parameters
    ----------
    errors : sequence of np.ndarray, each (K,)
        Per frame, :func:`keypoint_errors`.
    per_keypoint : bool
        Also the figures of each keypoint.

    Returns
    -------
    dict
        ``median``, ``p90``, ``mean`` (px; None when nothing was scored) over
        every scored keypoint of every frame, ``points`` (how many), ``frames``
        (frames with at least one), ``per_frame_median``; with ``per_keypoint``
        a ``per_keypoint`` table ``name -> {median, p90, points}``.
    """
    table = np.stack(errors) if len(errors) else np.empty((0, len(KEYPOINT_MARKERS)))
    scored = table[np.isfinite(table)]
    out = {"median": _figure(scored, 50), "p90": _figure(scored, 90),
           "mean": float(scored.mean()) if scored.size else None, "points": int(scored.size),
           "frames": int(np.isfinite(table).any(axis=1).sum()),
           "per_frame_median": [None if not np.isfinite(row).any() else float(np.median(row[np.isfinite(row)]))
                                for row in table]}
    if per_keypoint:
        out["per_keypoint"] = {}
        for k, name in enumerate(KEYPOINT_MARKERS):
            column = table[:, k][np.isfinite(table[:, k])]
            out["per_keypoint"][name] = {"median": _figure(column, 50), "p90": _figure(column, 90),
                                         "points": int(column.size)}
    return out


def worst(values: Sequence[float | None], highest: bool) -> float | None:
    """The worst camera's figure: the highest (an error) or the lowest (an IoU), None where none."""
    known = [v for v in values if v is not None and math.isfinite(v)]
    if not known:
        return None
    return max(known) if highest else min(known)
