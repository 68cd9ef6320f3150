"""FVD clip windowing, and the real I3D loading/call path exercised with a stand-in TorchScript detector."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from evaluator.metrics import FeatureCache, I3DFeatures, SmallSampleWarning, WeightsConfig, clip_starts, pooled_fvd
from evaluator.metrics.weights import FVD_I3D
from vptwin_rt.errors import MissingWeightsError, VPTwinError

# The stand-in detector is written with torch.jit.script, deprecated in torch 2.14 but the StyleGAN-V format.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:FutureWarning")


class StandInI3D(torch.nn.Module):
    """Same call signature as the StyleGAN-V detector; its 400 'features' describe the input it was given.

    [0:16] mean of each frame after the optional internal resize, [16] width seen after resize,
    [17] input minimum, [18] input maximum, [19] rescale flag, [20] return_features flag.
    """

    def forward(self, x: torch.Tensor, rescale: bool = False, resize: bool = False,
                return_features: bool = False) -> torch.Tensor:
        if x.shape[1] != 3:
            raise RuntimeError("expected (B, 3, T, H, W)")
        low, high = x.amin(dim=(1, 2, 3, 4)), x.amax(dim=(1, 2, 3, 4))
        if resize:
            x = F.interpolate(x, size=[x.shape[2], 224, 224], mode="trilinear", align_corners=False)
        out = torch.zeros(x.shape[0], 400)
        out[:, :16] = x.mean(dim=(1, 3, 4))[:, :16]
        out[:, 16] = float(x.shape[-1])
        out[:, 17], out[:, 18] = low, high
        out[:, 19], out[:, 20] = float(rescale), float(return_features)
        return out


@pytest.fixture
def detector_file(tmp_path: Path) -> Path:
    path = tmp_path / "weights" / FVD_I3D.file_name
    path.parent.mkdir()
    torch.jit.script(StandInI3D()).save(str(path))
    return path


def counting_episode(n_frames: int, size: int = 16) -> np.ndarray:
    """Frame t is the constant grey level 3 t, so a clip's features reveal exactly which frames it holds."""
    levels = (3 * np.arange(n_frames)).astype(np.uint8)
    return np.broadcast_to(levels[:, None, None, None], (n_frames, size, size, 3)).copy()


@pytest.mark.parametrize(("n_frames", "expected"), [
    (0, []), (15, []), (16, [0]), (17, [0, 1]), (23, [0, 7]), (24, [0, 8]), (25, [0, 8, 9]),
    (32, [0, 8, 16]), (40, [0, 8, 16, 24]), (41, [0, 8, 16, 24, 25]),
])
def test_clip_starts_for_several_episode_lengths(n_frames, expected):
    assert clip_starts(n_frames) == expected


@pytest.mark.parametrize("n_frames", range(16, 120))
def test_clips_cover_the_episode_and_end_at_its_last_frame(n_frames):
    starts = clip_starts(n_frames)
    assert starts[0] == 0 and starts[-1] + 16 == n_frames
    assert all(0 <= s and s + 16 <= n_frames for s in starts)
    regular = (n_frames - 16) // 8 + 1
    assert len(starts) == regular + (1 if (n_frames - 16) % 8 else 0)
    assert all(b - a == 8 for a, b in zip(starts[:-2], starts[1:-1], strict=True))


def test_detector_receives_protocol_clips_in_minus_one_to_one_with_internal_resize(detector_file):
    extractor = I3DFeatures(WeightsConfig(paths={FVD_I3D.key: detector_file}), batch_size=2)
    features = extractor(counting_episode(25))
    assert features.shape == (3, 400) and features.dtype == np.float32
    decoded_frames = np.rint((features[:, :16] + 1.0) * 127.5 / 3).astype(int)
    for clip, start in zip(decoded_frames, [0, 8, 9], strict=True):
        np.testing.assert_array_equal(clip, np.arange(start, start + 16))
    np.testing.assert_array_equal(features[:, 16], 224)  # resize=True: the detector resized to 224
    np.testing.assert_array_equal(features[:, 19:21], [[0, 1]] * 3)  # rescale=False, return_features=True
    spread = I3DFeatures(WeightsConfig(paths={FVD_I3D.key: detector_file}))(
        np.concatenate([np.zeros((8, 16, 16, 3), np.uint8), np.full((8, 16, 16, 3), 255, np.uint8)]))
    assert spread[0, 17] == -1.0 and spread[0, 18] == 1.0


def test_episode_shorter_than_a_clip_gives_no_features(detector_file):
    extractor = I3DFeatures(WeightsConfig(paths={FVD_I3D.key: detector_file}))
    assert extractor(counting_episode(10)).shape == (0, 400)


def test_pooled_fvd_pools_clips_of_all_episodes_never_across_them(detector_file, tmp_path):
    extractor = I3DFeatures(WeightsConfig(paths={FVD_I3D.key: detector_file}))
    rng = np.random.default_rng(0)
    real = [rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8) for n in (24, 33, 10)]
    with pytest.warns(SmallSampleWarning, match="6 clips < 400"):
        same = pooled_fvd(real, [e.copy() for e in real], extractor, real_cache=FeatureCache(tmp_path / "c"))
    assert same.value == pytest.approx(0.0, abs=1e-6)
    assert (same.n_real, same.n_fake, same.unit, same.feature_dim) == (2 + 4 + 0, 6, "clips", 400)
    assert any("2 episode(s) shorter than 16" in note for note in same.notes)
    brighter = [np.clip(episode.astype(int) + 40, 0, 255).astype(np.uint8) for episode in real]
    with pytest.warns(SmallSampleWarning):
        shifted = pooled_fvd(real, brighter, extractor)
    assert shifted.value > 0.0


def test_real_features_come_from_the_cache_on_the_second_run(detector_file, tmp_path, monkeypatch):
    extractor = I3DFeatures(WeightsConfig(paths={FVD_I3D.key: detector_file}))
    cache = FeatureCache(tmp_path / "cache")
    episode = counting_episode(24)
    first = extractor.features(episode, cache)
    assert len(list(cache.directory.glob("*.npz"))) == 1

    def no_network(_clips):
        raise AssertionError("the detector ran although the features were cached")

    monkeypatch.setattr(extractor, "_detect", no_network)
    np.testing.assert_array_equal(extractor.features(episode, cache), first)


def test_unusable_detector_files_give_clear_errors(tmp_path):
    garbage = tmp_path / FVD_I3D.file_name
    garbage.write_bytes(b"not a torchscript archive")
    with pytest.raises(VPTwinError, match="not a usable"):
        I3DFeatures(WeightsConfig(paths={FVD_I3D.key: garbage}))

    class WrongOutput(torch.nn.Module):
        def forward(self, x: torch.Tensor, rescale: bool = False, resize: bool = False,
                    return_features: bool = False) -> torch.Tensor:
            return torch.zeros(x.shape[0], 7)

    wrong = tmp_path / "wrong.pt"
    torch.jit.script(WrongOutput()).save(str(wrong))
    with pytest.raises(VPTwinError, match=r"expected \(1, 400\)"):
        I3DFeatures(WeightsConfig(paths={FVD_I3D.key: wrong}))(counting_episode(16))


def test_missing_detector_names_the_file_and_where_it_goes(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    with pytest.raises(MissingWeightsError) as caught:
        I3DFeatures()
    message = str(caught.value)
    assert "i3d_torchscript.pt" in message and str(tmp_path / "torch" / "hub" / "checkpoints") in message
