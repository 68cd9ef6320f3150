"""Training: both stages overfit a few windows, runs are deterministic under a seed, resume equals an
uninterrupted run, checkpoints round-trip to identical predictions, and bad specs fail with one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from vptwin_rt.errors import MissingWeightsError, VPTwinError
from vptwin_rt.predictor import PredictionRequest, load_predictor
from vptwin_rt.predictor.checkpoint import load_weights, state_file
from vptwin_rt.predictor.encoder import to_model_images
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.synthetic import micro_config, synthetic_episodes
from vptwin_rt.predictor.training import lr_factor, train_stage1, train_stage2, with_own_history


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes(2, frames=6, size=32, seeds=3, failures=1)


def _request(ep) -> PredictionRequest:
    seeds = np.stack([ep.conditioning[k] for k in ep.conditioning_order])
    return PredictionRequest(ep.observation[:1], ep.actions, seeds, list(ep.conditioning_order), 15.0)


def test_warmup_goes_linearly_from_1e4_of_base():
    config = micro_config(warmup_steps=10_000, warmup_start_factor=1e-4, lr_decay="none")
    assert lr_factor(0, config, 1_000_005) == pytest.approx(1e-4)
    assert lr_factor(5_000, config, 1_000_005) == pytest.approx(1e-4 + (1 - 1e-4) * 0.5)
    assert lr_factor(10_000, config, 1_000_005) == 1.0 and lr_factor(900_000, config, 1_000_005) == 1.0


def test_tiny_model_overfits_a_few_windows(tmp_path, episodes):
    """Stage 2: the loss on 3 windows falls by at least 3x from the untrained net's, which (zero-initialised
    output, residual steps) is the copy-last prediction's. Stage 1 (noisy loss: random t, s): the 3-jump
    reconstruction error of the 12 training frames falls below 60% of the untrained decoder's."""
    config = micro_config(lr=3e-3, lr_decay="none", stage1_batch=4, stage2_batch=3, short_prefix_prob=0.0,
                          own_history_prob=0.0)
    few = synthetic_episodes(3, frames=config.horizon, size=32, seeds=2)  # exactly one window each
    images = torch.cat([to_model_images(torch.from_numpy(ep.observation), 32) for ep in few])

    def reconstruction_mse() -> float:
        model = VPTwinCore(config, with_dynamics=False)
        load_weights(tmp_path, model, 1)
        with torch.no_grad():
            decoded = model.decode(model.encode(images), torch.Generator().manual_seed(0), steps=3)
        return float(((decoded - images) ** 2).mean())

    train_stage1(few, tmp_path, config, "grasp_cup", steps=1, progress=False)
    before = reconstruction_mse()
    train_stage1(few, tmp_path, config, "grasp_cup", steps=200, progress=False)
    assert reconstruction_mse() < 0.6 * before
    r2 = train_stage2(few, tmp_path, steps=150, progress=False)
    assert np.mean(r2.losses[-10:]) < np.mean(r2.losses[:10]) / 3


def test_same_seed_same_model_and_resume_matches_uninterrupted(tmp_path, episodes):
    config = micro_config()
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (a, b):
        train_stage1(episodes, d, config, "grasp_cup", steps=4, seed=7, progress=False)
        train_stage2(episodes, d, steps=6, seed=7, progress=False)
    assert (a / "stage1.safetensors").read_bytes() == (b / "stage1.safetensors").read_bytes()
    assert (a / "stage2.safetensors").read_bytes() == (b / "stage2.safetensors").read_bytes()
    train_stage1(episodes, c, config, "grasp_cup", steps=2, seed=7, progress=False)
    train_stage1(episodes, c, config, "grasp_cup", steps=4, seed=7, resume=True, progress=False)
    train_stage2(episodes, c, steps=3, seed=7, progress=False)
    train_stage2(episodes, c, steps=6, seed=7, resume=True, progress=False)
    assert (c / "stage1.safetensors").read_bytes() == (a / "stage1.safetensors").read_bytes()
    assert (c / "stage2.safetensors").read_bytes() == (a / "stage2.safetensors").read_bytes()
    state = torch.load(c / state_file(2), weights_only=True)
    assert state["step"] == 6 and "state" in state["optimizer"]
    manifest = json.loads((c / "config.json").read_text())
    assert manifest["stages"]["2"]["steps"] == 6 and manifest["context"] == "sim"
    with pytest.raises(VPTwinError, match="seed"):
        train_stage2(episodes, c, steps=8, seed=8, resume=True, progress=False)


