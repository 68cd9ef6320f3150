"""Quick validation-split scores for predictor experiments (printed only; results/predictor/experiments_val.txt).

Two modes, both full episodes from the first frame, mean per-frame PSNR and scikit-image SSIM on every fifth
frame (a cheaper stand-in for `vptwin eval`, used to compare settings on the val split, never on test):

    # an action-only checkpoint rolled out at each history tag (stabilization_level), and copy-first
    .venv/bin/python benchmarks/rollout_levels.py rollout --checkpoint D/models/iws --logs D/real \
        --levels 15,99 [--episodes 12] [--copy]
    # prediction logs written by `vptwin replay --name NAME` (any predictor, e.g. VPTwin-Core with
    # --predictor-option stabilization_level=99) against their episodes
    .venv/bin/python benchmarks/rollout_levels.py scores --predictions DIR --name NAME --logs D/real
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch
from skimage.metrics import structural_similarity

from replay import expand_logs, open_log


def _scores(pred: np.ndarray, real: np.ndarray) -> tuple[float, float]:
    """pred and real (N, H, W, 3) uint8, frame-aligned."""
    diff = pred.astype(float) - real
    psnr = np.mean([10 * np.log10(255**2 / max(np.mean(d**2), 1e-10)) for d in diff])
    ssim = np.mean([structural_similarity(pred[i], real[i], channel_axis=2, data_range=255)
                    for i in range(0, len(pred), 5)])
    return float(psnr), float(ssim)


def _episodes(logs: list[str], split: str, limit: int | None) -> list[Path]:
    found = []
    for path in expand_logs(logs):
        with open_log(path) as log:
            meta = log.meta
            if meta.split == split and not meta.source_episode and not log.seed_ids():
                found.append(Path(path))
    return sorted(found)[:limit]


@torch.no_grad()
def rollout_main(args: argparse.Namespace) -> None:
    from vptwin_rt.predictor.encoder import to_uint8_frames
    from vptwin_rt.predictor.inference import decode_latents, rollout_latents
    from vptwin_rt.predictor.latents import encode_video
    from vptwin_rt.predictor.predictors import LearnedPredictor

    torch.set_num_threads(1)
    model = LearnedPredictor.from_checkpoint(Path(args.checkpoint)).model
    if model.config.context_slots:
        raise SystemExit(f"{args.checkpoint}: a sim-conditioned checkpoint; use `vptwin replay` and `scores`")
    episodes = _episodes(args.logs, args.split, args.episodes)
    base = model.config
    for level in (int(v) for v in args.levels.split(",")):
        model.config = dataclasses.replace(base, stabilization_level=level)
        rows = []
        for path in episodes:
            with open_log(path) as log:
                frames, actions = log.frames()[1], log.actions()[1]
            generator = torch.Generator().manual_seed(0)
            observed = encode_video(model, frames[:1])[None]
            latents = rollout_latents(model, observed, torch.from_numpy(actions.astype(np.float32))[None], None,
                                      len(frames) - 1, generator)
            images = decode_latents(model, latents[0], generator)
            rows.append(_scores(to_uint8_frames(images, *frames.shape[1:3]).numpy(), frames[1:]))
        psnr, ssim = np.mean(rows, axis=0)
        print(f"{args.checkpoint} level {level}: {len(rows)} {args.split} episodes, PSNR {psnr:.2f} SSIM {ssim:.3f}",
              flush=True)
    if args.copy:
        rows = []
        for path in episodes:
            with open_log(path) as log:
                frames = log.frames()[1]
            rows.append(_scores(np.repeat(frames[:1], len(frames) - 1, axis=0), frames[1:]))
        psnr, ssim = np.mean(rows, axis=0)
        print(f"copy-first: {len(rows)} {args.split} episodes, PSNR {psnr:.2f} SSIM {ssim:.3f}")


def scores_main(args: argparse.Namespace) -> None:
    episodes = {open_log(p).meta.episode_id: p for p in _episodes(args.logs, args.split, None)}
    rows = []
    for path in sorted(Path(args.predictions).glob(f"*.pred-{args.name}.mcap")):
        with open_log(path, require_meta=False) as log:
            pred = log.prediction_frames(args.name)[1]
        source = episodes.get(path.name.split(".pred-")[0])
        if source is None:
            continue
        with open_log(source) as log:
            real = log.frames()[1]
        rows.append(_scores(pred, real[len(real) - len(pred):]))
    psnr, ssim = np.mean(rows, axis=0)
    print(f"{args.predictions} {args.name}: {len(rows)} {args.split} episodes, PSNR {psnr:.2f} SSIM {ssim:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("rollout")
    r.add_argument("--checkpoint", required=True)
    r.add_argument("--logs", nargs="+", required=True)
    r.add_argument("--levels", default="15")
    r.add_argument("--episodes", type=int, help="the first N episodes of the split by name (default all)")
    r.add_argument("--split", default="val")
    r.add_argument("--copy", action="store_true", help="also score copy-first on the same episodes")
    s = sub.add_parser("scores")
    s.add_argument("--predictions", required=True)
    s.add_argument("--name", required=True)
    s.add_argument("--logs", nargs="+", required=True)
    s.add_argument("--split", default="val")
    args = parser.parse_args()
    {"rollout": rollout_main, "scores": scores_main}[args.cmd](args)


if __name__ == "__main__":
    main()
