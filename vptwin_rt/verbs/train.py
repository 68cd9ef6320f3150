"""`vptwin train`: train VPTwin-Core (or its action-only baseline) for one task family from typed logs."""

from __future__ import annotations

import argparse
import json

from schemas.records import FAMILIES
from vptwin_rt.cli import add_latent_cache_arg, verb
from vptwin_rt.predictor.config import CONFIGS


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stage", type=int, choices=(1, 2), required=True,
                   help="1: encoder + consistency decoder; 2: dynamics (E, D frozen)")
    p.add_argument("--family", required=True, help="task family; logs of other families are skipped")
    p.add_argument("--logs", nargs="+", required=True, help="episode .mcap files or directories of them")
    p.add_argument("--out", required=True, help="checkpoint directory (stage 2 reads stage 1 from it)")
    p.add_argument("--context", choices=("sim", "none"), default="sim",
                   help="stage 2: sim = VPTwin-Core (rollout clips on channels); none = action-only IWS baseline")
    p.add_argument("--config", choices=tuple(CONFIGS), default="tiny", help="model size (stage 1; default tiny)")
    p.add_argument("--steps", type=int, help="total steps of this stage (default: the config's)")
    p.add_argument("--image-size", type=int, default=None,
                   help="stage 1: the model's frame side in px, a multiple of 16 (default: the logs' frame side, "
                        "so 64 px logs are not upsampled; stage 2 keeps stage 1's)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--resume", action="store_true", help="continue this stage from its last checkpoint")
    p.add_argument("--failmix", action="store_true",
                   help="also train on synthesized failure logs, sampled 50/50 with successes")
    p.add_argument("--stage1", metavar="DIR", help="stage 2: copy the frozen stage-1 weights from DIR")
    p.add_argument("--context-slots", type=int, help="stage 2: conditioning slots (default 10; 3 for '3 -> 3')")
    p.add_argument("--anchor", action=argparse.BooleanOptionalAction, default=None,
                   help="stage 2: feed the first observed latent on every slot (not in the paper; default: the "
                        "config's, on in tiny); --no-anchor also makes each step start from the previous slot")
    p.add_argument("--split", default="train",
                   help="train on episodes of this split only (default train; 'any' for every split)")
    add_latent_cache_arg(p)
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: the tiny nets gain little from more, and on a shared "
                        "2-core machine extra threads contend badly)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def _frame_side(episodes) -> int:
    """The logs' square frame side; logs of mixed or non-square sizes need an explicit --image-size."""
    from vptwin_rt.errors import VPTwinError

    shapes = {tuple(ep.observation.shape[1:3]) for ep in episodes}
    if len(shapes) != 1 or len({*next(iter(shapes))}) != 1:
        raise VPTwinError(f"the logs' frames are {', '.join(f'{w}x{h}' for h, w in sorted(shapes))}: pass "
                          "--image-size for the model's frame side")
    return shapes.pop()[0]


@verb("train", help="Train the video predictor (stage 1 or 2) for one task family from logs", args=_args)
def train(args: argparse.Namespace) -> int:
    from vptwin_rt.errors import VPTwinError
    from vptwin_rt.predictor.config import make_config
    from vptwin_rt.predictor.data import episodes_from_logs
    from vptwin_rt.predictor.training import train_stage1, train_stage2

    if args.steps is not None and args.steps < 1:
        raise VPTwinError(f"--steps must be at least 1, got {args.steps}")
    if args.stage == 2 and args.image_size is not None:
        raise VPTwinError("--image-size is for stage 1 (stage 2 uses the size its stage 1 was trained at)")
    if args.stage == 1 and args.latent_cache:
        raise VPTwinError("--latent-cache is for stage 2 (stage 1 trains the encoder it would key on)")
    if args.threads < 1:
        raise VPTwinError(f"--threads must be at least 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    with_context = args.stage == 2 and args.context == "sim"
    episodes, hashes = episodes_from_logs(args.logs, args.family, with_context, args.failmix,
                                          None if args.split == "any" else args.split)
    progress = not args.quiet
    if args.stage == 1:
        size = args.image_size if args.image_size is not None else _frame_side(episodes)
        if not 16 <= size <= 1024 or size % 16:
            raise VPTwinError(f"--image-size must be a multiple of 16 in 16..1024, got {size}"
                              + ("" if args.image_size is not None else " (the logs' frame side; pass --image-size)"))
        result = train_stage1(episodes, args.out, make_config(args.config, image_size=size), args.family, args.steps,
                              args.seed, args.resume, hashes, progress)
    else:
        result = train_stage2(episodes, args.out, args.steps, args.seed, args.resume, args.context,
                              args.context_slots, args.anchor, args.stage1, hashes, progress, args.latent_cache)
    summary = {"stage": result.stage, "out": str(result.out_dir), "steps": result.steps_done,
               "episodes": len(episodes), "failures": sum(ep.is_failure for ep in episodes),
               "first_loss": result.losses[0] if result.losses else None,
               "final_loss": result.losses[-1] if result.losses else None,
               "steps_per_second": round(result.steps_per_second, 3)}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"stage {result.stage}: {result.steps_done} steps on {len(episodes)} episode(s) -> {result.out_dir}"
              + (f" (loss {summary['first_loss']:.4f} -> {summary['final_loss']:.4f})" if result.losses else ""))
    return 0


def _policy_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--family", required=True, choices=FAMILIES, help="task family; logs of other families are skipped")
    p.add_argument("--logs", nargs="+", required=True, help="episode .mcap files or directories of them")
    p.add_argument("--out", required=True, help="policy checkpoint directory (config.json + policy.safetensors)")
    p.add_argument("--steps", type=int, default=2000, help="optimizer steps (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--batch", type=int, default=32, help="samples per step (default 32)")
    p.add_argument("--chunk", type=int, default=15, help="K: future actions predicted per step (default 15, 1 s)")
    p.add_argument("--image-size", type=int, default=64, help="policy input side in pixels (default 64)")
    p.add_argument("--split", default="train",
                   help="train on successful episodes of this split only (default train; 'any' for every split)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


@verb("train-policy", help="Train the open-loop chunked-action policy baseline (ACT-style) on recorded demos",
      args=_policy_args)
def train_policy_cmd(args: argparse.Namespace) -> int:
    from vptwin_rt.errors import VPTwinError
    from vptwin_rt.policy.model import PolicyConfig
    from vptwin_rt.policy.train import demos_from_logs, train_policy

    for name in ("steps", "batch", "chunk", "threads"):
        if getattr(args, name) < 1:
            raise VPTwinError(f"--{name} must be at least 1, got {getattr(args, name)}")
    if not 16 <= args.image_size <= 256 or args.image_size % 16:
        raise VPTwinError(f"--image-size must be a multiple of 16 in 16..256, got {args.image_size}")
    import torch

    torch.set_num_threads(args.threads)
    demos, hashes = demos_from_logs(args.logs, args.family, None if args.split == "any" else args.split)
    config = PolicyConfig(image_size=args.image_size, chunk=args.chunk)
    result = train_policy(demos, args.out, args.family, config, args.steps, args.seed, args.batch,
                          data_hashes=hashes, progress=not args.quiet)
    summary = {"out": str(result.out_dir), "steps": result.steps, "episodes": result.episodes,
               "first_loss": result.losses[0], "final_loss": result.losses[-1],
               "seconds": round(result.seconds, 1)}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"policy: {result.steps} steps on {result.episodes} episode(s) -> {result.out_dir} "
              f"(L1 {summary['first_loss']:.4f} -> {summary['final_loss']:.4f})")
    return 0
