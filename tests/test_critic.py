"""Critic agreement scores on hand-made trial sets, including the paper's real-robot table rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluator.critic import CriticTrial, critic_scores
from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from vptwin_rt.errors import VPTwinError

ACCEPT, REJECT = True, False
SUCCESS, FAIL = True, False


def trials(*counts: tuple[bool | None, bool, int]) -> list[CriticTrial]:
    return [CriticTrial(accepted, success) for accepted, success, n in counts for _ in range(n)]


def test_simpact_grasp_cup_row_of_the_paper():
    # 7 trials: 6 accepted (2 succeed, 4 fail), 1 rejected that fails -> 2/7, 0.33, 1.00, 0.50
    scores = critic_scores(trials((ACCEPT, SUCCESS, 2), (ACCEPT, FAIL, 4), (REJECT, FAIL, 1)))
    assert (scores.tp, scores.fp, scores.tn, scores.fn) == (2, 4, 1, 0)
    assert scores.precision == pytest.approx(1 / 3)
    assert scores.recall == 1.0 and scores.f1 == pytest.approx(0.5)
    assert scores.acceptance_rate == pytest.approx(6 / 7) and scores.success_rate == pytest.approx(2 / 7)


def test_simpact_drawer_row_of_the_paper():
    scores = critic_scores(trials((ACCEPT, SUCCESS, 2), (ACCEPT, FAIL, 1), (REJECT, FAIL, 2)))
    assert round(scores.precision, 2) == 0.67 and scores.recall == 1.0 and scores.f1 == pytest.approx(0.8)
    assert scores.success_rate == pytest.approx(2 / 5)


def test_vptwin_grasp_cup_row_of_the_paper():
    # "three of seven planning trials are accepted and executed, and all three succeed"
    scores = critic_scores(trials((ACCEPT, SUCCESS, 3), (REJECT, FAIL, 4)))
    assert scores.acceptance_rate == pytest.approx(3 / 7)
    assert (scores.precision, scores.recall, scores.f1) == (1.0, 1.0, 1.0)


def test_false_negatives_lower_recall_and_f1():
    scores = critic_scores([(ACCEPT, SUCCESS), (REJECT, SUCCESS), (REJECT, SUCCESS), (ACCEPT, FAIL), (REJECT, FAIL)])
    assert (scores.tp, scores.fp, scores.tn, scores.fn) == (1, 1, 1, 2)
    assert scores.precision == 0.5 and scores.recall == pytest.approx(1 / 3)
    assert scores.f1 == pytest.approx(2 / (2 + 1 + 2))
    assert scores.n_trials == 5 and scores.success_rate == pytest.approx(1 / 5)


def test_undefined_ratios_are_none_not_zero():
    nothing_accepted = critic_scores(trials((REJECT, SUCCESS, 1), (REJECT, FAIL, 2)))
    assert nothing_accepted.precision is None  # no accepted plan
    assert nothing_accepted.recall == 0.0 and nothing_accepted.f1 == 0.0  # one success was rejected
    assert nothing_accepted.acceptance_rate == 0.0
    all_true_negatives = critic_scores(trials((REJECT, FAIL, 3)))
    assert (all_true_negatives.precision, all_true_negatives.recall, all_true_negatives.f1) == (None, None, None)


def test_policy_without_acceptance_decision_has_only_a_success_rate():
    scores = critic_scores(trials((None, FAIL, 6), (None, SUCCESS, 1)))
    assert scores.success_rate == pytest.approx(1 / 7)
    assert scores.acceptance_rate is None and scores.precision is None and scores.f1 is None and scores.tp is None
    assert scores.n_decided == 0


def test_undecided_trials_count_for_success_only():
    # 6 decided trials (2 TP, 1 FP, 2 TN, 1 FN) and 4 open-loop trials without a decision (3 succeed)
    scores = critic_scores(trials((ACCEPT, SUCCESS, 2), (ACCEPT, FAIL, 1), (REJECT, FAIL, 2), (REJECT, SUCCESS, 1),
                                  (None, SUCCESS, 3), (None, FAIL, 1)))
    assert (scores.n_trials, scores.n_decided) == (10, 6)
    assert (scores.tp, scores.fp, scores.tn, scores.fn) == (2, 1, 2, 1)  # the decided trials alone
    assert scores.precision == pytest.approx(2 / 3) and scores.recall == pytest.approx(2 / 3)
    assert scores.f1 == pytest.approx(4 / 6) and scores.acceptance_rate == pytest.approx(3 / 6)
    assert scores.success_rate == pytest.approx((2 + 3) / 10)  # accepted successes + open-loop successes, of all
    # adding undecided trials never moves the critic scores of the decided ones
    decided_only = critic_scores(trials((ACCEPT, SUCCESS, 2), (ACCEPT, FAIL, 1), (REJECT, FAIL, 2),
                                        (REJECT, SUCCESS, 1)))
    assert (decided_only.precision, decided_only.recall, decided_only.f1) == (scores.precision, scores.recall,
                                                                            scores.f1)


def _trial_log(path: Path, planner: str, outcomes: list[tuple[bool | None, bool]]) -> Path:
    with EpisodeWriter(path, EpisodeMeta(path.stem, "grasp_cup", setting="vlm-authored")) as w:
        w.add_step(0, frame=np.zeros((8, 8, 3), np.uint8), action=np.zeros(14))
        for i, (accepted, success) in enumerate(outcomes):
            w.add_message(topics.TRIAL_OUTCOME, 1 + i, m.TrialOutcome(
                trial_id=f"{planner}-{i}", planner=planner, accepted=bool(accepted), no_decision=accepted is None,
                executed_success=success))
    return path


def test_no_decision_trials_from_logs_to_the_critic_table(tmp_path: Path, monkeypatch):
    """TrialOutcome.no_decision survives the log, `plan --critic`'s reader and `vptwin eval`; the paper-style
    table shows "na" for a policy without decisions and its success over all trials."""
    import duckdb

    import evaluator.eval as E
    from evaluator.metrics import WeightsConfig
    from evaluator.paper_tables import critic_table, wilson_interval
    from vptwin_rt.planner.trial import critic_from_logs

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    pi05 = [(None, SUCCESS), (None, FAIL), (None, FAIL), (None, SUCCESS)]  # 2 of 4 succeed, no decision
    ours = [(ACCEPT, SUCCESS), (ACCEPT, FAIL), (REJECT, FAIL), (None, FAIL)]  # a mixed log: 3 decided
    logs = [_trial_log(tmp_path / "pi05.mcap", "pi05", pi05), _trial_log(tmp_path / "ours.mcap", "ours", ours)]
    from_logs = critic_from_logs([logs[0]])
    assert from_logs == critic_scores(pi05) and from_logs.n_decided == 0 and from_logs.success_rate == 0.5
    mixed = critic_from_logs([logs[1]])
    assert (mixed.tp, mixed.fp, mixed.tn, mixed.fn, mixed.n_decided) == (1, 1, 1, 0, 3)
    assert mixed.precision == 0.5 and mixed.success_rate == pytest.approx(1 / 4)
    db = tmp_path / "m.duckdb"
    E.evaluate(logs, E.EvalConfig(db=db, weights=WeightsConfig(weights_dir=tmp_path), skip_unavailable=True, size=0,
                                  progress=False))
    con = duckdb.connect(str(db), read_only=True)
    accepted = con.execute("SELECT accepted FROM critic_trials WHERE planner = 'pi05'").fetchall()
    rows = {r[0]: r[1:] for r in con.execute(
        'SELECT planner, n_trials, n_decided, tp, "precision", recall, f1, acceptance_rate, success_rate '
        "FROM critic_scores").fetchall()}
    table = critic_table(con)
    con.close()
    assert accepted == [(None,)] * 4  # NULL in SQL: no decision, not a rejection
    assert rows["pi05"] == (4, 0, None, None, None, None, None, 0.5)
    assert rows["ours"][:3] == (4, 3, 1) and rows["ours"][7] == pytest.approx(1 / 4)
    assert "| pi05 | **2/4** | na | na | na |" in table  # the better success rate is bold
    assert "| ours | 1/4 | 0.50 | 1.00 | 0.67 |" in table
    counts = {line.split(" | ")[0]: line for line in table if line.endswith(" |") and line.count(" | ") == 10}
    # trials, decided, TP FP TN FN; precision with its Wilson interval (1 of 2 accepted succeed); the base rate of
    # the decided trials (1 success of 3), which is accept-all's precision, and accept-all's F1 = 2b / (1 + b)
    lo, hi = wilson_interval(1, 2)
    assert counts["| ours"].split(" | ")[2:] == ["4", "3", "1", "1", "1", "0", f"0.50 [{lo:.2f}, {hi:.2f}]", "0.33",
                                                 "0.50 |"]
    assert counts["| pi05"].split(" | ")[2:] == ["4", "0", "—", "—", "—", "—", "—", "—", "— |"]  # no decision
    # a planner that accepted nothing: precision undefined beside its base rate (the quick demo's sim-only drawer)
    con = duckdb.connect(str(db))
    con.execute("UPDATE critic_scores SET tp = 0, fp = 0, tn = 2, fn = 1 WHERE planner = 'ours'")
    rejecting = critic_table(con)
    con.close()
    assert any(line.startswith("| ours |") and line.endswith("| na | 0.33 | 0.50 |") for line in rejecting)


def test_the_wilson_interval_matches_its_closed_form_values():
    from evaluator.paper_tables import wilson_interval

    # the textbook values (Wilson 1927; e.g. Newcombe 1998, Table I): 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634]
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)


def test_logs_written_before_no_decision_read_as_decided(tmp_path: Path):
    """An older log's TrialOutcome has no `no_decision` field: it decoded as false, the trial counts as decided."""
    old = m.TrialOutcome(trial_id="t", planner="p", accepted=False, executed_success=False)
    assert m.TrialOutcome.FromString(old.SerializeToString()).no_decision is False
    names = [f.name for f in m.TrialOutcome.DESCRIPTOR.fields]
    assert names[:7] == ["timestamp", "trial_id", "planner", "accepted", "executed_success", "rounds",
                         "failure_mode"]  # field numbers 1..7 unchanged (append-only)
    assert m.TrialOutcome.DESCRIPTOR.fields_by_name["no_decision"].number == 8


def test_bad_trial_sets_are_rejected():
    with pytest.raises(VPTwinError, match="at least one"):
        critic_scores([])
    with pytest.raises(VPTwinError, match="trial 1"):
        critic_scores([(ACCEPT, SUCCESS), (ACCEPT, "yes")])
