"""The wire codec: round trips, zero copy, limits, hostile input, validation."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
import zmq

from hmcpso_dist import wire
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.wire import run_messages

DTYPES = ["<f8", "<f4", "|u1", "<u2", "<i4", "<i8", "|b1"]
SHAPES = [(), (0,), (1,), (3, 4), (2, 3, 4, 5)]


def sample(dtype: str, shape: tuple, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dtype = np.dtype(dtype)
    if dtype.kind == "b":
        return rng.random(shape) < 0.5
    if dtype.kind == "f":
        return (rng.standard_normal(shape) * 1e3).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, dtype=dtype, endpoint=True)


def raw(header: dict, *buffers: bytes) -> list[bytes]:
    """A multipart built by hand, bypassing the encoder."""
    return [msgpack.packb(header, use_bin_type=True), *buffers]


def good_header(**changes) -> dict:
    header = {"protocol": wire.PROTOCOL_VERSION, "type": "report", "run": "r1", "frame": 0, "stage": 1, "iteration": 2,
              "swarm": 0, "arrays": [{"name": "x", "dtype": "<f8", "shape": [2, 3]}], "meta": {"n_evals": 6}}
    header.update(changes)
    return header


def a_report(n_particles: int = 20, n_dof: int = 40) -> wire.Message:
    x = sample("<f8", (n_particles, n_dof), 1)
    state = {"positions": x, "velocities": x * 0.1, "pbest_positions": x + 1,
             "pbest_costs": sample("<f8", (n_particles,), 2), "best_position": x[0]}
    return wire.Message("report", run="r1", frame=3, stage=2, iteration=17, swarm=1, arrays=state,
                     meta={"best_cost": 0.25, "n_evals": 600})


def expect_error(frames, kind: str) -> wire.ProtocolError:
    with pytest.raises(wire.ProtocolError) as info:
        wire.decode(frames)
    assert info.value.kind == kind, f"{info.value!r} is {info.value.kind}, expected {kind}"
    return info.value


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("shape", SHAPES, ids=str)
@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_every_dtype_and_shape(dtype, shape):
    array = sample(dtype, shape)
    message = wire.Message("report", run="r", frame=1, stage=2, iteration=3, swarm=4,
                        arrays={"a": array, "b": array}, meta={"n_evals": 5})
    frames = wire.encode(message)
    assert len(frames) == 2  # small arrays travel packed in one buffer
    back = wire.decode([bytes(f) for f in frames])
    for name in ("a", "b"):
        got = back.arrays[name]
        assert got.dtype == np.dtype(dtype) and got.dtype.str == array.dtype.str
        assert got.shape == shape
        np.testing.assert_array_equal(got, array)
    assert back.ids == {"run": "r", "frame": 1, "stage": 2, "iteration": 3, "swarm": 4}
    assert back.meta == {"n_evals": 5} and back.protocol == wire.PROTOCOL_VERSION


@pytest.mark.parametrize("make", [
    lambda a: a[:, ::2],  # strided
    lambda a: a.T,  # Fortran order
    lambda a: a[::-1, 1:3],  # negative strides
    lambda a: a.astype(">f8"),  # big-endian input: same values, sent little-endian
    lambda a: np.broadcast_to(a[0], (4, 6)),  # zero strides
], ids=["strided", "transposed", "reversed", "big-endian", "broadcast"])
def test_round_trip_non_contiguous_input(make):
    base = sample("<f8", (4, 6))
    array = make(base)
    frames = wire.encode(wire.Message("heartbeat", arrays={"a": array}))
    assert frames[1].nbytes == array.size * 8
    back = wire.decode(frames).arrays["a"]
    assert back.dtype.str == "<f8" and back.shape == array.shape
    np.testing.assert_array_equal(back, array)


def test_encode_is_zero_copy_for_contiguous_arrays_and_copies_others_once():
    array = sample("<f8", (100, 100))  # over PACK_LIMIT_BYTES together: a buffer each
    frames = wire.encode(wire.Message("heartbeat", arrays={"c": array, "t": array.T}))
    assert np.shares_memory(np.frombuffer(frames[1], np.uint8), array)
    assert not np.shares_memory(np.frombuffer(frames[2], np.uint8), array)
    assert isinstance(frames[0], bytes) and all(isinstance(f, memoryview) for f in frames[1:])


@pytest.mark.parametrize("wrap", [bytes, bytearray, memoryview, zmq.Frame], ids=lambda w: w.__name__)
def test_decode_is_zero_copy_and_read_only(wrap):
    array = sample("<i4", (3, 4))
    frames = [wrap(bytes(f)) for f in wire.encode(wire.Message("heartbeat", arrays={"a": array}))]
    got = wire.decode(frames).arrays["a"]
    received = frames[1].buffer if isinstance(frames[1], zmq.Frame) else frames[1]
    assert np.shares_memory(got, np.frombuffer(received, np.uint8))
    assert not got.flags.writeable
    with pytest.raises(ValueError):
        got.flags.writeable = True  # the base is a read-only view, even over a bytearray
    with pytest.raises(ValueError):
        got[0, 0] = 1
    np.testing.assert_array_equal(got, array)


def test_zero_copy_through_a_real_socket_pair():
    ctx = zmq.Context.instance()
    a, b = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
    try:
        a.bind("inproc://protocol-test")
        b.connect("inproc://protocol-test")
        maps = sample("|u1", (4, 65, 49))
        b.send_multipart(wire.encode(wire.Message("frame", run="r1", frame=7, arrays={"sil": maps})), copy=False)
        assert a.poll(2000)
        frames = a.recv_multipart(copy=False)
        message = wire.decode(frames)
        assert message.type == wire.MessageType.FRAME and message.frame == 7
        assert np.shares_memory(message.arrays["sil"], np.frombuffer(frames[1].buffer, np.uint8))
        np.testing.assert_array_equal(message.arrays["sil"], maps)
    finally:
        a.close(linger=0)
        b.close(linger=0)


def test_constructors_round_trip():
    cases = [
        (run_messages.hello("w1", meta={"software": "0.1.0"}), {},
         {"name": "w1", "versions": list(wire.SUPPORTED_VERSIONS), "software": "0.1.0"}),
        (run_messages.welcome("r1", 2, {"seed": 7, "particles": [20, 10]}), {"run": "r1", "swarm": 2},
         {"config": {"seed": 7, "particles": [20, 10]}}),
        (run_messages.welcome("r1", None, {}), {"run": "r1"}, {"config": {}}),
        (run_messages.reject("version 2 not spoken", (1,)), {}, {"reason": "version 2 not spoken", "versions": [1]}),
        (a_report(), {"run": "r1", "frame": 3, "stage": 2, "iteration": 17, "swarm": 1},
         {"best_cost": 0.25, "n_evals": 600}),
        (run_messages.heartbeat(), {}, {}),
        (run_messages.frame_ready(4, 0.125), {}, {"frame": 4, "setup_s": 0.125}),
        (run_messages.bye("shutting down"), {}, {"reason": "shutting down"}),
    ]
    for message, ids, meta in cases:
        back = wire.decode(wire.encode(message))
        assert back.type == message.type and back.ids == ids and back.meta == meta, back
        assert list(back.arrays) == list(message.arrays)
        for name, array in message.arrays.items():
            np.testing.assert_array_equal(back.arrays[name], array)


def test_meta_numpy_scalars_and_tuples_become_plain():
    message = wire.Message("hello", meta={"n": np.int64(3), "ok": np.bool_(True), "x": np.float32(0.5),
                                       "versions": (1, 2), "nested": {"a": [None, "s", 1.5]}})
    back = wire.decode(wire.encode(message)).meta
    assert back == {"n": 3, "ok": True, "x": 0.5, "versions": [1, 2], "nested": {"a": [None, "s", 1.5]}}
    assert type(back["ok"]) is bool and type(back["n"]) is int


@pytest.mark.parametrize("message, kind", [
    (wire.Message("heartbeat", arrays={"o": np.array([object()], dtype=object)}), "schema"),
    (wire.Message("heartbeat", arrays={"h": np.zeros(3, np.float16)}), "schema"),
    (wire.Message("heartbeat", arrays={"c": np.zeros(3, complex)}), "schema"),
    (wire.Message("heartbeat", arrays={"s": np.zeros(3, [("a", "<f8")])}), "schema"),
    (wire.Message("heartbeat", arrays={"u": np.array(["ab"])}), "schema"),
    (wire.Message("heartbeat", arrays={"d": np.zeros((1,) * 5)}), "limits"),
    (wire.Message("heartbeat", meta={"blob": b"bytes"}), "schema"),
    (wire.Message("heartbeat", meta={"arr": np.zeros(3)}), "schema"),
    (wire.Message("heartbeat", meta={1: "int key"}), "schema"),
    (wire.Message("heartbeat", meta={"big": 2**70}), "schema"),
    (wire.Message("heartbeat", meta={"s": "x" * 5000}), "limits"),
    (wire.Message("report", run="r", frame=0, stage=0, swarm=0), "schema"),  # no iteration
    (wire.Message("stage", run="r", frame=-1, stage=0), "malformed"),
    (wire.Message("heartbeat", protocol=wire.PROTOCOL_VERSION + 1), "version"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_encode_refuses_what_decode_would(message, kind):
    with pytest.raises(wire.ProtocolError) as info:
        wire.encode(message)
    assert info.value.kind == kind


def test_unknown_type_refused_at_construction():
    with pytest.raises(wire.ProtocolError) as info:
        wire.Message("shout")
    assert info.value.kind == "schema"


# --------------------------------------------------------------------------- limits and errors


def test_errors_are_hmcpso_errors_with_kinds():
    assert issubclass(wire.ProtocolError, HmcpsoError)
    for cls, kind in [(wire.MalformedMessage, "malformed"), (wire.UnsupportedVersion, "version"),
                      (wire.LimitExceeded, "limits"), (wire.SchemaError, "schema"), (wire.StaleMessage, "stale")]:
        assert issubclass(cls, wire.ProtocolError) and cls.kind == kind and kind in wire.ERROR_KINDS
    assert wire.ProtocolError("x", "stale").kind == "stale"
    with pytest.raises(ValueError):
        wire.ProtocolError("x", "nonsense")


def test_version_mismatch_carries_supported_versions():
    future = wire.PROTOCOL_VERSION + 1
    error = expect_error(raw(good_header(protocol=future, arrays=[], extra_future_field=1)), "version")
    assert isinstance(error, wire.UnsupportedVersion)
    assert error.received == future and error.supported == wire.SUPPORTED_VERSIONS == (wire.PROTOCOL_VERSION,)
    assert error.message_type == "report" and f"supported: {wire.PROTOCOL_VERSION}" in str(error)
    answer = wire.decode(wire.encode(run_messages.reject(str(error), error.supported)))
    assert answer.meta["versions"] == [wire.PROTOCOL_VERSION]


def test_header_size_limit():
    limits = wire.Limits(max_header_bytes=1024)
    big = wire.Message("hello", meta={"pad": "x" * 2000})
    frames = wire.encode(big)  # fine under the default 64 KiB
    with pytest.raises(wire.LimitExceeded):
        wire.decode(frames, limits)
    with pytest.raises(wire.LimitExceeded):
        wire.encode(big, limits)
    expect_error([b"\xc0" * (wire.DEFAULT_LIMITS.max_header_bytes + 1)], "limits")
    # declared lengths are bounded before allocation: a 5-byte header claiming 4 G entries
    expect_error([b"\xdd\xff\xff\xff\xff"], "limits")
    expect_error([b"\xdf\xff\xff\xff\xff"], "limits")
    expect_error([b"\xdb\xff\xff\xff\xff"], "malformed")  # a str is never allocated before its bytes came
    expect_error([msgpack.packb({"protocol": wire.PROTOCOL_VERSION, "s": "x" * 5000})], "limits")  # over max_str_len


def test_buffer_and_message_limits():
    limits = wire.Limits(max_buffers=3, max_buffer_bytes=1000, max_message_bytes=2600)
    ok = wire.Message("heartbeat", arrays={f"a{i}": np.zeros(100) for i in range(3)})
    wire.decode(wire.encode(ok, limits), limits)
    with pytest.raises(wire.LimitExceeded):
        wire.encode(wire.Message("heartbeat", arrays={f"a{i}": np.zeros(1) for i in range(4)}), limits)
    with pytest.raises(wire.LimitExceeded):
        wire.encode(wire.Message("heartbeat", arrays={"a": np.zeros(126)}), limits)
    with pytest.raises(wire.LimitExceeded):
        wire.encode(wire.Message("heartbeat", arrays={f"a{i}": np.zeros(110) for i in range(3)}), limits)
    frames = wire.encode(wire.Message("heartbeat", arrays={"a": np.zeros(126)}))
    with pytest.raises(wire.LimitExceeded):
        wire.decode(frames, limits)


def test_small_arrays_travel_packed_at_aligned_offsets():
    arrays = {"u": np.arange(3, dtype=np.uint8), "f": sample("<f8", (2, 3)), "b": np.array([True, False]),
              "i": np.arange(5, dtype="<i4")}
    frames = wire.encode(wire.Message("heartbeat", arrays=arrays))
    assert len(frames) == 2 and frames[1].nbytes == 8 + 48 + 8 + 20  # 3 bytes padded to 8, 2 to 8
    assert msgpack.unpackb(frames[0])["packed"] is True
    back = wire.decode([bytes(f) for f in frames]).arrays
    for name, array in arrays.items():
        assert back[name].dtype == array.dtype and np.array_equal(back[name], array)
    assert np.frombuffer(bytes(frames[1])[3:8], np.uint8).tolist() == [0] * 5  # the padding
    big = {"a": np.zeros(wire.PACK_LIMIT_BYTES // 8), "b": np.zeros(1)}  # together over the limit
    assert len(wire.encode(wire.Message("heartbeat", arrays=big))) == 3
    assert len(wire.encode(wire.Message("heartbeat", arrays={"a": np.zeros(3)}))) == 2  # one array: its own buffer
    assert "packed" not in msgpack.unpackb(wire.encode(wire.Message("heartbeat", arrays={"a": np.zeros(3)}))[0])


def test_packed_buffers_must_fit_their_arrays_exactly():
    arrays = [{"name": "x", "dtype": "<f8", "shape": [2, 3]}, {"name": "y", "dtype": "|u1", "shape": [3]}]
    header = good_header(arrays=arrays, packed=True)
    wire.decode(raw(header, bytes(48 + 3)))  # right: no padding after the last array
    for buffers, what in (((bytes(50),), "need 51"), ((bytes(52),), "need 51"), ((bytes(48), bytes(3)), "one buffer")):
        with pytest.raises(wire.MalformedMessage, match=what):
            wire.decode(raw(header, *buffers))
    with pytest.raises(wire.MalformedMessage, match="two arrays or more"):
        wire.decode(raw(good_header(arrays=arrays[:1], packed=True), bytes(48)))
    with pytest.raises(wire.MalformedMessage, match="'packed' must be true or false"):
        wire.decode(raw(good_header(arrays=arrays, packed=1), bytes(51)))


def one(dtype, shape, *buffers) -> list[bytes]:
    """A report whose only array is ``x`` with this dtype and shape."""
    return raw(good_header(arrays=[{"name": "x", "dtype": dtype, "shape": shape}]), *buffers)


def bad_cases():
    """(name, frames, kind): hand-made hostile messages, one fault each."""
    x = bytes(48)
    arr = [{"name": "x", "dtype": "<f8", "shape": [2, 3]}]
    yield "not a list", b"\x80", "malformed"
    yield "empty", [], "malformed"
    yield "frame is a str", ["abc"], "malformed"
    yield "frame is an int", [3], "malformed"
    yield "not msgpack", [b"\xc1"], "malformed"
    yield "truncated msgpack", [raw(good_header())[0][:-3], x], "malformed"
    yield "trailing bytes", [raw(good_header())[0] + b"\x00", x], "malformed"
    yield "header is a list", [msgpack.packb([1, "report"])], "malformed"
    yield "header is an int", [msgpack.packb(7)], "malformed"
    yield "no protocol", raw({"type": "heartbeat", "arrays": []}), "malformed"
    yield "protocol as str", raw(good_header(protocol="1")), "malformed"
    yield "protocol as bool", raw(good_header(protocol=True)), "malformed"
    yield "version 0", raw(good_header(protocol=0), x), "version"
    yield "a future version", raw(good_header(protocol=wire.PROTOCOL_VERSION + 1), x), "version"
    yield "non-utf8 string", [b"\x81\xa8protocol\xa2\xff\xfe"], "malformed"
    yield "non-str key", [msgpack.packb({1: 2})], "malformed"
    yield "bytes key", raw({"protocol": wire.PROTOCOL_VERSION, "type": "heartbeat", "arrays": [], b"k": 1}), "schema"
    yield "extension type", [msgpack.packb({"protocol": wire.PROTOCOL_VERSION, "t": msgpack.ExtType(5, b"x")})], "schema"
    yield "empty extension", [msgpack.packb({"protocol": wire.PROTOCOL_VERSION, "t": msgpack.ExtType(5, b"")})], "schema"
    yield "timestamp", [msgpack.packb({"protocol": wire.PROTOCOL_VERSION, "t": msgpack.Timestamp(1)})], "schema"
    yield "unknown type", raw(good_header(type="shout"), x), "schema"
    yield "type not str", raw(good_header(type=3), x), "malformed"
    yield "unknown key", raw(good_header(pickle="cos\nsystem"), x), "schema"
    yield "missing arrays", raw({k: v for k, v in good_header().items() if k != "arrays"}), "malformed"
    yield "missing required id", raw({k: v for k, v in good_header().items() if k != "swarm"}, x), "schema"
    yield "run not str", raw(good_header(run=5), x), "malformed"
    yield "run empty", raw(good_header(run=""), x), "malformed"
    yield "frame negative", raw(good_header(frame=-1), x), "malformed"
    yield "frame float", raw(good_header(frame=1.0), x), "malformed"
    yield "frame bool", raw(good_header(frame=True), x), "malformed"
    yield "meta not a map", raw(good_header(meta=[1]), x), "malformed"
    yield "meta bytes", raw(good_header(meta={"b": b"x"}), x), "schema"
    yield "meta too deep", raw(good_header(meta={"a": [[[[[[[[[1]]]]]]]]]}), x), "limits"
    yield "very deep", [b"\x81\xa1a" + b"\x91" * 3000 + b"\x00"], "malformed"
    for dtype in ["|O", "O", ">f8", ">i4", "<c16", "<f2", "<U4", "|S4", "|V8", "<M8[s]", "float64", "f8",
                  "[('a', '<f8')]", "<u8", "|i1"]:
        yield f"dtype {dtype}", one(dtype, [6], x), "schema"
    yield "dtype not str", one(8, [6], x), "malformed"
    yield "shape mismatch", one("<f8", [7], x), "malformed"
    yield "shape 0 vs bytes", one("<f8", [0], x), "malformed"
    yield "huge shape", one("<f8", [2**40], x), "limits"
    yield "huge product", one("|u1", [2**62] * 4, x), "limits"
    yield "huge with zero", one("|u1", [0, 2**63], b""), "limits"
    yield "negative dim", one("<f8", [-6], x), "malformed"
    yield "float dim", one("<f8", [6.0], x), "malformed"
    yield "shape not list", one("<f8", 6, x), "malformed"
    yield "5 dims", one("<f8", [1, 1, 1, 2, 3], x), "limits"
    yield "descriptor extra key", raw(good_header(arrays=[{**arr[0], "order": "F"}]), x), "malformed"
    yield "descriptor not map", raw(good_header(arrays=["x"]), x), "malformed"
    yield "duplicate names", raw(good_header(arrays=arr * 2), x, x), "schema"
    yield "missing buffer", raw(good_header()), "malformed"
    yield "extra buffer", raw(good_header(), x, x), "malformed"
    yield "too many frames", raw(good_header(arrays=[]), *[b""] * 65), "limits"
    yield "bool byte 2", one("|b1", [3], b"\x00\x01\x02"), "malformed"


def test_hand_made_messages_decode_when_valid():
    """The bases the hostile cases below alter, so each of those fails for its own fault only."""
    assert wire.decode(raw(good_header(), bytes(48))).arrays["x"].shape == (2, 3)
    assert wire.decode(one("<f8", [6], bytes(48))).arrays["x"].shape == (6,)
    assert wire.decode(one("<u1", [3], b"abc")).arrays["x"].dtype == np.uint8  # '<u1' read as '|u1'
    assert wire.decode(one("|b1", [3], b"\x00\x01\x01")).arrays["x"].tolist() == [False, True, True]
    assert wire.decode(one("|u1", [0, 5], b"")).arrays["x"].shape == (0, 5)


@pytest.mark.parametrize("name, frames, kind", list(bad_cases()), ids=[c[0] for c in bad_cases()])
def test_hostile_messages_are_refused_by_kind(name, frames, kind):
    expect_error(frames, kind)


def mutations(rng: np.random.Generator):
    """Endless hostile multiparts derived from valid ones, each as (label, frames)."""
    valid = [wire.encode(a_report(3, 5)), wire.encode(wire.Message("frame", run="r1", frame=2, arrays={
                 "s0": np.ones((4, 6), np.uint8), "m0": np.zeros((4, 6), bool), "start_pose": np.zeros(34)})),
             wire.encode(run_messages.hello("w", meta={"cfg": {"a": [1, 2.5, None]}})), wire.encode(run_messages.heartbeat())]
    valid = [[bytes(f) for f in frames] for frames in valid]
    bad_values = [None, True, -1, 0, 2, 2**40, 2**64 - 1, -(2**63), 1.5, "", "x" * 300, "|O", ">f8", "<f8",
                  [], [2**40], [-1], [1] * 6, {}, {"a": 1}, b"\x00", [[1]]]
    while True:
        frames = list(valid[rng.integers(len(valid))])
        op = int(rng.integers(9))
        if op == 0:  # random bytes
            frames = [rng.bytes(int(rng.integers(0, 80))) for _ in range(rng.integers(0, 5))]
        elif op == 1:  # truncated header or buffer
            i = int(rng.integers(len(frames)))
            frames[i] = frames[i][: int(rng.integers(0, len(frames[i]) + 1))]
        elif op == 2:  # flipped bytes in a valid header
            header = bytearray(frames[0])
            for _ in range(rng.integers(1, 5)):
                header[rng.integers(len(header))] = int(rng.integers(256))
            frames[0] = bytes(header)
        elif op in (3, 4, 5):  # a field of the header replaced by a hostile value
            header = msgpack.unpackb(frames[0])
            key = ["protocol", "type", "run", "frame", "stage", "iteration", "swarm", "meta", "arrays",
                   "dtype", "shape", "name"][rng.integers(12)]
            value = bad_values[rng.integers(len(bad_values))]
            if key in ("dtype", "shape", "name") and header["arrays"]:
                header["arrays"][rng.integers(len(header["arrays"]))][key] = value
            else:
                header[key] = value
            frames[0] = msgpack.packb(header, use_bin_type=True)
        elif op == 6:  # frames dropped or added
            if rng.random() < 0.5 and len(frames) > 1:
                del frames[rng.integers(1, len(frames))]
            else:
                frames += [rng.bytes(int(rng.integers(0, 64)))] * int(rng.integers(1, 70))
        elif op == 7:  # a buffer resized
            if len(frames) > 1:
                i = int(rng.integers(1, len(frames)))
                frames[i] = frames[i] + rng.bytes(int(rng.integers(1, 9)))
        yield op, frames


def test_fuzz_decode_only_ever_raises_protocol_errors():
    rng = np.random.default_rng(20150601)
    outcomes: dict[str, int] = {}
    start = time.perf_counter()
    for count, (op, frames) in enumerate(mutations(rng)):
        if count == 3000:
            break
        try:
            message = wire.decode(frames)
        except wire.ProtocolError as error:
            assert str(error) and len(str(error)) < 400  # one line for the log
            outcomes[error.kind] = outcomes.get(error.kind, 0) + 1
            continue
        except Exception as error:  # pragma: no cover - the failure this test exists to catch
            pytest.fail(f"case {count} (op {op}) raised {type(error).__name__}: {error}; "
                        f"frames={frames!r:.300}")
        # what decode accepts, encode reproduces exactly
        again = wire.decode(wire.encode(message))
        assert again.type == message.type and again.ids == message.ids and again.meta == message.meta
        assert all(np.array_equal(again.arrays[n], a) for n, a in message.arrays.items())
        outcomes["ok"] = outcomes.get("ok", 0) + 1
    elapsed = time.perf_counter() - start
    assert elapsed < 120, f"fuzz took {elapsed:.1f} s"  # a runaway parser, not a benchmark
    assert sum(outcomes.values()) == 3000
    assert {"ok", "malformed", "version", "limits", "schema"} <= outcomes.keys(), outcomes


# --------------------------------------------------------------------------- validate


@pytest.fixture
def expectations() -> wire.Expectations:
    state = {"positions": ("<f8", (None, 40)), "velocities": ("<f8", (None, 40)),
             "pbest_positions": wire.ArraySpec("<f8", (None, 40), finite=True),
             "pbest_costs": {"dtype": np.float64, "shape": (None,)}, "best_position": ("<f8", (40,))}
    return wire.Expectations({
        "report": {"arrays": state, "match": ("run", "frame", "stage", "iteration"),
                   "meta": {"n_evals": int, "best_cost": float}},
        "heartbeat": {}, "bye": {},
    }, ids={"run": "r1", "frame": 3, "stage": 2, "iteration": 17})


def test_validate_accepts_a_good_report(expectations):
    message = wire.decode(wire.encode(a_report()))
    assert wire.validate(message, expectations) is message
    wire.validate(wire.decode(wire.encode(run_messages.heartbeat())), expectations)
    wire.validate(message, expectations.at(iteration={16, 17}))
    wire.validate(message, expectations.at(iteration=range(10, 20)))
    with pytest.raises(wire.StaleMessage):
        wire.validate(message, expectations.at(iteration={15, 16}))
    with pytest.raises(wire.StaleMessage):
        wire.validate(message, expectations.at(iteration=range(17)))


def replaced(message: wire.Message, **arrays) -> wire.Message:
    new = {**message.arrays, **arrays}
    return wire.Message(message.type, **message.ids, arrays={k: v for k, v in new.items() if v is not None},
                     meta=message.meta)


@pytest.mark.parametrize("change, kind, words", [
    (lambda m: replaced(m, positions=np.zeros((20, 39))), "schema", "shape"),
    (lambda m: replaced(m, positions=np.zeros((20, 40, 1))), "schema", "shape"),
    (lambda m: replaced(m, best_position=np.zeros(41)), "schema", "shape"),
    (lambda m: replaced(m, positions=np.zeros((20, 40), np.float32)), "schema", "dtype"),
    (lambda m: replaced(m, pbest_costs=np.zeros(20, np.int64)), "schema", "dtype"),
    (lambda m: replaced(m, velocities=None), "schema", "without array"),
    (lambda m: replaced(m, extra=np.zeros(1)), "schema", "unexpected arrays"),
    (lambda m: replaced(m, pbest_positions=np.full((20, 40), np.nan)), "schema", "NaN"),
    (lambda m: wire.Message("report", **m.ids, arrays=m.arrays, meta={"best_cost": 1.0}), "schema", "n_evals"),
    (lambda m: wire.Message("report", **m.ids, arrays=m.arrays, meta={"best_cost": 1.0, "n_evals": True}),
     "schema", "n_evals"),
    (lambda m: wire.Message("report", **m.ids, arrays=m.arrays, meta={"best_cost": "1", "n_evals": 1}),
     "schema", "best_cost"),
    (lambda m: wire.Message("report", **{**m.ids, "frame": 2}, arrays=m.arrays, meta=m.meta), "stale", "frame"),
    (lambda m: wire.Message("report", **{**m.ids, "iteration": 16}, arrays=m.arrays, meta=m.meta),
     "stale", "iteration"),
    (lambda m: wire.Message("report", **{**m.ids, "run": "r0"}, arrays=m.arrays, meta=m.meta), "stale", "run"),
    (lambda m: wire.Message("report", **{**m.ids, "stage": None}), "schema", "without id"),
    (lambda m: run_messages.hello("w"), "schema", "not expected"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_validate_refuses(expectations, change, kind, words):
    message = change(wire.decode(wire.encode(a_report())))
    with pytest.raises(wire.ProtocolError) as info:
        wire.validate(message, expectations)
    assert info.value.kind == kind and words in str(info.value), str(info.value)


def test_validate_stale_follows_the_current_ids(expectations):
    message = wire.decode(wire.encode(a_report()))
    with pytest.raises(wire.StaleMessage):
        wire.validate(message, expectations.at(iteration=18))
    wire.validate(message, expectations.at(swarm=5))  # swarm is not matched by this spec
    swarm_bound = wire.Expectations({"report": wire.TypeSpec(extra_arrays=True, match=("swarm",))},
                                 ids={"swarm": 1})
    wire.validate(message, swarm_bound)
    with pytest.raises(wire.StaleMessage):
        wire.validate(message, swarm_bound.at(swarm=0))


def test_expectations_refuse_bad_specs():
    with pytest.raises(ValueError):
        wire.Expectations({"shout": {}})
    with pytest.raises(ValueError):
        wire.TypeSpec(match=("epoch",))
    with pytest.raises(ValueError):
        wire.ArraySpec("<c16")
    with pytest.raises(ValueError, match="no current value"):
        wire.validate(wire.Message("stage", run="r", frame=0, stage=0), wire.Expectations({"stage": {"match": ("frame",)}}))
