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
from dataclasses import asdict, dataclass

from evaluator import schema as D
from schemas.tables import CRITIC_SCORES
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


# ---- the matched critic experiment: scores with an interval, and ROC-AUC ---------------------------------------
def roc_auc(scores: list[float], labels: list[bool]) -> float | None:
    """The probability that a random positive (label True) scores above a random negative, ties counting half
    (the Mann-Whitney U statistic over n_pos * n_neg); None without both classes."""
    pos = [s for s, y in zip(scores, labels) if y]
    neg = [s for s, y in zip(scores, labels) if not y]
    if not pos or not neg:
        return None
    wins = sum((p > n) + 0.5 * (p == n) for p in pos for n in neg)
    return wins / (len(pos) * len(neg))


def confusion_scores(pairs: list[tuple[bool, bool]]) -> dict[str, float | int | None]:
    """TP / FP / TN / FN, precision, recall, F1 and accuracy of (decision, real success) pairs (None: undefined)."""
    tp = sum(d and y for d, y in pairs)
    fp = sum(d and not y for d, y in pairs)
    tn = sum(not d and not y for d, y in pairs)
    fn = sum(not d and y for d, y in pairs)
    return {"n": len(pairs), "tp": tp, "fp": fp, "tn": tn, "fn": fn, "precision": _ratio(tp, tp + fp),
            "recall": _ratio(tp, tp + fn), "f1": _ratio(2 * tp, 2 * tp + fp + fn),
            "accuracy": _ratio(tp + tn, len(pairs)), "base_rate": _ratio(tp + fn, len(pairs))}


def bootstrap_over_groups(groups: list[list], statistic, resamples: int = 2000, seed: int = 0,
                          level: float = 0.95) -> tuple[float | None, float | None]:
    """A percentile interval of `statistic(items)` with whole groups resampled (the candidates of one trial share
    its scene and start, so trials, not candidates, are the independent units). Resamples where the statistic
    is undefined (None) are left out; (None, None) when none is defined."""
    import numpy as np

    if not groups:
        return None, None
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(resamples):
        pick = rng.integers(0, len(groups), len(groups))
        v = statistic([item for i in pick for item in groups[i]])
        if v is not None:
            values.append(v)
    if not values:
        return None, None
    tail = (1 - level) / 2 * 100
    lo, hi = np.percentile(values, [tail, 100 - tail])
    return float(lo), float(hi)


def refresh_critic_scores(con) -> None:
    """Recompute the `critic_scores` table from `critic_trials` (per planner, family and setting)."""
    con.execute("DELETE FROM critic_scores")
    groups = con.execute("SELECT planner, family, setting, list(accepted ORDER BY trial_path, trial_id), "
                         "list(executed_success ORDER BY trial_path, trial_id) FROM critic_trials "
                         "GROUP BY ALL ORDER BY ALL").fetchall()
    rows = []
    for planner, family, setting, accepted, success in groups:
        s = critic_scores(list(zip(accepted, success)))
        rows.append({"planner": planner, "family": family, "setting": setting, **asdict(s)})
    D.insert_rows(con, CRITIC_SCORES, rows)
