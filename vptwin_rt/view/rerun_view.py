"""Log VPTwin episodes into Rerun: real camera, rollout seeds, predictions, actions, joint states, verdicts.

Entity paths are the topic names, as Rerun's own MCAP import names them (`rerun episode.mcap` and
`vptwin view episode.mcap` put the camera at the same `/camera/third_view/image`): images on their image
topics, 14 scalars on `/robot/action` and `/robot/joint_state`, judge verdicts as a text log on
`/planner/verdict`, metadata as markdown on `/episode/meta`. With several episodes, each gets its own subtree
`/<episode id>/...` (derived logs join their source episode's subtree), so episodes never overlay.
Timelines: `frame` (index in the episode) and `log_time` (the log's nanosecond timestamps).

The blueprint is built from the topics actually present (or, live, seen so far): the real camera, the seed
clips as a grid, one view per prediction stream, the two 14-series plots and the verdict log.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from replay.log import EpisodeLog, image_array, joint_vector
from schemas import messages as m
from schemas import topics

APP_ID = "vptwin"
SERIES_TOPICS = (topics.ACTION.name, topics.JOINT_STATE.name)


def entity_for(topic_name: str, prefix: str = "") -> str | None:
    """The Rerun entity path of a viewable registry topic (None: not shown)."""
    topic = _classify(topic_name)
    if topic is None or not (topic.schema is m.RawImage or topic_name in SERIES_TOPICS
                             or topic is topics.VERDICT):
        return None
    return prefix + topic_name


def _classify(topic_name: str) -> topics.Topic | None:
    try:
        return topics.classify(topic_name)
    except ValueError:  # a family topic whose name part fails its check: not ours to show
        return None


def episode_prefix(episode_id: str) -> str:
    """An entity-path subtree for one episode (characters Rerun treats specially become '_')."""
    return "/" + (re.sub(r"[^A-Za-z0-9_.\-]", "_", episode_id) or "episode")


def episode_views(topic_names: Iterable[str], prefix: str = "", name: str = "") -> rrb.Container:
    """The views of one episode from the topics it has: real camera, seed grid, predictions | series, verdicts."""
    names = set(topic_names)
    cameras: list = []
    if topics.CAMERA.name in names:
        cameras.append(rrb.Spatial2DView(origin=prefix + topics.CAMERA.name, name="real camera"))
    seeds = sorted({k for n in names if (k := topics.seed_of(n)) is not None and n == topics.seed_camera(k).name})
    if seeds:
        cameras.append(rrb.Grid(*(rrb.Spatial2DView(origin=prefix + topics.seed_camera(k).name, name=f"seed {k}")
                                  for k in seeds), name="simulation seeds"))
    predictions = sorted({p for n in names if (p := _prediction_name(n)) and n == topics.prediction_camera(p).name})
    cameras.extend(rrb.Spatial2DView(origin=prefix + topics.prediction_camera(p).name, name=f"prediction {p}")
                   for p in predictions)
    if not cameras:
        cameras.append(rrb.Spatial2DView(origin=prefix + topics.CAMERA.name, name="real camera"))
    side = rrb.Vertical(rrb.TimeSeriesView(origin=prefix + topics.ACTION.name, name="action"),
                        rrb.TimeSeriesView(origin=prefix + topics.JOINT_STATE.name, name="joint state"),
                        rrb.TextLogView(origin=prefix + topics.VERDICT.name, name="verdicts"))
    return rrb.Horizontal(rrb.Grid(*cameras, name="cameras"), side, column_shares=[3, 2], name=name or None)


def _prediction_name(topic_name: str) -> str | None:
    name = topics.prediction_name_of(topic_name)
    try:
        return topics.check_name(name) if name else None
    except ValueError:
        return None


def blueprint(episodes: dict[str, Iterable[str]]) -> rrb.Blueprint:
    """One episode: its views; several: one tab per episode subtree. `episodes`: prefix -> topic names."""
    if len(episodes) == 1:
        (prefix, names), = episodes.items()
        root = episode_views(names, prefix)
    else:
        root = rrb.Tabs(*(episode_views(names, prefix, prefix.strip("/")) for prefix, names in episodes.items()))
    return rrb.Blueprint(root, collapse_panels=True)


def log_series_names(rec: rr.RecordingStream, prefix: str = "") -> None:
    for topic_name in SERIES_TOPICS:
        rec.log(prefix + topic_name, rr.SeriesLines(names=list(topics.JOINT_NAMES)), static=True)


def log_episode(rec: rr.RecordingStream, log: EpisodeLog, prefix: str = "") -> dict[str, int]:
    """Log every viewable channel of one episode under `prefix`; returns rows logged per entity."""
    meta_md = "\n".join(f"- **{k}**: {v}" for k, v in log.meta.to_strings().items() if v not in ("", "{}"))
    rec.log(prefix + topics.EPISODE_META.name,
            rr.TextDocument(f"# {log.meta.episode_id}\n\n{meta_md}", media_type=rr.MediaType.MARKDOWN), static=True)
    log_series_names(rec, prefix)
    camera_times = log.frames()[0] if topics.CAMERA.name in log.channels else None
    counts: dict[str, int] = {}
    for name in log.topic_names:
        entity = entity_for(name, prefix)
        if entity is None:
            continue
        times, rows = [], []
        for _, t, msg in log.messages([name]):
            times.append(t)
            rows.append(msg)
        if not times:
            continue
        t_arr = np.asarray(times, np.int64)
        reference = camera_times if camera_times is not None else t_arr
        frame_idx = np.searchsorted(reference, t_arr)
        indexes = [rr.TimeColumn("frame", sequence=frame_idx),
                   rr.TimeColumn("log_time", timestamp=t_arr.astype("datetime64[ns]"))]
        schema = topics.classify(name).schema
        if schema is m.RawImage:
            frames = np.stack([image_array(r, name) for r in rows])
            h, w = frames.shape[1:3]
            fmt = rr.components.ImageFormat(width=w, height=h, color_model="RGB", channel_datatype="U8")
            rec.log(entity, rr.Image.from_fields(format=fmt), static=True)
            rec.send_columns(entity, indexes=indexes, columns=rr.Image.columns(buffer=frames.reshape(len(rows), -1)))
        elif schema is m.JointStates:
            values = np.stack([joint_vector(r, name) for r in rows]).astype(np.float64)
            rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))
        elif schema is m.JudgeVerdict:
            for t, fi, r in zip(t_arr, frame_idx, rows):
                rec.set_time("frame", sequence=int(fi))
                rec.set_time("log_time", timestamp=np.datetime64(int(t), "ns"))
                rec.log(entity, _verdict_log(r))
        counts[entity] = len(rows)
    return counts


def _verdict_log(r: m.JudgeVerdict) -> rr.TextLog:
    level = rr.TextLogLevel.INFO if r.accepted else rr.TextLogLevel.WARN
    return rr.TextLog(f"substage {r.substage} round {r.round}: b_sim={r.b_sim} b_vp={r.b_vp} accepted={r.accepted}"
                      f" — {r.feedback}", level=level)


class LiveView:
    """Logs bus samples into Rerun as they arrive (`vptwin view --bus`); the blueprint follows the topics seen,
    so seed and prediction views appear when their first frame does."""

    def __init__(self, rec: rr.RecordingStream, send_blueprint: Callable[[rrb.Blueprint], None] | None = None) -> None:
        self.rec = rec
        self.frame_of: dict[str, int] = {}
        self.seen: set[str] = {topics.CAMERA.name}
        self._send_blueprint = send_blueprint or rec.send_blueprint
        log_series_names(rec)
        self._update_blueprint()

    def _update_blueprint(self) -> None:
        self._send_blueprint(blueprint({"": self.seen}))

    def on_sample(self, topic_name: str, t_ns: int, msg) -> None:
        if topic_name == topics.EPISODE_META.name:
            self.rec.log(topics.EPISODE_META.name, rr.TextDocument(f"# {msg.episode_id}\n\nfamily: {msg.family}",
                                                                   media_type=rr.MediaType.MARKDOWN), static=True)
            self.frame_of.clear()
            return
        entity = entity_for(topic_name)
        if entity is None:
            return
        if topic_name not in self.seen:
            self.seen.add(topic_name)
            self._update_blueprint()
        index = self.frame_of.get(topic_name, 0)
        self.frame_of[topic_name] = index + 1
        self.rec.set_time("frame", sequence=index)
        self.rec.set_time("log_time", timestamp=np.datetime64(int(t_ns), "ns"))
        if isinstance(msg, m.RawImage):
            self.rec.log(entity, rr.Image(image_array(msg, topic_name)))
        elif isinstance(msg, m.JointStates):
            self.rec.log(entity, rr.Scalars(joint_vector(msg, topic_name).astype(np.float64)))
        elif isinstance(msg, m.JudgeVerdict):
            self.rec.log(entity, _verdict_log(msg))
