"""Open Zenoh sessions with a hermetic config: explicit endpoints, no multicast or gossip scouting."""

from __future__ import annotations

import json
import queue
import re
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

from vptwin_rt.errors import VPTwinError

if TYPE_CHECKING:  # zenoh loads only where a session opens (the CLI starts without it)
    import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # loopback: nothing listens beyond this machine unless asked
KEY_ROOT = "vptwin"
CONNECT_TIMEOUT_S = 60.0  # how long a connecting session waits for its endpoint (a node may start slowly)
ENDPOINT_SCHEMES = ("tcp/", "udp/", "unixsock-stream/", "tls/", "quic/")
# Names that arrive over the wire (episode ids, session and publisher names) become file names and key parts:
# letters, digits, '_', '-', '.', not starting with a dot, so "../x", "a/b" or "" can never leave the out dir.
_WIRE_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")


def check_wire_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not _WIRE_NAME_RE.match(name):
        raise VPTwinError(f"{what} {name!r} must be 1-128 letters, digits, '_', '-', '.' (not starting with '.')")
    return name


def check_endpoint(endpoint: str) -> str:
    if not endpoint.startswith(ENDPOINT_SCHEMES):
        raise VPTwinError(f"bus endpoint {endpoint!r} must look like tcp/127.0.0.1:7447 or unixsock-stream/PATH")
    return endpoint


MODES = ("peer", "client", "router")


def config(listen: list[str] | None = None, connect: list[str] | None = None, mode: str = "peer",
           connect_timeout_s: float | None = None) -> zenoh.Config:
    """`peer` for two processes talking directly; `router` for the hub `vptwin up` runs, `client` for the nodes
    and tools that connect to it (peers do not forward for each other, a router does)."""
    if mode not in MODES:
        raise VPTwinError(f"bus mode {mode!r} is not one of {', '.join(MODES)}")
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    if connect_timeout_s is not None:  # a client retries its endpoints this long before open() fails
        cfg.insert_json5("connect/timeout_ms", str(int(connect_timeout_s * 1000)))
    return cfg


@contextmanager
def open_session(listen: list[str] | None = None, connect: list[str] | None = None, mode: str | None = None,
                 connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[zenoh.Session]:
    """A Zenoh session that is always closed (an unclosed one with callbacks hangs interpreter exit).

    Default mode: a session that only connects is a client (it reaches both a `vptwin up` hub, a router, and a
    directly listening peer such as `bus record --listen`; a peer would not be routed by a hub without gossip),
    waiting up to `connect_timeout_s` for its endpoint to come up; a session that listens is a peer."""
    for endpoint in [*(listen or []), *(connect or [])]:
        check_endpoint(endpoint)
    mode = mode or ("peer" if listen else "client")
    import zenoh

    try:
        session = zenoh.open(config(listen, connect, mode, connect_timeout_s if mode == "client" else None))
    except zenoh.ZError as exc:
        raise VPTwinError(f"cannot open bus session on {listen or connect}: {exc}") from None
    try:
        yield session
    finally:
        try:
            session.close()
        except zenoh.ZError:
            pass  # close can time out on a lost peer; the process is exiting this session anyway


def key_for(session_name: str, topic_name: str) -> str:
    """The key expression of a registry topic (the topic string stays the single source)."""
    return f"{KEY_ROOT}/{session_name}/{topic_name.lstrip('/')}"


def topic_of(session_name: str, key: str) -> str:
    prefix = f"{KEY_ROOT}/{session_name}/"
    if not key.startswith(prefix):
        raise ValueError(f"key {key} is not under {prefix}")
    return "/" + key[len(prefix):]


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise VPTwinError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.002)


_STAMP = struct.Struct("<4sqqq")  # magic, t_ns, seq, epoch_ns; then the publisher id, NUL, the phase (UTF-8)
_STAMP_MAGIC = b"VPS1"


@dataclass(frozen=True)
class Stamp:
    """What every bus sample carries in its attachment besides the payload (binary: parsing it is a struct
    unpack, a tenth of what JSON took per sample)."""

    t_ns: int  # log time
    seq: int  # per (publisher, topic), from 0 in each incarnation
    publisher: str  # the publisher's id, stable across restarts ("" from a pre-stamp publisher)
    epoch_ns: int  # when this incarnation of the publisher started (wall clock), so a restart is recognised
    phase: str = ""

    def to_bytes(self) -> bytes:
        return (_STAMP.pack(_STAMP_MAGIC, self.t_ns, self.seq, self.epoch_ns) + self.publisher.encode() + b"\0"
                + self.phase.encode())

    @classmethod
    def from_sample(cls, sample: zenoh.Sample) -> Stamp:
        """Raises ValueError on an attachment that is not ours."""
        if sample.attachment is None:
            return cls(0, -1, "", 0)
        raw = sample.attachment.to_bytes()
        if len(raw) < _STAMP.size or raw[:4] != _STAMP_MAGIC:
            raise ValueError("attachment is not a vptwin stamp")
        _, t_ns, seq, epoch_ns = _STAMP.unpack_from(raw)
        publisher, sep, phase = raw[_STAMP.size:].partition(b"\0")
        if not sep:
            raise ValueError("attachment: stamp without its publisher id")
        return cls(t_ns, seq, publisher.decode(), epoch_ns, phase.decode())


class Inbox:
    """A subscriber whose samples wait in a bounded queue: `get(timeout)` blocks on it (no sleep-polling).

    `drop_oldest=False` (recording) applies backpressure when full, like Zenoh's FifoChannel: the Zenoh thread
    waits, so a reliable publisher with CongestionControl.BLOCK slows down instead of losing samples.
    `drop_oldest=True` (live view) keeps the newest samples, like RingChannel.
    """

    def __init__(self, session: zenoh.Session, key_expr: str, capacity: int = 4096, *,
                 drop_oldest: bool = False, kind: str = "subscriber") -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self._closed = threading.Event()
        self._drop_oldest = drop_oldest
        declare = {"subscriber": session.declare_subscriber, "queryable": session.declare_queryable,
                   "liveliness": lambda key, cb: session.liveliness().declare_subscriber(key, cb, history=True)}
        self._subscriber = declare[kind](key_expr, self._on_sample)  # queries, liveliness changes work alike

    def _on_sample(self, sample) -> None:
        while not self._closed.is_set():
            try:
                self._queue.put(sample, timeout=0.1)  # bounded wait so close() can never deadlock on a full queue
                return
            except queue.Full:
                if self._drop_oldest:
                    try:
                        self._queue.get_nowait()
                    except queue.Empty:
                        pass

    def get(self, timeout: float | None) -> zenoh.Sample | None:
        """The next sample, or None after `timeout` seconds without one."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        self._closed.set()
        self._subscriber.undeclare()

    def __enter__(self) -> Inbox:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
