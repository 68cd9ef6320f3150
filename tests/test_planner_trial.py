"""Planning trials end to end through the CLI (one per family), their logs, and critic scores from logs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluator.critic import critic_scores
from recorder import EpisodeWriter
from replay import open_log
from replay.validate import validate
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from vptwin_rt.cli import main
from vptwin_rt.planner.trial import critic_from_logs


def _write_trial(path, accepted: bool, success: bool) -> None:
    with EpisodeWriter(path, EpisodeMeta(episode_id=path.stem, family="grasp_cup")) as w:
        w.add_step(0, frame=np.zeros((8, 8, 3), np.uint8), action=np.zeros(14))
        w.add_message(topics.TRIAL_OUTCOME, 0, m.TrialOutcome(trial_id=path.stem, planner="vptwin",
                                                              accepted=accepted, executed_success=success))


def test_critic_scores_from_logs_match_the_evaluator(tmp_path):
    pairs = [(True, True), (True, True), (True, False), (False, False), (False, True), (False, False)]
    paths = []
    for i, (acc, ok) in enumerate(pairs):
        paths.append(tmp_path / f"t{i}.mcap")
        _write_trial(paths[-1], acc, ok)
    scores = critic_from_logs(paths)
    assert scores == critic_scores(pairs)
    assert (scores.tp, scores.fp, scores.tn, scores.fn) == (2, 1, 2, 1)  # counted by hand
    assert scores.precision == pytest.approx(2 / 3) and scores.f1 == pytest.approx(4 / 6)


@pytest.mark.slow
@pytest.mark.parametrize("family,placement", [("grasp_cup", "left"), ("open_close_drawer", "center")])
def test_one_trial_through_the_cli(family, placement, tmp_path, capsys):
    from vptwin_rt.twin.demo_logs import record_demo

    out, demos = tmp_path / "trials", tmp_path / "demos"
    demos.mkdir()
    for seed in (1, 2):  # training demonstrations the motion note is derived from
        record_demo(demos / f"{family}-{seed}.mcap", family, placement, None, seed=seed, size=64)
    rc = main(["plan", "--family", family, "--trials", "1", "--out", str(out), "--placement", placement,
               "--seeds", "3", "--critic", "--json", "--demos", str(demos), "--predictor", "sim-seed0",
               "--reference-predictor"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    (trial,) = summary["logs"]
    path = out / f"{trial['trial_id']}.mcap"
    assert validate(path) == []
    with open_log(path) as log:
        plans, chunks, verdicts = (log.records(t) for t in (topics.PLAN, topics.ACTION_CHUNK, topics.VERDICT))
        (_, outcome), = log.records(topics.TRIAL_OUTCOME)
        assert len(plans) == len(chunks) == len(verdicts) >= 6  # at least one candidate per substage
        assert {v.substage for _, v in verdicts} == set(range(6))
        assert all(v.backend_id == "offline-rules/v2" for _, v in verdicts)
        assert outcome.accepted == trial["accepted"] == all(
            any(v.accepted for _, v in verdicts if v.substage == s) for s in range(6))
        # critic mode executes: the executed trajectory is the committed chunks, one per substage
        _, actions = log.actions()
        lengths: dict[int, list[int]] = {}
        for _, c in chunks:
            lengths.setdefault(c.substage, []).append(c.frames)
        assert sum(map(min, lengths.values())) <= len(actions) <= sum(map(max, lengths.values()))
        assert log.meta.outcome == ("success" if outcome.executed_success else "failure")
        assert log.meta.provenance["reconstructed_slot"] == placement
        # each verdict is followed by what its judge saw: 6 predicted stills and seed 0 at 0 / 50 / 100 %
        stills = [s.frame_id for _, s in log.records(topics.JUDGE_STILL)]
        assert len(stills) == 9 * len(verdicts) and stills[:7] == [
            "substage 0 predicted 0%", "substage 0 predicted 20%", "substage 0 predicted 40%",
            "substage 0 predicted 60%", "substage 0 predicted 80%", "substage 0 predicted 100%",
            "substage 0 seed 0 0%"]
    assert summary["critic"]["n_trials"] == 1


@pytest.mark.slow
def test_sim_only_baseline_judges_the_whole_skill_without_video(tmp_path, capsys):
    out = tmp_path / "baseline"
    assert main(["plan", "--family", "grasp_cup", "--trials", "1", "--out", str(out), "--planner", "sim-only",
                 "--placement", "center", "--json"]) == 0
    (trial,) = json.loads(capsys.readouterr().out)["logs"]
    path = out / f"{trial['trial_id']}.mcap"
    assert validate(path) == []
    with open_log(path) as log:
        verdicts = [v for _, v in log.records(topics.VERDICT)]
        assert verdicts and all(v.substage == -1 and "b_vp not judged" in v.feedback for v in verdicts)
        # SIMPACT's judge is shown its rendered seed-0 stills at 0, 20, ..., 100 % (kept in the log)
        stills = [s for _, s in log.records(topics.JUDGE_STILL)]
        assert len(stills) == 6 * len(verdicts) and stills[5].frame_id == "whole skill seed 0 100%"
        assert len(stills[0].data) == stills[0].width * stills[0].height * 3 > 0
        plans = [p for _, p in log.records(topics.PLAN)]
        first = len([p for p in plans if p.round == 0])  # ten whole-skill samples, unless one passed before
        assert first == 10 or (verdicts[-1].accepted and first == len(plans))
        assert len(plans) - first <= 3  # up to three whole-skill revisions
        assert log.meta.provenance["predictor"] == ""
        (_, outcome), = log.records(topics.TRIAL_OUTCOME)
        assert outcome.planner == "sim-only" and outcome.accepted == verdicts[-1].accepted
        executed = len(log.actions()[0]) > 1
        assert executed == outcome.accepted  # normal mode: only accepted plans run
