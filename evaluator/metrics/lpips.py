"""Per-frame LPIPS through TorchMetrics: backbone 'alex', normalize=True (inputs are [0, 1] frames).

TorchMetrics builds the AlexNet backbone through torchvision, which reads
`torch.hub.get_dir()/checkpoints/alexnet-owt-7be5be79.pth` and would download it if absent. We resolve the
file first (weights.require: a configured path or folder, $VPTWIN_WEIGHTS_DIR, or the hub cache) and raise
MissingWeightsError before TorchMetrics is ever constructed, so nothing is downloaded. A file outside the
hub cache is served to torchvision through a temporary hub folder that links to it. The linear heads are
the ones TorchMetrics ships. Loading is forced to weights_only; the network is built on the CPU and moved to
`device` (`vptwin_rt.device`), the scores come back to the CPU as float64.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from evaluator.metrics import weights
from evaluator.metrics.frames import check_pair, to_unit_tensor
from vptwin_rt.errors import VPTwinError
from vptwin_rt.weights_io import LOAD_ERRORS, load_error_line

NET_TYPE = "alex"
DEFAULT_BATCH_SIZE = 32


class LpipsScorer:
    """LPIPS distance of each predicted frame to its target (lower is closer; 0 for identical frames)."""

    def __init__(self, config: weights.WeightsConfig | None = None, *, batch_size: int = DEFAULT_BATCH_SIZE,
                 device: torch.device | None = None):
        from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

        spec = weights.LPIPS_ALEXNET
        path = weights.require([spec], config)[spec.key]
        try:
            with weights.weights_only_loads(), _hub_cache_serving(path, spec.file_name):
                self._metric = LearnedPerceptualImagePatchSimilarity(
                    net_type=NET_TYPE, normalize=True, reduction="none"
                )
        except LOAD_ERRORS as exc:  # torch.load / load_state_dict failures of a wrong or corrupt file
            raise VPTwinError(f"{path} is not a usable {spec.description} checkpoint: {load_error_line(exc)}") from exc
        self.device = device or torch.device("cpu")
        self._metric = self._metric.to(self.device)
        self.weights_path = path
        self.batch_size = batch_size

    def __call__(self, pred: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 or [0, 1] float pairs -> (N,) float64 LPIPS."""
        pred, target = check_pair(pred, target)
        scores = []
        with torch.inference_mode():
            for start in range(0, len(pred), self.batch_size):
                stop = start + self.batch_size
                self._metric.reset()
                self._metric.update(to_unit_tensor(pred[start:stop]).to(self.device),
                                    to_unit_tensor(target[start:stop]).to(self.device))
                scores.append(self._metric.compute().reshape(-1).cpu().to(torch.float64).numpy())
        return np.concatenate(scores)


@contextmanager
def _hub_cache_serving(path: Path, file_name: str) -> Iterator[None]:
    """Make torch.hub's checkpoint cache resolve `file_name` to `path` for the duration of the block."""
    if path.resolve() == (weights.hub_checkpoints_dir() / file_name).resolve():
        yield
        return
    with tempfile.TemporaryDirectory(prefix="vptwin-hub-") as hub:
        checkpoints = Path(hub, "checkpoints")
        checkpoints.mkdir()
        (checkpoints / file_name).symlink_to(path.resolve())
        previous = torch.hub._hub_dir  # restored as it was (usually None, so $TORCH_HOME keeps working)
        torch.hub.set_dir(hub)
        try:
            yield
        finally:
            torch.hub._hub_dir = previous
