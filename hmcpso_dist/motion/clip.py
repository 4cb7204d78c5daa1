"""Motion-capture clips as world joint positions, shared by the BVH and ASF/AMC readers."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class MocapClip:
    """World joint positions of a motion-capture clip, ready to retarget.

    Attributes
    ----------
    path : Path
        The source file.
    joint_names : tuple of str
        As in the BVH skeleton (end sites ``<parent>_End``).
    positions : ndarray, (n_frames, n_joints, 3) float
        World positions, metres, Z up, subject facing +X in the T-pose.
    fps : float
        Frame rate of ``positions``.
    shift : ndarray, (3,)
        World translation already added to every position (the horizontal
        recentring, see :func:`load_bvh_positions`).
    rotations : ndarray, (n_frames, n_joints, 3, 3)
        Joint frame -> world rotations, expressed in world axes
        (``BVH_TO_WORLD @ R_bvh @ BVH_TO_WORLD.T``); joint frame axes are the
        BVH ones (a bone's rest direction is its child's OFFSET).
    rest_positions : ndarray, (n_joints, 3)
        A reference pose standing with flat feet, world metres (before the
        recentring): the T-pose frame 1 of a CMU BVH file, the all-zero pose of
        an ASF skeleton.
    """

    path: Path
    joint_names: tuple[str, ...]
    positions: np.ndarray
    fps: float
    shift: np.ndarray
    rotations: np.ndarray
    rest_positions: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    def head(self, n: int) -> "MocapClip":
        """The first ``n`` frames."""
        return replace(self, positions=self.positions[:n], rotations=self.rotations[:n])

    def scaled(self, factor: float) -> "MocapClip":
        """Positions scaled by ``factor`` about the world origin (rotations unchanged)."""
        return replace(self, positions=self.positions * factor, shift=self.shift * factor,
                       rest_positions=self.rest_positions * factor)

    def recentred(self) -> "MocapClip":
        """The clip moved horizontally so that the bounding box of the root joint's
        path (joint 0) is centred on the world origin; heights unchanged. CMU takes
        do not start at the origin; this keeps the subject in the middle of the
        synthetic cameras' view. The shift is added to ``shift``."""
        root = self.positions[:, 0, :2]
        move = np.zeros(3)
        move[:2] = -0.5 * (root.min(axis=0) + root.max(axis=0))
        return replace(self, positions=self.positions + move, shift=self.shift + move)

    def joint(self, name: str) -> np.ndarray:
        """Positions (n_frames, 3) of the joint ``name``, metres."""
        try:
            return self.positions[:, self.joint_names.index(name)]
        except ValueError:
            raise KeyError(f"no joint {name!r} in {self.path.name}") from None


def axis_rotations(axis: int, angles_rad: np.ndarray) -> np.ndarray:
    """Right-handed rotations (n, 3, 3) about a coordinate axis (0=x, 1=y, 2=z) by angles (n,) rad."""
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    out = np.zeros(angles_rad.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i] = c
    out[:, j, j] = c
    out[:, i, j] = -s
    out[:, j, i] = s
    return out


def resample(positions: np.ndarray, source_fps: float, fps: float) -> np.ndarray:
    """Resample per-frame positions to another rate.

    An integer ratio (120 Hz -> 60 Hz) takes every k-th frame exactly; any other
    ratio interpolates linearly between neighbouring frames. Frame 0 is kept and
    the output spans the source's duration: ``floor((n - 1) * fps / source_fps) + 1``
    frames.

    Parameters
    ----------
    positions : ndarray, (n_frames, ...)
    source_fps, fps : float
        Frame rates, Hz.

    Returns
    -------
    ndarray, (n_out, ...)
    """
    n = positions.shape[0]
    ratio = source_fps / fps
    n_out = int(math.floor((n - 1) / ratio + 1e-9)) + 1
    if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
        return positions[:: int(round(ratio))][:n_out].copy()
    x = np.arange(n_out) * ratio
    lo = np.minimum(np.floor(x).astype(np.int64), n - 1)
    hi = np.minimum(lo + 1, n - 1)
    w = (x - lo).reshape((-1,) + (1,) * (positions.ndim - 1))
    return (1.0 - w) * positions[lo] + w * positions[hi]
