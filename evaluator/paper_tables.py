"""The paper's tables as data, then as Markdown, from the metric tables `vptwin eval` writes.

Aggregation (Appendix "Aggregation and sample counts"): a family's score for a model is the mean over its
prediction runs (training seeds = names of one model group, and evaluation seeds) of that run's family score —
the mean over test episodes of each episode's mean (pixel metrics, LPIPS) or the pooled value (FID, FVD).
The family-averaged table reports mean +- std (sample std, ddof 1) across those family scores. The better
mean is bold (lower for MSE / LPIPS / FID / FVD, higher for PSNR / SSIM / UIQI).

Main tables use full-episode rollouts from the first frame, the default context pool, and each model's
largest context k; the ablation tables use the other rows.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from evaluator.metrics.fvd import clip_starts
from evaluator.metrics.pixel import PSNR_CAP_DB

METRICS = ("mse", "lpips", "fid", "fvd", "psnr", "ssim", "uiqi")  # the paper's columns (every table)
# The main tables add PSNR from each episode's mean MSE beside the mean of per-frame PSNR (the headline, as the
# paper and IWS report it): a near-static episode with a few identical frames (each capped at 100 dB) lifts the
# per-frame mean far above what its pixel error says (docs/bench.md "Aggregation").
MAIN_METRICS = ("mse", "lpips", "fid", "fvd", "psnr", "psnr_mse", "ssim", "uiqi")
LOWER_IS_BETTER = {"mse": True, "lpips": True, "fid": True, "fvd": True, "psnr": False, "psnr_mse": False,
                   "ssim": False, "uiqi": False}
LABELS = {"mse": "MSE", "lpips": "LPIPS", "fid": "FID", "fvd": "FVD", "psnr": "PSNR", "psnr_mse": "PSNR(MSE)",
          "ssim": "SSIM", "uiqi": "UIQI"}
DIGITS = {"mse": 3, "lpips": 3, "fid": 1, "fvd": 1, "psnr": 2, "psnr_mse": 2, "ssim": 3, "uiqi": 3}
FAMILY_TITLES = {"wipe_table": "Wipe Table", "grasp_cup": "Grasp Cup", "pickup_cup_cloth": "Pickup Cup and Cloth",
                 "remove_cloth": "Remove Cloth", "open_close_drawer": "Open and Close Drawer",
                 "place_cube_drawer": "Place Cube into Drawer"}
PIXEL = ("mse", "lpips", "psnr", "psnr_mse", "ssim", "uiqi")
# Each pixel metric's episode value as SQL on episode_metrics `e`; psnr_mse: 10 log10(1 / the episode's mean MSE),
# capped like a frame's PSNR (`evaluator.metrics.pixel.PSNR_CAP_DB`).
PIXEL_SQL = {m: f"e.{m}" for m in PIXEL} | {
    "psnr_mse": f"CASE WHEN e.mse <= 0 THEN {PSNR_CAP_DB} ELSE least({PSNR_CAP_DB}, -10 * log10(e.mse)) END"}
POOLED = ("fid", "fvd")
# Predictions of recorded (successful) episodes; failure episodes only enter their own table.
SUCCESS = "coalesce(p.outcome, '') <> 'failure'"
SUCCESS_Q = SUCCESS.replace("p.", "q.")
MAIN = f"p.context_label = '' AND p.start_mode = 'first' AND {SUCCESS}"  # the main tables' predictions
PSNR_GOAL_DB = 3.0  # VPTwin-Core >= action-only + 3.0 dB (the paper: +2.99 / +3.32 dB family-averaged)
REFERENCES = ("copy-last", "sim-seed0")  # the trivial references both learned models must beat (model ids)
SMALL_N = 2  # fail-context cases with n <= 2 are marked (tab:fail_k_548)


def skipped_metrics(con) -> frozenset[str]:
    """Metrics recorded as skipped (no weights, or not requested) and never computed."""
    pooled = {m for m, in con.execute("SELECT DISTINCT metric FROM pooled_metrics GROUP BY metric "
                                      "HAVING bool_and(status = 'skipped')").fetchall()}
    lpips = con.execute("SELECT count(*) FILTER (WHERE lpips_status = 'ok'), count(*) FROM predictions").fetchone()
    return frozenset(pooled | ({"lpips"} if lpips[1] and not lpips[0] else set()))


def n_text(per_family: dict[str, int]) -> str:
    """Test episodes behind a family-averaged mean: the total and each family's count."""
    counts = [per_family[f] for f in sorted(per_family)]
    return f"{sum(counts)} ({', '.join(map(str, counts))})" if len(counts) > 1 else str(sum(counts))


