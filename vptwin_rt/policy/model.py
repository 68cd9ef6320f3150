"""A small ACT-style visuomotor policy: one camera frame + the 14-D joint state -> a chunk of K future actions.

    frame (B, 3, S, S) ──► CNN (4 stride-2 convs) ──► (S/16)^2 image tokens ─┐
    joint state (B, 14) ──► MLP ──► state token ────────────────────────────┼─► memory
    episode step t / horizon ──► MLP ──► time token ────────────────────────┘
    K learned action queries ──► transformer decoder (self-attn, cross-attn to memory) ──► linear ──► (B, K, 14)

Actions and joint states are normalised per dimension with the training data's mean and std, held in the model
as buffers (so they travel in the same safetensors file as the weights). `forward` works in normalised units;
`predict` takes raw uint8 frames and radians and returns radians.

The time token is not in ACT or pi0.5: the scripted demonstrations start and end in the same pose with the cup
on the same spot, so frame and state alone cannot tell "about to start" from "done".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn
from torch.nn import functional as F

from schemas import topics


@dataclass(frozen=True)
class PolicyConfig:
    image_size: int = 64  # square input side in pixels (frames are resized to it)
    chunk: int = 15  # K: actions predicted per step (1 s at 15 Hz)
    width: int = 64  # token width
    channels: tuple[int, ...] = (16, 32, 64, 64)  # CNN, each a stride-2 3x3 conv
    layers: int = 2  # transformer decoder layers
    heads: int = 4
    dropout: float = 0.0
    horizon: int = 150  # steps a trial runs (set from the longest training episode); also scales the time input

    def to_dict(self) -> dict:
        out = asdict(self)
        out["channels"] = list(self.channels)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> PolicyConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown policy config keys {unknown}")
        data = dict(data)
        if "channels" in data:
            data["channels"] = tuple(int(c) for c in data["channels"])
        return cls(**data)


class ImageEncoder(nn.Module):
    def __init__(self, channels: tuple[int, ...], width: int):
        super().__init__()
        layers, c_in = [], 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(8, c), nn.SiLU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.proj = nn.Conv2d(c_in, width, 1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:  # (B, 3, S, S) in [-1, 1] -> (B, N, width)
        return self.proj(self.net(image)).flatten(2).transpose(1, 2)


class ChunkPolicy(nn.Module):
    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        d, dim = config.width, topics.ACTION_DIM
        side = config.image_size
        for _ in config.channels:
            side = (side + 1) // 2
        self.encoder = ImageEncoder(config.channels, d)
        self.image_pos = nn.Parameter(torch.randn(1, side * side, d) * 0.02)
        self.state_mlp = nn.Sequential(nn.Linear(dim, d), nn.SiLU(), nn.Linear(d, d))
        self.time_mlp = nn.Sequential(nn.Linear(1, d), nn.SiLU(), nn.Linear(d, d))
        self.queries = nn.Parameter(torch.randn(1, config.chunk, d) * 0.02)
        layer = nn.TransformerDecoderLayer(d, config.heads, 4 * d, config.dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, config.layers)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, dim))
        for name in ("action_mean", "action_std", "state_mean", "state_std"):
            self.register_buffer(name, torch.zeros(dim) if name.endswith("mean") else torch.ones(dim))

    @property
    def device(self) -> torch.device:
        """The device the weights are on."""
        return self.action_mean.device

    def set_normalisation(self, actions: torch.Tensor, states: torch.Tensor) -> None:
        """Per-dimension mean / std of the training actions and joint states (std floored: a joint that never
        moves in the demos, like the idle arm, must not blow up)."""
        for prefix, x in (("action", actions), ("state", states)):
            getattr(self, f"{prefix}_mean").copy_(x.mean(0))
            getattr(self, f"{prefix}_std").copy_(x.std(0, unbiased=False).clamp_min(1e-2))

    def forward(self, image: torch.Tensor, state_n: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
        """image (B, 3, S, S) in [-1, 1], normalised state (B, 14), phase t / horizon (B,) -> (B, K, 14)
        normalised actions for steps t .. t+K-1."""
        memory = torch.cat([self.encoder(image) + self.image_pos, self.state_mlp(state_n)[:, None],
                            self.time_mlp(phase[:, None])[:, None]], dim=1)
        out = self.decoder(self.queries.expand(len(image), -1, -1), memory)
        return self.head(out)

    def prepare_image(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> (B, 3, S, S) float in [-1, 1], resized (antialiased) to the config's size."""
        x = frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        size = self.config.image_size
        if x.shape[-2:] != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
        return x

    def normalise_state(self, state: torch.Tensor) -> torch.Tensor:
        return (state - self.state_mean) / self.state_std

    def normalise_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions - self.action_mean) / self.action_std

    def denormalise_actions(self, actions_n: torch.Tensor) -> torch.Tensor:
        return actions_n * self.action_std + self.action_mean

    @torch.no_grad()
    def predict(self, frames: torch.Tensor, states: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """Raw inputs (uint8 frames (B, H, W, 3), joint states (B, 14), step indices (B,)) -> actions (B, K, 14),
        computed on the model's device (the inputs are moved there; the actions are on it too)."""
        frames, states, steps = frames.to(self.device), states.to(self.device), steps.to(self.device)
        phase = steps.float() / self.config.horizon
        out = self(self.prepare_image(frames), self.normalise_state(states.float()), phase)
        return self.denormalise_actions(out)
