"""Log VPTwin episodes into a Rerun recording: real camera, rollout seeds, predictions, actions, verdicts.

Entity layout (the blueprint shows it as a grid of cameras beside time series):
  /real/camera               real third-view frames          /action, /joint_state   14 scalars each
  /sim/seed_<k>              rollout seed k frames           /planner/verdict        judge verdicts (text log)
  /prediction/<name>         predicted frames                /episode                metadata (markdown)
Timelines: `frame` (index in the episode) and `log_time` (the log's nanosecond timestamps).
"""

from __future__ import annotations

import json

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from replay.log import EpisodeLog, image_array, joint_vector
from schemas import messages as m
from schemas import topics

APP_ID = "vptwin"


def entity_for(topic_name: str) -> str | None:
    """The Rerun entity path of a registry topic's images/scalars (None: not shown)."""
    if topic_name == topics.CAMERA.name:
        return "/real/camera"
    if (k := topics.seed_of(topic_name)) is not None and topic_name == topics.seed_camera(k).name:
        return f"/sim/seed_{k}"
    if (name := topics.prediction_name_of(topic_name)) and topic_name == topics.prediction_camera(name).name:
        return f"/prediction/{name}"
    if topic_name == topics.ACTION.name:
        return "/action"
    if topic_name == topics.JOINT_STATE.name:
        return "/joint_state"
    if topic_name == topics.VERDICT.name:
        return "/planner/verdict"
    return None


def blueprint(image_entities: list[str]) -> rrb.Blueprint:
    views = [rrb.Spatial2DView(origin=e, name=e.strip("/")) for e in image_entities]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*views) if views else rrb.Spatial2DView(origin="/"),
            rrb.Vertical(rrb.TimeSeriesView(origin="/action", name="action"),
                         rrb.TimeSeriesView(origin="/joint_state", name="joint state"),
                         rrb.TextLogView(origin="/planner", name="verdicts")),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def log_series_names(rec: rr.RecordingStream) -> None:
    for entity in ("/action", "/joint_state"):
        rec.log(entity, rr.SeriesLines(names=list(topics.JOINT_NAMES)), static=True)


def log_episode(rec: rr.RecordingStream, log: EpisodeLog) -> dict[str, int]:
    """Log every viewable channel of one episode; returns rows logged per entity."""
    meta_md = "\n".join(f"- **{k}**: {v}" for k, v in log.meta.to_strings().items() if v not in ("", "{}"))
    rec.log("/episode", rr.TextDocument(f"# {log.meta.episode_id}\n\n{meta_md}", media_type=rr.MediaType.MARKDOWN),
            static=True)
    log_series_names(rec)
    camera_times = log.frames()[0] if topics.CAMERA.name in log.channels else None
    counts: dict[str, int] = {}
    for name in log.topic_names:
        entity = entity_for(name)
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
                level = rr.TextLogLevel.INFO if r.accepted else rr.TextLogLevel.WARN
                rec.log(entity, rr.TextLog(f"substage {r.substage} round {r.round}: b_sim={r.b_sim} b_vp={r.b_vp} "
                                           f"accepted={r.accepted} — {r.feedback}", level=level))
        counts[entity] = len(rows)
    return counts


def image_entities(log: EpisodeLog) -> list[str]:
    return [e for n in log.topic_names if (e := entity_for(n)) and not e.startswith(("/action", "/joint", "/planner"))]


class LiveView:
    """Logs bus samples into Rerun as they arrive (used by `vptwin view --bus`)."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.frame_of: dict[str, int] = {}
        log_series_names(rec)

    def on_sample(self, topic_name: str, t_ns: int, msg) -> None:
        entity = entity_for(topic_name)
        if entity is None:
            if topic_name == topics.EPISODE_META.name:
                self.rec.log("/episode", rr.TextDocument(json.dumps({"episode": msg.episode_id, "family": msg.family})),
                             static=True)
                self.frame_of.clear()
            return
        index = self.frame_of.get(topic_name, 0)
        self.frame_of[topic_name] = index + 1
        self.rec.set_time("frame", sequence=index)
        self.rec.set_time("log_time", timestamp=np.datetime64(int(t_ns), "ns"))
        if isinstance(msg, m.RawImage):
            self.rec.log(entity, rr.Image(image_array(msg, topic_name)))
        elif isinstance(msg, m.JointStates):
            self.rec.log(entity, rr.Scalars(joint_vector(msg, topic_name).astype(np.float64)))
        elif isinstance(msg, m.JudgeVerdict):
            self.rec.log(entity, rr.TextLog(f"b_sim={msg.b_sim} b_vp={msg.b_vp} accepted={msg.accepted}: "
                                            f"{msg.feedback}"))
