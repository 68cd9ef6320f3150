"""Request and reply batches: a sequence of (registry topic, protobuf payload) pairs in one Zenoh payload.

The format and its codec are the log layer's (`schemas.codec.encode_batch` / `decode_batch`): the runtime speaks
the same messages its logs hold, encoded and decoded by the same functions. Layout: for each item, varint
length + topic name (UTF-8), varint length + payload. Every topic must be in the registry and every payload must
decode as that topic's schema, or `SchemaError` names the item.
"""

from __future__ import annotations

from schemas.codec import MAX_BATCH_ITEMS as MAX_ITEMS
from schemas.codec import decode_batch
from schemas.codec import encode_batch as encode

__all__ = ["MAX_ITEMS", "decode_batch", "encode"]
