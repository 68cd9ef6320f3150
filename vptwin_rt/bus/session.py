"""Open Zenoh sessions with a hermetic config: explicit endpoints, no multicast or gossip scouting."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from vptwin_rt.errors import VPTwinError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # loopback: nothing listens beyond this machine unless asked
KEY_ROOT = "vptwin"


def config(listen: list[str] | None = None, connect: list[str] | None = None) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return cfg


@contextmanager
def open_session(listen: list[str] | None = None, connect: list[str] | None = None) -> Iterator[zenoh.Session]:
    """A Zenoh session that is always closed (an unclosed one with callbacks hangs interpreter exit)."""
    for endpoint in [*(listen or []), *(connect or [])]:
        if not endpoint.startswith(("tcp/", "udp/", "unixsock-stream/", "tls/", "quic/")):
            raise VPTwinError(f"bus endpoint {endpoint!r} must look like tcp/127.0.0.1:7447 or unixsock-stream/PATH")
    try:
        session = zenoh.open(config(listen, connect))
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
