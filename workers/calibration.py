"""A worker's part of the body calibration: the key frames it holds and the tasks it computes.

:class:`CalibrationTasks` takes the validated ``task`` messages of
:mod:`hmcpso_dist.wire.calibration_messages` and returns the ``result`` to send
back (none for the calibration's fixed part and the key frames, which it
holds). A task is computed by the very functions ``hmcpso track`` runs in its
threads (:mod:`hmcpso_dist.bodyfit.calibration_work`), so a result is what the
master would have computed itself, bit for bit.
"""

from __future__ import annotations

import logging

from hmcpso_dist.body.shape import SHAPE_NAMES
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.wire import Message, calibration_messages

log = logging.getLogger("hmcpso.worker")

__all__ = ["CalibrationTasks"]


class CalibrationTasks:
    """The calibration's fixed part, the key frames' maps and the round's fitnesses of one worker.

    Attributes
    ----------
    context : CalibrationContext or None
        From the last ``calibration`` task (None before one).
    maps : dict of int -> FrameMaps
        The key frames held, by key.
    frames : dict of int -> int
        Their capture frame indices.
    """

    def __init__(self):
        self.forget()

    def forget(self) -> None:
        """Drop the calibration and its key frames (a new welcome, a new calibration)."""
        self.context = None
        self.maps: dict = {}
        self.frames: dict[int, int] = {}
        self._work = None

    def answer(self, settings, message: Message) -> list[Message]:
        """The messages answering a validated ``task`` (``settings``: the worker's :class:`WelcomeSettings`).

        Raises
        ------
        ValueError
            Content that does not fit: an unknown kind, a task before the calibration or its key
            frames, arrays of the wrong shapes; nothing is computed then.
        """
        kind = message.meta["kind"]
        if kind == "calibration":
            self._calibration(settings, message)
            return []
        if self.context is None:
            raise ValueError(f"a {kind} task before the calibration's fixed part")
        if kind == "key_frame":
            self._key_frame(settings, message)
            return []
        work = self._held_work()
        n_dof = self.context.layout.n_dof
        if kind == "score":
            batch = calibration_messages.parse_batch(message, len(SHAPE_NAMES), n_dof, len(work.frames))
            self._check_shape(work, batch.round_shape)  # a shape no body has is refused before any work
            costs, evaluations = work.score(batch)
            return [calibration_messages.score_result(settings.run_id, message.task, costs, evaluations)]
        if kind == "search":
            key, round_shape, pose = calibration_messages.parse_search(message, len(SHAPE_NAMES), n_dof,
                                                                       len(work.frames))
            self._check_shape(work, round_shape)  # a shape no body has is refused before any work
            pose, cost, evaluations = work.search_key(round_shape, key, pose)
            return [calibration_messages.search_result(settings.run_id, message.task, pose, cost, evaluations)]
        raise ValueError(f"unknown task kind {kind!r}"[:80])

    # ------------------------------------------------------------------ parts

    def _calibration(self, settings, message: Message) -> None:
        from hmcpso_dist.body.shape import BodySpec
        from hmcpso_dist.bodyfit.calibration_work import CalibrationContext
        from hmcpso_dist.bodyfit.settings import ShapeFitSettings

        start, fixed, budget = calibration_messages.parse_calibration(message)
        self.forget()
        try:
            body = BodySpec.from_mapping(start, "the calibration's start body")
            self.context = CalibrationContext.from_start(body, fixed, ShapeFitSettings(**budget), settings.tracker,
                                                         settings.cameras, settings.model.layout)
        except HmcpsoError as exc:
            raise ValueError(str(exc)) from None
        log.info("calibration: start body of height %.3f m, %d shape parameters fixed", body.height, len(fixed))

    def _key_frame(self, settings, message: Message) -> None:
        from hmcpso_dist.wire.map_codec import decode_frame_maps

        key = calibration_messages.parse_key(message)
        description = message.meta.get("maps")
        if not isinstance(description, dict) or message.frame is None:
            raise ValueError("key frame task without its maps or frame")
        sizes = [(int(c.size[1]), int(c.size[0])) for c in settings.cameras]
        self.maps[key] = decode_frame_maps(description, dict(message.arrays), image_sizes=sizes)
        self.frames[key] = int(message.frame)
        self._work = None

    def _held_work(self):
        """The in-process work over the key frames held (0 .. n-1, all of them), made once."""
        if self._work is None:
            from hmcpso_dist.bodyfit.calibration_work import InProcessWork, RoundFitnesses

            n = len(self.maps)
            if n == 0 or sorted(self.maps) != list(range(n)):
                raise ValueError(f"a calibration task while key frames {sorted(self.maps)} are held")
            rounds = RoundFitnesses(self.context, [self.maps[j] for j in range(n)])
            # one thread: the master hands one piece to each worker, and a worker has one core of the run
            self._work = InProcessWork(self.context, [self.frames[j] for j in range(n)], rounds, threads=1)
        return self._work

    def _check_shape(self, work, round_shape) -> None:
        """Refuse (ValueError) a round shape no body has; the round's model is built here for the work after."""
        try:
            work.rounds.of(round_shape)
        except HmcpsoError as exc:  # a shape no body has
            raise ValueError(str(exc)) from None
