"""Open Zenoh sessions with a hermetic config: explicit endpoints, no multicast or gossip scouting."""

from __future__ import annotations

import json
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


_WAKE = b"VPTWAKE"  # the attachment of a wake sample: every Inbox discards it


def _covered_key(key_expr: str) -> str:
    """A concrete key that `key_expr` covers (where an Inbox sends itself a wake sample)."""
    import zenoh

    chunks = [("wake" if "*" in c else c) for c in key_expr.split("/") if c != "**"] or ["wake"]
    key = "/".join(chunks)
    if not zenoh.KeyExpr(key_expr).includes(zenoh.KeyExpr(key)):
        raise ValueError(f"no wake key found under {key_expr}")
    return key


def _is_wake(item) -> bool:
    return item.attachment is not None and item.attachment.to_bytes() == _WAKE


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
    """A subscriber (or queryable) whose samples wait in Zenoh's own bounded channel; `get(timeout)` blocks in
    Zenoh's `recv` with the GIL released (no sleep-polling).

    Nothing of ours runs on Zenoh's thread, so a sample reaches the receiving thread without a Python hand-off:
    a callback feeding a queue.Queue cost 40-60 us a frame, most of the bus's latency over raw Zenoh
    (benchmarks/bench_bus.py). `drop_oldest=False` (recording): a FifoChannel; when it is full Zenoh's thread
    waits, so a reliable publisher with CongestionControl.BLOCK slows down instead of losing samples.
    `drop_oldest=True` (live view): a RingChannel, the newest samples kept.

    Zenoh's `recv` has no timeout (it does let a signal through), so a waker thread ends a wait that has run
    out by sending a session-local wake sample (a query, for a queryable) on a key the inbox covers. One thread
    receives from an inbox, and closes it.
    """

    def __init__(self, session: zenoh.Session, key_expr: str, capacity: int = 4096, *,
                 drop_oldest: bool = False, kind: str = "subscriber") -> None:
        import zenoh

        self._session = session
        self._kind = kind
        self._wake_key = _covered_key(key_expr)
        handler = zenoh.handlers.RingChannel(capacity) if drop_oldest else zenoh.handlers.FifoChannel(capacity)
        declare = {"subscriber": session.declare_subscriber, "queryable": session.declare_queryable}
        self._channel = declare[kind](key_expr, handler)
        self._cond = threading.Condition()
        self._wake_at: float | None = None  # when the blocked get() wants waking (monotonic), None: none blocked
        self._waker_until = float("inf")  # when the waker next looks at _wake_at by itself
        self._closed = False
        threading.Thread(target=self._wake_loop, name=f"inbox-waker {key_expr}", daemon=True).start()

    def get(self, timeout: float | None) -> zenoh.Sample | zenoh.Query | None:
        """The next sample (or query), or None after `timeout` seconds without one (None: wait for ever)."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            item = self._channel.try_recv()
            if item is None:
                if end is not None:
                    if time.monotonic() >= end:
                        return None
                    self._arm(end)
                item = self._channel.recv()
                self._wake_at = None  # whatever woke us, the waker need not (it notices lazily)
            if not _is_wake(item):
                return item
            if self._kind == "queryable":
                item.drop()

    def _arm(self, at: float) -> None:
        with self._cond:
            self._wake_at = at
            if self._wake_at < self._waker_until:  # waking the waker costs a GIL hand-off: only when it sleeps
                self._cond.notify()                  # past the new deadline (repeated waits move it later)

    def _wake_loop(self) -> None:
        while True:
            with self._cond:
                while not self._closed:
                    now = time.monotonic()
                    if self._wake_at is not None and self._wake_at <= now:
                        self._wake_at = None
                        break
                    self._waker_until = self._wake_at if self._wake_at is not None else float("inf")
                    self._cond.wait(None if self._wake_at is None else self._wake_at - now)
                else:
                    return
            self._send_wake()  # outside the lock: a full FIFO blocks this put until the receiver drains it

    def _send_wake(self) -> None:
        import zenoh

        try:
            if self._kind == "queryable":
                self._session.get(self._wake_key, lambda _reply: None, attachment=_WAKE,
                                  allowed_destination=zenoh.Locality.SESSION_LOCAL)
            else:
                self._session.put(self._wake_key, b"", attachment=_WAKE,
                                  allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except zenoh.ZError:
            pass  # the session is closing: nobody is left to wake

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._channel.undeclare()

    def __enter__(self) -> Inbox:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
