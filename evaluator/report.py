"""`vptwin report`: `report.md` with the paper's tables and PNG plots, from a DB written by `vptwin eval`."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from evaluator import paper_tables as T
from evaluator.shards import code_lines
from evaluator.sql import connect
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text


def write_report(db: Path, out: Path, *, baseline: str | None = None, ours: str | None = None,
                 plots: bool = True, steps: Path | None = None, shards: list | None = None) -> list[Path]:
    """Write `out/report.md` (and the plots); return the files written. `steps`: a `vptwin bench` step list
    (JSON: number, title, command, seconds) whose wall times the report lists; `shards`: the bench shards
    (`evaluator.shards.Shard`) `db` was assembled from, listed with their code versions."""
    step_rows = _read_steps(steps) if steps is not None else None
    con = connect(db, read_only=True)
    try:
        names = {r[0] for r in con.execute("SELECT table_name FROM information_schema.tables").fetchall()}
        if "predictions" not in names or "critic_scores" not in names:
            raise VPTwinError(f"{db}: no metric tables (run `vptwin eval LOGS --db {db}` first)")
        models = [r[0] for r in con.execute("SELECT DISTINCT model FROM predictions ORDER BY 1").fetchall()]
        for given, flag in ((baseline, "--baseline"), (ours, "--ours")):
            if given and given not in models:
                raise VPTwinError(f"{flag} {given!r} is not a model in {db} (models: {', '.join(models) or 'none'})")
        # Column order from the models of the main tables (the failmix and 3-slot models have no main rows).
        main_models = [r[0] for r in con.execute(f"SELECT DISTINCT p.model FROM predictions p WHERE {T.MAIN} "
                                                 "ORDER BY 1").fetchall()]
        order = T.model_order(sorted({*main_models, *(m for m in (baseline, ours) if m)}) or models,
                              T.model_ids(con), baseline, ours)
        out.mkdir(parents=True, exist_ok=True)
        source = (f"Shards: {', '.join(f'`{_shown(sh.path, out)}`' for sh in shards)}" if shards
                  else f"Database: `{db}`")
        lines = ["# VPTwin evaluation report", "", f"{source}. Models, in column order: "
                 f"{' / '.join(order) or 'none'}.", ""]
        if shards:
            lines += ["## Shards and their code", ""] + _shard_lines(shards, out) + [""]
        written: list[Path] = []
        if models:
            skipped = T.skipped_metrics(con)
            main = T.family_scores(con, T.MAIN)
            lines += ["## Goals", ""] + T.goal_lines(con, main, order) + [""]
            lines += ["## Full-episode video prediction (family-averaged)", "",
                      "Mean ± std across task families of each family's score (averaged over training and "
                      "evaluation seeds); n = test episodes (total, then per family); bold is the better mean; "
                      "a metric whose weights are not installed reads `skipped`.", ""]
            lines += T.family_averaged_table(main, order, skipped) + [""]
            counts = T.sample_count_table(con)
            if counts:
                lines += ["Sample counts per family (tab:fid_fvd_protocol): test episodes n, frames for FID, "
                          "16-frame clips (stride 8) for FVD; the same for every model and the ground truth.", ""]
                lines += counts + [""]
            lines += ["## Per-family full-episode scores", "",
                      "Each cell lists the models in column order; pixel metrics are mean ± std over test episodes, "
                      "FID / FVD pooled over the family. The better value is bold.", ""]
            lines += T.per_family_table(main, order, skipped) + [""]
            lines += _sample_counts(con) + _skips(con)
            seed_lines = T.training_seed_table(con, order)
            if seed_lines:
                lines += ["## Spread over training seeds", "", "Full-episode means over the test episodes of each "
                          "training seed's model (the `train_seed` column; stage 1 and stage 2 of a seed share it "
                          "where the scale trains a stage 1 per seed), then their mean ± std across seeds (sample "
                          "std). The tables above average these runs.", ""] + seed_lines + [""]
            k_lines = T.context_k_table(con, order, skipped)
            if k_lines:
                lines += ["## Context-count ablation (k distinct rollouts cycled over the slots)", "",
                          "k=0 is zero context; k=1..9 average the evaluation seeds listed; the largest k is the "
                          "main run.", ""] + k_lines
            fail_lines = T.fail_context_table(con, order, skipped)
            if fail_lines:
                lines += ["## Fail-context ablation", "", "On successful test episodes whose bank holds failed "
                          "rollouts. B: baseline on the same episodes; C: the model shown only the k lowest-index "
                          "failed rollouts, cycled over its slots; Δ = C − B; n: episodes (* when n ≤ 2). Bold is "
                          "the better of B and C.", ""]
                lines += fail_lines + [""]
            control_lines = T.controls_table(con)
            if control_lines:
                lines += ["## Matched test context: 10 → 3 and 3 → 3", "", "Full-rollout scores with seeds 0-2 "
                          "shown to each model (cycled over the slots): the model trained with ten slots (10 → 3) "
                          "and the one trained with `--context-slots 3` (3 → 3).", ""]
                lines += control_lines + [""]
            failure_lines = T.failure_episode_table(con, order)
            if failure_lines:
                lines += ["## Failure episodes, PSNR (dB)", "", "Failmix (trained on successes and failures) "
                          "against the success-only model on the test failure episodes (each inherits its parent "
                          "episode's split), from the first and the perturbed frame. The targets are the "
                          "counterfactual failures rendered by the twin with rollout seed 0 (`vptwin failures`), "
                          "not proxy-real recordings: only failmix trained on such renders (of the train "
                          "episodes). Each cell: the mean of per-frame PSNR, then (in brackets) PSNR from each "
                          "episode's mean MSE; capped = full-rollout frames identical to their target (PSNR at "
                          "the 100 dB cap), per model.", ""]
                lines += failure_lines + [""]
        critic = T.critic_table(con)
        if critic:
            lines += ["## Planner critic agreement", "", "Success = accepted plans that succeeded / trials; "
                      "precision, recall, F1 as Appendix \"Critic agreement\" (na: undefined); the second table "
                      "holds the counts behind them (— where no plan was judged).", ""]
            lines += critic + [""]
        if step_rows is not None:
            lines += ["## Bench steps", "", "Wall time of each step's last run (a cached step keeps the time it "
                      "took when it ran); with a share column, steps ran beside each other (`--jobs`) and the "
                      "shares add up to the run's wall time.", ""] + T.steps_table(step_rows) + [""]
        if plots and models:
            from evaluator import plots as P  # lazy: matplotlib

            images = [P.psnr_timeline(con, out, order), P.metric_vs_k(con, out, order)]
            # a shard has no prediction logs: its own report's frame strips are linked instead
            images += P.frame_strips(con, out, order) if not shards else []
            images = [p for p in images if p is not None]
            strips = sorted(p for sh in shards or [] for p in (sh.path / "report").glob("strip_*.png"))
            if images or strips:
                lines += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in images]
                lines += [f"![{p.stem}]({_shown(p, out)})" for p in strips] + [""]
            written += images
        if models:
            written.append(write_metric_rows(con, out / METRIC_ROWS))
            lines += [f"Every episode's scores: [`{METRIC_ROWS}`]({METRIC_ROWS}) (one row per episode, model run, "
                      "setting, context k, start and horizon).", ""]
    finally:
        con.close()
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return [report, *written]


METRIC_ROWS = "metric_rows.csv"
# What identifies a row, then its scores: the episode-level table joined with its prediction's provenance.
ROW_COLUMNS = ("family", "setting", "model", "name", "episode_id", "split", "outcome", "context_k", "context_label",
               "start_mode", "eval_seed", "train_seed", "horizon", "n_frames", "mse", "psnr", "ssim", "uiqi", "lpips",
               "n_psnr_capped")


def write_metric_rows(con, path: Path) -> Path:
    """The metric rows behind every table, as CSV (written whole or not at all)."""
    rows = con.execute(f"""
        SELECT p.family, p.setting, p.model, p.name, e.episode_id, p.split, p.outcome, p.context_k,
               p.context_label, p.start_mode, p.eval_seed, {T.train_seed_sql(con)}, e.horizon, e.n_frames, e.mse,
               e.psnr, e.ssim, e.uiqi, e.lpips, e.n_psnr_capped
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        ORDER BY {", ".join(f"{c} NULLS FIRST" for c in ("p.family", "p.setting", "p.model", "p.name",
                                                         "e.episode_id", "e.horizon"))}""").fetchall()
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(ROW_COLUMNS)
    writer.writerows(["" if v is None else v for v in row] for row in rows)
    atomic_write_text(path, text.getvalue())
    return path


def _shown(path: Path, out: Path) -> str:
    """`path` as a link from the report's folder."""
    return os.path.relpath(path, out)


