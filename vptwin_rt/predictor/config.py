"""Model sizes and training settings: one frozen dataclass per size (`tiny`, `paper`; `micro` for tests).

`PaperConfig` carries the published numbers (Appendix "Video Prediction Implementation Details", and the IWS
code the paper follows). `TinyConfig` is the same architecture shrunk until both stages train to a useful
model on a 2-core CPU in tens of minutes and inference runs faster than the 15 Hz control rate.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from vptwin_rt.errors import VPTwinError

RESIDUAL_BASES = ("previous", "anchor")


@dataclass(frozen=True)
class PredictorConfig:
    name: str = "paper"
    # --- images and latents -------------------------------------------------------------------------
    image_size: int = 128  # frames are resized to image_size x image_size
    latent_channels: int = 4  # z is latent_channels x (image_size / 2**latent_downsample)^2
    latent_downsample: int = 2  # two stride-2 convs: 128 px -> 32 x 32
    horizon: int = 10  # H: latent frames in one Stage-2 window
    context_slots: int = 10  # rollout clips concatenated on channels (0 = action-only IWS baseline)
    anchor_first_frame: bool = False  # extra input: the first observed latent on every slot (not in paper)
    action_dim: int = 14
    # --- encoder E: Conv2d stack (IWS: hidden width = latent channels, ~0.7k parameters) -----------------
    enc_hidden: int = 4
    enc_mults: tuple[int, ...] = (1, 1)  # width multiplier of each downsampling level
    # --- consistency decoder D(x_t, t, s, z): "unet-controlnet" (the paper's) or "compact" (CPU sizes) ----
    dec_arch: str = "unet-controlnet"
    dec_patch: int = 1  # pixel-unshuffle factor in front of the U-Net (1 = operate at full resolution)
    dec_channels: int = 64
    dec_mults: tuple[int, ...] = (1, 2, 3)
    dec_res_blocks: int = 2
    dec_attn_levels: tuple[int, ...] = (1, 2)  # U-Net levels (0 = top) with self-attention
    dec_head_channels: int = 64
    dec_emb: int = 512  # width of the (t, s) embedding
    dec_dropout: float = 0.1
    dec_infer_steps: int = 3  # 999 -> 666 -> 333 -> 0
    dec_train_schedule_steps: int = 3  # Stage 1 also trains on the jumps of this inference schedule ...
    stage1_schedule_prob: float = 0.5  # ... for this share of its samples (the rest: t ~ U{1..T-1}, s < t)
    stage1_l1: float = 0.5  # weight of the L1 term of the jump to the clean frame (sharper edges than MSE alone)
    # --- dynamics F: 3-D spatiotemporal U-Net over H latent frames ----------------------------------
    dyn_channels: int = 64
    dyn_mults: tuple[int, ...] = (1, 2)
    dyn_res_blocks: int = 1
    dyn_downsample: bool = False  # IWS keeps every level at 32 x 32
    dyn_spatial_attn_levels: tuple[int, ...] = (0, 1)
    dyn_temporal_attn_levels: tuple[int, ...] = (0, 1)  # causal temporal attention (always in the middle)
    dyn_stem_temporal_attn: bool = True  # IWS's initial temporal attention block
    dyn_heads: int = 4
    dyn_init_kernel: int = 5
    dyn_emb: int = 512  # noise-level and action embedding width (action MLP 14 -> 64 -> 128 -> 128 -> 512)
    dyn_infer_steps: int = 1  # 999 -> 0
    dyn_residual: bool = False  # F predicts the terminal latent as a step from a base latent (not in paper) ...
    dyn_residual_base: str = "previous"  # ... the previous slot's or the first frame's ("anchor"; needs
    # anchor_first_frame)
    dyn_action_map: bool = False  # the action also enters as a learned per-pixel map at the bottleneck (not in
    # paper; on in tiny, see docs/predictor.md)
    # --- noise schedule (sigmoid betas, v-prediction, CTM-style (t, s) jumps) ---------------------------
    timesteps: int = 1000
    noise_clip: float = 6.0  # Gaussian noise is clipped to [-6, 6]
    stabilization_level: int = 15  # noise index that tags history slots at inference
    history_noise_max: int = 99  # history slots are noised at t = s ~ U{1..99} during Stage-2 training
    # --- training (both stages: AdamW, linear warm-up from warmup_start_factor, grad clip, FP32) --------
    lr: float = 8e-5
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 10_000
    warmup_start_factor: float = 1e-4
    lr_decay: str = "none"  # "none" (paper) or "cosine" (to the end of the run)
    grad_clip: float = 1.0
    stage1_steps: int = 1_000_005
    stage2_steps: int = 1_000_005
    stage1_batch: int = 1
    stage2_batch: int = 1
    short_prefix_prob: float = 0.0  # share of Stage-2 batches cut to 2..H-1 frames (inference's prefix growth)
    own_history_prob: float = 0.0  # share of Stage-2 batches whose last history slots F predicted itself ...
    own_history_steps: int = 3  # ... this many, rolled out from the true slots before them (not in paper)
    checkpoint_every: int = 10_000

    def __post_init__(self) -> None:
        if self.dyn_residual_base not in RESIDUAL_BASES:
            raise VPTwinError(f"dyn_residual_base must be one of {', '.join(RESIDUAL_BASES)}, "
                              f"not {self.dyn_residual_base!r}")
        if self.dyn_residual and self.dyn_residual_base == "anchor" and not self.anchor_first_frame:
            raise VPTwinError("dyn_residual_base 'anchor' steps from the first frame's latent: it needs "
                              "anchor_first_frame")

    @property
    def latent_size(self) -> int:
        return self.image_size // 2**self.latent_downsample

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PaperConfig(PredictorConfig):
    """Published sizes: IWS encoder/decoder/dynamics widths, 1,000,005 steps per stage, batch 1. For a GPU."""

    name: str = "paper"


@dataclass(frozen=True)
class TinyConfig(PredictorConfig):
    """Two-core-CPU size: ~10 min per stage, > 15 fps autoregressive inference at 128 x 128."""

    name: str = "tiny"
    enc_hidden: int = 32
    enc_mults: tuple[int, ...] = (1, 2)  # 32 channels at 64 x 64, 64 at 32 x 32
    dec_arch: str = "compact"  # the U-Net's work on x_t buys nothing at the first jump (see decoder.py)
    dec_channels: int = 64  # at 32 x 32; 32 at 64 x 64, 16 at 128 x 128
    dec_res_blocks: int = 3
    dec_emb: int = 128
    dec_dropout: float = 0.0
    dyn_channels: int = 16
    dyn_mults: tuple[int, ...] = (1, 2, 4)
    dyn_downsample: bool = True  # 32 -> 16 -> 8: the receptive field a small net needs for arm motion
    dyn_spatial_attn_levels: tuple[int, ...] = (2,)
    dyn_temporal_attn_levels: tuple[int, ...] = (1, 2)  # none at 32 x 32, where it costs the most
    dyn_stem_temporal_attn: bool = False
    dyn_heads: int = 2
    dyn_init_kernel: int = 3
    dyn_emb: int = 64
    dyn_residual: bool = True  # the scene barely moves: every step starts from a latent already observed ...
    dyn_residual_base: str = "anchor"  # ... the first frame's, so what is not moving stays as the camera saw it
    # instead of carrying each step's small error on (a step from the previous slot drifted: docs/predictor.md)
    anchor_first_frame: bool = True  # the first frame's latent keeps the background from drifting
    lr: float = 1e-3  # short runs: the paper's 8e-5 with a 1e4-step warm-up would never leave warm-up
    warmup_steps: int = 100
    lr_decay: str = "cosine"
    stage1_steps: int = 3000  # 33.7 dB / SSIM 0.91 on held-out frames (results/predictor/); ~20 min on one core
    stage2_steps: int = 3000
    stage1_batch: int = 8
    stage2_batch: int = 8
    short_prefix_prob: float = 0.2
    own_history_prob: float = 0.5  # trained only on true history, the action-only model drifts on a still scene
    own_history_steps: int = 9  # the whole history but the first slot: 3 left the action-only model below
    dyn_action_map: bool = True  # copy-last on grasp_cup (val); both help it most together (docs/predictor.md)
    checkpoint_every: int = 500


@dataclass(frozen=True)
class MicroConfig(TinyConfig):
    """The tiny architecture at 32 px with a 4-frame horizon, for tests and smoke runs (seconds per step)."""

    name: str = "micro"
    image_size: int = 32
    enc_hidden: int = 8
    dec_channels: int = 16
    dec_res_blocks: int = 1
    dec_emb: int = 32
    dyn_channels: int = 8
    dyn_emb: int = 32
    horizon: int = 4
    stage1_batch: int = 4
    stage2_batch: int = 4
    warmup_steps: int = 5
    stage1_steps: int = 200
    stage2_steps: int = 200


CONFIGS: dict[str, type[PredictorConfig]] = {"tiny": TinyConfig, "paper": PaperConfig, "micro": MicroConfig}


def make_config(name: str, **overrides) -> PredictorConfig:
    """The named size, with field overrides (unknown names are a user error)."""
    if name not in CONFIGS:
        raise VPTwinError(f"unknown predictor config {name!r}: expected one of {', '.join(CONFIGS)}")
    cls = CONFIGS[name]
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise VPTwinError(f"unknown predictor config field(s) {', '.join(unknown)} for config {name!r}")
    return cls(**overrides)


def config_from_dict(data: dict) -> PredictorConfig:
    """Inverse of `to_dict` (JSON turns tuples into lists)."""
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    # Checkpoints written before the field existed stepped from the previous slot, whatever the size's default
    fields.setdefault("dyn_residual_base", "previous")
    return make_config(fields.pop("name", "paper"), **fields)
