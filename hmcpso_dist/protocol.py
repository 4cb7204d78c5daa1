"""The wire protocol between master and workers: the codec and the validation, under one name.

:mod:`hmcpso_dist.wire_codec` encodes a :class:`Message` as a msgpack header
plus raw array buffers and decodes one, bounded and checked
(docs/protocol.md); :mod:`hmcpso_dist.wire_validation` checks a decoded
message against what the receiver accepts now (:class:`Expectations`,
:func:`validate`). Both are reached from here (``protocol.encode``,
``protocol.validate``, ``from hmcpso_dist.protocol import Message``); the
messages that master and workers send are built in
:mod:`hmcpso_dist.run_messages`.
"""

from __future__ import annotations

from hmcpso_dist.wire_codec import (
    ALLOWED_DTYPES,
    DEFAULT_LIMITS,
    ERROR_KINDS,
    FROM_MASTER,
    FROM_WORKER,
    ID_NAMES,
    PACK_ALIGN,
    PACK_LIMIT_BYTES,
    PROTOCOL_VERSION,
    REQUIRED_IDS,
    SUPPORTED_VERSIONS,
    WIRE_DTYPES,
    LimitExceeded,
    Limits,
    MalformedMessage,
    Message,
    MessageType,
    ProtocolError,
    SchemaError,
    StaleMessage,
    UnsupportedVersion,
    as_message_type,
    decode,
    encode,
)
from hmcpso_dist.wire_validation import ArraySpec, Expectations, TypeSpec, validate

__all__ = [
    "ALLOWED_DTYPES", "DEFAULT_LIMITS", "ERROR_KINDS", "FROM_MASTER", "FROM_WORKER", "ID_NAMES", "PACK_ALIGN",
    "PACK_LIMIT_BYTES", "PROTOCOL_VERSION", "REQUIRED_IDS", "SUPPORTED_VERSIONS", "WIRE_DTYPES",
    "ArraySpec", "Expectations", "LimitExceeded", "Limits", "MalformedMessage", "Message", "MessageType",
    "ProtocolError", "SchemaError", "StaleMessage", "TypeSpec", "UnsupportedVersion",
    "as_message_type", "decode", "encode", "validate",
]
