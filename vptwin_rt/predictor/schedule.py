"""Noise schedule and the consistency (t -> s) jump shared by the decoder and the dynamics net.

Integer noise indices t in 0..T-1 over a sigmoid beta schedule (start -3, end 3, tau 1). Networks predict v;
x0_hat = sqrt(abar_t) x_t - sqrt(1 - abar_t) v, and the jump from t to s < t is the CTM-style interpolation
G = (s / t) x_t + (1 - s / t) x0_hat. With s = t the jump is the identity; with s = 0 it returns x0_hat.

`landing_v` is the decoder's output head: from a clean-frame estimate x0 it gives the v whose jump lands on
the forward process's own point x_s = sqrt(abar_s) x0 + sqrt(1 - abar_s) eps, with the noise eps that x_t
implies. Every jump then stays on the trajectory the decoder was trained on, so three jumps cannot drift away
from one (see docs/predictor.md, "Stage 1").
"""

from __future__ import annotations

import math

import torch


def sigmoid_alphas_cumprod(timesteps: int, start: float = -3.0, end: float = 3.0, tau: float = 1.0) -> torch.Tensor:
    """abar_t for t = 0..timesteps-1 from a sigmoid-shaped cumulative-signal curve (float64)."""
    grid = torch.linspace(0, timesteps, timesteps + 1, dtype=torch.float64) / timesteps
    sig_start = 1 / (1 + math.exp(-start / tau))
    sig_end = 1 / (1 + math.exp(-end / tau))
    curve = (sig_end - torch.sigmoid((grid * (end - start) + start) / tau)) / (sig_end - sig_start)
    curve = curve / curve[0]
    betas = (1 - curve[1:] / curve[:-1]).clamp(0, 0.999)
    return torch.cumprod(1 - betas, dim=0)


class NoiseSchedule:
    def __init__(self, timesteps: int = 1000, noise_clip: float = 6.0):
        self.timesteps = timesteps
        self.noise_clip = noise_clip
        self.alphas_cumprod = sigmoid_alphas_cumprod(timesteps).float()

    def _abar(self, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        abar = self.alphas_cumprod.to(like.device)[t.long()]
        return abar.reshape(*t.shape, *([1] * (like.dim() - t.dim())))

    def noise(self, shape: tuple[int, ...], generator: torch.Generator | None = None) -> torch.Tensor:
        """Standard Gaussian clipped to [-noise_clip, noise_clip]."""
        return torch.randn(shape, generator=generator).clamp_(-self.noise_clip, self.noise_clip)

    def add_noise(self, x0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps; index 0 means clean (x0 itself).

        t has the leading dims of x0 (e.g. (B,) for images, (B, L) for latent windows).
        """
        abar = self._abar(t, x0)
        noisy = abar.sqrt() * x0 + (1 - abar).sqrt() * eps
        clean = (t == 0).reshape(abar.shape)
        return torch.where(clean, x0, noisy)

    def jump(self, x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """G(x_t, t, s) = (s/t) x_t + (1 - s/t) x0_hat with x0_hat from the v-prediction."""
        abar = self._abar(t, x_t)
        x0_hat = abar.sqrt() * x_t - (1 - abar).sqrt() * v
        ratio = (s.float() / t.float().clamp(min=1)).reshape(abar.shape)
        return ratio * x_t + (1 - ratio) * x0_hat

    def landing_v(self, x_t: torch.Tensor, x0: torch.Tensor, t: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """The v for which jump(x_t, v, t, s) = sqrt(abar_s) x0 + sqrt(1 - abar_s) eps_hat (x0 itself at s = 0),
        eps_hat = (x_t - sqrt(abar_t) x0) / sqrt(1 - abar_t). Needs 0 <= s < t."""
        abar_t, abar_s = self._abar(t, x_t), self._abar(s, x_t)
        eps_hat = (x_t - abar_t.sqrt() * x0) / (1 - abar_t).sqrt()
        clean = (s == 0).reshape(abar_s.shape)
        target = torch.where(clean, x0, abar_s.sqrt() * x0 + (1 - abar_s).sqrt() * eps_hat)
        ratio = (s.float() / t.float()).reshape(abar_t.shape)
        x0_for_jump = (target - ratio * x_t) / (1 - ratio)
        return (abar_t.sqrt() * x_t - x0_for_jump) / (1 - abar_t).sqrt()

    def inference_schedule(self, steps: int) -> list[tuple[int, int]]:
        """[(t, s), ...] jumps from T-1 to 0 in `steps` equal parts: 3 -> 999->666->333->0."""
        points = torch.linspace(self.timesteps - 1, 0, steps + 1).round().long().tolist()
        return list(zip(points[:-1], points[1:], strict=True))
