"""The fitness inputs packed as flat arrays: image maps, camera constants, kinematic tables.

Both implementations (``reference``, ``kernel``) read the same packed arrays, so
that they see the same pixels, the same cameras and the same body.

- :class:`FitnessMaps` holds one frame's silhouette and edge maps of every
  camera concatenated into one flat float32 buffer each (a look-up is one index
  ``offset + row * width + col``), and the fixed-size subsample of observed
  foreground pixels that the bidirectional term tests against the model.
- :func:`camera_constants` packs each camera's projection constants in the order
  :meth:`hmcpso_dist.capture.camera.Camera.project` applies them.
- :class:`BodyTables` is the body's own public
  :class:`~hmcpso_dist.body.kinematic_tables.KinematicTables` (the kinematic tree as plain
  arrays, docs/method.md §1), which ``BodyModel.forward`` and the compiled
  kernel both read; a test proves they agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hmcpso_dist.body.kinematic_tables import KinematicTables

__all__ = [
    "FG_SAMPLES", "as_levels", "FitnessMaps", "BodyTables", "camera_constants", "camera_centres",
    "pick_points", "subsample_foreground", "subsample_points",
]

#: Observed foreground pixels per camera tested by the bidirectional term (§5 BiS).
FG_SAMPLES = 256


def subsample_points(silhouette: np.ndarray, count: int = FG_SAMPLES) -> tuple[np.ndarray, int]:
    """Up to ``count`` foreground pixels, evenly spread in raster order, and the foreground size.

    Deterministic (no random numbers): pixel ``floor((i + 0.5) N / count)`` of
    the ``N`` foreground pixels in row-major order, ``i = 0 .. count - 1``; all of
    them when ``N <= count``. The one rule for both the map builder
    (:class:`hmcpso_dist.imaging.maps.MapBuilder`, which sends the pick with the maps) and
    the fitness (:meth:`FitnessMaps.from_arrays`, which draws it when not given).

    Parameters
    ----------
    silhouette : np.ndarray, (h, w)
        Foreground where >= 0.5 (bool, uint8 0/255 or 0/1, or a [0, 1] float map; see :func:`as_levels`).
    count : int
        Wanted number of points.

    Returns
    -------
    points : np.ndarray, (min(count, N), 2) int32
        Pixel coordinates ``(u, v)`` = (column, row), sorted by v then u.
    n : int
        ``N``, the foreground pixel count.
    """
    levels = as_levels(silhouette, "silhouette", zero_one=True)
    return pick_points(np.flatnonzero(levels >= 128), levels.shape[1], count)


def pick_points(flat: np.ndarray, width: int, count: int = FG_SAMPLES) -> tuple[np.ndarray, int]:
    """:func:`subsample_points`' pick from the foreground's flat raster indices.

    Flat raster indices, then rows and columns of the picked ones only: the same
    points as ``np.nonzero``'s, in the same order, for a fifth of the time on a
    1088 x 1920 view.

    Parameters
    ----------
    flat : np.ndarray, (N,) int
        Row-major indices of the foreground pixels, increasing (``np.flatnonzero``).
    width : int
        The map's width, px.
    count : int

    Returns
    -------
    points : np.ndarray, (min(count, N), 2) int32
    n : int
        As :func:`subsample_points`'.
    """
    n = int(flat.size)
    if n > count:
        flat = flat[((np.arange(count) + 0.5) * (n / count)).astype(np.int64)]
    rows, cols = np.divmod(flat, width)
    return np.stack([cols, rows], axis=1).astype(np.int32), n


def subsample_foreground(silhouette: np.ndarray, count: int = FG_SAMPLES) -> np.ndarray:
    """The points of :func:`subsample_points` as the float pixel coordinates :class:`FitnessMaps` holds.

    Parameters
    ----------
    silhouette : np.ndarray, (h, w)
        As for :func:`subsample_points`.
    count : int
        Wanted number of points.

    Returns
    -------
    np.ndarray, (min(count, N), 2) float64
        ``(u, v)`` = (column, row) of pixel centres, sorted by v then u.
    """
    return subsample_points(silhouette, count)[0].astype(np.float64)


def as_levels(image, what: str, zero_one: bool = False) -> np.ndarray:
    """A map as uint8 levels, value = level / 255.

    bool -> 0 / 255; uint8 -> as is (with ``zero_one``, a map of only 0 and 1 -> 0 /
    255: a mask written as 0/1); floats are taken
    as [0, 1] values, clipped (NaN -> 0) and rounded to the nearest 1/255 (halves up).
    Levels, not floats, because the look-ups are memory-bound: four cameras'
    silhouette and edge maps are 2.6 MB as bytes (cache-resident) against 10 MB as
    float32, measured ~12 % faster per evaluation.

    Parameters
    ----------
    image : array_like, (h, w)
    what : str
        Named in the error for a wrong shape.
    zero_one : bool
        Read a uint8 map whose maximum is 1 as a 0/1 mask (silhouettes, not edge maps).

    Returns
    -------
    np.ndarray, (h, w) uint8, C-contiguous
    """
    a = np.asarray(image)
    if a.ndim != 2:
        raise ValueError(f"{what} must be a 2-D (h, w) map, got shape {a.shape}")
    if a.dtype == bool:
        return a.view(np.uint8) * np.uint8(255)
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a * np.uint8(255) if zero_one and a.size and a.max() <= 1 else a)
    # In float32, in place: a few passes over the image, not a dozen (this runs once per frame and camera).
    f = np.multiply(a, np.float32(255.0), dtype=np.float32)
    np.nan_to_num(f, copy=False, nan=0.0, posinf=255.0, neginf=0.0)
    np.clip(f, 0.0, 255.0, out=f)
    f += np.float32(0.5)
    return f.astype(np.uint8)  # truncation after +0.5: round half up


@dataclass(frozen=True, eq=False)
class FitnessMaps:
    """One frame's image evidence, flattened for the fitness look-ups.

    Attributes
    ----------
    sizes : np.ndarray, (n_cams, 2) int64
        ``(width, height)`` of each camera's maps, px.
    pixel_offsets : np.ndarray, (n_cams + 1,) int64
        Camera ``c``'s pixels are ``[pixel_offsets[c], pixel_offsets[c + 1])`` of the buffers.
    silhouette : np.ndarray, (sum of w * h,) uint8
        Foreground level (§3; value = level / 255), row-major per camera.
    edge : np.ndarray, (sum of w * h,) uint8
        Edge-map level (§4; value = level / 255), row-major per camera.
    fg_points : np.ndarray, (n_fg, 2) float64
        Observed foreground sample pixels ``(u, v)`` of all cameras, concatenated;
        each camera's sorted by v (then u), which the BiS coverage test relies on.
    fg_offsets : np.ndarray, (n_cams + 1,) int64
        Camera ``c``'s points are ``fg_points[fg_offsets[c]:fg_offsets[c + 1]]``.
    """

    sizes: np.ndarray
    pixel_offsets: np.ndarray
    silhouette: np.ndarray
    edge: np.ndarray
    fg_points: np.ndarray
    fg_offsets: np.ndarray

    @property
    def n_cameras(self) -> int:
        """Number of cameras."""
        return int(self.sizes.shape[0])

    @classmethod
    def from_arrays(cls, silhouettes: Sequence[np.ndarray], edges: Sequence[np.ndarray],
                    fg_points: Sequence[np.ndarray] | None = None, fg_samples: int = FG_SAMPLES) -> FitnessMaps:
        """Pack per-camera maps.

        Parameters
        ----------
        silhouettes : sequence of np.ndarray, (h_c, w_c) each
            Foreground maps: bool, uint8 (0-255) or float in [0, 1] (see :func:`as_levels`).
        edges : sequence of np.ndarray, (h_c, w_c) each
            Edge maps: uint8 (0-255) or float in [0, 1]; same sizes as the silhouettes.
        fg_points : sequence of np.ndarray, (k_c, 2) each, optional
            Observed foreground samples ``(u, v)`` px per camera; by default
            :func:`subsample_foreground` of each silhouette with ``fg_samples`` points.
        fg_samples : int
            Points per camera when ``fg_points`` is not given.

        Returns
        -------
        FitnessMaps
        """
        sils = [as_levels(s, "silhouette", zero_one=True) for s in silhouettes]
        eds = [as_levels(e, "edge map") for e in edges]
        if not sils or len(sils) != len(eds):
            raise ValueError("need one silhouette and one edge map per camera")
        for s, e in zip(sils, eds):
            if s.shape != e.shape:
                raise ValueError(f"silhouette {s.shape} and edge map {e.shape} differ in size")
        if fg_points is None:
            fg_points = [subsample_foreground(s, fg_samples) for s in sils]
        pts = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in fg_points]
        pts = [p[np.lexsort((p[:, 0], p[:, 1]))] for p in pts]
        if not all(np.all(np.isfinite(p)) for p in pts):
            raise ValueError("foreground points must be finite pixel coordinates")
        if len(pts) != len(sils):
            raise ValueError("need one set of foreground points per camera")
        sizes = np.array([[s.shape[1], s.shape[0]] for s in sils], dtype=np.int64)
        maps = cls(
            sizes=sizes,
            pixel_offsets=np.concatenate([[0], np.cumsum(sizes[:, 0] * sizes[:, 1])]).astype(np.int64),
            silhouette=np.concatenate([s.ravel() for s in sils]),
            edge=np.concatenate([e.ravel() for e in eds]),
            fg_points=np.ascontiguousarray(np.concatenate(pts)) if pts else np.zeros((0, 2)),
            fg_offsets=np.concatenate([[0], np.cumsum([p.shape[0] for p in pts])]).astype(np.int64),
        )
        for array in (maps.sizes, maps.pixel_offsets, maps.silhouette, maps.edge, maps.fg_points, maps.fg_offsets):
            array.setflags(write=False)
        return maps

    @classmethod
    def from_frame_maps(cls, maps, fg_samples: int = FG_SAMPLES) -> FitnessMaps:
        """Pack a :class:`hmcpso_dist.imaging.maps.FrameMaps` (its uint8 maps and foreground subsample).

        Parameters
        ----------
        maps : FrameMaps
            Uses ``silhouettes``, ``edges`` and, when present, ``point_lists()`` (the
            builder's own subsample); otherwise ``fg_samples`` points per camera are
            drawn here with :func:`subsample_foreground` (the same rule).
        fg_samples : int

        Returns
        -------
        FitnessMaps
        """
        points = maps.point_lists() if hasattr(maps, "point_lists") else None
        return cls.from_arrays(maps.silhouettes, maps.edges, fg_points=points, fg_samples=fg_samples)

    def check_cameras(self, cameras) -> None:
        """Raise ValueError unless ``cameras`` match these maps in number and image size."""
        cams = list(cameras)
        if len(cams) != self.n_cameras:
            raise ValueError(f"{len(cams)} cameras but maps for {self.n_cameras}")
        for c, cam in enumerate(cams):
            if tuple(int(v) for v in cam.size) != tuple(int(v) for v in self.sizes[c]):
                raise ValueError(f"camera {cam.name} is {tuple(cam.size)} px but its maps are {tuple(self.sizes[c])}")


def camera_constants(cameras) -> np.ndarray:
    """Projection constants of each camera, one row each.

    Returns
    -------
    np.ndarray, (n_cams, 22) float64
        ``R`` (9, row-major world -> camera), ``t`` (3, m), ``fx fy cx cy skew``
        (px), ``k1 k2 k3 p1 p2`` (OpenCV distortion; absent ``k3`` is 0).
    """
    rows = []
    for cam in cameras:
        k1, k2, p1, p2, k3 = (float(v) for v in np.pad(np.asarray(cam.dist, dtype=np.float64), (0, 5 - len(cam.dist))))
        K = np.asarray(cam.K, dtype=np.float64)
        rows.append(np.concatenate([np.asarray(cam.R, dtype=np.float64).ravel(), np.asarray(cam.t, dtype=np.float64),
                                    [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], k1, k2, k3, p1, p2]]))
    return np.ascontiguousarray(np.array(rows, dtype=np.float64))


def camera_centres(cameras) -> np.ndarray:
    """(n_cams, 3) float64 camera centres in world coordinates, metres."""
    return np.ascontiguousarray(np.array([np.asarray(c.center, dtype=np.float64) for c in cameras]))


# The kernel's view of a body is the body's own public table (hmcpso_dist.body.model).
BodyTables = KinematicTables
