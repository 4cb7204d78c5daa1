"""The held-out-camera check: how well a track explains a camera it was not fitted to.

Real recordings have no ground truth, so a fit is judged by what it predicts.
For each camera ``c`` in turn, the capture is tracked again with every camera
but ``c`` -- the RESULT's configuration, seed and body (``body.toml``), the
automatic initialisation, nothing taken from the first track -- and the
re-tracked model, drawn into camera ``c`` (:class:`hmcpso_dist.evaluation.modelview.ModelView`),
is compared with the silhouette camera ``c`` observed: the intersection over
union (IoU) per frame. A body or a pose that merely fits the other views
(a wrong depth, a limb hidden in them) shows up as a low IoU here.

The observed silhouette is the one the tracker itself builds for ``c``
(:class:`hmcpso_dist.imaging.maps.MapBuilder` from the whole capture: its plates or the
background learned from the video), with the capture volume centred on the
RESULT's tracked root of that frame; so every re-track is scored against the
same silhouettes. The IoU of the RESULT's own model in each camera (``seen``,
a camera the fit did use) is reported beside it: the gap between the two is
what the missing view costs.

With 2D evidence in the capture (:mod:`hmcpso_dist.evaluation.heldout_evidence`),
the check also reports, in the camera left out, the reprojection error of the
model's keypoint markers against the detections (median, 90th percentile, per
keypoint, px) and the IoU of the model's silhouette against the person mask.
A re-track with keypoint evidence reads the kept cameras' keypoints only.

Files: the re-tracks are result folders ``RESULT/heldout/without_<camera>/``
(resumed if interrupted), the report is ``RESULT/heldout.json``.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.errors import HmcpsoError, ResultError
from hmcpso_dist.evaluation.heldout_evidence import (
    CameraScores,
    CaptureEvidence,
    keypoint_errors,
    reprojection_stats,
    retrack_keypoints,
    worst,
)
from hmcpso_dist.results.folder import JOURNAL, read_journal

log = logging.getLogger(__name__)

__all__ = ["HELDOUT_JSON", "HELDOUT_DIR", "CameraSubset", "ResultRun", "read_result", "heldout_check",
           "format_report"]

HELDOUT_JSON = "heldout.json"
HELDOUT_DIR = "heldout"


class CameraSubset:
    """A capture seen by some of its cameras only (what a held-out re-track reads).

    Everything but the cameras, their frames and plates is the wrapped capture's
    (path, frame range, fps, subject height, model, settings).

    Parameters
    ----------
    capture : hmcpso_dist.capture.reader.Capture
    keep : sequence of int
        Indices of the cameras to keep, in the calibration's order.
    """

    def __init__(self, capture, keep: Sequence[int]):
        self._capture = capture
        self.keep = [int(i) for i in keep]
        if not self.keep or len(set(self.keep)) != len(self.keep):
            raise ValueError(f"keep needs distinct camera indices, got {keep}")
        self.cameras = [capture.cameras[i] for i in self.keep]
        self.background = None if capture.background is None else [capture.background[i] for i in self.keep]
        self.footage = [capture.footage[i] for i in self.keep]

    def frame(self, k: int, threads: int | None = None) -> list[np.ndarray]:
        """Frame ``k`` of the kept cameras (see :meth:`Capture.frame`)."""
        images = self._capture.frame(k, threads)
        return [images[i] for i in self.keep]

    def frames(self, start: int | None = None, stop: int | None = None):
        start = self.start if start is None else int(start)
        stop = self.stop if stop is None else int(stop)
        for k in range(start, stop):
            yield k, self.frame(k)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._capture, name)


class ResultRun:
    """What the check reads from a RESULT folder.

    Attributes
    ----------
    path : Path
    run : dict
        run.json.
    body : BodySpec
        body.toml: the body the result was tracked with.
    frames : np.ndarray, (n,) int64
        Tracked capture frame indices.
    poses : np.ndarray, (n, n_dof)
    costs : np.ndarray, (n,)
        The fitness of each frame's best pose (NaN where not finite).
    """

    def __init__(self, path: Path, run: dict, body: BodySpec, frames: np.ndarray, poses: np.ndarray,
                 costs: np.ndarray):
        self.path, self.run, self.body, self.frames, self.poses, self.costs = path, run, body, frames, poses, costs

    @property
    def capture_path(self) -> str | None:
        return self.run.get("capture")

    def config(self):
        """The run's :class:`~hmcpso_dist.trackers.config.TrackerConfig`."""
        from hmcpso_dist.trackers.config import TrackerConfig

        try:
            return TrackerConfig.from_dict(self.run["config"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ResultError(f"{self.path / 'run.json'}: no usable tracker config ({exc})") from None

    def pose_of(self, frame: int) -> np.ndarray:
        rows = np.flatnonzero(self.frames == frame)
        if rows.size == 0:
            raise ResultError(f"{self.path}: frame {frame} was not tracked")
        return self.poses[rows[0]]


def read_result(path: str | Path) -> ResultRun:
    """Read a finished RESULT folder (run.json, body.toml, poses.csv).

    Raises
    ------
    ResultError
        One line naming the missing or unreadable file.
    """
    from hmcpso_dist.formats.pose_csv import read_poses_csv

    path = Path(path)
    for name in ("run.json", "body.toml", "poses.csv"):
        if not (path / name).is_file():
            raise ResultError(f"{path / name}: not found; is {path} a finished result folder?")
    try:
        run = json.loads((path / "run.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ResultError(f"{path / 'run.json'}: not readable JSON ({exc.__class__.__name__})") from None
    if not isinstance(run, dict):
        raise ResultError(f"{path / 'run.json'}: not a run description")
    body = BodySpec.load(path / "body.toml")
    try:
        _names, frames, _times, poses = read_poses_csv(path / "poses.csv")
    except HmcpsoError:
        raise
    except Exception as exc:  # a damaged CSV, whatever the reader trips over
        raise ResultError(f"{path / 'poses.csv'}: not a poses file ({exc.__class__.__name__}: {exc})") from None
    frames = np.asarray(frames, dtype=np.int64)
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    # The per-frame costs live in the journal (run.json holds a summary of fixed size).
    by_frame = {r.frame: r.cost for r in read_journal(path / JOURNAL)}
    costs = np.array([np.nan if by_frame.get(int(k)) is None else float(by_frame[int(k)]) for k in frames])
    return ResultRun(path, run, body, frames, poses, costs)


def capture_of(run: ResultRun, capture_path) -> Path:
    """The capture a result was tracked from: ``capture_path`` when given, else the one run.json names."""
    if capture_path is not None:
        return Path(capture_path)
    if not run.capture_path:
        raise HmcpsoError(f"{run.path / 'run.json'}: names no capture; pass --capture CAPTURE")
    return Path(run.capture_path)


def _stats(values: Sequence[float]) -> dict:
    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        return {"mean": None, "median": None, "min": None, "max": None, "frames": int(v.size)}
    return {"mean": float(finite.mean()), "median": float(np.median(finite)), "min": float(finite.min()),
            "max": float(finite.max()), "frames": int(finite.size)}


def _nan_to_none(values) -> list:
    return [None if not math.isfinite(float(x)) else float(x) for x in values]


def heldout_check(result: str | Path, capture, *, frames: range | None = None, leave_out: Sequence[int] | None = None,
                  force: bool = False, progress: Callable[[str], Callable] | None = None) -> dict:
    """Re-track without each camera in turn and score the model against that camera's silhouette.

    Parameters
    ----------
    result : str or Path
        A finished RESULT folder of ``capture``.
    capture : hmcpso_dist.capture.reader.Capture
        The capture the result was tracked on (at least 3 cameras).
    frames : range, optional
        Frames to check (default: all the result's; must all be tracked in it).
    leave_out : sequence of int, optional
        Camera indices to hold out (default: every camera).
    force : bool
        Replace an existing ``heldout.json`` and start the re-tracks again
        (without it, a finished report is refused and re-tracks left by an
        interrupted check are resumed).
    progress : callable, optional
        ``progress(camera_name)`` returns the per-frame progress callback of
        :func:`hmcpso_dist.trackers.loop.track` for that re-track.

    Returns
    -------
    dict
        The report written to ``RESULT/heldout.json`` (see :func:`format_report`
        and docs/formats.md): ``cameras``: per held-out camera ``heldout_iou``
        and ``seen_iou`` statistics (mean, median, min, max over frames) and
        per-frame values, the re-track's folder, evidence and cost statistics,
        and, where the capture has them, ``heldout_reprojection_px`` /
        ``seen_reprojection_px`` (keypoints) and ``heldout_mask_iou`` /
        ``seen_mask_iou`` (masks); ``fitness``: the RESULT's per-frame cost
        (the fit's own score, lower is better).

    Raises
    ------
    HmcpsoError
        A report already there (without ``force``), too few cameras, frames the
        result lacks, an unusable result folder.
    """
    from hmcpso_dist._util.atomic_files import atomic_write_text

    result = Path(result)
    report_path = result / HELDOUT_JSON
    if report_path.exists() and not force:
        raise HmcpsoError(f"{report_path}: already exists (pass --force to replace it)")
    run = read_result(result)
    n_cams = len(capture.cameras)
    if n_cams < 3:
        raise HmcpsoError(f"{capture.path}: the held-out check needs at least 3 cameras (2 to track, 1 to check), "
                          f"it has {n_cams}")
    leave_out = list(range(n_cams)) if leave_out is None else [int(c) for c in leave_out]
    frames = _frames_to_check(result, run, frames)
    config = run.config()
    body = BodySpec(run.body.height, run.body.segments, source=str(result / "body.toml"))

    evidence = CaptureEvidence(capture)  # opened first: a broken pose/ or masks/ fails before any re-track
    retracks: dict[int, np.ndarray] = {}
    retrack_costs: dict[int, np.ndarray] = {}
    retrack_evidence: dict[int, dict] = {}
    base = result / HELDOUT_DIR
    if force and base.exists():
        shutil.rmtree(base)
    for c in leave_out:
        name = capture.cameras[c].name
        retracks[c], retrack_costs[c], retrack_evidence[c] = _retrack_without(
            capture, c, config, body, frames, base / f"without_{_safe(name)}",
            progress(name) if progress else None, {"heldout_of": str(result), "heldout_camera": name})

    scores = _score(capture, run, frames, retracks, evidence)
    report = _report(result, capture, run, frames, leave_out, scores, retrack_costs, retrack_evidence, evidence)
    atomic_write_text(report_path, json.dumps(report, indent=1))
    return report


def _frames_to_check(result: Path, run: ResultRun, frames: range | None) -> range:
    """``frames``, default every frame from the result's first to its last; refused if the result lacks one."""
    if frames is None:
        frames = range(int(run.frames.min()), int(run.frames.max()) + 1)
    missing = sorted(set(frames) - set(run.frames.tolist()))
    if missing:
        raise HmcpsoError(f"{result}: frame {missing[0]} of the frames asked for ({frames.start}:{frames.stop}) "
                          "was not tracked in this result")
    return frames


def _retrack_without(capture, held_out: int, config, body: BodySpec, frames: range, out: Path,
                     progress: Callable | None, run_record: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """Track ``frames`` with every camera but ``held_out`` into the result folder ``out`` (resumed if begun).

    The re-track runs the result's evidence; its keypoints, if any, are the
    kept cameras' only (:func:`~hmcpso_dist.evaluation.heldout_evidence.retrack_keypoints`).

    Returns
    -------
    poses : np.ndarray, (n_frames, n_dof)
        The re-track's pose per frame.
    costs : np.ndarray, (n_frames,)
        Its cost per frame.
    evidence : dict
        Its run.json ``evidence`` (what it scored its frames with).
    """
    from hmcpso_dist.trackers.loop import track

    keep = [i for i in range(len(capture.cameras)) if i != held_out]
    resume = out.exists() and any(out.iterdir())
    log.info("held-out check: tracking %d frames without %s -> %s%s", len(frames), capture.cameras[held_out].name,
             out, " (resuming)" if resume else "")
    summary = track(CameraSubset(capture, keep), config, out, frames=frames, resume=resume, body=body,
                    progress=progress, run_record=run_record,
                    keypoints=retrack_keypoints(capture, keep, config.evidence))
    by_frame = {r.frame: r for r in summary.records}
    poses = np.stack([by_frame[k].pose_array for k in frames])
    costs = np.array([by_frame[k].cost for k in frames], dtype=np.float64)
    try:
        used = json.loads((out / "run.json").read_text(encoding="utf-8")).get("evidence", {})
    except (OSError, ValueError):
        used = {}
    return poses, costs, used


def _report(result: Path, capture, run: ResultRun, frames: range, leave_out: list[int],
            scores: dict[int, CameraScores], retrack_costs: dict[int, np.ndarray],
            retrack_evidence: dict[int, dict], evidence: CaptureEvidence) -> dict:
    """The ``heldout.json`` report (see :func:`heldout_check`), one entry per camera of ``leave_out``."""
    checked = np.isin(run.frames, list(frames))
    report = {
        "result": str(result),
        "capture": str(capture.path),
        "frames": [frames.start, frames.stop],
        "body": str(result / "body.toml"),
        "silhouettes": "the tracker's own maps of the held-out camera (capture volume around the result's root)",
        **evidence.describe(),
        "fitness": {**_stats(run.costs[checked]),
                    "per_frame": _nan_to_none(run.costs[checked]),
                    "meaning": "the result's cost per frame (its own likelihood score; lower is better)"},
        "cameras": [],
    }
    for c in leave_out:
        name, s = capture.cameras[c].name, scores[c]
        entry = {
            "camera": name,
            "image_size": list(capture.cameras[c].size),
            "heldout_iou": {**_stats(s.held_iou), "per_frame": _nan_to_none(s.held_iou)},
            "seen_iou": {**_stats(s.seen_iou), "per_frame": _nan_to_none(s.seen_iou)},
            "retrack": str(result / HELDOUT_DIR / f"without_{_safe(name)}"),
            "retrack_cost": _stats(retrack_costs[c]),
            "retrack_evidence": retrack_evidence[c],
        }
        if evidence.keypoints is not None:
            entry["heldout_reprojection_px"] = reprojection_stats(s.held_px)
            entry["seen_reprojection_px"] = reprojection_stats(s.seen_px, per_keypoint=False)
        if evidence.masks is not None:
            entry["heldout_mask_iou"] = {**_stats(s.held_mask_iou), "per_frame": _nan_to_none(s.held_mask_iou)}
            entry["seen_mask_iou"] = {**_stats(s.seen_mask_iou), "per_frame": _nan_to_none(s.seen_mask_iou)}
        report["cameras"].append(entry)
    cams = report["cameras"]
    report["worst_camera_mean_iou"] = worst([cam["heldout_iou"]["mean"] for cam in cams], highest=False)
    if evidence.keypoints is not None:
        report["worst_camera_median_reprojection_px"] = worst(
            [cam["heldout_reprojection_px"]["median"] for cam in cams], highest=True)
    if evidence.masks is not None:
        report["worst_camera_mean_mask_iou"] = worst([cam["heldout_mask_iou"]["mean"] for cam in cams],
                                                     highest=False)
    return report


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name) or "camera"


def _score(capture, run: ResultRun, frames: range, retracks: dict[int, np.ndarray], evidence: CaptureEvidence
           ) -> dict[int, CameraScores]:
    """Per held-out camera, the RESULT's model (``seen``) and the re-track's against that camera's
    subtracted silhouette, and, where the capture has them, its mask and keypoint detections, per frame."""
    from hmcpso_dist.evaluation.modelview import ModelView, silhouette_iou
    from hmcpso_dist.imaging.maps import MapBuilder
    from hmcpso_dist.imaging.volume import CaptureVolume

    builder = MapBuilder.from_capture(capture)
    half = builder.volume.half_extents
    model = run.body.model(_layout(capture))
    view = ModelView(model)
    scores = {c: CameraScores() for c in retracks}
    for i, k in enumerate(frames):
        pose = run.pose_of(k)
        builder.set_volume(CaptureVolume.around(pose[:3], half))
        images = capture.frame(k)
        own = view.masks(capture.cameras, pose)
        detected, masks = evidence.frame(k, len(capture.cameras))
        for c, poses in retracks.items():
            camera, s = capture.cameras[c], scores[c]
            observed = builder.view(c, images[c])["silhouette"]
            held = view.masks([camera], poses[i])[0]
            s.seen_iou.append(silhouette_iou(own[c], observed))
            s.held_iou.append(silhouette_iou(held, observed))
            if masks[c] is not None:
                s.seen_mask_iou.append(silhouette_iou(own[c], masks[c]))
                s.held_mask_iou.append(silhouette_iou(held, masks[c]))
            else:
                s.seen_mask_iou.append(math.nan)
                s.held_mask_iou.append(math.nan)
            points = None if detected is None else detected[c]
            s.seen_px.append(keypoint_errors(model, camera, pose, points))
            s.held_px.append(keypoint_errors(model, camera, poses[i], points))
    return scores


def _layout(capture):
    from hmcpso_dist.body.layouts import layout_by_name

    return layout_by_name(capture.model_name)


def _fmt(value) -> str:
    return "  -  " if value is None else f"{value:.3f}"


def format_report(report: dict) -> str:
    """The report as a table: one row per held-out camera, the 2D evidence's figures where the
    capture has them, then the fit's own score."""
    lines = [f"held-out-camera check of {report['result']} (frames {report['frames'][0]}:{report['frames'][1]})",
             f"{'camera':<12} {'held-out IoU mean':>17} {'median':>7} {'min':>7}   {'seen IoU mean':>13} "
             f"{'re-track cost':>13}"]
    cams = report["cameras"]
    for cam in cams:
        h, s, r = cam["heldout_iou"], cam["seen_iou"], cam["retrack_cost"]
        lines.append(f"{cam['camera']:<12} {_fmt(h['mean']):>17} {_fmt(h['median']):>7} {_fmt(h['min']):>7}   "
                     f"{_fmt(s['mean']):>13} {_fmt(r['mean']):>13}")
    lines.append(f"worst camera's mean held-out IoU: {_fmt(report['worst_camera_mean_iou'])}")
    if report.get("keypoints") or report.get("masks"):
        lines += _format_evidence(report)
    f = report["fitness"]
    lines.append(f"fit's own score (cost per frame, lower is better): mean {_fmt(f['mean'])}, "
                 f"median {_fmt(f['median'])}, max {_fmt(f['max'])}")
    return "\n".join(lines)


def _px(value) -> str:
    return "  -  " if value is None else f"{value:.1f}"


def _format_evidence(report: dict) -> list[str]:
    """The table of the 2D evidence in the camera left out (keypoints and masks), per camera and keypoint."""
    cams = report["cameras"]
    lines = [f"2D evidence in the camera left out (keypoints: detections with confidence >= "
             f"{report['min_confidence']}):",
             f"{'camera':<12} {'reproj px median':>16} {'p90':>6} {'points':>6} {'seen median':>11}   "
             f"{'mask IoU mean':>13} {'median':>7} {'min':>7} {'seen mask IoU':>13}"]
    for cam in cams:
        rp, sp = cam.get("heldout_reprojection_px", {}), cam.get("seen_reprojection_px", {})
        hm, sm = cam.get("heldout_mask_iou", {}), cam.get("seen_mask_iou", {})
        lines.append(f"{cam['camera']:<12} {_px(rp.get('median')):>16} {_px(rp.get('p90')):>6} "
                     f"{rp.get('points', 0):>6} {_px(sp.get('median')):>11}   {_fmt(hm.get('mean')):>13} "
                     f"{_fmt(hm.get('median')):>7} {_fmt(hm.get('min')):>7} {_fmt(sm.get('mean')):>13}")
    if report.get("keypoints"):
        lines.append(f"worst camera's median held-out reprojection: "
                     f"{_px(report.get('worst_camera_median_reprojection_px'))} px")
        lines.append("held-out reprojection per keypoint, median px (" + "/".join(c["camera"] for c in cams) + "):")
        names = list(cams[0]["heldout_reprojection_px"]["per_keypoint"]) if cams else []
        for name in names:
            values = [c["heldout_reprojection_px"]["per_keypoint"][name]["median"] for c in cams]
            if any(v is not None for v in values):
                lines.append(f"  {name:<10} " + " ".join(f"{_px(v):>7}" for v in values))
    if report.get("masks"):
        lines.append(f"worst camera's mean held-out mask IoU: {_fmt(report.get('worst_camera_mean_mask_iou'))}")
    return lines
