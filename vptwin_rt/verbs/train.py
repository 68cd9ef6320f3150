"""`vptwin train`: train VPTwin-Core (or its action-only baseline) for one task family from typed logs."""

from __future__ import annotations

import json

from vptwin_rt.cli import verb
from vptwin_rt.config.train import TrainConfig, TrainPolicyConfig
from vptwin_rt.device import resolve_device
from vptwin_rt.policy.train import demos_from_logs, train_policy
from vptwin_rt.predictor.config import make_config


@verb("train", help="Train the video predictor (stage 1 or 2) for one task family from logs", config=TrainConfig)
def train(c: TrainConfig) -> int:
    import torch

    from vptwin_rt.predictor.data import episodes_from_logs  # lazy: torch
    from vptwin_rt.predictor.training import train_stage1, train_stage2  # lazy: torch

    torch.set_num_threads(c.threads)
    device = resolve_device(c.device)  # a missing GPU is one line before the logs are read
    episodes, hashes = episodes_from_logs(c.logs, c.family, c.with_context, c.failmix, c.split_filter)
    progress = not c.quiet
    if c.stage == 1:
        result = train_stage1(episodes, c.out, make_config(c.model_config, image_size=c.image_side(episodes)),
                              c.family, c.steps, c.seed, c.resume, hashes, progress, device, c.precision)
    else:
        result = train_stage2(episodes, c.out, c.steps, c.seed, c.resume, c.stage2_context, c.context_slots, c.anchor,
                              c.stage1, hashes, progress, c.latent_cache, device, c.precision)
    summary = {"stage": result.stage, "out": str(result.out_dir), "steps": result.steps_done,
               "episodes": len(episodes), "failures": sum(ep.is_failure for ep in episodes),
               "first_loss": result.losses[0] if result.losses else None,
               "final_loss": result.losses[-1] if result.losses else None,
               "steps_per_second": round(result.steps_per_second, 3), "device": str(device),
               "precision": c.precision}
    if c.json:
        print(json.dumps(summary))
    else:
        print(f"stage {result.stage}: {result.steps_done} steps on {len(episodes)} episode(s) -> {result.out_dir}"
              + (f" (loss {summary['first_loss']:.4f} -> {summary['final_loss']:.4f})" if result.losses else ""))
    return 0


@verb("train-policy", help="Train the open-loop chunked-action policy baseline (ACT-style) on recorded demos",
      config=TrainPolicyConfig)
def train_policy_cmd(c: TrainPolicyConfig) -> int:
    import torch

    from vptwin_rt.policy.model import PolicyConfig  # lazy: torch

    torch.set_num_threads(c.threads)
    device = resolve_device(c.device)
    demos, hashes = demos_from_logs(c.logs, c.family, c.split_filter)
    config = PolicyConfig(image_size=c.image_size, chunk=c.chunk)
    result = train_policy(demos, c.out, c.family, config, c.steps, c.seed, c.batch, data_hashes=hashes,
                          progress=not c.quiet, device=device)
    summary = {"out": str(result.out_dir), "steps": result.steps, "episodes": result.episodes,
               "first_loss": result.losses[0], "final_loss": result.losses[-1],
               "seconds": round(result.seconds, 1)}
    if c.json:
        print(json.dumps(summary))
    else:
        print(f"policy: {result.steps} steps on {result.episodes} episode(s) -> {result.out_dir} "
              f"(L1 {summary['first_loss']:.4f} -> {summary['final_loss']:.4f})")
    return 0
