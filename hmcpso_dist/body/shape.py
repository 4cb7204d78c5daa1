"""A subject's body as data: the shape vector that calibration fits, and BODY.toml.

The body model (:mod:`hmcpso_dist.body.model`) is an average adult scaled by the
subject's height unless told otherwise. This module says *what* can be told,
in two forms (docs/body.md):

- a :class:`BodySpec` -- the height plus per-segment dimensions
  (``segment_overrides``), which is what ``BODY.toml``, a ``[body]`` table in
  ``capture.toml``, ``run.json`` and ``gt/body.toml`` of a synthetic capture
  hold. ``BodySpec.from_model`` writes every dimension out, so a fitted body
  given back with ``--body`` rebuilds the same model to the last bit.
- the shape vector of :data:`SHAPE_PARAMETERS`: the 26 numbers the shape
  calibration (:mod:`hmcpso_dist.bodyfit.shape_fit`) moves, left and right
  shared -- segment lengths, where the hip and shoulder joints sit in the
  pelvis and torso (width, drop, front-back), and one radius
  scale per segment kind, with the pelvis' and torso's depth and width apart.
  Each has bounds from adult variation around the height-scaled average.

:func:`random_body` draws a subject for synthetic captures from that variation.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmcpso_dist._util.toml_writer import toml_text
from hmcpso_dist.body.anthropometry import PART_NAMES
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.errors import HmcpsoError

__all__ = [
    "ShapeParameter",
    "SHAPE_PARAMETERS",
    "SHAPE_NAMES",
    "BodySpec",
    "base_shape",
    "shape_bounds",
    "shape_overrides",
    "random_body",
    "segment_lengths",
    "ShapeTables",
    "shape_from_body",
    "fitted_body",
]

_SIDES = ("l_", "r_")
_KINDS_LR = ("upper_arm", "forearm", "hand", "thigh", "calf", "foot")


@dataclass(frozen=True)
class ShapeParameter:
    """One number of the shape vector.

    Attributes
    ----------
    name : str
    kind : {"length", "extra", "radius_a", "radius_b", "radius"}
        ``length``: a segment kind's length (m, both sides); ``extra``: one of
        ``hip_width``, ``hip_drop``, ``hip_forward``, ``shoulder_*``,
        ``ankle_height`` (m); ``radius*``: a scale on the average radii of a
        segment kind (section axis a = depth, b = width, or both).
    target : str
        The segment kind (``torso``, ``thigh``, ...) or the extra's name.
    lower, upper : float
        Bounds: a fraction of the height-scaled average for lengths and widths,
        the scale itself for radii, metres around the average for the
        front-back offsets.
    relative : bool
        True when ``lower``/``upper`` multiply the average value.
    """

    name: str
    kind: str
    target: str
    lower: float
    upper: float
    relative: bool = True


def _length(kind: str, lo: float = 0.78, hi: float = 1.25) -> ShapeParameter:
    return ShapeParameter(f"{kind}_length", "length", kind, lo, hi)


# Bounds: adult variation (segment lengths about +-10 % at a given height, widths
# +-15 %, radii +-20 %; e.g. Winter 2009, Dempster) widened for a stated height
# that may itself be off by 10 %.
SHAPE_PARAMETERS: tuple[ShapeParameter, ...] = (
    _length("pelvis", 0.6, 1.6),
    _length("torso"),
    _length("head"),
    _length("upper_arm"),
    _length("forearm"),
    _length("hand", 0.7, 1.4),
    _length("thigh"),
    _length("calf"),
    _length("foot", 0.7, 1.35),
    ShapeParameter("hip_width", "extra", "hip_width", 0.7, 1.45),
    ShapeParameter("hip_drop", "extra", "hip_drop", 0.3, 2.5),
    ShapeParameter("hip_forward", "extra", "hip_forward", -0.06, 0.06, relative=False),
    ShapeParameter("shoulder_width", "extra", "shoulder_width", 0.75, 1.3),
    ShapeParameter("shoulder_drop", "extra", "shoulder_drop", 0.0, 3.5),
    ShapeParameter("shoulder_forward", "extra", "shoulder_forward", -0.06, 0.06, relative=False),
    ShapeParameter("pelvis_depth", "radius_a", "pelvis", 0.65, 1.5),
    ShapeParameter("pelvis_width", "radius_b", "pelvis", 0.7, 1.4),
    ShapeParameter("torso_depth", "radius_a", "torso", 0.65, 1.6),
    ShapeParameter("torso_width", "radius_b", "torso", 0.7, 1.4),
    ShapeParameter("head_radius", "radius", "head", 0.75, 1.3),
    ShapeParameter("upper_arm_radius", "radius", "upper_arm", 0.65, 1.5),
    ShapeParameter("forearm_radius", "radius", "forearm", 0.65, 1.5),
    ShapeParameter("hand_radius", "radius", "hand", 0.7, 1.4),
    ShapeParameter("thigh_radius", "radius", "thigh", 0.65, 1.5),
    ShapeParameter("calf_radius", "radius", "calf", 0.65, 1.5),
    ShapeParameter("foot_radius", "radius", "foot", 0.7, 1.4),
)
SHAPE_NAMES: tuple[str, ...] = tuple(p.name for p in SHAPE_PARAMETERS)


def _parts_of(kind: str) -> tuple[str, ...]:
    return tuple(s + kind for s in _SIDES) if kind in _KINDS_LR else (kind,)


def base_shape(height: float) -> np.ndarray:
    """(26,) the average body's shape vector at ``height`` (m; radius scales 1)."""
    model = BodyModel(height)
    out = np.empty(len(SHAPE_PARAMETERS))
    for i, p in enumerate(SHAPE_PARAMETERS):
        if p.kind == "length":
            out[i] = model.part_lengths[PART_NAMES.index(_parts_of(p.target)[0])]
        elif p.kind == "extra":
            out[i] = float(getattr(model, p.target))
        else:
            out[i] = 1.0
    return out


