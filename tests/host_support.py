"""A worker host's inputs for the socket-free host tests: a tiny capture's frames and the run's welcome,
and messages as the worker's loop receives them."""

from __future__ import annotations

from dataclasses import dataclass

from hmcpso_dist import wire
from hmcpso_dist.body.layouts import layout_by_name
from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.trackers.loop import FrameSource
from hmcpso_dist.wire import run_messages


@dataclass(frozen=True)
class TinyRun:
    """What a host test needs of a tiny capture, tracked with the subject's average body."""

    layout: object
    body: BodySpec
    model: object
    cameras: list
    prepared: list  # FrameSource.prepare of each frame asked for
    config: dict  # the welcome's config (run_messages.welcome_config)


def tiny_run(path, config, frames: int) -> TinyRun:
    """The first ``frames`` frames of the capture at ``path``, prepared as the tracker prepares them, and the
    welcome a master sends for tracker ``config`` with the capture's average body."""
    with Capture.open(path) as capture:
        layout = layout_by_name(capture.model_name)
        body = BodySpec(capture.subject_height, source="subject_height")
        model = body.model(layout)
        source = FrameSource(capture, model, config.fitness)
        prepared = [source.prepare(capture.start + k) for k in range(frames)]
        cameras = capture.cameras
        welcome = run_messages.welcome_config(config.to_dict(), capture.model_name,
                                              BodySpec.from_model(model).to_dict(), cameras, 2.0)
    return TinyRun(layout, body, model, cameras, prepared, welcome)


def over_the_wire(message: wire.Message, expectations=None) -> wire.Message:
    """``message`` as its receiver gets it: encoded, decoded and (given ``expectations``) validated."""
    received = wire.decode([bytes(f) for f in wire.encode(message)])
    return received if expectations is None else wire.validate(received, expectations)