def arrow(metric: str) -> str:
    return f"{LABELS[metric]} {'↓' if LOWER_IS_BETTER[metric] else '↑'}"


def family_title(family: str) -> str:
    return FAMILY_TITLES.get(family, family)


def setting_title(setting: str) -> str:
    titles = {"measured-catalog": "Measured-catalog", "vlm-authored": "VLM-authored"}
    return titles.get(setting, setting or "no setting")


@dataclass
class Cell:
    """A value with its spread; None when the metric was skipped or could not be computed."""

    mean: float | None
    std: float | None = None
    bold: bool = False

    def text(self, metric: str, with_std: bool = True, digits: int | None = None,
             skipped: frozenset[str] | set[str] = frozenset()) -> str:
        if self.mean is None:
            return "skipped" if metric in skipped else "—"
        d = DIGITS[metric] if digits is None else digits
        body = f"{self.mean:.{d}f}"
        if with_std and self.std is not None:
            body += f" ± {self.std:.{d}f}"
        return f"**{body}**" if self.bold else body


@dataclass
class ScoreSet:
    """Family scores of one slice of the metric tables: scores[setting][model][family][metric] -> Cell."""

    scores: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(lambda: defaultdict(dict))))
    episodes: dict = field(default_factory=lambda: defaultdict(dict))  # setting -> family -> n test episodes
    n: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(dict)))  # setting -> model -> family -> n
    # setting -> model -> family -> scored frames whose PSNR hit the cap (identical to the target), over all runs
    capped: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(dict)))


def _mean_std(values: list[float]) -> Cell:
    values = [v for v in values if v is not None and not math.isnan(v)]
    if not values:
        return Cell(None)
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return Cell(float(np.mean(values)), std)


def _mark_best(cells: list[Cell], metric: str) -> None:
    present = [c for c in cells if c.mean is not None]
    if len(present) < 2:
        return
    target = min if LOWER_IS_BETTER[metric] else max
    best = target(c.mean for c in present)
    for c in present:
        c.bold = c.mean == best


def model_order(models: list[str], model_ids: dict[str, str], baseline: str | None, ours: str | None) -> list[str]:
    """Baseline first, ours last (given, or recognised by model id: action-only vs simulation-conditioned)."""
    baseline = baseline or next((m for m in sorted(models) if model_ids.get(m, "").startswith("iws-action-only")),
                                None)
    ours = ours or next((m for m in sorted(models) if model_ids.get(m, "").startswith("vptwin-core")), None)
    middle = [m for m in sorted(models) if m not in (baseline, ours)]
    return [m for m in [baseline, *middle, ours] if m in models]


def family_scores(con, where: str = "TRUE", params: list | None = None, main: bool = True) -> ScoreSet:
    """Family scores of the predictions matching `where` (on table `p`); `main`: each model's largest k only."""
    params = params or []
    k_filter = ("AND p.context_k = (SELECT max(q.context_k) FROM predictions q WHERE q.model = p.model "
                f"AND q.context_label = '' AND q.start_mode = 'first' AND {SUCCESS_Q})") if main else ""
    pixel = con.execute(f"""
        SELECT p.setting, p.model, p.family, p.name, p.eval_seed, p.context_k,
               count(*), sum(e.n_psnr_capped), {', '.join(f'avg({PIXEL_SQL[m]}), stddev_samp({PIXEL_SQL[m]})'
                                                          for m in PIXEL)}
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE e.horizon = 'full' AND {where} {k_filter}
        GROUP BY ALL ORDER BY ALL""", params).fetchall()
    pooled = con.execute(f"""
        SELECT p.setting, p.model, p.family, p.name, p.eval_seed, p.context_k, m.metric, m.value
        FROM pooled_metrics m JOIN (SELECT DISTINCT setting, model, family, name, eval_seed, context_k,
                                    start_mode, context_label FROM predictions p WHERE {where} {k_filter}) p
             USING (setting, model, family, name, eval_seed, context_k, start_mode, context_label)
        WHERE m.status = 'ok' ORDER BY ALL""", params).fetchall()
    runs: dict = defaultdict(lambda: defaultdict(list))  # (setting, model, family) -> metric -> [run values]
    spread: dict = defaultdict(lambda: defaultdict(list))
    out = ScoreSet()
    for setting, model, family, _name, _seed, _k, n, capped, *values in pixel:
        out.capped[setting][model][family] = out.capped[setting][model].get(family, 0) + int(capped or 0)
        for i, metric in enumerate(PIXEL):
            runs[(setting, model, family)][metric].append(values[2 * i])
            spread[(setting, model, family)][metric].append(values[2 * i + 1])
        out.episodes[setting][family] = max(out.episodes[setting].get(family, 0), n)
        out.n[setting][model][family] = max(out.n[setting][model].get(family, 0), n)
    for setting, model, family, _name, _seed, _k, metric, value in pooled:
        runs[(setting, model, family)][metric].append(value)
    for (setting, model, family), by_metric in runs.items():
        for metric in MAIN_METRICS:
            values = [v for v in by_metric.get(metric, []) if v is not None]
            stds = [v for v in spread[(setting, model, family)].get(metric, []) if v is not None]
            mean = float(np.mean(values)) if values else None
            std = float(np.mean(stds)) if (stds and metric in PIXEL) else None
            out.scores[setting][model][family][metric] = Cell(mean, std)
    return out


