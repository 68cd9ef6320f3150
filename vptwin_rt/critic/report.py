"""The critic experiment's tables, CSV and plot, from one or more work folders (one family at one gap each).

Per family, gap and split, for every critic: TP / FP / TN / FN over its decided candidates, precision, recall,
F1, accuracy and the pool's base rate, each with a 95 % interval bootstrapped over trials (a trial's candidates
share its scene), and ROC-AUC of its score. The goal lines compare VPTwin with SIMPACT's critic and the bank
vote by paired bootstrap (the same resampled trials for both): "above" means the interval of the difference
lies above zero.
"""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from pathlib import Path

import numpy as np

from evaluator.critic import bootstrap_over_groups, confusion_scores, roc_auc
from vptwin_rt.critic import protocol
from vptwin_rt.critic.pool import CRITICS
from vptwin_rt.critic.run import TUNED, read_choices, read_json, read_rows
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text

GOAL_PRECISION, GOAL_RECALL = 0.95, 0.8
# every critic's own decision, then the graded ones at the score threshold chosen on val
ALL_CRITICS: tuple[str, ...] = (*CRITICS, *(f"{c}@val" for c in TUNED))
SCORED = ("precision", "recall", "f1", "accuracy")


def load_work(work: Path) -> dict:
    """build, choices and rows (bank-vote decisions filled with the val-chosen m) of one work folder."""
    build_path = work / "build.json"
    if not build_path.is_file():
        raise VPTwinError(f"{work}: not a critic work folder (no build.json; vptwin critic run writes one)")
    build = read_json(build_path, "build record")
    choices = read_choices(work)
    m = choices.get("bank_vote_m", {}).get("value")
    tuned = {c: v["value"] for c, v in choices.get("score_thresholds", {}).get("critics", {}).items()}
    rows = {split: read_rows(work, split) for split in protocol.SPLITS}
    for split_rows in rows.values():
        for r in split_rows:
            score = r["score_bank-vote"]
            r["decision_bank-vote"] = None if m is None or score is None or r["undecided"] else \
                bool(round(score * r["bank_seeds"]) >= m)
            for critic in TUNED:
                t, score = tuned.get(critic), r[f"score_{critic}"]
                r[f"decision_{critic}@val"] = None if t is None or score is None else bool(score >= t - 1e-9)
                r[f"score_{critic}@val"] = score
    return {"work": work, "build": build, "choices": choices, "m": m, "tuned": tuned, "rows": rows}


def _by_trial(rows: list[dict]) -> list[list[dict]]:
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[r["trial"]].append(r)
    return list(groups.values())


def _pairs(items: list[dict], critic: str) -> list[tuple[bool, bool]]:
    return [(r[f"decision_{critic}"], r["real_success"]) for r in items if r.get(f"decision_{critic}") is not None]


def _auc(items: list[dict], critic: str) -> float | None:
    got = [r for r in items if r.get(f"score_{critic}") is not None and r.get(f"decision_{critic}") is not None]
    return roc_auc([r[f"score_{critic}"] for r in got], [r["real_success"] for r in got])


def critic_table(rows: list[dict], resamples: int = 2000) -> dict[str, dict]:
    """Every critic's scores on `rows`, each with its bootstrap interval (over trials) and its AUC."""
    groups = _by_trial(rows)
    out = {}
    for critic in ALL_CRITICS:
        s = confusion_scores(_pairs(rows, critic))
        for key in (*SCORED, "base_rate"):
            s[f"{key}_ci"] = bootstrap_over_groups(
                groups, lambda items, c=critic, k=key: confusion_scores(_pairs(items, c))[k], resamples)
        s["auc"] = _auc(rows, critic) if critic != "accept-all" else 0.5
        s["auc_ci"] = bootstrap_over_groups(groups, lambda items, c=critic: _auc(items, c), resamples) \
            if critic != "accept-all" else (0.5, 0.5)
        out[critic] = s
    return out


