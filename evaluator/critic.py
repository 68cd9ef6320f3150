"""Critic agreement scores of a planner, as the paper's Appendix "Critic agreement" defines them.

Each planning trial gives a pair (accepted, executed_success): did the planner's critic accept the plan, and
did the plan succeed when executed on hardware (rejected plans are executed separately, for this purpose).

    TP: accepted and succeeded     FP: accepted and failed
    TN: rejected and failed        FN: rejected and succeeded

    Precision = TP / (TP + FP)     Recall = TP / (TP + FN)     F1 = 2 TP / (2 TP + FP + FN)
    Acceptance rate = (TP + FP) / trials
    Success rate = TP / trials     (the "Success" column: only accepted plans are deployed normally)

A ratio whose denominator is zero is undefined and returned as None (the paper's "na"), never as 0:
precision with no accepted plan, recall with no successful execution, F1 when every trial is a TN.

A trial without an acceptance decision (an open-loop policy executed without verification, the paper's
pi_0.5; `TrialOutcome.no_decision`) passes accepted=None. The counts, precision, recall, F1 and the acceptance
rate are taken over the decided trials only; the success rate is over all trials (a decided trial succeeds when
accepted and successful, an undecided one when its execution succeeded). With no decided trial every critic
score is None ("na") and only the success rate is defined.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True)
class CriticTrial:
    accepted: bool | None  # None: the policy makes no acceptance decision
    executed_success: bool


@dataclass(frozen=True)
class CriticScores:
    n_trials: int
    tp: int | None  # None (like every critic score) when the policy makes no acceptance decision
    fp: int | None
    tn: int | None
    fn: int | None
    precision: float | None
    recall: float | None
    f1: float | None
    acceptance_rate: float | None  # (TP + FP) / decided trials
    success_rate: float  # over all trials
    n_decided: int  # trials with an acceptance decision (the ones the counts are over)


def critic_scores(trials: Iterable[CriticTrial | tuple[bool | None, bool]]) -> CriticScores:
    """Confusion counts and scores of (accepted, executed_success) trials (see module doc)."""
    pairs = [(t.accepted, t.executed_success) if isinstance(t, CriticTrial) else tuple(t) for t in trials]
    if not pairs:
        raise VPTwinError("critic scores need at least one planning trial")
    for index, (accepted, success) in enumerate(pairs):
        if accepted not in (True, False, None) or success not in (True, False):
            raise VPTwinError(
                f"trial {index}: expected (accepted: bool or None, executed_success: bool), got {(accepted, success)}"
            )
    n = len(pairs)
    decided = [(accepted, success) for accepted, success in pairs if accepted is not None]
    undecided_successes = sum(success for accepted, success in pairs if accepted is None)
    if not decided:
        return CriticScores(n, None, None, None, None, None, None, None, None, undecided_successes / n, 0)
    tp = sum(accepted and success for accepted, success in decided)
    fp = sum(accepted and not success for accepted, success in decided)
    tn = sum(not accepted and not success for accepted, success in decided)
    fn = sum(not accepted and success for accepted, success in decided)
    return CriticScores(
        n_trials=n,
        tp=tp,
        fp=fp,
        tn=tn,
        fn=fn,
        precision=_ratio(tp, tp + fp),
        recall=_ratio(tp, tp + fn),
        f1=_ratio(2 * tp, 2 * tp + fp + fn),
        acceptance_rate=(tp + fp) / len(decided),
        success_rate=(tp + undecided_successes) / n,
        n_decided=len(decided),
    )


def _ratio(numerator: int, denominator: int) -> float | None:
    return numerator / denominator if denominator else None
