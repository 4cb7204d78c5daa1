"""A frame source whose maps are built in a child process, frame k+1 while frame k is searched.

The master builds each frame's maps once (video decoding, background
subtraction, shadows, edges) and sends them to the workers. Much of that work
is Python and numpy between OpenCV calls, so a thread would hold the GIL the
master's own loop needs (a thread behind the GIL gave no overlap at all on
two cores: docs/benchmarks.md). :class:`ProcessFrameSource` runs the very
``trackers.loop.FrameSource`` of ``hmcpso track`` in a child process
(``multiprocessing``, *spawn*: the master holds ZeroMQ sockets and threads,
which a fork would copy half-made):

* the child opens the capture itself and builds the frames in the order they
  are asked for, and is told every finished frame's pose (``observe``) before
  the frame whose capture volume follows it (``FrameSource.VOLUME_LAG``), so
  it builds the same maps as ``hmcpso track``, byte for byte;
* the child starts from the backgrounds the master has learned from the capture
  already (its body calibration's, :mod:`hmcpso_dist.imaging.capture_backgrounds`),
  and learns them only when there are none;
* the child sends each frame's maps in their wire form (:mod:`hmcpso_dist.wire.map_codec`,
  the run's codec): each view's non-zero box, about 2.9 MB a frame on the real
  4 x 1088x1920 capture where the pickled maps were 16.7 MB; the master pastes
  the boxes into zeros (the maps byte for byte) and sends the workers the same
  encoding, with the frame's keypoints added (:meth:`ProcessFrameSource.encoded`),
  so it neither receives the full maps nor packs them again;
* :meth:`ProcessFrameSource.prepare` returns frame ``k`` and asks for the next
  one at once; the master builds the pose fitness over the received maps (it
  needs its own to evaluate its swarm and to check the workers).

A failure in the child (a truncated video, say) reaches the caller as the
same exception, one line for the user; a child that dies is an error that
names the frame. Ctrl-C stops the child quietly: the master reports it.
"""

from __future__ import annotations

import logging
import multiprocessing
import pickle
import time
from collections.abc import Sequence

from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.imaging.map_scales import DEFAULT_MAP_SCALE
from hmcpso_dist.imaging.person_masks import DEFAULT_SILHOUETTES
from hmcpso_dist.likelihood.keypoint_term import DEFAULT_EVIDENCE, DEFAULT_KEYPOINT_WEIGHT
from hmcpso_dist.wire.map_codec import DEFAULT_MAP_CODEC

log = logging.getLogger("hmcpso.master")

_POLL_S = 0.5  # how often a wait for maps checks that the child is still alive
#: The child's niceness: its frame is needed only when the search of this one ends, so it takes
#: the cores the swarms leave idle (stage ends, frame ends) before it slows the slowest sub-swarm.
MAPS_NICENESS = 10
#: Cameras the child decodes and builds at once, each frame: one. Its frame is wanted only when the
#: search ends, and threads of a niced process beside busy workers made the master wait longer
#: for the maps (real capture, --local 3 on 2 cores: 0.09 s a frame with a thread per core).
MAPS_THREADS = 1


