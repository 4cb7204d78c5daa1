"""The capture volume: a world-space box the subject can reach, and its image in each view.

Foreground outside the projected box cannot be the subject, so the silhouette
is cleared there (a second person elsewhere in the room, a door opening).
The box's image is the set of pixels whose viewing ray meets the box in
front of the camera: the convex hull of the projected corners (with depth > 0)
computed exactly, by casting rays on a coarse pixel grid -- lens distortion
is honoured, a box partly behind a camera still gives the right region, and
one wholly behind it gives nothing.

Where the tracker takes the box from (see :class:`hmcpso_dist.imaging.maps.MapBuilder`):

- first frame: :meth:`CaptureVolume.from_cameras` -- a 2.5 m x 2.5 m x 2.2 m
  box standing on the floor (z = 0) below the point nearest to every camera's
  optical axis (cameras of a capture are aimed at the subject); or, when the
  caller has an estimate of the subject's position (e.g. the intersection of
  silhouette rays), :meth:`CaptureVolume.around` that point;
- later frames: :meth:`CaptureVolume.around` the tracked root, with
  :meth:`MapBuilder.set_volume`.

A box cannot remove a person who stands *behind* it along a camera's line of
sight (the real capture's second person, seen past the subject in two views,
is inside every box that holds the subject); that case is left to the
background model (she stands still, so the learned background holds her) and
to the component filter of :mod:`hmcpso_dist.imaging.silhouette`.
"""

from __future__ import annotations

import itertools
import weakref
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["DEFAULT_HALF_EXTENTS", "CaptureVolume", "blind_cameras", "volume_mask"]

DEFAULT_HALF_EXTENTS = (1.25, 1.25, 1.1)  # m: a 2.5 x 2.5 x 2.2 m box
_CORNER_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)


@dataclass(frozen=True)
class CaptureVolume:
    """An axis-aligned world box, metres (world frame, Z up).

    Attributes
    ----------
    centre : tuple of 3 float
    half_extents : tuple of 3 float
        Half the box's size along world x, y, z (all > 0).
    """

    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float] = DEFAULT_HALF_EXTENTS

    def __post_init__(self):
        c = tuple(float(v) for v in np.asarray(self.centre, dtype=np.float64).reshape(3))
        h = tuple(float(v) for v in np.asarray(self.half_extents, dtype=np.float64).reshape(3))
        if not all(np.isfinite(c)) or not all(np.isfinite(h)) or min(h) <= 0:
            raise ValueError(f"a capture volume needs a finite centre and positive half-extents, got {c}, {h}")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "half_extents", h)

    @classmethod
    def around(cls, point, half_extents=DEFAULT_HALF_EXTENTS, floor: float | None = 0.0) -> CaptureVolume:
        """A box centred on ``point`` horizontally.

        Parameters
        ----------
        point : array_like, (3,) or (2,)
            World position (e.g. the tracked root), metres.
        half_extents : array_like, (3,)
        floor : float or None
            Stand the box on this height (its bottom at ``floor``); None: centre it
            on ``point``'s height too.
        """
        p = np.asarray(point, dtype=np.float64).reshape(-1)
        h = np.asarray(half_extents, dtype=np.float64).reshape(3)
        z = floor + h[2] if floor is not None else p[2]
        return cls((p[0], p[1], z), tuple(h))

    @classmethod
    def from_cameras(cls, cameras, half_extents=DEFAULT_HALF_EXTENTS, floor: float = 0.0) -> CaptureVolume:
        """The default box: on the floor, below the point nearest to all optical axes.

        Parameters
        ----------
        cameras : sequence of Camera (at least 2)
        """
        centres = np.array([c.center for c in cameras], dtype=np.float64)
        axes = np.array([c.R[2] for c in cameras], dtype=np.float64)  # optical axis in world
        if len(cameras) < 2:
            point = centres[0] + 3.0 * axes[0]
        else:
            # Least squares: sum over rays of |(I - d d^T)(x - o)|^2.
            A = np.zeros((3, 3))
            b = np.zeros(3)
            for o, d in zip(centres, axes):
                d = d / np.linalg.norm(d)
                P = np.eye(3) - np.outer(d, d)
                A += P
                b += P @ o
            point = np.linalg.lstsq(A, b, rcond=None)[0]
        return cls.around(point, half_extents, floor)

    def corners(self) -> np.ndarray:
        """(8, 3) world corners, metres."""
        return np.asarray(self.centre) + _CORNER_SIGNS * np.asarray(self.half_extents)

    def contains(self, points) -> np.ndarray:
        """(...,) bool: which world points (..., 3) lie inside the box."""
        p = np.asarray(points, dtype=np.float64)
        return np.all(np.abs(p - np.asarray(self.centre)) <= np.asarray(self.half_extents), axis=-1)


