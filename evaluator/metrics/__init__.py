"""Video-prediction metrics with the paper's protocol (docs/metrics.md describes every convention).

    pixel         per-frame MSE / PSNR / SSIM / UIQI, per-episode means without conditioning frames
    lpips         per-frame LPIPS (TorchMetrics, AlexNet backbone)
    fid, fvd      pooled FID (Inception-v3 frames) and FVD (I3D clips) per family
    frechet       the shared Fréchet distance and the PooledScore result (value + N + notes)
    weights       pretrained-weight files: names, search paths, the missing-file message
    availability  which metrics can run; skip-unavailable planning
    cache         on-disk cache of real-data features
"""

from evaluator.metrics.availability import (
    ALL_METRICS,
    MetricPlan,
    SkippedMetric,
    available_metrics,
    plan_metrics,
)
from evaluator.metrics.cache import FeatureCache
from evaluator.metrics.fid import InceptionFeatures, pooled_fid
from evaluator.metrics.frechet import GaussianStats, PooledScore, SmallSampleWarning, frechet_distance
from evaluator.metrics.fvd import I3DFeatures, clip_starts, pooled_fvd
from evaluator.metrics.lpips import LpipsScorer
from evaluator.metrics.pixel import (
    PSNR_CAP_DB,
    EpisodePixelScores,
    FrameScores,
    episode_scores,
    frame_scores,
)
from evaluator.metrics.weights import WeightsConfig

__all__ = [
    "ALL_METRICS",
    "PSNR_CAP_DB",
    "EpisodePixelScores",
    "FeatureCache",
    "FrameScores",
    "GaussianStats",
    "I3DFeatures",
    "InceptionFeatures",
    "LpipsScorer",
    "MetricPlan",
    "PooledScore",
    "SkippedMetric",
    "SmallSampleWarning",
    "WeightsConfig",
    "available_metrics",
    "clip_starts",
    "episode_scores",
    "frame_scores",
    "frechet_distance",
    "plan_metrics",
    "pooled_fid",
    "pooled_fvd",
]