def _shard_lines(shards: list, out: Path) -> list[str]:
    lines = code_lines(shards) + ["", "| Shard | Command | Steps | Wall time (sum of shares) | Its report |",
                                  "|---|---|---|---|---|"]
    for shard in shards:
        steps = shard.facts.get("steps") or []
        seconds = sum(float(r.get("share", r.get("seconds", 0)) or 0) for r in steps)
        report = shard.path / "report" / "report.md"
        link = f"[report.md]({_shown(report, out)})" if report.is_file() else "—"
        lines.append(f"| {shard.name} | `{shard.facts['command']}` | {len(steps)} | {seconds / 3600:.2f} h | {link} |")
    return lines


def _read_steps(path: Path) -> list[dict]:
    try:
        rows = json.loads(Path(path).read_text())
        return [{"number": int(r["number"]), "title": str(r["title"]), "command": str(r["command"]),
                 "seconds": float(r["seconds"]), "share": float(r.get("share", r["seconds"])),
                 "code": str(r.get("code") or "")} for r in rows]
    except FileNotFoundError:
        raise VPTwinError(f"{path}: no such file (--steps)") from None
    except (ValueError, TypeError, KeyError) as exc:
        raise VPTwinError(f"{path}: not a bench step list (number, title, command, seconds): {exc}") from None


