"""PNG plots of the metric tables (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from evaluator.paper_tables import family_title, setting_title  # noqa: E402
from replay.log import open_log  # noqa: E402
from vptwin_rt.errors import VPTwinError  # noqa: E402
from vptwin_rt.files import atomic_path  # noqa: E402

TIMELINE_BINS = 20
STRIP_POINTS = (0.0, 0.5, 1.0)


def psnr_timeline(con, out: Path, order: list[str]) -> Path | None:
    """Mean PSNR over the episode timeline (percent of the episode), one line per model, one panel per family."""
    rows = con.execute("""
        SELECT p.setting, p.family, p.model, f.progress, f.psnr
        FROM frame_metrics f JOIN predictions p USING (pred_path, name)
        WHERE p.start_mode = 'first' AND p.context_label = '' AND coalesce(p.outcome, '') <> 'failure'
          AND p.context_k = (SELECT max(q.context_k) FROM predictions q WHERE q.model = p.model
                             AND q.context_label = '' AND q.start_mode = 'first'
                             AND coalesce(q.outcome, '') <> 'failure')""").fetchall()
    if not rows:
        return None
    data: dict = defaultdict(lambda: defaultdict(list))
    for setting, family, model, progress, psnr in rows:
        data[(setting, family)][model].append((progress, psnr))
    panels = sorted(data)
    cols = min(3, len(panels))
    n_rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(n_rows, cols, figsize=(max(6.0, 4.2 * cols), 3.4 * n_rows), squeeze=False)
    edges = np.linspace(0, 1, TIMELINE_BINS + 1)
    for ax, panel in zip(axes.flat, panels):
        for model in [m for m in order if m in data[panel]]:
            pts = np.asarray(data[panel][model])
            which = np.clip(np.digitize(pts[:, 0], edges) - 1, 0, TIMELINE_BINS - 1)
            centres, means = [], []
            for b in range(TIMELINE_BINS):
                sel = pts[which == b, 1]
                if len(sel):
                    centres.append(100 * (edges[b] + edges[b + 1]) / 2)
                    means.append(sel.mean())
            ax.plot(centres, means, marker="o", markersize=3, label=model)
        ax.set_title(f"{family_title(panel[1])} ({setting_title(panel[0])})", fontsize=10)
        ax.set_xlabel("episode progress (%)")
        ax.set_ylabel("PSNR (dB)")
        ax.set_xlim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle("PSNR over the episode timeline (mean over test episodes)", fontsize=11)
    fig.tight_layout()
    path = out / "psnr_timeline.png"
    with atomic_path(path) as tmp:  # a reader never sees half a PNG
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def metric_vs_k(con, out: Path, order: list[str], metric: str = "psnr") -> Path | None:
    """Family-averaged metric as a function of the context count k, per model shown several k."""
    rows = con.execute(f"""
        SELECT p.setting, p.model, p.context_k, p.family, avg(e.{metric})
        FROM episode_metrics e JOIN predictions p USING (pred_path, name)
        WHERE e.horizon = 'full' AND p.uses_seeds AND p.context_label = '' AND p.start_mode = 'first'
          AND coalesce(p.outcome, '') <> 'failure'
        GROUP BY ALL ORDER BY ALL""").fetchall()
    by_family: dict = defaultdict(lambda: defaultdict(dict))
    for setting, model, k, family, value in rows:
        by_family[(setting, model)][k][family] = value
    series: dict = {}
    for key, ks in by_family.items():  # every k on the same families, as the table (the main run covers more)
        common = set.intersection(*(set(fams) for fams in ks.values()))
        if len(ks) > 1 and common:
            series[key] = {k: [fams[f] for f in sorted(common)] for k, fams in ks.items()}
    if not series:
        return None
    settings = sorted({s for s, _ in series})
    fig, axes = plt.subplots(1, len(settings), figsize=(5 * len(settings), 3.6), squeeze=False)
    for ax, setting in zip(axes.flat, settings):
        for model in [m for m in order if (setting, m) in series]:
            ks = sorted(series[(setting, model)])
            means = [np.mean(series[(setting, model)][k]) for k in ks]
            stds = [np.std(series[(setting, model)][k]) for k in ks]
            ax.errorbar(ks, means, yerr=stds, marker="o", capsize=3, label=model)
        ax.set_xticks(sorted({k for (s, _), ks in series.items() if s == setting for k in ks}))
        ax.set_title(f"{setting_title(setting)}: {metric.upper()} vs context rollouts k", fontsize=10)
        ax.set_xlabel("distinct simulation rollouts k")
        ax.set_ylabel(f"{metric.upper()} (family mean ± std)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / f"{metric}_vs_k.png"
    with atomic_path(path) as tmp:  # a reader never sees half a PNG
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def frame_strips(con, out: Path, order: list[str]) -> list[Path]:
    """Per family, one test episode: real vs each model vs sim seed 0 at 0 / 50 / 100 % of the prediction."""
    rows = con.execute("""
        SELECT p.family, p.episode_id, p.model, p.name, p.pred_path, p.source_path, p.rollouts_path
        FROM predictions p WHERE p.start_mode = 'first' AND p.context_label = ''
          AND coalesce(p.outcome, '') <> 'failure'
        ORDER BY p.family, p.episode_id, p.model, p.name""").fetchall()
    by_family: dict = defaultdict(list)
    for row in rows:
        by_family[row[0]].append(row)
    written = []
    for family, items in sorted(by_family.items()):
        episode = items[0][1]
        items = [r for r in items if r[1] == episode]
        per_model = {}
        for r in items:
            per_model.setdefault(r[2], r)  # the first run (name) of each model
        try:
            strip = _strip_images(per_model, [m for m in order if m in per_model])
        except (VPTwinError, OSError):
            continue  # logs moved since eval: no strip for this family
        path = out / f"strip_{family}.png"
        _draw_strip(strip, f"{family_title(family)} — {episode}", path)
        written.append(path)
    return written


def _strip_images(per_model: dict, models: list[str]) -> list[tuple[str, list[np.ndarray]]]:
    first = per_model[models[0]]
    with open_log(first[4]) as log:
        t_pred, _ = log.prediction_frames(first[3])
    picks = [t_pred[int(round(p * (len(t_pred) - 1)))] for p in STRIP_POINTS]
    with open_log(first[5]) as src:
        t_real, real = src.frames()
    rows = [("real", [real[int(np.searchsorted(t_real, t))] for t in picks])]
    for model in models:
        _, _, _, name, pred_path, _, _ = per_model[model]
        with open_log(pred_path) as log:
            t, frames = log.prediction_frames(name)
        rows.append((model, [frames[int(np.searchsorted(t, p))] for p in picks]))
    rollouts = first[6]
    if rollouts and Path(rollouts).is_file():
        with open_log(rollouts) as bank:
            if 0 in bank.seed_ids():
                t_seed, seed0 = bank.seed_frames(0)
                rows.append(("sim seed 0", [seed0[int(np.searchsorted(t_seed, p))] for p in picks]))
    return rows


def _draw_strip(rows: list[tuple[str, list[np.ndarray]]], title: str, path: Path) -> None:
    n_rows, n_cols = len(rows), len(STRIP_POINTS)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.2 * n_cols + 1.2, 2.2 * n_rows), squeeze=False)
    for r, (label, images) in enumerate(rows):
        for c, image in enumerate(images):
            ax = axes[r, c]
            ax.imshow(image, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"{int(STRIP_POINTS[c] * 100)} %", fontsize=10)
            if c == 0:
                ax.set_ylabel(label, fontsize=10)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    with atomic_path(path) as tmp:  # a reader never sees half a PNG
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
