"""Encoding clips with the frozen encoder, and a content-addressed store of them, so models that share a
Stage 1 encode each clip once.

Stage 2 encodes every training clip (the observation and its ten rollout seeds: ~1,400 frames per grasp_cup
episode, ~6.5 s per episode on one core) before its first step, and replay encodes every seed clip again per
request. The bench trains VPTwin-Core, the action-only baseline and the ablation models on one Stage 1 per
family, so without a store the same clips are encoded once per model and once per replay.

An entry's key is the SHA-256 of the encoder's weights, the model's image size and the clip's bytes, so a new
Stage 1 or a changed log is a miss, never a stale hit. Entries are float32 safetensors files (16 KiB per frame
at 4x32x32): a hit gives exactly the tensor the encoder would, so cached and uncached runs train the same
weights. An entry that does not read back (torn, foreign, wrong shape) is encoded again and replaced.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from vptwin_rt.device import FLOAT32, key_mark, to_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.encoder import to_model_images
from vptwin_rt.weights_io import LOAD_ERRORS, load_error_line

GPU_BATCH = 64  # frames per encoder call on a GPU, which wants wide batches


@torch.no_grad()
def encode_video(model, frames: np.ndarray, batch: int | None = None) -> torch.Tensor:
    """uint8 (N, H, W, 3) -> latents (N, C, h, w) with the (frozen) encoder, on the model's device. Small batches
    keep the full-resolution activations in cache: on one CPU thread, 2 frames at a time (the CPU's default)
    encode ~1.6x faster than 8 and 2-3x faster than 64 (the seed clips are most of VPTwin-Core's inference
    time); a GPU gets GPU_BATCH, the frames copied as uint8 and converted there."""
    device = model.device
    batch = batch or (2 if device.type == "cpu" else GPU_BATCH)
    out = []
    for start in range(0, len(frames), batch):
        chunk = to_device(torch.from_numpy(frames[start : start + batch]), device)
        out.append(model.encode(to_model_images(chunk, model.config.image_size)))
    return torch.cat(out)


def encoder_fingerprint(model: torch.nn.Module, image_size: int, precision: str = FLOAT32) -> str:
    """SHA-256 of the encoder's tensors (names, shapes, bytes) and the frame size it is fed, and of the device type
    and precision it runs in when these are not the CPU's float32 (another device's latents differ in their last
    bits; the CPU's keys are those of the entries written before devices were told apart)."""
    digest = hashlib.sha256(f"image_size={image_size}{key_mark(model.device, precision)}".encode())
    for name, tensor in sorted(model.encoder.state_dict().items()):
        digest.update(f"{name}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


class LatentCache:
    """Clips encoded by `model`'s encoder, stored under `root`, one file per (encoder, clip). The encoder is
    fingerprinted once, here: it must stay frozen while the cache is in use (Stage 2 and inference)."""

    def __init__(self, root: str | os.PathLike, model, precision: str = FLOAT32):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise VPTwinError(f"--latent-cache {self.root}: exists and is not a directory")
        self.model = model
        self.fingerprint = encoder_fingerprint(model, model.config.image_size, precision)
        self.hits = 0
        self.misses = 0

    def path(self, frames: np.ndarray) -> Path:
        digest = hashlib.sha256(self.fingerprint.encode())
        digest.update(f"{frames.shape}:{frames.dtype}".encode())
        digest.update(np.ascontiguousarray(frames).tobytes())
        key = digest.hexdigest()
        return self.root / key[:2] / f"{key}.safetensors"

    def read(self, path: Path, frames: int) -> torch.Tensor | None:
        from safetensors.torch import load_file

        if not path.is_file():
            return None
        try:
            latents = load_file(str(path))["latents"]
        except LOAD_ERRORS as exc:
            print(f"latent cache: {path}: unreadable ({load_error_line(exc)}); encoding again", file=sys.stderr)
            return None
        if latents.ndim != 4 or len(latents) != frames or latents.dtype != torch.float32:
            print(f"latent cache: {path}: holds {tuple(latents.shape)} for {frames} frames; encoding again",
                  file=sys.stderr)
            return None
        return latents

    def write(self, path: Path, latents: torch.Tensor) -> None:
        from safetensors.torch import save_file

        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        except OSError as exc:
            raise VPTwinError(f"--latent-cache {self.root}: cannot write an entry ({exc.strerror or exc})") from None
        os.close(fd)
        try:
            save_file({"latents": latents.contiguous()}, tmp)
            os.replace(tmp, path)  # readers see the whole entry or none
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    def encode(self, frames: np.ndarray) -> torch.Tensor:
        """The latents of `frames` on the model's device: read back, or encoded and stored (from the CPU)."""
        path = self.path(frames)
        latents = self.read(path, len(frames))
        if latents is not None:
            self.hits += 1
            return latents.to(self.model.device)
        self.misses += 1
        latents = encode_video(self.model, frames)
        self.write(path, latents.cpu())
        return latents


def encoder_for(model, cache: LatentCache | None):
    """`frames -> latents` with `model`'s encoder, through `cache` when one is given."""
    if cache is None:
        return lambda frames: encode_video(model, frames)
    if cache.model is not model:
        raise ValueError("the latent cache was fingerprinted on another model")
    return cache.encode
