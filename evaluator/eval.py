"""`vptwin eval`: score prediction logs against their source episodes and planning-trial logs, into DuckDB.

Inputs are any mix of prediction logs (written by `vptwin replay`), planning-trial logs (`TrialOutcome`
records) and episode logs (used to find a prediction's source when its recorded path moved). Per prediction
stream: per-frame MSE / PSNR / SSIM / UIQI (+ LPIPS when its weights are on disk) against the real frames at
the same timestamps (the conditioning frames are never in a prediction log, so they never enter a score),
per-episode means over the full rollout and its first 30 predicted frames, and per pooled group (family,
setting, model, context k, start, eval seed, context pool) FID over frames and FVD over 16-frame clips with
their N, as the paper's Appendix "FID and FVD Evaluation Protocol". Critic scores per (planner, family,
setting) from all trials in the DB, as Appendix "Critic agreement".

Idempotent: rows are keyed by the prediction log (path, name) and replaced when the log's sha256 changes;
an unchanged log is not rescored (unless `force`); pooled groups and critic scores are recomputed from
every row in the DB that belongs to them, so the same inputs always give the same rows. Skipped metrics are
NULL values with status 'skipped' and the reason, never zeros. Tables: docs/evaluation.md.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import sys
import uuid
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluator.critic import critic_scores
from evaluator.metrics import (
    FeatureCache,
    I3DFeatures,
    InceptionFeatures,
    LpipsScorer,
    SmallSampleWarning,
    WeightsConfig,
    episode_scores,
    frame_scores,
    plan_metrics,
    pooled_fid,
    pooled_fvd,
)
from evaluator.metrics.availability import PIXEL_METRICS
from evaluator.metrics.frechet import PooledScore
from evaluator.sql import connect
from replay.log import expand_logs, open_log
from replay.runner import file_sha256
from schemas import topics
from vptwin_rt.errors import VPTwinError

DEFAULT_SIZE = 128  # the paper evaluates at 128 x 128
PREFIX_FRAMES = 30  # the failure ablation's "30 frames" horizon
HORIZONS = ("full", f"prefix{PREFIX_FRAMES}")

SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS predictions (
    pred_path VARCHAR, name VARCHAR, pred_sha256 VARCHAR, model VARCHAR, model_id VARCHAR,
    checkpoint_hash VARCHAR, predictor_spec VARCHAR, episode_id VARCHAR, family VARCHAR, setting VARCHAR,
    split VARCHAR, outcome VARCHAR, failure_mode VARCHAR, start_mode VARCHAR, start_frame INTEGER,
    n_context INTEGER, context_k INTEGER, context_seeds VARCHAR, context_label VARCHAR, eval_seed INTEGER,
    uses_seeds BOOLEAN, source_path VARCHAR, source_sha256 VARCHAR, rollouts_path VARCHAR,
    n_source_frames INTEGER, n_predicted INTEGER, eval_size INTEGER, lpips_status VARCHAR, lpips_reason VARCHAR,
    PRIMARY KEY (pred_path, name));
CREATE TABLE IF NOT EXISTS frame_metrics (
    pred_path VARCHAR, name VARCHAR, frame_index INTEGER, step INTEGER, t_ns BIGINT, progress DOUBLE,
    mse DOUBLE, psnr DOUBLE, ssim DOUBLE, uiqi DOUBLE, lpips DOUBLE,
    PRIMARY KEY (pred_path, name, frame_index));
CREATE TABLE IF NOT EXISTS episode_metrics (
    pred_path VARCHAR, name VARCHAR, horizon VARCHAR, episode_id VARCHAR, family VARCHAR, setting VARCHAR,
    model VARCHAR, context_k INTEGER, start_mode VARCHAR, eval_seed INTEGER, context_label VARCHAR,
    n_frames INTEGER, n_conditioning INTEGER, mse DOUBLE, psnr DOUBLE, ssim DOUBLE, uiqi DOUBLE, lpips DOUBLE,
    n_psnr_capped INTEGER, PRIMARY KEY (pred_path, name, horizon));
CREATE TABLE IF NOT EXISTS pooled_metrics (
    family VARCHAR, setting VARCHAR, model VARCHAR, name VARCHAR, context_k INTEGER, start_mode VARCHAR,
    eval_seed INTEGER, context_label VARCHAR, metric VARCHAR, status VARCHAR, value DOUBLE, n_real INTEGER,
    n_fake INTEGER, unit VARCHAR, feature_dim INTEGER, n_episodes INTEGER, notes VARCHAR[], protocol VARCHAR,
    inputs_sha256 VARCHAR,
    PRIMARY KEY (family, setting, name, context_k, start_mode, eval_seed, context_label, metric));
-- databases written before the column existed: their pooled rows count as stale (NULL never matches)
ALTER TABLE pooled_metrics ADD COLUMN IF NOT EXISTS inputs_sha256 VARCHAR;
CREATE TABLE IF NOT EXISTS critic_trials (
    trial_path VARCHAR, trial_id VARCHAR, planner VARCHAR, family VARCHAR, setting VARCHAR, episode_id VARCHAR,
    accepted BOOLEAN, executed_success BOOLEAN, rounds INTEGER, failure_mode VARCHAR, t_ns BIGINT,
    trial_sha256 VARCHAR, PRIMARY KEY (trial_path, trial_id));
CREATE TABLE IF NOT EXISTS critic_scores (
    planner VARCHAR, family VARCHAR, setting VARCHAR, n_trials INTEGER, tp INTEGER, fp INTEGER, tn INTEGER,
    fn INTEGER, "precision" DOUBLE, recall DOUBLE, f1 DOUBLE, acceptance_rate DOUBLE, success_rate DOUBLE,
    PRIMARY KEY (planner, family, setting));
CREATE TABLE IF NOT EXISTS eval_runs (
    run_id VARCHAR PRIMARY KEY, started_at TIMESTAMP, finished_at TIMESTAMP, inputs VARCHAR[],
    metrics_run VARCHAR[], metrics_skipped JSON, eval_size INTEGER, n_scored INTEGER, n_unchanged INTEGER,
    n_trial_logs INTEGER, n_pooled_groups INTEGER, warnings VARCHAR[]);
"""
TABLES = ("predictions", "frame_metrics", "episode_metrics", "pooled_metrics", "critic_trials", "critic_scores",
          "eval_runs")
