"""Publish logged episodes onto the bus, at their recorded pace or faster (`vptwin bus play`)."""

from __future__ import annotations

import time
from pathlib import Path

import zenoh

from replay.log import EpisodeLog
from schemas import topics
from vptwin_rt.bus.session import Stamp, check_wire_name, key_for, wait_until


class BusPublisher:
    """Publishes registry-typed protobuf messages under one bus session name.

    Each sample is stamped with `publisher_id` (stable across restarts: a node's name), this incarnation's
    start epoch and a per-topic sequence number from 0, so a recorder sees lost samples and restarts.
    """

    def __init__(self, session: zenoh.Session, name: str, publisher_id: str = "bus-play") -> None:
        self._session, self._name = session, check_wire_name(name, "bus session name")
        self.publisher_id = check_wire_name(publisher_id, "publisher id")
        self.epoch_ns = time.time_ns()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._seq: dict[str, int] = {}

    def publisher(self, topic_name: str, schema_name: str) -> zenoh.Publisher:
        if topic_name not in self._publishers:
            self._publishers[topic_name] = self._session.declare_publisher(
                key_for(self._name, topic_name),
                encoding=zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(schema_name),
                congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
            self._seq[topic_name] = 0
        return self._publishers[topic_name]

    def put(self, topic_name: str, schema_name: str, t_ns: int, payload: bytes, phase: str = "") -> None:
        pub = self.publisher(topic_name, schema_name)
        stamp = Stamp(int(t_ns), self._seq[topic_name], self.publisher_id, self.epoch_ns, phase)
        pub.put(payload, attachment=stamp.to_bytes())
        self._seq[topic_name] += 1

    def wait_for_subscriber(self, timeout_s: float) -> None:
        pub = self.publisher(topics.EPISODE_META.name, topics.EPISODE_META.schema_name)
        wait_until(lambda: pub.matching_status.matching, timeout_s, "a bus subscriber (e.g. `vptwin bus record`)")

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()


def play_log(publisher: BusPublisher, path: Path, *, rate: float = 1.0) -> int:
    """Publish one episode; `rate` 1.0 is real time, 0 as fast as possible. Returns messages sent."""
    with EpisodeLog(path) as log:
        meta_topic = topics.EPISODE_META
        first = log.summary.statistics.message_start_time if log.summary.statistics else 0
        publisher.put(meta_topic.name, meta_topic.schema_name, first, log.meta.to_proto(first).SerializeToString(),
                      phase="start")
        names = [t for t in log.topic_names if t != meta_topic.name and topics.classify(t) is not None]
        start_wall = time.monotonic()
        sent = 0
        for schema, channel, message in log.raw_messages(names):
            if rate > 0:
                delay = (message.log_time - first) / 1e9 / rate - (time.monotonic() - start_wall)
                if delay > 0:
                    time.sleep(delay)
            publisher.put(channel.topic, schema.name, message.log_time, message.data)
            sent += 1
        last = log.summary.statistics.message_end_time if log.summary.statistics else first
        publisher.put(meta_topic.name, meta_topic.schema_name, last, log.meta.to_proto(first).SerializeToString(),
                      phase="end")
        return sent + 2
