"""Pixel-metric and LPIPS throughput at 128x128 (printed, never asserted).

    .venv/bin/python benchmarks/bench_metrics.py [--frames 96] [--repeats 5] [--threads 2]

Compares evaluator.metrics.pixel.frame_scores (MSE + PSNR + SSIM + UIQI, batched separable convolutions)
with TorchMetrics' functional PSNR + SSIM + UIQI called frame by frame, in the same run, best of N repeats.
The baseline gets ready-made float tensors (converted the natural way from (N, H, W, 3) arrays, which
leaves them channels-last, TorchMetrics' fastest layout here); ours includes the numpy -> tensor conversion.
The three runs alternate within each repeat, so a change in machine load affects them alike. LPIPS uses the
AlexNet file from the torch hub cache when present, else a random stand-in with the same architecture in a
temporary TORCH_HOME (same speed, meaningless values).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch


def tabletop_like_frames(n: int, size: int = 128, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth low-frequency scenes (like rendered tabletops) and a noisy, slightly shifted prediction."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((n, size // 16, size // 16, 3))
    target = np.kron(coarse, np.ones((1, 16, 16, 1)))
    target = np.clip(target + rng.normal(0, 0.02, target.shape), 0, 1)
    pred = np.clip(np.roll(target, 2, axis=2) + rng.normal(0, 0.03, target.shape), 0, 1)
    return (pred * 255).round().astype(np.uint8), (target * 255).round().astype(np.uint8)


def rendered_like_frames(n: int, size: int = 128, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free renders: flat table and background with a few boxes (flat windows take the exact UIQI path)."""
    rng = np.random.default_rng(seed)
    target = np.zeros((n, size, size, 3), dtype=np.uint8)
    target[:, : size // 3] = (90, 110, 140)  # wall
    target[:, size // 3 :] = (150, 120, 90)  # table
    pred = target.copy()
    for i in range(n):
        for frame, shift in ((target, 0), (pred, 2)):
            top, left = rng.integers(size // 3, size - 30, 2)
            frame[i, top + shift : top + shift + 24, left : left + 24] = rng.integers(0, 256, 3)
    return pred, target


def interleaved_best_times(runs: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Best wall time of each run; the runs alternate within every repeat so load drift hits all alike."""
    for run in runs.values():
        run()  # warm-up (allocator, kernels)
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeats):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def bench_pixel(pred: np.ndarray, target: np.ndarray, repeats: int) -> None:
    from torchmetrics.functional.image import (
        peak_signal_noise_ratio,
        structural_similarity_index_measure,
        universal_image_quality_index,
    )

    from evaluator.metrics.pixel import frame_scores

    n = len(pred)
    pred_t = torch.from_numpy(pred).permute(0, 3, 1, 2).float() / 255
    target_t = torch.from_numpy(target).permute(0, 3, 1, 2).float() / 255

    def torchmetrics_frame_by_frame() -> None:
        for i in range(n):
            p, t = pred_t[i : i + 1], target_t[i : i + 1]
            peak_signal_noise_ratio(p, t, data_range=1.0)
            structural_similarity_index_measure(p, t, data_range=1.0)
            universal_image_quality_index(p, t)

    def torchmetrics_batched() -> None:
        for i in range(0, n, 16):
            p, t = pred_t[i : i + 16], target_t[i : i + 16]
            peak_signal_noise_ratio(p, t, data_range=1.0, dim=(1, 2, 3), reduction="none")
            structural_similarity_index_measure(p, t, data_range=1.0, reduction="none")
            universal_image_quality_index(p, t, reduction="none")

    with torch.inference_mode():
        best = interleaved_best_times({
            "baseline": torchmetrics_frame_by_frame,
            "batched": torchmetrics_batched,
            "ours": lambda: frame_scores(pred, target),
        }, repeats)
    baseline, batched_tm, ours = best["baseline"], best["batched"], best["ours"]
    print(f"pixel metrics, {n} frames {pred.shape[1]}x{pred.shape[2]}, best of {repeats}:")
    print(f"  TorchMetrics PSNR+SSIM+UIQI frame by frame: {n / baseline:8.1f} frames/s  (baseline)")
    print(f"  TorchMetrics PSNR+SSIM+UIQI batched (16):   {n / batched_tm:8.1f} frames/s"
          f"  ({baseline / batched_tm:.2f}x)")
    print(f"  evaluator frame_scores MSE+PSNR+SSIM+UIQI:  {n / ours:8.1f} frames/s  ({baseline / ours:.2f}x)")


def bench_lpips(pred: np.ndarray, target: np.ndarray, repeats: int) -> None:
    from evaluator.metrics.lpips import LpipsScorer
    from evaluator.metrics.weights import LPIPS_ALEXNET, find

    if find(LPIPS_ALEXNET) is not None:
        scorer, source = LpipsScorer(), "hub-cache weights"
    else:
        import torchvision

        stand_in_home = tempfile.mkdtemp(prefix="bench-torch-home-")
        checkpoints = Path(stand_in_home, "hub", "checkpoints")
        checkpoints.mkdir(parents=True)
        torch.save(torchvision.models.alexnet(weights=None).state_dict(), checkpoints / LPIPS_ALEXNET.file_name)
        os.environ["TORCH_HOME"] = stand_in_home
        scorer, source = LpipsScorer(), "random stand-in weights"
    seconds = interleaved_best_times({"lpips": lambda: scorer(pred, target)}, repeats)["lpips"]
    print(f"LPIPS alex ({source}), batch {scorer.batch_size}: {len(pred) / seconds:8.1f} pairs/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the project allows at most 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    pred, target = tabletop_like_frames(args.frames)
    print("noisy camera-like frames:")
    bench_pixel(pred, target, args.repeats)
    print("noise-free rendered frames with flat regions:")
    bench_pixel(*rendered_like_frames(args.frames), args.repeats)
    bench_lpips(pred, target, args.repeats)


if __name__ == "__main__":
    main()
