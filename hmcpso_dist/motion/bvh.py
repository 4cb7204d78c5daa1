"""BVH motion files: parse the hierarchy and motion, compute world joint positions.

Written for the CMU Graphics Lab clips in the cgspeed/Hahne "MotionBuilder-friendly"
conversion (``/work/shared/data/cmu_mocap``, see its README): 31 joints, root channels
``Xposition Yposition Zposition Zrotation Yrotation Xrotation``, the others
``Zrotation Yrotation Xrotation``, degrees, Y up, 120 Hz, CMU length units, and a
reference T-pose added as frame 1. The parser itself accepts any channel order and
any joint having position channels.

Axis mapping (BVH -> our world, :data:`BVH_TO_WORLD`)
-----------------------------------------------------
world (x, y, z) = BVH (Z, X, Y). In the CMU T-pose the subject faces BVH +Z and its
left is BVH +X; under this mapping it faces world +X, its left is world +Y and up is
world +Z, which is the body model's zero-pose convention (docs/method.md §1). The mapping
is a cyclic permutation of the axes, so its determinant is +1: right-handed frames
stay right-handed and rotations stay rotations.

Joint world transforms follow the BVH convention: a joint's position is its
parent's position plus the parent's world rotation applied to (OFFSET + position
channels), and its world rotation is the parent's times the product of the
elementary rotations in channel order (``Zrotation Yrotation Xrotation`` gives
``Rz @ Ry @ Rx``). End sites become joints named ``<parent>_End`` without channels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.motion.clip import MocapClip, axis_rotations, resample

#: CMU length unit in metres (README: 07_01 T-pose hip height 15.75 units = 0.889 m).
CMU_UNIT_M = 0.0564444

#: world = BVH_TO_WORLD @ bvh: world (x, y, z) = BVH (Z, X, Y); det = +1.
BVH_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_ROTATION_CHANNELS = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
_POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass(frozen=True)
class BvhSkeleton:
    """The HIERARCHY section of a BVH file.

    Attributes
    ----------
    names : tuple of str
        Joint names in file order (parents before children); end sites are named
        ``<parent>_End``.
    parents : ndarray, (n_joints,) int
        Index of each joint's parent, -1 for the root.
    offsets : ndarray, (n_joints, 3) float
        OFFSET of each joint from its parent, file units and file axes.
    channels : tuple of tuple of str
        Channel names of each joint in file order (empty for end sites).
    channel_start : ndarray, (n_joints,) int
        Column of each joint's first channel in a MOTION row (-1 for none).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    channel_start: np.ndarray

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (KeyError naming it when absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r} in the BVH skeleton") from None


@dataclass(frozen=True)
class BvhClip:
    """A parsed BVH file, as written (units, axes and all frames of the file).

    Attributes
    ----------
    path : Path
    skeleton : BvhSkeleton
    frame_time : float
        Seconds per frame.
    motion : ndarray, (n_frames, n_channels) float
        The MOTION rows: positions in file units, rotations in degrees.
    """

    path: Path
    skeleton: BvhSkeleton
    frame_time: float
    motion: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their line numbers."""

    def __init__(self, path: Path, lines: list[str]):
        self.path = path
        self.items = [(tok, i + 1) for i, line in enumerate(lines) for tok in line.split()]
        self.pos = 0

    def fail(self, message: str, line: int | None = None) -> HmcpsoError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return HmcpsoError(f"{self.path}: line {line}: {message}")

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.fail(f"unexpected end of the HIERARCHY, expected {what}")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> None:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.fail(f"expected {word!r}, found {tok!r}", line)

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.fail(f"expected a number for {what}, found {tok!r}", line) from None
        if not math.isfinite(value):
            raise self.fail(f"{what} is not finite ({tok!r})", line)
        return value

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None


def _joint_name(tokens: _Tokens, kind: str, stack: list[int], names: list[str]) -> str:
    """The next joint's name; an End Site is named after its joint (``<joint>_End``)."""
    if kind == "End":
        tok, line = tokens.next("'Site'")
        if tok != "Site":
            raise tokens.fail(f"expected 'Site' after 'End', found {tok!r}", line)
        if not stack:
            raise tokens.fail("End Site outside a joint", line)
        name = f"{names[stack[-1]]}_End"
    else:
        name, _ = tokens.next("a joint name")
    if name in names:
        raise tokens.fail(f"duplicate joint name {name!r}")
    return name


def _joint_channels(tokens: _Tokens, name: str) -> tuple[str, ...]:
    """A joint's ``CHANNELS n c1 ... cn`` line: known, unrepeated channel names."""
    tokens.expect("CHANNELS")
    count_tok, line = tokens.next("a channel count")
    if not count_tok.isdigit():
        raise tokens.fail(f"bad channel count {count_tok!r} for {name}", line)
    chans = tuple(tokens.next(f"a channel name of {name}")[0] for _ in range(int(count_tok)))
    for c in chans:
        if c not in _ROTATION_CHANNELS and c not in _POSITION_CHANNELS:
            raise tokens.fail(f"unknown channel {c!r} for {name}")
    if len(set(chans)) != len(chans):
        raise tokens.fail(f"repeated channel for {name}")
    return chans


