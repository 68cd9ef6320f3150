"""`vptwin bus play|record`: put logged episodes on the Zenoh bus, and record episodes from it."""

from __future__ import annotations

import sys

from recorder.signals import graceful_termination
from replay.log import check_mcap_file, expand_logs
from vptwin_rt.bus.session import open_session
from vptwin_rt.cli import verb
from vptwin_rt.config.bus import BusPlayConfig, BusRecordConfig


@verb("bus", "play", help="Publish logged episodes onto the Zenoh bus at their recorded pace", config=BusPlayConfig)
def play(c: BusPlayConfig) -> int:
    from vptwin_rt.bus.play import BusPublisher, play_log  # lazy: zenoh

    paths = expand_logs(c.logs)
    listen, connect = c.endpoints
    for path in paths:
        check_mcap_file(path)
    with open_session(listen, connect) as session:
        publisher = BusPublisher(session, c.session, c.publisher_id)
        try:
            publisher.wait_for_subscriber(c.wait)
            for path in paths:
                sent = play_log(publisher, path, rate=c.rate)
                print(f"{path}: published {sent} messages", file=sys.stderr)
        finally:
            publisher.close()
    return 0


@verb("bus", "record", help="Record episodes published on the Zenoh bus into typed logs", config=BusRecordConfig)
def record(c: BusRecordConfig) -> int:
    from vptwin_rt.bus.record import record_from_bus  # lazy: zenoh

    listen, connect = c.endpoints
    with graceful_termination(), open_session(listen, connect) as session:
        result = record_from_bus(session, c.session, c.out, episodes=c.episodes,
                                 idle_timeout_s=c.idle_timeout, overwrite=c.overwrite,
                                 progress=lambda r: print(f"recorded {r.written[-1]}", file=sys.stderr),
                                 on_gap=lambda g: print(f"gap: {g.describe()}", file=sys.stderr))
    for problem in result.problems:
        print(f"rejected: {problem}", file=sys.stderr)
    extras = [f"{n} {what}" for n, what in ((result.ignored, "sample(s) ignored"),
                                            (result.duplicates, "duplicate(s) dropped"),
                                            (result.rejected, "sample(s) rejected"),
                                            (len(result.gaps), "gap(s) recorded")) if n]
    print(f"{len(result.written)} episode(s), {result.messages} messages recorded into {c.out}"
          + "".join(f", {e}" for e in extras))
    return 0