def _sample_counts(con) -> list[str]:
    rows = con.execute("""
        SELECT setting, family, model, metric, min(n_real), min(n_fake), any_value(unit), any_value(feature_dim)
        FROM pooled_metrics WHERE status = 'ok' AND context_label = '' AND start_mode = 'first'
        GROUP BY ALL ORDER BY ALL""").fetchall()
    if not rows:
        return []
    lines = ["Pooled sample counts (N real / N generated; FID and FVD are biased upward when N < feature dim):", ""]
    lines += T._header(["Setting", "Family", "Model", "Metric", "N real", "N generated", "unit", "N < dim"])
    for setting, family, model, metric, n_real, n_fake, unit, dim in rows:
        lines.append(f"| {T.setting_title(setting)} | {T.family_title(family)} | {model} | {metric.upper()} | "
                     f"{n_real} | {n_fake} | {unit} | {'yes' if min(n_real, n_fake) < dim else 'no'} |")
    return lines + [""]


def _skips(con) -> list[str]:
    rows = con.execute("SELECT DISTINCT metric, notes[1] FROM pooled_metrics WHERE status = 'skipped' "
                       "ORDER BY 1").fetchall()
    rows += con.execute("SELECT DISTINCT 'lpips', lpips_reason FROM predictions WHERE lpips_status = 'skipped'"
                        ).fetchall()
    if not rows:
        return []
    lines = ["Skipped metrics (shown as `skipped`, never as zeros):", ""]
    seen = set()
    for metric, reason in rows:
        if metric in seen:
            continue
        seen.add(metric)
        short = (reason or "").split(" | ")[0].split(" [")[0]
        lines.append(f"- {metric.upper()}: {short}")
    return lines + [""]
