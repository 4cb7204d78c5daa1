"""Acclaim ASF skeleton + AMC motion (the CMU originals): world joint positions.

The ASF gives each bone a rest ``direction`` and ``length`` (in the root frame),
an ``axis`` (Euler angles and order, the bone's local frame C) and its ``dof``;
the AMC gives, per frame, each moving bone's values in ``dof`` order (degrees;
root: ``order`` of the ASF ``:root``). Per bone, with Euler matrices composed as
fixed-axis rotations applied in the listed order (``XYZ`` -> ``Rz Ry Rx``)::

    L_bone = L_parent @ C @ R(dof values) @ C^-1
    end    = parent end + length * L_bone @ direction

(the root: ``L_root = C_root R C_root^-1``, position = the root translation).
A bone's start is its parent's end.

The positions are returned as a :class:`~hmcpso_dist.motion.bvh.MocapClip` whose
joints carry the names of the CMU cgspeed BVH conversion (:data:`ASF_TO_BVH`:
``LeftUpLeg`` is the end of ``lhipjoint``, ``LeftLeg`` the end of ``lfemur``, ...),
so that :mod:`.retarget` treats both formats alike; units ``:units length``
(CMU: 0.45, i.e. inches / 0.45) become metres as 0.0254 / length, and the axes
map to the world as for BVH (:data:`~hmcpso_dist.motion.bvh.BVH_TO_WORLD`).
AMC files have no T-pose frame; the rest pose (all dofs 0) serves as reference.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.motion.bvh import BVH_TO_WORLD
from hmcpso_dist.motion.clip import MocapClip, axis_rotations, resample

#: BVH joint name -> the ASF bone ending there ("root": the root position).
ASF_TO_BVH: dict[str, str] = {
    "Hips": "root",
    "LeftUpLeg": "lhipjoint", "LeftLeg": "lfemur", "LeftFoot": "ltibia",
    "LeftToeBase": "lfoot", "LeftToeBase_End": "ltoes",
    "RightUpLeg": "rhipjoint", "RightLeg": "rfemur", "RightFoot": "rtibia",
    "RightToeBase": "rfoot", "RightToeBase_End": "rtoes",
    "Spine": "lowerback", "Spine1": "upperback", "Neck": "thorax", "Neck1": "lowerneck",
    "Head": "upperneck", "Head_End": "head",
    "LeftArm": "lclavicle", "LeftForeArm": "lhumerus", "LeftHand": "lradius", "LeftHandIndex1": "lwrist",
    "RightArm": "rclavicle", "RightForeArm": "rhumerus", "RightHand": "rradius", "RightHandIndex1": "rwrist",
}  # fmt: skip
_AMC_FPS = 120.0  # CMU capture rate; AMC files do not state it
_AXES = {"X": 0, "Y": 1, "Z": 2}


def _euler(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Fixed-axis rotations applied in ``order`` (e.g. "XYZ" -> Rz Ry Rx); angles (n, 3) in that order."""
    angles = np.radians(np.atleast_2d(angles_deg))
    out = np.broadcast_to(np.eye(3), (angles.shape[0], 3, 3))
    for k, axis in enumerate(order):
        out = axis_rotations(_AXES[axis], angles[:, k]) @ out
    return out


class _Bone:
    def __init__(self, name: str):
        self.name = name
        self.direction = np.zeros(3)
        self.length = 0.0
        self.axis = np.zeros(3)
        self.axis_order = "XYZ"
        self.dof: tuple[str, ...] = ()


