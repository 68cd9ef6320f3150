"""Critic agreement scores on hand-made trial sets, including the paper's real-robot table rows."""

from __future__ import annotations

import pytest

from evaluator.critic import CriticTrial, critic_scores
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


def test_bad_trial_sets_are_rejected():
    with pytest.raises(VPTwinError, match="at least one"):
        critic_scores([])
    with pytest.raises(VPTwinError, match="mix"):
        critic_scores([(None, FAIL), (ACCEPT, SUCCESS)])
    with pytest.raises(VPTwinError, match="trial 1"):
        critic_scores([(ACCEPT, SUCCESS), (ACCEPT, "yes")])
