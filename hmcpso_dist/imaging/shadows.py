"""The HSV shadow test of eq 12 (docs/method.md §3; Cucchiara et al., as in Sanin's ``ChromacityShadRem``).

A foreground pixel is a cast shadow when, against the background ``B``::

    omega <= I^V / B^V <= epsilon        (darker, but not black)
    (I^S - B^S) <= tau_S                  (not much more saturated)
    |I^H - B^H| <= tau_H                  (about the same hue; circular difference)

Units are OpenCV's 8-bit HSV: V and S in 0..255, H in 0..179 (half-degrees).
The defaults are [SN]'s (``ChromacityShadRemParams``: vThreshLower 0.3,
vThreshUpper 1, sThresh 40, hThresh 48), whose code converts with
``CV_BGR2HSV`` on 8-bit images and takes the hue difference as
``min(d, 180 - d)``: its 48 is already in OpenCV's 0..179 units (96 degrees),
so it is used as is, not rescaled. As [SN] with ``winSize = 1``, the hue and
saturation differences are averaged over the 3 x 3 window around the pixel
(one noisy pixel does not decide), the V ratio is the pixel's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["ShadowParams", "shadow_mask"]


@dataclass(frozen=True)
class ShadowParams:
    """Thresholds of eq 12 in OpenCV 8-bit HSV units (see the module docstring).

    Attributes
    ----------
    v_low, v_high : float
        omega and epsilon: the allowed range of ``I^V / B^V``.
    tau_s : float
        Largest saturation increase, 0..255 units.
    tau_h : float
        Largest circular hue difference, 0..179 units (half-degrees).
    window : int
        Side of the averaging window of the hue and saturation differences (odd; 1 = none).
    enabled : bool
        False: no pixel is a shadow.
    floor_only : bool
        Test only the pixels that see the floor of the capture volume (see
        :meth:`hmcpso_dist.imaging.maps.MapBuilder.set_volume`): the subject's cast
        shadows fall on the floor around the feet, while the colour rule alone
        also takes skin in front of a beige wall (same hue, a little darker, a
        little more saturated) for a shadow -- on the real capture it removed
        a third of the subject in one view.
    floor_height_m : float
        Height of the floor slab whose pixels are tested, metres above the volume's bottom.
    highlight : float
        Also take pixels up to this much *brighter* than the background, with
        the same hue and saturation tests, for a lighting change (an extension
        of eq 12: light reflected off the subject, or a window, brightens the
        floor around the feet; 1.0 = off, the paper's rule). On the real capture
        1.3 cut the false foreground of the worst view from 7 % to 4 % for a
        0.4 % loss of the subject.
    """

    v_low: float = 0.3
    v_high: float = 1.0
    tau_s: float = 40.0
    tau_h: float = 48.0
    window: int = 3
    enabled: bool = True
    floor_only: bool = True
    floor_height_m: float = 0.3
    highlight: float = 1.3


def shadow_mask(image: np.ndarray, background: np.ndarray | None, candidates: np.ndarray,
                params: ShadowParams = ShadowParams(), background_hsv: np.ndarray | None = None) -> np.ndarray:
    """Eq 12: which candidate pixels are cast shadows on the background.

    Parameters
    ----------
    image : np.ndarray, (h, w, 3) uint8 BGR
        The frame (gain-corrected like the foreground test).
    background : np.ndarray, (h, w, 3) uint8 BGR, or None with ``background_hsv``
        The background to compare with (the best-matching component's mean).
    candidates : np.ndarray, (h, w) bool
        Pixels to test (the eq-11 foreground, within the floor's image when
        ``params.floor_only``); others are never shadows.
    params : ShadowParams
    background_hsv : np.ndarray, (h, w, 3) uint8, optional
        ``background`` in OpenCV's HSV, where the caller keeps it (a background model's means
        are the same every frame); converted here otherwise (the conversion is per pixel, so
        either gives the same bytes).

    Returns
    -------
    np.ndarray, (h, w) bool
        Shadow pixels (a subset of ``candidates``).
    """
    out = np.zeros(candidates.shape, bool)
    if not params.enabled:
        return out
    # Only the candidates' bounding box (plus the averaging window) needs HSV.
    x, y, w, h = cv2.boundingRect(candidates.view(np.uint8))
    if w == 0 or h == 0:
        return out
    r = int(params.window) // 2
    H, W = candidates.shape
    ys, xs = slice(max(0, y - r), min(H, y + h + r)), slice(max(0, x - r), min(W, x + w + r))
    # Each channel as a plane of its own: every step below reads contiguous bytes.
    h_i, s_i, v_i = cv2.split(cv2.cvtColor(np.ascontiguousarray(image[ys, xs]), cv2.COLOR_BGR2HSV))
    h_b, s_b, v_b = cv2.split(cv2.cvtColor(np.ascontiguousarray(background[ys, xs]), cv2.COLOR_BGR2HSV)
                              if background_hsv is None else np.ascontiguousarray(background_hsv[ys, xs]))
    vi = v_i.astype(np.float32)
    vb = v_b.astype(np.float32)
    # ratio in [v_low, v_high]  <=>  v_low * B <= I <= v_high * B, with B > 0
    dark = (vi >= params.v_low * vb) & (vi <= max(params.v_high, params.highlight) * vb) & (vb > 0)
    dh = cv2.absdiff(h_i, h_b)
    dh = np.minimum(dh, 180 - dh).astype(np.float32)  # OpenCV hue wraps at 180
    ds = cv2.subtract(s_i, s_b, dtype=cv2.CV_32F)  # 8-bit levels: the difference is exact in float32
    if params.window > 1:
        k = (int(params.window), int(params.window))
        dh = cv2.blur(dh, k, borderType=cv2.BORDER_REPLICATE)
        ds = cv2.blur(ds, k, borderType=cv2.BORDER_REPLICATE)
    out[ys, xs] = candidates[ys, xs] & dark & (dh <= params.tau_h) & (ds <= params.tau_s)
    return out
