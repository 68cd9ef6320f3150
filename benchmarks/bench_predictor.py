"""VPTwin-Core speed on this machine (printed, not asserted).

Tiny config at 128 x 128 (or `--size`): autoregressive inference frames/s through `Predictor.predict` (encode,
one dynamics jump per frame, three decoder jumps per frame), against the copy-last reference measured in the
same run, and training steps/s of both stages. Untrained weights: speed does not depend on training.
Stage 2 is timed twice, alternately: with the own-history rollouts as training runs them (only the new slots
through F, against the cached history: `dynamics.SlotCache`) and with the whole window run every step, as
before that cache (the ratio of the two is what the cache saves; both compute the same frames).

    .venv/bin/python benchmarks/bench_predictor.py [--threads 2] [--frames 40] [--size 128]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from unittest import mock

import numpy as np
import torch

from vptwin_rt.predictor import training
from vptwin_rt.predictor.config import TinyConfig
from vptwin_rt.predictor.data import Stage1Data, Stage2Data
from vptwin_rt.predictor.inference import rollout_latents
from vptwin_rt.predictor.interface import PredictionRequest, load_predictor
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.predictors import LearnedPredictor
from vptwin_rt.predictor.synthetic import synthetic_episodes

STAGE2_STEPS = 40


def best_of(fn, repeats: int) -> float:
    """Fastest of `repeats` wall-clock runs (the machine is shared: the minimum is the least disturbed)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=128, help="frame width = height in px (the bench's scales)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = TinyConfig(image_size=args.size)
    episode = synthetic_episodes(1, frames=args.frames, size=args.size, seeds=10)[0]
    seeds = np.stack([episode.conditioning[k] for k in episode.conditioning_order])
    request = PredictionRequest(episode.observation[:1], episode.actions, seeds, episode.conditioning_order, 15.0)
    n_pred = args.frames - 1
    print(f"threads={args.threads}, {n_pred} predicted frames at {args.size}x{args.size}, best of {args.repeats}")

    copy_s = best_of(lambda: load_predictor("copy-last").predict(request), args.repeats)
    for slots, label in ((10, "VPTwin-Core (10 rollout slots)"), (0, "action-only IWS baseline")):
        torch.manual_seed(0)
        from dataclasses import replace

        model = VPTwinCore(replace(config, context_slots=slots)).eval()
        predictor = LearnedPredictor(model, label, "")
        seconds = best_of(lambda p=predictor: p.predict(request), args.repeats)
        print(f"  {label:34s} {n_pred / seconds:7.1f} fps  ({1000 * seconds / n_pred:6.1f} ms/frame; "
              f"copy-last {n_pred / copy_s:9.0f} fps, ratio {seconds / copy_s:8.0f}x)")

    episodes = synthetic_episodes(4, frames=30, size=args.size, seeds=10)
    generator = torch.Generator().manual_seed(0)
    with tempfile.TemporaryDirectory():
        model = VPTwinCore(config)
        opt = torch.optim.AdamW(model.parameters(), lr=config.lr)
        stage1 = Stage1Data(episodes, config)
        stage2 = Stage2Data(episodes, model)

        def step(loss_fn) -> None:
            opt.zero_grad()
            loss_fn().backward()
            opt.step()

        s1 = best_of(lambda: step(lambda: model.stage1_loss(stage1.batch(config.stage1_batch, generator),
                                                            generator)), args.repeats + 2)
        # Stage-2 steps differ (short prefixes, own-history rollouts in half of them): the mean of many, not
        # the best of a few, over two alternating rounds of each rollout.
        def whole_window(model_, *args, **kwargs):
            return rollout_latents(model_, *args[:4], generator=args[4], step=model_.dynamics_window, **kwargs)

        spent = {"cached": 0.0, "whole": 0.0}
        for _ in range(2):
            for name in spent:
                with mock.patch.object(training, "rollout_latents",
                                       rollout_latents if name == "cached" else whole_window):
                    started = time.perf_counter()
                    for _ in range(STAGE2_STEPS // 2):
                        step(lambda: training.stage2_batch_loss(model, stage2, generator))
                    spent[name] += time.perf_counter() - started
        s2, s2_whole = spent["cached"] / STAGE2_STEPS, spent["whole"] / STAGE2_STEPS
    print(f"  training stage 1 (batch {config.stage1_batch}): {1 / s1:5.2f} steps/s -> "
          f"{config.stage1_steps} steps in {config.stage1_steps * s1 / 60:5.1f} min")
    print(f"  training stage 2 (batch {config.stage2_batch}, 10 slots, own history {config.own_history_steps}, "
          f"mean of {STAGE2_STEPS} steps): {1 / s2:5.2f} steps/s -> "
          f"{config.stage2_steps} steps in {config.stage2_steps * s2 / 60:5.1f} min")
    print(f"  the same with the whole window run every rollout step: {1 / s2_whole:5.2f} steps/s "
          f"(the cached rollout takes {s2 / s2_whole:.2f}x its time per step)")


if __name__ == "__main__":
    main()
