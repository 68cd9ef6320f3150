"""Record episodes from the bus into typed logs (`vptwin bus record`): the bus-side recorder node."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from recorder.signals import critical
from recorder.writer import EpisodeWriter
from replay.log import decode, image_array, joint_vector
from schemas import topics
from schemas.records import EpisodeMeta
from vptwin_rt.bus.session import KEY_ROOT, topic_of


@dataclass
class BusRecording:
    written: list[Path] = field(default_factory=list)
    messages: int = 0
    ignored: int = 0  # samples of unknown topics or before an episode start


def record_from_bus(session: zenoh.Session, name: str, out_dir: Path, *, episodes: int | None = None,
                    idle_timeout_s: float = 30.0, progress=None) -> BusRecording:
    """Write one log per episode seen on the bus until `episodes` are done or the bus is idle too long."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = BusRecording()
    fifo = session.declare_subscriber(f"{KEY_ROOT}/{name}/**", zenoh.handlers.FifoChannel(4096))
    writer: EpisodeWriter | None = None
    last_sample = time.monotonic()
    try:
        while episodes is None or len(result.written) < episodes:
            sample = fifo.try_recv()
            if sample is None:
                if time.monotonic() - last_sample > idle_timeout_s:
                    break
                time.sleep(0.001)
                continue
            last_sample = time.monotonic()
            topic_name = topic_of(name, str(sample.key_expr))
            attachment = json.loads(sample.attachment.to_bytes()) if sample.attachment else {}
            t_ns = int(attachment.get("t", 0))
            payload = sample.payload.to_bytes()
            topic = topics.classify(topic_name)
            if topic is None:
                result.ignored += 1
                continue
            if topic is topics.EPISODE_META or topic.name == topics.EPISODE_META.name:
                meta = EpisodeMeta.from_proto(decode(topic.schema_name, payload, topic_name))
                if attachment.get("phase") == "start":
                    if writer is not None:  # a start without an end: keep what came, flagged
                        result.written.append(writer.close(interrupted="next episode started before its end"))
                    writer = EpisodeWriter(out_dir / f"{meta.episode_id}.mcap", meta, overwrite=True)
                elif attachment.get("phase") == "end" and writer is not None:
                    writer.meta = meta
                    result.written.append(writer.close())
                    writer = None
                    if progress:
                        progress(result)
                continue
            if writer is None:
                result.ignored += 1
                continue
            msg = decode(topic.schema_name, payload, topic_name)
            _write(writer, topic, topic_name, t_ns, msg)
            result.messages += 1
    except KeyboardInterrupt:
        if writer is not None:
            result.written.append(writer.close(interrupted="bus recorder interrupted"))
            writer = None
        raise
    finally:
        if writer is not None:
            result.written.append(writer.close(interrupted="bus went idle before the episode ended"))
        fifo.undeclare()
    return result


def _write(writer: EpisodeWriter, topic: topics.Topic, topic_name: str, t_ns: int, msg) -> None:
    """Core channels go through the writer's typed entry points (which re-check every invariant); other
    registry topics (seeds, predictions, planner records) through its schema-checked generic path."""
    with critical():
        if topic_name == topics.CAMERA.name:
            writer.add_frame(t_ns, image_array(msg, topic_name))
        elif topic_name == topics.ACTION.name:
            writer.add_action(t_ns, joint_vector(msg, topic_name))
        elif topic_name == topics.JOINT_STATE.name:
            writer.add_joint_state(t_ns, joint_vector(msg, topic_name))
        else:
            writer.add_message(topic, t_ns, msg)
