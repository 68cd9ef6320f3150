"""The latent cache (`vptwin_rt/predictor/latents.py`): a hit is bit-identical to encoding, so Stage 2 trains
the same weights and replay predicts the same frames with or without it; a different encoder or clip misses;
a torn entry is encoded again instead of failing or being trusted."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor import PredictionRequest
from vptwin_rt.predictor.latents import LatentCache, encode_video
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.predictors import LearnedPredictor
from vptwin_rt.predictor.synthetic import micro_config, synthetic_episodes
from vptwin_rt.predictor.training import train_stage1, train_stage2


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def _model(seed: int = 0) -> VPTwinCore:
    torch.manual_seed(seed)
    return VPTwinCore(micro_config(), with_dynamics=False)


def _clip(seed: int = 0, frames: int = 5) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (frames, 32, 32, 3), dtype=np.uint8)


def _entries(root) -> list:
    return sorted(root.rglob("*.safetensors"))


def test_hit_is_the_encoders_output_and_misses_are_per_encoder_and_clip(tmp_path):
    model, clip = _model(), _clip()
    cache = LatentCache(tmp_path, model)
    first = cache.encode(clip)
    second = cache.encode(clip.copy())
    assert (cache.misses, cache.hits) == (1, 1)
    assert torch.equal(first, encode_video(model, clip)) and torch.equal(second, first)
    cache.encode(_clip(seed=1))  # another clip
    LatentCache(tmp_path, _model(seed=1)).encode(clip)  # another encoder, same clip
    assert len(_entries(tmp_path)) == 3


@pytest.mark.parametrize("damage", ["truncate", "wrong_shape"])
def test_a_bad_entry_is_encoded_again_and_replaced(tmp_path, capsys, damage):
    model, clip = _model(), _clip()
    cache = LatentCache(tmp_path, model)
    expected = cache.encode(clip)
    [entry] = _entries(tmp_path)
    if damage == "truncate":
        entry.write_bytes(entry.read_bytes()[:40])
    else:
        from safetensors.torch import save_file

        save_file({"latents": torch.zeros(2, 4, 8, 8)}, str(entry))
    again = LatentCache(tmp_path, model)
    assert torch.equal(again.encode(clip), expected) and again.misses == 1
    assert "encoding again" in capsys.readouterr().err
    assert torch.equal(load_file(str(entry))["latents"], expected)  # the entry was rewritten whole


def test_a_cache_folder_that_is_a_file_or_unwritable_is_one_line(tmp_path):
    model = _model()
    (tmp_path / "file").write_text("x")
    with pytest.raises(VPTwinError, match="exists and is not a directory"):
        LatentCache(tmp_path / "file", model)
    blocked = LatentCache(tmp_path / "ro", model)
    (tmp_path / "ro").write_text("")  # the folder became a file after the check: the write names the cache
    with pytest.raises(VPTwinError, match="cannot write an entry"):
        blocked.encode(_clip())


def test_stage2_trains_the_same_weights_with_a_cold_or_warm_cache(tmp_path):
    config = micro_config(stage2_batch=2)
    episodes = synthetic_episodes(2, frames=config.horizon + 2, size=32, seeds=3)
    train_stage1(episodes, tmp_path / "s1", config, "grasp_cup", steps=1, progress=False)
    weights = []
    for run, cache in (("plain", None), ("cold", tmp_path / "latents"), ("warm", tmp_path / "latents")):
        train_stage2(episodes, tmp_path / run, steps=2, stage1_from=tmp_path / "s1", progress=False,
                     latent_cache=cache)
        weights.append(load_file(str(tmp_path / run / "stage2.safetensors")))
    assert len(_entries(tmp_path / "latents")) == 2 * (1 + 3)  # per episode: observation + 3 seeds
    for other in weights[1:]:
        assert other.keys() == weights[0].keys()
        assert all(torch.equal(other[k], weights[0][k]) for k in other)


def test_replay_predicts_the_same_frames_through_the_cache(tmp_path):
    model = VPTwinCore(micro_config(), with_dynamics=True).eval()
    ep = synthetic_episodes(1, frames=6, size=32, seeds=3)[0]
    seeds = np.stack([ep.conditioning[k] for k in ep.conditioning_order])
    request = PredictionRequest(ep.observation[:1], ep.actions, seeds, list(ep.conditioning_order), 15.0)
    plain = LearnedPredictor(model, "m", "h").predict(request)
    cold = LearnedPredictor(model, "m", "h", latent_cache=tmp_path).predict(request)
    warm = LearnedPredictor(model, "m", "h", latent_cache=tmp_path)
    assert np.array_equal(cold, plain) and np.array_equal(warm.predict(request), plain)
    assert len(_entries(tmp_path)) == 3 and warm.encode_clip.__self__.hits == 3
