"""hmcpso_dist/scaling: the relay's delay and counters, the namespaces, the model's algebra, and
`hmcpso experiment scaling --quick` end to end over real namespaces (skipped without root)."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET

import pytest
from click.testing import CliRunner
from runtime_support import REPO, env, make_tiny_capture

from hmcpso_dist.commands.experiment import command as experiment_command
from hmcpso_dist.scaling import model, report
from hmcpso_dist.scaling.netns import Links, NetnsUnavailable, unavailable_reason
from hmcpso_dist.scaling.probe import EchoServer, round_trips
from hmcpso_dist.scaling.relay import Relay
from hmcpso_dist.scaling.sched import SchedClock


@pytest.fixture
def echo():
    server = EchoServer()
    yield server
    server.close()


def _median(values):
    values = sorted(values)
    return values[len(values) // 2]


def test_the_relay_adds_the_round_trip_it_claims(echo):
    with Relay(["127.0.0.1"], ("127.0.0.1", echo.port), 0.0) as plain:
        base = _median(round_trips("127.0.0.1", plain.ports[0], 30))
    with Relay(["127.0.0.1"], ("127.0.0.1", echo.port), 5e-3) as delayed:
        held = _median(round_trips("127.0.0.1", delayed.ports[0], 30))
    added = held - base
    # 2.5 ms each way; the upper margin is for a thread waking late on a loaded machine
    assert 4.9e-3 <= added <= 8e-3, f"asked 5 ms, added {added * 1e3:.3f} ms"


def test_the_relay_counts_every_byte_each_way_per_link(echo):
    payload = os.urandom(300_000)
    with Relay(["127.0.0.1", "127.0.0.1"], ("127.0.0.1", echo.port), 1e-3) as relay:
        with socket.create_connection(("127.0.0.1", relay.ports[1]), timeout=10) as sock:
            sock.sendall(payload)
            got = bytearray()
            while len(got) < len(payload):
                got += sock.recv(65536)
        assert bytes(got) == payload
        assert relay.counters() == [(0, 0), (len(payload), len(payload))]
        assert relay.between([time.time() + 1]) == [[(0, 0)], [(len(payload), len(payload))]]
        assert relay.between([time.time() - 60]) == [[(0, 0)], [(0, 0)]]  # all of it came later


def _links_or_skip(count: int, rate_bit_s: float | None) -> Links:
    reason = unavailable_reason()
    if reason:
        pytest.skip(f"no namespaces here: {reason}")
    try:
        return Links(count, rate_bit_s=rate_bit_s).build()
    except NetnsUnavailable as exc:
        pytest.skip(f"cannot build namespaces here: {exc}")


def test_links_make_separate_stacks_and_leave_nothing_behind():
    links = _links_or_skip(2, 1e9)
    try:
        names = [links.namespace(i) for i in range(2)]
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert all(name in listed for name in names)
        qdisc = subprocess.run([*links.exec_prefix(1), "tc", "qdisc", "show"], capture_output=True, text=True).stdout
        assert "tbf" in qdisc and "1Gbit" in qdisc
        probe = [sys.executable, "-m", "hmcpso_dist.scaling.probe"]
        servers = [EchoServer(links.root_address(i)) for i in range(2)]
        try:
            seen = subprocess.run([*links.exec_prefix(0), *probe, links.root_address(0), str(servers[0].port), "3"],
                                  capture_output=True, text=True, timeout=30, cwd=REPO, env=env())
            assert seen.returncode == 0 and json.loads(seen.stdout)["count"] == 3, seen.stderr
            # worker 0's namespace has no route to worker 1's link: separate stacks
            other = subprocess.run([*links.exec_prefix(0), *probe, links.root_address(1), str(servers[1].port), "3"],
                                   capture_output=True, text=True, timeout=30, cwd=REPO, env=env())
            assert other.returncode != 0 and "unreachable" in other.stderr
        finally:
            for server in servers:
                server.close()
    finally:
        links.close()
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(name in listed for name in names)


def test_a_process_keeps_the_cpu_of_its_exited_threads():
    clock = SchedClock()
    done = threading.Event()

    def burn():
        started = time.process_time()
        while time.process_time() - started < 0.1 and not done.is_set():
            pass

    thread = threading.Thread(target=burn)
    thread.start()
    time.sleep(0.05)
    cpu, wait = clock.read(os.getpid())
    done.set()
    thread.join()
    later_cpu, later_wait = clock.read(os.getpid())
    assert cpu > 0.01 and later_cpu >= cpu and later_wait >= wait
    assert clock.read(2 ** 22 + 12345) == (0.0, 0.0)  # no such process


SEND = """
import socket, sys, time
with socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=30) as sock:
    started = time.perf_counter()
    sock.sendall(bytes(1_000_000))
    sock.shutdown(socket.SHUT_WR)
    sock.recv(1)  # the far end closes once it has read everything
    print(time.perf_counter() - started)
