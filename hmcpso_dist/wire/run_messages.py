"""The messages master and workers send: joining and leaving, frames, stages, sub-swarm reports.

:mod:`hmcpso_dist.wire` is the codec (a msgpack header plus raw buffers) and
the generic validation; this module holds the messages of a tracking run built
on it, each as a builder and, for the run's own, the check (a validation spec)
its receiver applies:

* joining and leaving: :func:`hello` (worker -> master), :func:`welcome`,
  :func:`reject` (master -> worker), :func:`heartbeat` and :func:`bye`
  (either way);
* ``welcome``'s cameras: :func:`encode_cameras` / :func:`decode_cameras`, exact
  float64 values in plain msgpack lists;
* ``frame`` (master -> worker): one frame's maps, zero-copy
  (:func:`frame_message`, :data:`FRAME_SPEC`, :func:`frame_maps`);
* ``stage`` (master -> worker): a ``StagePlan``, the sub-swarms the worker
  owns and how often to report; after a take-over, one sub-swarm with the
  state to continue from, its arrays named ``RESUME_PREFIX + field``
  (:func:`stage_message`, :data:`STAGE_SPEC`, :func:`stage_plan`,
  :func:`resume_state`);
* ``report`` (worker -> master): a sub-swarm's full state after an iteration
  plus the *trail*, its best cost ``(m,)`` and position ``(m, d)`` after each
  of the ``m`` iterations the report covers (:func:`report_message`,
  :func:`report_spec`).

A stage always streams: the worker runs every iteration of its sub-swarms
back to back and reports every ``report_every`` iterations and at the
stage's last (see :mod:`master.runner`). No socket, no clock here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hmcpso_dist.optim.swarm import STATE_FIELDS, SwarmState
from hmcpso_dist.wire import SUPPORTED_VERSIONS, ArraySpec, Expectations, Message, MessageType
from hmcpso_dist.wire.calibration_messages import TASK_SPEC

#: Arrays of a take-over ``stage`` holding the state to continue from: ``RESUME_PREFIX + field``
#: for each of :data:`hmcpso_dist.optim.swarm.STATE_FIELDS`.
RESUME_PREFIX = "resume_"
#: ``resume_iteration`` of a ``stage`` that starts its sub-swarms at iteration 0.
NO_RESUME = -1

#: Arrays of a ``report`` besides the sub-swarm state: the sub-swarm's best cost ``(m,)`` and
#: position ``(m, d)`` after each of the ``m`` iterations ``iteration - m + 1 .. iteration`` the
#: report covers (the master's step reads only these of a sub-swarm).
TRAIL_COSTS, TRAIL_POSITIONS = "trail_costs", "trail_positions"


# --------------------------------------------------------------------------- joining and leaving


def hello(name: str, versions: Sequence[int] = SUPPORTED_VERSIONS,
          meta: Mapping[str, Any] | None = None) -> Message:
    """Worker -> master on connect: its name and the protocol versions it speaks."""
    return Message(MessageType.HELLO, meta={"name": name, "versions": list(versions), **(meta or {})})


def welcome_config(tracker: Mapping[str, Any], model: str, body: Mapping[str, Any], cameras,
                   heartbeat_timeout: float) -> dict:
    """A ``welcome``'s ``config``: what a worker builds its settings from (``workers.host.WelcomeSettings``).

    Parameters
    ----------
    tracker : mapping
        ``TrackerConfig.to_dict()``.
    model : str
        The layout's name (``"34dof"``, ``"31dof"``, ``"36dof"``).
    body : mapping
        ``BodySpec.to_dict()`` with every dimension (``BodySpec.from_model``), so the worker's model is the master's.
    cameras : sequence of Camera
        Sent as exact float64 values (:func:`encode_cameras`).
    heartbeat_timeout : float
        The master's ZMTP heartbeat timeout, s.
    """
    return {"tracker": dict(tracker), "model": model, "body": dict(body), "cameras": encode_cameras(cameras),
            "heartbeat_timeout": heartbeat_timeout}


def welcome(run: str, swarm: int | None, config: Mapping[str, Any],
            meta: Mapping[str, Any] | None = None) -> Message:
    """Master -> worker: the run id, its sub-swarm index (None for a standby) and the run configuration."""
    return Message(MessageType.WELCOME, run=run, swarm=swarm, meta={"config": dict(config), **(meta or {})})


def reject(reason: str, versions: Sequence[int] = SUPPORTED_VERSIONS) -> Message:
    """Master -> worker: why it may not join, and the protocol versions the master speaks."""
    return Message(MessageType.REJECT, meta={"reason": reason, "versions": list(versions)})


def heartbeat(meta: Mapping[str, Any] | None = None) -> Message:
    """Either way: still alive."""
    return Message(MessageType.HEARTBEAT, meta=dict(meta or {}))


def frame_ready(frame: int, setup_s: float) -> Message:
    """Worker -> master: the heartbeat that answers a ``frame``: its maps are loaded, in ``setup_s`` seconds."""
    # The keys are written here, in a module the master imports, and not only in the worker: msgpack
    # interns a map's keys, and a key that no code in the master names would be interned anew and
    # freed with every message, using up the interpreter's interned-string table until it grows in
    # a step (0.9 MB) in the middle of a long run (docs/benchmarks.md, "hmcpso bench soak").
    return heartbeat({"frame": frame, "setup_s": setup_s})


def bye(reason: str = "") -> Message:
    """Either way: leaving, and why."""
    return Message(MessageType.BYE, meta={"reason": reason})


# --------------------------------------------------------------------------- cameras (welcome)


def encode_cameras(cameras) -> list[dict]:
    """Cameras as plain values for the ``welcome``.

    Parameters
    ----------
    cameras : sequence of Camera
        Each with ``K`` ``(3, 3)``, ``dist`` ``(4,)`` or ``(5,)``, ``R`` ``(3, 3)``, ``t`` ``(3,)``.

    Returns
    -------
    list of dict
        ``{"name", "size": [w, h], "K": [9], "dist": [k], "R": [9], "t": [3]}`` per camera;
        msgpack carries Python floats as float64, so :func:`decode_cameras` gets the same bits.
    """
    return [{"name": c.name, "size": [int(c.size[0]), int(c.size[1])], "K": np.asarray(c.K).ravel().tolist(),
             "dist": np.asarray(c.dist).ravel().tolist(), "R": np.asarray(c.R).ravel().tolist(),
             "t": np.asarray(c.t).ravel().tolist()} for c in cameras]


def decode_cameras(items: Sequence[Mapping]) -> list:
    """The cameras :func:`encode_cameras` described, bit for bit.

    Parameters
    ----------
    items : sequence of mapping
        :func:`encode_cameras`' output, as the ``welcome`` brought it.

    Returns
    -------
    list of Camera
    """
    from hmcpso_dist.capture.camera import Camera

    return [Camera(str(item["name"]), (int(item["size"][0]), int(item["size"][1])),
                   np.asarray(item["K"], dtype=np.float64).reshape(3, 3),
                   np.asarray(item["dist"], dtype=np.float64),
                   np.asarray(item["R"], dtype=np.float64).reshape(3, 3),
                   np.asarray(item["t"], dtype=np.float64)) for item in items]


# --------------------------------------------------------------------------- frame


#: A ``frame`` as a worker accepts it: any arrays (the maps' buffers) and their description.
FRAME_SPEC = {"match": ("run",), "meta": {"maps": dict}, "extra_arrays": True}


def frame_message(run: str, frame: int, description: Mapping, arrays: Mapping[str, np.ndarray]) -> Message:
    """Master -> worker: one frame's maps.

    Parameters
    ----------
    run : str
    frame : int
    description, arrays
        ``map_wire.encode_frame_maps(maps, codec)``: the arrays travel as they are (zero-copy
        with ``copy=False``).
    """
    return Message(MessageType.FRAME, run=run, frame=frame, arrays=dict(arrays), meta={"maps": description})


def frame_maps(message: Message, cameras: Sequence | None = None):
    """The ``FrameMaps`` of a validated ``frame``, byte for byte the master's.

    Parameters
    ----------
    message : Message
    cameras : sequence of Camera, optional
        The run's cameras: each view must have its camera's size.

    Raises
    ------
    ValueError
        The maps are not a well-formed encoding (:func:`hmcpso_dist.wire.map_codec.decode_frame_maps`).
    """
    from hmcpso_dist.wire.map_codec import decode_frame_maps

    sizes = None if cameras is None else [(int(c.size[1]), int(c.size[0])) for c in cameras]
    return decode_frame_maps(message.meta["maps"], dict(message.arrays), image_sizes=sizes)


# --------------------------------------------------------------------------- stage


#: A ``stage`` as a worker accepts it: the plan's arrays (``StagePlan.pack``), any resume state.
STAGE_SPEC = {
    "match": ("run", "frame"),
    "extra_arrays": True,
    "arrays": {"dims": ArraySpec("<i8", (None,)), "base_pose": ArraySpec("<f8", (None,), True),
               "center": ArraySpec("<f8", (None,), True), "sigma": ArraySpec("<f8", (None,), True),
               "bounds_lower": ArraySpec("<f8", (None,)), "bounds_upper": ArraySpec("<f8", (None,)),
               "bounds_vmax": ArraySpec("<f8", (None,))},
    "meta": {"plan": dict, "swarms": list, "resume_iteration": int, "report_every": int},
}


def stage_message(run: str, plan, swarms: Sequence[int], report_every: int,
                  resume: tuple[int, Mapping[str, np.ndarray]] | None = None) -> Message:
    """Master -> worker: run ``swarms`` of ``plan`` to the end of the stage.

    Parameters
    ----------
    run : str
    plan : StagePlan
    swarms : sequence of int
        The sub-swarms the receiver owns in this stage.
    report_every : int
        Iterations between two reports, ``1 .. plan.iterations`` (the last one is always reported).
    resume : (int, mapping), optional
        A take-over of one sub-swarm: the last iteration the master holds its state of
        (``NO_RESUME``: none, start it at 0) and that state's arrays
        (:data:`hmcpso_dist.optim.swarm.STATE_FIELDS`, ``positions`` ``(n, d)`` ...).
    """
    meta, arrays = plan.pack()
    arrays = dict(arrays)
    iteration = NO_RESUME
    if resume is not None:
        iteration, state = resume
        if iteration != NO_RESUME:
            arrays.update({RESUME_PREFIX + k: state[k] for k in STATE_FIELDS})
    return Message(MessageType.STAGE, run=run, frame=plan.frame, stage=plan.stage, arrays=arrays,
                   meta={"plan": meta, "swarms": [int(s) for s in swarms], "resume_iteration": int(iteration),
                         "report_every": int(report_every)})


def stage_plan(message: Message):
    """The ``StagePlan`` of a validated ``stage``; raises ValueError when its ids disagree."""
    from hmcpso_dist.trackers.stages import StagePlan

    plan_arrays = {k: v for k, v in message.arrays.items() if not k.startswith(RESUME_PREFIX)}
    plan = StagePlan.unpack(message.meta["plan"], plan_arrays)
    if plan.frame != message.frame or plan.stage != message.stage:
        raise ValueError("plan ids differ from the message's")
    return plan


def stage_swarms(message: Message, plan) -> tuple[list[int], int, int]:
    """``(swarms, resume_iteration, report_every)`` of a validated ``stage``, checked against ``plan``.

    Raises
    ------
    ValueError
        Sub-swarms outside the plan, a take-over of more than one sub-swarm or past the
        stage, a ``report_every`` outside ``1 .. plan.iterations``.
    """
    swarms = [int(s) for s in message.meta["swarms"]]
    if not swarms or any(not 0 <= s < plan.n_subswarms for s in swarms):
        raise ValueError(f"sub-swarms {swarms} outside 0..{plan.n_subswarms - 1}")
    resume = message.meta["resume_iteration"]
    if resume != NO_RESUME and (resume < 0 or len(swarms) != 1 or resume >= plan.iterations):
        raise ValueError("a take-over continues one sub-swarm at a valid iteration")
    every = message.meta["report_every"]
    if not 1 <= every <= plan.iterations:
        raise ValueError(f"report_every {every!r} outside 1..{plan.iterations}")
    return swarms, resume, every


def resume_state(message: Message, plan) -> SwarmState:
    """The state a take-over ``stage`` continues from (``resume_iteration >= 0``).

    Returns
    -------
    SwarmState
        ``positions`` ``(plan.subswarm_particles, plan.dimensions)`` and the other fields.
    """
    state = SwarmState.unpack({k: message.arrays[RESUME_PREFIX + k] for k in STATE_FIELDS})
    if state.positions.shape != (plan.subswarm_particles, plan.dimensions):
        raise ValueError(f"take-over state of shape {state.positions.shape}")
    return state


# --------------------------------------------------------------------------- report


def report_message(run: str, plan, swarm: int, iteration: int, state: SwarmState,
                   trail: Sequence[tuple[float, np.ndarray]], n_evals: int, eval_s: float) -> Message:
    """Worker -> master: ``swarm``'s full state after ``iteration`` and the trail that led there.

    Parameters
    ----------
    run : str
    plan : StagePlan
    swarm, iteration : int
    state : SwarmState
        After ``iteration``: ``positions`` ``(n, d)`` ...
    trail : sequence of (float, ndarray)
        The sub-swarm's ``(best cost, best position (d,))`` after each of the ``m`` iterations
        ``iteration - m + 1 .. iteration``; the last is ``state``'s best.
    n_evals : int
        Fitness evaluations of those ``m`` iterations.
    eval_s : float
        Seconds they took (the frame benchmark's split).
    """
    arrays = state.pack()
    arrays[TRAIL_COSTS] = np.array([cost for cost, _ in trail], dtype=np.float64)
    arrays[TRAIL_POSITIONS] = np.array([position for _, position in trail], dtype=np.float64)
    return Message(MessageType.REPORT, run=run, frame=plan.frame, stage=plan.stage, iteration=iteration,
                   swarm=swarm, arrays=arrays, meta={"best_cost": float(state.best_cost), "n_evals": int(n_evals),
                                                     "eval_s": eval_s})


def report_spec(subswarm_particles: int, dimensions: int) -> dict:
    """A ``report`` as the master accepts it in a stage of ``n`` particles a sub-swarm, ``d`` DOFs.

    Returns
    -------
    dict
        A :class:`hmcpso_dist.wire.TypeSpec`'s fields: the state's arrays ``(n, d)`` / ``(n,)``
        (their values checked by :mod:`master.checks`), the trail ``(m,)`` / ``(m, d)``,
        ids matching the run, frame and stage, ``best_cost`` and ``n_evals``.
    """
    shapes = SwarmState.shapes(subswarm_particles, dimensions)
    # Values (finite, within the stage's bounds) are master.checks.report_rejection's, in one compiled
    # pass: a finite check here would read every array once more, for every report.
    arrays = {name: ArraySpec("<f8", shapes[name]) for name in STATE_FIELDS}
    arrays[TRAIL_COSTS] = ArraySpec("<f8", (None,))
    arrays[TRAIL_POSITIONS] = ArraySpec("<f8", (None, dimensions))
    return {"arrays": arrays, "match": ("run", "frame", "stage"), "meta": {"best_cost": float, "n_evals": int}}


# --------------------------------------------------------------------------- what a worker accepts


def worker_expectations(run: str | None, frame: int | None = None, stage: int | None = None) -> Expectations:
    """What a worker accepts from the master: before a ``welcome`` (``run`` None) or in a run.

    Parameters
    ----------
    run : str, optional
        The run id of the ``welcome``; None: nothing of a run matches yet.
    frame, stage : int, optional
        The frame whose maps it holds (``stage`` messages must match it) and the current stage.
    """
    return Expectations({
        "welcome": {"meta": {"config": dict}},
        "reject": {"meta": {"reason": str, "versions": list}},
        "frame": FRAME_SPEC,
        "stage": STAGE_SPEC,
        "task": TASK_SPEC,
        "heartbeat": {},
        "bye": {},
    }, ids={"run": run, "frame": frame if run else None, "stage": stage})
