"""`vptwin bus play|record|estop|layout-ready`: put logged episodes on the Zenoh bus, record episodes from it, stop
the robot, confirm a reset's layout."""

from __future__ import annotations

import sys
import time

from recorder.signals import graceful_termination
from replay.log import check_mcap_file, expand_logs
from schemas import messages as m
from schemas import topics
from vptwin_rt.bus.session import key_for, open_session, wait_until
from vptwin_rt.cli import verb
from vptwin_rt.config.bus import BusEstopConfig, BusLayoutReadyConfig, BusPlayConfig, BusRecordConfig
from vptwin_rt.world.label import login_name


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
                                 progress=_recorded,
                                 on_gap=lambda g: print(f"gap: {g.describe()}", file=sys.stderr))
    for problem in result.problems:
        print(f"rejected: {problem}", file=sys.stderr)
    extras = [f"{n} {what}" for n, what in ((result.ignored, "sample(s) ignored"),
                                            (result.duplicates, "duplicate(s) dropped"),
                                            (result.rejected, "sample(s) rejected"),
                                            (len(result.gaps), "gap(s) recorded"),
                                            (len(result.interrupted), "log(s) cut short (kept, flagged "
                                                                      "interrupted)")) if n]
    print(f"{result.episodes} episode(s), {result.messages} messages recorded into {c.out}"
          + "".join(f", {e}" for e in extras))
    return 0


def _recorded(result) -> None:
    path = result.written[-1]
    why = result.interrupted.get(path)
    print(f"recorded {path}" + (f" (interrupted: {why})" if why else ""), file=sys.stderr)


@verb("bus", "estop", help="Emergency stop: every robot node on the bus holds, then disables its driver",
      config=BusEstopConfig)
def estop(c: BusEstopConfig) -> int:
    key = _send_to_robot(c, topics.ESTOP, "estop",
                         lambda t_ns: m.EmergencyStop(timestamp=m.timestamp(t_ns), reason=c.reason))
    print(f"emergency stop sent on {key}", file=sys.stderr)
    return 0


@verb("bus", "layout-ready", help="The operator's go after a reset: a real rig's robot node waiting for the layout "
                                  "goes on", config=BusLayoutReadyConfig)
def layout_ready(c: BusLayoutReadyConfig) -> int:
    operator = c.operator or login_name()
    key = _send_to_robot(c, topics.LAYOUT_READY, "operator",
                         lambda t_ns: m.LayoutReady(timestamp=m.timestamp(t_ns), operator=operator))
    print(f"layout ready sent on {key} (by {operator})", file=sys.stderr)
    return 0


def _send_to_robot(c, topic, publisher_id: str, message) -> str:
    """Publishes `message(t_ns)` on `topic` once a robot node listens to it (exit 1 if none does within
    `c.wait`), stamped like any bus sample (`vptwin bus record` logs one sent within an episode); returns its key."""
    from vptwin_rt.bus.play import BusPublisher  # lazy: zenoh

    listen, connect = c.endpoints
    with open_session(listen, connect) as session:
        publisher = BusPublisher(session, c.session, publisher_id)
        try:
            pub = publisher.publisher(topic.name, topic.schema_name)
            key = key_for(c.session, topic.name)
            wait_until(lambda: pub.matching_status.matching, c.wait, f"a robot node listening on {key}")
            t_ns = time.time_ns()
            publisher.put(topic.name, topic.schema_name, t_ns, message(t_ns).SerializeToString())
        finally:
            publisher.close()
    return key
