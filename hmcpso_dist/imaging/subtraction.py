"""One view's background-subtraction silhouette at the working resolution, inside the capture volume.

The steps of docs/method.md §3 for :class:`~hmcpso_dist.imaging.maps.MapBuilder`:
reduce the frame (:func:`~hmcpso_dist.imaging.background.downscale`), divide
it by its light gain, eq 11 inside the projected capture volume, minus the
eq-12 shadows, then the refinement of
:mod:`~hmcpso_dist.imaging.silhouette`.

Only the gain is measured on the whole reduced frame (it is fitted to the
background around the subject). Everything else runs on the *work region*:
the bounding box of the volume's image, grown by how far the shadow window and
the refinement's morphology reach (:func:`work_region`). Foreground outside the
volume is cleared, so the pixels in that margin are background, and each step
gives inside the region what it gives on the whole image: the silhouette is
the one the whole image would give, for a fraction of the pixels when the
subject is small in the view.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from hmcpso_dist.imaging.background import (
    BackgroundModel,
    apply_gain,
    best_of_components,
    downscale,
    frame_gain,
    gain_field,
    grey_cells,
)
from hmcpso_dist.imaging.shadows import ShadowParams, shadow_mask
from hmcpso_dist.imaging.silhouette import RefineParams, refine_reach, refine_silhouette
from hmcpso_dist.imaging.working_scale import grown

__all__ = ["PreparedBackground", "subtracted_silhouette", "work_region"]


@dataclass(frozen=True, eq=False)
class PreparedBackground:
    """What every frame's subtraction reads of one background model and would otherwise derive
    from it again each frame: its means' grey cells (the gain field's reference) and their HSV
    (the shadow test's). Derived once per camera by the map builder; the same bytes either way.

    Attributes
    ----------
    model : BackgroundModel
    mean_cells : np.ndarray, (h // 16, w // 16) float32
        :func:`~hmcpso_dist.imaging.background.grey_cells` of the first component's mean.
    means_hsv : np.ndarray, (n_components, h, w, 3) uint8
        Each component's mean in OpenCV's HSV.
    """

    model: BackgroundModel
    mean_cells: np.ndarray
    means_hsv: np.ndarray

    @classmethod
    def of(cls, model: BackgroundModel) -> PreparedBackground:
        """Derive it from ``model``."""
        hsv = np.stack([cv2.cvtColor(np.ascontiguousarray(mean), cv2.COLOR_BGR2HSV) for mean in model.means])
        return cls(model, grey_cells(model.mean_image), hsv)

    def best_hsv(self, best: np.ndarray, region: tuple[slice, slice]) -> np.ndarray:
        """(h_r, w_r, 3) uint8: the HSV of ``model.best_means(best, region)``."""
        return best_of_components(self.means_hsv, best, region)


def work_region(roi: tuple[slice, slice] | None, shape: tuple[int, int], shadows: ShadowParams,
                refine: RefineParams) -> tuple[slice, slice]:
    """The rows and columns the subtraction works on (module docstring).

    Parameters
    ----------
    roi : (slice, slice) or None
        The volume's bounding box at the working resolution (None: no volume, the whole image).
    shape : (int, int)
        ``(h', w')`` of the working image.
    shadows : ShadowParams
    refine : RefineParams
    """
    if roi is None:
        return slice(0, shape[0]), slice(0, shape[1])
    ys, xs = roi
    if ys.stop <= ys.start or xs.stop <= xs.start:
        return slice(0, 0), slice(0, 0)
    margin = refine_reach(refine, shape) + int(shadows.window) // 2 + 1
    return grown((xs.start, ys.start, xs.stop - xs.start, ys.stop - ys.start), margin, shape)


def subtracted_silhouette(image: np.ndarray, prepared: PreparedBackground, factor: int,
                          roi: tuple[slice, slice] | None, volume: np.ndarray | None, floor: np.ndarray | None,
                          gain_mode: str, shadows: ShadowParams, refine: RefineParams,
                          stages: bool = False) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The silhouette of one view at the working resolution.

    Parameters
    ----------
    image : np.ndarray, (h, w, 3) uint8 BGR
        The frame at full size.
    prepared : PreparedBackground
        The view's background model (at the working resolution ``(h // factor, w // factor)``), with
        what each frame reads of it derived once.
    factor : int
    roi : (slice, slice) or None
        The volume's bounding box at the working resolution (None: the whole image).
    volume, floor : np.ndarray, (h', w') bool, or None
        The volume's image and its floor slab's (shadows are tested only there), working resolution.
    gain_mode : {"field", "global", "none"}
        ``MapParams.gain``.
    shadows : ShadowParams
    refine : RefineParams
        With ``fill_holes`` resolved.
    stages : bool
        Also return the intermediate masks.

    Returns
    -------
    maps : dict of str to np.ndarray
        ``silhouette``: (h', w') uint8 0 / 255; with ``stages``, also (h', w'):
        ``foreground`` (eq 11), ``shadow`` (eq 12), ``volume`` (bool) and ``gain``
        (a 0-d or (h', w') float32 array).
    timings : dict of str to float
        ms of ``background`` (reduction, gain, eq 11), ``shadows`` and ``refine``.
    """
    clock = time.perf_counter
    t0 = clock()
    small = downscale(image, factor)
    background = prepared.model
    shape = background.shape
    gain = (gain_field(small, background.mean_image, mean_cells=prepared.mean_cells) if gain_mode == "field" else
            frame_gain(small, background.mean_image) if gain_mode == "global" else 1.0)
    region = work_region(roi, shape, shadows, refine)
    silhouette = np.zeros(shape, np.uint8)
    if region[0].stop <= region[0].start or region[1].stop <= region[1].start:
        # The capture volume is out of this view (OpenCV returns None for empty arrays).
        fg = shadow = np.zeros(shape, bool)
        t1 = t2 = t3 = clock()
    else:
        pixels = apply_gain(small[region], gain[region] if np.ndim(gain) else gain)
        fg, best = background.foreground_in(pixels, region)
        if volume is not None:
            fg &= volume[region]
        t1 = clock()
        shadow = shadow_mask(pixels, None, fg & floor[region] if floor is not None else fg, shadows,
                             background_hsv=prepared.best_hsv(best, region))
        raw = fg & ~shadow
        t2 = clock()
        silhouette[region] = refine_silhouette(raw, refine, image_shape=shape)
        t3 = clock()
    timings = {"background": 1e3 * (t1 - t0), "shadows": 1e3 * (t2 - t1), "refine": 1e3 * (t3 - t2)}
    out = {"silhouette": silhouette}
    if stages:
        out["foreground"], out["shadow"] = _pasted(fg, region, shape), _pasted(shadow, region, shape)
        out["gain"] = np.asarray(gain, np.float32)
        out["volume"] = volume if volume is not None else np.ones(shape, bool)
    return out, timings


def _pasted(part: np.ndarray, region: tuple[slice, slice], shape: tuple[int, int]) -> np.ndarray:
    """A region's bool mask placed in an all-False map of ``shape``."""
    if part.shape == shape:
        return part
    whole = np.zeros(shape, bool)
    whole[region] = part
    return whole