GROUP_COLUMNS = ("family", "setting", "model", "name", "context_k", "start_mode", "eval_seed", "context_label")
# The columns each writer fills, in the order its rows hold them (inserts name them; see _insert).
PREDICTION_COLUMNS = (
    "pred_path", "name", "pred_sha256", "model", "model_id", "checkpoint_hash", "predictor_spec", "episode_id",
    "family", "setting", "split", "outcome", "failure_mode", "start_mode", "start_frame", "n_context", "context_k",
    "context_seeds", "context_label", "eval_seed", "uses_seeds", "source_path", "source_sha256", "rollouts_path",
    "n_source_frames", "n_predicted", "eval_size", "lpips_status", "lpips_reason")
FRAME_COLUMNS = ("pred_path", "name", "frame_index", "step", "t_ns", "progress", "mse", "psnr", "ssim", "uiqi",
                 "lpips")
EPISODE_COLUMNS = ("pred_path", "name", "horizon", "episode_id", "family", "setting", "model", "context_k",
                   "start_mode", "eval_seed", "context_label", "n_frames", "n_conditioning", "mse", "psnr", "ssim",
                   "uiqi", "lpips", "n_psnr_capped")
POOLED_COLUMNS = (*GROUP_COLUMNS, "metric", "status", "value", "n_real", "n_fake", "unit", "feature_dim",
                  "n_episodes", "notes", "protocol", "inputs_sha256")
