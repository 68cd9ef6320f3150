"""Per-frame MSE, PSNR, SSIM and UIQI, computed in batches in torch, and their per-episode means.

Conventions (the same for every frame, every model, every report):

- Frames are compared on [0, 1] with data_range 1 (uint8 input is divided by 255).
- MSE is the mean over all pixels and channels: exact integer arithmetic when both inputs are uint8, else
  float64.
- PSNR = 10 log10(1 / MSE), capped at `PSNR_CAP_DB` (100 dB): identical frames (MSE 0) score exactly the cap
  instead of inf, so per-episode means stay finite. One grey level of difference in a single pixel of a
  128x128 frame is already ~95 dB, so the cap only ever changes identical frames. Episode summaries count
  capped frames (`n_psnr_capped`) so a report can say how many there were.
- SSIM: Gaussian window 11x11, sigma 1.5, K1 0.01, K2 0.03, population (not sample) moments, computed per
  channel and averaged over the *valid* window positions (windows fully inside the frame). This is Wang et
  al.'s reference `ssim.m` and scikit-image's `structural_similarity(gaussian_weights=True, sigma=1.5,
  use_sample_covariance=False, data_range=1, channel_axis=-1)`. TorchMetrics 1.9 instead reflect-pads and
  also averages border windows; on smooth frames the two differ by ~0.01.
- UIQI (Wang & Bovik 2002): the same Gaussian window, Q = 4 cov mu_x mu_y / ((var_x + var_y)(mu_x^2 +
  mu_y^2)), averaged over valid windows. A window that is flat (all 121 pixels equal) in both frames gets
  the reference `img_qi.m` value 2 mu_x mu_y / (mu_x^2 + mu_y^2) (1 when both are black), so identical
  frames score 1 even with flat background; TorchMetrics scores such windows 0. Flatness is detected
  exactly from pixel differences, not from a rounded variance.
- The window statistics are computed in float32 (separable convolutions). UIQI has no stabilising
  constants, so on windows that are almost but not exactly flat it is dominated by rounding; it is clamped
  to its mathematical range [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from evaluator.metrics.frames import check_pair, to_unit_tensor
from vptwin_rt.errors import VPTwinError

PSNR_CAP_DB = 100.0
WINDOW_SIZE = 11
WINDOW_SIGMA = 1.5
K1 = 0.01
K2 = 0.03
DATA_RANGE = 1.0
DEFAULT_BATCH_SIZE = 16  # best measured throughput at 128x128 on 2 cores; larger batches thrash the cache

_C1 = (K1 * DATA_RANGE) ** 2
_C2 = (K2 * DATA_RANGE) ** 2
# float32 rounding leaves the variance of a flat window (values shifted into [-0.5, 0.5]) below ~1e-6, so a
# window whose computed variance exceeds this cannot be flat and needs no exact check.
_FLAT_CANDIDATE_VARIANCE = 1e-5


@dataclass(frozen=True)
class FrameScores:
    """One value per frame, float64 arrays of equal length, frame order kept."""

    mse: np.ndarray
    psnr: np.ndarray
    ssim: np.ndarray
    uiqi: np.ndarray

    def __len__(self) -> int:
        return len(self.mse)


@dataclass(frozen=True)
class EpisodePixelScores:
    """Means over the scored frames of one episode (the leading conditioning frames excluded)."""

    n_frames: int  # frames that entered the means
    n_conditioning: int  # leading frames excluded (given to the predictor, not predicted)
    mse: float
    psnr: float  # mean of per-frame (capped) PSNR
    ssim: float
    uiqi: float
    n_psnr_capped: int  # scored frames identical to their target (PSNR = PSNR_CAP_DB)


def frame_scores(pred: np.ndarray, target: np.ndarray, *, batch_size: int = DEFAULT_BATCH_SIZE) -> FrameScores:
    """MSE, PSNR, SSIM and UIQI of each predicted frame against its target frame (see module doc)."""
    pred, target = _checked_pair(pred, target)
    mse_parts, ssim_parts, uiqi_parts = [], [], []
    with torch.inference_mode():
        for start in range(0, len(pred), batch_size):
            p, t = pred[start : start + batch_size], target[start : start + batch_size]
            mse_parts.append(_mse(p, t))
            ssim_batch, uiqi_batch = _ssim_uiqi(to_unit_tensor(p), to_unit_tensor(t))
            ssim_parts.append(ssim_batch)
            uiqi_parts.append(uiqi_batch)
    mse_values = np.concatenate(mse_parts)
    return FrameScores(
        mse=mse_values,
        psnr=psnr_from_mse(mse_values),
        ssim=np.concatenate(ssim_parts),
        uiqi=np.concatenate(uiqi_parts),
    )


def mse(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame mean squared error on [0, 1] (float64)."""
    pred, target = check_pair(pred, target)
    with torch.inference_mode():
        return np.concatenate(
            [_mse(pred[i : i + DEFAULT_BATCH_SIZE], target[i : i + DEFAULT_BATCH_SIZE])
             for i in range(0, len(pred), DEFAULT_BATCH_SIZE)]
        )


