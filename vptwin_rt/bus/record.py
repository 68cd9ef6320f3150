"""Record episodes from the bus into typed logs (`vptwin bus record`): the bus-side recorder node.

Every sample is appended through the crash-safe `EpisodeWriter` as it arrives, so a SIGKILL loses at most the
chunk the writer holds in memory (`vptwin log recover` salvages the rest). Sequence numbers are checked per
(topic, publisher): a jump or a restarted publisher inside an episode becomes a `/bus/gap` record in that
episode's log. Names from the wire are checked before they become file names, and a log that existed before
this recorder started is never replaced unless `overwrite` is set.

An episode that starts again while this recorder runs (a publisher killed and restarted mid-episode, the same
log played twice) is a new attempt, never refused: `<episode>.mcap` keeps what came first (closed and flagged
`interrupted` if it had not ended), and the new run is written in full beside it as
`<episode>.attempt2.mcap`, `.attempt3` ... (the first number whose file and `.partial` are both free), its
provenance naming the attempt (`bus_attempt`) and the log before it (`bus_attempt_follows`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from recorder.signals import critical
from recorder.writer import EpisodeWriter, partial_path
from schemas import messages as m
from schemas import topics
from schemas.codec import decode, image_array, joint_vector
from schemas.records import EpisodeMeta
from vptwin_rt.bus.sequence import Gap, SequenceTracker
from vptwin_rt.bus.session import KEY_ROOT, Inbox, Stamp, check_wire_name, topic_of
from vptwin_rt.errors import SchemaError, VPTwinError

MAX_PROBLEMS = 20  # rejected-sample reasons kept for the summary (the counts are complete)
ATTEMPT_KEY = "bus_attempt"  # provenance of a repeated episode's log: its attempt number (2, 3, ...)
FOLLOWS_KEY = "bus_attempt_follows"  # ... and the file name of the attempt before it


@dataclass
class BusRecording:
    written: list[Path] = field(default_factory=list)
    interrupted: dict[Path, str] = field(default_factory=dict)  # those of `written` closed before their end: why
    messages: int = 0
    ignored: int = 0  # samples of unknown topics or outside an episode
    duplicates: int = 0
    rejected: int = 0  # samples that failed a check (attachment, name, payload, writer invariant)
    gaps: list[Gap] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def episodes(self) -> int:
        """Episodes recorded to their end (what `episodes=` counts: an interrupted attempt is not one)."""
        return len(self.written) - len(self.interrupted)


@dataclass
class _Episode:
    writer: EpisodeWriter
    episode_id: str
    incarnations: set[tuple[str, int]] = field(default_factory=set)  # (publisher, epoch) seen in this episode
    last_gap_ns: int = 0
    marks: dict[str, str] = field(default_factory=dict)  # the recorder's provenance (the end metadata keeps it)


class BusRecorder:
    """Turns bus samples of one session into episode logs; `handle` one sample at a time, then `close`."""

    def __init__(self, name: str, out_dir: Path, *, overwrite: bool = False,
                 on_written: Callable[[BusRecording], None] | None = None,
                 on_gap: Callable[[Gap], None] | None = None) -> None:
        self.name = check_wire_name(name, "bus session name")
        self.out_dir, self.overwrite = Path(out_dir), overwrite
        self.result = BusRecording()
        self._tracker = SequenceTracker()
        self._episode: _Episode | None = None
        self._attempts: dict[str, tuple[int, Path]] = {}  # episode id -> its latest attempt in this run, its log
        self._on_written, self._on_gap = on_written, on_gap

    def handle(self, sample: zenoh.Sample) -> None:
        try:
            topic_name = topic_of(self.name, str(sample.key_expr))
            stamp = Stamp.from_sample(sample)
            topic = topics.classify(topic_name)
        except (ValueError, TypeError) as exc:  # malformed attachment, or a topic name that fails its checks
            self._reject(f"{sample.key_expr}: {exc}")
            return
        if topic is None:
            self.result.ignored += 1
            return
        gap, fresh = self._tracker.observe(topic_name, stamp)
        if not fresh:
            self.result.duplicates += 1
            return
        # A gap belongs to the episode open when its sample arrived, except that revealed by an episode start.
        opens = topic is topics.EPISODE_META and stamp.phase == "start"
        if gap is not None and not opens:
            self._gap(gap)
        try:
            if topic is topics.EPISODE_META:
                self._meta(stamp, decode(topic.schema_name, sample.payload.to_bytes(), topic_name))
            elif self._episode is not None:
                msg = decode(topic.schema_name, sample.payload.to_bytes(), topic_name)
                _write(self._episode.writer, topic, topic_name, stamp.t_ns, msg)
                self.result.messages += 1
            else:
                self.result.ignored += 1
        except SchemaError as exc:
            self._reject(str(exc))
        if gap is not None and opens:
            self._gap(gap)
        if self._episode is not None:
            self._episode.incarnations.add((stamp.publisher, stamp.epoch_ns))

    def close(self, interrupted: str = "") -> None:
        """Finish the open episode (flagged as interrupted with `interrupted` as the reason)."""
        if self._episode is not None:
            episode, self._episode = self._episode, None
            reason = interrupted or "recorder stopped"
            path = episode.writer.close(interrupted=reason)
            self.result.written.append(path)
            self.result.interrupted[path] = reason
            if self._on_written:
                self._on_written(self.result)

    # -- internals -----------------------------------------------------------------------------------------
    def _meta(self, stamp: Stamp, msg: m.EpisodeMetaMsg) -> None:
        meta = EpisodeMeta.from_proto(msg)
        if stamp.phase == "start":
            try:
                episode_id = check_wire_name(meta.episode_id, "episode_id")
            except VPTwinError as exc:
                self.close("next episode started before its end")
                raise SchemaError(f"{topics.EPISODE_META.name}: {exc}") from None
            attempt, path, marks = self._next_attempt(episode_id)
            if self._episode is not None:  # a start without an end: keep what came, flagged
                self.close(self._why_cut(self._episode, episode_id, stamp, path))
            self._episode = _Episode(EpisodeWriter(path, meta, overwrite=True), episode_id, marks=marks)
            self._episode.incarnations.add((stamp.publisher, stamp.epoch_ns))
            self._attempts[episode_id] = attempt, path
        elif stamp.phase == "end" and self._episode is not None:
            episode, self._episode = self._episode, None
            meta.provenance.update(episode.marks)
            episode.writer.meta = meta
            self.result.written.append(episode.writer.close())
            if self._on_written:
                self._on_written(self.result)

    def _next_attempt(self, episode_id: str) -> tuple[int, Path, dict[str, str]]:
        """This start of `episode_id`: its attempt number, its log, the provenance marking a repeated attempt."""
        first = self.out_dir / f"{episode_id}.mcap"
        if episode_id not in self._attempts:
            if not self.overwrite:
                for existing in (first, partial_path(first)):
                    if existing.exists():
                        hint = ", or `vptwin log recover` it first" if existing != first else ""
                        raise VPTwinError(f"{existing}: already exists; not overwriting it (pass --overwrite to "
                                          f"replace it{hint})")
            return 1, first, {}
        n, before = self._attempts[episode_id]
        while True:  # never over a file, not even with --overwrite: each attempt is a run of its own
            n += 1
            path = self.out_dir / f"{episode_id}.attempt{n}.mcap"
            if not (path.exists() or partial_path(path).exists()):
                return n, path, {ATTEMPT_KEY: str(n), FOLLOWS_KEY: before.name}

    @staticmethod
    def _why_cut(episode: _Episode, next_id: str, stamp: Stamp, next_path: Path) -> str:
        if next_id != episode.episode_id:
            return "next episode started before its end"
        restarted = any(p == stamp.publisher and e != stamp.epoch_ns for p, e in episode.incarnations)
        who = f"publisher {stamp.publisher!r} restarted" if restarted else "the episode started again"
        return f"{who} before its end; the new run is {next_path.name}"

    def _gap(self, gap: Gap) -> None:
        episode = self._episode
        if gap.restarted and not gap.missing and (
                episode is None or (gap.publisher, gap.previous_epoch_ns) not in episode.incarnations):
            return  # a publisher that restarted between episodes lost nothing of any recorded episode
        self.result.gaps.append(gap)
        if self._on_gap:
            self._on_gap(gap)
        if episode is None:
            return
        t_ns = max(gap.t_ns, episode.last_gap_ns)  # gaps of different topics arrive in any log-time order
        episode.last_gap_ns = t_ns
        episode.writer.add_message(topics.BUS_GAP, t_ns, m.BusGap(
            timestamp=m.timestamp(t_ns), topic=gap.topic, publisher_id=gap.publisher, epoch_ns=gap.epoch_ns,
            first_missing_seq=gap.first_missing, last_missing_seq=gap.last_missing, missing=gap.missing,
            restarted=gap.restarted, previous_epoch_ns=gap.previous_epoch_ns, last_seen_seq=gap.last_seen))

    def _reject(self, reason: str) -> None:
        self.result.rejected += 1
        if len(self.result.problems) < MAX_PROBLEMS:
            self.result.problems.append(reason)


def record_from_bus(session: zenoh.Session, name: str, out_dir: Path, *, episodes: int | None = None,
                    idle_timeout_s: float = 30.0, overwrite: bool = False, progress=None,
                    on_gap: Callable[[Gap], None] | None = None) -> BusRecording:
    """Write one log per episode (attempt) seen on the bus until `episodes` have ended or the bus is idle too
    long; `progress` is called after each log is written (`interrupted` says which were cut short)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    recorder = BusRecorder(name, out_dir, overwrite=overwrite, on_written=progress, on_gap=on_gap)
    try:
        with Inbox(session, f"{KEY_ROOT}/{recorder.name}/**") as inbox:
            while episodes is None or recorder.result.episodes < episodes:
                sample = inbox.get(timeout=idle_timeout_s)
                if sample is None:
                    break
                recorder.handle(sample)
    except KeyboardInterrupt:
        recorder.close("bus recorder interrupted")
        raise
    except BaseException as exc:
        recorder.close(f"bus recorder stopped: {exc}")
        raise
    recorder.close("bus went idle before the episode ended")
    return recorder.result


def _write(writer: EpisodeWriter, topic: topics.Topic, topic_name: str, t_ns: int, msg) -> None:
    """Core channels go through the writer's typed entry points (which re-check every invariant); other
    registry topics (seeds, predictions, planner records) through its schema-checked generic path."""
    with critical():
        if topic_name == topics.CAMERA.name:
            writer.add_frame(t_ns, image_array(msg, topic_name))
        elif topic_name == topics.ACTION.name:
            writer.add_action(t_ns, joint_vector(msg, topic_name, np.float64))  # the wire's full precision
        elif topic_name == topics.JOINT_STATE.name:
            writer.add_joint_state(t_ns, joint_vector(msg, topic_name, np.float64))
        else:
            writer.add_message(topic, t_ns, msg)