def paired_difference(rows: list[dict], a: str, b: str, statistic: str, resamples: int = 2000):
    """The interval of statistic(a) - statistic(b) with the same trials resampled for both."""
    def diff(items):
        if statistic == "auc":
            x, y = _auc(items, a), _auc(items, b)
        else:
            x, y = (confusion_scores(_pairs(items, c))[statistic] for c in (a, b))
        return None if x is None or y is None else x - y

    return diff(rows), bootstrap_over_groups(_by_trial(rows), diff, resamples)


def _f(v, digits: int = 2) -> str:
    return "na" if v is None else f"{v:.{digits}f}"


def _ci(v, ci) -> str:
    return f"{_f(v)} [{_f(ci[0])}, {_f(ci[1])}]"


def markdown(works: list[dict], resamples: int = 2000) -> str:
    lines = ["# The matched critic experiment", "",
             "Every critic judges the same candidate whole plans (the staged proposer without REFINE, "
             f"{works[0]['build']['candidates']} per trial), each run in a freshly reset proxy-real world for its "
             "outcome. Counts over each critic's decided candidates; [95 % interval] bootstrapped over trials; AUC "
             "of each critic's score (docs/critic.md).", ""]
    lines += ["| critic | what it reads |", "| --- | --- |"] + [f"| {k} | {v} |" for k, v in CRITICS.items()]
    lines += [f"| {c}@val | {c}'s score at the threshold chosen on val (F1-best), not the pass on every substage |"
              for c in TUNED] + [""]
    for w in sorted(works, key=lambda w: (w["build"]["family"], w["build"]["gap"])):
        b = w["build"]
        lines += [f"## {b['family']}, gap g = {b['gap']:g}", ""]
        key = f"{b['spread']:g}"
        share = w["choices"].get("spread", {}).get("fail_share", {}).get(key)
        m = w["m"] if w["m"] is not None else "not chosen"
        lines.append(f"Model: `{b['predictor']}` (stage-2 weights sha256 {b['checkpoint_sha256'][:12]}); spread "
                     f"{key} (val failure share {_f(share)}); bank-vote m = {m} of {b['seeds']} seeds and score "
                     "thresholds " + (", ".join(f"{c} >= {t:.3g}" for c, t in w["tuned"].items()) or "not chosen")
                     + f" (chosen on val); code {b.get('code_version', '?')}.")
        lines.append("")
        for split in ("test", "val"):
            rows = w["rows"][split]
            if not rows:
                lines += [f"{split}: no finished trial.", ""]
                continue
            gaps = [g for g in {r["trial"]: r["perception_gap_mm"] for r in rows}.values() if g is not None]
            undecided = sum(bool(r["undecided"]) for r in rows)
            placed = f"mean {np.mean(gaps):.1f} mm, max {max(gaps):.1f} mm" if gaps else "na"
            lines.append(f"**{split}**: {len({r['trial'] for r in rows})} trials, {len(rows)} candidates, "
                         f"{sum(bool(r['real_success']) for r in rows)} succeed in the proxy-real world; perception "
                         f"gap (the twin's object placement against the truth) {placed}; {undecided} undecided "
                         "(left out of every critic's counts).")
            lines += ["", "| critic | TP | FP | TN | FN | precision | recall | F1 | accuracy | AUC |",
                      "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
            table = critic_table(rows, resamples)
            for critic, s in table.items():
                lines.append(f"| {critic} | {s['tp']} | {s['fp']} | {s['tn']} | {s['fn']} | "
                             + " | ".join(_ci(s[k], s[f"{k}_ci"]) for k in SCORED)
                             + f" | {_ci(s['auc'], s['auc_ci'])} |")
            base = table["accept-all"]
            lines += ["", f"Base rate (accept-all's precision): {_ci(base['base_rate'], base['base_rate_ci'])}.", ""]
            if split == "test":
                lines += goal_lines(rows, table, resamples) + [""]
    return "\n".join(lines) + "\n"


def goal_lines(rows: list[dict], table: dict, resamples: int = 2000) -> list[str]:
    out = []
    for mine in ("vptwin", "vptwin@val"):
        v = table[mine]
        met = (v["precision"] or 0) >= GOAL_PRECISION and (v["recall"] or 0) >= GOAL_RECALL
        out.append(f"- Goal: {mine} precision >= {GOAL_PRECISION} at recall >= {GOAL_RECALL}: "
                   f"{_f(v['precision'])} / {_f(v['recall'])} -> {'met' if met else 'MISSED'}")
        for other, stat in (("simpact", "precision"), ("bank-vote", "precision")):
            out.append(_above(rows, mine, other, stat, resamples))
    out.append(_above(rows, "vptwin", "bank-vote", "auc", resamples))
    return out


def _above(rows: list[dict], mine: str, other: str, stat: str, resamples: int) -> str:
    d, (lo, hi) = paired_difference(rows, mine, other, stat, resamples)
    above = lo is not None and lo > 0
    return (f"- Goal: {mine}'s {stat} above {other}'s: difference {_ci(d, (lo, hi))} (paired over trials) -> "
            f"{'met' if above else 'MISSED'}")


CSV_LEAD = ("family", "gap", "split", "trial", "trial_seed", "placement", "variant", "slot", "perception_gap_mm",
            "candidate", "real_success", "real_failure_mode", "undecided", "bank_seeds", "bank_successes")


def csv_text(works: list[dict]) -> str:
    rows = [r for w in works for split in protocol.SPLITS for r in w["rows"][split]]
    critics = [f"{kind}_{c}" for c in ALL_CRITICS for kind in ("decision", "score")]
    rest = sorted({k for r in rows for k in r} - set(CSV_LEAD) - set(critics))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, [*CSV_LEAD, *critics, *rest], lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in writer.fieldnames})
    return buf.getvalue()


