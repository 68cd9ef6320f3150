"""FID as the paper's appendix defines it: 2048-d Inception-v3 features, uint8 frames, pooled per family.

Features come from TorchMetrics' `NoTrainInceptionV3` (the torch-fidelity backend of
`FrechetInceptionDistance(feature=2048)`): uint8 (N, 3, H, W) in, resized to 299 x 299 inside, (x - 128) / 128,
pool3 features out. Resize: `antialias=False` by default, i.e. torch-fidelity's TF1-compatible bilinear
resize, the classic FID definition that torch-fidelity itself uses. TorchMetrics 1.9 defaults to
`antialias=True` (torch bilinear with antialiasing), which for 128 -> 299 upsampling gives different
pixels and a different FID; the choice is part of `InceptionFeatures.identity` and of every result's
`protocol` string. The distance uses the N-1 covariance, as TorchMetrics does, computed by
`frechet.frechet_distance` (float64, symmetric eigen trace-sqrt).

Float frames in [0, 1] are rounded to uint8 first. The caller chooses the frames: the paper pools all
predicted frames of all test episodes of one family, for each model, against the same real frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np
import torch

from evaluator.metrics import weights
from evaluator.metrics.cache import FeatureCache
from evaluator.metrics.frames import check_frames, to_uint8
from evaluator.metrics.frechet import PooledScore, pooled_frechet
from vptwin_rt.device import key_mark
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import file_sha256
from vptwin_rt.progress import progress_bar
from vptwin_rt.weights_io import LOAD_ERRORS, load_error_line

FEATURE_DIM = 2048
DEFAULT_ANTIALIAS = False
COVARIANCE_DDOF = 1  # TorchMetrics FrechetInceptionDistance
DEFAULT_BATCH_SIZE = 8  # ~0.1 s per frame on 2 CPU cores at 299 x 299 regardless of batch


class InceptionFeatures:
    """Inception-v3 pool3 features of uint8 frames; weights read from disk only (see weights.py)."""

    feature_dim = FEATURE_DIM

    def __init__(
        self,
        config: weights.WeightsConfig | None = None,
        *,
        antialias: bool = DEFAULT_ANTIALIAS,
        batch_size: int = DEFAULT_BATCH_SIZE,
        progress: bool = False,
        device: torch.device | None = None,
    ) -> None:
        from torchmetrics.image.fid import NoTrainInceptionV3

        spec = weights.FID_INCEPTION
        self.weights_path = weights.require([spec], config)[spec.key]
        try:
            with weights.weights_only_loads():
                self._net = NoTrainInceptionV3(
                    name="inception-v3-compat",
                    features_list=[str(FEATURE_DIM)],
                    feature_extractor_weights_path=str(self.weights_path),
                    antialias=antialias,
                )
        except LOAD_ERRORS as exc:  # torch.load / load_state_dict failures of a wrong or corrupt file
            raise VPTwinError(f"{self.weights_path} is not a usable {spec.description} state dict: "
                              f"{load_error_line(exc)}") from exc
        self.device = device or torch.device("cpu")
        self._net = self._net.to(self.device)
        self.antialias = antialias
        self.batch_size = batch_size
        self.progress = progress

    @property
    def protocol(self) -> str:
        resize = "torch bilinear antialias" if self.antialias else "TF1-compatible bilinear (antialias=False)"
        return f"Inception-v3 pool3 {FEATURE_DIM}-d, uint8 frames, resize to 299 by {resize}, cov N-1"

    @cached_property
    def identity(self) -> str:
        """What the features depend on (network, weights content, preprocessing, and a device other than the
        CPU, whose features differ in their last bits): the feature-cache key."""
        return f"fid|{self.protocol}|weights-sha256={file_sha256(self.weights_path)}" + key_mark(self.device)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 (or [0, 1] float) frames -> (N, 2048) float32 features."""
        frames = to_uint8(check_frames(frames, "frames"))
        parts = []
        starts = range(0, len(frames), self.batch_size)
        with torch.inference_mode():
            for start in progress_bar(starts, desc="FID features", unit="batch",
                                      disable=not self.progress, leave=False):
                batch = torch.from_numpy(np.ascontiguousarray(frames[start : start + self.batch_size]))
                batch = batch.permute(0, 3, 1, 2).contiguous().to(self.device)
                parts.append(self._net(batch).cpu().to(torch.float32).numpy())
        return np.concatenate(parts)

    def features(self, frames: np.ndarray, cache: FeatureCache | None = None) -> np.ndarray:
        """Like calling the extractor, through `cache` when one is given (use it for real frames)."""
        if cache is None:
            return self(frames)
        return cache.get_or_compute(self.identity, to_uint8(check_frames(frames, "frames")), self)


def pooled_fid(
    real_episodes: Sequence[np.ndarray],
    fake_episodes: Sequence[np.ndarray],
    extractor: InceptionFeatures,
    *,
    real_cache: FeatureCache | None = None,
) -> PooledScore:
    """FID of all generated frames of a family against all real frames; N = frames on each side."""
    if not real_episodes or not fake_episodes:
        raise VPTwinError("FID needs at least one real and one generated episode")
    real = [extractor.features(episode, real_cache) for episode in real_episodes]
    fake = [extractor.features(episode) for episode in fake_episodes]
    return pooled_frechet("fid", real, fake, unit="frames", ddof=COVARIANCE_DDOF, protocol=extractor.protocol)
