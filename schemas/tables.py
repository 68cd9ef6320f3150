"""The database tables the steps write, each column once: name and SQL type, in order (docs/evaluation.md for
`vptwin eval`'s, docs/data.md for `vptwin index`'s). The CREATE TABLE, the ALTERs that bring a database written
before a column up to date, every insert's column list and a row's values in that order all come from here, so a
column added here is created, migrated, inserted and exported (the bench's shards) alike. Pure data: the
evaluator runs the SQL."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Column:
    name: str
    type: str  # DuckDB's: VARCHAR, INTEGER, BIGINT, DOUBLE, BOOLEAN, TIMESTAMP, JSON, VARCHAR[], INTEGER[]
    added: str = ""  # why a database written before may lack it (it is then added, NULL in the rows it holds)


@dataclass(frozen=True)
class Table:
    name: str
    columns: tuple[Column, ...]
    key: tuple[str, ...]  # the primary key

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns)

    def ddl(self) -> str:
        """CREATE TABLE IF NOT EXISTS, then an ALTER per column a database written before it may lack."""
        body = ", ".join(f"{_quoted(c.name)} {c.type}" for c in self.columns)
        lines = [f"CREATE TABLE IF NOT EXISTS {self.name} ({body}, PRIMARY KEY ({', '.join(map(_quoted, self.key))}));"]
        lines += [f"ALTER TABLE {self.name} ADD COLUMN IF NOT EXISTS {_quoted(c.name)} {c.type};  -- {c.added}"
                  for c in self.columns if c.added]
        return "\n".join(lines)

    def row(self, values: Mapping[str, Any]) -> tuple:
        """`values` (one value per column, by name) in the table's column order; ValueError naming the columns
        it lacks or has too many of."""
        missing = [n for n in self.names if n not in values]
        extra = sorted(set(values) - set(self.names))
        if missing or extra:
            raise ValueError(f"{self.name}: a row without {missing} or with unknown columns {extra}")
        return tuple(values[n] for n in self.names)


def _quoted(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'  # "precision" is a keyword


def _columns(spec: str, added: Mapping[str, str] | None = None) -> tuple[Column, ...]:
    """Columns from "name TYPE, name TYPE, ..." (`added`: name -> why an older database may lack it)."""
    pairs = [item.split() for item in spec.split(",") if item.strip()]
    return tuple(Column(name, kind, (added or {}).get(name, "")) for name, kind in pairs)


# -- `vptwin eval` (evaluator/eval.py) -------------------------------------------------------------------------
PREDICTIONS = Table("predictions", _columns("""
    pred_path VARCHAR, name VARCHAR, pred_sha256 VARCHAR, model VARCHAR, model_id VARCHAR,
    checkpoint_hash VARCHAR, predictor_spec VARCHAR, episode_id VARCHAR, family VARCHAR, setting VARCHAR,
    split VARCHAR, outcome VARCHAR, failure_mode VARCHAR, start_mode VARCHAR, start_frame INTEGER,
    n_context INTEGER, context_k INTEGER, context_seeds VARCHAR, context_label VARCHAR, eval_seed INTEGER,
    uses_seeds BOOLEAN, source_path VARCHAR, source_sha256 VARCHAR, rollouts_path VARCHAR,
    n_source_frames INTEGER, n_predicted INTEGER, eval_size INTEGER, lpips_status VARCHAR, lpips_reason VARCHAR,
    train_seed INTEGER, stage1_seed INTEGER""", added=dict.fromkeys(
    ("train_seed", "stage1_seed"), "written before the training seeds were columns: NULL (rescoring with --force "
                                   "fills them)")), key=("pred_path", "name"))
FRAME_METRICS = Table("frame_metrics", _columns("""
    pred_path VARCHAR, name VARCHAR, frame_index INTEGER, step INTEGER, t_ns BIGINT, progress DOUBLE,
    mse DOUBLE, psnr DOUBLE, ssim DOUBLE, uiqi DOUBLE, lpips DOUBLE"""), key=("pred_path", "name", "frame_index"))
EPISODE_METRICS = Table("episode_metrics", _columns("""
    pred_path VARCHAR, name VARCHAR, horizon VARCHAR, episode_id VARCHAR, family VARCHAR, setting VARCHAR,
    model VARCHAR, context_k INTEGER, start_mode VARCHAR, eval_seed INTEGER, context_label VARCHAR,
    n_frames INTEGER, n_conditioning INTEGER, mse DOUBLE, psnr DOUBLE, ssim DOUBLE, uiqi DOUBLE, lpips DOUBLE,
    n_psnr_capped INTEGER"""), key=("pred_path", "name", "horizon"))
# A pooled group: the predictions FID and FVD pool over (the key leaves `model` out: a stream's name fixes it).
GROUP_COLUMNS: tuple[str, ...] = ("family", "setting", "model", "name", "context_k", "start_mode", "eval_seed",
                                  "context_label")
POOLED_METRICS = Table("pooled_metrics", _columns("""
    family VARCHAR, setting VARCHAR, model VARCHAR, name VARCHAR, context_k INTEGER, start_mode VARCHAR,
    eval_seed INTEGER, context_label VARCHAR, metric VARCHAR, status VARCHAR, value DOUBLE, n_real INTEGER,
    n_fake INTEGER, unit VARCHAR, feature_dim INTEGER, n_episodes INTEGER, notes VARCHAR[], protocol VARCHAR,
    inputs_sha256 VARCHAR""", added={"inputs_sha256": "written before the column existed: their pooled rows "
                                                       "count as stale (NULL never matches)"}),
    key=tuple(c for c in GROUP_COLUMNS if c != "model") + ("metric",))
CRITIC_TRIALS = Table("critic_trials", _columns("""
    trial_path VARCHAR, trial_id VARCHAR, planner VARCHAR, family VARCHAR, setting VARCHAR, episode_id VARCHAR,
    accepted BOOLEAN, executed_success BOOLEAN, rounds INTEGER, failure_mode VARCHAR, t_ns BIGINT,
    trial_sha256 VARCHAR"""), key=("trial_path", "trial_id"))
CRITIC_SCORES = Table("critic_scores", _columns("""
    planner VARCHAR, family VARCHAR, setting VARCHAR, n_trials INTEGER, tp INTEGER, fp INTEGER, tn INTEGER,
    fn INTEGER, precision DOUBLE, recall DOUBLE, f1 DOUBLE, acceptance_rate DOUBLE, success_rate DOUBLE,
    n_decided INTEGER""", added={"n_decided": "written before trials could lack an acceptance decision"}),
    key=("planner", "family", "setting"))
EVAL_RUNS = Table("eval_runs", _columns("""
    run_id VARCHAR, started_at TIMESTAMP, finished_at TIMESTAMP, inputs VARCHAR[], metrics_run VARCHAR[],
    metrics_skipped JSON, eval_size INTEGER, n_scored INTEGER, n_unchanged INTEGER, n_trial_logs INTEGER,
    n_pooled_groups INTEGER, warnings VARCHAR[], device VARCHAR""", added={
    "device": "written before the networks could run off the CPU: NULL (those runs were on the CPU)"}),
    key=("run_id",))
EVAL_TABLES: tuple[Table, ...] = (PREDICTIONS, FRAME_METRICS, EPISODE_METRICS, POOLED_METRICS, CRITIC_TRIALS,
                                  CRITIC_SCORES, EVAL_RUNS)

# -- `vptwin index` (evaluator/index.py): MCAP summaries; `episodes` holds EpisodeMeta's wire fields ------------
FILES = Table("files", _columns("""
    path VARCHAR, size BIGINT, mtime_ns BIGINT, fingerprint VARCHAR, indexed_at TIMESTAMP, library VARCHAR,
    profile VARCHAR, message_count BIGINT, channel_count INTEGER, chunk_count INTEGER, start_ns BIGINT,
    end_ns BIGINT, is_vptwin BOOLEAN"""), key=("path",))
EPISODES = Table("episodes", _columns("""
    path VARCHAR, episode_id VARCHAR, family VARCHAR, variant VARCHAR, placement VARCHAR, split VARCHAR,
    setting VARCHAR, outcome VARCHAR, failure_mode VARCHAR, fps DOUBLE, width INTEGER, height INTEGER, seed BIGINT,
    source_episode VARCHAR, provenance JSON, kind VARCHAR, n_frames BIGINT, n_seeds INTEGER, seed_ids INTEGER[],
    predictions VARCHAR[], duration_s DOUBLE"""), key=("path",))
CHANNELS = Table("channels", _columns("""
    path VARCHAR, topic VARCHAR, schema VARCHAR, schema_encoding VARCHAR, message_encoding VARCHAR,
    message_count BIGINT, first_ns BIGINT, last_ns BIGINT, metadata JSON, registry_kind VARCHAR, seed INTEGER,
    prediction VARCHAR"""), key=("path", "topic"))
INDEX_TABLES: tuple[Table, ...] = (FILES, EPISODES, CHANNELS)
