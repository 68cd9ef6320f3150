"""VPTwin-Core building blocks: shapes and dtypes through both stages, the noise schedule against closed forms,
the decoder's jumps against the forward process, and the dynamics net's terminal-slot shortcut against the
full network."""

from __future__ import annotations

import pytest
import torch

from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.config import PaperConfig, TinyConfig, config_from_dict
from vptwin_rt.predictor.data import Stage1Data, Stage2Data
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.schedule import NoiseSchedule
from vptwin_rt.predictor.synthetic import micro_config, synthetic_episodes


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)  # the CI box is shared: one thread avoids OpenMP spin contention


def test_tiny_latent_is_4x32x32():
    model = VPTwinCore(TinyConfig(), with_dynamics=False)
    z = model.encode(torch.rand(2, 3, 128, 128) * 2 - 1)
    assert z.shape == (2, 4, 32, 32) and z.dtype == torch.float32


def test_a_checkpoint_written_before_the_residual_base_existed_keeps_stepping_from_the_previous_slot():
    """Old checkpoints' config.json has no dyn_residual_base; reading one with the tiny default ("anchor") would
    roll its dynamics out from the wrong base without a word."""
    written = TinyConfig().to_dict()
    assert written.pop("dyn_residual_base") == "anchor"
    assert config_from_dict(written).dyn_residual_base == "previous"
    assert config_from_dict(TinyConfig().to_dict()).dyn_residual_base == "anchor"


def test_a_residual_from_the_anchor_without_an_anchor_is_refused():
    with pytest.raises(VPTwinError, match="needs anchor_first_frame"):
        TinyConfig(anchor_first_frame=False)
    with pytest.raises(VPTwinError, match="dyn_residual_base must be one of"):
        TinyConfig(dyn_residual_base="first")


def test_no_anchor_training_steps_from_the_previous_slot(tmp_path):
    from vptwin_rt.predictor.checkpoint import manifest_config, read_manifest
    from vptwin_rt.predictor.training import train_stage1, train_stage2

    config = micro_config(stage2_batch=1)
    episodes = synthetic_episodes(1, frames=config.horizon + 1, size=32, seeds=3)
    train_stage1(episodes, tmp_path / "s1", config, "grasp_cup", steps=1, progress=False)
    for anchor, base in ((None, "anchor"), (False, "previous")):
        train_stage2(episodes, tmp_path / str(anchor), steps=1, stage1_from=tmp_path / "s1", anchor=anchor,
                     progress=False)
        trained = manifest_config(read_manifest(tmp_path / str(anchor)))
        assert (trained.anchor_first_frame, trained.dyn_residual_base) == (anchor is None, base)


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
    loss1 = model.stage1_loss(images, g)
    assert loss1.ndim == 0 and torch.isfinite(loss1)
    assert model.decode(model.encode(images), g).shape == images.shape

    latents, actions, context, anchor = Stage2Data(episodes, model).batch(3, g)
    assert latents.shape == (3, config.horizon, 4, 8, 8)
    assert actions.shape == (3, config.horizon, 14) and actions.dtype == torch.float32
    assert context.shape == (3, config.context_slots, config.horizon, 4, 8, 8)
    assert anchor.shape == (3, 4, 8, 8)
    assert torch.isfinite(model.stage2_loss(latents, actions, context, anchor, g))
    v = model.dynamics(latents, torch.full((3, 4), 15), torch.full((3, 4), 15), actions, context, anchor)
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
    # with the true v = sqrt(abar) eps - sqrt(1 - abar) x0, a jump to s = 0 lands on x0
    v_true = a.sqrt() * eps - (1 - a).sqrt() * x0
    torch.testing.assert_close(sched.jump(x_t, v_true, t, torch.zeros_like(t)), x0, atol=1e-4, rtol=1e-4)
    assert sched.inference_schedule(3) == [(999, 666), (666, 333), (333, 0)]
    assert sched.inference_schedule(1) == [(999, 0)]


def test_noise_is_a_standard_gaussian_clipped_at_the_configured_bound():
    draws = NoiseSchedule(1000, noise_clip=1.0).noise((20000,), torch.Generator().manual_seed(0))
    assert draws.abs().max() == 1.0  # clipped, and at the configured bound (not 6, not unclipped)
    # P(|N(0,1)| > 1) = 0.3173: that share sits exactly on the bound; inside it the draws stay Gaussian
    assert abs(float((draws.abs() == 1.0).float().mean()) - 0.3173) < 0.015
    inner = draws[draws.abs() < 1.0]
    assert abs(float(inner.abs().mean()) - 0.4599) < 0.015  # E[|N| : |N| < 1] = 2(phi(0) - phi(1)) / (2 Phi(1) - 1)


class KnownDecoder(torch.nn.Module):
    """Stands in for the decoder network: its clean-frame estimate is the true frame, whatever x_t, t and z."""

    def __init__(self, decoder, frames):
        super().__init__()
        self.schedule, self.frames = decoder.schedule, frames

    def forward(self, x_t, t, s, z):
        return self.schedule.landing_v(x_t, self.frames, t, s)


