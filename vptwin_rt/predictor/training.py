"""Training loops for both stages: AdamW, linear warm-up, gradient clipping, FP32, seeded, resumable.

All randomness (batch sampling, noise levels, Gaussian noise) is drawn from one CPU torch.Generator whose state
is checkpointed with the optimizer, so N steps in one go and N/2 + resume + N/2 give identical weights. On a GPU
(`device`) the draws are the same, moved there; dropout (the paper's decoder) draws from the GPU's generator,
checkpointed too, and cuDNN's kernels are not bit-reproducible, so a GPU run is seeded, not bit-identical.
`precision="bf16"` runs the forward passes under bf16 autocast; weights, optimizer and checkpoints stay float32.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from vptwin_rt.device import CPU, FLOAT32, autocast, recorded
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import file_sha256
from vptwin_rt.predictor import checkpoint as ckpt
from vptwin_rt.predictor.config import PredictorConfig
from vptwin_rt.predictor.data import Episode, Stage1Data, Stage2Data
from vptwin_rt.predictor.inference import rollout_latents
from vptwin_rt.predictor.latents import LatentCache
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.progress import progress_bar

LOSS_EVERY = 10  # steps between reading the loss off the device (and showing it)


@dataclass
class TrainResult:
    stage: int
    out_dir: Path
    steps_done: int  # total steps of this stage in the checkpoint
    losses: list[float]  # one per step run in this call
    seconds: float

    @property
    def steps_per_second(self) -> float:
        return len(self.losses) / self.seconds if self.seconds > 0 else 0.0


def lr_factor(step: int, config: PredictorConfig, total_steps: int) -> float:
    """Linear warm-up from warmup_start_factor to 1 over warmup_steps; then constant or cosine to 0."""
    if step < config.warmup_steps:
        return config.warmup_start_factor + (1 - config.warmup_start_factor) * step / config.warmup_steps
    if config.lr_decay == "cosine" and total_steps > config.warmup_steps:
        progress = (step - config.warmup_steps) / (total_steps - config.warmup_steps)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
    return 1.0


def make_optimizer(params, config: PredictorConfig) -> torch.optim.AdamW:
    return torch.optim.AdamW(params, lr=config.lr, betas=config.betas, weight_decay=config.weight_decay)


def check_resume(out_dir: Path, manifest: dict, stage: int, data_hashes: dict[str, str], seed: int) -> None:
    """Refuse to resume a stage on other data or another seed; checked before any data are encoded."""
    record = manifest["stages"].get(str(stage))
    if record is None:
        raise VPTwinError(f"{out_dir}: nothing to resume: no stage {stage} checkpoint (drop --resume)")
    if record.get("data") != data_hashes:
        raise VPTwinError(f"{out_dir}: cannot resume stage {stage}: the training data differ from the "
                          "checkpoint's (see data hashes in config.json)")
    if record.get("seed") != seed:
        raise VPTwinError(f"{out_dir}: cannot resume stage {stage} with --seed {seed}: it was trained with "
                          f"--seed {record.get('seed')}")


def _loop(stage: int, model: VPTwinCore, params: list[torch.nn.Parameter], loss_fn, out_dir: Path,
          manifest: dict, total_steps: int, seed: int, resume: bool, data_hashes: dict[str, str],
          progress: bool, precision: str) -> TrainResult:
    config, device = model.config, model.device
    optimizer = make_optimizer(params, config)
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)  # every device's generator (the GPU's for dropout)
    done = 0
    if resume:
        ckpt.load_weights(out_dir, model, stage)
        state = ckpt.load_state(out_dir, stage)
        optimizer.load_state_dict(state["optimizer"])  # its tensors go to the parameters' device
        generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        if "cuda_rng" in state and device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng"], device)
        done = int(state["step"])

    def save(step: int) -> None:
        ckpt.save_weights(out_dir, model, stage)
        ckpt.save_state(out_dir, stage, optimizer, generator, step, device)
        record = {k: v for k, v in manifest["stages"].get(str(stage), {}).items() if k not in ("device", "precision")}
        manifest["stages"][str(stage)] = {**record, "steps": step, "total_steps": total_steps, "seed": seed,
                                          "data": data_hashes, **recorded(device, precision)}
        ckpt.write_manifest(out_dir, manifest)

    model.train()
    losses: list[float] = []
    pending: list[torch.Tensor] = []  # the losses since they were last read

    def read_losses() -> None:
        # float() waits for the device: read every LOSS_EVERY steps, a GPU keeps computing while the next
        # batches are queued (the values are the same as reading each step)
        losses.extend(float(x) for x in pending)
        pending.clear()

    start = time.perf_counter()
    bar = progress_bar(range(done, total_steps), desc=f"stage {stage}", disable=not progress,
               initial=done, total=total_steps)
    for step in bar:
        for group in optimizer.param_groups:
            group["lr"] = config.lr * lr_factor(step, config, total_steps)
        with autocast(device, precision):
            loss = loss_fn(generator)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimizer.step()
        pending.append(loss.detach())
        if step % LOSS_EVERY == 0:
            read_losses()
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
        if (step + 1) % config.checkpoint_every == 0 and step + 1 < total_steps:
            save(step + 1)
    read_losses()
    seconds = time.perf_counter() - start
    save(max(done, total_steps))
    model.eval()
    return TrainResult(stage, out_dir, max(done, total_steps), losses, seconds)


def train_stage1(episodes: list[Episode], out_dir: str | Path, config: PredictorConfig, family: str,
                 steps: int | None = None, seed: int = 0, resume: bool = False,
                 data_hashes: dict[str, str] | None = None, progress: bool = True,
                 device: torch.device | None = None, precision: str = FLOAT32) -> TrainResult:
    """Train E and D to reconstruct the episodes' observation frames on `device` (default the CPU); writes
    stage1.* into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if resume:
        manifest = ckpt.read_manifest(out_dir)
        check_resume(out_dir, manifest, 1, data_hashes or {}, seed)
        config = ckpt.manifest_config(manifest)
    else:
        manifest = ckpt.new_manifest(config, family)
    torch.manual_seed(seed)  # parameter initialisation, on the CPU whatever the device
    model = VPTwinCore(config, with_dynamics=False).to(device or CPU)
    data = Stage1Data(episodes, config, model.device)
    params = [p for p in model.parameters() if p.requires_grad]
    return _loop(1, model, params, lambda g: model.stage1_loss(data.batch(config.stage1_batch, g), g),
                 out_dir, manifest, steps or config.stage1_steps, seed, resume, data_hashes or {}, progress,
                 precision)


