"""VPTwin-Core speed on this machine (printed, not asserted).

A config (`--config tiny|paper`) at 128 x 128 (or `--size`) on a device (`--device cpu|cuda[:N]|auto`, in
`--precision float32|bf16`): autoregressive inference frames/s through `Predictor.predict` (encode, one dynamics
jump per frame, three decoder jumps per frame), against the copy-last reference measured in the same run, and
training steps/s of both stages at the config's batch sizes, each with its peak memory: on CUDA the most the
phase allocated (`torch.cuda.max_memory_allocated`), on the CPU the process's peak resident set so far
(`ru_maxrss`, which only grows: a phase's figure includes the phases before it). Untrained weights: speed does
not depend on training. The header names the CPU, torch's threads and the device, so figures from different
machines can be told apart.

Stage 2 is timed twice, alternately: with the own-history rollouts as training runs them (only the new slots
through F, against the cached history: `dynamics.SlotCache`) and with the whole window run every step, as
before that cache (the ratio of the two is what the cache saves; both compute the same frames). The paper config
has no own-history rollouts, so there the two rows time the same step.

    .venv/bin/python benchmarks/bench_predictor.py [--threads 2] [--frames 40] [--size 128]
    .venv/bin/python benchmarks/bench_predictor.py --device cuda --config paper [--precision bf16]
    .venv/bin/python benchmarks/bench_predictor.py --config paper --frames 3 --repeats 1 --stage2-steps 2  # a CPU
"""

from __future__ import annotations

import argparse
import platform
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from unittest import mock

import numpy as np
import torch

from vptwin_rt.device import PRECISIONS, autocast, resolve_device
from vptwin_rt.predictor import training
from vptwin_rt.predictor.config import CONFIGS, make_config
from vptwin_rt.predictor.data import Stage1Data, Stage2Data
from vptwin_rt.predictor.inference import rollout_latents
from vptwin_rt.predictor.interface import PredictionRequest, load_predictor
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.predictors import LearnedPredictor
from vptwin_rt.predictor.synthetic import synthetic_episodes