# camera -> {step: (the camera's arrays, rays)}: casting the grid's rays (undistorting
# its points) costs more than the box test, and a camera's rays never change
# (its arrays are read-only and replaced, never written, so identity tells staleness).
_RAYS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _pixel_rays(camera, step: int) -> tuple[tuple, tuple, np.ndarray, tuple[int, int]]:
    """World directions of the rays through a grid of pixel centres (distortion removed), cached.

    Returns
    -------
    directions : tuple of 3 np.ndarray, (gh * gw,) each
        The directions' x, y and z components (the box test runs one axis at a time).
    inverses : tuple of 3 np.ndarray, (gh * gw,) each
        ``1 / directions`` (inf where a component is 0).
    origin : np.ndarray, (3,)
    grid : (gh, gw)
    """
    key = (camera.K, camera.dist, camera.R, camera.t, tuple(camera.size))
    try:
        cached = _RAYS.setdefault(camera, {}).get(step)
    except TypeError:  # not weak-referenceable: no cache
        cached = None
    if cached is not None and all(a is b for a, b in zip(cached[0], key)):
        return cached[1]
    w, h = int(camera.size[0]), int(camera.size[1])
    us = np.arange(step / 2.0 - 0.5, w, step)
    vs = np.arange(step / 2.0 - 0.5, h, step)
    uu, vv = np.meshgrid(us, vs)
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    normal = cv2.undistortPoints(pts, np.asarray(camera.K), np.asarray(camera.dist)).reshape(-1, 2)
    rays_cam = np.concatenate([normal, np.ones((len(normal), 1))], axis=1)
    world = rays_cam @ np.asarray(camera.R)
    directions = tuple(np.ascontiguousarray(world[:, axis]) for axis in range(3))
    with np.errstate(divide="ignore"):
        inverses = tuple(1.0 / component for component in directions)
    rays = (directions, inverses, np.asarray(camera.center), (len(vs), len(us)))
    if camera in _RAYS:
        _RAYS[camera][step] = (key, rays)
    return rays


