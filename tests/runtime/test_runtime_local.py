"""`hmcpso-master --local N` writes the very poses.csv of the in-process tracker, byte for byte."""

from __future__ import annotations

import os
import re

import pytest
from runtime_support import (
    ITERATIONS,
    SEED,
    TINY,
    Proc,
    env,
    journal_records,
    run_json,
)

from hmcpso_dist._util.threads import usable_cores
from master.local import auto_split

pytestmark = pytest.mark.slow  # real processes: outside the quick loop (pytest -m 'not slow')


def test_local_auto_equals_in_process_byte_for_byte(tiny_capture, tiny_poses, tiny_reference, procs, tmp_path):
    """``--local`` alone: no more processes than cores (on 2 cores one worker, and the master runs a
    sub-swarm beside its own swarm)."""
    out = tmp_path / "out"
    n, kept = auto_split(3, usable_cores())
    master = procs.master(tiny_capture, out, "--bind", "tcp://127.0.0.1:0", "--local")
    assert master.wait() == 0, master.text()
    assert (out / "poses.csv").read_bytes() == tiny_poses
    log = master.text()
    assert len(re.findall(r"worker local-\d \(\S+\) joined", log)) == n
    assert re.search(rf"frame 3/3 .* fps .*workers {n} alive \(0 standby\)", log)  # the progress line
    info = run_json(out)
    assert info["distributed"]["workers_joined"] == n and info["distributed"]["failures"] == []
    used = {f"local-{i}" for i in range(n)} | ({"master"} if kept else set())
    assert all(set(f["workers"]) == used for f in journal_records(out))
    assert info["distributed"]["reevaluated_reports"] is False  # only its own workers could join
    assert info["distributed"]["spot_check"] is None
    assert all(f["runtime"]["reevaluations"] == 0 for f in journal_records(out))
    assert info["distributed"]["map_codec"] == "raw"  # --map-codec auto: its own workers, over loopback
    assert info["distributed"]["dropped_messages"] == {}
    assert [f["evaluations"] for f in journal_records(out)] == \
        [f["evaluations"] for f in journal_records(tiny_reference)]
    assert info["frames_summary"]["evaluations"] == run_json(tiny_reference)["frames_summary"]["evaluations"]


def test_settings_from_environment_and_a_standby(tiny_capture, tiny_poses, procs, tmp_path):
    """A container sets HMCPSO_* variables only; the fourth worker waits as a standby."""
    out = tmp_path / "out"
    environ = env(HMCPSO_CAPTURE=tiny_capture, HMCPSO_OUT=out, HMCPSO_LOCAL=4, HMCPSO_BIND="tcp://127.0.0.1:0",
                  HMCPSO_SEED=SEED, HMCPSO_ITERATIONS=ITERATIONS, HMCPSO_CALIBRATE="false")
    master = Proc(["-m", "master.cli"], tmp_path / "master.log", environ)
    procs.all.append(master)
    assert master.wait() == 0, master.text()
    assert (out / "poses.csv").read_bytes() == tiny_poses
    assert re.search(r"standby local-\d", master.text())
    info = run_json(out)
    assert info["distributed"]["workers_joined"] == 4
    assert all(len(f["workers"]) == 3 for f in journal_records(out))  # the standby never ran a sub-swarm


def test_hpso_plans_without_master_swarm(tiny_capture, procs, tmp_path):
    """One sub-swarm and no master swarm (HPSO): the same code path, the same poses."""
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.trackers.config import TrackerConfig
    from hmcpso_dist.trackers.loop import track

    with Capture.open(tiny_capture) as cap:
        track(cap, TrackerConfig(algorithm="hpso", seed=SEED, iterations=ITERATIONS), tmp_path / "ref")
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", 2, "--bind", "tcp://127.0.0.1:0", "--algorithm", "hpso")
    assert master.wait() == 0, master.text()
    assert (out / "poses.csv").read_bytes() == (tmp_path / "ref" / "poses.csv").read_bytes()
    assert re.search(r"standby local-\d", master.text())


