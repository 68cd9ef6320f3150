"""The codec of our messages: every encoder and decoder between the registry's protobuf messages and their bytes,
used by the writer (`recorder`), the reader (`replay`) and the runtime's batches (`vptwin_rt.runtime.wire`)
alike.

Two encoders skip protobuf's object model, byte-identical to it: `encode_joint_states` (14 JointState
sub-messages per step) and `encode_image` (a frame's pixels in one copy instead of three). Decoding is
protobuf's own (`decode`), then `image_array` / `joint_vector` / `pose_lists` to arrays.

A batch (`encode_batch` / `decode_batch`) is a sequence of (registry topic, payload) pairs in one buffer: for
each item, varint length + topic name (UTF-8), varint length + payload. Every topic must be in the registry and
every payload must decode as that topic's schema, or `SchemaError` names the item.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError, Message

from schemas import messages as m
from schemas import topics
from schemas.errors import SchemaError

# -- varints -------------------------------------------------------------------------------------------------


def varint(value: int) -> bytes:
    """An unsigned protobuf varint."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def read_varint(data: memoryview | bytes, pos: int, where: str = "batch") -> tuple[int, int]:
    """(value, position after it) of the varint at `pos`, or SchemaError naming `where`."""
    value, shift = 0, 0
    while True:
        if pos >= len(data) or shift > 63:
            raise SchemaError(f"{where}: truncated length")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, pos


# -- encoders ------------------------------------------------------------------------------------------------


def encode_message(msg: Message) -> bytes:
    """Any registry message, serialised the one way the logs and the batches hold it (deterministic)."""
    return msg.SerializeToString(deterministic=True)


RAW_IMAGE_DATA = m.RawImage.DESCRIPTOR.fields_by_name["data"].number


def with_bytes_field(head: bytes, number: int, array: np.ndarray) -> bytes:
    """`head` plus a length-delimited field holding the array's bytes, in one copy (protobuf accepts fields in
    any order, so this decodes exactly like the message with the field set)."""
    data = np.ascontiguousarray(array).data
    return b"".join((head, varint(number << 3 | 2), varint(data.nbytes), data))


def check_rgb8(rgb: Any, where: str) -> np.ndarray:
    """`rgb` as an HxWx3 uint8 array, or SchemaError naming `where`."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise SchemaError(f"{where}: expected an HxWx3 uint8 frame, got {rgb.dtype} {rgb.shape}")
    return rgb


def encode_image(t_ns: int, rgb: np.ndarray, frame_id: str = "third_view") -> bytes:
    """Serialized foxglove.RawImage of an HxWx3 uint8 frame (checked with `check_rgb8` first)."""
    height, width = rgb.shape[:2]
    header = m.RawImage(timestamp=m.timestamp(t_ns), frame_id=frame_id, width=width, height=height,
                        encoding="rgb8", step=width * 3)
    return with_bytes_field(header.SerializeToString(), RAW_IMAGE_DATA, rgb)


def _joint_prefixes() -> list[bytes]:
    """Wire bytes of each named JointState entry up to its position value (a fixed64 double comes last)."""
    joints = m.JointStates.DESCRIPTOR.fields_by_name["joints"].number
    name_tag = m.JointState.DESCRIPTOR.fields_by_name["name"].number << 3 | 2
    position_tag = m.JointState.DESCRIPTOR.fields_by_name["position"].number << 3 | 1
    out = []
    for name in topics.JOINT_NAMES:
        body = varint(name_tag) + varint(len(name)) + name.encode() + varint(position_tag)
        out.append(varint(joints << 3 | 2) + varint(len(body) + 8) + body)
    return out


_JOINT_PREFIXES = _joint_prefixes()
# All 14 entries in one pack: the constant prefix bytes, then each position as a little-endian double.
_JOINTS_STRUCT = struct.Struct("<" + "".join(f"{len(prefix)}sd" for prefix in _JOINT_PREFIXES))
_TIMESTAMP_TAG = varint(m.JointStates.DESCRIPTOR.fields_by_name["timestamp"].number << 3 | 2)


def encode_joint_states(t_ns: int, values: Any, where: str) -> bytes:
    """Serialized foxglove.JointStates of the 14 named joints, byte-identical to protobuf's own encoding but
    an order of magnitude cheaper than building 14 sub-messages per step."""
    vec = np.asarray(values, dtype=np.float64).reshape(-1)
    if vec.shape != (topics.ACTION_DIM,):
        raise SchemaError(f"{where}: expected {topics.ACTION_DIM} joint values, got shape {np.shape(values)}")
    if not np.all(np.isfinite(vec)):
        bad = [topics.JOINT_NAMES[i] for i in np.flatnonzero(~np.isfinite(vec))]
        raise SchemaError(f"{where}: non-finite values for {', '.join(bad)}")
    stamp = m.timestamp(t_ns).SerializeToString()
    fields = [item for pair in zip(_JOINT_PREFIXES, vec.tolist()) for item in pair]
    return b"".join((_TIMESTAMP_TAG, varint(len(stamp)), stamp, _JOINTS_STRUCT.pack(*fields)))


def frame_transforms(t_ns: int, names: list[str], positions: np.ndarray, quats: np.ndarray,
                     where: str) -> m.FrameTransforms:
    """Object poses (positions (n, 3), unit quaternions wxyz (n, 4)) in the table frame, as one message."""
    pos = np.asarray(positions, dtype=np.float64).reshape(len(names), 3)
    quat = np.asarray(quats, dtype=np.float64).reshape(len(names), 4)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
        raise SchemaError(f"{where}: non-finite object pose")
    ts = m.timestamp(t_ns)
    transforms = [
        m.FrameTransform(timestamp=ts, parent_frame_id="table", child_frame_id=name,
                         translation=m.Vector3(x=p[0], y=p[1], z=p[2]),
                         rotation=m.Quaternion(w=q[0], x=q[1], y=q[2], z=q[3]))
        for name, p, q in zip(names, pos, quat)
    ]
    return m.FrameTransforms(transforms=transforms)


# -- decoders ------------------------------------------------------------------------------------------------


def decode(schema_name: str, data: bytes, where: str) -> Message:
    """The registry message a payload holds, by its channel's schema name, or SchemaError naming `where`."""
    cls = m.BY_SCHEMA_NAME.get(schema_name)
    if cls is None:
        raise SchemaError(f"{where}: unknown schema {schema_name!r}")
    try:
        return cls.FromString(data)
    except DecodeError as exc:
        raise SchemaError(f"{where}: payload does not decode as {schema_name}: {exc}") from None


