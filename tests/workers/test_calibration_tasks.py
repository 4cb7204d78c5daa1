"""workers/calibration.py: a worker's calibration tasks, driven with the master's real messages.

A tiny synthetic capture gives two key frames' maps; every message is built by
``hmcpso_dist.wire.calibration_messages`` as ``master.calibration`` builds it,
sent through the codec and validated against what the host expects, as the
worker's loop does. A worker's results must be what the calibration computes
in one process (``InProcessWork``), bit for bit; content that does not fit is
refused before any work.
"""

from __future__ import annotations

import numpy as np
import pytest
from host_support import over_the_wire, tiny_run

from hmcpso_dist import wire
from hmcpso_dist.body.shape import SHAPE_NAMES
from hmcpso_dist.bodyfit.calibration_work import CalibrationContext, CandidateBatch, InProcessWork, RoundFitnesses
from hmcpso_dist.bodyfit.settings import ShapeFitSettings
from hmcpso_dist.trackers.config import TrackerConfig
from hmcpso_dist.trackers.initialisation import truncated_pose
from hmcpso_dist.wire import calibration_messages as messages
from hmcpso_dist.wire import run_messages
from hmcpso_dist.wire.map_codec import encode_frame_maps
from workers.host import SubswarmHost

RUN = "test-run"
CONFIG = TrackerConfig(seed=5, iterations=4, subswarms=2, particles=12)
SETTINGS = ShapeFitSettings(window=2, key_frames=2, inner_particles=4, inner_iterations=2)


@pytest.fixture(scope="module")
def calibration(synthetic_capture):
    """Two key frames of a tiny capture, the welcome's config, and the in-process work over them."""
    run = tiny_run(synthetic_capture.tiny(n_frames=2), CONFIG, 2)
    context = CalibrationContext.from_start(run.body, None, SETTINGS, CONFIG, run.cameras, run.layout)
    frames = [p.frame for p in run.prepared]
    maps = [p.maps for p in run.prepared]
    pose = truncated_pose(run.model, run.cameras, run.prepared[0].silhouettes)
    return {"config": run.config, "context": context, "frames": frames, "maps": maps,
            "work": InProcessWork(context, frames, RoundFitnesses(context, maps), threads=1),
            "key_poses": np.stack([pose, pose]), "layout": run.layout}


def prepared_host(calibration) -> SubswarmHost:
    """A host welcomed into the run and sent the calibration's fixed part and both key frames."""
    host = SubswarmHost()
    host.welcome(over_the_wire(run_messages.welcome(RUN, None, calibration["config"]), host.expectations))
    context = calibration["context"]
    sent = [messages.calibration_task(RUN, 1, context.start.to_dict(), context.fixed, context.settings.to_dict())]
    for j, (frame, maps) in enumerate(zip(calibration["frames"], calibration["maps"])):
        sent.append(messages.key_frame_task(RUN, 2 + j, j, frame, *encode_frame_maps(maps, "up-zlib")))
    for message in sent:
        assert host.task(over_the_wire(message, host.expectations)) == []
    return host


def a_batch(calibration, n: int = 3) -> CandidateBatch:
    context = calibration["context"]
    dims = np.array([SHAPE_NAMES.index("thigh_length"), SHAPE_NAMES.index("calf_length")])
    pose_dims = np.array([i for i, dof in enumerate(calibration["layout"].dof_names) if dof.startswith("l_knee")])
    rng = np.random.default_rng(3)
    positions = context.shape0[dims] * (1 + 0.05 * rng.standard_normal((n, len(dims))))
    return CandidateBatch(context.shape0, context.shape0, dims, pose_dims, calibration["key_poses"], positions)


