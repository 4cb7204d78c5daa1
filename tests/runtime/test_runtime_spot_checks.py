"""The spot check of keyed workers (``--spot-check``): honest runs unchanged, forgers caught or harmless.

Real processes on loopback: a master, keyed ``hmcpso-worker`` processes or the
run's own ``--local`` ones over ``--insecure`` (which are re-evaluated, as
strangers could join), and ``tests/forging_worker.py``, which lies in its
reports: in every one, in a stage's last alone (``final``), or in the others
alone (``steer``; docs/protocol.md, "What the master checks").
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from click.testing import CliRunner
from runtime_support import free_port, journal_records, run_json
from test_runtime_attacks import forger

from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.commands.keys import command as keys_command
from hmcpso_dist.trackers.loop import FrameSource

pytestmark = pytest.mark.slow  # real processes / whole tracks: outside the quick loop

SPOT_KEY = "00112233445566778899aabbccddeeff"


def keyed_run(procs, capture, out, keys, n_workers: int, *args):
    """A master with ``--keys`` and ``n_workers`` keyed ``hmcpso-worker`` processes; its exit status."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    master = procs.master(capture, out, "--expect-workers", n_workers, "--bind", endpoint, "--keys", keys, *args)
    master.wait_for(r"listening on tcp://")
    for i in range(n_workers):
        procs.worker(endpoint, "--keys", keys, name=f"k{i}")
    return master.wait(), master.text()


def test_spot_checked_keyed_workers_give_the_in_process_poses_and_draw_the_same_reports(
        tiny_capture, tiny_poses, procs, tmp_path):
    """Two runs with the same seed and spot-check key, over 2 and over 3 keyed workers (other arrival
    orders): the poses of `hmcpso track`, and the same reports drawn and re-evaluated."""
    keys = tmp_path / "keys"
    CliRunner().invoke(keys_command, ["generate", str(keys)], catch_exceptions=False)
    records = []
    for n in (2, 3):
        out = tmp_path / f"out{n}"
        code, log = keyed_run(procs, tiny_capture, out, keys, n, "--spot-check", 0.5, "--spot-check-key", SPOT_KEY)
        assert code == 0, log[-3000:]
        assert (out / "poses.csv").read_bytes() == tiny_poses
        info = run_json(out)["distributed"]
        # the journal's per-frame count (what the scaling model fits v on) sums to the run's
        assert sum(f["runtime"]["reevaluations"] for f in journal_records(out)) == info["checks"]["reevaluated"]
        records.append(info)
    for info in records:
        assert info["reevaluated_reports"] is True and info["checks"].get("faults", 0) == 0, info
        spot = info["spot_check"]
        assert spot["fraction"] == 0.5 and spot["key"] == SPOT_KEY
        assert 0 < spot["drawn"] < spot["reports"], spot
    first, second = records
    assert first["spot_check"] == second["spot_check"]
    assert first["checks"]["reevaluated"] == second["checks"]["reevaluated"]


def forged_run(procs, capture, out, mode: str, *args):
    """A master with 3 ``--local`` workers over ``--insecure`` and a forger queued before the bind (so
    that it gets a sub-swarm in frame 0); the master's log."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    hijack = forger(procs, endpoint, mode, "hijack0")
    hijack.wait_for(r"connecting to")  # started (imports take seconds under load), its hello about to queue
    time.sleep(0.3)  # queued before the bind: it joins among the first and gets a sub-swarm
    master = procs.master(capture, out, "--local", 3, "--bind", endpoint, "--insecure", *args)
    assert master.wait() == 0, master.text()[-3000:]
    log = master.text()
    assert re.search(r"frame 0: .*sub-swarm \d on hijack0", log), log[-3000:]  # its reports are read
    return log, hijack


def test_a_lie_in_a_stages_last_report_is_caught_when_no_report_is_drawn(tiny_capture, tiny_poses, procs,
                                                                          tmp_path):
    out = tmp_path / "out"
    log, hijack = forged_run(procs, tiny_capture, out, "final", "--spot-check", 0)
    info = run_json(out)["distributed"]
    assert info["spot_check"]["drawn"] == 0, info["spot_check"]
    assert info["failure_counts"].get("fault") == 1 and info["checks"]["mismatches"] >= 1, info
    assert re.search(r"worker hijack0 lost .*fault: reported cost .*re-evaluated by the master", log)
    assert (out / "poses.csv").read_bytes() == tiny_poses  # the stage started again without it
    assert hijack.wait(30) == 0


def journaled_costs_against_the_fitness(capture_path, out) -> list[tuple[float, float]]:
    """Each journaled frame's ``(cost, the fitness's cost of its pose)``, the fitness rebuilt here on the
    frame's maps as `hmcpso track` builds them (each pose observed in turn: later volumes read it)."""
    body = BodySpec.load(out / "body.toml")
    pairs = []
    with Capture.open(capture_path) as capture:
        source = FrameSource(capture, body.model(capture.model_name), "bis_e")
        for record in journal_records(out):
            pose = np.asarray(record["pose"], dtype=np.float64)
            pairs.append((record["cost"], float(source.prepare(record["frame"]).fitness(pose[None, :])[0])))
            source.observe(record["frame"], pose)
    return pairs


def test_an_unchecked_lie_can_steer_but_no_pose_carries_a_false_cost(tiny_capture, tiny_reference, procs,
                                                                      tmp_path):
    """A forger that halves its best cost in every report but a stage's first and last, with no report
    drawn: it is not caught, and every frame's cost is still what the fitness gives its pose."""
    assert all(a == b for a, b in journaled_costs_against_the_fitness(tiny_capture, tiny_reference))  # the rule
    out = tmp_path / "out"
    forged_run(procs, tiny_capture, out, "steer", "--spot-check", 0, "--report-every", 2)
    info = run_json(out)["distributed"]
    assert info["checks"].get("faults", 0) == 0 and info["spot_check"]["drawn"] == 0, info
    assert "hijack0" in journal_records(out)[0]["workers"]
    pairs = journaled_costs_against_the_fitness(tiny_capture, out)
    assert len(pairs) == 3 and all(a == b for a, b in pairs), pairs


def test_the_steering_lie_is_caught_when_every_report_is_drawn(tiny_capture, tiny_poses, procs, tmp_path):
    out = tmp_path / "out"
    log, hijack = forged_run(procs, tiny_capture, out, "steer", "--spot-check", 1, "--report-every", 2)
    info = run_json(out)["distributed"]
    assert info["spot_check"]["drawn"] == info["spot_check"]["reports"] > 0
    assert info["failure_counts"].get("fault") == 1 and info["checks"]["mismatches"] >= 1, info
    assert re.search(r"worker hijack0 lost .*fault: reported cost .*re-evaluated by the master", log)
    assert (out / "poses.csv").read_bytes() == tiny_poses
    assert hijack.wait(30) == 0
