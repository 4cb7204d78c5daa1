"""Triangulating 2D keypoints over calibrated cameras: the users' alternative to tracking.

As Pose2Sim's triangulation does, for each keypoint of each frame:

1. the detections are undistorted with each camera's calibration into
   normalised image coordinates (``cv2.undistortPoints``);
2. a direct linear transform (DLT) solves for the 3D point, each camera's two
   rows weighted by the detection's confidence; a detection below
   :data:`MIN_CONFIDENCE` is not used;
3. the point is projected back into the cameras used (with distortion) and its
   mean reprojection error taken, in px; while that is above
   :data:`REPROJECTION_THRESHOLD_PX` and more than :data:`MIN_CAMERAS` cameras
   remain, the camera whose removal gives the lowest error is dropped;
4. a point that does not come under the threshold, or has fewer than
   :data:`MIN_CAMERAS` cameras, is missing (NaN).

Steps 1-4 run at once for every keypoint of every frame given (the DLT is a
batched SVD).

The subject is chosen per frame as Pose2Sim's person association does
(:func:`associate`): every combination of one person per camera is
triangulated, and the combination most consistent across the cameras (lowest
median reprojection error) is the subject; where several combinations are
consistent (two people in full view), the one nearest the subject's previous
position is kept, so that the track does not jump to the other person. A
camera may also give nobody to the combination: a detector that finds one
person an image (MediaPipe Pose) gives the other person where that one is the
plainer, and such a camera then disagrees with the rest. Among the consistent
combinations the one with the most cameras wins, then the lowest error; a
camera so left out gets its person back if that person lies near the points
the others agree on (a noisy view of the subject, not someone else). When no
combination is consistent, every camera's likeliest person is taken as it is.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from hmcpso_dist.body.markers import KEYPOINT_MIRROR
from hmcpso_dist.capture.camera import Camera

__all__ = [
    "MIN_CAMERAS",
    "MIN_CONFIDENCE",
    "REPROJECTION_THRESHOLD_PX",
    "CaptureTriangulation",
    "Triangulated",
    "associate",
    "person_distances_px",
    "triangulate_frames",
    "triangulate_points",
    "undistort",
    "weighted_dlt",
]

REPROJECTION_THRESHOLD_PX = 15.0
"""Largest mean reprojection error (px) of a kept point; Pose2Sim's default."""
MIN_CAMERAS = 2
"""Fewest cameras a point is triangulated from."""
MIN_CONFIDENCE = 0.3
"""Detections less confident than this are not used (Pose2Sim's default likelihood threshold)."""
MAX_PEOPLE_PER_CAMERA = 4
#: Most combinations of people (one or nobody per camera) :func:`associate` weighs; beyond it,
#: every camera that saw someone keeps one of its people.
MAX_COMBINATIONS = 4096
#: A camera's person further than this fraction of the image diagonal from the subject the other
#: cameras agree on (median over keypoints) is someone else: 96 px at 1088x1920, 41 px at 656x490,
#: about 0.25 m at 4 m from a HumanEva-like camera.
OTHER_PERSON_FRACTION = 0.05
#: Consistent combinations whose points lie within this of the nearest one to the subject's last
#: position (mean over keypoints, m) are the same person seen by other cameras.
SAME_PERSON_M = 0.1
"""Association tries the most confident this many people of each camera (bounds the combinations)."""