def cpu_model() -> str:
    """The CPU's name from /proc/cpuinfo (the platform's where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def duration(seconds: float) -> str:
    """Minutes, or hours / days where minutes would be a long number (the paper's million steps)."""
    if seconds < 7200:
        return f"{seconds / 60:5.1f} min"
    return f"{seconds / 3600:5.1f} h" if seconds < 3 * 86400 else f"{seconds / 86400:5.1f} days"


class Meter:
    """Wall time and peak memory of one phase on `device` (see the module doc for what the memory figure is)."""

    def __init__(self, device: torch.device):
        self.device = device

    def sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def start(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(self.device)

    def peak(self) -> str:
        if self.device.type == "cuda":
            return f"peak {torch.cuda.max_memory_allocated(self.device) / 2**20:7.0f} MiB allocated on the GPU"
        return f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10:7.0f} MiB (process so far)"

    def best_of(self, fn, repeats: int) -> float:
        """Fastest of `repeats` wall-clock runs (the machine is shared: the minimum is the least disturbed)."""
        times = []
        for _ in range(repeats):
            self.sync()
            start = time.perf_counter()
            fn()
            self.sync()
            times.append(time.perf_counter() - start)
        return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    parser.add_argument("--config", default="tiny", choices=[c for c in CONFIGS if c != "micro"])
    parser.add_argument("--precision", default="float32", choices=PRECISIONS)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=128, help="frame width = height in px (the bench's scales)")
    parser.add_argument("--stage2-steps", type=int, default=40, help="stage-2 steps timed each way (default 40)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    meter = Meter(device)
    config = make_config(args.config, image_size=args.size)
    on = str(device) + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else "")
    print(f"cpu: {cpu_model()}, {torch.get_num_threads()} torch threads; device {on}; torch {torch.__version__}")
    episode = synthetic_episodes(1, frames=args.frames, size=args.size, seeds=10)[0]
    seeds = np.stack([episode.conditioning[k] for k in episode.conditioning_order])
    request = PredictionRequest(episode.observation[:1], episode.actions, seeds, episode.conditioning_order, 15.0)
    n_pred = args.frames - 1
    print(f"config {config.name}, {args.precision}: {n_pred} predicted frames at {args.size}x{args.size}, best of "
          f"{args.repeats}")

    copy_s = meter.best_of(lambda: load_predictor("copy-last").predict(request), args.repeats)
    for slots, label in ((10, "VPTwin-Core (10 rollout slots)"), (0, "action-only IWS baseline")):
        torch.manual_seed(0)
        model = VPTwinCore(replace(config, context_slots=slots)).to(device).eval()
        predictor = LearnedPredictor(model, label, "", precision=args.precision)
        meter.start()
        seconds = meter.best_of(lambda p=predictor: p.predict(request), args.repeats)
        print(f"  {label:34s} {n_pred / seconds:7.2f} fps  ({1000 * seconds / n_pred:6.1f} ms/frame; "
              f"copy-last {n_pred / copy_s:9.0f} fps, ratio {seconds / copy_s:8.0f}x); {meter.peak()}")
        del model, predictor

    episodes = synthetic_episodes(4, frames=max(30, config.horizon + 2), size=args.size, seeds=10)
    generator = torch.Generator().manual_seed(0)
    with tempfile.TemporaryDirectory():
        model = VPTwinCore(config).to(device)
        opt = torch.optim.AdamW(model.parameters(), lr=config.lr)
        stage1 = Stage1Data(episodes, config, device)
        stage2 = Stage2Data(episodes, model)

        def step(loss_fn) -> None:
            opt.zero_grad()
            with autocast(device, args.precision):
                loss = loss_fn()
            loss.backward()
            opt.step()

        meter.start()
        s1 = meter.best_of(lambda: step(lambda: model.stage1_loss(stage1.batch(config.stage1_batch, generator),
                                                                  generator)), args.repeats + 2)
        s1_peak = meter.peak()

        # Stage-2 steps differ (short prefixes, own-history rollouts in half of them): the mean of many, not
        # the best of a few, over two alternating rounds of each rollout.
        def whole_window(model_, *args_, **kwargs):
            return rollout_latents(model_, *args_[:4], generator=args_[4], step=model_.dynamics_window, **kwargs)

        spent = {"cached": 0.0, "whole": 0.0}
        per_round = max(1, args.stage2_steps // 2)
        meter.start()
        for _ in range(2):
            for name in spent:
                with mock.patch.object(training, "rollout_latents",
                                       rollout_latents if name == "cached" else whole_window):
                    meter.sync()
                    started = time.perf_counter()
                    for _ in range(per_round):
                        step(lambda: training.stage2_batch_loss(model, stage2, generator))
                    meter.sync()
                    spent[name] += time.perf_counter() - started
        n2 = 2 * per_round
        s2, s2_whole = spent["cached"] / n2, spent["whole"] / n2
    print(f"  training stage 1 (batch {config.stage1_batch}): {1 / s1:6.2f} steps/s -> "
          f"{config.stage1_steps} steps in {duration(config.stage1_steps * s1)}; {s1_peak}")
    print(f"  training stage 2 (batch {config.stage2_batch}, {config.context_slots} slots, own history "
          f"{config.own_history_steps if config.own_history_prob else 0}, mean of {n2} steps): {1 / s2:6.2f} steps/s "
          f"-> {config.stage2_steps} steps in {duration(config.stage2_steps * s2)}; {meter.peak()}")
    print(f"  the same with the whole window run every rollout step: {1 / s2_whole:6.2f} steps/s "
          f"(the cached rollout takes {s2 / s2_whole:.2f}x its time per step)")


if __name__ == "__main__":
    main()