def plot(works: list[dict], path: Path, resamples: int = 1000) -> None:
    """Each critic's test precision and recall (with intervals) against g, one panel pair per family."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = sorted({w["build"]["family"] for w in works})
    fig, axes = plt.subplots(len(families), 2, figsize=(9, 3.2 * len(families)), squeeze=False)
    for row, family in enumerate(families):
        mine = sorted((w for w in works if w["build"]["family"] == family and w["rows"]["test"]),
                      key=lambda w: w["build"]["gap"])
        tables = [(w["build"]["gap"], critic_table(w["rows"]["test"], resamples)) for w in mine]
        for col, key in enumerate(("precision", "recall")):
            ax = axes[row][col]
            for k, critic in enumerate(ALL_CRITICS):
                pts = [(g + 0.025 * (k - 4), t[critic][key], t[critic][f"{key}_ci"]) for g, t in tables
                       if t[critic][key] is not None]
                if not pts:
                    continue
                x, y, ci = zip(*pts)
                err = np.array([[yy - (c[0] if c[0] is not None else yy) for yy, c in zip(y, ci)],
                                [(c[1] if c[1] is not None else yy) - yy for yy, c in zip(y, ci)]])
                ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=critic)
            ax.set_title(f"{family}: {key} (test)")
            ax.set_xlabel("sim-to-real gap scale g")
            ax.set_ylim(-0.05, 1.05)
            ax.grid(alpha=0.3)
        axes[row][0].legend(fontsize=7)
    fig.tight_layout()
    partial = path.with_name(path.name + ".partial.png")
    fig.savefig(partial, dpi=110)
    plt.close(fig)
    partial.replace(path)


def write_report(work_dirs: list[Path], out: Path, resamples: int = 2000) -> list[Path]:
    works = [load_work(Path(w)) for w in work_dirs]
    if not works:
        raise VPTwinError("give at least one critic work folder")
    seen = [(w["build"]["family"], w["build"]["gap"]) for w in works]
    if len(set(seen)) != len(seen):
        raise VPTwinError("two work folders hold the same family and gap")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "report.md", markdown(works, resamples))
    atomic_write_text(out / "candidates.csv", csv_text(works))
    written = [out / "report.md", out / "candidates.csv"]
    if any(w["rows"]["test"] for w in works):
        plot(works, out / "precision_recall_vs_gap.png")
        written.append(out / "precision_recall_vs_gap.png")
    return written
