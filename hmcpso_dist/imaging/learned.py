"""Learning a background from the video itself, when there are no clean plates (docs/method.md §3).

A temporal median fails when the subject stands on the same pixels for more
than half the sequence (a balancing subject does: the real Pose2Sim
capture's median holds the subject's torso and stance leg). The learned value
is instead the per-pixel *mode* over time with a tolerance barely above the
sensor noise: candidates are medians of consecutive groups of the sampled
frames, and each pixel keeps the candidate that the most sampled frames agree
with (every channel within the tolerance), the counts box-smoothed over a few
pixels so that neighbours decide together. A static background repeats its
value (up to the noise) in every frame that shows it, while even a "still"
person drifts by more than that tolerance (sway, breathing, shading), so the
background wins as soon as it is seen in more frames than any one value of
the person, not only in more than half of them. The mean and variance then
come from the frames that agree with the kept value. On the real capture and
on synthetic walks it finds more of the subject, with less false foreground,
than the median or OpenCV's MOG2 and KNN (docs/method.md §3 has the figures).
A subject who never leaves some pixels in the whole sequence cannot be
learned away by any method: those pixels keep the subject's colour (holes the
silhouette refinement partly fills).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import cv2
import numpy as np

from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.imaging.background import (
    JITTER_PX,
    WORK_LONG_SIDE,
    BackgroundModel,
    apply_gain,
    downscale,
    gain_field,
    grey_cells,
    pixel_variance,
    work_factor,
)

__all__ = ["sample_indices", "learn_backgrounds", "learn_background"]

#: The largest difference of two samples, grey levels, counted as noise (more is motion).
MAX_STATIC_DIFFERENCE = 20
#: Frames up to which a median is taken by a sorting network (beyond: ``np.median``).
_NETWORK_MAX = 32


def sample_indices(n_frames: int, count: int, start: int = 0) -> np.ndarray:
    """``count`` frame indices spread evenly over ``start .. start + n_frames - 1`` (all when fewer).

    Returns
    -------
    np.ndarray, (min(count, n_frames),) int64, increasing, first and last included.
    """
    if n_frames < 1:
        raise ValueError("need at least one frame")
    if n_frames <= count:
        return np.arange(start, start + n_frames, dtype=np.int64)
    return start + np.unique(np.rint(np.linspace(0, n_frames - 1, count)).astype(np.int64))


def _temporal_noise_sigma(frames: np.ndarray) -> float:
    """Per-channel noise sigma from differences of consecutive samples, grey levels.

    Differences of at most 20 levels (static pixels; motion is left out) are
    averaged; for noise N(0, s^2) a difference of two frames has mean absolute
    value ``2 s / sqrt(pi)``. Counted in a histogram of the absolute differences
    (8x faster than selecting them): the sum of those integers is exact in
    float64, so the mean is the selection's to the last bit.
    """
    if len(frames) < 2:
        return 0.0
    flat = np.ascontiguousarray(frames).reshape(len(frames), -1, 1)
    counts = np.zeros(MAX_STATIC_DIFFERENCE + 1, np.int64)
    for later, earlier in zip(flat[1:], flat[:-1]):
        histogram = cv2.calcHist([cv2.absdiff(later, earlier)], [0], None, [256], [0, 256])
        counts += histogram.ravel()[: MAX_STATIC_DIFFERENCE + 1].astype(np.int64)
    n = int(counts.sum())
    if n == 0:
        return 0.0
    mean = float(np.dot(counts, np.arange(MAX_STATIC_DIFFERENCE + 1))) / n
    return float(mean * math.sqrt(math.pi) / 2.0)


def _median_uint8(frames: np.ndarray) -> np.ndarray:
    """``np.median(frames, axis=0)`` of ``(n, ...)`` uint8 frames, the same float64 values, faster.

    An odd-even transposition sorting network over the frames (elementwise
    minimum and maximum of whole images, n rounds), then the middle element or
    the mean of the middle two: for the few frames a median here takes (4-17),
    10x faster than ``np.median`` along the first axis, which partitions each
    pixel's short column apart.
    """
    n = len(frames)
    if n > _NETWORK_MAX or frames.dtype != np.uint8:
        return np.median(frames, axis=0)
    rows = [np.array(f) for f in frames]
    low = np.empty_like(rows[0])
    for round_ in range(n):
        for i in range(round_ % 2, n - 1, 2):
            np.minimum(rows[i], rows[i + 1], out=low)
            np.maximum(rows[i], rows[i + 1], out=rows[i + 1])
            rows[i], low = low, rows[i]
    if n % 2:
        return rows[n // 2].astype(np.float64)
    return (rows[n // 2 - 1].astype(np.float64) + rows[n // 2]) / 2.0


def _select_mode(work: np.ndarray, n_groups: int, tol: int, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the group median that the most frames agree with (see the module docstring).

    Parameters
    ----------
    work : np.ndarray, (n, h, w, 3) uint8
        Gain-normalised working-resolution frames in time order.

    Returns
    -------
    value : np.ndarray, (h, w, 3) uint8
        The kept candidate.
    support : np.ndarray, (h, w) float32
        How many frames agree with it (smoothed).
    """
    n, h, w, _ = work.shape
    groups = np.array_split(np.arange(n), min(n_groups, n))
    best_support = np.full((h, w), -1.0, np.float32)
    value = np.zeros((h, w, 3), np.uint8)
    ones = np.ones((h, w), np.uint8)
    for group in groups:
        cand = _median_uint8(work[group]).round().astype(np.uint8) if len(group) > 1 else work[group[0]]
        lo, hi = cv2.subtract(cand, tol), cv2.add(cand, tol)
        count = np.zeros((h, w), np.uint8)
        for t in range(n):
            cv2.add(count, ones, dst=count, mask=cv2.inRange(work[t], lo, hi))
        support = count.astype(np.float32)
        if smooth > 1:
            support = cv2.blur(support, (smooth, smooth))
        # Where this candidate has more support, keep it (strictly more: an earlier one wins ties).
        better = support > best_support
        np.copyto(value, cand, where=better[..., None])
        np.maximum(best_support, support, out=best_support)
    return value, best_support