def model_ids(con) -> dict[str, str]:
    return {m: i for m, i in con.execute("SELECT model, any_value(model_id) FROM predictions GROUP BY 1").fetchall()}


def _header(columns: list[str]) -> list[str]:
    return ["| " + " | ".join(columns) + " |", "|" + "|".join(["---"] + [":---:"] * (len(columns) - 1)) + "|"]


def family_averaged_table(scores: ScoreSet, order: list[str], skipped: frozenset[str] = frozenset()) -> list[str]:
    """Table 1: mean +- std across family scores, one row per model, per setting; n = test episodes (total and
    per family, in family order); capped = scored frames at the PSNR cap, summed over the families."""
    lines = _header(["Model", "n"] + [arrow(m) for m in MAIN_METRICS] + ["capped"])
    for setting in sorted(scores.scores):
        families = sorted({f for model in scores.scores[setting].values() for f in model})
        lines.append(f"| *{setting_title(setting)} ({len(families)} families)* | |" + " |" * (len(MAIN_METRICS) + 1))
        models = [m for m in order if m in scores.scores[setting]]
        cells = {m: {metric: _mean_std([scores.scores[setting][m][f].get(metric, Cell(None)).mean
                                        for f in scores.scores[setting][m]]) for metric in MAIN_METRICS}
                 for m in models}
        for metric in MAIN_METRICS:
            _mark_best([cells[m][metric] for m in models], metric)
        for m in models:
            lines.append(f"| {m} | {n_text(scores.n[setting][m])} | "
                         + " | ".join(cells[m][metric].text(metric, skipped=skipped) for metric in MAIN_METRICS)
                         + f" | {sum(scores.capped[setting][m].values())} |")
    return lines


def sample_count_table(con, where: str = MAIN) -> list[str]:
    """tab:fid_fvd_protocol: per setting and family, test episodes n, frames for FID and 16-frame clips for FVD
    (stride 8 plus a final clip ending at the last frame), counted from the scored episodes of one model."""
    rows = con.execute(f"""
        SELECT p.setting, p.family, p.name, list(e.n_frames ORDER BY e.episode_id)
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE e.horizon = 'full' AND {where} GROUP BY ALL ORDER BY ALL""").fetchall()
    counts: dict[tuple[str, str], tuple[int, int, int]] = {}  # the largest run (stream name) of the family
    for setting, family, _name, frames in rows:
        n = (len(frames), sum(frames), sum(len(clip_starts(f)) if f >= 16 else 0 for f in frames))
        counts[(setting, family)] = max(counts.get((setting, family), n), n)
    if not counts:
        return []
    lines = _header(["Task family", "n", "N frame (FID)", "N clip (FVD)"])
    for setting in sorted({s for s, _ in counts}):
        lines.append(f"| *{setting_title(setting)}* | | | |")
        for (s_, family), (n, frames, clips) in sorted(counts.items()):
            if s_ == setting:
                lines.append(f"| {family_title(family)} | {n} | {frames} | {clips} |")
    return lines


