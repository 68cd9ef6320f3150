"""Autoregressive inference mechanics, checked by instrumenting the dynamics step, and context controls."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.context import choose_context, conditioning_seeds, cycle_slots
from vptwin_rt.predictor.inference import rollout_latents
from vptwin_rt.predictor.interface import PredictionRequest
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.predictors import LearnedPredictor
from vptwin_rt.predictor.synthetic import micro_config


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


class RecordingStep:
    """Stands in for VPTwinCore.dynamics_window: records its inputs, returns a recognisable new window."""

    def __init__(self):
        self.calls = []

    def __call__(self, window, t, s, actions, context, anchor):
        self.calls.append(dict(window=window.clone(), t=t.clone(), s=s.clone(), actions=actions.clone(),
                               context=None if context is None else context.clone()))
        out = window.clone()
        out[:, :-1] = out[:, :-1] * 2.0  # "rewritten" history (renormalisation undoes the scale)
        out[:, :-1, 0] += 1.0  # ... and this shift survives it
        out[:, -1] = torch.full_like(out[:, -1], 0.5)
        return out


def _unit(x):
    return x / (x.norm(dim=2, keepdim=True) + 1e-8)


def test_window_mechanics_prefix_growth_noise_indices_rewriting_alignment():
    config = micro_config(horizon=4, context_slots=2, noise_clip=0.5)
    model = VPTwinCore(config)
    observed = _unit(torch.randn(1, 1, 4, 8, 8))
    total = 8
    actions = torch.arange(total, dtype=torch.float32)[None, :, None].expand(1, total, 14).contiguous()
    context = torch.arange(total, dtype=torch.float32)[None, None, :, None, None, None].expand(
        1, 2, total, 4, 8, 8).contiguous()
    step = RecordingStep()
    out = rollout_latents(model, observed, actions, context, total - 1, torch.Generator().manual_seed(0), step)
    assert out.shape == (1, total - 1, 4, 8, 8)

    lengths = [c["window"].shape[1] for c in step.calls]
    assert lengths == [2, 3, 4, 4, 4, 4, 4]  # one encoded frame, no padding, prefix grows to H then slides
    torch.testing.assert_close(step.calls[0]["window"][:, 0], observed[:, 0])
    for i, call in enumerate(step.calls):
        length = call["window"].shape[1]
        frame = i + 1  # frame index of the new slot
        assert call["t"].tolist() == [[15] * (length - 1) + [999]]
        assert call["s"].tolist() == [[15] * (length - 1) + [0]]
        fresh = call["window"][:, -1]
        assert fresh.abs().max() <= 0.5 + 1e-7 and (fresh.abs() == 0.5).any()  # clipped Gaussian
        assert fresh.std() > 0.2
        first = frame - length + 1
        assert call["actions"][0, :, 0].tolist() == list(range(first, frame + 1))
        assert call["context"][0, 0, :, 0, 0, 0].tolist() == list(range(first, frame + 1))
        if i:  # the previous step's rewritten, renormalised window is carried (minus a dropped slot)
            previous = step.calls[i - 1]
            expected = _unit(RecordingStep()(previous["window"], previous["t"], previous["s"],
                                             previous["actions"], previous["context"], None))
            keep = length - 1
            torch.testing.assert_close(call["window"][:, :-1], expected[:, -keep:])
    torch.testing.assert_close(out, _unit(torch.full((1, total - 1, 4, 8, 8), 0.5)))


def test_residual_dynamics_with_a_zero_step_predicts_the_last_observed_latent():
    """dyn_residual: F gives the step from the previous slot; a net whose step is zero must roll out copy-last
    (from the observed latent, not from the fresh noise in the terminal slot)."""
    config = micro_config(horizon=4, context_slots=0, dyn_residual=True, dyn_residual_base="previous",
                          anchor_first_frame=False)
    model = VPTwinCore(config).eval()
    torch.nn.init.zeros_(model.dynamics.out[-1].conv.weight)
    torch.nn.init.zeros_(model.dynamics.out[-1].conv.bias)
    observed = _unit(torch.randn(1, 2, 4, 8, 8))
    out = rollout_latents(model, observed, torch.zeros(1, 7, 14), None, 5, torch.Generator().manual_seed(1))
    torch.testing.assert_close(out, observed[:, -1:].expand_as(out), atol=1e-5, rtol=1e-5)


def test_anchor_residual_dynamics_with_a_zero_step_predict_the_first_latent_whatever_the_history():
    """dyn_residual_base "anchor" (the tiny default): the step is taken from the episode's first latent, so a
    net whose step is zero rolls out copy-first — not the last observed slot, where the arm may stand."""
    config = micro_config(horizon=4, context_slots=0, dyn_residual=True, dyn_residual_base="anchor",
                          anchor_first_frame=True)
    model = VPTwinCore(config).eval()
    torch.nn.init.zeros_(model.dynamics.out[-1].conv.weight)
    torch.nn.init.zeros_(model.dynamics.out[-1].conv.bias)
    observed, anchor = _unit(torch.randn(1, 2, 4, 8, 8)), _unit(torch.randn(1, 1, 4, 8, 8))[:, 0]
    out = rollout_latents(model, observed, torch.zeros(1, 7, 14), None, 5, torch.Generator().manual_seed(1),
                          anchor=anchor)
    torch.testing.assert_close(out, anchor[:, None].expand_as(out), atol=1e-5, rtol=1e-5)


def test_an_explicit_anchor_replaces_the_first_observed_latent():
    """Training rolls out from mid-episode windows: the anchor must be the episode's first latent it is given,
    not the window's first slot; without anchor_first_frame no anchor reaches F at all."""
    seen = []

    def step(window, t, s, actions, context, anchor):
        seen.append(anchor)
        return window

    observed, anchor = _unit(torch.randn(1, 2, 4, 8, 8)), _unit(torch.randn(1, 4, 8, 8))
    for flag, expected in ((True, anchor), (False, None)):
        seen.clear()
        model = VPTwinCore(micro_config(horizon=4, context_slots=0, anchor_first_frame=flag,
                                             dyn_residual_base="anchor" if flag else "previous"))
        rollout_latents(model, observed, torch.zeros(1, 4, 14), None, 2, torch.Generator().manual_seed(0), step,
                        anchor=anchor)
        assert len(seen) == 2
        for got in seen:
            if expected is None:
                assert got is None
            else:
                torch.testing.assert_close(got, expected)


