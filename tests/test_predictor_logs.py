"""`vptwin train` reads training windows straight from typed logs written with EpisodeWriter."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from recorder import EpisodeWriter
from schemas.records import EpisodeMeta, SeedParams
from vptwin_rt.cli import main
from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor import PredictionRequest, load_predictor
from vptwin_rt.predictor.data import episodes_from_logs
from vptwin_rt.predictor.synthetic import synthetic_episode

FRAME_NS = round(1e9 / 15)


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def _write_log(path: Path, index: int, failure: bool, family: str = "grasp_cup", split: str = "train",
               seeds_count: int = 3, source: str = "") -> None:
    ep = synthetic_episode(index, frames=6, size=32, seeds=seeds_count, failure=failure)
    meta = EpisodeMeta(episode_id=f"ep{index}" + ("-rollouts" if source else ""), family=family, split=split,
                       outcome="failure" if failure else "success", width=32, height=32, source_episode=source)
    seeds = {**({0: ep.observation} if failure else {}), **ep.conditioning}
    with EpisodeWriter(path, meta) as w:
        for i in range(len(ep.actions)):
            t = 1_000_000_000 + i * FRAME_NS
            if not failure:
                w.add_frame(t, ep.observation[i])
            w.add_action(t, ep.actions[i])
            for k, clip in seeds.items():
                w.add_seed_frame(k, t, clip[i], params=SeedParams(seed=k) if i == 0 else None)


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("logs")
    _write_log(root / "ok0.mcap", 0, failure=False)
    _write_log(root / "ok1.mcap", 1, failure=False)
    _write_log(root / "fail2.mcap", 2, failure=True)
    _write_log(root / "wipe3.mcap", 3, failure=False, family="wipe_table")
    return root


def test_log_adapter_success_and_failure_conventions(logs):
    episodes, hashes = episodes_from_logs([logs], "grasp_cup", with_context=True, failmix=True)
    assert len(episodes) == 3 and len(hashes) == 3  # the wipe_table log is another family's
    by_id = {ep.episode_id: ep for ep in episodes}
    ok, fail = by_id["ep0"], by_id["ep2"]
    assert not ok.is_failure and ok.conditioning_order == [0, 1, 2]
    assert fail.is_failure and fail.conditioning_order == [1, 2, 3]  # seed 0 is the observation, never context
    reference = synthetic_episode(2, frames=6, size=32, seeds=3, failure=True)
    np.testing.assert_array_equal(fail.observation, reference.observation)
    np.testing.assert_allclose(fail.actions, reference.actions, rtol=0, atol=1e-6)
    success_only, _ = episodes_from_logs([logs], "grasp_cup", with_context=True, failmix=False)
    assert sorted(ep.episode_id for ep in success_only) == ["ep0", "ep1"]


def test_train_both_stages_from_logs_through_the_cli(logs, tmp_path, capsys):
    out = tmp_path / "run"
    common = ["--family", "grasp_cup", "--logs", str(logs), "--out", str(out), "--quiet", "--json"]
    assert main(["train", "--stage", "1", "--config", "micro", "--steps", "3", "--failmix", *common]) == 0
    stage1 = json.loads(capsys.readouterr().out)
    assert stage1["steps"] == 3 and stage1["episodes"] == 3 and stage1["failures"] == 1
    assert main(["train", "--stage", "2", "--steps", "3", "--failmix", *common]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 3
    assert main(["train", "--stage", "2", "--steps", "5", "--failmix", "--resume", *common]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 5
    manifest = json.loads((out / "config.json").read_text())
    assert manifest["config"]["image_size"] == 32  # the logs' frame side: 32 px logs are not resized
    assert set(manifest["stages"]["2"]["data"]) == {str(logs / n) for n in ("ok0.mcap", "ok1.mcap", "fail2.mcap")}
    predictor = load_predictor(str(out))
    for spec in (str(out), "copy-last"):  # catches: a TypeError traceback from the constructor on a typo
        with pytest.raises(VPTwinError, match="no option pixel_residul"):
            load_predictor(spec, pixel_residul=False)
    ep = synthetic_episode(0, frames=6, size=32, seeds=3)
    seeds = np.stack([ep.conditioning[k] for k in ep.conditioning_order])
    frames = predictor.predict(PredictionRequest(ep.observation[:2], ep.actions, seeds, [0, 1, 2], 15.0))
    assert frames.shape == (4, 32, 32, 3) and frames.dtype == np.uint8


def test_cli_user_errors_are_one_line(logs, tmp_path, capsys):
    assert main(["train", "--stage", "2", "--family", "grasp_cup", "--logs", str(logs),
                 "--out", str(tmp_path / "empty"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("vptwin train:") and "Stage-1" in err and "\n" not in err
    assert main(["train", "--stage", "1", "--family", "remove_cloth", "--logs", str(logs),
                 "--out", str(tmp_path / "x"), "--quiet"]) == 1
    assert "'remove_cloth' episode" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main(["train", "--stage", "1", "--family", "grasp_cup", "--logs", str(bad),
                 "--out", str(tmp_path / "y"), "--quiet"]) == 1
    assert "bad.mcap" in capsys.readouterr().err
    # the tiny config (128 px by itself) trains at the logs' 32 px unless told; a side that is no multiple of 16
    # is refused before anything is written
    assert main(["train", "--stage", "1", "--config", "tiny", "--steps", "1", "--family", "grasp_cup", "--logs",
                 str(logs), "--out", str(tmp_path / "t32"), "--quiet"]) == 0
    assert json.loads((tmp_path / "t32" / "config.json").read_text())["config"]["image_size"] == 32
    assert main(["train", "--stage", "1", "--config", "tiny", "--image-size", "40", "--family", "grasp_cup",
                 "--logs", str(logs), "--out", str(tmp_path / "t40"), "--quiet"]) == 1
    assert "--image-size must be a multiple of 16" in capsys.readouterr().err and not (tmp_path / "t40").exists()
    assert main(["train", "--stage", "2", "--image-size", "32", "--family", "grasp_cup", "--logs", str(logs),
                 "--out", str(tmp_path / "t32"), "--quiet"]) == 1
    assert "--image-size is for stage 1" in capsys.readouterr().err


def test_only_the_train_split_and_each_episode_once(tmp_path):
    _write_log(tmp_path / "rec0.mcap", 0, failure=False, seeds_count=0)  # the recorded episode, no seeds
    _write_log(tmp_path / "rec0.rollouts.mcap", 0, failure=False, source="ep0")  # its rollout log
    _write_log(tmp_path / "val1.mcap", 1, failure=False, split="val")
    _write_log(tmp_path / "rejected2.mcap", 2, failure=False, split="")  # VLM-filter rejected: no split
    stage1, _ = episodes_from_logs([tmp_path], "grasp_cup", with_context=False, failmix=False)
    assert [ep.episode_id for ep in stage1] == ["ep0-rollouts"]  # the seeded copy of ep0 wins, once
    stage2, _ = episodes_from_logs([tmp_path], "grasp_cup", with_context=True, failmix=False)
    assert [ep.episode_id for ep in stage2] == ["ep0-rollouts"] and stage2[0].conditioning_order == [0, 1, 2]
    val, _ = episodes_from_logs([tmp_path], "grasp_cup", with_context=True, failmix=False, split="val")
    assert [ep.episode_id for ep in val] == ["ep1"]
    every, _ = episodes_from_logs([tmp_path], "grasp_cup", with_context=False, failmix=False, split=None)
    assert sorted(ep.episode_id for ep in every) == ["ep0-rollouts", "ep1"]


def test_the_training_seeds_reach_the_database_as_columns(logs, tmp_path, capsys):
    """Stage 1 trained with seed 4 and stage 2 with seed 5 (the run named so that its name says another seed):
    the replayed predictions carry both into `predictions.train_seed` / `stage1_seed`, from the checkpoint,
    not the run name; an untrained predictor's are NULL."""
    import duckdb

    out = tmp_path / "vptwin-s9"
    common = ["--family", "grasp_cup", "--logs", str(logs / "ok0.mcap"), str(logs / "ok1.mcap"), "--out", str(out),
              "--quiet", "--json"]
    assert main(["train", "--stage", "1", "--config", "micro", "--steps", "2", "--seed", "4", *common]) == 0
    assert main(["train", "--stage", "2", "--steps", "2", "--seed", "5", *common]) == 0
    for predictor, name in ((str(out), "learned"), ("copy-last", "copy")):
        assert main(["replay", str(logs / "ok1.mcap"), "--predictor", predictor, "--name", name,
                     "--out", str(tmp_path / "pred")]) == 0
    db = tmp_path / "m.duckdb"
    assert main(["eval", str(tmp_path / "pred"), "--db", str(db), "--size", "0", "--skip-unavailable",
                 "--no-fid-fvd"]) == 0
    capsys.readouterr()
    con = duckdb.connect(str(db), read_only=True)
    rows = dict((r[0], r[1:]) for r in con.execute("SELECT name, train_seed, stage1_seed FROM predictions").fetchall())
    con.close()
    assert rows == {"learned": (5, 4), "copy": (None, None)}