def learn_backgrounds(
    frames: Iterable[Sequence[np.ndarray]],
    delta: float | Sequence[float] = 1.0,
    n_groups: int = 12,
    work_long_side: int = WORK_LONG_SIDE,
    tolerance: float | None = None,
    jitter_px: float = JITTER_PX,
    factors: Sequence[int] | None = None,
    threads: int | None = 1,
) -> list[BackgroundModel]:
    """Learn every camera's background from sample frames of the video (no plates).

    The frames are reduced to the working resolution (long side at most
    ``work_long_side``, by an integer factor, or by ``factors``: averaging pixels
    lowers the noise, the memory and the cost), then each camera is learned by
    :func:`learn_background`.

    Parameters
    ----------
    frames : iterable
        The sample frames in time order (spread over the sequence, e.g. by
        :func:`sample_indices`), each a sequence of per-camera ``(h, w, 3)``
        uint8 BGR images at full size; read once.
    delta : float or sequence of float
        Risk factor of eq 11, one for all cameras or one per camera.
    n_groups, tolerance, jitter_px
        As :func:`learn_background`.
    work_long_side : int
        Long side of the working resolution, px.
    factors : sequence of int, optional
        Each camera's reduction instead of ``work_long_side``'s
        (:func:`hmcpso_dist.imaging.working_scale.working_factors`).
    threads : int or None
        Cameras learned at once (None: one per core; the models do not depend on it).

    Returns
    -------
    list of BackgroundModel
        One per camera at its working resolution, ``source="learned"``, one component each.
    """
    work: list[list[np.ndarray]] | None = None
    for images in frames:
        if work is None:
            work = [[] for _ in images]
            if factors is None:
                factors = [work_factor(np.shape(im)[:2], work_long_side) for im in images]
            if len(factors) != len(work):
                raise ValueError(f"{len(factors)} working factors for {len(work)} cameras")
        if len(images) != len(work):
            raise ValueError("every sample frame needs one image per camera")
        for c, im in enumerate(images):
            work[c].append(downscale(np.asarray(im), int(factors[c])))
    if not work or not work[0]:
        raise ValueError("need at least one sample frame to learn a background")
    deltas = [float(delta)] * len(work) if np.ndim(delta) == 0 else [float(d) for d in delta]
    if len(deltas) != len(work):
        raise ValueError(f"{len(deltas)} risk factors for {len(work)} cameras")

    def learn(c: int) -> BackgroundModel:
        frames_c, work[c] = work[c], None  # free as we go
        return learn_background(frames_c, deltas[c], n_groups, tolerance, jitter_px)

    return map_in_threads(learn, range(len(work)), threads)