def test_resume_with_stage1_keeps_the_stage2_run_and_refuses_before_encoding(tmp_path, episodes, monkeypatch):
    """`train --stage 2 --stage1 S --resume` (the command line of the first run plus --resume) once copied S
    over the checkpoint and dropped its Stage-2 record, so the resume failed after encoding every clip."""
    config = micro_config()
    s1, whole, parts, other = tmp_path / "s1", tmp_path / "whole", tmp_path / "parts", tmp_path / "other"
    train_stage1(episodes, s1, config, "grasp_cup", steps=2, seed=1, progress=False)
    train_stage2(episodes, whole, steps=6, stage1_from=s1, progress=False)
    train_stage2(episodes, parts, steps=3, stage1_from=s1, progress=False)
    train_stage2(episodes, parts, steps=6, stage1_from=s1, resume=True, progress=False)
    assert (parts / "stage2.safetensors").read_bytes() == (whole / "stage2.safetensors").read_bytes()
    train_stage1(episodes, other, config, "grasp_cup", steps=2, seed=2, progress=False)
    with pytest.raises(VPTwinError, match="stage-1 weights differ"):
        train_stage2(episodes, parts, steps=9, stage1_from=other, resume=True, progress=False)

    import vptwin_rt.predictor.training as training

    monkeypatch.setattr(training, "Stage2Data", lambda *a, **k: pytest.fail("encoded before refusing"))
    with pytest.raises(VPTwinError, match="training data differ"):
        train_stage2(episodes[:1], parts, steps=9, resume=True, progress=False, data_hashes={"x": "y"})
    with pytest.raises(VPTwinError, match="nothing to resume"):
        train_stage2(episodes, tmp_path / "fresh", steps=9, stage1_from=s1, resume=True, progress=False)


def test_checkpoint_round_trip_gives_identical_predictions(tmp_path, episodes):
    train_stage1(episodes, tmp_path, micro_config(), "grasp_cup", steps=2, progress=False)
    train_stage2(episodes, tmp_path, steps=2, progress=False)
    first, second = load_predictor(str(tmp_path)), load_predictor(str(tmp_path))
    assert first.uses_seeds and first.model_id.startswith("vptwin-core:grasp_cup")
    assert first.checkpoint_hash == second.checkpoint_hash and len(first.checkpoint_hash) == 64
    request = _request(episodes[0])
    out = first.predict(request)
    assert out.shape == (5, 32, 32, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, second.predict(request))
    np.testing.assert_array_equal(out, first.predict(request))  # no hidden state between calls


def test_action_only_baseline_ignores_seeds(tmp_path, episodes):
    train_stage1(episodes, tmp_path / "s1", micro_config(), "grasp_cup", steps=2, progress=False)
    train_stage2(episodes, tmp_path / "iws", steps=2, context="none", stage1_from=tmp_path / "s1", progress=False)
    baseline = load_predictor(str(tmp_path / "iws"))
    assert not baseline.uses_seeds and baseline.model_id.startswith("iws-action-only")
    request = _request(episodes[0])
    with_seeds = baseline.predict(request)
    request.seed_frames, request.seed_ids = None, None
    np.testing.assert_array_equal(with_seeds, baseline.predict(request))