def test_the_stabilization_level_option_tags_every_history_slot(monkeypatch):
    """The inference option must reach the window's history tags (an option that is parsed but not passed on
    would leave 15 there), only the history's: the new slot still jumps 999 -> 0. Outside the history noise
    Stage 2 trained on (1..history_noise_max) it is refused."""
    model = VPTwinCore(micro_config(horizon=4, context_slots=0)).eval()
    step = RecordingStep()
    rollout_latents(model, _unit(torch.randn(1, 1, 4, 8, 8)), torch.zeros(1, 6, 14), None, 5,
                    torch.Generator().manual_seed(0), step, history_level=60)
    for call in step.calls:
        length = call["t"].shape[1]
        assert call["t"].tolist() == [[60] * (length - 1) + [999]]
        assert call["s"].tolist() == [[60] * (length - 1) + [0]]
    seen = []
    monkeypatch.setattr("vptwin_rt.predictor.predictors.rollout_latents",
                        lambda *args, anchor=None, history_level=None: seen.append(history_level) or _unit(
                            torch.randn(1, args[4], 4, 8, 8)))
    request = PredictionRequest(np.zeros((1, 32, 32, 3), np.uint8), np.zeros((3, 14), np.float32), None, None, 15.0)
    LearnedPredictor(model, "m", "h", stabilization_level=60).predict(request)
    LearnedPredictor(model, "m", "h").predict(request)
    assert seen == [60, None]
    for bad in (0, model.config.history_noise_max + 1):
        with pytest.raises(VPTwinError, match="stabilization_level"):
            LearnedPredictor(model, "m", "h", stabilization_level=bad)


