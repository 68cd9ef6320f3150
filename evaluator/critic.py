"""Critic agreement scores of a planner, as the paper's Appendix "Critic agreement" defines them.

Each planning trial gives a pair (accepted, executed_success): did the planner's critic accept the plan, and
did the plan succeed when executed on hardware (rejected plans are executed separately, for this purpose).

    TP: accepted and succeeded     FP: accepted and failed
    TN: rejected and failed        FN: rejected and succeeded

    Precision = TP / (TP + FP)     Recall = TP / (TP + FN)     F1 = 2 TP / (2 TP + FP + FN)
    Acceptance rate = (TP + FP) / trials
    Success rate = TP / trials     (the "Success" column: only accepted plans are deployed normally)

A ratio whose denominator is zero is undefined and returned as None (the paper's "na"), never as 0:
precision with no accepted plan, recall with no successful execution, F1 when every trial is a TN. A policy
without an acceptance decision (the paper's pi_0.5) passes accepted=None for every trial: then only the
success rate (successes / trials) is defined; the counts and all critic scores are None.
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
    acceptance_rate: float | None
    success_rate: float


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
    decisions = {accepted is None for accepted, _ in pairs}
    if decisions == {True, False}:
        raise VPTwinError("trials mix planners with and without an acceptance decision (accepted=None)")
    n = len(pairs)
    if decisions == {True}:
        successes = sum(success for _, success in pairs)
        return CriticScores(n, None, None, None, None, None, None, None, None, successes / n)
    tp = sum(accepted and success for accepted, success in pairs)
    fp = sum(accepted and not success for accepted, success in pairs)
    tn = sum(not accepted and not success for accepted, success in pairs)
    fn = sum(not accepted and success for accepted, success in pairs)
    return CriticScores(
        n_trials=n,
        tp=tp,
        fp=fp,
        tn=tn,
        fn=fn,
        precision=_ratio(tp, tp + fp),
        recall=_ratio(tp, tp + fn),
        f1=_ratio(2 * tp, 2 * tp + fp + fn),
        acceptance_rate=(tp + fp) / n,
        success_rate=tp / n,
    )


def _ratio(numerator: int, denominator: int) -> float | None:
    return numerator / denominator if denominator else None