def with_own_history(model: VPTwinCore, latents: torch.Tensor, actions: torch.Tensor, context: torch.Tensor | None,
                     anchor: torch.Tensor, own: int, generator: torch.Generator) -> torch.Tensor:
    """The window with its `own` history slots before the terminal one replaced by F's rollout from the true
    slots before them (no gradient). The target stays the true terminal latent, so F learns to pull its own
    errors back instead of carrying them on, as inference must (scheduled sampling)."""
    keep = latents.shape[1] - 1 - own
    ctx = context[:, :, : keep + own] if context is not None else None
    predicted = rollout_latents(model, latents[:, :keep], actions[:, : keep + own], ctx, own, generator,
                                anchor=anchor)
    return torch.cat([latents[:, :keep], predicted, latents[:, -1:]], dim=1)


def stage2_batch_loss(model: VPTwinCore, data: Stage2Data, generator: torch.Generator) -> torch.Tensor:
    """The loss of one Stage-2 batch as training draws it: a window (or, with short_prefix_prob, a shorter
    prefix), half the time on F's own history (own_history_prob), then the paper's objective."""
    config = model.config
    length = config.horizon
    if config.short_prefix_prob and float(torch.rand(1, generator=generator)) < config.short_prefix_prob:
        length = int(torch.randint(2, config.horizon, (1,), generator=generator))
    latents, actions, ctx, anchor_latent = data.batch(config.stage2_batch, generator, length)
    own = min(config.own_history_steps, length - 2)
    if own > 0 and config.own_history_prob and float(torch.rand(1, generator=generator)) < config.own_history_prob:
        latents = with_own_history(model, latents, actions, ctx, anchor_latent, own, generator)
    return model.stage2_loss(latents, actions, ctx, anchor_latent, generator)


