"""VPTwin-Core: encoder E and consistency decoder D (Stage 1) and dynamics F (Stage 2), with their losses.

The model takes tensors only; where they came from (logs, synthetic scenes) is the dataset module's concern.
Latent windows are (B, L, C, h, w); rollout context is (B, slots, L, C, h, w); actions are raw (B, L, 14).
The losses draw their noise levels and noise from the caller's CPU generator and move them to the data's device
(`vptwin_rt.device`), so the draws are the same on every device.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vptwin_rt.predictor.config import PredictorConfig
from vptwin_rt.predictor.decoder import make_decoder
from vptwin_rt.predictor.dynamics import DynamicsNet, SlotCache
from vptwin_rt.predictor.encoder import Encoder, normalize_latent
from vptwin_rt.predictor.schedule import NoiseSchedule


class VPTwinCore(nn.Module):
    def __init__(self, config: PredictorConfig, with_dynamics: bool = True):
        super().__init__()
        self.config = config
        self.schedule = NoiseSchedule(config.timesteps, config.noise_clip)
        self.encoder = Encoder(config)
        self.decoder = make_decoder(config)
        self.dynamics = DynamicsNet(config) if with_dynamics else None

    @property
    def device(self) -> torch.device:
        """The device the weights are on."""
        return next(self.encoder.parameters()).device

    # ---------------------------------------------------------------- Stage 1
    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) in [-1, 1] -> (B, C, S/4, S/4), unit-norm per pixel."""
        return self.encoder(images)

    def decode(self, z: torch.Tensor, generator: torch.Generator | None = None,
               steps: int | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Latents (B, C, h, w) -> images in [-1, 1]: `steps` (default: the config's dec_infer_steps)
        deterministic consistency jumps from clipped noise (drawn from `generator`, or `noise` (1, 3, S, S)
        given: the same start for every latent)."""
        size = self.config.image_size
        if noise is None:
            x = self.schedule.noise((z.shape[0], 3, size, size), generator).to(z.device)
        else:
            x = noise.to(z.device).expand(z.shape[0], -1, -1, -1)
        for t_idx, s_idx in self.schedule.inference_schedule(steps or self.config.dec_infer_steps):
            t = torch.full((z.shape[0],), t_idx, dtype=torch.long, device=z.device)
            s = torch.full_like(t, s_idx)
            x = self.schedule.jump(x, self.decoder(x, t, s, z), t, s)
        return x.clamp(-1, 1)

    def stage1_pairs(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(t, s) per sample: with probability stage1_schedule_prob a jump of the paper's 3-jump inference
        schedule (999->666, 666->333, 333->0), otherwise t ~ U{1..T-1}, s ~ U{0..t-1}."""
        t = torch.randint(1, self.config.timesteps, (batch,), generator=generator)
        s = (torch.rand(batch, generator=generator) * t.float()).long().clamp(max=t - 1)
        pairs = torch.tensor(self.schedule.inference_schedule(self.config.dec_train_schedule_steps))
        pick = pairs[torch.randint(len(pairs), (batch,), generator=generator)]
        on_schedule = torch.rand(batch, generator=generator) < self.config.stage1_schedule_prob
        return torch.where(on_schedule, pick[:, 0], t), torch.where(on_schedule, pick[:, 1], s)

    def stage1_loss(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Latent-conditioned consistency training, one decoder evaluation per frame:
        MSE(G(x_t, t, s), x_s) with x_t and x_s from the same noise (the paper's objective), plus the jump to
        s = 0 from the same x_t, MSE + stage1_l1 * L1 against the clean frame (x0_hat does not depend on s)."""
        z = self.encode(images)
        t, s = (x.to(images.device) for x in self.stage1_pairs(images.shape[0], generator))
        eps = self.schedule.noise(images.shape, generator).to(images.device)
        x_t = self.schedule.add_noise(images, t, eps)
        x_s = self.schedule.add_noise(images, s, eps)
        x0_hat = self.decoder.predict_x0(x_t, t, z)
        landed = self.schedule.jump(x_t, self.schedule.landing_v(x_t, x0_hat, t, s), t, s)
        return (F.mse_loss(landed, x_s) + F.mse_loss(x0_hat, images)
                + self.config.stage1_l1 * F.l1_loss(x0_hat, images))

    # ---------------------------------------------------------------- Stage 2
    def dynamics_window(self, x: torch.Tensor, t: torch.Tensor, s: torch.Tensor, actions: torch.Tensor,
                        context: torch.Tensor | None, anchor: torch.Tensor | None) -> torch.Tensor:
        """The consistency jump of every slot of a window: G(x, t, s) slot by slot (B, L, C, h, w).

        F's output is defined for the terminal slot; history slots have t = s, where G is the identity. With
        dyn_residual, F predicts the step from a base latent (the previous slot's, or with dyn_residual_base
        "anchor" the episode's first) and `landing_v` turns x0_hat = base + step into the v of the terminal jump.
        """
        out = self.dynamics(x, t, s, actions, context, anchor)
        v = torch.zeros_like(x)
        v[:, -1] = self._terminal_v(out, x[:, -1], x[:, -2], anchor, t[:, -1], s[:, -1])
        return self.schedule.jump(x, v, t, s)

    def extend_window(self, new: torch.Tensor, t: torch.Tensor, s: torch.Tensor, actions: torch.Tensor,
                      context: torch.Tensor | None, anchor: torch.Tensor | None, cache: SlotCache,
                      before_last: torch.Tensor) -> torch.Tensor:
        """`dynamics_window`'s terminal slot (B, C, h, w) for the window of the `cache`d slots followed by `new`
        (B, k, C, h, w; t, s, actions and context for these k slots only); `before_last` is the slot before the
        terminal one. The k - 1 history slots of `new` join the cache."""
        out = self.dynamics.extend(new, t, s, actions, context, anchor, cache, commit=new.shape[1] - 1)
        x, t, s = new[:, -1], t[:, -1], s[:, -1]
        return self.schedule.jump(x, self._terminal_v(out, x, before_last, anchor, t, s), t, s)

    def _terminal_v(self, out, x, before, anchor, t, s) -> torch.Tensor:
        """The terminal slot's v from F's output: with dyn_residual, the v that lands on base + out (the base the
        slot before it, `before`, or the anchor)."""
        if not self.config.dyn_residual:
            return out
        base = anchor if self.config.dyn_residual_base == "anchor" else before
        return self.schedule.landing_v(x, base + out, t, s)

    def stage2_loss(self, latents: torch.Tensor, actions: torch.Tensor, context: torch.Tensor | None,
                    anchor: torch.Tensor | None, generator: torch.Generator) -> torch.Tensor:
        """Terminal-only supervision with the uniform-MSE objective.

        History slots j < L-1: t_j = s_j ~ U{1..history_noise_max} (identity jump, zero residual);
        terminal slot: t = T-1, s = 0, target the clean latent. The MSE is averaged over all slots, so the
        effective objective is (1/L) ||z_hat - z||^2 on the terminal latent.
        """
        b, length = latents.shape[:2]
        t = torch.randint(1, self.config.history_noise_max + 1, (b, length), generator=generator)
        t[:, -1] = self.config.timesteps - 1
        t = t.to(latents.device)
        s = t.clone()
        s[:, -1] = 0
        eps = self.schedule.noise(latents.shape, generator).to(latents.device)
        x_t = self.schedule.add_noise(latents, t, eps)
        target = self.schedule.add_noise(latents, s, eps)  # history: = x_t; terminal: clean
        return F.mse_loss(self.dynamics_window(x_t, t, s, actions, context, anchor), target)

    @staticmethod
    def renormalize(window: torch.Tensor) -> torch.Tensor:
        return normalize_latent(window, dim=2)
