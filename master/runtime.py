"""`hmcpso-master`'s run: the server, the local workers and the runner, started when first needed.

:class:`WorkerRuntime` starts everything the first time it is asked for work,
the body calibration's (:meth:`WorkerRuntime.calibrate`) or the track's
(:meth:`WorkerRuntime.track`), so that a run that fails on its input (a bad
``--body``, a resumed folder that does not match) fails before any worker
starts; and it closes everything again, whatever happens.
"""

from __future__ import annotations

import dataclasses
import logging
import time

log = logging.getLogger("hmcpso.master")

__all__ = ["WorkerRuntime", "calibrate_over_workers"]


class WorkerRuntime:
    """The master's server, local workers, runner and maps source (module docstring).

    Parameters
    ----------
    capture : Capture
    config : TrackerConfig
    bind : str
    settings : master.cli.RunnerSettings
    run_json : dict
        The run record given to ``track()`` (the runner's ``distributed`` entry goes in it).
    keypoints : optional
        The 2D keypoints' provider (``keypoints_for(frame) -> (n_cams, K, 3) | None``), whose
        keypoints travel to the workers with each frame's maps.
    """

    def __init__(self, capture, config, bind: str, settings, run_json: dict, keypoints=None):
        self.capture, self.config, self.bind, self.settings = capture, config, bind, settings
        self.run_json, self.keypoints = run_json, keypoints
        self.server = self.runner = self.workers = None

    def __enter__(self) -> WorkerRuntime:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, body) -> None:
        """Bind the server and make the runner for ``body``, and start the local workers (once)."""
        if self.runner is not None:
            return
        from master.local import LocalWorkers
        from master.runner import DEFAULT_REPORT_EVERY, DistributedRunner
        from master.server import MasterServer

        s, capture = self.settings, self.capture
        self.server = MasterServer(self.bind, keys=s.keys, insecure=s.insecure, heartbeat_timeout=s.heartbeat_timeout)
        self.runner = DistributedRunner(self.server, self.config, capture.cameras, capture.model_name, body,
                                        expect_workers=s.local or s.expect_workers, join_timeout=s.join_timeout,
                                        stall_timeout=s.stall_timeout, run_json=self.run_json,
                                        report_every=s.report_every or DEFAULT_REPORT_EVERY,
                                        reevaluate=s.reevaluate, spot_check=s.spot_check,
                                        spot_check_key=s.spot_check_key, master_subswarms=s.master_subswarms,
                                        map_codec=s.map_codec)
        if s.local:
            self.workers = LocalWorkers(s.local, self.server.endpoint, keys=s.keys,
                                        heartbeat_timeout=s.heartbeat_timeout,
                                        master_timeout=max(3.0, 2 * s.heartbeat_timeout), quiet=s.quiet_workers)
            self.runner.local_workers_given_up = self.workers.restart_exited

    def calibrate(self, capture, config, start, *, frames, settings, progress):
        """``fit_shape`` over the workers (``resolve_body``'s ``fit_with``): :func:`calibrate_over_workers`."""
        self.start(start)
        return calibrate_over_workers(self.runner, capture, config, start, frames=frames, settings=settings,
                                      progress=progress)

    def window_runner(self, body, config):
        """The runner, its workers welcomed with ``body`` and ``config`` (``resolve_body``'s
        ``window_runner``: the keypoint definitions' window is tracked over the workers)."""
        self.start(body)
        self.runner.use_body(body, config)
        return self.runner

    def track(self, out, *, body, start_pose, frames, force: bool, resume: bool):
        """Track ``frames`` with ``body`` over the workers into ``out``; the ``TrackSummary``."""
        from hmcpso_dist.body.layouts import layout_by_name
        from hmcpso_dist.commands.cli_support import ProgressLine
        from hmcpso_dist.trackers.loop import FrameSource, source_options, track
        from master.prefetch import ProcessFrameSource

        if self.runner is None:
            self.start(body)
        else:
            self.runner.use_body(body, self.config)
        s, capture, config, runner = self.settings, self.capture, self.config, self.runner
        model = body.model(layout_by_name(capture.model_name))
        source = progress = None
        try:
            if s.prefetch:  # the maps of frame k+1 are built in a child process while frame k is searched
                source = ProcessFrameSource(capture, model, config.fitness, frames,
                                            **source_options(config, self.keypoints), map_codec=s.map_codec)
                runner.encoded_maps = source.encoded
            else:
                source = FrameSource(capture, model, config.fitness, **source_options(config, self.keypoints))
            progress = ProgressLine(extra=runner.status)
            return track(capture, config, out, frames=frames, runner=runner, source=source, force=force,
                         resume=resume, progress=progress, run_record=self.run_json, body=body,
                         start_pose=start_pose)
        finally:
            if progress is not None:
                progress.end()
            if source is not None:
                source.close()

    def close(self) -> None:
        """Say bye to the workers, stop the local ones, close the server."""
        try:
            if self.runner is not None:
                self.runner.close()
        finally:
            if self.workers is not None:
                self.workers.stop()
            if self.server is not None:
                self.server.close()


def calibrate_over_workers(runner, capture, config, start, *, frames, settings=None, progress=None):
    """The shape calibration of ``hmcpso track`` (:func:`~hmcpso_dist.bodyfit.shape_fit.fit_shape`), over
    ``runner``'s workers: the follow pass tracked by the runner with the starting body and the
    silhouettes alone (as ``track_window`` scores it), the candidates and key-frame searches as
    tasks (:class:`master.calibration.WorkerCalibration`). The same body, key frames, poses and
    evaluation count as ``fit_shape`` in one process.

    Returns
    -------
    ShapeFit
        Its ``wall_s`` counts the follow pass too, as the in-process one does.
    """
    from hmcpso_dist.bodyfit.calibration_work import follow_body
    from hmcpso_dist.bodyfit.key_frames import follow_window
    from hmcpso_dist.bodyfit.settings import ShapeFitSettings
    from hmcpso_dist.bodyfit.shape_fit import fit_shape
    from master.calibration import WorkerCalibration

    started = time.perf_counter()
    settings = settings or ShapeFitSettings()
    frames = frames if frames is not None else range(capture.start, capture.stop)
    body = follow_body(start)
    runner.use_body(body, dataclasses.replace(config, evidence="silhouettes"))  # what the follow pass scores
    keys = follow_window(capture, config, body, frames, settings, progress or (lambda message: None), runner=runner)
    fit = fit_shape(capture, config, start, frames=frames, settings=settings, progress=progress, keys=keys,
                    work=lambda context, keys, rounds: WorkerCalibration(runner, context, keys, rounds))
    return dataclasses.replace(fit, wall_s=time.perf_counter() - started)