def _next_child(tokens: _Tokens, stack: list[int], end_site: list[bool]) -> str | None:
    """After a joint's header: close braces until a child starts (its kind,
    ``"JOINT"`` or ``"End"``), or None once the root has closed."""
    while True:
        tok, line = tokens.next("'JOINT', 'End Site' or '}'")
        if tok == "}":
            stack.pop()
            if not stack:
                return None
            continue
        if tok in ("JOINT", "End"):
            if end_site[stack[-1]]:
                raise tokens.fail("an End Site cannot have children", line)
            return tok
        raise tokens.fail(f"expected 'JOINT', 'End Site' or '}}', found {tok!r}", line)


def _parse_hierarchy(tokens: _Tokens) -> BvhSkeleton:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []
    end_site: list[bool] = []

    tokens.expect("HIERARCHY")
    tokens.expect("ROOT")
    # Iterative descent: a stack of open joints; parents are always written before children.
    stack: list[int] = []
    kind: str | None = "ROOT"
    while kind is not None:
        name = _joint_name(tokens, kind, stack, names)
        tokens.expect("{")
        tokens.expect("OFFSET")
        offset = tuple(tokens.number(f"the OFFSET of {name}") for _ in range(3))
        names.append(name)
        parents.append(stack[-1] if stack else -1)
        offsets.append(offset)  # type: ignore[arg-type]
        channels.append(() if kind == "End" else _joint_channels(tokens, name))
        end_site.append(kind == "End")
        stack.append(len(names) - 1)
        kind = _next_child(tokens, stack, end_site)
    if tokens.peek() is not None:
        tok, line = tokens.next("")
        raise tokens.fail(f"unexpected {tok!r} after the root joint closed", line)
    starts = np.cumsum([0] + [len(c) for c in channels])[:-1]
    channel_start = np.where([len(c) > 0 for c in channels], starts, -1).astype(np.int64)
    return BvhSkeleton(
        names=tuple(names),
        parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64),
        channels=tuple(channels),
        channel_start=channel_start,
    )