def undistort(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates to normalised, undistorted image coordinates.

    Parameters
    ----------
    camera : Camera
    uv : np.ndarray
        ``(..., 2)`` px; NaN stays NaN.

    Returns
    -------
    np.ndarray
        ``(..., 2)``: ``(X_c / Z_c, Y_c / Z_c)`` of the ray through each pixel.
    """
    uv = np.asarray(uv, dtype=np.float64)
    flat = uv.reshape(-1, 2)
    out = np.full(flat.shape, np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        out[ok] = cv2.undistortPoints(flat[ok].reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    return out.reshape(uv.shape)


def weighted_dlt(projections: np.ndarray, xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Confidence-weighted DLT of many points at once.

    Parameters
    ----------
    projections : np.ndarray
        ``(C, 3, 4)`` camera matrices in normalised coordinates, ``[R | t]``.
    xy : np.ndarray
        ``(N, C, 2)`` normalised image coordinates (any value where the weight is 0).
    weights : np.ndarray
        ``(N, C)`` >= 0; a camera with weight 0 does not take part.

    Returns
    -------
    np.ndarray
        ``(N, 3)`` world points; NaN where fewer than two cameras have weight.
    """
    xy = np.where(np.isfinite(xy), xy, 0.0)
    w = np.where(np.isfinite(weights), weights, 0.0)[..., None]  # (N, C, 1)
    p1, p2, p3 = projections[:, 0], projections[:, 1], projections[:, 2]  # (C, 4)
    rows_x = w * (xy[..., 0:1] * p3 - p1)  # (N, C, 4)
    rows_y = w * (xy[..., 1:2] * p3 - p2)
    a = np.concatenate([rows_x, rows_y], axis=1)  # (N, 2C, 4)
    _, _, vh = np.linalg.svd(a)
    h = vh[:, -1]  # (N, 4)
    with np.errstate(divide="ignore", invalid="ignore"):
        points = h[:, :3] / h[:, 3:4]
    points[(w[..., 0] > 0).sum(axis=1) < 2] = np.nan
    return points


def _reprojection_px(cameras: Sequence[Camera], points: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``(N, C)`` distance (px) between each point's projection and the detection (inf behind a camera)."""
    err = np.empty(uv.shape[:2])
    for c, camera in enumerate(cameras):
        proj, depth = camera.project(np.where(np.isfinite(points), points, 0.0))
        e = np.linalg.norm(proj - uv[:, c], axis=1)
        err[:, c] = np.where(depth > 0, e, np.inf)
    err[~np.isfinite(points).all(axis=1)] = np.inf
    return err


def _mean_error(err: np.ndarray, used: np.ndarray) -> np.ndarray:
    n = used.sum(axis=-1)
    with np.errstate(invalid="ignore"):
        total = np.where(used, err, 0.0).sum(axis=-1)
    return np.where(n > 0, total / np.maximum(n, 1), np.inf)


@dataclass
class Triangulated:
    """Triangulated points and how they were got.

    Attributes
    ----------
    points : np.ndarray
        ``(N, 3)`` world points, metres; NaN where missing.
    error_px : np.ndarray
        ``(N,)`` mean reprojection error over the cameras used (NaN where missing).
    used : np.ndarray
        ``(N, C)`` bool: the cameras each kept point was triangulated from.
    """

    points: np.ndarray
    error_px: np.ndarray
    used: np.ndarray


def triangulate_points(cameras: Sequence[Camera], detections: np.ndarray, *,
                       threshold_px: float = REPROJECTION_THRESHOLD_PX, min_cameras: int = MIN_CAMERAS,
                       min_confidence: float = MIN_CONFIDENCE) -> Triangulated:
    """Robust confidence-weighted triangulation of many points (module docstring, steps 1-4).

    Parameters
    ----------
    cameras : sequence of Camera
        ``C`` calibrated cameras.
    detections : np.ndarray
        ``(N, C, 3)``: per point and camera x, y (px), confidence; NaN or
        confidence below ``min_confidence``: not seen.
    threshold_px : float
        Largest mean reprojection error of a kept point.
    min_cameras : int
        Fewest cameras a point is kept from (>= 2).
    min_confidence : float
        Detections below it are not used.

    Returns
    -------
    Triangulated
    """
    detections = np.asarray(detections, dtype=np.float64)
    n, n_cams = detections.shape[:2]
    uv = detections[..., :2]
    conf = np.where(np.isfinite(detections[..., 2]), detections[..., 2], 0.0)
    used = (conf >= min_confidence) & np.isfinite(uv).all(axis=2)
    xy = np.stack([undistort(camera, uv[:, c]) for c, camera in enumerate(cameras)], axis=1)
    projections = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cameras])

    def solve(mask):
        pts = weighted_dlt(projections, xy, np.where(mask, conf, 0.0))
        return pts, _mean_error(_reprojection_px(cameras, pts, uv), mask)

    points, error = solve(used)
    for _ in range(n_cams):
        todo = (error > threshold_px) & (used.sum(axis=1) > min_cameras)
        if not todo.any():
            break
        idx = np.flatnonzero(todo)
        best_err = np.full(idx.size, np.inf)
        best_cam = np.full(idx.size, -1)
        best_pts = np.full((idx.size, 3), np.nan)
        sub_uv, sub_xy, sub_conf = uv[idx], xy[idx], conf[idx]
        for c in range(n_cams):
            mask = used[idx].copy()
            can = mask[:, c].copy()
            mask[:, c] = False
            pts = weighted_dlt(projections, sub_xy, np.where(mask, sub_conf, 0.0))
            err = _mean_error(_reprojection_px(cameras, pts, sub_uv), mask)
            better = can & (err < best_err)
            best_err[better], best_cam[better], best_pts[better] = err[better], c, pts[better]
        ok = best_cam >= 0
        used[idx[ok], best_cam[ok]] = False
        points[idx[ok]], error[idx[ok]] = best_pts[ok], best_err[ok]
    bad = ~(error <= threshold_px) | (used.sum(axis=1) < min_cameras)
    points[bad] = np.nan
    error = np.where(bad, np.nan, error)
    used[bad] = False
    return Triangulated(points, error, used)