def test_the_requests_anchor_frame_is_the_anchor_the_model_sees(monkeypatch):
    """A planner's later substage starts from a frame with the arm in it; the anchor must be the episode's first
    frame it passes (the model was trained with that one), encoded, not the context's first frame. Fails if the
    predictor ignores `anchor_frame` or encodes the wrong frame; a mis-shaped anchor is refused by name."""
    model = VPTwinCore(micro_config(horizon=4, context_slots=0)).eval()
    seen = []

    def fake(model, observed, actions, context, n_future, generator, anchor=None, history_level=None):
        seen.append(anchor)
        return _unit(torch.randn(1, n_future, 4, 8, 8))

    monkeypatch.setattr("vptwin_rt.predictor.predictors.rollout_latents", fake)
    rng = np.random.default_rng(0)
    context, first = (rng.integers(0, 256, shape, dtype=np.uint8) for shape in ((1, 32, 32, 3), (32, 32, 3)))
    predictor = LearnedPredictor(model, "m", "h")
    predictor.predict(PredictionRequest(context, np.zeros((3, 14), np.float32), None, None, 15.0, anchor_frame=first))
    predictor.predict(PredictionRequest(context, np.zeros((3, 14), np.float32), None, None, 15.0))
    expected = model.encode(torch.from_numpy(first[None]).permute(0, 3, 1, 2).float() / 127.5 - 1)
    torch.testing.assert_close(seen[0], expected)
    assert seen[1] is None  # rollout_latents then anchors on the first context frame
    with pytest.raises(VPTwinError, match="anchor_frame"):
        predictor.predict(PredictionRequest(context, np.zeros((3, 14), np.float32), None, None, 15.0,
                                            anchor_frame=first[:16]))


def test_cycle_slots_and_context_choice():
    assert cycle_slots([0, 1, 2], 10) == [0, 1, 2, 0, 1, 2, 0, 1, 2, 0]
    assert cycle_slots([4], 3) == [4, 4, 4]
    assert cycle_slots([], 10) == [None] * 10  # k = 0: zero context
    assert conditioning_seeds(list(range(10)), is_failure=False) == list(range(10))
    assert conditioning_seeds(list(range(11)), is_failure=True) == list(range(1, 11))
    assert conditioning_seeds([0, 1, 2], is_failure=True) == [1, 2]  # fewer seeds: the rest are cycled
    with pytest.raises(VPTwinError):
        conditioning_seeds([0], is_failure=True)
    seeds = list(range(10))
    picked = choose_context(seeds, k=3, eval_seed=1)
    assert len(set(picked)) == 3 and picked == sorted(picked)
    assert choose_context(seeds, k=3, eval_seed=1) == picked  # reproducible per evaluation seed
    assert {tuple(choose_context(seeds, k=3, eval_seed=e)) for e in range(5)} != {tuple(picked)}
    assert choose_context(seeds, k=0) == []
    assert choose_context(seeds, only=[0, 1, 2]) == [0, 1, 2]  # "10 -> 3"
    # fail-context: the k lowest-index failed rollouts, whatever the evaluation seed (Appendix, fail-dest)
    for eval_seed in range(5):
        assert choose_context(seeds, k=2, only=[9, 3, 7], eval_seed=eval_seed) == [3, 7]
    assert cycle_slots(choose_context(seeds, k=1, only=[8, 5]), 10) == [5] * 10
    with pytest.raises(VPTwinError):
        choose_context(seeds, k=11)
    with pytest.raises(VPTwinError):
        choose_context([0, 1], only=[5])


def test_predictor_shows_exactly_the_seed_clips_it_is_given_cycled_and_zeros_for_none(monkeypatch):
    """The runner chooses the context; the predictor cycles the clips it is handed over its slots, in their order
    (catches a predictor that draws its own subset, reorders the clips or fills empty context with anything but
    zeros)."""
    config = micro_config(horizon=4, context_slots=10)
    model = VPTwinCore(config).eval()
    seen = {}

    def fake_rollout(model, observed, actions, context, n_future, generator, anchor=None, history_level=None):
        seen["context"] = context
        return _unit(torch.randn(1, n_future, 4, 8, 8))

    monkeypatch.setattr("vptwin_rt.predictor.predictors.rollout_latents", fake_rollout)
    rng = np.random.default_rng(0)
    total = 6
    seed_frames = np.stack([np.full((total, 32, 32, 3), 20 * k, np.uint8) for k in range(5)])
    seed_frames += rng.integers(0, 5, seed_frames.shape, dtype=np.uint8)
    chosen = choose_context([0, 1, 2, 3, 4], 2, 3)  # what the runner would hand over for k = 2, seed 3
    request = PredictionRequest(seed_frames[0, :1].copy(), np.zeros((total, 14), np.float32), seed_frames[chosen],
                                chosen, 15.0)
    predictor = LearnedPredictor(model, "m", "h")
    frames = predictor.predict(request)
    assert frames.shape == (total - 1, 32, 32, 3) and frames.dtype == np.uint8
    ctx = seen["context"][0]
    assert ctx.shape == (10, total, 4, 8, 8)
    for slot in range(10):
        seed = chosen[slot % 2]
        expected = model.encode(torch.from_numpy(seed_frames[seed]).permute(0, 3, 1, 2).float() / 127.5 - 1)
        torch.testing.assert_close(ctx[slot], expected)
    empty = PredictionRequest(request.context_frames, request.actions, seed_frames[:0], [], 15.0)
    predictor.predict(empty)
    assert torch.count_nonzero(seen["context"]) == 0
    with pytest.raises(VPTwinError, match="seed_frames"):
        predictor.predict(PredictionRequest(request.context_frames, request.actions, None, None, 15.0))


