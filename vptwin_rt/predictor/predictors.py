"""The shipped predictors: VPTwin-Core / the action-only baseline (one class, from a checkpoint), and the two
honest references — copy the last observed frame, and show the raw simulation render of seed 0."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from vptwin_rt.device import FLOAT32, autocast, check_precision, resolve_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor import checkpoint as ckpt
from vptwin_rt.predictor.context import cycle_slots
from vptwin_rt.predictor.encoder import to_uint8_frames
from vptwin_rt.predictor.inference import decode_change, decode_latents, rollout_latents
from vptwin_rt.predictor.latents import LatentCache, encode_video, encoder_for
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.request import ACTION_ONLY, VPTWIN_CORE, PredictionRequest


class CopyLastPredictor:
    """Every future frame is the last observed frame (the floor a learned model must clear)."""

    model_id = "copy-last"
    checkpoint_hash = ""
    uses_seeds = False

    def predict(self, request: PredictionRequest) -> np.ndarray:
        request.validate(needs_seeds=False)
        return np.repeat(request.context_frames[-1:], request.n_frames - request.n_context, axis=0)


class SimSeed0Predictor:
    """The raw render of simulation seed 0 (if the learned model does not beat it, it adds nothing)."""

    model_id = "sim-seed0"
    checkpoint_hash = ""
    uses_seeds = True

    def predict(self, request: PredictionRequest) -> np.ndarray:
        request.validate(needs_seeds=True)
        if 0 not in request.seed_ids:
            raise VPTwinError(f"sim-seed0 needs rollout seed 0; the request has seeds {request.seed_ids}")
        return request.seed_frames[request.seed_ids.index(0), request.n_context :].copy()


class LearnedPredictor:
    """VPTwin-Core (context_slots > 0) or the action-only IWS baseline (context_slots = 0).

    The rollouts a request carries are cycled over the slots in their order (none: all-zero context): which
    rollouts those are is the caller's choice (the replay runner's, `context.choose_context`), never the
    predictor's. Options: noise_seed fixes the Gaussian
    latents, so the same request always gives the same frames; decoder_steps overrides the number of
    consistency-decoder jumps of the checkpoint's config (3 = the paper's 999 -> 666 -> 333 -> 0, the default);
    stabilization_level overrides the noise index history slots are tagged with (the config's by default);
    latent_cache is a folder where encoded seed clips are kept (`latents.LatentCache`; it changes no frame);
    pixel_residual (default on) composes each predicted frame as the last observed frame plus the decoded
    change since it (`inference.decode_change`), so what the model keeps still is shown as observed rather
    than as the decoder redraws it (off: the decoded frames themselves, as the paper; docs/predictor.md);
    precision "bf16" runs the networks under bf16 autocast. The model runs on the device it is on (a checkpoint's
    is loaded onto `device`, `vptwin_rt.device`); its noise is drawn on the CPU whatever the device.
    """

    def __init__(self, model: VPTwinCore, model_id: str, checkpoint_hash: str, noise_seed: int = 0,
                 decoder_steps: int | None = None, stabilization_level: int | None = None,
                 latent_cache: str | Path | None = None, pixel_residual: bool = True, precision: str = FLOAT32):
        if decoder_steps is not None and not 1 <= int(decoder_steps) <= model.config.timesteps - 1:
            raise VPTwinError(f"decoder_steps must be between 1 and {model.config.timesteps - 1}, got {decoder_steps}")
        top = model.config.history_noise_max  # history tags outside what Stage 2 trained on mean nothing to F
        if stabilization_level is not None and not 1 <= int(stabilization_level) <= top:
            raise VPTwinError(f"stabilization_level must be between 1 and {top} (the history noise Stage 2 "
                              f"trained on), got {stabilization_level}")
        self.model = model.eval()
        self.model_id = model_id
        self.training_seeds: dict[int, int] = {}  # stage -> training seed (from the checkpoint)
        self.checkpoint_hash = checkpoint_hash
        self.uses_seeds = model.config.context_slots > 0
        self.noise_seed = noise_seed
        self.decoder_steps = None if decoder_steps is None else int(decoder_steps)
        self.stabilization_level = None if stabilization_level is None else int(stabilization_level)
        if not isinstance(pixel_residual, bool):
            raise VPTwinError(f"pixel_residual must be true or false, got {pixel_residual!r}")
        self.pixel_residual = pixel_residual
        self.precision = check_precision(precision)
        self.device = model.device
        cache = None if latent_cache is None else LatentCache(latent_cache, model, precision)
        self.encode_clip = encoder_for(model, cache)

    @classmethod
    def from_checkpoint(cls, directory: Path, *, device: str = "cpu", **options) -> LearnedPredictor:
        """The checkpoint in `directory` on `device` (`--device`'s names)."""
        model, manifest = ckpt.load_model(directory, resolve_device(device))
        kind = VPTWIN_CORE if model.config.context_slots else ACTION_ONLY
        predictor = cls(model, f"{kind}:{manifest.get('family', '')}:{directory.name}",
                        ckpt.checkpoint_hash(directory), **options)
        stages = manifest.get("stages", {})
        predictor.training_seeds = {int(stage): int(record["seed"]) for stage, record in stages.items()
                                    if isinstance(record, dict) and isinstance(record.get("seed"), int)}
        return predictor

    @torch.no_grad()
    def predict(self, request: PredictionRequest) -> np.ndarray:
        request.validate(needs_seeds=self.uses_seeds)
        with autocast(self.device, self.precision):
            return self._predict(request)

    def _predict(self, request: PredictionRequest) -> np.ndarray:
        model, device = self.model, self.device
        generator = torch.Generator().manual_seed(self.noise_seed)
        height, width = request.context_frames.shape[1:3]
        observed = encode_video(model, request.context_frames)[None]
        actions = torch.from_numpy(np.asarray(request.actions, np.float32))[None].to(device)
        context = None
        if self.uses_seeds:
            slots = cycle_slots(list(request.seed_ids or []), model.config.context_slots)
            encoded = {k: self.encode_clip(request.seed_frames[request.seed_ids.index(k)])
                       for k in dict.fromkeys(s for s in slots if s is not None)}
            zeros = torch.zeros_like(observed[0, :1]).expand(request.n_frames, *observed.shape[2:])
            context = torch.stack([encoded[k] if k is not None else zeros for k in slots])[None]
        anchor = None
        if request.anchor_frame is not None and model.config.anchor_first_frame:
            anchor = encode_video(model, request.anchor_frame[None])
        latents = rollout_latents(model, observed, actions, context, request.n_frames - request.n_context, generator,
                                  anchor=anchor, history_level=self.stabilization_level)
        if not self.pixel_residual:
            images = decode_latents(model, latents[0], generator, steps=self.decoder_steps)
            return to_uint8_frames(images, height, width).cpu().numpy()
        change = decode_change(model, latents[0], observed[0, -1], generator, steps=self.decoder_steps)
        if change.shape[-2:] != (height, width):
            change = F.interpolate(change, size=(height, width), mode="bilinear", antialias=True, align_corners=False)
        last = torch.from_numpy(request.context_frames[-1]).to(device).permute(2, 0, 1).float() / 127.5 - 1
        return to_uint8_frames(last[None] + change, height, width).cpu().numpy()

