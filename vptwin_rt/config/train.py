"""`vptwin train` and `vptwin train-policy`'s configs."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from schemas.records import FAMILIES
from vptwin_rt.config import opt
from vptwin_rt.config.common import check_devices, device, latent_cache, precision
from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.config import CONFIGS


def _split_filter(split: str) -> str | None:
    return None if split == "any" else split


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One training stage of VPTwin-Core (or its action-only baseline) for one task family from typed logs."""

    stage: int = opt("--stage", type=int, choices=(1, 2),
                     help="1: encoder + consistency decoder; 2: dynamics (E, D frozen)")
    family: str = opt("--family", help="task family; logs of other families are skipped")
    logs: tuple[str, ...] = opt("--logs", nargs="+", help="episode .mcap files or directories of them")
    out: str = opt("--out", help="checkpoint directory (stage 2 reads stage 1 from it)")
    # None: sim, the stage-2 default (left unset so a stage-1 command does not read as if it had a context)
    context: str | None = opt("--context", default=None, choices=("sim", "none"),
                       help="stage 2: sim = VPTwin-Core (rollout clips on channels); none = action-only IWS baseline")
    # `config` would shadow the verb's config class on the parsed arguments (vptwin_rt/cli.py)
    model_config: str = opt("--config", default="tiny", choices=tuple(CONFIGS),
                            metavar="{" + ",".join(CONFIGS) + "}", help="model size (stage 1; default tiny)")
    steps: int | None = opt("--steps", default=None, type=int, help="total steps of this stage (default: the config's)")
    image_size: int | None = opt("--image-size", default=None, type=int,
                                 help="stage 1: the model's frame side in px, a multiple of 16 (default: the logs' "
                                      "frame side, so 64 px logs are not upsampled; stage 2 keeps stage 1's)")
    seed: int = opt("--seed", default=0, type=int, help="training seed (default 0)", shown=True)
    resume: bool = opt("--resume", default=False, action="store_true",
                       help="continue this stage from its last checkpoint")
    failmix: bool = opt("--failmix", default=False, action="store_true",
                        help="also train on synthesized failure logs, sampled 50/50 with successes")
    stage1: str | None = opt("--stage1", default=None, metavar="DIR",
                             help="stage 2: copy the frozen stage-1 weights from DIR")
    context_slots: int | None = opt("--context-slots", default=None, type=int,
                                    help="stage 2: conditioning slots (default 10; 3 for '3 -> 3')")
    anchor: bool | None = opt("--anchor", default=None, action=argparse.BooleanOptionalAction,
                              help="stage 2: feed the first observed latent on every slot (not in the paper; "
                                   "default: the config's, on in tiny); --no-anchor also makes each step start from "
                                   "the previous slot")
    split: str = opt("--split", default="train",
                     help="train on episodes of this split only (default train; 'any' for every split)")
    latent_cache: str | None = latent_cache()
    threads: int = opt("--threads", default=1, type=int,
                       help="torch CPU threads (default 1: the tiny nets gain little from more, and on a shared "
                            "2-core machine extra threads contend badly)", how=True, shown=True)
    device: str = device("the encoder, decoder and dynamics train")
    precision: str = precision()
    quiet: bool = opt("--quiet", default=False, action="store_true", help="no progress bar", how=True)
    json: bool = opt("--json", default=False, action="store_true", help="print the result as JSON", how=True)

    def __post_init__(self) -> None:
        check_devices(self)
        if self.steps is not None and self.steps < 1:
            raise VPTwinError(f"--steps must be at least 1, got {self.steps}")
        if self.stage == 2 and self.image_size is not None:
            raise VPTwinError("--image-size is for stage 1 (stage 2 uses the size its stage 1 was trained at)")
        if self.stage == 1 and self.latent_cache:
            raise VPTwinError("--latent-cache is for stage 2 (stage 1 trains the encoder it would key on)")
        if self.threads < 1:
            raise VPTwinError(f"--threads must be at least 1, got {self.threads}")
        if self.image_size is not None:
            _check_side(self.image_size, "")

    @property
    def stage2_context(self) -> str:
        return self.context or "sim"

    @property
    def with_context(self) -> bool:
        """Whether the episodes are loaded with their rollout clips (stage 2 of the simulation-conditioned model)."""
        return self.stage == 2 and self.context != "none"

    @property
    def split_filter(self) -> str | None:
        """The split trained on; None for every split ('any')."""
        return _split_filter(self.split)

    def image_side(self, episodes) -> int:
        """Stage 1's frame side: --image-size, or the logs' square frame side (mixed or non-square sizes need an
        explicit --image-size)."""
        if self.image_size is not None:
            return self.image_size
        shapes = {tuple(ep.observation.shape[1:3]) for ep in episodes}
        if len(shapes) != 1 or len({*next(iter(shapes))}) != 1:
            raise VPTwinError(f"the logs' frames are {', '.join(f'{w}x{h}' for h, w in sorted(shapes))}: pass "
                              "--image-size for the model's frame side")
        side = shapes.pop()[0]
        _check_side(side, " (the logs' frame side; pass --image-size)")
        return side


def _check_side(size: int, why: str) -> None:
    if not 16 <= size <= 1024 or size % 16:
        raise VPTwinError(f"--image-size must be a multiple of 16 in 16..1024, got {size}{why}")


@dataclass(frozen=True, kw_only=True)
class TrainPolicyConfig:
    """The open-loop chunked-action policy baseline (ACT-style) trained on recorded demos of one family."""

    family: str = opt("--family", choices=FAMILIES, help="task family; logs of other families are skipped")
    logs: tuple[str, ...] = opt("--logs", nargs="+", help="episode .mcap files or directories of them")
    out: str = opt("--out", help="policy checkpoint directory (config.json + policy.safetensors)")
    steps: int = opt("--steps", default=2000, type=int, help="optimizer steps (default 2000)")
    seed: int = opt("--seed", default=0, type=int, help="training seed (default 0)", shown=True)
    batch: int = opt("--batch", default=32, type=int, help="samples per step (default 32)")
    chunk: int = opt("--chunk", default=15, type=int, help="K: future actions predicted per step (default 15, 1 s)")
    image_size: int = opt("--image-size", default=64, type=int, help="policy input side in pixels (default 64)")
    split: str = opt("--split", default="train",
                     help="train on successful episodes of this split only (default train; 'any' for every split)")
    threads: int = opt("--threads", default=1, type=int, help="torch CPU threads (default 1)", how=True, shown=True)
    device: str = device("the policy trains")
    quiet: bool = opt("--quiet", default=False, action="store_true", help="no progress bar", how=True)
    json: bool = opt("--json", default=False, action="store_true", help="print the result as JSON", how=True)

    def __post_init__(self) -> None:
        check_devices(self)
        for name in ("steps", "batch", "chunk", "threads"):
            if getattr(self, name) < 1:
                raise VPTwinError(f"--{name} must be at least 1, got {getattr(self, name)}")
        if not 16 <= self.image_size <= 256 or self.image_size % 16:
            raise VPTwinError(f"--image-size must be a multiple of 16 in 16..256, got {self.image_size}")

    @property
    def split_filter(self) -> str | None:
        """The split trained on; None for every split ('any')."""
        return _split_filter(self.split)
