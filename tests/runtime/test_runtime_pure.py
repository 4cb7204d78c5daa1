"""The runtime's pure rules, without sockets: liveness, ownership, endpoints, key files (the
barrier and the report checks: tests/master/; the frame source: tests/master/test_prefetch.py)."""

from __future__ import annotations

import pytest

from hmcpso_dist.commands.keys import generate_keys, master_keys, worker_keys
from hmcpso_dist.errors import HmcpsoError
from master.registry import Registry, assign_frame, takeover_owner
from master.server import is_loopback, parse_endpoint


def registry_of(*names, now=0.0):
    reg = Registry()
    for i, name in enumerate(names):
        reg.join(name.encode(), name, fd=10 + i, now=now)
    return reg


# ---------------------------------------------------------------- registry


def test_disconnect_maps_fd_back_to_the_worker_and_stall_needs_owing_and_silence():
    reg = registry_of("a", "b", "c")
    assert reg.disconnected(11).name == "b"
    assert reg.disconnected(99) is None
    reg.seen(b"a", now=5.0)
    stalled = reg.stalled(now=6.5, owing=[b"a", b"b"], stall_timeout=2.0)
    assert [w.name for w in stalled] == ["b"]  # a spoke 1.5 s ago; c owes nothing
    assert reg.stalled(now=6.5, owing=[b"c"], stall_timeout=10.0) == []
    reg.seen(b"a", now=7.0, fd=42)  # came back on a new connection
    assert reg.disconnected(42).name == "a" and reg.disconnected(10) is None


def test_a_frame_is_timed_loaded_once_from_its_sending_and_only_for_the_frame_sent():
    worker = registry_of("a").get(b"a")
    worker.note_loaded(3, now=1.0)
    assert worker.ready_after_s is None  # sent nothing yet
    worker.ready_frame, worker.frame_sent_at = 4, 10.0
    for stale_or_odd in (3, 5, "4", 4.0, True, None, [4]):
        worker.note_loaded(stale_or_odd, now=10.5)
    assert worker.ready_after_s is None
    worker.note_loaded(4, now=10.25)
    worker.note_loaded(4, now=12.0)  # a later heartbeat of the same frame is no news
    assert worker.ready_after_s == 0.25


def test_rejoin_is_a_new_worker_at_the_back_of_the_queue():
    reg = registry_of("a", "b")
    reg.join(b"a", "a", fd=20, now=1.0)
    assert [w.name for w in reg.workers] == ["b", "a"]
    assert reg.remove(b"b").name == "b" and reg.remove(b"b") is None
    assert len(reg) == 1


def test_assign_frame_keeps_owners_fills_from_standbys_then_least_loaded_then_master():
    reg = registry_of("a", "b", "c", "d")
    w = reg.workers
    first = assign_frame(3, {}, w)
    assert first == {0: b"a", 1: b"b", 2: b"c"}  # d is a standby
    survivors = [x for x in w if x.name != "b"]
    assert assign_frame(3, first, survivors) == {0: b"a", 1: b"d", 2: b"c"}
    two = [x for x in w if x.name in ("a", "c")]
    assert assign_frame(3, first, two) == {0: b"a", 1: b"a", 2: b"c"}
    assert assign_frame(3, first, []) == {0: None, 1: None, 2: None}
    # a survivor that ran two sub-swarms gives one back when a worker returns
    back = assign_frame(3, {0: b"a", 1: b"a", 2: b"c"}, [x for x in w if x.name in ("a", "c", "d")])
    assert back == {0: b"a", 1: b"d", 2: b"c"}


def test_takeover_prefers_a_ready_standby_then_the_least_loaded_ready_worker():
    reg = registry_of("a", "b", "c")
    for x in reg.workers:
        x.ready_frame = 4
    reg.get(b"a").swarms = {0}
    reg.get(b"b").swarms = {1, 2}
    assert takeover_owner(reg.workers, 4) == b"c"
    reg.get(b"c").swarms = {3}
    assert takeover_owner(reg.workers, 4) == b"a"
    reg.get(b"a").ready_frame = 3  # joined after frame 4's maps went out
    assert takeover_owner(reg.workers, 4) == b"c"
    assert takeover_owner([], 4) is None


# ---------------------------------------------------------------- endpoints and keys


@pytest.mark.parametrize("endpoint, host, port, loop", [
    ("tcp://127.0.0.1:5750", "127.0.0.1", 5750, True),
    ("tcp://localhost:0", "localhost", 0, True),
    ("tcp://10.213.4.1:*", "10.213.4.1", 0, False),
    ("tcp://0.0.0.0:5750", "0.0.0.0", 5750, False),
])
def test_parse_endpoint(endpoint, host, port, loop):
    assert parse_endpoint(endpoint) == (host, port)
    assert is_loopback(endpoint) is loop


@pytest.mark.parametrize("bad", ["127.0.0.1:5750", "ipc:///tmp/x", "tcp://:5750", "tcp://h:99999", "tcp://h:x"])
def test_parse_endpoint_rejects(bad):
    with pytest.raises(HmcpsoError):
        parse_endpoint(bad)


def test_keys_generate_layout_and_loading(tmp_path):
    written = generate_keys(tmp_path, ["w1", "w2"])
    assert {p.relative_to(tmp_path).as_posix() for p in written} == {
        "master.key", "master.key_secret", "workers/w1.key", "w1.key_secret", "workers/w2.key", "w2.key_secret"}
    assert (tmp_path / "w1.key_secret").stat().st_mode & 0o077 == 0
    public, secret, allowed = master_keys(tmp_path)
    w1_public, w1_secret, master_public = worker_keys(tmp_path, "w1")
    assert master_public == public and w1_public in allowed and len(allowed) == 2
    with pytest.raises(HmcpsoError, match="already there"):
        generate_keys(tmp_path, ["w1"])
    with pytest.raises(HmcpsoError, match="not found"):
        worker_keys(tmp_path, "w3")


