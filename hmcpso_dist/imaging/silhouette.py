"""Cleaning a raw foreground mask into the subject's silhouette (docs/method.md §3).

In order, on the eq-11 foreground minus the eq-12 shadows, inside the capture volume:

1. opening (a disk of ``open_px``) removes speckle: isolated noisy pixels and
   one-pixel-thin edge flicker of the background;
2. closing (a disk of ``close_px``) bridges the small gaps that colours like
   the background leave in the person (and that a shadow test cuts into dark clothes);
3. connected components: drop those smaller than ``min_area`` (a fraction of
   the image) and those far from the largest (more than ``max_gap`` of its
   bounding-box height away, or smaller than ``min_relative`` of it):
   what is kept is the subject's body and the limbs a colour gap detached;
4. hole filling (learned backgrounds only, by default): background regions
   enclosed by the silhouette and smaller than ``fill_holes`` of its area
   become foreground. A background learned
   from a sequence in which the subject stood still keeps some of the
   subject's own colours in it (the real capture's torso): those pixels match
   the background and leave holes inside an otherwise closed outline. The
   space between the legs or an arm and the torso is a hole too but a larger
   one; the cap keeps most of those open.

Sizes are given relative to the image (``scale`` = long side / 1000 px), so
the same parameters fit 656 x 490 and 1088 x 1920 views.
The region-based active contour of [P]'s reference [40] is not used: the steps
above already close the outline, and a level set would add its iterations to
every view of every frame (none was tried; docs/method.md §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["FILL_HOLES_LEARNED", "RefineParams", "refine_silhouette", "refine_reach", "fill_small_holes"]

#: ``RefineParams.fill_holes`` for learned backgrounds (None resolves to it or to 0).
FILL_HOLES_LEARNED = 0.10


@dataclass(frozen=True)
class RefineParams:
    """Parameters of :func:`refine_silhouette`; lengths in px per 1000 px of the image's long side.

    Attributes
    ----------
    open_px, close_px : float
        Radii of the opening and closing disks (0: skip).
    min_area : float
        Smallest kept component, fraction of the image area.
    min_relative : float
        Smallest kept component, fraction of the largest one's area.
    max_gap : float
        Farthest kept component: gap between its bounding box and the largest
        one's, in units of the largest one's bounding-box height.
    keep_all : bool
        Keep every component that passes ``min_area`` (no subject selection).
    fill_holes : float or None
        Largest filled hole, fraction of the silhouette's area (0: none). None:
        :data:`FILL_HOLES_LEARNED` for a background learned from the video
        (whose leftovers of a still subject leave holes), 0 with clean plates
        (where every hole is real: filling cost 1-2 points of IoU on the
        synthetic captures); resolved by :class:`hmcpso_dist.imaging.maps.MapBuilder`.
    """

    open_px: float = 1.0
    close_px: float = 3.0
    min_area: float = 2e-4
    min_relative: float = 0.01
    max_gap: float = 0.25
    keep_all: bool = False
    fill_holes: float | None = None


def _radii(params: RefineParams, shape: tuple[int, int]) -> tuple[int, int]:
    """The opening's and the closing's disk radii, px, for an image of ``shape`` (h, w)."""
    scale = max(shape) / 1000.0
    return int(round(params.open_px * scale)), int(round(params.close_px * scale))


def refine_reach(params: RefineParams, shape: tuple[int, int]) -> int:
    """How far, px, the opening and closing can carry a change (each op reaches twice its radius).

    A region of the mask bordered by at least this many background pixels on every side
    that is not the image's edge refines to what the whole mask gives in it
    (:func:`refine_silhouette` with ``image_shape``).
    """
    r_open, r_close = _radii(params, shape)
    return 2 * (r_open + r_close)


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def fill_small_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    """Fill the background regions enclosed by ``mask`` with at most ``max_area`` pixels.

    Parameters
    ----------
    mask : np.ndarray, (h, w) uint8
        0 / nonzero.
    max_area : float
        px.

    Returns
    -------
    np.ndarray, (h, w) uint8, 0 / 255
    """
    mask = np.asarray(mask)
    out = (cv2.threshold(mask, 0, 255, cv2.THRESH_BINARY)[1] if mask.dtype == np.uint8 and mask.ndim == 2
           else np.where(mask > 0, np.uint8(255), np.uint8(0)))
    if max_area <= 0 or not out.any():
        return out
    h, w = out.shape
    # 4-connected background components that touch no border are holes (the
    # foreground being 8-connected).
    background = cv2.compare(out, 0, cv2.CMP_EQ)
    if not (out[0].any() or out[-1].any() or out[:, 0].any() or out[:, -1].any()):
        # A frame of background all round (refine_silhouette pads one) is one 4-connected component
        # with every border pixel in it: clearing it by a flood fill from a corner leaves the holes
        # alone, and only their bounding box needs labelling (the same holes, a third of the time).
        cv2.floodFill(background, None, (0, 0), 0, flags=4)
        x, y, bw, bh = cv2.boundingRect(background)
        if bw == 0 or bh == 0:
            return out
        _, labels, stats, _ = cv2.connectedComponentsWithStats(background[y:y + bh, x:x + bw], connectivity=4)
        hole = stats[:, cv2.CC_STAT_AREA] <= max_area
        hole[0] = False  # label 0: the silhouette and the outside
        _paint(out[y:y + bh, x:x + bw], labels, stats, np.flatnonzero(hole))
        return out
    _, labels, stats, _ = cv2.connectedComponentsWithStats(background, connectivity=4)
    x, y, bw, bh, area = (stats[:, i] for i in range(5))
    hole = (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h) & (area <= max_area)
    hole[0] = False  # label 0: the silhouette itself
    _paint(out, labels, stats, np.flatnonzero(hole))
    return out


def _paint(out: np.ndarray, labels: np.ndarray, stats: np.ndarray, chosen: np.ndarray) -> None:
    """Set ``out`` to 255 on the pixels of the ``chosen`` components (labels), in place.

    Each component is looked for in its own bounding box only (``stats``' x, y, w, h):
    what ``np.isin(labels, chosen)`` gives, without a pass over the whole label image
    for the few components a silhouette keeps; many at once go through a table.
    """
    if len(chosen) > 8:
        table = np.zeros(len(stats), bool)
        table[chosen] = True
        out[table[labels]] = 255
        return
    for label in chosen:
        x, y, w, h = (int(v) for v in stats[label, :4])
        box = out[y:y + h, x:x + w]
        box[labels[y:y + h, x:x + w] == label] = 255


def refine_silhouette(raw: np.ndarray, params: RefineParams = RefineParams(),
                      image_shape: tuple[int, int] | None = None) -> np.ndarray:
    """The subject's silhouette from a raw foreground mask (steps in the module docstring).

    Parameters
    ----------
    raw : np.ndarray, (h, w) bool or uint8
        Foreground where nonzero.
    params : RefineParams
    image_shape : (int, int), optional
        ``(H, W)`` of the whole image when ``raw`` is a region of it (the sizes in
        ``params`` are relative to the image, not to the region; see :func:`refine_reach`
        for the margin a region needs). Default: ``raw``'s own shape.

    Returns
    -------
    np.ndarray, (h, w) uint8
        0 / 255.
    """
    raw = np.asarray(raw)
    # A bool mask is 0 / 1 bytes already: OpenCV takes it as it is, where a comparison and a cast
    # made two copies of it.
    m = raw.view(np.uint8) if raw.dtype == np.bool_ else (raw > 0).astype(np.uint8)
    h, w = m.shape
    image_h, image_w = (h, w) if image_shape is None else image_shape
    r_open, r_close = _radii(params, (image_h, image_w))
    if r_open > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(r_open))
    if r_close > 0:
        # Closing near the border would erode there (the outside counts as 0):
        # pad, close, crop.
        m = cv2.morphologyEx(cv2.copyMakeBorder(m, r_close, r_close, r_close, r_close, cv2.BORDER_CONSTANT, value=0),
                             cv2.MORPH_CLOSE, _disk(r_close))[r_close:-r_close, r_close:-r_close]
    # The rest works on the bounding box of what is left (speckle is gone).
    bx, by, bw, bh = cv2.boundingRect(m)
    out_full = np.zeros((h, w), np.uint8)
    if bw == 0 or bh == 0:
        return out_full
    m = m[by:by + bh, bx:bx + bw]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return out_full
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = area >= params.min_area * image_h * image_w
    if not params.keep_all and keep.any():
        big = int(np.argmax(area))
        x0, y0, w0, h0 = (stats[1 + big, i] for i in range(4))
        x, y, cw, ch = (stats[1:, i] for i in range(4))
        gap_x = np.maximum(0, np.maximum(x0 - (x + cw), x - (x0 + w0)))
        gap_y = np.maximum(0, np.maximum(y0 - (y + ch), y - (y0 + h0)))
        near = np.maximum(gap_x, gap_y) <= params.max_gap * h0
        keep &= near & (area >= params.min_relative * area[big])
    out = np.zeros(m.shape, np.uint8)
    _paint(out, labels, stats, np.flatnonzero(keep) + 1)
    fill = FILL_HOLES_LEARNED if params.fill_holes is None else params.fill_holes
    if fill > 0 and out.any():
        # Holes are enclosed by the silhouette, so they lie inside its bounding
        # box; a 1 px frame of background keeps the box edge from closing regions
        # that are open to the rest of the image.
        padded = cv2.copyMakeBorder(out, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        out = fill_small_holes(padded, fill * float((out > 0).sum()))[1:-1, 1:-1]
    out_full[by:by + bh, bx:bx + bw] = out
    return out_full