def associate(cameras: Sequence[Camera], people: Sequence[np.ndarray], previous: np.ndarray | None = None, *,
              threshold_px: float = REPROJECTION_THRESHOLD_PX,
              min_confidence: float = MIN_CONFIDENCE) -> tuple[list[int | None], np.ndarray]:
    """Which detected person is the subject in each camera, for one frame.

    Parameters
    ----------
    cameras : sequence of Camera
        ``C`` cameras.
    people : sequence of np.ndarray
        Per camera ``(n_people, K, 3)`` detections (x, y px, confidence).
    previous : np.ndarray, optional
        ``(K, 3)`` the subject's last triangulated keypoints (NaN allowed): among
        consistent combinations, the nearest to it wins.
    threshold_px, min_confidence : float
        As :func:`triangulate_points`.

    Returns
    -------
    choice : list of (int or None)
        Per camera the chosen person's index; None where the camera saw nobody,
        or only people further than :data:`OTHER_PERSON_FRACTION` of its diagonal
        from the subject the other cameras agree on.
    points : np.ndarray
        ``(K, 3)`` the chosen combination's plain (not robust) triangulation, NaN
        where not found; all NaN when fewer than two cameras saw anyone.
    """
    seen = [group.shape[0] > 0 for group in people]
    candidates = []
    for group in people:
        if group.shape[0] == 0:
            candidates.append([None])
            continue
        score = np.where(group[..., 2] >= min_confidence, group[..., 2], 0.0).sum(axis=1)
        candidates.append([int(i) for i in np.argsort(-score, kind="stable")[:MAX_PEOPLE_PER_CAMERA]])
    # A camera may also have seen only someone else (a detector that finds one person an image
    # gives the plainer one): its detection can be left out, while the combinations stay few.
    if np.prod([len(c) + 1 for c, s in zip(candidates, seen) if s]) <= MAX_COMBINATIONS:
        candidates = [c + [None] if s else c for c, s in zip(candidates, seen)]
    combos = [combo for combo in itertools.product(*candidates) if sum(p is not None for p in combo) >= 2]
    full = [all(p is not None for p, s in zip(combo, seen) if s) for combo in combos]
    n_kp = people[0].shape[1]
    if not combos:  # fewer than two cameras saw anyone: nothing to check
        return [0 if s else None for s in seen], np.full((n_kp, 3), np.nan)
    stacked = np.full((len(combos), len(cameras), n_kp, 3), np.nan)
    for i, combo in enumerate(combos):
        for c, person in enumerate(combo):
            if person is not None:
                stacked[i, c] = people[c][person]
    flat = stacked.transpose(0, 2, 1, 3).reshape(-1, len(cameras), 3)  # (combos * K, C, 3)
    uv, conf = flat[..., :2], np.nan_to_num(flat[..., 2])
    used = (conf >= min_confidence) & np.isfinite(uv).all(axis=2)
    xy = np.stack([undistort(camera, uv[:, c]) for c, camera in enumerate(cameras)], axis=1)
    projections = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cameras])
    pts = weighted_dlt(projections, xy, np.where(used, conf, 0.0))
    err = _mean_error(_reprojection_px(cameras, pts, uv), used).reshape(len(combos), n_kp)
    err = np.where(used.reshape(len(combos), n_kp, -1).sum(axis=2) >= 2, err, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a combination with no point seen twice
        score = np.nanmedian(err, axis=1)
    score = np.where(np.isfinite(score), score, np.inf)
    pts = pts.reshape(len(combos), n_kp, 3)
    n_used = np.array([sum(p is not None for p in combo) for combo in combos])
    consistent = np.flatnonzero(score <= threshold_px)
    if consistent.size == 0:  # nobody is consistent: every camera's likeliest person, as they are
        best = min(np.flatnonzero(full), key=lambda i: score[i])
    else:
        if previous is not None and np.isfinite(previous).any():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                distance = np.nanmean(np.linalg.norm(pts[consistent] - previous[None], axis=2), axis=1)
            distance = np.where(np.isfinite(distance), distance, np.inf)
            if np.isfinite(distance).any():  # the subject is the consistent person nearest where it was
                consistent = consistent[distance <= distance.min() + SAME_PERSON_M]
        # The most cameras that agree, then the closest agreement.
        best = min(consistent, key=lambda i: (-n_used[i], score[i]))
    points = np.where(np.isfinite(err[best])[:, None], pts[best], np.nan)
    return _put_back_the_subject(cameras, people, list(combos[best]), points, min_confidence), points


def _put_back_the_subject(cameras, people, choice: list[int | None], points: np.ndarray,
                          min_confidence: float) -> list[int | None]:
    """A camera left out whose likeliest person lies within :data:`OTHER_PERSON_FRACTION` of the image
    diagonal of the chosen points (:func:`person_distances_px`) is given that person back: a noisy or
    swapped detection of the subject, not someone else (on the real balancing capture, leaving such
    cameras out took the tracker from 50.8 to 55.0 mm)."""
    found = np.isfinite(points).all(axis=1)
    if not found.any():
        return choice
    out = list(choice)
    for c, (camera, group) in enumerate(zip(cameras, people)):
        if out[c] is not None or group.shape[0] == 0:
            continue
        uv, _ = camera.project(np.nan_to_num(points))
        median = person_distances_px(group, uv, min_confidence, found)
        nearest = int(np.argmin(median))
        if median[nearest] <= OTHER_PERSON_FRACTION * float(np.hypot(*camera.size)):
            out[c] = nearest
    return out


def person_distances_px(group: np.ndarray, uv: np.ndarray, min_confidence: float,
                        found: np.ndarray | None = None) -> np.ndarray:
    """How far each person a camera saw is from the subject's keypoints projected into it.

    A detector's left/right swap in the view is still the subject (the keypoint term takes it so):
    each person's distance is the smaller of its labels as given and swapped.

    Parameters
    ----------
    group : np.ndarray, (n_people, K, 3)
        The camera's detections (x, y px, confidence; NaN where missing).
    uv : np.ndarray, (K, 2)
        The subject's keypoints projected into the camera, px.
    min_confidence : float
        Detections less confident than this do not count.
    found : np.ndarray, (K,) bool, optional
        The keypoints ``uv`` holds (default all).

    Returns
    -------
    np.ndarray, (n_people,)
        Median px over the keypoints that count; inf for a person with none.
    """
    views = [group, group[:, KEYPOINT_MIRROR]] if group.shape[1] == len(KEYPOINT_MIRROR) else [group]
    median = np.full(group.shape[0], np.inf)
    for view in views:
        seen = (np.nan_to_num(view[..., 2]) >= min_confidence) & np.isfinite(view[..., :2]).all(axis=2)
        if found is not None:
            seen &= found
        distance = np.linalg.norm(np.nan_to_num(view[..., :2]) - uv[None], axis=2)
        median = np.minimum(median, [np.median(d[m]) if m.any() else np.inf for d, m in zip(distance, seen)])
    return median


@dataclass
class CaptureTriangulation:
    """A capture's keypoints triangulated frame by frame (:func:`triangulate_frames`).

    Attributes
    ----------
    points : np.ndarray
        ``(F, K, 3)`` world points, metres, NaN where missing.
    error_px : np.ndarray
        ``(F, K)`` mean reprojection error (px) over the cameras used.
    cameras_used : np.ndarray
        ``(F, K)`` int: how many cameras each point came from (0: missing).
    associated_frames : int
        Frames in which some camera saw several people.
    """

    points: np.ndarray
    error_px: np.ndarray
    cameras_used: np.ndarray
    associated_frames: int


def triangulate_frames(cameras: Sequence[Camera], read_frame, frames: Sequence[int], *, chunk: int = 500,
                       progress=None, **settings) -> CaptureTriangulation:
    """Triangulate every frame of ``frames``, in chunks (a long recording is never held whole).

    Parameters
    ----------
    cameras : sequence of Camera
        ``C`` cameras.
    read_frame : callable
        ``read_frame(k)`` -> per camera ``(n_people, K, 3)`` detections
        (:meth:`hmcpso_dist.evidence.capture_keypoints.CaptureKeypoints.frame`).
    frames : sequence of int
        Frame indices, in order.
    chunk : int
        Frames triangulated together.
    progress : callable, optional
        Called with the number of frames done after each chunk.
    **settings
        ``threshold_px``, ``min_cameras``, ``min_confidence`` of :func:`triangulate_points`.

    Returns
    -------
    CaptureTriangulation
    """
    frames = list(frames)
    n_cams = len(cameras)
    assoc_settings = {k: v for k, v in settings.items() if k in ("threshold_px", "min_confidence")}
    parts, errors, counts = [], [], []
    previous = None
    associated = 0
    for begin in range(0, len(frames), chunk):
        block = frames[begin:begin + chunk]
        stacked = None
        for i, k in enumerate(block):
            people = read_frame(k)
            n_kp = people[0].shape[1]
            if stacked is None:
                stacked = np.full((len(block), n_cams, n_kp, 3), np.nan)
            if any(group.shape[0] > 1 for group in people):
                associated += 1
            choice, found = associate(cameras, people, previous, **assoc_settings)
            if np.isfinite(found).any():
                previous = found
            for c, person in enumerate(choice):
                if person is not None:
                    stacked[i, c] = people[c][person]
        flat = stacked.transpose(0, 2, 1, 3).reshape(-1, n_cams, 3)
        result = triangulate_points(cameras, flat, **settings)
        n_kp = stacked.shape[2]
        parts.append(result.points.reshape(len(block), n_kp, 3))
        errors.append(result.error_px.reshape(len(block), n_kp))
        counts.append(result.used.sum(axis=1).reshape(len(block), n_kp))
        last = parts[-1][-1]
        if np.isfinite(last).any():
            previous = last
        if progress:
            progress(begin + len(block))
    if not parts:
        raise ValueError("no frames to triangulate")
    return CaptureTriangulation(np.concatenate(parts), np.concatenate(errors), np.concatenate(counts), associated)