def per_family_table(scores: ScoreSet, order: list[str], skipped: frozenset[str] = frozenset()) -> list[str]:
    """Per-family scores; each cell lists the models in order ("Baseline / Ours"), the better one bold."""
    lines = _header(["Task family", "n"] + [arrow(m) for m in MAIN_METRICS] + ["capped"])
    for setting in sorted(scores.scores):
        models = [m for m in order if m in scores.scores[setting]]
        lines.append(f"| *{setting_title(setting)}: {' / '.join(models)}* | |" + " |" * (len(MAIN_METRICS) + 1))
        families = sorted({f for model in scores.scores[setting].values() for f in model})
        for family in families:
            row = [family_title(family), str(scores.episodes[setting].get(family, ""))]
            for metric in MAIN_METRICS:
                cells = [scores.scores[setting][m].get(family, {}).get(metric, Cell(None)) for m in models]
                cells = [Cell(c.mean, c.std) for c in cells]
                _mark_best(cells, metric)
                digits = 4 if metric == "mse" else None
                row.append(" / ".join(c.text(metric, with_std=metric in PIXEL, digits=digits, skipped=skipped)
                                      for c in cells))
            row.append(" / ".join(str(scores.capped[setting][m].get(family, 0)) for m in models))
            lines.append("| " + " | ".join(row) + " |")
    return lines


def train_seed_sql(con) -> str:
    """A prediction's training seed as SQL on `p`: the column, or where it is NULL or missing (databases scored
    before it existed, opened read-only), the bench's run name at the end of the model id (`...:vptwin-s1`)."""
    named = r"TRY_CAST(regexp_extract(p.model_id, '-s(\d+)$', 1) AS INTEGER)"
    has_column = "train_seed" in {r[0] for r in con.execute("DESCRIBE predictions").fetchall()}
    return f"coalesce(p.train_seed, {named})" if has_column else named


def training_seed_table(con, order: list[str]) -> list[str]:
    """Full-episode PSNR / SSIM of each training seed's model for the families where a model has more than
    one, and their mean ± std across seeds (sample std); the main tables average these runs. A run whose seed
    is unknown counts under its name."""
    rows = con.execute(f"""
        SELECT p.setting, p.family, p.model, {train_seed_sql(con)} AS seed, p.name, avg(e.psnr), avg(e.ssim), count(*)
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE e.horizon = 'full' AND {MAIN} AND p.context_k = (
              SELECT max(q.context_k) FROM predictions q WHERE q.model = p.model AND q.context_label = ''
              AND q.start_mode = 'first' AND {SUCCESS_Q})
        GROUP BY ALL ORDER BY p.setting, p.family, p.model, seed NULLS LAST, p.name""").fetchall()
    runs: dict = defaultdict(list)
    for setting, family, model, seed, name, psnr, ssim, n in rows:
        runs[(setting, family, model)].append((str(seed) if seed is not None else name, psnr, ssim, n))
    multi = {key: r for key, r in runs.items() if len(r) > 1}
    if not multi:
        return []
    lines = _header(["Setting", "Task family", "Model", "n", "Training seeds", "PSNR per seed", "PSNR mean ± std",
                     "SSIM per seed", "SSIM mean ± std"])
    rank = {m: i for i, m in enumerate(order)}
    for (setting, family, model), r in sorted(multi.items(), key=lambda kv: (kv[0][0], kv[0][1],
                                                                          rank.get(kv[0][2], len(rank)))):
        psnr, ssim = _mean_std([x[1] for x in r]), _mean_std([x[2] for x in r])
        lines.append(f"| {setting_title(setting)} | {family_title(family)} | {model} | {r[0][3]} | "
                     f"{' / '.join(x[0] for x in r)} | {' / '.join(f'{x[1]:.2f}' for x in r)} | "
                     f"{psnr.text('psnr')} | {' / '.join(f'{x[2]:.3f}' for x in r)} | {ssim.text('ssim')} |")
    return lines


def _family_mean(scores: ScoreSet, setting: str, model: str, metric: str, families=None) -> Cell:
    """Mean +- std across the model's families (or the given ones) of its family scores."""
    fams = scores.scores.get(setting, {}).get(model, {})
    return _mean_std([fams[f].get(metric, Cell(None)).mean for f in (fams if families is None else families)
                      if f in fams])


