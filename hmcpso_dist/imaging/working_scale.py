"""The working resolution of a view's silhouette, chosen from the subject's size, and the way back.

The foreground test, the shadows and the refinement run on a reduced image
(:func:`~hmcpso_dist.imaging.background.downscale`, an integer factor ``f``).
How much detail a silhouette needs depends on how many pixels the subject
covers, not on the sensor: a person 1000 px tall in a 1088 x 1920 view is
outlined as well at a quarter of that as a person 350 px tall in a 656 x 490
view at full size. So the factor is the larger of

- the sensor's rule (:func:`~hmcpso_dist.imaging.background.work_factor`:
  the long side at most ``long_side`` px), and
- the subject's rule: the largest factor that keeps the capture volume's
  height, as the camera sees it at the volume's centre (:func:`volume_height_px`:
  a vertical pole as tall as the box, the height a standing person nearly
  fills), at least ``volume_px`` px at the working resolution.

With ``volume_px=None`` the sensor's rule alone decides (the maps of earlier
versions). A view whose pole is shorter than ``2 volume_px`` keeps the sensor's
factor, so small sensors (the paper's 656 x 490, where the pole is 350-420 px)
are left as they were.

The factor is fixed per camera when the background is made (it is at the
working resolution); the silhouette goes back to full size by bilinear
interpolation of its bounding box only (:func:`full_silhouette_and_box`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from hmcpso_dist.imaging.background import WORK_LONG_SIDE, work_factor
from hmcpso_dist.imaging.map_scales import WORK_VOLUME_PX
from hmcpso_dist.imaging.volume import CaptureVolume

__all__ = [
    "factor_of",
    "full_silhouette_and_box",
    "grown",
    "silhouette_factors",
    "volume_height_px",
    "working_factor",
    "working_factors",
]



def volume_height_px(camera, volume: CaptureVolume) -> float:
    """Length in px of the image of the volume's vertical axis (floor to top, at its centre).

    Parameters
    ----------
    camera : Camera
    volume : CaptureVolume

    Returns
    -------
    float
        0 when an end of the pole is behind the camera (the view then keeps the sensor's rule).
    """
    x, y, z = volume.centre
    hz = volume.half_extents[2]
    uv, depth = camera.project(np.array([[x, y, z - hz], [x, y, z + hz]]))
    if not np.all(depth > 0) or not np.all(np.isfinite(uv)):
        return 0.0
    return float(np.linalg.norm(uv[1] - uv[0]))


def working_factor(size: tuple[int, int], pole_px: float, long_side: int = WORK_LONG_SIDE,
                   volume_px: int | None = WORK_VOLUME_PX) -> int:
    """One view's reduction factor (module docstring).

    Parameters
    ----------
    size : (int, int)
        The view's ``(width, height)``, px.
    pole_px : float
        :func:`volume_height_px` of the view.
    long_side : int
        The sensor's rule.
    volume_px : int or None
        The subject's rule (None: the sensor's rule alone).
    """
    sensor = work_factor((int(size[1]), int(size[0])), long_side)
    if volume_px is None:
        return sensor
    if volume_px < 1:
        raise ValueError(f"volume_px must be at least 1 px, got {volume_px}")
    subject = max(1, math.floor(pole_px / volume_px))
    return max(sensor, min(subject, max(1, min(size) // 64)))  # never below 64 px on the short side


def working_factors(cameras, volume: CaptureVolume | None = None, long_side: int = WORK_LONG_SIDE,
                    volume_px: int | None = WORK_VOLUME_PX) -> list[int]:
    """Every camera's reduction factor for the subject in ``volume`` (default ``CaptureVolume.from_cameras``).

    Returns
    -------
    list of int, (n_cams,)
    """
    cameras = list(cameras)
    if volume_px is not None and volume is None:
        volume = CaptureVolume.from_cameras(cameras)
    return [working_factor(tuple(cam.size), volume_height_px(cam, volume) if volume_px is not None else 0.0,
                           long_side, volume_px) for cam in cameras]


def factor_of(size: tuple[int, int], work_shape: tuple[int, int]) -> int | None:
    """The smallest integer ``f`` with ``(h // f, w // f) == work_shape``, None when there is none.

    Parameters
    ----------
    size : (int, int)
        The view's ``(width, height)``, px.
    work_shape : (int, int)
        ``(h', w')`` of a model at the working resolution.
    """
    w, h = int(size[0]), int(size[1])
    if work_shape[0] < 1:
        return None
    for f in range(max(1, h // (work_shape[0] + 1)), h // work_shape[0] + 1):
        if (h // f, w // f) == tuple(work_shape):
            return f
    return None


def grown(box: tuple[int, int, int, int], margin: int, shape: tuple[int, int]) -> tuple[slice, slice]:
    """The rows and columns of ``box`` (x, y, w, h) grown by ``margin`` px, clipped to ``shape`` (h, w)."""
    x, y, bw, bh = box
    return (slice(max(0, y - margin), min(shape[0], y + bh + margin)),
            slice(max(0, x - margin), min(shape[1], x + bw + margin)))


def full_silhouette_and_box(silhouette: np.ndarray, factor: int,
                            full: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """A working-resolution silhouette at full size (bilinear, then a threshold at half), and the
    full-size silhouette's bounding box ``(x, y, w, h)`` (``cv2.boundingRect`` of it; w = h = 0 when
    it is empty).

    Only the silhouette's bounding box, grown by one working pixel, is interpolated (the rest
    is 0): what interpolating the whole map gives, as the box's border pixels are background
    (or the image's own border, which interpolation replicates either way). The full-size box is
    read off that interpolated crop alone, where the steps after (the edge map, the foreground
    sample) would each look for it over the whole full-size view.

    Parameters
    ----------
    silhouette : np.ndarray, (h', w') uint8, 0 / 255
        With ``factor`` 1, at full size already: returned as it is.
    factor : int
        ``f``: working pixel ``(i, j)`` covers the full-size block ``[i f, (i + 1) f) x [j f, (j + 1) f)``.
    full : (int, int)
        ``(h, w)`` of the full size (at least ``f`` times the working size).

    Returns
    -------
    silhouette : np.ndarray, (h, w) uint8, 0 / 255
    box : (int, int, int, int)
    """
    if factor == 1:
        return silhouette, tuple(int(v) for v in cv2.boundingRect(silhouette))
    x, y, bw, bh = cv2.boundingRect(silhouette)
    out = np.zeros(full, np.uint8)
    if bw == 0 or bh == 0:
        return out, (0, 0, 0, 0)
    ys, xs = grown((x, y, bw, bh), 1, silhouette.shape)
    crop = silhouette[ys, xs]
    big = cv2.resize(crop, (crop.shape[1] * factor, crop.shape[0] * factor), interpolation=cv2.INTER_LINEAR)
    # > 127, i.e. >= 128 (uint8): one OpenCV pass where a where() over the crop took four.
    _, big = cv2.threshold(big, 127, 255, cv2.THRESH_BINARY)
    y0, x0 = ys.start * factor, xs.start * factor
    out[y0:y0 + big.shape[0], x0:x0 + big.shape[1]] = big
    bx, by, bw, bh = cv2.boundingRect(big)
    return out, ((x0 + bx, y0 + by, bw, bh) if bw and bh else (0, 0, 0, 0))


def silhouette_factors(cameras: Sequence, shapes: Sequence[tuple[int, int]]) -> list[int]:
    """Each camera's factor read off its background's working shape (:func:`factor_of`).

    Raises
    ------
    ValueError
        A shape that no integer reduction of the camera's size gives.
    """
    factors = []
    for cam, shape in zip(cameras, shapes):
        f = factor_of(tuple(cam.size), shape)
        if f is None:
            raise ValueError(f"camera {cam.name} is {tuple(cam.size)} px: no integer reduction makes its "
                             f"background's {shape[::-1]} (w, h) working resolution")
        factors.append(f)
    return factors