def read_asf(path: str | Path) -> tuple[float, dict, dict[str, list[str]], tuple[str, ...]]:
    """Parse an ASF file.

    Returns
    -------
    length_unit : float
        ``:units length``: the file's length unit is inches / this (CMU: 0.45).
    bones : dict
        Bone name -> its direction, length, axis (angles and order) and dof
        names; including ``"root"`` (the root's orientation as its axis).
    children : dict[str, list[str]]
        From ``:hierarchy``.
    root_order : tuple of str
        The root's AMC columns, e.g. ``("TX", "TY", "TZ", "RX", "RY", "RZ")``.
    """
    path = Path(path)
    lines = _text_lines(path, "ASF")
    contents = _AsfContents()
    section = None
    for number, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        words = line.split()
        if words[0].startswith(":"):
            section = words[0]
            continue
        where = f"{path}: line {number}"
        try:
            contents.take(section, words, where)
        except (ValueError, IndexError):
            raise HmcpsoError(f"{where}: malformed {words[0]!r} entry") from None
    _check_skeleton(path, contents.bones, contents.children, contents.root_order)
    return contents.unit, contents.bones, contents.children, contents.root_order


def _text_lines(path: Path, kind: str) -> list[str]:
    """The lines of the ``kind`` (ASF, AMC) file ``path``; refused in one line if it cannot be read."""
    try:
        return path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise HmcpsoError(f"{path}: cannot read the {kind} file ({exc.strerror or exc})") from None


class _AsfContents:
    """What an ASF file has said so far, entry by entry (see :func:`read_asf`)."""

    def __init__(self):
        self.unit = 1.0
        self.root = _Bone("root")
        self.root_order: tuple[str, ...] = ()
        self.bones: dict[str, _Bone] = {"root": self.root}
        self.children: dict[str, list[str]] = {}
        self.bone: _Bone | None = None  # the one between ``begin`` and ``end`` of :bonedata

    def take(self, section: str | None, words: list[str], where: str) -> None:
        """One entry (its words) of ``section``; a malformed value raises ValueError or IndexError."""
        if section == ":units" and words[0] == "length":
            self.unit = float(words[1])
        elif section == ":root":
            self._take_root(words)
        elif section == ":bonedata":
            self._take_bone(words, where)
        elif section == ":hierarchy" and words[0] not in ("begin", "end"):
            self.children.setdefault(words[0], []).extend(words[1:])

    def _take_root(self, words: list[str]) -> None:
        if words[0] == "order":
            self.root_order = tuple(w.upper() for w in words[1:])
        elif words[0] == "axis":
            self.root.axis_order = words[1].upper()
        elif words[0] == "orientation":
            self.root.axis = np.array([float(w) for w in words[1:4]])

    def _take_bone(self, words: list[str], where: str) -> None:
        bone = self.bone
        if words[0] == "begin":
            self.bone = _Bone("")
        elif words[0] == "end":
            if bone is None or not bone.name:
                raise HmcpsoError(f"{where}: a bone without a name")
            self.bones[bone.name] = bone
            self.bone = None
        elif bone is not None and words[0] == "name":
            bone.name = words[1]
        elif bone is not None and words[0] == "direction":
            bone.direction = np.array([float(w) for w in words[1:4]])
        elif bone is not None and words[0] == "length":
            bone.length = float(words[1])
        elif bone is not None and words[0] == "axis":
            bone.axis = np.array([float(w) for w in words[1:4]])
            bone.axis_order = words[4].upper() if len(words) > 4 else "XYZ"
        elif bone is not None and words[0] == "dof":
            bone.dof = tuple(w.lower() for w in words[1:])


def _check_skeleton(path: Path, bones: dict, children: dict[str, list[str]], root_order: tuple[str, ...]) -> None:
    """Refuse an ASF without bones or hierarchy, with a hierarchy naming unknown bones, or without a root order."""
    if len(bones) < 2 or not children:
        raise HmcpsoError(f"{path}: no bones or no hierarchy (not an ASF file?)")
    for parent, kids in children.items():
        for name in [parent, *kids]:
            if name not in bones:
                raise HmcpsoError(f"{path}: the hierarchy names an unknown bone {name!r}")
    if not root_order:
        raise HmcpsoError(f"{path}: the :root section has no order")


