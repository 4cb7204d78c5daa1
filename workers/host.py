"""The sub-swarms a worker hosts: the run's settings, the frame's fitness, the stage's states.

:class:`SubswarmHost` is the worker without its socket. It takes decoded,
validated messages of the master (:mod:`hmcpso_dist.wire.run_messages`) and returns
the messages to send back:

* ``welcome``: the run id and configuration (tracker settings, cameras, body),
  held as :class:`WelcomeSettings`;
* ``frame``: the frame's maps (views of the received buffers) and, when the
  run has them, its 2D keypoints, from which it builds the frame's ``Fitness``
  exactly as ``hmcpso track`` does (the run's evidence mode); answered
  with a heartbeat carrying the set-up time;
* ``stage``: a ``StagePlan``, the sub-swarms this worker owns and
  ``report_every``. It runs ``init_state`` (iteration 0) for each and reports,
  then every iteration of the stage back to back, one report interval of one
  sub-swarm at a time (a *span*: one compiled loop; a sub-swarm's update reads
  only its own state within a stage, so nothing is awaited from the master). It reports every
  ``report_every`` iterations and at the stage's last: the full state after
  the last iteration covered plus the *trail*, the sub-swarm's best cost
  ``(m,)`` and position ``(m, d)`` after each of the ``m`` iterations covered,
  which is all the master's step (eq 3-5) reads of it;
* ``task``: a piece of the body calibration, or what it needs (the key frames'
  maps), answered by its ``result`` (:mod:`workers.calibration`);
* a take-over ``stage`` (another worker was lost) names one sub-swarm and the
  state to continue from at ``resume_iteration``; the host streams on from
  the next iteration (from 0 when the master held no state of it yet).

:meth:`SubswarmHost.stage` is a generator: each report is yielded as soon as
it is computed, so the caller sends it while the next iterations run.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

from hmcpso_dist.optim.swarm import SwarmState
from hmcpso_dist.trackers.stages import Span, StagePlan, stage_fitness, subswarm_iterations
from hmcpso_dist.wire import Expectations, Message, run_messages

log = logging.getLogger("hmcpso.worker")


class WelcomeSettings:
    """What the ``welcome`` said: the run id, tracker settings, body model, cameras.

    Parameters
    ----------
    run_id : str
    config : mapping
        The welcome's ``config``: ``tracker`` (``TrackerConfig.to_dict``), ``model``
        (``"34dof"`` / ``"31dof"`` / ``"36dof"``), ``body`` (``BodySpec.to_dict``), ``cameras``
        (:func:`hmcpso_dist.wire.run_messages.encode_cameras`).
    """

    def __init__(self, run_id: str, config):
        from hmcpso_dist.body.layouts import layout_by_name
        from hmcpso_dist.body.shape import BodySpec
        from hmcpso_dist.trackers.config import TrackerConfig

        self.run_id = run_id
        self.tracker = TrackerConfig.from_dict(dict(config["tracker"]))
        self.seed = self.tracker.seed
        self.model = BodySpec.from_mapping(config["body"], "welcome body").model(layout_by_name(config["model"]))
        self.cameras = run_messages.decode_cameras(config["cameras"])


class SubswarmHost:
    """The sub-swarms of one worker, without a socket (see the module docstring).

    Attributes
    ----------
    settings : WelcomeSettings or None
        The welcome's settings (None before a welcome).
    expectations : Expectations
        What to accept from the master now (run and frame ids follow the messages).
    frame : int or None
        The frame whose maps are held.
    plan : StagePlan or None
        The current stage.
    states : dict of int -> (int, SwarmState or None)
        Per owned sub-swarm, the last iteration computed and the state after it
        (``NO_RESUME`` and None before its initialisation).
    eval_s : float
        Fitness seconds since the last report.
    """

    def __init__(self):
        from workers.calibration import CalibrationTasks

        self.settings: WelcomeSettings | None = None
        self.expectations: Expectations = run_messages.worker_expectations(None)
        self.calibration = CalibrationTasks()
        self._forget_frame()

    def _forget_frame(self) -> None:
        self.frame: int | None = None
        self.fitness = None
        self._forget_stage()

    def _forget_stage(self) -> None:
        self.plan: StagePlan | None = None
        self.stage_key: tuple[int, int] | None = None
        self.states: dict[int, tuple[int, SwarmState | None]] = {}
        self.stage_fitness = None
        self.eval_s = 0.0

    # ------------------------------------------------------------------ messages

    def welcome(self, message: Message) -> None:
        """Join the run of a validated ``welcome`` (forgetting any earlier one)."""
        self.settings = WelcomeSettings(message.run, message.meta["config"])
        self._forget_frame()
        self.calibration.forget()
        self.expectations = run_messages.worker_expectations(message.run)
        log.info("welcomed into run %s (%d cameras, seed %d)", message.run, len(self.settings.cameras),
                 self.settings.seed)

    def frame_maps(self, message: Message) -> list[Message]:
        """Load a validated ``frame``'s maps; returns the heartbeat that says it is ready."""
        from hmcpso_dist.likelihood.fitness import Fitness

        started = time.perf_counter()
        self.fitness = None  # hold one frame's maps at a time
        self._forget_stage()
        maps = run_messages.frame_maps(message, self.settings.cameras)
        settings = self.settings
        tracker = settings.tracker
        self.fitness = Fitness(settings.model, settings.cameras, maps, kind=tracker.fitness,
                               evidence=tracker.evidence, keypoint_weight=tracker.keypoint_weight)
        self.frame = message.frame
        self.expectations = self.expectations.at(frame=message.frame)
        return [run_messages.frame_ready(message.frame, time.perf_counter() - started)]

    def task(self, message: Message) -> list[Message]:
        """Compute a validated calibration ``task`` (:class:`workers.calibration.CalibrationTasks`); its result.

        Raises
        ------
        ValueError
            Content that does not fit the task's kind or what is held.
        """
        return self.calibration.answer(self.settings, message)

    def stage(self, message: Message) -> Iterator[Message]:
        """Run a validated ``stage`` to its end, yielding each report as it is due.

        Raises
        ------
        ValueError
            Content inconsistent with the frame held (a stage before the maps, plan ids,
            sub-swarms, take-over state): nothing has been computed then.
        """
        if self.fitness is None:
            raise ValueError("stage before the frame's maps")
        key = (message.frame, message.stage)
        if key != self.stage_key:
            plan = run_messages.stage_plan(message)
            self.plan, self.stage_key, self.states = plan, key, {}
            self.stage_fitness = stage_fitness(plan, self._timed_fitness)
        plan = self.plan
        swarms, resume, every = run_messages.stage_swarms(message, plan)
        if resume != run_messages.NO_RESUME:
            self.states[swarms[0]] = (resume, run_messages.resume_state(message, plan))
            log.info("continuing sub-swarm %d of frame %d stage %d from iteration %d", swarms[0], *key, resume)
        else:
            self.states.update({s: (run_messages.NO_RESUME, None) for s in swarms})  # nothing computed yet
        yield from self._stream(swarms, every)

    # ------------------------------------------------------------------ the stage's work

    def _stream(self, swarms: list[int], every: int) -> Iterator[Message]:
        """Run ``swarms`` to the end of the stage: the initialisation of those not begun, reported
        alone, then a report every ``every`` iterations and at the last.

        Each report interval of a sub-swarm is one span (``advance_subswarm_span``:
        one compiled loop over the compiled fitness); the sub-swarms take turns
        by interval, so the master hears of each of them at the same pace.
        """
        last = self.plan.iterations - 1
        while True:
            moved = False
            for s in swarms:
                done, state = self.states[s]
                if done >= last:
                    continue
                end = 0 if done < 0 else min(done + every, last)
                yield self._report_span(s, done + 1, end, state)
                moved = True
            if not moved:
                return

    def _report_span(self, swarm: int, first: int, last: int, state: SwarmState | None) -> Message:
        """Compute iterations ``first .. last`` of ``swarm`` and hold the state; their report."""
        self.eval_s = 0.0
        started = time.perf_counter()
        span = self._iterations(swarm, first, last, state)
        if first > 0:  # a span is the fitness, nearly all of it (the initialisation's is timed by its fitness)
            self.eval_s = time.perf_counter() - started
        self.states[swarm] = (last, span.state)
        return self._report(swarm, last, span.state, span.evaluations, list(zip(span.best_costs, span.best_positions)))

    def _iterations(self, swarm: int, first: int, last: int, state: SwarmState | None) -> Span:
        """Iterations ``first .. last`` of ``swarm`` from its state after ``first - 1`` (its
        initialisation alone when ``first == 0``)."""
        return subswarm_iterations(self.plan, swarm, state, first, last, self.settings.seed, self.fitness,
                                   self.stage_fitness)

    def _report(self, swarm: int, t: int, state: SwarmState, n: int, trail: list | None = None) -> Message:
        """The report of ``swarm``'s state after ``t`` and the trail of the iterations it covers
        (default: ``t`` alone); ``n`` evaluations, ``eval_s`` seconds of fitness."""
        trail = trail or [(state.best_cost, state.best_position)]
        return run_messages.report_message(self.settings.run_id, self.plan, swarm, t, state, trail, n, self.eval_s)

    def _timed_fitness(self, poses):
        started = time.perf_counter()
        costs = self.fitness(poses)
        self.eval_s += time.perf_counter() - started
        return costs
