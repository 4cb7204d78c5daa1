"""Per-pixel background models and the eq-11 foreground test (docs/method.md §3).

A :class:`BackgroundModel` is, per camera, a mixture of ``m`` per-pixel diagonal
RGB Gaussians (HumanEva's ``BackgroundSubtraction.m`` form, eq 11)::

    p_bg(I) = (1/m) sum_m prod_c N(I_c; mu_mc, sigma_mc^2)
    foreground  <=>  p_bg(I) < 1 / (256^3 delta)

evaluated in log space (the densities underflow otherwise). It comes from one
of two places:

:func:`background_from_plates`
    Clean plates (``background/camXX.png``): one mixture component per plate,
    mean = the plate. A single image carries no temporal variance, so the
    variance is a noise model (see :func:`pixel_variance`): the frame's and the
    plate's own sensor noise (estimated from the plate itself, Immerkaer's
    method), a floor of (4 grey levels)^2 for what no noise model captures
    (compression ringing, residual flicker, quantisation), and a term for
    sub-pixel misregistration that grows with the background's gradient (an
    edge moved by a fraction of a pixel changes its pixels by much more than
    the noise). With several plates, the spread between them is added.
:func:`hmcpso_dist.imaging.learned.learn_backgrounds`
    No plates (most real recordings): learned from the video itself (see there).

Both are at a working resolution (long side at most :data:`WORK_LONG_SIDE`
px, an integer reduction, :func:`work_factor`): the silhouette does not need
more detail than that, and averaging pixels lowers the noise and the cost
four-fold on the real capture's 1088 x 1920 views.

Frames are first divided by their light gain against the background (a
smooth per-pixel field, :func:`gain_field`), which absorbs the flicker,
automatic exposure and uneven lighting changes of real footage before any
per-pixel test.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "LOG_UNIFORM",
    "BackgroundModel",
    "background_from_plates",
    "best_of_components",
    "pixel_variance",
    "estimate_noise_sigma",
    "frame_gain",
    "apply_gain",
    "gain_field",
    "grey_cells",
    "work_factor",
    "work_shape",
    "downscale",
    "WORK_LONG_SIDE",
]

#: ``log(256^3)``: eq 11's threshold is ``log p_bg < -(LOG_UNIFORM + log(delta))``.
LOG_UNIFORM = 3.0 * math.log(256.0)
FLOOR_SIGMA = 4.0  # grey levels: see the module docstring
MAX_SIGMA = 40.0  # grey levels: a wider Gaussian is below 1/256^3 everywhere, i.e. always "foreground"
JITTER_PX = 0.3  # px of misregistration the variance allows for at background edges
#: Long side of the working resolution of the foreground test, px: views are
#: reduced by an integer factor to at most this (1088 x 1920 -> 544 x 960; 656 x 490 stays).
WORK_LONG_SIDE = 1000
_ONES3 = np.ones((1, 3), np.float32)


@dataclass(frozen=True, eq=False)
class BackgroundModel:
    """One camera's background: a mixture of per-pixel diagonal RGB Gaussians (eq 11).

    Attributes
    ----------
    means : np.ndarray, (m, h, w, 3) uint8
        Component means, BGR grey levels (rounded: the foreground test runs on
        8-bit differences, and half a level is far below every sigma).
    weights : np.ndarray, (m, h, w, 3) float32
        ``1 / (2 sigma^2)`` per channel, 1 / grey level^2.
    thresholds : np.ndarray, (m, h, w) float32
        ``LOG_UNIFORM + log(delta) - sum_c log(sqrt(2 pi) sigma_c)``: with one
        component a pixel is foreground iff ``sum_c weights_c (I_c - mu_c)^2``
        exceeds it (eq 11 rearranged, no exponentials).
    delta : float
        The risk factor of eq 11 (1: [P]'s liberal foreground; larger: fewer
        foreground pixels). Its scale depends on the variances: HumanEva's
        1e30..1e80 go with variances floored at 1e-3, ours are floored at
        (4 levels)^2, for which 1 is right.
    source : str
        ``"plates"`` or ``"learned"``.
    """

    means: np.ndarray
    weights: np.ndarray
    thresholds: np.ndarray
    delta: float
    source: str

    @classmethod
    def from_moments(cls, means, variances, delta: float = 1.0, source: str = "plates") -> BackgroundModel:
        """Build from component means and variances.

        Parameters
        ----------
        means : array_like, (m, h, w, 3) or (h, w, 3)
            BGR grey levels.
        variances : array_like, same shape
            Grey levels^2; clipped to [FLOOR_SIGMA^2, MAX_SIGMA^2].
        delta : float
            Risk factor (> 0).
        source : str
        """
        if not (delta > 0 and math.isfinite(delta)):
            raise ValueError(f"delta must be a positive finite number, got {delta}")
        mu = np.asarray(means, dtype=np.float64)
        var = np.asarray(variances, dtype=np.float64)
        if mu.ndim == 3:
            mu, var = mu[None], var[None]
        if mu.ndim != 4 or mu.shape[-1] != 3 or var.shape != mu.shape:
            raise ValueError(f"means and variances must be (m, h, w, 3), got {mu.shape} and {var.shape}")
        var = np.clip(var, FLOOR_SIGMA**2, MAX_SIGMA**2)
        log_norm = 0.5 * np.log(2.0 * np.pi * var).sum(axis=-1)
        thresholds = LOG_UNIFORM + math.log(delta) - log_norm
        return cls(
            means=np.ascontiguousarray(np.clip(np.rint(mu), 0, 255).astype(np.uint8)),
            weights=np.ascontiguousarray((0.5 / var).astype(np.float32)),
            thresholds=np.ascontiguousarray(thresholds.astype(np.float32)),
            delta=float(delta),
            source=source,
        )

    @property
    def n_components(self) -> int:
        return int(self.means.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """``(h, w)`` px."""
        return (int(self.means.shape[1]), int(self.means.shape[2]))

    @property
    def mean_image(self) -> np.ndarray:
        """(h, w, 3) uint8: the first component's mean (the background as a picture)."""
        return self.means[0]

    def with_delta(self, delta: float) -> BackgroundModel:
        """The same model with another risk factor."""
        if not (delta > 0 and math.isfinite(delta)):
            raise ValueError(f"delta must be a positive finite number, got {delta}")
        shift = np.float32(math.log(delta) - math.log(self.delta))
        return BackgroundModel(self.means, self.weights, self.thresholds + shift, float(delta), self.source)

    def _weighted_square(self, pixels: np.ndarray, m: int, region) -> np.ndarray:
        """(h_r, w_r) float32: ``sum_c w (I - mu)^2`` of component m; ``pixels`` are the image's
        pixels in ``region``."""
        ys, xs = region
        d = cv2.absdiff(pixels, self.means[m, ys, xs])
        # The 8-bit difference squared straight into float32: exact (at most 255^2), one pass fewer.
        q = cv2.multiply(cv2.multiply(d, d, dtype=cv2.CV_32F), self.weights[m, ys, xs])
        return cv2.transform(q, _ONES3)

    def _excess(self, pixels: np.ndarray, m: int, region) -> np.ndarray:
        """(h_r, w_r) float32: ``sum_c w (I - mu)^2 - threshold`` of component m (> 0: unlike it)."""
        ys, xs = region
        return cv2.subtract(self._weighted_square(pixels, m, region), self.thresholds[m, ys, xs])

    def foreground(self, image: np.ndarray, roi: tuple[slice, slice] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Eq 11: pixels unlikely under the background, and the best-matching component.

        Parameters
        ----------
        image : np.ndarray, (h, w, 3) uint8 BGR
            Gain-corrected frame (see :func:`apply_gain`).
        roi : (slice, slice), optional
            Rows and columns to test; the rest is background.

        Returns
        -------
        foreground : np.ndarray, (h, w) bool
            ``log p_bg(I) < -log(256^3 delta)``.
        best : np.ndarray, (h, w) uint8
            Index of the component with the highest density (the shadow test
            compares against its mean, docs/method.md §3); 0 with one component.
        """
        h, w = self.shape
        if image.shape != (h, w, 3) or image.dtype != np.uint8:
            raise ValueError(f"image must be ({h}, {w}, 3) uint8, got {image.shape} {image.dtype}")
        roi = roi or (slice(0, h), slice(0, w))
        fg = np.zeros((h, w), bool)
        best = np.zeros((h, w), np.uint8)
        if fg[roi].size == 0:
            # The capture volume is out of this view (OpenCV returns None for empty arrays).
            return fg, best
        fg[roi], best[roi] = self.foreground_in(image[roi], roi)
        return fg, best

    def foreground_in(self, pixels: np.ndarray, region: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray]:
        """Eq 11 on one region of the image only (what :meth:`foreground` computes there).

        Parameters
        ----------
        pixels : np.ndarray, (h_r, w_r, 3) uint8 BGR
            The gain-corrected frame's pixels in ``region``.
        region : (slice, slice)
            Rows and columns of the model (non-empty, within its shape, step 1).

        Returns
        -------
        foreground, best : np.ndarray, (h_r, w_r) bool and uint8
            As :meth:`foreground`'s, in the region.
        """
        if self.n_components == 1:
            # s - t > 0 exactly where s > t (finite float32): one comparison, not a subtraction and one.
            unlike = np.greater(self._weighted_square(pixels, 0, region), self.thresholds[0, region[0], region[1]])
            return unlike, np.zeros(pixels.shape[:2], np.uint8)
        # log p_m = threshold_m - excess_m - LOG_UNIFORM - log delta; the mixture is
        # foreground iff log((1/m) sum_m exp(log p_m)) < -(LOG_UNIFORM + log delta),
        # i.e. iff logsumexp_m(-excess_m) < log m.
        scores = np.stack([-self._excess(pixels, m, region) for m in range(self.n_components)])
        top = scores.max(axis=0)
        lse = top + np.log(np.exp(scores - top).sum(axis=0))
        return lse < math.log(self.n_components), scores.argmax(axis=0).astype(np.uint8)

    def best_means(self, best: np.ndarray, region: tuple[slice, slice] | None = None) -> np.ndarray:
        """(h, w, 3) uint8: per pixel the mean of component ``best`` (from :meth:`foreground`);
        with ``region``, ``best`` is :meth:`foreground_in`'s and so is the result's shape."""
        return best_of_components(self.means, best, region)


def best_of_components(stack: np.ndarray, best: np.ndarray, region: tuple[slice, slice] | None = None) -> np.ndarray:
    """(h, w, c): per pixel the plane of component ``best`` of a per-component ``stack`` (m, H, W, c)
    (the means, or anything derived from them pixel by pixel); with ``region``, ``best`` covers the
    region only and so does the result."""
    planes = stack if region is None else stack[:, region[0], region[1]]
    if len(planes) == 1:
        return planes[0]
    return np.take_along_axis(planes, best[None, :, :, None].astype(np.intp), axis=0)[0]


# --------------------------------------------------------------------------- working resolution


def work_factor(shape: tuple[int, int], long_side: int = WORK_LONG_SIDE) -> int:
    """Integer downscale factor that brings an image's long side to at most ``long_side`` px.

    Parameters
    ----------
    shape : (h, w)
    """
    return max(1, math.ceil(max(shape) / long_side))


def work_shape(shape: tuple[int, int], long_side: int = WORK_LONG_SIDE) -> tuple[int, int]:
    """``(h, w)`` of an image of ``shape`` at the working resolution."""
    f = work_factor(shape, long_side)
    return (shape[0] // f, shape[1] // f)


def downscale(image: np.ndarray, factor: int) -> np.ndarray:
    """``image`` reduced by an integer ``factor`` (pixel averaging), to ``(h // f, w // f)``.

    Working pixel ``(i, j)`` is the mean of the full-size block ``[i f, (i + 1) f) x [j f, (j + 1) f)``
    (the last ``h mod f`` rows and ``w mod f`` columns are left out), so a region of the working
    image is exactly a region of the full one scaled (the silhouette goes back to full size
    region by region: :mod:`hmcpso_dist.imaging.working_scale`). Even factors are taken as
    repeated halvings: OpenCV's 2 x 2 area reduction is several times faster than its general
    one (at 1088 x 1920: 1.3 ms to halve, 9 ms to quarter in one go), at the price of rounding
    to 8 bits between the steps.
    """
    if factor == 1:
        return image
    h, w = image.shape[:2]
    out = image[: h - h % factor, : w - w % factor]
    while factor % 2 == 0:
        out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
        factor //= 2
    if factor > 1:
        out = cv2.resize(out, (out.shape[1] // factor, out.shape[0] // factor), interpolation=cv2.INTER_AREA)
    return out


# --------------------------------------------------------------------------- noise and gain


def estimate_noise_sigma(image: np.ndarray) -> float:
    """Sensor noise of one image, grey levels (Immerkaer 1996, "Fast noise variance estimation").

    ``sigma = sqrt(pi/2) / (6 (W-2)(H-2)) sum |I * N|`` with the Laplacian-difference
    kernel ``N = [[1,-2,1],[-2,4,-2],[1,-2,1]]``, which cancels image structure up
    to second order; on the grey image. Textured backgrounds bias it upwards a little.

    Parameters
    ----------
    image : np.ndarray, (h, w, 3) or (h, w) uint8
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    response = cv2.filter2D(grey.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    # Edges dominate the sum on textured scenes; the median of |response| is a
    # robust version (|N(0, 36 sigma^2)| has median 0.6745 * 6 sigma).
    return float(np.median(np.abs(response)) / (0.6745 * 6.0))


def _gradient_magnitude(image: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32 per-channel gradient magnitude, grey levels per px (Sobel / 8)."""
    f = image.astype(np.float32)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    # numpy's float32 multiply, add and sqrt are correctly rounded; cv2.magnitude's SIMD and IPP
    # paths are not, and which one a pixel gets depends on the arrays' addresses, so the same
    # image gave variances a unit in the last place apart from one allocation (one thread) to the next.
    return np.sqrt(gx * gx + gy * gy)


def pixel_variance(mean: np.ndarray, noise_var, jitter_px: float = JITTER_PX) -> np.ndarray:
    """Per-pixel variance of a background pixel as seen in a new frame, grey levels^2.

    ``max(noise_var, FLOOR_SIGMA^2) + (jitter_px |grad mean|)^2``, per channel.

    Parameters
    ----------
    mean : np.ndarray, (h, w, 3)
        The background picture.
    noise_var : float or np.ndarray broadcastable to (h, w, 3)
        Variance of (frame - mean) from noise alone.
    jitter_px : float
        Misregistration allowance, px.
    """
    var = np.maximum(np.asarray(noise_var, dtype=np.float32), np.float32(FLOOR_SIGMA**2))
    if jitter_px > 0:
        var = var + (np.float32(jitter_px) * _gradient_magnitude(mean)) ** 2
    return var.astype(np.float32)


def frame_gain(image: np.ndarray, mean: np.ndarray, step: int = 7) -> float:
    """The global light gain of a frame against a background: median of I / mu.

    Over every ``step``-th pixel of the grey images whose background level is
    in [24, 232] (away from black noise and white clipping); the subject
    covers a minority of them, so the median is the scene's gain.

    Parameters
    ----------
    image, mean : np.ndarray, (h, w, 3) uint8

    Returns
    -------
    float
        1.0 when too few pixels qualify.
    """
    a = image[::step, ::step].astype(np.float32).sum(axis=-1)
    b = mean[::step, ::step].astype(np.float32).sum(axis=-1)
    ok = (b >= 72) & (b <= 696)
    if ok.sum() < 100:
        return 1.0
    g = float(np.median(a[ok] / b[ok]))
    return g if 0.5 < g < 2.0 else 1.0


def apply_gain(image: np.ndarray, gain, tolerance: float = 0.004) -> np.ndarray:
    """``image / gain`` as uint8.

    Parameters
    ----------
    image : np.ndarray, (h, w, 3) uint8
    gain : float or np.ndarray (h, w) float32
        A global gain (the same array comes back when it is within ``tolerance``
        of 1) or a per-pixel gain field (:func:`gain_field`).
    """
    if np.ndim(gain) == 0:
        if abs(float(gain) - 1.0) <= tolerance:
            return image
        return cv2.convertScaleAbs(image, alpha=1.0 / float(gain))
    inv = cv2.divide(1.0, np.asarray(gain, np.float32))
    return cv2.multiply(image, cv2.merge([inv, inv, inv]), dtype=cv2.CV_8U)


def grey_cells(image: np.ndarray, cell: int = 16) -> np.ndarray:
    """(max(1, h // cell), max(1, w // cell)) float32: the grey image averaged over ``cell`` x ``cell``
    blocks, what :func:`gain_field` compares (``image`` (h, w, 3) uint8 BGR)."""
    h, w = image.shape[:2]
    size = (max(1, w // cell), max(1, h // cell))
    return cv2.resize(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), size, interpolation=cv2.INTER_AREA).astype(np.float32)


def gain_field(image: np.ndarray, mean: np.ndarray, cell: int = 16, sigma_px: float = 96.0,
               max_diff: float = 30.0, mean_cells: np.ndarray | None = None) -> np.ndarray:
    """A smooth per-pixel light gain of a frame against a background.

    Real lighting changes are not uniform (a window's light, automatic
    exposure weighting, light reflected off the subject): the real capture's
    floor and mats brighten by up to 15 % over the sequence while the walls
    do not. The gain is measured on grey images averaged over ``cell`` x ``cell``
    blocks, from the blocks that still look like background after the
    global gain (grey difference under ``max_diff``: the subject is left out),
    and spread by normalised convolution (a Gaussian of ``sigma_px``) into the
    blocks that do not.

    Parameters
    ----------
    image, mean : np.ndarray, (h, w, 3) uint8
    mean_cells : np.ndarray, (h // cell, w // cell) float32, optional
        :func:`grey_cells` of ``mean``, where the caller keeps it (a background's mean is the same
        every frame); computed here otherwise.

    Returns
    -------
    float or np.ndarray, (h, w) float32
        ``image ~ gain * mean``; a float when the field is uniform to 1 %.
    """
    h, w = image.shape[:2]
    a = grey_cells(image, cell)
    b = grey_cells(mean, cell) if mean_cells is None else mean_cells
    ok = (b >= 24) & (b <= 232)
    g0 = float(np.median(a[ok] / b[ok])) if ok.sum() >= 10 else 1.0
    g0 = g0 if 0.5 < g0 < 2.0 else 1.0
    weight = (ok & (np.abs(a - g0 * b) < max_diff)).astype(np.float32)
    ratio = np.where(weight > 0, a / np.maximum(b, 1.0), 0.0).astype(np.float32)
    s = sigma_px / cell
    num = cv2.GaussianBlur(ratio * weight, (0, 0), s, borderType=cv2.BORDER_REPLICATE)
    den = cv2.GaussianBlur(weight, (0, 0), s, borderType=cv2.BORDER_REPLICATE)
    field = np.where(den > 1e-3, num / np.maximum(den, 1e-6), g0).astype(np.float32)
    field = np.clip(field, 0.5, 2.0)
    if float(field.max() - field.min()) < 0.01:
        return float(np.median(field))
    return cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR)


# --------------------------------------------------------------------------- plates


def background_from_plates(plates: Sequence[np.ndarray], delta: float = 1.0,
                           jitter_px: float = JITTER_PX, work_long_side: int = WORK_LONG_SIDE,
                           factor: int | None = None) -> BackgroundModel:
    """Eq 11's model from one camera's clean plate(s): one component per plate.

    Parameters
    ----------
    plates : sequence of np.ndarray, (h, w, 3) uint8 BGR
        One or more background images of the camera, at full size.
    delta : float
        Risk factor.
    jitter_px : float
        Misregistration allowance at background edges, px of the working resolution.
    work_long_side : int
        The model is at the working resolution (:func:`work_shape`).
    factor : int, optional
        The working resolution's reduction instead (e.g. the subject's rule,
        :func:`hmcpso_dist.imaging.working_scale.working_factors`).

    Returns
    -------
    BackgroundModel
        Variance per component: twice the plate's own noise variance (the
        frame's noise and the plate's, :func:`estimate_noise_sigma`), plus,
        with several plates, their per-pixel spread; then :func:`pixel_variance`.
    """
    plates = [np.asarray(p) for p in plates]
    if plates and plates[0].ndim == 3:
        f = work_factor(plates[0].shape[:2], work_long_side) if factor is None else int(factor)
        plates = [downscale(p, f) for p in plates]
    if not plates:
        raise ValueError("need at least one plate")
    shape = plates[0].shape
    for p in plates:
        if p.shape != shape or p.ndim != 3 or p.shape[2] != 3 or p.dtype != np.uint8:
            raise ValueError(f"plates must all be (h, w, 3) uint8 of one size, got {p.shape} {p.dtype}")
    spread = 0.0
    if len(plates) > 1:
        spread = np.stack(plates).astype(np.float32).var(axis=0, ddof=1)
    means, variances = [], []
    for p in plates:
        noise = estimate_noise_sigma(p) ** 2
        variances.append(pixel_variance(p, 2.0 * noise + spread, jitter_px))
        means.append(p)
    return BackgroundModel.from_moments(np.stack(means), np.stack(variances), delta, "plates")