def volume_mask(camera, volume: CaptureVolume, step: int = 8, margin_px: int | None = None,
                shape: tuple[int, int] | None = None) -> np.ndarray:
    """Which pixels of ``camera`` see into the box.

    A pixel sees into the box when its viewing ray, in front of the camera,
    meets the box (slab test) -- the exact form of "the convex hull of the
    projected corners with depth > 0", lens distortion included and with no
    special case for a box partly behind the camera. Rays are cast on a grid
    of ``step`` px and the result is grown by ``margin_px``.

    Parameters
    ----------
    camera : Camera
    volume : CaptureVolume
    step : int
        Grid spacing of the cast rays, px.
    margin_px : int, optional
        Growth of the mask, px, rounded up to whole grid cells (default
        ``step``: one cell, the grid's resolution, so the mask never cuts into
        the box's true image).
    shape : (int, int), optional
        ``(h', w')``: the mask at this size instead, as the full-size mask resized to it
        with ``cv2.INTER_NEAREST`` (the working resolution of the maps), read straight off
        the ray grid: a 1088 x 1920 view's mask is never made at full size.

    Returns
    -------
    np.ndarray, (h, w) or (h', w') bool
    """
    w, h = int(camera.size[0]), int(camera.size[1])
    directions, inverses, o, (gh, gw) = _pixel_rays(camera, step)
    lo = np.asarray(volume.centre) - np.asarray(volume.half_extents)
    hi = np.asarray(volume.centre) + np.asarray(volume.half_extents)
    # One axis at a time over all rays (numpy reduces a trailing axis of 3 slowly: this is 5x faster
    # for the same numbers); the ray enters the box at the latest slab entry, leaves at the first exit.
    near = np.full(gh * gw, -np.inf)
    far = np.full(gh * gw, np.inf)
    for axis in range(3):
        da, inv = directions[axis], inverses[axis]
        with np.errstate(invalid="ignore"):
            t1 = (lo[axis] - o[axis]) * inv
            t2 = (hi[axis] - o[axis]) * inv
        # A ray parallel to a slab (d = 0) is inside it for all t or for none.
        parallel = da == 0
        inside_slab = lo[axis] <= o[axis] <= hi[axis]
        np.maximum(near, np.where(parallel, -np.inf if inside_slab else np.inf, np.minimum(t1, t2)), out=near)
        np.minimum(far, np.where(parallel, np.inf if inside_slab else -np.inf, np.maximum(t1, t2)), out=far)
    hit = (far >= np.maximum(near, 0.0)).reshape(gh, gw).astype(np.uint8)
    cells = -(-(step if margin_px is None else int(margin_px)) // step)  # margin in grid cells, rounded up
    if cells > 0 and hit.any():
        hit = cv2.dilate(hit, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cells + 1,) * 2))
    if shape is not None and tuple(shape) != (h, w):
        # Pixel x of the full-size mask is grid cell x // step (the last cell replicated); pixel x' of
        # its nearest-neighbour resize is pixel floor(x' / (w' / w)) of it, as OpenCV computes it.
        rows = np.minimum(_nearest_sources(shape[0], h) // step, gh - 1)
        cols = np.minimum(_nearest_sources(shape[1], w) // step, gw - 1)
        return hit.take(rows, axis=0).take(cols, axis=1) > 0  # two takes: 6x faster than np.ix_, same pixels
    mask = cv2.resize(hit, (gw * step, gh * step), interpolation=cv2.INTER_NEAREST)[:h, :w]
    if mask.shape != (h, w):
        mask = cv2.copyMakeBorder(mask, 0, h - mask.shape[0], 0, w - mask.shape[1], cv2.BORDER_REPLICATE)
    return mask.astype(bool)


def _nearest_sources(dst: int, src: int) -> np.ndarray:
    """(dst,) int64: the source index of each destination pixel of ``cv2.resize(..., INTER_NEAREST)``
    from ``src`` to ``dst`` pixels (``floor(x * (1 / (dst / src)))``, clipped: OpenCV's arithmetic)."""
    step = 1.0 / (dst / src)
    return np.minimum(np.floor(np.arange(dst) * step).astype(np.int64), src - 1)


def blind_cameras(cameras, volume: CaptureVolume | None = None, step: int = 8) -> list[int]:
    """Which cameras see none of the capture volume (a calibration fault: wrong R or t).

    A camera that sees no part of the box can contribute no silhouette, and the
    box is where the tracker looks for the subject first, so a capture with
    such a camera cannot be tracked: the subject behind the camera, or a
    translation in millimetres read as metres.

    Parameters
    ----------
    cameras : sequence of Camera
    volume : CaptureVolume, optional
        Default :meth:`CaptureVolume.from_cameras` (the tracker's first box).
    step : int
        Grid spacing of the cast rays, px (that of :func:`volume_mask`).

    Returns
    -------
    list of int
        Indices into ``cameras``; empty when every camera sees the box. Every
        camera is blind when the cameras give no finite box at all.
    """
    cameras = list(cameras)
    if volume is None:
        try:
            with np.errstate(all="ignore"):
                volume = CaptureVolume.from_cameras(cameras)
        except (ValueError, np.linalg.LinAlgError):  # no finite point near the optical axes
            return list(range(len(cameras)))
    return [i for i, camera in enumerate(cameras) if not volume_mask(camera, volume, step, margin_px=0).any()]