def shape_bounds(height: float) -> tuple[np.ndarray, np.ndarray]:
    """(26,), (26,): lower and upper bounds of the shape vector at ``height``.

    Drops of the average body are small, so their bounds are floored in metres
    (a hip drop of 0-0.12 m, a shoulder drop of 0-0.08 m whatever the height).
    """
    base = base_shape(height)
    lo, hi = np.empty_like(base), np.empty_like(base)
    for i, p in enumerate(SHAPE_PARAMETERS):
        if p.kind.startswith("radius"):
            lo[i], hi[i] = p.lower, p.upper
        elif p.relative:
            lo[i], hi[i] = p.lower * base[i], p.upper * base[i]
        else:
            lo[i], hi[i] = base[i] + p.lower, base[i] + p.upper
    for name, metres in (("hip_drop", 0.12), ("shoulder_drop", 0.08)):
        k = SHAPE_NAMES.index(name)
        lo[k], hi[k] = 0.0, max(hi[k], metres)
    return lo, hi


def shape_overrides(height: float, shape: np.ndarray) -> dict[str, dict]:
    """``segment_overrides`` for :class:`BodyModel` that realise a shape vector.

    Parameters
    ----------
    height : float
        m; the radii the scales multiply are the average's at this height.
    shape : np.ndarray, (26,)
        In :data:`SHAPE_PARAMETERS` order.

    Returns
    -------
    dict
        part -> {"length", "radii", extras}; every part of :data:`PART_NAMES`.
    """
    shape = np.asarray(shape, dtype=np.float64).reshape(len(SHAPE_PARAMETERS))
    average = BodyModel(height)
    radii = {part: np.array(average.part_radii[i]) for i, part in enumerate(PART_NAMES)}
    out: dict[str, dict] = {part: {} for part in PART_NAMES}
    for value, p in zip(shape.tolist(), SHAPE_PARAMETERS):
        if p.kind == "length":
            for part in _parts_of(p.target):
                out[part]["length"] = value
        elif p.kind == "extra":
            out["pelvis" if p.target.startswith("hip") else "torso"][p.target] = value
        else:
            axes = {"radius_a": [0], "radius_b": [1], "radius": [0, 1]}[p.kind]
            for part in _parts_of(p.target):
                radii[part][:, axes] *= value
    for part in PART_NAMES:
        out[part]["radii"] = radii[part].tolist()
    # No silhouette sees the ankle joint's height above the sole apart from the
    # foot's thickness, so it follows the foot's radius scale.
    foot = float(shape[SHAPE_NAMES.index("foot_radius")])
    for part in ("l_foot", "r_foot"):
        out[part]["ankle_height"] = float(average.ankle_height[0]) * foot
    return out


