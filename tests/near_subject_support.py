"""A near subject in HD views, drawn with numpy and OpenCV: cameras in a ring aimed at the
subject, a textured background, a person-sized box painted in with its shadow, sensor noise.
For the tests of the maps' working resolution, which the synthetic renders (subjects a third
of the view tall) do not reach."""

from __future__ import annotations

import math

import cv2
import numpy as np

from hmcpso_dist.capture.camera import Camera


def looking_at(size, centre, target, f, name="cam_01") -> Camera:
    """A pinhole camera at ``centre`` aimed at ``target`` (world Z up), focal length ``f`` px."""
    z = np.asarray(target, float) - np.asarray(centre, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1]])
    return Camera(name, size, K, np.zeros(4), R, -R @ np.asarray(centre, float))


def ring(size, f, distance=4.0, n=3) -> list[Camera]:
    """``n`` cameras ``distance`` m around the origin at 1.4 m, aimed at (0, 0, 0.9)."""
    angles = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return [looking_at(size, (distance * math.cos(a), distance * math.sin(a), 1.4), (0.0, 0.0, 0.9), f,
                       f"cam_{i + 1:02d}") for i, a in enumerate(angles)]


def textured(size, seed) -> np.ndarray:
    """(h, w, 3) float32 smooth colour blotches with fine texture, for ``size`` (w, h)."""
    w, h = size
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.uniform(50, 200, (9, 6, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return base + cv2.GaussianBlur(rng.normal(0, 14, (h, w, 3)).astype(np.float32), (0, 0), 2.0)


def frame_of(camera: Camera, room: np.ndarray, seed: int, at=(0.0, 0.0)) -> np.ndarray:
    """``room`` with a 0.4 x 0.4 x 1.7 m box at ``at`` painted in, a shadow beside it, and noise."""
    h, w = room.shape[:2]
    x, y = at
    img = room.copy()
    floor = np.array([[x + 0.2, y - 0.3, 0], [x + 0.9, y - 0.3, 0], [x + 0.9, y + 0.3, 0], [x + 0.2, y + 0.3, 0]])
    uv, _ = camera.project(floor)
    shade = np.zeros((h, w), np.float32)
    cv2.fillConvexPoly(shade, np.rint(uv).astype(np.int32), 1.0)
    img *= (1.0 - 0.4 * cv2.GaussianBlur(shade, (0, 0), 3.0))[..., None]
    corners = np.array([[x + dx, y + dy, z] for dx in (-0.2, 0.2) for dy in (-0.2, 0.2) for z in (0.0, 1.7)])
    uv, _ = camera.project(corners)
    person = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(person, cv2.convexHull(np.rint(uv).astype(np.int32)), 1)
    img[person > 0] = (40, 60, 200)
    img += np.random.default_rng(seed).normal(0, 2.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
