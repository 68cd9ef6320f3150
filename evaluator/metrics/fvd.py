"""FVD as the paper's appendix defines it: StyleGAN-V I3D pre-softmax features of 16-frame clips.

Protocol:

- Clips of `CLIP_LENGTH` (16) consecutive frames start every `CLIP_STRIDE` (8) frames within one episode, plus
  a final clip ending at the last frame when the stride does not land there (`clip_starts`). Clips never
  cross episodes. An episode shorter than 16 frames gives no clip; pooled results say how many such
  episodes there were.
- Pixels are scaled to [-1, 1] here (x / 127.5 - 1 on uint8 values); the detector resizes frames to
  224 x 224 internally. The TorchScript call is `detector(x, rescale=False, resize=True,
  return_features=True)` on a contiguous float32 (B, 3, 16, H, W) tensor: rescale=False because the input
  is already in [-1, 1] (rescale=True would expect [0, 255]); return_features=True gives the 400-d
  pre-softmax Kinetics logits.
- Per family, the clips of all test episodes are pooled for each model; the covariance is the N (biased)
  estimate StyleGAN-V's FeatureStats uses; the distance is `frechet.frechet_distance`.

The detector file (`i3d_torchscript.pt`) is TorchScript, loaded with torch.jit.load on the CPU and moved to the
device asked for; it is resolved through weights.py and never downloaded.
"""

from __future__ import annotations

import warnings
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

CLIP_LENGTH = 16
CLIP_STRIDE = 8
FEATURE_DIM = 400
COVARIANCE_DDOF = 0  # StyleGAN-V FeatureStats.get_mean_cov
DETECTOR_CALL = {"rescale": False, "resize": True, "return_features": True}
DEFAULT_BATCH_SIZE = 4


def clip_starts(n_frames: int, length: int = CLIP_LENGTH, stride: int = CLIP_STRIDE) -> list[int]:
    """First frame of each clip: 0, stride, 2 stride, ... plus n_frames - length if not yet covered."""
    if length < 1 or stride < 1:
        raise VPTwinError(f"clip length and stride must be positive, got {length} and {stride}")
    if n_frames < length:
        return []
    starts = list(range(0, n_frames - length + 1, stride))
    if starts[-1] != n_frames - length:
        starts.append(n_frames - length)
    return starts


class I3DFeatures:
    """400-d I3D features of every protocol clip of an episode."""

    feature_dim = FEATURE_DIM

    def __init__(
        self,
        config: weights.WeightsConfig | None = None,
        *,
        batch_size: int = DEFAULT_BATCH_SIZE,
        progress: bool = False,
        device: torch.device | None = None,
    ) -> None:
        spec = weights.FVD_I3D
        self.weights_path = weights.require([spec], config)[spec.key]
        try:
            with warnings.catch_warnings():
                # torch 2.14 deprecates TorchScript; the StyleGAN-V detector exists only in that format
                warnings.filterwarnings("ignore", message=r".*torch\.jit\.load.*", category=FutureWarning)
                self._detector = torch.jit.load(str(self.weights_path), map_location="cpu").eval()
        except LOAD_ERRORS as exc:
            raise VPTwinError(f"{self.weights_path} is not a usable {spec.description}: "
                              f"{load_error_line(exc)}") from exc
        self.device = device or torch.device("cpu")
        self._detector = self._detector.to(self.device)
        self.batch_size = batch_size
        self.progress = progress

    @property
    def protocol(self) -> str:
        return (
            f"StyleGAN-V I3D pre-softmax {FEATURE_DIM}-d, {CLIP_LENGTH}-frame clips stride {CLIP_STRIDE} + final"
            f" clip, pixels in [-1, 1], detector resize to 224 ({DETECTOR_CALL}), cov N"
        )

    @cached_property
    def identity(self) -> str:
        """What the features depend on (network, weights content, protocol, and a device other than the CPU):
        the feature-cache key."""
        return f"fvd|{self.protocol}|weights-sha256={file_sha256(self.weights_path)}" + key_mark(self.device)

    def __call__(self, episode_frames: np.ndarray) -> np.ndarray:
        """(T, H, W, 3) frames of ONE episode -> (n_clips, 400) float32, clips in `clip_starts(T)` order."""
        frames = to_uint8(check_frames(episode_frames, "episode frames"))
        starts = clip_starts(len(frames))
        parts = [np.zeros((0, FEATURE_DIM), dtype=np.float32)]
        batches = range(0, len(starts), self.batch_size)
        with torch.inference_mode():
            for first in progress_bar(batches, desc="FVD features", unit="batch",
                                      disable=not self.progress, leave=False):
                clip_batch = np.stack([frames[s : s + CLIP_LENGTH] for s in starts[first : first + self.batch_size]])
                parts.append(self._detect(clip_batch))
        return np.concatenate(parts)

    def features(self, episode_frames: np.ndarray, cache: FeatureCache | None = None) -> np.ndarray:
        """Like calling the extractor, through `cache` when one is given (use it for real episodes)."""
        if cache is None:
            return self(episode_frames)
        return cache.get_or_compute(self.identity, to_uint8(check_frames(episode_frames, "episode frames")), self)

    def _detect(self, clips_uint8: np.ndarray) -> np.ndarray:
        # (B, T, H, W, 3) uint8 -> (B, 3, T, H, W) float32 in [-1, 1], contiguous (the detector reshapes it)
        clips = torch.from_numpy(clips_uint8).to(torch.float32) / 127.5 - 1.0
        clips = clips.permute(0, 4, 1, 2, 3).contiguous().to(self.device)
        output = self._detector(clips, **DETECTOR_CALL).cpu()
        if tuple(output.shape) != (len(clips_uint8), FEATURE_DIM):
            raise VPTwinError(
                f"{self.weights_path}: detector returned shape {tuple(output.shape)},"
                f" expected ({len(clips_uint8)}, {FEATURE_DIM}) pre-softmax features"
            )
        return output.to(torch.float32).numpy()


def pooled_fvd(
    real_episodes: Sequence[np.ndarray],
    fake_episodes: Sequence[np.ndarray],
    extractor: I3DFeatures,
    *,
    real_cache: FeatureCache | None = None,
) -> PooledScore:
    """FVD of all generated clips of a family against all real clips; N = clips on each side."""
    if not real_episodes or not fake_episodes:
        raise VPTwinError("FVD needs at least one real and one generated episode")
    real = [extractor.features(episode, real_cache) for episode in real_episodes]
    fake = [extractor.features(episode) for episode in fake_episodes]
    notes = []
    short = sum(len(clip_starts(len(episode))) == 0 for episode in [*real_episodes, *fake_episodes])
    if short:
        notes.append(f"{short} episode(s) shorter than {CLIP_LENGTH} frames contribute no clip")
    return pooled_frechet(
        "fvd", real, fake, unit="clips", ddof=COVARIANCE_DDOF, notes=notes, protocol=extractor.protocol
    )