def test_a_workers_candidate_costs_are_the_in_process_ones_bit_for_bit(calibration):
    host, batch = prepared_host(calibration), a_batch(calibration)
    expected, evaluations = calibration["work"].score(batch)
    for row in range(len(batch.positions)):  # one task a candidate, as the master sends them
        task = messages.score_task(RUN, 10 + row, batch.part([row]))
        (result,) = host.task(over_the_wire(task, host.expectations))
        received = over_the_wire(result)
        assert received.type == wire.MessageType.RESULT and received.task == 10 + row
        wire.validate(received, wire.Expectations({"result": messages.result_spec("score", 1)}, ids={"run": RUN}))
        assert received.arrays["costs"].tobytes() == expected[row : row + 1].tobytes()
        assert received.meta["evaluations"] == evaluations // len(batch.positions)


def test_a_workers_key_frame_search_is_the_in_process_one_bit_for_bit(calibration):
    host, context = prepared_host(calibration), calibration["context"]
    expected, _ = calibration["work"].search(context.shape0, calibration["key_poses"])
    n_dof = calibration["layout"].n_dof
    for j in range(2):
        (result,) = host.task(over_the_wire(messages.search_task(RUN, 20 + j, j, context.shape0,
                                                                 calibration["key_poses"][j]), host.expectations))
        wire.validate(result, wire.Expectations({"result": messages.result_spec("search", n_dof)}, ids={"run": RUN}))
        assert result.arrays["pose"].tobytes() == expected[j].tobytes()
        assert result.meta["evaluations"] > 0


def _with(message: wire.Message, **arrays) -> wire.Message:
    return wire.Message(message.type, run=message.run, task=message.task, arrays={**message.arrays, **arrays},
                        meta=dict(message.meta))


@pytest.mark.parametrize("broken", [
    "no calibration", "key out of range", "dims out of range", "repeated dims", "positions of other width",
    "not finite", "too many candidates", "search of a key frame not held", "bad settings", "unknown kind",
    "a shape no body has",
])
def test_content_that_does_not_fit_is_refused_before_any_work(calibration, broken):
    host, context = prepared_host(calibration), calibration["context"]
    batch = a_batch(calibration)
    score = messages.score_task(RUN, 30, batch)
    message = {
        "no calibration": None,
        "key out of range": messages.key_frame_task(RUN, 30, messages.MAX_KEY_FRAMES, 0,
                                                    *encode_frame_maps(calibration["maps"][0], "raw")),
        "dims out of range": _with(score, shape_dims=np.array([0, len(SHAPE_NAMES)])),
        "repeated dims": _with(score, shape_dims=np.array([1, 1])),
        "positions of other width": _with(score, positions=np.zeros((2, 3))),
        "not finite": _with(score, key_poses=np.full_like(batch.key_poses, np.nan)),
        "too many candidates": _with(score, positions=np.zeros((messages.MAX_CANDIDATES + 1, 2))),
        "search of a key frame not held": messages.search_task(RUN, 30, 2, context.shape0, batch.key_poses[0]),
        "bad settings": messages.calibration_task(RUN, 30, context.start.to_dict(), [],
                                                  {**context.settings.to_dict(), "inner_particles": -1}),
        "unknown kind": wire.Message("task", run=RUN, task=30, meta={"kind": "mine"}),
        "a shape no body has": _with(score, round_shape=np.full(len(SHAPE_NAMES), -1.0)),
    }[broken]
    if message is None:  # a score task to a host that was never sent the calibration
        host = SubswarmHost()
        host.welcome(over_the_wire(run_messages.welcome(RUN, None, calibration["config"]), host.expectations))
        message = score
    with pytest.raises(ValueError):
        host.task(over_the_wire(message, host.expectations))


def test_a_new_welcome_forgets_the_calibration(calibration):
    host = prepared_host(calibration)
    host.welcome(over_the_wire(run_messages.welcome(RUN + "-2", None, calibration["config"]), host.expectations))
    assert host.calibration.context is None and host.calibration.maps == {}
    with pytest.raises(ValueError):
        host.task(over_the_wire(messages.score_task(RUN + "-2", 1, a_batch(calibration)), host.expectations))