def context_k_table(con, order: list[str], skipped: frozenset[str] = frozenset()) -> list[str]:
    """Context-count ablation (fig:dest_ablation a, b; tab:dest_count_avg): family-averaged mean +- std per k,
    each family's score averaged over the evaluation seeds of that k first; n = test episodes per k. Per
    setting, every column averages the same families: those every k with data there covers."""
    rows = con.execute(f"SELECT DISTINCT p.model, p.context_k FROM predictions p WHERE p.uses_seeds AND "
                       f"{MAIN} ORDER BY ALL").fetchall()
    ks_of: dict[str, list[int]] = defaultdict(list)
    for model, k in rows:
        ks_of[model].append(k)
    lines: list[str] = []
    for model in [m for m in order if len(ks_of.get(m, [])) > 1]:
        ks = ks_of[model]
        per_k = {k: family_scores(con, f"p.model = ? AND p.context_k = ? AND {MAIN}", [model, k], main=False)
                 for k in ks}
        seeds = dict(con.execute(f"SELECT p.context_k, count(DISTINCT p.eval_seed) FROM predictions p "
                                 f"WHERE p.model = ? AND {MAIN} GROUP BY 1", [model]).fetchall())
        lines += [f"**{model}** (evaluation seeds per k: "
                  f"{', '.join(f'k={k}: {seeds.get(k, 0)}' for k in ks)})", ""]
        lines += _header(["Metric"] + [f"k={k}" for k in ks])
        settings = sorted({s for sc in per_k.values() for s in sc.scores})
        for setting in settings:
            counts = {k: per_k[k].n.get(setting, {}).get(model, {}) for k in ks}
            # every k on the same families: the main run (the largest k) also covers families no other k ran on
            families = sorted(set.intersection(*[set(c) for c in counts.values() if c]))
            lines.append(f"| *{setting_title(setting)}* |" + " |" * len(ks))
            lines.append("| n | " + " | ".join(n_text({f: counts[k][f] for f in families if f in counts[k]}) or "—"
                                                for k in ks) + " |")
            for metric in METRICS:
                cells = [_family_mean(per_k[k], setting, model, metric, families) for k in ks]
                lines.append(f"| {arrow(metric)} | " + " | ".join(c.text(metric, skipped=skipped) for c in cells)
                             + " |")
        lines.append("")
    return lines


def fail_context_table(con, order: list[str], skipped: frozenset[str] = frozenset()) -> list[str]:
    """Fail-context ablation (tab:fail_k_548): per family and k, the baseline on the same episodes (B), the
    model shown only the k lowest-index failed rollouts (C) and C - B; n is each k's episode count, marked *
    when n <= 2."""
    labelled = con.execute("SELECT DISTINCT p.model, p.context_k FROM predictions p WHERE p.context_label = 'fail' "
                           f"AND {SUCCESS} ORDER BY ALL").fetchall()
    if not labelled or not order:
        return []
    baseline = order[0]
    ks = sorted({k for _, k in labelled})
    lines = _header(["Family", "Metric"] + [f"{h} (k={k})" for k in ks for h in ("n", "B", "C", "Δ")])
    for model in sorted({m for m, _ in labelled}):
        same = ("p.episode_id IN (SELECT q.episode_id FROM predictions q WHERE q.model = ? AND q.context_k = ? "
                "AND q.context_label = 'fail' AND q.setting = p.setting)")
        per_k = {k: family_scores(con, "p.model = ? AND p.context_k = ? AND p.context_label = 'fail'", [model, k],
                                  main=False) for k in ks}
        base_k = {k: family_scores(con, f"p.model = ? AND {MAIN} AND {same}", [baseline, model, k]) for k in ks}
        for setting in sorted({s for sc in per_k.values() for s in sc.scores}):
            families = sorted({f for sc in per_k.values() for f in sc.scores.get(setting, {}).get(model, {})})
            for family in families:
                for metric in METRICS:
                    row = [f"{family_title(family)} ({model}, {setting_title(setting)})", arrow(metric)]
                    for k in ks:
                        n = per_k[k].n.get(setting, {}).get(model, {}).get(family, 0)
                        b = base_k[k].scores.get(setting, {}).get(baseline, {}).get(family, {}).get(metric, Cell(None))
                        c = per_k[k].scores.get(setting, {}).get(model, {}).get(family, {}).get(metric, Cell(None))
                        b, c = Cell(b.mean), Cell(c.mean)
                        _mark_best([b, c], metric)
                        delta = "—" if b.mean is None or c.mean is None else f"{c.mean - b.mean:+.{DIGITS[metric]}f}"
                        row += [f"{n}{'*' if 0 < n <= SMALL_N else ''}", b.text(metric, False, skipped=skipped),
                                c.text(metric, False, skipped=skipped), delta]
                    lines.append("| " + " | ".join(row) + " |")
    return lines