def read_bvh(path: str | Path) -> BvhClip:
    """Parse a BVH file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    BvhClip
        Everything as written: all frames (the CMU T-pose frame 1 included),
        file units, degrees, file axes.

    Raises
    ------
    HmcpsoError
        One line naming the file (and the line) and the fault: missing sections,
        bad tokens, unknown channels, a frame row with the wrong number of values,
        fewer rows than ``Frames:``, non-finite values, a non-positive frame time.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise HmcpsoError(f"{path}: cannot read the BVH file ({exc.strerror or exc})") from None
    lines = text.splitlines()
    motion_line = next((i for i, line in enumerate(lines) if line.strip() == "MOTION"), None)
    if not text.lstrip().startswith("HIERARCHY"):
        raise HmcpsoError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
    if motion_line is None:
        raise HmcpsoError(f"{path}: no MOTION section")
    skeleton = _parse_hierarchy(_Tokens(path, lines[:motion_line]))

    def header(index: int, key: str) -> str:
        if index >= len(lines) or not lines[index].strip().startswith(key):
            raise HmcpsoError(f"{path}: line {index + 1}: expected '{key}' after MOTION")
        return lines[index].strip()[len(key):].strip()

    frames_text = header(motion_line + 1, "Frames:")
    time_text = header(motion_line + 2, "Frame Time:")
    try:
        n_frames = int(frames_text)
        frame_time = float(time_text)
    except ValueError:
        raise HmcpsoError(
            f"{path}: line {motion_line + 2}: bad 'Frames:' or 'Frame Time:' value "
            f"({frames_text!r}, {time_text!r})") from None
    if n_frames < 1:
        raise HmcpsoError(f"{path}: line {motion_line + 2}: 'Frames: {n_frames}' holds no frame")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise HmcpsoError(f"{path}: line {motion_line + 3}: frame time {frame_time} is not positive")

    first = motion_line + 3
    rows = [(i, line.split()) for i, line in enumerate(lines[first:], start=first) if line.strip()]
    if len(rows) < n_frames:
        raise HmcpsoError(f"{path}: 'Frames: {n_frames}' but only {len(rows)} frame rows")
    rows = rows[:n_frames]
    width = skeleton.n_channels
    for i, values in rows:
        if len(values) != width:
            raise HmcpsoError(
                f"{path}: line {i + 1}: {len(values)} values in a frame row, the hierarchy has {width} channels")
    try:
        motion = np.array([values for _, values in rows], dtype=np.float64).reshape(n_frames, width)
    except ValueError:
        bad = next(i for i, values in rows if not _all_numbers(values))
        raise HmcpsoError(f"{path}: line {bad + 1}: a frame row holds a value that is not a number") from None
    if not np.all(np.isfinite(motion)):
        bad = rows[int(np.argwhere(~np.isfinite(motion))[0, 0])][0]
        raise HmcpsoError(f"{path}: line {bad + 1}: a frame row holds a non-finite value")
    return BvhClip(path=path, skeleton=skeleton, frame_time=frame_time, motion=motion)


def _all_numbers(values: list[str]) -> bool:
    try:
        [float(v) for v in values]
    except ValueError:
        return False
    return True


def bvh_forward(skeleton: BvhSkeleton, motion: np.ndarray, return_rotations: bool = False):
    """World joint positions of every frame, in the file's units and axes.

    Vectorised over frames; the only Python loop is over joints.

    Parameters
    ----------
    skeleton : BvhSkeleton
    motion : ndarray, (n_frames, n_channels)
        MOTION rows (degrees for rotations).
    return_rotations : bool
        Also return each joint's world rotation.

    Returns
    -------
    positions : ndarray, (n_frames, n_joints, 3)
    rotations : ndarray, (n_frames, n_joints, 3, 3)
        Only with ``return_rotations``: joint frame -> file frame.
    """
    motion = np.asarray(motion, dtype=np.float64)
    n = motion.shape[0]
    positions = np.zeros((n, skeleton.n_joints, 3))
    rotations = np.zeros((n, skeleton.n_joints, 3, 3))
    identity = np.broadcast_to(np.eye(3), (n, 3, 3))
    for j in range(skeleton.n_joints):
        parent = int(skeleton.parents[j])
        local_t = np.broadcast_to(skeleton.offsets[j], (n, 3)).copy()
        local_r = identity
        start = int(skeleton.channel_start[j])
        for k, channel in enumerate(skeleton.channels[j]):
            column = motion[:, start + k]
            if channel in _POSITION_CHANNELS:
                local_t[:, _POSITION_CHANNELS[channel]] += column
            else:
                local_r = local_r @ axis_rotations(_ROTATION_CHANNELS[channel], np.radians(column))
        if parent < 0:
            positions[:, j] = local_t
            rotations[:, j] = local_r
        else:
            parent_r = rotations[:, parent]
            positions[:, j] = positions[:, parent] + np.einsum("nij,nj->ni", parent_r, local_t)
            rotations[:, j] = parent_r @ local_r
    return (positions, rotations) if return_rotations else positions


def load_bvh_positions(path: str | Path, fps: float = 60.0, *, scale: float = CMU_UNIT_M,
                       drop_first: bool = True, recentre: bool = True) -> MocapClip:
    """Read a CMU BVH clip as world joint positions in metres, Z up.

    Steps: parse; drop frame 1 (the conversion's T-pose) when ``drop_first``;
    forward kinematics at the file's rate; scale to metres; map the axes with
    :data:`BVH_TO_WORLD`; resample to ``fps``; recentre.

    Recentring: CMU takes do not start at the origin. The horizontal (x, y)
    centre of the root joint's bounding box over the clip is moved onto the
    world origin, so the path runs through the capture centre and the subject
    stays in the synthetic cameras' view; heights are kept (the floor stays at
    z = 0). The shift applied is returned in ``MocapClip.shift``.

    Parameters
    ----------
    path : str or Path
        A ``.bvh`` file.
    fps : float
        Output frame rate, Hz (60 takes every second frame of a 120 Hz clip).
    scale : float
        File units to metres (CMU: 0.0564444).
    drop_first, recentre : bool

    Returns
    -------
    MocapClip
        ``positions`` (n_frames, n_joints, 3), metres, world axes.

    Raises
    ------
    HmcpsoError
        A malformed file (see :func:`read_bvh`), or too few frames.
    """
    if not (fps > 0):
        raise HmcpsoError(f"{path}: frame rate must be positive, got {fps}")
    clip = read_bvh(path)
    motion = clip.motion[1:] if drop_first else clip.motion
    if motion.shape[0] < 1:
        raise HmcpsoError(f"{clip.path}: no frames left after dropping the T-pose frame 1")
    positions, rotations = bvh_forward(clip.skeleton, motion, return_rotations=True)
    rest = bvh_forward(clip.skeleton, clip.motion[:1])[0] * scale @ BVH_TO_WORLD.T
    world = resample(positions * scale @ BVH_TO_WORLD.T, clip.fps, fps)
    # Rotations in world axes; a non-integer rate ratio blends neighbouring
    # matrices linearly (not exactly orthonormal; they serve for directions).
    rotations = resample(BVH_TO_WORLD @ rotations @ BVH_TO_WORLD.T, clip.fps, fps)
    out = MocapClip(path=clip.path, joint_names=clip.skeleton.names, positions=world, fps=float(fps),
                    shift=np.zeros(3), rotations=rotations, rest_positions=rest)
    return out.recentred() if recentre else out