def learn_background(
    frames: Sequence[np.ndarray],
    delta: float = 1.0,
    n_groups: int = 12,
    tolerance: float | None = None,
    jitter_px: float = JITTER_PX,
) -> BackgroundModel:
    """Learn one camera's background from its sample frames at the working resolution.

    The per-pixel mode is chosen (module docstring), and the mean and variance
    come from the frames that agree with it.

    Parameters
    ----------
    frames : sequence of np.ndarray, (h, w, 3) uint8 BGR
        The camera's sample frames in time order, already at the working
        resolution (:func:`~hmcpso_dist.imaging.background.downscale`); at most 255.
    delta : float
        Risk factor of eq 11.
    n_groups : int
        Candidate values per pixel: medians of this many consecutive groups of samples.
    tolerance : float, optional
        Agreement tolerance per channel, grey levels at working resolution;
        default ``max(1, 0.8 sigma)`` (rounded) with sigma the temporal noise measured on
        the samples (the real capture's compressed video: 1 level; the
        synthetic captures' sigma = 2.5 noise: 2). Tighter tolerances than the
        noise still work: only the agreement counts are compared.
    jitter_px : float
        Misregistration allowance at background edges, px of the working resolution.

    Returns
    -------
    BackgroundModel
        At the frames' resolution, ``source="learned"``, one component.
    """
    if len(frames) == 0:
        raise ValueError("need at least one sample frame to learn a background")
    if len(frames) > 255:
        raise ValueError(f"at most 255 sample frames, got {len(frames)}")
    stack = np.stack(frames)
    n, h, w, _ = stack.shape
    # Light changes first (gain field against a rough median), so that a
    # background pixel under changing light still agrees with itself.
    reference = _median_uint8(stack[:: max(1, n // 15)]).astype(np.uint8)
    reference_cells = grey_cells(reference)
    for t in range(n):  # in place: a frame's gain reads only the frame and the reference
        stack[t] = apply_gain(stack[t], gain_field(stack[t], reference, mean_cells=reference_cells))
    sigma = _temporal_noise_sigma(stack)
    tol = int(round(max(1.0, 0.8 * sigma))) if tolerance is None else int(round(max(1.0, tolerance)))
    smooth = 2 * max(1, round(3 * max(h, w) / 1000)) + 1
    value, _ = _select_mode(stack, n_groups, tol, smooth)
    # Mean and scatter of the frames that agree with the kept value.
    lo, hi = cv2.subtract(value, tol), cv2.add(value, tol)
    sums = np.zeros((h, w, 3), np.float64)
    sqs = np.zeros((h, w, 3), np.float64)
    count = np.zeros((h, w), np.uint8)
    ones = np.ones((h, w), np.uint8)
    for im in stack:
        agree = cv2.inRange(im, lo, hi)
        cv2.accumulate(im, sums, mask=agree)
        cv2.accumulateSquare(im, sqs, mask=agree)
        cv2.add(count, ones, dst=count, mask=agree)
    k = count[..., None].astype(np.float64)
    mean = np.where(k > 0, sums / np.maximum(k, 1), value)
    scatter = np.where(k > 1, (sqs - k * mean**2) / np.maximum(k - 1, 1), 0.0)
    # The scatter of agreeing frames is cut at the tolerance: use it where
    # larger than the camera's noise, else the noise (measured on all frames);
    # and a new frame differs from a mean of k frames by noise (1 + 1/k).
    noise = np.maximum(scatter, sigma**2) * (1.0 + 1.0 / np.maximum(k, 1))
    variances = pixel_variance(mean.astype(np.float32), noise, jitter_px)
    return BackgroundModel.from_moments(mean, variances, delta, "learned")
