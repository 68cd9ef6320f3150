"""Log VPTwin episodes into Rerun: real camera, rollout seeds, predictions, actions, joint states, verdicts.

Entity paths are the topic names, as Rerun's own MCAP import names them (`rerun episode.mcap` and
`vptwin view episode.mcap` put the camera at the same `/camera/third_view/image`): images on their image
topics, 14 scalars on `/robot/action` and `/robot/joint_state`, plans, chunks and judge verdicts as text logs on
`/planner/plan`, `/planner/action_chunk` and `/planner/verdict`, metadata as markdown on `/episode/meta`. With
several episodes, each gets its own subtree `/<episode id>/...` (derived logs join their source episode's
subtree), so episodes never overlay.
Timelines: `frame` (index in the episode) and `log_time` (the log's nanosecond timestamps).

The blueprint is built from the topics actually present (or, live, seen so far), and shows nothing else: the real
camera, the seed clips as a grid, the main models' predictions beside the ground truth with the other streams in a
tab of their own, one PSNR plot of every stream, a running trial's candidates (predicted frames and seed clips,
`/planner/candidate/...`) in a grid beside the real camera, the two 14-series plots, the plan log and the verdict
log.

A prediction log shown with its source episode (`source=`) gets the source's real frames, actions and joint
states in the same subtree, on the source's frame indexes, and each prediction stream its per-frame PSNR
against the real frame at the same timestamp (`<prediction image entity>/psnr`, the evaluator's convention),
all of them in the one PSNR plot.

`view` is `vptwin view`: logs (or the live bus) into one recording, saved as .rrd, in a spawned viewer or
streamed to a running one.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from evaluator.streams import find_source
from recorder.signals import graceful_termination
from replay.log import EpisodeLog, expand_logs, open_log
from schemas import messages as m
from schemas import topics
from schemas.artifacts import is_derived
from schemas.codec import decode, image_array, joint_vector
from schemas.records import PredictionProvenance
from vptwin_rt.bench.plan import MAIN_MODELS
from vptwin_rt.bus.session import KEY_ROOT, Inbox, Stamp, open_session, topic_of
from vptwin_rt.errors import SchemaError, VPTwinError

APP_ID = "vptwin"
SERIES_TOPICS = (topics.ACTION.name, topics.JOINT_STATE.name)
TEXT_TOPICS = (topics.PLAN, topics.ACTION_CHUNK, topics.VERDICT)  # shown as text logs


def entity_for(topic_name: str, prefix: str = "") -> str | None:
    """The Rerun entity path of a viewable registry topic (None: not shown)."""
    topic = _classify(topic_name)
    if topic is None or not (topic.schema is m.RawImage or topic_name in SERIES_TOPICS or topic in TEXT_TOPICS):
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
    """The views of one episode from the topics it has, and only those (no empty panel).

    Predictions: the bench's main models (`MAIN_MODELS`, or every stream when none of them is there) in one grid
    beside the ground truth, every other stream (training seeds, ablations) in a tab of its own, and one PSNR
    plot under them with every stream's series. Rollout seeds: a grid beside the real camera (a tab of their
    own when predictions are shown too). At the side: the action and joint-state plots and the verdict log."""
    names = set(topic_names)

    def real() -> list[rrb.Spatial2DView]:
        # A view of its own in each grid: Rerun shows a view once, so one shared between tabs is an empty panel.
        return [rrb.Spatial2DView(origin=prefix + topics.CAMERA.name, name="ground truth")] \
            if topics.CAMERA.name in names else []

    seeds = sorted({k for n in names if (k := topics.seed_of(n)) is not None and n == topics.seed_camera(k).name})
    seed_grid = rrb.Grid(*real(), *(rrb.Spatial2DView(origin=prefix + topics.seed_camera(k).name, name=f"seed {k}")
                                    for k in seeds), name="simulation seeds")
    candidates = _candidate_grid(names, prefix, real())
    predictions = sorted({p for n in names if (p := _prediction_name(n)) and n == topics.prediction_camera(p).name})
    main = [p for p in MAIN_MODELS if p in predictions] or predictions
    others = [p for p in predictions if p not in main]

    def grid(streams: list[str], label: str) -> rrb.Grid:
        views = [*real(), *(rrb.Spatial2DView(origin=prefix + topics.prediction_camera(p).name, name=p)
                            for p in streams)]
        # Rerun's own choice for many views is five narrow columns, whose titles ("vptwin-k1-e0") it cuts short.
        return rrb.Grid(*views, grid_columns=4 if len(views) > 12 else None, name=label)

    if predictions:
        tabs = [grid(main, "main models")] + ([grid(others, "training seeds and ablations")] if others else []) \
            + ([seed_grid] if seeds else []) + ([candidates] if candidates else [])
        cameras = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
        series = [f"+ {prefix}{psnr_entity(p)}" for p in predictions if psnr_entity(p) in names]
        if series:
            cameras = rrb.Vertical(cameras, rrb.TimeSeriesView(origin=prefix or "/", contents=series,
                                                               name="PSNR against the ground truth (dB)"),
                                   row_shares=[3, 1])
    elif seeds and candidates:
        cameras = rrb.Tabs(seed_grid, candidates)
    elif seeds or candidates:
        cameras = seed_grid if seeds else candidates
    else:
        cameras = rrb.Spatial2DView(origin=prefix + topics.CAMERA.name, name="real camera")
    plans = [f"+ {prefix}{t.name}" for t in (topics.PLAN, topics.ACTION_CHUNK) if t.name in names]
    side = [view for shown, view in (
        (topics.ACTION.name in names, rrb.TimeSeriesView(origin=prefix + topics.ACTION.name, name="action")),
        (topics.JOINT_STATE.name in names,
         rrb.TimeSeriesView(origin=prefix + topics.JOINT_STATE.name, name="joint state")),
        (bool(plans), rrb.TextLogView(origin=prefix or "/", contents=plans, name="plans and chunks")),
        (topics.VERDICT.name in names, rrb.TextLogView(origin=prefix + topics.VERDICT.name, name="verdicts")))
        if shown]
    if not side:
        return rrb.Horizontal(cameras, name=name or None)
    return rrb.Horizontal(cameras, rrb.Vertical(*side), column_shares=[3, 2], name=name or None)


def _candidate_grid(names: set[str], prefix: str, real: list) -> rrb.Grid | None:
    """A running trial's candidates (`vptwin plan --bus`): the real camera, the predicted frames and the seed
    clips of the candidate being tried, in one grid; None when the topics hold none of them."""
    seeds = sorted({k for n in names if (k := topics.candidate_seed_of(n)) is not None})
    predicted = [rrb.Spatial2DView(origin=prefix + topics.CANDIDATE_PREDICTION.name, name="candidate predicted")
                 ] if topics.CANDIDATE_PREDICTION.name in names else []
    if not (seeds or predicted):
        return None
    return rrb.Grid(*real, *predicted, *(rrb.Spatial2DView(origin=prefix + topics.candidate_seed_camera(k).name,
                                                           name=f"candidate seed {k}") for k in seeds),
                    name="planning candidates")


def psnr_entity(prediction: str) -> str:
    """Where a prediction stream's per-frame PSNR goes (under its image entity, without the episode prefix)."""
    return topics.prediction_camera(prediction).name + "/psnr"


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


