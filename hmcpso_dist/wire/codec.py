"""The wire codec between master and workers: a msgpack header plus raw array buffers.

A message travels as one ZeroMQ multipart ``[header, *buffers]`` (docs/protocol.md,
"Framing"). The header is a msgpack map::

    {"protocol": 2, "type": "report",
     "run": "r1", "frame": 3, "stage": 2, "iteration": 17, "swarm": 0,   # ids, absent when None
     "arrays": [{"name": "positions", "dtype": "<f8", "shape": [20, 40]}, ...],  # in buffer order
     "meta": {"best_cost": 0.31, "n_evals": 600}}                         # plain values only

and buffer ``i`` holds the C-order bytes of ``arrays[i]``; or, when the arrays
together hold at most :data:`PACK_LIMIT_BYTES` and the header says ``"packed": true``
(protocol 2), one buffer holds them all, each at the next multiple of
:data:`PACK_ALIGN` bytes. :func:`encode` hands out the arrays' own memory of an
unpacked message (zero copy: a frame's maps) and :func:`decode` builds read-only
arrays over the received frames (zero copy) only after the header, the dtypes, the
shapes and every size have been checked against :class:`Limits`. Nothing is ever unpickled: dtypes come
from a whitelist of plain little-endian numbers, and the header parser is bounded.

:func:`decode` raises only :class:`ProtocolError`, whose ``kind`` (``malformed``,
``version``, ``limits``, ``schema``, ``stale``) lets the master count its drops by
reason. What a decoded message must hold to be accepted is
:mod:`hmcpso_dist.wire.validation`'s; the messages themselves are built in
:mod:`hmcpso_dist.wire.run_messages`; :mod:`hmcpso_dist.wire` gathers the codec and the
validation under one name.

This module knows encoding only: no sockets, no clocks, no files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import msgpack
import numpy as np

from hmcpso_dist.wire.errors import (
    LimitExceeded,
    MalformedMessage,
    SchemaError,
    UnsupportedVersion,
)
from hmcpso_dist.wire.version import PROTOCOL_VERSION, SUPPORTED_VERSIONS

#: Arrays of a message whose bytes sum to at most this travel in one buffer ("packed": every
#: frame of a multipart costs the sender and the receiver a fixed time whatever its size, so a
#: report's 6 arrays in one frame cost a sixth; docs/benchmarks.md). Larger ones (a frame's
#: maps) keep a buffer each: zero copy.
PACK_LIMIT_BYTES = 64 * 1024
#: Each packed array starts at a multiple of this many bytes of the buffer.
PACK_ALIGN = 8


class MessageType(StrEnum):
    """Message types; each compares equal to its wire string (``MessageType.STAGE == "stage"``)."""

    HELLO = "hello"  # worker -> master: name, protocol versions it speaks
    WELCOME = "welcome"  # master -> worker: run id, swarm index, run configuration
    REJECT = "reject"  # master -> worker: reason, versions the master speaks
    FRAME = "frame"  # master -> worker: the frame's maps (hmcpso_dist.wire.run_messages)
    STAGE = "stage"  # master -> worker: a stage plan and the sub-swarms to run (hmcpso_dist.wire.run_messages)
    REPORT = "report"  # worker -> master: full sub-swarm state after iteration t
    TASK = "task"  # master -> worker: a piece of the body calibration (hmcpso_dist.wire.calibration_messages)
    RESULT = "result"  # worker -> master: what a task computed
    HEARTBEAT = "heartbeat"  # both ways
    BYE = "bye"  # both ways: leaving, with a reason


FROM_WORKER = frozenset({MessageType.HELLO, MessageType.REPORT, MessageType.RESULT, MessageType.HEARTBEAT,
                         MessageType.BYE})
FROM_MASTER = frozenset(MessageType) - {MessageType.HELLO, MessageType.REPORT, MessageType.RESULT}

ID_NAMES = ("run", "frame", "stage", "iteration", "swarm", "task")
#: Ids a message of each type must carry (checked by encode and decode alike).
REQUIRED_IDS: Mapping[MessageType, tuple[str, ...]] = {
    MessageType.HELLO: (),
    MessageType.WELCOME: ("run",),  # a standby worker is welcomed without a swarm
    MessageType.REJECT: (),
    MessageType.FRAME: ("run", "frame"),
    MessageType.STAGE: ("run", "frame", "stage"),
    MessageType.REPORT: ("run", "frame", "stage", "iteration", "swarm"),
    MessageType.TASK: ("run", "task"),
    MessageType.RESULT: ("run", "task"),
    MessageType.HEARTBEAT: (),
    MessageType.BYE: (),
}

#: Wire dtype names -> dtype. Only plain little-endian numbers: no object, string,
#: structured or big-endian dtypes, so a header can never ask numpy to build objects.
#: One-byte types are written as numpy spells them (``|u1``, ``|b1``); ``<u1``/``<b1`` are read too.
WIRE_DTYPES: Mapping[str, np.dtype] = {
    name: np.dtype(name) for name in ("<f8", "<f4", "|u1", "<u2", "<i4", "<i8", "|b1")
} | {"<u1": np.dtype("u1"), "<b1": np.dtype("?")}
#: The dtypes of :data:`WIRE_DTYPES`.
ALLOWED_DTYPES = frozenset(WIRE_DTYPES.values())

_HEADER_KEYS = frozenset({"protocol", "type", "arrays", "meta", "packed", *ID_NAMES})
_ARRAY_KEYS = frozenset({"name", "dtype", "shape"})
_MAX_ID = 2**63 - 1


@dataclass(frozen=True)
class Limits:
    """Size limits a received message must respect before anything is allocated for it.

    The defaults fit a frame message of 16 cameras of 1920 x 1080 maps. The runtime
    should also set the socket's ``zmq.MAXMSGSIZE`` to ``max_buffer_bytes`` so that
    libzmq drops oversize frames before they are even received.
    """

    max_header_bytes: int = 64 * 1024  # the msgpack header frame
    max_buffers: int = 64  # array buffers after the header
    max_buffer_bytes: int = 64 * 2**20  # one buffer
    max_message_bytes: int = 256 * 2**20  # header plus all buffers
    max_ndim: int = 4  # dimensions of one array
    max_str_len: int = 4096  # one string in the header
    max_list_len: int = 1024  # one list in the header
    max_map_len: int = 256  # one map in the header
    max_depth: int = 8  # nesting of lists/maps inside meta
    max_name_len: int = 128  # an array name or the run id


DEFAULT_LIMITS = Limits()


# --------------------------------------------------------------------------- message


@dataclass(eq=False)
class Message:
    """One protocol message: its type, ids, named arrays and plain metadata.

    Build any message directly, e.g. ``Message("report", run="r1", frame=0, stage=0,
    iteration=3, swarm=1, arrays={"positions": x}, meta={"n_evals": 60})``;
    :mod:`hmcpso_dist.wire.run_messages` builds the ones master and workers send.

    ``arrays`` maps a name to an array of a :data:`WIRE_DTYPES` dtype with at most
    ``Limits.max_ndim`` dimensions; decoded arrays are read-only views of the frames.
    ``meta`` holds plain values only (None, bool, int, float, str, lists and str-keyed
    maps of them); tuples come back as lists.
    """

    type: MessageType | str
    run: str | None = None
    frame: int | None = None
    stage: int | None = None
    iteration: int | None = None
    swarm: int | None = None
    task: int | None = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    protocol: int = PROTOCOL_VERSION

    def __post_init__(self):
        self.type = as_message_type(self.type)

    @property
    def ids(self) -> dict[str, Any]:
        """The ids that are set, e.g. ``{"run": "r1", "frame": 3}``."""
        return {k: getattr(self, k) for k in ID_NAMES if getattr(self, k) is not None}

    def __repr__(self) -> str:
        ids = "".join(f", {k}={v!r}" for k, v in self.ids.items())
        arrays = ", ".join(f"{k}: {np.asarray(a).dtype.str}{list(np.shape(a))}"
                           for k, a in self.arrays.items())
        return f"Message({self.type.value!r}{ids}, arrays={{{arrays}}}, meta={self.meta!r})"


_TYPE_BY_VALUE: dict[str, MessageType] = {m.value: m for m in MessageType}


def as_message_type(value: Any) -> MessageType:
    """``value`` (a wire string or a MessageType) as a MessageType; raises :class:`SchemaError` otherwise."""
    try:
        mtype = _TYPE_BY_VALUE.get(value)  # = MessageType(value), without the enum machinery
    except TypeError:  # unhashable: MessageType(value) refuses it too
        mtype = None
    if mtype is not None:
        return mtype
    try:
        return MessageType(value)
    except (TypeError, ValueError):
        raise SchemaError(f"unknown message type {value!r}"[:200]) from None


# --------------------------------------------------------------------------- encode


def encode(message: Message, limits: Limits = DEFAULT_LIMITS) -> list[bytes | memoryview]:
    """Encode a message as the multipart ``[header, *buffers]``.

    Parameters
    ----------
    message : Message
    limits : Limits
        The encoder refuses what a decoder with the same limits would refuse.

    Returns
    -------
    list of bytes | memoryview
        The msgpack header, then one flat byte memoryview per array, in the order of
        ``message.arrays``, or one for them all when they are small (packed, see the module
        docstring; copied once). An unpacked C-contiguous little-endian array is not copied: its
        buffer aliases the array, so do not modify it until the send is complete
        (with pyzmq ``copy=False``, wait on ``track=True``). Other arrays are copied once.

    Raises
    ------
    ProtocolError
        ``schema`` for a dtype outside :data:`WIRE_DTYPES`, non-plain meta or missing
        ids; ``limits`` for anything over ``limits``.
    """
    descriptors, buffers = [], []
    for name, value in message.arrays.items():
        array = _wire_array(name, value)
        descriptors.append({"name": name, "dtype": array.dtype.str, "shape": list(array.shape)})
        buffers.append(memoryview(array.reshape(-1).view(np.uint8)))
    mtype = message.type if type(message.type) is MessageType else as_message_type(message.type)
    header: dict[str, Any] = {"protocol": message.protocol, "type": mtype.value}
    header.update(message.ids)
    header["arrays"] = descriptors
    if len(buffers) > 1 and _packed_size(b.nbytes for b in buffers) <= min(PACK_LIMIT_BYTES, limits.max_buffer_bytes):
        header["packed"] = True
        buffers = [_pack(buffers)]
    meta = message.meta
    if meta:
        meta = header["meta"] = _plain(meta, limits, "meta", 0)
    # The checks the receiver's _parse_header will make, on what was just built: the meta
    # is plain already (checked by _plain with the same limits) and each descriptor comes
    # from a wire array, so only its name and sizes are left to check (not re-parsed).
    _check_outgoing(header, mtype, meta, message.arrays, descriptors, limits)
    packed = msgpack.packb(header, use_bin_type=True)
    _check_sizes(len(packed), [b.nbytes for b in buffers], limits)
    return [packed, *buffers]


def _packed_size(sizes) -> int:
    offset = 0
    for n in sizes:
        offset += -offset % PACK_ALIGN + n
    return offset


def _pack(buffers: Sequence[memoryview]) -> memoryview:
    """The bytes of several arrays in one buffer, each from the next multiple of PACK_ALIGN."""
    parts, offset = [], 0
    for buffer in buffers:
        pad = -offset % PACK_ALIGN
        if pad:
            parts.append(bytes(pad))
        parts.append(buffer)
        offset += pad + buffer.nbytes
    return memoryview(b"".join(parts))


def _unpacked(view: memoryview, specs) -> list[memoryview]:
    """The per-array views of a packed buffer; raises MalformedMessage unless its size is exact."""
    views, offset = [], 0
    for _, _, _, nbytes in specs:
        offset += -offset % PACK_ALIGN
        views.append(view[offset:offset + nbytes])
        offset += nbytes
    if offset != view.nbytes:
        raise MalformedMessage(f"packed buffer of {view.nbytes} bytes, its arrays need {offset}")
    return views


def _checked_ids(header: Mapping, limits: Limits) -> dict:
    """The ids a header sets (None ones left out), each checked: ``run`` a short string, the rest
    non-negative integers; raises :class:`MalformedMessage` otherwise."""
    ids = {}
    for key in ID_NAMES:
        value = header.get(key)
        if value is None:
            continue
        if key == "run":
            if not isinstance(value, str) or not 0 < len(value) <= limits.max_name_len:
                raise MalformedMessage(f"id 'run' must be a string of 1 to {limits.max_name_len} "
                                       f"characters, got {value!r}"[:200])
        elif type(value) is not int or not 0 <= value <= _MAX_ID:
            raise MalformedMessage(f"id {key!r} must be a non-negative integer, got {value!r}"[:200])
        ids[key] = value
    return ids


def _check_outgoing(header: dict, mtype: MessageType, meta: Any, arrays: Mapping, descriptors: list,
                    limits: Limits) -> None:
    """:func:`_parse_header`'s rules for a header :func:`encode` built itself (same kinds, same order)."""
    protocol = header["protocol"]
    if type(protocol) is not int:
        raise MalformedMessage(f"header 'protocol' must be an integer, got {protocol!r}"[:200])
    if protocol not in SUPPORTED_VERSIONS:
        raise UnsupportedVersion(protocol, SUPPORTED_VERSIONS, mtype.value)
    ids = _checked_ids(header, limits)
    missing = [k for k in REQUIRED_IDS[mtype] if k not in ids]
    if missing:
        raise SchemaError(f"{mtype.value} message without ids {missing}")
    if len(descriptors) > limits.max_buffers:
        raise LimitExceeded(f"{len(descriptors)} arrays, over the limit of {limits.max_buffers}")
    max_bytes = limits.max_buffer_bytes
    for desc in descriptors:
        name, shape = desc["name"], desc["shape"]
        if not isinstance(name, str) or not 0 < len(name) <= limits.max_name_len:
            raise MalformedMessage(f"array name must be a string of 1 to {limits.max_name_len} characters")
        if len(shape) > limits.max_ndim:
            raise LimitExceeded(f"array {name!r}: {len(shape)} dimensions, over the limit of {limits.max_ndim}")
        nbytes = math.prod(shape) * WIRE_DTYPES[desc["dtype"]].itemsize
        if nbytes > max_bytes or max(shape, default=0) > max_bytes:
            raise LimitExceeded(f"array {name!r}: shape {shape} needs {nbytes} bytes, "
                                f"over the limit of {max_bytes}"[:300])
    if meta and not isinstance(meta, dict):
        raise MalformedMessage("header 'meta' must be a map")