class ShapeTables:
    """Shape vectors -> the fitness kernel's body arrays, fast (shape calibration's inner loop).

    Building a :class:`BodyModel` validates every dimension, too slow for a
    calibration, which scores thousands of shapes (docs/benchmarks.md). This computes the same
    :class:`~hmcpso_dist.body.kinematic_tables.KinematicTables` offsets, lengths and radii with
    plain array arithmetic instead. Two simplifications, both for the search only:
    the penetration sphere chains keep the template's sphere count (their
    radii follow the shape), and the caller keeps one sample plan per search;
    the body that comes out is then built as a real :class:`BodyModel`.

    Parameters
    ----------
    height : float
        m; radius scales multiply the average radii at this height.
    template : BodyModel
        A model of the layout to score (its tree, frames and chains are kept).
    """

    def __init__(self, height: float, template: BodyModel):
        self.height = float(height)
        self.template = template
        average = BodyModel(self.height)
        self.average_radii = np.array(average.part_radii)
        n = len(SHAPE_PARAMETERS)
        self._length_rows = [[PART_NAMES.index(part) for part in _parts_of(p.target)] if p.kind == "length" else []
                             for p in SHAPE_PARAMETERS]
        # radius scale of (part, end, axis) = product of the parameters that touch it
        self._radius_params: list[tuple[int, list[int], list[int]]] = []
        for i, p in enumerate(SHAPE_PARAMETERS):
            if p.kind.startswith("radius"):
                axes = {"radius_a": [0], "radius_b": [1], "radius": [0, 1]}[p.kind]
                self._radius_params.append((i, [PART_NAMES.index(part) for part in _parts_of(p.target)], axes))
        self._extra = {p.target: i for i, p in enumerate(SHAPE_PARAMETERS) if p.kind == "extra"}
        self.n = n

    def arrays(self, shape: np.ndarray) -> tuple:
        """``(tables, radii)`` of one shape vector (26,): a KinematicTables and (15, 2, 2) radii."""
        from dataclasses import replace

        from hmcpso_dist.body.model import joint_offsets, pair_reach2

        shape = np.asarray(shape, dtype=np.float64)
        lengths = np.array(self.template.part_lengths)
        for i, rows in enumerate(self._length_rows):
            if rows:
                lengths[rows] = shape[i]
        radii = self.average_radii.copy()
        for i, parts, axes in self._radius_params:
            for part in parts:
                radii[part][:, axes] *= shape[i]
        e = {name: float(shape[i]) for name, i in self._extra.items()}
        t = self.template.tables
        tables = replace(
            t,
            offsets=joint_offsets(lengths, e["hip_width"], e["hip_drop"], e["hip_forward"], e["shoulder_width"],
                                  e["shoulder_drop"], e["shoulder_forward"]),
            part_length=lengths,
            pair_reach2=pair_reach2(lengths, radii, t.chain_parts, t.chain_t, t.pair_a, t.pair_b),
        )
        return tables, np.ascontiguousarray(radii)


def segment_lengths(model: BodyModel) -> dict[str, float]:
    """Lengths that a user or a reference can measure, m (left/right averaged).

    ``pelvis`` here is the hip width, the other keys the segment kinds of
    :data:`SHAPE_PARAMETERS` with a length, plus ``shoulder_width``.
    """
    lengths = {kind: float(np.mean([model.part_lengths[PART_NAMES.index(p)] for p in _parts_of(kind)]))
               for kind in ("torso", "head", *_KINDS_LR)}
    lengths["hip_width"] = float(model.hip_width)
    lengths["shoulder_width"] = float(model.shoulder_width)
    return lengths


def random_body(rng: np.random.Generator, height: float) -> "BodySpec":
    """A plausible adult who is not the average (synthetic captures, tests).

    Segment lengths vary about +-10 % around the height's average, widths about
    +-15 %, radii about +-20 % with the pelvis' and torso's depth and width
    drawn apart (round and flat torsos both occur), and the hip and shoulder
    joints move up to 25 mm front or back inside the flesh. Left and right are
    equal. Draws are uniform within those ranges.

    Parameters
    ----------
    rng : np.random.Generator
    height : float
        Nominal height, m (the drawn body is not exactly this tall).

    Returns
    -------
    BodySpec
    """
    base = base_shape(height)
    shape = base.copy()
    for i, p in enumerate(SHAPE_PARAMETERS):
        if p.kind == "length":
            shape[i] = base[i] * rng.uniform(0.9, 1.1)
        elif p.kind.startswith("radius"):
            shape[i] = rng.uniform(0.8, 1.2)
        elif p.name.endswith("_forward"):
            shape[i] = rng.uniform(-0.025, 0.025)
        elif p.name.endswith("_width"):
            shape[i] = base[i] * rng.uniform(0.85, 1.15)
        else:  # the drops
            shape[i] = base[i] * rng.uniform(0.6, 1.6)
    return BodySpec(height, shape_overrides(height, shape))


