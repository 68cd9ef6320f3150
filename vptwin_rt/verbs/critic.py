"""`vptwin critic spread|run|choose|report`: the matched critic experiment (docs/critic.md)."""

from __future__ import annotations

from vptwin_rt.cli import verb
from vptwin_rt.config.critic import CriticChooseConfig, CriticReportConfig, CriticRunConfig, CriticSpreadConfig


@verb("critic", "spread", config=CriticSpreadConfig,
      help="Choose the proposal spread on val so that 30-70 %% of the candidate pool fails in the proxy-real world")
def spread_cmd(c: CriticSpreadConfig) -> int:
    from vptwin_rt.critic.run import calibrate_spread  # lazy: cv2, mujoco, pinocchio, pxr, scipy

    chosen = calibrate_spread(c)
    print(f"spread {chosen:g} chosen; written to {c.work_dir / 'choices.json'}")
    return 0


@verb("critic", "run", config=CriticRunConfig,
      help="Run the protocol's trials of a split: candidate plans, every critic's verdict, the real outcomes")
def run_cmd(c: CriticRunConfig) -> int:
    from vptwin_rt.critic.run import run_split  # lazy: cv2, mujoco, pinocchio, pxr, scipy

    rows = run_split(c)
    judged = [r for r in rows if not r["undecided"]]
    print(f"{c.split}: {len({r['trial'] for r in rows})} trials, {len(rows)} candidates "
          f"({len(rows) - len(judged)} undecided), {sum(bool(r['real_success']) for r in judged)} of the judged "
          f"succeed in the proxy-real world; rows in {c.work_dir / c.split}")
    return 0


@verb("critic", "choose", config=CriticChooseConfig,
      help="Choose the bank vote's m and the graded critics' score thresholds on the val rows (refuses test)")
def choose_cmd(c: CriticChooseConfig) -> int:
    from vptwin_rt.critic.run import choose_thresholds  # lazy: cv2, mujoco, pinocchio, pxr, scipy

    chosen = choose_thresholds(c.work_dir, c.family, c.gap, c.split, c.seeds)
    print(f"bank vote: m = {chosen.pop('bank-vote'):g} of {c.seeds} seeds; score thresholds "
          + ", ".join(f"{k} >= {t:g}" for k, t in chosen.items()) + f"; written to {c.work_dir / 'choices.json'}")
    return 0


@verb("critic", "report", config=CriticReportConfig,
      help="Tables, per-candidate CSV and the precision/recall-vs-gap plot")
def report_cmd(c: CriticReportConfig) -> int:
    from vptwin_rt.critic.report import write_report  # lazy: cv2, mujoco, pinocchio, pxr, scipy

    for path in write_report(c.work_dirs, c.out_dir, c.resamples):
        print(f"wrote {path}")
    return 0