TRIAL_COLUMNS = ("trial_path", "trial_id", "planner", "family", "setting", "episode_id", "accepted",
                 "executed_success", "rounds", "failure_mode", "t_ns", "trial_sha256")
CRITIC_COLUMNS = ("planner", "family", "setting", "n_trials", "tp", "fp", "tn", "fn", "precision", "recall", "f1",
                  "acceptance_rate", "success_rate")
RUN_COLUMNS = ("run_id", "started_at", "finished_at", "inputs", "metrics_run", "metrics_skipped", "eval_size",
               "n_scored", "n_unchanged", "n_trial_logs", "n_pooled_groups", "warnings")


@dataclass
class EvalConfig:
    db: Path
    weights: WeightsConfig = field(default_factory=WeightsConfig)
    skip_unavailable: bool = False
    fid_fvd: bool = True
    size: int = DEFAULT_SIZE  # frames are resized to size x size when they differ; 0 keeps the native size
    force: bool = False  # rescore unchanged prediction logs too
    cache_dir: Path | None = None  # real-data network features (default: <db>.features/)
    progress: bool = True


@dataclass
class EvalReport:
    run_id: str
    scored: list[str] = field(default_factory=list)
    unchanged: list[str] = field(default_factory=list)
    trial_logs: list[str] = field(default_factory=list)
    pooled_groups: int = 0
    skipped_metrics: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def summary_line(self) -> str:
        skipped = f"; skipped {', '.join(self.skipped_metrics)}" if self.skipped_metrics else ""
        return (f"scored {len(self.scored)} prediction stream(s), {len(self.unchanged)} unchanged, "
                f"{self.pooled_groups} pooled group(s), {len(self.trial_logs)} trial log(s){skipped}")

    def to_json(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "scored": self.scored, "unchanged": self.unchanged,
                "trial_logs": self.trial_logs, "pooled_groups": self.pooled_groups,
                "skipped_metrics": self.skipped_metrics, "warnings": self.warnings}