@dataclass(frozen=True)
class BodySpec:
    """A subject's body: the height and any per-segment dimensions (docs/body.md).

    Attributes
    ----------
    height : float
        m; scales every dimension that ``segments`` does not give.
    segments : dict
        ``segment_overrides`` of :class:`BodyModel`: part -> {"length": m,
        "radii": [[a_prox, b_prox], [a_dist, b_dist]] m, and the part's extras
        (pelvis ``hip_width``, ``hip_drop``, ``hip_forward``; torso
        ``shoulder_width``, ``shoulder_drop``, ``shoulder_forward``; feet
        ``ankle_height``)}.
    source : str
        Where it came from (a file, "calibrated", "height"), for messages and run.json.
    keypoint_offsets : dict
        Keypoint name (:data:`~hmcpso_dist.body.markers.KEYPOINT_MARKERS`) -> ``[x, y, z]`` m: where
        the detector's point of that name sits from the body's own, in the frame of the joint it
        hangs off (``BODY.toml``'s ``[keypoint_offsets]``; docs/body.md, "Keypoint definitions").
    """

    height: float
    segments: dict = field(default_factory=dict)
    source: str = "height"
    keypoint_offsets: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "keypoint_offsets", _checked_offsets(self.keypoint_offsets, self.source))  # frozen
        self.model()  # validates: a bad dimension fails here, with its name

    def model(self, layout="34dof", capture_volume=None) -> BodyModel:
        """The :class:`BodyModel` of this body."""
        try:
            return BodyModel(self.height, layout=layout, segment_overrides=self.segments,
                             capture_volume=capture_volume, keypoint_offsets=self.keypoint_offsets)
        except HmcpsoError as exc:
            raise HmcpsoError(f"{self.source}: {exc}") from None

    @classmethod
    def from_model(cls, model: BodyModel, source: str = "model") -> "BodySpec":
        """Every dimension of ``model`` written out (rebuilds the same model exactly)."""
        segments = {}
        for i, part in enumerate(PART_NAMES):
            entry = {"length": float(model.part_lengths[i]), "radii": np.asarray(model.part_radii[i]).tolist()}
            if part == "pelvis":
                entry.update(hip_width=float(model.hip_width), hip_drop=float(model.hip_drop),
                             hip_forward=float(model.hip_forward))
            elif part == "torso":
                entry.update(shoulder_width=float(model.shoulder_width), shoulder_drop=float(model.shoulder_drop),
                             shoulder_forward=float(model.shoulder_forward))
            elif part in ("l_foot", "r_foot"):
                entry["ankle_height"] = float(model.ankle_height[0 if part == "l_foot" else 1])
            segments[part] = entry
        return cls(float(model.height), segments, source,
                   {name: list(offset) for name, offset in model.keypoint_offsets.items()})

    @classmethod
    def from_mapping(cls, table: Mapping, source: str, default_height: float | None = None) -> "BodySpec":
        """Read a ``[body]`` table or a BODY.toml's content: ``height`` and ``[segments.PART]``.

        Raises
        ------
        HmcpsoError
            One line naming ``source`` and what is wrong.
        """
        if not isinstance(table, Mapping):
            raise HmcpsoError(f"{source}: the body must be a table with height and [segments.PART] tables")
        unknown = sorted(set(table) - {"height", "segments", "keypoint_offsets"})
        if unknown:
            raise HmcpsoError(f"{source}: unknown body key {unknown[0]!r} (allowed: height, segments, "
                              "keypoint_offsets)")
        height = table.get("height", default_height)
        if height is None:
            raise HmcpsoError(f"{source}: the body has no height (m)")
        if isinstance(height, bool) or not isinstance(height, (int, float)) or not math.isfinite(height):
            raise HmcpsoError(f"{source}: body height must be a number of metres, got {height!r}")
        segments = table.get("segments", {})
        if not isinstance(segments, Mapping):
            raise HmcpsoError(f"{source}: body segments must be [segments.PART] tables")
        return cls(float(height), {k: dict(v) if isinstance(v, Mapping) else v for k, v in segments.items()},
                   source, table.get("keypoint_offsets", {}))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "BodySpec":
        """Read BODY.toml (one-line :class:`HmcpsoError` naming the file on any fault)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise HmcpsoError(f"{path}: no such body file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise HmcpsoError(f"{path}: cannot read the body file ({exc.__class__.__name__})") from None
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise HmcpsoError(f"{path}: not valid TOML ({exc})") from None
        return cls.from_mapping(table, str(path))

    def to_dict(self) -> dict:
        """``{"height": m, "segments": {...}}`` (and ``"keypoint_offsets"`` when there are any): the TOML
        tables, and run.json's ``body``."""
        out = {"height": float(self.height), "segments": {part: dict(spec) for part, spec in self.segments.items()}}
        if self.keypoint_offsets:
            out["keypoint_offsets"] = {name: list(offset) for name, offset in self.keypoint_offsets.items()}
        return out

    def to_toml(self, comment: str = "") -> str:
        """BODY.toml text (``hmcpso track --body`` reads it back)."""
        return toml_text(self.to_dict(), comment)


