"""Autoregressive inference, as Appendix "Autoregressive inference".

Start from the encoded observation(s) without padding; each step appends a standard Gaussian latent clipped to
[-6, 6] and keeps at most H slots (a shorter prefix until the window holds H). Existing slots carry the
stabilisation noise index (t = s = 15; they are tagged, not re-noised, as in IWS); F denoises the new slot in
dyn_infer_steps jumps (one: 999 -> 0). The whole updated window — history latents as rewritten by the jump
and re-normalised — is carried into the next step. Actions and rollout context use the window's frame indices.
While the window only grows, the history slots' identity jumps change nothing and their features are those of
the steps before, so only the new slots run through F, against the cached history (`dynamics.SlotCache`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from vptwin_rt.predictor.dynamics import SlotCache
from vptwin_rt.predictor.model import VPTwinCore

# (window, t, s, actions, context, anchor) -> updated window; VPTwinCore.dynamics_window by default.
DynamicsStep = Callable[..., torch.Tensor]


@torch.no_grad()
def rollout_latents(model: VPTwinCore, observed: torch.Tensor, actions: torch.Tensor, context: torch.Tensor | None,
                    n_future: int, generator: torch.Generator | None = None,
                    step: DynamicsStep | None = None, anchor: torch.Tensor | None = None,
                    history_level: int | None = None) -> torch.Tensor:
    """observed (B, n, C, h, w) latents of frames 0..n-1; actions (B, n + n_future, 14) for every frame;
    context (B, slots, n + n_future, C, h, w) or None; anchor (B, C, h, w), the episode's first latent
    (default: observed frame 0; used only with anchor_first_frame); history_level: the noise index history slots
    are tagged with (default: the config's stabilization_level). Returns latents of frames n..n+n_future-1."""
    config, schedule = model.config, model.schedule
    b, n = observed.shape[:2]
    if not config.anchor_first_frame:
        anchor = None
    elif anchor is None:
        anchor = observed[:, 0]
    window = observed[:, -config.horizon :]
    level = config.stabilization_level if history_level is None else history_level
    jumps = schedule.inference_schedule(config.dyn_infer_steps)
    cache = SlotCache() if step is None else None  # while the window only grows (see below)
    step = step or model.dynamics_window
    predictions = []
    for frame in range(n, n + n_future):
        fresh = schedule.noise((b, *observed.shape[2:]), generator).to(observed.device)
        grows = window.shape[1] < config.horizon
        window = torch.cat([window, fresh[:, None]], dim=1)[:, -config.horizon :]
        length = window.shape[1]
        first = frame - length + 1  # frame index of slot 0
        window_actions = actions[:, first : frame + 1]
        window_context = context[:, :, first : frame + 1] if context is not None else None
        if cache is not None and grows:
            # No slot has left the window, so the history slots' features are the ones F computed before: run
            # only the slots not yet cached (the previous prediction and the fresh one). The identity jumps of
            # the history slots, and their renormalisation, change nothing.
            new, lo = window[:, cache.length :], cache.length
            for t_idx, s_idx in jumps:
                t = torch.full((b, new.shape[1]), level, dtype=torch.long, device=observed.device)
                s = t.clone()
                t[:, -1], s[:, -1] = t_idx, s_idx
                ctx = window_context[:, :, lo:] if window_context is not None else None
                new = model.extend_window(new, t, s, window_actions[:, lo:], ctx, anchor, cache,
                                          window[:, -2])[:, None]
                lo = length - 1
            window = torch.cat([window[:, :-1], model.renormalize(new)], dim=1)
        else:
            cache = None  # the window slides: every slot's features change, run it whole from here on
            history = torch.full((b, length), level, dtype=torch.long, device=observed.device)
            for t_idx, s_idx in jumps:
                t, s = history.clone(), history.clone()
                t[:, -1], s[:, -1] = t_idx, s_idx
                window = step(window, t, s, window_actions, window_context, anchor)
            window = model.renormalize(window)
        predictions.append(window[:, -1])
    return torch.stack(predictions, dim=1)


@torch.no_grad()
def decode_latents(model: VPTwinCore, latents: torch.Tensor, generator: torch.Generator | None = None,
                   batch: int = 16, steps: int | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
    """(N, C, h, w) -> (N, 3, S, S) images in [-1, 1], `steps` decoder jumps each (default: the config's);
    `noise` (1, 3, S, S): every latent decoded from that one start instead of fresh noise each."""
    return torch.cat([model.decode(chunk, generator, steps, noise) for chunk in latents.split(batch)], dim=0)


@torch.no_grad()
def decode_change(model: VPTwinCore, latents: torch.Tensor, reference: torch.Tensor, generator: torch.Generator,
                  steps: int | None = None) -> torch.Tensor:
    """The decoded change of every latent (N, C, h, w) since `reference` (C, h, w), in image units
    (N, 3, S, S): D(z) - D(reference), both decoded from one shared noise start, so whatever the decoder gets
    wrong about the scene itself (its reconstruction error) is the same in both terms and cancels."""
    size = model.config.image_size
    noise = model.schedule.noise((1, 3, size, size), generator)
    base = model.decode(reference[None], steps=steps, noise=noise)
    return decode_latents(model, latents, steps=steps, noise=noise) - base
