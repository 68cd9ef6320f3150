"""Stage-2 dynamics F: a 3-D spatiotemporal U-Net over a window of L <= H latent frames.

Input volume (channels per slot): the mixed-noise observation latent, then `context_slots` rollout latents
(channel concatenation at the first convolution), then optionally the anchor latent. Per slot, FiLM from the
(t, s) noise-level embedding and, separately, FiLM from the action embedding modulate every residual block;
with `dyn_action_map` the action embedding is also decoded to a per-pixel feature map added at the bottleneck.
Blocks factorise space and time: (1,3,3) convolutions and spatial attention per frame, causal
temporal attention with rotary positions across frames (so any prefix length L works).

Only the terminal slot is denoised (history slots have t = s, where the consistency jump is the identity
whatever the net outputs). Every normalisation is per frame (`FrameGroupNorm`), so a slot's features depend
on other slots only through the causal temporal attention: a history slot's features do not change with the
window's length, and the up half, which has no temporal mixing, runs on the terminal slot alone with exactly
the output it would give running on every slot (`terminal_only=False` runs it on all; a test compares them).
The same property lets a rollout whose window only grows run each new slot through F once: `SlotCache` keeps
the keys and values every temporal attention layer computed for the history slots, and `extend` runs the new
slots alone against them (`inference.rollout_latents`; a test compares it with the whole window).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from vptwin_rt.predictor.config import PredictorConfig
from vptwin_rt.predictor.layers import timestep_embedding, zero_module


class FrameGroupNorm(nn.GroupNorm):
    """GroupNorm of each frame on its own: statistics over (C/groups, h, w), never across time slots."""

    def __init__(self, channels: int):
        super().__init__(math.gcd(8, channels), channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, length, h, w = x.shape
        y = super().forward(x.transpose(1, 2).reshape(b * length, c, h, w))
        return y.reshape(b, length, c, h, w).transpose(1, 2)


class ResBlock3d(nn.Module):
    """GN-SiLU-Conv(1,3,3); noise FiLM (scale-shift norm); action FiLM; SiLU-Conv(1,3,3); residual."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int):
        super().__init__()
        self.norm1 = FrameGroupNorm(c_in)
        self.conv1 = FrameConv(c_in, c_out)
        self.noise_film = nn.Linear(emb_dim, 2 * c_out)
        self.action_film = nn.Linear(emb_dim, 2 * c_out)
        self.norm2 = FrameGroupNorm(c_out)
        self.conv2 = zero_module(FrameConv(c_out, c_out))
        self.skip = FrameConv(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, noise_emb: torch.Tensor, action_emb: torch.Tensor) -> torch.Tensor:
        """x (B, C, L, h, w); embeddings (B, L, E)."""
        h = self.conv1(F.silu(self.norm1(x)))
        scale, shift = _per_frame(self.noise_film(F.silu(noise_emb))).chunk(2, dim=1)
        h = self.norm2(h) * (1 + scale) + shift
        a_scale, a_shift = _per_frame(self.action_film(action_emb)).chunk(2, dim=1)
        h = h * (1 + a_scale) + a_shift
        return self.skip(x) + self.conv2(F.silu(h))