def log_episode(rec: rr.RecordingStream, log: EpisodeLog, prefix: str = "", *, source: EpisodeLog | None = None,
                with_source_channels: bool = True) -> dict[str, int]:
    """Log every viewable channel of one episode under `prefix`; returns rows logged per entity.

    `source`: the episode a prediction log was made from. Its frame times number the frames; its camera,
    actions and joint states are logged too unless `with_source_channels` is False (it is logged on its own);
    each prediction stream gets its PSNR series."""
    meta_md = "\n".join(f"- **{k}**: {v}" for k, v in log.meta.to_strings().items() if v not in ("", "{}"))
    rec.log(prefix + topics.EPISODE_META.name,
            rr.TextDocument(f"# {log.meta.episode_id}\n\n{meta_md}", media_type=rr.MediaType.MARKDOWN), static=True)
    log_series_names(rec, prefix)
    timing = source if source is not None else log
    camera_times = timing.frames()[0] if topics.CAMERA.name in timing.channels else None
    counts: dict[str, int] = {}
    for name in log.topic_names:
        _log_topic(rec, log, name, prefix, camera_times, counts)
    if source is not None:
        if with_source_channels:
            for name in (topics.CAMERA.name, *SERIES_TOPICS):
                if name not in log.channels:
                    _log_topic(rec, source, name, prefix, camera_times, counts)
        for p in log.prediction_names():
            counts[prefix + psnr_entity(p)] = _log_psnr(rec, log, source, p, prefix, camera_times)
    return counts


def _indexes(t_arr: np.ndarray, reference: np.ndarray | None) -> tuple[np.ndarray, list]:
    """(frame index of each time, Rerun time columns): frames are numbered by the episode's camera times."""
    frame_idx = np.searchsorted(reference if reference is not None else t_arr, t_arr)
    return frame_idx, [rr.TimeColumn("frame", sequence=frame_idx),
                       rr.TimeColumn("log_time", timestamp=t_arr.astype("datetime64[ns]"))]


