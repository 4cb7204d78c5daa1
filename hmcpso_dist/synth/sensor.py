"""The camera's sensor: scene radiance in grey levels -> an 8-bit BGR image.

Vignetting (from the plate), a global gain (the light's flicker), a slight
optical blur and Gaussian noise per pixel and channel, then rounding and
clipping. The noise comes from OpenCV's generator (several times faster than
numpy's for a full frame), seeded per view from ``SeedSequence`` ids, so a view
is the same whatever order views are rendered in.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["noise_seed", "sensor"]


def noise_seed(*ids: int) -> int:
    """A 31-bit seed for OpenCV's generator from ``SeedSequence(ids)``."""
    return int(np.random.SeedSequence([int(i) for i in ids]).generate_state(1)[0] & 0x7FFFFFFF)


def sensor(radiance: np.ndarray, vignette: np.ndarray, gain: float, noise_sigma: float, seed: int,
           blur_sigma: float = 0.5) -> np.ndarray:
    """Scene radiance -> an 8-bit camera image.

    ``clip(round(blur(radiance * vignette * gain) + N(0, noise_sigma^2)))``, independent
    noise per pixel and channel.

    Parameters
    ----------
    radiance : np.ndarray, shape (h, w, 3) float32
        Grey levels before the sensor.
    vignette : np.ndarray, shape (h, w, 1) float32
    gain : float
        Global gain (flicker), ~1.
    noise_sigma : float
        Sensor noise standard deviation, grey levels.
    seed : int
        Seeds the noise (see :func:`noise_seed`).
    blur_sigma : float
        Optical blur, px (0: none).

    Returns
    -------
    np.ndarray, shape (h, w, 3) uint8 BGR
    """
    img = radiance * (vignette * np.float32(gain))
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        noise = np.empty(img.shape, np.float32)
        cv2.setRNGSeed(int(seed))
        cv2.randn(noise.reshape(img.shape[0], -1), 0.0, float(noise_sigma))
        img += noise
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
