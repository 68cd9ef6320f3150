"""Pixel metrics against closed forms, scikit-image and a brute-force window-by-window reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.signal.windows import gaussian
from skimage.metrics import structural_similarity

from evaluator.metrics import pixel
from vptwin_rt.errors import VPTwinError

C1, C2 = 0.01**2, 0.03**2


def random_pair(n: int = 4, size: int = 48, noise: float = 0.1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    target = rng.random((n, size, size, 3))
    pred = np.clip(target + rng.normal(0.0, noise, target.shape), 0.0, 1.0)
    return pred, target


def tabletop_frames(n: int = 3, size: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Flat background, a smooth gradient band and a box that moves a little between target and prediction."""
    target = np.full((n, size, size, 3), 0.35)
    target[:, :, :, 1] += np.linspace(0.0, 0.3, size)[None, None, :] * (np.arange(size) > size // 2)[:, None]
    pred = target.copy()
    for i in range(n):
        target[i, 10 + i : 22 + i, 8:20] = [0.8, 0.2, 0.1]
        pred[i, 12 + i : 24 + i, 9:21] = [0.75, 0.25, 0.1]
    return pred, target


def skimage_ssim(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.array([
        structural_similarity(p, t, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                              data_range=1.0, channel_axis=-1)
        for p, t in zip(pred, target, strict=True)
    ])


def brute_force_uiqi(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Wang-Bovik Q per valid 11x11 Gaussian window, centred moments in float64, img_qi.m flat-window rules."""
    taps = gaussian(11, 1.5)
    window = np.outer(taps, taps) / np.outer(taps, taps).sum()
    values = []
    for x_frame, y_frame in zip(pred.astype(np.float64), target.astype(np.float64), strict=True):
        qs = []
        height, width = x_frame.shape[:2]
        for c in range(3):
            for i in range(height - 10):
                for j in range(width - 10):
                    x, y = x_frame[i : i + 11, j : j + 11, c], y_frame[i : i + 11, j : j + 11, c]
                    mx, my = (window * x).sum(), (window * y).sum()
                    vx, vy = (window * (x - mx) ** 2).sum(), (window * (y - my) ** 2).sum()
                    cxy = (window * (x - mx) * (y - my)).sum()
                    flat_x, flat_y = np.ptp(x) == 0, np.ptp(y) == 0
                    if flat_x and flat_y:
                        q = 1.0 if mx * mx + my * my == 0 else 2 * mx * my / (mx * mx + my * my)
                    elif flat_x or flat_y:
                        q = 0.0
                    else:
                        q = 4 * cxy * mx * my / ((vx + vy) * (mx * mx + my * my))
                    qs.append(q)
        values.append(np.mean(qs))
    return np.array(values)


def test_psnr_and_mse_of_a_constant_offset_match_the_closed_form():
    rng = np.random.default_rng(1)
    target = rng.uniform(0.2, 0.8, (5, 32, 32, 3))
    offsets = np.array([0.001, 0.01, 0.05, 0.1, 0.15])
    pred = target + offsets[:, None, None, None]
    scores = pixel.frame_scores(pred, target)
    np.testing.assert_allclose(scores.mse, offsets**2, rtol=1e-9)
    np.testing.assert_allclose(scores.psnr, -20.0 * np.log10(offsets), rtol=1e-9)


def test_uint8_grey_level_offset_gives_exact_psnr():
    target = np.random.default_rng(2).integers(0, 200, (3, 16, 16, 3), dtype=np.uint8)
    levels = np.array([1, 5, 40])
    pred = (target.astype(int) + levels[:, None, None, None]).astype(np.uint8)
    np.testing.assert_allclose(pixel.psnr(pred, target), 20.0 * np.log10(255.0 / levels), rtol=1e-12)
    np.testing.assert_allclose(pixel.mse(pred, target), (levels / 255.0) ** 2, rtol=1e-12)


@pytest.mark.parametrize("frames", [random_pair()[1], tabletop_frames()[1], np.zeros((2, 20, 20, 3))])
def test_identical_frames_score_perfectly_with_psnr_at_the_cap(frames):
    scores = pixel.frame_scores(frames, frames.copy())
    assert np.all(scores.mse == 0.0)
    assert np.all(scores.psnr == pixel.PSNR_CAP_DB)
    np.testing.assert_allclose(scores.ssim, 1.0, atol=1e-6)
    np.testing.assert_allclose(scores.uiqi, 1.0, atol=1e-6)


@pytest.mark.parametrize("pair", [random_pair(), random_pair(noise=0.02, seed=3), tabletop_frames()],
                         ids=["noise", "low-noise", "tabletop"])
def test_ssim_matches_scikit_image(pair):
    pred, target = pair
    np.testing.assert_allclose(pixel.ssim(pred, target), skimage_ssim(pred, target), atol=2e-6)


def test_ssim_of_two_constant_frames_is_the_luminance_term():
    a, b = 0.2, 0.7
    pred, target = np.full((1, 16, 16, 3), a), np.full((1, 16, 16, 3), b)
    expected = (2 * a * b + C1) / (a * a + b * b + C1)
    np.testing.assert_allclose(pixel.ssim(pred, target), [expected], rtol=1e-5)


def test_uiqi_of_a_scaled_frame_is_the_closed_form():
    target = np.random.default_rng(4).uniform(0.05, 0.6, (2, 24, 24, 3))
    for scale in (0.5, 1.5):
        expected = 4 * scale**2 / (1 + scale**2) ** 2
        np.testing.assert_allclose(pixel.uiqi(target * scale, target), expected, rtol=1e-4)


def test_uiqi_of_flat_frames_follows_the_reference_convention():
    a, b = 0.25, 0.6
    flat_a, flat_b = np.full((1, 16, 16, 3), a), np.full((1, 16, 16, 3), b)
    np.testing.assert_allclose(pixel.uiqi(flat_a, flat_b), [2 * a * b / (a * a + b * b)], rtol=1e-6)
    black = np.zeros((1, 16, 16, 3))
    assert pixel.uiqi(black, black)[0] == pytest.approx(1.0)
    textured = np.random.default_rng(5).random((1, 16, 16, 3))
    assert pixel.uiqi(flat_a, textured)[0] == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("pair", [random_pair(n=2, size=24), tabletop_frames(n=2, size=28)], ids=["noise", "tabletop"])
def test_uiqi_matches_a_brute_force_reference(pair):
    pred, target = pair
    np.testing.assert_allclose(pixel.uiqi(pred, target), brute_force_uiqi(pred, target), atol=1e-5)


def test_ssim_stays_close_to_torchmetrics_which_also_averages_border_windows():
    from torchmetrics.functional.image import structural_similarity_index_measure

    pred, target = tabletop_frames(n=2, size=64)
    theirs = structural_similarity_index_measure(
        torch.from_numpy(pred).permute(0, 3, 1, 2).float(), torch.from_numpy(target).permute(0, 3, 1, 2).float(),
        data_range=1.0, reduction="none").numpy()
    ours = pixel.ssim(pred, target)
    assert np.all(np.abs(ours - theirs) < 0.03)


def test_batching_and_uint8_input_do_not_change_scores():
    rng = np.random.default_rng(6)
    target = rng.integers(0, 256, (7, 32, 32, 3), dtype=np.uint8)
    pred = rng.integers(0, 256, (7, 32, 32, 3), dtype=np.uint8)
    one_by_one = pixel.frame_scores(pred, target, batch_size=1)
    batched = pixel.frame_scores(pred, target, batch_size=16)
    as_float = pixel.frame_scores(pred / 255.0, target / 255.0)
    for name in ("mse", "psnr", "ssim", "uiqi"):
        np.testing.assert_allclose(getattr(batched, name), getattr(one_by_one, name), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(getattr(as_float, name), getattr(batched, name), rtol=1e-5, atol=1e-7)
    # a frame with flat regions batched with noisy ones scores as it does alone (exact flat-window path)
    flat_pred, flat_target = tabletop_frames(n=1, size=32)
    mixed = pixel.frame_scores(np.concatenate([pred / 255.0, flat_pred]), np.concatenate([target / 255.0, flat_target]))
    alone = pixel.frame_scores(flat_pred, flat_target)
    assert mixed.uiqi[-1] == pytest.approx(alone.uiqi[0], abs=1e-6)
    assert mixed.ssim[-1] == pytest.approx(alone.ssim[0], abs=1e-6)


def test_episode_scores_exclude_conditioning_frames():
    target = np.random.default_rng(7).uniform(0.2, 0.8, (6, 16, 16, 3))
    offsets = np.array([0.0, 0.0, 0.01, 0.02, 0.04, 0.0])
    pred = target + offsets[:, None, None, None]
    summary = pixel.episode_scores(pixel.frame_scores(pred, target), n_conditioning=2)
    scored = offsets[2:]
    assert summary.n_frames == 4 and summary.n_conditioning == 2
    assert summary.mse == pytest.approx(np.mean(scored**2), rel=1e-9)
    expected_psnr = np.mean([-20 * np.log10(0.01), -20 * np.log10(0.02), -20 * np.log10(0.04), pixel.PSNR_CAP_DB])
    assert summary.psnr == pytest.approx(expected_psnr, rel=1e-9)
    assert summary.n_psnr_capped == 1
    with pytest.raises(VPTwinError, match="n_conditioning"):
        pixel.episode_scores(pixel.frame_scores(pred, target), n_conditioning=6)


def test_bad_inputs_raise_clear_errors():
    good = np.zeros((3, 16, 16, 3))
    with_nan = good.copy()
    with_nan[2, 4, 4, 1] = np.nan
    with pytest.raises(VPTwinError, match="prediction: frame 2 contains NaN"):
        pixel.frame_scores(with_nan, good)
    with pytest.raises(VPTwinError, match="shapes differ"):
        pixel.frame_scores(good, np.zeros((3, 16, 18, 3)))
    with pytest.raises(VPTwinError, match=r"\(N, H, W, 3\)"):
        pixel.frame_scores(good[..., :1], good[..., :1])
    with pytest.raises(VPTwinError, match=r"\[0, 1\]"):
        pixel.frame_scores(good + 1.5, good)
    with pytest.raises(VPTwinError, match="smaller than the 11x11"):
        pixel.frame_scores(np.zeros((1, 8, 8, 3)), np.zeros((1, 8, 8, 3)))