"""


def test_a_rate_limit_holds_a_link_to_its_rate():
    links = _links_or_skip(1, 20e6)
    try:
        sink = socket.create_server((links.root_address(0), 0))

        def drain():
            conn, _ = sink.accept()
            with conn:
                while conn.recv(65536):
                    pass

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
        sent = subprocess.run([*links.exec_prefix(0), sys.executable, "-c", SEND, links.root_address(0),
                               str(sink.getsockname()[1])], capture_output=True, text=True, timeout=60)
        assert sent.returncode == 0, sent.stderr
        seconds = float(sent.stdout)
        # 8 Mbit at 20 Mbit/s: 0.4 s, less the first burst (tbf_args: 64 KiB); unlimited veth takes ~10 ms
        assert seconds >= 0.3, f"1 MB took {seconds:.3f} s on a 20 Mbit/s link"
        sink.close()
    finally:
        links.close()


MACHINE = model.Machine(eval_s=100e-6, master_report_s=50e-6, sync_stage_s=2e-3, maps_cpu_s=10e-3)


def _config(**overrides):
    base = dict(workers=2, subswarms=3, subswarm_particles=5, master_particles=5, iterations=30, cores=2,
                rtt_s=1e-3, bytes_down=1e6, bytes_up=1e4, link_bit_s=1e9, master_link_bit_s=1e9)
    return model.Config(**{**base, **overrides})


def test_the_models_terms_by_hand():
    config = _config()
    t = model.terms(MACHINE, config)
    assert config.reports_per_stage == 4  # 1 + ceil(29 / 10), docs/architecture.md
    assert config.last_interval == 9  # iterations 21-29
    # 2 of 3 sub-swarms on the busiest worker, then the master's last span and its 3 last reports
    assert t["worker"] == pytest.approx(6 * (2 * 5 * 30 * 100e-6 + 5 * 9 * 100e-6 + 3 * 50e-6))
    # its own swarm in a thread beside the intake of its 12 reports a stage: the longer of the two
    assert t["master"] == pytest.approx(6 * max(5 * 30 * 100e-6, 12 * 50e-6))
    assert t["cores"] == pytest.approx((6 * (20 * 30 * 100e-6 + 12 * 50e-6) + 10e-3) / 2)
    assert t["sync"] == pytest.approx(12e-3) and t["rtt"] == pytest.approx(6e-3)
    assert t["bytes"] == pytest.approx(2 * 8e6 / 1e9 + 8e4 / 1e9)  # the master's link carries both copies
    assert model.frame_s(MACHINE, config) == pytest.approx(max(t["worker"], t["master"], t["cores"]) + 18e-3
                                                           + t["bytes"])
    assert model.wall(MACHINE, config) == "worker"
    assert model.wall(MACHINE, _config(cores=1)) == "cores"
    assert model.wall(MACHINE, _config(workers=8, cores=10, rtt_s=0, bytes_down=0, bytes_up=0,
                                       subswarm_particles=10)) == "subswarms"  # 5 of the 8 stand by
    assert model.wall(MACHINE, _config(workers=512, subswarms=512, cores=514, master_link_bit_s=1e9)) == "bytes"


def _one_worker_point(machine, **extra) -> dict:
    """The measured point the fit reads, as ``machine`` would give it: the 1-worker strong run, no delay."""
    config = _config(workers=1, cores=2, rtt_s=0.0, link_bit_s=math.inf, master_link_bit_s=math.inf)
    return {"name": "strong-w1-d0ms", "mode": "strong", "workers": 1, "delay_s": 0.0, "subswarms": 3,
            "particles": 20, "frame_s": model.frame_s(machine, config), "maps_cpu_s_per_frame": 10e-3,
            "bytes_down_per_worker_frame": [1e6], "bytes_up_per_worker_frame": [1e4], **extra,
            "split_later_frames": {"worker_eval_s": 6 * 15 * 30 * 100e-6,
                                   "master_work_s": model.terms(machine, config)["master"],
                                   "master_intake_cpu_s": 6 * 3 * 4 * machine.master_report_s}}


def test_the_model_fits_its_constants_back_from_a_point_it_made():
    point = _one_worker_point(MACHINE)
    fitted = model.fit(point, 30, 6, 10, 2)
    for name in ("eval_s", "master_report_s", "sync_stage_s", "maps_cpu_s"):
        assert getattr(fitted, name) == pytest.approx(getattr(MACHINE, name)), name
    rows = model.check(fitted, [point], 30, 6, 10, 2, {"0": 0.0})
    assert abs(rows[0]["error"]) < 1e-9


CHECKING = model.Machine(eval_s=100e-6, master_report_s=50e-6, sync_stage_s=2e-3, maps_cpu_s=10e-3,
                         reevaluations_per_report=6.0)  # the bound holds: K R v > I - 1 + K
FEW = model.Machine(eval_s=100e-6, master_report_s=50e-6, sync_stage_s=2e-3, maps_cpu_s=10e-3,
                    reevaluations_per_report=1.5)  # under the bound


def test_the_spot_check_scales_the_re_evaluations_of_a_report():
    """A stage re-evaluates 1 + q (V - 1): its winner whatever q, and q of the others; V = K R v at
    q = 1, but never more than one p^S_g an iteration after the first and the winner."""
    config = _config(spot_check=1.0)  # K = 3, R = 4: 12 reports a stage
    assert model.stage_reevaluations(FEW, config) == pytest.approx(18)  # 3 x 4 x 1.5, under 29 + 1
    assert model.stage_reevaluations(CHECKING, config) == pytest.approx(30)  # 3 x 4 x 6 = 72, bounded by 29 + 1
    assert model.stage_reevaluations(FEW, _config(spot_check=0.0)) == pytest.approx(1)  # the winner
    assert model.stage_reevaluations(FEW, _config(spot_check=0.5)) == pytest.approx(1 + (18 - 1) / 2)
    full, none = (model.report_work_s(FEW, _config(spot_check=q)) for q in (1.0, 0.0))
    assert full == pytest.approx(50e-6 + 100e-6 * 18 / 12) and none == pytest.approx(50e-6 + 100e-6 * 1 / 12)
    assert model.report_work_s(MACHINE, _config()) == pytest.approx(50e-6)  # v = 0: a master that checks nothing
    t = model.terms(FEW, _config(spot_check=0.0))
    assert t["master"] == pytest.approx(6 * max(5 * 30 * 100e-6, 12 * none))
    assert t["worker"] == pytest.approx(6 * (2 * 5 * 30 * 100e-6 + 5 * 9 * 100e-6 + 3 * none))


def test_a_point_measured_before_the_intake_was_timed_apart_is_fitted_from_the_masters_work():
    """Such a master ran its swarm and its intake one after the other: its work, less its swarm's
    evaluations and its re-evaluations, over its reports, is m."""
    point = _one_worker_point(FEW, reevaluations_per_frame=1.5 * 6 * 3 * 4)
    del point["split_later_frames"]["master_intake_cpu_s"]
    point["split_later_frames"]["master_work_s"] = 6 * (5 * 30 * 100e-6 + 12 * 50e-6 + 18 * 100e-6)
    assert model.fit(point, 30, 6, 10, 2).master_report_s == pytest.approx(50e-6)


def test_the_fit_splits_the_masters_report_work_into_its_fixed_part_and_re_evaluations():
    point = _one_worker_point(FEW, reevaluations_per_frame=1.5 * 6 * 3 * 4)
    fitted = model.fit(point, 30, 6, 10, 2)
    for name in ("eval_s", "master_report_s", "sync_stage_s", "maps_cpu_s", "reevaluations_per_report"):
        assert getattr(fitted, name) == pytest.approx(getattr(FEW, name)), name


def test_weak_scaling_gains_from_a_smaller_spot_check():
    rows = model.predictions(CHECKING, 30, 1e6, 1e4, spot_checks=(1.0, 0.05))
    at = {(r["spot_check"], r["mode"], r["workers"]): r["efficiency"] for r in rows
          if r["rtt_s"] == 1e-4 and r["rate_bit_s"] == 1e10}
    assert at[(0.05, "weak", 32)] > at[(1.0, "weak", 32)]
    assert {r["spot_check"] for r in rows} == {1.0, 0.05}


def test_weak_scaling_efficiency_falls_with_the_masters_link():
    fast = [r for r in model.predictions(MACHINE, 30, 1e6, 1e4, spot_checks=(1.0,))
            if r["mode"] == "weak" and r["rtt_s"] == 1e-4]
    at = {(r["workers"], r["rate_bit_s"]): r["efficiency"] for r in fast}
    assert at[(32, 1e10)] > at[(32, 1e9)] and at[(512, 1e10)] < at[(8, 1e10)]


def test_bad_worker_counts_are_one_line_errors(tmp_path):
    capture = tmp_path / "cap"
    capture.mkdir()
    result = CliRunner().invoke(experiment_command, ["scaling", str(capture), "--out", str(tmp_path / "o"),
                                                     "--workers", "1,x"])
    assert result.exit_code == 2 and "expected numbers separated by commas" in result.output


@pytest.fixture
def netns_capture(tmp_path):
    """A 3-frame tiny capture for runs over namespaces (skipped where they cannot be made)."""
    reason = unavailable_reason()
    if reason:
        pytest.skip(f"the experiment runs over namespaces: {reason}")
    return make_tiny_capture(tmp_path / "cap", n_frames=3, size=(80, 60))


def _scaling(capture, out, *args) -> list[str]:
    """The command line of `hmcpso experiment scaling CAPTURE --out OUT ARGS`, as a user runs it."""
    return [sys.executable, "-m", "hmcpso_dist.cli", "experiment", "scaling", str(capture), "--out", str(out), *args]


def test_the_report_draws_a_line_per_delay_and_a_dot_per_point(tmp_path):
    points = [{"name": f"{mode}-w{w}-d{d}ms", "mode": mode, "workers": w, "subswarms": 3 * w if mode == "weak" else 3,
               "delay_s": d * 1e-3, "frame_s": 0.1 * (1 + d / 10) / (w if mode == "strong" else 1),
               "accuracy": {"mean_mm": 30.0 + w} if mode == "weak" else None}
              for mode in ("strong", "weak") for d in (0, 5) for w in (1, 2, 4)
              if not (mode == "weak" and d == 5 and w == 4)]
    efficiency = {p["name"]: 0.9 for p in points if p["workers"] > 1}
    names = report._plots({"points": points, "efficiency": efficiency}, tmp_path)
    assert names == ["strong_frame_time.svg", "strong_efficiency.svg", "weak_frame_time.svg", "weak_efficiency.svg",
                     "accuracy.svg"]
    svg = "{http://www.w3.org/2000/svg}"
    dots = {}
    for name in names:
        root = ET.parse(tmp_path / name).getroot()
        lines = sorted((g for g in root.iter(f"{svg}g") if (g.get("id") or "").startswith("series-")),
                       key=lambda g: g.get("id"))
        dots[name] = [len(list(g.iter(f"{svg}use"))) for g in lines]
        assert {"0 ms", "5 ms"} <= {"".join(t.itertext()).strip() for t in root.iter(f"{svg}text")}
    assert dots == {"strong_frame_time.svg": [3, 3], "strong_efficiency.svg": [2, 2], "weak_frame_time.svg": [3, 2],
                    "weak_efficiency.svg": [2, 1], "accuracy.svg": [3, 2]}


@pytest.mark.netns
@pytest.mark.slow
def test_quick_scaling_end_to_end(netns_capture, tmp_path):
    capture = netns_capture
    out = tmp_path / "out"
    run = subprocess.Popen(_scaling(capture, out, "--quick"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, cwd=REPO, env=env())
    try:
        _, stderr = run.communicate(timeout=600)
    finally:
        run.kill()
    ours = f"hsc{run.pid % 100000}r"  # scaling.netns's names
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not [line for line in listed.splitlines() if line.startswith(ours)], listed
    assert run.returncode == 0, stderr[-3000:]
    assert "falling back" not in stderr
    results = json.loads((out / "scaling.json").read_text())
    assert results["network"]["namespaces"] is True
    assert [p["name"] for p in results["points"]] == ["strong-w1-d0ms", "strong-w2-d0ms", "weak-w2-d1ms"]
    assert results["round_trips"]["0.001"]["added_s"] >= 0.9e-3
    for point in results["points"]:
        assert len(point["frames"]) == 3
        assert all(b > 0 for frame in point["frames"] for b in frame["bytes_down"] + frame["bytes_up"])
        assert point["accuracy"]["mean_mm"] > 0
    assert results["poses_identical"] is True
    assert len(results["model"]["check"]) == 3 and results["model"]["predictions"]
    text = (out / "scaling.md").read_text()
    assert "## Model" in text and "## Predictions" in text and "## Targets" in text
    svg = ET.parse(out / "strong_frame_time.svg").getroot()
    lines = [g for g in svg.iter("{http://www.w3.org/2000/svg}g") if (g.get("id") or "").startswith("series-")]
    assert len(lines) == 1  # the strong points share one delay
    assert len(list(lines[0].iter("{http://www.w3.org/2000/svg}use"))) == 2  # a dot at 1 and at 2 workers


@pytest.mark.slow
def test_without_ip_it_falls_back_to_loopback_and_says_so(tmp_path):
    capture = make_tiny_capture(tmp_path / "cap", n_frames=2, size=(80, 60))
    out = tmp_path / "out"
    empty = tmp_path / "no-tools"
    empty.mkdir()  # PATH holds no `ip`: the experiment must run on loopback
    run = subprocess.run(_scaling(capture, out, "--workers", "1", "--delays", "1", "--modes", "strong",
                                  "--iterations", "2"), capture_output=True, text=True, timeout=600, cwd=REPO, env=env(PATH=str(empty)))
    assert run.returncode == 0, run.stderr[-3000:]
    assert "falling back to loopback" in run.stderr and "`ip` (iproute2) is not installed" in run.stderr
    results = json.loads((out / "scaling.json").read_text())
    assert results["network"]["namespaces"] is False
    assert "**Network: loopback" in (out / "scaling.md").read_text()
    # the relay delays and counts on loopback too
    assert results["round_trips"]["0.001"]["added_s"] >= 0.9e-3
    assert all(b > 0 for frame in results["points"][0]["frames"] for b in frame["bytes_down"])


@pytest.mark.netns
@pytest.mark.slow
def test_sigterm_stops_every_process_and_removes_the_namespaces(netns_capture, tmp_path):
    capture = netns_capture
    log = tmp_path / "stderr"
    with open(log, "w") as err:
        run = subprocess.Popen(_scaling(capture, tmp_path / "out", "--workers", "2", "--delays", "0", "--modes",
                                        "strong"), stdout=subprocess.DEVNULL, stderr=err, cwd=REPO, env=env())
    try:
        deadline = time.monotonic() + 120
        while "joined" not in _logs(tmp_path / "out") and time.monotonic() < deadline:
            assert run.poll() is None, log.read_text()
            time.sleep(0.1)
        ours = f"hsc{run.pid % 100000}r"
        assert ours in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        run.terminate()
        assert run.wait(60) == 143, log.read_text()
    finally:
        run.kill()
    assert "terminated (SIGTERM)" in log.read_text()
    assert ours not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    # the master and the workers are gone (each has the out folder in its command line: --out, --keys)
    left = subprocess.run(["pgrep", "-f", str(tmp_path / "out")], capture_output=True, text=True).stdout.split()
    assert left == [], left


def _logs(out):
    logs = out / "logs"
    return "".join(p.read_text(errors="replace") for p in logs.glob("*-master.log")) if logs.is_dir() else ""
