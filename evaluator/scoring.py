"""Per-stream pixel metrics (frame and episode rows) and pooled FID / FVD rows of one group."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from evaluator.metrics import (
    FeatureCache,
    LpipsScorer,
    SmallSampleWarning,
    WeightsConfig,
    episode_scores,
    frame_scores,
    pooled_fid,
    pooled_fvd,
)
from evaluator.metrics.frechet import PooledScore
from evaluator.streams import Stream, load_frames
from schemas.tables import GROUP_COLUMNS
from vptwin_rt.device import resolve_device
from vptwin_rt.errors import VPTwinError

PREFIX_FRAMES = 30  # the failure ablation's "30 frames" horizon
HORIZONS = ("full", f"prefix{PREFIX_FRAMES}")


def score_stream(stream: Stream, lpips: LpipsScorer | None, lpips_skip: str) -> tuple[list[dict], list[dict]]:
    """(frame_metrics rows, episode_metrics rows) of one stream, {column: value}."""
    row = stream.row
    scores = frame_scores(stream.pred, stream.real)
    lpips_values = lpips(stream.pred, stream.real) if lpips is not None else None
    row["lpips_status"], row["lpips_reason"] = ("ok", "") if lpips is not None else ("skipped", lpips_skip)
    n_total = max(row["n_source_frames"] - 1, 1)
    frames = []
    for i, frame_index in enumerate(stream.times):
        frames.append({"pred_path": row["pred_path"], "name": row["name"], "frame_index": int(frame_index),
                       "step": i + 1, "t_ns": int(stream.t_ns[i]), "progress": float(frame_index) / n_total,
                       "mse": float(scores.mse[i]), "psnr": float(scores.psnr[i]), "ssim": float(scores.ssim[i]),
                       "uiqi": float(scores.uiqi[i]),
                       "lpips": None if lpips_values is None else float(lpips_values[i])})
    episodes = []
    for horizon in HORIZONS:
        count = len(scores) if horizon == "full" else min(PREFIX_FRAMES, len(scores))
        part = type(scores)(scores.mse[:count], scores.psnr[:count], scores.ssim[:count], scores.uiqi[:count])
        summary = episode_scores(part, 0)
        episodes.append({
            **{c: row[c] for c in ("pred_path", "name", "episode_id", "family", "setting", "model", "context_k",
                                   "start_mode", "eval_seed", "context_label")},
            "horizon": horizon, "n_frames": summary.n_frames, "n_conditioning": row["n_context"],
            "mse": summary.mse, "psnr": summary.psnr, "ssim": summary.ssim, "uiqi": summary.uiqi,
            "lpips": None if lpips_values is None else float(np.mean(lpips_values[:count])),
            "n_psnr_capped": summary.n_psnr_capped,
        })
    return frames, episodes


def score_stream_job(stream: Stream, size: int, lpips_weights: WeightsConfig | None, lpips_skip: str,
                     device: str = "cpu") -> tuple[dict[str, Any], list[dict], list[dict]]:
    """Load and score one stream in a worker (a Ray task; LPIPS on `device`, as the worker resolves it): (its
    updated row, frame rows, episode rows)."""
    load_frames(stream, size)
    lpips = LpipsScorer(lpips_weights, device=resolve_device(device)) if lpips_weights is not None else None
    frames, episodes = score_stream(stream, lpips, lpips_skip)
    return stream.row, frames, episodes


def pooled_rows(key: tuple, streams: list[Stream], extractors: dict[str, Any], skipped: dict[str, str],
                 cache: FeatureCache, warnings_out: list[str]) -> list[dict]:
    """FID and FVD rows of one pooled group, {column: value} but the group's inputs hash (skipped rows say why);
    small-sample warnings go to warnings_out."""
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
                    warnings_out.append(f"{group}: {w.message}")
        rows.append({**dict(zip(GROUP_COLUMNS, key)), "metric": metric, "status": score.status, "value": score.value,
                     "n_real": score.n_real, "n_fake": score.n_fake, "unit": score.unit,
                     "feature_dim": score.feature_dim, "n_episodes": len(streams), "notes": list(score.notes),
                     "protocol": score.protocol})
    return rows
