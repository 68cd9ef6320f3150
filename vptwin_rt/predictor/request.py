"""What a predictor plugin is given and must return: `PredictionRequest`, the `Predictor` protocol, and the
model-id prefixes of checkpoint predictors. The contract alone, shared by the loader (`interface`), the shipped
predictors (`predictors`) and the runtime's remote predictor, none of which it imports."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from vptwin_rt.errors import VPTwinError


@dataclass
class PredictionRequest:
    context_frames: np.ndarray  # (n, H, W, 3) uint8, n >= 1: observed frames 0..n-1
    actions: np.ndarray  # (T, 14) float32: the episode's action at every frame 0..T-1
    # (K, T, H, W, 3) uint8 rollout clips at the same T timestamps (K = 0: none shown), or None. The caller chose
    # them (the replay runner: `context.choose_context`); a predictor shows its model these, in this order.
    seed_frames: np.ndarray | None
    seed_ids: list[int] | None  # which rollout seed each of the K clips is
    fps: float
    # (H, W, 3) uint8: the episode's first frame, the scene before anything moved. A model anchored on the first
    # frame (anchor_first_frame) was trained with it; None: context_frames[0], right only when the context starts
    # the episode (a planner's later substage or a perturbed start does not).
    anchor_frame: np.ndarray | None = None

    @property
    def n_context(self) -> int:
        return len(self.context_frames)

    @property
    def n_frames(self) -> int:
        return len(self.actions)

    def validate(self, needs_seeds: bool) -> None:
        """Raise VPTwinError naming the first inconsistent field."""
        frames = self.context_frames
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) < 1:
            raise VPTwinError(f"context_frames must be (n>=1, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
        if self.actions.ndim != 2 or not np.isfinite(self.actions).all():
            raise VPTwinError(f"actions must be a finite (T, 14) array, got shape {self.actions.shape}")
        anchor = self.anchor_frame
        if anchor is not None and (anchor.shape != frames.shape[1:] or anchor.dtype != np.uint8):
            raise VPTwinError(f"anchor_frame must be {frames.shape[1:]} uint8 like the context frames, got "
                              f"{anchor.shape} {anchor.dtype}")
        if self.n_frames <= self.n_context:
            raise VPTwinError(f"{self.n_frames} actions leave nothing to predict after {self.n_context} "
                              "context frame(s)")
        if self.seed_frames is not None:
            seeds = self.seed_frames
            if seeds.ndim != 5 or seeds.shape[1] != self.n_frames or seeds.shape[2:] != frames.shape[1:]:
                raise VPTwinError(f"seed_frames must be (K, {self.n_frames}, {frames.shape[1]}, {frames.shape[2]}, 3), "
                                  f"got {seeds.shape}")
            if self.seed_ids is None or len(self.seed_ids) != len(seeds):
                raise VPTwinError(f"seed_ids must name each of the {len(seeds)} seed clips, got {self.seed_ids}")
        elif needs_seeds:
            raise VPTwinError("this predictor is conditioned on simulation rollouts: the request has no seed_frames")


@runtime_checkable
class Predictor(Protocol):
    model_id: str
    checkpoint_hash: str
    uses_seeds: bool

    def predict(self, request: PredictionRequest) -> np.ndarray:
        """(T - n, H, W, 3) uint8: frames n..T-1."""
        ...


# The model-id prefixes of checkpoint predictors: "<kind>:<family>:<checkpoint folder>".
VPTWIN_CORE, ACTION_ONLY = "vptwin-core", "iws-action-only"