@pytest.mark.parametrize("workers, every, codec", [(2, 1, "raw"), (1, 7, "up-zlib")])
def test_any_split_cadence_and_map_codec_gives_the_same_poses(tiny_capture, tiny_poses, procs, tmp_path, workers,
                                                               every, codec):
    """Two workers for three sub-swarms reporting every iteration, the maps' boxes as they are; one
    worker with all three, reporting every 7 (the last report of a stage covers what is left), the
    boxes compressed. Each frame's record splits the time and counts the bytes sent to each worker."""
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", workers, "--report-every", every, "--bind", "tcp://127.0.0.1:0",
                          "--map-codec", codec)
    assert master.wait() == 0, master.text()
    assert (out / "poses.csv").read_bytes() == tiny_poses
    info = run_json(out)["distributed"]
    assert info["workers_joined"] == workers and info["map_codec"] == codec
    names = {f"local-{i}" for i in range(workers)}
    for record in journal_records(out):
        runtime = record["runtime"]
        assert set(runtime["map_bytes"]) == names and set(runtime["worker_eval_s"]) == names
        assert all(0 < runtime["worker_eval_s"][n] < record["wall_s"] + 1 for n in names)
        assert 0 < runtime["barrier_wait_s"] + runtime["master_work_s"] <= record["wall_s"] + 0.5
    sent = journal_records(out)[-1]["runtime"]["map_bytes"]["local-0"]
    full = 2 * TINY["n_cameras"] * TINY["size"][0] * TINY["size"][1]  # two uint8 maps a camera, unboxed
    assert sent < full / (5 if codec == "up-zlib" else 1.5)


def _first_worker_dies_before_joining(tmp_path):
    """An environment whose first ``workers.cli`` process exits at start-up, before it can join.

    A ``sitecustomize`` on the path of every process the master starts: it reads the process's own
    command line, and the first worker to start claims a marker file and exits with status 1.
    """
    hook = tmp_path / "hook"
    hook.mkdir()
    marker = tmp_path / "a worker died"
    (hook / "sitecustomize.py").write_text(
        "import os\n"
        "if b'workers.cli' in open('/proc/self/cmdline', 'rb').read():\n"
        "    try:\n"
        f"        os.close(os.open({str(marker)!r}, os.O_CREAT | os.O_EXCL))\n"
        "    except FileExistsError:\n"
        "        pass\n"
        "    else:\n"
        "        os._exit(1)\n")
    environ = env()
    environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(hook), environ.get("PYTHONPATH")]))
    return environ, marker


def test_a_local_worker_that_dies_before_joining_is_started_again(tiny_capture, tiny_poses, procs, tmp_path):
    environ, marker = _first_worker_dies_before_joining(tmp_path)
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", 2, "--bind", "tcp://127.0.0.1:0", "--join-timeout", 120,
                          environ=environ)
    assert master.wait() == 0, master.text()
    assert marker.exists()  # a worker really died
    log = master.text()
    assert "exited before the run started (status 1); starting it again" in log
    assert run_json(out)["distributed"]["workers_joined"] == 2
    assert (out / "poses.csv").read_bytes() == tiny_poses