def psnr(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame PSNR in dB with data_range 1, capped at PSNR_CAP_DB for identical frames."""
    return psnr_from_mse(mse(pred, target))


def psnr_from_mse(mse_values: np.ndarray) -> np.ndarray:
    """10 log10(1 / MSE), capped at PSNR_CAP_DB (MSE 0 gives exactly the cap)."""
    with np.errstate(divide="ignore"):
        return np.minimum(10.0 * np.log10(DATA_RANGE**2 / np.asarray(mse_values, dtype=np.float64)), PSNR_CAP_DB)


def ssim(pred: np.ndarray, target: np.ndarray, *, batch_size: int = DEFAULT_BATCH_SIZE) -> np.ndarray:
    """Per-frame SSIM (see module doc for the window and border convention)."""
    return frame_scores(pred, target, batch_size=batch_size).ssim


def uiqi(pred: np.ndarray, target: np.ndarray, *, batch_size: int = DEFAULT_BATCH_SIZE) -> np.ndarray:
    """Per-frame UIQI (see module doc for the window and flat-window convention)."""
    return frame_scores(pred, target, batch_size=batch_size).uiqi


def episode_scores(scores: FrameScores, n_conditioning: int) -> EpisodePixelScores:
    """Average the frames after the first `n_conditioning` ones (those were the predictor's input)."""
    n_total = len(scores)
    if not 0 <= n_conditioning < n_total:
        raise VPTwinError(
            f"episode has {n_total} frames; n_conditioning must be in [0, {n_total - 1}], got {n_conditioning}"
        )
    scored = slice(n_conditioning, None)
    return EpisodePixelScores(
        n_frames=n_total - n_conditioning,
        n_conditioning=n_conditioning,
        mse=float(scores.mse[scored].mean()),
        psnr=float(scores.psnr[scored].mean()),
        ssim=float(scores.ssim[scored].mean()),
        uiqi=float(scores.uiqi[scored].mean()),
        n_psnr_capped=int((scores.psnr[scored] >= PSNR_CAP_DB).sum()),
    )


def _checked_pair(pred: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred, target = check_pair(pred, target)
    height, width = pred.shape[1:3]
    if height < WINDOW_SIZE or width < WINDOW_SIZE:
        raise VPTwinError(f"frames of {height}x{width} are smaller than the {WINDOW_SIZE}x{WINDOW_SIZE} SSIM window")
    return pred, target


def _mse(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    if pred.dtype == np.uint8 and target.dtype == np.uint8:  # exact: integer squared differences
        diff = torch.from_numpy(pred).to(torch.int32) - torch.from_numpy(target).to(torch.int32)
        squares = diff.square_().sum(dim=(1, 2, 3)).to(torch.float64)
        return (squares / (255.0**2 * diff[0].numel())).numpy()
    diff = to_unit_tensor(pred, torch.float64) - to_unit_tensor(target, torch.float64)
    return diff.square().mean(dim=(1, 2, 3)).numpy()


def _gaussian_taps(dtype: torch.dtype) -> torch.Tensor:
    offsets = torch.arange(WINDOW_SIZE, dtype=torch.float64) - (WINDOW_SIZE - 1) / 2
    taps = torch.exp(-0.5 * (offsets / WINDOW_SIGMA) ** 2)
    return (taps / taps.sum()).to(dtype)


def _separable_valid_filter(maps: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """Filter every channel with the outer product taps x taps, valid positions only (no padding)."""
    channels, size = maps.shape[1], taps.numel()
    # Depthwise 1-D convolutions are several times faster on CPU with channels-last input (the layout frames
    # arrive in, (N, H, W, 3) viewed as NCHW) and contiguous weights.
    maps = maps.contiguous(memory_format=torch.channels_last)
    rows = taps.view(1, 1, 1, size).repeat(channels, 1, 1, 1)
    cols = taps.view(1, 1, size, 1).repeat(channels, 1, 1, 1)
    return F.conv2d(F.conv2d(maps, rows, groups=channels), cols, groups=channels)


def _flat_windows(frames: torch.Tensor) -> torch.Tensor:
    """True where all WINDOW_SIZE^2 pixels of a valid window are equal (per channel), decided exactly.

    Each pixel is compared with its right, lower and lower-right neighbours; these pairs connect every pixel
    of a window, so the window is flat iff the summed absolute differences over its (size-1)^2 top-left
    pixels are zero. The sum has only non-negative terms, so it is exactly zero iff every term is.
    """
    top_left = frames[..., :-1, :-1]
    step = (
        (frames[..., :-1, 1:] - top_left).abs()
        + (frames[..., 1:, :-1] - top_left).abs()
        + (frames[..., 1:, 1:] - top_left).abs()
    )
    ones = torch.ones(WINDOW_SIZE - 1, dtype=frames.dtype)
    return _separable_valid_filter(step, ones) == 0


def _ssim_uiqi(x: torch.Tensor, y: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame SSIM and UIQI of (B, 3, H, W) tensors in [0, 1], from one set of window moments."""
    # The five maps are written straight into one channels-last buffer, stacked along the batch axis, so that
    # each filtered map is again one contiguous block (torch.cat of channels-last tensors copies slowly).
    batch = len(x)
    maps = torch.empty((5 * batch, *x.shape[1:]), dtype=x.dtype, memory_format=torch.channels_last)
    xs, ys, xx, yy, xy = maps.split(batch)
    torch.sub(x, 0.5, out=xs)  # shifting by 0.5 quarters the squares, so var = E[x^2] - E[x]^2 cancels less
    torch.sub(y, 0.5, out=ys)
    torch.mul(xs, xs, out=xx)
    torch.mul(ys, ys, out=yy)
    torch.mul(xs, ys, out=xy)
    mean_x, mean_y, sq_x, sq_y, prod_xy = _separable_valid_filter(maps, _gaussian_taps(x.dtype)).split(batch)
    # In place on the filtered maps (each is used once): fewer passes over memory, which is what costs here.
    var_x = sq_x.sub_(mean_x.square()).clamp_min_(0)
    var_y = sq_y.sub_(mean_y.square()).clamp_min_(0)
    cov_xy = prod_xy.sub_(mean_x * mean_y)
    both_flat = None
    # Only a window whose rounded variance is tiny can be flat; then decide flatness exactly for the batch.
    if bool((var_x <= _FLAT_CANDIDATE_VARIANCE).any() or (var_y <= _FLAT_CANDIDATE_VARIANCE).any()):
        frames = torch.empty((2 * batch, *x.shape[1:]), dtype=x.dtype, memory_format=torch.channels_last)
        frames[:batch], frames[batch:] = x, y
        flat_x, flat_y = _flat_windows(frames).split(batch)
        var_x.masked_fill_(flat_x, 0)
        var_y.masked_fill_(flat_y, 0)
        cov_xy.masked_fill_(flat_x | flat_y, 0)
        both_flat = flat_x & flat_y
    mu_x, mu_y = mean_x.add_(0.5), mean_y.add_(0.5)

    luminance_numerator = 2 * mu_x * mu_y
    mean_sq = mu_x.square_().add_(mu_y.square_())  # mu_x, mu_y are not needed after this line
    var_sum = var_x.add_(var_y)
    ssim_map = (luminance_numerator + _C1) * (2 * cov_xy + _C2) / ((mean_sq + _C1) * (var_sum + _C2))

    tiny = torch.finfo(x.dtype).tiny
    uiqi_map = 2 * cov_xy * luminance_numerator / (var_sum * mean_sq).clamp_min_(tiny)
    if both_flat is not None and both_flat.any():
        luminance_only = torch.where(mean_sq > 0, luminance_numerator / mean_sq.clamp_min(tiny), 1.0)
        uiqi_map = torch.where(both_flat, luminance_only, uiqi_map)
    uiqi_map.clamp_(-1.0, 1.0)

    per_frame = (1, 2, 3)
    return (
        ssim_map.mean(dim=per_frame).to(torch.float64).numpy(),
        uiqi_map.mean(dim=per_frame).to(torch.float64).numpy(),
    )
