"""bf16 autocast against float32 on one device (printed, not asserted): a tiny stage-1 training step (batch 8) and
VPTwin-Core inference (10 predicted frames), the two precisions interleaved round by round in the same run so a
busy machine slows both alike; the figure is the ratio of the fastest rounds. Untrained weights, so the frames'
largest difference says only that the path runs, not how far a trained model moves (scripts/gpu_check.sh
compares trained reconstructions).

    .venv/bin/python benchmarks/bench_precision.py [--device cpu|cuda] [--size 128] [--threads 1] [--rounds 6]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from bench_predictor import Meter, cpu_model

from vptwin_rt.device import PRECISIONS, autocast, resolve_device
from vptwin_rt.predictor.config import TinyConfig
from vptwin_rt.predictor.interface import PredictionRequest
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.predictors import LearnedPredictor
from vptwin_rt.predictor.synthetic import synthetic_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=6)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    meter = Meter(device)
    print(f"cpu: {cpu_model()}, {torch.get_num_threads()} torch threads; device {device}; tiny at {args.size} px, "
          f"fastest of {args.rounds} interleaved rounds")
    config = TinyConfig(image_size=args.size)
    torch.manual_seed(0)
    model = VPTwinCore(config).to(device)
    generator = torch.Generator().manual_seed(0)
    images = (torch.rand(config.stage1_batch, 3, args.size, args.size) * 2 - 1).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def train_step(precision: str) -> None:
        with autocast(device, precision):
            loss = model.stage1_loss(images, generator)
        opt.zero_grad()
        loss.backward()
        opt.step()

    episode = synthetic_episodes(1, frames=11, size=args.size, seeds=10)[0]
    seeds = np.stack([episode.conditioning[k] for k in episode.conditioning_order])
    request = PredictionRequest(episode.observation[:1], episode.actions, seeds, episode.conditioning_order, 15.0)
    predictors = {p: LearnedPredictor(model, p, "", precision=p) for p in PRECISIONS}
    step = {p: [] for p in PRECISIONS}
    infer = {p: [] for p in PRECISIONS}
    for _ in range(args.rounds):
        for p in PRECISIONS:
            model.train()
            step[p].append(meter.best_of(lambda p=p: train_step(p), 1))
            model.eval()
            infer[p].append(meter.best_of(lambda p=p: predictors[p].predict(request), 1))
    frames = {p: predictors[p].predict(request).astype(int) for p in PRECISIONS}
    f32, bf16 = PRECISIONS
    print(f"  stage-1 step (batch {config.stage1_batch}): float32 {1000 * min(step[f32]):7.1f} ms, bf16 "
          f"{1000 * min(step[bf16]):7.1f} ms: bf16 takes {min(step[bf16]) / min(step[f32]):.2f}x")
    print(f"  VPTwin-Core inference: float32 {10 / min(infer[f32]):6.2f} frames/s, bf16 {10 / min(infer[bf16]):6.2f} "
          f"frames/s: bf16 takes {min(infer[bf16]) / min(infer[f32]):.2f}x; frames differ by at most "
          f"{int(np.abs(frames[f32] - frames[bf16]).max())} grey levels")


if __name__ == "__main__":
    main()