class FrameConv(nn.Module):
    """A Conv3d with kernel (1, k, k) computed as a Conv2d over every frame (oneDNN's fast path on CPU)."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 3, stride: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, length, h, w = x.shape
        y = self.conv(x.transpose(1, 2).reshape(b * length, c, h, w))
        return y.reshape(b, length, *y.shape[1:]).transpose(1, 2)


def _per_frame(film: torch.Tensor) -> torch.Tensor:
    """(B, L, 2C) -> (B, 2C, L, 1, 1) to broadcast over pixels."""
    return film.permute(0, 2, 1)[..., None, None]


def _rotary(x: torch.Tensor, offset: int = 0) -> torch.Tensor:
    """Rotary position embedding along the sequence dim of (N, heads, L, d), positions offset .. offset+L-1."""
    length, dim = x.shape[-2], x.shape[-1]
    half = dim // 2
    freqs = 1.0 / (10_000 ** (torch.arange(half, dtype=torch.float32, device=x.device) / half))
    angles = torch.arange(offset, offset + length, dtype=torch.float32, device=x.device)[:, None] * freqs
    cos, sin = angles.cos(), angles.sin()
    x1, x2 = x[..., :half], x[..., half : 2 * half]
    rotated = torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)
    return torch.cat([rotated, x[..., 2 * half :]], dim=-1)


class _SelfAttention(nn.Module):
    """Norm, joint q/k/v projection and a zero-initialised output projection (the block starts as identity)."""

    def __init__(self, channels: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm = FrameGroupNorm(channels)
        self.qkv = nn.Linear(channels, 3 * channels)
        self.proj = zero_module(nn.Linear(channels, channels))


class SlotCache:
    """The rotated keys and values of the history slots, per temporal attention layer, for `DynamicsNet.extend`.

    `length` slots are cached; the slots an `extend` call runs sit at positions length, length + 1, ...
    """

    def __init__(self) -> None:
        self.length = 0
        self.kv: dict[nn.Module, tuple[torch.Tensor, torch.Tensor]] = {}


class TemporalAttention(_SelfAttention):
    """Causal self-attention across the L frames at every pixel, rotary positions, residual. With a cache, x
    holds the slots after the cached ones, which attend to those too; the first `commit` of them join it."""

    def forward(self, x: torch.Tensor, cache: SlotCache | None = None, commit: int = 0) -> torch.Tensor:
        b, c, length, h, w = x.shape
        seq = self.norm(x).permute(0, 3, 4, 2, 1).reshape(b * h * w, length, c)
        q, k, v = self.qkv(seq).reshape(b * h * w, length, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        offset = cache.length if cache is not None else 0
        q, k = _rotary(q, offset), _rotary(k, offset)
        if cache is None or not offset:
            out = F.scaled_dot_product_attention(q, k, v, is_causal=True)
        else:
            past_k, past_v = cache.kv[self]
            k_all, v_all = torch.cat([past_k, k], dim=2), torch.cat([past_v, v], dim=2)
            visible = torch.ones(length, offset + length, dtype=torch.bool, device=x.device).tril(offset)
            out = F.scaled_dot_product_attention(q, k_all, v_all, attn_mask=visible)
        if cache is not None and commit:
            old = cache.kv.get(self)
            new_k, new_v = k[:, :, :commit], v[:, :, :commit]
            cache.kv[self] = (new_k, new_v) if old is None else (torch.cat([old[0], new_k], 2),
                                                                 torch.cat([old[1], new_v], 2))
        out = self.proj(out.transpose(1, 2).reshape(b * h * w, length, c))
        return x + out.reshape(b, h, w, length, c).permute(0, 4, 3, 1, 2)


class SpatialAttention(_SelfAttention):
    """Self-attention over the pixels of each frame separately, residual."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, length, h, w = x.shape
        seq = self.norm(x).permute(0, 2, 3, 4, 1).reshape(b * length, h * w, c)
        q, k, v = self.qkv(seq).reshape(b * length, h * w, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        out = self.proj(out.transpose(1, 2).reshape(b * length, h * w, c))
        return x + out.reshape(b, length, h, w, c).permute(0, 4, 1, 2, 3)


class Level(nn.Module):
    """Residual blocks, then (optional) spatial attention and (optional) causal temporal attention."""

    def __init__(self, c_in: int, c_out: int, blocks: int, emb: int, heads: int, spatial: bool, temporal: bool):
        super().__init__()
        self.blocks = nn.ModuleList(ResBlock3d(c_in if i == 0 else c_out, c_out, emb) for i in range(blocks))
        self.spatial = SpatialAttention(c_out, heads) if spatial else None
        self.temporal = TemporalAttention(c_out, heads) if temporal else None

    def forward(self, x, noise_emb, action_emb, cache: SlotCache | None = None, commit: int = 0):
        for block in self.blocks:
            x = block(x, noise_emb, action_emb)
        if self.spatial is not None:
            x = self.spatial(x)
        if self.temporal is not None:
            x = self.temporal(x, cache, commit)
        return x


class DynamicsNet(nn.Module):
    def __init__(self, config: PredictorConfig):
        super().__init__()
        self.config = config
        c_lat = config.latent_channels
        self.in_channels = c_lat * (1 + config.context_slots + int(config.anchor_first_frame))
        widths = [config.dyn_channels * m for m in config.dyn_mults]
        emb, heads, k = config.dyn_emb, config.dyn_heads, config.dyn_init_kernel
        self.noise_mlp = nn.Sequential(nn.Linear(2 * emb, emb), nn.SiLU(), nn.Linear(emb, emb))
        self.action_mlp = nn.Sequential(  # IWS action encoder widths 14 -> 64 -> 128 -> 128 -> emb
            nn.Linear(config.action_dim, 64), nn.ReLU(), nn.Linear(64, 128), nn.ReLU(),
            nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, emb))
        # Actions are range-normalised to [-1, 1] with the training data's per-dim bounds (saved with weights).
        self.register_buffer("action_low", torch.full((config.action_dim,), -1.0))
        self.register_buffer("action_high", torch.full((config.action_dim,), 1.0))
        self.stem = FrameConv(self.in_channels, widths[0], k)
        self.stem_temporal = TemporalAttention(widths[0], heads) if config.dyn_stem_temporal_attn else None
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        c_prev = widths[0]
        for level, width in enumerate(widths):
            spatial = level in config.dyn_spatial_attn_levels
            temporal = level in config.dyn_temporal_attn_levels
            self.down.append(Level(c_prev, width, config.dyn_res_blocks, emb, heads, spatial, temporal))
            c_prev = width
            if level < len(widths) - 1:
                self.downsample.append(
                    FrameConv(width, width, stride=2) if config.dyn_downsample else nn.Identity())
        if config.dyn_action_map:
            # FiLM scales and shifts every pixel alike, so from actions alone it cannot draw something that is not
            # in the frame yet (an arm entering from off-screen); a per-pixel map of the bottleneck can.
            side = config.latent_size // (2 ** (len(widths) - 1) if config.dyn_downsample else 1)
            self.action_map_shape = (c_prev, side, side)
            self.action_map = nn.Sequential(nn.Linear(emb, 4 * emb), nn.SiLU(),
                                            zero_module(nn.Linear(4 * emb, c_prev * side * side)))
        self.mid = Level(c_prev, c_prev, 2, emb, heads, spatial=True, temporal=True)
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for level in reversed(range(len(widths))):
            self.up.append(Level(c_prev + widths[level], widths[level], config.dyn_res_blocks, emb, heads,
                                 level in config.dyn_spatial_attn_levels, temporal=False))
            c_prev = widths[level]
            if level > 0:
                self.upsample.append(FrameConv(c_prev, widths[level - 1]))
                c_prev = widths[level - 1]
        self.out = nn.Sequential(FrameGroupNorm(widths[0]), nn.SiLU(), zero_module(FrameConv(widths[0], c_lat, 1)))

    def set_action_bounds(self, low: torch.Tensor, high: torch.Tensor) -> None:
        self.action_low.copy_(low)
        self.action_high.copy_(high)

    def normalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        span = (self.action_high - self.action_low).clamp(min=1e-6)
        return ((actions - self.action_low) / span * 2 - 1).clamp(-1.5, 1.5)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, actions: torch.Tensor,
                context: torch.Tensor | None = None, anchor: torch.Tensor | None = None) -> torch.Tensor:
        """x_t (B, L, C, h, w) mixed-noise window; t, s (B, L); actions (B, L, 14) raw;
        context (B, slots, L, C, h, w); anchor (B, C, h, w). Returns the terminal slot's output (B, C, h, w):
        v, or with dyn_residual the step x0_hat - base. The up half runs on that slot only."""
        return self._run(x_t, t, s, actions, context, anchor, terminal_only=True)[:, 0]

    def all_slots(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, actions: torch.Tensor,
                  context: torch.Tensor | None = None, anchor: torch.Tensor | None = None) -> torch.Tensor:
        """The output of every slot (B, L, C, h, w), the up half run on all of them: what the shortcut in
        `forward` must equal on the terminal slot."""
        return self._run(x_t, t, s, actions, context, anchor, terminal_only=False)

    def extend(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, actions: torch.Tensor,
               context: torch.Tensor | None, anchor: torch.Tensor | None, cache: SlotCache,
               commit: int) -> torch.Tensor:
        """`forward` on the window of the cached slots followed by these (inputs as `forward`'s, for the new
        slots only): the last new slot's output. The first `commit` new slots join the cache."""
        out = self._run(x_t, t, s, actions, context, anchor, terminal_only=True, cache=cache, commit=commit)[:, 0]
        cache.length += commit
        return out

    def _run(self, x_t, t, s, actions, context, anchor, terminal_only: bool, cache: SlotCache | None = None,
             commit: int = 0) -> torch.Tensor:
        b, length = x_t.shape[:2]
        parts = [x_t]
        if self.config.context_slots:
            parts.append(context.permute(0, 2, 1, 3, 4, 5).flatten(2, 3))
        if self.config.anchor_first_frame:
            parts.append(anchor[:, None].expand(b, length, *anchor.shape[1:]))
        volume = torch.cat(parts, dim=2).permute(0, 2, 1, 3, 4)  # (B, C_in, L, h, w)
        emb_dim = self.config.dyn_emb
        noise_emb = self.noise_mlp(torch.cat([timestep_embedding(t, emb_dim), timestep_embedding(s, emb_dim)], -1))
        action_emb = self.action_mlp(self.normalize_actions(actions))

        keep = slice(-1, None) if terminal_only else slice(None)
        h = self.stem(volume)
        if self.stem_temporal is not None:
            h = self.stem_temporal(h, cache, commit)
        skips = []
        for level, block in enumerate(self.down):
            h = block(h, noise_emb, action_emb, cache, commit)
            skips.append(h[:, :, keep])
            if level < len(self.downsample):
                h = self.downsample[level](h)
        if self.config.dyn_action_map:
            h = h + self.action_map(action_emb).reshape(b, length, *self.action_map_shape).transpose(1, 2)
        h = self.mid(h, noise_emb, action_emb, cache, commit)[:, :, keep]
        noise_last, action_last = noise_emb[:, keep], action_emb[:, keep]
        for i, block in enumerate(self.up):
            h = block(torch.cat([h, skips[-1 - i]], dim=1), noise_last, action_last)
            if i < len(self.upsample):
                if self.config.dyn_downsample:
                    h = F.interpolate(h, scale_factor=(1, 2, 2), mode="nearest")
                h = self.upsample[i](h)
        return self.out(h).transpose(1, 2)
