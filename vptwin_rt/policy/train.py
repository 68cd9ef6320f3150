"""Training the chunked-action policy on recorded demonstrations (behaviour cloning, L1 loss, as ACT).

A sample is one step t of one episode: input frame t, joint state t and t itself; target actions t .. t+K-1.
Past the episode's end the target repeats its last action (the demonstration ends holding at home; ACT masks
those steps instead, repeating the hold teaches the policy to stay there).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from replay import expand_logs, open_log
from vptwin_rt.device import recorded
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import file_sha256
from vptwin_rt.policy import checkpoint
from vptwin_rt.progress import progress_bar


@dataclass
class Demo:
    """One demonstration: frame i and joint state i are observed before action i."""

    episode_id: str
    frames: np.ndarray  # (N, H, W, 3) uint8
    states: np.ndarray  # (N, 14) float32
    actions: np.ndarray  # (N, 14) float32


@dataclass
class TrainResult:
    out_dir: Path
    steps: int
    episodes: int
    losses: list[float]
    seconds: float


def chunk_indices(n: int, t: int, k: int) -> np.ndarray:
    """Indices of the K target actions of step t in an episode of n steps: t .. t+K-1, the last one repeated."""
    return np.minimum(np.arange(t, t + k), n - 1)


def demos_from_logs(paths: Iterable[str | os.PathLike], family: str,
                    split: str | None = "train") -> tuple[list[Demo], dict[str, str]]:
    """Successful episodes of `family` (and `split`; None: any) from log files / directories, and {path: sha256}."""
    paths = expand_logs(paths)
    if not paths:
        raise VPTwinError("no .mcap logs found in the given --logs paths")
    demos, hashes = [], {}
    for path in paths:
        with open_log(path) as log:
            meta = log.meta
            if meta.family != family or meta.outcome != "success" or meta.setting:
                continue  # another task, a failed or unjudged attempt, or a twin-derived log
            if split is not None and meta.split != split:
                continue
            t, frames, actions = log.frames_and_actions()
            ts, states = log.joint_states()
        if not np.array_equal(t, ts):
            raise VPTwinError(f"{path}: {len(ts)} joint states are not aligned with the {len(t)} camera frames")
        if len(t) < 2:
            continue
        demos.append(Demo(meta.episode_id, frames, states, actions))
        hashes[str(path)] = file_sha256(path)
    if not demos:
        wanted = f"{split!r}-split " if split else ""
        raise VPTwinError(f"none of the {len(paths)} log(s) is a successful {wanted}{family!r} demonstration "
                          "(record some with `vptwin record`)")
    return demos, hashes


def train_policy(demos: list[Demo], out_dir: str | Path, family: str, config=None, steps: int = 2000,
                 seed: int = 0, batch: int = 32, lr: float = 1e-3, data_hashes: dict | None = None,
                 progress: bool = True, device=None) -> TrainResult:
    """Train a ChunkPolicy on the demos on `device` (default the CPU; the samples are drawn there and moved) and
    save it (weights + manifest) to `out_dir`."""
    import dataclasses

    import torch

    from vptwin_rt.policy.model import ChunkPolicy, PolicyConfig  # lazy: torch

    if steps < 1:
        raise VPTwinError(f"--steps must be at least 1, got {steps}")
    config = dataclasses.replace(config or PolicyConfig(), horizon=max(len(d.actions) for d in demos))
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    model = ChunkPolicy(config)
    model.set_normalisation(torch.from_numpy(np.concatenate([d.actions for d in demos])),
                            torch.from_numpy(np.concatenate([d.states for d in demos])))
    with torch.no_grad():  # inputs prepared once: images at the policy's size, normalised states and targets
        images = torch.cat([model.prepare_image(torch.from_numpy(d.frames)) for d in demos])
        states = model.normalise_state(torch.from_numpy(np.concatenate([d.states for d in demos])))
        targets, phases, offset = [], [], 0
        for d in demos:
            n = len(d.actions)
            idx = np.stack([chunk_indices(n, t, config.chunk) for t in range(n)]) + offset
            targets.append(idx)
            phases.append(np.arange(n) / config.horizon)
            offset += n
        actions_n = model.normalise_actions(torch.from_numpy(np.concatenate([d.actions for d in demos])))
        targets = actions_n[torch.from_numpy(np.concatenate(targets))]  # (samples, K, 14)
        phases = torch.from_numpy(np.concatenate(phases)).float()
    device = device or torch.device("cpu")
    model.to(device)  # the inputs above are small enough to sit on the device whole
    images, states, targets, phases = (x.to(device) for x in (images, states, targets, phases))
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: min(1.0, (s + 1) / 50) * 0.5 * (1 + np.cos(np.pi * min(s, steps) / steps)))
    losses: list[float] = []
    start = time.perf_counter()
    model.train()
    bar = progress_bar(range(steps), desc="train-policy", unit="step", disable=not progress)
    for _ in bar:
        pick = torch.randint(len(images), (min(batch, len(images)),), generator=generator).to(device)
        pred = model(images[pick], states[pick], phases[pick])
        loss = (pred - targets[pick]).abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
        bar.set_postfix(l1=f"{losses[-1]:.4f}")
    seconds = time.perf_counter() - start
    model.eval()
    manifest = {"format": checkpoint.FORMAT, "family": family, "config": config.to_dict(),
                "training": {"steps": steps, "seed": seed, "batch": batch, "lr": lr, "episodes": len(demos),
                             "samples": len(images), "first_loss": losses[0], "final_loss": losses[-1],
                             "data": dict(sorted((data_hashes or {}).items())), **recorded(device)}}
    checkpoint.save(out_dir, model, manifest)
    return TrainResult(Path(out_dir), steps, len(demos), losses, seconds)
