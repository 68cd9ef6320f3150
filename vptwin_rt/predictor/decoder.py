"""Stage-1 consistency decoder D(x_t, t, s, z) -> v, in two sizes sharing one output head.

Both networks estimate the clean frame x0_hat from the noisy frame x_t, its noise index t and the latent z;
`NoiseSchedule.landing_v` turns x0_hat into the v whose (t -> s) jump lands on the forward process's own
x_s = sqrt(abar_s) x0_hat + sqrt(1 - abar_s) eps_hat, eps_hat being the noise x_t implies. So a jump never
leaves the trajectory the objective trains against, whatever the pair (t, s), and one evaluation gives every
jump out of x_t (x0_hat does not depend on s). The paper's own jump formula G stays as it is.

* `UNetControlDecoder` (`dec_arch = "unet-controlnet"`, the paper's): a U-Net over x_t plus a ControlNet
  branch — a second copy of the U-Net's down half whose first features get the latent hint (z upsampled to the
  U-Net's top resolution through convolutions) — added to the U-Net's skips and middle through zero-initialised
  1x1 convolutions.
* `CompactDecoder` (`dec_arch = "compact"`, the CPU sizes): residual blocks at the latent's resolution on z and
  the pixel-unshuffled x_t, then two pixel-shuffle upsampling stages to full resolution. The U-Net spends most of
  its work on x_t, which holds nothing of x0 at the first jump; this one spends it on z.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vptwin_rt.predictor.config import PredictorConfig
from vptwin_rt.predictor.layers import ResBlock2d, SelfAttention2d, TimestepEmbedding, group_norm, zero_module
from vptwin_rt.predictor.schedule import NoiseSchedule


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
    """The shared head: x0_hat from `predict_x0` (the architecture's), v from `NoiseSchedule.landing_v`."""

    def __init__(self, config: PredictorConfig):
        super().__init__()
        self.schedule = NoiseSchedule(config.timesteps, config.noise_clip)
        self.noise_embedding = TimestepEmbedding(config.dec_emb)

    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """x_t (B, 3, S, S), t and s (B,) integer indices with s < t, z (B, C, S/4, S/4) -> v (B, 3, S, S)."""
        return self.schedule.landing_v(x_t, self.predict_x0(x_t, t, z), t, s)


class UNetControlDecoder(ConsistencyDecoder):
    def __init__(self, config: PredictorConfig):
        super().__init__(config)
        if config.dec_patch & (config.dec_patch - 1) or config.dec_patch > 2**config.latent_downsample:
            raise ValueError("dec_patch must be a power of two no larger than the latent downsampling")
        self.patch = config.dec_patch
        pixels = 3 * self.patch**2
        self.unet_down = DownHalf(config, pixels)
        self.unet_up = UpHalf(config, pixels)
        self.control = DownHalf(config, pixels)
        self.hint = LatentHint(config)
        self.control_skips = nn.ModuleList(zero_module(nn.Conv2d(w, w, 1)) for w in self.control.widths)
        self.control_mid = zero_module(nn.Conv2d(self.control.widths[-1], self.control.widths[-1], 1))

    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        x = F.pixel_unshuffle(x_t, self.patch) if self.patch > 1 else x_t
        emb = self.noise_embedding(t)
        control_skips, control_mid = self.control(x, emb, hint=self.hint(z))
        skips, mid = self.unet_down(x, emb)
        skips = [skip + zc(c) for skip, zc, c in zip(skips, self.control_skips, control_skips, strict=True)]
        x0 = self.unet_up(mid + self.control_mid(control_mid), skips, emb)
        return F.pixel_shuffle(x0, self.patch) if self.patch > 1 else x0


class CompactDecoder(ConsistencyDecoder):
    """z and unshuffled x_t -> dec_res_blocks residual blocks at the latent resolution (dec_channels wide) ->
    per upsampling stage but the last: a 3x3 conv, pixel shuffle x2 (half the channels), one residual block ->
    the last stage: a 3x3 conv to 4 RGB pixels per position, pixel shuffle x2. Every residual block is modulated
    by the noise-index embedding; nothing runs at full resolution but the shuffle."""

    def __init__(self, config: PredictorConfig):
        super().__init__(config)
        factor = 2**config.latent_downsample
        self.factor = factor
        width, emb = config.dec_channels, config.dec_emb
        self.stem = nn.Conv2d(config.latent_channels + 3 * factor**2, width, 3, padding=1)
        self.blocks = nn.ModuleList(ResBlock2d(width, width, emb, config.dec_dropout)
                                    for _ in range(config.dec_res_blocks))
        self.ups = nn.ModuleList()
        self.up_blocks = nn.ModuleList()
        for _ in range(config.latent_downsample - 1):
            self.ups.append(nn.Conv2d(width, 2 * width, 3, padding=1))  # x2 pixel shuffle: 2w -> w/2 channels
            width //= 2
            self.up_blocks.append(ResBlock2d(width, width, emb, config.dec_dropout))
        self.out = nn.Sequential(group_norm(width), nn.SiLU(), nn.Conv2d(width, 3 * 4, 3, padding=1),
                                 nn.PixelShuffle(2))

    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        emb = self.noise_embedding(t)
        h = self.stem(torch.cat([z, F.pixel_unshuffle(x_t, self.factor)], dim=1))
        for block in self.blocks:
            h = block(h, emb)
        for up, block in zip(self.ups, self.up_blocks, strict=True):
            h = block(F.pixel_shuffle(up(h), 2), emb)
        return self.out(h)


DECODERS: dict[str, type[ConsistencyDecoder]] = {"unet-controlnet": UNetControlDecoder, "compact": CompactDecoder}


def make_decoder(config: PredictorConfig) -> ConsistencyDecoder:
    return DECODERS[config.dec_arch](config)
