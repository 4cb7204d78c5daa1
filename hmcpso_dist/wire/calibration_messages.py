"""The body calibration's messages: ``task`` (master -> worker) and ``result`` (worker -> master).

The calibration's parallel work (:mod:`hmcpso_dist.bodyfit.calibration_work`)
travels as tasks, each with a ``task`` id the master chooses and its result
echoes (docs/protocol.md, "Calibration tasks"). A task's ``meta.kind`` is one of

* ``calibration``: the calibration's fixed part, ``start`` (the starting
  body, ``BodySpec.to_dict``), ``fixed`` (shape parameters held) and
  ``settings`` (``ShapeFitSettings.to_dict``); it forgets any key frame held;
  answered by nothing;
* ``key_frame``: key frame ``key``'s maps (capture frame ``frame``), boxed as a
  ``frame`` message's are; answered by nothing;
* ``score``: candidate shapes of one region (:class:`CandidateBatch`'s arrays);
  answered by a result with ``costs`` ``(n,)`` and ``evaluations``;
* ``search``: key frame ``key`` searched with the round's body from ``pose``;
  answered by a result with ``pose`` ``(n_dof,)``, ``cost`` ``(1,)`` and ``evaluations``.

No socket, no clock here: builders, and parsers that raise ValueError on
content that does not fit (what the worker's loop drops and counts).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hmcpso_dist.wire import ArraySpec, Expectations, Message, MessageType, ProtocolError, validate

__all__ = [
    "MAX_CANDIDATES", "MAX_KEY_FRAMES", "TASK_KINDS", "TASK_SPEC", "calibration_task", "key_frame_task",
    "parse_batch", "parse_calibration", "parse_search", "result_spec", "score_result", "score_task",
    "search_result", "search_task",
]

TASK_KINDS = ("calibration", "key_frame", "score", "search")
#: Key frames a worker holds at most (the calibration's default is 6).
MAX_KEY_FRAMES = 32
#: Candidates one ``score`` task may carry (a region's swarm is 8 by default).
MAX_CANDIDATES = 256

#: A ``task`` as a worker accepts it before its kind is read: the run's, any arrays.
TASK_SPEC = {"match": ("run",), "extra_arrays": True, "meta": {"kind": str}}

_BATCH_ARRAYS = ("round_shape", "shape", "shape_dims", "pose_dims", "key_poses", "positions")
_SETTINGS_FIELDS = {"window": int, "follow_stride": int, "key_frames": int, "rounds": int, "particles": int,
                    "iterations": int, "inner_particles": int, "inner_iterations": int, "inner_window_translation": float,
                    "inner_window_angle": float, "pose_passes": int, "prior_weight": float, "density": float}


# --------------------------------------------------------------------------- tasks


def calibration_task(run: str, task: int, start: Mapping, fixed: Sequence[str], settings: Mapping) -> Message:
    """The calibration's fixed part (module docstring): ``start`` ``BodySpec.to_dict()``, ``fixed`` names,
    ``settings`` ``ShapeFitSettings.to_dict()``."""
    return Message(MessageType.TASK, run=run, task=task,
                   meta={"kind": "calibration", "start": dict(start), "fixed": list(fixed), "settings": dict(settings)})


def key_frame_task(run: str, task: int, key: int, frame: int, description: Mapping,
                   arrays: Mapping[str, np.ndarray]) -> Message:
    """Key frame ``key`` (capture frame ``frame``): its maps as ``map_codec.encode_frame_maps`` gives them."""
    return Message(MessageType.TASK, run=run, task=task, frame=frame, arrays=dict(arrays),
                   meta={"kind": "key_frame", "key": int(key), "maps": dict(description)})


def score_task(run: str, task: int, batch) -> Message:
    """Score the candidates of ``batch`` (:class:`~hmcpso_dist.bodyfit.calibration_work.CandidateBatch`)."""
    arrays = {name: np.ascontiguousarray(getattr(batch, name),
                                         dtype=np.int64 if name.endswith("_dims") else np.float64)
              for name in _BATCH_ARRAYS}
    return Message(MessageType.TASK, run=run, task=task, arrays=arrays, meta={"kind": "score"})


def search_task(run: str, task: int, key: int, round_shape: np.ndarray, pose: np.ndarray) -> Message:
    """Search key frame ``key`` with the body of ``round_shape`` ``(n_shape,)`` from ``pose`` ``(n_dof,)``."""
    return Message(MessageType.TASK, run=run, task=task,
                   arrays={"round_shape": np.asarray(round_shape, dtype=np.float64),
                           "pose": np.asarray(pose, dtype=np.float64)},
                   meta={"kind": "search", "key": int(key)})


def parse_calibration(message: Message) -> tuple[Mapping, list[str], dict]:
    """``(start, fixed, settings)`` of a ``calibration`` task; ValueError when they do not fit."""
    meta = message.meta
    start, fixed, settings = meta.get("start"), meta.get("fixed"), meta.get("settings")
    if not isinstance(start, Mapping):
        raise ValueError("calibration task without a start body")
    if not isinstance(fixed, list) or not all(isinstance(name, str) for name in fixed):
        raise ValueError("calibration task: fixed must be a list of names")
    if not isinstance(settings, Mapping) or set(settings) != set(_SETTINGS_FIELDS):
        raise ValueError("calibration task: settings must name every budget field")
    checked = {}
    for name, kind in _SETTINGS_FIELDS.items():
        value = settings[name]
        if isinstance(value, bool) or not isinstance(value, (int, float) if kind is float else int):
            raise ValueError(f"calibration task: settings.{name} is not a number of the right kind")
        if not 0 <= value <= (MAX_CANDIDATES if kind is int else 1e6):
            raise ValueError(f"calibration task: settings.{name} = {value!r} out of range")
        checked[name] = kind(value)
    if checked["inner_particles"] < 1 or checked["inner_iterations"] < 1 or checked["density"] <= 0:
        raise ValueError("calibration task: an empty inner search")
    return start, fixed, checked


def parse_key(message: Message, held: int | None = None) -> int:
    """The ``key`` of a ``key_frame`` or ``search`` task, in ``0 .. MAX_KEY_FRAMES - 1`` (and below ``held``)."""
    key = message.meta.get("key")
    limit = MAX_KEY_FRAMES if held is None else held
    if type(key) is not int or not 0 <= key < limit:
        raise ValueError(f"key frame {key!r} outside 0..{limit - 1}"[:120])
    return key


def _arrays_fit(message: Message, arrays: dict) -> None:
    """The task holds exactly ``arrays`` (name -> :class:`ArraySpec`): the protocol's own array check
    (:func:`hmcpso_dist.wire.validate`), its refusal raised as the ValueError the worker drops."""
    try:
        validate(message, Expectations({MessageType.TASK: {"arrays": arrays}}))
    except ProtocolError as exc:
        raise ValueError(exc.detail) from None


def parse_batch(message: Message, n_shape: int, n_dof: int, n_key: int):
    """The :class:`~hmcpso_dist.bodyfit.calibration_work.CandidateBatch` of a ``score`` task, checked
    against ``n_shape`` shape parameters, ``n_dof`` pose DOFs and ``n_key`` key frames held."""
    from hmcpso_dist.bodyfit.calibration_work import CandidateBatch

    _arrays_fit(message, {"round_shape": ArraySpec("<f8", (n_shape,), True), "shape": ArraySpec("<f8", (n_shape,), True),
                          "shape_dims": ArraySpec("<i8", (None,)), "pose_dims": ArraySpec("<i8", (None,)),
                          "key_poses": ArraySpec("<f8", (n_key, n_dof), True),
                          "positions": ArraySpec("<f8", (None, None), True)})
    arrays = message.arrays
    shape_dims, pose_dims, positions = arrays["shape_dims"], arrays["pose_dims"], arrays["positions"]
    for name, dims, limit in (("shape_dims", shape_dims, n_shape), ("pose_dims", pose_dims, n_dof)):
        if not 0 < len(dims) <= limit or np.any(dims < 0) or np.any(dims >= limit) or len(np.unique(dims)) < len(dims):
            raise ValueError(f"score task: {name} are not distinct indices below {limit}")
    if positions.shape[1] != len(shape_dims):
        raise ValueError(f"score task: candidates of {positions.shape[1]} values for {len(shape_dims)} shape_dims")
    if not 0 < len(positions) <= MAX_CANDIDATES:
        raise ValueError(f"score task with {len(positions)} candidates (1..{MAX_CANDIDATES})")
    return CandidateBatch(**{name: np.array(arrays[name]) for name in _BATCH_ARRAYS})


def parse_search(message: Message, n_shape: int, n_dof: int, n_key: int) -> tuple[int, np.ndarray, np.ndarray]:
    """``(key, round_shape (n_shape,), pose (n_dof,))`` of a ``search`` task."""
    _arrays_fit(message, {"round_shape": ArraySpec("<f8", (n_shape,), True), "pose": ArraySpec("<f8", (n_dof,), True)})
    key = parse_key(message, n_key)
    return key, np.array(message.arrays["round_shape"]), np.array(message.arrays["pose"])


# --------------------------------------------------------------------------- results


def score_result(run: str, task: int, costs: np.ndarray, evaluations: int) -> Message:
    """Worker -> master: the costs ``(n,)`` of a ``score`` task's candidates, in its order."""
    return Message(MessageType.RESULT, run=run, task=task, arrays={"costs": np.asarray(costs, dtype=np.float64)},
                   meta={"evaluations": int(evaluations)})


def search_result(run: str, task: int, pose: np.ndarray, cost: float, evaluations: int) -> Message:
    """Worker -> master: a ``search`` task's pose ``(n_dof,)`` and its silhouette cost."""
    return Message(MessageType.RESULT, run=run, task=task,
                   arrays={"pose": np.asarray(pose, dtype=np.float64), "cost": np.array([cost], dtype=np.float64)},
                   meta={"evaluations": int(evaluations)})


def result_spec(kind: str, size: int) -> dict:
    """A ``result`` as the master accepts it for a task of ``kind``: ``score`` of ``size`` candidates
    (costs, not necessarily finite: a pose that misses every camera costs the worst), or ``search``
    with ``size`` pose DOFs (a finite pose)."""
    if kind == "score":
        arrays = {"costs": ArraySpec("<f8", (size,))}
    elif kind == "search":
        arrays = {"pose": ArraySpec("<f8", (size,), finite=True), "cost": ArraySpec("<f8", (1,))}
    else:
        raise ValueError(f"no result for a {kind!r} task")
    return {"arrays": arrays, "match": ("run",), "meta": {"evaluations": int}}
