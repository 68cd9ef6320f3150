"""LPIPS through TorchMetrics with a stand-in AlexNet file in the hub cache or at a user path; never a download."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from evaluator.metrics import LpipsScorer, WeightsConfig
from evaluator.metrics.weights import LPIPS_ALEXNET
from vptwin_rt.errors import MissingWeightsError, VPTwinError


def alexnet_state_dict() -> dict[str, torch.Tensor]:
    """torchvision AlexNet's layout: random conv features; the classifier (unused by LPIPS, 57 M values)
    as zero-stride views of one zero, so the file stays ~10 MB and still loads strictly."""
    import torchvision

    generator = torch.Generator().manual_seed(0)
    layout = torchvision.models.alexnet(weights=None).state_dict()
    return {
        name: (torch.randn(value.shape, generator=generator) * 0.05 if name.startswith("features.")
               else torch.zeros(()).expand(value.shape))
        for name, value in layout.items()
    }


@pytest.fixture(scope="module")
def alexnet_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("weights") / LPIPS_ALEXNET.file_name
    torch.save(alexnet_state_dict(), path)
    return path


@pytest.fixture
def hub_with_alexnet(alexnet_file, tmp_path, monkeypatch) -> Path:
    checkpoints = tmp_path / "torch" / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True)
    (checkpoints / LPIPS_ALEXNET.file_name).write_bytes(alexnet_file.read_bytes())
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    return checkpoints / LPIPS_ALEXNET.file_name


@pytest.fixture
def no_downloads(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError(f"a download was attempted: {args}")

    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse)


def frame_pairs(n: int = 5, size: int = 48) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    target = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
    pred = np.clip(target.astype(int) + rng.integers(-50, 50, target.shape), 0, 255).astype(np.uint8)
    return pred, target


def test_backbone_comes_from_the_hub_cache_file(hub_with_alexnet, alexnet_file, no_downloads):
    scorer = LpipsScorer()
    stored = torch.load(alexnet_file, weights_only=True)
    backbone = dict(scorer._metric.net.net.named_parameters())  # TorchMetrics keeps torchvision's layer indices
    for index, name in ((0, "slice1.0"), (3, "slice2.3"), (6, "slice3.6"), (8, "slice4.8"), (10, "slice5.10")):
        torch.testing.assert_close(backbone[f"{name}.weight"], stored[f"features.{index}.weight"])
        torch.testing.assert_close(backbone[f"{name}.bias"], stored[f"features.{index}.bias"])


def test_scores_match_torchmetrics_called_pair_by_pair(hub_with_alexnet, no_downloads):
    from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

    pred, target = frame_pairs()
    scores = LpipsScorer(batch_size=2)(pred, target)
    assert scores.shape == (5,) and np.all(scores > 0)

    def as_unit(frames):
        return torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0

    reference_metric = LearnedPerceptualImagePatchSimilarity(net_type="alex", normalize=True)
    reference = [float(reference_metric(as_unit(pred[i : i + 1]), as_unit(target[i : i + 1]))) for i in range(5)]
    np.testing.assert_allclose(scores, reference, rtol=1e-5, atol=1e-7)


def test_identical_frames_score_zero_and_float_input_equals_uint8(hub_with_alexnet, no_downloads):
    pred, target = frame_pairs(n=3)
    scorer = LpipsScorer()
    np.testing.assert_allclose(scorer(target, target.copy()), 0.0, atol=1e-7)
    np.testing.assert_allclose(scorer(pred / 255.0, target / 255.0), scorer(pred, target), rtol=1e-5)


def test_a_user_path_outside_the_hub_cache_is_used_and_the_hub_dir_restored(
        alexnet_file, tmp_path, monkeypatch, no_downloads):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    hub_before = torch.hub.get_dir()
    scorer = LpipsScorer(WeightsConfig(paths={LPIPS_ALEXNET.key: alexnet_file}))
    assert scorer.weights_path == alexnet_file
    assert torch.hub.get_dir() == hub_before
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "other"))
    assert torch.hub.get_dir() == str(tmp_path / "other" / "hub")  # $TORCH_HOME still honoured afterwards
    pred, target = frame_pairs(n=1)
    assert scorer(pred, target).shape == (1,)


def test_missing_backbone_names_the_file_and_where_it_goes_without_downloading(tmp_path, monkeypatch, no_downloads):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    with pytest.raises(MissingWeightsError) as caught:
        LpipsScorer()
    message = str(caught.value)
    assert LPIPS_ALEXNET.file_name in message and "LPIPS" in message
    assert str(tmp_path / "torch" / "hub" / "checkpoints" / LPIPS_ALEXNET.file_name) in message


def test_wrong_backbone_file_is_a_clear_error(tmp_path, no_downloads):
    wrong = tmp_path / "alexnet.pth"
    torch.save({"features.0.weight": torch.zeros(2, 2)}, wrong)
    with pytest.raises(VPTwinError, match="not a usable torchvision AlexNet"):
        LpipsScorer(WeightsConfig(paths={LPIPS_ALEXNET.key: wrong}))
