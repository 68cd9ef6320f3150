"""Fréchet distance against scipy's sqrtm reference and closed-form Gaussian cases; pooling and N."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import linalg
from scipy.stats import special_ortho_group

from evaluator.metrics.frechet import (
    GaussianStats,
    SmallSampleWarning,
    frechet_distance,
    frechet_distance_of_samples,
    pooled_frechet,
)
from vptwin_rt.errors import VPTwinError


def scipy_reference(x: np.ndarray, y: np.ndarray) -> float:
    """The textbook FID formula: np.cov (N-1) and scipy's general matrix square root of S1 S2."""
    mu1, mu2 = x.mean(axis=0), y.mean(axis=0)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    covmean = linalg.sqrtm(s1 @ s2)
    return float(np.sum((mu1 - mu2) ** 2) + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean).real)


def random_features(n: int, d: int, seed: int, shift: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mixing = rng.normal(size=(d, d)) / np.sqrt(d)
    return rng.normal(size=(n, d)) @ mixing + shift


@pytest.mark.parametrize("d", [8, 64])
def test_matches_scipy_sqrtm_on_random_features(d):
    x, y = random_features(400, d, seed=1), random_features(300, d, seed=2, shift=0.3)
    a, b = GaussianStats.from_features(x, ddof=1), GaussianStats.from_features(y, ddof=1)
    assert frechet_distance(a.mean, a.cov, b.mean, b.cov) == pytest.approx(scipy_reference(x, y), rel=1e-9)


@pytest.mark.parametrize(("n1", "n2", "d", "ddof"), [(20, 30, 64, 1), (50, 40, 400, 0), (200, 150, 16, 1)],
                         ids=["fewer-samples-than-d", "fvd-like", "more-samples-than-d"])
def test_sample_route_equals_the_covariance_route_and_scipy(n1, n2, d, ddof):
    x, y = random_features(n1, d, seed=13), random_features(n2, d, seed=14, shift=0.2)
    a, b = GaussianStats.from_features(x, ddof), GaussianStats.from_features(y, ddof)
    from_moments = frechet_distance(a.mean, a.cov, b.mean, b.cov)
    # sqrt of the d x d route's rounding-level eigenvalues (rank-deficient S) costs it ~1e-8 relative
    assert frechet_distance_of_samples(x, y, ddof) == pytest.approx(from_moments, rel=1e-6)
    assert frechet_distance_of_samples(x, x.copy(), ddof) == pytest.approx(0.0, abs=1e-9)
    if ddof == 1:
        assert from_moments == pytest.approx(scipy_reference(x, y), rel=1e-6)


def test_diagonal_covariances_closed_form():
    rng = np.random.default_rng(3)
    var1, var2 = rng.uniform(0.1, 4.0, 10), rng.uniform(0.1, 4.0, 10)
    mu1, mu2 = rng.normal(size=10), rng.normal(size=10)
    expected = np.sum((mu1 - mu2) ** 2) + np.sum((np.sqrt(var1) - np.sqrt(var2)) ** 2)
    assert frechet_distance(mu1, np.diag(var1), mu2, np.diag(var2)) == pytest.approx(expected, rel=1e-12)


def test_equal_covariances_leave_the_mean_term_and_identical_gaussians_give_zero():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(12, 12))
    cov = a @ a.T + 0.1 * np.eye(12)
    mu1, mu2 = rng.normal(size=12), rng.normal(size=12)
    assert frechet_distance(mu1, cov, mu2, cov) == pytest.approx(np.sum((mu1 - mu2) ** 2), rel=1e-9)
    assert frechet_distance(mu1, cov, mu1, cov) == pytest.approx(0.0, abs=1e-10)


def test_symmetric_and_rotation_invariant():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    s1, s2 = a @ a.T, b @ b.T
    mu1, mu2 = rng.normal(size=6), rng.normal(size=6)
    q = special_ortho_group.rvs(6, random_state=6)
    forward = frechet_distance(mu1, s1, mu2, s2)
    assert frechet_distance(mu2, s2, mu1, s1) == pytest.approx(forward, rel=1e-10)
    assert frechet_distance(q @ mu1, q @ s1 @ q.T, q @ mu2, q @ s2 @ q.T) == pytest.approx(forward, rel=1e-10)


def test_scalar_gaussians_closed_form():
    # 1-D: FD = (m1 - m2)^2 + (s1 - s2)^2 with standard deviations s1, s2
    assert frechet_distance(np.array([1.0]), np.array([[4.0]]), np.array([-2.0]), np.array([[9.0]])) == (
        pytest.approx(9.0 + 1.0)
    )


def test_rank_deficient_covariances_stay_real_finite_and_non_negative():
    x, y = random_features(20, 64, seed=7), random_features(20, 64, seed=8)
    a, b = GaussianStats.from_features(x, ddof=1), GaussianStats.from_features(y, ddof=1)
    value = frechet_distance(a.mean, a.cov, b.mean, b.cov)
    assert np.isfinite(value) and value > 0
    assert frechet_distance(a.mean, a.cov, a.mean, a.cov) == pytest.approx(0.0, abs=1e-8)


def test_covariance_estimators_and_pooling_of_blocks():
    x = random_features(50, 5, seed=9, shift=1e4)  # large mean: raw-moment formulas would lose digits
    unbiased = GaussianStats.from_features(x, ddof=1)
    biased = GaussianStats.from_features([x[:20], x[20:]], ddof=0)
    np.testing.assert_allclose(unbiased.cov, np.cov(x, rowvar=False), rtol=1e-9)
    np.testing.assert_allclose(biased.cov, np.cov(x, rowvar=False, bias=True), rtol=1e-9)
    assert biased.n == 50 and unbiased.mean.dtype == np.float64


def test_pooled_result_reports_n_and_warns_below_the_feature_dimension():
    x, y = random_features(30, 40, seed=10), random_features(25, 40, seed=11)
    with pytest.warns(SmallSampleWarning, match="25 clips < 40"):
        score = pooled_frechet("fvd", [x[:10], x[10:]], [y], unit="clips", ddof=0)
    assert (score.n_real, score.n_fake, score.feature_dim, score.unit) == (30, 25, 40, "clips")
    assert score.status == "ok" and any("unmatched" in note for note in score.notes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        big = pooled_frechet("fid", [random_features(60, 4, 12)], [random_features(60, 4, 13)], unit="frames", ddof=1)
    assert big.notes == ()


def test_invalid_inputs_raise():
    with pytest.raises(VPTwinError, match="at least 2"):
        GaussianStats.from_features(np.zeros((1, 3)), ddof=1)
    with pytest.raises(VPTwinError, match="NaN"):
        GaussianStats.from_features(np.array([[0.0, np.nan], [1.0, 2.0]]), ddof=1)
    with pytest.raises(VPTwinError, match="one d"):
        frechet_distance(np.zeros(3), np.eye(3), np.zeros(4), np.eye(4))
