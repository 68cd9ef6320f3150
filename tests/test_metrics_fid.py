"""FID: the real Inception loading path (torch hub cache or a given path) with a stand-in weights file.

The stand-in is a random-weights state dict with torch-fidelity's exact Inception-v3 layout (566 tensors),
its batch-norm variances set so activations stay O(1). Inception runs at 299 x 299 (~0.1 s per frame on
an idle CPU), so these tests use only a handful of frames.
"""

from __future__ import annotations

from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch

from evaluator.metrics import FeatureCache, InceptionFeatures, SmallSampleWarning, WeightsConfig, pooled_fid
from evaluator.metrics.weights import FID_INCEPTION
from vptwin_rt.errors import MissingWeightsError, VPTwinError


@pytest.fixture(scope="module")
def torch_home(tmp_path_factory) -> Path:
    """A TORCH_HOME whose hub cache holds the stand-in Inception file under its upstream name."""
    import torch_fidelity.feature_extractor_inceptionv3 as fidelity

    home = tmp_path_factory.mktemp("torch_home")
    checkpoints = home / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True)
    # Build the architecture without its own weight loading (that would download), to get the layout.
    with mock.patch.object(fidelity, "load_state_dict_from_url", lambda *a, **k: {}), \
            mock.patch.object(fidelity.FeatureExtractorInceptionV3, "load_state_dict", lambda *a, **k: None):
        torch.manual_seed(0)
        network = fidelity.FeatureExtractorInceptionV3("stand-in", ["2048"])
    for module in network.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_var.fill_(1 / 6)  # conv (Var w = 1/(3 fan_in)) + ReLU halving: keeps E[x^2] ~ constant
    state = network.state_dict()
    assert len(state) == 566
    torch.save(state, checkpoints / FID_INCEPTION.file_name)
    return home


@pytest.fixture
def hub_cache(torch_home, monkeypatch) -> Path:
    monkeypatch.setenv("TORCH_HOME", str(torch_home))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    return torch_home / "hub" / "checkpoints" / FID_INCEPTION.file_name


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)


def test_features_from_the_hub_cache_equal_torch_fidelity_tf1_resize_features(hub_cache, frames):
    from torch_fidelity.feature_extractor_inceptionv3 import FeatureExtractorInceptionV3

    extractor = InceptionFeatures()
    assert extractor.weights_path == hub_cache
    ours = extractor(frames)
    assert ours.shape == (2, 2048) and ours.dtype == np.float32
    reference = FeatureExtractorInceptionV3("reference", ["2048"], feature_extractor_weights_path=str(hub_cache))
    with torch.inference_mode():
        theirs = reference(torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous())[0].numpy()
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-6)
    assert "antialias=False" in extractor.protocol


def test_a_configured_path_overrides_the_hub_cache(hub_cache, tmp_path, monkeypatch):
    moved = tmp_path / "elsewhere.pth"
    moved.write_bytes(hub_cache.read_bytes())
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty_torch_home"))
    assert InceptionFeatures(WeightsConfig(paths={FID_INCEPTION.key: moved})).weights_path == moved


def test_real_features_are_cached_by_content(hub_cache, frames, tmp_path, monkeypatch):
    extractor = InceptionFeatures()
    cache = FeatureCache(tmp_path / "features")
    first = extractor.features(frames[:1], cache)
    assert len(list(cache.directory.glob("*.npz"))) == 1

    def no_network(_batch):
        raise AssertionError("Inception ran although the features were cached")

    monkeypatch.setattr(extractor, "_net", no_network)
    np.testing.assert_array_equal(extractor.features(frames[:1], cache), first)
    # [0, 1] floats are rounded to the same uint8 frames, hence the same cache entry
    np.testing.assert_array_equal(extractor.features(frames[:1] / 255.0, cache), first)
    with pytest.raises(AssertionError, match="Inception ran"):
        extractor.features(frames[1:], cache)  # different pixels: a different key


def test_corrupt_cache_entry_is_recomputed_with_a_warning(tmp_path):
    cache = FeatureCache(tmp_path)
    key = cache.key("some-extractor", np.zeros((1, 4, 4, 3), np.uint8))
    cache.path_for(key).write_bytes(b"truncated")
    with pytest.warns(UserWarning, match="unreadable feature-cache entry"):
        assert cache.load(key) is None


def test_pooled_fid_pools_frames_of_all_episodes_and_reports_n(hub_cache, frames, monkeypatch):
    extractor = InceptionFeatures()

    def two_numbers_per_frame(batch: torch.Tensor) -> torch.Tensor:  # the network itself is covered above
        pixels = batch.to(torch.float64)
        return torch.stack([pixels.mean(dim=(1, 2, 3)), pixels[:, 0].mean(dim=(1, 2))], dim=1)

    monkeypatch.setattr(extractor, "_net", two_numbers_per_frame)
    episodes = [frames[:1], frames[1:], frames]
    same = pooled_fid(episodes, episodes[::-1], extractor)
    assert (same.metric, same.n_real, same.n_fake, same.unit, same.feature_dim) == ("fid", 4, 4, "frames", 2)
    assert same.value == pytest.approx(0.0, abs=1e-9) and same.notes == ()  # N = 4 >= d = 2: no warning
    darker = [episode // 2 for episode in episodes]
    assert pooled_fid(episodes, darker, extractor).value > 1.0


def test_wrong_file_and_missing_file_errors(tmp_path, monkeypatch):
    wrong = tmp_path / "wrong.pth"
    torch.save({"conv.weight": torch.zeros(3)}, wrong)
    with pytest.raises(VPTwinError, match="not a usable Inception-v3"):
        InceptionFeatures(WeightsConfig(paths={FID_INCEPTION.key: wrong}))
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    with pytest.raises(MissingWeightsError, match=FID_INCEPTION.file_name):
        InceptionFeatures()


@pytest.mark.slow
def test_pooled_fid_agrees_with_torchmetrics_frechet_inception_distance(hub_cache):
    from torchmetrics.image.fid import FrechetInceptionDistance

    rng = np.random.default_rng(1)
    real = rng.integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    fake = np.clip(real.astype(int) + rng.integers(-60, 60, real.shape), 0, 255).astype(np.uint8)
    with pytest.warns(SmallSampleWarning):
        ours = pooled_fid([real], [fake], InceptionFeatures())
    reference = FrechetInceptionDistance(feature=2048, feature_extractor_weights_path=str(hub_cache), antialias=False)
    reference.update(torch.from_numpy(real).permute(0, 3, 1, 2), real=True)
    reference.update(torch.from_numpy(fake).permute(0, 3, 1, 2), real=False)
    assert ours.value == pytest.approx(float(reference.compute()), rel=1e-3)

    antialiased = InceptionFeatures(antialias=True)
    difference = np.abs(antialiased(real[:1]) - InceptionFeatures()(real[:1])).max()
    assert difference > 1e-4 and "antialias" in antialiased.protocol  # the resize choice matters: recorded
