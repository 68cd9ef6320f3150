"""The predictor's figures (printed, and written as CSV): the Stage-1 reconstruction ceiling and the
full-episode scores of the four predictors, per family.

    .venv/bin/python benchmarks/predictor_results.py recon --checkpoint runs/grasp --logs data/grasp \
        [--split val] [--every 10] [--jumps 1,3]
    .venv/bin/python benchmarks/predictor_results.py fit --checkpoint runs/grasp --logs data/grasp
    .venv/bin/python benchmarks/predictor_results.py episodes --db data/metrics.duckdb \
        [--csv results/predictor/episode_scores.csv] [--split test]

`recon`: encode -> decode of every `--every`-th real frame of the split's episodes, PSNR and SSIM with the
evaluator's own metrics, for each number of decoder jumps. `fit`: the Stage-2 loss on the same fixed windows
of train and val episodes (how much of the training loss is memorised). `episodes`: the full-episode,
first-frame-start rows of `episode_metrics` of one split (one per episode and model), and the per-family table
of means with the number of episodes.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch

from evaluator.metrics.pixel import frame_scores
from replay import expand_logs, open_log
from vptwin_rt.predictor import checkpoint as ckpt
from vptwin_rt.predictor.encoder import to_uint8_frames
from vptwin_rt.predictor.inference import decode_latents
from vptwin_rt.predictor.latents import encode_video
from vptwin_rt.predictor.model import VPTwinCore


def split_frames(logs: list[str], family: str | None, split: str, every: int) -> np.ndarray:
    """Every `every`-th real camera frame of the recorded episodes of `split` (rollout logs left out)."""
    frames = []
    for path in expand_logs(logs):
        with open_log(path) as log:
            meta = log.meta
            if meta.split != split or meta.source_episode or meta.outcome == "failure" or log.seed_ids():
                continue
            if family and meta.family != family:
                continue
            frames.append(log.frames()[1][::every])
    if not frames:
        sys.exit(f"no {split!r}-split recorded episodes in {logs}")
    return np.concatenate(frames)


@torch.no_grad()
def reconstruction(model: VPTwinCore, frames: np.ndarray, jumps: int, seed: int = 0) -> tuple[float, float]:
    """Mean PSNR and SSIM of encode -> decode (`jumps` consistency jumps) against the frames themselves."""
    generator = torch.Generator().manual_seed(seed)
    latents = encode_video(model, frames)
    images = decode_latents(model, latents, generator, steps=jumps)
    decoded = to_uint8_frames(images, *frames.shape[1:3]).numpy()
    scores = frame_scores(decoded, frames)
    return float(np.mean(scores.psnr)), float(np.mean(scores.ssim))


def recon_main(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    manifest = ckpt.read_manifest(Path(args.checkpoint))
    model = VPTwinCore(ckpt.manifest_config(manifest), with_dynamics=False)
    ckpt.load_weights(Path(args.checkpoint), model, 1)
    model.eval()
    family = manifest.get("family")
    steps = manifest["stages"]["1"]["steps"]
    rows = []
    for split in args.split.split(","):
        frames = split_frames(args.logs, family, split, args.every)
        for jumps in (int(j) for j in args.jumps.split(",")):
            psnr, ssim = reconstruction(model, frames, jumps)
            rows.append(dict(family=family, checkpoint=args.checkpoint, stage1_steps=steps, split=split,
                             frames=len(frames), jumps=jumps, psnr=round(psnr, 2), ssim=round(ssim, 4)))
            print(f"{family:18s} {split:5s} {len(frames):4d} frames  {jumps} jump(s): "
                  f"PSNR {psnr:6.2f} dB  SSIM {ssim:.4f}", flush=True)
    if args.csv:
        write_csv(Path(args.csv), rows, append=True)


@torch.no_grad()
def fit_main(args: argparse.Namespace) -> None:
    from vptwin_rt.predictor.data import Stage2Data, episodes_from_logs

    torch.set_num_threads(args.threads)
    model, manifest = ckpt.load_model(Path(args.checkpoint))
    family, config = manifest["family"], model.config
    for split in ("train", "val"):
        episodes, _ = episodes_from_logs(args.logs, family, with_context=config.context_slots > 0, failmix=False,
                                         split=split)
        episodes = episodes[: args.episodes]  # the same number of each split: encoding is the cost
        data = Stage2Data(episodes, model)
        generator = torch.Generator().manual_seed(0)  # the same windows and noise for every checkpoint
        losses = [float(model.stage2_loss(*data.batch(config.stage2_batch, generator), generator))
                  for _ in range(args.batches)]
        print(f"{family:18s} {manifest.get('context', '?'):5s} {split:5s} {len(episodes):3d} episodes  "
              f"stage-2 loss {np.mean(losses):.3e} (+- {np.std(losses) / np.sqrt(len(losses)):.1e})", flush=True)


def episodes_main(args: argparse.Namespace) -> None:
    import duckdb

    con = duckdb.connect(args.db, read_only=True)
    rows = con.execute(
        "SELECT e.family, e.setting, e.model, e.episode_id, e.context_k, e.start_mode, e.horizon, e.n_frames, "
        "round(e.psnr, 3) AS psnr, round(e.ssim, 4) AS ssim FROM episode_metrics e "
        "JOIN predictions p USING (pred_path, name) "
        "WHERE e.horizon = 'full' AND e.start_mode = 'first' AND p.split = ? "
        "ORDER BY e.family, e.model, e.episode_id", [args.split]).fetchall()
    names = [d[0] for d in con.description]
    if not rows:
        sys.exit(f"{args.db}: no full-episode first-frame rows of the {args.split!r} split in episode_metrics")
    records = [dict(zip(names, r, strict=True)) for r in rows]
    if args.csv:
        write_csv(Path(args.csv), records)
    print(f"full episode, first-frame start, {args.split} split (PSNR dB / SSIM, mean over episodes)")
    print(f"{'family':18s} {'model':14s} {'episodes':>8s} {'PSNR':>7s} {'SSIM':>7s}")
    for family, model, n, psnr, ssim in con.execute(
            "SELECT e.family, e.model, count(*), avg(e.psnr), avg(e.ssim) FROM episode_metrics e "
            "JOIN predictions p USING (pred_path, name) "
            "WHERE e.horizon = 'full' AND e.start_mode = 'first' AND p.split = ? "
            "GROUP BY ALL ORDER BY e.family, avg(e.psnr) DESC", [args.split]).fetchall():
        print(f"{family:18s} {model:14s} {n:8d} {psnr:7.2f} {ssim:7.3f}")


def write_csv(path: Path, rows: list[dict], append: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not (append and path.is_file())
    with path.open("w" if new else "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        if new:
            writer.writeheader()
        writer.writerows(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("recon")
    r.add_argument("--checkpoint", required=True)
    r.add_argument("--logs", nargs="+", required=True)
    r.add_argument("--split", default="val")
    r.add_argument("--every", type=int, default=10)
    r.add_argument("--jumps", default="1,3")
    r.add_argument("--threads", type=int, default=2)
    r.add_argument("--csv")
    f = sub.add_parser("fit")
    f.add_argument("--checkpoint", required=True)
    f.add_argument("--logs", nargs="+", required=True)
    f.add_argument("--batches", type=int, default=40)
    f.add_argument("--episodes", type=int, default=12, help="episodes of each split (default 12)")
    f.add_argument("--threads", type=int, default=2)
    e = sub.add_parser("episodes")
    e.add_argument("--db", required=True)
    e.add_argument("--split", default="test")
    e.add_argument("--csv")
    args = parser.parse_args()
    {"recon": recon_main, "fit": fit_main, "episodes": episodes_main}[args.cmd](args)


if __name__ == "__main__":
    main()