def _workers_that_always_die(tmp_path, names: str):
    """An environment where every worker whose ``--name`` matches the regex ``names`` exits at start-up."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import os, re\n"
        "argv = open('/proc/self/cmdline', 'rb').read().split(b'\\0')\n"
        "if b'workers.cli' in argv and re.fullmatch(%r, argv[argv.index(b'--name') + 1].decode()):\n"
        "    os._exit(1)\n" % names)
    environ = env()
    environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(hook), environ.get("PYTHONPATH")]))
    return environ


def test_a_local_worker_that_keeps_dying_is_given_up_and_the_run_goes_on(tiny_capture, tiny_poses, procs,
                                                                          tmp_path):
    out = tmp_path / "out"
    master = procs.master(tiny_capture, out, "--local", 2, "--bind", "tcp://127.0.0.1:0", "--join-timeout", 120,
                          environ=_workers_that_always_die(tmp_path, "local-1"))
    assert master.wait() == 0, master.text()
    assert "local worker local-1 exited 3 times before the run started (status 1); going on without it" \
        in master.text()
    assert run_json(out)["distributed"]["workers_joined"] == 1
    assert (out / "poses.csv").read_bytes() == tiny_poses


def test_no_local_worker_starting_is_a_one_line_error(tiny_capture, procs, tmp_path):
    master = procs.master(tiny_capture, tmp_path / "out", "--local", 2, "--bind", "tcp://127.0.0.1:0",
                          "--join-timeout", 120, environ=_workers_that_always_die(tmp_path, "local-.*"))
    assert master.wait() == 2
    errors = [line for line in master.text().splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "no local worker could start: all 2 exited before joining" in errors[0]
    assert "Traceback" not in master.text()


def test_keypoints_travel_to_the_workers_and_give_the_in_process_poses(tiny_capture, tiny_poses, tmp_path):
    """``evidence="all"`` with a keypoints provider: the frame's keypoints go to the workers with its
    maps, and the poses are the in-process tracker's, byte for byte (and not the silhouettes' alone),
    with a keypoint weight other than the default (the welcome carries it)."""
    from hmcpso_dist.bench.keypoints import SyntheticKeypoints
    from hmcpso_dist.body.layouts import layout_by_name
    from hmcpso_dist.body.shape import BodySpec
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.trackers.config import TrackerConfig
    from hmcpso_dist.trackers.loop import FrameSource, track
    from master.cli import RunnerSettings, track_over_workers

    config = TrackerConfig(seed=SEED, iterations=ITERATIONS, evidence="all", keypoint_weight=2.0)
    with Capture.open(tiny_capture) as capture:
        provider = SyntheticKeypoints(tiny_capture, capture.cameras, seed=2)
        body = BodySpec(capture.subject_height, source="subject_height")
        model = body.model(layout_by_name(capture.model_name))
        source = FrameSource(capture, model, config.fitness, keypoints=provider, evidence=config.evidence,
                             keypoint_weight=config.keypoint_weight)
        track(capture, config, tmp_path / "ref", source=source, body=body)
        settings = RunnerSettings(local=2, expect_workers=None, keys=None, insecure=True, heartbeat_timeout=2.0,
                                  stall_timeout=60.0, join_timeout=60.0, prefetch=True, report_every=None,
                                  reevaluate=False, master_subswarms=0, quiet_workers=True, map_codec="up-zlib")
        track_over_workers(capture, config, tmp_path / "out", "tcp://127.0.0.1:0", settings, body=body,
                           start_pose=None, frames=range(capture.start, capture.stop), force=False, resume=False,
                           run_json={}, keypoints=provider)
    poses = (tmp_path / "out" / "poses.csv").read_bytes()
    assert poses == (tmp_path / "ref" / "poses.csv").read_bytes()
    assert poses != tiny_poses
    for out in ("ref", "out"):
        evidence = run_json(tmp_path / out)["evidence"]
        assert evidence["requested"] == "all" and evidence["frames_this_run"] == {"all": 3}
        assert evidence["keypoint_weight"] == 2.0


def test_learned_masks_reach_the_maps_child_and_give_the_in_process_poses(synthetic_capture, tiny_capture, tiny_poses,
                                                                         procs, tmp_path):
    """``--silhouettes learned`` with the capture's ``masks/`` (its true silhouettes): the maps child
    opens the masks itself, and the poses are the in-process tracker's, byte for byte (and not those of
    the subtracted silhouettes on the same footage)."""
    import shutil

    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.trackers.config import TrackerConfig
    from hmcpso_dist.trackers.loop import track

    capture_dir = synthetic_capture(**{**TINY, "n_frames": 3}, write_masks=True, copy_to=tmp_path / "capture")
    shutil.copytree(capture_dir / "gt" / "masks", capture_dir / "masks")
    for video in sorted((tiny_capture / "videos").iterdir()):  # the same footage as tiny_poses'
        assert (capture_dir / "videos" / video.name).read_bytes() == video.read_bytes()
    with Capture.open(capture_dir) as capture:
        track(capture, TrackerConfig(seed=SEED, iterations=ITERATIONS, silhouettes="learned"), tmp_path / "ref")
    out = tmp_path / "out"
    master = procs.master(capture_dir, out, "--local", 2, "--bind", "tcp://127.0.0.1:0", "--silhouettes", "learned")
    assert master.wait() == 0, master.text()
    poses = (out / "poses.csv").read_bytes()
    assert poses == (tmp_path / "ref" / "poses.csv").read_bytes()
    assert poses != tiny_poses
    assert run_json(out)["config"]["silhouettes"] == "learned"