def _wire_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a C-contiguous little-endian array of a wire dtype (copied only if needed)."""
    array = np.asarray(value)
    dtype = array.dtype
    if dtype.kind in "biuf" and dtype.byteorder == ">":  # same values, wire byte order
        dtype = dtype.newbyteorder("<")
    if dtype not in ALLOWED_DTYPES or dtype.fields is not None:
        raise SchemaError(f"array {name!r}: dtype {array.dtype.str!r} is not a wire dtype "
                          f"(allowed: {', '.join(sorted(WIRE_DTYPES))})")
    if array.dtype != dtype or not array.flags.c_contiguous:
        # np.array rather than ascontiguousarray, which turns 0-d arrays into (1,)
        array = np.array(array, dtype=dtype, order="C")
    return array


# --------------------------------------------------------------------------- decode


def decode(frames: Sequence[Any], limits: Limits = DEFAULT_LIMITS) -> Message:
    """Decode and check a received multipart; arrays are read-only views of the frames.

    Parameters
    ----------
    frames : list of bytes | bytearray | memoryview | zmq.Frame
        ``[header, *buffers]`` as received (``recv_multipart(copy=False)`` gives
        ``zmq.Frame`` objects, whose ``.buffer`` is used without a copy).
    limits : Limits

    Returns
    -------
    Message
        Arrays are ``np.frombuffer`` views (no copy, not writeable) of the frames,
        which they keep alive.

    Raises
    ------
    ProtocolError
        And nothing else, whatever the input; :class:`UnsupportedVersion` (kind
        ``version``) carries the versions this side supports.
    """
    if not isinstance(frames, (list, tuple)):
        raise MalformedMessage(f"a message is a list of frames, not {type(frames).__name__}")
    if not frames:
        raise MalformedMessage("empty multipart")
    if len(frames) - 1 > limits.max_buffers:
        raise LimitExceeded(f"{len(frames) - 1} buffers, over the limit of {limits.max_buffers}")
    views = [_byte_view(f, i) for i, f in enumerate(frames)]
    _check_sizes(views[0].nbytes, [v.nbytes for v in views[1:]], limits)
    header = _unpack(views[0], limits)
    mtype, ids, specs, meta, protocol, packed = _parse_header(header, limits)
    if packed:
        if len(views) != 2 or len(specs) < 2:
            raise MalformedMessage(f"a packed message has one buffer for two arrays or more, not "
                                   f"{len(views) - 1} for {len(specs)}")
        buffers = _unpacked(views[1], specs)
    elif len(specs) != len(views) - 1:
        raise MalformedMessage(f"header lists {len(specs)} arrays but {len(views) - 1} buffers came")
    else:
        buffers = views[1:]
    arrays = {}
    for (name, dtype, shape, nbytes), view in zip(specs, buffers):
        if nbytes != view.nbytes:
            raise MalformedMessage(f"array {name!r}: {dtype.str}{list(shape)} needs {nbytes} bytes, "
                                   f"buffer has {view.nbytes}")
        if dtype.kind == "b" and nbytes and np.frombuffer(view, np.uint8).max() > 1:
            # numpy bools must be 0 or 1; other bytes give arrays that compare wrongly
            raise MalformedMessage(f"array {name!r}: bool buffer holds bytes other than 0 and 1")
        arrays[name] = np.frombuffer(view, dtype).reshape(shape)
    return Message(mtype, **ids, arrays=arrays, meta=meta, protocol=protocol)


def _byte_view(frame: Any, index: int) -> memoryview:
    """A read-only flat byte view of one frame, without copying it."""
    try:
        plain = isinstance(frame, (bytes, bytearray, memoryview))
        buffer = frame if plain else getattr(frame, "buffer", frame)  # zmq.Frame.buffer
        view = memoryview(buffer)
        if view.ndim != 1 or view.format != "B":
            view = view.cast("B")
    except (AttributeError, TypeError, ValueError) as exc:
        raise MalformedMessage(f"frame {index} is not a contiguous byte buffer ({exc})") from None
    return view.toreadonly()


def _check_sizes(header_bytes: int, buffer_bytes: Sequence[int], limits: Limits) -> None:
    if header_bytes > limits.max_header_bytes:
        raise LimitExceeded(f"header of {header_bytes} bytes, over the limit of {limits.max_header_bytes}")
    if len(buffer_bytes) > limits.max_buffers:
        raise LimitExceeded(f"{len(buffer_bytes)} buffers, over the limit of {limits.max_buffers}")
    for i, n in enumerate(buffer_bytes):
        if n > limits.max_buffer_bytes:
            raise LimitExceeded(f"buffer {i} of {n} bytes, over the limit of {limits.max_buffer_bytes}")
    total = header_bytes + sum(buffer_bytes)
    if total > limits.max_message_bytes:
        raise LimitExceeded(f"message of {total} bytes, over the limit of {limits.max_message_bytes}")


def _unpack(view: memoryview, limits: Limits) -> Any:
    """Parse the header with msgpack bounded so that no declared length can allocate big."""
    unpacker = msgpack.Unpacker(
        None, raw=False, strict_map_key=True, use_list=True,
        max_buffer_size=limits.max_header_bytes, max_str_len=limits.max_str_len,
        max_bin_len=limits.max_str_len, max_array_len=limits.max_list_len,
        max_map_len=limits.max_map_len, max_ext_len=0, ext_hook=_no_ext)
    try:
        unpacker.feed(view)
        header = unpacker.unpack()
        trailing = view.nbytes - unpacker.tell()
    except msgpack.BufferFull:
        raise LimitExceeded(f"header over the limit of {limits.max_header_bytes} bytes") from None
    except Exception as exc:  # msgpack signals bad input with many types; all mean the same here
        text = str(exc)
        if "max_ext_len" in text:  # the only way to reach ext_hook is a zero-length ext
            raise SchemaError("msgpack extension types are not allowed in a header") from None
        error = LimitExceeded if "exceeds max" in text else MalformedMessage
        raise error(f"header is not valid msgpack ({type(exc).__name__}: {text})"[:300]) from None
    if trailing:
        raise MalformedMessage(f"{trailing} bytes after the msgpack header")
    return header


def _no_ext(code: int, data: bytes) -> Any:
    raise ValueError(f"msgpack extension type {code} is not allowed (max_ext_len)")


def _parse_header(header: Any, limits: Limits):
    """Check a header map; returns ``(type, ids, [(name, dtype, shape, nbytes)], meta, protocol)``."""
    if not isinstance(header, dict):
        raise MalformedMessage(f"header is a {type(header).__name__}, not a map")
    protocol = header.get("protocol")
    if type(protocol) is not int:
        raise MalformedMessage(f"header 'protocol' must be an integer, got {protocol!r}"[:200])
    if protocol not in SUPPORTED_VERSIONS:  # before any other check: a newer header may differ
        mtype = header.get("type")
        raise UnsupportedVersion(protocol, SUPPORTED_VERSIONS, mtype if isinstance(mtype, str) else None)
    unknown = header.keys() - _HEADER_KEYS
    if unknown:
        raise SchemaError(f"unknown header keys {sorted(map(str, unknown))}"[:200])
    if not isinstance(header.get("type"), str):
        raise MalformedMessage("header 'type' must be a string")
    mtype = as_message_type(header["type"])
    ids = _checked_ids(header, limits)
    missing = [k for k in REQUIRED_IDS[mtype] if k not in ids]
    if missing:
        raise SchemaError(f"{mtype.value} message without ids {missing}")
    descriptors = header.get("arrays")
    if not isinstance(descriptors, list):
        raise MalformedMessage("header 'arrays' must be a list")
    if len(descriptors) > limits.max_buffers:
        raise LimitExceeded(f"{len(descriptors)} arrays, over the limit of {limits.max_buffers}")
    specs, names = [], set()
    for desc in descriptors:
        spec = _parse_descriptor(desc, limits)
        if spec[0] in names:
            raise SchemaError(f"array {spec[0]!r} listed twice")
        names.add(spec[0])
        specs.append(spec)
    meta = header.get("meta", {})
    if not isinstance(meta, dict):
        raise MalformedMessage("header 'meta' must be a map")
    packed = header.get("packed", False)
    if packed is not True and packed is not False:
        raise MalformedMessage(f"header 'packed' must be true or false, got {packed!r}"[:200])
    return mtype, ids, specs, _plain(meta, limits, "meta", 0), protocol, packed


#: Accepted descriptors, per Limits object: (name, dtype name, *shape) -> parsed spec. Only
#: exact str/int/list types are looked up (True == 1 must not hit a cached 1), so a hit
#: is a descriptor that passed every check below with these very limits.
_DESCRIPTOR_CACHE: dict[int, tuple[Limits, dict]] = {}
_DESCRIPTOR_CACHE_SIZE = 1024


def _parse_descriptor(desc: Any, limits: Limits):
    if type(desc) is dict and len(desc) == 3:
        name, dtype_name, shape = desc.get("name"), desc.get("dtype"), desc.get("shape")
        if type(name) is str and type(dtype_name) is str and type(shape) is list and len(shape) <= 8:
            for n in shape:
                if type(n) is not int:
                    break
            else:
                entry = _DESCRIPTOR_CACHE.get(id(limits))
                if entry is None or entry[0] is not limits:
                    entry = _DESCRIPTOR_CACHE[id(limits)] = (limits, {})
                cache = entry[1]
                key = (name, dtype_name, *shape)
                spec = cache.get(key)
                if spec is None:
                    spec = _parse_descriptor_checked(desc, limits)
                    if len(cache) >= _DESCRIPTOR_CACHE_SIZE:
                        cache.clear()
                    cache[key] = spec
                return spec
    return _parse_descriptor_checked(desc, limits)


def _parse_descriptor_checked(desc: Any, limits: Limits):
    if not isinstance(desc, dict) or desc.keys() != _ARRAY_KEYS:
        raise MalformedMessage(f"array descriptor must be a map of exactly name, dtype, shape: "
                               f"{desc!r}"[:200])
    name, dtype_name, shape = desc["name"], desc["dtype"], desc["shape"]
    if not isinstance(name, str) or not 0 < len(name) <= limits.max_name_len:
        raise MalformedMessage(f"array name must be a string of 1 to {limits.max_name_len} characters")
    if not isinstance(dtype_name, str):
        raise MalformedMessage(f"array {name!r}: dtype must be a string")
    dtype = WIRE_DTYPES.get(dtype_name)
    if dtype is None:
        raise SchemaError(f"array {name!r}: dtype {dtype_name!r} is not allowed "
                          f"(allowed: {', '.join(sorted(WIRE_DTYPES))})"[:300])
    if not isinstance(shape, list):
        raise MalformedMessage(f"array {name!r}: shape must be a list")
    if len(shape) > limits.max_ndim:
        raise LimitExceeded(f"array {name!r}: {len(shape)} dimensions, over the limit of {limits.max_ndim}")
    if not all(type(n) is int and n >= 0 for n in shape):
        raise MalformedMessage(f"array {name!r}: shape {shape!r} is not a list of "
                               f"non-negative integers"[:200])
    nbytes = math.prod(shape) * dtype.itemsize  # Python ints: a huge shape cannot overflow
    # each dim bounded too: (0, 2**63) is zero bytes, yet more than numpy can index
    if nbytes > limits.max_buffer_bytes or max(shape, default=0) > limits.max_buffer_bytes:
        raise LimitExceeded(f"array {name!r}: shape {shape} needs {nbytes} bytes, "
                            f"over the limit of {limits.max_buffer_bytes}"[:300])
    return name, dtype, tuple(shape), nbytes


def _plain(value: Any, limits: Limits, where: str, depth: int) -> Any:
    """``value`` as plain msgpack data (numpy scalars -> Python, tuples -> lists), or raise."""
    kind = type(value)
    if kind is float:  # fast path for the exact common types; subclasses take the general path
        return value
    if kind is int:
        if not -(2**63) <= value < 2**64:
            raise SchemaError(f"{where}: integer {value} does not fit 64 bits")
        return value
    if isinstance(value, np.generic) and value.dtype.kind in "biuf":
        value = value.item()  # e.g. an n_evals summed by numpy
    if value is None or isinstance(value, (bool, str)):
        if isinstance(value, str) and len(value) > limits.max_str_len:
            raise LimitExceeded(f"{where}: string of {len(value)} characters, over {limits.max_str_len}")
        return value
    if isinstance(value, int):
        if not -(2**63) <= value < 2**64:
            raise SchemaError(f"{where}: integer {value} does not fit 64 bits")
        return int(value)
    if isinstance(value, float):
        return float(value)
    if depth >= limits.max_depth and isinstance(value, (list, tuple, dict)):
        raise LimitExceeded(f"{where}: nested deeper than {limits.max_depth}")
    if isinstance(value, (list, tuple)):
        if len(value) > limits.max_list_len:
            raise LimitExceeded(f"{where}: list of {len(value)}, over {limits.max_list_len}")
        return [_plain(v, limits, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
    if isinstance(value, dict):
        if len(value) > limits.max_map_len:
            raise LimitExceeded(f"{where}: map of {len(value)}, over {limits.max_map_len}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise SchemaError(f"{where}: map key {k!r} is not a string"[:200])
            if type(v) is float or type(v) is bool or v is None:  # a report's meta: no path to format
                out[k] = v
                continue
            out[k] = _plain(v, limits, f"{where}.{k}"[:100], depth + 1)
        return out
    raise SchemaError(f"{where}: {type(value).__name__} is not a plain value (send arrays as arrays)")
