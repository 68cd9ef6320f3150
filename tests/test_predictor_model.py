"""VPTwin-Core building blocks: shapes and dtypes through both stages, unit-norm latents, the noise schedule
and consistency jump against closed forms, the decoder's three-jump schedule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vptwin_rt.predictor.config import PaperConfig, TinyConfig, config_from_dict
from vptwin_rt.predictor.data import Stage1Data, Stage2Data
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.schedule import NoiseSchedule
from vptwin_rt.predictor.synthetic import micro_config, synthetic_episodes


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)  # the CI box is shared: one thread avoids OpenMP spin contention


def test_tiny_latent_is_4x32x32_and_unit_norm_per_pixel():
    model = VPTwinCore(TinyConfig(), with_dynamics=False)
    images = torch.rand(2, 3, 128, 128) * 2 - 1
    z = model.encode(images)
    assert z.shape == (2, 4, 32, 32) and z.dtype == torch.float32
    np.testing.assert_allclose(z.norm(dim=1).detach().numpy(), 1.0, atol=1e-5)


def test_paper_encoder_is_the_iws_size():
    model = VPTwinCore(PaperConfig(), with_dynamics=False)
    n_params = sum(p.numel() for p in model.encoder.parameters())
    assert 500 < n_params < 1000  # IWS: ~0.7k parameters for one view
    assert model.encode(torch.zeros(1, 3, 128, 128)).shape == (1, 4, 32, 32)


def test_stage_shapes_and_dtypes():
    config = micro_config()
    model = VPTwinCore(config)
    episodes = synthetic_episodes(2, frames=8, size=32, seeds=3)
    g = torch.Generator().manual_seed(0)
    images = Stage1Data(episodes, config).batch(3, g)
    assert images.shape == (3, 3, 32, 32) and images.dtype == torch.float32
    assert images.min() >= -1 and images.max() <= 1
    loss1 = model.stage1_loss(images, g)
    assert loss1.ndim == 0 and torch.isfinite(loss1)
    decoded = model.decode(model.encode(images), g)
    assert decoded.shape == images.shape and decoded.min() >= -1 and decoded.max() <= 1

    latents, actions, context, anchor = Stage2Data(episodes, model).batch(3, g)
    assert latents.shape == (3, config.horizon, 4, 8, 8)
    assert actions.shape == (3, config.horizon, 14) and actions.dtype == torch.float32
    assert context.shape == (3, config.context_slots, config.horizon, 4, 8, 8)
    assert anchor.shape == (3, 4, 8, 8)
    assert torch.isfinite(model.stage2_loss(latents, actions, context, anchor, g))
    v = model.dynamics(latents, torch.full((3, 4), 15), torch.full((3, 4), 15), actions, context)
    assert v.shape == (3, 4, 8, 8)


def test_schedule_matches_closed_forms():
    sched = NoiseSchedule(1000, 6.0)
    abar = sched.alphas_cumprod
    assert abar.shape == (1000,) and torch.all(abar[1:] < abar[:-1])
    assert abar[0] > 0.999 and abar[-1] < 1e-5
    x0, eps = torch.randn(5, 4, 8, 8), torch.randn(5, 4, 8, 8)
    t = torch.tensor([1, 15, 333, 666, 999])
    x_t = sched.add_noise(x0, t, eps)
    a = abar[t].reshape(-1, 1, 1, 1)
    torch.testing.assert_close(x_t, a.sqrt() * x0 + (1 - a).sqrt() * eps)
    v_true = a.sqrt() * eps - (1 - a).sqrt() * x0
    # with the true v, a jump to s = 0 lands on x0 and a jump to s lands on the same-noise x_s
    torch.testing.assert_close(sched.jump(x_t, v_true, t, torch.zeros_like(t)), x0, atol=1e-4, rtol=1e-4)
    s = t // 2
    expected = (s / t).reshape(-1, 1, 1, 1) * x_t + (1 - (s / t).reshape(-1, 1, 1, 1)) * x0
    torch.testing.assert_close(sched.jump(x_t, v_true, t, s), expected, atol=1e-4, rtol=1e-4)
    # t = s is the identity whatever v is
    torch.testing.assert_close(sched.jump(x_t, torch.randn_like(x_t), t, t), x_t)
    assert sched.noise((10000,)).abs().max() <= 6.0
    assert sched.inference_schedule(3) == [(999, 666), (666, 333), (333, 0)]
    assert sched.inference_schedule(1) == [(999, 0)]


def test_decoder_runs_three_jumps_999_666_333_0(monkeypatch):
    model = VPTwinCore(micro_config(), with_dynamics=False)
    calls = []
    original = model.decoder.forward

    def spy(x_t, t, s, z):
        calls.append((int(t[0]), int(s[0])))
        return original(x_t, t, s, z)

    monkeypatch.setattr(model.decoder, "forward", spy)
    z = torch.nn.functional.normalize(torch.randn(2, 4, 8, 8), dim=1)
    model.decode(z, steps=3)  # the paper's schedule (PaperConfig's default)
    assert calls == [(999, 666), (666, 333), (333, 0)]
    calls.clear()
    model.decode(z)  # the CPU configs default to one jump (see TinyConfig.dec_infer_steps)
    assert calls == [(999, 0)]
    from vptwin_rt.predictor.config import PaperConfig

    assert PaperConfig().dec_infer_steps == 3


def test_config_json_round_trip():
    config = micro_config(dec_mults=(1, 2, 2), context_slots=3)
    assert config_from_dict(config.to_dict()) == config
    assert PaperConfig().stage1_steps == 1_000_005 and PaperConfig().lr == 8e-5
