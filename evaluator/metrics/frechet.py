"""Fréchet distance between Gaussian fits of two feature sets (shared by FID and FVD), and pooled results.

    FD = ||mu1 - mu2||^2 + Tr(S1) + Tr(S2) - 2 Tr((S1 S2)^(1/2))

Everything is float64. The trace term uses Tr((S1 S2)^(1/2)) = Tr((S1^(1/2) S2 S1^(1/2))^(1/2)), which for
PSD S1, S2 is the trace-sqrt of a *symmetric* PSD matrix: two symmetric eigendecompositions, eigenvalues
clipped at 0. This stays real and finite when N < d makes the covariances singular (where scipy's
sqrtm(S1 @ S2) returns complex output) and uses no deprecated `sqrtm(disp=...)`. Rounding can make FD of
identical sets about -1e-13; it is reported as 0.

From samples (`frechet_distance_of_samples`), with centred feature matrices A1 (n1 x d), A2 (n2 x d) and
S_i = A_i^T A_i / c_i, the nonzero eigenvalues of S1 S2 are the squared singular values of A1 A2^T / sqrt(c1 c2),
so Tr((S1 S2)^(1/2)) is the sum of those singular values. When n1 n2 <= d^2 (the usual case for FID: fewer
than 2048 frames per family) this exact n1 x n2 route replaces the two d x d eigendecompositions.

The estimate is biased upward by about O(d / N): only compare models at the same N against the same real
set, and read every value together with its N (a `PooledScore` carries it; N < d warns).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vptwin_rt.errors import VPTwinError


class SmallSampleWarning(UserWarning):
    """A pooled Fréchet distance was computed from fewer samples than feature dimensions."""


@dataclass(frozen=True)
class GaussianStats:
    mean: np.ndarray  # (d,) float64
    cov: np.ndarray  # (d, d) float64
    n: int

    @classmethod
    def from_features(cls, features: np.ndarray | Sequence[np.ndarray], ddof: int) -> GaussianStats:
        """Fit to (N, d) features (or a list of (n_i, d) blocks, pooled). ddof 1: N-1 covariance, 0: N."""
        data = _stacked(features)
        mean = data.mean(axis=0)
        centred = data - mean  # two-pass covariance: no cancellation between E[xx^T] and mu mu^T
        return cls(mean=mean, cov=centred.T @ centred / (len(data) - ddof), n=len(data))


def _stacked(features: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    blocks = [np.asarray(block, dtype=np.float64)
              for block in ([features] if isinstance(features, np.ndarray) else features)]
    if not blocks or any(block.ndim != 2 for block in blocks):
        raise VPTwinError(f"features must be (N, d) arrays, got shapes {[block.shape for block in blocks]}")
    data = np.concatenate(blocks)
    if len(data) < 2:
        raise VPTwinError(f"a Gaussian fit needs at least 2 feature vectors, got {len(data)}")
    if not np.isfinite(data).all():
        raise VPTwinError("features contain NaN or inf")
    return data


def frechet_distance_of_samples(
    features1: np.ndarray | Sequence[np.ndarray], features2: np.ndarray | Sequence[np.ndarray], ddof: int
) -> float:
    """FD between Gaussian fits of two feature sets (ddof as in GaussianStats); exact, cheapest route."""
    x, y = _stacked(features1), _stacked(features2)
    d = x.shape[1]
    if y.shape[1] != d:
        raise VPTwinError(f"feature sets have different dimensions: {x.shape[1]} vs {y.shape[1]}")
    if len(x) * len(y) > d * d:
        a, b = GaussianStats.from_features(x, ddof), GaussianStats.from_features(y, ddof)
        return frechet_distance(a.mean, a.cov, b.mean, b.cov)
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    centred_x, centred_y = x - mean_x, y - mean_y
    scale_x, scale_y = len(x) - ddof, len(y) - ddof
    trace_sqrt = np.linalg.svd(centred_x @ centred_y.T, compute_uv=False).sum() / np.sqrt(scale_x * scale_y)
    diff = mean_x - mean_y
    value = float(diff @ diff + np.sum(centred_x**2) / scale_x + np.sum(centred_y**2) / scale_y - 2.0 * trace_sqrt)
    return max(value, 0.0)


def frechet_distance(
    mean1: np.ndarray, cov1: np.ndarray, mean2: np.ndarray, cov2: np.ndarray
) -> float:
    """FD between N(mean1, cov1) and N(mean2, cov2), float64, symmetric-eigen trace-sqrt (see module doc)."""
    mu1, mu2 = np.asarray(mean1, dtype=np.float64), np.asarray(mean2, dtype=np.float64)
    s1, s2 = np.asarray(cov1, dtype=np.float64), np.asarray(cov2, dtype=np.float64)
    d = mu1.shape[0] if mu1.ndim == 1 else -1
    if mu1.shape != (d,) or mu2.shape != (d,) or s1.shape != (d, d) or s2.shape != (d, d):
        raise VPTwinError(
            f"Fréchet distance needs means (d,) and covariances (d, d) of one d, got {mu1.shape}, {s1.shape},"
            f" {mu2.shape}, {s2.shape}"
        )
    if not all(np.isfinite(a).all() for a in (mu1, mu2, s1, s2)):
        raise VPTwinError("Fréchet distance inputs contain NaN or inf")
    root1 = _psd_sqrt(s1)
    inner = root1 @ s2 @ root1
    trace_sqrt = np.sqrt(np.clip(np.linalg.eigvalsh((inner + inner.T) / 2), 0.0, None)).sum()
    diff = mu1 - mu2
    value = float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * trace_sqrt)
    return max(value, 0.0)


def _psd_sqrt(matrix: np.ndarray) -> np.ndarray:
    eigenvalues, eigenvectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (eigenvectors * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ eigenvectors.T


@dataclass(frozen=True)
class PooledScore:
    """A pooled distribution metric (FID over frames, FVD over clips) with the sample counts it rests on."""

    metric: str  # "fid" | "fvd"
    value: float | None  # None when skipped
    n_real: int  # frames (FID) or clips (FVD) in the real set
    n_fake: int
    unit: str  # "frames" | "clips"
    feature_dim: int
    status: str = "ok"  # "ok" | "skipped"
    notes: tuple[str, ...] = ()  # warnings (small N, unmatched sets, short episodes) or the skip reason
    protocol: str = ""  # extractor and preprocessing the value was computed with

    @classmethod
    def skipped(cls, metric: str, reason: str, *, unit: str, feature_dim: int) -> PooledScore:
        return cls(metric, None, 0, 0, unit, feature_dim, status="skipped", notes=(reason,))


def pooled_frechet(
    metric: str,
    real_features: Sequence[np.ndarray],
    fake_features: Sequence[np.ndarray],
    *,
    unit: str,
    ddof: int,
    notes: Sequence[str] = (),
    protocol: str = "",
) -> PooledScore:
    """Pool per-episode feature blocks of each side, fit Gaussians, return FD with N and warnings."""
    real, fake = _stacked(real_features), _stacked(fake_features)
    feature_dim = real.shape[1]
    all_notes = list(notes)
    if len(real) != len(fake):
        all_notes.append(f"unmatched sets: {len(real)} real vs {len(fake)} generated {unit}")
    n = min(len(real), len(fake))
    if n < feature_dim:
        message = (
            f"{metric.upper()} from {n} {unit} < {feature_dim} feature dimensions: covariance is rank-deficient"
            " and the value is strongly biased upward; compare only at equal N"
        )
        warnings.warn(message, SmallSampleWarning, stacklevel=3)
        all_notes.append(message)
    value = frechet_distance_of_samples(real, fake, ddof)
    return PooledScore(metric, value, len(real), len(fake), unit, feature_dim, notes=tuple(all_notes),
                       protocol=protocol)
