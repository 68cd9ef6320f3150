"""The evaluation database's layout: the tables `vptwin eval` writes (docs/evaluation.md), the columns each
writer fills, and the one insert that names them."""

from __future__ import annotations

SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS predictions (
    pred_path VARCHAR, name VARCHAR, pred_sha256 VARCHAR, model VARCHAR, model_id VARCHAR,
    checkpoint_hash VARCHAR, predictor_spec VARCHAR, episode_id VARCHAR, family VARCHAR, setting VARCHAR,
    split VARCHAR, outcome VARCHAR, failure_mode VARCHAR, start_mode VARCHAR, start_frame INTEGER,
    n_context INTEGER, context_k INTEGER, context_seeds VARCHAR, context_label VARCHAR, eval_seed INTEGER,
    uses_seeds BOOLEAN, source_path VARCHAR, source_sha256 VARCHAR, rollouts_path VARCHAR,
    n_source_frames INTEGER, n_predicted INTEGER, eval_size INTEGER, lpips_status VARCHAR, lpips_reason VARCHAR,
    train_seed INTEGER, stage1_seed INTEGER, PRIMARY KEY (pred_path, name));
-- databases written before the training seeds were columns: NULL (rescoring with --force fills them)
ALTER TABLE predictions ADD COLUMN IF NOT EXISTS train_seed INTEGER;
ALTER TABLE predictions ADD COLUMN IF NOT EXISTS stage1_seed INTEGER;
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
-- databases written before trials could lack an acceptance decision
ALTER TABLE critic_scores ADD COLUMN IF NOT EXISTS n_decided INTEGER;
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
    "n_source_frames", "n_predicted", "eval_size", "lpips_status", "lpips_reason", "train_seed", "stage1_seed")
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
                  "acceptance_rate", "success_rate", "n_decided")
RUN_COLUMNS = ("run_id", "started_at", "finished_at", "inputs", "metrics_run", "metrics_skipped", "eval_size",
               "n_scored", "n_unchanged", "n_trial_logs", "n_pooled_groups", "warnings")

GROUP_WHERE = " AND ".join(c + " = ?" for c in GROUP_COLUMNS)  # one pooled group's rows


def ensure_tables(con) -> None:
    con.execute(SCHEMA_SQL)


def group_key(row: dict) -> tuple:
    return tuple(row[c] for c in GROUP_COLUMNS)


def columns(con, table: str) -> list[str]:
    return [r[0] for r in con.execute(f"DESCRIBE {table}").fetchall()]


def insert(con, table: str, columns: tuple[str, ...], rows: list[tuple]) -> None:
    """Append rows whose values are in the order of `columns` (named, never the table's column order)."""
    if not rows:
        return
    if any(len(r) != len(columns) for r in rows):
        raise ValueError(f"{table}: rows do not match the {len(columns)} columns {columns}")
    appender = con.appender(table, columns=list(columns))  # ~100x faster than executemany for per-frame rows
    appender.append_rows([tuple(r) for r in rows])
    appender.flush()
