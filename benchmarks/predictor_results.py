"""The predictor's figures (printed, and written as CSV): the Stage-1 reconstruction ceiling and the
full-episode scores of the four predictors, per family.

    .venv/bin/python benchmarks/predictor_results.py recon --checkpoint runs/grasp --logs data/grasp \
        [--split val] [--every 10] [--jumps 1,3]
    .venv/bin/python benchmarks/predictor_results.py fit --checkpoint runs/grasp --logs data/grasp
    .venv/bin/python benchmarks/predictor_results.py episodes \
        --db data/grasp/metrics.duckdb data/drawer/metrics.duckdb [--csv scores.csv] [--split test]
    .venv/bin/python benchmarks/predictor_results.py progress --predictions data/grasp/pred-test \
        --logs data/grasp/real [--names vptwin,iws,copy-last,sim-seed0] [--split test] [--parts 5]

`recon`: encode -> decode of every `--every`-th real frame of the split's episodes, PSNR and SSIM with the
evaluator's own metrics, for each number of decoder jumps. `fit`: the Stage-2 loss on the same fixed windows
of train and val episodes (how much of the training loss is memorised). `progress`: the same
scores by fifths of the episode, from the prediction logs. `episodes`: the full-episode,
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
        write_csv(Path(args.csv), rows)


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

    where = "WHERE e.horizon = 'full' AND e.start_mode = 'first' AND p.split = ?"
    records, tables = [], []
    for db in args.db:  # one database per family (each family's own eval)
        con = duckdb.connect(db, read_only=True)
        rows = con.execute(
            "SELECT e.family, e.setting, e.model, e.episode_id, e.context_k, e.start_mode, e.horizon, e.n_frames, "
            "round(e.psnr, 3) AS psnr, round(e.ssim, 4) AS ssim FROM episode_metrics e "
            f"JOIN predictions p USING (pred_path, name) {where} ORDER BY e.family, e.model, e.episode_id",
            [args.split]).fetchall()
        names = [d[0] for d in con.description]
        if not rows:
            sys.exit(f"{db}: no full-episode first-frame rows of the {args.split!r} split in episode_metrics")
        records += [dict(zip(names, r, strict=True)) for r in rows]
        tables += con.execute("SELECT e.family, e.model, count(*), avg(e.psnr), avg(e.ssim) FROM episode_metrics e "
                              f"JOIN predictions p USING (pred_path, name) {where} "
                              "GROUP BY ALL ORDER BY e.family, avg(e.psnr) DESC", [args.split]).fetchall()
    if args.csv:
        write_csv(Path(args.csv), records)
    print(f"full episode, first-frame start, {args.split} split (PSNR dB / SSIM, mean over episodes)")
    print(f"{'family':18s} {'model':14s} {'episodes':>8s} {'PSNR':>7s} {'SSIM':>7s}")
    for family, model, n, psnr, ssim in tables:
        print(f"{family:18s} {model:14s} {n:8d} {psnr:7.2f} {ssim:7.3f}")


def progress_main(args: argparse.Namespace) -> None:
    """Mean per-frame PSNR / SSIM by part of the episode (fifths by default), over the split's episodes."""
    sources = {}
    for path in expand_logs(args.logs):
        with open_log(path) as log:
            meta = log.meta
            recorded = not meta.source_episode and meta.outcome != "failure" and not log.seed_ids()
            if meta.split == args.split and recorded:
                sources[meta.episode_id] = path
    names = args.names.split(",")
    parts = {n: [[[], []] for _ in range(args.parts)] for n in names}
    counted = dict.fromkeys(names, 0)
    for episode, source in sorted(sources.items()):
        with open_log(source) as log:
            real = log.frames()[1]
        for name in names:
            path = Path(args.predictions) / f"{episode}.pred-{name}.mcap"
            if not path.is_file():
                continue
            with open_log(path, require_meta=False) as log:
                pred = log.prediction_frames(name)[1]
            scores = frame_scores(pred, real[len(real) - len(pred):])
            for i, (psnr, ssim) in enumerate(zip(scores.psnr, scores.ssim, strict=True)):
                part = parts[name][min(args.parts - 1, args.parts * i // len(pred))]
                part[0].append(psnr)
                part[1].append(ssim)
            counted[name] += 1
    edges = [f"{100 * k // args.parts}-{100 * (k + 1) // args.parts} %" for k in range(args.parts)]
    print(f"{args.predictions}, {args.split} split: mean per-frame PSNR dB / SSIM by part of the episode")
    print(f"{'model':12s} {'episodes':>8s}  " + "  ".join(f"{e:>13s}" for e in edges))
    for name in names:
        cells = [f"{np.mean(p):6.2f} / {np.mean(q):.3f}" if p else f"{'-':>13s}" for p, q in parts[name]]
        print(f"{name:12s} {counted[name]:8d}  " + "  ".join(cells))


def write_csv(path: Path, rows: list[dict]) -> None:
    """Replace `path` with `rows`: a re-run of the same table must not add its rows a second time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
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
    g = sub.add_parser("progress", help="per-frame scores of prediction logs by part of the episode")
    g.add_argument("--predictions", required=True, help="folder of <episode>.pred-<name>.mcap")
    g.add_argument("--logs", nargs="+", required=True, help="the recorded episodes")
    g.add_argument("--names", default="vptwin,iws,copy-last,sim-seed0")
    g.add_argument("--split", default="test")
    g.add_argument("--parts", type=int, default=5)
    e.add_argument("--db", nargs="+", required=True, help="metric databases (e.g. one per family)")
    e.add_argument("--split", default="test")
    e.add_argument("--csv")
    args = parser.parse_args()
    {"recon": recon_main, "fit": fit_main, "episodes": episodes_main, "progress": progress_main}[args.cmd](args)


if __name__ == "__main__":
    main()
