"""The edge map of docs/method.md §4.

As [PB] ``TrackingModel.cpp``: a 3 x 3 Sobel with weights +-1/8 and +-1/4 on the
8-bit grey image, an edge where the squared gradient magnitude is at least 16
(grey levels per px, squared); then, the §4 PROPOSAL: AND with the silhouette
dilated by 5 px (edges of the cluttered background far from the subject only
mislead the edge term, eq 10), a separable blur with [PB]'s 7-tap kernel
(a Gaussian of sigma about 4 px, cut at 3 px), and division by the map's
maximum, so that the map lies in [0, 1] with 1 on the strongest edge.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

__all__ = ["PB_KERNEL", "EDGE_THRESHOLD2", "gradient_edges", "edge_map"]

#: [PB]'s separable smoothing kernel (symmetric, 7 taps, sums to 1).
PB_KERNEL = np.array([0.1215, 0.1420, 0.1560, 0.1609, 0.1560, 0.1420, 0.1215], np.float32)
PB_KERNEL = PB_KERNEL / PB_KERNEL.sum()
#: Squared gradient magnitude (grey levels / px)^2 at and above which a pixel is an edge.
EDGE_THRESHOLD2 = 16.0


def gradient_edges(grey: np.ndarray, threshold2: float = EDGE_THRESHOLD2) -> np.ndarray:
    """Binary edges: ``(gx^2 + gy^2) >= threshold2`` with the 1/8-weighted Sobel.

    Parameters
    ----------
    grey : np.ndarray, (h, w) uint8
    threshold2 : float
        Squared magnitude threshold, (grey levels / px)^2.

    Returns
    -------
    np.ndarray, (h, w) bool
    """
    grey = np.ascontiguousarray(grey, dtype=np.uint8)
    out = np.empty(grey.shape, np.bool_)
    if grey.size:
        # The integer Sobel ([-1 0 1; -2 0 2; -1 0 1]) is 8x the weighted one: compare against
        # 64 * threshold2, exactly. One compiled pass of integer arithmetic gives what OpenCV's two
        # 16-bit Sobels, their squares in int32 and the comparison gave, in a fraction of the time.
        _sobel_edges(grey, 64.0 * float(threshold2), out)
    return out


@njit(cache=True, nogil=True)
def _sobel_edges(grey, limit, out):  # pragma: no cover - compiled
    """``out = gx^2 + gy^2 >= limit`` of OpenCV's integer 3 x 3 Sobel of ``grey`` (h, w) uint8, with its
    default border."""
    h, w = grey.shape
    for y in range(h):
        # BORDER_REFLECT_101: row -1 is row 1, row h is row h - 2; a single row reflects to itself.
        ya = y - 1 if y > 0 else min(1, h - 1)
        yb = y + 1 if y < h - 1 else max(h - 2, 0)
        for x in range(w):
            xa = x - 1 if x > 0 else min(1, w - 1)
            xb = x + 1 if x < w - 1 else max(w - 2, 0)
            tl, tc, tr = np.int32(grey[ya, xa]), np.int32(grey[ya, x]), np.int32(grey[ya, xb])
            ml, mr = np.int32(grey[y, xa]), np.int32(grey[y, xb])
            bl, bc, br = np.int32(grey[yb, xa]), np.int32(grey[yb, x]), np.int32(grey[yb, xb])
            gx = (tr - tl) + 2 * (mr - ml) + (br - bl)
            gy = (bl - tl) + 2 * (bc - tc) + (br - tr)
            out[y, x] = gx * gx + gy * gy >= limit


def edge_map(image: np.ndarray, silhouette: np.ndarray, dilate_px: int = 5,
             kernel: np.ndarray | None = PB_KERNEL, sigma: float | None = None,
             threshold2: float = EDGE_THRESHOLD2, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The §4 edge map of one view, as uint8 levels (value = level / 255).

    Parameters
    ----------
    image : np.ndarray, (h, w, 3) uint8 BGR or (h, w) uint8 grey
    silhouette : np.ndarray, (h, w)
        Foreground where > 0.
    dilate_px : int
        Radius of the silhouette dilation, px.
    kernel : np.ndarray, optional
        Separable 1-D smoothing kernel (default [PB]'s 7 taps); ignored when ``sigma`` is given.
    sigma : float, optional
        Use a full Gaussian of this sigma (px, cut at 3 sigma) instead.
    threshold2 : float
        Squared gradient threshold.
    box : (int, int, int, int), optional
        The silhouette's bounding box ``(x, y, w, h)`` where the caller knows it
        (:func:`~hmcpso_dist.imaging.working_scale.full_silhouette_and_box`); found here otherwise.

    Returns
    -------
    np.ndarray, (h, w) uint8
        ``round(255 * blurred / max)``; all zero when there is no edge inside the
        dilated silhouette.
    """
    h, w = image.shape[:2]
    sil = np.asarray(silhouette)
    out = np.zeros((h, w), np.uint8)
    # Work inside the dilated silhouette's bounding box plus the blur's reach:
    # everything outside is 0 after the AND and stays 0 beyond the kernel.
    if box is None:
        box = cv2.boundingRect(sil if sil.dtype == np.uint8 else (sil > 0).astype(np.uint8))
    bx, by, bw, bh = box
    if bw == 0 or bh == 0:
        return out
    reach = (int(np.ceil(3 * sigma)) if sigma else len(kernel) // 2) + 1
    pad = dilate_px + reach + 1
    y0, y1 = max(0, by - pad), min(h, by + bh + pad)
    x0, x1 = max(0, bx - pad), min(w, bx + bw + pad)
    # One more pixel of image around the box keeps the Sobel exact at its border; only that much
    # of the image is turned grey.
    gy0, gy1, gx0, gx1 = max(0, y0 - 1), min(h, y1 + 1), max(0, x0 - 1), min(w, x1 + 1)
    patch = image[gy0:gy1, gx0:gx1]
    grey = patch if patch.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(patch), cv2.COLOR_BGR2GRAY)
    edges = gradient_edges(grey, threshold2)[y0 - gy0:y1 - gy0, x0 - gx0:x1 - gx0]
    # A dilation is a maximum, so a uint8 map dilates to nonzero where its > 0 mask would.
    near = sil[y0:y1, x0:x1] if sil.dtype == np.uint8 else (sil[y0:y1, x0:x1] > 0).astype(np.uint8)
    if dilate_px > 0:
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        near = cv2.dilate(near, disk)
    masked = (edges & (near > 0)).astype(np.float32)
    if sigma:
        blurred = cv2.GaussianBlur(masked, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_CONSTANT)
    else:
        blurred = cv2.sepFilter2D(masked, -1, kernel, kernel, borderType=cv2.BORDER_CONSTANT)
    top = float(blurred.max())
    if top <= 0:
        return out
    out[y0:y1, x0:x1] = np.rint(blurred * (255.0 / top)).astype(np.uint8)
    return out