def test_references_and_bad_specs(tmp_path, episodes):
    request = _request(episodes[0])
    copy = load_predictor("copy-last").predict(request)
    assert copy.shape == (5, 32, 32, 3) and (copy == request.context_frames[-1]).all()
    sim = load_predictor("sim-seed0").predict(request)  # a success episode's conditioning starts at seed 0
    np.testing.assert_array_equal(sim, request.seed_frames[0, 1:])
    fail = _request(episodes[-1])  # failure: conditioning seeds 1..3, no seed 0
    with pytest.raises(VPTwinError, match="seed 0"):
        load_predictor("sim-seed0").predict(fail)
    with pytest.raises(VPTwinError, match="unknown predictor"):
        load_predictor("no-such-thing")
    with pytest.raises(VPTwinError, match="cannot import"):
        load_predictor("no_such_module_xyz:factory")
    with pytest.raises(VPTwinError, match="config.json"):
        load_predictor(str(tmp_path))
    train_stage1(episodes, tmp_path / "only1", micro_config(), "grasp_cup", steps=1, progress=False)
    with pytest.raises(MissingWeightsError, match="stage2.safetensors"):
        load_predictor(str(tmp_path / "only1"))
    Path(tmp_path / "only1" / "stage1.safetensors").write_bytes(b"not weights")
    with pytest.raises(VPTwinError, match="unreadable weights"):
        train_stage2(episodes, tmp_path / "only1", steps=1, progress=False)
    # a bad or missing model config in config.json: one error naming that file, not a TypeError from the model
    manifest_path = tmp_path / "only1" / "config.json"
    manifest = json.loads(manifest_path.read_text())
    for bad, message in ((dict(manifest["config"], dyn_residual_base="first"), "dyn_residual_base must be"),
                         (dict(manifest["config"], horizon_frames=4), "unknown predictor config field"),
                         (None, "no usable model config")):
        manifest_path.write_text(json.dumps({**manifest, "config": bad}))
        with pytest.raises(VPTwinError, match=f"only1/config.json: .*{message}"):
            load_predictor(str(tmp_path / "only1"))


def test_own_history_replaces_only_the_slots_before_the_terminal_with_the_models_rollout():
    """Scheduled sampling: with a residual net whose step is zero, F's own rollout is copy-last, so the `own`
    slots before the terminal one must all equal the last true slot they were rolled out from; the true
    slots before them and the terminal target slot stay as they were."""
    config = micro_config(horizon=6, context_slots=0, dyn_residual=True, dyn_residual_base="previous",
                          anchor_first_frame=True)
    model = VPTwinCore(config).eval()
    torch.nn.init.zeros_(model.dynamics.out[-1].conv.weight)
    torch.nn.init.zeros_(model.dynamics.out[-1].conv.bias)
    latents = torch.randn(2, 6, 4, 8, 8)
    latents = latents / latents.norm(dim=2, keepdim=True)
    out = with_own_history(model, latents, torch.zeros(2, 6, 14), None, latents[:, 0], 3,
                           torch.Generator().manual_seed(0))
    assert out.shape == latents.shape
    torch.testing.assert_close(out[:, :2], latents[:, :2])
    torch.testing.assert_close(out[:, 2:5], latents[:, 1:2].expand(2, 3, 4, 8, 8), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[:, 5], latents[:, 5])


def test_an_interrupted_run_leaves_its_last_checkpoint_to_resume_from(tmp_path, episodes, monkeypatch):
    """What `vptwin bench` reads to go on with a training step cut short (`checkpoint.resumable_steps`): the
    steps of the last checkpoint when the run stopped before its total, none once it finished or toward another
    total; resuming from there gives the weights of a run in one go."""
    from vptwin_rt.predictor.checkpoint import resumable_steps

    config = micro_config(checkpoint_every=2)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    train_stage1(episodes, whole, config, "grasp_cup", steps=6, seed=3, progress=False)
    assert resumable_steps(whole, 1, 6) == 0  # finished
    real_loss, calls = VPTwinCore.stage1_loss, []

    def dies_at_the_fourth_step(self, *args):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real_loss(self, *args)

    monkeypatch.setattr(VPTwinCore, "stage1_loss", dies_at_the_fourth_step)
    with pytest.raises(KeyboardInterrupt):
        train_stage1(episodes, cut, config, "grasp_cup", steps=6, seed=3, progress=False)
    monkeypatch.setattr(VPTwinCore, "stage1_loss", real_loss)
    assert resumable_steps(cut, 1, 6) == 2  # the checkpoint after step 2; step 4's was never written
    assert resumable_steps(cut, 1, 8) == 0 and resumable_steps(cut, 2, 6) == 0
    assert resumable_steps(tmp_path / "nothing", 1, 6) == 0
    train_stage1(episodes, cut, config, "grasp_cup", steps=6, seed=3, resume=True, progress=False)
    assert (cut / "stage1.safetensors").read_bytes() == (whole / "stage1.safetensors").read_bytes()
    assert resumable_steps(cut, 1, 6) == 0
