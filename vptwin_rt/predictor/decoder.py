"""Stage-1 consistency decoder D: a U-Net over the noisy RGB frame plus a ControlNet branch conditioned on z.

D(x_t, t, s, z) predicts v; `NoiseSchedule.jump` turns it into the (t -> s) consistency jump. The ControlNet
branch is a second copy of the U-Net's down half whose first features get the latent hint (z upsampled to
the U-Net's top resolution through convolutions); zero-initialised 1x1 convolutions add its features to the
U-Net's skips and middle, so training starts from an unconditioned U-Net and learns to use z.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vptwin_rt.predictor.config import PredictorConfig
from vptwin_rt.predictor.layers import NoiseLevelEmbedding, ResBlock2d, SelfAttention2d, group_norm, zero_module


class DownHalf(nn.Module):
    """Stem, then per level: residual blocks (+ attention), one skip, a stride-2 downsample; then the middle."""

    def __init__(self, config: PredictorConfig, in_channels: int):
        super().__init__()
        widths = [config.dec_channels * m for m in config.dec_mults]
        emb, drop = config.dec_emb, config.dec_dropout
        self.stem = nn.Conv2d(in_channels, widths[0], 3, padding=1)
        self.levels = nn.ModuleList()
        self.downs = nn.ModuleList()
        c_prev = widths[0]
        for level, width in enumerate(widths):
            blocks = nn.ModuleList()
            for _ in range(config.dec_res_blocks):
                blocks.append(ResBlock2d(c_prev, width, emb, drop))
                c_prev = width
                if level in config.dec_attn_levels:
                    blocks.append(SelfAttention2d(width, config.dec_head_channels))
            self.levels.append(blocks)
            if level < len(widths) - 1:
                self.downs.append(nn.Conv2d(width, width, 3, stride=2, padding=1))
        self.mid1 = ResBlock2d(c_prev, c_prev, emb, drop)
        self.mid_attn = SelfAttention2d(c_prev, config.dec_head_channels)
        self.mid2 = ResBlock2d(c_prev, c_prev, emb, drop)
        self.widths = widths

    def forward(self, x: torch.Tensor, emb: torch.Tensor, hint: torch.Tensor | None = None):
        h = self.stem(x)
        if hint is not None:
            h = h + hint
        skips = []
        for level, blocks in enumerate(self.levels):
            for block in blocks:
                h = block(h, emb) if isinstance(block, ResBlock2d) else block(h)
            skips.append(h)
            if level < len(self.downs):
                h = self.downs[level](h)
        h = self.mid2(self.mid_attn(self.mid1(h, emb)), emb)
        return skips, h


class UpHalf(nn.Module):
    """Per level from the bottom: concatenate the skip, residual blocks (+ attention), upsample."""

    def __init__(self, config: PredictorConfig, out_channels: int):
        super().__init__()
        widths = [config.dec_channels * m for m in config.dec_mults]
        emb, drop = config.dec_emb, config.dec_dropout
        self.levels = nn.ModuleList()
        self.ups = nn.ModuleList()
        c_prev = widths[-1]
        for level in reversed(range(len(widths))):
            width = widths[level]
            blocks = nn.ModuleList()
            for i in range(config.dec_res_blocks):
                blocks.append(ResBlock2d(c_prev + (width if i == 0 else 0), width, emb, drop))
                c_prev = width
                if level in config.dec_attn_levels:
                    blocks.append(SelfAttention2d(width, config.dec_head_channels))
            self.levels.append(blocks)
            if level > 0:
                self.ups.append(nn.Conv2d(width, widths[level - 1], 3, padding=1))
                c_prev = widths[level - 1]
        self.out = nn.Sequential(group_norm(widths[0]), nn.SiLU(),
                                 zero_module(nn.Conv2d(widths[0], out_channels, 3, padding=1)))

    def forward(self, h: torch.Tensor, skips: list[torch.Tensor], emb: torch.Tensor) -> torch.Tensor:
        for i, blocks in enumerate(self.levels):
            h = torch.cat([h, skips[-1 - i]], dim=1)
            for block in blocks:
                h = block(h, emb) if isinstance(block, ResBlock2d) else block(h)
            if i < len(self.ups):
                h = self.ups[i](F.interpolate(h, scale_factor=2, mode="nearest"))
        return self.out(h)


class LatentHint(nn.Module):
    """z (C, S/4, S/4) -> features at the U-Net's top resolution: conv, 2x-upsample+conv steps, zero conv."""

    def __init__(self, config: PredictorConfig):
        super().__init__()
        width = config.dec_channels
        ups = config.latent_downsample - (config.dec_patch.bit_length() - 1)
        layers: list[nn.Module] = [nn.Conv2d(config.latent_channels, width, 3, padding=1), nn.SiLU()]
        for _ in range(ups):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(width, width, 3, padding=1), nn.SiLU()]
        layers.append(zero_module(nn.Conv2d(width, width, 3, padding=1)))
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class ConsistencyDecoder(nn.Module):
    def __init__(self, config: PredictorConfig):
        super().__init__()
        if config.dec_patch & (config.dec_patch - 1) or config.dec_patch > 2**config.latent_downsample:
            raise ValueError("dec_patch must be a power of two no larger than the latent downsampling")
        self.patch = config.dec_patch
        pixels = 3 * self.patch**2
        self.noise_embedding = NoiseLevelEmbedding(config.dec_emb)
        self.unet_down = DownHalf(config, pixels)
        self.unet_up = UpHalf(config, pixels)
        self.control = DownHalf(config, pixels)
        self.hint = LatentHint(config)
        self.control_skips = nn.ModuleList(zero_module(nn.Conv2d(w, w, 1)) for w in self.control.widths)
        self.control_mid = zero_module(nn.Conv2d(self.control.widths[-1], self.control.widths[-1], 1))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """x_t (B, 3, S, S), t and s (B,) integer indices, z (B, C, S/4, S/4) -> v (B, 3, S, S)."""
        x = F.pixel_unshuffle(x_t, self.patch) if self.patch > 1 else x_t
        emb = self.noise_embedding(t, s)
        control_skips, control_mid = self.control(x, emb, hint=self.hint(z))
        skips, mid = self.unet_down(x, emb)
        skips = [skip + zc(c) for skip, zc, c in zip(skips, self.control_skips, control_skips, strict=True)]
        v = self.unet_up(mid + self.control_mid(control_mid), skips, emb)
        return F.pixel_shuffle(v, self.patch) if self.patch > 1 else v