def _log_topic(rec: rr.RecordingStream, log: EpisodeLog, name: str, prefix: str, camera_times: np.ndarray | None,
               counts: dict[str, int]) -> None:
    entity = entity_for(name, prefix)
    if entity is None:
        return
    times, rows = [], []
    for _, t, msg in log.messages([name]):
        times.append(t)
        rows.append(msg)
    if not times:
        return
    t_arr = np.asarray(times, np.int64)
    frame_idx, indexes = _indexes(t_arr, camera_times)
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
    else:  # the planner's records, as text
        for t, fi, r in zip(t_arr, frame_idx, rows):
            rec.set_time("frame", sequence=int(fi))
            rec.set_time("log_time", timestamp=np.datetime64(int(t), "ns"))
            rec.log(entity, _text_log(r))
    counts[entity] = len(rows)


def _log_psnr(rec: rr.RecordingStream, log: EpisodeLog, source: EpisodeLog, name: str, prefix: str,
              camera_times: np.ndarray | None) -> int:
    from evaluator.metrics.pixel import psnr  # lazy: torch

    times, predicted = log.prediction_frames(name)
    real_times, real = source.frames()
    index = np.minimum(np.searchsorted(real_times, times), max(len(real_times) - 1, 0))
    if len(times) == 0 or len(real_times) == 0 or not np.array_equal(real_times[index], times):
        raise SchemaError(f"{log.path}: prediction {name} frames are not at the frame times of its source "
                          f"{source.path}")
    rec.log(prefix + psnr_entity(name), rr.SeriesLines(names=[f"PSNR {name} (dB)"]), static=True)
    rec.send_columns(prefix + psnr_entity(name), indexes=_indexes(times, camera_times)[1],
                     columns=rr.Scalars.columns(scalars=psnr(predicted, real[index])))
    return len(times)


def _text_log(r) -> rr.TextLog:
    """A plan, chunk or verdict as one line of its text log."""
    where = f"substage {r.substage} round {r.round}"
    if isinstance(r, m.SymbolicPlan):
        return rr.TextLog(f"{where}: {' | '.join(r.steps)}" + (f" — {r.rationale}" if r.rationale else ""))
    if isinstance(r, m.ActionChunk):
        return rr.TextLog(f"{where}: chunk of {r.frames} actions ({r.frames / (r.fps or topics.FPS):.2f} s)")
    level = rr.TextLogLevel.INFO if r.accepted else rr.TextLogLevel.WARN
    return rr.TextLog(f"{where}: b_sim={r.b_sim} b_vp={r.b_vp} accepted={r.accepted} [{r.backend_id}] — "
                      f"{r.feedback}", level=level)


