"""Stage-1 encoder E: an RGB frame -> a latent z whose channel vector has unit L2 norm at every pixel."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vptwin_rt.predictor.config import PredictorConfig


def normalize_latent(z: torch.Tensor, dim: int = -3) -> torch.Tensor:
    """Unit L2 norm over the channel dim at every pixel (z / (||z|| + 1e-8), as IWS)."""
    return z / (z.norm(dim=dim, keepdim=True) + 1e-8)


class Encoder(nn.Module):
    """Conv2d stack: Conv(3->w), then per downsample SiLU-Conv(stride 2)-SiLU-Conv at the new resolution (width
    w * enc_mults[level]), then a 1x1 conv to C when the last width is not C.

    With w = C = 4 and no multipliers this is the IWS encoder (~0.7k parameters); the tiny config widens it.
    Downsampling first keeps the full-resolution work to the stem.
    """

    def __init__(self, config: PredictorConfig):
        super().__init__()
        width = config.enc_hidden
        layers: list[nn.Module] = [nn.Conv2d(3, width, 3, padding=1)]
        for level in range(config.latent_downsample):
            out = config.enc_hidden * config.enc_mults[level]
            layers += [nn.SiLU(), nn.Conv2d(width, out, 3, stride=2, padding=1), nn.SiLU(),
                       nn.Conv2d(out, out, 3, padding=1)]
            width = out
        if width != config.latent_channels:
            layers += [nn.SiLU(), nn.Conv2d(width, config.latent_channels, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, S, S) in [-1, 1] -> z (B, C, S/4, S/4), unit-norm per pixel."""
        return normalize_latent(self.net(images), dim=1)


def to_model_images(frames: torch.Tensor, size: int) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, size, size) in [-1, 1] (antialiased resize when needed)."""
    images = frames.permute(0, 3, 1, 2).float().contiguous() / 127.5 - 1  # contiguous NCHW: faster convs
    if images.shape[-2:] != (size, size):
        images = F.interpolate(images, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return images


def to_uint8_frames(images: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """float (B, 3, S, S) in [-1, 1] -> uint8 (B, height, width, 3)."""
    if images.shape[-2:] != (height, width):
        images = F.interpolate(images, size=(height, width), mode="bilinear", antialias=True, align_corners=False)
    return ((images.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1)