def read_amc(path: str | Path) -> dict[str, np.ndarray]:
    """Parse an AMC file: per bone, its values (n_frames, n_values), degrees / file units."""
    path = Path(path)
    lines = _text_lines(path, "AMC")
    frames: list[dict[str, list[float]]] = []
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith(("#", ":")):
            continue
        words = line.split()
        if len(words) == 1 and words[0].isdigit():
            frames.append({})
            continue
        if not frames:
            raise HmcpsoError(f"{path}: line {number}: bone values before the first frame number")
        try:
            frames[-1][words[0]] = [float(w) for w in words[1:]]
        except ValueError:
            raise HmcpsoError(f"{path}: line {number}: a value of {words[0]!r} is not a number") from None
    if not frames:
        raise HmcpsoError(f"{path}: no frames")
    names = frames[0].keys()
    out = {}
    for name in names:
        rows = [f.get(name) for f in frames]
        if any(r is None or len(r) != len(rows[0]) for r in rows):
            raise HmcpsoError(f"{path}: bone {name!r} is missing or has a different count in some frame")
        out[name] = np.asarray(rows, dtype=np.float64)
    return out


def load_asf_amc_positions(asf: str | Path, amc: str | Path, fps: float = 60.0, *,
                           recentre: bool = True) -> MocapClip:
    """World joint positions of an ASF/AMC pair, metres, Z up, BVH-style joint names.

    Parameters
    ----------
    asf, amc : str or Path
    fps : float
        Output rate (the AMC is taken as CMU's 120 Hz).
    recentre : bool
        As :func:`~hmcpso_dist.motion.bvh.load_bvh_positions`.

    Returns
    -------
    MocapClip
        ``joint_names`` the keys of :data:`ASF_TO_BVH`; ``rotations`` the world
        frame of the bone starting at each joint (the root's at ``Hips``);
        ``rest_positions`` the pose with every dof at 0.
    """
    amc_path = Path(amc)
    unit, bones, children, root_order = read_asf(asf)
    values = read_amc(amc_path)
    if "root" not in values:
        raise HmcpsoError(f"{amc_path}: no root values")
    scale = 0.0254 / unit  # file length unit -> metres (CMU: 0.45 -> 0.0564444)

    missing = [b for b in ASF_TO_BVH.values() if b not in bones]
    if missing:
        raise HmcpsoError(f"{asf}: not a CMU skeleton (no bone {missing[0]!r})")
    names = tuple(ASF_TO_BVH)
    positions, rotations = _joint_arrays(*_forward_kinematics(bones, children, root_order, values["root"], values,
                                                              scale, amc_path, asf))
    rest, _ = _joint_arrays(*_forward_kinematics(bones, children, root_order, np.zeros((1, len(root_order))),
                                                 None, scale, amc_path, asf))
    positions = resample(positions, _AMC_FPS, fps)
    rotations = resample(rotations, _AMC_FPS, fps)
    if not np.all(np.isfinite(positions)):
        raise HmcpsoError(f"{amc_path}: non-finite joint positions")
    out = MocapClip(path=amc_path, joint_names=names, positions=positions, fps=float(fps), shift=np.zeros(3),
                    rotations=rotations, rest_positions=rest[0])
    return out.recentred() if recentre else out


