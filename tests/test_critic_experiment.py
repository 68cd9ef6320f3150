"""The matched critic experiment: the gap scale of the proxy-real world, candidates that repeat from a fresh reset,
the critic table and its bootstrap intervals on hand-made outcomes, threshold choices that refuse test trials,
and an undecided VLM trial that does not stop the batch."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from evaluator.critic import bootstrap_over_groups, confusion_scores, roc_auc
from tests.conftest import run_cli, write_episode
from tests.runtime_nodes import OnDevice
from tests.test_device import NO_GPU, _train
from tests.test_vlm_backend import Script
from vptwin_rt.config.critic import CriticRunConfig
from vptwin_rt.critic import pool as P
from vptwin_rt.critic import protocol
from vptwin_rt.critic.report import critic_table, load_work, markdown, paired_difference
from vptwin_rt.critic.run import choose_thresholds, run_split
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.backend import OfflineBackend
from vptwin_rt.planner.derive import derive_note
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.twin.demo_logs import record_demo
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.proxy_real import NOMINAL, PHYSICAL_BOUNDS, REALITY, ProxyRealWorld
from vptwin_rt.world.record import record

SIZE = 32


# ---- the gap scale ----------------------------------------------------------------------------------------------
def test_gap_one_is_todays_distribution_and_two_doubles_every_range_around_nominal():
    assert REALITY.with_gap(1.0) is REALITY  # not a recomputed copy whose floats may differ in the last bit
    wide = REALITY.with_gap(2.0)
    assert wide.placement_error_m == pytest.approx(0.012)
    # cup mass: nominal 0.040, hidden (0.030, 0.058) -> (0.040 - 2 * 0.010, 0.040 + 2 * 0.018)
    assert wide.cup_mass == pytest.approx((0.020, 0.076))
    # drawer effort: nominal 2.0, hidden (1.2, 3.5) -> (0.4, 5.0)
    assert wide.drawer_static_effort == pytest.approx((0.4, 5.0))
    # cloth friction: nominal 1.25 (MuJoCo scale), hidden (0.5, 0.8) -> (-0.25, 0.35): clipped at the bound 0.1
    assert NOMINAL["cloth_friction"] == pytest.approx(1.25)
    assert wide.cloth_friction == pytest.approx((0.1, 0.35))
    zero = REALITY.with_gap(0.0)
    assert zero.cup_mass == (NOMINAL["cup_mass"],) * 2 and zero.placement_error_m == 0.0
    for name, (lo, hi) in PHYSICAL_BOUNDS.items():
        a, b = getattr(REALITY.with_gap(5.0), name)
        assert lo <= a <= b <= hi, name
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(VPTwinError, match="--gap"):
            REALITY.with_gap(bad)


@pytest.mark.slow  # ~20-35 s of simulation: CI runs it, the fast lane does not
def test_a_gap_of_two_draws_physics_outside_todays_ranges():
    def masses(gap):
        world = ProxyRealWorld(size=(16, 16), gap=gap)
        from vptwin_rt.world.families import make_layout

        out = []
        for seed in range(40):
            world.reset(make_layout("grasp_cup", "center"), seed=seed)
            out.append(world.true_objects[0].mass)
        world.close()
        return np.array(out)

    today, wide = masses(1.0), masses(2.0)
    lo, hi = REALITY.cup_mass
    assert ((today >= lo) & (today <= hi)).all()
    assert ((wide < lo) | (wide > hi)).any() and wide.std() > 1.5 * today.std()


@pytest.mark.slow  # ~20-35 s of simulation: CI runs it, the fast lane does not
def test_gap_one_records_the_same_bytes_as_before_and_gap_two_other_ones(tmp_path):
    default = record(["grasp_cup"], 1, tmp_path / "default", size=16, progress=False)
    assert run_cli("record", "--family", "grasp_cup", "--episodes", "1", "--size", "16", "--gap", "1",
                   "--out", str(tmp_path / "g1")).returncode == 0
    wide = record(["grasp_cup"], 1, tmp_path / "g2", size=16, progress=False, gap=2.0)
    a, b = Path(default.kept[0]), tmp_path / "g1" / Path(default.kept[0]).name
    assert a.read_bytes() == b.read_bytes()
    if wide.kept:  # a wider gap may make the scripted demonstration fail; a kept one must differ
        assert Path(wide.kept[0]).read_bytes() != a.read_bytes()
    bad = run_cli("record", "--family", "grasp_cup", "--episodes", "1", "--gap", "-1", "--out", str(tmp_path / "x"))
    assert bad.returncode == 1 and bad.stderr.strip().splitlines() == [
        "vptwin record: --gap must be a finite number >= 0, got -1.0"] and not (tmp_path / "x").exists()


# ---- the protocol -----------------------------------------------------------------------------------------------
def test_the_committed_protocol_is_what_the_code_writes_and_val_differs_from_test():
    assert protocol.load() == json.loads(json.dumps(protocol.build()))
    for family in ("grasp_cup", "open_close_drawer"):
        val, test = protocol.trials(family, "val"), protocol.trials(family, "test")
        assert len(val) == len(test) == protocol.TRIALS_PER_SPLIT
        assert not {t.seed for t in val} & {t.seed for t in test}
    grasp = lambda split: [(t.placement, t.variant) for t in protocol.trials("grasp_cup", split)]  # noqa: E731
    combos = {(p, v) for v in ("green", "blue", "green-relocate", "blue-relocate")
              for p in ("center", "left", "right", "far", "near")}
    assert grasp("val") != grasp("test") and set(grasp("val")[:20]) == set(grasp("test")[:20]) == combos
    with pytest.raises(VPTwinError, match="--split"):
        protocol.trials("grasp_cup", "train")


# ---- candidates -------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("critic-demos")
    for placement, variant, seed in (("center", "green", 2), ("left", "green", 1), ("center", "green-relocate", 3)):
        record_demo(out / f"grasp_cup-{placement}-{variant}-{seed}.mcap", "grasp_cup", placement, variant, seed=seed,
                    size=SIZE)
    return out


@pytest.fixture(scope="module")
def kin():
    return {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}


TRIAL = protocol.Trial("grasp_cup", "val", 0, 10_000, "center", "green")


def test_a_candidate_run_twice_from_a_fresh_reset_gives_the_same_outcome(demos, kin, tmp_path):
    backend = OfflineBackend(kin)
    backend.spread_scale, backend.spread_floor_m = 3.0, 3 * P.SPREAD_FLOOR_M
    note = derive_note(demos, "grasp_cup")
    setup = P.setup_trial(TRIAL, SIZE, 1.0, backend, tmp_path / "twins")
    pool = P.build_candidates(setup, backend, None, note, None, 2, 1, SIZE, tmp_path / "twins", kin, judge=False)
    assert not np.array_equal(pool[0].actions, pool[1].actions)  # distinct samples
    first = [P.run_real(setup, c, SIZE, 1.0, None, "t", {}) for c in pool]
    again = [P.run_real(setup, c, SIZE, 1.0, None, "t", {}) for c in pool]
    assert [(o.success, o.failure_mode, o.reason) for o in first] == [(o.success, o.failure_mode, o.reason)
                                                                       for o in again]
    # the judged pool holds the same plans as the calibration's unjudged one (the spread chosen on the latter)
    judged = P.build_candidates(setup, backend, load_predictor("sim-seed0"), note, None, 2, 2, SIZE, tmp_path / "tw2",
                                kin)
    assert all(np.array_equal(a.actions, b.actions) for a, b in zip(pool, judged))
    assert all(len(c.bank) == 2 and c.whole is not None and len(c.substages) == len(note.substages) for c in judged)


def test_the_bank_outcome_of_each_seed_is_the_worlds_check_on_that_seeds_track(demos, kin, tmp_path):
    from vptwin_rt.planner.twin import TwinRollouts
    from vptwin_rt.world import outcomes as OC

    note = derive_note(demos, "grasp_cup")
    backend = OfflineBackend(kin)
    setup = P.setup_trial(TRIAL, SIZE, 1.0, backend, tmp_path / "twins")
    cand = P.build_candidates(setup, backend, None, note, None, 1, 1, SIZE, tmp_path / "twins", kin, judge=False)[0]
    # an independent replay of the whole plan at once in seed 0 reaches the same verdict as the substage pieces
    twin = TwinRollouts("replay", "grasp_cup", setup.slot, "green", 1, (SIZE, SIZE), tmp_path / "tw3", setup.q0)
    roll = twin.rollout(cand.actions, render=False)
    twin.close()
    whole = OC.check_outcome("grasp_cup", "green", OC.PoseTrajectory(roll.names, roll.seed_pos[0], roll.seed_quat[0]))
    assert cand.bank == [whole.success]


# ---- the table on hand-made outcomes ----------------------------------------------------------------------------
def _rows(spec: list[tuple[str, list[tuple[bool, bool, float, int]]]]) -> list[dict]:
    """(trial, [(real success, vptwin decision, vptwin score, bank successes of 10)])."""
    rows = []
    for trial, cands in spec:
        for c, (ok, dec, score, bank) in enumerate(cands):
            row = {"trial": trial, "candidate": c, "real_success": ok, "undecided": ""}
            for name in P.CRITICS:
                row[f"decision_{name}"], row[f"score_{name}"] = True, 1.0
            row["decision_vptwin"], row["score_vptwin"] = dec, score
            row["decision_b_sim"], row["score_b_sim"] = True, 1.0
            row["decision_bank-vote"], row["score_bank-vote"] = bank >= 7, bank / 10
            row["decision_simpact"], row["score_simpact"] = ok or c == 0, 0.5
            rows.append(row)
    return rows


HAND = _rows([("t0", [(True, True, 1.0, 9), (False, False, 0.2, 8), (True, True, 1.0, 10), (False, True, 1.0, 3)]),
              ("t1", [(True, False, 0.6, 6), (False, False, 0.1, 7), (True, True, 1.0, 9), (True, True, 1.0, 10)]),
              ("t2", [(False, False, 0.3, 2), (False, False, 0.5, 1), (True, True, 1.0, 8), (False, False, 0.4, 9)])])


def test_the_critic_table_counts_and_scores_hand_made_outcomes():
    t = critic_table(HAND, resamples=200)
    v = t["vptwin"]
    assert (v["tp"], v["fp"], v["tn"], v["fn"]) == (5, 1, 5, 1)
    assert v["precision"] == pytest.approx(5 / 6) and v["recall"] == pytest.approx(5 / 6)
    assert v["accuracy"] == pytest.approx(10 / 12) and v["base_rate"] == pytest.approx(6 / 12)
    a = t["accept-all"]
    assert (a["tp"], a["fp"], a["precision"], a["recall"]) == (6, 6, 0.5, 1.0)
    bank = t["bank-vote"]  # >= 7 of 10: accepts 9, 8, 10, 7, 9, 10, 8, 9
    assert (bank["tp"], bank["fp"], bank["tn"], bank["fn"]) == (5, 3, 3, 1)
    # AUC against scipy's Mann-Whitney U
    scores = [r["score_bank-vote"] for r in HAND]
    labels = [r["real_success"] for r in HAND]
    u = mannwhitneyu([s for s, y in zip(scores, labels) if y], [s for s, y in zip(scores, labels) if not y]).statistic
    assert bank["auc"] == pytest.approx(u / 36)
    assert roc_auc(scores, labels) == pytest.approx(u / 36)
    assert roc_auc([1.0, 0.0], [True, True]) is None
    for key in ("precision", "recall", "f1", "accuracy"):
        lo, hi = v[f"{key}_ci"]
        assert lo <= v[key] <= hi
    assert confusion_scores([(False, False)])["precision"] is None  # nothing accepted: undefined, not 0


def test_the_interval_resamples_trials_not_candidates():
    # two trials, all of one succeeding and all of the other failing: a resample over trials draws 0, 1 or 2 of
    # each, so the success share's interval spans 0..1; over 20 independent candidates it would be ~0.3..0.7
    groups = [[True] * 10, [False] * 10]
    lo, hi = bootstrap_over_groups(groups, lambda items: float(np.mean(items)), resamples=400)
    assert (lo, hi) == (0.0, 1.0)
    assert bootstrap_over_groups([[1], [1]], lambda items: None) == (None, None)


def test_paired_differences_resample_the_same_trials_for_both_critics():
    d, (lo, hi) = paired_difference(HAND, "vptwin", "vptwin", "precision", resamples=200)
    assert d == 0.0 and (lo, hi) == (0.0, 0.0)  # one critic against itself: no spread at all when paired
    d, (lo, hi) = paired_difference(HAND, "vptwin", "accept-all", "precision", resamples=200)
    assert d == pytest.approx(5 / 6 - 0.5) and lo <= d <= hi


# ---- choices, hygiene and the whole chain -----------------------------------------------------------------------
def test_the_val_choices_are_the_f1_best_thresholds_on_hand_made_rows(tmp_path):
    rows = [{**r, "family": "grasp_cup", "gap": 1.0, "split": "val", "bank_seeds": 10,
             "score_b_sim": r["score_vptwin"], "score_b_vp": 1.0 - 0.1 * r["candidate"]} for r in HAND]
    (tmp_path / "val").mkdir()
    (tmp_path / "val" / "critic-x.json").write_text(json.dumps({"rows": rows}))
    chosen = choose_thresholds(tmp_path, "grasp_cup", 1.0)
    # bank vote, by hand (successes' votes 9, 10, 6, 9, 10, 8; failures' 8, 3, 7, 2, 1, 9): m = 6 accepts every
    # success and 8, 7, 9 (TP 6 FP 3 FN 0, F1 12/15 = 0.80); m = 7: 5, 3, 1 (0.71); m = 8: 5, 2, 1 (0.77);
    # m = 9: 4, 1, 2 (0.73): 6 is the best
    assert chosen["bank-vote"] == 6
    # vptwin: at its pass (1.0) TP 5 FP 1 FN 1 (F1 10/12); at 0.6 one more TP, and 1 FN less: 12/13 -> 0.6
    assert chosen["vptwin"] == pytest.approx(0.6)
    with pytest.raises(VPTwinError, match="not grasp_cup at gap 2"):
        choose_thresholds(tmp_path, "grasp_cup", 2.0)



def test_threshold_choices_refuse_test_trials(tmp_path):
    for verb in (["spread", "--demos", str(tmp_path)], ["choose"]):
        r = run_cli("critic", *verb, "--family", "grasp_cup", "--work", str(tmp_path / "w"), "--split", "test")
        assert r.returncode == 1, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "chosen on val trials only" in r.stderr
    with pytest.raises(VPTwinError, match="val trials only"):
        choose_thresholds(tmp_path, "grasp_cup", 1.0, "test")


@pytest.mark.slow
def test_a_run_on_val_chooses_m_and_the_test_run_needs_both_choices(demos, tmp_path):
    work = tmp_path / "work"
    cfg = CriticRunConfig(family="grasp_cup", gap=1.0, split="val", work=str(work), demos=str(demos), predictor=None,
                          trials=1, candidates=2, seeds=2, size=SIZE, spread=3.0)
    sim0 = load_predictor("sim-seed0")
    test = dataclasses.replace(cfg, split="test", spread=None)
    with pytest.raises(VPTwinError, match="no pool spread chosen yet"):
        run_split(test, predictor=sim0, progress=False)
    rows = run_split(cfg, predictor=sim0, progress=False)
    assert len(rows) == 2 and all(r["split"] == "val" and r["real_success"] is not None for r in rows)
    assert run_split(cfg, predictor=sim0, progress=False) == rows  # resumed: nothing runs again
    (work / "choices.json").write_text(json.dumps({"spread": {"value": 3.0}}))
    with pytest.raises(VPTwinError, match="choose bank_vote_m on val first"):
        run_split(test, predictor=sim0, progress=False)
    chosen = choose_thresholds(work, "grasp_cup", 1.0, seeds=2)
    m = chosen["bank-vote"]
    assert 1 <= m <= 2 and json.loads((work / "choices.json").read_text())["bank_vote_m"]["value"] == m
    assert set(chosen) == {"bank-vote", "b_sim", "b_vp", "vptwin"}
    with pytest.raises(VPTwinError, match="differ from the earlier run"):
        run_split(dataclasses.replace(test, seeds=3), predictor=sim0, progress=False)
    run_split(test, predictor=sim0, progress=False)
    w = load_work(work)
    assert w["m"] == m and all(r["decision_bank-vote"] is not None for r in w["rows"]["test"])
    text = markdown([w], resamples=100)
    assert "## grasp_cup, gap g = 1" in text and "- Goal: vptwin precision" in text
    r = run_cli("log", "validate", str(work / "val"))
    assert r.returncode == 0, r.stdout + r.stderr
    from replay import open_log
    from schemas import topics

    with open_log(work / "val" / "critic-grasp_cup-val-000-c0.mcap") as log:
        stills = log.records(topics.JUDGE_STILL)
        assert len(stills) == 6 * (6 + 3) + 7  # per substage 6 predicted + 3 seed-0; the whole skill's 7
        assert log.trial_outcomes()[0][1].executed_success == rows[0]["real_success"]


def test_an_undecided_vlm_trial_does_not_stop_the_batch(tmp_path, kin):
    from vptwin_rt.planner.chat import ChatConfig
    from vptwin_rt.planner.trial import run_trials
    from vptwin_rt.planner.vlm import OpenAIBackend

    server = Script([(200, "not json at all", 0)] * 8)
    try:
        backend = OpenAIBackend(ChatConfig(server.url, "test-vlm", timeout_s=5.0, retries=0, backoff_s=0), kin)
        trials = run_trials("grasp_cup", 2, tmp_path / "trials", None, "sim-only", critic=True, seeds=1, size=SIZE,
                            backend=backend, progress=False)
    finally:
        server.close()
    assert [bool(t.undecided) for t in trials] == [True, True] and not any(t.executed for t in trials)
    from replay import open_log
    from schemas import topics

    for t in trials:
        with open_log(t.path, require_meta=True) as log:
            assert "stopped" in log.meta.provenance and topics.TRIAL_OUTCOME.name not in log.channels
            assert log.message_count(topics.VLM_CALL.name) >= 1


def test_an_undecided_vlm_trial_does_not_stop_the_critic_run(tmp_path, kin, demos):
    from vptwin_rt.planner.chat import ChatConfig
    from vptwin_rt.planner.vlm import OpenAIBackend

    server = Script([(200, "no json here", 0)] * 8)
    try:
        backend = OpenAIBackend(ChatConfig(server.url, "test-vlm", timeout_s=5.0, retries=0, backoff_s=0), kin)
        cfg = CriticRunConfig(family="grasp_cup", gap=1.0, split="val", work=str(tmp_path / "w"), demos=str(demos),
                              predictor=None, trials=2, candidates=2, seeds=1, size=SIZE, spread=1.0)
        rows = run_split(cfg, backend=backend, predictor=load_predictor("sim-seed0"), progress=False)
    finally:
        server.close()
    assert len(rows) == 4 and all(r["undecided"] and r["real_success"] is None for r in rows)
    w = load_work(tmp_path / "w")
    assert "4 undecided" in markdown([w], resamples=100)
    with pytest.raises(VPTwinError, match="no judged val candidates"):
        choose_thresholds(tmp_path / "w", "grasp_cup", 1.0)


def test_the_critic_run_verb_counts_undecided_candidates_apart(tmp_path, demos, capsys):
    """Its summary once summed the real outcomes of undecided rows (None) and died after writing them."""
    from vptwin_rt.cli import main

    server = Script([(200, "no json here", 0)] * 4)
    try:
        code = main(["critic", "run", "--family", "grasp_cup", "--work", str(tmp_path / "w"), "--demos", str(demos),
                     "--trials", "1", "--candidates", "2", "--seeds", "1", "--size", str(SIZE), "--spread", "1",
                     "--reference-predictor", "--predictor", "sim-seed0", "--backend", "openai", "--base-url",
                     server.url, "--model", "test-vlm", "--vlm-retries", "0", "--vlm-timeout", "5"])
    finally:
        server.close()
    assert code == 0
    assert "1 trials, 2 candidates (2 undecided), 0 of the judged succeed" in capsys.readouterr().out


# ---- --device: the predictor b_vp judges with ----------------------------------------------------------------
@NO_GPU
def test_a_gpu_that_is_not_there_is_one_line_before_anything_is_read_or_written(tmp_path, capsys):
    from vptwin_rt.cli import main

    (tmp_path / "demos").mkdir()
    code = main(["critic", "run", "--family", "grasp_cup", "--work", str(tmp_path / "w"), "--demos",
                 str(tmp_path / "demos"), "--predictor", str(tmp_path / "no-checkpoint-yet"), "--device", "cuda"])
    err = capsys.readouterr().err
    assert code == 1 and len(err.strip().splitlines()) == 1 and "--device cuda: no CUDA device" in err, err
    assert not (tmp_path / "w").exists()


@NO_GPU
def test_auto_without_a_gpu_judges_with_the_default_runs_rows_and_logs(tmp_path, demos):
    """A learned checkpoint on `--device auto` (the CPU here): the trial's rows and every candidate's log byte for
    byte the default run's. Catches a device path that changes the predictor's numbers, and rows or logs that
    name the CPU (a CPU run's files keep the bytes they had before the option)."""
    from vptwin_rt.cli import main

    episodes = tmp_path / "episodes"
    for i in range(2):
        write_episode(episodes / f"ep{i}.mcap", n=8, seeds=2, episode_id=f"ep{i}")
    _train(episodes, tmp_path / "ckpt")
    for name, flags in (("default", ()), ("auto", ("--device", "auto"))):
        assert main(["critic", "run", "--family", "grasp_cup", "--work", str(tmp_path / name), "--demos", str(demos),
                     "--predictor", str(tmp_path / "ckpt"), "--trials", "1", "--candidates", "2", "--seeds", "1",
                     "--size", str(SIZE), "--spread", "1", *flags]) == 0
    written = sorted(p.relative_to(tmp_path / "default") for p in (tmp_path / "default" / "val").iterdir())
    assert sorted(p.suffix for p in written) == [".json", ".mcap", ".mcap"]  # the trial's rows, two candidates
    for path in written:
        assert (tmp_path / "auto" / path).read_bytes() == (tmp_path / "default" / path).read_bytes(), path
    (rows_file,) = [p for p in written if p.suffix == ".json"]
    rows = json.loads((tmp_path / "default" / rows_file).read_text())["rows"]
    assert not any("predictor_device" in r for r in rows)


def test_a_run_off_the_cpu_names_its_device_and_a_cpu_run_continues_its_work_folder(tmp_path, demos):
    """The rows and each candidate's log say where the predictor ran (as `vptwin plan` does); the device stays
    out of build.json, so a CPU run resumes a work folder a GPU run began instead of refusing its build."""
    cfg = CriticRunConfig(family="grasp_cup", gap=1.0, split="val", work=str(tmp_path / "w"), demos=str(demos),
                          predictor=None, trials=1, candidates=2, seeds=1, size=SIZE, spread=1.0)
    sim0 = load_predictor("sim-seed0")
    rows = run_split(cfg, predictor=OnDevice(sim0, "cuda:1"), progress=False)
    assert len(rows) == 2 and {r["predictor_device"] for r in rows} == {"cuda:1"}
    from replay import open_log

    for log_path in sorted((tmp_path / "w" / "val").glob("*.mcap")):
        with open_log(log_path, require_meta=True) as log:
            assert log.meta.provenance["predictor_device"] == "cuda:1"
    assert "device" not in (tmp_path / "w" / "build.json").read_text()
    assert run_split(cfg, predictor=sim0, progress=False) == rows  # resumed: the build is the same


def test_a_damaged_work_folder_gets_one_line(tmp_path):
    work = tmp_path / "w"
    (work / "val").mkdir(parents=True)
    (work / "build.json").write_text("{not json")
    r = run_cli("critic", "report", str(work), "--out", str(tmp_path / "out"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "damaged build record" in r.stderr
    (work / "build.json").write_text(json.dumps({"family": "grasp_cup", "gap": 1.0}))
    (work / "val" / "critic-x.json").write_bytes(b"\xff\xfe")
    r = run_cli("critic", "report", str(work), "--out", str(tmp_path / "out"))
    assert r.returncode == 1 and "damaged trial rows file" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out" / "report.md").exists()