#: The largest keypoint definition offset a body may state, m: a detector's point further than
#: this from the body's own is a wrong detection or a wrong body, not another definition.
MAX_KEYPOINT_OFFSET_M = 0.15


def _checked_offsets(table, source: str) -> dict[str, list[float]]:
    """``[keypoint_offsets]`` checked: known keypoint names, three finite metres each, within the bound."""
    from hmcpso_dist.body.markers import KEYPOINT_MARKERS

    if not isinstance(table, Mapping):
        raise HmcpsoError(f"{source}: keypoint_offsets must be a table of NAME = [x, y, z] metres")
    out = {}
    for name, value in table.items():
        if name not in KEYPOINT_MARKERS:
            raise HmcpsoError(f"{source}: keypoint_offsets names {name!r}, not a keypoint "
                              f"(known: {', '.join(KEYPOINT_MARKERS)})")
        try:
            offset = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            offset = np.empty(0)
        if offset.shape != (3,) or not np.isfinite(offset).all():
            raise HmcpsoError(f"{source}: keypoint_offsets.{name} must be [x, y, z] metres, got {value!r}")
        if np.linalg.norm(offset) > MAX_KEYPOINT_OFFSET_M:
            raise HmcpsoError(f"{source}: keypoint_offsets.{name} is {np.linalg.norm(offset):.3f} m long, "
                              f"more than {MAX_KEYPOINT_OFFSET_M} m")
        out[str(name)] = [float(x) for x in offset]
    return out


def shape_from_body(body: BodySpec) -> tuple[np.ndarray, list[str]]:
    """The shape vector of a (partial) body, and the parameters it sets by hand.

    A dimension given in ``body.segments`` fixes the parameter that moves it
    (a length, a joint placement, or a radius scale read from the given radii
    against the average's); the rest start at the height's average.

    Returns
    -------
    shape : np.ndarray, (26,)
    fixed : list[str]
    """
    model = body.model()
    average = BodyModel(body.height)
    shape = base_shape(body.height)
    fixed = []
    given = body.segments
    for i, p in enumerate(SHAPE_PARAMETERS):
        if p.kind == "length":
            parts = [part for part in (p.target, f"l_{p.target}", f"r_{p.target}") if part in given]
            if any("length" in given[part] for part in parts):
                shape[i] = float(np.mean([model.part_lengths[_part_index(part)] for part in parts
                                          if "length" in given[part]]))
                fixed.append(p.name)
        elif p.kind == "extra":
            owner = "pelvis" if p.target.startswith("hip") else "torso"
            if p.target in given.get(owner, {}):
                shape[i] = float(getattr(model, p.target))
                fixed.append(p.name)
        else:
            parts = [part for part in (p.target, f"l_{p.target}", f"r_{p.target}") if part in given]
            if any("radii" in given[part] for part in parts):
                part = next(part for part in parts if "radii" in given[part])
                k = _part_index(part)
                axes = {"radius_a": [0], "radius_b": [1], "radius": [0, 1]}[p.kind]
                shape[i] = float(np.mean(model.part_radii[k][:, axes] / average.part_radii[k][:, axes]))
                fixed.append(p.name)
    return shape, fixed


def fitted_body(start: BodySpec, shape: np.ndarray, source: str = "calibrated") -> BodySpec:
    """The body of a shape vector, with every dimension ``start`` gives by hand kept exactly.

    (A hand-set radius pair need not be a scale of the average's; the shape
    vector holds its mean scale for the search, and the body keeps the values.)
    """
    segments = shape_overrides(start.height, shape)
    for part, given in start.segments.items():
        segments.setdefault(part, {}).update(given)
    return BodySpec(start.height, segments, source)


def _part_index(part: str) -> int:
    return PART_NAMES.index(part)
