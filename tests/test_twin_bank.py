"""The rollout bank and failure synthesis end to end on recorded proxy-real demonstrations."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from replay import open_log  # noqa: E402
from vptwin_rt.cli import main  # noqa: E402
from vptwin_rt.twin import bank, synth  # noqa: E402
from vptwin_rt.twin.demo_logs import record_demo  # noqa: E402
from vptwin_rt.world.outcomes import PoseTrajectory, check_outcome  # noqa: E402

SIZE = 32


@pytest.fixture(scope="module")
def grasp_log(tmp_path_factory):
    return record_demo(tmp_path_factory.mktemp("bank") / "grasp-near.mcap", "grasp_cup", "near", seed=3, size=SIZE)


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["measured-catalog", "vlm-authored"])
def test_bank_seeds_are_aligned_distinct_and_recorded(grasp_log, setting, capsys):
    assert main(["rollouts", str(grasp_log), "--setting", setting, "--workers", "2", "--overwrite"]) == 0
    out = bank.bank_path(grasp_log, setting)
    with open_log(grasp_log) as src:
        t_real, _ = src.frames()
        src_bytes = grasp_log.stat().st_size
    with open_log(out) as log:
        assert log.seed_ids() == list(range(10))
        clips = []
        for k in range(10):
            t, frames = log.seed_frames(k)
            np.testing.assert_array_equal(t, t_real)  # exactly the real frames' timestamps
            clips.append(frames.astype(np.int16))
            params = log.seed_params(k)
            assert params.seed == k and params.setting == setting and len(params.twin_usd) == 64
            assert (params.perturbation_mm == 0) == (k == 0)
        for a in range(10):
            for b in range(a + 1, 10):
                assert np.abs(clips[a] - clips[b]).sum() > 0, (a, b)
        meta = log.meta
        assert meta.source_episode == "grasp-near" and meta.setting == setting
        assert meta.provenance["filter.accepted"] in ("true", "false")
        assert "filter.at_75pct" in meta.provenance  # grasp inspects the denser mid-timeline
        usd = [n for n in log.attachments() if n.endswith(".usda")]
        assert len(usd) == 10
        windows = list(log.windows(8, stride=40))
        assert windows and windows[0].seed_frames.shape[:2] == (10, 8)
    assert grasp_log.stat().st_size == src_bytes  # the source log is never rewritten
    capsys.readouterr()
    assert main(["rollouts", str(grasp_log), "--setting", setting, "--json"]) == 0  # re-run: skipped
    assert '"skipped": true' in capsys.readouterr().out


@pytest.mark.slow
def test_seed0_of_real_successes_passes_the_filter(tmp_path):
    cases = [("grasp_cup", p) for p in ("center", "left", "right", "far", "near")]
    cases += [("open_close_drawer", "center"), ("place_cube_drawer", "left"), ("place_cube_drawer", "right")]
    logs = [record_demo(tmp_path / f"{f}-{p}.mcap", f, p, seed=i, size=SIZE) for i, (f, p) in enumerate(cases)]
    successes = [p for p in logs if open_log(p).meta.outcome == "success"]
    results = bank.build_banks(successes, "measured-catalog", seeds=1, workers=2, progress=False)
    accepted = sum(bool(r.accepted) for r in results)
    print(f"seed-0 filter: {accepted}/{len(results)} real successes accepted")
    assert len(successes) >= 6 and accepted >= 0.75 * len(results)


@pytest.mark.slow
def test_synthesized_failures_fail_by_outcome(tmp_path, grasp_log):
    drawer = record_demo(tmp_path / "drawer.mcap", "open_close_drawer", "center", seed=5, size=SIZE)
    results = synth.synthesize([grasp_log, drawer], tmp_path / "fail", setting="measured-catalog", workers=2,
                               progress=False)
    made = {r.mode: r for r in results if r.path}
    assert set(made) == {"grasp", "never_open", "fail_close"}, results
    for mode, r in made.items():
        with open_log(r.path) as log:
            meta = log.meta
            assert meta.outcome == "failure" and meta.failure_mode == mode
            assert log.seed_ids() == list(range(1, 11))  # seeds 1..10 condition; seed 0 is the camera channel
            _, names, pos, quat = log.object_poses()
            family = meta.family
            frames = log.frames()[1]
        # the camera shows the failure: a frame after the recorded onset differs visibly from the onset frame
        onset = int(meta.provenance["failure.onset"])
        after = ((frames[onset + 1 :].astype(float) - frames[onset]) ** 2).mean(axis=(1, 2, 3))
        assert after.max() >= 20, (mode, after.max())
        # independent re-check from the logged seed-0 trajectory (the writer's label is not trusted)
        outcome = check_outcome(family, meta.variant, PoseTrajectory(names, pos, quat))
        assert not outcome.success
        assert synth.label_of(family, outcome.success, outcome.failure_mode) == mode