def controls_table(con) -> list[str]:
    """The matched-context controls (tab:context3_vs10_psnr): every model shown the same three rollouts
    (seeds 0-2, label `first3`) — the 10-slot model (10 -> 3) and the model trained with 3 slots (3 -> 3)."""
    rows = con.execute("""
        SELECT p.setting, p.family, p.model, count(*), avg(e.psnr), avg(e.ssim)
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE e.horizon = 'full' AND p.context_label = 'first3' GROUP BY ALL ORDER BY ALL""").fetchall()
    if not rows:
        return []
    models = sorted({r[2] for r in rows})
    by = {(r[0], r[1], r[2]): r[3:] for r in rows}
    lines = _header(["Setting", "Task family", "n"] + [f"{m} {h}" for m in models for h in ("PSNR ↑", "SSIM ↑")])
    for setting, family in sorted({(r[0], r[1]) for r in rows}):
        n = max(by.get((setting, family, m), (0,))[0] for m in models)
        psnr = [Cell(by.get((setting, family, m), (0, None, None))[1]) for m in models]
        ssim = [Cell(by.get((setting, family, m), (0, None, None))[2]) for m in models]
        _mark_best(psnr, "psnr")
        _mark_best(ssim, "ssim")
        cells = [t for p, q in zip(psnr, ssim) for t in (p.text("psnr", False), q.text("ssim", False))]
        lines.append(f"| {setting_title(setting)} | {family_title(family)} | {n} | " + " | ".join(cells) + " |")
    return lines


def failure_episode_table(con, order: list[str]) -> list[str]:
    """tab:failmix_277: failure episodes, PSNR (dB), start (first / perturbed frame) x family, 30-frame prefix and
    full rollout; each cell the mean of per-frame PSNR, then (in brackets) the mean over episodes of PSNR from the
    episode's mean MSE; n = test failure episodes; capped = full-rollout frames at the PSNR cap, per model."""
    rows = con.execute(f"""
        SELECT p.start_mode, p.family, p.model, e.horizon, avg(e.psnr), avg({PIXEL_SQL['psnr_mse']}),
               sum(e.n_psnr_capped), count(*)
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE p.outcome = 'failure' GROUP BY ALL ORDER BY ALL""").fetchall()
    if not rows:
        return []
    values = {(s, f, m, h): (v, v_mse) for s, f, m, h, v, v_mse, _, _ in rows}
    capped = {(s, f, m): c for s, f, m, h, _, _, c, _ in rows if h == "full"}
    counts = {(s, f): n for s, f, _, h, _, _, _, n in rows if h == "full"}
    present = {k[2] for k in values}
    models = [m for m in order if m in present] + sorted(present - set(order))
    models = sorted(models, key=lambda m: m != "failmix")  # Failmix first, as the paper
    horizons = (f"prefix{30}", "full")
    lines = _header(["Start", "Task", "n"] + [f"{m} ({'30 frames' if h != 'full' else 'full'})"
                                              for h in horizons for m in models] + ["capped"])
    for start in ("first", "perturbed"):
        for family in sorted({f for s, f, _, _ in values if s == start}):
            row = ["First frame" if start == "first" else "Perturbed frame", family_title(family),
                   str(counts.get((start, family), 0))]
            for h in horizons:
                pairs = [values.get((start, family, m, h), (None, None)) for m in models]
                cells = [Cell(v) for v, _ in pairs]
                _mark_best(cells, "psnr")
                row += [c.text("psnr", False) + ("" if v_mse is None else f" ({v_mse:.2f})")
                        for c, (_, v_mse) in zip(cells, pairs)]
            row.append(" / ".join(str(capped.get((start, family, m), 0)) for m in models))
            lines.append("| " + " | ".join(row) + " |")
    return lines


