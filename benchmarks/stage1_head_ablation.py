"""Which cause broke the three-jump decoder (printed, not asserted): the same compact decoder, budget and
inference-pair sampling, with (a) the network's output used as v directly and the paper's two-term objective
MSE(G(x_t,t,s), x_s) + MSE(G(x_s,s,0), x0), or (b) the x0 head with `landing_v` (the shipped Stage 1).
Reconstruction of every 10th frame of the val split at 1 and 3 jumps.

    .venv/bin/python benchmarks/stage1_head_ablation.py --logs data/grasp --family grasp_cup --steps 600
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F
from predictor_results import reconstruction, split_frames

from vptwin_rt.predictor.config import TinyConfig
from vptwin_rt.predictor.data import Stage1Data, episodes_from_logs
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.training import lr_factor


def v_head_loss(model: VPTwinCore, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    sched = model.schedule
    z = model.encode(images)
    t, s = model.stage1_pairs(images.shape[0], generator)
    eps = sched.noise(images.shape, generator)
    x_t, x_s = sched.add_noise(images, t, eps), sched.add_noise(images, s, eps)
    first = F.mse_loss(sched.jump(x_t, model.decoder(x_t, t, s, z), t, s), x_s)
    zero = torch.zeros_like(s)
    return first + F.mse_loss(sched.jump(x_s, model.decoder(x_s, s, zero, z), s, zero), images)


def run(head: str, args: argparse.Namespace) -> None:
    config = TinyConfig()
    torch.manual_seed(0)
    model = VPTwinCore(config, with_dynamics=False)
    if head == "v":  # the network's output is the v of the jump itself
        decoder = model.decoder
        decoder.forward = lambda x_t, t, s, z: decoder.predict_x0(x_t, t, z)
    episodes, _ = episodes_from_logs(args.logs, args.family, with_context=False, failmix=False)
    data = Stage1Data(episodes, config)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    for step in range(args.steps):
        for group in opt.param_groups:
            group["lr"] = config.lr * lr_factor(step, config, args.steps)
        images = data.batch(config.stage1_batch, generator)
        loss = v_head_loss(model, images, generator) if head == "v" else model.stage1_loss(images, generator)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
    model.eval()
    frames = split_frames(args.logs, args.family, "val", 10)
    for jumps in (1, 3):
        psnr, ssim = reconstruction(model, frames, jumps)
        print(f"head {head:2s} {args.steps} steps ({time.perf_counter() - start:4.0f} s)  {jumps} jump(s): "
              f"PSNR {psnr:6.2f} dB  SSIM {ssim:.4f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", nargs="+", required=True)
    parser.add_argument("--family", default="grasp_cup")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for head in ("v", "x0"):
        run(head, args)


if __name__ == "__main__":
    main()
