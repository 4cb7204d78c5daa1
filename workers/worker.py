"""`hmcpso-worker`'s loop: one DEALER to the master, the frame's maps, its sub-swarms.

The worker connects one DEALER (identity ``hostname-pid-random``) to the
master's ROUTER and says ``hello`` with the protocol versions it speaks. Then it
answers, in one thread:

* ``welcome``: the run id and configuration (tracker settings, cameras, body);
* ``frame``: the frame's maps (zero-copy views of the received buffers), from
  which it builds the frame's ``Fitness`` exactly as ``hmcpso track`` does;
* ``stage``: a ``StagePlan`` and the sub-swarms it owns, optionally each with a
  state to continue from (a take-over after another worker was lost); it runs
  ``init_state`` (iteration 0) for the others and reports;
* ``step t``: ``advance_subswarm`` for each owned sub-swarm, one ``report`` each
  (full state, best cost, evaluation count);
* streaming: a ``stage`` whose meta says ``stream: true`` releases all its
  iterations at once (see :mod:`master.runner`): the worker runs them back to
  back, iteration by iteration over its sub-swarms, without waiting for a
  ``step`` (a sub-swarm's update reads only its own state within a stage, so
  the numbers are the same). It reports every ``report_every`` iterations (the
  stage's meta, default 1) and at the stage's last iteration: the full state
  after the last iteration covered plus the *trail*, the sub-swarm's best
  cost ``(m,)`` and position ``(m, d)`` after each of the ``m`` iterations
  covered, which is all the master's step (eq 3-5) reads of them;
* ``reject`` / ``bye``: it prints why and exits.

Liveness is libzmq's: the DEALER runs ZMTP heartbeats (``ZMQ_HEARTBEAT_*``),
sent and answered by libzmq's I/O thread, so a long computation here never
delays them, and a socket monitor tells this loop when the connection to the
master is up or down. A worker that has had no connection for
``master_timeout`` seconds exits (cleanly, status 0, once it had joined).

Exit status: 0 run finished / master gone; 1 never reached the master;
3 refused (protocol version, CURVE key).
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import socket
import sys
import time

import msgpack
import numpy as np
import zmq
from zmq.utils.monitor import recv_monitor_message

from hmcpso_dist import protocol
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.protocol import TRAIL_COSTS, TRAIL_POSITIONS, ArraySpec, Expectations, Message, MessageType
from hmcpso_dist.swarm import STATE_FIELDS, SwarmState
from hmcpso_dist.trackers.stages import StagePlan, advance_subswarm, init_state, stage_fitness

log = logging.getLogger("hmcpso.worker")

EXIT_OK, EXIT_UNREACHABLE, EXIT_REFUSED = 0, 1, 3
POLL_MS = 100
RESUME_PREFIX = "resume_"
SEND_TIMEOUT_MS = 5000
_MONITOR_EVENTS = (zmq.EVENT_HANDSHAKE_SUCCEEDED | zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
                   | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)


class WorkerExit(Exception):
    """Leave the loop with an exit status and a one-line reason."""

    def __init__(self, code: int, reason: str, level: int | None = None):
        super().__init__(reason)
        self.code = code
        self.reason = reason
        self.level = level if level is not None else (logging.INFO if code == EXIT_OK else logging.ERROR)


def parse_die_at(text: str | None) -> tuple[tuple[int, int, int], int] | None:
    """``"frame:stage:iteration[:KILL|STOP]"`` -> ``((frame, stage, iteration), signal)``.

    The test hook that sends this worker SIGKILL (default) or SIGSTOP when that iteration is due.
    """
    if not text:
        return None
    fields = text.split(":")
    try:
        if len(fields) not in (3, 4):
            raise ValueError
        when = tuple(int(x) for x in fields[:3])
        signum = {"KILL": signal.SIGKILL, "STOP": signal.SIGSTOP}[(fields[3] if len(fields) == 4 else "KILL").upper()]
    except (ValueError, KeyError):
        raise HmcpsoError(f"--test-die-at {text!r}: expected FRAME:STAGE:ITERATION[:KILL|STOP], e.g. 0:2:3") from None
    return when, signum


def make_identity() -> bytes:
    """``hostname-pid-random`` (DESIGN.md): unique per process, readable in the master's log."""
    host = "".join(c if c.isalnum() or c in "-._" else "_" for c in socket.gethostname())[:64] or "host"
    return f"{host}-{os.getpid()}-{secrets.token_hex(3)}".encode("ascii")


