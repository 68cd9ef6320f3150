"""`vptwin bus play|record`: put logged episodes on the Zenoh bus, and record episodes from it."""

from __future__ import annotations

import sys
from pathlib import Path

from recorder.signals import graceful_termination
from replay.log import check_mcap_file, expand_logs
from vptwin_rt.bus.session import DEFAULT_ENDPOINT, open_session
from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError


def _endpoint_args(p, default_role: str) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on (default for this verb: {DEFAULT_ENDPOINT})"
                   if default_role == "listen" else "endpoint to listen on")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to connect to (default for this verb: {DEFAULT_ENDPOINT})"
                   if default_role == "connect" else "endpoint to connect to")
    p.add_argument("--session", default="default", help="bus session name (key prefix vptwin/<session>/)")


def _endpoints(args, default_role: str) -> tuple[list[str], list[str]]:
    listen, connect = args.listen or [], args.connect or []
    if not listen and not connect:
        (listen if default_role == "listen" else connect).append(DEFAULT_ENDPOINT)
    return listen, connect


def _play_args(p) -> None:
    p.add_argument("logs", nargs="+", help="episode logs or directories")
    p.add_argument("--rate", type=float, default=1.0, help="1 = recorded pace, 0 = as fast as possible")
    p.add_argument("--wait", type=float, default=10.0, help="seconds to wait for a subscriber")
    p.add_argument("--publisher-id", default="bus-play",
                   help="id stamped on every sample (keep it across restarts so a recorder sees the restart)")
    _endpoint_args(p, "listen")


@verb("bus", "play", help="Publish logged episodes onto the Zenoh bus at their recorded pace", args=_play_args)
def play(args) -> int:
    from vptwin_rt.bus.play import BusPublisher, play_log

    paths = expand_logs(args.logs)
    listen, connect = _endpoints(args, "listen")
    for path in paths:
        check_mcap_file(path)
    with open_session(listen, connect) as session:
        publisher = BusPublisher(session, args.session, args.publisher_id)
        try:
            publisher.wait_for_subscriber(args.wait)
            for path in paths:
                sent = play_log(publisher, path, rate=args.rate)
                print(f"{path}: published {sent} messages", file=sys.stderr)
        finally:
            publisher.close()
    return 0


def _record_args(p) -> None:
    p.add_argument("--out", required=True, type=Path, help="directory for the recorded episode logs")
    p.add_argument("--episodes", type=int, default=None, help="stop after this many episodes")
    p.add_argument("--idle-timeout", type=float, default=30.0, help="stop after this many idle seconds")
    p.add_argument("--overwrite", action="store_true", help="replace existing logs of the same episode id")
    _endpoint_args(p, "connect")


@verb("bus", "record", help="Record episodes published on the Zenoh bus into typed logs", args=_record_args)
def record(args) -> int:
    from vptwin_rt.bus.record import record_from_bus

    if args.episodes is not None and args.episodes < 1:
        raise VPTwinError("--episodes must be at least 1")
    if args.idle_timeout <= 0:
        raise VPTwinError("--idle-timeout must be positive")
    listen, connect = _endpoints(args, "connect")
    with graceful_termination(), open_session(listen, connect) as session:
        result = record_from_bus(session, args.session, args.out, episodes=args.episodes,
                                 idle_timeout_s=args.idle_timeout, overwrite=args.overwrite,
                                 progress=lambda r: print(f"recorded {r.written[-1]}", file=sys.stderr),
                                 on_gap=lambda g: print(f"gap: {g.describe()}", file=sys.stderr))
    for problem in result.problems:
        print(f"rejected: {problem}", file=sys.stderr)
    extras = [f"{n} {what}" for n, what in ((result.ignored, "sample(s) ignored"),
                                            (result.duplicates, "duplicate(s) dropped"),
                                            (result.rejected, "sample(s) rejected"),
                                            (len(result.gaps), "gap(s) recorded")) if n]
    print(f"{len(result.written)} episode(s), {result.messages} messages recorded into {args.out}"
          + "".join(f", {e}" for e in extras))
    return 0
