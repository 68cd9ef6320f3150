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
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evaluator import schema as D
from evaluator import scoring
from evaluator import streams as S
from evaluator.critic import refresh_critic_scores
from evaluator.metrics import FeatureCache, I3DFeatures, InceptionFeatures, LpipsScorer, WeightsConfig, plan_metrics
from evaluator.metrics.availability import PIXEL_METRICS
from evaluator.sql import connect
from schemas.tables import CRITIC_TRIALS, EPISODE_METRICS, EVAL_RUNS, FRAME_METRICS, POOLED_METRICS, PREDICTIONS
from vptwin_rt.device import resolve_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.progress import progress_bar
from vptwin_rt.scaleout import run_jobs

DEFAULT_SIZE = 128  # the paper evaluates at 128 x 128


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
    ray: str | None = None  # score the streams as Ray tasks (an address or scaleout.LOCAL_RAY)
    device: str = "cpu"  # where the LPIPS, FID and FVD networks run (`vptwin_rt.device`'s names)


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


# -- the run -----------------------------------------------------------------------------------------------
def _scored(to_score: list[S.Stream], lpips: LpipsScorer | None, lpips_skip: str, config: EvalConfig):
    """(stream, frame rows, episode rows) of every stream, in order: here, or one Ray task per stream (which
    builds its own LPIPS network from the same weights and sends back rows, not frames)."""
    if config.ray is None:
        for stream in to_score:
            S.load_frames(stream, config.size)
            yield stream, *scoring.score_stream(stream, lpips, lpips_skip)
        return
    import torch  # lazy: only the Ray path asks torch for its thread count

    jobs = [(stream, config.size, config.weights if lpips is not None else None, lpips_skip, config.device)
            for stream in to_score]
    for stream, (row, f_rows, e_rows) in zip(to_score, run_jobs(scoring.score_stream_job, jobs, ray=config.ray,
                                                                 threads=torch.get_num_threads()), strict=True):
        stream.row = row
        yield stream, f_rows, e_rows


def evaluate(paths: Iterable[str | os.PathLike], config: EvalConfig) -> EvalReport:
    """Score every prediction stream and trial log among `paths` into `config.db` (see module doc)."""
    paths = list(paths)
    started = dt.datetime.now(dt.UTC).replace(tzinfo=None)
    report = EvalReport(run_id=uuid.uuid4().hex)
    stream_keys, trial_logs, episodes = S.classify_inputs(paths)
    if not stream_keys and not trial_logs:
        raise VPTwinError(f"no prediction or planning-trial logs in {' '.join(map(str, paths))}")

    requested = list(PIXEL_METRICS) + ["lpips"] + (["fid", "fvd"] if config.fid_fvd else [])
    plan = plan_metrics(requested, config.weights, skip_unavailable=config.skip_unavailable) if stream_keys else None
    skipped = {s.metric: s.reason for s in plan.skipped} if plan else {}
    if not config.fid_fvd:
        skipped.update({m: "not requested (--no-fid-fvd)" for m in ("fid", "fvd")})
    report.skipped_metrics = dict(skipped)
    device = resolve_device(config.device)
    lpips = LpipsScorer(config.weights, device=device) if plan and "lpips" in plan.run else None

    con = connect(config.db, read_only=False)
    try:
        D.ensure_tables(con)
        rows = [S.stream_row(p, n, episodes, config.size) for p, n in stream_keys]
        known = {(r[0], r[1]): r[2:] for r in con.execute(
            "SELECT pred_path, name, pred_sha256, eval_size, lpips_status FROM predictions").fetchall()}
        lpips_status = "ok" if lpips is not None else "skipped"
        streams: dict[tuple[str, str], S.Stream] = {}
        to_score = []
        for row in rows:
            key = (row["pred_path"], row["name"])
            stream = S.Stream(Path(row["pred_path"]), row["name"], row)
            streams[key] = stream
            if not config.force and known.get(key) == (row["pred_sha256"], config.size, lpips_status):
                report.unchanged.append(f"{row['pred_path']}#{row['name']}")
            else:
                to_score.append(stream)
        frame_rows, episode_rows = [], []
        for stream, f_rows, e_rows in progress_bar(_scored(to_score, lpips, skipped.get("lpips", ""), config),
                                                   total=len(to_score), desc="eval pixel metrics", unit="stream",
                                                   disable=not config.progress):
            frame_rows += f_rows
            episode_rows += e_rows
            report.scored.append(f"{stream.row['pred_path']}#{stream.name}")

        # One transaction for the whole run: a failure anywhere (pooling included) leaves the DB as it was.
        con.begin()
        try:
            _write_run(con, paths, started, to_score, streams, frame_rows, episode_rows, trial_logs, skipped, plan,
                       config, report, device)
            con.commit()
        except BaseException:
            con.rollback()
            raise
    finally:
        con.close()
    for message in report.warnings:
        print(f"warning: {message}", file=sys.stderr)
    return report