def _forward_kinematics(bones: dict, children: dict[str, list[str]], root_order: tuple[str, ...],
                        root_values: np.ndarray, values: dict[str, np.ndarray] | None, scale: float,
                        amc_path: Path, asf) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Bone end positions and world frames (module docstring), one row per row of ``root_values``.

    Parameters
    ----------
    bones, children, root_order
        As :func:`read_asf` returns them.
    root_values : np.ndarray, (m, len(root_order))
        The root's AMC values per frame (zeros: the rest pose).
    values : dict or None
        :func:`read_amc`'s values of the other bones; None: every dof at 0.
    scale : float
        File length unit -> metres.
    amc_path, asf
        The files, for the messages.

    Returns
    -------
    ends : dict[str, np.ndarray]
        Bone name -> ``(m, 3)`` end positions, metres, in the file's axes.
    frames : dict[str, np.ndarray]
        Bone name -> ``(m, 3, 3)`` world frames ``L_bone``.
    """
    if root_values.shape[1] != len(root_order):
        raise HmcpsoError(f"{amc_path}: root has {root_values.shape[1]} values, the ASF order {len(root_order)}")
    m = root_values.shape[0]
    root_end, root_frame = _root_motion(bones["root"], root_order, root_values, scale)
    ends = {"root": root_end}
    frames = {"root": root_frame}
    stack = ["root"]
    while stack:
        parent = stack.pop()
        for name in children.get(parent, []):
            bone = bones[name]
            angles = np.zeros((m, 3)) if values is None else _bone_angles(name, bone, values, m, amc_path, asf)
            c = _euler(bone.axis, bone.axis_order)[0]
            local = _euler(angles[:, [_AXES[a] for a in bone.axis_order]], bone.axis_order)
            frames[name] = frames[parent] @ c @ local @ c.T
            ends[name] = ends[parent] + bone.length * scale * (frames[name] @ bone.direction)
            stack.append(name)
    return ends, frames


def _root_motion(root: _Bone, root_order: tuple[str, ...], root_values: np.ndarray,
                 scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The root's positions ``(m, 3)`` (metres) and world frames ``(m, 3, 3)`` from its AMC values ``(m, n)``."""
    m = root_values.shape[0]
    trans = np.zeros((m, 3))
    rot = np.zeros((m, 3))
    for k, channel in enumerate(root_order):
        (trans if channel[0] == "T" else rot)[:, _AXES[channel[1]]] = root_values[:, k]
    c = _euler(root.axis, root.axis_order)[0]
    # Root rotation: the rotation channels in the order given ("RX RY RZ" -> Rz Ry Rx).
    order = "".join(ch[1] for ch in root_order if ch[0] == "R")
    r = _euler(rot[:, [_AXES[a] for a in order]], order)
    return trans * scale, c @ r @ c.T


def _bone_angles(name: str, bone: _Bone, values: dict[str, np.ndarray], m: int, amc_path: Path,
                 asf) -> np.ndarray:
    """A bone's AMC rotation values as ``(m, 3)`` degrees about x, y, z (0 for the dofs it lacks)."""
    angles = np.zeros((m, 3))
    if bone.dof:
        if name not in values or values[name].shape[1] != len(bone.dof):
            raise HmcpsoError(f"{amc_path}: bone {name!r} needs {len(bone.dof)} values per frame")
        for k, d in enumerate(bone.dof):
            if d[0] != "r":
                raise HmcpsoError(f"{asf}: bone {name!r} has a translation dof {d!r}")
            angles[:, _AXES[d[1].upper()]] = values[name][:, k]
    return angles


#: The bone starting at a joint, where it is not the one :data:`ASF_TO_BVH` ends there
#: (the child of the bone ending there): its frame is the joint's rotation.
_BONE_STARTING_AT = {"Hips": "root", "LeftUpLeg": "lfemur", "LeftLeg": "ltibia", "LeftFoot": "lfoot",
                     "RightUpLeg": "rfemur", "RightLeg": "rtibia", "RightFoot": "rfoot"}


def _joint_arrays(ends: dict[str, np.ndarray], frames: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per :data:`ASF_TO_BVH` joint, world positions ``(m, n_joints, 3)`` and rotations ``(m, n_joints, 3, 3)``."""
    names = tuple(ASF_TO_BVH)
    pos = np.stack([ends[ASF_TO_BVH[j]] for j in names], axis=1) @ BVH_TO_WORLD.T
    rot = np.stack([frames[_BONE_STARTING_AT.get(j, ASF_TO_BVH[j])] for j in names], axis=1)
    return pos, BVH_TO_WORLD @ rot @ BVH_TO_WORLD.T