def goal_lines(con, main: ScoreSet, order: list[str]) -> list[str]:
    """The bench's goals, each `met` or `MISSED` with the numbers behind it (a goal without data: `no data`)."""
    ids = model_ids(con)  # `order` is baseline first, ours last (model_order)
    ours = order[-1] if order and ids.get(order[-1], "").startswith("vptwin-core") else None
    base = order[0] if order and ids.get(order[0], "").startswith("iws-action-only") else None
    lines = []

    def verdict(ok: bool | None) -> str:
        return "no data" if ok is None else ("met" if ok else "MISSED")

    for setting in sorted(main.scores):
        o = _family_mean(main, setting, ours, "psnr").mean if ours else None
        b = _family_mean(main, setting, base, "psnr").mean if base else None
        ok = None if o is None or b is None else o >= b + PSNR_GOAL_DB
        detail = "" if ok is None else f": {o:.2f} vs {b:.2f} dB ({o - b:+.2f})"
        lines.append(f"- VPTwin-Core >= action-only + {PSNR_GOAL_DB:.1f} dB, {setting_title(setting)}, "
                     f"family-averaged PSNR{detail} — **{verdict(ok)}**")
    references = [m for m in order if ids.get(m) in REFERENCES]
    for setting in sorted(main.scores):
        for model in [m for m in (base, ours) if m]:
            parts, oks = [], []
            for metric in ("psnr", "ssim"):
                v = _family_mean(main, setting, model, metric).mean
                refs = [(r, _family_mean(main, setting, r, metric).mean) for r in references]
                refs = [(r, x) for r, x in refs if x is not None]
                if v is None or len(refs) < len(REFERENCES):
                    oks.append(None)
                    continue
                oks.append(all(v > x for _, x in refs))
                digits = DIGITS[metric]
                parts.append(f"{LABELS[metric]} {v:.{digits}f} vs " + ", ".join(f"{r} {x:.{digits}f}" for r, x in refs))
            ok = None if None in oks else all(oks)
            detail = "" if ok is None else ": " + "; ".join(parts)
            lines.append(f"- {model} above {' and '.join(REFERENCES)} in PSNR and SSIM, {setting_title(setting)}, "
                         f"family-averaged{detail} — **{verdict(ok)}**")
    if ours:
        k0 = family_scores(con, f"p.model = ? AND p.context_k = 0 AND {MAIN}", [ours], main=False)
        k1 = family_scores(con, f"p.model = ? AND p.context_k = 1 AND {MAIN}", [ours], main=False)
        # the full k (10, or the bank's seed count) from the training seed(s) the k = 1 runs used, so the gain is
        # not a seed-to-seed difference
        full_k = con.execute(f"SELECT max(p.context_k) FROM predictions p WHERE p.model = ? AND {MAIN}",
                             [ours]).fetchone()[0]
        kf = family_scores(con, f"p.model = ? AND p.context_k = ? AND {MAIN} AND p.model_id IN (SELECT DISTINCT "
                                f"q.model_id FROM predictions q WHERE q.model = ? AND q.context_k = 1)",
                           [ours, full_k, ours], main=False)
        for setting in sorted(set(k0.scores) | set(k1.scores)) or ["—"]:
            a = _family_mean(k0, setting, ours, "psnr").mean
            c = _family_mean(k1, setting, ours, "psnr").mean
            ok = None if a is None or c is None else a < c
            detail = "" if ok is None else f": {a:.2f} vs {c:.2f} dB"
            lines.append(f"- k=0 below k=1 ({ours}), {setting_title(setting)}, PSNR{detail} — **{verdict(ok)}**")
            families = sorted(k1.scores.get(setting, {}).get(ours, {}))  # the full k on the families k = 1 covers
            z = _family_mean(kf, setting, ours, "psnr", families).mean
            ok = None if a is None or c is None or z is None else (c - a) > 0.5 * (z - a)
            detail = "" if ok is None else f": k=0 {a:.2f}, k=1 {c:.2f}, k={full_k} {z:.2f} dB"
            if ok is not None and z > a:
                detail += f" ({(c - a) / (z - a):.0%} of the gain)"
            lines.append(f"- k=1 recovers most (> 50 %) of the k={full_k} gain ({ours}), {setting_title(setting)}, "
                         f"PSNR{detail} — **{verdict(ok)}**")
    rows = con.execute("""
        SELECT p.start_mode, p.model, avg(e.psnr) FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE p.outcome = 'failure' AND p.family = 'open_close_drawer' AND e.horizon = 'full' GROUP BY ALL
        ORDER BY ALL""").fetchall()
    by = {(s, m): v for s, m, v in rows}
    for start in ("first", "perturbed"):
        f, s = by.get((start, "failmix")), by.get((start, ours)) if ours else None
        ok = None if f is None or s is None else f >= s
        detail = "" if ok is None else f": {f:.2f} vs {s:.2f} dB"
        lines.append(f"- failmix >= success-only on drawer failures, {start} frame, full horizon{detail} — "
                     f"**{verdict(ok)}**")
    return lines