def _write_run(con, paths: list, started: dt.datetime, to_score: list[S.Stream],
               streams: dict[tuple[str, str], S.Stream], frame_rows: list[dict], episode_rows: list[dict],
               trial_logs: list[Path], skipped: dict[str, str], plan, config: EvalConfig, report: EvalReport,
               device) -> None:
    """Every write of one run (the caller holds the transaction)."""
    where = D.GROUP_WHERE
    # Groups a rescored stream leaves (its options changed) lose a member: they are inputs that changed too.
    pooled_keys = {D.group_key(s.row) for s in to_score}
    for stream in to_score:
        key = [stream.row["pred_path"], stream.name]
        pooled_keys |= set(con.execute(f"SELECT {', '.join(D.GROUP_COLUMNS)} FROM predictions "
                                       "WHERE pred_path = ? AND name = ?", key).fetchall())
        for table in ("predictions", "frame_metrics", "episode_metrics"):
            con.execute(f"DELETE FROM {table} WHERE pred_path = ? AND name = ?", key)
    D.insert_rows(con, PREDICTIONS, [s.row for s in to_score])
    D.insert_rows(con, FRAME_METRICS, frame_rows)
    D.insert_rows(con, EPISODE_METRICS, episode_rows)

    # Any group of the given streams whose members differ from the ones its pooled rows were computed from.
    for key in {D.group_key(s.row) for s in streams.values()}:
        stored = con.execute(f"SELECT DISTINCT inputs_sha256 FROM pooled_metrics WHERE {where}", list(key)).fetchall()
        if stored != [(_group_inputs(con, key),)]:
            pooled_keys.add(key)
    pooled_rows = _pool(con, sorted(pooled_keys, key=str), streams, skipped, plan, config, report, device)
    for key in pooled_keys:
        con.execute(f"DELETE FROM pooled_metrics WHERE {where}", list(key))
    D.insert_rows(con, POOLED_METRICS, pooled_rows)

    for path in trial_logs:
        con.execute("DELETE FROM critic_trials WHERE trial_path = ?", [str(path.resolve())])
        unlabelled: list[str] = []
        D.insert_rows(con, CRITIC_TRIALS, S.trial_rows(path, unlabelled))
        report.trial_logs.append(str(path))
        if unlabelled:
            report.warnings.append(f"{path}: trial(s) {', '.join(unlabelled)} not scored: the robot measured no "
                                   "outcome and nobody labelled it (`vptwin label LOG --success|--failure`)")
    refresh_critic_scores(con)
    finished = dt.datetime.now(dt.UTC).replace(tzinfo=None)
    D.insert_rows(con, EVAL_RUNS, [{
        "run_id": report.run_id, "started_at": started, "finished_at": finished, "inputs": [str(p) for p in paths],
        "metrics_run": list(plan.run) if plan else [], "metrics_skipped": json.dumps(skipped, sort_keys=True),
        "eval_size": config.size, "n_scored": len(report.scored), "n_unchanged": len(report.unchanged),
        "n_trial_logs": len(trial_logs), "n_pooled_groups": report.pooled_groups, "warnings": report.warnings,
        "device": str(device)}])


def _group_inputs(con, key: tuple) -> str:
    """sha256 of what a pooled group is computed from: its members, their content and the evaluation size."""
    where = D.GROUP_WHERE
    members = con.execute(f"SELECT pred_path, name, pred_sha256, eval_size FROM predictions WHERE {where} "
                          "ORDER BY pred_path, name", list(key)).fetchall()
    return hashlib.sha256(json.dumps(members).encode()).hexdigest()


def _pool(con, keys: list[tuple], streams: dict[tuple[str, str], S.Stream], skipped: dict[str, str], plan,
          config: EvalConfig, report: EvalReport, device) -> list[dict]:
    if not keys:
        return []
    extractors: dict[str, Any] = {}
    if plan is not None and "fid" in plan.run:
        extractors["fid"] = InceptionFeatures(config.weights, progress=config.progress, device=device)
    if plan is not None and "fvd" in plan.run:
        extractors["fvd"] = I3DFeatures(config.weights, progress=config.progress, device=device)
    cache = FeatureCache(config.cache_dir or Path(str(config.db) + ".features"))
    rows = []
    where = D.GROUP_WHERE
    for key in keys:
        members = []
        for path, name in con.execute(f"SELECT pred_path, name FROM predictions WHERE {where} ORDER BY pred_path, "
                                      "name", list(key)).fetchall():
            stream = streams.get((path, name))
            if stream is None:  # scored in an earlier run: its row tells where its frames are
                row = dict(zip(PREDICTIONS.names, con.execute(
                    f"SELECT {', '.join(PREDICTIONS.names)} FROM predictions WHERE pred_path = ? AND name = ?",
                    [path, name]).fetchone()))
                stream = S.Stream(Path(path), name, row)
            if extractors:
                S.load_frames(stream, config.size)
            members.append(stream)
        if members:  # a group without members keeps no pooled rows
            inputs = _group_inputs(con, key)
            pooled = scoring.pooled_rows(key, members, extractors, skipped, cache, report.warnings)
            rows += [{**r, "inputs_sha256": inputs} for r in pooled]
            report.pooled_groups += 1
    return rows