def cameras_from_meta(items) -> list:
    """Rebuild the capture's cameras from the ``welcome`` (the values are exact float64)."""
    from hmcpso_dist.camera import Camera

    cameras = []
    for item in items:
        cameras.append(Camera(str(item["name"]), (int(item["size"][0]), int(item["size"][1])),
                              np.asarray(item["K"], dtype=np.float64).reshape(3, 3),
                              np.asarray(item["dist"], dtype=np.float64),
                              np.asarray(item["R"], dtype=np.float64).reshape(3, 3),
                              np.asarray(item["t"], dtype=np.float64)))
    return cameras


class _Run:
    """What the ``welcome`` said: settings, body model, cameras."""

    def __init__(self, run_id: str, config: dict):
        from hmcpso_dist.body import layout_by_name
        from hmcpso_dist.bodyshape import BodySpec
        from hmcpso_dist.trackers.config import TrackerConfig

        self.id = run_id
        self.tracker = TrackerConfig.from_dict(dict(config["tracker"]))
        self.seed = self.tracker.seed
        self.model = BodySpec.from_mapping(config["body"], "welcome body").model(layout_by_name(config["model"]))
        self.cameras = cameras_from_meta(config["cameras"])


class Worker:
    """One sub-swarm worker process.

    Parameters
    ----------
    master : str
        ``tcp://HOST:PORT`` of the master.
    name : str, optional
        Shown in the master's log (default: the identity).
    keys : str or Path, optional
        Key folder: CURVE with ``NAME.key_secret`` and ``master.key``.
    key_name : str
        Which ``*.key_secret`` of the folder is this worker's.
    master_timeout : float
        Seconds without a connection to the master before exiting.
    heartbeat_timeout : float
        ZMTP heartbeat timeout of the connection, seconds.
    die_at : ((frame, stage, iteration), signal), optional
        Test hook: send this process ``signal`` (SIGKILL, SIGSTOP) when that iteration is due.
    protocol_version : int
        Test hook: say hello speaking this version only.
    """

    def __init__(self, master: str, name: str | None = None, *, keys=None, key_name: str = "worker",
                 master_timeout: float = 30.0, heartbeat_timeout: float = 2.0,
                 die_at: tuple[tuple[int, int, int], int] | None = None, protocol_version: int = protocol.PROTOCOL_VERSION,
                 context: zmq.Context | None = None):
        self.master = master
        self.identity = make_identity()
        self.name = name or self.identity.decode()
        self.master_timeout = master_timeout
        self.die_at = die_at
        self.protocol_version = protocol_version
        self.context = context or zmq.Context.instance()
        self.sock = self.context.socket(zmq.DEALER)
        s = self.sock
        s.setsockopt(zmq.IDENTITY, self.identity)
        s.setsockopt(zmq.MAXMSGSIZE, protocol.DEFAULT_LIMITS.max_buffer_bytes)
        s.setsockopt(zmq.SNDTIMEO, SEND_TIMEOUT_MS)
        s.setsockopt(zmq.LINGER, 1000)
        s.setsockopt(zmq.RECONNECT_IVL, 100)
        s.setsockopt(zmq.RECONNECT_IVL_MAX, 1000)
        timeout_ms = max(1, int(heartbeat_timeout * 1000))
        s.setsockopt(zmq.HEARTBEAT_IVL, max(1, timeout_ms // 4))
        s.setsockopt(zmq.HEARTBEAT_TIMEOUT, max(1, timeout_ms * 3 // 4))
        self.curve = keys is not None
        if keys is not None:
            from hmcpso_dist.commands.keys import worker_keys

            public, secret, master_public = worker_keys(keys, key_name)
            s.curve_publickey = public
            s.curve_secretkey = secret
            s.curve_serverkey = master_public
        self.monitor = s.get_monitor_socket(_MONITOR_EVENTS)
        self.poller = zmq.Poller()
        self.poller.register(s, zmq.POLLIN)
        self.poller.register(self.monitor, zmq.POLLIN)
        self.run_info: _Run | None = None
        self.frame: int | None = None
        self.fitness = None
        self.plan = None
        self.stage_key: tuple[int, int] | None = None
        self.states: dict[int, tuple[int, SwarmState]] = {}
        self.stage_fitness = None
        self.eval_s = 0.0
        self.connected = False
        self.ever_connected = False
        self.disconnected_at = time.monotonic()
        self.welcomed = False
        self.handshake_failures = 0
        self.dropped = 0
        self.expectations = self._expectations(None)

    # ------------------------------------------------------------------ setup

    def _expectations(self, run_id: str | None) -> Expectations:
        return Expectations({
            "welcome": {"meta": {"config": dict}},
            "reject": {"meta": {"reason": str, "versions": list}},
            "frame": {"match": ("run",), "meta": {"maps": dict}, "extra_arrays": True},
            "stage": {"match": ("run", "frame"), "extra_arrays": True,
                      "arrays": {"dims": ArraySpec("<i8", (None,)), "base_pose": ArraySpec("<f8", (None,), True),
                                 "center": ArraySpec("<f8", (None,), True), "sigma": ArraySpec("<f8", (None,), True),
                                 "bounds_lower": ArraySpec("<f8", (None,)), "bounds_upper": ArraySpec("<f8", (None,)),
                                 "bounds_vmax": ArraySpec("<f8", (None,))},
                      "meta": {"plan": dict, "swarms": list, "resume_iteration": int}},
            "step": {"match": ("run", "frame", "stage")},
            "heartbeat": {},
            "bye": {},
        }, ids={"run": run_id, "frame": self.frame if run_id else None})

    def _hello_frames(self) -> list[bytes]:
        if self.protocol_version == protocol.PROTOCOL_VERSION:
            return protocol.encode(protocol.hello(self.name))
        # test hook: a worker of another protocol version (its header says so; encode refuses to)
        header = {"protocol": self.protocol_version, "type": "hello", "arrays": [],
                  "meta": {"name": self.name, "versions": [self.protocol_version]}}
        return [msgpack.packb(header, use_bin_type=True)]

    # ------------------------------------------------------------------ loop

    def run(self) -> int:
        """Serve until told to stop; returns the exit status."""
        log.info("worker %s connecting to %s (%s)", self.name, self.master, "CURVE" if self.curve else "no encryption")
        try:
            self.sock.connect(self.master)
        except zmq.ZMQError as exc:
            raise HmcpsoError(f"--master {self.master}: {exc.strerror}") from None
        self._send(self._hello_frames())
        try:
            while True:
                events = dict(self.poller.poll(POLL_MS))
                if self.monitor in events:
                    self._monitor_events()
                if self.sock in events:
                    for _ in range(64):
                        try:
                            frames = self.sock.recv_multipart(zmq.NOBLOCK, copy=False)
                        except zmq.Again:
                            break
                        self._handle(frames)
                self._check_master()
        except WorkerExit as stop:
            if stop.code == EXIT_OK:
                log.log(stop.level, "worker %s: %s", self.name, stop.reason)
            else:  # always shown, whatever the log level
                print(f"hmcpso-worker {self.name}: error: {stop.reason}", file=sys.stderr, flush=True)
            return stop.code
        finally:
            self.close()

    def close(self) -> None:
        try:
            self.sock.disable_monitor()
        except zmq.ZMQError:
            pass
        self.monitor.close(linger=0)
        self.sock.close(linger=200)

    def leave(self, reason: str) -> None:
        """Say bye to the master (on SIGTERM / Ctrl-C)."""
        if self.connected:
            self._send(protocol.encode(protocol.bye(reason)))

    def _send(self, frames) -> None:
        try:
            self.sock.send_multipart(frames)
        except zmq.Again:
            log.warning("send to the master timed out; dropping a message")

    def _monitor_events(self) -> None:
        for _ in range(64):
            try:
                event = recv_monitor_message(self.monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            kind = event["event"]
            if kind == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                again = self.ever_connected
                self.connected = self.ever_connected = True
                log.info("connected to the master %s", self.master)
                if again:  # a master restarted or that dropped us: join again
                    self.welcomed = False
                    self._send(self._hello_frames())
            elif kind == zmq.EVENT_DISCONNECTED:
                if self.connected:
                    log.warning("lost the connection to the master; waiting up to %.0f s", self.master_timeout)
                    self.disconnected_at = time.monotonic()
                self.connected = False
            elif kind == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                raise WorkerExit(EXIT_REFUSED, f"the master {self.master} refused this worker's CURVE key "
                                               f"(status {int(event['value'])}): its public key is not in the "
                                               "master's allow-list (KEYS/workers/*.key)")
            else:
                self.handshake_failures += 1
                if self.handshake_failures >= 3:
                    hint = ("does the master use the keys whose master.key this worker has?" if self.curve
                            else "the master probably requires CURVE keys (--keys DIR)")
                    raise WorkerExit(EXIT_REFUSED, f"handshake with the master {self.master} failed: {hint}")

    def _check_master(self) -> None:
        if self.connected:
            return
        away = time.monotonic() - self.disconnected_at
        if away > self.master_timeout:
            if self.ever_connected:
                raise WorkerExit(EXIT_OK, f"the master is gone (no connection for {away:.0f} s); exiting",
                                 logging.WARNING)
            raise WorkerExit(EXIT_UNREACHABLE, f"could not reach the master at {self.master} "
                                               f"within {self.master_timeout:.0f} s")

    # ------------------------------------------------------------------ messages

    def _drop(self, detail: str) -> None:
        self.dropped += 1
        if self.dropped <= 10:
            log.warning("dropped a message from the master: %s", detail)

    def _handle(self, frames) -> None:
        try:
            message = protocol.decode(frames)
        except protocol.UnsupportedVersion as exc:
            if exc.message_type == "reject":
                raise WorkerExit(EXIT_REFUSED, f"rejected by the master: it speaks protocol version "
                                               f"{exc.received}, this worker speaks "
                                               f"{self.protocol_version}") from None
            self._drop(exc.detail)
            return
        except protocol.ProtocolError as exc:
            self._drop(exc.detail)
            return
        try:
            protocol.validate(message, self.expectations)
        except protocol.ProtocolError as exc:
            if message.type == MessageType.STEP and exc.kind == "stale":
                return  # a step of a stage this worker no longer serves (e.g. after a take-over): normal
            self._drop(exc.detail)
            return
        handler = getattr(self, f"_on_{message.type.value}")
        try:
            handler(message)
        except (KeyError, TypeError, ValueError) as exc:  # inconsistent content from the master
            self._drop(f"{message.type.value}: {exc}"[:300])

    def _on_welcome(self, message: Message) -> None:
        self.run_info = _Run(message.run, message.meta["config"])
        self.welcomed = True
        self.frame = None
        self.fitness = None
        self.plan = self.stage_key = None
        self.states = {}
        self.expectations = self._expectations(message.run)
        log.info("welcomed into run %s (%d cameras, seed %d)", message.run, len(self.run_info.cameras),
                 self.run_info.seed)

    def _on_reject(self, message: Message) -> None:
        versions = ", ".join(str(v) for v in message.meta["versions"])
        raise WorkerExit(EXIT_REFUSED, f"rejected by the master: {message.meta['reason']} (the master speaks "
                                       f"protocol version(s) {versions}; this worker speaks "
                                       f"{self.protocol_version})")

    def _on_bye(self, message: Message) -> None:
        reason = message.meta.get("reason", "")
        if self.welcomed and "hello" in str(reason):
            self.welcomed = False  # the master forgot us (e.g. declared us lost): join again
            log.warning("the master says: %s; saying hello again", reason)
            self._send(self._hello_frames())
            return
        raise WorkerExit(EXIT_OK, f"the master said bye: {reason}")

    def _on_heartbeat(self, message: Message) -> None:
        pass

    def _on_frame(self, message: Message) -> None:
        from hmcpso_dist.fitness import Fitness
        from hmcpso_dist.maps import FrameMaps

        started = time.perf_counter()
        self.fitness = None  # hold one frame's maps at a time
        self.plan = self.stage_key = None
        self.states = {}
        arrays = {k: v for k, v in message.arrays.items()}
        maps = FrameMaps.from_buffers(message.meta["maps"], arrays)
        run = self.run_info
        self.fitness = Fitness(run.model, run.cameras, maps, kind=run.tracker.fitness)
        self.frame = message.frame
        self.expectations = self.expectations.at(frame=message.frame)
        self._send(protocol.encode(protocol.heartbeat({"frame": message.frame,
                                                       "setup_s": time.perf_counter() - started})))

    def _on_stage(self, message: Message) -> None:
        if self.fitness is None:
            raise ValueError("stage before the frame's maps")
        meta = message.meta
        key = (message.frame, message.stage)
        if key != self.stage_key:
            plan_arrays = {k: v for k, v in message.arrays.items() if not k.startswith(RESUME_PREFIX)}
            plan = StagePlan.unpack(meta["plan"], plan_arrays)
            if plan.frame != message.frame or plan.stage != message.stage:
                raise ValueError("plan ids differ from the message's")
            self.plan, self.stage_key, self.states = plan, key, {}
            self.stage_fitness = stage_fitness(plan, self._timed_fitness)
            self.expectations = self.expectations.at(stage=message.stage)
        plan = self.plan
        swarms = [int(s) for s in meta["swarms"]]
        if not swarms or any(not 0 <= s < plan.n_subswarms for s in swarms):
            raise ValueError(f"sub-swarms {swarms} outside 0..{plan.n_subswarms - 1}")
        resume = meta["resume_iteration"]
        if resume >= 0:
            if len(swarms) != 1 or resume >= plan.iterations:
                raise ValueError("a take-over continues one sub-swarm at a valid iteration")
            state = SwarmState.unpack({k: message.arrays[RESUME_PREFIX + k] for k in STATE_FIELDS})
            if state.positions.shape != (plan.subswarm_particles, plan.dimensions):
                raise ValueError(f"take-over state of shape {state.positions.shape}")
            self.states[swarms[0]] = (resume, state)
            log.info("continuing sub-swarm %d of frame %d stage %d from iteration %d", swarms[0], *key, resume)
        else:
            for s in swarms:
                self._maybe_die(0)
                self.eval_s = 0.0
                state, n = init_state(plan, s, self.run_info.seed, self.stage_fitness)
                self.states[s] = (0, state)
                self._report(s, 0, state, n)
        if meta.get("stream") is True:
            every = meta.get("report_every", 1)
            if type(every) is not int or not 1 <= every <= plan.iterations:
                raise ValueError(f"report_every {every!r} outside 1..{plan.iterations}")
            self._stream(swarms, every)

    def _stream(self, swarms: list[int], every: int) -> None:
        """Run ``swarms`` to the end of the stage, reporting every ``every`` iterations and at
        the last (streaming)."""
        plan = self.plan
        last = plan.iterations - 1
        trails: dict[int, list] = {s: [] for s in swarms}
        self.eval_s = 0.0
        for t in range(1, plan.iterations):
            for s in swarms:
                done, state = self.states[s]
                if done != t - 1:
                    continue  # a resumed sub-swarm further along
                self._maybe_die(t)
                state, n = advance_subswarm(plan, s, t, state, self.run_info.seed, self.stage_fitness)
                self.states[s] = (t, state)
                trail = trails[s]
                trail.append((state.best_cost, state.best_position))
                if len(trail) == every or t == last:
                    self._report(s, t, state, n * len(trail), trail)
                    trails[s] = []
                    self.eval_s = 0.0

    def _on_step(self, message: Message) -> None:
        t = message.iteration
        plan = self.plan
        if plan is None or t >= plan.iterations:
            raise ValueError(f"step {t} outside the stage")
        only = message.swarm
        for s in sorted(self.states):
            if only is not None and s != only:
                continue
            done, state = self.states[s]
            if done != t - 1:
                continue  # already there (a repeated step) or not this sub-swarm's turn
            self._maybe_die(t)
            self.eval_s = 0.0
            state, n = advance_subswarm(plan, s, t, state, self.run_info.seed, self.stage_fitness)
            self.states[s] = (t, state)
            self._report(s, t, state, n)

    def _report(self, swarm: int, t: int, state: SwarmState, n: int, trail: list | None = None) -> None:
        """Send the full state after iteration ``t`` and the trail of ``(best cost, best position)``
        of the iterations it covers (default: ``t`` alone); ``eval_s``: the fitness seconds they took."""
        plan = self.plan
        trail = trail or [(state.best_cost, state.best_position)]
        arrays = state.pack()
        arrays[TRAIL_COSTS] = np.array([cost for cost, _ in trail], dtype=np.float64)
        arrays[TRAIL_POSITIONS] = np.array([position for _, position in trail], dtype=np.float64)
        frames = protocol.encode(protocol.report(self.run_info.id, plan.frame, plan.stage, t, swarm, arrays,
                                                 state.best_cost, n, meta={"eval_s": self.eval_s}))
        self._send(frames)

    def _timed_fitness(self, poses: np.ndarray) -> np.ndarray:
        started = time.perf_counter()
        costs = self.fitness(poses)
        self.eval_s += time.perf_counter() - started
        return costs

    def _maybe_die(self, iteration: int) -> None:
        if self.die_at is not None and self.die_at[0] == (self.plan.frame, self.plan.stage, iteration):
            when, signum = self.die_at
            self.die_at = None
            log.warning("test hook: %s at frame %d stage %d iteration %d", signal.Signals(signum).name, *when)
            os.kill(os.getpid(), signum)
