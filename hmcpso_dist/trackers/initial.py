"""The truncated pose that seeds automatic initialisation (§10, Fig 4 of [P]).

docs/method.md §11: a neutral standing pose with the root at the centroid of
the silhouette rays. Each camera's silhouette centroid back-projects to a ray;
the point nearest to all rays (least squares) is where the subject stands. The
heading is left to the initialisation's yaw hypotheses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmcpso_dist.body import BodyModel
from hmcpso_dist.camera import Camera


def silhouette_centroids(silhouettes: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and pixel count of each camera's foreground.

    Parameters
    ----------
    silhouettes : sequence of numpy.ndarray, each (h, w)
        Foreground where > 0.

    Returns
    -------
    centroids : numpy.ndarray, shape (n_cams, 2)
        (u, v) pixels; NaN where a view has no foreground.
    counts : numpy.ndarray, shape (n_cams,)
    """
    centroids = np.full((len(silhouettes), 2), np.nan)
    counts = np.zeros(len(silhouettes))
    for c, mask in enumerate(silhouettes):
        v, u = np.nonzero(np.asarray(mask) > 0)
        counts[c] = u.size
        if u.size:
            centroids[c] = (u.mean(), v.mean())
    return centroids, counts


def pixel_rays(camera: Camera, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rays through pixels, distortion removed by fixed-point iteration.

    Parameters
    ----------
    uv : numpy.ndarray, shape (n, 2)

    Returns
    -------
    origin : numpy.ndarray, shape (3,)
        The camera centre.
    directions : numpy.ndarray, shape (n, 3)
        Unit directions in world coordinates.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    K = camera.K
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    distorted = np.stack([x, y], axis=1)
    normal = distorted.copy()
    dist = np.zeros(5)
    dist[: camera.dist.size] = camera.dist
    k1, k2, p1, p2, k3 = dist
    for _ in range(20):  # undistortion has no closed form; this converges for lens-like distortion
        a, b = normal[:, 0], normal[:, 1]
        r2 = a * a + b * b
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        dx = 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
        dy = p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
        normal = np.stack([(distorted[:, 0] - dx) / radial, (distorted[:, 1] - dy) / radial], axis=1)
    rays_camera = np.concatenate([normal, np.ones((normal.shape[0], 1))], axis=1)
    directions = rays_camera @ camera.R  # R^T applied to row vectors
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return camera.center, directions


def nearest_point_to_rays(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The point with the least summed squared distance to lines ``origin + s direction``.

    Parameters
    ----------
    origins, directions : numpy.ndarray, shape (n, 3)
        At least two non-parallel rays.

    Returns
    -------
    numpy.ndarray, shape (3,)
    """
    eye = np.eye(3)
    projectors = eye[None] - directions[:, :, None] * directions[:, None, :]
    A = projectors.sum(axis=0)
    b = np.einsum("nij,nj->i", projectors, origins)
    return np.linalg.lstsq(A, b, rcond=None)[0]


def truncated_pose(model: BodyModel, cameras: Sequence[Camera], silhouettes: Sequence[np.ndarray],
                   min_pixels: int = 50) -> np.ndarray:
    """A neutral standing pose at the silhouettes' ray centroid (yaw 0).

    Views with fewer than ``min_pixels`` foreground pixels are ignored. With
    fewer than two usable views the subject is assumed at the point nearest to
    every camera's optical axis (the middle of the capture volume).

    Returns
    -------
    numpy.ndarray, shape (n_dof,)
    """
    centroids, counts = silhouette_centroids(silhouettes)
    origins, directions = [], []
    for camera, uv, count in zip(cameras, centroids, counts):
        if count >= min_pixels:
            origin, direction = pixel_rays(camera, uv[None])
            origins.append(origin)
            directions.append(direction[0])
    if len(origins) < 2:
        origins = [camera.center for camera in cameras]
        directions = [camera.R[2] for camera in cameras]  # optical axes in world
    point = nearest_point_to_rays(np.array(origins), np.array(directions))
    return model.neutral_pose(root=(float(point[0]), float(point[1]), None), yaw=0.0)
