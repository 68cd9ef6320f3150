"""`vptwin replay`: predictors over synthetic logs -> valid prediction logs at the source timestamps."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from recorder import EpisodeWriter
from replay import open_log
from replay.runner import ReplayConfig, file_sha256, replay_logs
from replay.validate import validate
from schemas.records import EpisodeMeta, SeedParams
from tests.conftest import frame_time, run_cli, synthetic_frame, write_episode
from vptwin_rt.errors import VPTwinError

PLUGIN = textwrap.dedent('''
    import numpy as np

    class MeanOfSeeds:
        """Each future frame is the mean of the rollout clips it was given (a stand-in user model)."""
        checkpoint_hash = "plugin-hash-1"
        uses_seeds = True

        def __init__(self, bias=0):
            self.model_id = f"mean-of-seeds-b{bias}"
            self.bias = bias

        def predict(self, request):
            clips = request.seed_frames[:, request.n_context:].astype(np.float64)
            return np.clip(clips.mean(axis=0) + self.bias, 0, 255).round().astype(np.uint8)

    def make(bias=0):
        return MeanOfSeeds(bias)
''')


def _config(logs: list[Path], out: Path, predictor: str, name: str, **kw) -> ReplayConfig:
    return ReplayConfig(logs=tuple(logs), predictor=predictor, name=name, out=out, **kw)


def test_builtins_write_valid_logs_at_source_timestamps(tmp_path: Path) -> None:
    ep = write_episode(tmp_path / "ep.mcap", n=12, seeds=3)
    source_sha = file_sha256(ep)
    for spec in ("copy-last", "sim-seed0"):
        [result] = replay_logs(_config([ep], tmp_path / "pred", spec, spec), progress=False)
        assert result.status == "written" and result.n_frames == 11
        assert validate(result.out) == []
        with open_log(result.out) as log:
            t, frames = log.prediction_frames(spec)
            info = log.prediction_info(spec)
            meta = log.meta
        assert list(t) == [frame_time(i) for i in range(1, 12)]
        expected = np.stack([synthetic_frame(0 if spec == "copy-last" else i, 32, seed=0 if spec == "copy-last"
                                             else 1) for i in range(1, 12)])
        np.testing.assert_array_equal(frames, expected)
        assert (info.model_id, info.start_frame, info.source_episode, info.source_sha256) == (spec, 0, "ep",
                                                                                             source_sha)
        assert info.context_k == (0 if spec == "copy-last" else 3)
        assert meta.source_episode == "ep" and meta.provenance["source.sha256"] == source_sha
    assert file_sha256(ep) == source_sha  # the source is never rewritten


def test_resumable_and_refuses_other_settings(tmp_path: Path) -> None:
    ep = write_episode(tmp_path / "ep.mcap", n=8, seeds=2)
    config = _config([ep], tmp_path / "pred", "sim-seed0", "sim")
    [first] = replay_logs(config, progress=False)
    stamp = first.out.stat().st_mtime_ns
    [again] = replay_logs(config, progress=False)
    assert again.status == "skipped" and again.out.stat().st_mtime_ns == stamp
    with pytest.raises(VPTwinError, match="different model"):
        replay_logs(_config([ep], tmp_path / "pred", "sim-seed0", "sim", context_frames=2), progress=False)
    [replaced] = replay_logs(_config([ep], tmp_path / "pred", "sim-seed0", "sim", context_frames=2,
                                     overwrite=True), progress=False)
    assert replaced.status == "written" and replaced.n_frames == 6


def test_plugin_factory_with_bank_next_to_episode(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "my_predictor.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path / "plugins"))
    ep = write_episode(tmp_path / "ep.mcap", n=10, seeds=0, episode_id="ep7")
    bank = tmp_path / "ep.rollouts-measured-catalog.mcap"
    meta = EpisodeMeta("ep7.rollouts-measured-catalog", "grasp_cup", split="test", setting="measured-catalog",
                       source_episode="ep7")
    with EpisodeWriter(bank, meta) as w:  # a bank that does not repeat the real frames
        for i in range(10):
            for k in range(4):
                w.add_seed_frame(k, frame_time(i), synthetic_frame(i, 32, seed=k + 1),
                                 SeedParams(k, setting="measured-catalog") if i == 0 else None)
    config = _config([ep], tmp_path / "pred", "my_predictor:make", "mean", context_k=2, seed=3,
                     predictor_option=("bias=1",))
    [result] = replay_logs(config, progress=False)
    assert validate(result.out) == []
    with open_log(result.out) as log:
        _, frames = log.prediction_frames("mean")
        info = log.prediction_info("mean")
    chosen = [int(k) for k in dict(info.options)["context_seeds"].split(",")]
    assert len(chosen) == 2 and info.context_k == 2 and info.model_id == "mean-of-seeds-b1"
    clips = np.stack([[synthetic_frame(i, 32, seed=k + 1) for i in range(1, 10)] for k in chosen])
    np.testing.assert_array_equal(frames, np.clip(clips.astype(float).mean(0) + 1, 0, 255).round().astype(np.uint8))
    assert dict(info.options)["setting"] == "measured-catalog"


def test_perturbed_start_on_failure_episode(tmp_path: Path) -> None:
    path = tmp_path / "ep.failure-grasp.mcap"
    meta = EpisodeMeta("ep.failure-grasp", "grasp_cup", split="test", outcome="failure", failure_mode="grasp",
                       source_episode="ep", provenance={"failure.onset": "5"})
    with EpisodeWriter(path, meta) as w:
        for i in range(12):
            w.add_frame(frame_time(i), synthetic_frame(i))
            w.add_action(frame_time(i), np.zeros(14))
            for k in range(1, 4):
                w.add_seed_frame(k, frame_time(i), synthetic_frame(i, seed=k), SeedParams(k) if i == 0 else None)
    [result] = replay_logs(_config([path], tmp_path / "pred", "copy-last", "copy", start="perturbed"),
                           progress=False)
    with open_log(result.out) as log:
        t, frames = log.prediction_frames("copy")
        assert log.prediction_info("copy").start_frame == 5
    assert list(t) == [frame_time(i) for i in range(6, 12)]
    np.testing.assert_array_equal(frames, np.stack([synthetic_frame(5)] * 6))
    # a success episode has no onset: excluded, and sim-seed0 cannot run on failure context (seeds 1..10)
    ep = write_episode(tmp_path / "ok.mcap", n=8, seeds=2)
    with pytest.raises(VPTwinError, match="all 1 excluded"):
        replay_logs(_config([ep], tmp_path / "pred", "copy-last", "copy", start="perturbed"), progress=False)
    with pytest.raises(VPTwinError, match="seed 0"):
        replay_logs(_config([path], tmp_path / "pred", "sim-seed0", "sim"), progress=False)


def test_cli_replay_and_one_line_errors(tmp_path: Path) -> None:
    ep = write_episode(tmp_path / "ep.mcap", n=6, seeds=0)
    done = run_cli("replay", ep, "--predictor", "copy-last", "--name", "copy", "--out", tmp_path / "pred", "--json")
    assert done.returncode == 0, done.stderr
    assert '"status": "written"' in done.stdout and (tmp_path / "pred" / "ep.pred-copy.mcap").is_file()
    bad = run_cli("replay", ep, "--predictor", "sim-seed0", "--name", "sim", "--out", tmp_path / "pred")
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert "needs simulation rollouts" in bad.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "pred" / "ep.pred-sim.mcap").exists()
