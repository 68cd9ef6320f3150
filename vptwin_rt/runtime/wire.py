"""Request and reply batches: a sequence of (registry topic, protobuf payload) pairs in one Zenoh payload.

Layout: for each item, varint length + topic name (UTF-8), varint length + payload. Every topic must be in the
registry and every payload must decode as that topic's schema, or `SchemaError` names the item.
"""

from __future__ import annotations

from google.protobuf.message import Message

from replay.log import decode
from schemas import topics
from vptwin_rt.errors import SchemaError

MAX_ITEMS = 100_000


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _read_varint(data: memoryview, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= len(data) or shift > 63:
            raise SchemaError("batch: truncated length")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, pos


def encode(items: list[tuple[topics.Topic, Message | bytes]]) -> bytes:
    parts = []
    for topic, msg in items:
        payload = msg if isinstance(msg, bytes) else msg.SerializeToString(deterministic=True)
        name = topic.name.encode()
        parts += [_varint(len(name)), name, _varint(len(payload)), payload]
    return b"".join(parts)


def decode_batch(data: bytes) -> list[tuple[topics.Topic, Message]]:
    view, pos, out = memoryview(data), 0, []
    while pos < len(view):
        if len(out) >= MAX_ITEMS:
            raise SchemaError(f"batch: more than {MAX_ITEMS} items")
        n, pos = _read_varint(view, pos)
        name = bytes(view[pos:pos + n]).decode("utf-8", errors="replace")
        pos += n
        size, pos = _read_varint(view, pos)
        if pos + size > len(view):
            raise SchemaError(f"batch: item {len(out)} ({name}) is cut short")
        try:
            topic = topics.classify(name)
        except ValueError as exc:
            raise SchemaError(f"batch: item {len(out)}: {exc}") from None
        if topic is None:
            raise SchemaError(f"batch: item {len(out)}: {name!r} is not a registry topic")
        out.append((topic, decode(topic.schema_name, bytes(view[pos:pos + size]), name)))
        pos += size
    return out