def steps_table(steps: list[dict]) -> list[str]:
    """The bench's steps: number, title, the command, and the wall time of its last run. Where steps ran beside
    each other (`vptwin bench --jobs`), a second column gives each one's share of the run's wall time (every
    interval split equally among the steps running in it), so that column adds up to the time the run took.
    Where the steps' outputs came from more than one code version, a column names each step's; otherwise a line
    after the table names the one."""
    shares = [s.get("share", s["seconds"]) for s in steps]
    concurrent = any(abs(share - s["seconds"]) >= 0.05 for share, s in zip(shares, steps, strict=True))
    codes = [s.get("code") or "unrecorded" for s in steps]
    mixed = len(set(codes)) > 1
    lines = _header(["#", "Step", "Wall time (s)", *(["Share of the run (s)"] if concurrent else []),
                     *(["Code"] if mixed else []), "Command"])
    for s, share, code in zip(steps, shares, codes, strict=True):
        command = s["command"] if len(s["command"]) <= 160 else s["command"][:157] + "..."
        extra = [f"{share:.1f}"] if concurrent else []
        lines.append("| " + " | ".join([str(s["number"]), s["title"], f"{s['seconds']:.1f}", *extra,
                                         *([code] if mixed else []), f"`{command}`"]) + " |")
    total = [f"{sum(s['seconds'] for s in steps):.1f}", *([f"{sum(shares):.1f}"] if concurrent else []),
             *([""] if mixed else [])]
    lines.append("| | total | " + " | ".join(total) + " | |")
    if mixed:
        versions = sorted({v.strip() for code in codes for v in code.split(",")})  # a per-episode step: "a, b"
        return lines + ["", f"The steps' outputs come from {len(versions)} code versions: {', '.join(versions)} "
                            "(a step's key covers its parameters and inputs, not the code that ran it)."]
    return lines + ["", f"Every step's outputs come from code {codes[0]}."] if steps else lines


def critic_table(con) -> list[str]:
    """Success, precision, recall, F1 per planner and family (Table "Real-robot task success")."""
    rows = con.execute("SELECT planner, family, n_trials, tp, \"precision\", recall, f1, success_rate "
                       "FROM critic_scores ORDER BY ALL").fetchall()
    if not rows:
        return []
    families = sorted({r[1] for r in rows})
    planners = sorted({r[0] for r in rows})
    by = {(r[0], r[1]): r for r in rows}
    lines = _header(["Method"] + [f"{family_title(f)}: {c}" for f in families
                                  for c in ("Success", "Precision", "Recall", "F1")])
    best: dict[tuple[str, int], float] = {}
    for f in families:
        for i in range(4):
            vals = [_critic_value(by.get((p, f)), i) for p in planners]
            vals = [v for v in vals if v is not None]
            if len(vals) > 1:
                best[(f, i)] = max(vals)
    for p in planners:
        row = [p]
        for f in families:
            r = by.get((p, f))
            for i in range(4):
                value = _critic_value(r, i)
                if r is None:
                    text = ""
                elif i == 0:
                    text = f"{round(r[7] * r[2])}/{r[2]}"  # successes over all trials, decided or not
                else:
                    text = "na" if value is None else f"{value:.2f}"
                if value is not None and best.get((f, i)) == value:
                    text = f"**{text}**"
                row.append(text)
        lines.append("| " + " | ".join(row) + " |")
    # the confusion counts behind each ratio (tab:real_critic gives them in the text)
    counts = con.execute("SELECT planner, family, n_trials, n_decided, tp, fp, tn, fn FROM critic_scores "
                         "ORDER BY family, planner").fetchall()
    # beside each critic, the trivial one on the same trials: accepting every plan scores the base rate as its
    # precision (recall 1); and a Wilson interval on the precision, whose counts are small
    lines += ["", *_header(["Method", "Task family", "Trials", "Decided", "TP", "FP", "TN", "FN",
                            "Precision [95 % Wilson]", "Base rate = accept-all precision", "Accept-all F1"])]
    for planner, family, *numbers in counts:
        n_decided, tp, fp, tn, fn = numbers[1:]
        extra = ["—", "—", "—"]
        if n_decided:
            base = (tp + fn) / n_decided
            precision = "na"  # nothing accepted
            if tp + fp:
                lo, hi = wilson_interval(tp, tp + fp)
                precision = f"{tp / (tp + fp):.2f} [{lo:.2f}, {hi:.2f}]"
            extra = [precision, f"{base:.2f}", f"{2 * base / (1 + base):.2f}"]
        lines.append(f"| {planner} | {family_title(family)} | " + " | ".join(
            "—" if v is None else str(v) for v in numbers) + " | " + " | ".join(extra) + " |")
    return lines


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default)."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5
    return max(0.0, centre - half), min(1.0, centre + half)


def _critic_value(row, i: int) -> float | None:
    if row is None:
        return None
    if i == 0:
        return row[7]
    return row[3 + i]
