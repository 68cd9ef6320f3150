"""Frame-array checks and conversions shared by every metric.

Frames are RGB, channels last: (N, H, W, 3), either uint8 in [0, 255] or floating point in [0, 1]. A
metric never guesses: NaN/inf, values outside [0, 1], a wrong layout or mismatched shapes raise a
VPTwinError that says which input, which frame and what was expected.
"""

from __future__ import annotations

import numpy as np
import torch

from vptwin_rt.errors import VPTwinError


def check_frames(frames: np.ndarray, name: str) -> np.ndarray:
    """Return `frames` as an ndarray after checking layout, dtype and values (see module doc)."""
    array = np.asarray(frames)
    if array.ndim != 4 or array.shape[-1] != 3:
        raise VPTwinError(f"{name}: expected frames shaped (N, H, W, 3), got {array.shape}")
    if array.shape[0] == 0:
        raise VPTwinError(f"{name}: no frames")
    if array.dtype == np.uint8:
        return array
    if not np.issubdtype(array.dtype, np.floating):
        raise VPTwinError(f"{name}: expected uint8 or float frames, got dtype {array.dtype}")
    finite = np.isfinite(array).reshape(len(array), -1).all(axis=1)
    if not finite.all():
        raise VPTwinError(f"{name}: frame {int(np.argmin(finite))} contains NaN or inf")
    low, high = float(array.min()), float(array.max())
    if low < 0.0 or high > 1.0:
        raise VPTwinError(
            f"{name}: float frames must lie in [0, 1] (data_range 1), got values in [{low:.4g}, {high:.4g}];"
            " clip predictions or pass uint8"
        )
    return array


def check_pair(pred: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check both arrays and that they hold the same number of frames of the same size."""
    pred_array, target_array = check_frames(pred, "prediction"), check_frames(target, "target")
    if pred_array.shape != target_array.shape:
        raise VPTwinError(
            f"prediction and target shapes differ: {pred_array.shape} vs {target_array.shape}"
        )
    return pred_array, target_array


def to_unit_tensor(frames: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(N, H, W, 3) uint8 or [0, 1] float -> (N, 3, H, W) tensor in [0, 1] of `dtype`."""
    tensor = torch.from_numpy(np.ascontiguousarray(frames))
    if tensor.dtype == torch.uint8:
        tensor = tensor.to(dtype) / 255.0
    else:
        tensor = tensor.to(dtype)
    return tensor.permute(0, 3, 1, 2)


def to_uint8(frames: np.ndarray) -> np.ndarray:
    """uint8 frames as they are; [0, 1] floats rounded to the nearest grey level (FID/FVD take uint8)."""
    if frames.dtype == np.uint8:
        return frames
    return np.rint(frames.astype(np.float64) * 255.0).astype(np.uint8)