def image_array(msg: m.RawImage, where: str) -> np.ndarray:
    """The (H, W, 3) uint8 pixels of a decoded rgb8 RawImage, or SchemaError naming `where`."""
    if msg.encoding != "rgb8":
        raise SchemaError(f"{where}: encoding {msg.encoding!r}, expected rgb8")
    data = msg.data  # each read of a bytes field copies it
    if msg.step != msg.width * 3 or len(data) != msg.height * msg.step:
        raise SchemaError(f"{where}: {len(data)} bytes do not make a {msg.width}x{msg.height} rgb8 image")
    return np.frombuffer(data, np.uint8).reshape(msg.height, msg.width, 3)


def joint_vector(msg: m.JointStates, where: str, dtype=np.float32) -> np.ndarray:
    """The 14 positions; float32 as the logs' arrays, or float64, the wire's full precision (a planner that
    plans from a received state must see the state the robot sent, not a rounded one)."""
    if len(msg.joints) != topics.ACTION_DIM:
        raise SchemaError(f"{where}: {len(msg.joints)} joints, expected {topics.ACTION_DIM}")
    return np.array([j.position for j in msg.joints], dtype=dtype)


def pose_lists(msg: m.FrameTransforms) -> tuple[list[str], list[list[float]], list[list[float]]]:
    """(object names, positions [[x, y, z]...], quaternions [[w, x, y, z]...]) of one FrameTransforms."""
    return ([tf.child_frame_id for tf in msg.transforms],
            [[tf.translation.x, tf.translation.y, tf.translation.z] for tf in msg.transforms],
            [[tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z] for tf in msg.transforms])


# -- batches -------------------------------------------------------------------------------------------------

MAX_BATCH_ITEMS = 100_000


def encode_batch(items: list[tuple[topics.Topic, Message | bytes]]) -> bytes:
    parts = []
    for topic, msg in items:
        payload = msg if isinstance(msg, bytes) else encode_message(msg)
        name = topic.name.encode()
        parts += [varint(len(name)), name, varint(len(payload)), payload]
    return b"".join(parts)


def decode_batch(data: bytes) -> list[tuple[topics.Topic, Message]]:
    view, pos, out = memoryview(data), 0, []
    while pos < len(view):
        if len(out) >= MAX_BATCH_ITEMS:
            raise SchemaError(f"batch: more than {MAX_BATCH_ITEMS} items")
        n, pos = read_varint(view, pos)
        name = bytes(view[pos:pos + n]).decode("utf-8", errors="replace")
        pos += n
        size, pos = read_varint(view, pos)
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