class LiveView:
    """Logs bus samples into Rerun as they arrive (`vptwin view --bus`); the blueprint follows the topics seen,
    so seed, prediction and candidate views appear when their first frame does. Timelines: `log_time` (each
    sample's stamp, its publisher's clock), `frame` (the sample's index on its topic) and `received` (the viewer's
    wall clock on arrival: the order the bus carried them, whatever clock each publisher keeps)."""

    def __init__(self, rec: rr.RecordingStream, send_blueprint: Callable[[rrb.Blueprint], None] | None = None) -> None:
        self.rec = rec
        rec.set_log_time_enabled(False)  # `log_time` is each sample's stamp, not the viewer's clock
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
        self.rec.set_time("received", timestamp=np.datetime64(time.time_ns(), "ns"))
        if isinstance(msg, m.RawImage):
            self.rec.log(entity, rr.Image(image_array(msg, topic_name)))
        elif isinstance(msg, m.JointStates):
            self.rec.log(entity, rr.Scalars(joint_vector(msg, topic_name).astype(np.float64)))
        else:
            self.rec.log(entity, _text_log(msg))

    def show(self, session_name: str, sample) -> None:
        """One bus sample of session `session_name`, at its stamp's time."""
        name = topic_of(session_name, str(sample.key_expr))
        try:
            topic = topics.classify(name)
            if topic is None:
                return
            msg = decode(topic.schema_name, sample.payload.to_bytes(), name)
            self.on_sample(name, Stamp.from_sample(sample).t_ns, msg)
        except (ValueError, SchemaError) as exc:  # one bad sample must not end a live view
            print(f"skipped {name}: {exc}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------------------------
# `vptwin view`: logs or the live bus into one recording
# ---------------------------------------------------------------------------------------------------------------
def view(paths: Sequence[Path], *, save: Path | None = None, spawn: bool = False, connect: str | None = None,
         bus: str | None = None, session: str = "default", duration: float | None = None,
         sources: Iterable[Path] = (), on_log: Callable[[Path, dict[str, int]], None] | None = None) -> None:
    """Show the logs at `paths`, then the live bus at endpoint `bus` (session `session`, for `duration` seconds
    or until interrupted), in one recording: written to the .rrd file `save`, in a spawned viewer (`spawn`) or
    streamed to the viewer at `connect`. A prediction log without real frames is shown with its source episode
    (given too, at its recorded path, or found under the `sources` folders); `on_log(path, rows per entity)`
    after each log."""
    rec = rr.RecordingStream(APP_ID, recording_id=save.stem if save else None)
    rec.set_log_time_enabled(False)  # `log_time` is the logs' own time, not the wall clock's at logging
    logs = [open_log(p) for p in paths]
    found = _prediction_sources(logs, list(sources))
    # One log: entity paths exactly as Rerun's MCAP import names them. Several: one subtree per episode
    # (derived logs join the subtree of the episode they come from), so episodes never overlay.
    prefixes = [episode_prefix(log.meta.source_episode or log.meta.episode_id) if len(logs) > 1 else ""
                for log in logs]
    bp = blueprint(recording_topics(logs, prefixes, found)) if logs else None
    if save:
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(save, default_blueprint=bp)
    elif spawn:
        rec.spawn(default_blueprint=bp)
    else:
        rec.connect_grpc(connect, default_blueprint=bp)
    given = {log.path.resolve() for log in logs}
    shown: set[tuple[str, Path]] = set()  # (prefix, source) whose channels are already in the recording
    for log, prefix in zip(logs, prefixes):
        source_path = found.get(log.path)
        if source_path is None:
            counts = log_episode(rec, log, prefix)
        else:
            key = (prefix, source_path.resolve())
            with open_log(source_path) as source:
                counts = log_episode(rec, log, prefix, source=source,
                                     with_source_channels=key[1] not in given and key not in shown)
            shown.add(key)
        if on_log is not None:
            on_log(log.path, counts)
        log.close()
    if bus is not None:
        _view_bus(rec, bus, session, duration)
    rec.flush()
    rec.disconnect()


def recording_topics(logs: Sequence[EpisodeLog], prefixes: Sequence[str], found: dict[Path, Path]
                     ) -> dict[str, set[str]]:
    """prefix -> the topic names (and PSNR entities) the recording will hold under it: what the blueprint shows.
    A prediction log shown with its source gets the source's camera and series only where the source has them
    (a rollout bank has no joint states: no joint-state plot)."""
    episodes: dict[str, set[str]] = {}
    for log, prefix in zip(logs, prefixes):
        names = episodes.setdefault(prefix, set())
        names.update(log.topic_names)
        if log.path in found:
            with open_log(found[log.path]) as source:
                names.update(n for n in (topics.CAMERA.name, *SERIES_TOPICS) if n in source.channels)
            names.update(psnr_entity(p) for p in log.prediction_names())
    return episodes


def _prediction_sources(logs, source_dirs: list[Path]) -> dict[Path, Path]:
    """prediction log path -> its source episode log (the recorded path when unchanged, else one given on the
    command line or found under --sources by episode id), for every prediction log without real frames."""
    wanted = [log for log in logs if log.prediction_names() and topics.CAMERA.name not in log.channels]
    if not wanted:
        return {}
    for d in source_dirs:
        if not d.is_dir():
            raise VPTwinError(f"--sources {d}: not a directory")
    episodes: dict[str, Path] = {}
    for log in logs:
        if topics.CAMERA.name in log.channels and not is_derived(log.path):
            episodes.setdefault(log.meta.episode_id, log.path)
    for path in expand_logs(source_dirs):
        if is_derived(path):
            continue
        with open_log(path) as episode:
            episodes.setdefault(episode.meta.episode_id, path)
    hint = "pass --sources DIR with the folder that holds it now"
    return {log.path: find_source(log.path, PredictionProvenance.from_provenance(log.meta.provenance),
                                  log.prediction_info(log.prediction_names()[0]), episodes, hint) for log in wanted}


def _view_bus(rec: rr.RecordingStream, endpoint: str, session_name: str, duration: float | None) -> None:
    live = LiveView(rec)
    started = time.monotonic()
    with graceful_termination(), open_session(connect=[endpoint]) as session:
        # Newest samples win when the viewer falls behind: a live view must never slow the bus down.
        with Inbox(session, f"{KEY_ROOT}/{session_name}/**", 256, drop_oldest=True) as inbox:
            try:
                while True:
                    left = None if duration is None else duration - (time.monotonic() - started)
                    if left is not None and left <= 0:
                        break
                    sample = inbox.get(timeout=left)
                    if sample is not None:
                        live.show(session_name, sample)
            except KeyboardInterrupt:
                pass