def test_pixel_residual_shows_what_the_model_keeps_still_exactly_as_last_observed(monkeypatch):
    """A model that predicts "nothing moves" (every future latent = the last observed one) must give back the
    last observed frame itself with pixel_residual, not the decoder's redrawing of it. Fails if the reference
    is the wrong frame (the first of two observed), if D(z) and D(reference) start from different noise, or if
    the composition is skipped."""
    model = VPTwinCore(micro_config(horizon=4, context_slots=0)).eval()

    def redraw(z, generator=None, steps=None, noise=None):  # a decoder whose error depends on its noise start
        start = torch.randn((len(z), 3, 32, 32), generator=generator) if noise is None else noise.expand(
            len(z), -1, -1, -1)
        return (torch.nn.functional.interpolate(z[:, :3], size=32) + 0.3 * start).clamp(-1, 1)

    model.decode = redraw
    observed = np.stack([np.full((32, 32, 3), 30, np.uint8), np.full((32, 32, 3), 220, np.uint8)])
    observed[1, 8:24, 8:24] = (200, 20, 20)

    def still(model, observed_latents, actions, context, n_future, generator, anchor=None, history_level=None):
        return observed_latents[:, -1:].expand(1, n_future, *observed_latents.shape[2:])

    monkeypatch.setattr("vptwin_rt.predictor.predictors.rollout_latents", still)
    request = PredictionRequest(observed, np.zeros((6, 14), np.float32), None, None, 15.0)
    frames = LearnedPredictor(model, "m", "h").predict(request)
    assert frames.shape == (4, 32, 32, 3)
    assert np.abs(frames.astype(int) - observed[-1]).max() <= 1  # rounding of a ~1e-7 change at most
    decoded = LearnedPredictor(model, "m", "h", pixel_residual=False).predict(request)
    assert np.abs(decoded.astype(int) - observed[-1]).mean() > 10  # the decoder's redrawing
    with pytest.raises(VPTwinError, match="pixel_residual"):
        LearnedPredictor(model, "m", "h", pixel_residual="no")


@pytest.mark.parametrize("overrides", [
    dict(context_slots=2, anchor_first_frame=True, dyn_residual_base="anchor", dyn_stem_temporal_attn=True),
    dict(context_slots=0, anchor_first_frame=False, dyn_residual_base="previous", dyn_infer_steps=2,
         dyn_temporal_attn_levels=(0, 1, 2)),
])
def test_the_cached_rollout_equals_running_the_whole_window_every_step(overrides):
    """While the window grows, rollout_latents runs only the new slots through F against the cached keys and
    values of the history (DynamicsNet.extend). Every weight is drawn at random (the zero-initialised output
    projections would hide the attention), so a wrong rotary offset, mask or commit of the cached path changes
    the frames; the rollout runs past the horizon, where the window slides and every slot is recomputed."""
    config = micro_config(horizon=5, image_size=32, dyn_mults=(1, 2, 2), dyn_downsample=True,
                          dyn_spatial_attn_levels=(2,), **overrides)
    torch.manual_seed(0)
    model = VPTwinCore(config).eval()
    with torch.no_grad():
        for p in model.dynamics.parameters():
            p.normal_(0.0, 0.2)
    b, n, total = 2, 3, 9
    observed = _unit(torch.randn(b, n, 4, 8, 8))
    actions = torch.randn(b, total, 14)
    context = torch.randn(b, 2, total, 4, 8, 8) if config.context_slots else None
    anchor = _unit(torch.randn(b, 4, 8, 8))
    cached = rollout_latents(model, observed, actions, context, total - n, torch.Generator().manual_seed(3),
                             anchor=anchor)
    whole = rollout_latents(model, observed, actions, context, total - n, torch.Generator().manual_seed(3),
                            model.dynamics_window, anchor=anchor)
    assert whole[:, 0].std() > 0.1 and (whole[:, 1:] - whole[:, :-1]).abs().max() > 0.1  # frames that differ
    torch.testing.assert_close(cached, whole, atol=2e-5, rtol=1e-4)
