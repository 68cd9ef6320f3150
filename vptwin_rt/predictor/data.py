"""Training data: episodes read from typed logs (or made in memory) -> batches of tensors.

The model never sees where data came from. An `Episode` holds its observation video (what Stage 1
reconstructs and Stage 2 predicts), its 14-D actions and its conditioning rollouts in slot order:
  success episode: observation = real camera frames, conditioning = rollout seeds 0..9;
  synthesized failure (outcome "failure" with a seed-0 channel): observation = the seed-0 render of the
  perturbed actions, conditioning = seeds 1..10 (seed 0 never conditions).
With fewer seeds on disk the present ones are cycled over the slots (`context.cycle_slots`).

The episodes are decoded into memory once and a batch is a few index operations on them, drawn with the
training generator on the CPU, so there is no loader to run in worker processes: a batch for a GPU is assembled
on the CPU and copied from pinned memory without waiting (`vptwin_rt.device.to_device`; Stage 1's frames as
uint8, converted on the device), while the step before it runs.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from replay import expand_logs, open_log
from schemas import topics
from vptwin_rt.device import to_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import file_sha256
from vptwin_rt.predictor.config import PredictorConfig
from vptwin_rt.predictor.context import conditioning_seeds, cycle_slots
from vptwin_rt.predictor.encoder import to_model_images
from vptwin_rt.predictor.latents import LatentCache, encoder_for
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.progress import progress_bar


@dataclass
class Episode:
    episode_id: str
    observation: np.ndarray  # (N, H, W, 3) uint8
    actions: np.ndarray  # (N, 14) float32
    conditioning: dict[int, np.ndarray] = field(default_factory=dict)  # seed -> (N, H, W, 3) uint8
    conditioning_order: list[int] = field(default_factory=list)  # slot order of the seeds above
    is_failure: bool = False
    family: str = ""

    def __post_init__(self) -> None:
        n = len(self.observation)
        if self.actions.shape != (n, self.actions.shape[-1]) or self.actions.ndim != 2:
            raise VPTwinError(f"episode {self.episode_id}: {len(self.actions)} actions for {n} frames")
        for k, clip in self.conditioning.items():
            if len(clip) != n:
                raise VPTwinError(f"episode {self.episode_id}: seed {k} has {len(clip)} frames, expected {n}")


def episode_from_log(path: str | os.PathLike, with_context: bool = True) -> Episode:
    """Read one typed log (via `replay.open_log`) into an Episode; raises VPTwinError subclasses on bad logs."""
    with open_log(path) as log:
        meta = log.meta
        seeds = log.seed_ids()
        is_failure = meta.outcome == "failure" and 0 in seeds
        if is_failure:
            t_obs, observation = log.seed_frames(0)
        else:
            if topics.CAMERA.name not in log.channels:
                raise VPTwinError(f"{path}: no camera channel {topics.CAMERA.name} to train on")
            t_obs, observation = log.frames()
        t_act, actions = log.actions()
        if not np.array_equal(t_obs, t_act):
            raise VPTwinError(f"{path}: {len(t_act)} actions are not time-aligned with {len(t_obs)} frames")
        conditioning: dict[int, np.ndarray] = {}
        order: list[int] = []
        if with_context:
            order = conditioning_seeds(seeds, is_failure) if seeds else []
            for k in order:
                t_seed, clip = log.seed_frames(k)
                if not np.array_equal(t_seed, t_obs):
                    raise VPTwinError(f"{path}: seed {k} frames are not time-aligned with the observation")
                conditioning[k] = clip
    return Episode(meta.episode_id, observation, actions, conditioning, order, is_failure, meta.family)


def episodes_from_logs(paths: Iterable[str | os.PathLike], family: str, with_context: bool,
                       failmix: bool, split: str | None = "train") -> tuple[list[Episode], dict[str, str]]:
    """Episodes of one task family from log files/directories, and {path: sha256} of every log used.

    Only episodes of `split` are used (None: every split); episodes without a split — e.g. VLM-authored
    episodes the success filter rejected — never train. An episode present both as its recorded log and as its
    rollout log (which repeats the real frames) is used once, from the log with the most rollout seeds; with
    `with_context`, episodes without any seed channel are left out. Without `failmix`, failure episodes are
    left out (the success-only comparator).
    """
    paths = expand_logs(paths)
    if not paths:
        raise VPTwinError("no .mcap logs found in the given --logs paths")
    chosen: dict[str, tuple[int, Path]] = {}
    for path in paths:
        with open_log(path) as log:
            meta, n_seeds = log.meta, len(log.seed_ids())
        if meta.family != family or (meta.outcome == "failure" and not failmix):
            continue
        if not meta.split or (split is not None and meta.split != split):
            continue
        if with_context and n_seeds == 0:
            continue
        # A failure episode is its own episode; a rollout log stands for the real episode it came from.
        key = meta.episode_id if meta.outcome == "failure" else (meta.source_episode or meta.episode_id)
        if key not in chosen or n_seeds > chosen[key][0]:
            chosen[key] = (n_seeds, Path(path))
    if not chosen:
        wanted = f"{split!r}-split " if split else ""
        raise VPTwinError(f"none of the {len(paths)} log(s) is a usable {wanted}{family!r} episode"
                          + (" with rollout seeds (run `vptwin rollouts` first)" if with_context else "")
                          + ("" if failmix else "; failure episodes need --failmix"))
    episodes, hashes = [], {}
    for _, path in sorted(chosen.values(), key=lambda item: str(item[1])):
        episodes.append(episode_from_log(path, with_context))
        hashes[str(path)] = file_sha256(path)
    return episodes, hashes


class EpisodeSampler:
    """Seeded sampling of episodes: uniform, or balanced between successes and failures (failmix)."""

    def __init__(self, episodes: list[Episode], min_length: int):
        self.episodes = [ep for ep in episodes if len(ep.observation) >= min_length]
        if not self.episodes:
            raise VPTwinError(f"no episode has the {min_length} frames a training window needs")
        self.groups = [
            [i for i, ep in enumerate(self.episodes) if ep.is_failure == failure] for failure in (False, True)
        ]
        self.groups = [g for g in self.groups if g]

    def pick(self, generator: torch.Generator) -> int:
        group = self.groups[int(torch.randint(len(self.groups), (1,), generator=generator))]
        weights = torch.tensor([len(self.episodes[i].observation) for i in group], dtype=torch.float64)
        return group[int(torch.multinomial(weights, 1, generator=generator))]


class Stage1Data:
    """Random observation frames (real success frames and seed-0 failure frames; never conditioning seeds), as
    model images on `device`."""

    def __init__(self, episodes: list[Episode], config: PredictorConfig, device: torch.device | None = None):
        self.sampler = EpisodeSampler(episodes, 1)
        self.config = config
        self.device = device or torch.device("cpu")

    def batch(self, size: int, generator: torch.Generator) -> torch.Tensor:
        frames = []
        for _ in range(size):
            ep = self.sampler.episodes[self.sampler.pick(generator)]
            frames.append(ep.observation[int(torch.randint(len(ep.observation), (1,), generator=generator))])
        return to_model_images(to_device(torch.from_numpy(np.stack(frames)), self.device), self.config.image_size)


class Stage2Data:
    """Aligned H-frame windows of latents encoded up front: observation, actions, conditioning clips per slot.
    With `cache`, clips another model already encoded with the same Stage 1 are read back instead. The latents
    are kept on the CPU (a family's clips can outgrow a GPU's memory); a batch is moved to the model's device."""

    def __init__(self, episodes: list[Episode], model: VPTwinCore, progress: bool = False,
                 cache: LatentCache | None = None):
        config = model.config
        encode = encoder_for(model, cache)
        self.config = config
        self.device = model.device
        self.sampler = EpisodeSampler(episodes, config.horizon)
        self.latents, self.actions, self.context = [], [], []
        for ep in progress_bar(self.sampler.episodes, desc="encoding latents", unit="episode",
                               disable=not progress):
            self.latents.append(encode(ep.observation).cpu())
            self.actions.append(torch.from_numpy(np.asarray(ep.actions, np.float32)))
            if config.context_slots:
                if not ep.conditioning_order:
                    raise VPTwinError(f"episode {ep.episode_id} has no rollout seeds for the sim-conditioned "
                                      "model (train with --context none, or add rollouts)")
                encoded = {k: encode(ep.conditioning[k]).cpu() for k in ep.conditioning_order}
                slots = cycle_slots(ep.conditioning_order, config.context_slots)
                self.context.append(torch.stack([encoded[k] for k in slots]))  # (slots, N, C, h, w)

    def action_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        every = torch.cat(self.actions)
        return every.min(dim=0).values, every.max(dim=0).values

    def batch(self, size: int, generator: torch.Generator, length: int | None = None):
        """(latents (B, L, C, h, w), actions (B, L, 14), context (B, slots, L, ...) | None, anchor (B, C, h, w))."""
        length = length or self.config.horizon
        lat, act, ctx, anchor = [], [], [], []
        for _ in range(size):
            i = self.sampler.pick(generator)
            n = len(self.latents[i])
            start = int(torch.randint(n - self.config.horizon + 1, (1,), generator=generator))
            window = slice(start, start + length)
            lat.append(self.latents[i][window])
            act.append(self.actions[i][window])
            anchor.append(self.latents[i][0])
            if self.context:
                ctx.append(self.context[i][:, window])
        batch = torch.stack(lat), torch.stack(act), (torch.stack(ctx) if ctx else None), torch.stack(anchor)
        return tuple(None if x is None else to_device(x, self.device) for x in batch)