@dataclass
class Stream:
    """One prediction stream of one log, with its source resolved (frames loaded on demand)."""

    pred_path: Path
    name: str
    row: dict[str, Any]  # the `predictions` row
    times: np.ndarray | None = None  # frame index in the source episode of each predicted frame
    t_ns: np.ndarray | None = None
    pred: np.ndarray | None = None
    real: np.ndarray | None = None


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 (N, H, W, 3) -> (N, size, size, 3), bilinear with antialiasing; unchanged when already that size."""
    if size <= 0 or frames.shape[1:3] == (size, size):
        return frames
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).to(torch.float32)
    y = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return y.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()


# -- reading inputs ----------------------------------------------------------------------------------------
def _classify_inputs(paths: Iterable[str | os.PathLike]) -> tuple[list[tuple[Path, str]], list[Path],
                                                                   dict[str, Path]]:
    """(prediction streams, trial logs, episode_id -> episode log) among the given logs."""
    streams, trials, episodes = [], [], {}
    for path in expand_logs(paths):
        with open_log(path) as log:
            names = log.prediction_names()
            for name in names:
                streams.append((path, name))
            if topics.TRIAL_OUTCOME.name in log.channels:
                trials.append(path)
            if not names and topics.CAMERA.name in log.channels:
                episodes.setdefault(log.meta.episode_id, path)
    return streams, trials, episodes


def _stream_row(path: Path, name: str, episodes: dict[str, Path], size: int) -> dict[str, Any]:
    with open_log(path) as log:
        meta, info = log.meta, log.prediction_info(name)
        n_predicted = log.message_count(topics.prediction_camera(name).name)
    options = dict(info.options)
    source = _find_source(path, meta.provenance, info, episodes)
    with open_log(source) as src:
        n_source = src.message_count(topics.CAMERA.name)
    return {
        "pred_path": str(path.resolve()), "name": name, "pred_sha256": file_sha256(path),
        "model": options.get("model_group") or name, "model_id": info.model_id,
        "checkpoint_hash": info.checkpoint_hash, "predictor_spec": info.predictor_spec,
        "episode_id": info.source_episode or meta.source_episode, "family": meta.family,
        "setting": options.get("setting", meta.setting) or meta.setting, "split": meta.split,
        "outcome": meta.outcome, "failure_mode": meta.failure_mode, "start_mode": options.get("start", "first"),
        "start_frame": int(info.start_frame), "n_context": int(options.get("n_context", 1)),
        "context_k": int(info.context_k), "context_seeds": options.get("context_seeds", ""),
        "context_label": options.get("context_label", ""), "eval_seed": int(options.get("eval_seed", 0)),
        "uses_seeds": options.get("uses_seeds", "false") == "true", "source_path": str(source.resolve()),
        "source_sha256": info.source_sha256, "rollouts_path": meta.provenance.get("rollouts.path", ""),
        "n_source_frames": n_source, "n_predicted": n_predicted, "eval_size": size,
        "lpips_status": "", "lpips_reason": "",
    }


def _find_source(path: Path, provenance: dict[str, str], info, episodes: dict[str, Path]) -> Path:
    """The log holding the real frames: the recorded path if its content is unchanged, else a given log."""
    recorded = provenance.get("source.path", "")
    candidates = ([Path(recorded)] if recorded else []) + (
        [episodes[info.source_episode]] if info.source_episode in episodes else [])
    for candidate in candidates:
        if candidate.is_file() and (not info.source_sha256 or file_sha256(candidate) == info.source_sha256):
            return candidate
    where = recorded or "(no recorded path)"
    raise VPTwinError(f"{path}: source episode {info.source_episode!r} not found unchanged at {where}; pass its "
                      "log to `vptwin eval` too (its sha256 must match the one recorded at replay)")


def _load_frames(stream: Stream, size: int) -> None:
    if stream.pred is not None:
        return
    with open_log(stream.pred_path) as log:
        times, pred = log.prediction_frames(stream.name)
    with open_log(stream.row["source_path"]) as src:
        real_times, real = src.frames()
    index = np.searchsorted(real_times, times)
    index = np.clip(index, 0, len(real_times) - 1)
    if len(times) == 0 or not np.array_equal(real_times[index], times):
        raise VPTwinError(f"{stream.pred_path}: predicted frames are not at the source episode's frame times "
                          f"({stream.row['source_path']})")
    stream.times, stream.t_ns = index.astype(np.int64), np.asarray(times, np.int64)
    stream.pred, stream.real = resize_frames(pred, size), resize_frames(real[index], size)


# -- scoring -----------------------------------------------------------------------------------------------
def _score_stream(stream: Stream, lpips: LpipsScorer | None, lpips_skip: str) -> tuple[list[tuple], list[tuple]]:
    """(frame_metrics rows, episode_metrics rows) of one stream."""
    row = stream.row
    scores = frame_scores(stream.pred, stream.real)
    lpips_values = lpips(stream.pred, stream.real) if lpips is not None else None
    row["lpips_status"], row["lpips_reason"] = ("ok", "") if lpips is not None else ("skipped", lpips_skip)
    n_total = max(row["n_source_frames"] - 1, 1)
    frames = []
    for i, frame_index in enumerate(stream.times):
        frames.append((row["pred_path"], row["name"], int(frame_index), i + 1,
                       int(stream.t_ns[i]), float(frame_index) / n_total, float(scores.mse[i]), float(scores.psnr[i]),
                       float(scores.ssim[i]), float(scores.uiqi[i]),
                       None if lpips_values is None else float(lpips_values[i])))
    episodes = []
    for horizon in HORIZONS:
        count = len(scores) if horizon == "full" else min(PREFIX_FRAMES, len(scores))
        part = type(scores)(scores.mse[:count], scores.psnr[:count], scores.ssim[:count], scores.uiqi[:count])
        summary = episode_scores(part, 0)
        episodes.append((
            row["pred_path"], row["name"], horizon, row["episode_id"], row["family"], row["setting"], row["model"],
            row["context_k"], row["start_mode"], row["eval_seed"], row["context_label"], summary.n_frames,
            row["n_context"], summary.mse, summary.psnr, summary.ssim, summary.uiqi,
            None if lpips_values is None else float(np.mean(lpips_values[:count])), summary.n_psnr_capped,
        ))
    return frames, episodes


def _group_key(row: dict[str, Any]) -> tuple:
    return tuple(row[c] for c in GROUP_COLUMNS)


def _pooled_rows(key: tuple, streams: list[Stream], extractors: dict[str, Any], skipped: dict[str, str],
                 cache: FeatureCache, report: EvalReport) -> list[tuple]:
    rows = []
    real = [s.real for s in streams]
    fake = [s.pred for s in streams]
    for metric, unit, dim, pool in (("fid", "frames", 2048, pooled_fid), ("fvd", "clips", 400, pooled_fvd)):
        if metric not in extractors:
            reason = skipped.get(metric, "not requested")
            score = PooledScore.skipped(metric, reason, unit=unit, feature_dim=dim)
        else:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", SmallSampleWarning)
                try:
                    score = pool(real, fake, extractors[metric], real_cache=cache)
                except VPTwinError as exc:  # too few samples for a Gaussian fit (e.g. episodes < 16 frames)
                    score = PooledScore.skipped(metric, f"not computable: {exc}", unit=unit, feature_dim=dim)
            for w in caught:
                if issubclass(w.category, SmallSampleWarning):
                    group = "/".join(str(v) for v in key[:4])
                    report.warnings.append(f"{group}: {w.message}")
        rows.append((*key, metric, score.status, score.value, score.n_real, score.n_fake, score.unit,
                     score.feature_dim, len(streams), list(score.notes), score.protocol))
    return rows


def _trial_rows(path: Path) -> list[tuple]:
    sha = file_sha256(path)
    with open_log(path) as log:
        meta = log.meta
        outcomes = log.trial_outcomes()
    return [(str(path.resolve()), msg.trial_id, msg.planner, meta.family, meta.setting,
             meta.source_episode or meta.episode_id, bool(msg.accepted), bool(msg.executed_success),
             int(msg.rounds), msg.failure_mode, int(t_ns), sha) for t_ns, msg in outcomes]


# -- the run -----------------------------------------------------------------------------------------------
def ensure_tables(con) -> None:
    con.execute(SCHEMA_SQL)


def evaluate(paths: Iterable[str | os.PathLike], config: EvalConfig) -> EvalReport:
    """Score every prediction stream and trial log among `paths` into `config.db` (see module doc)."""
    from tqdm import tqdm

    paths = list(paths)
    started = dt.datetime.now(dt.UTC).replace(tzinfo=None)
    report = EvalReport(run_id=uuid.uuid4().hex)
    stream_keys, trial_logs, episodes = _classify_inputs(paths)
    if not stream_keys and not trial_logs:
        raise VPTwinError(f"no prediction or planning-trial logs in {' '.join(map(str, paths))}")

    requested = list(PIXEL_METRICS) + ["lpips"] + (["fid", "fvd"] if config.fid_fvd else [])
    plan = plan_metrics(requested, config.weights, skip_unavailable=config.skip_unavailable) if stream_keys else None
    skipped = {s.metric: s.reason for s in plan.skipped} if plan else {}
    if not config.fid_fvd:
        skipped.update({m: "not requested (--no-fid-fvd)" for m in ("fid", "fvd")})
    report.skipped_metrics = dict(skipped)
    lpips = LpipsScorer(config.weights) if plan and "lpips" in plan.run else None

    con = connect(config.db, read_only=False)
    try:
        ensure_tables(con)
        rows = [_stream_row(p, n, episodes, config.size) for p, n in stream_keys]
        known = {(r[0], r[1]): r[2:] for r in con.execute(
            "SELECT pred_path, name, pred_sha256, eval_size, lpips_status FROM predictions").fetchall()}
        lpips_status = "ok" if lpips is not None else "skipped"
        streams: dict[tuple[str, str], Stream] = {}
        to_score = []
        for row in rows:
            key = (row["pred_path"], row["name"])
            stream = Stream(Path(row["pred_path"]), row["name"], row)
            streams[key] = stream
            if not config.force and known.get(key) == (row["pred_sha256"], config.size, lpips_status):
                report.unchanged.append(f"{row['pred_path']}#{row['name']}")
            else:
                to_score.append(stream)
        frame_rows, episode_rows = [], []
        for stream in tqdm(to_score, desc="eval pixel metrics", unit="stream", disable=not config.progress):
            _load_frames(stream, config.size)
            f_rows, e_rows = _score_stream(stream, lpips, skipped.get("lpips", ""))
            frame_rows += f_rows
            episode_rows += e_rows
            report.scored.append(f"{stream.row['pred_path']}#{stream.name}")

        # One transaction for the whole run: a failure anywhere (pooling included) leaves the DB as it was.
        con.begin()
        try:
            _write_run(con, paths, started, to_score, streams, frame_rows, episode_rows, trial_logs, skipped, plan,
                       config, report)
            con.commit()
        except BaseException:
            con.rollback()
            raise
    finally:
        con.close()
    for message in report.warnings:
        print(f"warning: {message}", file=sys.stderr)
    return report


def _write_run(con, paths: list, started: dt.datetime, to_score: list[Stream], streams: dict[tuple[str, str], Stream],
               frame_rows: list[tuple], episode_rows: list[tuple], trial_logs: list[Path], skipped: dict[str, str],
               plan, config: EvalConfig, report: EvalReport) -> None:
    """Every write of one run (the caller holds the transaction)."""
    where = " AND ".join(c + " = ?" for c in GROUP_COLUMNS)
    # Groups a rescored stream leaves (its options changed) lose a member: they are inputs that changed too.
    pooled_keys = {_group_key(s.row) for s in to_score}
    for stream in to_score:
        key = [stream.row["pred_path"], stream.name]
        pooled_keys |= set(con.execute(f"SELECT {', '.join(GROUP_COLUMNS)} FROM predictions "
                                       "WHERE pred_path = ? AND name = ?", key).fetchall())
        for table in ("predictions", "frame_metrics", "episode_metrics"):
            con.execute(f"DELETE FROM {table} WHERE pred_path = ? AND name = ?", key)
    _insert(con, "predictions", PREDICTION_COLUMNS,
            [tuple(s.row[c] for c in PREDICTION_COLUMNS) for s in to_score])
    _insert(con, "frame_metrics", FRAME_COLUMNS, frame_rows)
    _insert(con, "episode_metrics", EPISODE_COLUMNS, episode_rows)

    # Any group of the given streams whose members differ from the ones its pooled rows were computed from.
    for key in {_group_key(s.row) for s in streams.values()}:
        stored = con.execute(f"SELECT DISTINCT inputs_sha256 FROM pooled_metrics WHERE {where}", list(key)).fetchall()
        if stored != [(_group_inputs(con, key),)]:
            pooled_keys.add(key)
    pooled_rows = _pool(con, sorted(pooled_keys, key=str), streams, skipped, plan, config, report)
    for key in pooled_keys:
        con.execute(f"DELETE FROM pooled_metrics WHERE {where}", list(key))
    _insert(con, "pooled_metrics", POOLED_COLUMNS, pooled_rows)

    for path in trial_logs:
        con.execute("DELETE FROM critic_trials WHERE trial_path = ?", [str(path.resolve())])
        _insert(con, "critic_trials", TRIAL_COLUMNS, _trial_rows(path))
        report.trial_logs.append(str(path))
    _refresh_critic_scores(con)
    finished = dt.datetime.now(dt.UTC).replace(tzinfo=None)
    _insert(con, "eval_runs", RUN_COLUMNS, [(
        report.run_id, started, finished, [str(p) for p in paths], list(plan.run) if plan else [],
        json.dumps(skipped, sort_keys=True), config.size, len(report.scored), len(report.unchanged),
        len(trial_logs), report.pooled_groups, report.warnings)])


def _group_inputs(con, key: tuple) -> str:
    """sha256 of what a pooled group is computed from: its members, their content and the evaluation size."""
    where = " AND ".join(c + " = ?" for c in GROUP_COLUMNS)
    members = con.execute(f"SELECT pred_path, name, pred_sha256, eval_size FROM predictions WHERE {where} "
                          "ORDER BY pred_path, name", list(key)).fetchall()
    return hashlib.sha256(json.dumps(members).encode()).hexdigest()


def _pool(con, keys: list[tuple], streams: dict[tuple[str, str], Stream], skipped: dict[str, str], plan,
          config: EvalConfig, report: EvalReport) -> list[tuple]:
    if not keys:
        return []
    extractors: dict[str, Any] = {}
    if plan is not None and "fid" in plan.run:
        extractors["fid"] = InceptionFeatures(config.weights, progress=config.progress)
    if plan is not None and "fvd" in plan.run:
        extractors["fvd"] = I3DFeatures(config.weights, progress=config.progress)
    cache = FeatureCache(config.cache_dir or Path(str(config.db) + ".features"))
    rows = []
    where = " AND ".join(c + " = ?" for c in GROUP_COLUMNS)
    for key in keys:
        members = []
        for path, name in con.execute(f"SELECT pred_path, name FROM predictions WHERE {where} ORDER BY pred_path, "
                                      "name", list(key)).fetchall():
            stream = streams.get((path, name))
            if stream is None:  # scored in an earlier run: its row tells where its frames are
                row = dict(zip(_columns(con, "predictions"), con.execute(
                    "SELECT * FROM predictions WHERE pred_path = ? AND name = ?", [path, name]).fetchone()))
                stream = Stream(Path(path), name, row)
            if extractors:
                _load_frames(stream, config.size)
            members.append(stream)
        if members:  # a group without members keeps no pooled rows
            inputs = _group_inputs(con, key)
            rows += [(*r, inputs) for r in _pooled_rows(key, members, extractors, skipped, cache, report)]
            report.pooled_groups += 1
    return rows


def _columns(con, table: str) -> list[str]:
    return [r[0] for r in con.execute(f"DESCRIBE {table}").fetchall()]


def _refresh_critic_scores(con) -> None:
    con.execute("DELETE FROM critic_scores")
    groups = con.execute("SELECT planner, family, setting, list(accepted ORDER BY trial_path, trial_id), "
                         "list(executed_success ORDER BY trial_path, trial_id) FROM critic_trials "
                         "GROUP BY ALL ORDER BY ALL").fetchall()
    rows = []
    for planner, family, setting, accepted, success in groups:
        s = critic_scores(list(zip(accepted, success)))
        rows.append((planner, family, setting, s.n_trials, s.tp, s.fp, s.tn, s.fn, s.precision, s.recall, s.f1,
                     s.acceptance_rate, s.success_rate))
    _insert(con, "critic_scores", CRITIC_COLUMNS, rows)


def _insert(con, table: str, columns: tuple[str, ...], rows: list[tuple]) -> None:
    """Append rows whose values are in the order of `columns` (named, never the table's column order)."""
    if not rows:
        return
    if any(len(r) != len(columns) for r in rows):
        raise ValueError(f"{table}: rows do not match the {len(columns)} columns {columns}")
    appender = con.appender(table, columns=list(columns))  # ~100x faster than executemany for per-frame rows
    appender.append_rows([tuple(r) for r in rows])
    appender.flush()