def _serve(connection, capture_path: str, body: dict, fitness_kind: str, silhouettes: str, map_scale: str,
           map_codec: str, backgrounds: dict) -> None:
    """The child: a ``FrameSource`` over the capture (its masks opened here too, as ``silhouettes``
    says), answering ``observe``/``build`` in order with each frame's maps encoded in ``map_codec``;
    ``backgrounds``: the master's ``known_backgrounds`` of the capture, not learned again."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the master's to report; it stops us
    import os

    os.nice(MAPS_NICENESS)
    import cv2

    from hmcpso_dist.body.layouts import layout_by_name
    from hmcpso_dist.body.shape import BodySpec
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.imaging.capture_backgrounds import adopt_backgrounds
    from hmcpso_dist.trackers.loop import AHEAD_OPENCV_THREADS, FrameSource
    from hmcpso_dist.wire.map_codec import encode_frame_maps

    # The child builds frames ahead of the search as a FrameSource(ahead_of=) does: OpenCV on one
    # thread, for the same reason (trackers.loop.AHEAD_OPENCV_THREADS).
    cv2.setNumThreads(AHEAD_OPENCV_THREADS)
    try:
        capture = Capture.open(capture_path)
        adopt_backgrounds(capture, backgrounds)
        model = BodySpec.from_mapping(body, "master body").model(layout_by_name(capture.model_name))
        # One camera at a time: the child builds beside the search, on the cores the swarms leave.
        source = FrameSource(capture, model, fitness_kind, silhouettes=silhouettes, map_scale=map_scale,
                             threads=MAPS_THREADS)
    except Exception as exc:  # noqa: BLE001 (sent to the master, which raises it)
        _send_error(connection, exc)
        return
    while True:
        try:
            command = connection.recv()
        except (EOFError, OSError):
            return  # the master is gone
        if command[0] == "stop":
            capture.close()
            return
        if command[0] == "observe":
            source.observe(command[1], command[2])
            continue
        frame = command[1]
        started = time.perf_counter()
        try:
            description, arrays = encode_frame_maps(source.build(frame), map_codec)
        except Exception as exc:  # noqa: BLE001
            _send_error(connection, exc)
            continue
        try:
            connection.send(("maps", frame, description, arrays, time.perf_counter() - started))
        except (EOFError, OSError):
            return


def _send_error(connection, exc: BaseException) -> None:
    try:
        pickle.dumps(exc)
    except Exception:  # noqa: BLE001 (an exception that does not pickle travels as its text)
        exc = HmcpsoError(f"{type(exc).__name__}: {exc}")
    try:
        connection.send(("error", exc))
    except (EOFError, OSError):
        pass


class ProcessFrameSource:
    """``trackers.loop.FrameSource``'s interface, with the maps built ahead in a child process.

    Parameters
    ----------
    capture : Capture
        The open capture (its path is reopened by the child; its cameras score the poses here).
    model : BodyModel
        The subject's model, for the pose fitness here; the child builds the same one from its
        :class:`~hmcpso_dist.body.shape.BodySpec`, every dimension written out.
    fitness_kind : str
    frames : sequence of int
        The frames the run asks for, in order (the one after each is built ahead).
    timeout : float
        Longest wait for one frame's maps, seconds.
    keypoints : object, optional
        The 2D keypoints' provider (``keypoints_for(frame_index) -> (n_cams, K, 3) | None``, as for
        ``FrameSource``). Asked here, not in the child (it need not pickle): each frame's maps from
        the child get its keypoints before the fitness is built, as ``FrameSource.build`` attaches them.
    evidence : str
        ``TrackerConfig.evidence``.
    keypoint_weight : float
        ``TrackerConfig.keypoint_weight``.
    silhouettes : str
        ``TrackerConfig.silhouettes``; the child opens the capture's person masks itself.
    map_scale : str
        ``TrackerConfig.map_scale``.
    map_codec : str
        How the run's frame messages pack the maps (``DistributedRunner.map_codec``): the child
        encodes them so, and :meth:`encoded` hands that encoding on.

    Notes
    -----
    ``maps_s`` of a returned frame is the time the caller waited for its maps
    plus the time to build its fitness here: what the frame's search waited for.
    """

    def __init__(self, capture, model, fitness_kind: str, frames: Sequence[int], timeout: float = 600.0,
                 keypoints=None, evidence: str = DEFAULT_EVIDENCE, keypoint_weight: float = DEFAULT_KEYPOINT_WEIGHT,
                 silhouettes: str = DEFAULT_SILHOUETTES, map_scale: str = DEFAULT_MAP_SCALE,
                 map_codec: str = DEFAULT_MAP_CODEC):
        from hmcpso_dist.body.shape import BodySpec
        from hmcpso_dist.imaging.capture_backgrounds import forget_backgrounds, known_backgrounds

        self.capture = capture
        self.model = model
        self.fitness_kind = fitness_kind
        self.keypoints = keypoints
        self.evidence = evidence
        self.keypoint_weight = keypoint_weight
        self.silhouettes = silhouettes
        self.frames = list(frames)
        self._following = {k: self.frames[i + 1] for i, k in enumerate(self.frames[:-1])}
        self.timeout = timeout
        self.built_s = 0.0  # the child's build seconds of the frames returned
        self.prefetched = 0
        self._asked: list[int] = []  # frames asked of the child, in order, not yet received
        self._wire: tuple | None = None  # (maps, description, arrays) of the frame last returned
        context = multiprocessing.get_context("spawn")
        self._connection, child = context.Pipe()
        self._process = context.Process(
            target=_serve, name="hmcpso-maps", daemon=True,
            args=(child, str(capture.path), BodySpec.from_model(model).to_dict(), fitness_kind, silhouettes,
                  map_scale, map_codec, known_backgrounds(capture)))
        self._process.start()  # (start() lets go of the arguments once they are sent)
        forget_backgrounds(capture)  # the child has them; the master builds no maps itself
        child.close()
        log.info("building maps in process %d", self._process.pid)

    @property
    def pid(self) -> int:
        return self._process.pid

    def observe(self, frame: int, pose) -> None:
        """A finished frame's pose (its root centres a later frame's capture volume)."""
        import numpy as np

        from hmcpso_dist.trackers.loop import observe_keypoints

        observe_keypoints(self.keypoints, frame, pose, self.model)  # asked in this process, as the maps child is not
        self._send(("observe", int(frame), np.asarray(pose, dtype=np.float64).copy()), frame)

    def prepare(self, frame: int):
        """Frame ``frame``'s maps and fitness (``trackers.loop.PreparedFrame``); asks for the next."""
        from hmcpso_dist.trackers.loop import prepared_frame, with_keypoints
        from hmcpso_dist.wire.map_codec import decode_frame_maps

        started = time.perf_counter()
        if frame in self._asked:
            self.prefetched += 1
        else:
            self._ask(frame)
        description, arrays, built = self._receive(frame)
        self.built_s += built
        following = self._following.get(frame)
        if following is not None and following not in self._asked:
            self._ask(following)
        maps = with_keypoints(decode_frame_maps(description, arrays), self.keypoints, frame)
        self._wire = (maps, description, arrays)
        return prepared_frame(maps, self.model, self.capture.cameras, self.fitness_kind, started, self.evidence,
                              self.keypoint_weight)

    def encoded(self, maps) -> tuple[dict, dict] | None:
        """The wire form of ``maps`` (``map_codec.encode_frame_maps``' output, keypoints included) when
        they are the maps :meth:`prepare` last returned; None for any other maps."""
        from hmcpso_dist.wire.map_codec import with_keypoints_encoded

        if self._wire is None or self._wire[0] is not maps:
            return None
        _, description, arrays = self._wire
        if maps.keypoints is None:
            return description, arrays
        return with_keypoints_encoded(description, arrays, maps.keypoints)

    def _ask(self, frame: int) -> None:
        self._send(("build", int(frame)), frame)
        self._asked.append(frame)

    def _send(self, command: tuple, frame: int) -> None:
        try:
            self._connection.send(command)
        except OSError:  # the child's end is closed: it has exited
            self._process.join(timeout=1.0)
            raise HmcpsoError(f"frame {frame}: the process building the maps exited "
                              f"(status {self._process.exitcode})") from None

    def _receive(self, frame: int):
        deadline = time.monotonic() + self.timeout
        while True:
            expected = self._asked[0]
            while not self._connection.poll(_POLL_S):
                if not self._process.is_alive():
                    raise HmcpsoError(f"frame {expected}: the process building the maps exited "
                                      f"(status {self._process.exitcode})")
                if time.monotonic() > deadline:
                    raise HmcpsoError(f"frame {expected}: its maps took longer than {self.timeout:.0f} s to build")
            try:
                reply = self._connection.recv()
            except (EOFError, OSError):  # it died, perhaps in the middle of a reply
                self._process.join(timeout=1.0)
                raise HmcpsoError(f"frame {expected}: the process building the maps exited "
                                  f"(status {self._process.exitcode})") from None
            self._asked.pop(0)
            if reply[0] == "error":
                raise reply[1]
            _, built_frame, description, arrays, seconds = reply
            if built_frame == frame:
                return description, arrays, seconds
            # a frame asked ahead that the run no longer wants (it asks in order, so this is rare): dropped

    def close(self) -> None:
        """Stop the child (a frame being built is finished, then dropped)."""
        try:
            self._connection.send(("stop",))
        except (EOFError, OSError):
            pass
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=2.0)
        self._connection.close()