def train_stage2(episodes: list[Episode], out_dir: str | Path, steps: int | None = None, seed: int = 0,
                 resume: bool = False, context: str = "sim", context_slots: int | None = None,
                 anchor: bool | None = None, stage1_from: str | Path | None = None,
                 data_hashes: dict[str, str] | None = None, progress: bool = True,
                 latent_cache: str | Path | None = None, device: torch.device | None = None,
                 precision: str = FLOAT32) -> TrainResult:
    """Train F on `device` (default the CPU) with E and D frozen (read from out_dir, or copied there from
    `stage1_from`); with `latent_cache`, clips already encoded by the same Stage 1 are read back
    (`latents.LatentCache`; the clips are encoded in float32 whatever `precision`)."""
    out_dir = Path(out_dir)
    if context not in ("sim", "none"):
        raise VPTwinError(f"--context must be sim or none, not {context!r}")
    if stage1_from is not None and Path(stage1_from).resolve() != out_dir.resolve():
        source_dir, here = Path(stage1_from), out_dir / ckpt.weights_file(1)
        source = ckpt.read_manifest(source_dir)
        if not (source_dir / ckpt.weights_file(1)).is_file():
            raise VPTwinError(f"{stage1_from}: no {ckpt.weights_file(1)} to start Stage 2 from")
        if resume and here.is_file():  # keep the Stage-2 record; only check that it sits on this Stage 1
            if file_sha256(source_dir / ckpt.weights_file(1)) != file_sha256(here):
                raise VPTwinError(f"{out_dir}: cannot resume stage 2 on --stage1 {stage1_from}: its stage-1 "
                                  "weights differ from the ones this checkpoint was trained on")
        else:
            out_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source_dir / ckpt.weights_file(1), here)
            ckpt.write_manifest(out_dir, {**source, "stages": {"1": source["stages"].get("1", {})}})
    manifest = ckpt.read_manifest(out_dir) if (out_dir / ckpt.CONFIG_FILE).is_file() else None
    if manifest is None or "1" not in manifest["stages"]:
        raise VPTwinError(f"{out_dir}: no Stage-1 checkpoint; run `vptwin train --stage 1 --out {out_dir}` "
                          "first or pass --stage1 DIR")
    config = ckpt.manifest_config(manifest)
    if resume:
        check_resume(out_dir, manifest, 2, data_hashes or {}, seed)
    else:
        slots = 0 if context == "none" else (config.context_slots if context_slots is None else context_slots)
        if context == "sim" and slots == 0:
            raise VPTwinError("--context sim needs at least one conditioning slot")
        anchor = config.anchor_first_frame if anchor is None else anchor
        base = config.dyn_residual_base if anchor else "previous"  # without the anchor, step from the last slot
        config = replace(config, context_slots=slots, anchor_first_frame=anchor, dyn_residual_base=base)
        manifest["config"] = config.to_dict()
        manifest["stages"].pop("2", None)
    manifest["context"] = "sim" if config.context_slots else "none"
    torch.manual_seed(seed)
    model = VPTwinCore(config, with_dynamics=True)
    ckpt.load_weights(out_dir, model, 1)
    model.to(device or CPU)
    for p in [*model.encoder.parameters(), *model.decoder.parameters()]:
        p.requires_grad_(False)
    model.encoder.eval()
    model.decoder.eval()
    data = Stage2Data(episodes, model, progress, None if latent_cache is None else LatentCache(latent_cache, model))
    model.dynamics.set_action_bounds(*data.action_bounds())

    return _loop(2, model, list(model.dynamics.parameters()), lambda g: stage2_batch_loss(model, data, g), out_dir,
                 manifest, steps or config.stage2_steps, seed, resume, data_hashes or {}, progress, precision)