@pytest.mark.parametrize("t_idx, s_idx", [(999, 666), (666, 333), (333, 0), (999, 0), (40, 7)])
def test_a_decoder_jump_lands_on_the_forward_process_x_s(t_idx, s_idx):
    model = VPTwinCore(micro_config(), with_dynamics=False)
    frames = torch.rand(3, 3, 32, 32) * 2 - 1
    eps = model.schedule.noise(frames.shape, torch.Generator().manual_seed(1))
    t, s = torch.full((3,), t_idx), torch.full((3,), s_idx)
    x_t = model.schedule.add_noise(frames, t, eps)
    landed = model.schedule.jump(x_t, model.schedule.landing_v(x_t, frames, t, s), t, s)
    torch.testing.assert_close(landed, model.schedule.add_noise(frames, s, eps), atol=1e-5, rtol=1e-5)


def test_decoding_with_an_exact_network_returns_the_frame_at_one_and_three_jumps():
    model = VPTwinCore(micro_config(), with_dynamics=False)
    frames = torch.rand(2, 3, 32, 32) * 1.8 - 0.9
    model.decoder = KnownDecoder(model.decoder, frames)
    z = torch.nn.functional.normalize(torch.randn(2, 4, 8, 8), dim=1)
    for steps in (1, 3, 5):
        torch.testing.assert_close(model.decode(z, torch.Generator().manual_seed(0), steps), frames,
                                   atol=1e-5, rtol=1e-5)


def test_decoder_runs_three_jumps_999_666_333_0(monkeypatch):
    model = VPTwinCore(micro_config(), with_dynamics=False)
    calls = []
    original = model.decoder.forward

    def spy(x_t, t, s, z):
        calls.append((int(t[0]), int(s[0])))
        return original(x_t, t, s, z)

    monkeypatch.setattr(model.decoder, "forward", spy)
    z = torch.nn.functional.normalize(torch.randn(2, 4, 8, 8), dim=1)
    model.decode(z)  # every config decodes with the paper's three jumps by default
    assert calls == [(999, 666), (666, 333), (333, 0)]


def test_stage1_trains_on_the_inference_jumps():
    model = VPTwinCore(micro_config(stage1_schedule_prob=0.5), with_dynamics=False)
    t, s = model.stage1_pairs(4000, torch.Generator().manual_seed(0))
    assert torch.all(s < t) and torch.all(s >= 0)
    pairs = {(999, 666), (666, 333), (333, 0)}
    on = torch.tensor([(int(a), int(b)) in pairs for a, b in zip(t, s, strict=True)])
    assert 0.45 < float(on.float().mean()) < 0.55  # the rest are uniform pairs, which almost never hit these
    for pair in pairs:
        assert sum((int(a), int(b)) == pair for a, b in zip(t, s, strict=True)) > 500


def _dynamics_inputs(config, length, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.nn.functional.normalize(torch.randn(b, length, 4, 8, 8, generator=g), dim=2)
    t = torch.full((b, length), 15)
    t[:, -1] = 999
    s = t.clone()
    s[:, -1] = 0
    actions = torch.randn(b, length, 14, generator=g)
    context = torch.randn(b, config.context_slots, length, 4, 8, 8, generator=g)
    anchor = torch.randn(b, 4, 8, 8, generator=g)
    return x, t, s, actions, context, anchor


def _randomised(model):
    """Zero-initialised output layers would make every comparison trivially 0 == 0."""
    torch.manual_seed(3)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.2)
    return model.eval()


@pytest.mark.parametrize("action_map", [False, True])
def test_terminal_only_up_half_equals_the_full_network(action_map):
    config = micro_config(horizon=4, context_slots=2, dyn_action_map=action_map)
    model = _randomised(VPTwinCore(config))
    inputs = _dynamics_inputs(config, 4)
    with torch.no_grad():
        shortcut = model.dynamics(*inputs)
        full = model.dynamics.all_slots(*inputs)[:, -1]
    assert shortcut.abs().mean() > 1e-2
    torch.testing.assert_close(shortcut, full, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("action_map", [False, True])
def test_a_slot_does_not_depend_on_later_slots_or_the_window_length(action_map):
    """Per-frame normalisation + causal attention: slot j's output in a long window equals the terminal output
    of the window cut after j (GroupNorm pooled over time, or non-causal attention, would break this)."""
    config = micro_config(horizon=4, context_slots=2, dyn_action_map=action_map)
    model = _randomised(VPTwinCore(config))
    x, t, s, actions, context, anchor = _dynamics_inputs(config, 4)
    t[:, 1], s[:, 1] = 999, 0  # slot 1 is the terminal slot of the 2-slot prefix
    with torch.no_grad():
        every = model.dynamics.all_slots(x, t, s, actions, context, anchor)
        cut = model.dynamics(x[:, :2], t[:, :2], s[:, :2], actions[:, :2], context[:, :, :2], anchor)
    torch.testing.assert_close(cut, every[:, 1], atol=1e-5, rtol=1e-5)
